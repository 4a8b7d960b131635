"""Teacher-student distillation of a residual expert (DAgger), against the sensor noise.

A residual trained with PPO answers the sensor noise as it comes: in the shifted
condition the gyro's noise (uniform +-0.3 rad/s) is as large as a turn's command, and
filters in front of the residual cost it more in lag than they take off the noise
(docs/experts-log.md). Simulation has what a real robot lacks: the readings without the
noise. The **teacher** is a trained residual expert fed those exact readings
(``Go1LocomotionVectorEnv.exact_robot_io``), and a privileged one (trained with
``privileged_velocity``, or run so with ``teacher_true_velocity``) the true base velocity
too; the **student** is the same gait generator
fed the noisy readings, plus a residual that sees a sensor history of ``history`` control
steps (:class:`~gym_legged.go1.residual.SensorHistory`) and is fitted by regression to
what the teacher would do:

    label = clip((teacher(exact) - generator(noisy)) / scale, -1, 1)

DAgger (Ross et al., 2011): round 0 is driven by the teacher, every later round by the
student trained on all rounds before it, and the teacher labels every step of every
round, so the student learns on the states its own mistakes lead to. The student is saved
in the shipped residual format (a :class:`~gym_legged.go1.residual.ResidualMLP` with
``meta["history"]``), so :class:`~gym_legged.go1.residual.ResidualExpert` runs it with
numpy alone; its ``meta["distilled_from"]`` records the teacher's sha256, ``steps`` the
env steps behind it (the teacher's and the rounds', ``distill_steps``).

Each round's rollout is saved in ``work_dir/<skill>/`` (``round_<k>.npz``: the student's
features and the labels, of the robots still up) with the student and its optimizer
(``student.pt``) after each round; a rerun with the same folder resumes from the last
finished round, and more ``rounds`` extend a finished run.

    .venv/bin/diffuseloco distill-expert --skills turn_right --history 10 --rounds 24
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np

from gym_legged.go1.experts import PRIVILEGED_VELOCITY, RESIDUAL_DIR, GaitExpert
from gym_legged.go1.randomize import PRESETS, check_overrides
from gym_legged.go1.residual import (
    FEATURES,
    SENSORS,
    ResidualEnsemble,
    ResidualExpert,
    ResidualMLP,
    features,
    input_width,
    load_residual,
    residual_path,
    valid_history,
    valid_scale,
)
from gym_legged.go1.skills import SKILL_COMMAND_RANGES, check_skill
from gym_legged.threads import keeps_torch_threads, one_blas_thread

__all__ = ["HISTORY", "ROUNDS", "TEACHER_DIR", "distill", "windows"]

#: The shipped teachers: the PPO residuals the shipped students were distilled from.
TEACHER_DIR = RESIDUAL_DIR / "teachers"

#: The student's default sensor history (0.2 s at 50 Hz).
HISTORY = 10
#: The default number of DAgger rounds (each ``num_envs`` robots for ``round_s`` seconds).
ROUNDS = 24

#: A run's settings that a resumed run must share (its ``config.json``).
_CONFIG = ("teacher_sha256", "history", "hidden", "num_envs", "round_s", "grad_steps", "batch_size", "lr", "seed",
           "randomization", "push_interval", "residual_scale", "push_velocity", "fall_weight",
           "overrides", "teacher_true_velocity")  # fmt: skip
#: What a ``config.json`` written before a setting existed meant by its absence.
_CONFIG_ABSENT = {"push_velocity": None, "fall_weight": 1.0, "overrides": {}, "teacher_true_velocity": False}
#: The randomization keys that ``distill`` sets by its own arguments, not by ``overrides``.
_RESERVED = {"push_interval": "push_interval (--push-interval)", "push_velocity": "push_velocity (--push-velocity)"}


def windows(feats: np.ndarray, t: np.ndarray, n: np.ndarray, history: int, out: np.ndarray | None = None) -> np.ndarray:
    """The student's inputs for steps ``t`` of robots ``n`` of one rollout.

    ``feats`` is (T, N, FEATURES): :func:`~gym_legged.go1.residual.features` at each step
    of robots that all started at step 0. The sensor history is rebuilt from the
    features' first SENSORS columns the way :class:`SensorHistory` builds it as it goes:
    the readings of steps t - history + 1 .. t - 1, oldest first, those before step 0
    standing for step 0's. ``out`` (len(t), input width) receives them in place.
    """
    steps, robots, width = feats.shape
    rows = feats.reshape(steps * robots, width)  # row gathers: about 2x faster than feats[t, n]
    if out is None:
        out = np.empty((len(t), width + SENSORS * (history - 1)), feats.dtype)
    out[:, :width] = rows[t * robots + n]
    col = width
    for k in range(history - 1, 0, -1):
        out[:, col : col + SENSORS] = rows[np.maximum(t - k, 0) * robots + n, :SENSORS]
        col += SENSORS
    return out


def _rollout(env, teacher: ResidualExpert, gen: GaitExpert, scale: float, student: ResidualMLP | None,
             history: int, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:  # fmt: skip
    """One round: (features (T, N, F), labels (T, N, 12), alive (T, N), falls).

    The teacher acts on the exact readings (and a privileged teacher on the true base
    velocity of the step before, zeros at the start), the generator on the noisy ones;
    ``student`` (``None``: the teacher) drives. A robot is kept until its first fall.
    """
    n = env.num_envs
    teacher.reset(n)
    gen.reset(n)
    obs, _ = env.reset(seed=seed)
    velocity = np.zeros((n, 3))  # the robots start at rest
    feats = np.zeros((steps, n, FEATURES), np.float32)
    labels = np.zeros((steps, n, 12), np.float32)
    alive = np.zeros((steps, n), bool)
    up = np.ones(n, bool)
    idx = np.arange(n)
    for t in range(steps):
        seen = {"robot_io": env.exact_robot_io, "goal": obs["goal"]}
        if teacher.privileged:
            seen[PRIVILEGED_VELOCITY] = velocity
        a_teacher = teacher.act(seen)
        base = gen.act(obs)
        feats[t] = features(gen, obs, base)
        labels[t] = np.clip((a_teacher - base) / scale, -1.0, 1.0)
        alive[t] = up
        if student is None:
            action = a_teacher
        else:
            x = windows(feats[: t + 1], np.full(n, t), idx, history)
            action = np.clip(base + scale * student(x), -1.0, 1.0).astype(np.float32)
        obs, _, term, trunc, info = env.step(action)
        velocity = np.asarray(info["base_lin_vel"], dtype=np.float64)
        up &= ~(term | trunc)
    return feats, labels, alive, int((~up).sum())


def _round_data(feats, labels, alive, fall_weight: float) -> tuple:
    """A round's (features, labels, steps t, robots n, cdf): the (t, n) of every step a robot
    was up, and the cumulative draw weights of those steps (``None``: all alike), a robot down
    before the round's last step weighing ``fall_weight``."""
    tt, nn = np.nonzero(alive)
    fell = ~alive[-1]
    if fall_weight == 1.0 or not fell.any():
        return feats, labels, tt, nn, None
    return feats, labels, tt, nn, np.cumsum(np.where(fell[nn], fall_weight, 1.0))


def _draw(data: list[tuple], k: int, rng: np.random.Generator) -> list[tuple[int, np.ndarray]]:
    """``k`` steps drawn from the rounds ``data`` (of :func:`_round_data`) by their weights:
    (round, indices into its up steps) per round drawn from."""
    sizes = np.array([len(d[2]) if d[4] is None else d[4][-1] for d in data], dtype=float)
    which = rng.choice(len(data), size=k, p=sizes / sizes.sum())
    out = []
    for r in np.unique(which):
        tt, cdf = data[r][2], data[r][4]
        m = int((which == r).sum())
        if cdf is None:
            pick = rng.integers(0, len(tt), size=m)
        else:
            pick = np.minimum(np.searchsorted(cdf, rng.random(m) * cdf[-1], side="right"), len(tt) - 1)
        out.append((int(r), pick))
    return out


def _save_round(path: Path, feats, labels, alive, falls: int) -> None:
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, feats=feats, labels=labels, alive=alive, falls=np.int64(falls))
    tmp.replace(path)


@one_blas_thread  # the teacher's and student's numpy products: faster on one thread, the same bits
@keeps_torch_threads  # the Adam steps on `threads` (all cores), the caller's count restored after
def distill(skill: str, work_dir: Path, out_dir: Path = RESIDUAL_DIR, teacher: Path | None = None,
            history: int = HISTORY, rounds: int = ROUNDS, num_envs: int = 128, round_s: float = 10.0,
            grad_steps: int = 400, batch_size: int = 4096, hidden: int = 256, lr: float = 1e-3, seed: int = 0,
            randomization: str = "shifted", push_interval: float | None = 2.0, residual_scale: float | None = None,
            push_velocity: float | None = None, fall_weight: float = 1.0, overrides: dict | None = None,
            teacher_true_velocity: bool = False, threads: int | None = None, device: str = "cpu",
            label: str | None = None) -> dict:  # fmt: skip
    """Distill ``teacher`` (a residual file; default ``TEACHER_DIR/<skill>.npz``) into a student.

    Writes ``out_dir/<skill>.npz``; see the module docstring. Per round: ``num_envs`` robots
    for ``round_s`` seconds, drawing their dynamics from ``randomization`` with a push every
    ``push_interval`` seconds (each of up to ``push_velocity`` m/s; default the preset's)
    and commands from the skill's range (redrawn every 1-4 s), as the residuals were
    trained; then ``grad_steps`` Adam steps on minibatches of
    ``batch_size`` drawn from all rounds so far, the learning rate going from ``lr`` down
    to 0.3 ``lr`` over the rounds. A robot that fell in its round has its steps drawn
    ``fall_weight`` times as often as a robot that stayed up (1: every step alike), so that
    the robots the student cannot yet hold up (the softest, heaviest, slowest) weigh more
    than their share of the draws. ``overrides`` replace ranges of the preset for the rounds'
    robots (:class:`~gym_legged.go1.randomize.DomainRandomization` keys, as ``eval
    --override`` takes them, e.g. ``{"kp_factor_range": (0.7, 0.85)}``; not the pushes,
    which have their own arguments): rounds on a corner of the dynamics. The student is a
    tanh MLP of two ``hidden``-wide layers, its range ``residual_scale`` action units
    (default the teacher's; a wider one lets it make up for the generator's answer to the
    noise, which the teacher's range may not). ``teacher_true_velocity`` runs a teacher
    trained on its generator's odometry on the true base velocity instead (as a privileged
    teacher runs), so that its labels track as it does knowing the velocity; the teacher's
    residual is unchanged, and the student's generator still runs on its odometry.
    Larger scale is a matter of arguments (``num_envs``, physics and torch ``threads``, all
    cores by default, ``device``); the caller's torch thread count is restored after.
    """
    import gymnasium as gym
    import torch
    from tqdm import tqdm

    import gym_legged  # noqa: F401

    check_skill(skill)
    if not valid_history(history):
        raise ValueError(f"history must be an integer from 1 to 50 control steps, got {history!r}; the default is "
                         f"{HISTORY}")  # fmt: skip
    for name, value in (("rounds", rounds), ("num_envs", num_envs), ("grad_steps", grad_steps),
                        ("batch_size", batch_size), ("hidden", hidden)):  # fmt: skip
        if not (isinstance(value, int) and value >= 1):
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if not round_s > 0:
        raise ValueError(f"round_s must be a positive number of seconds, got {round_s!r}")
    if push_velocity is not None and (isinstance(push_velocity, bool) or not isinstance(push_velocity, (int, float))
                                      or not 0.0 <= push_velocity <= 5.0):  # fmt: skip
        raise ValueError(f"push_velocity must be a number from 0 to 5 m/s, or None (the randomization preset's), "
                         f"got {push_velocity!r}")  # fmt: skip
    if not isinstance(teacher_true_velocity, bool):
        raise ValueError(f"teacher_true_velocity must be True or False, got {teacher_true_velocity!r}")
    if isinstance(fall_weight, bool) or not isinstance(fall_weight, (int, float)) or not 1.0 <= fall_weight <= 100.0:
        raise ValueError(f"fall_weight must be a number from 1 (every step alike) to 100, got {fall_weight!r}")
    if not isinstance(randomization, str) or randomization not in PRESETS:  # a name, as config.json records it
        raise ValueError(f"randomization must be one of {sorted(PRESETS)}, got {randomization!r}")
    if push_interval is not None and (isinstance(push_interval, bool) or not isinstance(push_interval, (int, float))
                                      or not push_interval > 0):  # fmt: skip
        raise ValueError(f"push_interval must be a positive number of seconds, or None (no pushes; so does "
                         f"push_velocity 0), got {push_interval!r}")  # fmt: skip
    overrides = check_overrides(randomization, overrides, _RESERVED)
    teacher_path = Path(teacher) if teacher is not None else residual_path(skill, TEACHER_DIR)
    out_path = residual_path(skill, out_dir)
    if out_path.resolve() == teacher_path.resolve():
        raise ValueError(f"the student would overwrite its teacher {str(teacher_path)!r}; write it elsewhere "
                         f"(--residual-dir) or copy the teacher elsewhere first (--teacher)")  # fmt: skip
    if not teacher_path.is_file():
        raise ValueError(f"no teacher {str(teacher_path)!r}; pass a folder of trained residuals (--teacher DIR, e.g. "
                         f"the shipped gym_legged/go1/residuals/teachers)")  # fmt: skip
    teacher_res = load_residual(teacher_path)  # read before anything is written: a bad file leaves no trace
    if teacher_res.meta.get("skill", skill) != skill:
        raise ValueError(f"the teacher {str(teacher_path)!r} is a {teacher_res.meta['skill']} residual, not {skill}")
    teacher_expert = ResidualExpert(skill, teacher_res, true_velocity=teacher_true_velocity)
    if teacher_expert.estimator is not None:
        raise ValueError(f"the teacher {str(teacher_path)!r} runs with a gyro estimator; a teacher must see the "
                         f"exact readings as they are: distill a residual trained without --estimator")  # fmt: skip
    scale = teacher_expert.scale if residual_scale is None else residual_scale
    if not valid_scale(scale):
        raise ValueError(f"residual_scale must be in (0, 1] action units, got {scale!r}; the default is the "
                         f"teacher's ({teacher_expert.scale})")  # fmt: skip
    scale = float(scale)
    config = {
        "teacher_sha256": teacher_res.digest,
        "history": history,
        "hidden": hidden,
        "num_envs": num_envs,
        "round_s": round_s,
        "grad_steps": grad_steps,
        "batch_size": batch_size,
        "lr": lr,
        "seed": seed,
        "randomization": randomization,
        "push_interval": push_interval,
        "residual_scale": scale,
        "push_velocity": None if push_velocity is None else float(push_velocity),
        "fall_weight": float(fall_weight),
        "overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in overrides.items()},  # as JSON holds it
        "teacher_true_velocity": teacher_true_velocity,
    }
    run = Path(work_dir) / skill
    config_file, ckpt_file = run / "config.json", run / "student.pt"
    if config_file.exists():
        saved = json.loads(config_file.read_text())
        saved = {k: saved.get(k, _CONFIG_ABSENT.get(k)) for k in _CONFIG}
        diff = [k for k in _CONFIG if saved[k] != config[k]]
        if diff:
            changes = ", ".join(f"{k}: {saved[k]!r} there, {config[k]!r} now" for k in diff)
            raise ValueError(
                f"{run} holds a distillation with other settings ({changes}); rerun with its settings or start "
                f"a new --work-dir"
            )
    run.mkdir(parents=True, exist_ok=True)
    config_file.write_text(json.dumps(config, indent=1))

    torch.manual_seed(seed)
    torch.set_num_threads(threads or os.cpu_count() or 1)  # whatever a caller's code set before
    width = input_width(history)
    net = torch.nn.Sequential(torch.nn.Linear(width, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, hidden),
                              torch.nn.Tanh(), torch.nn.Linear(hidden, 12)).to(device)  # fmt: skip
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    mean = std = None
    done = 0
    if ckpt_file.exists():
        ck = torch.load(ckpt_file, map_location=device, weights_only=False)
        net.load_state_dict(ck["net"])
        opt.load_state_dict(ck["opt"])
        mean, std, done = ck["mean"], ck["std"], int(ck["rounds"])
    data = []
    for k in range(done):
        f = run / f"round_{k:03d}.npz"
        if not f.exists():
            raise ValueError(f"{f} is missing, though {ckpt_file} was trained on it; start a new --work-dir")
        with np.load(f) as z:
            data.append(_round_data(z["feats"], z["labels"], z["alive"], config["fall_weight"]))

    steps = max(1, round(round_s / 0.02))
    vx, vy, wz = SKILL_COMMAND_RANGES[skill]
    env = gym.make_vec("Go1Locomotion-v0", num_envs=num_envs, num_threads=threads, randomization=randomization,
                       vx_range=vx, vy_range=vy, wz_range=wz, command_resample_interval=(1.0, 4.0),
                       max_episode_steps=steps + 1, push_interval=push_interval,
                       push_velocity=config["push_velocity"], **overrides)  # fmt: skip
    gen = GaitExpert(skill, teacher_expert.params)
    meta = {"skill": skill, "residual_scale": scale, "history": history,
            "gait_params": dataclasses.asdict(teacher_expert.params),
            "randomization": randomization, "push_interval": push_interval, "num_envs": num_envs, "seed": seed,
            "round_s": round_s, "grad_steps": grad_steps, "batch_size": batch_size, "hidden": hidden, "lr": lr,
            "distilled_from": {"sha256": teacher_res.digest,
                               "ensemble": isinstance(teacher_res, ResidualEnsemble)}}  # fmt: skip
    if teacher_expert.privileged:
        meta["distilled_from"]["privileged_velocity"] = True
    if teacher_true_velocity:  # a teacher trained on odometry, run on the true velocity
        meta["distilled_from"]["teacher_true_velocity"] = True
    if config["push_velocity"] is not None:  # recorded when set, as the preset's pushes were before the option
        meta["push_velocity"] = config["push_velocity"]
    if config["fall_weight"] != 1.0:  # likewise
        meta["fall_weight"] = config["fall_weight"]
    if config["overrides"]:
        meta["randomization_overrides"] = config["overrides"]

    def student() -> ResidualMLP:
        lin = [m for m in net if isinstance(m, torch.nn.Linear)]
        w = [m.weight.detach().cpu().numpy().copy() for m in lin]
        b = [m.bias.detach().cpu().numpy().copy() for m in lin]
        return ResidualMLP(w, b, mean, np.maximum(std.astype(np.float64) ** 2 - 1e-8, 0.0), 10.0,
                           meta | {"rounds": done, "samples": int(sum(len(d[2]) for d in data)),
                                   "steps": int(teacher_res.meta.get("steps", 0)) + done * num_envs * steps,
                                   "distill_steps": done * num_envs * steps})  # fmt: skip

    def batch(gen_rng: np.random.Generator):
        x, y = np.empty((batch_size, width), np.float32), np.empty((batch_size, 12), np.float32)
        i = 0
        for r, pick in _draw(data, batch_size, gen_rng):  # each round's draws fill the next rows
            feats, labels, tt, nn, _ = data[r]
            windows(feats, tt[pick], nn[pick], history, out=x[i : i + len(pick)])
            y[i : i + len(pick)] = labels[tt[pick], nn[pick]]
            i += len(pick)
        return torch.as_tensor(x, device=device), torch.as_tensor(y, device=device)

    start = time.perf_counter()
    falls = []
    bar = tqdm(total=rounds, initial=min(done, rounds), desc=f"distill {label or skill}", unit="round")
    while done < rounds:
        f = run / f"round_{done:03d}.npz"
        feats, labels, alive, fell = _rollout(env, teacher_expert, gen, scale, student() if done else None, history,
                                              steps, seed * 100_003 + done)  # fmt: skip
        _save_round(f, feats, labels, alive, fell)
        data.append(_round_data(feats, labels, alive, config["fall_weight"]))
        tt, nn = data[-1][2], data[-1][3]
        falls.append(fell)
        if mean is None:  # the input normalizer, from the teacher's round
            x = windows(feats, tt, nn, history)
            mean, std = x.mean(0), np.sqrt(x.var(0) + 1e-8)
        m_t, s_t = torch.as_tensor(mean, device=device), torch.as_tensor(std, device=device)
        for g in opt.param_groups:
            g["lr"] = lr * 0.3 ** (done / max(rounds - 1, 1))
        rng = np.random.default_rng(seed * 100_003 + done)
        losses = []
        for _ in range(grad_steps):
            x, y = batch(rng)
            loss = ((net(torch.clamp((x - m_t) / s_t, -10.0, 10.0)) - y) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        done += 1
        tmp = ckpt_file.with_name("student.tmp.pt")
        torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "mean": mean, "std": std, "rounds": done}, tmp)
        tmp.replace(ckpt_file)
        with (run / "log.jsonl").open("a") as log:
            log.write(json.dumps({"round": done - 1, "falls": fell, "loss": float(np.mean(losses[-50:])),
                                  "wall_s": time.perf_counter() - start}) + "\n")  # fmt: skip
        bar.update(1)
        bar.set_postfix(loss=f"{np.mean(losses[-50:]):.4f}", falls=fell)
    bar.close()
    env.close()
    if mean is None:
        raise ValueError(f"{run} has no finished round to make a student of; run at least one round")
    path = student().save(out_path)
    return {
        "skill": skill,
        "rounds": done,
        "falls_per_round": falls,
        "seconds_this_run": time.perf_counter() - start,
        "out": str(path),
    }
