# %% [markdown]
# # Fig. 7 — free system, field parallel to the chains (B_x = 0, 1, 2, 3 B0)
#
# The paper: a parallel field does not impede the detachment mechanism (the moments stay
# along the chains), but it "gradually deactivates the flipping mechanism": the plateau is
# flattened, "the dip at ΔL/L0 ≈ 50 % and the hysteresis are removed until the behavior
# resembles the one for the cov⇉ system" at zero field (Fig. 3), and "the minimum in S̃_m is
# gradually removed". Checked: (1) the plateau remains at the largest field (mean slope over
# 10–50 % below a third of the initial slope); (2) the hysteresis removed at the largest
# field: its loop under 1 % of the loading work, the rule by which Fig. 3 finds cov⇉, cov⇆
# and unmag without considerable hysteresis (zero field's free loop: 4–6 %); (3) the dip
# (the loading force's largest fall below its running maximum) at the largest field under
# a quarter of zero field's (SKIP where zero field's curve has no dip of 1 % of its force);
# (4) "the shape of the superelastic plateau
# becomes almost identical to the one for the cov⇉ system" at zero field: over the plateau
# (10–50 %) the loading curve at the largest field nearer to cov⇉'s than half the distance
# of zero field's (relative RMS difference; SKIP without cov⇉ members, which Figs. 2–6
# compute); (5) S̃_m's fall on loading at the largest field under half of zero field's.
#
# (6) Panel b, at B_x = 1 B0 and 100 %: "the magnetic moments assume oblique angles instead
# of performing full flips": under half as many moments near perpendicular to x (|n_x| <
# 0.3) as at zero field there, and most of them oblique (0.3 ≤ |n_x| < 0.95); seed 1's
# states, SKIP without them (the quick mode ends at 60 %).
#
# (7) "turning on the field after the initial equilibration causes all magnetic moments to
# point into the same direction along the field": unstretched, at every field computed, at
# least 95 % of the moments with n_x > 0 (seed 1's states). (8) "An external magnetic field
# of B_x = 1 B0 is sufficiently strong to smoothen the sharp local minimum in S̃_m": S̃_m's
# smallest value on loading at 1 B0 above zero field's by more than 2σ. (9) "The minimum
# where the most likely nearest-neighbor direction switches … is shifted slightly. Beyond
# the minimum, S̃_r decreases with increasing B_x": at each field S̃_r's minimum within 0.1
# strain of zero field's, and the mean S̃_r from zero field's minimum on lower at each
# stronger field than at the weaker one by more than 2σ (none higher by 2σ; SKIP while a
# field is missing, unless a computed one contradicts). σ is the zero-field seeds' spread
# of the order parameter, averaged over loading, at least 0.01.
#
# Run: `python demos/fig07_free_Bx.py`
# (quick: fields 0, 1, 3 B0 for free, 0, 6, 10 B0 for cov), `--full` (the paper's fields and
# ensemble), `--tiny` (tests: zero and the weakest field only).

"""Fig. 7 — free system, field parallel to the chains (B_x = 0, 1, 2, 3 B0)."""

# %%
import sys

import numpy as np
from figures_common import FIELDS_FREE, by_field, every, field_figure, seed_spread

from ferrofem.curves import (
    CONSIDERABLE_HYSTERESIS,
    Estimate,
    below,
    curve_distance,
    drawdown,
    minimum_at,
    order_drop,
    plateau_ratio,
    relative_hysteresis,
)


def checks(demo, table, fields):
    """The paper's statements for this figure, in numbers."""
    lo, hi = fields[0], fields[-1]
    r = plateau_ratio(table[(hi, "force")][0])
    demo.check(f"the plateau remains at B_x = {hi:g} (slope ratio < 1/3)",
               bool(r < 1 / 3) if np.isfinite(r) else None, f"ratio {r:.3f}")
    a0, a1 = (relative_hysteresis(*table[(b, "force")]) for b in (lo, hi))
    demo.check(f"the hysteresis removed at B_x = {hi:g} (loop < "
               f"{CONSIDERABLE_HYSTERESIS:.0%} of the loading work, Fig. 3's rule)",
               below(Estimate([a1]), CONSIDERABLE_HYSTERESIS),
               f"{a1:.3g} of the loading work, {a0:.3g} at {lo:g}")
    f0, f1 = table[(lo, "force")][0], table[(hi, "force")][0]
    d0, d1 = drawdown(f0), drawdown(f1)
    statement = f"the dip is removed at B_x = {hi:g} (under a quarter of zero field's)"
    detail = f"largest fall below the running maximum {d1:.3g} against {d0:.3g} F0"
    if np.isfinite(d0) and d0 < 0.01 * np.nanmax(f0.mean):
        demo.check(statement, None, detail + ": zero field's curve has no dip here")
    else:
        demo.check(statement, bool(d1 < d0 / 4) if np.isfinite(d1) else None, detail)
    cov = demo.curves("cov-aligned", "force", grid=f0.strain)[0]
    c0, c1 = curve_distance(f0, cov), curve_distance(f1, cov)
    statement = (f"at B_x = {hi:g} the plateau resembles cov⇉'s at zero field (distance over "
                 "10–50 % under half of zero field's)")
    if not np.isfinite(cov.mean).any():
        demo.check(statement, None, "cov⇉ at zero field not computed (Figs. 2–6 run it)")
    else:
        demo.check(statement, bool(c1 < c0 / 2) if np.isfinite(c0) and np.isfinite(c1)
                   else None, f"relative RMS distance {c1:.3f} against {c0:.3f} at 0")
    m0, m1 = (order_drop(table[(b, "S_m_tilde")][0]) for b in (lo, hi))
    demo.check(f"S̃_m's minimum removed at B_x = {hi:g} (its fall under half of zero field's)",
               bool(m1 < m0 / 2) if np.isfinite(m0) and np.isfinite(m1) else None,
               f"start minus smallest {m1:.3f} against {m0:.3f}")
    # "already a small external magnetic field of B_x = 1 B0 removes the dip …, flattens the
    # superelastic plateau, and also reduces the hysteresis considerably"
    one = 1.0
    have = one in fields and np.isfinite(table[(one, "force")][0].mean).any()
    d_one = drawdown(table[(one, "force")][0]) if have else float("nan")
    demo.check(f"already at B_x = {one:g} the dip is removed (under a quarter of zero field's)",
               (bool(d_one < d0 / 4) if d0 >= 0.01 * np.nanmax(f0.mean) else None)
               if have and np.isfinite(d0) else None,
               f"{d_one:.3g} against {d0:.3g} F0" if have else f"{one:g} B0 not computed")
    h_one = relative_hysteresis(*table[(one, "force")]) if have else float("nan")
    demo.check(f"already at B_x = {one:g} the hysteresis considerably reduced (under half of "
               "zero field's, relative to the loading work)",
               bool(h_one < a0 / 2) if have and np.isfinite(a0) and np.isfinite(h_one)
               else None,
               f"{h_one:.3g} against {a0:.3g}" if have else f"{one:g} B0 not computed")
    statement = (f"at B_x = {one:g}, 100 %: oblique moments instead of full flips (|n_x| < 0.3 "
                 "under half as often as at zero field, most 0.3–0.95)")
    states = [demo.state("free", 1.0, (b, 0.0, 0.0)) for b in (one, lo)]
    if any(st is None for st in states):
        demo.check(statement, None, "no states at 100 % (of 1 B0 and zero field)")
    else:
        (p1, o1), (p0, _) = (_perpendicular_oblique(st) for st in states)
        demo.check(statement, bool(p1 < p0 / 2 and o1 > 0.5),
                   f"near perpendicular {p1:.0%} against {p0:.0%} at zero field; oblique {o1:.0%}")
    aligned = {}
    for b in fields:
        st = demo.state("free", 0.0, (b, 0.0, 0.0)) if b > 0 else None
        if st is not None:
            m = np.asarray(st["moments"], dtype=float)
            aligned[b] = float(np.mean(m[:, 0] > 0))
    absent = [b for b in demo.paper_fields if b > 0 and b not in aligned]
    demo.check(f"the field turns all moments along it (unstretched, n_x > 0 for at least "
               f"{ALIGNED:.0%} at every field)",
               every([bool(a >= ALIGNED) for a in aligned.values()], bool(absent)),
               "share with n_x > 0: " + by_field({**aligned, **dict.fromkeys(absent, np.nan)}))
    sm0, sm1 = table[(lo, "S_m_tilde")][0], table[(one, "S_m_tilde")][0] if have else None
    sigma = seed_spread(sm0, ORDER_FLOOR)
    statement = (f"B_x = {one:g} smoothens S̃_m's minimum (its smallest value above zero "
                 "field's by 2σ)")
    if sm1 is None or not np.isfinite(sm1.mean).any():
        demo.check(statement, None, f"{one:g} B0 not computed")
    else:
        k0, k1 = float(np.nanmin(sm0.mean)), float(np.nanmin(sm1.mean))
        demo.check(statement, None if abs(k1 - k0) <= 2 * sigma else bool(k1 > k0),
                   f"smallest S̃_m {k1:.3f} against {k0:.3f}; σ = {sigma:.3f}")
    sr = {b: table[(b, "S_r_tilde")][0] for b in fields
          if np.isfinite(table[(b, "S_r_tilde")][0].mean).any()}
    absent = [b for b in demo.paper_fields if b not in sr]
    statement = ("S̃_r's minimum shifted slightly (within 0.1 strain of zero field's), S̃_r "
                 "beyond it lower at each stronger field (by 2σ)")
    if lo not in sr or len(sr) < 2:
        demo.check(statement, None, "fewer than two fields computed")
    else:
        e0 = minimum_at(sr[lo])
        # only curves as long as zero field's count (a shorter one is a member not computed
        # that far): the means beyond the minimum then cover the same strains
        reach = {b: float(np.nanmax(np.where(np.isfinite(c.mean), c.strain, np.nan)))
                 for b, c in sr.items()}
        sr = {b: c for b, c in sr.items() if reach[b] >= reach[lo] - 1e-9}
        absent += [b for b in reach if b not in sr]
        where = {b: minimum_at(c) for b, c in sr.items()}
        past = {b: float(np.nanmean(np.where(c.strain >= e0, c.mean, np.nan)))
                for b, c in sr.items()}
        sigma = seed_spread(table[(lo, "S_r_tilde")][0], ORDER_FLOOR)
        told = [bool(abs(where[b] - e0) < SHIFT) for b in sr if b != lo]
        have_b = list(sr)
        told += [None if abs(past[a] - past[b]) <= 2 * sigma else bool(past[b] < past[a])
                 for a, b in zip(have_b[:-1], have_b[1:], strict=True)]
        demo.check(statement, every(told, bool(absent)),
                   "minimum at " + ", ".join(f"{b:g} B0: {100 * w:.0f} %"
                                             for b, w in where.items())
                   + f"; mean S̃_r from {100 * e0:.0f} % on "
                   + by_field({**past, **dict.fromkeys(absent, np.nan)})
                   + f"; σ = {sigma:.3f}")


#: (7) "all magnetic moments … along the field": at least this share with n_x > 0.
ALIGNED = 0.95
#: (9) "shifted slightly": S̃_r's minimum within this strain of zero field's.
SHIFT = 0.1
#: (8), (9): σ at least an order parameter's resolution.
ORDER_FLOOR = 0.01


def _perpendicular_oblique(st) -> tuple[float, float]:
    """The shares of moments near perpendicular to x (|n_x| < 0.3) and oblique (0.3–0.95)."""
    m = np.asarray(st["moments"], dtype=float)
    ax = np.abs(m[:, 0]) / np.linalg.norm(m, axis=1)
    return float(np.mean(ax < 0.3)), float(np.mean((ax >= 0.3) & (ax < 0.95)))


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    return field_figure("fig07", "free", "x", FIELDS_FREE, (1.0, 1.0), __doc__, argv,
                        checks)


if __name__ == "__main__":
    sys.exit(main())
