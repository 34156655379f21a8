"""Measures of stress–strain and order-parameter curves, as the figure checks use them.

Each takes averaged branches (`ferrofem.ensemble.Averaged`: ``strain``, ``mean``, ``count``
on a common strain grid, NaN where no member reached a strain) and returns a float, NaN
where the data cannot decide (the check is then a SKIP). Forces in F0, strains as fractions.
"""

from __future__ import annotations

import numpy as np


def mean_slope(loading, a: float, b: float) -> float:
    """Mean slope dF/dε of an averaged loading curve over [a, b] (secant).

    Args:
        loading: the averaged loading branch.
        a: the strain where the secant starts.
        b: the strain where it ends.

    Returns:
        The slope in F0 per unit strain; NaN without data or if the curve does not reach `b`.
    """
    e, F = loading.strain, loading.mean
    ok = np.isfinite(F)
    if not ok.any() or e[ok].max() < b - 1e-12:
        return float("nan")
    return float((np.interp(b, e[ok], F[ok]) - np.interp(a, e[ok], F[ok])) / (b - a))


def plateau_ratio(loading, window=(0.1, 0.5), initial=(0.0, 0.02)) -> float:
    """Mean slope over `window` divided by the initial slope (< 1/3: a plateau).

    Args:
        loading: the averaged loading branch.
        window: (start, end) strains of the plateau's secant; the end is cut to the largest
            strain the curve has.
        initial: (start, end) strains of the initial secant.

    Returns:
        The ratio; NaN without data or if the curve ends below strain 0.3.
    """
    ok = np.isfinite(loading.mean)
    if not ok.any():
        return float("nan")
    b = min(window[1], float(loading.strain[ok].max()))
    if b < 0.3:
        return float("nan")
    return mean_slope(loading, window[0], b) / mean_slope(loading, *initial)


def hysteresis_area(loading, unloading) -> float:
    """∫F dε on loading minus ∫F dε on unloading (averaged curves, common grid).

    NaN (the check is then a SKIP) unless the unloading branch covers every strain the
    loading branch has, with the same members: an unloading still under way would give the
    area of a part only, or (another member complete) loading and unloading means over
    different members.

    Args:
        loading: the averaged loading branch.
        unloading: the averaged unloading branch, on the same grid.

    Returns:
        The area, in F0 (times unit strain).
    """
    ok = np.isfinite(loading.mean) & np.isfinite(unloading.mean)
    loaded = np.isfinite(loading.mean)
    if (ok.sum() < 2 or (loaded & ~np.isfinite(unloading.mean)).any()
            or (loading.count[loaded] != unloading.count[loaded]).any()):
        return float("nan")
    e = loading.strain[ok]
    return float(np.trapz(loading.mean[ok] - unloading.mean[ok], e))


def drawdown(loading) -> float:
    """The loading curve's largest fall below its running maximum (F0): a dip's depth.

    0 for a curve that never decreases; NaN without data.
    """
    F = loading.mean[np.isfinite(loading.mean)]
    if F.size < 2:
        return float("nan")
    return float(np.max(np.maximum.accumulate(F) - F))


def curve_distance(a, b, window=(0.1, 0.5)) -> float:
    """RMS of a − b over the strains in `window` both curves have, relative to b's RMS there.

    Args:
        a: an averaged branch.
        b: the averaged branch it is compared with, on the same grid.
        window: (start, end) strains compared; the default is the plateau's
            (`plateau_ratio`).

    Returns:
        The relative RMS distance; NaN if the curves share fewer than 3 such points.
    """
    ok = (np.isfinite(a.mean) & np.isfinite(b.mean) & (a.strain >= window[0] - 1e-12)
          & (a.strain <= window[1] + 1e-12))
    if ok.sum() < 3:
        return float("nan")
    return float(np.sqrt(np.mean((a.mean[ok] - b.mean[ok]) ** 2) / np.mean(b.mean[ok] ** 2)))


def minimum_at(loading) -> float:
    """The strain of a loading curve's smallest value (NaN without data)."""
    ok = np.isfinite(loading.mean)
    if not ok.any():  # no member computed (yet)
        return float("nan")
    return float(loading.strain[ok][int(np.argmin(loading.mean[ok]))])


def order_drop(loading) -> float:
    """How far an order parameter falls on loading: its start minus its smallest value."""
    v = loading.mean[np.isfinite(loading.mean)]
    if v.size < 2:
        return float("nan")
    return float(v[0] - v.min())
