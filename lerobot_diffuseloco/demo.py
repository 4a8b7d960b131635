"""``diffuseloco demo``: the main job on the shipped defaults.

It reports three things:

* the env: batched rollouts of N robots under the dataset's domain randomization with the
  standing controller (zero action: hold the default pose through the PD loop), the falls,
  contacts and reward terms that evaluation reads, the env's step rates, a rendered frame;
* the source experts under the evaluation protocol (docs/evaluation.md): each expert on
  its own tasks, the table printed, the JSON and a plot written;
* the shipped DiffuseLoco policy: exported to ONNX, evaluated on every task under the
  same protocol on ONNX Runtime, then driving one robot in real time at 50 Hz through the
  deadline-aware controller (docs/runtime.md), its latencies reported.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm


def _steps_per_second(step, seconds: float) -> float:
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        n += 1
    return n / (time.perf_counter() - start)


def run_demo(out: Path, seconds: float = 10.0, num_envs: int = 8, seed: int = 0,
             randomization: str = "dataset") -> dict:  # fmt: skip
    """Roll out ``num_envs`` Go1 robots for ``seconds`` of simulated time; write ``out``."""
    import gymnasium as gym

    import gym_legged  # noqa: F401
    from gym_legged.go1.task import GOAL_NAMES

    out.mkdir(parents=True, exist_ok=True)
    envs = gym.make_vec("Go1Locomotion-v0", num_envs=num_envs, randomization=randomization)
    obs, info = envs.reset(seed=seed)
    steps = int(round(seconds / 0.02))
    zero = np.zeros((num_envs, 12), dtype=np.float32)
    heights, contacts, speeds, falls = [], [], [], np.zeros(num_envs, dtype=int)
    reasons: dict[str, int] = {}
    terms: dict[str, float] = {}
    for _ in tqdm(range(steps), desc=f"rollout {num_envs} robots", unit="step"):
        obs, reward, terminated, truncated, info = envs.step(zero)
        heights.append(info["base_height"])
        contacts.append(info["foot_contacts"].mean(axis=1))
        speeds.append(np.linalg.norm(info["base_lin_vel"][:, :2], axis=1))
        falls += terminated
        for r in info["fall_reason"][terminated]:
            reasons[r] = reasons.get(r, 0) + 1
        for k, v in info["reward_terms"].items():
            terms[k] = terms.get(k, 0.0) + float(np.mean(v))
    dynamics = envs.unwrapped.dynamics
    envs.close()

    single = gym.make("Go1Locomotion-v0")
    single.reset(seed=seed)
    a = np.zeros(12, dtype=np.float32)
    single_rate = _steps_per_second(lambda: single.step(a), 2.0)
    vec = gym.make_vec("Go1Locomotion-v0", num_envs=16)
    vec.reset(seed=seed)
    z16 = np.zeros((16, 12), dtype=np.float32)
    vec_rate = 16 * _steps_per_second(lambda: vec.step(z16), 2.0)
    vec.close()
    single.close()

    frame_path, frame_note = _render_frame(out / "frame.png", seed)
    report = {
        "env": "Go1Locomotion-v0",
        "controller": "stand (zero action: hold the default pose)",
        "randomization": randomization,
        "robots": num_envs,
        "seconds": seconds,
        "falls": int(falls.sum()),
        "fall_reasons": reasons,
        "base_height_mean_m": float(np.mean(heights)),
        "base_height_min_m": float(np.min(heights)),
        "foot_contact_fraction": float(np.mean(contacts)),
        "planar_speed_mean_mps": float(np.mean(speeds)),
        "reward_terms_per_step": {k: v / steps for k, v in terms.items()},
        "last_command": dict(zip(GOAL_NAMES, map(float, obs["goal"][0]))),
        "dynamics_robot0": {k: float(v) for k, v in zip(dynamics[0].NAMES, dynamics[0].as_array())},
        "single_env_steps_per_s": single_rate,
        "vector_env_16_steps_per_s": vec_rate,
        "frame": frame_path,
        "frame_note": frame_note,
    }
    (out / "report.json").write_text(json.dumps(report, indent=2))
    return report


def _render_frame(path: Path, seed: int) -> tuple[str | None, str]:
    """Render one rgb_array frame to ``path``; on a machine without OpenGL, say why."""
    import gymnasium as gym

    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        env = gym.make("Go1Locomotion-v0", render_mode="rgb_array", width=480, height=360)
        env.reset(seed=seed)
        for _ in range(25):
            env.step(np.zeros(12, dtype=np.float32))
        frame = env.render()
        env.close()
    except Exception as e:  # noqa: BLE001 - any GL failure means "no frame", reported
        return None, f"no frame: offscreen rendering failed ({type(e).__name__}: {e}); try MUJOCO_GL=osmesa"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave(path, frame)
    return str(path), f"{frame.shape[1]}x{frame.shape[0]} rgb_array frame after 0.5 s"


#: Each source expert and the evaluation tasks it serves.
EXPERT_TASKS = {
    "expert:trot": ["forward_0.3", "forward_0.5", "forward_0.7"],
    "expert:pace": ["forward_0.3", "forward_0.5", "forward_0.7"],
    "expert:turn_left": ["turn_left"],
    "expert:turn_right": ["turn_right"],
}


def evaluate_experts(out: Path, trials: int = 8, seed: int = 0, condition: str = "nominal") -> list[dict]:
    """Each expert on its tasks (the evaluation protocol); writes experts.json and experts.png."""
    from lerobot_diffuseloco import evaluation as ev

    results = [ev.evaluate(spec, tasks=tasks, trials=trials, condition=condition, seed=seed)
               for spec, tasks in EXPERT_TASKS.items()]  # fmt: skip
    (out / "experts.json").write_text(json.dumps(results, indent=2, allow_nan=False))
    _plot_experts(results, out / "experts.png")
    return results


def run_default_policy(out: Path, trials: int = 8, seed: int = 0, control_seconds: float = 5.0) -> dict:
    """The shipped policy: export, the evaluation protocol on every task, a real-time control run.

    Writes ``default_policy.onnx`` and ``default_policy.json`` (the evaluation result and the
    controller's report) in ``out``.
    """
    import gymnasium as gym

    import gym_legged  # noqa: F401
    from lerobot_diffuseloco import evaluation as ev
    from lerobot_diffuseloco.runtime.backends import OnnxRuntimeBackend
    from lerobot_diffuseloco.runtime.controller import RealtimeController
    from lerobot_diffuseloco.runtime.export import export

    onnx_path = out / "default_policy.onnx"
    exported = export("default", onnx_path)
    result = ev.evaluate(str(onnx_path), trials=trials, seed=seed)
    env = gym.make("Go1Locomotion-v0", obs_type="dict", randomization="none", fixed_command=(0.5, 0.0, 0.0))
    try:
        control = RealtimeController(OnnxRuntimeBackend(onnx_path, threads=1, seed=seed)).run(
            env, seconds=control_seconds, seed=seed, command=(0.5, 0.0, 0.0))  # fmt: skip
    finally:
        env.close()
    report = {"export": exported, "evaluation": result, "control": control.to_dict()}
    (out / "default_policy.json").write_text(json.dumps(report, indent=2))
    return report


def print_control(control: dict) -> None:
    lat = control["latency_ms"]
    print(f"real-time control, {control['backend']} at {control['rate_hz']:g} Hz, command 0.5 m/s: "
          f"{control['steps']} steps, {'FELL' if control['fell'] else 'stayed up'}, mean vx "
          f"{control['mean_velocity'][0]:.2f} m/s; inference p50 {lat['p50']:.1f} / p99 {lat['p99']:.1f} / "
          f"max {lat['max']:.1f} ms, missed deadlines {control['missed_deadlines']}")  # fmt: skip


def _plot_experts(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_ev, ax_gait) = plt.subplots(1, 2, figsize=(11, 3.8))
    labels, ev_mean, ev_std, trot, pace, stab = [], [], [], [], [], []
    for r in results:
        for task, m in r["tasks"].items():
            skill = r["policy"].removeprefix("expert:")
            labels.append(skill.replace("_", "\n") if skill == task else f"{skill}\n{task.replace('forward_', 'fwd ')}")
            ev_mean.append(np.nan if m["ev_mean"] is None else m["ev_mean"])
            ev_std.append(0.0 if m["ev_std"] is None else m["ev_std"])
            gaits = m["gaits"] or {"trot": np.nan, "pace": np.nan}
            trot.append(gaits["trot"])
            pace.append(gaits["pace"])
            stab.append(m["stability"])
    x = np.arange(len(labels))
    ax_ev.bar(x, ev_mean, yerr=ev_std, color="tab:blue")
    for xi, s in zip(x, stab):
        ax_ev.annotate(f"{s:.0f}%", (xi, 0), xytext=(0, 3), textcoords="offset points", ha="center", fontsize=7)
    ax_ev.axhline(10, color="gray", ls="--", lw=0.8)
    ax_ev.set_ylabel("E_v (%)  [stability in the bars]")
    ax_ev.set_xticks(x, labels, fontsize=7)
    ax_gait.bar(x - 0.2, trot, width=0.4, label="trot")
    ax_gait.bar(x + 0.2, pace, width=0.4, label="pace")
    ax_gait.set_ylim(0, 1)
    ax_gait.set_ylabel("share of time")
    ax_gait.set_xticks(x, labels, fontsize=7)
    ax_gait.legend(fontsize=8)
    fig.suptitle(f"source experts, {results[0]['condition']} condition, {results[0]['trials']} trials per task")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def print_report(report: dict) -> None:
    rows = [
        (
            "robots x seconds",
            f"{report['robots']} x {report['seconds']:.0f} s ({report['randomization']} randomization)",
        ),
        ("falls", f"{report['falls']} {report['fall_reasons'] or ''}"),
        ("base height (m)", f"mean {report['base_height_mean_m']:.3f}, min {report['base_height_min_m']:.3f}"),
        ("feet in contact", f"{100 * report['foot_contact_fraction']:.1f} %"),
        ("planar speed (m/s)", f"{report['planar_speed_mean_mps']:.3f}"),
        ("single env", f"{report['single_env_steps_per_s']:.0f} steps/s"),
        ("vector env, 16 robots", f"{report['vector_env_16_steps_per_s']:.0f} steps/s"),
        ("frame", report["frame"] or report["frame_note"]),
    ]
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
