"""The ``diffuseloco`` command."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gym_legged.go1.residual import ResidualMLP
from lerobot_diffuseloco.cli import main


def test_demo_writes_its_report(tmp_path, capsys):
    args = ["--seconds", "1", "--num-envs", "2", "--expert-trials", "1", "--policy-trials", "1"]
    assert main(["demo", "--out", str(tmp_path), *args]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["robots"] == 2 and report["falls"] == 0
    assert 0.2 < report["base_height_mean_m"] < 0.3
    assert report["foot_contact_fraction"] > 0.9
    assert report["single_env_steps_per_s"] > 0 and report["vector_env_16_steps_per_s"] > 0
    assert report["frame"] and (tmp_path / "frame.png").stat().st_size > 1000
    printed = capsys.readouterr().out
    assert "falls" in printed and "expert:pace" in printed
    experts = json.loads((tmp_path / "experts.json").read_text())
    assert [r["policy"] for r in experts] == ["expert:trot", "expert:pace", "expert:turn_left", "expert:turn_right"]
    assert set(experts[0]["tasks"]) == {"forward_0.3", "forward_0.5", "forward_0.7"}
    assert (tmp_path / "experts.png").stat().st_size > 1000
    policy = json.loads((tmp_path / "default_policy.json").read_text())
    assert policy["export"]["max_abs_error_vs_pytorch"] < 1e-4 and (tmp_path / "default_policy.onnx").is_file()
    assert set(policy["evaluation"]["tasks"]) == {
        "forward_0.3",
        "forward_0.5",
        "forward_0.7",
        "turn_left",
        "turn_right",
    }
    assert policy["control"]["steps"] > 0 and policy["control"]["latency_ms"]["p50"] > 0
    assert "real-time control" in printed


def test_demo_rejects_bad_arguments(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "lerobot_diffuseloco.cli", "demo", "--out", str(tmp_path), "--seconds", "-1"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 2 and "--seconds must be positive" in proc.stderr
    with pytest.raises(SystemExit) as exit_info:
        main(["demo", "--out", str(tmp_path), "--expert-trials", "-1"])
    assert exit_info.value.code == 2
    with pytest.raises(SystemExit):
        main(["demo", "--out", str(tmp_path), "--policy-trials", "-1"])
    assert main(["demo", "--out", str(tmp_path), "--seconds", "0.1", "--randomization", "wild"]) == 2
    assert not (tmp_path / "report.json").exists()


def test_console_script_is_installed():
    script = Path(sys.executable).parent / "diffuseloco"
    proc = subprocess.run([str(script), "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "demo" in proc.stdout


def test_ensemble_residuals_writes_one_file_of_its_members(tmp_path, capsys, shipped_single):
    from gym_legged.go1.residual import ResidualEnsemble, load_residual

    shipped = shipped_single("trot")  # a member must be one residual
    other = tmp_path / "other.npz"
    second = ResidualMLP.load(shipped)
    second.weights[-1] = second.weights[-1] * 0.5
    second.save(other)
    out = tmp_path / "ens" / "trot.npz"
    assert main(["ensemble-residuals", str(shipped), str(other), "--out", str(out)]) == 0
    assert "trot: 2 residuals" in capsys.readouterr().out
    ens = load_residual(out)
    assert isinstance(ens, ResidualEnsemble) and [m["file"] for m in ens.meta["members"]] == [str(shipped), str(other)]
    assert ens.members[0].digest == ResidualMLP.load(shipped).digest
    pace = tmp_path / "pace.npz"
    second.meta["skill"] = "pace"
    second.save(pace)
    assert main(["ensemble-residuals", str(shipped), str(pace), "--out", str(tmp_path / "bad.npz")]) == 2
    assert "members differ in 'skill'" in capsys.readouterr().err and not (tmp_path / "bad.npz").exists()
    # An ensemble joins as its members, sharing its weight.
    nested = tmp_path / "nested.npz"
    assert main(["ensemble-residuals", str(out), str(other), "--weights", "1", "2", "--out", str(nested)]) == 0
    assert "3 residuals" in capsys.readouterr().out
    joined = load_residual(nested)
    assert [m.digest for m in joined.members] == [m.digest for m in ens.members] + [ResidualMLP.load(other).digest]
    assert joined.meta["weights"] == pytest.approx([1 / 6, 1 / 6, 2 / 3])
    assert [m["file"] for m in joined.meta["members"]] == [f"{out} member 0", f"{out} member 1", str(other)]
    assert main(["ensemble-residuals", str(out), str(other), "--weights", "1", "--out", str(tmp_path / "w.npz")]) == 2
    assert "--weights needs one weight per residual file: 2 files, 1 weights" in capsys.readouterr().err
    assert (
        main(["ensemble-residuals", str(out), str(other), "--weights", "1", "0", "--out", str(tmp_path / "w.npz")]) == 2
    )
    assert "--weights must be positive numbers, one per residual file, got [1.0, 0.0]" in capsys.readouterr().err
    assert not (tmp_path / "w.npz").exists()
    # Unpacked, each member is a residual again, in the layout --init-from reads.
    assert main(["ensemble-residuals", "--unpack", str(out), "--out", str(tmp_path / "members")]) == 0
    assert "member 1" in capsys.readouterr().out
    for k, source in enumerate((shipped, other)):
        back = ResidualMLP.load(tmp_path / "members" / f"m{k}" / "trot.npz")
        np.testing.assert_array_equal(back.weights[-1], ResidualMLP.load(source).weights[-1])
    assert main(["ensemble-residuals", str(shipped), "--out", str(tmp_path / "one.npz")]) == 2
    assert "needs at least two residual files, got 1" in capsys.readouterr().err


def test_lerobot_discovers_the_distribution():
    # lerobot-train imports distributions named lerobot_policy_* by that exact name.
    import importlib
    import importlib.metadata

    names = {d.metadata["Name"] for d in importlib.metadata.distributions()}
    assert "lerobot_policy_diffuseloco" in names
    importlib.import_module("lerobot_policy_diffuseloco")


def test_train_experts_trains_a_residual_and_resumes(tmp_path, capsys):
    args = ["train-experts", "--skills", "trot", "--steps", "128", "--robots-rl", "4", "--threads", "1",
            "--work-dir", str(tmp_path / "work"), "--residual-dir", str(tmp_path / "out")]  # fmt: skip
    assert main(args) == 0
    assert "trot: 128 env steps" in capsys.readouterr().out
    assert (tmp_path / "out" / "trot.npz").exists() and (tmp_path / "work" / "trot" / "model.zip").exists()
    assert main(args) == 0  # a finished run only exports again
    assert "trot: 128 env steps, 0 s this run" in capsys.readouterr().out
    wider = [*args[:-4], "--work-dir", str(tmp_path / "w2"), "--residual-dir", str(tmp_path / "o2"),
             "--residual-scale", "0.4", "--gamma", "0.99", "--tracking-weight", "2",
             "--contact-weight", "1", "--history", "2", "--sensor-noise-scale", "0", "--privileged-velocity",
             "--velocity-noise", "0.05", "--physics-dt", "0.004"]  # fmt: skip
    assert main(wider) == 0
    meta = ResidualMLP.load(tmp_path / "o2" / "trot.npz").meta
    assert meta["residual_scale"] == 0.4 and meta["gamma"] == 0.99 and meta["tracking_weight"] == 2.0
    assert meta["contact_weight"] == 1.0 and meta["history"] == 2 and meta["sensor_noise_scale"] == 0.0
    assert meta["privileged_velocity"] is True and meta["velocity_noise"] == 0.05 and meta["physics_dt"] == 0.004
    assert main(["train-experts", "--skills", "gallop"]) == 2
    assert "unknown skill 'gallop'; valid skills" in capsys.readouterr().err
    assert main(["train-experts", "--skills", "trot", "--init-from", str(tmp_path / "work")]) == 2
    assert f"--init-from {tmp_path / 'work'}: no trot.npz there" in capsys.readouterr().err
