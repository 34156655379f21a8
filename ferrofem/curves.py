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


#: The plateau's extent (`plateau_extent`): windows of PLATEAU_WINDOW strain over the
#: loading branch up to PLATEAU_END, compared with the mean slope over LATE_GEL, where the
#: superelastic features are over and the gel stretches as an ordinary solid. On the full
#: sample a window of 5 % resolves free's plateau (from 10–20 % to 45 % on the four seeds at
#: zero field) without being dominated by single snaps (benchmarks/RESULTS.md, "The
#: plateau's extent").
PLATEAU_WINDOW = 0.05
PLATEAU_END = 1.0
LATE_GEL = (1.0, 1.5)


def plateau_extent(loading) -> tuple[float, float, float]:
    """(width, first, last): where the loading curve is softer than the late gel.

    The branch is cut into windows of `PLATEAU_WINDOW` strain from 0 to `PLATEAU_END`; a
    window is soft when its secant slope is below the mean slope over `LATE_GEL`. The
    plateau is the run of soft windows with the most of them, a single stiffer window
    inside it bridged (a snap-back within the plateau), so that a soft window far beyond
    it (a late snap) does not stretch it. width: the total strain of its soft windows;
    first, last: where it starts and ends (NaN with no soft window, the width then 0). All
    three NaN where the branch does not reach the end of `LATE_GEL` (the late slope is
    unknown).
    """
    nan = float("nan")
    late = mean_slope(loading, *LATE_GEL)
    if not np.isfinite(late):
        return nan, nan, nan
    ok = np.isfinite(loading.mean)
    e, F = loading.strain[ok], loading.mean[ok]
    starts = np.arange(0.0, PLATEAU_END - PLATEAU_WINDOW + 1e-9, PLATEAU_WINDOW)
    slopes = (np.interp(starts + PLATEAU_WINDOW, e, F) - np.interp(starts, e, F)) \
        / PLATEAU_WINDOW
    soft = np.flatnonzero(slopes < late - 1e-9 * abs(late))  # (a straight line has none)
    if soft.size == 0:
        return 0.0, nan, nan
    runs = np.split(soft, np.flatnonzero(np.diff(soft) > 2) + 1)  # gaps of one bridged
    run = max(runs, key=len)  # (the first of the longest)
    return (float(run.size * PLATEAU_WINDOW), float(starts[run[0]]),
            float(starts[run[-1]] + PLATEAU_WINDOW))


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
    ok = _closed_loop(loading, unloading)
    if ok is None:
        return float("nan")
    return float(np.trapz(loading.mean[ok] - unloading.mean[ok], loading.strain[ok]))


def _closed_loop(loading, unloading):
    """The strains of a complete loop (a mask), or None.

    Complete: the unloading branch covers every strain the loading branch has, with the same
    members, on at least two strains.
    """
    ok = np.isfinite(loading.mean) & np.isfinite(unloading.mean)
    loaded = np.isfinite(loading.mean)
    if (ok.sum() < 2 or (loaded & ~np.isfinite(unloading.mean)).any()
            or (loading.count[loaded] != unloading.count[loaded]).any()):
        return None
    return ok


def loop_gap(loading, unloading) -> float:
    """The mean |loading − unloading| of an order parameter over the loop's strains.

    An order parameter's loop has no sign to integrate (it may cross itself), so its
    hysteresis is the mean distance between the branches. NaN under the same conditions as
    `hysteresis_area`: the unloading branch covering every strain loaded, same members.
    """
    ok = _closed_loop(loading, unloading)
    if ok is None:
        return float("nan")
    return float(np.mean(np.abs(loading.mean[ok] - unloading.mean[ok])))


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


def loading_work(loading) -> float:
    """∫F dε over the loading branch (F0 times unit strain); NaN without two points."""
    ok = np.isfinite(loading.mean)
    if ok.sum() < 2:
        return float("nan")
    return float(np.trapz(loading.mean[ok], loading.strain[ok]))


def relative_hysteresis(loading, unloading) -> float:
    """The loop's area relative to the loading work: `hysteresis_area` / `loading_work`.

    The same measure for every system, so that "considerable hysteresis" is one rule
    (`CONSIDERABLE_HYSTERESIS`), not an absolute area that scales with the forces.
    """
    work = loading_work(loading)
    return hysteresis_area(loading, unloading) / work if work != 0 else float("nan")


def window(loading, a: float, b: float):
    """The loading branch restricted to strains in [a, b] (for `drawdown` over a window)."""
    from types import SimpleNamespace

    m = (loading.strain >= a - 1e-12) & (loading.strain <= b + 1e-12)
    return SimpleNamespace(strain=loading.strain[m], mean=loading.mean[m])


# ------------------------------------------------------------------ margins
#: A loop is "considerable" above this fraction of the loading work. On the paper's full
#: sample the free system's four seeds have 4.0–5.9 %, every seed of cov⇉, cov⇆ and unmag
#: 0.01–0.6 % (benchmarks/RESULTS.md, "Seed spread of the figure measures").
CONSIDERABLE_HYSTERESIS = 0.01

#: The relative uncertainty given to a measure of a single member (one seed): about twice
#: the seeds' relative standard deviation of the slopes on the paper's full sample
#: (1.4–8.5 % for the initial and plateau slopes of cov⇉, cov⇆, unmag, 5–17 % beyond;
#: benchmarks/RESULTS.md, "Seed spread of the figure measures").
ONE_SEED_TOLERANCE = 0.15


class Estimate:
    """A measure over the members of an ensemble: its mean, an error margin and n.

    The margin is the 95 % confidence interval of the mean over n ≥ 2 members (Student's t
    times the standard error: two seeds that happen to agree do not decide what one cannot),
    or, for one member, `ONE_SEED_TOLERANCE` times its magnitude (a stated tolerance). NaN
    values (members that did not reach the strains) do not count; none left gives NaN.
    """

    def __init__(self, values, tolerance: float = ONE_SEED_TOLERANCE):
        v = np.asarray([x for x in np.atleast_1d(values) if np.isfinite(x)], dtype=float)
        self.n = int(v.size)
        self.lower = None  # set by `onset_estimate`: the value lies beyond this bound
        if self.n == 0:
            self.value = self.error = float("nan")
        elif self.n == 1:
            self.value, self.error = float(v[0]), tolerance * abs(float(v[0]))
        else:  # the 95 % interval of the mean: Student's t (12.7, 4.3, 3.2, 2.8 at n = 2…5)
            from scipy.stats import t

            self.value = float(v.mean())
            self.error = float(t.ppf(0.975, self.n - 1)) * float(v.std(ddof=1)) / np.sqrt(self.n)

    def __format__(self, spec: str) -> str:
        spec = spec or ".4g"
        return f"{self.value:{spec}} ± {self.error:.2g}"

    def __repr__(self) -> str:
        return f"Estimate({self.value!r} ± {self.error!r}, n={self.n})"


def _interval(x) -> tuple[float, float]:
    if isinstance(x, Estimate):
        if x.lower is not None:  # an onset beyond the strains reached
            return x.lower, float("inf")
        return x.value - x.error, x.value + x.error
    return float(x), float(x)


def below(x, limit) -> bool | None:
    """Whether `x` < `limit` beyond the margins: True, False, or None (within them, or NaN).

    Either may be an `Estimate` or a number (exact).
    """
    xlo, xhi = _interval(x)
    llo, lhi = _interval(limit)
    if any(np.isnan(v) for v in (xlo, xhi, llo, lhi)):
        return None
    if xhi < llo:
        return True
    if xlo >= lhi:
        return False
    return None


def above(x, limit) -> bool | None:
    """Whether `x` > `limit` beyond the margins (see `below`)."""
    return below(limit, x)


def within(values: dict, tolerance: float) -> tuple[bool | None, str]:
    """Whether estimates agree: each within `tolerance` (relative) of their common mean.

    True if every |x/x̄ − 1| plus its relative margin stays below `tolerance`, False if one
    exceeds it by more than its margin, None otherwise (or with NaN). Also the detail.
    """
    vals = {k: v for k, v in values.items() if np.isfinite(v.value)}
    if len(vals) < 2 or len(vals) < len(values):
        missing = sorted(set(values) - set(vals))
        return None, "not computed: " + ", ".join(map(str, missing)) if missing else "one only"
    mean = float(np.mean([v.value for v in vals.values()]))
    if mean == 0:
        return None, "the mean is 0"
    dev = {k: abs(v.value / mean - 1.0) for k, v in vals.items()}
    err = {k: v.error / abs(mean) for k, v in vals.items()}
    detail = ", ".join(f"{k} {v:.4g}" for k, v in vals.items()) + \
        f"; largest deviation {max(dev.values()):.1%} from the mean {mean:.4g}"
    if all(dev[k] + err[k] < tolerance for k in vals):
        return True, detail
    if any(dev[k] - err[k] > tolerance for k in vals):
        return False, detail
    return None, detail + " (within the margins)"


def inside(x, lo: float, hi: float) -> bool | None:
    """Whether estimate `x` lies in [lo, hi] with its margin (True), outside it (False).

    None where the margin straddles a bound, or with NaN.
    """
    a, b = _interval(x)
    if np.isnan(a) or np.isnan(b):
        return None
    if lo <= a and b <= hi:
        return True
    if b < lo or a > hi:
        return False
    return None


def onset(loading, drop: float = 0.05) -> float:
    """The first strain where an order parameter has fallen `drop` below its start.

    NaN without data; +inf if it never falls that far on the strains the branch has (the
    onset lies beyond them: see `onset_estimate`).
    """
    ok = np.isfinite(loading.mean)
    if not ok.any():
        return float("nan")
    v, e = loading.mean[ok], loading.strain[ok]
    below_start = v < v[0] - drop
    return float(e[np.argmax(below_start)]) if below_start.any() else float("inf")


def onset_estimate(onsets, top: float) -> Estimate:
    """An `Estimate` of onsets (`onset`) where some may lie beyond the strains reached.

    A member that did not decline up to `top` counts as declining beyond it: if one did,
    the estimate is the interval (top, +inf) — value +inf, so that `above` a bound below
    `top` is True and `inside` a band ending at or below `top` is False.
    """
    onsets = [x for x in onsets if not np.isnan(x)]
    if any(np.isinf(x) for x in onsets):
        e = Estimate([])
        e.n, e.value, e.error = len(onsets), float("inf"), float("inf")
        e.lower = top + 1e-9  # (strictly beyond: not within a band that ends at top)
        return e
    return Estimate(onsets)


def recovery(loading) -> float:
    """How far an order parameter rises again after its minimum: its last value minus it."""
    v = loading.mean[np.isfinite(loading.mean)]
    if v.size < 2:
        return float("nan")
    return float(v[-1] - v.min())


def quotient(a: Estimate, b: Estimate) -> Estimate:
    """The ratio a / b, the relative margins added in quadrature (NaN if either is NaN)."""
    q = Estimate([])
    if a.n and b.n and b.value != 0:
        q.value, q.n = a.value / b.value, min(a.n, b.n)
        q.error = abs(q.value) * float(np.hypot(a.error / a.value if a.value else 0.0,
                                                b.error / b.value))
    return q
