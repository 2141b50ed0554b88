"""The Hugging Face Qwen2.5-VL backend on a tiny random model built offline: an untrained answer
is a parse error; LoRA through TRL's SFTTrainer supervises only the answer, makes it answer through
the parser, accumulates gradients as one big batch would, resumes an interrupted run exactly, and
merges into a model folder that answers as base + adapter."""

import json

import numpy as np
import pytest

pytest.importorskip("transformers")
pytest.importorskip("peft")
pytest.importorskip("trl", reason="pip install -e '.[vlm]' (TRL's SFTTrainer trains the adapter)")

from tiny_qwen import build_tiny_qwen

from cli.main import main
from pointing.errors import AnswerParseError, BackendError, PointingError
from pointing.export import export_pointing
from pointing.formats import FORMATS
from pointing.pointer import load_pointer
from pointing.qwen_backend import QwenPointer
from pointing.qwen_lora import LoraConfig, lora_finetune, merge_adapter, sft_trainer
from pointing.records import Pixel, PointRecord, save_rgb, write_records

INSTRUCTION = "press the red box"
TARGET = Pixel(123.0, 45.0)
CPU = {"device": "cpu", "dtype": "fp32", "dropout": 0.0}  # exact arithmetic for the comparisons below


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Small models gain nothing from a second thread, and on a loaded machine lose a lot to it."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return build_tiny_qwen(tmp_path_factory.mktemp("qwen") / "tiny-qwen2.5-vl")


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    folder = tmp_path_factory.mktemp("records")
    image = np.random.default_rng(0).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    save_rgb(folder / "scene.png", image)
    records_file = write_records(folder / "records.jsonl", [PointRecord("scene.png", INSTRUCTION, (TARGET,), 160, 120)])
    return records_file, image


@pytest.fixture(scope="module")
def four_records(tmp_path_factory):
    """Four images, answers of equal token length (so every batch of them has no padding)."""
    folder = tmp_path_factory.mktemp("four")
    rng = np.random.default_rng(1)
    labelled = []
    for index, (u, v) in enumerate([(101, 12), (117, 34), (132, 56), (149, 78)]):
        save_rgb(folder / f"scene{index}.png", rng.integers(0, 256, (120, 160, 3), dtype=np.uint8))
        labelled.append(PointRecord(f"scene{index}.png", INSTRUCTION, (Pixel(u, v),), 160, 120))
    return write_records(folder / "records.jsonl", labelled)


def _adapter_weights(folder):
    from safetensors.torch import load_file

    return load_file(str(folder / "adapter_model.safetensors"))


def test_an_untrained_model_answers_garbage_and_the_parser_says_so(tiny, records):
    _, image = records
    pointer = load_pointer("hf", checkpoint=str(tiny))
    pointer.max_new_tokens = 24
    with pytest.raises(AnswerParseError, match="embodied-r1 answer has no <point>"):
        pointer.point(image, INSTRUCTION)


def test_trls_collator_supervises_only_the_answer(tiny, records, tmp_path):
    records_file, _ = records
    trainer = sft_trainer(tiny, records_file, tmp_path / "run", LoraConfig(**CPU))
    batch = trainer.data_collator([trainer.train_dataset[0]])
    supervised = batch["labels"][0][batch["labels"][0] != -100]
    text = trainer.processing_class.tokenizer.decode(supervised)
    assert text.startswith("<point>[[123, 45]]</point>") and "<|im_end|>" in text
    assert INSTRUCTION not in text and "pixel_values" in batch


@pytest.mark.parametrize("answer_format", ["embodied-r1", "qwen2.5-vl"])
def test_lora_steps_teach_the_tiny_model_to_answer_through_the_parser(tiny, records, tmp_path, answer_format):
    records_file, image = records
    # Qwen's JSON answer is twice as long as Embodied-R1's: it takes more steps to learn by heart.
    steps, rank = (80, 8) if answer_format == "embodied-r1" else (150, 16)
    config = LoraConfig(rank=rank, lr=1e-2, steps=steps, checkpoint_every=steps, **CPU)
    report = lora_finetune(tiny, records_file, tmp_path / "adapter", config, answer_format)
    assert report.steps == steps and report.samples == 1
    assert np.mean(report.losses[-10:]) < np.mean(report.losses[:10])
    tuned = QwenPointer.from_pretrained(tiny, answer_format=answer_format, adapter=tmp_path / "adapter")
    tuned.max_new_tokens = 96
    (pixel,) = tuned.point(image, INSTRUCTION)
    tolerance = 0.6 if answer_format == "embodied-r1" else 160 / 168 / 2 + 0.1  # Qwen's resized-pixel grid
    assert abs(pixel.u - TARGET.u) <= tolerance and abs(pixel.v - TARGET.v) <= tolerance, tuned.last_answer
    if answer_format == "qwen2.5-vl":
        # The model saw 160x120 resized to 168x112 (multiples of 28) and answers in those pixels.
        assert FORMATS["qwen2.5-vl"].input_size(160, 120) == (168, 112)
        assert '"point_2d": [' in tuned.last_answer
    # The adapter sits on the language model alone; the vision tower learnt nothing.
    adapted = list(_adapter_weights(tmp_path / "adapter"))
    assert adapted and all("lora_" in name and "language_model" in name for name in adapted)


def test_gradient_accumulation_trains_as_the_big_batch_does(tiny, four_records, tmp_path):
    big = lora_finetune(tiny, four_records, tmp_path / "big", LoraConfig(lr=1e-2, steps=3, batch_size=4, **CPU))
    accumulated = lora_finetune(
        tiny, four_records, tmp_path / "accum", LoraConfig(lr=1e-2, steps=3, batch_size=2, grad_accum=2, **CPU)
    )
    assert big.steps == accumulated.steps == 3
    np.testing.assert_allclose(big.losses, accumulated.losses, rtol=1e-5)
    one, other = _adapter_weights(tmp_path / "big"), _adapter_weights(tmp_path / "accum")
    assert max(float((one[name] - other[name]).abs().max()) for name in one) < 1e-5
    single = lora_finetune(tiny, four_records, tmp_path / "single", LoraConfig(lr=1e-2, steps=3, batch_size=2, **CPU))
    assert single.losses != pytest.approx(big.losses)  # half the batch is another run: the comparison can fail


def test_an_interrupted_run_resumes_to_the_same_adapter_and_optimiser_step(tiny, four_records, tmp_path):
    import torch

    config = LoraConfig(lr=1e-2, steps=6, checkpoint_every=3, batch_size=2, **CPU)
    straight = lora_finetune(tiny, four_records, tmp_path / "straight", config)

    def interrupt_at_step_4(step: int, loss: float) -> None:
        if step == 4:
            raise KeyboardInterrupt

    run = tmp_path / "interrupted"
    with pytest.raises(KeyboardInterrupt):
        lora_finetune(tiny, four_records, run, config, progress=interrupt_at_step_4)
    assert sorted(p.name for p in run.glob("checkpoint-*")) == ["checkpoint-3"]
    resumed = lora_finetune(tiny, four_records, run, config, resume=True)
    assert (resumed.resumed_from, resumed.steps, len(resumed.losses)) == (3, 6, 3)
    np.testing.assert_allclose(resumed.losses, straight.losses[3:], rtol=1e-5)
    one, other = _adapter_weights(tmp_path / "straight"), _adapter_weights(run)
    assert max(float((one[name] - other[name]).abs().max()) for name in one) < 1e-6
    optimiser = torch.load(run / "checkpoint-6" / "optimizer.pt", weights_only=False)
    assert {int(state["step"]) for state in optimiser["state"].values()} == {6}


def test_merged_model_loads_with_transformers_and_gives_base_plus_adapter_logits(tiny, records, tmp_path):
    import torch
    from peft import PeftModel
    from PIL import Image
    from transformers import AutoProcessor, Qwen2_5_VLForConditionalGeneration

    records_file, image = records
    adapter = tmp_path / "adapter"
    lora_finetune(tiny, records_file, adapter, LoraConfig(lr=1e-2, steps=10, **CPU))
    merged = merge_adapter(tiny, adapter, tmp_path / "merged", dtype="fp32")

    config = json.loads((merged / "config.json").read_text())
    assert config["architectures"] == ["Qwen2_5_VLForConditionalGeneration"]
    for name in ("tokenizer.json", "tokenizer_config.json", "chat_template.jinja", "processor_config.json"):
        assert (merged / name).read_bytes() == (tiny / name).read_bytes(), name
    from safetensors import safe_open

    with safe_open(str(merged / "model.safetensors"), "pt") as weights:
        names = set(weights.keys())
    with safe_open(str(tiny / "model.safetensors"), "pt") as weights:
        assert names == set(weights.keys())  # the base's checkpoint layout: no lora_ or base_layer names

    processor = AutoProcessor.from_pretrained(merged, local_files_only=True)
    pointer = QwenPointer(Qwen2_5_VLForConditionalGeneration.from_pretrained(tiny), processor)
    text = processor.apply_chat_template(pointer.messages(INSTRUCTION), add_generation_prompt=True, tokenize=False)
    inputs = processor(text=[text], images=[Image.fromarray(image)], return_tensors="pt")
    with torch.inference_mode():
        base_logits = pointer.model(**inputs).logits
        with_adapter = PeftModel.from_pretrained(Qwen2_5_VLForConditionalGeneration.from_pretrained(tiny), adapter)
        adapter_logits = with_adapter.eval()(**inputs).logits
        merged_logits = Qwen2_5_VLForConditionalGeneration.from_pretrained(merged).eval()(**inputs).logits
    assert float((adapter_logits - base_logits).abs().max()) > 1e-2  # the adapter changes the answer
    assert float((merged_logits - adapter_logits).abs().max()) < 1e-4


def test_bf16_weights_train_and_merge_in_bf16(tiny, records, tmp_path):
    from safetensors import safe_open

    records_file, _ = records
    config = LoraConfig(lr=1e-2, steps=2, device="cpu", dtype="bf16", gradient_checkpointing=False)
    report = lora_finetune(tiny, records_file, tmp_path / "adapter", config)
    assert report.steps == 2 and np.isfinite(report.final_loss)
    merged = merge_adapter(tiny, tmp_path / "adapter", tmp_path / "merged", dtype="bf16")
    with safe_open(str(merged / "model.safetensors"), "pt") as weights:
        assert str(weights.get_tensor("lm_head.weight").dtype) == "torch.bfloat16"


def test_training_from_a_trl_export_folder(tiny, records, tmp_path):
    records_file, _ = records
    export = export_pointing(records_file, tmp_path / "trl", "trl", "embodied-r1").out
    report = lora_finetune(tiny, export, tmp_path / "adapter", LoraConfig(lr=1e-2, steps=2, **CPU))
    assert report.samples == 1 and (tmp_path / "adapter" / "adapter_config.json").is_file()
    with pytest.raises(PointingError, match="not in the robopoint format"):
        lora_finetune(tiny, export, tmp_path / "other", LoraConfig(steps=2, **CPU), "robopoint")


def test_v2f_train_pointer_vlm_resumes_from_max_steps_and_merges(tiny, records, tmp_path, capsys):
    records_file, image = records
    out, merged = tmp_path / "adapter", tmp_path / "merged"
    argv = ["train", "pointer", "--annotations", str(records_file), "--out", str(out), "--vlm", str(tiny)]
    flags = ["--lr", "0.01", "--device", "cpu", "--dtype", "fp32", "--checkpoint-every", "20", "--quiet", "--json"]
    assert main([*argv, *flags, "--steps", "40"]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] == 40
    assert main([*argv, *flags, "--steps", "80", "--resume", "--merge", str(merged)]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert (figures["steps"], figures["resumed_from"], figures["merged"]) == (80, 40, str(merged.resolve()))
    state = json.loads((out / "checkpoint-80" / "trainer_state.json").read_text())
    assert state["global_step"] == 80
    pointer = load_pointer("hf", checkpoint=str(merged))
    pointer.max_new_tokens = 48
    assert pointer.point(image, INSTRUCTION)  # an answer the parser reads, from the merged folder alone


def test_v2f_train_pointer_refuses_bad_vlm_flags_before_training(tiny, records, tmp_path, capsys):
    records_file, _ = records
    argv = ["train", "pointer", "--annotations", str(records_file), "--out", str(tmp_path / "run")]
    assert main([*argv, "--resume"]) == 2
    assert "--resume train a VLM: pass --vlm" in capsys.readouterr().err
    assert main([*argv, "--vlm", str(tiny), "--head", "tiny", "--crop", "none", "--init", str(tmp_path)]) == 2
    assert "--head, --crop, --init train the keypoint head, not a VLM" in capsys.readouterr().err
    assert main([*argv, "--vlm", str(tiny), "--preset", "quick"]) == 2
    assert "--preset quick train the keypoint head, not a VLM" in capsys.readouterr().err
    assert main([*argv, "--vlm", str(tiny), "--resume"]) == 2
    assert "holds no checkpoint-N folder to resume from" in capsys.readouterr().err
    assert main([*argv, "--vlm", str(tiny), "--device", "tpu"]) == 2
    assert "unknown device 'tpu'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    (tmp_path / "run" / "checkpoint-3").mkdir(parents=True)  # a save cut short before its adapter
    assert main([*argv, "--vlm", str(tiny), "--resume"]) == 2
    assert "checkpoint-3 holds no adapter_config.json" in capsys.readouterr().err


def test_a_folder_without_a_model_is_a_backend_error(tmp_path):
    with pytest.raises(BackendError, match="not a local Hugging Face model folder"):
        QwenPointer.from_pretrained(tmp_path)
