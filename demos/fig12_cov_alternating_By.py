# %% [markdown]
# # Fig. 12 — cov⇆, field perpendicular to the chains (B_y = 0, 2, 4, 6, 8, 10 B0)
#
# The paper: both polarities rotate towards y (clockwise and counter-clockwise), the
# plateau is gradually removed as for cov⇉, and for B_y ≳ 8 B0 the y direction is preferred
# already unstretched, so S_m grows with strain from the start. Checked: the plateau is
# removed at the largest field (slope ratio ≥ 1/3, larger than at zero field) and
# "gradually" (larger at each stronger field beyond the one-seed margins), S_m at
# 10 % exceeds S_m at 0 for the largest field, and (panel d) "the minimum in S_r shifts to
# lower strains when increasing the field strength and the overall value beyond the minimum
# is increased": at the largest field against zero field, on loading; (panel b) the two
# polarities unstretched at the largest field, sharing n_y > 0 with opposite n_x; (panel c)
# "for the stronger fields of B_y = 8 B0 and 10 B0, S_m is monotoneously increasing" with
# strain: on loading it never falls more than 0.01 below its running maximum, at both
# fields (SKIP for a field not computed). A change of an order parameter counts above 0.01.
# "Stronger fields are able to rotate the particles further, … leading to a lower value of
# S_m at zero strain": the unstretched S_m lower at the largest field than at zero field,
# and at no field above a weaker one's, each by more than 2σ (σ the zero-field seeds'
# spread of the unstretched S_m, at least 0.01; SKIP while fields are missing). "Again, we
# cannot observe significant stiffening of the system at high strains": the largest
# field's mean slope from 50 % on not above zero field's beyond the one-seed margins (as in
# Fig. 11). The text on the snapshot, panel b: "the external magnetic field of
# B_y = 10 B0 has rotated the particles by a significant amount, but the chains are still
# relatively ordered and aligned along the stretching axis": unstretched at the largest
# field, the particles' mean rotation above 10° (Fig. 4's "significant") beyond the
# one-seed margin, and the neighbour vectors' nematic tensor (Eq. 4) with its principal
# axis within 15° of x and its Q_xx above the largest eigenvalue of its y–z block by more
# than 0.1 (a chain axis turned as a whole, as cov⇉'s at 10 B0 by 34°, FAILs). Panel a:
# "the stress-strain behavior responds to the external magnetic field in a very similar
# way as for the cov⇉ system" (the caption names cov⇆ itself, the text's comparison is
# with cov⇉): at every field both systems' slope ratios within 25 % of their mean, with
# the one-seed margins (Fig. 11's cov⇉ members; SKIP while a field lacks one of them).
#
# Run: `python demos/fig12_cov_alternating_By.py`
# (quick: fields 0, 1, 3 B0 for free, 0, 6, 10 B0 for cov), `--full` (the paper's fields and
# ensemble), `--tiny` (tests: zero and the weakest field only).

"""Fig. 12 — cov⇆, field perpendicular to the chains (B_y = 0, 2, 4, 6, 8, 10 B0)."""

# %%
import sys

import numpy as np
from figures_common import (
    FIELDS_COV,
    SIGNIFICANT_DEG,
    by_field,
    every,
    field_figure,
    gradually_removed,
    mean_rotation_deg,
    no_stiffening,
    plateau_removed,
)

from ferrofem import observables
from ferrofem.curves import Estimate, above, plateau_ratio, within


def checks(demo, table, fields):
    """The paper's statements for this figure, in numbers."""
    ratios = {b: plateau_ratio(table[(b, "force")][0]) for b in fields}
    r0, r1 = ratios[fields[0]], ratios[fields[-1]]
    known = np.isfinite(r0) and np.isfinite(r1)
    demo.check(f"the plateau is removed by B_y = {fields[-1]:g} (ratio grows, >= 1/3)",
               plateau_removed(r0, r1) if known else None,
               by_field(ratios))
    lo = table[(fields[-1], "S_m")][0]
    ok = np.isfinite(lo.mean)
    if ok.any() and lo.strain[ok].max() >= 0.1:
        s0, s1 = lo.mean[0], float(np.interp(0.1, lo.strain[ok], lo.mean[ok]))
        demo.check(f"S_m grows with strain at B_y = {fields[-1]:g} (by > {ORDER_RESOLUTION} "
                   "over 10 %)", resolved(s1 - s0),
                   f"S_m {s0:.4f} -> {s1:.4f} at 10 %")
    else:
        demo.check(f"S_m grows with strain at B_y = {fields[-1]:g}", None, "10 % not reached")
    check_s_r_minimum(demo, table[(fields[0], "S_r")][0], table[(fields[-1], "S_r")][0],
                      fields[-1])
    # panel b: "two competing polarities for the magnetic moments, sharing a common
    # y-component but with opposite x-components" (unstretched, at the largest field)
    b = fields[-1]
    statement = (f"two polarities at B_y = {b:g} unstretched: every moment with n_y > 0, "
                 f"each sign of n_x in at least {POLARITY:.0%} of them")
    st = demo.state("cov-alternating", 0.0, (0.0, b, 0.0))
    if st is None:
        demo.check(statement, None, "no unstretched state")
    else:
        m = np.asarray(st["moments"])
        n = m / np.linalg.norm(m, axis=1, keepdims=True)
        up, plus, minus = (n[:, 1] > 0).mean(), (n[:, 0] > 0.1).mean(), (n[:, 0] < -0.1).mean()
        demo.check(statement, bool(up == 1.0 and min(plus, minus) >= POLARITY),
                   f"n_y > 0: {up:.0%}, n_x > 0.1: {plus:.0%}, n_x < −0.1: {minus:.0%}")
    falls = {}
    for b in (8.0, 10.0):
        lo = table[(b, "S_m")][0] if b in fields else None
        v = lo.mean[np.isfinite(lo.mean)] if lo is not None else np.array([])
        falls[b] = float(np.max(np.maximum.accumulate(v) - v)) if v.size > 1 else np.nan
    told = [bool(f <= ORDER_RESOLUTION) for f in falls.values() if np.isfinite(f)]
    demo.check(f"S_m increases monotonically with strain at B_y = 8 and 10 B0 (never "
               f"{ORDER_RESOLUTION} below its running maximum)",
               every(told, len(told) < len(falls)), "largest fall " + by_field(falls))
    start = {b: float(table[(b, "S_m")][0].mean[0]) for b in fields}
    spread = getattr(table[(fields[0], "S_m")][0], "std", None)
    sigma = max(float(spread[0]) if spread is not None and np.isfinite(spread[0]) else 0.0,
                ORDER_RESOLUTION)
    have = [b for b in fields if np.isfinite(start[b])]
    # a stronger field's S_m above a weaker one's by 2σ contradicts; within 2σ: no verdict
    told = [False if start[b] - start[a] > 2 * sigma else None
            for a, b in zip(have[:-1], have[1:], strict=True) if start[b] > start[a]]
    if len(have) > 1:
        drop = start[have[0]] - start[have[-1]]
        told.append(None if abs(drop) <= 2 * sigma else bool(drop > 0))
    absent = [b for b in demo.paper_fields if b not in have]
    demo.check("stronger fields lower the unstretched S_m (the largest field's below zero "
               "field's, none above a weaker one's, by 2σ)",
               every(told, bool(absent) or len(have) < 2),
               "S_m at 0 % " + by_field({b: start.get(b, np.nan)
                                         for b in sorted({*demo.paper_fields, *fields})})
               + f"; σ = {sigma:.3f}")
    passed, detail = no_stiffening(table[(fields[0], "force")][0],
                                   table[(fields[-1], "force")][0])
    demo.check(f"no significant stiffening beyond the plateau at B_y = {fields[-1]:g} (mean "
               "slope from 50 % on not above zero field's beyond the one-seed margins)", passed,
               detail)
    passed, detail = gradually_removed(demo, ratios)
    demo.check("the plateau removed gradually (the slope ratio larger at each stronger "
               "field, beyond the one-seed margins)", passed, detail)
    check_chains_kept(demo, fields[-1])
    check_like_cov_aligned(demo, ratios, table[(fields[0], "force")][0].strain)


#: "in a very similar way as for the cov⇉ system": the slope ratios within this share of
#: their mean at each field (Fig. 3's rule for "almost identical", "does not differ much").
SIMILAR = 0.25


def check_like_cov_aligned(demo, ratios: dict, grid) -> None:
    """The response to B_y "very similar" to cov⇉'s: the slope ratios alike at each field.

    At every field of the paper's both systems' slope ratios (Fig. 11's members of cov⇉)
    within `SIMILAR` of their mean, with the one-seed margins (`ferrofem.curves.within`):
    a FAIL where they differ beyond the margins at one field, a PASS where they agree at
    every field, a SKIP within the margins or while a field lacks one of them.
    """
    aligned = {b: plateau_ratio(demo.curves("cov-aligned", "force", (0.0, b, 0.0),
                                            grid=grid)[0]) for b in demo.paper_fields}
    told, shown, lacking = [], [], []
    for b in demo.paper_fields:
        r_alt, r_al = ratios.get(b, np.nan), aligned[b]
        if not (np.isfinite(r_alt) and np.isfinite(r_al)):
            lacking.append(b)
            continue
        ok, _ = within({"cov⇆": Estimate([r_alt]), "cov⇉": Estimate([r_al])}, SIMILAR)
        told.append(ok)
        shown.append(f"{b:g} B0: {r_alt:.3f} against {r_al:.3f}")
    demo.check(f"the response to B_y very similar to cov⇉'s (the slope ratios within "
               f"{SIMILAR:.0%} of their mean at every field)", every(told, bool(lacking)),
               ("slope ratios cov⇆ against cov⇉ at " + ", ".join(shown) if shown else
                "no field with both") + (f" ({', '.join(f'{b:g}' for b in lacking)} B0 "
                                         "lacking one)" if lacking else ""))


#: "rotated by a significant amount": a mean rotation above this (as Fig. 4's check);
#: "aligned along the stretching axis": the neighbours' principal axis within `AXIS_DEG` of
#: x, and their Q_xx ahead of the y–z block's largest eigenvalue by more than `AHEAD` (an
#: axis, not a tie). Unstretched at 10 B0 on the full sample cov⇆'s axis lies along x
#: (ahead by 0.60), cov⇉'s 34° off it (its chain segments turned; zero field: 1.49).
AXIS_DEG = 15.0
AHEAD = 0.1


def check_chains_kept(demo, b):
    """Unstretched at B_y = b: the particles rotated, their chains still along the axis."""
    statement = (f"at B_y = {b:g} unstretched the particles are rotated (mean > "
                 f"{SIGNIFICANT_DEG:g}°) but the chains still lie along the axis (the "
                 f"neighbours' principal axis within {AXIS_DEG:g}° of x, Q_xx ahead by > "
                 f"{AHEAD})")
    st = demo.state("cov-alternating", 0.0, (0.0, b, 0.0))
    if st is None:
        demo.check(statement, None, "no unstretched state")
        return
    angle = Estimate([mean_rotation_deg(st)])
    x = np.asarray(st["centers"]) + np.asarray(st["U"])
    q = observables.nematic_tensor(observables.nearest_neighbour_vectors(x))
    ahead = float(q[0, 0] - np.linalg.eigvalsh(q[1:, 1:])[-1])
    axis = np.linalg.eigh(q)[1][:, -1]
    off = float(np.degrees(np.arccos(min(abs(axis[0]), 1.0))))
    ok = [above(angle, SIGNIFICANT_DEG), bool(ahead > AHEAD and off < AXIS_DEG)]
    demo.check(statement, False if False in ok else (True if all(ok) else None),
               f"mean rotation {angle:.3g}°; principal axis {off:.0f}° off x, Q_xx "
               f"{q[0, 0]:.3f}, ahead by {ahead:.3f}")


#: Each polarity holds at least this fraction of the moments (the sample's chains alternate
#: half and half).
POLARITY = 0.3

#: An order parameter's change counts when larger than this: the S_m of one 16-particle
#: sample moved by 0.006 between two runs that ended their field ramps in neighbouring
#: minima (demos/README.md, "Reproducibility on one mesh").
ORDER_RESOLUTION = 0.01


def resolved(change: float) -> bool | None:
    """True if `change` > `ORDER_RESOLUTION`, False if below −it, None between (or NaN)."""
    if not np.isfinite(change):
        return None
    if change > ORDER_RESOLUTION:
        return True
    return False if change < -ORDER_RESOLUTION else None


def check_s_r_minimum(demo, zero, strong, b):
    """S_r's minimum at a lower strain under the field, and S_r higher beyond the minimum.

    "Beyond the minimum": the strains from zero field's minimum on (the later of the two
    where the check passes); there the mean of each loading curve on the grid, higher by
    more than `ORDER_RESOLUTION` (within it: a SKIP).
    """
    statement = (f"the S_r minimum at a lower strain at B_y = {b:g} than at 0, "
                 "S_r higher beyond it")
    ok = np.isfinite(zero.mean) & np.isfinite(strong.mean)
    if ok.sum() < 3:
        demo.check(statement, None, "no data")
        return
    eps, s0, s1 = zero.strain[ok], zero.mean[ok], strong.mean[ok]
    i0, i1 = int(np.argmin(s0)), int(np.argmin(s1))
    beyond = eps >= eps[i0]
    m0, m1 = float(s0[beyond].mean()), float(s1[beyond].mean())
    higher = resolved(m1 - m0)
    demo.check(statement, False if (eps[i1] >= eps[i0] or higher is False) else higher,
               f"minimum at {100 * eps[i1]:.0f} % against {100 * eps[i0]:.0f} %; mean S_r "
               f"from {100 * eps[i0]:.0f} % on {m1:.3f} against {m0:.3f}")


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    return field_figure("fig12", "cov-alternating", "y", FIELDS_COV, (10.0, 0.0), __doc__, argv,
                        checks)


if __name__ == "__main__":
    sys.exit(main())
