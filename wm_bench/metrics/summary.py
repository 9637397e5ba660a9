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

from collections.abc import Callable, Mapping, Sequence

import numpy as np

_CHUNK = 1 << 20  # resampled values per block, so that n_boot x E never needs more than 8 MB


def _bootstrap(stat: Callable[[np.ndarray], np.ndarray], size: int, n_boot: int, level: float,
               seed: int) -> tuple[float, float]:
    """(lo, hi): percentile interval of `stat` over `n_boot` resamples of `size` episodes; `stat`
    maps [B, size] indices to [B] values (NaN values of a resample are dropped)."""
    rng = np.random.default_rng(seed)
    per = max(1, _CHUNK // size)
    vals = np.concatenate([stat(rng.integers(0, size, (min(per, n_boot - i), size))) for i in range(0, n_boot, per)])
    vals = vals[~np.isnan(vals)]
    if vals.size == 0:
        return np.nan, np.nan
    lo, hi = np.quantile(vals, [(1.0 - level) / 2, (1.0 + level) / 2])
    return float(lo), float(hi)


def bootstrap_ci(values: np.ndarray, *, n_boot: int = 2000, level: float = 0.95,
                 seed: int = 0) -> tuple[float, float, float]:
    """(mean, lo, hi) of `values` [E] (NaN dropped): the percentile bootstrap of the mean.

    Deterministic for a seed. No value: three NaNs; one value x: (x, x, x). Infinite values are
    not dropped here (the mean is then inf): `summarize` leaves them out and counts them.
    """
    x = np.asarray(values, np.float64).ravel()
    x = x[~np.isnan(x)]
    if x.size == 0:
        return np.nan, np.nan, np.nan
    mean = float(x.mean())
    if x.size == 1:
        return mean, mean, mean
    return (mean, *_bootstrap(lambda idx: x[idx].mean(axis=1), x.size, n_boot, level, seed))


def ratio_ci(num: np.ndarray, den: np.ndarray, *, scale: float = 1.0, n_boot: int = 2000, level: float = 0.95,
             seed: int = 0) -> tuple[float, float, float, int]:
    """(ratio, lo, hi, n): scale * sum(num) / sum(den) over the episodes where both are finite (n of
    them), with the percentile bootstrap over episodes (pairs resampled together). NaN where the
    denominator sums to 0 (no exposure), as for no episode."""
    num, den = np.asarray(num, np.float64).ravel(), np.asarray(den, np.float64).ravel()
    ok = np.isfinite(num) & np.isfinite(den)
    num, den = num[ok], den[ok]

    def ratio(n: np.ndarray, d: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(d != 0, scale * n / np.where(d != 0, d, 1.0), np.nan)

    if num.size == 0:
        return np.nan, np.nan, np.nan, 0
    value = float(ratio(num.sum(), den.sum()))
    if num.size == 1:
        return value, value, value, 1
    lo, hi = _bootstrap(lambda idx: ratio(num[idx].sum(axis=1), den[idx].sum(axis=1)), num.size, n_boot, level,
                        seed)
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
