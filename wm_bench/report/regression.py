"""Driving performance against a prediction metric over the methods' means (spec/protocol.md 6.8).

The release regresses y = P_drive on x = a prediction metric over the method means with
`scipy.stats.linregress` and prints R² and the slope's two-sided p-value; its "95 % CI" band is the
fitted line ± 1.96 x the standard deviation of the fitted values (a constant width, not a
confidence band). Ours draws the confidence band of the fitted mean,
ŷ(x0) ± t(0.975, n - 2) · s · sqrt(1/n + (x0 - x̄)² / Sxx) with s² = SSE / (n - 2), and offers the
release's band as `band="release"`, named as such wherever it is drawn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

BANDS = ("mean", "release")


@dataclass(frozen=True)
class Fit:
    """A least-squares line through n points (x [n], y [n] kept for the band)."""

    slope: float
    intercept: float
    r: float         # Pearson's r
    r2: float
    p: float         # two-sided p-value of slope = 0 (t test, n - 2 degrees of freedom)
    n: int
    x: np.ndarray
    y: np.ndarray

    def predict(self, x0: np.ndarray) -> np.ndarray:
        return self.intercept + self.slope * np.asarray(x0, np.float64)

    def label(self) -> str:
        return f"r = {self.r:.2f}, R² = {self.r2:.2f}, p = {self.p:.2g}, n = {self.n}"


def fit_line(x: np.ndarray, y: np.ndarray) -> Fit | None:
    """The fit of y on x over the points where both are finite; None with fewer than 3 such points
    or no spread in x (no line, or a line with no degree of freedom left for its p-value)."""
    x, y = np.asarray(x, np.float64).ravel(), np.asarray(y, np.float64).ravel()
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 3 or np.all(x == x[0]):
        return None
    res = stats.linregress(x, y)
    r = float(res.rvalue)
    return Fit(float(res.slope), float(res.intercept), r, r * r, float(res.pvalue), int(x.size), x, y)


def band(fit: Fit, x0: np.ndarray, kind: str = "mean", level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) [len(x0)] of the band around the fitted line: ``mean``, the confidence band of
    the fitted mean at `level`; ``release``, fitted ± 1.96 x std of the fitted values (the
    release's constant band; `level` does not apply)."""
    if kind not in BANDS:
        raise ValueError(f"band={kind!r}: expected one of {BANDS}")
    y0 = fit.predict(x0)
    if kind == "release":
        half = np.full_like(y0, 1.96 * float(np.std(fit.predict(fit.x))))
    else:
        n = fit.n
        resid = fit.y - fit.predict(fit.x)
        s = np.sqrt(float(resid @ resid) / (n - 2))
        sxx = float(((fit.x - fit.x.mean()) ** 2).sum())
        t = float(stats.t.ppf(0.5 + level / 2, n - 2))
        half = t * s * np.sqrt(1.0 / n + (np.asarray(x0, np.float64) - fit.x.mean()) ** 2 / sxx)
    return y0 - half, y0 + half


def pearson(x: np.ndarray, y: np.ndarray) -> tuple[float, float, int]:
    """(r, two-sided p, n) of `scipy.stats.pearsonr` over the finite pairs; NaNs below 3 pairs."""
    x, y = np.asarray(x, np.float64).ravel(), np.asarray(y, np.float64).ravel()
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.all(x[ok] == x[ok][0]) or np.all(y[ok] == y[ok][0]):
        return np.nan, np.nan, int(ok.sum())
    res = stats.pearsonr(x[ok], y[ok])
    return float(res.statistic), float(res.pvalue), int(ok.sum())
