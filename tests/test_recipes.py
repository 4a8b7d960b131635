import json

import numpy as np
import pytest

from gym_legged.go1.distill import TEACHER_DIR
from gym_legged.go1.experts import RESIDUAL_DIR
from gym_legged.go1.recipes import load_recipes, options, recipe_steps, reproduce, run_steps
from gym_legged.go1.residual import ResidualEnsemble, ResidualMLP, load_residual
from gym_legged.go1.skills import SKILLS


@pytest.mark.parametrize("skill", SKILLS)
def test_each_shipped_recipe_is_the_chain_its_shipped_residual_records(skill):
    recipe = load_recipes()[skill]
    shipped = load_residual(RESIDUAL_DIR / f"{skill}.npz")
    if "distill" in recipe:  # the chain made the teacher; the shipped file is its student(s)
        teacher = load_residual(TEACHER_DIR / f"{skill}.npz")
        students = recipe["distill"]
        made = shipped.members if isinstance(shipped, ResidualEnsemble) else [shipped]
        assert len(made) == len(students), skill
        if len(students) > 1:
            total = sum(s["weight"] for s in students)
            weights = shipped.weights or [1 / len(made)] * len(made)  # None: equal
            np.testing.assert_allclose(weights, [s["weight"] / total for s in students])
        for student, member in zip(students, made):
            opts, meta = student["options"], member.meta
            assert meta["distilled_from"]["sha256"] == teacher.digest
            assert meta["rounds"] == opts["rounds"][-1]
            for key, value in opts.items():
                if value is not None and key not in ("rounds", "teacher_true_velocity"):  # None: the teacher's
                    assert meta.get(key, value) == value, (key, meta.get(key), value)
            given = meta["distilled_from"].get("teacher_true_velocity", False)
            assert given == opts["teacher_true_velocity"], (skill, student["name"])
        shipped = teacher
    members = shipped.members if isinstance(shipped, ResidualEnsemble) else [shipped]
    assert len(members) == len(recipe["ship"])
    total = {}  # env steps from scratch to the end of each run
    for name, run in recipe["runs"].items():
        total[name] = run_steps(run) + (total[run["init_from"]] if run["init_from"] else 0)
    assert recipe_steps(recipe) == sum(run_steps(r) for r in recipe["runs"].values())
    for name, member in zip(recipe["ship"], members):
        run, meta = recipe["runs"][name], member.meta
        assert meta["steps"] == total[name], name
        for key, default in options().items():
            # the files' meta holds every option but those added after they were made
            expected = meta.get(key, default)
            assert run[key] == expected, (name, key, run[key], expected)
        parent = run["init_from"]
        if parent is None:
            assert "init_from" not in meta
        else:
            assert meta["init_from"]["steps"] == total[parent], name


def _tiny(tmp_path, runs, ship, name="recipes.json"):
    path = tmp_path / name
    path.write_text(json.dumps({"turn_left": {"runs": runs, "ship": ship}}))
    return path


def test_reproduce_runs_the_chain_resumably_and_the_same_bits_twice(tmp_path):
    runs = [
        {"name": "a", "stages": [128, 256], "num_envs": 4, "gamma": 0.99},
        {"name": "b", "init_from": "a", "stages": [128], "num_envs": 4, "seed": 1, "contact_weight": 1.0,
         "sensor_noise_scale": 0},
    ]  # fmt: skip
    recipes = load_recipes(_tiny(tmp_path, runs, ["a", "b"]))
    first = reproduce("turn_left", tmp_path / "w1", tmp_path / "o1", recipes=recipes, threads=1, checkpoint_every=128)
    assert first["steps"] == 256 + 128 and first["identical"] is None
    ens = load_residual(tmp_path / "o1" / "turn_left.npz")
    assert isinstance(ens, ResidualEnsemble) and len(ens.members) == 2
    a, b = ens.members
    assert a.meta["steps"] == 256 and a.meta["gamma"] == 0.99 and "init_from" not in a.meta
    a_file = tmp_path / "w1" / "turn_left" / "a" / "turn_left.npz"
    assert b.meta["init_from"]["sha256"] == ResidualMLP.load(a_file).digest
    assert b.meta["steps"] == 256 + 128 and b.meta["seed"] == 1 and b.meta["contact_weight"] == 1.0
    assert b.meta["sensor_noise_scale"] == 0 and "sensor_noise_scale" not in a.meta
    # Run again in the same folder: every run is finished, nothing trains, the same file.
    again = reproduce("turn_left", tmp_path / "w1", tmp_path / "o1b", recipes=recipes, threads=1,
                      compare_with=tmp_path / "o1" / "turn_left.npz")  # fmt: skip
    assert again["identical"] == {"a": True, "b": True}
    # Made again from nothing elsewhere: the same bits (the files differ only in the paths they record).
    second = reproduce("turn_left", tmp_path / "w2", tmp_path / "o2", recipes=recipes, threads=1,
                       checkpoint_every=128, compare_with=tmp_path / "o1" / "turn_left.npz")  # fmt: skip
    assert second["identical"] == {"a": True, "b": True}
    # A different recipe is not the same residual, and the comparison says so.
    other = load_recipes(_tiny(tmp_path, [{**runs[0], "stages": [128]}], ["a"], "other.json"))
    third = reproduce("turn_left", tmp_path / "w3", tmp_path / "o3", recipes=other, threads=1,
                      compare_with=tmp_path / "o1" / "turn_left.npz")  # fmt: skip
    assert third["identical"] == {"a": False}
    # The teacher's options reach the run: the true velocity with an error on it.
    teacher = load_recipes(_tiny(tmp_path, [{"name": "t", "stages": [128], "num_envs": 4, "privileged_velocity": True,
                                             "velocity_noise": 0.05}], ["t"], "teacher.json"))  # fmt: skip
    reproduce("turn_left", tmp_path / "w5", tmp_path / "o5", recipes=teacher, threads=1)
    meta = ResidualMLP.load(tmp_path / "o5" / "turn_left.npz").meta
    assert meta["privileged_velocity"] is True and meta["velocity_noise"] == 0.05
    coarse = load_recipes(_tiny(tmp_path, [{"name": "c", "stages": [128], "num_envs": 4, "physics_dt": 0.004}], ["c"],
                                "coarse.json"))  # fmt: skip
    reproduce("turn_left", tmp_path / "w6", tmp_path / "o6", recipes=coarse, threads=1)
    assert ResidualMLP.load(tmp_path / "o6" / "turn_left.npz").meta["physics_dt"] == 0.004
    # A folder that holds a run of other options is refused before anything trains.
    changed = load_recipes(_tiny(tmp_path, [{**runs[0], "gamma": 0.98}], ["a"], "changed.json"))
    with pytest.raises(ValueError, match=r"turn_left run 'a': .* holds a run with gamma 0.99 \(recipe: 0.98\)"):
        reproduce("turn_left", tmp_path / "w1", tmp_path / "o4", recipes=changed, threads=1)
    assert not (tmp_path / "o4").exists()
    # An option the checkpoint records by its absence (the preset's noise) is compared too.
    noisy = load_recipes(_tiny(tmp_path, [runs[0], {k: v for k, v in runs[1].items() if k != "sensor_noise_scale"}],
                               ["a", "b"], "noisy.json"))  # fmt: skip
    with pytest.raises(ValueError, match=r"run 'b': .* holds a run with sensor_noise_scale 0.0 \(recipe: None\)"):
        reproduce("turn_left", tmp_path / "w1", tmp_path / "o4", recipes=noisy, threads=1)
    single = ResidualMLP.load(tmp_path / "o3" / "turn_left.npz")  # one shipped run: the file is that residual
    np.testing.assert_array_equal(single.weights[0], ResidualMLP.load(tmp_path / "w3" / "turn_left" / "a" /
                                                                      "turn_left.npz").weights[0])  # fmt: skip


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ({"runs": [{"name": "a", "stages": [100], "lr": 1}], "ship": ["a"]}, r"unknown key\(s\) \['lr'\]"),
        ({"runs": [{"name": "A", "stages": [100]}], "ship": ["A"]}, "name must be lower-case"),
        ({"runs": [{"name": "a", "stages": [200, 100]}], "ship": ["a"]}, "stages must be a list of increasing"),
        ({"runs": [{"name": "a", "stages": []}], "ship": ["a"]}, "stages must be a list of increasing"),
        (
            {"runs": [{"name": "a", "stages": [100], "init_from": "b"}, {"name": "b", "stages": [100]}], "ship": ["a"]},
            r"init_from 'b' is not an earlier run of turn_left \(earlier: \[\]\)",
        ),
        (
            {"runs": [{"name": "a", "stages": [100]}, {"name": "a", "stages": [100]}], "ship": ["a"]},
            "a second run of that name",
        ),
        ({"runs": [{"name": "a", "stages": [100]}], "ship": ["c"]}, r"must list one or more distinct runs of \['a'\]"),
        ({"runs": [{"name": "a", "stages": [100]}]}, "must list one or more distinct runs"),
        ({"runs": {"a": {"stages": [100]}}, "ship": ["a"]}, "turn_left runs: must be a non-empty list of runs"),
        ({"runs": [], "ship": []}, "turn_left runs: must be a non-empty list of runs"),
    ],
)
def test_bad_recipes_are_refused_with_the_skill_the_run_and_the_problem(tmp_path, entry, message):
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"turn_left": entry}))
    with pytest.raises(ValueError, match=message):
        load_recipes(path)


def test_a_distill_entry_ships_the_student_of_the_chain(tmp_path):
    distill = {"history": 2, "rounds": [1, 2], "num_envs": 2, "round_s": 0.1, "grad_steps": 2, "batch_size": 16,
               "hidden": 8, "teacher_true_velocity": True, "note": "tiny"}  # fmt: skip
    path = tmp_path / "recipes.json"
    path.write_text(json.dumps({"turn_left": {"runs": [{"name": "a", "stages": [128], "num_envs": 4}], "ship": ["a"],
                                              "distill": distill}}))  # fmt: skip
    recipes = load_recipes(path)
    (one,) = recipes["turn_left"]["distill"]
    assert one["name"] == "distill" and one["weight"] == 1 and one["options"]["lr"] == 1e-3
    assert "note" not in one["options"]
    first = reproduce("turn_left", tmp_path / "w", tmp_path / "o", recipes=recipes, threads=1)
    teacher = load_residual(tmp_path / "o" / "teachers" / "turn_left.npz")
    student = load_residual(tmp_path / "o" / "turn_left.npz")
    assert first["out"] == str(tmp_path / "o" / "turn_left.npz") and first["identical"] is None
    assert teacher.meta["steps"] == 128 and "distilled_from" not in teacher.meta
    assert student.meta["distilled_from"]["sha256"] == teacher.digest and student.meta["history"] == 2
    assert student.meta["rounds"] == 2  # one round, then extended by one
    assert student.meta["distilled_from"]["teacher_true_velocity"] is True
    log = (tmp_path / "w" / "turn_left" / "distill" / "turn_left" / "log.jsonl").read_text().splitlines()
    assert len(log) == 2
    # again in the same folders: nothing trains, and both files are the same bits
    again = reproduce("turn_left", tmp_path / "w", tmp_path / "o2", recipes=recipes, threads=1,
                      compare_with=tmp_path / "o" / "turn_left.npz")  # fmt: skip
    assert again["identical"] == {"a": True, "distill": True}
    path.write_text(json.dumps({"turn_left": {"runs": [{"name": "a", "stages": [128]}], "ship": ["a"],
                                              "distill": {"epochs": 3}}}))  # fmt: skip
    with pytest.raises(ValueError, match=r"turn_left distill: unknown key"):
        load_recipes(path)
    path.write_text(json.dumps({"turn_left": {"runs": [{"name": "a", "stages": [128]}], "ship": ["a"],
                                              "distill": {"rounds": [24, 12]}}}))  # fmt: skip
    with pytest.raises(ValueError, match=r"rounds must be a positive number of rounds or an increasing list"):
        load_recipes(path)
    path.write_text(json.dumps({"turn_left": {"runs": [{"name": "a", "stages": [128]}], "ship": ["a"],
                                              "distill": {"epochs": 3}}}))  # fmt: skip
    with pytest.raises(ValueError, match=r"turn_left distill: unknown key\(s\) \['epochs'\]; valid: \['batch_size'"):
        load_recipes(path)


def test_a_list_of_students_ships_their_ensemble_in_their_weights(tmp_path):
    tiny = {"history": 2, "rounds": 1, "num_envs": 2, "round_s": 0.1, "grad_steps": 2, "batch_size": 16, "hidden": 8}
    students = [{"name": "odo", "weight": 2, **tiny, "note": "on its odometry"},
                {"name": "tv", "teacher_true_velocity": True, "seed": 1, **tiny}]  # fmt: skip
    path = tmp_path / "recipes.json"
    path.write_text(json.dumps({"turn_left": {"runs": [{"name": "a", "stages": [128], "num_envs": 4}], "ship": ["a"],
                                              "distill": students}}))  # fmt: skip
    recipes = load_recipes(path)
    assert [(s["name"], s["weight"]) for s in recipes["turn_left"]["distill"]] == [("odo", 2.0), ("tv", 1.0)]
    assert recipes["turn_left"]["distill"][1]["options"]["rounds"] == [1]
    first = reproduce("turn_left", tmp_path / "w", tmp_path / "o", recipes=recipes, threads=1)
    teacher = load_residual(tmp_path / "o" / "teachers" / "turn_left.npz")
    shipped = load_residual(tmp_path / "o" / "turn_left.npz")
    assert isinstance(shipped, ResidualEnsemble) and first["identical"] is None
    np.testing.assert_allclose(shipped.weights, [2 / 3, 1 / 3])
    for name, member in zip(["odo", "tv"], shipped.members):  # each student in its own folder, of the one teacher
        alone = load_residual(tmp_path / "w" / "turn_left" / name / "turn_left.npz")
        assert alone.digest == member.digest and member.meta["distilled_from"]["sha256"] == teacher.digest
        assert (tmp_path / "w" / "turn_left" / name / "turn_left" / "log.jsonl").is_file()
    assert "teacher_true_velocity" not in shipped.members[0].meta["distilled_from"]
    assert shipped.members[1].meta["distilled_from"]["teacher_true_velocity"] is True
    assert shipped.members[0].digest != shipped.members[1].digest
    # again: nothing trains, the same bits; a file of the same students in other weights is not the same
    again = reproduce("turn_left", tmp_path / "w", tmp_path / "o2", recipes=recipes, threads=1,
                      compare_with=tmp_path / "o" / "turn_left.npz")  # fmt: skip
    assert again["identical"] == {"a": True, "odo": True, "tv": True}
    ResidualEnsemble(shipped.members).save(tmp_path / "equal" / "turn_left.npz")
    other = reproduce("turn_left", tmp_path / "w", tmp_path / "o3", recipes=recipes, threads=1,
                      compare_with=tmp_path / "equal" / "turn_left.npz")  # fmt: skip
    assert other["identical"] == {"odo": False, "tv": False}  # no teacher beside that file to compare with


@pytest.mark.parametrize(
    ("distill", "message"),
    [
        ({"name": "s", "rounds": 2}, r"turn_left distill: one student takes no \"name\" or \"weight\""),
        ({"weight": 2}, r"turn_left distill: one student takes no \"name\" or \"weight\""),
        ([], "must be an object of distill\\(\\) options, or a non-empty list of them"),
        ([{"rounds": 2}], r"turn_left distill student 0: name must be lower-case"),
        ([{"name": "a"}], r"turn_left distill 'a': a second run or student of that name \(runs: \['a'\]\)"),
        ([{"name": "s"}, {"name": "s"}], r"turn_left distill 's': a second run or student of that name"),
        ([{"name": "s", "weight": 0}], r"turn_left distill 's': weight must be a positive number"),
        ([{"name": "s", "weight": True}], r"turn_left distill 's': weight must be a positive number"),
        (
            [{"name": "s", "epochs": 3}],
            r"distill 's': unknown key\(s\) \['epochs'\]; valid: \['batch_size'.*'weight'\]",
        ),
        ([{"name": "s", "rounds": [3, 2]}], r"turn_left distill 's': rounds must be a positive number of rounds"),
    ],
)
def test_bad_students_are_refused_with_the_student_and_the_problem(tmp_path, distill, message):
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"turn_left": {"runs": [{"name": "a", "stages": [128]}], "ship": ["a"],
                                              "distill": distill}}))  # fmt: skip
    with pytest.raises(ValueError, match=message):
        load_recipes(path)


def test_unknown_skill_unreadable_file_and_missing_recipe_are_refused(tmp_path):
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"gallop": {"runs": [], "ship": []}}))
    with pytest.raises(ValueError, match=r"'gallop': unknown skill; valid: \['trot', 'pace'"):
        load_recipes(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not a readable recipe file"):
        load_recipes(path)
    recipes = load_recipes(_tiny(tmp_path, [{"name": "a", "stages": [128]}], ["a"]))
    with pytest.raises(ValueError, match=r"no recipe for trot \(recipes for: \['turn_left'\]\)"):
        reproduce("trot", tmp_path / "w", tmp_path / "o", recipes=recipes)
    assert not (tmp_path / "w").exists()


def test_cli_reproduce_refuses_the_options_a_recipe_sets(tmp_path, capsys):
    from lerobot_diffuseloco.cli import main

    assert main(["train-experts", "--reproduce", "--steps", "5", "--gamma", "0.9", "--physics-dt", "0.004"]) == 2
    err = capsys.readouterr().err
    assert "--reproduce takes every run's options from its recipe; drop --steps --gamma --physics-dt" in err
    path = _tiny(tmp_path, [{"name": "a", "stages": [128]}], ["a"])
    assert main(["train-experts", "--reproduce", str(path), "--skills", "pace", "--work-dir", str(tmp_path / "w")]) == 2
    assert "has no recipe for ['pace'] (it has ['turn_left'])" in capsys.readouterr().err
    assert not (tmp_path / "w").exists()


def test_cli_reproduce_trains_a_recipe_and_says_how_it_compares_with_the_shipped_file(tmp_path, capsys):
    from lerobot_diffuseloco.cli import main

    path = _tiny(tmp_path, [{"name": "a", "stages": [128], "num_envs": 4}], ["a"])
    out = tmp_path / "residuals"
    args = ["train-experts", "--reproduce", str(path), "--skills", "turn_left", "--threads", "1",
            "--work-dir", str(tmp_path / "w"), "--residual-dir", str(out)]  # fmt: skip
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert f"turn_left: 1 run(s), 128 env steps -> {out / 'turn_left.npz'}" in printed
    assert "differs from the shipped residual (runs a:" in printed  # 128 steps are not the shipped turn_left
    assert ResidualMLP.load(out / "turn_left.npz").meta["steps"] == 128
    # a recipe of students: the line says so, and the verdict names the students too
    tiny = {"history": 2, "rounds": 1, "num_envs": 2, "round_s": 0.1, "grad_steps": 2, "batch_size": 16, "hidden": 8}
    students = [{"name": "s1", **tiny}, {"name": "s2", **tiny}]
    path.write_text(json.dumps({"turn_left": {"runs": [{"name": "a", "stages": [128], "num_envs": 4}], "ship": ["a"],
                                              "distill": students}}))  # fmt: skip
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert f"turn_left: 1 run(s), 128 env steps, 2 student(s) of them -> {out / 'turn_left.npz'}" in printed
    assert "differs from the shipped residual (runs a, s1, s2:" in printed
    assert len(ResidualEnsemble.load(out / "turn_left.npz").members) == 2
