# %% [markdown]
# # Fig. 8 — cov⇉, field parallel to the chains (B_x = 0, 2, 4, 6, 8, 10 B0)
#
# The paper: the field along the anchored moments leaves the detachment mechanism intact,
# so the superelastic plateau remains at every field. Checked: the plateau (mean slope over
# 10–50 % below a third of the initial slope) at every field.
#
# Run: `python demos/fig08_cov_aligned_Bx.py`
# (quick: fields 0, 1, 3 B0 for free, 0, 6, 10 B0 for cov), `--full` (the paper's fields and
# ensemble), `--tiny` (tests: zero and the weakest field only).

"""Fig. 8 — cov⇉, field parallel to the chains (B_x = 0, 2, 4, 6, 8, 10 B0)."""

# %%
import sys

import numpy as np
from figures_common import FIELDS_COV, by_field, field_figure, plateau_ratio


def checks(demo, table, fields):
    """The paper's statements for this figure, in numbers."""
    ratios = {b: plateau_ratio(table[(b, "force")][0]) for b in fields}
    ok = [r < 1 / 3 for r in ratios.values() if np.isfinite(r)]
    demo.check("the plateau remains at every parallel field (slope ratio < 1/3)",
               bool(all(ok)) if ok else None,
               by_field(ratios))


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    return field_figure("fig08", "cov-aligned", "x", FIELDS_COV, (10.0, 0.35), __doc__, argv,
                        checks)


if __name__ == "__main__":
    sys.exit(main())
