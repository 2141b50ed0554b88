"""The Hugging Face Qwen2.5-VL backend on a tiny random model built offline: an untrained answer
is a parse error, a few LoRA steps make it answer through the parser, adapters save and load."""

import json

import numpy as np
import pytest

pytest.importorskip("transformers")
pytest.importorskip("peft")

from tiny_qwen import build_tiny_qwen

from cli.main import main
from pointing.errors import AnswerParseError, BackendError
from pointing.formats import FORMATS
from pointing.pointer import load_pointer
from pointing.qwen_backend import QwenPointer
from pointing.qwen_lora import LoraConfig, lora_finetune, save_adapter, training_example
from pointing.records import Pixel, PointRecord, read_records, save_rgb, write_records

INSTRUCTION = "press the red box"
TARGET = Pixel(123.0, 45.0)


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


def test_an_untrained_model_answers_garbage_and_the_parser_says_so(tiny, records):
    _, image = records
    pointer = load_pointer("hf", checkpoint=str(tiny))
    pointer.max_new_tokens = 24
    with pytest.raises(AnswerParseError, match="embodied-r1 answer has no <point>"):
        pointer.point(image, INSTRUCTION)


def test_only_the_answer_is_supervised(tiny, records):
    records_file, image = records
    pointer = QwenPointer.from_pretrained(tiny)
    (record,) = read_records(records_file)
    example = training_example(pointer, image, record)
    supervised = example["labels"][0][example["labels"][0] != -100]
    text = pointer.processor.tokenizer.decode(supervised)
    assert text.startswith("<point>[[123, 45]]</point>") and "<|im_end|>" in text
    assert INSTRUCTION not in text


@pytest.mark.parametrize("answer_format", ["embodied-r1", "qwen2.5-vl"])
def test_lora_steps_teach_the_tiny_model_to_answer_through_the_parser(tiny, records, tmp_path, answer_format):
    records_file, image = records
    pointer = QwenPointer.from_pretrained(tiny, answer_format=answer_format)
    base = {name: p.detach().clone() for name, p in pointer.model.named_parameters()}
    # Qwen's JSON answer is twice as long as Embodied-R1's: it takes more steps to learn by heart.
    steps, rank = (80, 8) if answer_format == "embodied-r1" else (150, 16)
    config = LoraConfig(rank=rank, lr=1e-2, steps=steps, dropout=0.0)
    tuned, losses = lora_finetune(pointer, read_records(records_file), records_file, config)
    assert np.mean(losses[-10:]) < np.mean(losses[:10])
    tuned.max_new_tokens = 96
    (pixel,) = tuned.point(image, INSTRUCTION)
    tolerance = 0.6 if answer_format == "embodied-r1" else 160 / 168 / 2 + 0.1  # Qwen's resized-pixel grid
    assert abs(pixel.u - TARGET.u) <= tolerance and abs(pixel.v - TARGET.v) <= tolerance, tuned.last_answer
    if answer_format == "qwen2.5-vl":
        # The model saw 160x120 resized to 168x112 (multiples of 28) and answers in those pixels.
        assert FORMATS["qwen2.5-vl"].input_size(160, 120) == (168, 112)
        assert '"point_2d": [' in tuned.last_answer
    # The base weights are untouched (the vision tower gets no adapter); the adapter alone learnt.
    tuned_base = dict(tuned.model.get_base_model().named_parameters())
    for name, before in base.items():
        stem, kind = name.rsplit(".", 1)
        after = tuned_base.get(name, tuned_base.get(f"{stem}.base_layer.{kind}"))
        assert after is not None, name
        assert np.allclose(after.detach().numpy(), before.numpy())
    adapted = [name for name in tuned_base if "lora_" in name]
    assert adapted and all("language_model" in name for name in adapted)
    adapter = save_adapter(tuned, tmp_path / "adapter")
    reloaded = QwenPointer.from_pretrained(tiny, answer_format=answer_format, adapter=adapter)
    reloaded.max_new_tokens = 96
    assert reloaded.answer(image, INSTRUCTION) == tuned.last_answer


def test_v2f_train_pointer_with_vlm_writes_an_adapter(tiny, records, tmp_path, capsys):
    records_file, image = records
    out = tmp_path / "adapter"
    argv = ["train", "pointer", "--annotations", str(records_file), "--out", str(out), "--vlm", str(tiny)]
    assert main([*argv, "--steps", "80", "--lr", "0.01", "--quiet", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] == 80
    assert (out / "adapter_config.json").is_file()
    pointer = load_pointer("hf", checkpoint=str(tiny), adapter=str(out))
    pointer.max_new_tokens = 48
    assert pointer.point(image, INSTRUCTION)  # an answer the parser reads


def test_a_folder_without_a_model_is_a_backend_error(tmp_path):
    with pytest.raises(BackendError, match="not a local Hugging Face model folder"):
        QwenPointer.from_pretrained(tmp_path)
