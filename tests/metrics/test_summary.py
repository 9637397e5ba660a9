"""Bootstrap intervals and per-metric summaries."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wm_bench.metrics.summary import bootstrap_ci, markdown_table, ratio_ci, summarize


def test_bootstrap_deterministic_and_contains_mean() -> None:
    x = np.random.default_rng(3).normal(2.0, 1.0, 40)
    a, b = bootstrap_ci(x, seed=7), bootstrap_ci(x, seed=7)
    assert a == b
    assert bootstrap_ci(x, seed=8) != a
    mean, lo, hi = a
    assert mean == pytest.approx(x.mean())
    assert lo < mean < hi
    # The percentile interval of the mean is about +-1.96 standard errors wide.
    se = x.std(ddof=1) / np.sqrt(x.size)
    assert (hi - lo) / (2 * 1.96 * se) == pytest.approx(1.0, abs=0.15)
    # A lower level is narrower.
    _, lo80, hi80 = bootstrap_ci(x, level=0.8, seed=7)
    assert lo < lo80 < hi80 < hi


def test_bootstrap_shrinks_with_more_samples() -> None:
    rng = np.random.default_rng(0)
    small, large = rng.exponential(1.0, 20), rng.exponential(1.0, 2000)
    def width(x: np.ndarray) -> float:
        _, lo, hi = bootstrap_ci(x)
        return hi - lo

    w_small, w_large = width(small), width(large)
    assert 0 < w_large < w_small / 5  # width ~ 1 / sqrt(n): 10x fewer would be about 10x wider


def test_bootstrap_edge_cases() -> None:
    assert all(np.isnan(v) for v in bootstrap_ci(np.array([])))
    assert all(np.isnan(v) for v in bootstrap_ci(np.array([np.nan, np.nan])))
    assert bootstrap_ci(np.array([2.5])) == (2.5, 2.5, 2.5)
    assert bootstrap_ci(np.array([np.nan, 2.5, np.nan])) == (2.5, 2.5, 2.5)
    assert bootstrap_ci(np.full(10, 4.0)) == (4.0, 4.0, 4.0)
    # NaNs are dropped, not resampled: same as the clean values.
    x = np.arange(10.0)
    assert bootstrap_ci(np.concatenate([x, [np.nan] * 5])) == bootstrap_ci(x)


def test_summarize_and_table() -> None:
    rows = [{"ade": 1.0, "fde": 2.0}, {"ade": 3.0, "fde": np.nan}, {"ade": 2.0, "collision_rate": 0.5}]
    s = summarize(rows, n_boot=500, seed=1)
    assert list(s) == ["ade", "fde", "collision_rate"]
    assert s["ade"]["mean"] == 2.0 and s["ade"]["n"] == 3 and s["ade"]["ci_lo"] < 2.0 < s["ade"]["ci_hi"]
    assert s["fde"] == {"mean": 2.0, "ci_lo": 2.0, "ci_hi": 2.0, "n": 1, "n_inf": 0, "n_neginf": 0}
    assert s["collision_rate"]["n"] == 1
    only = summarize(rows, keys=["fde", "missing"])
    assert list(only) == ["fde", "missing"] and only["missing"]["n"] == 0 and np.isnan(only["missing"]["mean"])
    table = markdown_table(only, "CV, RVO")
    assert table.splitlines()[0] == "### CV, RVO"
    assert "| fde | 2 | [2, 2] | 1 |" in table
    assert "| missing | nan | [nan, nan] | 0 |" in table


def test_infinite_values_are_counted_not_averaged() -> None:
    rows = [{"efficiency_time": v, "x": w} for v, w in
            [(3.0, np.inf), (np.inf, -np.inf), (5.0, np.inf), (np.inf, 1.0), (np.nan, None)]]
    s = summarize(rows, n_boot=500, seed=2)
    e = s["efficiency_time"]
    # Mean and interval over the finite values 3 and 5; the two inf episodes counted apart; NaN dropped.
    assert e["mean"] == 4.0 and e["n"] == 2 and e["n_inf"] == 2 and e["n_neginf"] == 0
    assert 3.0 <= e["ci_lo"] <= 4.0 <= e["ci_hi"] <= 5.0
    assert s["x"] == {"mean": 1.0, "ci_lo": 1.0, "ci_hi": 1.0, "n": 1, "n_inf": 2, "n_neginf": 1}
    json.dumps(s, allow_nan=False)  # no inf (nor NaN here) in the summary
    allinf = summarize([{"t": np.inf}, {"t": np.inf}])["t"]
    assert np.isnan(allinf["mean"]) and allinf["n"] == 0 and allinf["n_inf"] == 2
    table = markdown_table({**s, "t": allinf}, "RVO")
    assert "| efficiency_time | 4 (inf in 2 of 4) | [" in table
    assert "| x | 1 (inf in 2 of 4, -inf in 1 of 4) | [1, 1] | 1 |" in table
    assert "| t | nan (inf in 2 of 2) | [nan, nan] | 0 |" in table
    # A summary without the counts (an older summary.json) still renders.
    assert "| old | 2 | [1, 3] | 5 |" in markdown_table({"old": {"mean": 2.0, "ci_lo": 1.0, "ci_hi": 3.0, "n": 5}}, "t")


def test_ratio_of_sums() -> None:
    # 2 collisions over 2 + 3 + 5 km (distances in m, scale 1000): 0.2 per km, not the mean of the
    # per-episode ratios (0.5 + 0 + 0.2) / 3.
    num, den = np.array([1.0, 0.0, 1.0, np.nan]), np.array([2000.0, 3000.0, 5000.0, 1000.0])
    value, lo, hi, n = ratio_ci(num, den, scale=1000.0, seed=3)
    assert value == pytest.approx(0.2) and n == 3 and 0.0 <= lo <= value <= hi
    assert ratio_ci(np.array([1.0]), np.array([0.0]))[:3] == pytest.approx([np.nan] * 3, nan_ok=True)
    assert ratio_ci(np.array([]), np.array([]))[3] == 0
    rows = [{"c": 1.0, "d": 2000.0}, {"c": 0.0, "d": 3000.0}, {"c": 1.0, "d": 5000.0}]
    s = summarize(rows, ["c"], ratios={"c_per_km": ("c", "d", 1000.0)}, seed=3)
    assert list(s) == ["c", "c_per_km"] and s["c_per_km"]["mean"] == pytest.approx(0.2)
    assert (s["c_per_km"]["ci_lo"], s["c_per_km"]["ci_hi"]) == (lo, hi) and s["c_per_km"]["n"] == 3
