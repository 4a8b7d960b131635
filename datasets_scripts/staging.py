"""The on-disk protocol of a collection: staging layout, manifest, atomic commits, locks.

A collection writes into its output folder ``OUT`` (the LeRobot dataset's root) only through
the staging folder ``OUT/.collect/`` until the very end::

    OUT/.collect/
      manifest.json                      the plan (written once, before anything else)
      lock                               flock held by the running collector (one per OUT)
      tmp/                               partial files, ``*.tmp``; wiped at every start
      episodes/shard-SS/aAAA-eEEEEE-SKILL-LEN.npz   committed episodes (one file each)
      falls/shard-SS/aAAA-fFFFFF.json    episodes that ended in a fall (dropped, counted)
      locks/shard-SS.lock                flock held by the process working on shard SS
      shards/shard-SS/                   shard SS as a finished LeRobot dataset
      merged/                            all shards aggregated (LeRobot's aggregate_datasets)

Every file is written under ``tmp/`` (or as a ``*.tmp`` folder), flushed with ``fsync``
and moved into place with ``os.replace``: a file or folder under its final name is always
complete, and a kill at any moment leaves only ``*.tmp`` debris, which the next start
removes. The committed episode files are the collection's ledger: the pairs a shard has
are the sum of the ``LEN`` fields of its files, so a rerun knows exactly what is left.
The ``shards/`` and ``merged/`` folders are derived from that ledger and rebuilt when
missing. Publication moves ``merged/data`` then ``merged/meta`` into ``OUT`` and then
retires the staging folder by renaming it to ``OUT/.collect.done`` before deleting it,
so ``OUT`` holds a finished dataset exactly when it has ``meta/info.json`` and no
``.collect/``.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gym_legged.go1.skills import SKILLS

#: Version of the staging layout and manifest; a mismatch refuses to resume.
STAGING_VERSION = 1
STAGE = ".collect"
RETIRED = ".collect.done"
#: Keys of the LeRobot frame, as stored in the episode files (and in the dataset).
STATE, GOAL, ACTION, DYNAMICS = "observation.state", "observation.environment_state", "action", "dynamics"
_EPISODE_RE = re.compile(r"^a(\d{3})-e(\d{6})-([a-z_]+)-(\d+)\.npz$")
_FALL_RE = re.compile(r"^a(\d{3})-f(\d{6})\.json$")


@dataclass(frozen=True)
class CollectPlan:
    """What a collection produces; fixed when it starts and checked on every resume.

    Attributes:
        steps: total (s_t, a_t, g_t) pairs of the dataset.
        skills: source experts to draw from (names in :data:`~gym_legged.go1.skills.SKILLS`).
        randomization: env preset, ``"dataset"`` or ``"friction_only"`` (the paper's w/o Rand).
        episode_steps: episode length T in control steps (50 Hz).
        goal_interval: seconds between goal draws inside an episode, drawn uniformly.
        seed: base seed; shard ``k``'s attempt ``a`` runs on ``SeedSequence([seed, k, a])``.
        shards: number of shards (the ``--workers`` of the first run); shard ``k`` collects
            ``quotas()[k]`` pairs.
        robot: robot name (``"go1"``).
        residuals: ``(skill, absolute path)`` pairs, sorted: residual files rolled out in
            place of the shipped ones (``--residual``); empty for the shipped experts.
    """

    steps: int
    skills: tuple[str, ...]
    randomization: str
    episode_steps: int
    goal_interval: tuple[float, float]
    seed: int
    shards: int
    robot: str = "go1"
    residuals: tuple[tuple[str, str], ...] = ()

    def residual_files(self) -> dict[str, str]:
        """``{skill: residual file}`` for the skills whose expert runs another residual."""
        return dict(self.residuals)

    def quotas(self) -> list[int]:
        """Pairs per shard: ``steps`` split as evenly as possible, (shards,)."""
        base, extra = divmod(self.steps, self.shards)
        return [base + (1 if k < extra else 0) for k in range(self.shards)]

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["skills"] = list(self.skills)
        d["goal_interval"] = list(self.goal_interval)
        d["residuals"] = self.residual_files()
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CollectPlan:
        return cls(
            steps=int(d["steps"]), skills=tuple(d["skills"]), randomization=str(d["randomization"]),
            episode_steps=int(d["episode_steps"]), goal_interval=tuple(float(v) for v in d["goal_interval"]),
            seed=int(d["seed"]), shards=int(d["shards"]), robot=str(d.get("robot", "go1")),
            residuals=tuple(sorted((str(k), str(v)) for k, v in d.get("residuals", {}).items())),
        )  # fmt: skip

    def differences(self, other: CollectPlan) -> list[str]:
        """``"name: mine != other's"`` for each field that differs (``shards`` excluded: it
        only fixes how the work was split, and a resume may use any number of workers)."""
        a, b = self.to_json(), other.to_json()
        return [f"{k}: {a[k]!r} != {b[k]!r}" for k in a if k != "shards" and a[k] != b[k]]


@dataclass(frozen=True)
class EpisodeRecord:
    """One committed episode file (its name carries everything but the arrays)."""

    shard: int
    attempt: int
    seq: int
    skill: str
    length: int
    path: Path

    @property
    def sort_key(self) -> tuple[int, int, int]:
        return (self.shard, self.attempt, self.seq)


@dataclass
class Manifest:
    """``OUT/.collect/manifest.json``: the plan, plus what is needed to describe the run."""

    plan: CollectPlan
    repo_id: str
    command: str
    created: str
    version: int = STAGING_VERSION
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"version": self.version, "plan": self.plan.to_json(), "repo_id": self.repo_id,
                "command": self.command, "created": self.created, **self.extra}  # fmt: skip

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Manifest:
        known = ("version", "plan", "repo_id", "command", "created")
        return cls(plan=CollectPlan.from_json(d["plan"]), repo_id=d["repo_id"], command=d["command"],
                   created=d["created"], version=int(d["version"]),
                   extra={k: v for k, v in d.items() if k not in known})  # fmt: skip


# --------------------------------------------------------------------------- atomic files
def fsync_dir(path: Path) -> None:
    """Flush a directory entry (so a rename inside it survives a power cut)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(root: Path) -> None:
    """``fsync`` every file and folder under ``root`` (before it is renamed into place)."""
    for dirpath, _, filenames in os.walk(root):
        for name in filenames:
            with open(os.path.join(dirpath, name), "rb") as f:
                os.fsync(f.fileno())
        fsync_dir(Path(dirpath))


def write_atomic(path: Path, data: bytes, tmp_dir: Path | None = None) -> None:
    """Write ``data`` to ``path`` all at once: a temporary file, ``fsync``, ``os.replace``."""
    tmp_dir = tmp_dir or path.parent
    tmp = tmp_dir / f"{path.name}.{os.getpid()}.tmp"
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_json_atomic(path: Path, obj: Any, tmp_dir: Path | None = None) -> None:
    write_atomic(path, (json.dumps(obj, indent=2, allow_nan=False) + "\n").encode(), tmp_dir)


# --------------------------------------------------------------------------- the layout
class Staging:
    """Paths and operations of ``OUT/.collect`` (see the module docstring)."""

    def __init__(self, out: Path) -> None:
        self.out = Path(out)
        self.root = self.out / STAGE
        self.manifest_path = self.root / "manifest.json"
        self.tmp = self.root / "tmp"
        self.episodes = self.root / "episodes"
        self.falls = self.root / "falls"
        self.locks = self.root / "locks"
        self.shards = self.root / "shards"
        self.merged = self.root / "merged"

    # ----------------------------------------------------------- creation and cleanup
    def create(self, manifest: Manifest) -> None:
        """Create the staging folder with its manifest in one rename (``OUT`` may be new or empty)."""
        self.out.mkdir(parents=True, exist_ok=True)
        new = self.out / f"{STAGE}.new-{os.getpid()}"
        shutil.rmtree(new, ignore_errors=True)
        new.mkdir()
        write_json_atomic(new / "manifest.json", manifest.to_json())
        fsync_dir(new)
        os.replace(new, self.root)
        fsync_dir(self.out)

    def prepare(self) -> None:
        """Create the subfolders and remove the debris of killed runs (call under :meth:`lock`)."""
        shutil.rmtree(self.tmp, ignore_errors=True)
        for d in (self.tmp, self.episodes, self.falls, self.locks, self.shards):
            d.mkdir(parents=True, exist_ok=True)
        for d in self.shards.glob("*.tmp"):
            shutil.rmtree(d, ignore_errors=True)
        shutil.rmtree(self.root / "merged.tmp", ignore_errors=True)
        for d in self.out.glob(f"{STAGE}.new-*"):
            shutil.rmtree(d, ignore_errors=True)

    def read_manifest(self) -> Manifest:
        return Manifest.from_json(json.loads(self.manifest_path.read_text()))

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold ``OUT/.collect/lock`` (one collector per output folder); ValueError if taken."""
        with open(self.root / "lock", "a+") as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise ValueError(
                    f"another collector is running on {str(self.out)!r}; wait for it to finish or stop it first"
                ) from None
            yield

    @contextlib.contextmanager
    def shard_lock(self, shard: int, timeout_s: float = 60.0) -> Iterator[None]:
        """Hold shard ``shard``'s lock, waiting for a process of a killed run to exit."""
        with open(self.locks / f"shard-{shard:02d}.lock", "a+") as f:
            deadline = time.monotonic() + timeout_s
            while True:
                try:
                    fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        raise RuntimeError(
                            f"shard {shard} of {str(self.out)!r} is held by another process for over {timeout_s} s"
                        ) from None
                    time.sleep(0.1)
            yield

    # ----------------------------------------------------------- episodes
    def shard_episode_dir(self, shard: int) -> Path:
        return self.episodes / f"shard-{shard:02d}"

    def shard_fall_dir(self, shard: int) -> Path:
        return self.falls / f"shard-{shard:02d}"

    def shard_dataset(self, shard: int) -> Path:
        return self.shards / f"shard-{shard:02d}"

    def committed(self, shard: int) -> list[EpisodeRecord]:
        """Shard ``shard``'s committed episodes, in (attempt, seq) order."""
        d = self.shard_episode_dir(shard)
        records = []
        for p in d.glob("*.npz") if d.exists() else ():
            m = _EPISODE_RE.match(p.name)
            if m is None:
                raise RuntimeError(f"unexpected file {str(p)!r} in the staging folder; it was not written by collect")
            a, e, skill, length = m.groups()
            records.append(EpisodeRecord(shard, int(a), int(e), skill, int(length), p))
        return sorted(records, key=lambda r: r.sort_key)

    def falls_of(self, shard: int) -> list[dict[str, Any]]:
        """Shard ``shard``'s dropped episodes: ``{"attempt", "seq", "skill", "length", "reason"}``."""
        d = self.shard_fall_dir(shard)
        out = []
        for p in sorted(d.glob("*.json")) if d.exists() else ():
            if _FALL_RE.match(p.name):
                out.append(json.loads(p.read_text()))
        return out

    def next_attempt(self, shard: int) -> int:
        """One more than the highest attempt number seen among the shard's files (0 if none)."""
        seen = [r.attempt for r in self.committed(shard)]
        d = self.shard_fall_dir(shard)
        if d.exists():
            seen += [int(m.group(1)) for p in d.glob("*.json") if (m := _FALL_RE.match(p.name))]
        return max(seen) + 1 if seen else 0

    def commit_episode(self, shard: int, attempt: int, seq: int, skill: str, arrays: dict[str, np.ndarray]) -> Path:
        """Write one episode file atomically. ``arrays``: STATE (L, 42), GOAL (L, 3),
        ACTION (L, 12) float32 and DYNAMICS (11,) float32."""
        if skill not in SKILLS:
            raise ValueError(f"unknown skill {skill!r}")
        length = len(arrays[STATE])
        name = f"a{attempt:03d}-e{seq:06d}-{skill}-{length}.npz"
        final = self.shard_episode_dir(shard) / name
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.tmp / f"shard-{shard:02d}-{name}.{os.getpid()}.tmp"
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
        return final

    def commit_fall(self, shard: int, attempt: int, seq: int, record: dict[str, Any]) -> None:
        d = self.shard_fall_dir(shard)
        d.mkdir(parents=True, exist_ok=True)
        write_json_atomic(d / f"a{attempt:03d}-f{seq:06d}.json", record, self.tmp)

    # ----------------------------------------------------------- publication
    def publish(self, fault=None) -> None:
        """Move ``merged/data`` and ``merged/meta`` into ``OUT`` and retire the staging folder.

        Idempotent: each move is one rename, skipped when already done, so a rerun after a
        kill at any point finishes the job.
        """
        for part in ("data", "meta"):
            src, dst = self.merged / part, self.out / part
            if src.exists():
                if dst.exists():
                    raise RuntimeError(f"both {str(src)!r} and {str(dst)!r} exist; remove {str(dst)!r} and rerun")
                os.replace(src, dst)
                if fault is not None:
                    fault(f"publish_{part}")
        fsync_dir(self.out)
        retired = self.out / RETIRED
        shutil.rmtree(retired, ignore_errors=True)
        os.replace(self.root, retired)
        fsync_dir(self.out)
        shutil.rmtree(retired, ignore_errors=True)
