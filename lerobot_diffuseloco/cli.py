"""The ``diffuseloco`` command. Subcommands are added here as the pipeline lands."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _demo(args: argparse.Namespace) -> int:
    from lerobot_diffuseloco.demo import print_report, run_demo

    report = run_demo(Path(args.out), seconds=args.seconds, num_envs=args.num_envs, seed=args.seed,
                      randomization=args.randomization)  # fmt: skip
    print_report(report)
    print(f"report: {Path(args.out) / 'report.json'}")
    if args.expert_trials > 0:
        from lerobot_diffuseloco.demo import evaluate_experts
        from lerobot_diffuseloco.evaluation import print_table

        results = evaluate_experts(Path(args.out), trials=args.expert_trials, seed=args.seed)
        for r in results:
            print_table(r)
        print(f"experts: {Path(args.out) / 'experts.json'}, {Path(args.out) / 'experts.png'}")
    if args.policy_trials > 0:
        from lerobot_diffuseloco.demo import print_control, run_default_policy
        from lerobot_diffuseloco.evaluation import print_table

        report = run_default_policy(Path(args.out), trials=args.policy_trials, seed=args.seed)
        print_table(report["evaluation"])
        print_control(report["control"])
        print(f"default policy: {Path(args.out) / 'default_policy.json'}")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from lerobot_diffuseloco import evaluation as ev

    out = Path(args.json) if args.json else None
    if out is not None:  # fail now, not after the whole evaluation
        if out.is_dir():
            raise ValueError(f"--json must be a file path, got the directory {str(out)!r}")
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ValueError(f"--json: cannot create the folder {str(out.parent)!r}: {e.strerror}") from e
    overrides = _parse_overrides(args.override)
    result = ev.evaluate(args.policy, env_id=args.env, tasks=args.tasks, trials=args.trials,
                         condition=args.condition, seed=args.seed, workers=args.workers,
                         overrides=overrides)  # fmt: skip
    ev.print_table(result)
    if out is not None:
        print(f"results: {ev.write_json(result, out)}")
    return 0


def _parse_overrides(items: list[str] | None) -> dict:
    """``KEY=VALUE`` pairs of ``eval --override``: a number, or ``LOW,HIGH`` for a range."""
    out: dict = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        try:
            if not sep or not key:
                raise ValueError
            values = [float(v) for v in text.split(",")]
            if len(values) > 2:
                raise ValueError
        except ValueError:
            raise ValueError(
                f"--override {item!r}: write KEY=VALUE, VALUE a number or LOW,HIGH (e.g. sensor_noise_scale=0, "
                f"friction_range=0.5,1.0)"
            ) from None
        out[key] = tuple(values) if len(values) == 2 else values[0]
    return out


def _skill_file(flag: str, folder: str | None, skill: str, hint: str) -> Path | None:
    """``folder/<skill>.npz`` for ``flag``; a clear error (ending with ``hint``) when it is missing."""
    if folder is None:
        return None
    path = Path(folder) / f"{skill}.npz"
    if not path.is_file():
        raise ValueError(f"{flag} {folder}: no {path.name} there{hint}")
    return path


def _init_from(folder: str | None, skill: str) -> Path | None:
    return _skill_file("--init-from", folder, skill, " (a folder of trained residuals, e.g. the shipped "
                       "gym_legged/go1/residuals)")  # fmt: skip


def _estimator_file(folder: str | None, skill: str) -> Path | None:
    return _skill_file("--estimator", folder, skill, f"; fit one with diffuseloco fit-estimator --skills {skill} "
                       f"--out {folder}")  # fmt: skip


def _check_not_depended_on(path: Path, skill: str, residual_dir: Path) -> None:
    """Refuse to overwrite the estimator file that the skill's residual in ``residual_dir`` was trained on."""
    import hashlib

    from gym_legged.go1.residual import load_residual, residual_path

    source = residual_path(skill, residual_dir)
    if not (path.is_file() and source.is_file()):
        return
    record = load_residual(source).meta.get("estimator") or {}
    if record.get("sha256") == hashlib.sha256(path.read_bytes()).hexdigest():
        raise ValueError(
            f"{path} is the estimator the {skill} residual in {residual_dir} was trained on, and that expert runs "
            f"only with it; write the new one elsewhere (--out DIR), then retrain the residual on it "
            f"(diffuseloco train-experts --skills {skill} --estimator DIR) and copy both in"
        )


def _fit_estimator(args: argparse.Namespace) -> int:
    from gym_legged.go1.estimator import estimator_path, fit_estimator
    from gym_legged.go1.skills import check_skill

    for skill in args.skills:
        check_skill(skill)
        _check_not_depended_on(estimator_path(skill, Path(args.out)), skill, Path(args.residual_dir))
    for skill in args.skills:
        est = fit_estimator(skill, batches=args.batches, num_envs=args.robots, steps=args.steps, window=args.window,
                            seed=args.seed, residual_dir=Path(args.residual_dir))  # fmt: skip
        path = est.save(estimator_path(skill, Path(args.out)))
        print(f"{skill}: {est.meta['samples']:,} samples, window {est.window} -> {path}")
    return 0


def _distill_expert(args: argparse.Namespace) -> int:
    from gym_legged.go1.distill import distill
    from gym_legged.go1.skills import check_skill

    for skill in args.skills:
        check_skill(skill)
    teachers = {s: _skill_file("--teacher", args.teacher, s, " (a folder of trained residuals, e.g. "
                               "gym_legged/go1/residuals/teachers)") for s in args.skills}  # fmt: skip
    for skill in args.skills:
        result = distill(skill, Path(args.work_dir), out_dir=Path(args.residual_dir), teacher=teachers[skill],
                         history=args.history, rounds=args.rounds, num_envs=args.robots,
                         round_s=args.round_seconds, grad_steps=args.grad_steps, seed=args.seed,
                         randomization=args.randomization, residual_scale=args.residual_scale,
                         push_interval=args.push_interval, push_velocity=args.push_velocity,
                         fall_weight=args.fall_weight, overrides=_parse_overrides(args.override),
                         teacher_true_velocity=args.teacher_true_velocity, threads=args.threads,
                         device=args.device)  # fmt: skip
        print(f"{skill}: {result['rounds']} rounds, {result['seconds_this_run']:.0f} s this run -> {result['out']}")
    return 0


def _ensemble_residuals(args: argparse.Namespace) -> int:
    from gym_legged.go1.residual import ResidualEnsemble, load_residual, residual_path, valid_weight

    out = Path(args.out)
    if args.unpack is not None:
        if args.members or args.weights:
            raise ValueError("--unpack takes one ensemble file and no member files or --weights; pass one or the other")
        ens = ResidualEnsemble.load(Path(args.unpack))
        for k, m in enumerate(ens.members):
            path = m.save(residual_path(ens.meta["skill"], out / f"m{k}"))
            print(f"member {k} ({m.digest[:8]}, {m.meta.get('steps', 0):,} steps) -> {path}")
        return 0
    if len(args.members) < 2:
        raise ValueError(f"an ensemble needs at least two residual files, got {len(args.members)}")
    if args.weights is not None and len(args.weights) != len(args.members):
        raise ValueError(f"--weights needs one weight per residual file: {len(args.members)} files, "
                         f"{len(args.weights)} weights")  # fmt: skip
    if args.weights is not None and not all(valid_weight(w) for w in args.weights):
        raise ValueError(f"--weights must be positive numbers, one per residual file, got {args.weights}")
    file_weights = args.weights or [1.0] * len(args.members)
    members, sources, weights = [], [], []
    for f, w in zip(args.members, file_weights):  # an ensemble file joins as its members, sharing its weight
        res = load_residual(Path(f))
        parts = res.members if isinstance(res, ResidualEnsemble) else [res]
        inner = res.weights if isinstance(res, ResidualEnsemble) and res.weights else [1 / len(parts)] * len(parts)
        members += parts
        sources += [str(f)] if len(parts) == 1 else [f"{f} member {k}" for k in range(len(parts))]
        weights += [w * v for v in inner]
    ens = ResidualEnsemble(members, sources=sources, weights=weights)
    ens.save(out)
    print(f"{ens.meta.get('skill', '?')}: {len(members)} residuals ({', '.join(m.digest[:8] for m in members)}"
          f"{', weights ' + ' '.join(f'{w:.3f}' for w in ens.weights) if ens.weights else ''}) -> {out}")  # fmt: skip
    return 0


#: train-experts options that a recipe sets for each run (so --reproduce refuses them).
_RECIPE_FLAGS = {"steps": "--steps", "seed": "--seed", "robots_rl": "--robots-rl", "randomization": "--randomization",
                 "push_interval": "--push-interval", "residual_scale": "--residual-scale", "gamma": "--gamma",
                 "tracking_weight": "--tracking-weight", "contact_weight": "--contact-weight",
                 "history": "--history", "estimator": "--estimator", "init_from": "--init-from",
                 "sensor_noise_scale": "--sensor-noise-scale",
                 "privileged_velocity": "--privileged-velocity", "velocity_noise": "--velocity-noise",
                 "physics_dt": "--physics-dt"}  # fmt: skip


def _reproduce(args: argparse.Namespace) -> int:
    from gym_legged.go1.experts import RESIDUAL_DIR
    from gym_legged.go1.recipes import load_recipes, recipe_steps, reproduce
    from gym_legged.go1.residual import residual_path

    defaults = build_parser().parse_args(["train-experts"])
    given = [flag for key, flag in _RECIPE_FLAGS.items() if getattr(args, key) != getattr(defaults, key)]
    if args.method != "residual":
        given.append("--method")
    if given:
        raise ValueError(f"--reproduce takes every run's options from its recipe; drop {' '.join(given)} (only "
                         f"--skills, --work-dir, --residual-dir, --threads, --update-threads and --device "
                         f"apply)")  # fmt: skip
    recipes = load_recipes(Path(args.reproduce))
    missing = [s for s in args.skills if s not in recipes]
    if missing:
        raise ValueError(f"{args.reproduce} has no recipe for {missing} (it has {sorted(recipes)})")
    for skill in args.skills:
        r = recipes[skill]
        students = f", {len(r['distill'])} student(s) of them" if "distill" in r else ""
        print(f"{skill}: {len(r['runs'])} run(s), {recipe_steps(r):,} env steps{students} -> "
              f"{residual_path(skill, Path(args.residual_dir))}")  # fmt: skip
    for skill in args.skills:
        report = reproduce(skill, Path(args.work_dir), Path(args.residual_dir), recipes=recipes,
                           compare_with=residual_path(skill, RESIDUAL_DIR), threads=args.threads,
                           device=args.device, update_threads=args.update_threads)  # fmt: skip
        same = report["identical"]
        verdict = ("no shipped file to compare with" if same is None else
                   "bit for bit the shipped residual" if all(same.values()) else
                   f"differs from the shipped residual (runs {', '.join(n for n, v in same.items() if not v)}: "
                   "a run resumed from a checkpoint, or older code or another machine computing other numbers; "
                   "measure both with diffuseloco eval)")  # fmt: skip
        print(f"{skill}: {report['steps']:,} env steps, {report['seconds']:.0f} s -> {report['out']}: {verdict}")
    return 0


def _train_experts(args: argparse.Namespace) -> int:
    from gym_legged.go1 import tune
    from gym_legged.go1.skills import check_skill

    for skill in args.skills:
        check_skill(skill)
    if args.reproduce is not None:
        return _reproduce(args)
    if args.method == "residual":
        from gym_legged.go1 import residual_train

        for skill in args.skills:
            result = residual_train.train(skill, Path(args.work_dir), out_dir=Path(args.residual_dir), steps=args.steps,
                                    num_envs=args.robots_rl, seed=args.seed, randomization=args.randomization,
                                    threads=args.threads, device=args.device,
                                    update_threads=args.update_threads, push_interval=args.push_interval,
                                    init_from=_init_from(args.init_from, skill),
                                    residual_scale=args.residual_scale, gamma=args.gamma,
                                    tracking_weight=args.tracking_weight,
                                    contact_weight=args.contact_weight, history=args.history,
                                    estimator=_estimator_file(args.estimator, skill),
                                    sensor_noise_scale=args.sensor_noise_scale,
                                    privileged_velocity=args.privileged_velocity,
                                    velocity_noise=args.velocity_noise, physics_dt=args.physics_dt)  # fmt: skip
            print(f"{skill}: {result['steps']:,} env steps, {result['seconds_this_run']:.0f} s this run -> "
                  f"{result['out']}")  # fmt: skip
        return 0
    for skill in args.skills:
        result = tune.train(skill, Path(args.out), iterations=args.iterations, population=args.population,
                            elites=args.elites, robots=args.robots, seed=args.seed)  # fmt: skip
        print(f"{skill}: best score {result['score']:.2f} ({args.out})")
    return 0


def _collect(args: argparse.Namespace) -> int:
    from datasets_scripts.collect import run_cli

    return run_cli(args)


def _export(args: argparse.Namespace) -> int:
    from lerobot_diffuseloco.runtime.export import export

    report = export(
        args.policy, args.out, tokens=args.tokens, seed=args.seed, precision=args.precision, graph=args.graph
    )
    print(f"exported {report['out']} ({report['bytes'] / 1e6:.1f} MB): {report['params']:,} parameters, "
          f"{report['denoising_steps']} denoising steps in one {report['graph']} {report['precision']} graph, plan of "
          f"{report['plan_length']} actions; "
          f"max |ONNX - PyTorch| on the actions {report['max_abs_error_vs_pytorch']:.2e}")  # fmt: skip
    return 0


def _bench(args: argparse.Namespace) -> int:
    from lerobot_diffuseloco.runtime import bench

    out = Path(args.json) if args.json else None
    if out is not None and out.is_dir():
        raise ValueError(f"--json must be a file path, got the directory {str(out)!r}")
    report = bench.run_bench(args.preset, checkpoint=args.checkpoint, threads=args.threads,
                             backends=tuple(args.backends), rounds=args.rounds, seconds=args.seconds,
                             tokens=args.tokens)  # fmt: skip
    bench.print_report(report)
    if out is not None:
        print(f"results: {bench.write_json(report, out)}")
    return 0


def _control(args: argparse.Namespace) -> int:
    import json

    import gymnasium as gym

    import gym_legged  # noqa: F401
    from lerobot_diffuseloco.runtime.backends import make_runtime_backend
    from lerobot_diffuseloco.runtime.controller import RealtimeController

    backend = make_runtime_backend(args.policy, args.backend, threads=args.threads, seed=args.seed)
    env = gym.make(args.env, obs_type="dict", fixed_command=tuple(args.command), randomization=args.randomization)
    try:
        report = RealtimeController(backend, rate_hz=args.rate).run(env, seconds=args.seconds, seed=args.seed,
                                                                    command=tuple(args.command))  # fmt: skip
    finally:
        env.close()
    d = report.to_dict()
    lat = d["latency_ms"]
    print(f"{d['backend']} at {d['rate_hz']:g} Hz: {d['steps']} steps, {'FELL' if d['fell'] else 'stayed up'}; "
          f"latency p50 {lat['p50']:.2f} / p90 {lat['p90']:.2f} / p99 {lat['p99']:.2f} / max {lat['max']:.2f} ms; "
          f"missed deadlines {d['missed_deadlines']}, fallback steps {d['fallback_steps']}, held {d['held_steps']}, "
          f"clamped {d['clamped_steps']}, rejected plans {d['rejected_plans']}; mean (vx, vy, wz) "
          f"{', '.join(f'{v:.2f}' for v in d['mean_velocity'])} for command "
          f"{', '.join(f'{v:g}' for v in args.command)}")  # fmt: skip
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(d, indent=2) + "\n")
        print(f"report: {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="diffuseloco", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="the main job on the shipped defaults: roll out the env and report")
    demo.add_argument("--out", default="outputs/demo", help="folder for report.json and frame.png")
    demo.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per robot")
    demo.add_argument("--num-envs", type=int, default=8, help="robots stepped together")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument(
        "--randomization", default="dataset", help="randomization preset (none, dataset, friction_only, shifted, wide)"
    )
    demo.add_argument("--expert-trials", type=int, default=8,
                      help="trials per task of the source experts' evaluation (0 skips it)")  # fmt: skip
    demo.add_argument("--policy-trials", type=int, default=8,
                      help="trials per task of the shipped DiffuseLoco policy's evaluation (0 skips it and the "
                      "real-time control run)")  # fmt: skip
    demo.set_defaults(func=_demo)

    from gym_legged.go1.constants import PHYSICS_DT
    from gym_legged.go1.experts import RESIDUAL_DIR, TRAINED_PARAMS
    from gym_legged.go1.residual import CONTACT_WEIGHT, GAMMA, HISTORY, RESIDUAL_SCALE, TRACKING_WEIGHT
    from gym_legged.go1.skills import SKILLS

    tr = sub.add_parser(
        "train-experts",
        help="train the experts: PPO residuals on the gait experts (default) or the gait parameters (CEM); resumable",
    )
    tr.add_argument(
        "--skills", nargs="+", default=list(SKILLS), metavar="SKILL", help=f"default all: {' '.join(SKILLS)}"
    )
    tr.add_argument("--out", default=str(TRAINED_PARAMS), help="gait: parameters JSON (default: the shipped file)")
    tr.add_argument("--iterations", type=int, default=12, help="gait: CEM iterations (more extend a finished search)")
    tr.add_argument("--population", type=int, default=10, help="gait: candidates per iteration")
    tr.add_argument("--elites", type=int, default=3, help="gait: candidates the next Gaussian is fitted to")
    tr.add_argument("--robots", type=int, default=24, help="gait: robots (dynamics draws) per candidate")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--method", choices=("residual", "gait"), default="residual",
                    help="residual (default): PPO residuals on top of the gait experts, shipped in "
                    "gym_legged/go1/residuals; gait: the CEM search of the gait parameters themselves")  # fmt: skip
    tr.add_argument("--steps", type=int, default=3_000_000, help="residual: PPO env steps per skill "
                    "(more extend a finished run)")  # fmt: skip
    tr.add_argument("--robots-rl", type=int, default=128, help="residual: robots stepped together")
    tr.add_argument("--randomization", default="shifted", help="residual: dynamics preset of the training robots")
    tr.add_argument("--threads", type=int, default=None, help="residual: physics threads (default: all cores)")
    tr.add_argument("--update-threads", type=int, default=None,
                    help="residual: torch threads of PPO's updates (default: as many as the physics threads; "
                    "the rollouts' policy runs on one torch thread unless --threads is given)")  # fmt: skip
    tr.add_argument("--push-interval", type=float, default=2.0, help="residual: seconds between pushes of the "
                    "training robots (the evaluation's shifted condition: 5)")  # fmt: skip
    tr.add_argument("--residual-scale", type=float, default=RESIDUAL_SCALE,
                    help=f"residual: its range in action units (default {RESIDUAL_SCALE}); a warm start from "
                    "another scale is rescaled to start the same")  # fmt: skip
    tr.add_argument("--gamma", type=float, default=GAMMA, help=f"residual: PPO's discount (default {GAMMA}, a 1 s "
                    "horizon at 50 Hz); a resumed run keeps its checkpoint's")  # fmt: skip
    tr.add_argument("--tracking-weight", type=float, default=TRACKING_WEIGHT,
                    help=f"residual: weight of the reward's tracking terms against the rest (default "
                    f"{TRACKING_WEIGHT}); a resumed run keeps its checkpoint's")  # fmt: skip
    tr.add_argument("--contact-weight", type=float, default=CONTACT_WEIGHT,
                    help=f"residual: reward of the feet agreeing with the gait's contact schedule (default "
                    f"{CONTACT_WEIGHT}); heavier holds the gait at a wide --residual-scale")  # fmt: skip
    tr.add_argument("--history", type=int, default=HISTORY,
                    help=f"residual: control steps of sensor readings it sees, this one and those before (default "
                    f"{HISTORY}); more is meant to let it filter the sensor noise (for turn_right it did not, "
                    "docs/experts.md); a warm start from a shorter one starts the same")  # fmt: skip
    tr.add_argument("--estimator", default=None, metavar="DIR", help="residual: train generator and residual on "
                    "the gyro estimate of DIR/<skill>.npz (written by fit-estimator); the expert then runs "
                    "with gym_legged/go1/estimators/<skill>.npz, which must be it")  # fmt: skip
    tr.add_argument("--sensor-noise-scale", type=float, default=None, metavar="F",
                    help="residual: a factor on the training robots' sensor noise in place of the preset's (0: exact "
                    "readings, a teacher for distill-expert); a resumed run needs its checkpoint's")  # fmt: skip
    tr.add_argument("--privileged-velocity", action="store_true",
                    help="residual: the generator takes the simulator's true base velocity in place of its estimate: "
                    "a teacher for distill-expert, not a deployable expert")  # fmt: skip
    tr.add_argument("--velocity-noise", type=float, default=None, metavar="M_S",
                    help="residual: with --privileged-velocity, an error of this rms (m/s, each planar axis, "
                    "correlated over 0.2 s) on the velocity the training robots see, so that the teacher does "
                    "not lean on a precision its student's sensors cannot give; a resumed run needs its "
                    "checkpoint's")  # fmt: skip
    tr.add_argument("--physics-dt", type=float, default=PHYSICS_DT, metavar="S",
                    help=f"residual: the training robots' physics timestep (default {PHYSICS_DT}, the env's); 0.004 "
                    "halves the physics steps per env step (the expert is still evaluated and distilled at the "
                    "env's); a resumed run needs its checkpoint's")  # fmt: skip
    tr.add_argument("--device", default="cpu", help="residual: torch device of the PPO updates (cpu, cuda)")
    tr.add_argument("--work-dir", default="outputs/experts", help="residual: checkpoints (a rerun resumes from them)")
    tr.add_argument("--residual-dir", default=str(RESIDUAL_DIR), help="residual: where the trained residuals go "
                    "(default: the shipped folder)")  # fmt: skip
    tr.add_argument("--init-from", default=None, metavar="DIR", help="residual: warm-start new runs from the "
                    "residuals in DIR (e.g. the shipped folder); --steps then counts the new steps only")  # fmt: skip
    from gym_legged.go1.recipes import SHIPPED_RECIPES

    tr.add_argument("--reproduce", nargs="?", const=str(SHIPPED_RECIPES), default=None, metavar="RECIPES",
                    help="residual: make the shipped residuals again from the chains of runs that made them "
                    "(gym_legged/go1/expert_recipes.json, or the RECIPES file given): every run in "
                    "WORK_DIR/<skill>/<name>/, resumable, then compared with the shipped file")  # fmt: skip
    tr.set_defaults(func=_train_experts)

    from gym_legged.go1.estimator import ESTIMATOR_DIR, WINDOW

    fe = sub.add_parser(
        "fit-estimator",
        help="fit the experts' gyro estimator (ridge regression on shifted rollouts of the expert; docs/experts.md)",
    )
    fe.add_argument("--skills", nargs="+", required=True, metavar="SKILL", help=f"of: {' '.join(SKILLS)}")
    fe.add_argument("--out", default=str(ESTIMATOR_DIR), help="folder of the <skill>.npz files (default: "
                    "gym_legged/go1/estimators, where an expert looks for its skill's)")  # fmt: skip
    fe.add_argument("--residual-dir", default=str(RESIDUAL_DIR), help="the residuals of the experts rolled out "
                    "(default: the shipped ones)")  # fmt: skip
    fe.add_argument("--batches", type=int, default=4, help="rollouts of --robots robots each (default 4)")
    fe.add_argument("--robots", type=int, default=64, help="robots per rollout (default 64)")
    fe.add_argument("--steps", type=int, default=500, help="control steps per rollout (default 500, 10 s)")
    fe.add_argument("--window", type=int, default=WINDOW, help=f"control steps of readings it sees (default {WINDOW})")
    fe.add_argument("--seed", type=int, default=1000, help="seed of the first rollout (default 1000)")
    fe.set_defaults(func=_fit_estimator)

    from gym_legged.go1.distill import HISTORY as DISTILL_HISTORY
    from gym_legged.go1.distill import ROUNDS

    di = sub.add_parser(
        "distill-expert",
        help="distill a residual expert fed exact sensors (the teacher) into one with a sensor history that runs "
        "on the noisy ones (DAgger; docs/experts.md); resumable",
    )
    di.add_argument("--skills", nargs="+", required=True, metavar="SKILL", help=f"of: {' '.join(SKILLS)}")
    di.add_argument("--teacher", default=None, metavar="DIR", help="the teachers' residuals, DIR/<skill>.npz "
                    "(default: the shipped teachers, gym_legged/go1/residuals/teachers)")  # fmt: skip
    di.add_argument("--history", type=int, default=DISTILL_HISTORY,
                    help=f"control steps of sensor readings the student sees (default {DISTILL_HISTORY})")  # fmt: skip
    di.add_argument("--rounds", type=int, default=ROUNDS, help=f"DAgger rounds (default {ROUNDS}); more extend a "
                    "finished run")  # fmt: skip
    di.add_argument("--robots", type=int, default=128, help="robots per round (default 128)")
    di.add_argument("--round-seconds", type=float, default=10.0, help="simulated seconds per round (default 10)")
    di.add_argument("--grad-steps", type=int, default=400, help="Adam steps after each round (default 400)")
    di.add_argument("--residual-scale", type=float, default=None, help="the student's range in action units "
                    "(default: the teacher's)")  # fmt: skip
    di.add_argument("--randomization", default="shifted", help="dynamics preset of the rounds' robots (default "
                    "shifted, the evaluation's; wide reaches past its PD factors, mass and latency)")  # fmt: skip
    di.add_argument("--push-velocity", type=float, default=None, metavar="M_S", help="the largest planar velocity "
                    "a push gives the round's robots (default: the preset's, 0.6 m/s in shifted and wide)")  # fmt: skip
    di.add_argument("--push-interval", type=float, default=2.0, metavar="S", help="seconds between the round's "
                    "pushes (default 2; the evaluation's shifted condition: 5)")  # fmt: skip
    di.add_argument("--override", nargs="+", default=None, metavar="KEY=VALUE", help="replace ranges of the "
                    "preset for the rounds' robots, as eval --override does (e.g. kp_factor_range=0.7,0.85 "
                    "added_mass_range=1,2): rounds on a corner of the dynamics")  # fmt: skip
    di.add_argument("--fall-weight", type=float, default=1.0, metavar="W", help="draw the steps of a robot that "
                    "fell in its round W times as often as the others' (default 1: every step alike)")  # fmt: skip
    di.add_argument("--teacher-true-velocity", action="store_true", help="run a teacher trained on its "
                    "generator's odometry on the true base velocity, as a privileged teacher runs (the student's "
                    "generator keeps its odometry)")  # fmt: skip
    di.add_argument("--seed", type=int, default=0)
    di.add_argument("--threads", type=int, default=None, help="physics and torch threads (default: all cores)")
    di.add_argument("--device", default="cpu", help="torch device of the student's updates (cpu, cuda)")
    di.add_argument("--work-dir", default="outputs/distill", help="rounds and checkpoints (a rerun resumes)")
    di.add_argument("--residual-dir", default=str(RESIDUAL_DIR), help="where the students go (default: the "
                    "shipped folder)")  # fmt: skip
    di.set_defaults(func=_distill_expert)

    en = sub.add_parser(
        "ensemble-residuals",
        help="several trained residuals of one skill in one file, their offsets averaged (docs/experts.md); "
        "--unpack writes an ensemble's members back out",
    )
    en.add_argument("members", nargs="*", metavar="NPZ", help="two or more residual files of the same skill and "
                    "gait parameters (written by train-experts, distill-expert or ensemble-residuals: an ensemble "
                    "joins as its members); their ranges and sensor histories may differ")  # fmt: skip
    en.add_argument("--weights", nargs="+", type=float, default=None, metavar="W", help="one weight per file "
                    "(default: equal), an ensemble's shared among its members")  # fmt: skip
    en.add_argument("--out", required=True, help="the ensemble's file (e.g. gym_legged/go1/residuals/<skill>.npz); "
                    "with --unpack a folder: member k goes to OUT/m<k>/<skill>.npz, for --init-from")  # fmt: skip
    en.add_argument("--unpack", default=None, metavar="NPZ", help="an ensemble's file to write the members of")
    en.set_defaults(func=_ensemble_residuals)

    from lerobot_diffuseloco.evaluation import CONDITIONS, DEFAULT_ENV, DEFAULT_TRIALS, POLICY_SPECS, TASKS

    ev = sub.add_parser(
        "eval",
        help="the evaluation protocol: stability, tracking error, smoothness and gait per task (docs/evaluation.md)",
    )
    ev.add_argument("--policy", required=True,
                    help=f"policy spec: {', '.join(POLICY_SPECS)}, a checkpoint folder or an .onnx file; "
                    "expert:<skill>@SET or expert:mix@SET for another expert set (e.g. expert:mix@2026-12-15, "
                    "the default policy's dataset's experts); expert:<skill>=FILE for a residual file that "
                    "train-experts or distill-expert wrote")  # fmt: skip
    ev.add_argument("--env", default=DEFAULT_ENV, help=f"env id (default {DEFAULT_ENV})")
    ev.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                    help=f"tasks to run (default all): {' '.join(TASKS)}")  # fmt: skip
    ev.add_argument("--trials", type=int, default=DEFAULT_TRIALS, help=f"trials per task (default {DEFAULT_TRIALS})")
    ev.add_argument("--condition", default="nominal", help=f"{' | '.join(CONDITIONS)} (default nominal)")
    ev.add_argument("--seed", type=int, default=0, help="seed of the trials (default 0)")
    ev.add_argument("--workers", type=int, default=1, help="processes to split each task's trials over (default 1)")
    ev.add_argument("--json", default=None, metavar="OUT", help="write the results as JSON to this file")
    ev.add_argument("--override", nargs="+", default=None, metavar="KEY=VALUE",
                    help="change part of the condition's randomization, for ablations (recorded in the JSON): "
                    "sensor_noise_scale=0 (exact sensors), ang_vel_noise_scale=0 (an exact gyro only; also gravity_, "
                    "joint_pos_, joint_vel_noise_scale), push_velocity=0 (no pushes), friction_range=0.5,1.0, "
                    "... (the fields of gym_legged.go1.randomize.DomainRandomization)")  # fmt: skip
    ev.set_defaults(func=_eval)

    from datasets_scripts.collect import add_arguments as add_collect_arguments

    co = sub.add_parser(
        "collect",
        help="Algorithm 1: roll out the source experts into a LeRobot v3.0 dataset (parallel, resumable; "
        "docs/datasets.md)",
    )
    add_collect_arguments(co)
    co.set_defaults(func=_collect)

    from lerobot_diffuseloco.runtime.backends import BACKENDS

    ex = sub.add_parser("export", help="a checkpoint to one ONNX graph of its whole K-step sample, checked against "
                        "PyTorch (docs/runtime.md)")  # fmt: skip
    ex.add_argument("--policy", required=True, help="a checkpoint folder (pretrained_model), or 'default'")
    ex.add_argument("--out", required=True, help="the .onnx file to write")
    ex.add_argument(
        "--tokens",
        type=int,
        default=None,
        help="action tokens to compute (default all: the full plan; fewer: a shorter fallback plan)",
    )
    ex.add_argument("--precision", default="fp32", choices=("fp32", "int8"),
                    help="fp32 (default), or int8 weights (check closed-loop stability: docs/runtime.md)")  # fmt: skip
    ex.add_argument("--graph", default="fused", choices=("fused", "traced"),
                    help="fused: ONNX Runtime's fused attention (default, fastest there); traced: standard "
                    "operators only (TensorRT, other runtimes)")  # fmt: skip
    ex.add_argument("--seed", type=int, default=0, help="seed of the inputs the export is checked on")
    ex.set_defaults(func=_export)

    be = sub.add_parser("bench", help="batch-1 inference frequency of each backend, in one run (docs/benchmarks.md)")
    be.add_argument("--preset", default="default", help="default (the shipped policy) or paper (its size, untrained)")
    be.add_argument("--checkpoint", default=None, help="time this checkpoint folder instead of a preset")
    be.add_argument("--backends", nargs="+", default=["torch_eager", "torch_cached", "onnxruntime"],
                    choices=BACKENDS, metavar="BACKEND", help=f"any of {' '.join(BACKENDS)}")  # fmt: skip
    be.add_argument(
        "--threads",
        type=int,
        default=1,
        help="intra-op threads (default 1: on this 2-core machine 2 measured slower, docs/benchmarks.md)",
    )
    be.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds (default 5)")
    be.add_argument("--seconds", type=float, default=1.0, help="seconds per backend and round (default 1)")
    be.add_argument("--tokens", type=int, default=None, help="action tokens of the exported graph (default all)")
    be.add_argument("--json", default=None, metavar="OUT", help="write the results as JSON to this file")
    be.set_defaults(func=_bench)

    ct = sub.add_parser("control", help="drive the sim robot in closed loop in real time with the deadline-aware "
                        "controller (docs/runtime.md)")  # fmt: skip
    ct.add_argument("--policy", default="default", help="a checkpoint folder, an exported .onnx file, or 'default'")
    ct.add_argument("--backend", default="onnxruntime", choices=BACKENDS, help="backend (default onnxruntime)")
    ct.add_argument("--rate", type=float, default=50.0, help="control rate in Hz (default 50, the env's)")
    ct.add_argument("--seconds", type=float, default=10.0, help="seconds to run (default 10)")
    ct.add_argument("--command", type=float, nargs=3, default=[0.5, 0.0, 0.0], metavar=("VX", "VY", "WZ"),
                    help="velocity command held for the run (default 0.5 0 0)")  # fmt: skip
    ct.add_argument("--env", default="Go1Locomotion-v0", help="env id (default Go1Locomotion-v0)")
    ct.add_argument("--randomization", default="none", help="randomization preset of the env (default none)")
    ct.add_argument("--threads", type=int, default=1, help="intra-op threads of the backend (default 1)")
    ct.add_argument("--seed", type=int, default=0)
    ct.add_argument("--json", default=None, metavar="OUT", help="write the report as JSON to this file")
    ct.set_defaults(func=_control)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "seconds", 1.0) <= 0:
        build_parser().error(f"--seconds must be positive, got {args.seconds}")
    if getattr(args, "num_envs", 1) < 1:
        build_parser().error(f"--num-envs must be at least 1, got {args.num_envs}")
    if getattr(args, "expert_trials", 0) < 0:
        build_parser().error(f"--expert-trials must be 0 (skip) or more, got {args.expert_trials}")
    if getattr(args, "policy_trials", 0) < 0:
        build_parser().error(f"--policy-trials must be 0 (skip) or more, got {args.policy_trials}")
    try:
        return args.func(args)
    except ValueError as e:
        print(f"diffuseloco {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
