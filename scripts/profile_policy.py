"""Where the time of one chunk goes: stage timings and the top operators, plain path vs fast path.

    python scripts/profile_policy.py --preset paper [--dtype bf16] [--steps 20] [--threads N] [--repeats 5]
        [--kernels]

Random weights (zero-initialised layers drawn too), one batch-1 chunk with To frames x 2 views encoded.
Prints median milliseconds per stage and, from torch.profiler, the operators with the most self time.
`--kernels` names every kernel inductor generated in that table (its `cpp.enable_kernel_profile`), so
the compiled graphs' time splits into the GEMMs and fused element-wise kernels it consists of.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
import torch._inductor.config
from torch.profiler import ProfilerActivity, profile

from contact_policy.bench import randomize_zero_init
from contact_policy.config import preset
from contact_policy.fast import FastSampler, PlainSampler
from contact_policy.model import ForceFlow


def median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def top_ops(fn, rows: int) -> str:
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows, max_name_column_width=48)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--dtype", default="bf16", choices=["fp32", "bf16"])
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--threads", type=int)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--rows", type=int, default=12)
    parser.add_argument("--no-compile", action="store_true")
    parser.add_argument("--kernels", action="store_true", help="profile each generated kernel (compiles again)")
    args = parser.parse_args()
    if args.kernels:  # read when a graph is compiled, so set before the fast path is built
        torch._inductor.config.cpp.enable_kernel_profile = True
    if args.threads:
        torch.set_num_threads(args.threads)
    config, _ = preset(args.preset)
    torch.manual_seed(0)
    model = ForceFlow(config).eval()
    randomize_zero_init(model, seed=0)
    g = torch.Generator().manual_seed(0)
    images = torch.randint(0, 256, (config.obs_horizon, 2, 3, config.image_height, config.image_width), generator=g)
    images = images.to(torch.uint8)
    state = torch.rand(1, config.obs_horizon, 7, generator=g) * 2 - 1
    force = torch.rand(1, config.force_history, 6, generator=g) * 2 - 1
    noise = torch.randn(1, config.action_horizon, config.action_dim, generator=g)
    print(f"preset {args.preset}, {args.steps} Euler steps, threads {torch.get_num_threads()}")

    plain = PlainSampler(model, args.steps)
    tokens = plain.encode_images(images)[None]
    reference = plain.sample(tokens, state, force, noise)
    plain_stages = {
        "encode (To x 2 images)": median_ms(lambda: plain.encode_images(images), args.repeats),
        "DiT, all Euler steps": median_ms(lambda: plain.sample(tokens, state, force, noise), args.repeats),
    }
    start = time.perf_counter()
    fast = FastSampler(model, args.steps, dtype=args.dtype, compile=not args.no_compile)
    fast_tokens = fast.encode_images(images)[None]
    out = fast.sample(fast_tokens, state, force, noise)
    print(f"fast path ({args.dtype}) built and compiled in {time.perf_counter() - start:.1f} s")
    pre = fast.precompute(fast_tokens, state, force)
    fast_stages = {
        "encode (To x 2 images)": median_ms(lambda: fast.encode_images(images), args.repeats),
        "per-chunk precompute": median_ms(lambda: fast.precompute(fast_tokens, state, force), args.repeats),
        "DiT, all Euler steps": median_ms(lambda: _euler(fast, pre, noise), args.repeats),
    }
    for name, stages in (("plain (eager fp32)", plain_stages), (f"fast ({args.dtype})", fast_stages)):
        print(f"\n{name}: total {sum(stages.values()):.1f} ms")
        for stage, ms in stages.items():
            print(f"  {stage:26s} {ms:9.1f} ms")
    print(f"\nmax |fast - plain| (normalised action units): {(out - reference).abs().max().item():.4f}")
    print("\nplain path, top operators (one chunk):")
    print(top_ops(lambda: (plain.encode_images(images), plain.sample(tokens, state, force, noise)), args.rows))
    print("fast path, top operators (one chunk):")
    print(top_ops(lambda: (fast.encode_images(images), fast.sample(fast_tokens, state, force, noise)), args.rows))


def _euler(fast: FastSampler, pre: dict, noise: torch.Tensor) -> torch.Tensor:
    x = noise
    with torch.inference_mode(), fast._compiling():
        for s in range(fast.steps):
            x = fast._step(
                x, 1.0 / fast.steps, pre["mods"][s], pre["final_mod"][s], pre["cross_a"], pre["cross_c"],
                pre["cross_b"][s], pre["cross_bias"][s],
            )  # fmt: skip
    return x


if __name__ == "__main__":
    main()
