"""`v2f bench pointer`: the latency of one `point` call, measured on this machine."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch

from pointing.pointer import Pointer


@dataclass(frozen=True)
class BenchReport:
    median_ms: float
    p95_ms: float
    mean_ms: float
    calls: int
    threads: int  # torch intra-op threads during the measurement
    image_size: tuple[int, int]  # (width, height)

    def to_json(self) -> dict:
        payload = asdict(self)
        payload["image_size"] = list(self.image_size)
        return payload


def bench_pointer(
    pointer: Pointer,
    image: np.ndarray,
    instruction: str,
    calls: int = 100,
    warmup: int = 10,
    threads: int = 2,
    progress: Callable[[int], None] | None = None,
) -> BenchReport:
    """Time `calls` point calls after `warmup` unmeasured ones, with torch on `threads` threads."""
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for _ in range(warmup):
            pointer.point(image, instruction)
        times = []
        for index in range(calls):
            start = time.perf_counter()
            pointer.point(image, instruction)
            times.append(1000 * (time.perf_counter() - start))
            if progress is not None:
                progress(index + 1)
    finally:
        torch.set_num_threads(previous)
    return BenchReport(
        median_ms=float(np.median(times)),
        p95_ms=float(np.percentile(times, 95)),
        mean_ms=float(np.mean(times)),
        calls=calls,
        threads=threads,
        image_size=(int(image.shape[1]), int(image.shape[0])),
    )
