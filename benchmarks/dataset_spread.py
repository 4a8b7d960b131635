"""How spread out and how predictable each skill's data is, per collected dataset.

    python benchmarks/dataset_spread.py DATASET_DIR [DATASET_DIR ...]

For every skill of each LeRobot dataset written by ``diffuseloco collect``: its frames,
the mean step-to-step change of the action within an episode, the std (over frames,
averaged over the dimensions) of the action, the joint positions, the joint velocities and
the base angular velocity, the R² of a ridge fit of the action on the state and the
goal (how much of the expert's action a linear map of what the learner sees explains),
and the R² of a ridge fit of the goal on the last ``--history`` states of the episode
(how much of the command the state history the policy sees already shows; the goal
components the skill holds fixed left out).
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


def ridge_r2(x: np.ndarray, y: np.ndarray) -> float:
    """R² (variance-weighted over ``y``'s columns) of a ridge fit of ``y`` on ``x`` and a constant."""
    x = np.concatenate([x, np.ones((len(x), 1))], axis=1).astype(np.float64)
    w = np.linalg.solve(x.T @ x + 1e-3 * np.eye(x.shape[1]), x.T @ y)
    return float(1.0 - (y - x @ w).var(0).sum() / y.var(0).sum())


def history_rows(episode: np.ndarray, history: int) -> np.ndarray:
    """Rows whose ``history - 1`` rows before them are of the same episode."""
    ok = np.ones(len(episode), dtype=bool)
    ok[: history - 1] = False
    for lag in range(1, history):
        ok[lag:] &= episode[lag:] == episode[:-lag]
    return np.flatnonzero(ok)


def spread(
    d: dict[str, np.ndarray], mask: np.ndarray, cols: dict[str, list[int]], history: int = 8
) -> dict[str, float]:
    state, goal, action = d["observation.state"][mask], d["observation.environment_state"][mask], d["action"][mask]
    episode = d["episode_index"][mask].reshape(-1)
    same = episode[1:] == episode[:-1]
    rows = history_rows(episode, history)
    stacked = np.concatenate([state[rows - lag] for lag in range(history)], axis=1)
    varying = goal.std(0) > 1e-6  # the command axes this skill's episodes vary
    return {
        "frames": int(mask.sum()),
        "action_change": float(np.abs(np.diff(action, axis=0))[same].mean()),
        "action_std": float(action.std(0).mean()),
        "joint_pos_std": float(state[:, cols["joint_pos"]].std(0).mean()),
        "joint_vel_std": float(state[:, cols["joint_vel"]].std(0).mean()),
        "ang_vel_std": float(state[:, cols["ang_vel"]].std(0).mean()),
        "linear_r2": ridge_r2(np.concatenate([state, goal], axis=1), action),
        "goal_r2": ridge_r2(stacked, goal[rows][:, varying]) if varying.any() and len(rows) > 1 else float("nan"),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("datasets", nargs="+", metavar="DATASET_DIR")
    p.add_argument("--history", type=int, default=8, help="states per window for goal_r2 (the policy's h; default 8)")
    args = p.parse_args()
    if args.history < 1:
        p.error(f"--history must be at least 1, got {args.history}")
    keys = ["frames", "action_change", "action_std", "joint_pos_std", "joint_vel_std", "ang_vel_std"]
    keys += ["linear_r2", "goal_r2"]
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
            r = spread(d, mask, cols, args.history)
            values = " ".join(f"{r[k]:13.3f}" for k in keys[1:])
            print(f"{root:28s} {skill:11s} {r['frames']:13d} {values}", flush=True)


if __name__ == "__main__":
    main()
