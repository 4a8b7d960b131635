"""End to end through LeRobot's own CLIs: lerobot-train on a synthetic dataset, held-out loss, lerobot-eval.

No ``--policy.discover_packages_path``: the plugin is found by its distribution name.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from lerobot_diffuseloco.modeling_diffuseloco import DiffuseLocoPolicy
from lerobot_diffuseloco.synthetic_dataset import make_synthetic_dataset
from lerobot_diffuseloco.train_eval_loss import evaluate_run

pytestmark = pytest.mark.slow  # about a minute on 2 cores: three LeRobot CLI start-ups and a tiny training run

BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def run(cmd: list[str], cwd: Path) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path, str]:
    tmp = tmp_path_factory.mktemp("policy_cli")
    dataset = make_synthetic_dataset(tmp / "go1", num_episodes=4, length=60, seed=0)
    out = tmp / "train"
    log = run(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=diffuseloco",
            "--dataset.repo_id=local/go1",
            f"--dataset.root={dataset}",
            "--dataset.episodes=[0,1,2]",  # episode 3 is held out
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--policy.d_model=32",
            "--policy.n_layers=1",
            "--policy.n_heads=2",
            "--steps=4",
            "--batch_size=8",
            "--num_workers=0",
            "--save_freq=2",
            "--log_freq=1",
            "--seed=0",
            f"--output_dir={out}",
        ],
        cwd=tmp,
    )
    return dataset, out, log


def test_lerobot_train_writes_checkpoints_that_load(trained):
    _, out, log = trained
    assert "step:4" in log and "loss:" in log
    steps = sorted(p.name for p in (out / "checkpoints").iterdir() if p.name.isdigit())
    assert steps == ["000002", "000004"]
    policy = DiffuseLocoPolicy.from_pretrained(out / "checkpoints" / "000004" / "pretrained_model")
    config = policy.config
    assert (config.type, config.d_model, config.n_layers, config.preset, config.horizon) == (
        "diffuseloco",
        32,
        1,
        "cpu",
        12,
    )
    assert {k: tuple(v.shape) for k, v in config.input_features.items()} == {
        "observation.state": (42,), "observation.environment_state": (3,)}  # fmt: skip
    assert int(policy.ema_step) == 4  # lerobot-train called policy.update() after each optimizer step
    assert any(not torch.equal(a, b) for a, b in zip(policy.model.parameters(), policy.ema_model.parameters()))
    torch.manual_seed(0)
    action = policy.select_action(
        {"observation.state": torch.zeros(1, 42), "observation.environment_state": torch.zeros(1, 3)}
    )
    assert action.shape == (1, 12) and torch.isfinite(action).all()


def test_diffuseloco_eval_runs_a_checkpoint(trained):
    from lerobot_diffuseloco.evaluation import evaluate

    _, out, _ = trained
    ckpt = str(out / "checkpoints" / "000004" / "pretrained_model")
    runs = [evaluate(ckpt, tasks=["forward_0.5"], trials=2, measure_s=0.5, seed=3, progress=False) for _ in range(2)]
    assert runs[0] == runs[1]  # the sampler's noise is seeded per batch
    entry = runs[0]["tasks"]["forward_0.5"]
    assert runs[0]["policy"] == ckpt
    assert set(entry) == {"stability", "ev_mean", "ev_std", "ev_trial_mean", "ev_trial_std", "rp_angvel", "gaits"}
    assert 0.0 <= entry["stability"] <= 100.0


def test_held_out_loss_of_every_checkpoint(trained):
    dataset, out, _ = trained
    rows = evaluate_run(out, dataset, episodes=[3], batch_size=16, max_samples=40, seed=0)
    assert [row["step"] for row in rows] == [2, 4]
    assert all(row["samples"] == 40 and math.isfinite(row["loss"]) and math.isfinite(row["loss_ema"]) for row in rows)
    one = out / "checkpoints" / "000004" / "pretrained_model"
    again = evaluate_run(one, dataset, episodes=[3], batch_size=16, max_samples=40, seed=0)
    assert again[0]["loss"] == rows[1]["loss"]  # same frames and draws: the curve moves with the weights only


def test_lerobot_eval_runs_the_checkpoint_on_the_legged_env(trained, tmp_path):
    _, out, _ = trained
    run(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={out / 'checkpoints' / '000004' / 'pretrained_model'}",
            "--env.type=legged",
            "--env.episode_length=5",
            "--env.visualization_width=64",
            "--env.visualization_height=64",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
            "--policy.device=cpu",
            f"--output_dir={tmp_path / 'eval'}",
        ],
        cwd=tmp_path,
    )
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    assert info["overall"]["pc_success"] in (0.0, 100.0)
