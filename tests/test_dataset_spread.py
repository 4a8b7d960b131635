"""benchmarks/dataset_spread.py's statistics on synthetic frames whose answers are known."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from dataset_spread import history_rows, spread, state_columns  # noqa: E402

NAMES = ["base_ang_vel_x", "base_ang_vel_y", "base_ang_vel_z", "FR_hip_joint_pos", "FR_hip_joint_vel"]


def test_history_rows_never_reach_into_the_episode_before():
    episode = np.array([0, 0, 0, 1, 1, 1, 1, 2])
    assert history_rows(episode, 1).tolist() == list(range(8))
    assert history_rows(episode, 3).tolist() == [2, 5, 6]
    assert history_rows(episode, 5).tolist() == []


def _frames(goal_in_state: bool, n_episodes: int = 400, steps: int = 50, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    state, goal, action, episode = [], [], [], []
    for e in range(n_episodes):
        vx = rng.uniform(0.3, 0.7)  # one command per episode; vy, wz fixed as for a forward skill
        s = rng.normal(size=(steps, len(NAMES)))
        if goal_in_state:
            s[:, 0] += 10.0 * vx  # the command shows in the angular velocity of every state
        state.append(s)
        goal.append(np.tile([vx, 0.0, 0.0], (steps, 1)))
        action.append(rng.normal(size=(steps, 2)))
        episode.append(np.full(steps, e))
    return {
        "observation.state": np.concatenate(state),
        "observation.environment_state": np.concatenate(goal),
        "action": np.concatenate(action),
        "episode_index": np.concatenate(episode),
    }


def test_goal_r2_is_how_much_of_the_command_the_state_history_shows():
    cols = state_columns(NAMES)
    assert cols == {"joint_pos": [3], "joint_vel": [4], "ang_vel": [0, 1, 2]}
    shown, hidden = _frames(goal_in_state=True), _frames(goal_in_state=False)
    everything = np.ones(len(shown["action"]), dtype=bool)
    # vx ~ U(0.3, 0.7) scaled by 10 under unit noise: a ridge fit on h states recovers the
    # share var(10 vx) / (var(10 vx) + 1 / h) of the command, vy and wz (fixed) left out
    signal = 100 * 0.4**2 / 12
    for h in (1, 8):
        r = spread(shown, everything, cols, history=h)
        assert abs(r["goal_r2"] - signal / (signal + 1 / h)) < 0.03, (h, r["goal_r2"])
    r = spread(hidden, everything, cols, history=8)
    assert abs(r["goal_r2"]) < 0.03  # noise states show nothing of it
    assert r["frames"] == 20000
    assert abs(r["linear_r2"]) < 0.03  # the actions are noise, independent of state and goal
