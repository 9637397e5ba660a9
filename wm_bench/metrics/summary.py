"""Per-method summaries of episode metrics: mean and a percentile-bootstrap confidence interval.

The release reports plain means over episodes (protocol.md 6.2, 6.7); the interval is ours, so a
difference between two predictors can be read against the episode-to-episode spread. NaN values
(an episode without the metric, e.g. no pair of a dynamic-ADE variant, or `mean_min_ttc` of an
episode without threat) are left out, as the release's nanmean does. Infinite values (e.g.
`efficiency_time` of an ego that never moved) are left out of the mean and the interval too, but
counted apart (``n_inf``, ``n_neginf``), so a mean never silently reads inf and a summary never
holds one: ``n`` counts the finite values used. A ratio of sums over episodes (collisions per km)
is a ``ratios`` entry of `summarize`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from scipy import stats


def _interval(data: tuple[np.ndarray, ...], statistic, n_boot: int, level: float, seed: int) -> tuple[float, float]:
    """(lo, hi): `scipy.stats.bootstrap`'s percentile interval of `statistic` over `n_boot`
    resamples of the episodes (the arrays of `data` resampled together, paired)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        res = stats.bootstrap(data, statistic, paired=True, vectorized=True, n_resamples=n_boot,
                              confidence_level=level, method="percentile", rng=np.random.default_rng(seed))
    lo, hi = res.confidence_interval
    return float(lo), float(hi)


def bootstrap_ci(values: np.ndarray, *, n_boot: int = 2000, level: float = 0.95,
                 seed: int = 0) -> tuple[float, float, float]:
    """(mean, lo, hi) of `values` [E] (NaN dropped): the percentile bootstrap of the mean.

    Deterministic for a seed. No value: three NaNs; one value x, or every value x: (x, x, x).
    Infinite values are not dropped here (the mean is then inf): `summarize` leaves them out and
    counts them.
    """
    x = np.asarray(values, np.float64).ravel()
    x = x[~np.isnan(x)]
    if x.size == 0:
        return np.nan, np.nan, np.nan
    mean = float(x.mean())
    if x.size == 1 or np.all(x == x[0]):
        return mean, mean, mean
    return (mean, *_interval((x,), lambda v, axis: v.mean(axis=axis), n_boot, level, seed))


def paired_difference_ci(a: np.ndarray, b: np.ndarray, *, n_boot: int = 2000, level: float = 0.95,
                         seed: int = 0) -> tuple[float, float, float, int]:
    """(mean of a - b, lo, hi, n) over the episodes where both are finite: the paired bootstrap of
    the mean difference of two methods on their common episodes (a [E], b [E], the same episodes)."""
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired values of different lengths {a.size} and {b.size}: expected the same episodes")
    ok = np.isfinite(a) & np.isfinite(b)
    mean, lo, hi = bootstrap_ci(a[ok] - b[ok], n_boot=n_boot, level=level, seed=seed)
    return mean, lo, hi, int(ok.sum())


def ratio_ci(num: np.ndarray, den: np.ndarray, *, scale: float = 1.0, n_boot: int = 2000, level: float = 0.95,
             seed: int = 0) -> tuple[float, float, float, int]:
    """(ratio, lo, hi, n): scale * sum(num) / sum(den) over the episodes where both are finite (n of
    them), with the percentile bootstrap over episodes (pairs resampled together). NaN where the
    denominator sums to 0 (no exposure), as for no episode; a resample without exposure makes
    the interval NaN."""
    num, den = np.asarray(num, np.float64).ravel(), np.asarray(den, np.float64).ravel()
    ok = np.isfinite(num) & np.isfinite(den)
    num, den = num[ok], den[ok]

    def ratio(n: np.ndarray, d: np.ndarray, axis: int = -1) -> np.ndarray:
        n, d = np.sum(n, axis=axis), np.sum(d, axis=axis)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(d != 0, scale * n / np.where(d != 0, d, 1.0), np.nan)

    if num.size == 0:
        return np.nan, np.nan, np.nan, 0
    value = float(ratio(num, den))
    if num.size == 1 or np.isnan(value):
        return value, value, value, int(num.size)
    if np.all(num == num[0]) and np.all(den == den[0]):
        return value, value, value, int(num.size)
    lo, hi = _interval((num, den), ratio, n_boot, level, seed)
    return value, lo, hi, int(num.size)


def summarize(rows: Sequence[Mapping[str, float]], keys: Sequence[str] | None = None, *,
              ratios: Mapping[str, tuple[str, str, float]] | None = None,
              **bootstrap_kw: float) -> dict[str, dict[str, float]]:
    """``{metric: {"mean", "ci_lo", "ci_hi", "n", "n_inf", "n_neginf"}}`` over episode rows (one
    mapping per episode).

    mean and interval are over the finite values, ``n`` of them; NaN values (and a row without the
    key, or None) are left out; +inf / -inf values are counted in ``n_inf`` / ``n_neginf`` and
    left out of the mean (mean NaN when no value is finite). No inf is ever returned.
    `keys` default to every key of the rows in first-seen order. `ratios` adds
    ``{name: (numerator, denominator, scale)}`` entries: mean = scale * sum / sum over the episodes
    where both are finite (`ratio_ci`; e.g. `wm_bench.metrics.driving.RATE_METRICS`).
    Keyword arguments go to `bootstrap_ci`.
    """
    if keys is None:
        keys = list(dict.fromkeys(k for row in rows for k in row))

    def column(k: str) -> np.ndarray:
        return np.array([np.nan if row.get(k) is None else row[k] for row in rows], np.float64)

    out = {}
    for k in keys:
        v = column(k)
        mean, lo, hi = bootstrap_ci(np.where(np.isinf(v), np.nan, v), **bootstrap_kw)
        out[k] = {"mean": mean, "ci_lo": lo, "ci_hi": hi, "n": int(np.isfinite(v).sum()),
                  "n_inf": int((v == np.inf).sum()), "n_neginf": int((v == -np.inf).sum())}
    for name, (num, den, scale) in (ratios or {}).items():
        value, lo, hi, n = ratio_ci(column(num), column(den), scale=scale, **bootstrap_kw)
        out[name] = {"mean": value, "ci_lo": lo, "ci_hi": hi, "n": n, "n_inf": 0, "n_neginf": 0}
    return out


def _fmt(v: float | None) -> str:
    return "nan" if v is None or np.isnan(v) else f"{v:.4g}"


def _mean_cell(s: Mapping[str, float]) -> str:
    """The mean, and the infinite values it left out: ``3.2 (inf in 2 of 20)``."""
    cell = _fmt(s["mean"])
    n_inf, n_neg = int(s.get("n_inf", 0)), int(s.get("n_neginf", 0))
    total = int(s["n"]) + n_inf + n_neg
    notes = [f"{sign}inf in {c} of {total}" for sign, c in (("", n_inf), ("-", n_neg)) if c]
    return f"{cell} ({', '.join(notes)})" if notes else cell


def markdown_table(summary: Mapping[str, Mapping[str, float]], title: str) -> str:
    """A Markdown section: ``### title`` and one row per metric (mean, CI, n). The mean and the CI
    are over the n finite values; a metric with infinite values says how many, ``3.2 (inf in 2 of
    20)``."""
    lines = [f"### {title}", "", "| metric | mean | CI | n |", "|---|---:|---:|---:|"]
    for k, s in summary.items():
        lines.append(f"| {k} | {_mean_cell(s)} | [{_fmt(s['ci_lo'])}, {_fmt(s['ci_hi'])}] | {int(s['n'])} |")
    return "\n".join(lines) + "\n"
