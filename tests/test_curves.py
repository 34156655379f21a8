"""The curve measures of the figure checks, on curves whose answers are known exactly."""

import numpy as np
import pytest

from ferrofem import curves
from ferrofem.ensemble import Averaged


def branch(strain, values, count=1):
    strain = np.asarray(strain, dtype=float)
    values = np.asarray(values, dtype=float)
    n = np.where(np.isfinite(values), count, 0)
    return Averaged(strain, values, np.zeros_like(values), n)


GRID = np.linspace(0.0, 0.6, 31)  # 2 % steps


def piecewise(e, knots, slopes):
    """A continuous piecewise-linear curve through 0 with `slopes` between `knots`."""
    F = np.zeros_like(e)
    for (a, b), k in zip(zip(knots[:-1], knots[1:], strict=True), slopes, strict=True):
        F += k * (np.clip(e, a, b) - a)
    return F


def test_mean_slope_is_the_secant_and_nan_beyond_the_data():
    F = 3.0 * GRID + 2.0 * GRID**2  # secant over [a, b]: 3 + 2 (a + b)
    lo = branch(GRID, F)
    assert curves.mean_slope(lo, 0.1, 0.3) == pytest.approx(3.0 + 2.0 * 0.4, rel=1e-12)
    assert np.isnan(curves.mean_slope(lo, 0.1, 0.7))  # the curve ends at 0.6


def test_plateau_ratio_of_a_curve_with_a_plateau_and_without():
    # slope 100 up to 2 %, 10 between 2 and 60 %: the plateau is a tenth of the start
    lo = branch(GRID, piecewise(GRID, [0.0, 0.02, 0.6], [100.0, 10.0]))
    assert curves.plateau_ratio(lo) == pytest.approx(0.1, rel=1e-12)
    straight = branch(GRID, 50.0 * GRID)
    assert curves.plateau_ratio(straight) == pytest.approx(1.0, rel=1e-12)
    short = branch(GRID, np.where(GRID <= 0.2, 50.0 * GRID, np.nan))
    assert np.isnan(curves.plateau_ratio(short))  # below 30 % the window says nothing


def test_plateau_extent_is_where_the_curve_is_softer_than_the_late_gel():
    e = np.linspace(0.0, 1.5, 151)
    # steep to 10 %, flat to 40 %, then steeper than the late slope (100 from 100 % on)
    F = piecewise(e, [0.0, 0.1, 0.4, 0.6, 1.0, 1.5], [1000.0, 0.0, 400.0, 150.0, 100.0])
    assert curves.plateau_extent(branch(e, F)) == pytest.approx((0.3, 0.1, 0.4), abs=1e-12)
    # a stiffer window inside the plateau (a snap-back at 25–30 %) is bridged; a soft
    # window alone at 80–85 %, beyond a gap of several, is not part of it
    G = F + 2000.0 * np.clip(e - 0.25, 0.0, 0.05) - 1000.0 * np.clip(e - 0.8, 0.0, 0.05)
    assert curves.plateau_extent(branch(e, G)) == pytest.approx((0.25, 0.1, 0.4), abs=1e-12)
    # two stiffer windows in a row split it: the longer part is the plateau
    H = F + 2000.0 * np.clip(e - 0.15, 0.0, 0.1)
    assert curves.plateau_extent(branch(e, H)) == pytest.approx((0.15, 0.25, 0.4), abs=1e-12)
    # a curve never softer than its end: no plateau; one that stops at 120 %: unknown
    assert curves.plateau_extent(branch(e, 100.0 * e))[0] == 0.0
    assert np.isnan(curves.plateau_extent(branch(e, np.where(e <= 1.2, F, np.nan)))).all()


def test_hysteresis_area_between_two_branches_and_nan_when_incomplete():
    lo = branch(GRID, 10.0 * GRID + 1.0)
    un = branch(GRID, 10.0 * GRID)  # one F0 lower everywhere: the area is 1 × 0.6
    assert curves.hysteresis_area(lo, un) == pytest.approx(0.6, rel=1e-12)
    partial = branch(GRID, np.where(GRID >= 0.3, 10.0 * GRID, np.nan))
    assert np.isnan(curves.hysteresis_area(lo, partial))  # unloading still under way
    other = branch(GRID, 10.0 * GRID, count=2)
    assert np.isnan(curves.hysteresis_area(lo, other))  # other members than loading's


def test_loop_gap_is_the_mean_distance_between_the_branches_and_nan_when_incomplete():
    lo = branch(GRID, 0.9 - GRID)
    crossing = branch(GRID, 0.9 - GRID + np.where(GRID < 0.3, 0.02, -0.04))
    # a loop that crosses itself: the distances add, they do not cancel as an area would
    expected = np.mean(np.where(GRID < 0.3, 0.02, 0.04))
    assert curves.loop_gap(lo, crossing) == pytest.approx(expected, rel=1e-12)
    assert curves.loop_gap(lo, lo) == 0.0
    partial = branch(GRID, np.where(GRID >= 0.3, 0.9 - GRID, np.nan))
    assert np.isnan(curves.loop_gap(lo, partial))
    assert np.isnan(curves.loop_gap(lo, branch(GRID, 0.9 - GRID, count=2)))


def test_drawdown_is_the_deepest_fall_below_the_running_maximum():
    F = np.concatenate([np.linspace(0, 20, 6), np.linspace(20, 13, 8), np.linspace(13, 25, 17)])
    lo = branch(GRID, F)
    assert curves.drawdown(lo) == pytest.approx(7.0, rel=1e-12)
    assert curves.drawdown(branch(GRID, 5.0 * GRID)) == 0.0
    assert np.isnan(curves.drawdown(branch(GRID, np.full_like(GRID, np.nan))))


def test_curve_distance_is_the_relative_rms_over_the_window():
    b = branch(GRID, 10.0 + GRID)
    a = branch(GRID, 1.1 * (10.0 + GRID))
    assert curves.curve_distance(a, b) == pytest.approx(0.1, rel=1e-12)
    # outside the window the curves may differ at will
    c = branch(GRID, np.where(GRID > 0.5 + 1e-9, 99.0, 10.0 + GRID))
    assert curves.curve_distance(c, b) == 0.0
    few = branch(GRID, np.where(GRID < 0.13, 10.0, np.nan))
    assert np.isnan(curves.curve_distance(few, b))  # two shared points only


def test_minimum_at_and_order_drop():
    S = 0.8 - 0.5 * np.sin(np.pi * GRID / 0.72)  # minimum 0.3 at 36 %
    lo = branch(GRID, S)
    assert curves.minimum_at(lo) == pytest.approx(0.36, abs=1e-12)
    assert curves.order_drop(lo) == pytest.approx(0.5, rel=1e-12)
    assert np.isnan(curves.minimum_at(branch(GRID, np.full_like(GRID, np.nan))))
    assert np.isnan(curves.order_drop(branch(GRID[:1], [0.5])))


def test_estimates_decide_only_beyond_their_margins():
    """Mean ± its 95 % interval (Student's t) over seeds; one seed: ± 15 % of its value.

    below/above/inside give True or False only when the margin clears the bound, None
    within it or with NaN; within() judges agreement of several estimates the same way.
    """
    from ferrofem.curves import Estimate, above, below, inside, quotient, within

    e = Estimate([1.0, 1.2, 0.8, 1.0])
    assert e.n == 4 and e.value == pytest.approx(1.0)
    # the 95 % interval of the mean of 4: t(0.975, 3) = 3.182 standard errors
    assert e.error == pytest.approx(3.1824463 * np.std([1.0, 1.2, 0.8, 1.0], ddof=1) / 2)
    one = Estimate([2.0])
    assert one.error == pytest.approx(0.3)
    assert np.isnan(Estimate([np.nan]).value)
    assert below(e, 1.5) is True and below(e, 0.5) is False and below(e, 1.1) is None
    assert above(e, 0.5) is True and above(e, 1.5) is False
    assert below(Estimate([]), 1.0) is None
    assert inside(e, 0.5, 1.5) is True and inside(e, 2.0, 3.0) is False
    assert inside(e, 0.9, 1.5) is None
    assert within({"a": Estimate([1.0]), "b": Estimate([1.05])}, 0.25)[0] is True
    assert within({"a": Estimate([1.0]), "b": Estimate([3.0])}, 0.25)[0] is False
    assert within({"a": Estimate([1.0]), "b": Estimate([1.4])}, 0.25)[0] is None
    q = quotient(Estimate([2.0, 2.0]), Estimate([4.0, 4.0]))
    assert q.value == pytest.approx(0.5) and q.error == pytest.approx(0.0)


def test_onset_and_recovery_of_an_order_parameter():
    from ferrofem.curves import onset, recovery

    e = np.linspace(0.0, 1.0, 101)
    S = np.where(e < 0.4, 1.0, 1.0 - (e - 0.4))
    assert onset(branch(e, S), 0.05) == pytest.approx(0.46)
    assert onset(branch(e, np.ones(101)), 0.05) == np.inf  # beyond the strains it has
    assert np.isnan(onset(branch(e, np.full(101, np.nan)), 0.05))
    dip = np.where(e < 0.5, 1 - e, 0.5 + 0.2 * (e - 0.5))
    assert recovery(branch(e, dip)) == pytest.approx(0.1)
