"""``diffuseloco export``: a DiffuseLoco checkpoint to one ONNX graph of its whole K-step sample.

The graph is :class:`~lerobot_diffuseloco.runtime.sampler.FastSampler` traced once:
raw histories and the noise in, the raw (unnormalized) plan out, normalization, the memory
and cross-attention caching and the K unrolled scheduler steps inside. Inputs and output:

- ``state`` (B, h, D_s) and ``goal`` (B, h, D_g): frames t-h .. t-1 (one-step-delayed);
- ``noise`` (N, B, n, D_a): the initial sample and the noise of each DDPM step
  (N = K for DDPM, 1 for DDIM; a diffusion policy only);
- ``actions`` (B, n - j0, D_a): the plan a_t, a_t+1, .. (n computed tokens, a_t is token j0).

The batch is a dynamic axis. What a runtime needs to drive the graph (history length,
tokens, noise shape, feature names, the checkpoint it came from) is in the model's
``metadata_props`` (:func:`read_metadata`). Every export is checked against the
checkpoint's PyTorch policy on the same inputs and noise before the file is published.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from lerobot_diffuseloco.runtime.sampler import (
    ACTION_KEY,
    GOAL_KEY,
    STATE_KEY,
    FastSampler,
    draw_noise,
    min_max_span,
)

#: Largest difference allowed between the graph's actions and PyTorch's on export.
EXPORT_TOLERANCE = 1e-4
OPSET = 18
PRECISIONS = ("fp32", "int8")
GRAPHS = ("fused", "traced")
METADATA_KEY = "diffuseloco"


@dataclass
class LoadedPolicy:
    """A checkpoint's acting model and its normalization statistics."""

    policy: object  # DiffuseLocoPolicy
    stats: dict[str, dict[str, torch.Tensor]]
    path: str

    @property
    def model(self):  # the weights that act (EMA when the checkpoint has them)
        return self.policy.acting_model

    @property
    def config(self):
        return self.policy.config


def load_checkpoint(path: str | Path) -> LoadedPolicy:
    """The DiffuseLoco policy in a ``pretrained_model`` folder, and its preprocessor's min / max stats."""
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.processor import NormalizerProcessorStep

    import lerobot_diffuseloco.configuration_diffuseloco  # noqa: F401  (registers the type)
    from lerobot_diffuseloco.checkpoint_policy import is_checkpoint
    from lerobot_diffuseloco.modeling_diffuseloco import DiffuseLocoPolicy

    path = Path(path)
    if not is_checkpoint(path):
        raise ValueError(
            f"{str(path)!r} is not a DiffuseLoco checkpoint folder (config.json of type diffuseloco); give a "
            "lerobot-train run's checkpoints/<step>/pretrained_model folder"
        )
    policy = DiffuseLocoPolicy.from_pretrained(str(path))
    modes = {k: str(getattr(v, "value", v)) for k, v in policy.config.normalization_mapping.items()}
    if any(m != "MIN_MAX" for m in modes.values()):
        raise ValueError(f"the runtime implements MIN_MAX normalization only; {str(path)!r} uses {modes}")
    policy.config.device = "cpu"
    policy.to("cpu").eval()
    pre, _ = make_pre_post_processors(
        policy.config, pretrained_path=str(path), preprocessor_overrides={"device_processor": {"device": "cpu"}}
    )
    norm = [s for s in pre.steps if isinstance(s, NormalizerProcessorStep)]
    if not norm or not norm[0].stats:
        raise ValueError(f"the checkpoint {str(path)!r} has no normalization statistics in its preprocessor")
    stats = {k: {"min": torch.as_tensor(v["min"]), "max": torch.as_tensor(v["max"])}
             for k, v in norm[0].stats.items() if k in (STATE_KEY, GOAL_KEY, ACTION_KEY)}  # fmt: skip
    return LoadedPolicy(policy=policy, stats=stats, path=str(path))


def _span(stats: dict, key: str) -> tuple[torch.Tensor, torch.Tensor]:
    lo, hi = stats[key]["min"].float(), stats[key]["max"].float()
    return lo, min_max_span(lo, hi)


def reference_plan(loaded: LoadedPolicy, state: torch.Tensor, goal: torch.Tensor,
                   generator: torch.Generator | int) -> torch.Tensor:  # fmt: skip
    """The plan (B, T - j0, D_a) of the unmodified PyTorch policy for raw histories.

    LeRobot's min-max formulas, ``DiffuseLocoModel.conditional_sample`` with its diffusers
    scheduler drawing its noise from ``generator`` (or a new one seeded with it), then
    unnormalization. :func:`~lerobot_diffuseloco.runtime.sampler.draw_noise` with a
    generator seeded alike draws the same noise values, in the scheduler's order.
    """
    if not isinstance(generator, torch.Generator):
        generator = torch.Generator().manual_seed(int(generator))
    model, config = loaded.model, loaded.config
    (s_lo, s_span), (g_lo, g_span) = _span(loaded.stats, STATE_KEY), _span(loaded.stats, GOAL_KEY)
    cond = model.transformer.encode_conditions(2 * (state - s_lo) / s_span - 1, 2 * (goal - g_lo) / g_span - 1)
    tokens = model.conditional_sample(cond, generator=generator)
    a_lo, a_span = _span(loaded.stats, ACTION_KEY)
    return (tokens[:, config.first_executed_token :] + 1) / 2 * a_span + a_lo


def example_inputs(loaded: LoadedPolicy, batch: int = 1, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Raw histories drawn uniformly inside the dataset's ranges, for checks and benchmarks."""
    gen = torch.Generator().manual_seed(seed)
    h = loaded.config.n_obs_steps

    def draw(key):
        lo, hi = loaded.stats[key]["min"].float(), loaded.stats[key]["max"].float()
        return lo + (hi - lo) * torch.rand(batch, h, lo.numel(), generator=gen)

    return draw(STATE_KEY), draw(GOAL_KEY)


def metadata(loaded: LoadedPolicy, sampler: FastSampler) -> dict:
    c = loaded.config
    return {
        "format": 1,
        "checkpoint": loaded.path,
        "preset": c.preset,
        "params": sum(p.numel() for p in loaded.model.parameters()),
        "objective": c.objective,
        "noise_scheduler": c.noise_scheduler,
        "denoising_steps": 0 if c.objective == "bc" else c.num_inference_steps,
        "n_obs_steps": c.n_obs_steps,
        "horizon": c.horizon,
        "tokens": sampler.tokens,
        "first_executed_token": sampler.first,
        "plan_length": sampler.tokens - sampler.first,
        "noise_steps": sampler.n_noise,
        "state_dim": c.robot_state_feature.shape[0],
        "goal_dim": c.env_state_feature.shape[0],
        "action_dim": c.action_feature.shape[0],
    }


def read_metadata(path: str | Path) -> dict:
    """The DiffuseLoco metadata of an exported graph (raises ValueError for other ONNX files)."""
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    for prop in model.metadata_props:
        if prop.key == METADATA_KEY:
            return json.loads(prop.value)
    raise ValueError(
        f"{str(path)!r} is not a DiffuseLoco export (no {METADATA_KEY!r} metadata): see diffuseloco export"
    )


def export(checkpoint: str | Path, out: str | Path, tokens: int | None = None, seed: int = 0,
           precision: str = "fp32", graph: str = "fused") -> dict:  # fmt: skip
    """Export ``checkpoint`` to ``out`` (ONNX), check it against PyTorch, and return a report.

    ``tokens``: action tokens computed (default all: the full plan a_t .. a_{t+n_future-1}).
    ``graph``: "fused" (built node by node with ONNX Runtime's fused attention:
    :mod:`~.onnx_graph`, the fastest on ONNX Runtime) or "traced" (``torch.onnx.export`` of
    the sampler, standard operators only: for TensorRT and other runtimes).
    ``precision``: "fp32", or "int8" (ONNX Runtime's dynamic quantization of every weight
    matrix, per output channel; activations quantized on the fly). The fp32 graph must match
    PyTorch within :data:`EXPORT_TOLERANCE`; an int8 graph's difference is reported, not
    bounded: judge it by closed-loop stability (docs/runtime.md). The file is written to a
    temporary name and renamed once checked, so ``out`` is either the previous file or a
    checked export, never half written.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; valid: {', '.join(PRECISIONS)}")
    if graph not in GRAPHS:
        raise ValueError(f"unknown graph {graph!r}; valid: {', '.join(GRAPHS)}")
    import onnx
    import onnxruntime as ort

    out = Path(out)
    if out.is_dir():
        raise ValueError(f"--out must be a file path (e.g. policy.onnx), got the directory {str(out)!r}")
    if isinstance(checkpoint, LoadedPolicy):
        loaded = checkpoint
    else:
        from lerobot_diffuseloco.runtime.backends import resolve_policy_path

        loaded = load_checkpoint(resolve_policy_path(checkpoint))
    sampler = FastSampler(loaded.model, loaded.stats, tokens=tokens).eval()
    state, goal = example_inputs(loaded, batch=2, seed=seed)
    with torch.no_grad():
        reference = reference_plan(loaded, state, goal, seed)[:, : sampler.tokens - sampler.first]
        noise_c = draw_noise(loaded.model, 2, sampler.tokens, generator=torch.Generator().manual_seed(seed))
        fast = sampler(state, goal, noise_c)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        meta = {**metadata(loaded, sampler), "precision": precision, "graph": graph}
        if graph == "traced":
            args, names, axes = (state, goal), ["state", "goal"], {"state": {0: "batch"}, "goal": {0: "batch"}}
            if sampler.n_noise:
                args, names, axes = (*args, noise_c), [*names, "noise"], {**axes, "noise": {1: "batch"}}
            with warnings.catch_warnings(), torch.no_grad():
                warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation and tracer notes
                torch.onnx.export(sampler, args, tmp, input_names=names, output_names=["actions"],
                                  dynamic_axes={**axes, "actions": {0: "batch"}}, opset_version=OPSET,
                                  dynamo=False)  # fmt: skip
        else:
            from lerobot_diffuseloco.runtime.onnx_graph import build_fused_graph

            onnx.save(build_fused_graph(sampler, json.dumps(meta)), tmp)
        feed = {"state": state.numpy(), "goal": goal.numpy()}
        if sampler.n_noise:
            feed["noise"] = noise_c.numpy()

        def finish_and_check() -> np.ndarray:
            model = onnx.load(tmp)
            del model.metadata_props[:]
            model.metadata_props.add(key=METADATA_KEY, value=json.dumps(meta))
            onnx.checker.check_model(model)
            onnx.save(model, tmp)
            return ort.InferenceSession(tmp, providers=["CPUExecutionProvider"]).run(None, feed)[0]

        got = finish_and_check()
        err_ref = float(np.abs(got - reference.numpy()).max())
        err_fast = float(np.abs(got - fast.numpy()).max())
        if not err_ref <= EXPORT_TOLERANCE:
            raise RuntimeError(
                f"the exported graph's actions differ from PyTorch's by {err_ref:.3g} (> {EXPORT_TOLERANCE}); "
                f"nothing written to {str(out)!r}"
            )
        if precision == "int8":
            import logging

            from onnxruntime.quantization import QuantType, quantize_dynamic

            root, level = logging.getLogger(), logging.getLogger().level
            root.setLevel(max(level, logging.ERROR))  # quiet its "consider pre-processing" hint
            try:
                options = {"MatMulConstBOnly": True, "DefaultTensorType": onnx.TensorProto.FLOAT}
                quantize_dynamic(tmp, tmp, weight_type=QuantType.QInt8, per_channel=True, extra_options=options)
            finally:
                root.setLevel(level)
            got = finish_and_check()
            if not np.all(np.isfinite(got)):
                raise RuntimeError(f"the int8 graph gives non-finite actions; nothing written to {str(out)!r}")
            err_ref = float(np.abs(got - reference.numpy()).max())
            err_fast = float(np.abs(got - fast.numpy()).max())
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return {"out": str(out), "max_abs_error_vs_pytorch": err_ref, "max_abs_error_vs_cached_pytorch": err_fast,
            "bytes": out.stat().st_size, **meta}  # fmt: skip


def go1_stats() -> dict[str, dict[str, torch.Tensor]]:
    """Min / max statistics of the Go1 features from the env's documented observation bounds
    and the action space, for checkpoints made without a dataset (benchmarks, tests)."""
    import gymnasium as gym

    import gym_legged  # noqa: F401  (registers the env)

    env = gym.make("Go1Locomotion-v0", obs_type="dict")
    try:
        space = env.observation_space
        stats = {
            STATE_KEY: {"min": space["robot_io"].low, "max": space["robot_io"].high},
            GOAL_KEY: {"min": space["goal"].low, "max": space["goal"].high},
            ACTION_KEY: {"min": env.action_space.low, "max": env.action_space.high},
        }
    finally:
        env.close()
    return {k: {m: torch.as_tensor(np.asarray(v, dtype=np.float32)) for m, v in d.items()} for k, d in stats.items()}


def make_untrained_checkpoint(out: str | Path, seed: int = 0, **config_kwargs) -> Path:
    """A ``pretrained_model`` folder with an untrained DiffuseLoco of the Go1 features (random
    initialization under ``seed``, stats from :func:`go1_stats`): what ``diffuseloco bench``
    times when no trained checkpoint of a preset is at hand. Speed does not depend on the
    weights' values; behaviour does (it does not walk)."""
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_diffuseloco.configuration_diffuseloco import DiffuseLocoConfig
    from lerobot_diffuseloco.modeling_diffuseloco import DiffuseLocoPolicy
    from lerobot_diffuseloco.processor_diffuseloco import make_diffuseloco_pre_post_processors

    stats = go1_stats()
    dims = {k: v["min"].numel() for k, v in stats.items()}
    config = DiffuseLocoConfig(
        device="cpu",
        input_features={STATE_KEY: PolicyFeature(FeatureType.STATE, (dims[STATE_KEY],)),
                        GOAL_KEY: PolicyFeature(FeatureType.ENV, (dims[GOAL_KEY],))},
        output_features={ACTION_KEY: PolicyFeature(FeatureType.ACTION, (dims[ACTION_KEY],))},
        **config_kwargs,
    )  # fmt: skip
    torch.manual_seed(seed)
    policy = DiffuseLocoPolicy(config)
    out = Path(out)
    policy.save_pretrained(out)
    pre, post = make_diffuseloco_pre_post_processors(config, dataset_stats=stats)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out
