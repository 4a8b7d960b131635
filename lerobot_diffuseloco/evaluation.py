"""The evaluation protocol (the paper's section 4.1, in simulation): ``diffuseloco eval``.

Five tasks (:data:`TASKS`), each a fixed velocity command; two conditions
(:data:`CONDITIONS`): the nominal robot, and dynamics drawn from ranges wider than the
dataset's. A trial starts from the default pose, gets ``settle_s`` (1 s) to settle under
the command, then is measured for ``measure_s`` (10 s). All trials of a task run as one
batch of robots in the native vector env, driven by a
:class:`~gym_legged.policy.LocomotionPolicy`; ``workers`` splits the batch over processes.

Metrics per task over N trials (the exact definitions are in ``docs/evaluation.md``):

- ``stability``: % of trials without a fall (the env's termination) in the whole trial;
- ``ev_mean``, ``ev_std``: per trial, the mean over the measured steps of
  ``|commanded - measured| / |commanded| * 100`` on the commanded axis (forward speed
  ``info["base_lin_vel"][0]``, or yaw rate ``info["base_ang_vel"][2]`` for turns); then
  mean and (population) std over the trials that did not fall;
- ``ev_trial_mean``, ``ev_trial_std``: the same, but of the trial's mean velocity:
  ``|commanded - mean measured| / |commanded| * 100`` per trial, the distance (or angle)
  covered over the measured time against the commanded one, the reading closest to the
  paper's real-world trials (docs/evaluation.md); the gait cycle's wobble does not count;
- ``rp_angvel``: mean over the measured steps of the trials that did not fall of the norm
  of (roll rate, pitch rate) ``info["base_ang_vel"][:2]`` (rad/s);
- ``gaits``: trot / pace / other shares of the measured steps (:mod:`gym_legged.gait`),
  averaged over the trials that did not fall.

When every trial of a task fell, ``ev_mean``, ``ev_std``, ``ev_trial_mean``,
``ev_trial_std``, ``rp_angvel`` and the three gait shares are ``None`` (JSON ``null``):
there is nothing left to measure.

Only numpy, gymnasium and gym_legged are imported here; a policy that needs torch
imports it when it is built.
"""

from __future__ import annotations

import functools
import json
import math
import multiprocessing
import os
import sys
import zlib
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import gymnasium as gym
import numpy as np

import gym_legged  # noqa: F401 - registers the envs
from gym_legged.gait import GAITS, gait_shares
from gym_legged.go1.constants import CONTROL_DT
from gym_legged.go1.skills import SKILLS, skills_serving
from gym_legged.policy import LocomotionPolicy
from gym_legged.threads import one_blas_thread

DEFAULT_ENV = "Go1Locomotion-v0"
DEFAULT_TRIALS = 32
DEFAULT_SETTLE_S = 1.0
DEFAULT_MEASURE_S = 10.0


@dataclass(frozen=True)
class Task:
    """One evaluation task: a fixed command and the axis its tracking error is measured on."""

    name: str
    command: tuple[float, float, float]  # (vx m/s, vy m/s, wz rad/s)
    info_key: str  # "base_lin_vel" or "base_ang_vel"
    axis: int  # index into info[info_key] (body frame)

    @property
    def target(self) -> float:
        """The commanded value on the measured axis."""
        return self.command[0] if self.info_key == "base_lin_vel" else self.command[2]


#: The protocol's tasks, in the order of the paper's table.
TASKS: dict[str, Task] = {
    "forward_0.3": Task("forward_0.3", (0.3, 0.0, 0.0), "base_lin_vel", 0),
    "forward_0.5": Task("forward_0.5", (0.5, 0.0, 0.0), "base_lin_vel", 0),
    "forward_0.7": Task("forward_0.7", (0.7, 0.0, 0.0), "base_lin_vel", 0),
    "turn_left": Task("turn_left", (0.0, 0.0, 0.3), "base_ang_vel", 2),
    "turn_right": Task("turn_right", (0.0, 0.0, -0.3), "base_ang_vel", 2),
}
#: Condition -> the env's ``randomization`` preset.
CONDITIONS: dict[str, str] = {"nominal": "none", "shifted": "shifted"}
#: Policy specs, for error messages and ``--help``.
POLICY_SPECS: tuple[str, ...] = (
    "default", "stand", *(f"expert:{s}" for s in SKILLS), "expert:mix", *(f"gait:{s}" for s in SKILLS)
)  # fmt: skip
_CHECKPOINT_SPEC = (
    "a DiffuseLoco checkpoint folder (the pretrained_model folder lerobot-train writes) or an exported .onnx "
    "file (diffuseloco export; run on ONNX Runtime)"
)
#: Envs that have source experts.
_EXPERT_ENVS = ("Go1Locomotion-v0", "gym_legged/Go1Locomotion-v0")


# ------------------------------------------------------------------ validation
def gym_legged_envs() -> list[str]:
    """The registered env ids served by gym_legged (valid ``--env`` values)."""
    return sorted(k for k, s in gym.registry.items() if str(s.entry_point).startswith("gym_legged."))


def check_env(env_id: str) -> str:
    valid = gym_legged_envs()
    if env_id not in valid:
        raise ValueError(f"unknown env {env_id!r}; valid envs: {valid}")
    return env_id


def check_tasks(tasks: Sequence[str] | None) -> list[str]:
    """The task names (all five if ``tasks`` is None), duplicates dropped; ValueError on an unknown one."""
    if tasks is None:
        return list(TASKS)
    if isinstance(tasks, str):
        tasks = [tasks]
    out: list[str] = []
    for t in tasks:
        if t not in TASKS:
            raise ValueError(f"unknown task {t!r}; valid tasks: {list(TASKS)}")
        if t not in out:
            out.append(t)
    if not out:
        raise ValueError(f"no task given; valid tasks: {list(TASKS)}")
    return out


def check_condition(condition: str) -> str:
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}; valid conditions: {list(CONDITIONS)}")
    return condition


def check_overrides(condition: str, overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """Randomization ``overrides`` of ``condition``'s preset, validated (ValueError names the problem).

    Keys are :class:`~gym_legged.go1.randomize.DomainRandomization` fields (each also an env
    keyword): ranges as ``(low, high)``, scalars as numbers. They ablate one part of a
    condition, e.g. ``{"sensor_noise_scale": 0}`` (exact sensors) or ``{"push_velocity": 0}``
    (no pushes). ``physics_dt`` (the env's physics timestep, e.g. 0.004) runs the trials on
    another physics step: how much a policy leans on the integrator's. Returns them with
    ranges as tuples of floats.
    """
    from gym_legged.go1.randomize import check_overrides as check
    from gym_legged.go1.task import check_physics_dt

    overrides = overrides or {}
    checked = check(CONDITIONS[check_condition(condition)], overrides,
                    extra={"physics_dt": "the physics timestep, e.g. 0.004"})  # fmt: skip
    if "physics_dt" in overrides:
        checked["physics_dt"] = check_physics_dt(overrides["physics_dt"])
    return checked


def condition_label(condition: str, overrides: Mapping[str, Any] | None) -> str:
    """``condition`` plus its overrides, e.g. ``shifted, sensor_noise_scale=0, friction_range=0.5,1``."""
    parts = [condition] + [f"{k}={_override_text(v)}" for k, v in (overrides or {}).items()]
    return ", ".join(parts)


def _override_text(value: Any) -> str:
    return ",".join(f"{v:g}" for v in value) if isinstance(value, tuple | list) else f"{value:g}"


def parse_policy_spec(spec: str) -> tuple[str, str]:
    """Split and validate a policy spec without building the policy.

    Returns ``("stand", "")``, ``("expert", skill)``, ``("expert", "mix")`` (either with
    ``"@SET"`` appended when the spec names an expert set), ``("expert", "skill=FILE")``
    (the skill's generator with the residual file ``FILE``), ``("gait", skill)``
    (the expert's gait generator without its residual), ``("checkpoint", folder)``
    (``default``: the shipped checkpoint) or ``("onnx", file)``.
    Raises ValueError, listing the valid specs, for anything else.
    """
    if not isinstance(spec, str):
        raise ValueError(f"a policy spec must be a string, got {spec!r}; valid specs: {list(POLICY_SPECS)}")
    if spec == "stand":
        return "stand", ""
    if spec.startswith("expert:") and "=" in spec:  # a residual file: its path may hold anything, even "@"
        skill, _, file = spec.removeprefix("expert:").partition("=")
        if skill not in SKILLS:
            raise ValueError(
                f"policy spec {spec!r}: expert:<skill>=FILE takes one of the skills {list(SKILLS)}, not {skill!r} "
                f"(expert:mix draws among the shipped experts; it takes no file)"
            )
        if not file.endswith(".npz") or not Path(file).is_file():
            raise ValueError(f"policy spec {spec!r}: no residual file {file!r}; give the .npz that diffuseloco "
                             f"train-experts or distill-expert wrote (--residual-dir D: D/{skill}.npz)")  # fmt: skip
        return "expert", f"{skill}={file}"
    if spec.startswith("expert:"):
        skill, at, expert_set = spec.removeprefix("expert:").partition("@")
        if skill != "mix" and skill not in SKILLS:
            raise ValueError(
                f"unknown expert {skill!r} in policy spec {spec!r}; valid skills: {list(SKILLS)} "
                f"(specs: {', '.join(f'expert:{s}' for s in SKILLS)}, expert:mix)"
            )
        if at:
            sets = list(_import_experts().EXPERT_SETS)
            if expert_set not in sets:
                raise ValueError(f"unknown expert set {expert_set!r} in policy spec {spec!r}; valid sets: {sets} "
                                 f"(e.g. expert:{skill}@{sets[-1]})")  # fmt: skip
        return "expert", skill + at + expert_set
    if spec.startswith("gait:"):
        skill = spec.removeprefix("gait:")
        if skill not in SKILLS:
            raise ValueError(
                f"unknown gait generator {skill!r} in policy spec {spec!r}; valid skills: {list(SKILLS)} "
                f"(specs: {', '.join(f'gait:{s}' for s in SKILLS)})"
            )
        return "gait", skill
    if Path(spec).is_dir():
        from lerobot_diffuseloco.checkpoint_policy import is_checkpoint

        if not is_checkpoint(spec):
            raise ValueError(
                f"policy spec {spec!r} is a folder but not a DiffuseLoco checkpoint (a lerobot-train "
                f"'pretrained_model' folder with config.json of type diffuseloco)"
            )
        return "checkpoint", spec
    if spec == "default":
        from lerobot_diffuseloco.runtime.backends import resolve_policy_path

        return "checkpoint", str(resolve_policy_path(spec))
    if spec.endswith(".onnx"):
        if not Path(spec).is_file():
            raise ValueError(f"policy spec {spec!r}: no such file (write one with diffuseloco export)")
        return "onnx", spec
    raise ValueError(f"unknown policy spec {spec!r}; valid specs: {list(POLICY_SPECS)} or {_CHECKPOINT_SPEC}")


# ------------------------------------------------------------------ policies
class StandPolicy(LocomotionPolicy):
    """Zero action: every joint held at the default pose by the PD loop. For tests and smoke runs."""

    name = "stand"

    def reset(self, num_envs: int) -> None:
        self.num_envs = num_envs

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Zeros (N, 12) float32 for a batch of N robots."""
        return np.zeros((len(obs["goal"]), 12), dtype=np.float32)


class MixturePolicy(LocomotionPolicy):
    """``expert:mix``: each robot driven by one expert picked at random among those serving its command.

    The command is read from ``obs["goal"]`` at the first :meth:`act` after :meth:`reset`
    (for every robot) or :meth:`reset_envs` (for those robots): each such robot gets one
    skill drawn uniformly (from a generator seeded by :meth:`seed`) among
    ``skills_serving(goal)`` and keeps it until its next reset, even if the command
    changes. Experts are built on first use by ``factory(skill)``; each expert that drives
    at least one robot is stepped on the whole batch (so its per-robot state stays aligned
    with the batch) and its actions are kept for its robots.

    Args:
        factory: ``skill -> LocomotionPolicy``, e.g. ``gym_legged.go1.experts.make_expert``.
        skills: the skills to choose from (default: all of :data:`~gym_legged.go1.skills.SKILLS`).
        seed: seed of the choice generator.
    """

    name = "expert:mix"

    def __init__(
        self, factory: Callable[[str], LocomotionPolicy], skills: Sequence[str] = SKILLS, seed: int = 0
    ) -> None:
        unknown = [s for s in skills if s not in SKILLS]
        if unknown or not skills:
            raise ValueError(f"unknown or no skills {unknown or list(skills)}; valid skills: {list(SKILLS)}")
        self.factory = factory
        self.skills = tuple(skills)
        self.experts: dict[str, LocomotionPolicy] = {}
        self.num_envs = 0
        self.assigned = np.empty(0, dtype=np.int64)  # index into self.skills, -1 = not yet chosen
        self.seed(seed)

    def seed(self, seed: int) -> None:
        """Reseed the choice of experts (and the experts that have a ``seed`` method)."""
        self._seed = int(seed)
        self._rng = np.random.default_rng(self._seed)
        for expert in self.experts.values():
            if callable(getattr(expert, "seed", None)):
                expert.seed(self._seed)

    def reset(self, num_envs: int) -> None:
        self.num_envs = num_envs
        self.assigned = np.full(num_envs, -1, dtype=np.int64)
        for expert in self.experts.values():
            expert.reset(num_envs)

    def reset_envs(self, idx: np.ndarray) -> None:
        self.assigned[np.asarray(idx, dtype=np.int64)] = -1

    def _expert(self, skill: str) -> LocomotionPolicy:
        if skill not in self.experts:
            expert = self.factory(skill)
            if callable(getattr(expert, "seed", None)):
                expert.seed(self._seed)
            expert.reset(self.num_envs)
            self.experts[skill] = expert
        return self.experts[skill]

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Actions (N, 12): row i from the expert assigned to robot i."""
        goal = np.asarray(obs["goal"], dtype=np.float64)
        fresh = np.flatnonzero(self.assigned < 0)
        for i in fresh:
            command = tuple(round(float(v), 6) for v in goal[i])
            serving = [s for s in skills_serving(command) if s in self.skills]
            if not serving:
                raise ValueError(f"no expert among {list(self.skills)} serves the command {command}")
            self.assigned[i] = self.skills.index(serving[self._rng.integers(len(serving))])
        for j in np.unique(self.assigned[fresh]):
            self._expert(self.skills[j]).reset_envs(fresh[self.assigned[fresh] == j])
        actions = np.zeros((len(goal), 12), dtype=np.float32)
        for j in np.unique(self.assigned):
            mask = self.assigned == j
            actions[mask] = np.asarray(self._expert(self.skills[j]).act(obs), dtype=np.float32)[mask]
        return actions


def _import_experts() -> ModuleType:
    try:
        import gym_legged.go1.experts as experts
    except ModuleNotFoundError as e:
        if e.name != "gym_legged.go1.experts":
            raise
        raise ValueError(
            "the source experts (gym_legged.go1.experts) are not installed in this checkout; available spec: 'stand'"
        ) from e
    return experts


def make_policy(spec: str, env_id: str = DEFAULT_ENV) -> LocomotionPolicy:
    """Build the policy a spec names: ``default``, ``stand``, ``expert:<skill>``, ``expert:mix``,
    ``gait:<skill>``, a checkpoint folder or an exported ``.onnx`` file. ``expert:<skill>@SET``
    and ``expert:mix@SET`` take the residuals of a named expert set
    (:data:`gym_legged.go1.experts.EXPERT_SETS`, e.g. ``expert:mix@2026-12-15``, the experts
    of the default policy's dataset) instead of the shipped ones; ``expert:<skill>=FILE``
    one residual file (``make_expert(skill, residual_file=FILE)``: one that ``train-experts``
    or ``distill-expert`` wrote, a privileged teacher included, which the trials feed the
    true velocity).

    ``expert:*`` and ``gait:*`` import :mod:`gym_legged.go1.experts` only after the spec is
    validated.
    Raises ValueError naming the valid specs for an unknown one.
    """
    kind, arg = parse_policy_spec(spec)
    if kind == "stand":
        return StandPolicy()
    if kind == "checkpoint":
        from lerobot_diffuseloco.checkpoint_policy import CheckpointPolicy

        return CheckpointPolicy(arg)
    if kind == "onnx":
        from lerobot_diffuseloco.runtime.backends import OnnxRuntimeBackend
        from lerobot_diffuseloco.runtime.controller import RuntimePolicy

        return RuntimePolicy(OnnxRuntimeBackend(arg, threads=1), name=f"onnx:{arg}")
    if env_id not in _EXPERT_ENVS:
        raise ValueError(f"source experts exist for {list(_EXPERT_ENVS)} only, not {env_id!r}")
    if kind == "expert" and "=" in arg:
        skill, _, file = arg.partition("=")
        policy = _import_experts().make_expert(skill, residual_file=file)
        policy.name = f"expert:{arg}"
        return policy
    skill, _, expert_set = arg.partition("@")
    make_expert = functools.partial(_import_experts().make_expert, expert_set=expert_set or "shipped")
    if skill == "mix":
        policy = MixturePolicy(make_expert)
        policy.name = f"expert:{arg}"
        return policy
    return make_expert(skill, residual=kind == "expert")


# ------------------------------------------------------------------ trials
@dataclass
class TrialResults:
    """Per-trial outcomes of one task, trials in order (arrays of length N, or (N, 3) for gaits).

    Attributes:
        fell: (N,) bool, the robot fell during the trial (settling included).
        fall_step: (N,) int, the control step (from 0, settling included) of the first fall, -1 if none.
        ev: (N,) float, tracking error in %, per step (NaN for fallen trials).
        ev_trial: (N,) float, tracking error of the trial's mean velocity in % (NaN for fallen trials).
        rp_angvel: (N,) float, mean roll/pitch angular-velocity norm in rad/s (NaN for fallen trials).
        gaits: (N, 3) float, trot / pace / other shares (NaN for fallen trials).
    """

    fell: np.ndarray
    fall_step: np.ndarray
    ev: np.ndarray
    ev_trial: np.ndarray
    rp_angvel: np.ndarray
    gaits: np.ndarray

    @staticmethod
    def concatenate(parts: Sequence[TrialResults]) -> TrialResults:
        fields = ("fell", "fall_step", "ev", "ev_trial", "rp_angvel", "gaits")
        return TrialResults(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields))


def block_seed(seed: int, task: str, start: int, size: int) -> int:
    """The env (and policy) seed of the trials ``start .. start + size - 1`` of ``task``."""
    ss = np.random.SeedSequence([int(seed), zlib.crc32(task.encode()), int(start), int(size)])
    return int(ss.generate_state(1)[0])


def tracking_errors(target: float, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """E_v of each trial (%), per step and of the trial's mean, from its measured steps.

    Args:
        target: the commanded value on the task's axis (non-zero).
        measured: (M, N) the measured value at each of the M measured steps of N trials.

    Returns:
        ``(ev, ev_trial)``, both (N,): the mean over the steps of ``|target - y_t| /
        |target| * 100``, and ``|target - mean_t y_t| / |target| * 100``. The second is
        never larger than the first; they are equal when a robot is on one side of the
        command throughout.
    """
    # One contiguous row per trial: its sums do not depend on how many trials share the batch.
    y = np.ascontiguousarray(np.asarray(measured, dtype=np.float64).T)
    scale = 100.0 / abs(target)
    return np.abs(target - y).mean(1) * scale, np.abs(target - y.mean(1)) * scale


@one_blas_thread  # the experts' small matrix products: faster on one thread, the same bits
def run_trials(
    policy: LocomotionPolicy,
    task: str,
    num_trials: int,
    seed: int,
    env_id: str = DEFAULT_ENV,
    condition: str = "nominal",
    settle_steps: int = 50,
    measure_steps: int = 500,
    num_threads: int | None = None,
    on_step: Callable[[int], None] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> TrialResults:
    """Run ``num_trials`` trials of ``task`` as one batch of robots; return their outcomes.

    The vector env is built with ``fixed_command`` = the task's command, the condition's
    ``randomization`` preset and ``max_episode_steps`` one beyond the trial, so no robot is
    truncated. A robot is measured until its first termination (a fall) and ignored from
    then on: the vector env's NEXT_STEP autoreset restarts it, and ``policy.reset_envs``
    is called for it, but nothing it does afterwards counts.

    A policy whose ``privileged`` attribute is true (a distillation teacher, e.g. a
    :class:`~gym_legged.go1.residual.ResidualExpert` trained with ``privileged_velocity``)
    also gets the simulator's true base velocity of the step in ``obs["base_lin_vel"]``
    (zeros at the start): what such a teacher does, not a deployable controller.

    Args:
        policy: drives the batch; ``policy.reset(num_trials)`` is called first, after
            ``policy.seed(seed)`` if the policy has a ``seed`` method.
        task: a key of :data:`TASKS`.
        num_trials: robots in the batch.
        seed: the env's reset seed.
        settle_steps, measure_steps: control steps (0.02 s) of settling and measurement.
        num_threads: physics threads of the vector env (default: its own).
        on_step: called with ``num_trials`` after every control step (progress bars).
        overrides: randomization overrides of the condition (:func:`check_overrides`).
    """
    spec = TASKS[check_tasks([task])[0]]
    overrides = check_overrides(condition, overrides)  # checks the condition too
    randomization = CONDITIONS[condition]
    total = settle_steps + measure_steps
    kwargs: dict[str, Any] = {
        "fixed_command": spec.command,
        "randomization": randomization,
        "max_episode_steps": total + 1,
        **overrides,
    }
    if num_threads is not None:
        kwargs["num_threads"] = num_threads
    envs = gym.make_vec(env_id, num_envs=num_trials, **kwargs)
    n = num_trials
    alive = np.ones(n, dtype=bool)
    fall_step = np.full(n, -1, dtype=np.int64)
    measured = np.zeros((measure_steps, n))
    rp_sum = np.zeros(n)
    contacts = np.zeros((measure_steps, n, 4), dtype=bool)
    target = spec.target
    try:
        obs, _ = envs.reset(seed=int(seed))
        privileged = bool(getattr(policy, "privileged", False))
        if privileged:
            obs = {**obs, "base_lin_vel": np.zeros((n, 3))}
        if callable(getattr(policy, "seed", None)):
            policy.seed(int(seed))
        policy.reset(n)
        ended = np.zeros(n, dtype=bool)  # episodes that ended last step: this step restarts them
        for t in range(total):
            obs, _, terminated, truncated, info = envs.step(policy.act(obs))
            if privileged:
                obs = {**obs, "base_lin_vel": np.where(ended[:, None], 0.0, np.asarray(info["base_lin_vel"]))}
            if ended.any():
                policy.reset_envs(np.flatnonzero(ended))  # obs now holds their reset observations
            if (truncated & alive).any():
                raise RuntimeError("a robot was truncated inside its trial; max_episode_steps is too short")
            fall_step[terminated & alive] = t
            alive &= ~terminated
            ended = terminated | truncated
            if t >= settle_steps:
                k = t - settle_steps
                measured[k] = np.asarray(info[spec.info_key])[:, spec.axis]
                rp_sum += np.linalg.norm(np.asarray(info["base_ang_vel"])[:, :2], axis=1)
                contacts[k] = info["foot_contacts"]
            if on_step is not None:
                on_step(n)
    finally:
        envs.close()
    fell = ~alive
    ev, ev_trial = tracking_errors(target, measured)
    ev[fell] = np.nan
    ev_trial[fell] = np.nan
    rp = np.where(fell, np.nan, rp_sum / measure_steps)
    gaits = np.full((n, len(GAITS)), np.nan)
    for i in np.flatnonzero(alive):
        shares = gait_shares(contacts[:, i])
        gaits[i] = [shares[g] for g in GAITS]
    return TrialResults(fell, fall_step, ev, ev_trial, rp, gaits)


def summarize(results: TrialResults) -> dict[str, Any]:
    """The task's entry of the ``eval --json`` schema from its per-trial outcomes."""
    ok = ~results.fell
    entry: dict[str, Any] = {"stability": float(100.0 * ok.mean())}
    if ok.any():
        ev = results.ev[ok]
        entry["ev_mean"] = float(ev.mean())
        entry["ev_std"] = float(ev.std())
        ev_trial = results.ev_trial[ok]
        entry["ev_trial_mean"] = float(ev_trial.mean())
        entry["ev_trial_std"] = float(ev_trial.std())
        entry["rp_angvel"] = float(results.rp_angvel[ok].mean())
        entry["gaits"] = {g: float(results.gaits[ok, j].mean()) for j, g in enumerate(GAITS)}
    else:
        entry.update(dict.fromkeys(("ev_mean", "ev_std", "ev_trial_mean", "ev_trial_std", "rp_angvel")))
        entry["gaits"] = dict.fromkeys(GAITS)
    return entry


# ------------------------------------------------------------------ worker processes
_WORKER_POLICIES: dict[tuple[str, str], LocomotionPolicy] = {}


def _run_job(job: tuple) -> tuple[int, TrialResults]:
    """One block of trials in a worker process; the worker builds its policy once and keeps it."""
    job_id, spec, env_id, task, condition, size, seed, settle, measure, threads, overrides = job
    key = (spec, env_id)
    if key not in _WORKER_POLICIES:
        _WORKER_POLICIES[key] = make_policy(spec, env_id)
        torch = sys.modules.get("torch")
        if torch is not None:  # the workers share the cores: one torch thread each, not one per core each
            torch.set_num_threads(1)
    res = run_trials(_WORKER_POLICIES[key], task, size, seed, env_id, condition, settle, measure, threads,
                     overrides=overrides)  # fmt: skip
    return job_id, res


def _steps(seconds: float, name: str, minimum: int) -> int:
    if not isinstance(seconds, int | float) or not math.isfinite(seconds):
        raise ValueError(f"{name} must be a finite number of seconds, got {seconds!r}")
    steps = int(round(seconds / CONTROL_DT))
    if steps < minimum:
        raise ValueError(f"{name} must be at least {minimum * CONTROL_DT:g} s, got {seconds!r}")
    return steps


def evaluate(
    policy: str | LocomotionPolicy,
    env_id: str = DEFAULT_ENV,
    tasks: Sequence[str] | None = None,
    trials: int = DEFAULT_TRIALS,
    condition: str = "nominal",
    seed: int = 0,
    workers: int = 1,
    settle_s: float = DEFAULT_SETTLE_S,
    measure_s: float = DEFAULT_MEASURE_S,
    progress: bool = True,
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Run the protocol and return the ``eval --json`` dict (DESIGN section 8).

    Args:
        policy: a spec (``stand``, ``expert:<skill>``, ``expert:mix``, ``gait:<skill>``) or a built
            :class:`~gym_legged.policy.LocomotionPolicy` (then ``workers`` must be 1).
        env_id: a gym_legged env id.
        tasks: task names (default: all five, in :data:`TASKS` order).
        trials: trials per task.
        condition: ``"nominal"`` or ``"shifted"``.
        seed: same seed (and workers) -> the same dict.
        workers: processes the trials of each task are split over (contiguous blocks, at
            most ``trials``); 1 runs in this process.
        settle_s, measure_s: settling and measured durations (rounded to 0.02 s steps).
        progress: show a tqdm bar (robot-steps) on stderr.
        overrides: change parts of the condition's randomization, for ablations
            (:func:`check_overrides`; e.g. ``{"sensor_noise_scale": 0}``).

    Returns:
        ``{"policy": str, "env": str, "condition": str, "trials": int, "tasks": {task:
        {"stability", "ev_mean", "ev_std", "ev_trial_mean", "ev_trial_std", "rp_angvel", "gaits":
        {"trot", "pace", "other"}}}}``;
        ``None`` for the metrics of a task whose every trial fell. With ``overrides``, also
        ``"overrides": {key: value}`` (ranges as ``[low, high]``).
    """
    check_env(env_id)
    task_names = check_tasks(tasks)
    overrides = check_overrides(condition, overrides)
    if isinstance(policy, str):
        parse_policy_spec(policy)
        name = policy
    elif isinstance(policy, LocomotionPolicy):
        name = policy.name
    else:
        raise ValueError(f"policy must be a spec string {list(POLICY_SPECS)} or a LocomotionPolicy, got {policy!r}")
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials must be a positive integer, got {trials!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if workers > 1 and not isinstance(policy, str):
        raise ValueError("workers > 1 needs a policy spec string: each worker process builds its own policy")
    settle = _steps(settle_s, "settle_s", 0)
    measure = _steps(measure_s, "measure_s", 1)
    workers = min(workers, trials)
    bounds = [(int(b[0]), len(b)) for b in np.array_split(np.arange(trials), workers)]

    from tqdm import tqdm

    bar = tqdm(
        total=len(task_names) * trials * (settle + measure),
        unit="robot-step",
        unit_scale=True,
        desc=f"eval {name} [{condition_label(condition, overrides)}]",
        disable=not progress,
    )
    per_task: dict[str, TrialResults] = {}
    try:
        if workers == 1:
            built = make_policy(policy, env_id) if isinstance(policy, str) else policy
            for task in task_names:
                bar.set_postfix_str(task)
                per_task[task] = run_trials(
                    built,
                    task,
                    trials,
                    block_seed(seed, task, 0, trials),
                    env_id,
                    condition,
                    settle,
                    measure,
                    on_step=bar.update,
                    overrides=overrides,
                )
        else:
            threads = max(1, (os.cpu_count() or 1) // workers)
            jobs, keys = [], []
            for task in task_names:
                for start, size in bounds:
                    jobs.append(
                        (
                            len(jobs),
                            policy,
                            env_id,
                            task,
                            condition,
                            size,
                            block_seed(seed, task, start, size),
                            settle,
                            measure,
                            threads,
                            overrides,
                        )
                    )
                    keys.append(task)
            parts: list[TrialResults | None] = [None] * len(jobs)
            # A worker that dies raises BrokenProcessPool here instead of hanging the run.
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
                futures = [pool.submit(_run_job, job) for job in jobs]
                try:
                    for future in as_completed(futures):
                        job_id, res = future.result()
                        parts[job_id] = res
                        bar.update(len(res.fell) * (settle + measure))
                except BaseException:
                    for future in futures:
                        future.cancel()
                    raise
            for task in task_names:
                per_task[task] = TrialResults.concatenate([p for p, k in zip(parts, keys) if k == task])
    finally:
        bar.close()
    result = {
        "policy": name,
        "env": env_id,
        "condition": condition,
        "trials": trials,
        "tasks": {task: summarize(per_task[task]) for task in task_names},
    }
    if overrides:
        result["overrides"] = {k: list(v) if isinstance(v, tuple) else v for k, v in overrides.items()}
    return result


# ------------------------------------------------------------------ output
def write_json(result: dict[str, Any], path: str | Path) -> Path:
    """Write ``result`` as strict JSON (no NaN) to ``path``, creating its folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2, allow_nan=False) + "\n")
    return path


def _fmt(v: float | None, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def _fmt_pm(mean: float | None, std: float | None) -> str:
    return "n/a" if mean is None else f"{mean:.1f} ± {std:.1f}"


def format_table(results: dict[str, Any] | Sequence[dict[str, Any]]) -> str:
    """A text table like the paper's Table 4.1: rows task x metric, one column per result dict.

    Metrics: stability (%), E_v (%) per step and of the trial's mean velocity, as mean ±
    std, roll/pitch angular-velocity norm (rad/s), and the trot / pace / other shares (%).
    ``n/a`` where every trial fell; ``-`` for a metric a result (an older JSON) lacks.
    """
    results = [results] if isinstance(results, dict) else list(results)
    if not results:
        raise ValueError("format_table needs at least one result")
    tasks = [t for t in TASKS if any(t in r["tasks"] for r in results)]
    tasks += [t for r in results for t in r["tasks"] if t not in tasks]
    header = ["task", "metric"] + [
        f"{r['policy']} [{condition_label(r['condition'], r.get('overrides'))}, {r['trials']} trials]" for r in results
    ]
    rows = []
    for task in tasks:
        cells: dict[str, list[str]] = {
            "Stability (%)": [],
            "E_v (%)": [],
            "E_v, trial mean (%)": [],
            "rp angvel (rad/s)": [],
            "trot / pace / other (%)": [],
        }
        for r in results:
            m = r["tasks"].get(task)
            if m is None:
                for c in cells.values():
                    c.append("-")
                continue
            g = m["gaits"]
            cells["Stability (%)"].append(f"{m['stability']:.1f}")
            cells["E_v (%)"].append(_fmt_pm(m["ev_mean"], m["ev_std"]))
            cells["E_v, trial mean (%)"].append(
                _fmt_pm(m["ev_trial_mean"], m["ev_trial_std"]) if "ev_trial_mean" in m else "-"
            )
            cells["rp angvel (rad/s)"].append(_fmt(m["rp_angvel"], ".3f"))
            cells["trot / pace / other (%)"].append(
                "n/a" if g["trot"] is None else " / ".join(f"{100 * g[k]:.0f}" for k in GAITS)
            )
        for i, (metric, values) in enumerate(cells.items()):
            rows.append([task if i == 0 else "", metric, *values])
    widths = [max(len(row[j]) for row in [header, *rows]) for j in range(len(header))]

    def line(row: list[str]) -> str:
        return "  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip()

    out = [line(header), line(["-" * w for w in widths])]
    for row in rows:
        if row[0] and len(out) > 2:
            out.append("")
        out.append(line(row))
    return "\n".join(out)


def print_table(results: dict[str, Any] | Sequence[dict[str, Any]]) -> None:
    """Print :func:`format_table` of one or several result dicts."""
    print(format_table(results))
