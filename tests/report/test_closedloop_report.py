"""report.closedloop: P_drive pooled over a declared set of runs, on their common episodes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from wm_bench.report.closedloop import compare, main


def _run(root: Path, planner: str, model: str, episodes: dict[str, dict]) -> Path:
    (root / "episodes").mkdir(parents=True)
    (root / "summary.json").write_text(json.dumps({"planner": planner, "model": model}))
    for eid, m in episodes.items():
        (root / "episodes" / eid).mkdir()
        (root / "episodes" / eid / "meta.json").write_text(json.dumps({"episode_id": eid, "failed": False,
                                                                         "metrics": m}))
    return root


def test_p_drive_is_normalised_over_all_runs(tmp_path: Path) -> None:
    a = _run(tmp_path / "a", "rvo", "cv", {"e1": {"near_miss_rate": 0.0, "avg_speed": 6.0, "mean_jerk": 1.0},
                                           "e2": {"near_miss_rate": 0.2, "avg_speed": 2.0, "mean_jerk": 3.0},
                                           "only_a": {"near_miss_rate": 9.0, "avg_speed": 0.0, "mean_jerk": 99.0}})
    b = _run(tmp_path / "b", "rvo", "lstm", {"e1": {"near_miss_rate": 0.4, "avg_speed": 4.0, "mean_jerk": 2.0},
                                             "e2": {"near_miss_rate": 0.0, "avg_speed": 6.0, "mean_jerk": 1.0}})
    res = compare([a, b])
    assert res["episodes"] == 2  # only_a is not common to both runs
    assert res["bounds"]["near_miss_rate"] == (0.0, 0.4) and res["bounds"]["avg_speed"] == (2.0, 6.0)
    # e1 of a: safety 1, efficiency 1, comfort 1 -> 1; e2 of a: 1 - 0.5, 0, 0 -> 1/6 (up to the 1e-6 of the release)
    assert res["metrics"]["rvo/cv"]["p_drive"]["mean"] == pytest.approx((1.0 + 0.5 / 3) / 2, abs=1e-5)
    # e1 of b: 0, 0.5, 0.5 -> 1/3; e2 of b: 1
    assert res["metrics"]["rvo/lstm"]["p_drive"]["mean"] == pytest.approx((1 / 3 + 1.0) / 2, abs=1e-5)
    assert main([str(a), str(b), "--out", str(tmp_path / "out")]) == 0
    assert "rvo/lstm" in (tmp_path / "out" / "comparison.md").read_text()


def test_runs_without_common_episodes_are_refused(tmp_path: Path) -> None:
    a = _run(tmp_path / "a", "rvo", "cv", {"e1": {"near_miss_rate": 0.0, "avg_speed": 6.0, "mean_jerk": 1.0}})
    b = _run(tmp_path / "b", "rvo", "ca", {"e2": {"near_miss_rate": 0.0, "avg_speed": 6.0, "mean_jerk": 1.0}})
    with pytest.raises(ValueError, match="share no episode"):
        compare([a, b])
