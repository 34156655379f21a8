# %% [markdown]
# # Fig. 10 — free system, field perpendicular to the chains (B_y = 0, 1, 2, 3 B0)
#
# The paper: the perpendicular field turns the moments, lowers the initial slope, and at
# B_y = 3 B0 removes all superelastic nonlinearities (snapshot: B_y = 2, unstretched, many
# moments already flipped): "At B_y = 3 B0, the pronounced minima of S̃_m and S̃_r have
# vanished as all magnetic moments are already reoriented in the unstretched state".
# Checked: (1) the initial slope falls with the field; (2) no plateau at B_y = 3 (slope
# ratio ≥ 1/3); (3, 4) the falls of S̃_m and of S̃_r on loading at the largest field under
# half of zero field's; (5) "increasing the magnetic field strength shifts the local
# minimum" of S̃_m "to lower strains": at each field below the largest (where the minimum
# has not vanished) it lies at a lower strain than at the field before (SKIP without such a
# field); (6) at the largest field, unstretched, at least 90 % of the moments nearer to y
# than to x (the paper: all; seed 1's state); (7) "the superelastic nonlinearities are
# switched off completely together with the hysteresis" at B_y = 3 B0: its loop under 1 % of
# the loading work (Fig. 3's rule for no considerable hysteresis); (8) at B_y = 2 B0
# "superelastic as well as hysteretic features are reduced": its slope ratio above zero
# field's and its loop (relative to the loading work) below it, beyond the margins (SKIP
# where 2 B0 is not computed); (9) "both order parameters are again strongly correlated":
# r(S̃_m, S̃_r) over loading above 0.5 (Fig. 5's threshold) at every field below the largest
# (at the largest both stay nearly constant, and a correlation says nothing); (10) at
# B_y = 2 B0 unstretched "a significant portion of the particles is already detached,
# their carried magnetic moments already flipped": at least 10 % of the moments nearer to
# y than to x, and at least 10 % of the particles with their nearest neighbour off the
# chain axis (|r̂_x| < cos 45°; unstretched at zero field every neighbour lies along it);
# seed 1's state, SKIP without it; (11) "increasing the field … lowers the slope of the
# initial steep increase" gradually: each field's initial slope below the weaker field's
# beyond the one-seed margins (a SKIP within them or while a field is missing, a FAIL
# where one is steeper beyond them). The detachment of (10) is read from the neighbours:
# a particle detached along its chain keeps its neighbour on the axis, so the share is a
# lower bound. (12) "it influences the superelasticity, causing the plateau to be confined to
# a smaller strain interval": at each field between zero and the largest, the plateau's
# width (`ferrofem.curves.plateau_extent`: the longest run of 5 % windows of the loading
# curve up to 100 % whose slopes lie below the gel's over 100–150 %) below zero field's
# beyond the one-seed margins (a SKIP within them, or without the strains to 150 %; a FAIL
# where it is gone at such a field: removed, not confined).
#
# Run: `python demos/fig10_free_By.py`
# (quick: fields 0, 1, 3 B0 for free, 0, 6, 10 B0 for cov), `--full` (the paper's fields and
# ensemble), `--tiny` (tests: zero and the weakest field only).

"""Fig. 10 — free system, field perpendicular to the chains (B_y = 0, 1, 2, 3 B0)."""

# %%
import sys

import numpy as np
from figures_common import FIELDS_FREE, by_field, detached_share, every, field_figure

from ferrofem.curves import (
    CONSIDERABLE_HYSTERESIS,
    Estimate,
    above,
    below,
    mean_slope,
    minimum_at,
    order_drop,
    plateau_extent,
    plateau_ratio,
    relative_hysteresis,
)


def checks(demo, table, fields):
    """The paper's statements for this figure, in numbers."""
    k0, k1 = (mean_slope(table[(b, "force")][0], 0.0, 0.02) for b in (fields[0], fields[-1]))
    demo.check(f"the initial slope is lower at B_y = {fields[-1]:g} than at 0",
               below(Estimate([k1]), Estimate([k0])),
               f"{k0:.4g} -> {k1:.4g} F0")
    r = plateau_ratio(table[(fields[-1], "force")][0])
    demo.check(f"no plateau at B_y = {fields[-1]:g} (slope ratio >= 1/3)",
               above(Estimate([r]), 1 / 3), f"ratio {r:.3f}")
    lo, hi = fields[0], fields[-1]
    for name in ("S_m_tilde", "S_r_tilde"):
        d0, d1 = (order_drop(table[(b, name)][0]) for b in (lo, hi))
        label = {"S_m_tilde": "S̃_m", "S_r_tilde": "S̃_r"}[name]
        demo.check(f"{label}'s minimum gone at B_y = {hi:g} (its fall under half of zero "
                   "field's)", bool(d1 < d0 / 2) if np.isfinite(d0) and np.isfinite(d1)
                   else None, f"start minus smallest {d1:.3f} against {d0:.3f}")
    mids = [b for b in fields[1:-1] if np.isfinite(table[(b, "S_m_tilde")][0].mean).any()]
    statement = "the S̃_m minimum at a lower strain under the field (fields below the largest)"
    if not mids:
        demo.check(statement, None, f"no field between 0 and {hi:g} B0 computed")
    else:
        at = {b: minimum_at(table[(b, "S_m_tilde")][0]) for b in (lo, *mids)}
        shown = ", ".join(f"{b:g} B0: {100 * e:.0f} %" for b, e in at.items())
        strains = list(at.values())
        lacking = [b for b in demo.paper_fields[1:-1] if b not in mids]
        known = bool(np.all(np.isfinite(strains)))
        demo.check(statement, every([bool(d < 0) for d in np.diff(strains)] if known else [],
                                    bool(lacking) or not known),
                   f"minimum at {shown}" + (f" ({', '.join(f'{b:g}' for b in lacking)} B0 "
                                            "not computed)" if lacking else ""))
    statement = f"the moments reoriented towards y unstretched at B_y = {hi:g} (>= 90 %)"
    st = demo.state("free", 0.0, (0.0, hi, 0.0))
    if st is None:
        demo.check(statement, None, "no unstretched state")
    else:
        m = np.asarray(st["moments"])
        share = float(np.mean(np.abs(m[:, 1]) > np.abs(m[:, 0])))
        demo.check(statement, bool(share >= 0.9),
                   f"{100 * share:.0f} % of {len(m)} nearer to y than to x")
    h = {b: relative_hysteresis(*table[(b, "force")]) for b in fields}
    demo.check(f"the hysteresis switched off at B_y = {hi:g} (loop < "
               f"{CONSIDERABLE_HYSTERESIS:.0%} of the loading work, Fig. 3's rule)",
               below(Estimate([h[hi]]), CONSIDERABLE_HYSTERESIS),
               f"{h[hi]:.3g} of the loading work, {h[lo]:.3g} at {lo:g}")
    two = 2.0
    statement = (f"at B_y = {two:g} the plateau and the hysteresis reduced (slope ratio above "
                 "zero field's, loop below it)")
    if two not in fields or not np.isfinite(table[(two, "force")][0].mean).any():
        demo.check(statement, None, f"{two:g} B0 not computed")
    else:
        r0, r2 = (Estimate([plateau_ratio(table[(b, "force")][0])]) for b in (lo, two))
        flatter, narrower = above(r2, r0), below(Estimate([h[two]]), Estimate([h[lo]]))
        verdict = False if False in (flatter, narrower) else (
            True if flatter and narrower else None)
        demo.check(statement, verdict, f"slope ratio {r0:.3g} -> {r2:.3g}, loop "
                   f"{h[lo]:.3g} -> {h[two]:.3g} of the loading work")
    statement = (f"at B_y = {two:g} unstretched a significant portion detached, their "
                 f"moments flipped (>= {PORTION:.0%} nearer to y; >= {PORTION:.0%} with the "
                 "nearest neighbour off the axis)")
    st = demo.state("free", 0.0, (0.0, two, 0.0))
    if st is None:
        demo.check(statement, None, f"no unstretched state at {two:g} B0")
    else:
        m = np.asarray(st["moments"], dtype=float)
        flipped = float(np.mean(np.abs(m[:, 1]) > np.abs(m[:, 0])))
        off = detached_share(st)
        demo.check(statement, bool(flipped >= PORTION and off >= PORTION),
                   f"moments nearer to y {flipped:.0%}, neighbours off the axis {off:.0%} "
                   f"of {len(m)}")
    k = {b: mean_slope(table[(b, "force")][0], 0.0, 0.02) for b in fields}
    have = [b for b in fields if np.isfinite(k[b])]
    told = [below(Estimate([k[b]]), Estimate([k[a]]))
            for a, b in zip(have[:-1], have[1:], strict=True)]
    lacking = [b for b in demo.paper_fields if b not in have]
    demo.check("the initial slope lowered gradually (lower at each stronger field, beyond "
               "the one-seed margins)", every(told, bool(lacking) or len(have) < 2),
               "over 0–2 % " + by_field({b: k.get(b, np.nan) for b in demo.paper_fields}))
    r = {}
    for b in fields[:-1]:
        sm, sr = table[(b, "S_m_tilde")][0].mean, table[(b, "S_r_tilde")][0].mean
        both = np.isfinite(sm) & np.isfinite(sr)
        r[b] = float(np.corrcoef(sm[both], sr[both])[0, 1]) if both.sum() > 2 else np.nan
    told = [bool(v > 0.5) for v in r.values() if np.isfinite(v)]
    demo.check("S̃_m and S̃_r strongly correlated at the fields below the largest (r > 0.5)",
               every(told, len(told) < len(r)), "r at " + by_field(r))
    ext = {b: plateau_extent(table[(b, "force")][0]) for b in demo.paper_fields}
    mids = demo.paper_fields[1:-1]
    w0 = Estimate([ext[fields[0]][0]])
    # (a plateau gone at a field between is removed, not confined: the paper removes it at
    # the largest field only)
    told = [False if ext[b][0] == 0 else below(Estimate([ext[b][0]]), w0)
            for b in mids if np.isfinite(ext[b][0])]
    spans = ", ".join(f"{b:g} B0: {100 * ext[b][1]:.0f}–{100 * ext[b][2]:.0f} %"
                      for b in demo.paper_fields[:-1] if np.isfinite(ext[b][1]))
    demo.check("the plateau confined to a smaller strain interval at the fields below the "
               "largest (its width, `plateau_extent`, below zero field's beyond the "
               "one-seed margins)", every(told, len(told) < len(mids)),
               "width at " + by_field({b: ext[b][0] for b in demo.paper_fields[:-1]})
               + f"; spans {spans}" if np.isfinite(w0.value) else "no force curve to 150 %")


#: (10) "a significant portion": at least this share.
PORTION = 0.1


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    return field_figure("fig10", "free", "y", FIELDS_FREE, (2.0, 0.0), __doc__, argv,
                        checks)


if __name__ == "__main__":
    sys.exit(main())
