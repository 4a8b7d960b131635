"""How each shipped residual was made, as data, and :func:`reproduce` to make it again.

The shipped residuals (``gym_legged/go1/residuals/<skill>.npz``) are the end of chains of
PPO runs: a run from scratch, warm starts from it (``train-experts --init-from``) with other
recipes, and for some skills an ensemble of several such runs. ``expert_recipes.json``
(next to this module) writes each chain down, per skill:

``{"<skill>": {"runs": [RUN, ...], "ship": [NAME, ...]}}``, a RUN being
``{"name": str, "stages": [steps, ...], "init_from": NAME, <option>: value, "note": str}``:

* ``stages``: the ``--steps`` of each call of :func:`~gym_legged.go1.residual_train.train`
  on the run's folder, in order (a run that was made as 3 M steps and then extended to 5 M
  is ``[3000000, 5000000]``: a resumed run draws other robots than one run straight, so
  the stages are part of the recipe); for a warm start they count its own steps only;
* ``init_from``: an earlier run of the same skill the run starts from (none: from scratch);
* options, each with :func:`train`'s default when absent: ``seed``, ``num_envs``,
  ``randomization``, ``push_interval``, ``residual_scale``, ``gamma``, ``tracking_weight``,
  ``contact_weight``, ``history``, ``sensor_noise_scale`` (0: a teacher on exact readings),
  ``privileged_velocity`` (a teacher on the true base velocity), ``velocity_noise`` (an
  error on that velocity in training), ``physics_dt`` (the training robots' physics
  timestep: 0.004 halves the physics steps);
* ``ship``: the runs whose residuals make the shipped file, one (the file is that
  residual) or several (a :class:`~gym_legged.go1.residual.ResidualEnsemble` of them, in
  this order).

A skill's entry may also hold ``"distill": {<option>: value, "note": str}``: the shipped
runs then make the **teacher** (``RESIDUAL_DIR/teachers/<skill>.npz``), and the shipped file
is the student distilled from it (:func:`~gym_legged.go1.distill.distill`, its options
:data:`DISTILL_OPTIONS`, each with distill()'s default when absent; ``rounds`` may be a
list, a run extended by ``--rounds``, like a run's ``stages``). ``distill`` may instead
be a list of students of that teacher, ``{"name": str, "weight": w, <option>: value, ...}``
(``weight`` default 1): the shipped file is then their
:class:`~gym_legged.go1.residual.ResidualEnsemble`, in this order, each weighing
``w / sum(w)``. :func:`load_recipes` gives either form as the list of students, each
``{"name", "weight", "options"}`` (the one student of an object is named ``distill``),
every option filled in and ``rounds`` a list.

``diffuseloco train-experts --reproduce`` runs them (:func:`reproduce`): every run in its
own folder, ``WORK/<skill>/<name>/``, resumable like any training run (a finished run only
re-exports its residual), then joins the shipped runs into ``RESIDUAL_DIR/<skill>.npz`` and
compares each with the shipped member it stands for. PPO here is deterministic on one
machine (the same recipe gives the same bits); on another machine floating point may differ,
and a run killed and resumed from a checkpoint draws other robots than one run through.
"""

from __future__ import annotations

import inspect
import json
import math
import re
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from gym_legged.go1.residual import (
    ResidualEnsemble,
    ResidualMLP,
    load_residual,
    residual_path,
    valid_weight,
)
from gym_legged.go1.skills import SKILLS, check_skill

__all__ = [
    "DISTILL_OPTIONS",
    "OPTION_NAMES",
    "SHIPPED_RECIPES",
    "distill_options",
    "load_recipes",
    "options",
    "recipe_steps",
    "reproduce",
    "run_steps",
]

#: The shipped chains of runs, one entry per skill.
SHIPPED_RECIPES = Path(__file__).with_name("expert_recipes.json")

#: A run's options: the keywords of :func:`~gym_legged.go1.residual_train.train` a recipe
#: may set; absent, each takes train()'s default (:func:`options`).
OPTION_NAMES = ("seed", "num_envs", "randomization", "push_interval", "residual_scale", "gamma", "tracking_weight",
                "contact_weight", "history", "sensor_noise_scale", "privileged_velocity", "velocity_noise",
                "physics_dt")  # fmt: skip
_KEYS = {"name", "stages", "init_from", "note", *OPTION_NAMES}
#: A skill's ``distill`` entry: the keywords of :func:`~gym_legged.go1.distill.distill` it may set.
DISTILL_OPTIONS = ("history", "rounds", "num_envs", "round_s", "grad_steps", "batch_size", "hidden", "lr", "seed",
                   "randomization", "push_interval", "residual_scale", "push_velocity", "fall_weight",
                   "overrides", "teacher_true_velocity")  # fmt: skip
_NAME = re.compile(r"^[a-z0-9][a-z0-9_.-]*$")


def options() -> dict[str, Any]:
    """Each run option's value when a recipe leaves it out: train()'s default, read off its signature."""
    from gym_legged.go1.residual_train import train

    params = inspect.signature(train).parameters
    return {k: params[k].default for k in OPTION_NAMES}


def distill_options() -> dict[str, Any]:
    """Each ``distill`` option's value when a recipe leaves it out: distill()'s default."""
    from gym_legged.go1.distill import distill

    params = inspect.signature(distill).parameters
    return {k: params[k].default for k in DISTILL_OPTIONS}


def _increasing_counts(value) -> bool:
    """Whether ``value`` is a non-empty list of increasing positive integers (a run's stages)."""
    return (isinstance(value, list) and bool(value)
            and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value)
            and all(b > a for a, b in zip(value, value[1:])))  # fmt: skip


def _fail(source: str, where: str, problem: str) -> None:
    raise ValueError(f"{source}: {where}: {problem}")


def _students(source: str, skill: str, entry, runs: dict) -> list[dict]:
    """A skill's ``distill`` entry, checked: its students, each ``{"name", "weight", "options"}``.

    One object is one student, named ``distill``; a list holds several, each with a
    ``name`` (not one of the skill's runs) and a ``weight`` (default 1) in their ensemble.
    """
    single = isinstance(entry, dict)
    if single:
        if {"name", "weight"} & set(entry):
            _fail(source, f"{skill} distill", 'one student takes no "name" or "weight"; a list of students does')
        entry = [{"name": "distill", **entry}]
    elif not isinstance(entry, list) or not entry or not all(isinstance(d, dict) for d in entry):
        _fail(source, f"{skill} distill", f"must be an object of distill() options, or a non-empty list of them "
              f"(students, ensembled), got {entry!r}")  # fmt: skip
    defaults = distill_options()
    students: list[dict] = []
    for i, d in enumerate(entry):
        name = d.get("name")
        if not isinstance(name, str) or not _NAME.match(name):
            _fail(source, f"{skill} distill student {i}", f"name must be lower-case letters, digits, '_', '.' or "
                  f"'-', got {name!r}")  # fmt: skip
        here = f"{skill} distill" if single else f"{skill} distill {name!r}"
        if name in runs or any(s["name"] == name for s in students):
            _fail(source, here, f"a second run or student of that name (runs: {list(runs)})")
        unknown = sorted(set(d) - {*DISTILL_OPTIONS, "name", "weight", "note"})
        if unknown:
            valid = sorted({*DISTILL_OPTIONS} if single else {*DISTILL_OPTIONS, "name", "weight"})
            _fail(source, here, f"unknown key(s) {unknown}; valid: {valid}")
        weight = d.get("weight", 1)
        if not valid_weight(weight):
            _fail(source, here, f"weight must be a positive number (its share of the students' ensemble), "
                  f"got {weight!r}")  # fmt: skip
        opts = {**defaults, **{k: v for k, v in d.items() if k in DISTILL_OPTIONS}}
        rounds = opts["rounds"]
        opts["rounds"] = stages = rounds if isinstance(rounds, list) else [rounds]
        if not _increasing_counts(stages):
            _fail(source, here, f"rounds must be a positive number of rounds or an increasing list of them (a run "
                  f"extended by --rounds), got {rounds!r}")  # fmt: skip
        students.append({"name": name, "weight": float(weight), "options": opts})
    return students


def load_recipes(path: Path = SHIPPED_RECIPES) -> dict[str, dict]:
    """The recipes in ``path``, checked; each run gets every option (defaults filled in).

    Raises ``ValueError`` naming the skill, the run and the problem: an unknown skill or
    key, a bad name or stage list, an ``init_from`` that is not an earlier run, a ``ship``
    list naming no run or an unknown one, a ``distill`` entry with an unknown option, bad
    rounds, a student named like a run or another student, or a weight that is not positive.
    """
    source = str(path)
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{source}: not a readable recipe file ({e})") from e
    if not isinstance(data, dict):
        _fail(source, "top level", "must be an object {skill: {runs, ship}}")
    defaults = options()
    out: dict[str, dict] = {}
    for skill, entry in data.items():
        if skill.startswith("_"):  # comments
            continue
        if skill not in SKILLS:
            _fail(source, repr(skill), f"unknown skill; valid: {list(SKILLS)}")
        if not isinstance(entry, dict) or set(entry) - {"runs", "ship", "note", "distill"} or "runs" not in entry:
            _fail(source, skill, 'must be {"runs": [...], "ship": [...]} (and an optional "note" and "distill")')
        if not isinstance(entry["runs"], list) or not entry["runs"]:
            _fail(source, f"{skill} runs", f"must be a non-empty list of runs, got {entry['runs']!r}")
        runs: dict[str, dict] = {}
        for i, run in enumerate(entry["runs"]):
            where = f"{skill} run {i}"
            if not isinstance(run, dict):
                _fail(source, where, "must be an object")
            unknown = sorted(set(run) - _KEYS)
            if unknown:
                _fail(source, where, f"unknown key(s) {unknown}; valid: {sorted(_KEYS)}")
            name = run.get("name")
            if not isinstance(name, str) or not _NAME.match(name):
                _fail(source, where, f"name must be lower-case letters, digits, '_', '.' or '-', got {name!r}")
            where = f"{skill} run {name!r}"
            if name in runs:
                _fail(source, where, "a second run of that name")
            stages = run.get("stages")
            if not _increasing_counts(stages):
                _fail(source, where, f"stages must be a list of increasing positive step counts, got {stages!r}")
            parent = run.get("init_from")
            if parent is not None and parent not in runs:
                _fail(source, where, f"init_from {parent!r} is not an earlier run of {skill} (earlier: {list(runs)})")
            runs[name] = {**defaults, **run, "init_from": parent}
        ship = entry.get("ship")
        if not isinstance(ship, list) or not ship or not all(s in runs for s in ship) or len(set(ship)) < len(ship):
            _fail(source, f"{skill} ship", f"must list one or more distinct runs of {list(runs)}, got {ship!r}")
        out[skill] = {"runs": runs, "ship": list(ship), "note": entry.get("note", "")}
        if "distill" in entry:
            out[skill]["distill"] = _students(source, skill, entry["distill"], runs)
    return out


def run_steps(run: dict) -> int:
    """Env steps a run takes (PPO collects whole rollouts of 32 steps x its robots)."""
    from gym_legged.go1.residual_train import N_STEPS

    rollout = N_STEPS * run["num_envs"]
    return math.ceil(run["stages"][-1] / rollout) * rollout


def recipe_steps(recipe: dict) -> int:
    """Env steps of all of a skill's runs together: what reproducing it costs."""
    return sum(run_steps(r) for r in recipe["runs"].values())


def _members(residual: ResidualMLP | ResidualEnsemble) -> list[ResidualMLP]:
    return list(residual.members) if isinstance(residual, ResidualEnsemble) else [residual]


def _weights(residual: ResidualMLP | ResidualEnsemble) -> list[float] | None:
    """An ensemble's weights (None: equal, or one residual)."""
    return residual.weights if isinstance(residual, ResidualEnsemble) else None


def _ship(files: list[Path], out: Path, weights: list[float] | None = None) -> None:
    """Write ``out``: the one residual in ``files``, or their ensemble (with ``weights``)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    if len(files) == 1:
        tmp = out.with_name(out.stem + ".tmp.npz")
        shutil.copyfile(files[0], tmp)
        tmp.replace(out)
    else:
        ResidualEnsemble([ResidualMLP.load(f) for f in files], sources=[str(f) for f in files],
                         weights=weights).save(out)  # fmt: skip


def _same_bits(a: ResidualMLP, b: ResidualMLP) -> bool:
    """The same arrays as their files hold them (weights, biases, normalizer), bit for bit."""
    ours, theirs = a.arrays(), b.arrays()
    return ours.keys() == theirs.keys() and all(np.array_equal(ours[k], theirs[k]) for k in ours)


def _check_folder(saved: Path, run: dict, where: str) -> None:
    """A run's folder that holds a checkpoint of other options would resume that run: refused."""
    if not saved.is_file():
        return
    from gym_legged.go1.residual_train import RECIPE_DEFAULTS  # what a resumed run keeps from its checkpoint

    recipe = json.loads(saved.read_text())
    keys = [k for k in RECIPE_DEFAULTS if k in run]  # the estimator entries are not a recipe option
    # an entry the checkpoint lacks was trained at its default (RECIPE_DEFAULTS)
    differ = [f"{k} {recipe.get(k, RECIPE_DEFAULTS[k])} (recipe: {run[k]})" for k in keys
              if recipe.get(k, RECIPE_DEFAULTS[k]) != run[k]]  # fmt: skip
    if differ:
        raise ValueError(f"{where}: {saved.parent} holds a run with {', '.join(differ)}; give another --work-dir")


def reproduce(skill: str, work_dir: Path, out_dir: Path, recipes: dict | None = None,
              compare_with: Path | None = None, threads: int | None = None, device: str = "cpu",
              **train_kwargs: Any) -> dict:  # fmt: skip
    """Make ``skill``'s residual from its recipe (see the module docstring); returns a report.

    Every run trains in ``work_dir/<skill>/<name>/`` (its residual in that folder, the
    layout ``--init-from`` reads); the shipped runs are then written to
    ``out_dir/<skill>.npz``, one residual or their ensemble. ``compare_with`` (a residual
    file, read before anything is written, so it may be the one replaced) is compared
    member by member: the report's ``identical`` says, per shipped run, whether its
    weights and normalizer are bit for bit those of the member it stands for.
    ``train_kwargs`` go to every :func:`~gym_legged.go1.residual_train.train` call (tests
    use ``checkpoint_every``).

    A recipe with a ``distill`` entry writes the shipped runs' residual to
    ``out_dir/teachers/<skill>.npz`` (compared with the ``teachers`` file beside
    ``compare_with``), then distills it into each student in ``work_dir/<skill>/<name>/``
    (``distill/`` for a recipe's one student; a folder of other options is refused when
    its distillation starts) and writes ``out_dir/<skill>.npz``: the student, or the
    students' ensemble in their weights (compared with ``compare_with``); the report's
    ``identical`` then has an entry per student (``"distill"`` for the one), true when
    the file holds as many students, in the same weights, and this one bit for bit.
    """
    from gym_legged.go1.residual_train import train

    check_skill(skill)
    recipes = load_recipes() if recipes is None else recipes
    if skill not in recipes:
        raise ValueError(f"no recipe for {skill} (recipes for: {sorted(recipes)})")
    recipe = recipes[skill]
    distilled = recipe.get("distill")

    def read(path):
        return load_residual(path) if path is not None and Path(path).is_file() else None

    if distilled is None:
        before, student_before = read(compare_with), None
    else:  # the shipped runs make the teacher, compared with the one beside compare_with
        teacher_file = Path(compare_with).parent / "teachers" / Path(compare_with).name if compare_with else None
        before, student_before = read(teacher_file), read(compare_with)
    start = time.perf_counter()
    files: dict[str, Path] = {}
    for name, run in recipe["runs"].items():  # refuse a folder holding another recipe's run before any training
        _check_folder(Path(work_dir) / skill / name / skill / "recipe.json", run, f"{skill} run {name!r}")
    for name, run in recipe["runs"].items():
        folder = Path(work_dir) / skill / name
        parent = files[run["init_from"]] if run["init_from"] is not None else None
        for stage in run["stages"]:
            train(skill, folder, out_dir=folder, steps=stage, num_envs=run["num_envs"], seed=run["seed"],
                  randomization=run["randomization"], threads=threads, device=device,
                  push_interval=run["push_interval"], init_from=parent, residual_scale=run["residual_scale"],
                  gamma=run["gamma"], tracking_weight=run["tracking_weight"], contact_weight=run["contact_weight"],
                  history=run["history"], sensor_noise_scale=run["sensor_noise_scale"],
                  privileged_velocity=run["privileged_velocity"], velocity_noise=run["velocity_noise"],
                  physics_dt=run["physics_dt"], label=f"{skill}/{name}", **train_kwargs)  # fmt: skip
        files[name] = residual_path(skill, folder)
    final = residual_path(skill, out_dir)
    out = final if distilled is None else residual_path(skill, Path(out_dir) / "teachers")
    _ship([files[n] for n in recipe["ship"]], out)
    made = _members(load_residual(out))
    identical = None
    if before is not None:
        before = _members(before)
        same_count = len(before) == len(made)
        identical = {n: same_count and _same_bits(made[i], before[i]) for i, n in enumerate(recipe["ship"])}
    if distilled is not None:
        from gym_legged.go1.distill import distill

        made_files = []
        for student in distilled:
            folder = Path(work_dir) / skill / student["name"]
            # a run extended by --rounds: the learning rate's schedule is each call's
            for rounds in student["options"]["rounds"]:
                distill(skill, folder, out_dir=folder, teacher=out, threads=threads, device=device,
                        label=f"{skill}/{student['name']}", **{**student["options"], "rounds": rounds})  # fmt: skip
            made_files.append(residual_path(skill, folder))
        _ship(made_files, final, weights=[s["weight"] for s in distilled])
        if student_before is not None:  # the same students, each bit for bit, in the same shares
            students, ours = _members(student_before), load_residual(final)
            made_students = _members(ours)
            same_count = len(made_students) == len(students) and _weights(ours) == _weights(student_before)
            identical = dict(identical or {}) | {
                s["name"]: same_count and _same_bits(made_students[i], students[i]) for i, s in enumerate(distilled)
            }
    return {"skill": skill, "out": str(final), "runs": len(recipe["runs"]), "steps": recipe_steps(recipe),
            "seconds": time.perf_counter() - start, "identical": identical}  # fmt: skip
