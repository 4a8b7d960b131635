"""Algorithm 1 on the native vector env: one shard of a collection, in one process.

N robot slots step together in ``gymnasium.make_vec("Go1Locomotion-v0", num_envs=N)``.
Each slot runs its own episode:

1. **start**: draw a source expert uniformly among the plan's skills; reset the slot
   (the env draws the episode's dynamics from the randomization preset); give it a first
   goal drawn uniformly from that expert's command range (``SKILL_COMMAND_RANGES``) and a
   goal timer drawn uniformly from ``goal_interval`` seconds;
2. **each step**: record ``(s_t, a_t, g_t)`` = (robot I/O (42,), expert action (12,), goal
   (3,)); step; when the slot's timer runs out, draw a new goal in the same range and a
   new timer (Algorithm 1, line 8). The env's own command resampling is switched off
   (``command_resample_interval`` of 10^6 s): goals change only through ``set_commands``,
   and the observation's goal entries are the command just set, exactly what the env
   would report;
3. **end**: after its reserved number of steps (``episode_steps``, or fewer for the
   shard's last episode) the episode is committed as one file; an episode that ends in a
   fall is dropped (a fall is not a demonstration), its reservation returned, and a fall
   record written so that the report counts it.

Budget: a slot that starts reserves a length (:func:`episode_length`) out of the shard's
unreserved quota; a fall hands its reservation back. The committed pairs therefore add up
to the quota exactly. Episodes are ``episode_steps`` long except in a shard's last round:
there, so that the slots finish together instead of a few late replacements (after falls)
running on while the rest of the batch steps idle, a new episode is given the time left
until the estimated common finish (the remaining work spread over all slots), but never
less than ``MIN_TAIL_EPISODE_S`` (or what is left). Slots without budget stand idle (zero
action) until the last episodes end.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

import gym_legged  # noqa: F401  (registers Go1Locomotion-v0)
from datasets_scripts.staging import ACTION, DYNAMICS, GOAL, STATE, CollectPlan, Staging
from gym_legged.go1.experts import make_expert
from gym_legged.go1.skills import SKILL_COMMAND_RANGES, SKILLS
from gym_legged.threads import one_blas_thread

ENV_ID = "Go1Locomotion-v0"
CONTROL_HZ = 50
#: The env never resamples commands on its own: the collector sets every goal.
NO_RESAMPLING = (1.0e6, 1.0e6)
#: Fault-injection hook for the crash tests: ``"<point>:<n>"`` makes the process exit
#: abruptly (``os._exit``, no cleanup, like a kill) at the n-th time it reaches ``point``.
FAULT_ENV = "DIFFUSELOCO_COLLECT_FAULT"
_fault_counts: dict[str, int] = {}
#: A shard aborts when, after 40 episodes, more than this share of them ended in a fall:
#: the experts cannot walk and the collection would never end.
MAX_FALL_SHARE = 0.95
#: Shortest episode the tail rule of :func:`episode_length` hands out (s).
MIN_TAIL_EPISODE_S = 5.0


def episode_length(unreserved: int, reserved_left: int, slots: int, episode_steps: int, min_steps: int) -> int:
    """Steps to reserve for an episode starting now.

    Args:
        unreserved: pairs of the shard's quota not reserved by any episode yet.
        reserved_left: steps the running episodes still have to record (their
            reservations minus what they recorded).
        slots: robot slots of the vector env.
        episode_steps: the full episode length T.
        min_steps: the shortest episode the tail rule hands out.
    Returns:
        ``min(T, unreserved)`` while the remaining work fills every slot for a full
        episode; in the last round, the steps left to the estimated common finish
        ``ceil((unreserved + reserved_left) / slots)``, at least ``min_steps``, at most
        ``unreserved``.
    """
    finish = -(-(unreserved + reserved_left) // slots)
    if finish >= episode_steps:
        return min(episode_steps, unreserved)
    return min(unreserved, max(finish, min(min_steps, episode_steps)))


def fault(point: str) -> None:
    """Die here if ``$DIFFUSELOCO_COLLECT_FAULT`` names this point (tests only)."""
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return
    name, _, count = spec.partition(":")
    if name != point:
        return
    _fault_counts[point] = _fault_counts.get(point, 0) + 1
    if _fault_counts[point] >= int(count or 1):
        os._exit(86)


def sample_goals(rng: np.random.Generator, skills: list[str]) -> np.ndarray:
    """One goal (vx, vy, wz) per entry of ``skills``, uniform in its command range, (k, 3)."""
    ranges = np.array([SKILL_COMMAND_RANGES[s] for s in skills], dtype=float).reshape(len(skills), 3, 2)
    return rng.uniform(ranges[:, :, 0], ranges[:, :, 1])


@dataclass
class ShardResult:
    """What one shard process did in this run (counts of this run only; the report is
    built from the staging ledger)."""

    shard: int
    attempt: int
    slots: int
    pairs_collected: int
    episodes_committed: int
    falls: int
    env_steps: int
    collect_s: float
    write_s: float
    import_s: float = 0.0
    env_s: float = 0.0  # inside collect_s: env.step and the partial resets
    experts_s: float = 0.0  # inside collect_s: the experts' act calls


class ShardCollector:
    """Collects shard ``shard`` of ``plan`` into ``staging`` (see the module docstring).

    Args:
        staging: the collection's staging folder.
        plan: the collection plan.
        shard: which shard (its quota is ``plan.quotas()[shard]``).
        num_envs: robot slots of the vector env (fewer if the remaining quota needs fewer).
        num_threads: physics threads of the vector env.
        on_progress: called with (pairs recorded so far, committed or in progress) every step.
        parent_pid: exit as soon as this process is no longer our parent (the collector was
            killed), so that no orphan keeps writing.
    """

    def __init__(self, staging: Staging, plan: CollectPlan, shard: int, num_envs: int = 64, num_threads: int = 1,
                 on_progress: Callable[[int], None] | None = None, parent_pid: int | None = None) -> None:  # fmt: skip
        self.staging = staging
        self.plan = plan
        self.shard = shard
        self.quota = plan.quotas()[shard]
        self.num_envs = num_envs
        self.num_threads = num_threads
        self.on_progress = on_progress
        self.parent_pid = parent_pid

    def remaining(self) -> int:
        committed = sum(r.length for r in self.staging.committed(self.shard))
        if committed > self.quota:
            raise RuntimeError(
                f"shard {self.shard} holds {committed} pairs, more than its quota {self.quota}: the staging "
                f"folder {str(self.staging.root)!r} was altered; delete it to start over"
            )
        return self.quota - committed

    @one_blas_thread  # the experts' small matrix products: faster on one thread, the same bits
    def run(self) -> ShardResult:
        """Collect what the shard still lacks. Returns this run's counts."""
        t0 = time.perf_counter()
        budget = self.remaining()
        attempt = self.staging.next_attempt(self.shard)
        result = ShardResult(self.shard, attempt, 0, 0, 0, 0, 0, 0.0, 0.0)
        if budget == 0:
            return result
        plan = self.plan
        T = plan.episode_steps
        n = result.slots = min(self.num_envs, max(1, math.ceil(budget / T)))
        rng = np.random.default_rng(np.random.SeedSequence([plan.seed, self.shard, attempt]))
        env = gym.make_vec(
            ENV_ID, num_envs=n, num_threads=min(self.num_threads, n), max_episode_steps=2**62,
            randomization=plan.randomization, command_resample_interval=NO_RESAMPLING, obs_type="dict",
        )  # fmt: skip
        files = plan.residual_files()
        experts = {s: make_expert(s, residual_file=files.get(s)) for s in plan.skills}
        for e in experts.values():
            e.reset(n)
        skill_ids = np.array([SKILLS.index(s) for s in plan.skills])
        lo_steps, hi_steps = (round(v * CONTROL_HZ) for v in plan.goal_interval)
        min_steps = round(MIN_TAIL_EPISODE_S * CONTROL_HZ)

        # Per-slot state and the episode buffers (slot, step, dim).
        buf_s = np.zeros((n, T, 42), np.float32)
        buf_g = np.zeros((n, T, 3), np.float32)
        buf_a = np.zeros((n, T, 12), np.float32)
        dyn = np.zeros((n, 11), np.float32)
        skill = np.full(n, -1, np.int64)  # index into SKILLS; -1 idle
        length = np.zeros(n, np.int64)  # reserved length of the running episode (0 = idle)
        t = np.zeros(n, np.int64)  # frames recorded so far
        timer = np.zeros(n, np.int64)  # steps until the next goal draw
        goal = np.zeros((n, 3))
        committed_before = self.quota - budget
        # File numbers continue the shard's earlier attempts (names stay unique and ordered).
        seq = {"episode": len(self.staging.committed(self.shard)), "fall": len(self.staging.falls_of(self.shard))}
        obs = None

        def start(idx: np.ndarray, seed: int | None = None) -> dict:
            """Start episodes in slots ``idx`` while the budget lasts; returns the new obs."""
            nonlocal budget, obs
            starting = np.zeros(n, bool)
            for i in idx:
                if budget <= 0:
                    break
                t[i] = 0
                length[i] = episode_length(budget, int((length - t).sum()), n, T, min_steps)
                budget -= length[i]
                skill[i] = skill_ids[rng.integers(len(skill_ids))]
                starting[i] = True
            rows = np.flatnonzero(starting)
            if seed is None and len(rows) == 0:
                return obs
            goal[rows] = sample_goals(rng, [SKILLS[skill[i]] for i in rows])
            timer[rows] = rng.integers(lo_steps, hi_steps + 1, size=len(rows))
            t_reset = time.perf_counter()
            new_obs, info = env.reset(seed=seed, options={"reset_mask": starting if seed is None else None,
                                                          "command": goal.copy()})  # fmt: skip
            result.env_s += time.perf_counter() - t_reset
            dyn[rows] = info["dynamics"][rows]
            for k in np.unique(skill[rows]):
                experts[SKILLS[k]].reset_envs(rows[skill[rows] == k])
            if obs is None:
                return new_obs
            for key in obs:
                obs[key][rows] = new_obs[key][rows]
            return obs

        obs = start(np.arange(n), seed=int(rng.integers(2**31)))
        obs = {k: np.array(v) for k, v in obs.items()}
        actions = np.zeros((n, 12), np.float32)
        while True:
            active = length > 0
            if not active.any():
                break
            if self.parent_pid is not None and os.getppid() != self.parent_pid:
                os._exit(1)  # the collector was killed: stop before writing anything more
            actions[:] = 0.0
            t_act = time.perf_counter()
            for k in np.unique(skill[active]):
                mask = active & (skill == k)
                actions[mask] = np.asarray(experts[SKILLS[k]].act(obs), np.float32)[mask]
            result.experts_s += time.perf_counter() - t_act
            rows = np.flatnonzero(active)
            buf_s[rows, t[rows]] = obs["robot_io"][rows]
            buf_g[rows, t[rows]] = obs["goal"][rows]
            buf_a[rows, t[rows]] = actions[rows]
            t[rows] += 1
            t_step = time.perf_counter()
            obs, _, terminated, _, info = env.step(actions)
            result.env_s += time.perf_counter() - t_step
            obs = {k: np.array(v) for k, v in obs.items()}
            result.env_steps += 1
            fell = active & terminated
            done = active & ~fell & (t >= length)
            for i in np.flatnonzero(done):
                L = int(length[i])
                self.staging.commit_episode(self.shard, attempt, seq["episode"], SKILLS[skill[i]], {
                    STATE: buf_s[i, :L], GOAL: buf_g[i, :L], ACTION: buf_a[i, :L], DYNAMICS: dyn[i]})  # fmt: skip
                seq["episode"] += 1
                result.episodes_committed += 1
                result.pairs_collected += L
                committed_before += L
                fault("commit")
            for i in np.flatnonzero(fell):
                self.staging.commit_fall(self.shard, attempt, seq["fall"], {
                    "attempt": attempt, "seq": seq["fall"], "skill": SKILLS[skill[i]], "length": int(t[i]),
                    "reserved": int(length[i]), "reason": str(info["fall_reason"][i]),
                    "dynamics": dyn[i].tolist()})  # fmt: skip
                seq["fall"] += 1
                result.falls += 1
                budget += int(length[i])
            tried = result.falls + result.episodes_committed
            if tried > 40 and result.falls > MAX_FALL_SHARE * tried:
                raise RuntimeError(f"shard {self.shard}: {result.falls} of {tried} episodes ended in a fall; "
                                   "the source experts are not fit to collect with (see docs/experts.md)")  # fmt: skip
            ended = done | fell
            length[ended] = 0
            t[ended] = 0
            skill[ended] = -1
            # New goals for running episodes whose timer ran out (Algorithm 1, line 8).
            running = length > 0
            timer[running] -= 1
            due = running & (timer <= 0)
            if due.any():
                rows = np.flatnonzero(due)
                goal[rows] = sample_goals(rng, [SKILLS[skill[i]] for i in rows])
                timer[rows] = rng.integers(lo_steps, hi_steps + 1, size=len(rows))
                env.set_commands(goal, due)
                obs["goal"][rows] = goal[rows].astype(np.float32)
            if budget > 0:
                obs = start(np.flatnonzero(length == 0))
            if self.on_progress is not None:
                self.on_progress(committed_before + int(t[length > 0].sum()))
        env.close()
        result.collect_s = time.perf_counter() - t0
        return result
