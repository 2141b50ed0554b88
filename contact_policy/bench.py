"""Latency of one `predict_chunk` (both views of every frame encoded, n Euler steps): fast path vs plain path;
and seconds per training step, the fast step vs the plain one (`benchmark_training`).

Both paths wrap the same weights in a `ForceFlowPolicy` and get the same observations and noise; their
calls alternate within one run so machine load hits both alike. Each timed call starts a fresh chunk
(reset, H observations, then `predict_chunk`), so every call encodes To frames x 2 views, as a re-plan
after 32 executed steps does. Without a checkpoint the weights are random, with the zero-initialised
layers (AdaLN, head) drawn too, so every block shapes the output and the comparison means something.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing
import os
import statistics
import time
from collections.abc import Callable, Iterator

import numpy as np
import torch
import torch.nn as nn

from contact_policy.checkpoint import load_model
from contact_policy.config import ForceFlowConfig
from contact_policy.config import preset as preset_config
from contact_policy.errors import ContactPolicyError
from contact_policy.model import ForceFlow, PolicyBatch
from contact_policy.normalizer import MinMax, Normalizer
from contact_policy.policy import ForceFlowPolicy, PolicyObservation
from contact_policy.threads import choose_threads, thread_candidates
from contact_policy.train import Trainer


def randomize_zero_init(model: ForceFlow, seed: int, std: float = 0.02) -> None:
    """Give the zero-initialised linears (AdaLN modulations, output head) random values."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, nn.Linear) and not module.weight.any():
                module.weight.copy_(torch.randn(module.weight.shape, generator=generator) * std)
                module.bias.copy_(torch.randn(module.bias.shape, generator=generator) * std)


def unit_normalizer() -> Normalizer:
    """Ranges of [-1, 1] everywhere: physical and normalised units coincide."""
    return Normalizer(
        MinMax(-np.ones(7), np.ones(7)), MinMax(-np.ones(7), np.ones(7)), MinMax(-np.ones(6), np.ones(6)), np.eye(4)[0]
    )


def synthetic_observations(count: int, height: int, width: int, seed: int) -> list[PolicyObservation]:
    rng = np.random.default_rng(seed)
    observations = []
    for _ in range(count):
        quat = np.array([0.0, 1.0, 0.0, 0.0]) + rng.normal(0, 0.05, 4)
        observations.append(
            PolicyObservation(
                rgb_fixed=rng.integers(0, 256, (height, width, 3), dtype=np.uint8),
                rgb_wrist=rng.integers(0, 256, (height, width, 3), dtype=np.uint8),
                tcp_pose=np.concatenate(
                    [np.array([0.3, 0.0, 0.2]) + rng.uniform(-0.05, 0.05, 3), quat / np.linalg.norm(quat)]
                ),
                gripper=float(rng.uniform()),
                wrench=rng.normal(0, 0.5, 6),
            )
        )
    return observations


def _spin() -> None:
    while True:
        pass


@dataclasses.dataclass(frozen=True)
class BusyCores:
    cores: list[int]  # the cores kept busy
    pids: list[int]  # the processes keeping them busy, one each


@contextlib.contextmanager
def busy_cores(count: int) -> Iterator[BusyCores]:
    """`count` processes that each keep one core busy (a pure-Python loop pinned to it, the last cores this
    process may use), as a camera driver or a logger beside a controller would."""
    if count <= 0:
        yield BusyCores([], [])
        return
    cores = _cores_to_keep_busy(count)
    context = multiprocessing.get_context("spawn")
    spinners = [context.Process(target=_spin, daemon=True) for _ in cores]
    for spinner, core in zip(spinners, cores, strict=True):
        spinner.start()
        os.sched_setaffinity(spinner.pid, {core})
    try:
        yield BusyCores(cores, [spinner.pid for spinner in spinners])
    finally:
        for spinner in spinners:
            spinner.kill()
            spinner.join()


def _cores_to_keep_busy(count: int) -> list[int]:
    allowed = sorted(os.sched_getaffinity(0))
    if count >= len(allowed):
        raise ContactPolicyError(
            f"--busy-cores {count} leaves none of the {len(allowed)} cores this process may use free; use fewer"
        )
    return allowed[len(allowed) - count :]


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def benchmark_policy(
    preset: str = "paper",
    euler_steps: int = 20,
    dtype: str = "bf16",
    calls: int = 50,
    warmup: int = 3,
    checkpoint: str | os.PathLike | None = None,
    compile: bool = True,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
    busy: int = 0,
    auto_threads: bool = False,
) -> dict:
    """Median and p95 ms per chunk of the fast and the plain path, alternating; with `busy`, that many
    cores are kept busy by other processes while the calls are timed (compilation runs before); with
    `auto_threads`, the intra-op threads are chosen by timing the fast path at each count under the same
    conditions (`contact_policy.threads.choose_threads`) before the timed calls."""
    say = progress or (lambda _message: None)
    if warmup < 1:
        raise ValueError(f"warmup must be >= 1 (the first fast call compiles), got {warmup}")
    if busy:
        _cores_to_keep_busy(busy)  # refused before anything is built
    config, _ = preset_config(preset)
    if checkpoint is not None:
        model, loaded = load_model(checkpoint, expected=config)
        normalizer = loaded.normalizer
    else:
        torch.manual_seed(seed)
        model = ForceFlow(config).eval()
        randomize_zero_init(model, seed)
        normalizer = unit_normalizer()
    params = sum(p.numel() for p in model.parameters())
    baseline = ForceFlowPolicy(model, normalizer, fast=False, euler_steps=euler_steps, seed=seed)
    say(f"building the fast path ({dtype}, compile={compile})")
    start = time.perf_counter()
    fast = ForceFlowPolicy(
        model, normalizer, fast=True, dtype=dtype, compile=compile, euler_steps=euler_steps, seed=seed
    )
    per_call = config.force_history
    observations = synthetic_observations(per_call * (calls + warmup), config.camera_height, config.camera_width, seed)

    def timed(policy: ForceFlowPolicy, i: int) -> tuple[float, np.ndarray]:
        policy.reset()
        chunk_obs = observations[i * per_call : (i + 1) * per_call]
        for observation in chunk_obs[:-1]:
            policy.observe(observation)
        begin = time.perf_counter()
        policy.predict_chunk(chunk_obs[-1])
        return time.perf_counter() - begin, policy.last_normalized

    for i in range(warmup):  # the first fast call compiles
        timed(fast, i)
        if i == 0:
            compile_seconds = time.perf_counter() - start
            say(f"fast path ready after {compile_seconds:.1f} s; timing {calls} calls of each path")
        timed(baseline, i)
    fast_ms, base_ms, max_diff = [], [], 0.0
    choice = None
    if auto_threads:  # a compiled graph is specialised to its thread count: compile each count's now
        threads = torch.get_num_threads()
        for count in thread_candidates():
            torch.set_num_threads(count)
            timed(fast, 0)
        torch.set_num_threads(threads)
    with busy_cores(busy) as spun:
        if spun.cores:
            say(f"cores {spun.cores} kept busy by other processes while timing")
        if auto_threads:
            choice = choose_threads(lambda: timed(fast, 0))
            say(f"threads: {choice.threads} (slowest call per count: {choice.to_json()['slowest_ms']} ms)")
            timed(baseline, 0)  # the plain path's first call at the chosen count, untimed as the fast one's
        for i in range(warmup, warmup + calls):
            order = (fast, baseline) if i % 2 else (baseline, fast)
            results = {id(p): timed(p, i) for p in order}
            (t_fast, out_fast), (t_base, out_base) = results[id(fast)], results[id(baseline)]
            fast_ms.append(t_fast * 1e3)
            base_ms.append(t_base * 1e3)
            max_diff = max(max_diff, float(np.abs(out_fast - out_base).max()))
    median, base_median = statistics.median(fast_ms), statistics.median(base_ms)
    return {
        "preset": preset,
        "median_ms": round(median, 2),
        "p95_ms": round(_percentile(fast_ms, 95), 2),
        "baseline_median_ms": round(base_median, 2),
        "baseline_p95_ms": round(_percentile(base_ms, 95), 2),
        "speedup": round(base_median / median, 2),
        "max_abs_diff": max_diff,
        "euler_steps": euler_steps,
        "dtype": dtype,
        "params": params,
        "calls": calls,
        "compile": compile,
        "compile_seconds": round(compile_seconds, 1),
        "threads": torch.get_num_threads(),
        "busy_cores": busy,
        "p95_over_median": round(_percentile(fast_ms, 95) / median, 2),
        "thread_choice": choice.to_json() if choice is not None else None,
        "load_average": round(os.getloadavg()[0], 2),
        "weights": str(checkpoint) if checkpoint is not None else "random",
    }


def synthetic_batches(config: ForceFlowConfig, batch_size: int, count: int, seed: int) -> list[PolicyBatch]:
    """Normalised training batches of the config's shapes (values in the normaliser's [-1, 1] range)."""
    generator = torch.Generator().manual_seed(seed)
    shape = (batch_size, config.obs_horizon, 2, 3, config.image_height, config.image_width)
    return [
        PolicyBatch(
            images=torch.randint(0, 256, shape, dtype=torch.uint8, generator=generator),
            state=torch.rand(batch_size, config.obs_horizon, 7, generator=generator) * 2 - 1,
            force_history=torch.rand(batch_size, config.force_history, 6, generator=generator) * 2 - 1,
            action=torch.rand(batch_size, config.action_horizon, config.action_dim, generator=generator) * 2 - 1,
        )
        for _ in range(count)
    ]


def benchmark_training(
    preset: str = "sim",
    steps: int = 20,
    warmup: int = 3,
    compile: bool = True,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Seconds per optimisation step of the plain step and the fast one (`TrainConfig.step`, `compile`),
    on the same initial weights, batches and noise, steps alternating so machine load hits both alike.

    `first_loss_diff` compares the two losses on the first batch, where the weights are still equal."""
    say = progress or (lambda _message: None)
    config, train = preset_config(preset)
    device = torch.device("cpu")
    plain = Trainer(config, dataclasses.replace(train, seed=seed, step="plain", compile=False), device)
    fast = Trainer(config, dataclasses.replace(train, seed=seed, step="fast", compile=compile), device)
    for trainer in (plain, fast):  # else the zero-initialised head makes both first losses the same constant
        randomize_zero_init(trainer.model, seed)
    batches = synthetic_batches(config, train.batch_size, warmup + steps, seed)

    def timed(trainer: Trainer, i: int) -> tuple[float, float]:
        generator = torch.Generator().manual_seed(seed + i)
        begin = time.perf_counter()
        loss, _ = trainer.step(batches[i], i, generator)
        value = float(loss)  # waits for the step, as the training loop's logging does
        return time.perf_counter() - begin, value

    say(f"building the fast step (compile={compile}); the first call compiles")
    start = time.perf_counter()
    _, fast_first = timed(fast, 0)
    compile_seconds = time.perf_counter() - start
    _, plain_first = timed(plain, 0)
    for i in range(1, warmup):
        timed(fast, i)
        timed(plain, i)
    say(f"fast step ready after {compile_seconds:.1f} s; timing {steps} steps of each")
    fast_s, plain_s = [], []
    for i in range(warmup, warmup + steps):
        order = (fast, plain) if i % 2 else (plain, fast)
        results = {id(t): timed(t, i)[0] for t in order}
        fast_s.append(results[id(fast)])
        plain_s.append(results[id(plain)])
    fast_median, plain_median = statistics.median(fast_s), statistics.median(plain_s)
    return {
        "preset": preset,
        "batch_size": train.batch_size,
        "plain_ms_per_step": round(plain_median * 1e3, 1),
        "fast_ms_per_step": round(fast_median * 1e3, 1),
        "plain_steps_per_second": round(1 / plain_median, 3),
        "fast_steps_per_second": round(1 / fast_median, 3),
        "speedup": round(plain_median / fast_median, 2),
        "first_loss_diff": abs(fast_first - plain_first),
        "steps": steps,
        "compile": compile,
        "compile_seconds": round(compile_seconds, 1),
        "threads": torch.get_num_threads(),
        "load_average": round(os.getloadavg()[0], 2),
    }
