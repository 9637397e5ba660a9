"""The study report's statistics against values worked out by hand, its Table 3 factors and P_drive
on a hand-made set of runs, and its refusals of inputs that do not form a study."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from wm_bench.errors import DataError
from wm_bench.metrics.summary import bootstrap_ci, paired_difference_ci
from wm_bench.report.regression import band, fit_line, pearson
from wm_bench.report.study import write_report
from wm_bench.report.study_inputs import load_inputs
from wm_bench.report.study_tables import compute

from tests.report._study import EPISODES, write_eval, write_run, write_study

# A small fixed table: x = 1..4, y = 2, 3, 5, 6. By hand: x̄ = 2.5, ȳ = 4, Sxx = 5, Sxy = 7, Syy = 10,
# slope 7/5, intercept 4 - 1.4 * 2.5 = 0.5, fitted 1.9, 3.3, 4.7, 6.1, SSE = 0.2, s² = SSE / 2 = 0.1,
# r = 7 / sqrt(50), R² = 0.98, t = 1.4 / sqrt(0.1 / 5) = sqrt(98); with 2 degrees of freedom the t CDF is
# 1/2 + t / (2 sqrt(t² + 2)), so p = 1 - sqrt(98) / 10, and the 97.5 % quantile is 0.95 sqrt(2 / 0.0975).
X, Y = np.array([1.0, 2.0, 3.0, 4.0]), np.array([2.0, 3.0, 5.0, 6.0])


def test_fit_matches_the_hand_computation() -> None:
    f = fit_line(X, Y)
    assert f.slope == pytest.approx(1.4) and f.intercept == pytest.approx(0.5)
    assert f.r == pytest.approx(7 / math.sqrt(50)) and f.r2 == pytest.approx(0.98)
    assert f.p == pytest.approx(1 - math.sqrt(98) / 10)
    r, p, n = pearson(X, Y)
    assert (r, n) == (pytest.approx(7 / math.sqrt(50)), 4) and p == pytest.approx(1 - math.sqrt(98) / 10)
    assert fit_line(X[:2], Y[:2]) is None and fit_line(np.ones(4), Y) is None
    assert fit_line(np.array([1.0, np.nan, 3.0, 4.0, 5.0]), np.array([1.0, 2.0, np.nan, 4.0, 5.0])).n == 3


def test_bands_match_the_hand_computation() -> None:
    f = fit_line(X, Y)
    t975 = 0.95 * math.sqrt(2 / 0.0975)
    s = math.sqrt(0.1)
    lo, hi = band(f, np.array([2.5, 4.0]))
    # At x̄ the half width is t s sqrt(1/n); at x = 4, t s sqrt(1/4 + 1.5² / 5).
    assert hi - f.predict(np.array([2.5, 4.0])) == pytest.approx([t975 * s * 0.5, t975 * s * math.sqrt(0.7)])
    assert np.allclose(hi + lo, 2 * f.predict(np.array([2.5, 4.0])))
    # The release's band: fitted ± 1.96 x std of the fitted values (deviations ±2.1, ±0.7: variance 2.45).
    rlo, rhi = band(f, np.array([1.0, 4.0]), "release")
    assert rhi - rlo == pytest.approx([2 * 1.96 * math.sqrt(2.45)] * 2)
    with pytest.raises(ValueError):
        band(f, X, "wide")


def test_bootstrap_intervals_match_the_hand_computation() -> None:
    # Resampling [0, 1] gives means 0, 0.5, 1 with probabilities 1/4, 1/2, 1/4: the 2.5 / 97.5 percentiles are 0 and 1.
    assert bootstrap_ci(np.array([0.0, 1.0])) == (0.5, 0.0, 1.0)
    assert bootstrap_ci(np.full(5, 3.0)) == (3.0, 3.0, 3.0)
    # Paired: a constant difference has no spread whatever the values.
    a = np.array([1.0, 5.0, 2.0, 8.0, np.nan])
    assert paired_difference_ci(a + 2.0, a) == (2.0, 2.0, 2.0, 4)
    # A large sample: about mean ± 1.96 sd / sqrt(n) (sd of 0..99 is sqrt((100² - 1) / 12) = 28.866).
    x = np.arange(100.0)
    m, lo, hi = bootstrap_ci(x, n_boot=4000)
    half = 1.96 * math.sqrt((100 ** 2 - 1) / 12) / 10
    assert m == 49.5 and (hi - lo) / 2 == pytest.approx(half, rel=0.1) and lo < m < hi


def test_table3_factors_and_p_drive_on_three_hand_made_runs(tmp_path) -> None:
    data = compute(load_inputs(write_study(tmp_path)))
    p = {r.model: data["per_run"][lab]["p_drive"].mean for lab, r in data["runs"].items()}
    assert p == {"cv": pytest.approx(1.0, abs=1e-5), "ca": pytest.approx(0.5, abs=1e-5),
                 "lstm": pytest.approx(0.0, abs=1e-5)}
    rows = {r["factor"]: r for r in data["table3"][("rvo", "own")]}
    # y = 1, 0.5, 0. static ADE 1, 2, 3: r = -1; minADE 1, 3, 2: Sxy = -0.5, Sxx = 2, Syy = 0.5, r = -0.5.
    mm = rows["multi-modality"]
    assert (mm["r_base"], mm["r_with"], mm["impact"]) == (pytest.approx(-1.0), pytest.approx(-0.5),
                                                          pytest.approx(-0.5, abs=1e-5))
    assert rows["dynamics gap"]["r_with"] == pytest.approx(-1.0) and rows["dynamics gap"]["impact"] == \
        pytest.approx(0.0, abs=1e-5)  # dynamic ADE 2, 2.5, 3
    assert rows["occlusion"]["r_with"] == pytest.approx(0.5, abs=1e-5)  # obs20 3, 1, 2: Sxy = 0.5
    # closest 1, 2, 4: x̄ = 7/3, Sxy = -1.5, Sxx = 42/9: r = -1.5 / sqrt(42/9 * 0.5)
    asym = rows["prediction asymmetry (3 nearest)"]
    assert asym["r_with"] == pytest.approx(-1.5 / math.sqrt(42 / 9 * 0.5), abs=1e-5)
    assert asym["impact"] == pytest.approx(1.5 / math.sqrt(42 / 9 * 0.5) - 1.0, abs=1e-5)


def test_p_drive_is_normalised_over_the_declared_set(tmp_path) -> None:
    store = tmp_path / "store"
    store.mkdir()
    two = [write_run(tmp_path / "runs", m, store) for m in ("cv", "ca")] + \
        [write_eval(tmp_path, m, store) for m in ("cv", "ca")]
    data2 = compute(load_inputs(two))
    p2 = {r.model: data2["per_run"][lab]["p_drive"].mean for lab, r in data2["runs"].items()}
    # Over {cv, ca} alone the bounds are near-miss [0, 0.5], speed [3, 6], jerk [0, 5]: ca scores 0, cv 1.
    assert p2 == {"cv": pytest.approx(1.0, abs=1e-5), "ca": pytest.approx(0.0, abs=1e-5)}
    three = two + [write_run(tmp_path / "runs", "lstm", store), write_eval(tmp_path, "lstm", store)]
    data = compute(load_inputs(three))
    assert {r.model: data["per_run"][lab]["p_drive"].mean for lab, r in data["runs"].items()}["ca"] == \
        pytest.approx(0.5, abs=1e-5)


def test_a_failed_episode_scores_the_worst_bound(tmp_path) -> None:
    paths = write_study(tmp_path)
    write_run(tmp_path / "runs", "cv", tmp_path / "store", failed=(EPISODES[1],))
    data = compute(load_inputs(paths))
    lab = next(lab for lab, r in data["runs"].items() if r.model == "cv")
    assert data["failures"][lab]["failed"] == 1
    assert data["scores"][lab]["p_drive"].tolist() == [pytest.approx(1.0, abs=1e-5), pytest.approx(0.0, abs=1e-5)]


def test_a_time_budget_on_the_virtual_clock_keeps_its_profiles_apart(tmp_path) -> None:
    """Under a time budget the profile sets how many calls a step buys: paper and measured are two
    regimes, each regressed over its own predictors. A calls budget is one regime whatever the profile."""
    store = tmp_path / "store"
    paths = [write_eval(tmp_path, m, store) for m in ("cv", "ca", "lstm")]
    for m in ("cv", "ca", "lstm"):
        for prof in ("paper", "measured"):
            paths.append(write_run(tmp_path / "runs", m, store, planner="despot", profile=prof, tick_rate=1,
                                   budget={"kind": "time", "tick_rate": 1, "clock": "virtual"}))
        paths.append(write_run(tmp_path / "runs", m, store, planner="despot", profile="paper",
                               budget={"kind": "calls", "calls": 100, "clock": "virtual"}))
    data = compute(load_inputs(paths))
    assert sorted(data["groups"]) == [("despot", "1 Hz, measured"), ("despot", "1 Hz, paper"),
                                      ("despot", "fixed prediction")]
    assert all(len(labs) == 3 for labs in data["groups"].values())
    assert "despot/cv [1 Hz, measured]" in data["labels"] and "despot/cv [fixed prediction]" in data["labels"]
    assert set(data["table4"]["columns"]) == set(data["groups"])
    assert [c[1] for c in data["table4"]["columns"]] == ["1 Hz, measured", "1 Hz, paper", "fixed prediction"]


def test_inputs_that_are_not_one_study_fail_naming_the_run(tmp_path) -> None:
    store = tmp_path / "store"
    store.mkdir()
    cv, ca = write_run(tmp_path / "a", "cv", store), write_run(tmp_path / "a", "ca", store, episodes=EPISODES[:1])
    ev = [write_eval(tmp_path, m, store) for m in ("cv", "ca")]
    with pytest.raises(DataError, match="other scenarios") as err:
        load_inputs([cv, ca, *ev])
    assert str(ca) in str(err.value)
    with pytest.raises(DataError, match="no static evaluation") as err:
        load_inputs([cv])
    assert str(cv) in str(err.value) and "model=cv" in str(err.value)
    other = write_run(tmp_path / "b", "ca", store, store_sha="cd" * 32)
    with pytest.raises(DataError, match="another store"):
        load_inputs([cv, other, *ev])
    with pytest.raises(DataError, match="no such file"):
        load_inputs([tmp_path / "nowhere"])
    with pytest.raises(DataError, match="reports"):
        write_report(write_study(tmp_path / "s"), tmp_path / "out", metrics=("ade_sideways",))


def test_report_writes_markdown_html_and_json(tmp_path) -> None:
    written = write_report(write_study(tmp_path), tmp_path / "out")
    md = written["markdown"].read_text()
    assert "Table 3" in md and "Table 4" in md and "fig3_static.png" in md and "ade_obs20_closest_predlen30" in md
    assert (tmp_path / "out" / "fig3_static.png").stat().st_size > 1000
    page = written["html"].read_text()
    assert page.count("data:image/png;base64,") >= 3 and "<table>" in page
    record = json.loads(written["json"].read_text())
    assert record["table3"]["rvo / own"][0]["factor"] == "multi-modality"
