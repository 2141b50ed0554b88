"""LoRA fine-tuning of a Qwen2.5-VL pointer on pointing records (peft).

Each record becomes one conversation: the user turn holds the image and the answer format's
prompt for the instruction, the assistant turn the format's emission of the record's points.
Only the assistant's tokens are supervised (the prompt and the image tokens are masked out of
the loss), so the adapter learns to answer, not to echo. Needs the `vlm` extra.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointing.errors import PointingError
from pointing.qwen_backend import QwenPointer
from pointing.records import PointRecord, image_path, load_rgb

IGNORE_INDEX = -100  # label of tokens that do not count in the loss (transformers' convention)


@dataclass(frozen=True)
class LoraConfig:
    rank: int = 16
    alpha: int = 32
    dropout: float = 0.05
    # Projections of the language model's attention and MLP; the vision tower (whose MLP uses the
    # same names) stays frozen.
    target_modules: tuple[str, ...] = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")
    lr: float = 1e-4
    steps: int = 1000
    weight_decay: float = 0.0
    seed: int = 0


def with_lora(pointer: QwenPointer, config: LoraConfig) -> QwenPointer:
    """The pointer with fresh trainable LoRA adapters on its language model (the base frozen)."""
    from peft import LoraConfig as PeftLoraConfig
    from peft import get_peft_model

    peft_config = PeftLoraConfig(
        r=config.rank,
        lora_alpha=config.alpha,
        lora_dropout=config.dropout,
        target_modules=rf".*language_model.*\.({'|'.join(config.target_modules)})",
        task_type="CAUSAL_LM",
    )
    model = get_peft_model(pointer.model, peft_config)
    return QwenPointer(model, pointer.processor, answer_format=pointer.format.name, reasoning=pointer.reasoning)


def training_example(pointer: QwenPointer, image: np.ndarray, record: PointRecord) -> dict:
    """Model inputs for one record, with `labels` that supervise only the answer."""
    from PIL import Image

    if not record.points:
        raise PointingError(f"record for {record.image} has no target point to train on")
    processor = pointer.processor
    prompt_messages = pointer.messages(record.instruction)
    answer = pointer.format.emit(record.points, record.width, record.height)
    full_messages = [*prompt_messages, {"role": "assistant", "content": [{"type": "text", "text": answer}]}]
    prompt_text = processor.apply_chat_template(prompt_messages, add_generation_prompt=True, tokenize=False)
    full_text = processor.apply_chat_template(full_messages, tokenize=False)
    if not full_text.startswith(prompt_text):
        raise PointingError("the chat template does not extend the prompt with the answer; cannot mask the prompt")
    picture = Image.fromarray(image)
    prompt_length = processor(text=[prompt_text], images=[picture], return_tensors="pt")["input_ids"].shape[1]
    inputs = processor(text=[full_text], images=[picture], return_tensors="pt")
    labels = inputs["input_ids"].clone()
    labels[:, :prompt_length] = IGNORE_INDEX
    inputs["labels"] = labels
    return dict(inputs)


def lora_finetune(
    pointer: QwenPointer,
    records: Sequence[PointRecord],
    records_file: str | os.PathLike,
    config: LoraConfig = LoraConfig(),
    progress: Callable[[int, float], None] | None = None,
) -> tuple[QwenPointer, list[float]]:
    """Train LoRA adapters on `records` (one record per step, cycling in a seeded order)."""
    import torch

    usable = [r for r in records if r.points]
    if not usable:
        raise PointingError(f"{records_file}: no record with a target point to train on")
    torch.manual_seed(config.seed)
    tuned = with_lora(pointer, config)
    model = tuned.model.train()
    parameters = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.AdamW(parameters, lr=config.lr, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimiser, lambda step: 0.5 * (1 + math.cos(math.pi * step / max(1, config.steps)))
    )
    order = np.random.default_rng(config.seed).permutation(len(usable))
    examples: dict[int, dict] = {}  # tokenised once: records are few and the processor is slow
    losses = []
    for step in range(config.steps):
        index = int(order[step % len(order)])
        if index not in examples:
            record = usable[index]
            examples[index] = training_example(tuned, load_rgb(image_path(record, records_file)), record)
        loss = model(**examples[index]).loss
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(parameters, 1.0)
        optimiser.step()
        schedule.step()
        losses.append(float(loss.item()))
        if progress is not None:
            progress(step + 1, losses[-1])
    model.eval()
    return tuned, losses


def save_adapter(pointer: QwenPointer, out: str | os.PathLike) -> Path:
    """Write the LoRA adapter to `out` atomically: into a sibling temporary folder, then renamed
    over `out` (a crash leaves the previous adapter, or none, never half of one)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        pointer.model.save_pretrained(str(staging))
        if out.exists():
            retired = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            os.replace(out, retired / out.name)
            os.replace(staging, out)
            shutil.rmtree(retired)
        else:
            os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return out
