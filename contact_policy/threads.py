"""Intra-op threads chosen by measurement, not assumed.

torch starts one intra-op thread per core. On a computer whose cores other processes share (camera
drivers, logging, a second job), an OpenMP team with a thread on a busy core waits for it at every
barrier, and a chunk that takes a tenth of a second on an idle machine can take seconds; one thread
fewer avoids the busy core altogether. Which count is fastest depends on the machine and on what else
runs on it, so `choose_threads` times the work itself at each count and keeps the one whose slowest
call is quickest: a neighbour shows in the tail before it shows in the median.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class ThreadChoice:
    threads: int  # the count now set
    slowest_ms: dict[int, float]  # per candidate count, the slowest of its timed calls

    def to_json(self) -> dict:
        return {"threads": self.threads, "slowest_ms": {str(n): round(ms, 2) for n, ms in self.slowest_ms.items()}}


def available_cores() -> int:
    """The cores this process may run on (its affinity, not the machine's count)."""
    return len(os.sched_getaffinity(0))


def thread_candidates(cores: int | None = None) -> list[int]:
    """The counts `choose_threads` tries by default: 1, 2, half and all of the cores (at most four).

    Not every count: a compiled sampler's graphs are specialised to the thread count (its GEMM kernels
    fix their OpenMP team size), so each count tried compiles them again, and dynamo gives up compiling
    a function after 8 versions, falling back to eager: four counts times the encoder's shapes (one
    and two new frames a chunk) stay within that."""
    cores = available_cores() if cores is None else cores
    return sorted({count for count in (1, 2, cores // 2, cores) if 1 <= count <= cores})


def choose_threads(
    call: Callable[[], object],
    candidates: Sequence[int] | None = None,
    calls: int = 4,
    setup: Callable[[], object] | None = None,
) -> ThreadChoice:
    """Time `call` (after one untimed call) at each intra-op thread count in `candidates` (default
    `thread_candidates()`), set torch to the count whose slowest call was quickest, and return the choice.
    `setup`, when given, runs untimed before every call (what the timed work needs, not part of it)."""
    counts = list(candidates) if candidates is not None else thread_candidates()
    if not counts or min(counts) < 1 or calls < 1:
        raise ValueError(f"thread candidates must be >= 1 and calls >= 1, got {counts} and {calls}")
    slowest: dict[int, float] = {}
    prepare = setup or (lambda: None)
    for count in counts:
        torch.set_num_threads(count)
        prepare()
        call()  # the first call at a new count pays for its thread pool
        times = []
        for _ in range(calls):
            prepare()
            began = time.perf_counter()
            call()
            times.append(1e3 * (time.perf_counter() - began))
        slowest[count] = max(times)
    best = min(slowest, key=slowest.__getitem__)
    torch.set_num_threads(best)
    return ThreadChoice(best, slowest)


def choose_policy_threads(policy, calls: int = 4) -> ThreadChoice:
    """`choose_threads` on a `ForceFlowPolicy`'s own chunk prediction, from synthetic observations of its
    camera size (a fresh chunk each call, as after a re-plan); the policy is reset afterwards."""
    from contact_policy.bench import synthetic_observations

    config = policy.config
    observations = synthetic_observations(config.force_history, config.camera_height, config.camera_width, seed=0)

    def fresh_history() -> None:  # the frames' resizing is the observe calls' work, not the chunk's
        policy.reset()
        for observation in observations:
            policy.observe(observation)

    try:
        return choose_threads(policy.predict_chunk, calls=calls, setup=fresh_history)
    finally:
        policy.reset()
