"""Would int8 linears make the fast sampler faster? One Euler step of the DiT, bf16 against PT2E static int8.

    pip install torchao==0.18.0   # not a dependency of v2f: only this measurement needs it
    python scripts/measure_int8_linears.py [--preset paper] [--threads 2] [--calls 20] [--json]

Both variants are the fast sampler's compiled Euler step (`contact_policy.fast._EulerStep`, freezing,
cpp_wrapper, max-autotune with the C++ GEMM template) and share its fp32 per-chunk precompute:
  - bf16: the step as `FastSampler(dtype="bf16")` runs it;
  - int8: the fp32 step exported (torch.export), its linears quantised by torchao's PT2E flow with the x86
    inductor quantiser (static: per-tensor uint8 activations calibrated on sampling loops, per-channel
    int8 weights), lowered by inductor to oneDNN / AMX-INT8 kernels; the self-attention's inputs are cast to
    bf16 so both variants run the same fused SDPA kernel.
Each call is one chunk's precompute plus its Euler steps (the image encoder is left out: the same in both).
The calls alternate between the two variants in one process; `max_abs_diff` of each against the plain
eager fp32 sampler, on inputs the calibration did not see. Random weights, as in `v2f bench policy`.
(Dynamic int8, where the activation scales are computed at run time, crashed inside the autotuned
kernel with torchao 0.18 / torch 2.14, so only static is measured.)
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time

import torch
import torch.nn.functional as F

from cli.output import print_figures
from contact_policy.bench import randomize_zero_init
from contact_policy.config import preset as preset_config
from contact_policy.fast import FastSampler
from contact_policy.model import ForceFlow

INDUCTOR = dict(
    freezing=True,
    cpp_wrapper=True,
    max_autotune=True,
    max_autotune_gemm_backends="CPP,ATEN",
    autotune_num_choices_displayed=0,
    max_autotune_report_choices_stats=False,
)


def chunk_inputs(config, seed: int) -> tuple[torch.Tensor, ...]:
    generator = torch.Generator().manual_seed(seed)
    tokens = torch.randn(1, config.obs_horizon, 2 * config.image_embed_dim, generator=generator)
    state = torch.randn(1, config.obs_horizon, 7, generator=generator) * 0.5
    force = torch.randn(1, config.force_history, 6, generator=generator) * 0.5
    noise = torch.randn(1, config.action_horizon, config.action_dim, generator=generator)
    return tokens, state, force, noise


def run_chunk(sampler: FastSampler, step, inputs: tuple[torch.Tensor, ...]) -> torch.Tensor:
    """One chunk through the sampler's own precompute and Euler loop, with `step` as its Euler step."""
    sampler._step = step
    return sampler.sample(*inputs)


@contextlib.contextmanager
def sdpa_in_bf16():
    """Trace the attention with bf16 inputs, as the bf16 step runs it."""
    plain = F.scaled_dot_product_attention

    def bf16_attention(q, k, v):
        return plain(q.bfloat16(), k.bfloat16(), v.bfloat16()).float()

    F.scaled_dot_product_attention = bf16_attention
    try:
        yield
    finally:
        F.scaled_dot_product_attention = plain


def int8_step(sampler: FastSampler, config, calibration_chunks: int):
    try:
        import torchao.quantization.pt2e.quantizer.x86_inductor_quantizer as x86
        from torchao.quantization.pt2e.quantize_pt2e import convert_pt2e, prepare_pt2e
    except ImportError:
        sys.exit("this measurement needs torchao: pip install torchao==0.18.0")
    example = chunk_inputs(config, 0)
    pre = sampler._precompute(*example[:3])
    args = (
        example[3],
        1.0 / sampler.steps,
        pre["mods"][0],
        pre["final_mod"][0],
        pre["cross_a"],
        pre["cross_c"],
        pre["cross_b"][0],
        pre["cross_bias"][0],
    )
    with sdpa_in_bf16():
        exported = torch.export.export(sampler.step, args).module()
    quantizer = x86.X86InductorQuantizer().set_global(x86.get_default_x86_inductor_quantization_config())
    prepared = prepare_pt2e(exported, quantizer)
    for seed in range(calibration_chunks):
        run_chunk(sampler, prepared, chunk_inputs(config, 100 + seed))
    return convert_pt2e(prepared)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--steps", type=int, default=20, help="Euler steps per chunk")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--calls", type=int, default=20)
    parser.add_argument("--calibration-chunks", type=int, default=8)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    config, _ = preset_config(args.preset)
    model = ForceFlow(config).eval()
    randomize_zero_init(model, 0)
    reference = FastSampler(model, args.steps, dtype="fp32", compile=False)
    bf16 = FastSampler(model, args.steps, dtype="bf16", compile=False)
    fp32 = FastSampler(model, args.steps, dtype="fp32", compile=False)
    ms: dict[str, list[float]] = {"bf16": [], "int8": []}
    diff = {"bf16": 0.0, "int8": 0.0}
    with torch.no_grad(), torch._inductor.config.patch(**INDUCTOR):
        steps = {"bf16": (bf16, torch.compile(bf16.step, dynamic=False))}
        steps["int8"] = (fp32, torch.compile(int8_step(fp32, config, args.calibration_chunks), dynamic=False))
        start = time.perf_counter()
        for sampler, step in steps.values():  # compile
            run_chunk(sampler, step, chunk_inputs(config, 0))
        compile_s = time.perf_counter() - start
        for i in range(args.calls):
            inputs = chunk_inputs(config, 1000 + i)
            expected = run_chunk(reference, reference.step, inputs)
            for name in ("bf16", "int8") if i % 2 else ("int8", "bf16"):
                sampler, step = steps[name]
                begin = time.perf_counter()
                out = run_chunk(sampler, step, inputs)
                ms[name].append((time.perf_counter() - begin) * 1e3)
                diff[name] = max(diff[name], float((out - expected).abs().max()))
    result = {
        "preset": args.preset,
        "threads": args.threads,
        "euler_steps": args.steps,
        "calls": args.calls,
        "bf16_median_ms": round(statistics.median(ms["bf16"]), 2),
        "int8_median_ms": round(statistics.median(ms["int8"]), 2),
        "int8_over_bf16": round(statistics.median(ms["int8"]) / statistics.median(ms["bf16"]), 3),
        "bf16_max_abs_diff": diff["bf16"],
        "int8_max_abs_diff": diff["int8"],
        "compile_seconds": round(compile_s, 1),
    }
    print_figures(result, args.json)


if __name__ == "__main__":
    main()
