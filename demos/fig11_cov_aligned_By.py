# %% [markdown]
# # Fig. 11 — cov⇉, field perpendicular to the chains (B_y = 0, 2, 4, 6, 8, 10 B0)
#
# The paper: the field rotates the particles (moments anchored) towards y, weakening the
# attraction along the stretching axis, and the plateau is gradually removed. Checked: a
# plateau at zero field, and the slope ratio grows with the field (gone at the largest).
#
# Run: `python demos/fig11_cov_aligned_By.py`
# (quick: fields 0, 1, 3 B0 for free, 0, 6, 10 B0 for cov), `--full` (the paper's fields and
# ensemble), `--tiny` (tests: zero and the weakest field only).

"""Fig. 11 — cov⇉, field perpendicular to the chains (B_y = 0, 2, 4, 6, 8, 10 B0)."""

# %%
import sys

import numpy as np
from figures_common import FIELDS_COV, by_field, field_figure, plateau_ratio


def checks(demo, table, fields):
    """The paper's statements for this figure, in numbers."""
    ratios = {b: plateau_ratio(table[(b, "force")][0]) for b in fields}
    r0, r1 = ratios[fields[0]], ratios[fields[-1]]
    known = np.isfinite(r0) and np.isfinite(r1)
    demo.check("a plateau at zero field", bool(r0 < 1 / 3) if known else None, f"{r0:.3f}")
    demo.check(f"the plateau is removed by B_y = {fields[-1]:g} (ratio grows, >= 1/3)",
               bool(r1 > r0 and r1 >= 1 / 3) if known else None,
               by_field(ratios))


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    return field_figure("fig11", "cov-aligned", "y", FIELDS_COV, (10.0, 0.35), __doc__, argv,
                        checks)


if __name__ == "__main__":
    sys.exit(main())
