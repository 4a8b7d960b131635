"""The LeRobot side of a collection: features, shard writing, merging, the card, the push.

Every byte of the dataset is written by LeRobot 0.4.4 itself: each shard with
``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` / ``finalize``, the shards
joined with ``lerobot.datasets.aggregate.aggregate_datasets``, the upload with
``LeRobotDataset.push_to_hub``. The only addition is the ``"diffuseloco"`` entry of
``meta/info.json`` (skill names, experts, randomization, size, command), which LeRobot
carries along and shows on the dataset card.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np

from datasets_scripts.staging import ACTION, DYNAMICS, GOAL, STATE, EpisodeRecord, fsync_tree, write_json_atomic
from gym_legged.go1.constants import JOINT_NAMES
from gym_legged.go1.randomize import PRESETS, EpisodeDynamics
from gym_legged.go1.skills import SKILL_COMMAND_RANGES, SKILLS
from gym_legged.go1.task import GOAL_NAMES, ROBOT_IO_NAMES

FPS = 50
ROBOT_TYPE = "unitree_go1"
#: Key of our entry in ``meta/info.json``.
INFO_KEY = "diffuseloco"
PAPER = "https://arxiv.org/abs/2404.19264"

#: The dataset's features (LeRobot adds timestamp, frame_index, episode_index, index, task_index).
FEATURES: dict[str, dict[str, Any]] = {
    STATE: {"dtype": "float32", "shape": (len(ROBOT_IO_NAMES),), "names": list(ROBOT_IO_NAMES)},
    GOAL: {"dtype": "float32", "shape": (len(GOAL_NAMES),), "names": list(GOAL_NAMES)},
    ACTION: {"dtype": "float32", "shape": (len(JOINT_NAMES),), "names": list(JOINT_NAMES)},
    "skill": {"dtype": "int64", "shape": (1,), "names": None},
    DYNAMICS: {"dtype": "float32", "shape": (len(EpisodeDynamics.NAMES),), "names": list(EpisodeDynamics.NAMES)},
}


#: The LeRobot release whose writer :func:`fast_episode_writes` was checked against.
FAST_WRITES_LEROBOT = "0.4.4"


@contextlib.contextmanager
def fast_episode_writes() -> Iterator[None]:
    """Skip two pieces of per-frame busywork in LeRobot 0.4.4's ``save_episode``.

    Measured on 1000-frame episodes of our features (2-core machine): 1,130 us per frame
    as shipped, 430 without the first, 255 without both. Neither changes a byte written
    (``tests/test_collect.py`` writes the same episodes both ways and compares every file):

    * ``_save_episode_data`` calls ``embed_images``: a per-row ``datasets.map`` of
      ``embed_table_storage``, which returns each column unchanged unless its feature
      needs embedding (images). Inside this block ``embed_images`` returns its input
      when no feature needs embedding and calls LeRobot's otherwise.
    * ``save_episode`` looks up each frame's task index with ``get_task_index``, a
      pandas ``.loc`` per frame. Inside this block the lookup reads a dict built from the
      same ``tasks`` table (rebuilt whenever the table grows).

    With any other LeRobot release the block changes nothing (LeRobot's code runs as is).
    """
    import lerobot.datasets.lerobot_dataset as lerobot_dataset
    from datasets.features.features import require_storage_embed

    if version("lerobot") != FAST_WRITES_LEROBOT:
        yield
        return
    meta_cls = lerobot_dataset.LeRobotDatasetMetadata
    original_embed, original_task_index = lerobot_dataset.embed_images, meta_cls.get_task_index

    def embed_images(dataset):
        if any(require_storage_embed(f) for f in dataset.features.values()):
            return original_embed(dataset)
        return dataset

    def get_task_index(self, task: str) -> int | None:
        cache = self.__dict__.get("_task_index_cache")
        if cache is None or cache[0] is not self.tasks or cache[1] != len(self.tasks):
            table = {} if self.tasks is None else dict(zip(self.tasks.index, self.tasks["task_index"].tolist()))
            cache = (self.tasks, 0 if self.tasks is None else len(self.tasks), table)
            self.__dict__["_task_index_cache"] = cache
        return cache[2].get(task)

    lerobot_dataset.embed_images = embed_images
    meta_cls.get_task_index = get_task_index
    try:
        yield
    finally:
        lerobot_dataset.embed_images = original_embed
        meta_cls.get_task_index = original_task_index


def load_episode(record: EpisodeRecord) -> dict[str, np.ndarray]:
    """The arrays of a committed episode file, checked against its name and the features."""
    with np.load(record.path) as z:
        arrays = {k: z[k] for k in (STATE, GOAL, ACTION, DYNAMICS)}
    for key in (STATE, GOAL, ACTION):
        if arrays[key].shape != (record.length, *FEATURES[key]["shape"]) or arrays[key].dtype != np.float32:
            raise RuntimeError(f"{str(record.path)!r}: {key} has shape {arrays[key].shape}, expected "
                               f"({record.length}, {FEATURES[key]['shape'][0]}) float32")  # fmt: skip
    return arrays


def write_shard(records: Sequence[EpisodeRecord], root: Path, repo_id: str,
                on_episode: Callable[[int], None] | None = None) -> None:  # fmt: skip
    """Write ``records`` (in order) as a new LeRobot dataset at ``root`` (which must not exist).

    Args:
        records: committed episodes, each becoming one LeRobot episode.
        root: the new dataset's folder.
        repo_id: the dataset's repo id (a label; nothing is uploaded).
        on_episode: called with the number of frames of each episode once it is saved.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(repo_id, fps=FPS, features=FEATURES, root=root, robot_type=ROBOT_TYPE,
                               use_videos=False)  # fmt: skip
    with fast_episode_writes(), warnings.catch_warnings():
        # LeRobot stores shape-(1,) features ("skill") as scalars: datasets calls int() on the
        # (1,) array add_frame requires, which numpy 2.2 deprecates. Harmless with the pinned numpy.
        warnings.filterwarnings("ignore", "Conversion of an array with ndim > 0 to a scalar", DeprecationWarning)
        for rec in records:
            arrays = load_episode(rec)
            skill = np.array([SKILLS.index(rec.skill)], dtype=np.int64)
            s, g, a, d = arrays[STATE], arrays[GOAL], arrays[ACTION], arrays[DYNAMICS]
            for i in range(rec.length):
                ds.add_frame({STATE: s[i], GOAL: g[i], ACTION: a[i], "skill": skill, DYNAMICS: d, "task": rec.skill})
            ds.save_episode()
            if on_episode is not None:
                on_episode(rec.length)
    ds.finalize()


def merge_shards(shard_roots: Sequence[Path], root: Path, repo_id: str, description: dict[str, Any],
                 progress: bool = True) -> None:  # fmt: skip
    """Aggregate the shard datasets (in order) into a new dataset at ``root`` with
    LeRobot's ``aggregate_datasets``, then add ``description`` as ``info.json["diffuseloco"]``.
    ``progress=False`` silences LeRobot's own progress bars there (``collect --quiet``)."""
    import functools
    import types
    from unittest import mock

    import tqdm
    from lerobot.datasets import aggregate

    quiet = types.SimpleNamespace(tqdm=functools.partial(tqdm.tqdm, disable=True))
    with contextlib.nullcontext() if progress else mock.patch.object(aggregate, "tqdm", quiet):
        aggregate.aggregate_datasets([repo_id] * len(shard_roots), repo_id, roots=list(shard_roots), aggr_root=root)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info[INFO_KEY] = description
    write_json_atomic(info_path, info)
    fsync_tree(root)


def read_description(root: Path) -> dict[str, Any] | None:
    """Our ``info.json`` entry of the dataset at ``root``, or None if it is not ours."""
    try:
        info = json.loads((root / "meta" / "info.json").read_text())
    except (OSError, ValueError):
        return None
    entry = info.get(INFO_KEY) if isinstance(info, dict) else None
    return entry if isinstance(entry, dict) else None


def expert_description(skills: Sequence[str], residual_files: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Each expert's class, gait parameters, residual and gyro estimator (file digests) and command range.

    ``residual_files`` (``{skill: path}``) names the residuals rolled out in place of the
    shipped ones; their entries carry the ``file`` besides the digest.
    """
    from gym_legged.go1.experts import make_expert

    residual_files = residual_files or {}
    out = {}
    for s in skills:
        e = make_expert(s, residual_file=residual_files.get(s))
        if getattr(e, "privileged", False):
            raise ValueError(f"--residual {s}={residual_files.get(s)!r} is a privileged teacher (train-experts "
                             f"--privileged-velocity): it runs on the simulator's true base velocity, which a "
                             f"dataset's expert must not see; collect with its student (diffuseloco "
                             f"distill-expert --teacher DIR)")  # fmt: skip
        out[s] = {
            "policy": f"{type(e).__module__}.{type(e).__name__}",
            "command_range": {
                "vx": list(SKILL_COMMAND_RANGES[s][0]),
                "vy": list(SKILL_COMMAND_RANGES[s][1]),
                "wz": list(SKILL_COMMAND_RANGES[s][2]),
            },  # fmt: skip
            "params": dataclasses.asdict(e.params),
        }
        residual = getattr(e, "residual", None)
        if residual is not None:
            out[s]["residual"] = {"sha256": residual.digest, "steps": residual.meta.get("steps")}
            if s in residual_files:
                out[s]["residual"]["file"] = residual_files[s]
        estimator = getattr(e, "estimator", None)
        if estimator is not None:  # the residual's meta names it too; here for a reader of the manifest
            out[s]["estimator"] = {"sha256": estimator.digest, "window": estimator.window}
    return json.loads(json.dumps(out))  # JSON types (lists, not tuples), as stored in the manifest


def software_versions() -> dict[str, str]:
    return {p: version(p) for p in ("lerobot", "mujoco", "gymnasium", "numpy", "lerobot_policy_diffuseloco")}


def randomization_description(preset: str) -> dict[str, Any]:
    """The preset's ranges, JSON-ready (tuples as lists)."""
    d = dataclasses.asdict(PRESETS[preset])
    d.pop("_positive", None)
    return {"preset": preset, **{k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}}


def card_text(description: dict[str, Any]) -> str:
    """The dataset card's description (markdown): experts, randomization, size, command."""
    st = description["stats"]
    plan = description["plan"]
    lines = [
        "Multi-skill offline locomotion dataset for DiffuseLoco (Algorithm 1 of the paper): "
        f"{st['pairs']:,} (state, action, goal) pairs at {FPS} Hz in {st['episodes']:,} episodes of the "
        f"Unitree Go1 in MuJoCo (`Go1Locomotion-v0` of `gym_legged`), robot type `{ROBOT_TYPE}`.",
        "",
        f"Command that made it: `{description['command']}`",
        "",
        "### Source experts",
        "",
        "Each episode is driven by one expert drawn uniformly; its goal (vx, vy, wz) is redrawn "
        f"uniformly within that expert's command range every {plan['goal_interval'][0]:g}–"
        f"{plan['goal_interval'][1]:g} s (uniform). Feature `skill` indexes this list: "
        + ", ".join(f"{i} = `{s}`" for i, s in enumerate(description["skills"]))
        + "; `task` holds the same name.",
        "",
        "| skill | expert | residual (sha256) | vx (m/s) | vy (m/s) | wz (rad/s) | episodes | pairs | falls dropped |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s, e in description["experts"].items():
        r = e["command_range"]
        digest = e.get("residual", {}).get("sha256")
        lines.append(
            f"| {s} | `{e['policy']}` | {f'`{digest[:12]}…`' if digest else '–'} "
            f"| {r['vx'][0]:g}–{r['vx'][1]:g} | {r['vy'][0]:g}–{r['vy'][1]:g} "
            f"| {r['wz'][0]:g}–{r['wz'][1]:g} | {st['episodes_by_skill'].get(s, 0):,} "
            f"| {st['pairs_by_skill'].get(s, 0):,} | {st['falls_by_skill'].get(s, 0):,} |"
        )
    rnd = description["randomization"]
    lines += [
        "",
        f"### Domain randomization: preset `{rnd['preset']}` (drawn once per episode)",
        "",
        "| parameter | range |",
        "|---|---|",
    ]
    for k, v in rnd.items():
        if k != "preset":
            lines.append(f"| `{k}` | {f'{v[0]:g} – {v[1]:g}' if isinstance(v, list) else v} |")
    lines += [
        "",
        "Feature `dynamics` holds each episode's draw, named by "
        f"{', '.join(f'`{n}`' for n in EpisodeDynamics.NAMES)} (latency in s); for analysis only.",
        "",
        "### Size",
        "",
        f"{st['pairs']:,} pairs, {st['episodes']:,} episodes of up to {plan['episode_steps']} steps "
        f"({plan['episode_steps'] / FPS:g} s; {st['truncated_episodes']} shorter, cut to fit the size). "
        f"{st['falls_dropped']:,} episodes that ended in a fall were dropped ({st['fall_pairs_dropped']:,} pairs).",
    ]
    return "\n".join(lines) + "\n"


def push(root: Path, repo_id: str, private: bool = False) -> None:
    """Upload the finished dataset at ``root`` to the Hub as ``repo_id`` (``push_to_hub``), with the card."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    description = read_description(root)
    if description is None:
        raise ValueError(f"{str(root)!r} is not a finished DiffuseLoco dataset; nothing pushed")
    ds = LeRobotDataset(repo_id, root=root)
    ds.push_to_hub(
        tags=["diffuseloco", "unitree_go1", "locomotion", "mujoco"], license="apache-2.0", private=private,
        dataset_description=card_text(description), paper=PAPER,
        url="https://github.com/HybridRobotics/DiffuseLoco",
    )  # fmt: skip


def fsync_and_rename(src: Path, dst: Path) -> None:
    """Flush a finished folder and move it to its final name."""
    fsync_tree(src)
    os.replace(src, dst)
