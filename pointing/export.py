"""Pointing records in the layouts that VLM fine-tuning stacks read: LLaVA, ShareGPT, TRL.

- `llava` (JSON list): `{"id", "image", "conversations": [{"from": "human", "value": "<image>\\n..."},
  {"from": "gpt", "value": ...}]}`
- `sharegpt` (JSON list, LLaMA-Factory): `{"messages": [{"role": "user", "content": "<image>..."},
  {"role": "assistant", "content": ...}], "images": [path]}`
- `trl` (JSONL, TRL's vision SFT): `{"messages": [{"role": "user", "content": [{"type": "image"},
  {"type": "text", "text": ...}]}, {"role": "assistant", "content": [{"type": "text", ...}]}], "images": [path]}`

The question is the chosen format's prompt for the instruction and the answer is that format's
emission of the record's points, so the same annotations train a model in any of the four
point formats. Image paths are written relative to the exported file's folder when they lie
below it (LLaVA's `image_folder` and LLaMA-Factory's `media_dir` then point there), else absolute.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

from pointing.atomic_io import write_text_atomic
from pointing.errors import PointingError
from pointing.formats import PointFormat, get_format
from pointing.records import PointRecord, image_path, relative_image_path

LAYOUTS = ("llava", "sharegpt", "trl")


def question_and_answer(record: PointRecord, point_format: PointFormat) -> tuple[str, str]:
    """The prompt a model is asked and the answer it should give, for one record."""
    if not record.points:
        raise PointingError(f"record for {record.image} has no target point; drop it before exporting")
    return point_format.prompt(record.instruction), point_format.emit(record.points, record.width, record.height)


def to_llava(record: PointRecord, image: str, point_format: PointFormat, sample_id: str) -> dict:
    question, answer = question_and_answer(record, point_format)
    return {
        "id": sample_id,
        "image": image,
        "conversations": [
            {"from": "human", "value": f"<image>\n{question}"},
            {"from": "gpt", "value": answer},
        ],
    }


def to_sharegpt(record: PointRecord, image: str, point_format: PointFormat) -> dict:
    question, answer = question_and_answer(record, point_format)
    return {
        "messages": [
            {"role": "user", "content": f"<image>{question}"},
            {"role": "assistant", "content": answer},
        ],
        "images": [image],
    }


def to_trl(record: PointRecord, image: str, point_format: PointFormat) -> dict:
    question, answer = question_and_answer(record, point_format)
    return {
        "messages": [
            {"role": "user", "content": [{"type": "image"}, {"type": "text", "text": question}]},
            {"role": "assistant", "content": [{"type": "text", "text": answer}]},
        ],
        "images": [image],
    }


def export_records(
    records: Sequence[PointRecord],
    records_file: str | os.PathLike,
    out: str | os.PathLike,
    layout: str = "llava",
    point_format: str = "embodied-r1",
) -> Path:
    """Write `records` (read from `records_file`) to `out` in `layout`; records without points are skipped."""
    if layout not in LAYOUTS:
        raise PointingError(f"unknown export layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
    chosen = get_format(point_format)
    samples = []
    for index, record in enumerate(r for r in records if r.points):
        image = relative_image_path(image_path(record, records_file), out)
        if layout == "llava":
            samples.append(to_llava(record, image, chosen, sample_id=f"{Path(records_file).stem}-{index:06d}"))
        elif layout == "sharegpt":
            samples.append(to_sharegpt(record, image, chosen))
        else:
            samples.append(to_trl(record, image, chosen))
    if layout == "trl":
        text = "".join(json.dumps(sample) + "\n" for sample in samples)
    else:
        text = json.dumps(samples, indent=1) + "\n"
    return write_text_atomic(out, text)
