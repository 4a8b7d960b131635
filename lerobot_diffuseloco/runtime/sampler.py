"""The whole K-step sampling of a DiffuseLoco policy as one traceable module.

:class:`FastSampler` computes what ``DiffuseLocoModel.conditional_sample`` computes, with the
processors' min-max normalization on both ends, organized for batch-1 latency:

- the state / goal memory tokens, and every decoder layer's cross-attention keys and
  values over them, are computed **once per control step**; the diffusion-step token is a
  constant for each of the K steps, so its keys and values are precomputed constants;
- the K denoising steps are unrolled with the scheduler's coefficients as constants (no
  Python scheduler at run time), the noise is an input (reproducible results);
- only the first ``tokens`` action tokens are computed: with the causal self-attention and
  the memory mask, token j depends on tokens 0..j only, so leaving the later ones out
  changes nothing in those kept (exactly; tested).

It is the module ``diffuseloco export`` writes to ONNX and the ``torch_cached`` backend
runs. Inputs are raw (unnormalized) one-step-delayed histories, as the env gives them.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_diffuseloco.modeling_diffuseloco import DiffuseLocoModel

#: Feature keys of the normalization statistics.
STATE_KEY, GOAL_KEY, ACTION_KEY = "observation.state", "observation.environment_state", "action"


def min_max_span(lo: Tensor, hi: Tensor) -> Tensor:
    """``hi - lo`` with LeRobot's MIN_MAX guard (1e-8 where they are equal): x_n = 2 (x - lo) / span - 1."""
    span = hi - lo
    return torch.where(span == 0, torch.full_like(span, 1e-8), span)


def scheduler_coefficients(model: DiffuseLocoModel) -> list[dict[str, float | int]]:
    """Per denoising step, the constants of the scheduler update, in execution order.

    Each step maps the model output ``out`` and the sample ``x`` to
    ``x0 = clip(a_x * x + a_out * out)`` and ``x' = c_x0 * x0 + c_x * x + c_out * out + sigma * z``,
    ``z`` the step's noise (``sigma = 0`` where the scheduler adds none). The formulas are
    diffusers' ``DDPMScheduler.step`` ("fixed_small" variance) and ``DDIMScheduler.step``
    (eta = 0) written as coefficients; tests compare them with the schedulers themselves.
    """
    config = model.config
    sched = model.noise_scheduler
    if config.noise_scheduler == "ddpm" and sched.config.variance_type != "fixed_small":
        raise ValueError(f"the runtime implements DDPM's 'fixed_small' variance, not {sched.config.variance_type!r}")
    if sched.config.thresholding:
        raise ValueError("the runtime does not implement dynamic thresholding (the scheduler's `thresholding`)")
    sched.set_timesteps(config.num_inference_steps)
    ac = sched.alphas_cumprod.to(torch.float64)
    one = torch.tensor(1.0, dtype=torch.float64)
    ratio = config.num_train_timesteps // config.num_inference_steps
    steps = []
    for t in (int(k) for k in sched.timesteps):
        if config.noise_scheduler == "ddpm":
            prev = int(sched.previous_timestep(t))
            final = one
        else:
            prev = t - ratio
            final = one if sched.config.set_alpha_to_one else ac[0]
        ab_t = ac[t]
        ab_prev = ac[prev] if prev >= 0 else final
        if config.prediction_type == "epsilon":  # x0 = (x - sqrt(1 - ab_t) out) / sqrt(ab_t)
            a_x, a_out = 1.0 / ab_t.sqrt(), -(1.0 - ab_t).sqrt() / ab_t.sqrt()
        else:  # "sample": the output is x0
            a_x, a_out = torch.zeros((), dtype=torch.float64), one
        if config.noise_scheduler == "ddpm":
            alpha_t = ab_t / ab_prev
            beta_t = 1.0 - alpha_t
            c_x0 = ab_prev.sqrt() * beta_t / (1.0 - ab_t)
            c_x = alpha_t.sqrt() * (1.0 - ab_prev) / (1.0 - ab_t)
            c_out = torch.zeros((), dtype=torch.float64)
            variance = torch.clamp((1.0 - ab_prev) / (1.0 - ab_t) * beta_t, min=1e-20)
            sigma = variance.sqrt() if t > 0 else torch.zeros((), dtype=torch.float64)
        else:  # DDIM, eta = 0: x' = sqrt(ab_prev) x0 + sqrt(1 - ab_prev) eps, eps from the unclipped x0
            c_x0 = ab_prev.sqrt()
            if config.prediction_type == "epsilon":
                c_x, c_out = torch.zeros((), dtype=torch.float64), (1.0 - ab_prev).sqrt()
            else:  # eps = (x - sqrt(ab_t) out) / sqrt(1 - ab_t)
                s = (1.0 - ab_prev).sqrt() / (1.0 - ab_t).sqrt()
                c_x, c_out = s, -s * ab_t.sqrt()
            sigma = torch.zeros((), dtype=torch.float64)
        steps.append({"t": t, "a_x": float(a_x), "a_out": float(a_out), "c_x0": float(c_x0), "c_x": float(c_x),
                      "c_out": float(c_out), "sigma": float(sigma)})  # fmt: skip
    return steps


def noise_steps(model: DiffuseLocoModel) -> int:
    """How many noise tensors one sample draws: the initial sample plus one per step that
    adds noise (DDPM: K, DDIM: 1, "bc": 0)."""
    if model.config.objective == "bc":
        return 0
    return 1 + sum(1 for s in scheduler_coefficients(model) if s["sigma"] > 0)


def sample_noise(n: int, batch: int, horizon: int, action_dim: int, tokens: int | None = None,
                 generator: torch.Generator | None = None) -> Tensor:  # fmt: skip
    """``n`` noise draws ``(n, B, tokens, D_a)``, each drawn over the full horizon (as the
    policy draws it) and then cut to the first ``tokens``."""
    tokens = tokens or horizon
    if n == 0:
        return torch.zeros((0, batch, tokens, action_dim))
    return torch.stack([torch.randn((batch, horizon, action_dim), generator=generator) for _ in range(n)])[
        :, :, :tokens
    ]


def draw_noise(model: DiffuseLocoModel, batch: int, tokens: int | None = None,
               generator: torch.Generator | None = None) -> Tensor:  # fmt: skip
    """The noise ``(noise_steps, B, tokens, D_a)`` of one sample, drawn in the order and
    shapes ``conditional_sample`` draws it (with a generator seeded alike, the same values)."""
    config = model.config
    return sample_noise(noise_steps(model), batch, config.horizon, config.action_feature.shape[0], tokens, generator)


class FastSampler(nn.Module):
    """``(state (B, h, D_s), goal (B, h, D_g), noise (N, B, n, D_a)) -> actions (B, n - j0, D_a)``.

    Raw inputs and outputs (normalization inside, with ``stats``: ``{key: {"min", "max"}}``
    for ``observation.state``, ``observation.environment_state`` and ``action``; ``None``
    for none). ``actions`` are the plan a_t .. a_{t+n-j0-1} (``j0`` the index of a_t
    among the tokens); ``n = tokens`` (default all ``config.horizon``); ``N`` is
    :func:`noise_steps`.

    The computation is the model's, rearranged for few, large operations at batch 1 (the
    graph ONNX Runtime runs is mostly per-operation overhead otherwise): activations are
    2-D ``(B * n, d)`` so every linear layer is one GEMM with its bias; attention weights
    are pre-split, with the 1 / sqrt(d_h) scale folded into the query projection; the
    keys of every layer are kept transposed; the K step tokens' keys and values are extra
    memory columns (constants) that a per-step mask selects, so the per-step memory needs
    no concatenation. The weights are copied from ``model`` when the sampler is built.
    """

    def __init__(self, model: DiffuseLocoModel, stats: dict | None = None, tokens: int | None = None) -> None:
        super().__init__()
        config = model.config
        self.config = config
        tr = model.transformer
        j0 = config.first_executed_token
        self.tokens = config.horizon if tokens is None else int(tokens)
        if not j0 < self.tokens <= config.horizon:
            raise ValueError(
                f"tokens must be in [{j0 + 1}, {config.horizon}] (a_t is token {j0} of {config.horizon}), "
                f"got {self.tokens}"
            )
        self.first = j0
        self.steps = [] if config.objective == "bc" else scheduler_coefficients(model)
        self.n_noise = 1 + sum(1 for st in self.steps if st["sigma"] > 0) if self.steps else 0  # noise_steps
        d, self.heads = config.d_model, config.n_heads
        self.head_dim = dh = d // self.heads
        self.d = d
        n, scale = self.tokens, 1.0 / math.sqrt(dh)
        n_steps = max(len(self.steps), 1)
        self.n_layers = len(tr.decoder.layers)
        self.encoder = tr  # its state / goal encoders and memory positions (encode_conditions)
        neg = torch.finfo(torch.float32).min

        def const(name: str, value: Tensor) -> None:
            self.register_buffer(name, value.detach().clone().float().contiguous())

        with torch.no_grad():
            const("self_mask", torch.zeros(n, n).masked_fill(tr.self_attn_mask[:n, :n], neg))
            # Cross-attention columns: [step token of step 0 .. K-1, state / goal tokens].
            cond_mask = tr.memory_mask[:n, 1:]  # (n, S-1)
            masks = []
            for i in range(n_steps):
                time_cols = torch.ones(n, n_steps, dtype=torch.bool)
                time_cols[:, i] = tr.memory_mask[:n, 0]
                masks.append(torch.zeros(n, n_steps + cond_mask.shape[1]).masked_fill(
                    torch.cat([time_cols, cond_mask], dim=1), neg))  # fmt: skip
            const("cross_mask", torch.stack(masks))  # (K, n, K + S - 1)
            ks = torch.tensor([st["t"] for st in self.steps] or [0])
            time_tokens = tr.time_embedding(ks) + tr.memory_pos[0, :1]  # (K, d)
            const("action_in_w", tr.action_in.weight.T)  # (D_a, d)
            const("action_bias", tr.action_pos[0, :n] + tr.action_in.bias)  # (n, d)
            const("head_w", tr.head.weight.T)
            const("head_b", tr.head.bias)
            const("final_ln_w", tr.final_norm.weight)
            const("final_ln_b", tr.final_norm.bias)
            self.ln_eps = tr.final_norm.eps
            for i, layer in enumerate(tr.decoder.layers):
                sa, ca = layer.self_attn, layer.multihead_attn
                w, b = sa.in_proj_weight.clone(), sa.in_proj_bias.clone()
                w[:d] *= scale
                b[:d] *= scale
                const(f"l{i}_sa_w", w.T)  # (d, 3d): q (scaled), k, v
                const(f"l{i}_sa_b", b)
                const(f"l{i}_sa_out_w", sa.out_proj.weight.T)
                const(f"l{i}_sa_out_b", sa.out_proj.bias)
                const(f"l{i}_ca_q_w", ca.in_proj_weight[:d].T * scale)
                const(f"l{i}_ca_q_b", ca.in_proj_bias[:d] * scale)
                const(f"l{i}_ca_kv_w", ca.in_proj_weight[d:].T)  # (d, 2d)
                const(f"l{i}_ca_kv_b", ca.in_proj_bias[d:])
                kv = F.linear(time_tokens, ca.in_proj_weight[d:], ca.in_proj_bias[d:])  # (K, 2d)
                const(f"l{i}_time_k", kv[:, :d].reshape(n_steps, self.heads, dh).permute(1, 2, 0))  # (H, dh, K)
                const(f"l{i}_time_v", kv[:, d:].reshape(n_steps, self.heads, dh).transpose(0, 1))  # (H, K, dh)
                const(f"l{i}_ca_out_w", ca.out_proj.weight.T)
                const(f"l{i}_ca_out_b", ca.out_proj.bias)
                const(f"l{i}_ff1_w", layer.linear1.weight.T)
                const(f"l{i}_ff1_b", layer.linear1.bias)
                const(f"l{i}_ff2_w", layer.linear2.weight.T)
                const(f"l{i}_ff2_b", layer.linear2.bias)
                for j in (1, 2, 3):
                    norm = getattr(layer, f"norm{j}")
                    const(f"l{i}_ln{j}_w", norm.weight)
                    const(f"l{i}_ln{j}_b", norm.bias)
        for name, key in (("state", STATE_KEY), ("goal", GOAL_KEY), ("action", ACTION_KEY)):
            lo, span = self._range(stats, key, name)
            self.register_buffer(f"{name}_min", lo, False)
            self.register_buffer(f"{name}_range", span, False)
        self.requires_grad_(False)

    def _range(self, stats: dict | None, key: str, name: str) -> tuple[Tensor, Tensor]:
        feature = {"state": self.config.robot_state_feature, "goal": self.config.env_state_feature,
                   "action": self.config.action_feature}[name]  # fmt: skip
        dim = feature.shape[0]
        if stats is None:  # identity: 2 (x + 1) / 2 - 1
            return -torch.ones(dim), 2 * torch.ones(dim)
        if key not in stats or "min" not in stats[key] or "max" not in stats[key]:
            raise ValueError(f"normalization stats need 'min' and 'max' of {key!r}, got {sorted(stats.get(key, {}))}")
        lo = torch.as_tensor(stats[key]["min"], dtype=torch.float32).reshape(-1)
        hi = torch.as_tensor(stats[key]["max"], dtype=torch.float32).reshape(-1)
        if lo.shape != (dim,) or hi.shape != (dim,):
            raise ValueError(f"stats of {key!r} have {lo.numel()} values, the policy's feature has {dim}")
        return lo, min_max_span(lo, hi)

    def _c(self, name: str) -> Tensor:
        return getattr(self, name)

    def _ln(self, x: Tensor, prefix: str) -> Tensor:
        return F.layer_norm(x, (self.d,), self._c(prefix + "_w"), self._c(prefix + "_b"), self.ln_eps)

    def _merge(self, x: Tensor, b: int) -> Tensor:  # (B, H, n, dh) -> (B n, d)
        return x.transpose(1, 2).reshape(b * self.tokens, self.d)

    def memory(self, state: Tensor, goal: Tensor) -> list[tuple[Tensor, Tensor]]:
        """Per layer, the cross-attention keys (B, H, dh, K + S - 1), transposed, and values
        (B, H, K + S - 1, dh): the K step tokens' then the normalized state / goal tokens'."""
        s = 2.0 * (state - self.state_min) / self.state_range - 1.0
        g = 2.0 * (goal - self.goal_min) / self.goal_range - 1.0
        cond = self.encoder.encode_conditions(s, g)  # (B, S-1, d)
        b, m = cond.shape[0], cond.shape[1]
        out = []
        for i in range(self.n_layers):
            kv = cond.reshape(b * m, self.d) @ self._c(f"l{i}_ca_kv_w") + self._c(f"l{i}_ca_kv_b")
            kv = kv.reshape(b, m, 2 * self.heads, self.head_dim).transpose(1, 2)  # (B, 2H, S-1, dh)
            k, v = kv.split(self.heads, dim=1)
            tk = self._c(f"l{i}_time_k").expand(b, -1, -1, -1)
            tv = self._c(f"l{i}_time_v").expand(b, -1, -1, -1)
            out.append((torch.cat([tk, k.transpose(2, 3)], dim=3), torch.cat([tv, v], dim=2)))
        return out

    def denoise(self, sample: Tensor, step: int, memory: list[tuple[Tensor, Tensor]], bias: Tensor) -> Tensor:
        """The network output (B n, D_a) for ``sample`` (B n, D_a) at denoising step index ``step``;
        ``bias`` is the action embedding's bias and positions tiled over the batch (B n, d)."""
        b = sample.shape[0] // self.tokens
        h, dh, n = self.heads, self.head_dim, self.tokens
        x = torch.addmm(bias, sample, self.action_in_w)  # (B n, d)
        for i in range(self.n_layers):
            qkv = torch.addmm(self._c(f"l{i}_sa_b"), self._ln(x, f"l{i}_ln1"), self._c(f"l{i}_sa_w"))
            q, k, v = qkv.reshape(b, n, 3 * h, dh).transpose(1, 2).split(h, dim=1)  # (B, H, n, dh) each
            w = torch.softmax(q @ k.transpose(2, 3) + self.self_mask, dim=-1)
            x = x + torch.addmm(self._c(f"l{i}_sa_out_b"), self._merge(w @ v, b), self._c(f"l{i}_sa_out_w"))
            q = torch.addmm(self._c(f"l{i}_ca_q_b"), self._ln(x, f"l{i}_ln2"), self._c(f"l{i}_ca_q_w"))
            mk, mv = memory[i]
            w = torch.softmax(q.reshape(b, n, h, dh).transpose(1, 2) @ mk + self.cross_mask[step], dim=-1)
            x = x + torch.addmm(self._c(f"l{i}_ca_out_b"), self._merge(w @ mv, b), self._c(f"l{i}_ca_out_w"))
            y = F.gelu(torch.addmm(self._c(f"l{i}_ff1_b"), self._ln(x, f"l{i}_ln3"), self._c(f"l{i}_ff1_w")))
            x = x + torch.addmm(self._c(f"l{i}_ff2_b"), y, self._c(f"l{i}_ff2_w"))
        x = F.layer_norm(x, (self.d,), self.final_ln_w, self.final_ln_b, self.ln_eps)
        return torch.addmm(self.head_b, x, self.head_w)

    def forward(self, state: Tensor, goal: Tensor, noise: Tensor | None = None) -> Tensor:
        b, n, a = state.shape[0], self.tokens, self.config.action_feature.shape[0]
        memory = self.memory(state, goal)
        bias = self.action_bias.repeat(b, 1)  # (B n, d)
        if not self.steps:  # "bc": one pass from zero actions at step 0
            sample = self.denoise(state.new_zeros(b * n, a), 0, memory, bias)
        else:
            sample, z = noise[0].reshape(b * n, a), 1
            clip = self.config.clip_sample_range if self.config.clip_sample else None
            for i, s in enumerate(self.steps):
                out = self.denoise(sample, i, memory, bias)
                x0 = s["a_x"] * sample + s["a_out"] * out if s["a_x"] else s["a_out"] * out
                if clip is not None:
                    x0 = x0.clamp(-clip, clip)
                new = s["c_x0"] * x0
                if s["c_x"]:
                    new = new + s["c_x"] * sample
                if s["c_out"]:
                    new = new + s["c_out"] * out
                if s["sigma"] > 0:
                    new, z = new + s["sigma"] * noise[z].reshape(b * n, a), z + 1
                sample = new
        plan = sample.reshape(b, n, a)[:, self.first :]
        return (plan + 1.0) * 0.5 * self.action_range + self.action_min
