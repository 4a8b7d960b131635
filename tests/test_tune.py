"""Training the gait experts (CEM over their parameters): a tiny run, resume, loading."""

import json

import numpy as np
import pytest

from gym_legged.go1 import tune
from gym_legged.go1.experts import GAITS, trained_params


def test_tiny_training_run_writes_resumable_params(tmp_path):
    out = tmp_path / "params.json"
    tune.train("trot", out, iterations=1, population=2, elites=1, robots=2)
    first = json.loads(out.read_text())["trot"]
    assert first["search"]["iteration"] == 1 and len(first["search"]["history"]) == 1
    params = first["params"]
    assert set(params) == set(tune.NAMES)
    for name, value in params.items():
        lo, hi = tune.SEARCH_SPACE[name]
        assert lo <= value <= hi
    # More iterations extend the same search instead of starting over.
    tune.train("trot", out, iterations=2, population=2, elites=1, robots=2)
    second = json.loads(out.read_text())["trot"]
    assert second["search"]["iteration"] == 2
    assert second["search"]["history"][0] == first["search"]["history"][0]
    assert second["score"] <= first["score"]
    loaded = trained_params("trot", out)
    assert loaded.period == pytest.approx(second["params"]["period"])
    assert loaded.offsets == GAITS["trot"].offsets  # the clock's pairing is not searched


def test_untrained_skill_falls_back_to_the_gait_defaults(tmp_path):
    assert trained_params("pace", tmp_path / "missing.json") == GAITS["pace"]


def test_scores_rank_a_broken_expert_below_a_working_one():
    good = tune.evaluate("trot", GAITS["trot"], robots=2, seed=0, seconds=2.0, randomization="none")
    broken = tune.evaluate("trot", tune.to_params(GAITS["trot"], np.array(tune.LOW)), robots=2, seed=0,
                           seconds=2.0, randomization="none")  # fmt: skip
    assert good < broken


def test_bad_arguments_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown skill"):
        tune.train("gallop", tmp_path / "p.json")
    with pytest.raises(ValueError, match="elites must be in"):
        tune.train("trot", tmp_path / "p.json", population=2, elites=2)


def test_a_parameters_file_from_another_version_is_refused_by_name(tmp_path):
    """A parameter this version's gait lacks names itself and the command that rewrites the file."""
    out = tmp_path / "params.json"
    out.write_text(json.dumps({"trot": {"params": {"period": 0.4, "hop": 1.0}}}))
    with pytest.raises(ValueError, match=r"\(trot\) records gait parameters \['hop'\] .*--method gait --skills trot"):
        trained_params("trot", out)
    out.write_text(json.dumps({"trot": {"params": {"period": 0.4, "offsets": [0.0, 0.5, 0.5, 0.0]}}}))
    loaded = trained_params("trot", out)
    assert loaded.period == 0.4 and loaded.offsets == (0.0, 0.5, 0.5, 0.0)  # JSON lists come back as tuples
