"""Inference backends of the real-time runtime, behind one interface.

Every backend maps raw one-step-delayed histories to a plan of raw joint targets:

``plan(state (B, h, D_s), goal (B, h, D_g)) -> (B, P, D_a)``, the actions a_t .. a_{t+P-1}

drawing its sampling noise from its own ``torch.Generator`` (``seed``), in the order the
PyTorch policy draws it, so backends seeded alike compute the same plan up to rounding.

- :class:`TorchEagerBackend` (``torch_eager``): the reference, the unmodified policy code
  (``DiffuseLocoModel.conditional_sample`` with its diffusers scheduler, LeRobot's
  min-max formulas);
- :class:`TorchCachedBackend` (``torch_cached``): :class:`~.sampler.FastSampler` in PyTorch
  (memory and cross-attention keys / values once per control step);
- :class:`OnnxRuntimeBackend` (``onnxruntime``): an exported graph on ONNX Runtime's CPU
  provider (``onnxruntime_int8``: the graph exported with int8 weights);
- :class:`TensorRTBackend` (``tensorrt``): the same graph through ONNX Runtime's TensorRT
  execution provider (needs ``onnxruntime-gpu``, TensorRT and an NVIDIA GPU).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from lerobot_diffuseloco.runtime.export import LoadedPolicy, read_metadata, reference_plan
from lerobot_diffuseloco.runtime.sampler import FastSampler, sample_noise

BACKENDS = ("torch_eager", "torch_cached", "onnxruntime", "onnxruntime_int8", "tensorrt")
#: Backends that run an exported graph, and the precision and graph they export it as.
GRAPH_BACKENDS = {
    "onnxruntime": ("fp32", "fused"),
    "onnxruntime_int8": ("int8", "fused"),
    "tensorrt": ("fp32", "traced"),
}

TENSORRT_HINT = (
    "the tensorrt backend needs an NVIDIA GPU, TensorRT and ONNX Runtime's GPU build: "
    "`pip uninstall -y onnxruntime && pip install onnxruntime-gpu tensorrt-cu12` (CUDA 12), then check that "
    "`onnxruntime.get_available_providers()` lists TensorrtExecutionProvider"
)


class Backend:
    """The interface: ``plan(state, goal)``, and what a controller needs to know."""

    name = "backend"
    #: Actions per plan, from a_t on.
    plan_length: int
    n_obs_steps: int
    state_dim: int
    goal_dim: int
    action_dim: int

    def plan(self, state: np.ndarray, goal: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def seed(self, seed: int) -> None:
        """Restart the noise generator."""
        raise NotImplementedError

    def _check(self, state: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        state = np.asarray(state, dtype=np.float32)
        goal = np.asarray(goal, dtype=np.float32)
        want_s, want_g = (self.n_obs_steps, self.state_dim), (self.n_obs_steps, self.goal_dim)
        if state.ndim != 3 or goal.ndim != 3 or state.shape[1:] != want_s or goal.shape[1:] != want_g \
                or state.shape[0] != goal.shape[0]:  # fmt: skip
            raise ValueError(
                f"{self.name}: expected histories state (B, {want_s[0]}, {want_s[1]}) and goal (B, {want_g[0]}, "
                f"{want_g[1]}), got {state.shape} and {goal.shape}"
            )
        return state, goal


class _TorchBackend(Backend):
    def __init__(self, loaded: LoadedPolicy, seed: int = 0, threads: int | None = None) -> None:
        c = loaded.config
        self.loaded = loaded
        self.n_obs_steps = c.n_obs_steps
        self.state_dim, self.goal_dim = c.robot_state_feature.shape[0], c.env_state_feature.shape[0]
        self.action_dim = c.action_feature.shape[0]
        self.threads = threads
        self.seed(seed)

    def seed(self, seed: int) -> None:
        self.generator = torch.Generator().manual_seed(int(seed))

    def _threads(self):
        if self.threads is not None and torch.get_num_threads() != self.threads:
            torch.set_num_threads(self.threads)


class TorchEagerBackend(_TorchBackend):
    """The reference: the policy's own sampling code, in PyTorch eager mode."""

    name = "torch_eager"

    def __init__(self, loaded: LoadedPolicy, seed: int = 0, threads: int | None = None) -> None:
        super().__init__(loaded, seed, threads)
        self.plan_length = loaded.config.horizon - loaded.config.first_executed_token

    def plan(self, state: np.ndarray, goal: np.ndarray) -> np.ndarray:
        state, goal = self._check(state, goal)
        self._threads()
        with torch.no_grad():
            out = reference_plan(self.loaded, torch.from_numpy(state), torch.from_numpy(goal), self.generator)
        return out.numpy()


class TorchCachedBackend(_TorchBackend):
    """:class:`~.sampler.FastSampler` in PyTorch: the exported computation, without ONNX."""

    name = "torch_cached"

    def __init__(self, loaded: LoadedPolicy, seed: int = 0, threads: int | None = None,
                 tokens: int | None = None) -> None:  # fmt: skip
        super().__init__(loaded, seed, threads)
        self.sampler = FastSampler(loaded.model, loaded.stats, tokens=tokens).eval()
        self.plan_length = self.sampler.tokens - self.sampler.first

    def plan(self, state: np.ndarray, goal: np.ndarray) -> np.ndarray:
        state, goal = self._check(state, goal)
        self._threads()
        c = self.sampler.config  # the sampler's noise count: no scheduler work per control step
        noise = sample_noise(self.sampler.n_noise, state.shape[0], c.horizon, self.action_dim, self.sampler.tokens,
                             self.generator)  # fmt: skip
        with torch.no_grad():
            return self.sampler(torch.from_numpy(state), torch.from_numpy(goal), noise).numpy()


class OnnxRuntimeBackend(Backend):
    """An exported graph (``diffuseloco export``) on ONNX Runtime.

    ``threads``: intra-op threads (default: ONNX Runtime's choice). ``providers``: ONNX
    Runtime execution providers (default the CPU one). Denormals are flushed to zero.
    """

    name = "onnxruntime"

    def __init__(self, path: str | Path, seed: int = 0, threads: int | None = None,
                 providers: list | None = None) -> None:  # fmt: skip
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise ValueError(f"no exported graph at {str(path)!r}; write one with `diffuseloco export`")
        self.meta = read_metadata(path)
        if self.meta.get("precision", "fp32") != "fp32":
            self.name = f"onnxruntime_{self.meta['precision']}"
        self.n_obs_steps = self.meta["n_obs_steps"]
        self.state_dim, self.goal_dim = self.meta["state_dim"], self.meta["goal_dim"]
        self.action_dim = self.meta["action_dim"]
        self.plan_length = self.meta["plan_length"]
        self.tokens, self.n_noise = self.meta["tokens"], self.meta["noise_steps"]
        self.horizon = self.meta["horizon"]
        so = ort.SessionOptions()
        if threads is not None:
            so.intra_op_num_threads = int(threads)
        so.add_session_config_entry("session.set_denormal_as_zero", "1")
        self.threads = threads
        self.session = ort.InferenceSession(str(path), so, providers=providers or ["CPUExecutionProvider"])
        self.providers = self.session.get_providers()
        self.seed(seed)

    def seed(self, seed: int) -> None:
        self.generator = torch.Generator().manual_seed(int(seed))

    def plan(self, state: np.ndarray, goal: np.ndarray) -> np.ndarray:
        state, goal = self._check(state, goal)
        feed = {"state": state, "goal": goal}
        if self.n_noise:
            feed["noise"] = sample_noise(self.n_noise, state.shape[0], self.horizon, self.action_dim, self.tokens,
                                         self.generator).numpy()  # fmt: skip
        return self.session.run(None, feed)[0]


class TensorRTBackend(OnnxRuntimeBackend):
    """The exported graph through ONNX Runtime's TensorRT provider (CUDA for what TensorRT
    does not take). ``fp16`` builds half-precision engines; engines are cached next to the graph."""

    name = "tensorrt"

    def __init__(self, path: str | Path, seed: int = 0, fp16: bool = False, device_id: int = 0) -> None:
        import onnxruntime as ort

        if "TensorrtExecutionProvider" not in ort.get_available_providers():
            raise RuntimeError(f"{TENSORRT_HINT} (available: {ort.get_available_providers()})")
        cache = Path(path).with_suffix(".trt_cache")
        cache.mkdir(exist_ok=True)
        trt = ("TensorrtExecutionProvider", {"device_id": device_id, "trt_fp16_enable": fp16,
                                             "trt_engine_cache_enable": True,
                                             "trt_engine_cache_path": str(cache)})  # fmt: skip
        if read_metadata(path).get("graph") == "fused":
            raise ValueError(
                f"{str(path)!r} uses ONNX Runtime's contrib attention; export with --graph traced for TensorRT"
            )
        super().__init__(path, seed=seed, providers=[trt, ("CUDAExecutionProvider", {"device_id": device_id}),
                                                     "CPUExecutionProvider"])  # fmt: skip
        if self.providers[0] != "TensorrtExecutionProvider":
            raise RuntimeError(f"ONNX Runtime did not enable TensorRT (providers {self.providers}); {TENSORRT_HINT}")


def make_backend(name: str, loaded: LoadedPolicy | None = None, onnx_path: str | Path | None = None,
                 seed: int = 0, threads: int | None = None) -> Backend:  # fmt: skip
    """A backend by name (one of :data:`BACKENDS`)."""
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; valid: {', '.join(BACKENDS)}")
    if name in ("torch_eager", "torch_cached"):
        if loaded is None:
            raise ValueError(f"the {name} backend needs the checkpoint")
        cls = TorchEagerBackend if name == "torch_eager" else TorchCachedBackend
        return cls(loaded, seed=seed, threads=threads)
    if onnx_path is None:
        raise ValueError(f"the {name} backend needs an exported graph (diffuseloco export)")
    backend = TensorRTBackend(onnx_path, seed=seed) if name == "tensorrt" else \
        OnnxRuntimeBackend(onnx_path, seed=seed, threads=threads)  # fmt: skip
    precision = backend.meta.get("precision", "fp32")
    if precision != GRAPH_BACKENDS[name][0]:
        raise ValueError(
            f"the {name} backend runs {GRAPH_BACKENDS[name][0]} exports; {str(onnx_path)!r} is {precision}"
        )
    return backend


def cpu_threads() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def resolve_policy_path(spec: str | Path) -> Path:
    """``default`` -> the shipped checkpoint; anything else as a path."""
    if str(spec) == "default":
        from lerobot_diffuseloco.default_policy import DEFAULT_CHECKPOINT, has_default_checkpoint

        if not has_default_checkpoint():
            raise ValueError(f"the default policy is missing from this install ({DEFAULT_CHECKPOINT})")
        return DEFAULT_CHECKPOINT
    return Path(spec)


def make_runtime_backend(spec: str | Path, backend: str = "onnxruntime", threads: int | None = None,
                         seed: int = 0, workdir: str | Path | None = None) -> Backend:  # fmt: skip
    """A backend for a policy spec: a checkpoint folder, ``default``, or an exported ``.onnx`` file.

    A checkpoint with an ONNX backend is exported first (into ``workdir``, default a
    temporary folder that lives as long as the process).
    """
    import tempfile

    from lerobot_diffuseloco.runtime.export import export, load_checkpoint

    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    path = resolve_policy_path(spec)
    if path.suffix == ".onnx":
        if backend in ("torch_eager", "torch_cached"):
            raise ValueError(f"the {backend} backend runs a checkpoint folder, not the exported graph {str(path)!r}")
        return make_backend(backend, onnx_path=path, seed=seed, threads=threads)
    loaded = load_checkpoint(path)
    if backend in ("torch_eager", "torch_cached"):
        return make_backend(backend, loaded, seed=seed, threads=threads)
    if workdir is None:
        workdir = tempfile.mkdtemp(prefix="diffuseloco-export-")
    precision, graph = GRAPH_BACKENDS[backend]
    onnx_path = Path(workdir) / f"policy_{precision}_{graph}.onnx"
    export(loaded, onnx_path, precision=precision, graph=graph)
    return make_backend(backend, onnx_path=onnx_path, seed=seed, threads=threads)
