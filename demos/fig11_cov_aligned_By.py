# %% [markdown]
# # Fig. 11 — cov⇉, field perpendicular to the chains (B_y = 0, 2, 4, 6, 8, 10 B0)
#
# The paper: the field rotates the particles (moments anchored) towards y, weakening the
# attraction along the stretching axis, and the plateau is gradually removed. Checked: a
# plateau at zero field, and the slope ratio grows with the field (gone at the largest),
# larger at each stronger field beyond the one-seed margins ("gradual"; SKIP while one
# of the paper's fields is missing).
# Panels c, d: "already a moderate magnetic field strength can maintain a state of global
# polar magnetic order up to the maximum elongation" (S_m at a moderate field, the weakest
# computed of 2 and 4 B0 — the text: "a field of B_y = 2 B0 is already quite successful" —
# stays above 0.9 on loading, where zero field's falls below it; a SKIP where zero field's
# does not, as in the quick mode's 60 %, or where no moderate field is computed: the
# largest field's value is then shown), and "a strong field removes this large
# drop [of S_r] so that a relatively constant intermediate level of structural order
# remains" (S_r's fall on loading, its largest minus its smallest value, under half of zero
# field's). "A stiffening of the stress-strain behavior beyond the superelastic plateau, as in
# the case of a parallel external magnetic field, however, cannot be observed": the largest
# field's mean slope from 50 % on not above zero field's beyond the one-seed margins (the
# rule of Fig. 8's stiffening, negated; SKIP on a protocol shorter than 80 %). Panel a:
# "the superelasticity … can again be deactivated by a perpendicular external magnetic
# field, but only at significantly higher field strengths" than for free (Fig. 10): cov⇉
# keeps its plateau (slope ratio below 1/3 beyond the one-seed margin) at a field stronger
# than the weakest that removes free's (its ratio above 1/3), a FAIL where cov⇉'s is
# removed at a field no stronger than that; "significantly" is not quantified (any stronger
# field). And "stronger fields do not significantly increase the effect" of the moderate
# field: at every stronger field the smallest S_m on loading lies at most a quarter of the
# moderate field's gain (its smallest S_m minus zero field's) above the moderate field's;
# as S_m ≤ 1, a moderate field within that quarter of 1 decides it for the fields not
# computed too.
#
# Run: `python demos/fig11_cov_aligned_By.py`
# (quick: fields 0, 1, 3 B0 for free, 0, 6, 10 B0 for cov), `--full` (the paper's fields and
# ensemble), `--tiny` (tests: zero and the weakest field only).

"""Fig. 11 — cov⇉, field perpendicular to the chains (B_y = 0, 2, 4, 6, 8, 10 B0)."""

# %%
import sys

import numpy as np
from figures_common import (
    FIELDS_COV,
    FIELDS_FREE,
    by_field,
    field_figure,
    gradually_removed,
    no_stiffening,
    plateau_removed,
)

from ferrofem.curves import Estimate, above, below, plateau_ratio


def checks(demo, table, fields):
    """The paper's statements for this figure, in numbers."""
    ratios = {b: plateau_ratio(table[(b, "force")][0]) for b in fields}
    r0, r1 = ratios[fields[0]], ratios[fields[-1]]
    known = np.isfinite(r0) and np.isfinite(r1)
    demo.check("a plateau at zero field", bool(r0 < 1 / 3) if known else None, f"{r0:.3f}")
    demo.check(f"the plateau is removed by B_y = {fields[-1]:g} (ratio grows, >= 1/3)",
               plateau_removed(r0, r1) if known else None,
               by_field(ratios))
    moderate = [x for x in (2.0, 4.0) if x in fields
                and np.isfinite(table[(x, "S_m")][0].mean).any()]
    b = moderate[0] if moderate else fields[-1]
    s0, s1 = table[(fields[0], "S_m")][0], table[(b, "S_m")][0]
    ok = np.isfinite(s0.mean) & np.isfinite(s1.mean)
    statement = ("already at a moderate field (2 or 4 B0) S_m above 0.9 up to the largest "
                 "strain, not at 0")
    if not moderate:
        m1 = s1.mean[ok].min() if ok.any() else float("nan")
        demo.check(statement, None, f"2 and 4 B0 not computed (smallest S_m at {b:g} B0: "
                   f"{m1:.3f})")
    elif ok.any():
        m0, m1, top = s0.mean[ok].min(), s1.mean[ok].min(), s1.strain[ok].max()
        detail = (f"smallest S_m {m1:.3f} at {b:g} B0 against {m0:.3f} at 0, to "
                  f"{100 * top:.0f} %")
        untold = m1 > 0.9 and m0 >= 0.9  # zero field's order has not fallen yet
        if untold:
            detail += ": zero field's S_m not below 0.9 by then, the strain too short to tell"
        demo.check(statement, None if untold else bool(m1 > 0.9), detail)
    else:
        demo.check(statement, None, "no data")
    b = fields[-1]  # "a strong field removes this large drop"
    t0, t1 = table[(fields[0], "S_r")][0], table[(b, "S_r")][0]
    ok = np.isfinite(t0.mean) & np.isfinite(t1.mean)
    statement = f"S_r's drop on loading at B_y = {b:g} under half of zero field's"
    if ok.any():
        d0, d1 = np.ptp(t0.mean[ok]), np.ptp(t1.mean[ok])
        demo.check(statement, bool(d1 < d0 / 2),
                   f"largest minus smallest S_r {d1:.3f} against {d0:.3f}")
    else:
        demo.check(statement, None, "no data")
    passed, detail = no_stiffening(table[(fields[0], "force")][0],
                                   table[(fields[-1], "force")][0])
    demo.check(f"no stiffening beyond the plateau at B_y = {fields[-1]:g} (mean slope from "
               "50 % on not above zero field's beyond the one-seed margins)", passed, detail)
    passed, detail = gradually_removed(demo, ratios)
    demo.check("the plateau removed gradually (the slope ratio larger at each stronger "
               "field, beyond the one-seed margins)", passed, detail)
    passed, detail = later_than_free(demo, ratios, table[(fields[0], "force")][0].strain)
    demo.check("superelasticity deactivated only at higher field strengths than for free "
               "(cov⇉'s plateau kept at a field stronger than one that removes free's)",
               passed, detail)
    passed, detail = no_further_order(table, fields)
    demo.check("stronger fields than a moderate one (2 or 4 B0) do not significantly raise "
               f"S_m (its smallest value at most {FURTHER:g} of the moderate field's gain "
               "above the moderate field's)", passed, detail)


#: "stronger fields do not significantly increase the effect": a rise of the smallest S_m
#: above the moderate field's by more than this share of the moderate field's own gain.
FURTHER = 0.25


def no_further_order(table, fields) -> tuple[bool | None, str]:
    """Whether the fields stronger than the moderate one raise the smallest S_m no further.

    The moderate field: the weaker computed of 2 and 4 B0. True if every stronger field's
    smallest S_m on loading lies at most `FURTHER` of the moderate field's gain over zero
    field above the moderate field's, where the stronger fields not computed are bounded by
    S_m ≤ 1; False if a computed one lies further above; None without a moderate field,
    where it gains nothing, or where a stronger field not computed could still decide. A
    member short of zero field's largest strain counts as not computed, and every minimum
    is taken up to that strain. Also the detail.
    """
    def branch(b):  # a field's S_m on loading and the largest strain it has (NaN: none)
        lo = table.get((b, "S_m"), (None,))[0]
        ok = np.isfinite(lo.mean) if lo is not None else np.zeros(1, bool)
        return lo, (float(lo.strain[ok].max()) if ok.any() else float("nan"))

    # a member that has not reached zero field's largest strain counts as not computed;
    # every minimum is taken up to that strain, so that all compare the same range
    top = branch(fields[0])[1]
    low = {}
    for b in fields:
        lo, reach = branch(b)
        sel = np.isfinite(lo.mean) & (lo.strain <= top + 1e-9) if reach >= top - 1e-9 else None
        low[b] = float(lo.mean[sel].min()) if sel is not None and sel.any() else float("nan")
    moderate = [b for b in (2.0, 4.0) if np.isfinite(low.get(b, np.nan))]
    if not moderate or not np.isfinite(low[fields[0]]):
        return None, f"2 and 4 B0 not computed (smallest S_m {by_field(low)})"
    b = moderate[0]
    gain = low[b] - low[fields[0]]
    detail = f"smallest S_m {by_field(low)}"
    if gain <= 0:
        return None, f"{b:g} B0 raises no order over zero field's: {detail}"
    tol = FURTHER * gain
    stronger = [x for x in fields if x > b]
    rises = {x: low[x] - low[b] for x in stronger if np.isfinite(low[x])}
    detail += f"; a rise over {b:g} B0's above {tol:.3f} would be significant"
    if any(r > tol for r in rises.values()):
        return False, detail
    if len(rises) < len(stronger) and 1.0 - low[b] > tol:
        return None, detail
    if len(rises) < len(stronger):
        detail += f" (S_m ≤ 1 bounds the others' rise by {1 - low[b]:.3f})"
    return True, detail


def later_than_free(demo, ratios: dict, grid) -> tuple[bool | None, str]:
    """cov⇉'s plateau kept at a stronger field than the weakest that removes free's.

    Free's members under B_y (`FIELDS_FREE`, as Fig. 10 runs them); a plateau is removed
    where the slope ratio lies above 1/3 and kept where below it, beyond the one-seed
    margins. True if cov⇉ keeps its plateau at a field stronger than the weakest removing
    free's; False if cov⇉'s is removed at a field no stronger than that; None otherwise
    (the fields that decide not computed). Also the detail.
    """
    free = {b: plateau_ratio(demo.curves("free", "force", (0.0, b, 0.0), grid=grid)[0])
            for b in FIELDS_FREE[1:]}
    removes = [b for b, r in free.items() if np.isfinite(r) and above(Estimate([r]), 1 / 3)]
    kept = [b for b, r in ratios.items() if np.isfinite(r) and below(Estimate([r]), 1 / 3)]
    gone = [b for b, r in ratios.items() if np.isfinite(r) and above(Estimate([r]), 1 / 3)]
    detail = f"free {by_field(free)}; cov⇉ {by_field(ratios)}"
    if not removes:
        return None, f"no field computed removes free's plateau ({detail})"
    b_free = min(removes)
    if any(b <= b_free for b in gone):
        return False, f"cov⇉'s removed at {min(gone):g} B0, free's at {b_free:g} B0: {detail}"
    if any(b > b_free for b in kept):
        return True, (f"cov⇉'s kept at {max(kept):g} B0, free's removed at {b_free:g} B0: "
                      f"{detail}")
    return None, f"no cov⇉ field above {b_free:g} B0 keeps or removes it clearly: {detail}"


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    return field_figure("fig11", "cov-aligned", "y", FIELDS_COV, (10.0, 0.0), __doc__, argv,
                        checks)


if __name__ == "__main__":
    sys.exit(main())
