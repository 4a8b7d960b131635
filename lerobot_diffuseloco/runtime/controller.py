"""Driving a robot with a backend: a deadline-aware real-time controller, and an evaluation policy.

:class:`RealtimeController` runs a :class:`~.backends.Backend` at a fixed control rate with
one-step-delayed inputs: at tick t it sends a_t, computed during the previous period from
observations up to t-1, and starts the inference of a_{t+1} from observations up to t, in
a worker thread, with one period to finish. When that inference misses its deadline the
controller executes the next action of the last plan it has (a plan holds a_s .. a_{s+P-1});
when no plan covers the step it holds the last target it sent. Every target is clamped to
the joint limits; a plan with a non-finite value is rejected (counted) and treated like a
missed one, so the robot never receives a NaN or an out-of-limit target. The report has the
inference latency percentiles and the counts of missed deadlines, fallback, held, clamped
and rejected steps.

:class:`RuntimePolicy` is a backend as a :class:`~gym_legged.policy.LocomotionPolicy` for a
batch of robots (``diffuseloco eval --policy FILE.onnx``): the same delayed history as
``DiffuseLocoPolicy.select_action``, a new plan every step (receding horizon), no clock.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field

import numpy as np

from gym_legged.policy import LocomotionPolicy
from lerobot_diffuseloco.runtime.backends import Backend


def go1_action_limits() -> tuple[np.ndarray, np.ndarray]:
    """The Go1's joint limits in action units (``q* = q_default + 0.5 a``), within the action space [-1, 1]."""
    from gym_legged.go1.constants import ACTION_SCALE
    from gym_legged.go1.task import JOINT_HI, JOINT_LO

    return (np.maximum(JOINT_LO / ACTION_SCALE, -1.0).astype(np.float32),
            np.minimum(JOINT_HI / ACTION_SCALE, 1.0).astype(np.float32))  # fmt: skip


@dataclass
class ControllerReport:
    """What a :meth:`RealtimeController.run` measured (latencies in milliseconds)."""

    backend: str
    rate_hz: float
    steps: int
    fell: bool
    #: Inference latency percentiles over every completed inference.
    latency_ms: dict[str, float]
    inferences: int
    #: Ticks without a plan of their own in time: their inference was late, or could not start
    #: because the previous one was still running (rejected plans are counted apart).
    missed_deadlines: int
    #: Ticks that executed a later action of an older plan (a miss or a rejected plan).
    fallback_steps: int
    #: Ticks with no plan covering them: the last sent target was held.
    held_steps: int
    #: Ticks whose target was clamped to the joint limits.
    clamped_steps: int
    #: Plans rejected for a non-finite value.
    rejected_plans: int
    #: Ticks the loop itself started late (the env step and bookkeeping overran the period).
    overruns: int
    mean_velocity: list[float] = field(default_factory=list)
    command: list[float] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


def latency_summary(latencies_s: list[float]) -> dict[str, float]:
    if not latencies_s:
        return {"p50": math.nan, "p90": math.nan, "p99": math.nan, "max": math.nan, "mean": math.nan}
    ms = np.asarray(latencies_s) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p90": float(np.percentile(ms, 90)),
            "p99": float(np.percentile(ms, 99)), "max": float(ms.max()), "mean": float(ms.mean())}  # fmt: skip


class RealtimeController:
    """Runs ``backend`` on one robot at ``rate_hz`` (see the module docstring).

    ``action_low`` / ``action_high``: the limits targets are clamped to (default the Go1's
    joint limits in action units). ``hold_action``: the target held before any plan (default
    zeros, the Go1's standing pose). ``clock`` / ``sleep``: the time source (seconds).
    """

    def __init__(self, backend: Backend, rate_hz: float = 50.0, action_low: np.ndarray | None = None,
                 action_high: np.ndarray | None = None, hold_action: np.ndarray | None = None,
                 clock=time.perf_counter, sleep=time.sleep) -> None:  # fmt: skip
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.backend = backend
        self.period = 1.0 / float(rate_hz)
        self.rate_hz = float(rate_hz)
        if action_low is None or action_high is None:
            lo, hi = go1_action_limits()
            action_low = lo if action_low is None else action_low
            action_high = hi if action_high is None else action_high
        self.low = np.asarray(action_low, dtype=np.float32)
        self.high = np.asarray(action_high, dtype=np.float32)
        if self.low.shape != (backend.action_dim,) or self.high.shape != (backend.action_dim,) \
                or not np.all(self.low <= self.high):  # fmt: skip
            raise ValueError(f"action limits must be ({backend.action_dim},) arrays with low <= high")
        hold = np.zeros(backend.action_dim, np.float32) if hold_action is None else np.asarray(hold_action, np.float32)
        self.hold = np.clip(hold, self.low, self.high)
        self.clock, self.sleep = clock, sleep

    def _timed_plan(self, state: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, float]:
        start = self.clock()
        plan = self.backend.plan(state[None], goal[None])[0]
        return plan, self.clock() - start

    def run(self, env, seconds: float = 10.0, seed: int = 0,
            command: tuple[float, float, float] | None = None) -> ControllerReport:  # fmt: skip
        """Drive ``env`` (a ``Go1Locomotion-v0`` with ``obs_type="dict"``) for ``seconds`` in real
        time, or until the robot falls.

        ``command``: the first velocity command (vx, vy, wz); the env resamples it as configured
        (make the env with ``fixed_command`` to hold one). ``mean_velocity`` in the report is the
        mean measured (vx, vy, wz) in the base frame.
        """
        obs, _ = env.reset(seed=seed, options={"command": list(command)} if command is not None else None)
        h = self.backend.n_obs_steps
        states = deque([np.asarray(obs["robot_io"], np.float32)] * h, maxlen=h)
        goals = deque([np.asarray(obs["goal"], np.float32)] * h, maxlen=h)

        def history() -> tuple[np.ndarray, np.ndarray]:
            return np.stack(states), np.stack(goals)

        latencies: list[float] = []
        counts = {"missed": 0, "fallback": 0, "held": 0, "clamped": 0, "rejected": 0, "overruns": 0}
        plan0, lat = self._timed_plan(*history())  # a_0 from h copies of obs_0, before the clock starts
        latencies.append(lat)
        latest: tuple[int, np.ndarray] | None = None
        if np.all(np.isfinite(plan0)):
            latest = (0, plan0)
        else:
            counts["rejected"] += 1
        last_sent = self.hold.copy()
        ready: list[tuple[int, np.ndarray]] = []  # finished plans that start after the current step
        velocities = []
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="diffuseloco-inference")
        pending: tuple[int, Future] | None = (1, pool.submit(self._timed_plan, *history()))
        steps = max(1, int(round(seconds * self.rate_hz)))
        fell, t = False, 0
        start = self.clock()
        try:
            for t in range(steps):
                tick = start + t * self.period
                rejected_now = False
                if pending is not None and pending[1].done():
                    step_for, future = pending
                    plan, lat = future.result()
                    latencies.append(lat)
                    if np.all(np.isfinite(plan)):
                        ready.append((step_for, plan))
                    else:
                        counts["rejected"] += 1
                        rejected_now = step_for == t
                    pending = None
                while ready and ready[0][0] <= t:  # the newest plan that starts by step t
                    latest = ready.pop(0)
                if t > 0 and not rejected_now and (latest is None or latest[0] != t):
                    counts["missed"] += 1  # no plan of its own for this tick: late, or never started
                # a_t: the newest plan's action for step t, else hold.
                if latest is not None and 0 <= t - latest[0] < len(latest[1]):
                    action = latest[1][t - latest[0]]
                    if t != latest[0]:
                        counts["fallback"] += 1
                else:
                    action = last_sent
                    counts["held"] += 1
                clamped = np.clip(action, self.low, self.high)
                if not np.array_equal(clamped, action):
                    counts["clamped"] += 1
                last_sent = clamped.astype(np.float32)
                # The inference of a_{t+1} from observations up to t (obs_t is already in the history).
                if pending is None:
                    pending = (t + 1, pool.submit(self._timed_plan, *history()))
                obs, _, terminated, truncated, info = env.step(last_sent)
                lin, ang = np.asarray(info["base_lin_vel"], np.float64), np.asarray(info["base_ang_vel"], np.float64)
                velocities.append([lin[0], lin[1], ang[2]])
                states.append(np.asarray(obs["robot_io"], np.float32))
                goals.append(np.asarray(obs["goal"], np.float32))
                if terminated or truncated:
                    fell = bool(terminated)
                    break
                wait = start + (t + 1) * self.period - self.clock()
                if wait > 0:
                    self.sleep(wait)
                elif self.clock() - tick > 1.5 * self.period:
                    counts["overruns"] += 1
        finally:
            if pending is not None:
                pending[1].cancel()
            pool.shutdown(wait=True)
        mean_v = np.mean(velocities, axis=0).tolist() if velocities else []
        goal_now = np.asarray(obs["goal"], np.float64).tolist()
        return ControllerReport(
            backend=self.backend.name, rate_hz=self.rate_hz, steps=t + 1, fell=fell,
            latency_ms=latency_summary(latencies), inferences=len(latencies),
            missed_deadlines=counts["missed"], fallback_steps=counts["fallback"], held_steps=counts["held"],
            clamped_steps=counts["clamped"], rejected_plans=counts["rejected"], overruns=counts["overruns"],
            mean_velocity=mean_v, command=goal_now,
        )  # fmt: skip


class RuntimePolicy(LocomotionPolicy):
    """A backend driving a batch of robots in lockstep (no clock): for ``diffuseloco eval``.

    Step t acts with a_t from the backend's plan of the history t-h .. t-1, padded with the
    first observation exactly as ``DiffuseLocoPolicy.select_action`` pads it, replanning every
    step. Actions are clipped to the action space [-1, 1].
    """

    def __init__(self, backend: Backend, name: str | None = None) -> None:
        self.backend = backend
        self.name = name or f"runtime:{backend.name}"
        self._lock = threading.Lock()
        self.reset(0)

    def seed(self, seed: int) -> None:
        self.backend.seed(seed)

    def reset(self, num_envs: int) -> None:
        self._states: np.ndarray | None = None
        self._goals: np.ndarray | None = None
        self._last: tuple[np.ndarray, np.ndarray] | None = None
        self._restart = np.zeros(num_envs, dtype=bool)

    def reset_envs(self, idx: np.ndarray) -> None:
        if self._last is not None:
            self._restart[np.asarray(idx, dtype=np.int64)] = True

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        s = np.asarray(obs["robot_io"], dtype=np.float32)
        g = np.asarray(obs["goal"], dtype=np.float32)
        h = self.backend.n_obs_steps
        if self._last is None:
            self._states = np.repeat(s[:, None], h, axis=1)
            self._goals = np.repeat(g[:, None], h, axis=1)
            if self._restart.shape[0] != s.shape[0]:
                self._restart = np.zeros(s.shape[0], dtype=bool)
        else:
            self._states = np.concatenate([self._states[:, 1:], self._last[0][:, None]], axis=1)
            self._goals = np.concatenate([self._goals[:, 1:], self._last[1][:, None]], axis=1)
            rows = np.flatnonzero(self._restart)
            if rows.size:
                self._states[rows] = s[rows, None]
                self._goals[rows] = g[rows, None]
                self._restart[:] = False
        self._last = (s, g)
        plan = self.backend.plan(self._states, self._goals)
        return np.clip(plan[:, 0], -1.0, 1.0).astype(np.float32)
