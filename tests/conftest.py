import os
from pathlib import Path

import pytest

# Headless offscreen rendering and no network, for every test.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")


@pytest.fixture
def shipped_single(tmp_path):
    """``skill``'s shipped PPO residual as one residual file, in ``tmp_path/m0``.

    For the tests that need a single PPO residual (a warm start, an ensemble member)
    whatever the shipped file holds: an ensemble's first member, a distilled student's
    teacher (or the teacher of an ensemble of students).
    """
    from gym_legged.go1.distill import TEACHER_DIR
    from gym_legged.go1.experts import RESIDUAL_DIR
    from gym_legged.go1.residual import ResidualEnsemble, load_residual

    def single(skill: str) -> Path:
        shipped = load_residual(Path(RESIDUAL_DIR) / f"{skill}.npz")
        members = shipped.members if isinstance(shipped, ResidualEnsemble) else [shipped]
        if any("distilled_from" in m.meta for m in members):  # a student, or an ensemble of students
            shipped = load_residual(Path(TEACHER_DIR) / f"{skill}.npz")
        if isinstance(shipped, ResidualEnsemble):
            shipped = shipped.members[0]
        return shipped.save(tmp_path / "m0" / f"{skill}.npz")

    return single
