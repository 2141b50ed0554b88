"""Chunk samplers: the plain one (eager, the network as trained) and the fast one (what the policy runs by default).

The fast sampler does per chunk, once, everything that does not depend on the flow time:
  - the vector condition and, since the Euler times are known in advance (1, 1 - 1/n, ...), every step's
    AdaLN modulation of every block (one matrix product for all steps and blocks);
  - the cross-attention keys and values of the visual tokens, folded further: with To visual tokens,
    softmax(LN(h) W_Q K^T) V W_O becomes softmax(LN(h) A + c) B with A = W_Q^T K^T / sqrt(d) (d x heads*To)
    and B = V W_O per head (heads*To x d), the LayerNorm affine folded into A and c and the branch gate
    folded into B. Two (64 x 384) x (384 x 384) products per block become two of width heads*To.
Then each Euler step runs one compiled graph (torch.compile with weight freezing, so the linears'
weights are prepacked, and max-autotune picking per linear between oneDNN and Inductor's C++ AMX GEMM
template) with the matrix products in bf16, the self-attention in the fused SDPA kernel (which
accumulates in fp32), and the residual stream, LayerNorms, cross-attention softmax and the Euler update
in fp32. BatchNorm is folded into the convolutions.
"""

from __future__ import annotations

import contextlib
import copy
import itertools
import math
import types
import warnings

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.nn.utils.fusion import fuse_conv_bn_eval

from contact_policy import flow
from contact_policy.dit import DiT1D
from contact_policy.images import visible_views
from contact_policy.model import Condition, ForceFlow
from contact_policy.normalizer import images_to_unit_range

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


class PlainSampler:
    """The straightforward path: eager fp32 network, every Euler step recomputes everything."""

    def __init__(self, model: ForceFlow, steps: int) -> None:
        self.model = model.eval()
        self.steps = steps

    @torch.inference_mode()
    def encode_images(self, images: torch.Tensor) -> torch.Tensor:
        """(N, 2, 3, h, w) uint8 -> (N, sequence_dim) visual tokens."""
        visible = visible_views(images[:, None], self.model.config.use_fixed_view)
        return self.model.images(images_to_unit_range(visible))[:, 0]

    def sample(
        self,
        tokens: torch.Tensor,
        state: torch.Tensor,
        force: torch.Tensor,
        noise: torch.Tensor,
        guide: flow.Guide | None = None,
    ) -> torch.Tensor:
        """Visual tokens (B, To, S), normalised state (B, To, 7) and force history (B, H, 6) -> actions (B, Ha, A).

        With a `guide`, the chunk is inpainted towards it (real-time chunking), through the network's gradient.
        """
        if guide is None:
            with torch.inference_mode():
                vector = self.model.vector(state, force if self.model.config.use_force else None)
                condition = Condition(vector, tokens)
                return flow.euler_sample(lambda x, k: self.model.velocity(x, k, condition), noise, self.steps)
        with torch.inference_mode(False), torch.no_grad():
            tokens, state, force, noise = (t.clone() for t in (tokens, state, force, noise))  # autograd-able copies
            vector = self.model.vector(state, force if self.model.config.use_force else None)
            condition = Condition(vector, tokens)
            target, weights = guide.target.clone(), guide.weights.clone()
            return flow.guided_euler_sample(
                lambda x, k: self.model.velocity(x, k, condition),
                noise,
                self.steps,
                target,
                weights,
                guide.max_guidance,
                guide.jacobian,
            )


def fold_batchnorm(module: nn.Module) -> nn.Module:
    """Fold every eval-mode BatchNorm2d registered right after a Conv2d into that conv (in place).

    Registration order is forward order in torchvision's ResNet (conv1, bn1, relu, conv2, bn2, downsample
    = [conv, bn]), the only encoder here that has BatchNorm.
    """
    for child in module.children():
        fold_batchnorm(child)
    for (conv_name, conv), (bn_name, bn) in itertools.pairwise(list(module.named_children())):
        if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
            setattr(module, conv_name, fuse_conv_bn_eval(conv.eval(), bn.eval()))
            setattr(module, bn_name, nn.Identity())
    return module


_instances = itertools.count()


def _private_method(method):
    """The bound method with a function of its own code object.

    Dynamo keeps compiled graphs per code object and, with frozen weights, a graph is valid only for the
    instance it was traced on; every instance of a class shares its methods' code, so two samplers
    in one process (two checkpoints, say) would otherwise run the first one's weights.
    """
    function = method.__func__
    code = function.__code__.replace(co_name=f"{function.__name__}_{next(_instances)}")
    private = types.FunctionType(code, function.__globals__, code.co_name, function.__defaults__, function.__closure__)
    return types.MethodType(private, method.__self__)


class CompiledOrEager:
    """Calls the compiled function; if the backend cannot compile (no C++ compiler, say), warns and stays eager.
    `user` names what then runs eager, in the warning."""

    def __init__(self, compiled, eager, user: str = "the fast sampler") -> None:
        self.compiled, self.eager, self.user = compiled, eager, user

    def __call__(self, *args):
        if self.compiled is not None:
            try:
                return self.compiled(*args)
            except torch._dynamo.exc.BackendCompilerFailed as error:
                warnings.warn(f"torch.compile failed ({error}); {self.user} runs eager", stacklevel=2)
                self.compiled = None
        return self.eager(*args)


class _EulerStep(nn.Module):
    """One Euler step of the DiT given the chunk's precomputed per-step tensors; holds the time-dependent weights."""

    def __init__(self, dit: DiT1D, dtype: torch.dtype) -> None:
        super().__init__()
        self.dtype = dtype
        self.heads = dit.blocks[0].attn.heads
        self.x_proj = copy.deepcopy(dit.x_proj).to(dtype)
        self.register_buffer("positions", dit.positions.clone())
        self.qkv = nn.ModuleList(copy.deepcopy(b.attn.qkv).to(dtype) for b in dit.blocks)
        self.proj = nn.ModuleList(copy.deepcopy(b.attn.proj).to(dtype) for b in dit.blocks)
        self.fc1 = nn.ModuleList(copy.deepcopy(b.mlp[0]).to(dtype) for b in dit.blocks)
        self.fc2 = nn.ModuleList(copy.deepcopy(b.mlp[2]).to(dtype) for b in dit.blocks)
        self.head1 = copy.deepcopy(dit.final.head[0]).to(dtype)
        self.head2 = copy.deepcopy(dit.final.head[2]).to(dtype)

    def forward(
        self,
        x: torch.Tensor,  # (B, Ha, A) fp32, the current a^k
        dk: float,
        mods: torch.Tensor,  # (depth, 6, B, 1, d): shift1, scale1, gate1, shift3, scale3, gate3
        final_mod: torch.Tensor,  # (2, B, 1, d): shift, scale
        cross_a: torch.Tensor,  # (depth, B, d, heads*To)
        cross_c: torch.Tensor,  # (depth, B, 1, heads*To)
        cross_b: torch.Tensor,  # (depth, B, heads*To, d), gate folded in
        cross_bias: torch.Tensor,  # (depth, B, 1, d), gate folded in
    ) -> torch.Tensor:
        dt = self.dtype
        b, n, _ = x.shape
        h = self.x_proj(x.to(dt)).float() + self.positions
        d = h.shape[-1]
        to = cross_a.shape[-1] // self.heads
        for i in range(len(self.qkv)):
            shift1, scale1, gate1, shift3, scale3, gate3 = mods[i]
            a = F.layer_norm(h, (d,), eps=1e-6) * (1 + scale1) + shift1
            q, k, v = self.qkv[i](a.to(dt)).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
            # The fused kernel: written out, the two 64 x 64 bf16 products are extern calls with a fixed
            # cost each plus copies to make q, k, v contiguous; the fused SDPA kernel is faster (docs/results.md).
            y = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, n, d)
            h = h + gate1 * self.proj[i](y).float()
            z = F.layer_norm(h, (d,), eps=1e-6)
            scores = (z @ cross_a[i] + cross_c[i]).view(b, n, self.heads, to).softmax(-1).view(b, n, -1)
            h = h + scores @ cross_b[i] + cross_bias[i]
            a = F.layer_norm(h, (d,), eps=1e-6) * (1 + scale3) + shift3
            h = h + gate3 * self.fc2[i](F.silu(self.fc1[i](a.to(dt)))).float()
        shift, scale = final_mod
        a = F.layer_norm(h, (d,), eps=1e-6) * (1 + scale) + shift
        velocity = self.head2(F.silu(self.head1(a.to(dt)))).float()
        return x - dk * velocity


class FastSampler:
    """Same velocity field and Euler scheme as `PlainSampler`, restructured for batch-1 latency (see module doc)."""

    def __init__(self, model: ForceFlow, steps: int, dtype: str = "bf16", compile: bool = True) -> None:
        if dtype not in DTYPES:
            raise ValueError(f"dtype {dtype!r} is not one of {sorted(DTYPES)}")
        model = copy.deepcopy(model).eval()
        self.config = model.config
        self.steps = steps
        self.dtype = DTYPES[dtype]
        device = next(model.parameters()).device
        self.encoder = fold_batchnorm(model.images).to(self.dtype).to(memory_format=torch.channels_last)
        self.vector = model.vector
        dit = model.dit
        self.dit = dit
        self.step = _EulerStep(dit, self.dtype).to(device).eval().requires_grad_(False)
        # Every block's modulation linear as one (depth * 7d) x d matrix, plus the final layer's.
        # In the sampler's dtype: at 20 rows (one per Euler time) the product is bound by reading this
        # depth * 7d x d weight, which bf16 halves.
        self.mod_weight = torch.cat([blk.modulation[1].weight for blk in dit.blocks]).detach().to(self.dtype)
        self.mod_bias = torch.cat([blk.modulation[1].bias for blk in dit.blocks]).detach()
        # The cross-attention weights of all blocks, stacked for the per-chunk fold.
        heads, d = self.config.heads, self.config.d_model
        crosses = [blk.cross for blk in dit.blocks]
        self.kv_weight = torch.stack([ca.kv.weight for ca in crosses]).detach()  # (L, 2d, S)
        self.kv_bias = torch.stack([ca.kv.bias for ca in crosses]).detach()
        self.q_weight = torch.stack([ca.q.weight for ca in crosses]).detach().view(-1, heads, d // heads, d)
        self.q_bias = torch.stack([ca.q.bias for ca in crosses]).detach().view(-1, heads, d // heads)
        self.out_weight = torch.stack([ca.proj.weight for ca in crosses]).detach().view(-1, d, heads, d // heads)
        self.out_bias = torch.stack([ca.proj.bias for ca in crosses]).detach()
        self.norm_gamma = torch.stack([blk.norm2.weight for blk in dit.blocks]).detach()
        self.norm_beta = torch.stack([blk.norm2.bias for blk in dit.blocks]).detach()
        self.times = flow.euler_times(steps).to(device)
        self._encode = self._encode_eager
        self._step = self.step
        self._cpu = False
        if compile:
            self._compile(device)

    def _compile(self, device: torch.device) -> None:
        # The weights of this private copy never change, so dynamo need not guard on the modules' state:
        # that guard check alone was a measurable share of a call, at 20 calls a chunk (docs/results.md).
        # Each sampler compiles its own copy of the code (see `_private_method`), so no other sampler can
        # hit its frozen graphs.
        options = {"guard_filter_fn": torch.compiler.skip_guard_on_all_nn_modules_unsafe}
        self._cpu = device.type == "cpu"
        step = torch.compile(_private_method(self.step.forward), dynamic=False, options=options)
        encode = torch.compile(_private_method(self._encode_eager), dynamic=False, options=options)
        self._step = CompiledOrEager(step, self.step)
        self._encode = CompiledOrEager(encode, self._encode_eager)

    def _compiling(self):
        """Inductor reads its config when it compiles, which happens lazily at a call: patch it around every call.

        `freezing` treats the weights as constants, so they are prepacked (AMX bf16 on this CPU) and
        constant subexpressions fold; `cpp_wrapper` drives the kernels of a graph from C++ instead of Python
        (measured faster, docs/results.md); `max_autotune` with the C++ GEMM template times each linear
        against oneDNN once at compile time and keeps the faster, mostly the template's AMX micro-kernels
        with the bias and activation fused in (faster sampling at 64 rows on 2 threads, for a longer
        compile; docs/results.md). All are global settings, patched only for our calls.
        """
        if not self._cpu:
            return contextlib.nullcontext()
        return torch._inductor.config.patch(
            freezing=True,
            cpp_wrapper=True,
            max_autotune=True,
            max_autotune_gemm_backends="CPP,ATEN",
            autotune_num_choices_displayed=0,  # no timing tables on stderr
            max_autotune_report_choices_stats=False,
        )

    def _encode_eager(self, images: torch.Tensor) -> torch.Tensor:
        """(N, 2, 3, h, w) uint8 -> (N, sequence_dim) fp32."""
        n = images.shape[0]
        views = self.encoder.views
        images = visible_views(images, self.config.use_fixed_view)

        def unit(x: torch.Tensor) -> torch.Tensor:
            return (x.to(self.dtype) * (2.0 / 255.0) - 1.0).contiguous(memory_format=torch.channels_last)

        if len(views) == 1:
            return views[0](unit(images.flatten(0, 1))).float().view(n, -1)
        return torch.cat([enc(unit(images[:, v])).float() for v, enc in enumerate(views)], dim=-1)

    @torch.inference_mode()
    def encode_images(self, images: torch.Tensor) -> torch.Tensor:
        """(N, 2, 3, h, w) uint8 -> (N, sequence_dim) visual tokens (fp32)."""
        with self._compiling():
            return self._encode(images)

    @torch.inference_mode()
    def precompute(self, tokens: torch.Tensor, state: torch.Tensor, force: torch.Tensor) -> dict[str, torch.Tensor]:
        """Everything of a chunk that does not depend on a^k: per-step modulations and the folded cross-attention."""
        return self._precompute(tokens, state, force)

    def _precompute(self, tokens: torch.Tensor, state: torch.Tensor, force: torch.Tensor) -> dict[str, torch.Tensor]:
        dit = self.dit
        c = self.config
        vector = self.vector(state.float(), force.float() if c.use_force else None)  # (B, Dv)
        emb = dit.cond_embed(dit.time_embed(self.times)[:, None, :] + vector[None])  # (S, B, d)
        act = F.silu(emb)
        steps, b, d = emb.shape
        mods = (F.linear(act.to(self.dtype), self.mod_weight).float() + self.mod_bias).view(steps, b, c.depth, 7, d)
        # Order (shift1, scale1, gate1, gate2, shift3, scale3, gate3); gate2 goes into the cross-attention.
        gate2 = mods[:, :, :, 3]
        mods = mods[:, :, :, [0, 1, 2, 4, 5, 6]].permute(0, 2, 3, 1, 4)[:, :, :, :, None]  # (S, depth, 6, B, 1, d)
        final_mod = dit.final.modulation[1](act).view(steps, b, 2, d).permute(0, 2, 1, 3)[:, :, :, None]
        heads, dh = c.heads, d // c.heads
        cond = tokens.float() + dit.sequence_positions  # (B, To, S)
        to = cond.shape[1]
        # All blocks at once (l: block, j: visual token, h: head, e: within a head).
        kv = torch.einsum("bjs,lks->lbjk", cond, self.kv_weight) + self.kv_bias[:, None, None]
        key, value = kv.view(c.depth, b, to, 2, heads, dh).unbind(3)  # (L, B, To, H, dh)
        a = torch.einsum("lhed,lbjhe->lbdhj", self.q_weight, key) / math.sqrt(dh)  # (L, B, d, H, To)
        cq = torch.einsum("lhe,lbjhe->lbhj", self.q_bias, key) / math.sqrt(dh)
        cross_c = (torch.einsum("ld,lbdhj->lbhj", self.norm_beta, a) + cq).reshape(c.depth, b, 1, heads * to)
        cross_a = (self.norm_gamma[:, None, :, None, None] * a).reshape(c.depth, b, d, heads * to)
        vo = torch.einsum("lbjhe,lohe->lbhjo", value, self.out_weight).reshape(c.depth, b, heads * to, d)
        gate2 = gate2.permute(0, 2, 1, 3)  # (S, L, B, d)
        tensors = {
            "mods": mods,
            "final_mod": final_mod,
            "cross_a": cross_a,  # (L, B, d, H*To), the same for every step
            "cross_c": cross_c,  # (L, B, 1, H*To)
            "cross_b": vo[None] * gate2[:, :, :, None, :],  # (S, L, B, H*To, d), the gate folded in
            "cross_bias": (self.out_bias[None, :, None, :] * gate2)[:, :, :, None, :],  # (S, L, B, 1, d)
        }
        # Contiguous per-step slices: the compiled step would otherwise copy strided inputs at every call.
        return {name: t.to(torch.float32).contiguous() for name, t in tensors.items()}

    def sample(
        self,
        tokens: torch.Tensor,
        state: torch.Tensor,
        force: torch.Tensor,
        noise: torch.Tensor,
        guide: flow.Guide | None = None,
    ) -> torch.Tensor:
        """As `PlainSampler.sample`. A guided chunk runs the eager step under autograd (the compiled graphs are
        frozen for inference), so it costs a backward pass per Euler step."""
        if guide is not None:
            return self._sample_guided(tokens, state, force, noise, guide)
        with torch.inference_mode():
            return self._sample(tokens, state, force, noise)

    def _sample_guided(
        self, tokens: torch.Tensor, state: torch.Tensor, force: torch.Tensor, noise: torch.Tensor, guide: flow.Guide
    ) -> torch.Tensor:
        if not guide.jacobian:  # no gradient needed: the compiled steps, at the cost of plain sampling
            with torch.inference_mode(), self._compiling():
                velocity = self._velocity(self._precompute(tokens, state, force), self._step)
                return flow.guided_euler_sample(
                    velocity, noise.float(), self.steps, guide.target, guide.weights, guide.max_guidance, False
                )
        with torch.inference_mode(False), torch.no_grad():
            tokens, state, force, noise = (t.clone() for t in (tokens, state, force, noise))  # autograd-able copies
            velocity = self._velocity(self._precompute(tokens, state, force), self.step)
            target, weights = guide.target.clone(), guide.weights.clone()
            return flow.guided_euler_sample(velocity, noise.float(), self.steps, target, weights, guide.max_guidance)

    def _velocity(self, pre: dict[str, torch.Tensor], step) -> flow.VelocityField:
        """The field at the Euler times, read off one Euler step of `step` (the eager module or its compiled
        graph) with the chunk's precomputed tensors."""
        index = {k: s for s, k in enumerate(self.times.tolist())}
        dk = 1.0 / self.steps

        def velocity(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
            s = index[float(k[0])]
            args = (pre["mods"][s], pre["final_mod"][s], pre["cross_a"], pre["cross_c"], pre["cross_b"][s])
            return (x - step(x, dk, *args, pre["cross_bias"][s])) / dk

        return velocity

    def _sample(
        self, tokens: torch.Tensor, state: torch.Tensor, force: torch.Tensor, noise: torch.Tensor
    ) -> torch.Tensor:
        pre = self._precompute(tokens, state, force)
        x = noise.float()
        dk = 1.0 / self.steps
        with self._compiling():
            for s in range(self.steps):
                x = self._step(
                    x,
                    dk,
                    pre["mods"][s],
                    pre["final_mod"][s],
                    pre["cross_a"],
                    pre["cross_c"],
                    pre["cross_b"][s],
                    pre["cross_bias"][s],
                )
        return x
