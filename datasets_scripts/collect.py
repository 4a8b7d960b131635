"""``diffuseloco collect``: the multi-skill offline dataset (Algorithm 1) as a LeRobot v3.0 dataset.

    diffuseloco collect --out DIR --steps N [--robot go1] [--skills S ...] [--no-randomization]
        [--workers W] [--num-envs N] [--episode-steps T] [--goal-interval LO HI]
        [--experts SET] [--residual SKILL=NPZ ...] [--repo-id local/go1] [--push-to-hub REPO] [--seed S]

(also ``python -m datasets_scripts.collect ...``). The work is split into ``W`` shards
(``N / W`` pairs each), collected by ``W`` processes, each with its own vector env of up
to ``--num-envs`` robot slots (:mod:`datasets_scripts.rollout`); each process commits
episode files to ``DIR/.collect`` and, when its shard is complete, writes the shard as a
LeRobot dataset; the parent then merges the shards in shard order with LeRobot's
``aggregate_datasets`` and moves the result into ``DIR`` (:mod:`datasets_scripts.staging`
documents the protocol). Killed at any moment, the same command resumes where the files
say it stopped. ``docs/datasets.md`` is the user's guide.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing
import os
import shlex
import shutil
import sys
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from datasets_scripts.staging import RETIRED, STAGE, STAGING_VERSION, CollectPlan, Manifest, Staging
from gym_legged.go1.skills import SKILLS

ROBOTS = ("go1",)
DEFAULT_STEPS = 1_000_000
DEFAULT_EPISODE_STEPS = 1000
DEFAULT_GOAL_INTERVAL = (1.0, 4.0)
DEFAULT_NUM_ENVS = 64
DEFAULT_REPO_ID = "local/go1"


class CollectionInterrupted(RuntimeError):
    """A worker died or the run was stopped; the same command resumes it."""


# --------------------------------------------------------------------------- validation
def make_plan(steps: int, skills: Sequence[str] | None, randomization: bool, workers: int, episode_steps: int,
              goal_interval: Sequence[float], seed: int, robot: str, residuals: Mapping[str, str | Path] | None = None,
              expert_set: str = "shipped") -> CollectPlan:  # fmt: skip
    """A validated :class:`CollectPlan`; ValueError naming the problem and the fix.

    ``expert_set`` (a name of :data:`~gym_legged.go1.experts.EXPERT_SETS`) rolls the skills
    out with that set's residuals; ``residuals`` (``--residual``) replace single ones on top.
    """
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}; valid robots: {list(ROBOTS)}")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"--steps must be a positive number of (state, action, goal) pairs, got {steps!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"--workers must be at least 1, got {workers!r}")
    skills = list(SKILLS) if skills is None else list(skills)
    if not skills:
        raise ValueError(f"--skills needs at least one skill; valid skills: {list(SKILLS)}")
    unknown = [s for s in skills if s not in SKILLS]
    if unknown:
        raise ValueError(f"unknown skill(s) {unknown}; valid skills: {list(SKILLS)}")
    dup = sorted(s for s, c in Counter(skills).items() if c > 1)
    if dup:
        raise ValueError(f"skill(s) {dup} listed more than once in --skills; list each once")
    if isinstance(episode_steps, bool) or not isinstance(episode_steps, int) or episode_steps < 1:
        raise ValueError(f"--episode-steps must be a positive number of control steps, got {episode_steps!r}")
    try:
        lo, hi = (float(v) for v in goal_interval)
    except (TypeError, ValueError):
        raise ValueError(f"--goal-interval must be two numbers LO HI (s), got {goal_interval!r}") from None
    if not (0.02 <= lo <= hi < 1e5):
        raise ValueError(f"--goal-interval must satisfy 0.02 <= LO <= HI (seconds), got {lo:g} {hi:g}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"--seed must be a non-negative integer, got {seed!r}")
    from gym_legged.go1.experts import EXPERT_SETS

    if expert_set not in EXPERT_SETS:
        raise ValueError(f"--experts {expert_set!r}: unknown expert set; valid sets: {list(EXPERT_SETS)}")
    files = {} if expert_set == "shipped" else set_residuals(expert_set, skills)
    for skill, path in (residuals or {}).items():
        if skill not in skills:
            raise ValueError(f"--residual {skill}=... names a skill this collection does not roll out; "
                             f"collected skills: {skills} (add it to --skills, or drop the --residual)")  # fmt: skip
        path = Path(path).expanduser()
        if not path.is_file():
            raise ValueError(f"--residual {skill}={str(path)!r}: no such file; give the .npz that "
                             "diffuseloco train-experts --residual-dir wrote (DIR/<skill>.npz)")  # fmt: skip
        files[skill] = str(path.resolve())  # absolute: the workers and a resume may run elsewhere
    return CollectPlan(steps=steps, skills=tuple(skills), randomization="dataset" if randomization else "friction_only",
                       episode_steps=episode_steps, goal_interval=(lo, hi), seed=seed,
                       shards=min(workers, steps), robot=robot, residuals=tuple(sorted(files.items())))  # fmt: skip


def set_residuals(name: str, skills: Sequence[str]) -> dict[str, str]:
    """The expert set ``name``'s residual file of each of ``skills``, absolute, as a plan records them."""
    from gym_legged.go1.experts import expert_set_files

    return {s: str(p.resolve()) for s, p in expert_set_files(name, skills).items()}


def parse_residuals(values: Sequence[str] | None) -> dict[str, str]:
    """``--residual SKILL=NPZ`` values as ``{skill: path}``; ValueError naming a malformed one."""
    out: dict[str, str] = {}
    for v in values or ():
        skill, sep, path = v.partition("=")
        if not sep or not skill or not path:
            raise ValueError(f"--residual takes SKILL=NPZ (e.g. pace=outputs/r/pace.npz), got {v!r}")
        if skill not in SKILLS:
            raise ValueError(f"--residual {v!r}: unknown skill {skill!r}; valid skills: {list(SKILLS)}")
        if skill in out:
            raise ValueError(f"--residual names {skill!r} twice; give one file per skill")
        out[skill] = path
    return out


def check_repo_id(repo_id: str, flag: str) -> str:
    from huggingface_hub.utils import HFValidationError, validate_repo_id

    try:
        validate_repo_id(repo_id)
    except HFValidationError as e:
        raise ValueError(f"{flag} {repo_id!r} is not a valid repo id (e.g. 'user/go1_dataset'): {e}") from None
    if "/" not in repo_id:
        raise ValueError(f"{flag} must be 'owner/name' (e.g. 'local/go1' or 'user/go1_dataset'), got {repo_id!r}")
    return repo_id


def inspect_out(out: Path) -> tuple[str, Any]:
    """What ``out`` holds: ``("new", None)``, ``("resume", Manifest)`` or ``("complete",
    description)``; ValueError (touching nothing) for anything else."""
    from datasets_scripts.lerobot_io import read_description

    if not out.exists():
        return "new", None
    if not out.is_dir():
        raise ValueError(f"--out {str(out)!r} is a file, not a folder; choose a new --out")
    staging = Staging(out)
    if staging.manifest_path.is_file():
        try:
            manifest = staging.read_manifest()
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(
                f"{str(staging.manifest_path)!r} is unreadable ({e}); delete {str(out)!r} to start over"
            ) from None
        return "resume", manifest
    description = read_description(out)
    if description is not None and not staging.root.exists():
        return "complete", description
    entries = sorted(p.name for p in out.iterdir() if not p.name.startswith(f"{STAGE}.new-") and p.name != RETIRED)
    if not entries:
        return "new", None
    shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
    raise ValueError(
        f"--out {str(out)!r} already exists and is neither a DiffuseLoco dataset nor a collection to resume "
        f"(it holds: {shown}); choose a new --out (a folder that does not exist or is empty), or remove that folder"
    )


def command_line(out: Path, plan: CollectPlan, repo_id: str) -> str:
    """The ``diffuseloco collect`` command that makes this plan (for the card and the report)."""
    args = ["diffuseloco", "collect", "--out", str(out), "--steps", str(plan.steps), "--robot", plan.robot,
            "--skills", *plan.skills, "--workers", str(plan.shards), "--episode-steps", str(plan.episode_steps),
            "--goal-interval", f"{plan.goal_interval[0]:g}", f"{plan.goal_interval[1]:g}", "--seed", str(plan.seed),
            "--repo-id", repo_id]  # fmt: skip
    if plan.randomization == "friction_only":
        args.append("--no-randomization")
    from gym_legged.go1.experts import EXPERT_SETS

    residuals = dict(plan.residuals)
    for name in EXPERT_SETS:
        if name != "shipped" and residuals == set_residuals(name, plan.skills):  # a whole set, as its flag
            args += ["--experts", name]
            residuals = {}
            break
    for skill, path in residuals.items():
        args += ["--residual", f"{skill}={path}"]
    return shlex.join(args)


# --------------------------------------------------------------------------- workers
_progress: dict[str, Any] = {}


def _init_worker(collected, written, collect_done, parent_pid: int) -> None:
    _progress.update(collected=collected, written=written, collect_done=collect_done, parent_pid=parent_pid)


def _shard_job(out: str, plan_json: dict, repo_id: str, shard: int, num_envs: int, num_threads: int) -> dict:
    """Collect shard ``shard`` (what it lacks) and write it as a LeRobot dataset (worker process)."""
    from datasets_scripts.lerobot_io import fsync_and_rename, write_shard
    from datasets_scripts.rollout import ShardCollector, fault

    staging = Staging(Path(out))
    plan = CollectPlan.from_json(plan_json)
    collected, written = _progress["collected"], _progress["written"]
    with staging.shard_lock(shard):
        collector = ShardCollector(staging, plan, shard, num_envs=num_envs, num_threads=num_threads,
                                   on_progress=lambda v: collected.__setitem__(shard, v),
                                   parent_pid=_progress["parent_pid"])  # fmt: skip
        result = collector.run()
        collected[shard] = plan.quotas()[shard]
        _progress["collect_done"][shard] = time.time()
        final = staging.shard_dataset(shard)
        t0 = time.perf_counter()
        import lerobot.datasets.lerobot_dataset  # noqa: F401  (timed apart: seconds on a busy machine)

        result.import_s = time.perf_counter() - t0
        if not final.exists():
            records = staging.committed(shard)
            tmp = final.with_name(final.name + ".tmp")
            shutil.rmtree(tmp, ignore_errors=True)

            def on_episode(frames: int) -> None:
                written[shard] += frames
                fault("write")
                if os.getppid() != _progress["parent_pid"]:
                    os._exit(1)

            written[shard] = 0
            write_shard(records, tmp, repo_id, on_episode=on_episode)
            fsync_and_rename(tmp, final)
        written[shard] = plan.quotas()[shard]
        result.write_s = time.perf_counter() - t0
    return result.__dict__


# --------------------------------------------------------------------------- the report
def ledger_stats(staging: Staging, plan: CollectPlan) -> dict[str, Any]:
    """Counts of the committed and dropped episodes, from the staging files."""
    records = [r for k in range(plan.shards) for r in staging.committed(k)]
    falls = [f for k in range(plan.shards) for f in staging.falls_of(k)]
    ep, pairs = Counter(r.skill for r in records), Counter()
    for r in records:
        pairs[r.skill] += r.length
    return {
        "pairs": sum(r.length for r in records),
        "episodes": len(records),
        "episodes_by_skill": {s: ep[s] for s in plan.skills},
        "pairs_by_skill": {s: pairs[s] for s in plan.skills},
        "truncated_episodes": sum(r.length < plan.episode_steps for r in records),
        "falls_dropped": len(falls),
        "fall_pairs_dropped": sum(f["length"] for f in falls),
        "falls_by_skill": {s: sum(f["skill"] == s for f in falls) for s in plan.skills},
        "falls_by_reason": dict(sorted(Counter(f["reason"] for f in falls).items())),
    }


def describe(manifest: Manifest, stats: dict[str, Any]) -> dict[str, Any]:
    """The ``info.json["diffuseloco"]`` entry."""
    from datasets_scripts.lerobot_io import randomization_description, software_versions

    plan = manifest.plan
    return {
        "format": 1,
        "skills": list(SKILLS),
        "plan": plan.to_json(),
        "repo_id": manifest.repo_id,
        "command": manifest.command,
        "created": manifest.created,
        "experts": manifest.extra["experts"],
        "randomization": randomization_description(plan.randomization),
        "goal": {"interval_s": list(plan.goal_interval), "sampling": "uniform in the expert's command range"},
        "falls": "episodes that end in a fall are dropped (a fall is not a demonstration) and counted in stats",
        "stats": stats,
        "software": software_versions(),
    }


# --------------------------------------------------------------------------- the job
def collect(out: str | Path, steps: int = DEFAULT_STEPS, skills: Sequence[str] | None = None,
            randomization: bool = True, workers: int = 1, num_envs: int = DEFAULT_NUM_ENVS,
            episode_steps: int = DEFAULT_EPISODE_STEPS, goal_interval: Sequence[float] = DEFAULT_GOAL_INTERVAL,
            seed: int = 0, repo_id: str = DEFAULT_REPO_ID, push_to_hub: str | None = None, robot: str = "go1",
            residuals: Mapping[str, str | Path] | None = None, expert_set: str = "shipped",
            progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """Collect (or resume, or find finished) the dataset at ``out``; push it if asked.

    Returns a report: ``out``, ``status`` (``"collected"`` or ``"already complete"``),
    ``stats`` (pairs, episodes, per-skill counts, falls dropped, ...), ``pairs_this_run``,
    ``collect_s`` (until the last shard finished collecting), ``total_s``,
    ``pairs_per_s`` (this run's pairs over ``collect_s``), ``pushed`` (repo id or None).
    ``residuals`` maps a skill to a residual file its expert rolls out in place of the
    shipped one (:func:`~gym_legged.go1.experts.make_expert`), ``expert_set`` names a set
    of residuals for every skill (``"2026-12-15"``: the default policy's dataset's experts);
    the dataset records each file's sha256 with the other experts' files. Raises ValueError
    on bad input before touching anything.
    """
    t_start = time.perf_counter()
    out = Path(out)
    plan = make_plan(steps, skills, randomization, workers, episode_steps, goal_interval, seed, robot, residuals,
                     expert_set)  # fmt: skip
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"--num-envs must be at least 1, got {num_envs!r}")
    check_repo_id(repo_id, "--repo-id")
    if push_to_hub is not None:
        check_repo_id(push_to_hub, "--push-to-hub")
    state, found = inspect_out(out)
    report: dict[str, Any] = {"out": str(out), "pushed": None, "pairs_this_run": 0}
    if state == "complete":
        stored = CollectPlan.from_json(found["plan"])
        diff = stored.differences(plan)
        if diff:
            raise ValueError(
                f"--out {str(out)!r} holds a finished dataset made with other settings ({'; '.join(diff)}); "
                f"choose a new --out, or rerun with the settings of: {found['command']}"
            )
        shutil.rmtree(out / RETIRED, ignore_errors=True)  # a kill during the final delete leaves it behind
        report.update(status="already complete", stats=found["stats"], collect_s=0.0, pairs_per_s=0.0)
    else:
        from datasets_scripts.lerobot_io import expert_description

        experts = expert_description(plan.skills, plan.residual_files())
        if state == "resume":
            manifest = found
            if manifest.version != STAGING_VERSION:
                raise ValueError(f"{str(out)!r} was staged by another version of collect; delete it to start over")
            diff = manifest.plan.differences(plan)
            if diff:
                raise ValueError(
                    f"--out {str(out)!r} holds an unfinished collection with other settings ({'; '.join(diff)}); "
                    f"resume it with: {manifest.command}  (or choose a new --out)"
                )
            stored_experts = manifest.extra.get("experts")
            if stored_experts != experts:
                changed = [s for s in plan.skills if (stored_experts or {}).get(s) != experts.get(s)]
                raise ValueError(
                    f"the source experts {changed} changed since the collection in {str(out)!r} started; finish it "
                    "with the original experts (their parameters are in .collect/manifest.json) or choose a new --out"
                )
            plan = manifest.plan  # the stored number of shards
        else:
            manifest = Manifest(
                plan,
                repo_id,
                command_line(out, plan, repo_id),
                datetime.now(UTC).isoformat(timespec="seconds"),
                extra={"experts": experts},
            )
            Staging(out).create(manifest)
        report.update(_run(Staging(out), manifest, workers, num_envs, progress))
        report["status"] = "collected"
    if push_to_hub is not None:
        from datasets_scripts.lerobot_io import push

        try:
            push(out, push_to_hub)
        except Exception as e:
            raise CollectionInterrupted(
                f"the dataset is complete at {str(out)!r} but the push to {push_to_hub!r} failed ({e}); "
                "rerun the same command to push it (nothing is collected again)"
            ) from e
        report["pushed"] = push_to_hub
    report["total_s"] = time.perf_counter() - t_start
    return report


def _run(staging: Staging, manifest: Manifest, workers: int, num_envs: int, progress: bool) -> dict[str, Any]:
    """Collect every shard's remainder, write the shards, merge, publish (holding the lock)."""
    from tqdm import tqdm

    from datasets_scripts.lerobot_io import fsync_and_rename, merge_shards
    from datasets_scripts.rollout import fault

    plan = manifest.plan
    quotas = plan.quotas()
    t0 = time.time()
    with staging.lock():
        staging.prepare()
        ctx = multiprocessing.get_context("spawn")
        have = [sum(r.length for r in staging.committed(k)) for k in range(plan.shards)]
        done = [staging.shard_dataset(k).exists() for k in range(plan.shards)]
        collected = ctx.RawArray("q", have)
        written = ctx.RawArray("q", [q if d else 0 for q, d in zip(quotas, done)])
        collect_done = ctx.RawArray("d", plan.shards)
        pending = [k for k in range(plan.shards) if not done[k]]
        results: list[dict] = []
        if pending:
            procs = min(workers, len(pending))
            try:
                cpus = len(os.sched_getaffinity(0))
            except AttributeError:
                cpus = os.cpu_count() or 1
            threads = max(1, cpus // procs)
            bars = [tqdm(total=plan.steps, initial=sum(collected), unit="pair", unit_scale=True, desc="collect",
                         disable=not progress, position=0, smoothing=0.1),
                    tqdm(total=plan.steps, initial=sum(written), unit="pair", unit_scale=True, desc="write",
                         disable=not progress, position=1, smoothing=0.1)]  # fmt: skip
            try:
                with cf.ProcessPoolExecutor(
                    max_workers=procs,
                    mp_context=ctx,
                    initializer=_init_worker,
                    initargs=(collected, written, collect_done, os.getpid()),
                ) as pool:
                    futures = [pool.submit(_shard_job, str(staging.out), plan.to_json(), manifest.repo_id, k,
                                           num_envs, threads) for k in pending]  # fmt: skip
                    while True:
                        finished, running = cf.wait(futures, timeout=0.25, return_when=cf.FIRST_EXCEPTION)
                        for bar, arr in zip(bars, (collected, written)):
                            bar.update(sum(arr) - bar.n)
                        for f in finished:
                            if f.exception() is not None:
                                for g in futures:
                                    g.cancel()
                                raise f.exception()
                        if not running:
                            break
                    results = [f.result() for f in futures]
            except cf.process.BrokenProcessPool as e:
                raise CollectionInterrupted(
                    f"a collector process died ({e}); the committed episodes are kept: rerun the same command to resume"
                ) from None
            finally:
                for bar in bars:
                    bar.close()
        collect_s = max([v - t0 for v in collect_done if v > 0], default=0.0)
        stats = ledger_stats(staging, plan)
        if stats["pairs"] != plan.steps:
            raise RuntimeError(f"the shards hold {stats['pairs']} pairs, not {plan.steps}; the staging was altered")
        if not staging.merged.exists():
            tmp = staging.root / "merged.tmp"
            shutil.rmtree(tmp, ignore_errors=True)
            merge_shards([staging.shard_dataset(k) for k in range(plan.shards)], tmp, manifest.repo_id,
                         describe(manifest, stats), progress=progress)  # fmt: skip
            fault("merge")
            fsync_and_rename(tmp, staging.merged)
        staging.publish(fault)
    this_run = sum(r["pairs_collected"] for r in results)
    return {
        "stats": stats,
        "pairs_this_run": this_run,
        "falls_this_run": sum(r["falls"] for r in results),
        "collect_s": collect_s,
        "pairs_per_s": this_run / collect_s if collect_s > 0 else 0.0,
        "shards": results,
    }


def print_report(report: dict[str, Any]) -> None:
    st = report["stats"]
    print(f"{report['status']}: {st['pairs']:,} pairs in {st['episodes']:,} episodes at {report['out']}")
    for s, n in st["episodes_by_skill"].items():
        print(f"  {s:<11} {n:>6,} episodes {st['pairs_by_skill'][s]:>10,} pairs {st['falls_by_skill'][s]:>5,} falls")
    print(f"  episodes dropped for a fall: {st['falls_dropped']:,} ({st['fall_pairs_dropped']:,} pairs)"
          f"{' by reason ' + json.dumps(st['falls_by_reason']) if st['falls_dropped'] else ''}; "
          f"episodes shortened to fit the size: {st['truncated_episodes']}")  # fmt: skip
    if report["pairs_this_run"]:
        print(f"  this run: {report['pairs_this_run']:,} pairs collected in {report['collect_s']:.1f} s "
              f"({report['pairs_per_s']:,.0f} pairs/s), {report['total_s']:.1f} s in all")  # fmt: skip
    if report["pushed"]:
        print(f"  pushed to https://huggingface.co/datasets/{report['pushed']}")


# --------------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``collect`` options (shared by ``diffuseloco collect`` and ``python -m datasets_scripts.collect``)."""
    p.add_argument("--out", required=True, help="dataset folder (must not exist, be empty, or be a run to resume)")
    p.add_argument("--steps", type=int, default=DEFAULT_STEPS, help=f"(s, a, g) pairs (default {DEFAULT_STEPS:,})")
    p.add_argument("--robot", default="go1", help=f"robot: {', '.join(ROBOTS)} (default go1)")
    p.add_argument("--skills", nargs="+", default=None, metavar="SKILL",
                   help=f"experts (default all: {' '.join(SKILLS)})")  # fmt: skip
    p.add_argument("--no-randomization", action="store_true",
                   help="the paper's 'w/o Rand': randomize ground friction only (preset friction_only)")  # fmt: skip
    p.add_argument("--workers", type=int, default=1, help="processes, each with its own vector env (default 1)")
    p.add_argument("--num-envs", type=int, default=DEFAULT_NUM_ENVS,
                   help=f"robot slots per worker's vector env (default {DEFAULT_NUM_ENVS})")  # fmt: skip
    p.add_argument("--episode-steps", type=int, default=DEFAULT_EPISODE_STEPS,
                   help=f"episode length T in 50 Hz steps (default {DEFAULT_EPISODE_STEPS} = 20 s)")  # fmt: skip
    p.add_argument("--goal-interval", type=float, nargs=2, default=DEFAULT_GOAL_INTERVAL, metavar=("LO", "HI"),
                   help="seconds between goal draws, uniform (default 1 4)")  # fmt: skip
    p.add_argument("--experts", default="shipped", metavar="SET",
                   help="the experts' residuals: shipped (default; docs/experts.md) or 2026-12-15 (the experts "
                   "whose collection trained the default policy, docs/policy.md)")  # fmt: skip
    p.add_argument("--residual", action="append", default=None, metavar="SKILL=NPZ",
                   help="roll SKILL's expert out with this residual file in place of the shipped one (e.g. one "
                   "that train-experts --residual-dir wrote); repeat for several skills")  # fmt: skip
    p.add_argument("--repo-id", default=DEFAULT_REPO_ID, help=f"the dataset's repo id (default {DEFAULT_REPO_ID})")
    p.add_argument("--push-to-hub", default=None, metavar="REPO", help="upload the finished dataset to this Hub repo")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run_cli(args: argparse.Namespace) -> int:
    """Run ``collect`` from parsed arguments; ValueError for bad input (exit 2 in the CLI)."""
    try:
        report = collect(args.out, steps=args.steps, skills=args.skills, randomization=not args.no_randomization,
                         workers=args.workers, num_envs=args.num_envs, episode_steps=args.episode_steps,
                         goal_interval=args.goal_interval, seed=args.seed, repo_id=args.repo_id,
                         push_to_hub=args.push_to_hub, robot=args.robot, residuals=parse_residuals(args.residual),
                         expert_set=args.experts, progress=not args.quiet)  # fmt: skip
    except (CollectionInterrupted, KeyboardInterrupt) as e:
        why = str(e) or "interrupted; the committed episodes are kept: rerun the same command to resume"
        print(f"diffuseloco collect: {why}", file=sys.stderr)
        return 1
    print_report(report)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m datasets_scripts.collect", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run_cli(args)
    except ValueError as e:
        print(f"collect: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
