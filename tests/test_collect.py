"""Dataset collection (Algorithm 1, ``datasets_scripts``) and ``diffuseloco collect``.

One small collection (3,000 pairs, 2 workers, 2-s episodes) is made the hard way and
shared by the tests: a first run is killed with SIGKILL in the middle of collecting, a
second crashes between the two renames that publish the dataset, a third finishes it.
"""

import contextlib
import fcntl
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import datasets_scripts.rollout as rollout
from datasets_scripts import lerobot_io
from datasets_scripts.collect import CollectionInterrupted, collect, command_line, make_plan
from datasets_scripts.staging import ACTION, DYNAMICS, GOAL, STATE, CollectPlan, Staging
from gym_legged.go1.constants import JOINT_NAMES
from gym_legged.go1.randomize import EpisodeDynamics
from gym_legged.go1.skills import SKILL_COMMAND_RANGES, SKILLS
from gym_legged.go1.task import GOAL_NAMES, ROBOT_IO_NAMES
from lerobot_diffuseloco.cli import main

STEPS, T, REPO = 3000, 100, "local/go1_test"
ARGS = {"steps": STEPS, "workers": 2, "num_envs": 2, "episode_steps": T, "goal_interval": (0.5, 1.0), "seed": 7,
        "repo_id": REPO}  # fmt: skip
CLI_ARGS = ["--steps", str(STEPS), "--workers", "2", "--num-envs", "2", "--episode-steps", str(T),
            "--goal-interval", "0.5", "1.0", "--seed", "7", "--repo-id", REPO, "--quiet"]  # fmt: skip


class Crash(Exception):
    pass


def _lock_free(path: Path) -> bool:
    with open(path, "a+") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        return True


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The collection, killed, crashed and resumed; returns what was seen along the way."""
    out = tmp_path_factory.mktemp("collect") / "go1"
    staging = Staging(out)
    seen = {"out": out}

    # 1. Kill the collector (its parent process only) once episodes are committed.
    env = dict(os.environ, HF_HUB_OFFLINE="1")
    argv = [sys.executable, "-m", "datasets_scripts.collect", "--out", str(out), *CLI_ARGS]
    proc = subprocess.Popen(argv, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while len(list(staging.episodes.glob("*/*.npz"))) < 3:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no episode committed in 120 s"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        # Its workers notice their parent is gone and exit: the shard locks come free.
        deadline = time.monotonic() + 20
        while not all(_lock_free(p) for p in staging.locks.glob("*.lock")):
            assert time.monotonic() < deadline, "orphaned workers kept running"
            time.sleep(0.1)
    finally:
        if _group_alive(proc.pid):  # whatever of that run is left (nothing, if the test passes)
            os.killpg(proc.pid, signal.SIGKILL)
    seen["killed"] = [r.length for k in range(2) for r in staging.committed(k)]
    seen["killed_published"] = (out / "meta").exists()

    # 2. A resume with other settings is refused and changes nothing.
    before = sorted(p.name for p in staging.episodes.glob("*/*"))
    with pytest.raises(ValueError, match=r"seed: 7 != 8.*resume it with: diffuseloco collect"):
        collect(out, **{**ARGS, "seed": 8}, progress=False)
    seen["refused_untouched"] = before == sorted(p.name for p in staging.episodes.glob("*/*"))

    # 3. Resume, and crash after moving data/ into place but before meta/.
    real_fault = rollout.fault

    def crash_at_publish(point):
        if point == "publish_data":
            raise Crash(point)

    rollout.fault = crash_at_publish
    try:
        with pytest.raises(Crash):
            collect(out, **{**ARGS, "workers": 1}, progress=False)  # a resume may use any number of workers
    finally:
        rollout.fault = real_fault
    seen["crashed_layout"] = sorted(p.name for p in out.iterdir())
    seen["attempts"] = sorted({r.attempt for k in range(2) for r in staging.committed(k)})

    # 4. Finish.
    seen["report"] = collect(out, **ARGS, progress=False)
    return seen


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture(scope="module")
def dataset(run):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(REPO, root=run["out"])
    hf = ds.hf_dataset.with_format("numpy")
    frames = {k: np.asarray(hf[k]) for k in hf.column_names}
    frames["skill"] = frames["skill"].reshape(-1)
    return ds, frames


def test_killed_and_resumed_collection_is_exact(run, dataset):
    assert run["killed"] and sum(run["killed"]) < STEPS and not run["killed_published"]
    assert run["refused_untouched"]
    assert run["crashed_layout"] == [".collect", "data"]  # data moved, meta not yet, staging kept
    assert run["attempts"] == [0, 1]  # the resumed shards drew new seeds: no replayed episodes
    ds, f = dataset
    assert len(ds) == STEPS and ds.meta.total_frames == STEPS
    assert sorted(p.name for p in run["out"].iterdir()) == ["data", "meta"]  # staging retired
    # Every episode is distinct (no duplicate from the killed run) and whole.
    digests = {
        hashlib.sha1(f[STATE][f["episode_index"] == e].tobytes()).hexdigest() for e in range(ds.meta.total_episodes)
    }
    assert len(digests) == ds.meta.total_episodes
    report = run["report"]
    assert report["status"] == "collected" and report["stats"]["pairs"] == STEPS
    assert report["pairs_this_run"] == 0  # the crashed run had collected everything already
    assert report["stats"]["episodes"] == ds.meta.total_episodes


def test_features_and_names(dataset):
    ds, _ = dataset
    feats = ds.meta.features
    assert feats[STATE]["shape"] == (42,) and feats[STATE]["names"] == list(ROBOT_IO_NAMES)
    assert feats[GOAL]["shape"] == (3,) and feats[GOAL]["names"] == list(GOAL_NAMES)
    assert feats[ACTION]["shape"] == (12,) and feats[ACTION]["names"] == list(JOINT_NAMES)
    assert feats[DYNAMICS]["shape"] == (11,) and feats[DYNAMICS]["names"] == list(EpisodeDynamics.NAMES)
    assert feats["skill"]["dtype"] == "int64" and feats["skill"]["shape"] == (1,)
    assert ds.meta.fps == 50 and ds.meta.robot_type == "unitree_go1"
    entry = ds.meta.info["diffuseloco"]
    assert entry["skills"] == list(SKILLS) and entry["randomization"]["preset"] == "dataset"
    assert entry["randomization"]["friction_range"] == [0.25, 1.75]
    assert set(entry["experts"]) == set(SKILLS) and entry["plan"]["steps"] == STEPS


def test_episodes_boundaries_skills_and_goals(dataset):
    ds, f = dataset
    n_ep = ds.meta.total_episodes
    assert n_ep == len(ds.meta.episodes)
    lengths, start = [], 0
    task_names = list(ds.meta.tasks.index)
    seen_skills = set()
    goal_changes = 0
    for e in range(n_ep):
        ep = ds.meta.episodes[e]
        assert ep["dataset_from_index"] == start
        rows = np.flatnonzero(f["episode_index"] == e)
        assert rows[0] == start and len(rows) == ep["length"] == ep["dataset_to_index"] - start <= T
        start += len(rows)
        lengths.append(len(rows))
        np.testing.assert_array_equal(f["frame_index"][rows], np.arange(len(rows)))
        np.testing.assert_allclose(f["timestamp"][rows], np.arange(len(rows)) / 50, atol=1e-6)
        skill = SKILLS[int(f["skill"][rows[0]])]
        assert (f["skill"][rows] == f["skill"][rows[0]]).all()
        assert ep["tasks"] == [skill] and {task_names[i] for i in f["task_index"][rows]} == {skill}
        assert (f[DYNAMICS][rows] == f[DYNAMICS][rows[0]]).all()  # one draw per episode
        seen_skills.add(skill)
        # Goals: inside the skill's command range, redrawn every 0.5-1 s (25-50 steps).
        g = f[GOAL][rows]
        lo = np.array([r[0] for r in SKILL_COMMAND_RANGES[skill]]) - 1e-6
        hi = np.array([r[1] for r in SKILL_COMMAND_RANGES[skill]]) + 1e-6
        assert ((g >= lo) & (g <= hi)).all()
        change = np.flatnonzero((np.diff(g, axis=0) != 0).any(1)) + 1
        segments = np.diff(np.concatenate([[0], change]))
        assert ((segments >= 25) & (segments <= 50)).all(), segments
        goal_changes += len(change)
        # s_t holds the previous action a_{t-1} (robot I/O entries 30-41): pairs are aligned.
        s, a = f[STATE][rows], f[ACTION][rows]
        np.testing.assert_array_equal(s[1:, 30:42], a[:-1])
        np.testing.assert_array_equal(s[0, 30:42], np.zeros(12, np.float32))
    assert start == STEPS and sum(lengths) == STEPS
    assert seen_skills == set(SKILLS)
    assert goal_changes >= n_ep  # about two per 2-s episode
    assert sum(n < T for n in lengths) <= 2  # at most one shortened episode per shard (2 shards)


def test_stats_match_the_frames(dataset):
    ds, f = dataset
    for key in (STATE, GOAL, ACTION, DYNAMICS, "skill"):
        x = f[key].reshape(len(f[key]), -1).astype(np.float64)
        st = ds.meta.stats[key]
        assert int(np.asarray(st["count"]).reshape(-1)[0]) == STEPS
        np.testing.assert_allclose(np.asarray(st["mean"], float).reshape(-1), x.mean(0), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(np.asarray(st["std"], float).reshape(-1), x.std(0), rtol=1e-3, atol=1e-4)
        np.testing.assert_allclose(np.asarray(st["min"], float).reshape(-1), x.min(0), rtol=1e-6)
        np.testing.assert_allclose(np.asarray(st["max"], float).reshape(-1), x.max(0), rtol=1e-6)


def test_history_window_loads_with_delta_timestamps(run, dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    _, f = dataset
    window = [i / 50 for i in range(-7, 1)]
    ds = LeRobotDataset(REPO, root=run["out"], delta_timestamps={STATE: window, GOAL: window, ACTION: [0.0, 0.02]})
    first = int(ds.meta.episodes[1]["dataset_from_index"])
    for i, pad in ((first + 3, 4), (first + 20, 0)):
        item = ds[i]
        assert tuple(item[STATE].shape) == (8, 42) and tuple(item[GOAL].shape) == (8, 3)
        assert int(item[f"{STATE}_is_pad"].sum()) == pad
        lo = max(first, i - 7)
        np.testing.assert_array_equal(item[STATE].numpy()[pad:], f[STATE][lo : i + 1])
        np.testing.assert_array_equal(item[ACTION].numpy()[0], f[ACTION][i])


def test_bad_input_is_refused_and_touches_nothing(run, tmp_path, capsys):
    unrelated = tmp_path / "photos"
    unrelated.mkdir()
    (unrelated / "cat.jpg").write_bytes(b"meow")
    fresh = tmp_path / "fresh"
    cases = [
        (["--out", str(unrelated), "--steps", "10"], "neither a DiffuseLoco dataset nor a collection to resume"),
        (["--out", str(fresh), "--steps", "10", "--skills", "trot", "gallop"],
         "unknown skill(s) ['gallop']; valid skills: ['trot', 'pace', 'turn_left', 'turn_right']"),
        (["--out", str(fresh), "--steps", "0"], "--steps must be a positive number"),
        (["--out", str(fresh), "--steps", "10", "--workers", "0"], "--workers must be at least 1"),
        (["--out", str(run["out"]), "--steps", "5000"], "holds a finished dataset made with other settings"),
    ]  # fmt: skip
    info_before = (run["out"] / "meta" / "info.json").read_bytes()
    for argv, message in cases:
        assert main(["collect", *argv]) == 2
        err = capsys.readouterr().err
        assert message in err and err.startswith("diffuseloco collect: error:") and err.count("\n") == 1
    assert [p.name for p in unrelated.iterdir()] == ["cat.jpg"] and not fresh.exists()
    assert (run["out"] / "meta" / "info.json").read_bytes() == info_before


class FakeHub:
    """Stands in for the Hub: records what ``push_to_hub`` would create and upload."""

    def __init__(self):
        self.repos, self.files, self.card, self.tags = [], [], None, []

    def install(self, monkeypatch):
        import huggingface_hub
        from huggingface_hub import repocard
        from huggingface_hub.utils import filter_repo_objects

        hub = self

        def create_repo(api, repo_id, **kw):
            hub.repos.append((repo_id, kw.get("repo_type")))

        def upload_folder(api, *, repo_id, folder_path, repo_type=None, allow_patterns=None, ignore_patterns=None,
                          **kw):  # fmt: skip
            root = Path(folder_path)
            paths = [p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()]
            hub.files += list(filter_repo_objects(paths, allow_patterns=allow_patterns,
                                                  ignore_patterns=ignore_patterns))  # fmt: skip

        def upload_file(*, path_or_fileobj, path_in_repo, repo_id, **kw):
            assert path_in_repo == "README.md"
            hub.card = Path(path_or_fileobj).read_text()

        monkeypatch.setattr(huggingface_hub.HfApi, "create_repo", create_repo)
        monkeypatch.setattr(huggingface_hub.HfApi, "upload_folder", upload_folder)
        monkeypatch.setattr(huggingface_hub.HfApi, "delete_tag", lambda api, repo_id, **kw: None)
        monkeypatch.setattr(huggingface_hub.HfApi, "create_tag", lambda api, repo_id, **kw: hub.tags.append(kw["tag"]))
        monkeypatch.setattr(repocard, "upload_file", upload_file)
        monkeypatch.setattr(repocard.RepoCard, "validate", lambda card, repo_type=None: None)


def test_push_to_hub_uploads_the_dataset_and_its_card(run, monkeypatch, capsys):
    hub = FakeHub()
    hub.install(monkeypatch)
    leftover = run["out"] / ".collect.done"  # what a kill during the final delete would leave
    leftover.mkdir()
    (leftover / "manifest.json").write_text("{}")
    assert main(["collect", "--out", str(run["out"]), *CLI_ARGS, "--push-to-hub", "someone/go1_offline"]) == 0
    assert not leftover.exists()
    printed = capsys.readouterr().out
    assert printed.startswith("already complete: 3,000 pairs") and "someone/go1_offline" in printed
    assert hub.repos == [("someone/go1_offline", "dataset")] and hub.tags == ["v3.0"]
    local = sorted(p.relative_to(run["out"]).as_posix() for p in run["out"].rglob("*") if p.is_file())
    assert sorted(hub.files) == local
    assert {"meta/info.json", "meta/stats.json", "meta/tasks.parquet", "data/chunk-000/file-000.parquet"} <= set(local)
    card = hub.card
    assert "3,000 (state, action, goal) pairs" in card
    assert "diffuseloco collect --out" in card and "--steps 3000" in card and "--seed 7" in card
    from gym_legged.go1.residual import residual_path

    for skill in SKILLS:
        digest = hashlib.sha256(residual_path(skill).read_bytes()).hexdigest()
        assert f"| {skill} | `gym_legged.go1.residual.ResidualExpert` | `{digest[:12]}…` |" in card
    assert "| `friction_range` | 0.25 – 1.75 |" in card and "| `added_mass_range` | -0.5 – 0.5 |" in card
    assert "arxiv.org/abs/2404.19264" in card and "LeRobot" in card


def test_fast_episode_writes_change_no_byte(tmp_path, monkeypatch):
    """The two LeRobot speed-ups write exactly what LeRobot writes without them."""
    staging = Staging(tmp_path / "stage")
    staging.root.mkdir(parents=True)
    staging.prepare()
    rng = np.random.default_rng(0)
    for e, (skill, n) in enumerate([("trot", 40), ("turn_left", 25), ("trot", 30)]):
        arrays = {STATE: rng.standard_normal((n, 42)), GOAL: rng.random((n, 3)), ACTION: rng.uniform(-1, 1, (n, 12)),
                  DYNAMICS: rng.random(11)}  # fmt: skip
        staging.commit_episode(0, 0, e, skill, {k: v.astype(np.float32) for k, v in arrays.items()})
    records = staging.committed(0)
    lerobot_io.write_shard(records, tmp_path / "fast", REPO)
    monkeypatch.setattr(lerobot_io, "fast_episode_writes", contextlib.nullcontext)
    lerobot_io.write_shard(records, tmp_path / "plain", REPO)
    import pyarrow.parquet as pq

    files = sorted(p.relative_to(tmp_path / "plain") for p in (tmp_path / "plain").rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(tmp_path / "fast") for p in (tmp_path / "fast").rglob("*") if p.is_file())
    for rel in files:
        a, b = tmp_path / "plain" / rel, tmp_path / "fast" / rel
        if rel.suffix == ".parquet":
            assert pq.read_table(a).equals(pq.read_table(b)), rel
        else:
            assert json.loads(a.read_text()) == json.loads(b.read_text()), rel


def test_plan_quotas_and_differences():
    plan = CollectPlan(steps=10, skills=("trot",), randomization="dataset", episode_steps=4, goal_interval=(1, 2),
                       seed=0, shards=3)  # fmt: skip
    assert plan.quotas() == [4, 3, 3]
    assert CollectPlan.from_json(json.loads(json.dumps(plan.to_json()))) == plan
    other = CollectPlan(**{**plan.__dict__, "shards": 1, "randomization": "friction_only"})
    assert plan.differences(other) == ["randomization: 'dataset' != 'friction_only'"]


def test_worker_death_is_reported_as_resumable(tmp_path, monkeypatch):
    monkeypatch.setenv(rollout.FAULT_ENV, "commit:1")  # the spawned worker dies at its first commit
    with pytest.raises(CollectionInterrupted, match="rerun the same command to resume"):
        collect(tmp_path / "ds", steps=40, workers=1, num_envs=1, episode_steps=20, progress=False)
    assert len(Staging(tmp_path / "ds").committed(0)) == 1 and not (tmp_path / "ds" / "meta").exists()


def test_episode_length_fills_the_last_round_evenly():
    # While the work left fills every slot for a full episode: full episodes (or what is left).
    assert rollout.episode_length(10_000, 3_000, 4, 1000, 250) == 1000
    assert rollout.episode_length(600, 3_400, 4, 1000, 250) == 600  # finish = 1000: a full round still
    # Last round: the time to the common finish, never under the minimum, never over the budget.
    assert rollout.episode_length(1_200, 1_200, 4, 1000, 250) == 600
    assert rollout.episode_length(300, 100, 4, 1000, 250) == 250
    assert rollout.episode_length(120, 100, 4, 1000, 250) == 120
    assert rollout.episode_length(90, 0, 2, 100, 250) == 90  # the minimum is capped at T


def test_residual_override_is_rolled_out_and_recorded(tmp_path, capsys):
    """``--residual SKILL=NPZ``: that file's expert makes the episodes, and the dataset says so."""
    from gym_legged.go1.distill import TEACHER_DIR
    from gym_legged.go1.residual import load_residual, residual_path

    shipped = load_residual(residual_path("pace"))
    teacher = load_residual(residual_path("pace", TEACHER_DIR))  # the shipped student's, an ensemble
    member = teacher.members[0]  # a pace residual, not the shipped file
    other = member.save(tmp_path / "r" / "pace.npz")
    digest = hashlib.sha256(other.read_bytes()).hexdigest()
    assert digest != shipped.digest
    tiny = {"steps": 40, "skills": ["pace"], "workers": 1, "num_envs": 1, "episode_steps": 20, "seed": 3,
            "progress": False}  # fmt: skip
    capsys.readouterr()
    collect(tmp_path / "ds", **tiny, residuals={"pace": other})
    collect(tmp_path / "ds_shipped", **tiny)
    assert capsys.readouterr().err == ""  # progress=False: no bars, LeRobot's own included

    def read(root):
        info = json.loads((root / "meta" / "info.json").read_text())["diffuseloco"]
        actions = np.concatenate([pq.read_table(p)["action"].to_numpy(zero_copy_only=False).tolist()
                                  for p in sorted((root / "data").rglob("*.parquet"))])  # fmt: skip
        return info, np.asarray(actions, dtype=np.float32)

    import pyarrow.parquet as pq

    info, actions = read(tmp_path / "ds")
    info_shipped, actions_shipped = read(tmp_path / "ds_shipped")
    assert info["experts"]["pace"]["residual"] == {"sha256": digest, "steps": member.meta.get("steps"),
                                                   "file": str(other.resolve())}  # fmt: skip
    assert info_shipped["experts"]["pace"]["residual"]["sha256"] == shipped.digest
    assert info["plan"]["residuals"] == {"pace": str(other.resolve())}
    assert f"--residual pace={other.resolve()}" in info["command"]
    # Same seed, same goals and dynamics: only the residual differs, and so do the actions.
    assert actions.shape == actions_shipped.shape == (40, 12)
    assert np.abs(actions - actions_shipped).max() > 1e-3

    # The finished dataset is not mistaken for one made by the shipped expert.
    with pytest.raises(ValueError, match=r"other settings \(residuals: .*pace.* != \{\}\)"):
        collect(tmp_path / "ds", **tiny)

    # Bad --residual values are refused before anything is made.
    trot_file = residual_path("trot")
    fresh = tmp_path / "fresh"
    teacher = load_residual(other)
    teacher.meta["privileged_velocity"] = True  # a teacher's file, as train-experts --privileged-velocity marks it
    teacher_file = teacher.save(tmp_path / "teacher" / "pace.npz")
    cases = [
        (["--residual", f"pace={teacher_file}"], "is a privileged teacher (train-experts --privileged-velocity)"),
        (["--residual", "pace"], "--residual takes SKILL=NPZ"),
        (["--residual", f"gallop={other}"], "unknown skill 'gallop'"),
        (["--residual", f"pace={tmp_path / 'nope.npz'}"], "no such file"),
        (["--residual", f"trot={trot_file}"], "names a skill this collection does not roll out"),
        (["--residual", f"pace={trot_file}"], "is a residual of 'trot', not of 'pace'"),
        (["--residual", f"pace={other}", "--residual", f"pace={other}"], "names 'pace' twice"),
    ]
    for extra, message in cases:
        assert main(["collect", "--out", str(fresh), "--steps", "10", "--skills", "pace", *extra, "--quiet"]) == 2
        err = capsys.readouterr().err
        assert message in err and err.startswith("diffuseloco collect: error:"), err
    assert not fresh.exists()


def test_expert_set_is_rolled_out_and_named_in_the_command(tmp_path, capsys):
    """``--experts 2026-12-15``: that set's residuals make the episodes, the dataset records
    their files, its command names the set, and an unknown set is refused."""
    from gym_legged.go1.experts import expert_set_files
    from gym_legged.go1.residual import load_residual, residual_path

    files = expert_set_files("2026-12-15", ["trot"])
    tiny = {"steps": 20, "skills": ["trot"], "workers": 1, "num_envs": 1, "episode_steps": 20, "seed": 3,
            "progress": False}  # fmt: skip
    collect(tmp_path / "ds", **tiny, expert_set="2026-12-15")
    info = json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())["diffuseloco"]
    assert info["experts"]["trot"]["residual"]["sha256"] == load_residual(files["trot"]).digest
    assert info["plan"]["residuals"] == {"trot": str(files["trot"].resolve())}
    assert "--experts 2026-12-15" in info["command"] and "--residual" not in info["command"]
    # The same command finds it finished; the shipped experts' settings do not.
    assert collect(tmp_path / "ds", **tiny, expert_set="2026-12-15")["status"] == "already complete"
    with pytest.raises(ValueError, match=r"other settings \(residuals: "):
        collect(tmp_path / "ds", **tiny)
    # A --residual on top of the set is written out file by file.
    plan = make_plan(20, ["trot", "pace"], True, 1, 20, (1, 4), 0, "go1", {"pace": residual_path("pace")}, "2026-12-15")
    assert dict(plan.residuals) == {"trot": str(files["trot"].resolve()), "pace": str(residual_path("pace").resolve())}
    line = command_line(tmp_path / "x", plan, "local/go1")
    assert "--experts" not in line and f"--residual trot={files['trot'].resolve()}" in line
    capsys.readouterr()
    assert main(["collect", "--out", str(tmp_path / "fresh"), "--experts", "2026-12-16", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("diffuseloco collect: error:")
    assert "--experts '2026-12-16': unknown expert set; valid sets: ['shipped', '2026-12-15']" in err
    assert not (tmp_path / "fresh").exists()
