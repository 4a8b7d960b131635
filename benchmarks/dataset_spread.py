"""How spread out and how predictable each skill's data is, per collected dataset.

    python benchmarks/dataset_spread.py DATASET_DIR [DATASET_DIR ...]

For every skill of each LeRobot dataset written by ``diffuseloco collect``: its frames,
the mean step-to-step change of the action within an episode, the std (over frames,
averaged over the dimensions) of the action, the joint positions, the joint velocities and
the base angular velocity, and the R² of a ridge fit of the action on the state and the
goal (how much of the expert's action a linear map of what the learner sees explains).
docs/experts-log.md (nineteenth session) compares the 2026-12-15 trot with today's this way.
"""

import argparse
import glob
import json
import re

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

COLUMNS = ["observation.state", "observation.environment_state", "action", "skill", "episode_index"]


def load(root: str, data_path: str) -> dict[str, np.ndarray]:
    pattern = re.sub(r"\{[^}]*\}", "*", data_path)  # info.json's data_path, its indices as wildcards
    files = sorted(glob.glob(f"{root}/{pattern}"))
    if not files:
        raise SystemExit(f"{root!r} has no {pattern}; give a dataset folder diffuseloco collect wrote")
    table = pa.concat_tables([pq.read_table(f, columns=COLUMNS) for f in files])

    def column(name: str) -> np.ndarray:
        col = table.column(name).combine_chunks()
        if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type):
            width = len(col[0])
            return col.flatten().to_numpy().reshape(len(col), width)
        return col.to_numpy()

    return {name: column(name) for name in COLUMNS}


def state_columns(names: list[str]) -> dict[str, list[int]]:
    """Indices of the joint angles, joint velocities and base angular velocity in ``observation.state``, by name."""
    return {
        "joint_pos": [i for i, n in enumerate(names) if n.endswith("_joint_pos")],
        "joint_vel": [i for i, n in enumerate(names) if n.endswith("_joint_vel")],
        "ang_vel": [i for i, n in enumerate(names) if n.startswith("base_ang_vel_")],
    }


def spread(d: dict[str, np.ndarray], mask: np.ndarray, cols: dict[str, list[int]]) -> dict[str, float]:
    state, goal, action = d["observation.state"][mask], d["observation.environment_state"][mask], d["action"][mask]
    episode = d["episode_index"][mask].reshape(-1)
    same = episode[1:] == episode[:-1]
    x = np.concatenate([state, goal, np.ones((len(state), 1))], axis=1).astype(np.float64)
    w = np.linalg.solve(x.T @ x + 1e-3 * np.eye(x.shape[1]), x.T @ action)
    r2 = 1.0 - (action - x @ w).var(0).sum() / action.var(0).sum()
    return {
        "frames": int(mask.sum()),
        "action_change": float(np.abs(np.diff(action, axis=0))[same].mean()),
        "action_std": float(action.std(0).mean()),
        "joint_pos_std": float(state[:, cols["joint_pos"]].std(0).mean()),
        "joint_vel_std": float(state[:, cols["joint_vel"]].std(0).mean()),
        "ang_vel_std": float(state[:, cols["ang_vel"]].std(0).mean()),
        "linear_r2": float(r2),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("datasets", nargs="+", metavar="DATASET_DIR")
    args = p.parse_args()
    keys = ["frames", "action_change", "action_std", "joint_pos_std", "joint_vel_std", "ang_vel_std", "linear_r2"]
    print(f"{'dataset':28s} {'skill':11s} " + " ".join(f"{k:>13s}" for k in keys))
    for root in args.datasets:
        info = json.load(open(f"{root}/meta/info.json"))
        skills = info["diffuseloco"]["skills"]
        d = load(root, info["data_path"])
        cols = state_columns(info["features"]["observation.state"]["names"])
        for index, skill in enumerate(skills):
            mask = d["skill"].reshape(-1) == index
            if mask.sum() < 2:
                continue  # a skill this collection did not roll out
            r = spread(d, mask, cols)
            values = " ".join(f"{r[k]:13.3f}" for k in keys[1:])
            print(f"{root:28s} {skill:11s} {r['frames']:13d} {values}", flush=True)


if __name__ == "__main__":
    main()
