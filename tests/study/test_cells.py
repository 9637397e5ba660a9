"""The cells a study runs: one per planner, model, regime and profile, where the profile can change
what the planner does."""

from __future__ import annotations

import pytest
import yaml

from wm_bench.conf import CONF_DIR
from wm_bench.study.cells import StudyConfig, cells


def _paper(**over) -> StudyConfig:
    d = yaml.safe_load((CONF_DIR / "study" / "paper.yaml").read_text())
    d.update(store="store", out="out", models=["cv", "lstm"], **over)
    return StudyConfig.from_dict(d)


def test_fixed_prediction_runs_under_one_profile_fixed_planning_under_each() -> None:
    keys = [c.key for c in cells(_paper())]
    assert keys[:2] == ["rvo-cv", "rvo-lstm"]
    despot = [k for k in keys if k.startswith("despot-cv-")]
    assert despot == ["despot-cv-fixed_prediction-paper", "despot-cv-30hz-paper", "despot-cv-30hz-measured",
                      "despot-cv-3hz-paper", "despot-cv-3hz-measured", "despot-cv-1hz-paper", "despot-cv-1hz-measured"]
    assert len(keys) == 2 + 2 * 7
    first = [c.key for c in cells(_paper(profiles=["measured", "paper"]))]
    assert "despot-lstm-fixed_prediction-measured" in first and "despot-lstm-fixed_prediction-paper" not in first


def test_a_regime_may_name_its_profiles() -> None:
    regimes = [{"experiment": "fixed_prediction", "tick_rate": 30, "profiles": ["paper", "measured"]},
               {"experiment": "fixed_planning", "tick_rate": 1, "profiles": ["measured"], "models": ["cv"]}]
    assert [c.key for c in cells(_paper(regimes=regimes, planners=["despot"]))] == [
        "despot-cv-fixed_prediction-paper", "despot-cv-fixed_prediction-measured", "despot-cv-1hz-measured",
        "despot-lstm-fixed_prediction-paper", "despot-lstm-fixed_prediction-measured"]
    for bad in (["wall"], []):
        with pytest.raises(ValueError, match="profiles"):
            _paper(regimes=[{"experiment": "fixed_planning", "tick_rate": 1, "profiles": bad}])
