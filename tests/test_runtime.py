"""Real-time runtime: the cached sampler, ONNX export, backends, the controller, bench and CLI."""

from __future__ import annotations

import json
import time

import gymnasium as gym
import numpy as np
import onnx
import pytest
import torch

import gym_legged  # noqa: F401
from lerobot_diffuseloco import cli
from lerobot_diffuseloco.checkpoint_policy import CheckpointPolicy
from lerobot_diffuseloco.configuration_diffuseloco import DiffuseLocoConfig
from lerobot_diffuseloco.default_policy import slim_checkpoint
from lerobot_diffuseloco.modeling_diffuseloco import DiffuseLocoModel
from lerobot_diffuseloco.runtime.backends import (
    Backend,
    OnnxRuntimeBackend,
    TensorRTBackend,
    make_backend,
    make_runtime_backend,
)
from lerobot_diffuseloco.runtime.controller import RealtimeController, RuntimePolicy, go1_action_limits
from lerobot_diffuseloco.runtime.export import (
    EXPORT_TOLERANCE,
    example_inputs,
    export,
    load_checkpoint,
    make_untrained_checkpoint,
    read_metadata,
    reference_plan,
)
from lerobot_diffuseloco.runtime.sampler import FastSampler, draw_noise

torch.set_num_threads(1)

TINY = {"d_model": 16, "n_layers": 2, "n_heads": 2, "dropout": 0.0, "n_obs_steps": 3, "n_future": 3}
SWITCHES = [
    {},
    {"noise_scheduler": "ddim", "num_train_timesteps": 100, "num_inference_steps": 10},
    {"noise_scheduler": "ddim", "num_train_timesteps": 10, "num_inference_steps": 5},
    {"prediction_type": "sample"},
    {"noise_scheduler": "ddim", "prediction_type": "sample", "num_train_timesteps": 20, "num_inference_steps": 4},
    {"objective": "bc"},
    {"goal_conditioning": "concat"},
    {"one_step_output": True, "n_future": None},
    {"clip_sample": False, "beta_schedule": "linear"},
]


def tiny_model(**overrides) -> DiffuseLocoModel:
    from lerobot.configs.types import FeatureType, PolicyFeature

    kwargs = {**TINY, **overrides}
    config = DiffuseLocoConfig(
        device="cpu",
        input_features={"observation.state": PolicyFeature(FeatureType.STATE, (42,)),
                        "observation.environment_state": PolicyFeature(FeatureType.ENV, (3,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (12,))},
        **kwargs,
    )  # fmt: skip
    torch.manual_seed(0)
    model = DiffuseLocoModel(config).eval()
    with torch.no_grad():  # weights of a trained size, not the tiny initialization, so every path matters
        for p in model.parameters():
            p.normal_(0.0, 0.2)
    return model


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return make_untrained_checkpoint(tmp_path_factory.mktemp("ckpt") / "pretrained_model", seed=1, **TINY)


@pytest.fixture(scope="module")
def exported(checkpoint, tmp_path_factory):
    out = tmp_path_factory.mktemp("onnx") / "policy.onnx"
    report = export(checkpoint, out)
    return out, report


# ------------------------------------------------------------------ the cached sampler
@pytest.mark.parametrize("switches", SWITCHES, ids=lambda s: ",".join(f"{k}={v}" for k, v in s.items()) or "paper")
def test_fast_sampler_matches_the_policy_sampler_on_the_same_noise(switches):
    model = tiny_model(**switches)
    c = model.config
    state, goal = torch.randn(3, c.n_obs_steps, 42), torch.randn(3, c.n_obs_steps, 3)
    reference = model.conditional_sample(model.transformer.encode_conditions(state, goal),
                                         generator=torch.Generator().manual_seed(7))  # fmt: skip
    noise = draw_noise(model, 3, generator=torch.Generator().manual_seed(7))
    with torch.no_grad():
        out = FastSampler(model, None)(state, goal, noise)
    j0 = c.first_executed_token
    assert out.shape == (3, c.horizon - j0, 12)
    torch.testing.assert_close(out, reference[:, j0:], atol=1e-5, rtol=1e-5)
    assert reference[:, j0:].abs().max() > 0.05  # not a trivially small output


@pytest.mark.parametrize("tokens", [4, 5])
def test_fewer_tokens_leave_the_kept_ones_unchanged(tokens):
    model = tiny_model()
    state, goal = torch.randn(2, 3, 42), torch.randn(2, 3, 3)
    noise = draw_noise(model, 2, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        full = FastSampler(model, None)(state, goal, noise)
        cut = FastSampler(model, None, tokens=tokens)(state, goal, noise[:, :, :tokens])
    assert cut.shape == (2, tokens - 3, 12)
    torch.testing.assert_close(cut, full[:, : tokens - 3], atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match=r"tokens must be in \[4, 6\]"):
        FastSampler(model, None, tokens=3)


def test_sampler_checks_the_stats():
    model = tiny_model()
    with pytest.raises(ValueError, match="need 'min' and 'max'"):
        FastSampler(model, {"observation.state": {"mean": 0}})
    bad = {k: {"min": torch.zeros(n), "max": torch.ones(n)} for k, n in
           (("observation.state", 41), ("observation.environment_state", 3), ("action", 12))}  # fmt: skip
    with pytest.raises(ValueError, match="41 values, the policy's feature has 42"):
        FastSampler(model, bad)


@pytest.mark.parametrize("switches", SWITCHES, ids=lambda s: ",".join(f"{k}={v}" for k, v in s.items()) or "paper")
def test_fused_graph_matches_the_sampler(switches):
    import onnxruntime as ort

    from lerobot_diffuseloco.runtime.onnx_graph import build_fused_graph

    model = tiny_model(**switches)
    c = model.config
    sampler = FastSampler(model, None).eval()
    graph = build_fused_graph(sampler, "{}")
    onnx.checker.check_model(graph)
    state, goal = torch.randn(3, c.n_obs_steps, 42), torch.randn(3, c.n_obs_steps, 3)
    noise = draw_noise(model, 3, generator=torch.Generator().manual_seed(1))
    feed = {"state": state.numpy(), "goal": goal.numpy()}
    if sampler.n_noise:
        feed["noise"] = noise.numpy()
    got = ort.InferenceSession(graph.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, feed)[0]
    with torch.no_grad():
        want = sampler(state, goal, noise).numpy()
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=1e-5)


# ------------------------------------------------------------------ export
def test_exported_graph_matches_pytorch_on_the_same_noise(checkpoint, exported):
    path, report = exported
    assert report["max_abs_error_vs_pytorch"] <= EXPORT_TOLERANCE
    meta = read_metadata(path)
    assert meta["graph"] == "fused" and meta["precision"] == "fp32"
    assert meta["n_obs_steps"] == 3 and meta["plan_length"] == 3 and meta["noise_steps"] == 10
    loaded = load_checkpoint(checkpoint)
    state, goal = example_inputs(loaded, batch=4, seed=11)
    reference = reference_plan(loaded, state, goal, 5).numpy()  # the unmodified policy code
    noise = draw_noise(loaded.model, 4, generator=torch.Generator().manual_seed(5))
    import onnxruntime as ort

    got = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(
        None, {"state": state.numpy(), "goal": goal.numpy(), "noise": noise.numpy()})[0]  # fmt: skip
    assert got.shape == reference.shape == (4, 3, 12)
    assert np.abs(got - reference).max() <= EXPORT_TOLERANCE
    assert np.abs(reference).max() > 0.1


@pytest.mark.parametrize("graph", ["fused", "traced"])
def test_export_of_switches_and_of_a_cut_plan(tmp_path, graph):
    for i, switches in enumerate([{"objective": "bc"}, {"noise_scheduler": "ddim", "num_train_timesteps": 10,
                                                         "num_inference_steps": 5}]):  # fmt: skip
        ckpt = make_untrained_checkpoint(tmp_path / f"c{i}", **TINY, **switches)
        report = export(ckpt, tmp_path / f"c{i}.onnx", tokens=4, graph=graph)
        assert report["graph"] == graph
        assert report["max_abs_error_vs_pytorch"] <= EXPORT_TOLERANCE
        assert report["plan_length"] == 1 and report["noise_steps"] == (0 if i == 0 else 1)
        names = [x.name for x in onnx.load(str(tmp_path / f"c{i}.onnx")).graph.input]
        assert names == (["state", "goal"] if i == 0 else ["state", "goal", "noise"])


def test_export_bad_input_is_refused_and_writes_nothing(checkpoint, tmp_path):
    with pytest.raises(ValueError, match="is not a DiffuseLoco checkpoint folder"):
        export(tmp_path, tmp_path / "x.onnx")
    with pytest.raises(ValueError, match="must be a file path"):
        export(checkpoint, tmp_path)
    with pytest.raises(ValueError, match="tokens must be in"):
        export(checkpoint, tmp_path / "y.onnx", tokens=99)
    with pytest.raises(ValueError, match="unknown precision 'fp8'; valid: fp32, int8"):
        export(checkpoint, tmp_path / "y.onnx", precision="fp8")
    with pytest.raises(ValueError, match="unknown graph 'jit'; valid: fused, traced"):
        export(checkpoint, tmp_path / "y.onnx", graph="jit")
    assert not list(tmp_path.glob("*.onnx")) and not list(tmp_path.glob(".*tmp"))
    import shutil

    other = tmp_path / "mean_std"
    shutil.copytree(checkpoint, other)
    config = json.loads((other / "config.json").read_text())
    config["normalization_mapping"]["STATE"] = "MEAN_STD"
    (other / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match="MIN_MAX normalization only"):
        export(other, tmp_path / "z.onnx")
    plain = tmp_path / "plain.onnx"
    onnx.save(onnx.helper.make_model(onnx.helper.make_graph([], "g", [], [])), str(plain))
    with pytest.raises(ValueError, match="not a DiffuseLoco export"):
        read_metadata(plain)
    with pytest.raises(ValueError, match="no exported graph"):
        OnnxRuntimeBackend(tmp_path / "missing.onnx")


# ------------------------------------------------------------------ backends
def test_backends_seeded_alike_plan_alike(checkpoint, exported):
    loaded = load_checkpoint(checkpoint)
    state, goal = (x.numpy() for x in example_inputs(loaded, batch=3, seed=2))
    plans = {name: make_backend(name, loaded, exported[0], seed=9).plan(state, goal)
             for name in ("torch_eager", "torch_cached", "onnxruntime")}  # fmt: skip
    for name, plan in plans.items():
        assert plan.shape == (3, 3, 12), name
        assert np.abs(plan - plans["torch_eager"]).max() <= EXPORT_TOLERANCE, name
    again = make_backend("onnxruntime", onnx_path=exported[0], seed=9)
    np.testing.assert_array_equal(again.plan(state, goal), plans["onnxruntime"])
    assert np.abs(again.plan(state, goal) - plans["onnxruntime"]).max() > 1e-3  # new noise on the next call
    with pytest.raises(ValueError, match=r"expected histories state \(B, 3, 42\)"):
        again.plan(state[:, :2], goal)
    with pytest.raises(ValueError, match="unknown backend 'tpu'.*onnxruntime"):
        make_backend("tpu", loaded)
    with pytest.raises(ValueError, match="runs a checkpoint folder, not the exported graph"):
        make_runtime_backend(exported[0], "torch_eager")


def test_int8_export_is_close_and_named(checkpoint, tmp_path):
    report = export(checkpoint, tmp_path / "q.onnx", precision="int8")
    assert report["precision"] == "int8" and 0 < report["max_abs_error_vs_pytorch"] < 0.2
    backend = make_backend("onnxruntime_int8", onnx_path=tmp_path / "q.onnx")
    assert backend.name == "onnxruntime_int8"
    with pytest.raises(ValueError, match="runs fp32 exports"):
        make_backend("onnxruntime", onnx_path=tmp_path / "q.onnx")


def test_tensorrt_without_a_gpu_says_how_to_install_it(exported):
    import onnxruntime as ort

    if "TensorrtExecutionProvider" in ort.get_available_providers():
        pytest.skip("TensorRT is available here")
    with pytest.raises(RuntimeError, match="onnxruntime-gpu tensorrt-cu12"):
        TensorRTBackend(exported[0])


def test_runtime_policy_acts_as_the_lerobot_checkpoint_policy_step_for_step(checkpoint, exported):
    """Delayed history, first-frame padding and per-row restarts as select_action; the same
    noise stream as the policy's (torch's generator seeded alike)."""
    env = gym.make_vec("Go1Locomotion-v0", num_envs=3, vectorization_mode="vector_entry_point", obs_type="dict")
    lerobot = CheckpointPolicy(checkpoint)
    policies = {"eager": RuntimePolicy(make_backend("torch_eager", load_checkpoint(checkpoint))),
                "onnx": RuntimePolicy(OnnxRuntimeBackend(exported[0]))}  # fmt: skip
    for p in (lerobot, *policies.values()):
        p.seed(4)
        p.reset(3)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    try:
        for t in range(12):
            if t == 6:
                for p in (lerobot, *policies.values()):
                    p.reset_envs(np.array([1]))
            ref = lerobot.act(obs)
            for name, p in policies.items():
                got = p.act(obs)
                tol = 1e-6 if name == "eager" else EXPORT_TOLERANCE
                assert np.abs(got - ref).max() <= tol, (name, t)
            obs, *_ = env.step(np.clip(ref + rng.normal(0, 0.1, ref.shape), -1, 1).astype(np.float32))
    finally:
        env.close()


# ------------------------------------------------------------------ the controller
class StandBackend(Backend):
    """Plans the standing pose; optionally slow, with NaN plans or out-of-limit values."""

    name = "stand"

    def __init__(self, delay: float = 0.0, nan_every: int = 0, overshoot: float = 0.0, plan_length: int = 4):
        self.n_obs_steps, self.state_dim, self.goal_dim, self.action_dim = 3, 42, 3, 12
        self.plan_length, self.delay, self.nan_every, self.overshoot = plan_length, delay, nan_every, overshoot
        self.calls = 0

    def seed(self, seed: int) -> None:
        pass

    def plan(self, state, goal):
        self.calls += 1
        if self.delay:
            time.sleep(self.delay)
        plan = np.zeros((state.shape[0], self.plan_length, 12), np.float32)
        plan[..., 1] = self.overshoot  # a thigh target beyond the limits when overshoot is large
        if self.nan_every and self.calls % self.nan_every == 0:
            plan[:, :, 0] = np.nan
        return plan


class RecordingEnv(gym.Wrapper):
    def __init__(self, env):
        super().__init__(env)
        self.actions = []

    def step(self, action):
        self.actions.append(np.array(action, copy=True))
        return self.env.step(action)


def _env():
    return RecordingEnv(gym.make("Go1Locomotion-v0", obs_type="dict", randomization="none"))


def test_controller_on_time_executes_each_fresh_plan():
    env = _env()
    report = RealtimeController(StandBackend(), rate_hz=25).run(env, seconds=1.0)
    assert not report.fell and report.steps == 25
    assert report.missed_deadlines == 0 and report.fallback_steps == 0 and report.held_steps == 0
    assert report.inferences >= 25 and report.latency_ms["p99"] < 40
    np.testing.assert_array_equal(np.stack(env.actions), 0.0)


def test_controller_falls_back_on_a_slow_backend_and_never_sends_nan_or_out_of_limit_targets():
    low, high = go1_action_limits()
    env = _env()
    backend = StandBackend(delay=0.07, nan_every=3, overshoot=5.0)  # 3.5 periods per inference at 50 Hz
    report = RealtimeController(backend, rate_hz=50).run(env, seconds=1.5)
    sent = np.stack(env.actions)
    assert np.all(np.isfinite(sent))
    assert np.all(sent >= low - 1e-7) and np.all(sent <= high + 1e-7)
    assert report.missed_deadlines > 5 and report.fallback_steps > 10
    assert report.rejected_plans >= 1 and report.clamped_steps > 10
    assert report.held_steps > 0  # a plan of 4 covers 4 ticks; a rejected one leaves a gap
    assert report.latency_ms["p50"] >= 70
    assert report.steps == len(sent)


def test_controller_refuses_bad_limits():
    with pytest.raises(ValueError, match="rate_hz must be positive"):
        RealtimeController(StandBackend(), rate_hz=0)
    with pytest.raises(ValueError, match=r"action limits must be \(12,\) arrays"):
        RealtimeController(StandBackend(), action_low=np.ones(12), action_high=np.zeros(12))


# ------------------------------------------------------------------ slimming, CLI, bench
def test_slim_checkpoint_acts_as_the_original(checkpoint, tmp_path):
    slim = slim_checkpoint(checkpoint, tmp_path / "slim")
    assert (slim / "model.safetensors").stat().st_size < 0.6 * (checkpoint / "model.safetensors").stat().st_size
    a, b = load_checkpoint(checkpoint), load_checkpoint(slim)
    assert not b.config.use_ema
    state, goal = example_inputs(a, batch=2, seed=0)
    torch.testing.assert_close(reference_plan(a, state, goal, 1), reference_plan(b, state, goal, 1))


def test_cli_export_control_and_bench(checkpoint, tmp_path, capsys):
    out = tmp_path / "p.onnx"
    assert cli.main(["export", "--policy", str(checkpoint), "--out", str(out)]) == 0
    assert "max |ONNX - PyTorch|" in capsys.readouterr().out
    assert cli.main(["control", "--policy", str(out), "--seconds", "0.4", "--rate", "25",
                     "--json", str(tmp_path / "c.json")]) == 0  # fmt: skip
    report = json.loads((tmp_path / "c.json").read_text())
    assert report["backend"] == "onnxruntime" and report["steps"] >= 1 and "p99" in report["latency_ms"]
    assert cli.main(["bench", "--checkpoint", str(checkpoint), "--rounds", "1", "--seconds", "0.05",
                     "--threads", "1", "--json", str(tmp_path / "b.json")]) == 0  # fmt: skip
    bench = json.loads((tmp_path / "b.json").read_text())
    assert {"preset", "params", "denoising_steps", "threads", "hz"} <= set(bench)
    assert {"torch_eager", "onnxruntime"} <= set(bench["hz"]) and all(v > 0 for v in bench["hz"].values())
    assert bench["threads"] == 1 and bench["denoising_steps"] == 10
    assert cli.main(["export", "--policy", str(tmp_path), "--out", str(out)]) == 2
    assert "not a DiffuseLoco checkpoint folder" in capsys.readouterr().err
    assert cli.main(["bench", "--preset", "huge"]) == 2
    assert "unknown --preset 'huge'" in capsys.readouterr().err
