"""Teacher-student distillation (gym_legged.go1.distill) and the env's exact readings it needs."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import gym_legged  # noqa: F401
from gym_legged.go1.distill import TEACHER_DIR, _draw, _round_data, distill, windows
from gym_legged.go1.experts import GaitExpert, trained_params
from gym_legged.go1.randomize import SENSOR_NOISE
from gym_legged.go1.residual import (
    ResidualExpert,
    SensorHistory,
    features,
    input_width,
    load_residual,
    residual_input,
)
from lerobot_diffuseloco.cli import main

TEACHER = TEACHER_DIR / "turn_right.npz"  # a PPO residual, range 0.3
TINY = {"num_envs": 4, "round_s": 0.3, "grad_steps": 3, "batch_size": 32, "hidden": 8}


def _vec(n=3, **kw):
    return gym.make_vec("Go1Locomotion-v0", num_envs=n, randomization="shifted", **kw)


def test_exact_robot_io_is_the_observation_without_the_noise():
    env = _vec()
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        exact = env.exact_robot_io
        assert exact.shape == (3, 42) and exact.dtype == np.float32
        noise = obs["robot_io"][:, :30] - exact[:, :30]
        bound = 1.5 * np.repeat(
            [SENSOR_NOISE[k] for k in ("ang_vel", "gravity", "joint_pos", "joint_vel")], [3, 3, 12, 12]
        )  # the shifted preset's uniform noise, or less where clipped
        assert np.all(np.abs(noise) <= bound * 1.0001) and np.all(np.abs(noise).max(0) > 0.05 * bound)
        np.testing.assert_array_equal(obs["robot_io"][:, 30:], exact[:, 30:])  # the last action is not a sensor
        obs, *_ = env.step(np.zeros((3, 12), np.float32))
    quiet = _vec(sensor_noise_scale=0.0)
    obs, _ = quiet.reset(seed=0)
    np.testing.assert_array_equal(obs["robot_io"], quiet.exact_robot_io)
    # the noisy observation is the same draw as before the exact readings were kept
    twin = _vec()
    np.testing.assert_array_equal(twin.reset(seed=0)[0]["robot_io"], env.reset(seed=0)[0]["robot_io"])


@pytest.mark.parametrize("history", [1, 2, 7])
def test_windows_rebuild_the_sensor_history_the_expert_sees(history):
    """The student trains on windows rebuilt from saved features; they must be what it sees when it runs."""
    env = _vec()
    obs, _ = env.reset(seed=3)
    gen, hist = GaitExpert("turn_left", trained_params("turn_left")), SensorHistory(history)
    gen.reset(3)
    hist.reset(3)
    feats, online = [], []
    for _ in range(12):
        base = gen.act(obs)
        feats.append(features(gen, obs, base))
        online.append(residual_input(gen, hist, obs, base))
        obs, *_ = env.step(base)
    feats = np.stack(feats)
    t, n = np.meshgrid(np.arange(12), np.arange(3), indexing="ij")
    rebuilt = windows(feats, t.ravel(), n.ravel(), history)
    assert rebuilt.shape == (36, input_width(history))
    np.testing.assert_array_equal(rebuilt, np.stack(online).reshape(36, -1))


def test_distill_writes_a_student_the_expert_runs_and_resumes(tmp_path):
    work, out = tmp_path / "w", tmp_path / "r"
    first = distill("turn_right", work, out, teacher=TEACHER, history=3, rounds=2, **TINY)
    run = work / "turn_right"
    assert first["rounds"] == 2 and sorted(p.name for p in run.glob("round_*.npz")) == [
        "round_000.npz",
        "round_001.npz",
    ]
    with np.load(run / "round_001.npz") as z:  # 15 steps of 4 robots
        assert z["feats"].shape == (15, 4, 68) and z["labels"].shape == (15, 4, 12) and z["alive"][0].all()
    with np.load(run / "round_000.npz") as z:  # the teacher drove: generator + scale * label is what it did
        feats, labels = z["feats"], z["labels"]
        done = feats[1:, :, 30:42]  # the next step's robot I/O holds the action taken
        base = feats[:-1, :, 53:65]  # features: robot I/O 42, command 3, clock sin / cos 8, generator action 12
        free = np.abs(labels[:-1]) < 0.999  # labels clipped at the residual's range say only "at least"
        assert free.mean() > 0.5
        np.testing.assert_allclose((base + 0.3 * labels[:-1])[free], done[free], atol=2e-6)
    student = load_residual(out / "turn_right.npz")
    teacher = load_residual(TEACHER)
    assert student.meta["history"] == 3 and student.meta["rounds"] == 2 and student.meta["samples"] > 100
    assert student.meta["distilled_from"]["sha256"] == teacher.digest
    assert student.meta["residual_scale"] == teacher.meta["residual_scale"]
    expert = ResidualExpert("turn_right", student)
    env = _vec(2)
    obs, _ = env.reset(seed=1)
    expert.reset(2)
    for _ in range(5):
        a = expert.act(obs)
        assert a.shape == (2, 12) and np.all(np.abs(a) <= 1.0)
        obs, *_ = env.step(a)

    more = distill("turn_right", work, out, teacher=TEACHER, history=3, rounds=3, **TINY)
    assert more["rounds"] == 3 and len(more["falls_per_round"]) == 1  # only the new round ran
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [e["round"] for e in log] == [0, 1, 2]
    assert load_residual(out / "turn_right.npz").meta["rounds"] == 3

    with pytest.raises(ValueError, match=r"history: 3 there, 4 now.*new --work-dir"):
        distill("turn_right", work, out, teacher=TEACHER, history=4, rounds=3, **TINY)
    (run / "round_001.npz").unlink()
    with pytest.raises(ValueError, match="round_001.npz is missing"):
        distill("turn_right", work, out, teacher=TEACHER, history=3, rounds=4, **TINY)


def test_distill_is_deterministic(tmp_path):
    a = distill("turn_right", tmp_path / "a", tmp_path / "ra", teacher=TEACHER, history=2, rounds=2, **TINY)
    b = distill("turn_right", tmp_path / "b", tmp_path / "rb", teacher=TEACHER, history=2, rounds=2, **TINY)
    one, two = load_residual(a["out"]).arrays(), load_residual(b["out"]).arrays()
    assert one.keys() == two.keys() and all(np.array_equal(one[k], two[k]) for k in one)


def test_distill_steps_on_its_own_torch_threads_whatever_ran_before(tmp_path, monkeypatch):
    """train-experts --reproduce runs PPO (its rollouts on one torch thread) and then the
    students in one process: the students' Adam steps must not inherit that one thread."""
    import os

    import torch

    from gym_legged.go1.residual_train import train

    seen = []
    adam_step = torch.optim.Adam.step
    monkeypatch.setattr(torch.optim.Adam, "step", lambda self, *a, **k: (seen.append(torch.get_num_threads()),
                                                                        adam_step(self, *a, **k))[1])  # fmt: skip
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(3)
        train("turn_left", tmp_path / "p", out_dir=tmp_path / "po", steps=128, num_envs=4, threads=1)
        assert torch.get_num_threads() == 3  # train() restores its caller's count
        torch.set_num_threads(1)
        distill("turn_right", tmp_path / "a", tmp_path / "ra", teacher=TEACHER, history=2, rounds=1, **TINY)
        assert set(seen[-3:]) == {os.cpu_count()} and torch.get_num_threads() == 1  # all cores, then restored
        distill("turn_right", tmp_path / "b", tmp_path / "rb", teacher=TEACHER, history=2, rounds=1, threads=1,
                **TINY)  # fmt: skip
        assert set(seen[-3:]) == {1}
    finally:
        torch.set_num_threads(before)


def test_distill_pushes_as_hard_as_asked_and_records_it(tmp_path, monkeypatch):
    made = []
    make_vec = gym.make_vec
    monkeypatch.setattr(gym, "make_vec", lambda *a, **kw: (made.append(kw), make_vec(*a, **kw))[1])
    work, out = tmp_path / "w", tmp_path / "r"
    distill("turn_right", work, out, teacher=TEACHER, history=2, rounds=1, push_velocity=1.2, **TINY)
    assert made[-1]["push_velocity"] == 1.2 and made[-1]["push_interval"] == 2.0
    assert load_residual(out / "turn_right.npz").meta["push_velocity"] == 1.2
    with pytest.raises(ValueError, match=r"push_velocity: 1.2 there, None now"):
        distill("turn_right", work, out, teacher=TEACHER, history=2, rounds=2, **TINY)
    # by default the preset's pushes, recorded by their absence
    distill("turn_right", tmp_path / "w2", tmp_path / "r2", teacher=TEACHER, history=2, rounds=1, **TINY)
    assert made[-1]["push_velocity"] is None and made[-1]["randomization"] == "shifted"
    assert "push_velocity" not in load_residual(tmp_path / "r2" / "turn_right.npz").meta
    with pytest.raises(ValueError, match=r"push_velocity must be a number from 0 to 5 m/s"):
        distill("turn_right", tmp_path / "w3", tmp_path / "r3", teacher=TEACHER, push_velocity=-1, **TINY)
    assert not (tmp_path / "w3").exists()


def test_distill_rounds_on_overridden_ranges_record_them_and_resume_only_alike(tmp_path, monkeypatch):
    made = []
    make_vec = gym.make_vec
    monkeypatch.setattr(gym, "make_vec", lambda *a, **kw: (made.append(kw), make_vec(*a, **kw))[1])
    work, out = tmp_path / "w", tmp_path / "r"
    corner = {"kp_factor_range": (0.75, 0.8), "added_mass_range": [1, 1.5]}
    distill("turn_right", work, out, teacher=TEACHER, history=2, rounds=1, overrides=corner, push_interval=1.0,
            **TINY)  # fmt: skip
    assert made[-1]["kp_factor_range"] == (0.75, 0.8) and made[-1]["added_mass_range"] == (1.0, 1.5)
    assert made[-1]["push_interval"] == 1.0 and made[-1]["randomization"] == "shifted"
    meta = load_residual(out / "turn_right.npz").meta
    assert meta["randomization_overrides"] == {"kp_factor_range": [0.75, 0.8], "added_mass_range": [1.0, 1.5]}
    assert meta["push_interval"] == 1.0
    # the same ranges resume
    distill("turn_right", work, out, teacher=TEACHER, history=2, rounds=2, overrides=corner, push_interval=1, **TINY)
    with pytest.raises(ValueError, match=r"overrides: \{'kp_factor_range': \[0.75, 0.8\], .*\} there, \{\} now"):
        distill("turn_right", work, out, teacher=TEACHER, history=2, rounds=3, push_interval=1.0, **TINY)
    # a work folder from before the option meant none by its absence
    config = work / "turn_right" / "config.json"
    saved = json.loads(config.read_text())
    config.write_text(json.dumps({k: v for k, v in saved.items() if k != "overrides"}))
    distill("turn_right", work, out, teacher=TEACHER, history=2, rounds=3, push_interval=1.0, **TINY)
    assert "randomization_overrides" not in load_residual(out / "turn_right.npz").meta
    bad = [({"kp_factor": (0.7, 0.8)}, r"override\(s\) \['kp_factor'\]; valid keys: .*'kp_factor_range'"),
           ({"push_velocity": 1.0}, r"cannot be overridden here: set push_velocity \(--push-velocity\) instead"),
           ({"kp_factor_range": (0.9, 0.8)}, r"kp_factor_range must be finite with low <= high"),
           ({"sensor_noise_scale": None}, "an override needs a value")]  # fmt: skip
    for overrides, message in bad:
        with pytest.raises(ValueError, match=message):
            distill("turn_right", tmp_path / "w2", tmp_path / "r2", teacher=TEACHER, overrides=overrides, **TINY)
    with pytest.raises(ValueError, match=r"push_interval must be a positive number of seconds, or None"):
        distill("turn_right", tmp_path / "w2", tmp_path / "r2", teacher=TEACHER, push_interval=0, **TINY)
    assert not (tmp_path / "w2").exists() and not (tmp_path / "r2").exists()


def test_a_robot_that_fell_is_drawn_fall_weight_times_as_often():
    alive = np.ones((10, 3), bool)
    alive[5:, 1] = False  # robot 1 fell at step 5: 5 steps up, the others 10 each
    feats, labels = np.zeros((10, 3, 2)), np.zeros((10, 3, 12))
    rng = np.random.default_rng(0)

    def share_of_robot_1(fall_weight, k=40_000):
        data = [_round_data(feats, labels, alive, fall_weight), _round_data(feats, labels, np.ones((4, 3), bool), 5.0)]
        hits = total = 0
        for r, pick in _draw(data, k, rng):
            assert pick.min() >= 0 and pick.max() < len(data[r][2])
            hits += int((data[r][3][pick] == 1).sum()) if r == 0 else 0
            total += len(pick)
        assert total == k
        return hits / k

    assert _round_data(feats, labels, alive, 1.0)[4] is None  # every step alike, as before the option
    assert _round_data(feats, labels, np.ones((4, 3), bool), 5.0)[4] is None  # nobody fell
    # round 0: 25 steps up (robot 1's 5 of them), round 1: 12; uniform draws give robot 1 5 / 37
    assert share_of_robot_1(1.0) == pytest.approx(5 / 37, abs=0.01)
    assert share_of_robot_1(5.0) == pytest.approx(25 / 57, abs=0.01)  # its steps weigh 5: 25 of 20 + 25 + 12


def test_distill_fall_weight_is_recorded_and_resumes_only_alike(tmp_path):
    work, out = tmp_path / "w", tmp_path / "r"
    distill("turn_right", work, out, teacher=TEACHER, history=2, rounds=1, fall_weight=4, **TINY)
    assert load_residual(out / "turn_right.npz").meta["fall_weight"] == 4.0
    with pytest.raises(ValueError, match=r"fall_weight: 4.0 there, 1.0 now"):
        distill("turn_right", work, out, teacher=TEACHER, history=2, rounds=2, **TINY)
    distill("turn_right", work, out, teacher=TEACHER, history=2, rounds=2, fall_weight=4.0, **TINY)
    # a work folder from before the option meant 1 by its absence
    config = work / "turn_right" / "config.json"
    saved = json.loads(config.read_text())
    config.write_text(json.dumps({k: v for k, v in saved.items() if k != "fall_weight"}))
    with pytest.raises(ValueError, match=r"fall_weight: 1.0 there, 4.0 now"):
        distill("turn_right", work, out, teacher=TEACHER, history=2, rounds=3, fall_weight=4, **TINY)
    for bad in (0.5, 101, True, "2"):
        with pytest.raises(ValueError, match=r"fall_weight must be a number from 1 \(every step alike\) to 100"):
            distill("turn_right", tmp_path / "w2", tmp_path / "r2", teacher=TEACHER, fall_weight=bad, **TINY)
    assert not (tmp_path / "w2").exists() and not (tmp_path / "r2").exists()
    # the default records nothing
    distill("turn_right", tmp_path / "w3", tmp_path / "r3", teacher=TEACHER, history=2, rounds=1, **TINY)
    assert "fall_weight" not in load_residual(tmp_path / "r3" / "turn_right.npz").meta


def test_distill_refuses_bad_teachers_and_settings(tmp_path):
    shipped = TEACHER
    assert load_residual(shipped).meta["residual_scale"] == 0.3
    with pytest.raises(ValueError, match="a turn_right residual, not turn_left"):
        distill("turn_left", tmp_path / "w", tmp_path / "r", teacher=shipped, **TINY)
    with pytest.raises(ValueError, match="overwrite its teacher"):
        distill("turn_right", tmp_path / "w", TEACHER_DIR, **TINY)  # the default teacher, written over
    with pytest.raises(ValueError, match="history must be an integer from 1 to 50"):
        distill("turn_right", tmp_path / "w", tmp_path / "r", teacher=shipped, history=0, **TINY)
    with pytest.raises(ValueError, match="rounds must be a positive integer"):
        distill("turn_right", tmp_path / "w", tmp_path / "r", teacher=shipped, **(TINY | {"rounds": 0}))
    with pytest.raises(ValueError, match=r"residual_scale must be in \(0, 1\] action units, got 1.5"):
        distill("turn_right", tmp_path / "w", tmp_path / "r", teacher=shipped, residual_scale=1.5, **TINY)
    with pytest.raises(ValueError, match="no teacher"):
        distill("turn_right", tmp_path / "w", tmp_path / "r", teacher=tmp_path / "none.npz", **TINY)
    with pytest.raises(ValueError, match=r"must be one of \['dataset', .*'shifted', 'wide'\], got 'shiftd'"):
        distill("turn_right", tmp_path / "w", tmp_path / "r", teacher=shipped, randomization="shiftd", **TINY)
    assert not (tmp_path / "w").exists() and not (tmp_path / "r").exists()  # nothing written


def test_cli_distill_expert(tmp_path, capsys):
    args = ["distill-expert", "--skills", "turn_right", "--teacher", str(TEACHER_DIR), "--history", "2",
            "--residual-scale", "0.5", "--push-velocity", "0.8", "--randomization", "wide", "--fall-weight", "3",
            "--push-interval", "1.5", "--override", "kp_factor_range=0.7,0.8", "sensor_noise_scale=2",
            "--teacher-true-velocity", "--rounds", "1", "--robots", "2", "--round-seconds", "0.1", "--grad-steps", "2",
            "--work-dir", str(tmp_path / "w"), "--residual-dir", str(tmp_path / "r")]  # fmt: skip
    assert main(args) == 0
    assert "turn_right: 1 rounds" in capsys.readouterr().out
    student = load_residual(tmp_path / "r" / "turn_right.npz")
    assert student.meta["history"] == 2 and student.meta["residual_scale"] == 0.5
    assert student.meta["push_velocity"] == 0.8 and student.meta["randomization"] == "wide"
    assert student.meta["fall_weight"] == 3.0 and student.meta["push_interval"] == 1.5
    assert student.meta["randomization_overrides"] == {"kp_factor_range": [0.7, 0.8], "sensor_noise_scale": 2.0}
    assert student.meta["distilled_from"]["teacher_true_velocity"] is True
    assert main(["distill-expert", "--skills", "turn_right", "--teacher", str(tmp_path / "nothing")]) == 2
    assert "no turn_right.npz there" in capsys.readouterr().err
    assert main(["distill-expert", "--skills", "walk"]) == 2
    assert "trot" in capsys.readouterr().err


def test_a_privileged_teacher_reads_the_true_velocity_and_its_student_does_not(tmp_path, monkeypatch):
    from gym_legged.go1.residual_train import train

    gen = GaitExpert("trot", trained_params("trot"), privileged=True)
    env = _vec(3)
    obs, _ = env.reset(seed=0)
    gen.reset(3)
    with pytest.raises(ValueError, match=r"privileged trot generator needs obs\['base_lin_vel'\]"):
        gen.act(obs)
    v = np.array([[0.1, 0.2, 0.0], [0.3, -0.1, 0.05], [0.0, 0.0, 0.0]])
    gen.act({**obs, "base_lin_vel": v})
    np.testing.assert_array_equal(gen.v_est, v[:, :2])
    # a privileged teacher, trained on exact readings
    train("trot", tmp_path / "w", out_dir=tmp_path / "t", steps=128, num_envs=4, threads=1, sensor_noise_scale=0,
          privileged_velocity=True)  # fmt: skip
    teacher = load_residual(tmp_path / "t" / "trot.npz")
    assert teacher.meta["privileged_velocity"] is True and teacher.meta["sensor_noise_scale"] == 0.0
    assert ResidualExpert("trot", teacher).privileged and ResidualExpert("trot", teacher).expert.privileged
    with pytest.raises(ValueError, match="runs on a privileged generator, and the generator given is not"):
        ResidualExpert("trot", teacher, expert=GaitExpert("trot", trained_params("trot")))
    # distilled: the teacher is given the velocity of the step before (zeros at the start)
    infos, given = [], []
    make_vec = gym.make_vec

    class Recorded:
        def __init__(self, env):
            self.env = env

        def __getattr__(self, name):
            return getattr(self.env, name)

        def step(self, action):
            out = self.env.step(action)
            infos.append(np.asarray(out[-1]["base_lin_vel"]).copy())
            return out

    monkeypatch.setattr(gym, "make_vec", lambda *a, **kw: Recorded(make_vec(*a, **kw)))
    act = ResidualExpert.act
    monkeypatch.setattr(ResidualExpert, "act", lambda self, o: (given.append(o.get("base_lin_vel")), act(self, o))[1])
    distill("trot", tmp_path / "d", tmp_path / "s", teacher=tmp_path / "t" / "trot.npz", history=2, rounds=1, **TINY)
    assert len(given) == len(infos) == 15 and not given[0].any()
    for before, seen in zip(infos, given[1:]):
        np.testing.assert_array_equal(seen, before)
    student = load_residual(tmp_path / "s" / "trot.npz")
    assert student.meta["distilled_from"]["privileged_velocity"] is True
    assert "privileged_velocity" not in student.meta and not ResidualExpert("trot", student).privileged


def test_a_teacher_on_odometry_runs_on_the_true_velocity_when_asked(tmp_path, monkeypatch):
    """teacher_true_velocity: the PPO teacher's generator reads the true velocity; its student's does not."""
    teacher = load_residual(TEACHER)
    assert not teacher.meta.get("privileged_velocity", False)
    run_true = ResidualExpert("turn_right", teacher, true_velocity=True)
    assert run_true.privileged and run_true.expert.privileged and not ResidualExpert("turn_right", teacher).privileged
    env = _vec(2)
    obs, _ = env.reset(seed=0)
    run_true.reset(2)
    with pytest.raises(ValueError, match=r"privileged turn_right generator needs obs\['base_lin_vel'\]"):
        run_true.act(obs)
    v = np.array([[0.05, -0.02, 0.0], [0.0, 0.01, 0.3]])
    run_true.act({**obs, "base_lin_vel": v})
    np.testing.assert_array_equal(run_true.expert.v_est, v[:, :2])
    with pytest.raises(ValueError, match=r"runs on a privileged generator \(true_velocity\), and the generator given"):
        ResidualExpert("turn_right", teacher, expert=GaitExpert("turn_right", trained_params("turn_right")),
                       true_velocity=True)  # fmt: skip
    with pytest.raises(ValueError, match="true_velocity must be True or False, got 1"):
        ResidualExpert("turn_right", teacher, true_velocity=1)

    given = []
    act = ResidualExpert.act
    monkeypatch.setattr(ResidualExpert, "act", lambda self, o: (given.append((self.privileged, "base_lin_vel" in o)),
                                                                 act(self, o))[1])  # fmt: skip
    work, out = tmp_path / "w", tmp_path / "r"
    distill("turn_right", work, out, teacher=TEACHER, history=2, rounds=1, teacher_true_velocity=True, **TINY)
    assert len(given) == 15 and set(given) == {(True, True)}  # round 0: the teacher drives, on the true velocity
    student = load_residual(out / "turn_right.npz")
    assert student.meta["distilled_from"]["teacher_true_velocity"] is True
    assert student.meta["distilled_from"]["privileged_velocity"] is True
    assert "privileged_velocity" not in student.meta and not ResidualExpert("turn_right", student).privileged
    with pytest.raises(ValueError, match=r"teacher_true_velocity: True there, False now"):
        distill("turn_right", work, out, teacher=TEACHER, history=2, rounds=2, **TINY)
    for bad in (1, "yes", None):
        with pytest.raises(ValueError, match="teacher_true_velocity must be True or False"):
            distill("turn_right", tmp_path / "w2", tmp_path / "r2", teacher=TEACHER, teacher_true_velocity=bad, **TINY)
    assert not (tmp_path / "w2").exists() and not (tmp_path / "r2").exists()
    # a work folder from before the option meant False by its absence; the default records nothing
    config = work / "turn_right" / "config.json"
    saved = json.loads(config.read_text())
    config.write_text(json.dumps({k: v for k, v in saved.items() if k != "teacher_true_velocity"}))
    with pytest.raises(ValueError, match=r"teacher_true_velocity: False there, True now"):
        distill("turn_right", work, out, teacher=TEACHER, history=2, rounds=2, teacher_true_velocity=True, **TINY)
    distill("turn_right", tmp_path / "w3", tmp_path / "r3", teacher=TEACHER, history=2, rounds=1, **TINY)
    assert "teacher_true_velocity" not in load_residual(tmp_path / "r3" / "turn_right.npz").meta["distilled_from"]
