"""The evaluation protocol (lerobot_diffuseloco.evaluation) and ``diffuseloco eval``."""

import json
import sys

import numpy as np
import pytest

from gym_legged.go1.skills import SKILLS
from gym_legged.policy import LocomotionPolicy
from lerobot_diffuseloco.cli import main
from lerobot_diffuseloco.evaluation import (
    TASKS,
    MixturePolicy,
    evaluate,
    format_table,
    make_policy,
    parse_policy_spec,
    run_trials,
    tracking_errors,
    write_json,
)

# Short trials: the standing robot's pitch rocking after the drop at reset has died out by 3 s.
FAST = {"settle_s": 3.0, "measure_s": 1.0, "progress": False}
METRICS = {"stability", "ev_mean", "ev_std", "ev_trial_mean", "ev_trial_std", "rp_angvel", "gaits"}


class Collapse(LocomotionPolicy):
    """Robots ``fall_every``-th (0, k, 2k, ...) fold their legs and fall; the others stand."""

    name = "collapse"

    def __init__(self, fall_every: int = 2) -> None:
        self.fall_every = fall_every
        self.reset_calls: list[list[int]] = []

    def reset(self, num_envs: int) -> None:
        self.reset_calls = []

    def reset_envs(self, idx: np.ndarray) -> None:
        self.reset_calls.append(list(idx))

    def act(self, obs):
        a = np.zeros((len(obs["goal"]), 12), dtype=np.float32)
        a[:: self.fall_every, 1::3] = 1.0  # hips forward
        a[:: self.fall_every, 2::3] = -1.0  # knees fully bent
        return a


@pytest.fixture(scope="module")
def stand_result():
    return evaluate("stand", trials=3, **FAST)


def test_result_follows_the_json_schema(stand_result, tmp_path):
    r = stand_result
    assert list(r) == ["policy", "env", "condition", "trials", "tasks"]
    assert r["policy"] == "stand" and r["env"] == "Go1Locomotion-v0" and r["condition"] == "nominal"
    assert type(r["trials"]) is int and r["trials"] == 3
    assert list(r["tasks"]) == list(TASKS) == ["forward_0.3", "forward_0.5", "forward_0.7", "turn_left", "turn_right"]
    for task, m in r["tasks"].items():
        assert set(m) == METRICS, task
        for key in ("stability", "ev_mean", "ev_std", "ev_trial_mean", "ev_trial_std", "rp_angvel"):
            assert type(m[key]) is float, (task, key)
        assert list(m["gaits"]) == ["trot", "pace", "other"]
        assert all(type(v) is float for v in m["gaits"].values())
        assert sum(m["gaits"].values()) == pytest.approx(1.0)
    path = write_json(r, tmp_path / "sub" / "eval.json")
    assert json.loads(path.read_text()) == r


def test_standing_robot_metrics(stand_result):
    for task, m in stand_result["tasks"].items():
        assert m["stability"] == 100.0, task
        # Standing still: the whole command is missed, on either axis.
        assert m["ev_mean"] == pytest.approx(100.0, abs=1.0), task
        assert m["ev_trial_mean"] == pytest.approx(100.0, abs=1.0), task
        assert m["ev_std"] == pytest.approx(0.0, abs=1e-9), task  # nominal: identical robots
        assert 0.0 <= m["rp_angvel"] < 0.02, task
        assert m["gaits"] == {"trot": 0.0, "pace": 0.0, "other": 1.0}, task


def test_same_seed_same_result_and_seed_matters():
    kw = dict(tasks=["forward_0.5"], trials=4, condition="shifted", **FAST)
    a, b, c = evaluate("stand", seed=0, **kw), evaluate("stand", seed=0, **kw), evaluate("stand", seed=1, **kw)
    assert json.dumps(a) == json.dumps(b)
    assert a["condition"] == "shifted"
    # Shifted dynamics differ per robot and per seed: the standing robots rock differently.
    assert a["tasks"]["forward_0.5"]["ev_std"] > 0.0
    assert a["tasks"]["forward_0.5"]["rp_angvel"] != c["tasks"]["forward_0.5"]["rp_angvel"]
    # A task's seeds follow its name, not its position in the run.
    both = evaluate("stand", seed=0, **{**kw, "tasks": ["turn_left", "forward_0.5"]})
    assert both["tasks"]["forward_0.5"] == a["tasks"]["forward_0.5"]


def test_workers_give_the_same_numbers(stand_result):
    r2 = evaluate("stand", trials=3, workers=2, tasks=["forward_0.5", "turn_right"], **FAST)
    assert r2["trials"] == 3
    assert r2["tasks"] == {t: stand_result["tasks"][t] for t in ("forward_0.5", "turn_right")}


def test_falls_are_counted_and_excluded(stand_result):
    policy = Collapse(fall_every=2)
    r = evaluate(policy, tasks=["forward_0.5"], trials=4, **FAST)
    m = r["tasks"]["forward_0.5"]
    assert r["policy"] == "collapse"
    assert m["stability"] == 50.0
    # The two standing robots alone give the metrics, equal to the all-standing run's.
    for key in ("ev_mean", "ev_trial_mean", "rp_angvel", "gaits"):
        assert m[key] == pytest.approx(stand_result["tasks"]["forward_0.5"][key]), key
    # Fallen robots are restarted by the vector env's autoreset; the policy hears of it.
    assert policy.reset_calls and all(idx == [0, 2] for idx in policy.reset_calls)

    res = run_trials(Collapse(fall_every=2), "forward_0.5", 4, seed=0, settle_steps=5, measure_steps=50)
    assert res.fell.tolist() == [True, False, True, False]
    assert (res.fall_step[[0, 2]] >= 0).all() and (res.fall_step[[1, 3]] == -1).all()
    assert np.isnan(res.ev[[0, 2]]).all() and np.isfinite(res.ev[[1, 3]]).all()
    assert np.isnan(res.ev_trial[[0, 2]]).all() and np.isfinite(res.ev_trial[[1, 3]]).all()


class Privileged(Collapse):
    """Collapse, privileged: it records the true base velocity it is given."""

    privileged = True

    def reset(self, num_envs: int) -> None:
        super().reset(num_envs)
        self.seen = []

    def act(self, obs):
        self.seen.append(obs.get("base_lin_vel"))
        return super().act(obs)


def test_a_privileged_policy_gets_the_true_base_velocity():
    policy = Privileged(fall_every=2)
    res = run_trials(policy, "forward_0.5", 4, seed=0, settle_steps=5, measure_steps=50)
    assert res.fell.tolist() == [True, False, True, False]
    seen = np.stack(policy.seen)  # (steps, robots, 3): all given, the first zeros (at rest)
    assert seen.shape == (55, 4, 3) and not seen[0].any() and np.abs(seen[1:4]).max() > 0.01
    # a fallen robot restarts at rest: zeros in the observation of the step that restarts it
    # (seen[k] is the observation after step k - 1; the autoreset comes the step after the fall)
    restart = int(res.fall_step[0]) + 2
    assert not seen[restart, 0].any() and seen[restart - 1, 0].any()
    plain = Collapse(fall_every=2)
    plain.act = lambda obs: (policy.seen.append("base_lin_vel" in obs), Collapse.act(plain, obs))[1]
    policy.seen = []
    run_trials(plain, "forward_0.5", 4, seed=0, settle_steps=1, measure_steps=2)
    assert policy.seen == [False, False, False]  # not given to the others


def test_all_fallen_task_is_valid_json(tmp_path, stand_result):
    r = evaluate(Collapse(fall_every=1), tasks=["turn_left"], trials=2, **FAST)
    m = r["tasks"]["turn_left"]
    assert m == {"stability": 0.0, "ev_mean": None, "ev_std": None, "ev_trial_mean": None, "ev_trial_std": None,
                 "rp_angvel": None, "gaits": {"trot": None, "pace": None, "other": None}}  # fmt: skip
    text = write_json(r, tmp_path / "fell.json").read_text()
    assert "NaN" not in text and json.loads(text)["tasks"]["turn_left"]["ev_mean"] is None
    table = format_table([stand_result, r])
    assert "stand [nominal, 3 trials]" in table and "collapse [nominal, 2 trials]" in table
    turn = table[table.index("turn_left") :]
    assert "n/a" in turn and "0.0" in turn
    assert "E_v, trial mean (%)" in table


def test_tracking_errors_per_step_and_of_the_trial_mean():
    wobble = np.tile([0.33, 0.27], 250)  # 10 % either side of the command, step by step
    slow = np.full(500, 0.27)  # 10 % short throughout
    still = np.zeros(500)
    ev, ev_trial = tracking_errors(0.3, np.stack([wobble, slow, still], axis=1))
    # The wobble misses by 10 % at every step, but its trial mean is on target.
    assert ev[0] == pytest.approx(10.0) and ev_trial[0] == pytest.approx(0, abs=1e-9)
    assert ev[1] == pytest.approx(10.0) and ev_trial[1] == pytest.approx(10.0)
    assert ev[2] == pytest.approx(100.0) and ev_trial[2] == pytest.approx(100.0)
    # A negative command (turn_right) is measured by its magnitude too.
    ev, ev_trial = tracking_errors(-0.3, -np.stack([wobble, slow], axis=1))
    assert ev[1] == pytest.approx(10.0) and ev_trial[0] == pytest.approx(0, abs=1e-9)


def test_table_of_an_older_result_without_the_trial_mean(stand_result):
    old = json.loads(json.dumps(stand_result))
    for m in old["tasks"].values():
        del m["ev_trial_mean"], m["ev_trial_std"]
    row = next(line for line in format_table([stand_result, old]).splitlines() if "trial mean" in line)
    assert row.split()[-1] == "-" and "±" in row


def test_table_rows_and_columns(stand_result):
    table = format_table(stand_result)
    lines = table.splitlines()
    assert lines[0].split()[:2] == ["task", "metric"]
    for task in TASKS:
        assert task in table
    assert table.count("Stability (%)") == 5 and table.count("E_v (%)") == 5
    assert table.count("E_v, trial mean (%)") == 5
    assert table.count("100.0 ± 0.0") == 10 and table.count("0 / 0 / 100") == 5


class Marker(LocomotionPolicy):
    """A stand-in expert whose actions say which skill it is (for the mixture's routing)."""

    def __init__(self, skill: str) -> None:
        self.skill, self.value = skill, float(SKILLS.index(skill) + 1) / 10
        self.resets: list = []

    def reset(self, num_envs: int) -> None:
        self.resets.append(("all", num_envs))

    def reset_envs(self, idx) -> None:
        self.resets.append(("some", list(idx)))

    def act(self, obs):
        return np.full((len(obs["goal"]), 12), self.value, dtype=np.float32)


def _obs(goals):
    goals = np.asarray(goals, dtype=np.float32)
    return {"robot_io": np.zeros((len(goals), 42), np.float32), "goal": goals}


def test_mixture_routes_each_robot_to_one_serving_expert():
    mix = MixturePolicy(Marker, seed=0)
    mix.reset(40)
    obs = _obs([(0.5, 0.0, 0.0)] * 32 + [(0.0, 0.0, 0.3)] * 4 + [(0.0, 0.0, -0.3)] * 4)
    a = mix.act(obs)
    skill_of = [SKILLS[int(round(v * 10)) - 1] for v in a[:, 0]]
    assert (a == a[:, :1]).all()
    assert set(skill_of[:32]) == {"trot", "pace"}  # both forward experts drawn
    assert set(skill_of[32:36]) == {"turn_left"} and set(skill_of[36:]) == {"turn_right"}
    # The choice is held for the episode, and seeded.
    assert (mix.act(obs) == a).all()
    again = MixturePolicy(Marker, seed=0)
    again.reset(40)
    assert (again.act(obs) == a).all()
    other = MixturePolicy(Marker, seed=1)
    other.reset(40)
    assert not (other.act(obs) == a).all()
    # A robot whose episode restarts draws again, and its expert hears of it.
    mix.reset_envs(np.array([0]))
    mix.act(_obs([(0.0, 0.0, 0.3)] + [(0.5, 0.0, 0.0)] * 31 + [(0.0, 0.0, 0.3)] * 4 + [(0.0, 0.0, -0.3)] * 4))
    assert mix.experts["turn_left"].resets[-1] == ("some", [0])
    with pytest.raises(ValueError, match="no expert"):
        mix.reset(1)
        mix.act(_obs([(0.0, 0.5, 0.0)]))


def test_expert_specs_are_validated_before_importing_the_experts(monkeypatch):
    monkeypatch.setitem(sys.modules, "gym_legged.go1.experts", None)  # importing it would fail
    with pytest.raises(ValueError) as e:
        make_policy("expert:unknown", "Go1Locomotion-v0")
    for skill in SKILLS:
        assert skill in str(e.value)
    assert parse_policy_spec("expert:mix") == ("expert", "mix")
    assert parse_policy_spec("expert:trot") == ("expert", "trot")
    assert parse_policy_spec("gait:pace") == ("gait", "pace")
    with pytest.raises(ValueError, match=r"unknown gait generator 'mix'.*gait:turn_right"):
        make_policy("gait:mix", "Go1Locomotion-v0")
    assert parse_policy_spec("stand") == ("stand", "")
    from lerobot_diffuseloco.default_policy import DEFAULT_CHECKPOINT

    assert parse_policy_spec("default") == ("checkpoint", str(DEFAULT_CHECKPOINT))


def test_overrides_replace_parts_of_the_condition_and_are_recorded(stand_result):
    import dataclasses

    from gym_legged.go1.randomize import PRESETS, DomainRandomization

    # Every field of the shifted condition overridden with the nominal robot's value: the
    # nominal numbers, to the digit (pushes of zero velocity change nothing).
    nominal = dataclasses.asdict(PRESETS["none"])
    overrides = {k: nominal[k] for k in DomainRandomization.fields_as_keywords() if nominal[k] is not None}
    overrides["push_velocity"] = 0.0
    r = evaluate("stand", trials=3, condition="shifted", overrides=overrides, **FAST)
    assert r["tasks"] == stand_result["tasks"]
    assert r["condition"] == "shifted" and list(r) == ["policy", "env", "condition", "trials", "tasks", "overrides"]
    assert r["overrides"]["friction_range"] == [nominal["friction_range"][0]] * 2
    assert json.loads(json.dumps(r)) == r
    # One part changed: the numbers move, the label says what was changed.
    soft = evaluate("stand", trials=3, tasks=["turn_left"], overrides={"kp_factor_range": (0.5, 0.5)}, **FAST)
    assert soft["overrides"] == {"kp_factor_range": [0.5, 0.5]}
    assert soft["tasks"]["turn_left"]["rp_angvel"] != stand_result["tasks"]["turn_left"]["rp_angvel"]
    assert "stand [nominal, kp_factor_range=0.5,0.5, 3 trials]" in format_table(soft)
    # Another physics step: other numbers, recorded like an override.
    coarse = evaluate("stand", trials=3, tasks=["turn_left"], overrides={"physics_dt": 0.004}, **FAST)
    assert coarse["overrides"] == {"physics_dt": 0.004}
    assert coarse["tasks"]["turn_left"]["rp_angvel"] != stand_result["tasks"]["turn_left"]["rp_angvel"]
    assert "stand [nominal, physics_dt=0.004, 3 trials]" in format_table(coarse)


def test_per_sensor_noise_overrides():
    # Each sensor's noise can be switched off alone; all four off is the exact sensors of
    # sensor_noise_scale=0, to the digit (the shifted condition's other parts unchanged).
    run = {"tasks": ["turn_right"], "trials": 2, "condition": "shifted", "settle_s": 1.0, "measure_s": 1.0,
           "progress": False}  # fmt: skip
    sensors = ("ang_vel", "gravity", "joint_pos", "joint_vel")
    noisy = evaluate("expert:turn_right", **run)["tasks"]
    exact = evaluate("expert:turn_right", overrides={"sensor_noise_scale": 0}, **run)["tasks"]
    none = evaluate("expert:turn_right", overrides={f"{k}_noise_scale": 0 for k in sensors}, **run)
    gyro = evaluate("expert:turn_right", overrides={"ang_vel_noise_scale": 0}, **run)
    assert none["tasks"] == exact
    assert gyro["tasks"] != noisy and gyro["tasks"] != exact
    assert gyro["overrides"] == {"ang_vel_noise_scale": 0.0}


def test_bad_overrides_name_the_problem():
    with pytest.raises(ValueError, match=r"override\(s\) \['noise'\]; valid keys: .*friction_range.*, and physics_dt"):
        evaluate("stand", overrides={"noise": 0})
    with pytest.raises(ValueError, match=r"friction_range must be finite with low <= high"):
        evaluate("stand", overrides={"friction_range": (2.0, 1.0)})
    with pytest.raises(ValueError, match="set push_velocity to 0"):
        evaluate("stand", overrides={"push_interval": None})
    with pytest.raises(ValueError, match="joint_vel_noise_scale must be a finite number >= 0"):
        evaluate("stand", overrides={"joint_vel_noise_scale": -0.5})
    with pytest.raises(ValueError, match=r"physics_dt must divide the control period \(0.02 s\)"):
        evaluate("stand", overrides={"physics_dt": 0.003})


def test_physics_dt_is_taken_beside_the_randomization_overrides():
    from gym_legged.go1.randomize import check_overrides as check_randomization
    from lerobot_diffuseloco.evaluation import check_overrides

    both = check_overrides("shifted", {"sensor_noise_scale": 0, "physics_dt": 0.004})
    assert both == {"sensor_noise_scale": 0.0, "physics_dt": 0.004}
    assert check_overrides("nominal", {"physics_dt": 0.004}) == {"physics_dt": 0.004}
    with pytest.raises(ValueError, match=r"\['noise'\]; valid keys: .*, and physics_dt \(the physics timestep"):
        check_overrides("shifted", {"noise": 0, "physics_dt": 0.004})
    # the randomization's own check leaves a caller's extra key to the caller, and knows no other
    extra = {"physics_dt": "the physics timestep"}
    got = check_randomization("shifted", {"physics_dt": "?", "push_velocity": 0}, extra=extra)
    assert got == {"push_velocity": 0.0}
    assert check_randomization("shifted", {"physics_dt": "?"}, extra=extra) == {}
    with pytest.raises(ValueError, match=r"\['physics_dt'\]; valid keys: \[.*'push_velocity'\]$"):
        check_randomization("shifted", {"physics_dt": 0.004})


def test_bad_input_names_the_valid_choices(tmp_path):
    with pytest.raises(ValueError, match=r"unknown task 'walk'.*forward_0.3.*turn_right"):
        evaluate("stand", tasks=["walk"])
    with pytest.raises(ValueError, match=r"unknown condition 'wild'.*nominal.*shifted"):
        evaluate("stand", condition="wild")
    with pytest.raises(ValueError, match=r"unknown policy spec 'mpc'.*stand.*expert:mix"):
        evaluate("mpc")
    with pytest.raises(ValueError, match="no such file"):
        make_policy(str(tmp_path / "missing.onnx"), "Go1Locomotion-v0")
    with pytest.raises(ValueError, match="is a folder but not a DiffuseLoco checkpoint"):
        make_policy(str(tmp_path), "Go1Locomotion-v0")
    with pytest.raises(ValueError, match=r"unknown env 'Cheetah-v0'.*Go1Locomotion-v0"):
        evaluate("stand", env_id="Cheetah-v0")
    with pytest.raises(ValueError, match="trials must be a positive integer"):
        evaluate("stand", trials=0)
    with pytest.raises(ValueError, match="workers > 1 needs a policy spec"):
        evaluate(Collapse(), workers=2)
    with pytest.raises(ValueError, match="measure_s must be at least"):
        evaluate("stand", measure_s=0.0)


def test_cli_eval_prints_the_table_and_writes_the_json(tmp_path, capsys):
    out = tmp_path / "res" / "stand.json"
    # The protocol's own durations (1 s settling, 10 s measured), two robots.
    assert main(["eval", "--policy", "stand", "--tasks", "forward_0.5", "--trials", "2", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["trials"] == 2 and list(r["tasks"]) == ["forward_0.5"] and r["condition"] == "nominal"
    m = r["tasks"]["forward_0.5"]
    assert m["stability"] == 100.0 and m["ev_mean"] == pytest.approx(100.0, abs=2.0)
    printed = capsys.readouterr().out
    assert "forward_0.5" in printed and "E_v (%)" in printed and str(out) in printed
    ablated = tmp_path / "ablated.json"
    argv = ["eval", "--policy", "stand", "--tasks", "turn_left", "--trials", "1", "--condition", "shifted",
            "--override", "sensor_noise_scale=0", "friction_range=0.5,1.0", "--json", str(ablated)]  # fmt: skip
    assert main(argv) == 0
    assert json.loads(ablated.read_text())["overrides"] == {"sensor_noise_scale": 0.0, "friction_range": [0.5, 1.0]}
    assert "shifted, sensor_noise_scale=0, friction_range=0.5,1" in capsys.readouterr().out


@pytest.mark.parametrize(
    "args, message",
    [
        (["--policy", "expert:unknown"], "valid skills: ['trot', 'pace', 'turn_left', 'turn_right']"),
        (["--policy", "stand", "--tasks", "forward_0.4"], "unknown task 'forward_0.4'; valid tasks:"),
        (["--policy", "stand", "--condition", "wild"], "valid conditions: ['nominal', 'shifted']"),
        (["--policy", "nope"], "unknown policy spec 'nope'; valid specs:"),
        (["--policy", "stand", "--trials", "0"], "trials must be a positive integer"),
        (["--policy", "stand", "--override", "sensor_noise_scale"], "write KEY=VALUE, VALUE a number or LOW,HIGH"),
        (["--policy", "stand", "--override", "friction_range=1,2,3"], "write KEY=VALUE"),
        (["--policy", "stand", "--override", "gravity=0"], "unknown randomization override(s) ['gravity']"),
    ],
)
def test_cli_eval_bad_input_exits_2(args, message, tmp_path, capsys):
    out = tmp_path / "x.json"
    assert main(["eval", *args, "--json", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("diffuseloco eval: error:") and message in err
    assert not out.exists()


def test_expert_specs_build_the_source_experts():
    trot = make_policy("expert:trot", "Go1Locomotion-v0")
    assert isinstance(trot, LocomotionPolicy) and trot.name == "expert:trot"
    mix = make_policy("expert:mix", "Go1Locomotion-v0")
    assert isinstance(mix, MixturePolicy)
    res = run_trials(mix, "forward_0.5", 8, seed=0, settle_steps=5, measure_steps=20)
    assert res.fell.shape == (8,)
    assert {mix.skills[j] for j in mix.assigned} == {"trot", "pace"}  # both forward experts drove robots
    assert set(mix.experts) == {"trot", "pace"}
    with pytest.raises(ValueError, match="source experts exist for"):
        make_policy("expert:trot", "Cassie-v0")


def test_gait_specs_run_the_bare_gait_generator():
    from gym_legged.go1.experts import GaitExpert
    from gym_legged.go1.residual import ResidualExpert

    gait = make_policy("gait:trot", "Go1Locomotion-v0")
    assert type(gait) is GaitExpert and gait.name == "gait:trot"
    assert isinstance(make_policy("expert:trot", "Go1Locomotion-v0"), ResidualExpert)
    # Two workers rebuild it from the spec; the label and the gait say what ran.
    r = evaluate("gait:pace", tasks=["forward_0.5"], trials=2, workers=2, **FAST)
    assert r["policy"] == "gait:pace" and "gait:pace [nominal, 2 trials]" in format_table(r)
    full = evaluate("expert:pace", tasks=["forward_0.5"], trials=2, **FAST)["tasks"]["forward_0.5"]
    bare = r["tasks"]["forward_0.5"]
    assert bare["stability"] == 100.0 and bare["gaits"]["pace"] > 0.8
    assert bare["ev_mean"] != full["ev_mean"]  # the residual is off
    with pytest.raises(ValueError, match="source experts exist for"):
        make_policy("gait:trot", "Cassie-v0")


def test_expert_set_specs_run_that_sets_residuals():
    """``expert:<skill>@SET`` / ``expert:mix@SET``: the named set's residuals drive the robots,
    in every worker, and the result says which set ran."""
    import hashlib

    from gym_legged.go1.experts import expert_set_files

    files = expert_set_files("2026-12-15")
    assert parse_policy_spec("expert:mix@2026-12-15") == ("expert", "mix@2026-12-15")
    trot = make_policy("expert:trot@2026-12-15", "Go1Locomotion-v0")
    assert trot.residual.digest == hashlib.sha256(files["trot"].read_bytes()).hexdigest()
    assert trot.residual.digest != make_policy("expert:trot").residual.digest  # not the shipped one
    mix = make_policy("expert:mix@2026-12-15", "Go1Locomotion-v0")
    assert mix.name == "expert:mix@2026-12-15"
    run_trials(mix, "forward_0.5", 8, seed=0, settle_steps=5, measure_steps=5)
    assert set(mix.experts) == {"trot", "pace"}
    for skill, expert in mix.experts.items():
        assert expert.residual.digest == hashlib.sha256(files[skill].read_bytes()).hexdigest()
    # Two workers rebuild it from the spec: every set expert stays up on its task.
    r = evaluate("expert:mix@2026-12-15", tasks=["forward_0.5", "turn_left", "turn_right"], trials=4, workers=2,
                 **FAST)  # fmt: skip
    assert r["policy"] == "expert:mix@2026-12-15"
    assert {t: v["stability"] for t, v in r["tasks"].items()} == dict.fromkeys(r["tasks"], 100.0)
    with pytest.raises(ValueError, match=r"unknown expert set 'bogus' in policy spec 'expert:trot@bogus'; valid sets"):
        parse_policy_spec("expert:trot@bogus")


def test_expert_file_specs_run_that_file(tmp_path, capsys):
    """``expert:<skill>=FILE``: the file's residual drives the robots, in every worker; a privileged
    teacher's file runs on the true velocity; bad files and skills are clear errors."""
    from gym_legged.go1.distill import TEACHER_DIR
    from gym_legged.go1.residual import load_residual

    teacher = TEACHER_DIR / "turn_right.npz"
    spec = f"expert:turn_right={teacher}"
    assert parse_policy_spec(spec) == ("expert", f"turn_right={teacher}")
    policy = make_policy(spec, "Go1Locomotion-v0")
    assert policy.name == spec and policy.residual.digest == load_residual(teacher).digest
    assert policy.residual.digest != make_policy("expert:turn_right").residual.digest  # not the shipped student
    r = evaluate(spec, tasks=["turn_right"], trials=2, workers=2, **FAST)
    assert r["policy"] == spec and r["tasks"]["turn_right"]["stability"] == 100.0

    # A privileged teacher (its meta says so) runs on a privileged generator, fed the true velocity.
    res = load_residual(teacher)
    res.meta["privileged_velocity"] = True
    priv = res.save(tmp_path / "priv" / "turn_right.npz")
    teacher_policy = make_policy(f"expert:turn_right={priv}", "Go1Locomotion-v0")
    assert teacher_policy.privileged and teacher_policy.expert.privileged
    assert not run_trials(teacher_policy, "turn_right", 2, seed=0, settle_steps=5, measure_steps=5).fell.any()

    with pytest.raises(ValueError, match=r"expert:<skill>=FILE takes one of the skills .*'mix'.*takes no file"):
        parse_policy_spec(f"expert:mix={teacher}")
    with pytest.raises(ValueError, match=r"takes one of the skills .*not 'walk'"):
        parse_policy_spec(f"expert:walk={teacher}")
    with pytest.raises(ValueError, match=r"no residual file '.*none.npz'; give the .npz that diffuseloco train"):
        parse_policy_spec(f"expert:pace={tmp_path / 'none.npz'}")
    with pytest.raises(ValueError, match=r"is a residual of 'turn_right', not of 'pace'"):
        make_policy(f"expert:pace={teacher}", "Go1Locomotion-v0")
    assert main(["eval", "--policy", f"expert:pace={tmp_path / 'none.npz'}", "--tasks", "forward_0.3"]) == 2
    assert "no residual file" in capsys.readouterr().err
