"""Collector speed (``diffuseloco collect``) against the raw env step rate, measured in one run.

    .venv/bin/python benchmarks/collect.py [--steps 50000] [--workers 2] [--num-envs 64]
        [--episode-steps 1000] [--probe-s 15] [--json OUT]

Two parts, back to back, each with ``--workers`` processes at once (the collector's
layout: one vector env per process with as many robots as the collector's workers will
use, ``cpus / workers`` physics threads, ``"dataset"`` randomization):

* ``probe`` (``--probe-s`` seconds, all processes at once): each alternates 20-step blocks of two
  vector envs, so that the machine's drifting load falls on both alike:
  ``standing``, zero actions (the raw env step rate, as ``benchmarks/env_step.py``), and
  ``walking``, the four source experts computing every action (each on the whole batch,
  as the collector runs them) with goals redrawn every 1-4 s: the rollout without
  recording. ``env.step`` and the experts are timed apart (walking robots cost more
  physics than standing ones: changing contacts);
* ``collect``: the real collector, ``--steps`` pairs into a temporary folder, timed
  until the last shard has collected (``collect_s``) and to the published dataset
  (``total_s``: plus LeRobot writing the shards, merging, and the start-up).

It prints the raw and walking robot-steps per second, the collector's pairs per second,
the time per pair of each stage, and an estimate for 1 M pairs. The machine is shared:
the load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor

from gym_legged.threads import one_blas_thread


@one_blas_thread  # as the collector's shards run their experts
def _probe(num_envs: int, threads: int, seconds: float, seed: int, barrier) -> dict:
    """Alternate 20-step blocks of a standing and a walking vector env for ``seconds``
    (starting when every probe process has warmed up: ``barrier``).

    Returns the robot-steps of each, and the seconds spent in ``env.step`` (standing,
    walking) and in the experts.
    """
    import gymnasium as gym
    import numpy as np

    import gym_legged  # noqa: F401
    from datasets_scripts.rollout import NO_RESAMPLING, sample_goals
    from gym_legged.go1.experts import make_expert
    from gym_legged.go1.skills import SKILLS

    def make():
        return gym.make_vec("Go1Locomotion-v0", num_envs=num_envs, num_threads=threads, randomization="dataset",
                            command_resample_interval=NO_RESAMPLING, max_episode_steps=2**62)  # fmt: skip

    standing, walking = make(), make()
    rng = np.random.default_rng(seed)
    skill = rng.integers(len(SKILLS), size=num_envs)
    goal = sample_goals(rng, [SKILLS[k] for k in skill])
    standing.reset(seed=seed)
    obs, _ = walking.reset(seed=seed, options={"command": goal})
    experts = {k: make_expert(SKILLS[k]) for k in range(len(SKILLS))}
    for e in experts.values():
        e.reset(num_envs)
    timer = rng.integers(50, 201, size=num_envs)
    zero = np.zeros((num_envs, 12), np.float32)
    actions = zero.copy()
    clock = {"standing": 0.0, "walking": 0.0, "experts": 0.0, "steps": 0}

    def walk():
        nonlocal obs
        t0 = time.perf_counter()
        for k, e in experts.items():
            mask = skill == k
            actions[mask] = e.act(obs)[mask]
        t1 = time.perf_counter()
        obs, _, terminated, _, _ = walking.step(actions)
        clock["experts"] += t1 - t0
        clock["walking"] += time.perf_counter() - t1
        timer[:] -= 1
        due = timer <= 0
        if due.any():
            goal[due] = sample_goals(rng, [SKILLS[k] for k in skill[due]])
            timer[due] = rng.integers(50, 201, size=int(due.sum()))
            walking.set_commands(goal, due)
            obs["goal"][due] = goal[due]
        if terminated.any():  # NEXT_STEP autoreset restarts them: clear their experts' state
            for e in experts.values():
                e.reset_envs(np.flatnonzero(terminated))

    def stand():
        t0 = time.perf_counter()
        standing.step(zero)
        clock["standing"] += time.perf_counter() - t0

    for _ in range(20):
        walk()
        stand()
    barrier.wait()
    clock.update(standing=0.0, walking=0.0, experts=0.0)
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        for _ in range(20):
            walk()
        for _ in range(20):
            stand()
        clock["steps"] += 20
    return {"robot_steps": clock["steps"] * num_envs, **{k: clock[k] for k in ("standing", "walking", "experts")}}


def _parallel(workers: int, num_envs: int, threads: int, seconds: float) -> dict[str, float]:
    """``workers`` probes at once: seconds per robot-step of each stage (their mean)."""
    ctx = multiprocessing.get_context("spawn")
    with ctx.Manager() as manager, ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        barrier = manager.Barrier(workers)
        results = list(pool.map(_probe, [num_envs] * workers, [threads] * workers, [seconds] * workers,
                                range(workers), [barrier] * workers))  # fmt: skip
    steps = sum(r["robot_steps"] for r in results)
    return {k: sum(r[k] for r in results) / steps for k in ("standing", "walking", "experts")}  # s per robot-step


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=50_000, help="pairs the collector collects")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--episode-steps", type=int, default=1000)
    p.add_argument("--probe-s", type=float, default=15.0, help="seconds of the standing/walking probe")
    p.add_argument("--json", default=None)
    args = p.parse_args()

    from datasets_scripts.collect import collect

    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:
        cpus = os.cpu_count() or 1
    threads = max(1, cpus // args.workers)
    load_before = os.getloadavg()
    # The probe runs as many robots per process as the collector's workers will (its share
    # of the pairs needs ceil(share / episode_steps) slots, at most --num-envs).
    slots = min(args.num_envs, -(-(args.steps // args.workers) // args.episode_steps))
    probe = _parallel(args.workers, slots, threads, args.probe_s)
    out = tempfile.mkdtemp(prefix="bench_collect_")
    try:
        report = collect(os.path.join(out, "ds"), steps=args.steps, workers=args.workers, num_envs=args.num_envs,
                         episode_steps=args.episode_steps, seed=0, progress=False)  # fmt: skip
    finally:
        shutil.rmtree(out, ignore_errors=True)
    load_after = os.getloadavg()

    st = report["stats"]
    shards = report["shards"]
    W = args.workers
    loop_s = sum(s["collect_s"] for s in shards)  # collection loops, summed over the workers (core-s)
    env_s = sum(s["env_s"] for s in shards)  # of which env.step and partial resets
    experts_s = sum(s["experts_s"] for s in shards)  # of which the experts
    write_s = sum(s["write_s"] - s["import_s"] for s in shards)  # LeRobot writing the shards (core-s)
    robot_steps = sum(s["env_steps"] * s["slots"] for s in shards)  # every slot of every step, recording or idle
    us = 1e6 / args.steps  # core-us per pair, per core-second
    fixed_s = report["total_s"] - (loop_s + write_s) / W  # start-up, imports, merge, publication
    breakdown = {
        "env.step, walking robots (incl. idle slots and falls)": env_s * us,
        "source experts (4, each on the whole batch)": experts_s * us,
        "collector's own work (recording, commits)": (loop_s - env_s - experts_s) * us,
        "collector loop, total": loop_s * us,
        "LeRobot writing the shards": write_s * us,
    }
    result = {
        "steps": args.steps, "workers": W, "num_envs": args.num_envs, "slots": slots, "threads_per_worker": threads,
        "cpus": cpus, "load_avg_before": load_before, "load_avg_after": load_after,
        "probe_standing_robot_steps_per_s": W / probe["standing"],
        "probe_walking_robot_steps_per_s": W / probe["walking"],
        "probe_experts_s_per_robot_step": probe["experts"],
        "collector_loop_pairs_per_s": W * args.steps / loop_s,
        "raw_env_robot_steps_per_s_in_the_loop": W * robot_steps / env_s,
        "recorded_share_of_robot_steps": args.steps / max(robot_steps, 1),
        "end_to_end_pairs_per_s": args.steps / report["total_s"],
        "collect_s": report["collect_s"], "total_s": report["total_s"], "fixed_s": fixed_s,
        "falls_dropped": st["falls_dropped"], "fall_pairs_dropped": st["fall_pairs_dropped"],
        "episodes": st["episodes"], "per_pair_core_us": breakdown,
        "estimated_1M_s": fixed_s + (breakdown["collector loop, total"] + breakdown["LeRobot writing the shards"]) / W,
    }  # fmt: skip
    r = result
    tried = st["falls_dropped"] + st["episodes"]
    print(f"machine: {cpus} CPUs, {W} workers x {slots} robots, {threads} physics thread(s) each; "
          f"load average {load_before[0]:.1f} before, {load_after[0]:.1f} after")  # fmt: skip
    print(f"probe, standing robots (zero action):      {r['probe_standing_robot_steps_per_s']:8,.0f} robot-steps/s")
    print(f"probe, walking robots (experts acting):    {r['probe_walking_robot_steps_per_s']:8,.0f} robot-steps/s "
          f"(env.step only; walking / standing cost {probe['walking'] / probe['standing']:.2f}x)")  # fmt: skip
    print(f"collector loop, {args.steps:,} pairs:          {r['collector_loop_pairs_per_s']:8,.0f} pairs/s")
    raw_in_loop = r["raw_env_robot_steps_per_s_in_the_loop"]
    print(f"  raw env rate inside the same loops:      {raw_in_loop:8,.0f} robot-steps/s; "
          f"recorded {r['recorded_share_of_robot_steps']:.0%} of them "
          f"(falls: {st['falls_dropped']} of {tried} episodes, {st['fall_pairs_dropped']:,} pairs)")  # fmt: skip
    print(f"end to end ({report['total_s']:.0f} s, {fixed_s:.0f} s of it start-up, imports, merge): "
          f"{r['end_to_end_pairs_per_s']:,.0f} pairs/s")  # fmt: skip
    print("core-us per pair:")
    for k, v in breakdown.items():
        print(f"  {k:<55} {v:7.0f}")
    print(f"1 M pairs at these rates: {r['estimated_1M_s'] / 60:.1f} min "
          f"({fixed_s:.0f} s fixed + (loop + writing) per pair x 1 M / {W} workers)")  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
