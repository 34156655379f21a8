# %% [markdown]
# # Fig. 9 — cov⇆, field parallel to the chains (B_x = 0, 2, 4, 6, 8, 10 B0)
#
# The paper: the particles whose anchored moments point against the field are turned by
# it, distort their chains and their neighbours, and the detachment mechanism is mostly
# deactivated: the plateau is gone at B_x = 6 B0 (snapshot: B_x = 6 at 30 %). Checked: a
# plateau at zero field; at 2 B0 barely a change; at 4 B0 the steep start and the plateau
# less pronounced; none at 6 B0 (slope ratio ≥ 1/3); S_r about unchanged up to 4 B0 and
# significantly lower at 6 B0, both judged by the mean difference from zero field's over
# the loading branch against the seeds' spread; panel b, "the particles carrying the
# misaligned magnetic moments are strongly rotated towards the external magnetic field"
# (the snapshot's state, 6 B0 at 30 %: those whose anchored moment points against x turned
# by more than 30° on average and three times as much as the others, their moments' x
# component raised by the turn; `checks` gives the numbers).
#
# Run: `python demos/fig09_cov_alternating_Bx.py`
# (quick: fields 0, 1, 3 B0 for free, 0, 6, 10 B0 for cov), `--full` (the paper's fields and
# ensemble), `--tiny` (tests: zero and the weakest field only).

"""Fig. 9 — cov⇆, field parallel to the chains (B_x = 0, 2, 4, 6, 8, 10 B0)."""

# %%
import sys

import numpy as np
from figures_common import FIELDS_COV, by_field, every, field_figure, seed_spread

from ferrofem import rotations
from ferrofem.curves import Estimate, above, below, mean_slope, plateau_ratio

#: "barely changes": forces within this (relative) of zero field's over 0–50 %, S_m and S_r
#: within SAME_ORDER; "less pronounced": the initial slope lower beyond both slopes'
#: one-seed margins (15 % each, so about 26 % lower), the slope ratio higher.
SAME_FORCE = 0.1
SAME_ORDER = 0.05
#: Panel b: "strongly rotated": the misaligned particles' mean rotation above this (degrees)
#: and this many times the aligned ones'.
STRONGLY = (30.0, 3.0)
#: The spread of one member's S_r about the ensemble mean: the zero-field seeds' standard
#: deviation averaged over the loading branch (0.055 on the paper's full sample), at least
#: SAME_ORDER (one seed: no spread measured). S_r at a field is "not influenced strongly"
#: where its mean difference from zero field's is within two of it, FAIL beyond three;
#: "significantly" lower where the mean fall exceeds two, FAIL under one (between: SKIP).


def _apart(table, b, zero, column, window=(0.0, 0.5), relative=True):
    """Largest difference of `column` at field b from zero field's over `window` (NaN: none)."""
    z, lo = table[(zero, column)][0], table[(b, column)][0]
    ok = (np.isfinite(z.mean) & np.isfinite(lo.mean) & (z.strain >= window[0] - 1e-12)
          & (z.strain <= window[1] + 1e-12))
    if relative:
        ok &= z.strain > 0.0  # (zero force at zero strain)
    if not ok.any():
        return float("nan")
    d = lo.mean[ok] - z.mean[ok]
    return float(np.max(np.abs(d / z.mean[ok]) if relative else np.abs(d)))


def _misaligned_turned(st) -> tuple[bool | None, str]:
    """Panel b's verdict and detail from a state (moments, rotation vectors); field ∥ +x.

    A particle's anchored moment direction is a = Rᵀ m/|m| (R its rotation); it is
    misaligned where a_x < 0.
    """
    m, rot = np.asarray(st["moments"], dtype=float), np.asarray(st["rot"], dtype=float)
    n = m / np.linalg.norm(m, axis=1)[:, None]
    a = np.einsum("pji,pj->pi", rotations.expm_many(rot), n)
    angle = np.degrees(np.linalg.norm(rot, axis=1))
    mis = a[:, 0] < 0
    if not mis.any() or mis.all():
        return None, f"{int(mis.sum())} of {len(mis)} misaligned: nothing to compare"
    t_mis, t_ok = float(angle[mis].mean()), float(angle[~mis].mean())
    raised = float(np.mean(n[mis, 0] - a[mis, 0]))
    ok = bool(t_mis > STRONGLY[0] and t_mis > STRONGLY[1] * t_ok and raised > 0)
    return ok, (f"{int(mis.sum())} of {len(mis)} misaligned turned {t_mis:.1f}° on average, "
                f"the others {t_ok:.1f}°; their moments' x component raised by {raised:.2f}")


def _mean_fall(table, b, zero) -> float:
    """Zero field's S_r minus field b's, averaged over the loading strains both reached."""
    z, lo = table[(zero, "S_r")][0], table[(b, "S_r")][0]
    ok = np.isfinite(z.mean) & np.isfinite(lo.mean)
    return float(np.mean(z.mean[ok] - lo.mean[ok])) if ok.any() else float("nan")


def checks(demo, table, fields):
    """The paper's statements for this figure, in numbers (Sec. III B, Fig. 9 caption).

    2 B0: "the behavior barely changes" (forces within 10 % over 0–50 %, S_m "still very
    similar", within 0.05); 4 B0: "the steep increase at low strains as well as the
    superelastic plateau become less pronounced" (initial slope lower beyond the margins, slope
    ratio higher); from 6 B0: "the superelastic features vanish altogether" (ratio ≥ 1/3);
    S_r "not influenced strongly as long as B_x ≲ 4 B0", beyond "it significantly
    decreases" (the mean difference over loading against the seeds' spread σ, above). A
    field without a member makes its statement a SKIP.
    """
    zero = fields[0]
    paper = demo.paper_fields  # the mode may run a subset; `table` has them all
    r = {b: plateau_ratio(table[(b, "force")][0]) if b in fields else np.nan for b in paper}
    demo.check("a plateau at zero field", bool(r[zero] < 1 / 3) if np.isfinite(r[zero])
               else None, f"ratio {r[zero]:.3f}")
    have = [b for b in fields if np.isfinite(table[(b, "force")][0].mean).any()]

    def missing(b):
        return f"{b:g} B0 not computed"

    if 2.0 in paper:
        d, dm = (_apart(table, 2.0, zero, "force"),
                 _apart(table, 2.0, zero, "S_m", relative=False))
        demo.check(f"at B_x = 2 the behaviour barely changes (forces within {SAME_FORCE:.0%} "
                   f"of zero field's over 0–50 %, S_m within {SAME_ORDER})",
                   bool(d < SAME_FORCE and dm < SAME_ORDER) if 2.0 in have else None,
                   f"forces {d:.3f} apart, S_m {dm:.3f}" if 2.0 in have else missing(2.0))
    if 4.0 in paper:
        k = {b: Estimate([mean_slope(table[(b, "force")][0], 0.0, 0.02)]) for b in (zero, 4.0)}
        ok = None
        if 4.0 in have:
            lower = below(k[4.0], k[zero])
            ok = False if lower is False or r[4.0] <= r[zero] else lower
        demo.check("at B_x = 4 the steep start and the plateau less pronounced (initial slope "
                   "lower, slope ratio higher)", ok,
                   f"initial slope {k[zero]:.4g} -> {k[4.0]:.4g} F0, ratio {r[zero]:.3f} -> "
                   f"{r[4.0]:.3f}" if 4.0 in have else missing(4.0))
    statement = "the plateau is gone at B_x = 6 (slope ratio >= 1/3)"
    if 6.0 in have:
        demo.check(statement, above(Estimate([r[6.0]]), 1 / 3), f"ratio {r[6.0]:.3f}")
    else:
        demo.check(statement, None, missing(6.0))
    z = table[(zero, "S_r")][0]
    sigma = seed_spread(z, SAME_ORDER)
    weak = [x for x in (2.0, 4.0) if x in paper]
    if weak:
        d = {x: _mean_fall(table, x, zero) for x in weak}
        told = [None if 2 * sigma <= abs(v) <= 3 * sigma else bool(abs(v) < 2 * sigma)
                for v in d.values() if np.isfinite(v)]
        demo.check("S_r not influenced strongly up to B_x = 4 (mean difference from zero "
                   "field's within 2σ, the seeds' spread)", every(told, len(told) < len(d)),
                   "mean fall " + by_field(d) + f"; σ = {sigma:.3f}")
    if 6.0 in paper:
        fall = _mean_fall(table, 6.0, zero)
        verdict = None if sigma <= fall <= 2 * sigma else bool(fall > 2 * sigma)
        demo.check("S_r significantly lower at B_x = 6 (mean fall below zero field's over 2σ)",
                   verdict if 6.0 in have else None,
                   f"mean fall {fall:.3f}, σ = {sigma:.3f}" if 6.0 in have else missing(6.0))
    statement = (f"at B_x = 6, 30 %: the misaligned particles strongly rotated towards the "
                 f"field (mean > {STRONGLY[0]:g}° and > {STRONGLY[1]:g}× the others', "
                 "their moments turned towards +x)")
    st = demo.state("cov-alternating", 0.3, (6.0, 0.0, 0.0)) if 6.0 in paper else None
    if st is None:
        demo.check(statement, None, "no state of 6 B0 at 30 %")
    else:
        demo.check(statement, *_misaligned_turned(st))


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    return field_figure("fig09", "cov-alternating", "x", FIELDS_COV, (6.0, 0.3), __doc__, argv,
                        checks)


if __name__ == "__main__":
    sys.exit(main())
