# %% [markdown]
# # Fig. 8 — cov⇉, field parallel to the chains (B_x = 0, 2, 4, 6, 8, 10 B0)
#
# The paper: the field along the anchored moments leaves the detachment mechanism intact,
# so the superelastic plateau remains at every field. Checked: the plateau (mean slope over
# 10–50 % below a third of the initial slope) at every field; and panel a, "the
# stress-strain curves for different external magnetic field strengths are almost identical
# up to the end of the superelastic plateau. Beyond this point, higher field strengths
# increase the stiffness": on loading, every field's force within 10 % of zero field's over
# 10–50 %, and beyond the plateau (the mean slope from 50 % to the largest strain, at least
# 80 %) the largest field's slope above zero field's beyond the one-seed margins (15 %
# each); panel d, "S_r … is barely sensitive to a change in the external magnetic field
# strength": each field's mean difference from zero field's over loading within twice the
# seeds' spread σ (as in Fig. 9; at least 0.05). A statement about every field needs them
# all: with fields missing it is a SKIP unless a computed one already contradicts it.
# Panel c: "the external magnetic field can postpone the crossover" of S_m to its decline,
# "the stronger the field … the longer": the onset (S_m 0.05 below its start) later at each
# stronger field computed; and "for all considered field strengths the particles eventually
# begin to rotate": every field's S_m declines before the protocol's end (150 %; SKIP on a
# shorter protocol). Panel b, "a field of B_x = 10 B0 can effectively prevent the particle
# rotations" at 100 %: the particle axes' mean tilt from the x axis (arccos |n_x|) at the
# largest field under half of zero field's and under 10° (Fig. 4's "significant"), beyond
# the one-seed margins (seed 1). The tilt, not the whole rotation angle: the snapshot shows
# the axes, and a field along x exerts no torque on a roll about x. Panel a again: "only at
# very high strain, the slopes for all different field strengths become similar again": the
# mean slopes over 100–150 % of every field within 25 % of their mean (Fig. 3's rule for
# "relatively constant"), each with the one-seed margin (zero field's curve, the seeds'
# mean, too: a conservative margin); a SKIP within the margins or while a field is missing
# (a missing field moves the mean). That the slopes differ before is the stiffening check.
#
# Run: `python demos/fig08_cov_aligned_Bx.py`
# (quick: fields 0, 1, 3 B0 for free, 0, 6, 10 B0 for cov), `--full` (the paper's fields and
# ensemble), `--tiny` (tests: zero and the weakest field only).

"""Fig. 8 — cov⇉, field parallel to the chains (B_x = 0, 2, 4, 6, 8, 10 B0)."""

# %%
import sys

import numpy as np
from figures_common import (
    BEYOND,
    FIELDS_COV,
    SIGNIFICANT_DEG,
    by_field,
    every,
    field_figure,
    seed_spread,
    stiffening,
)

from ferrofem.curves import Estimate, below, mean_slope, onset, plateau_ratio, within

#: "barely sensitive": S_r's mean difference from zero field's within 2σ, σ the seeds'
#: spread of S_r and at least this (its range on loading is 0.2–1).
BARELY = 0.05
#: "effectively prevent the particle rotations": the axes' mean tilt at 100 % under this
#: share of zero field's, and under `SIGNIFICANT_DEG` (Fig. 4's significant rotation).
PREVENTED = 0.5
#: "the slopes … become similar again": within this share of their mean (Fig. 3's rule for
#: "relatively constant" slopes).
SIMILAR = 0.25


def tilt(st) -> float:
    """The mean angle of the moments (particle axes) from the x axis, in degrees."""
    m = np.asarray(st["moments"], dtype=float)
    nx = np.abs(m[:, 0]) / np.linalg.norm(m, axis=1)
    return float(np.degrees(np.arccos(np.clip(nx, 0.0, 1.0))).mean())


def checks(demo, table, fields):
    """The paper's statements for this figure, in numbers."""
    ratios = {b: plateau_ratio(table[(b, "force")][0]) for b in fields}
    # "every field": a PASS needs them all; one clearly without a plateau FAILs already
    verdicts = [below(Estimate([r]), 1 / 3) for r in ratios.values() if np.isfinite(r)]
    absent = [b for b in demo.paper_fields if b not in fields]  # the mode runs a subset
    missing = bool(absent) or any(not np.isfinite(r) for r in ratios.values())
    demo.check("the plateau remains at every parallel field (slope ratio < 1/3)",
               every(verdicts, missing), by_field({**ratios, **dict.fromkeys(absent, np.nan)}))
    zero = table[(fields[0], "force")][0]
    apart, ok0 = {}, np.isfinite(zero.mean) & (zero.strain >= 0.1) & (zero.strain <= 0.5)
    for b in fields[1:]:
        lo = table[(b, "force")][0]
        ok = ok0 & np.isfinite(lo.mean)
        apart[b] = (float(np.max(np.abs(lo.mean[ok] / zero.mean[ok] - 1))) if ok.any()
                    else float("nan"))
    told = [bool(d < 0.1) for d in apart.values() if np.isfinite(d)]
    demo.check("the forces at every field within 10 % of zero field's over 10–50 %",
               every(told, len(told) < len(apart) or bool(absent)),
               "largest relative difference " + by_field({**apart,
                                                          **dict.fromkeys(absent, np.nan)}))
    # (d) "S_r … is barely sensitive to a change in the external magnetic field strength":
    # the mean difference over loading at each field within 2σ of zero field's
    s0 = table[(fields[0], "S_r")][0]
    sigma = seed_spread(s0, BARELY)
    off = {}
    for b in fields[1:]:
        lo = table[(b, "S_r")][0]
        ok = np.isfinite(s0.mean) & np.isfinite(lo.mean)
        off[b] = float(np.mean(lo.mean[ok] - s0.mean[ok])) if ok.any() else np.nan
    told = [None if 2 * sigma <= abs(d) <= 3 * sigma else bool(abs(d) < 2 * sigma)
            for d in off.values() if np.isfinite(d)]
    demo.check("S_r barely sensitive to the field (mean difference from zero field's within "
               "2σ, the seeds' spread, at every field)",
               every(told, len(told) < len(off) or bool(absent)),
               "mean difference " + by_field({**off, **dict.fromkeys(absent, np.nan)})
               + f"; σ = {sigma:.3f}")
    stiffer, detail = stiffening(zero, table[(fields[-1], "force")][0])
    demo.check(f"stiffer beyond the plateau at B_x = {fields[-1]:g} (mean slope from "
               f"{BEYOND[0]:.0%} on above zero field's)", stiffer, detail)
    # (c) the crossover of S_m to its decline, postponed by the field, the more the stronger
    on = {b: onset(table[(b, "S_m")][0]) for b in fields}
    have = {b: e for b, e in on.items() if not np.isnan(e)}
    reach = max((float(np.nanmax(np.where(np.isfinite(table[(b, "S_m")][0].mean),
                                          table[(b, "S_m")][0].strain, np.nan)))
                 for b in have), default=float("nan"))
    shown = ", ".join(f"{b:g} B0: " + (f"{100 * e:.0f} %" if np.isfinite(e) else
                                       "none") for b, e in have.items())
    # an onset of inf: no decline up to where that field's curve ends (`ends`). A weaker
    # field that has not declined by the strain where a stronger one does contradicts the
    # statement; one whose curve ends before it, or two without a decline, cannot decide
    ends = {b: float(np.nanmax(np.where(np.isfinite(table[(b, "S_m")][0].mean),
                                        table[(b, "S_m")][0].strain, np.nan))) for b in have}

    def postponed(a, b):  # fields a < b
        oa, ob = have[a], have[b]
        if np.isinf(oa) and np.isinf(ob):
            return None
        if np.isinf(oa):
            return False if ob < ends[a] else None
        if np.isinf(ob):
            return True if ends[b] > oa else None
        return bool(ob > oa)

    order = list(have)
    later = [postponed(a, b) for a, b in zip(order[:-1], order[1:], strict=True)]
    lacking = [b for b in fields if b not in have] + absent
    note = f" ({', '.join(f'{b:g}' for b in lacking)} B0 not computed)" if lacking else ""
    demo.check("the field postpones S_m's decline, the more the stronger (its onset, 0.05 "
               "below the start, later at each stronger field)",
               every(later, bool(lacking) or len(have) < 2), f"onset at {shown}{note}")
    full_path = np.isfinite(reach) and reach >= 1.5 - 1e-9
    rotate = [bool(np.isfinite(e)) for e in have.values()] if full_path else []
    demo.check("for every field S_m eventually declines (the particles begin to rotate; "
               "its onset before 150 %)",
               every(rotate, not full_path or bool(lacking)),
               f"onset at {shown}{note}" if full_path else f"the protocol ends at {reach:.0%}")

    # (b) the largest field prevents the rotations at 100 %
    st0 = demo.state("cov-aligned", 1.0, (fields[0], 0.0, 0.0))
    st1 = demo.state("cov-aligned", 1.0, (fields[-1], 0.0, 0.0))
    t0, t1 = (Estimate([tilt(st)]) if st is not None else Estimate([]) for st in (st0, st1))
    ok = ([below(t1, Estimate([PREVENTED * t0.value])), below(t1, SIGNIFICANT_DEG)]
          if t0.n and t1.n else [None])
    demo.check(f"B_x = {fields[-1]:g} prevents the particle rotations (the axes' mean tilt "
               f"at 100 % under {PREVENTED:g} of zero field's and under "
               f"{SIGNIFICANT_DEG:g}°)", False if False in ok else
               (True if all(ok) else None),
               f"{t1:.3g}° against {t0:.3g}°" if t0.n and t1.n else
               "no state at 100 %: " + ", ".join(f"{b:g} B0" for b, st in
                                            ((fields[0], st0), (fields[-1], st1)) if st is None))
    # "only at very high strain, the slopes for all different field strengths become
    # similar again": the slopes over 100–150 % of every field within SIMILAR of their mean
    late = {b: mean_slope(table[(b, "force")][0], 1.0, 1.5) for b in demo.paper_fields}
    have = {f"{b:g} B0": Estimate([k]) for b, k in late.items() if np.isfinite(k)}
    similar, detail = within(have, SIMILAR) if len(have) > 1 else (None, "one field or none")
    lacking = [b for b, k in late.items() if not np.isfinite(k)]
    if lacking:  # (a missing field moves the mean: no verdict either way)
        similar = None
        detail += f" ({', '.join(f'{b:g}' for b in lacking)} B0 not computed)"
    demo.check(f"at very high strains the slopes of every field similar again (over "
               f"100–150 %, within {SIMILAR:.0%} of their mean)", similar,
               detail if have else "no field reaches 150 %")


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    return field_figure("fig08", "cov-aligned", "x", FIELDS_COV, (10.0, 1.0), __doc__, argv,
                        checks)


if __name__ == "__main__":
    sys.exit(main())
