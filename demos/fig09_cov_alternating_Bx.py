# %% [markdown]
# # Fig. 9 — cov⇆, field parallel to the chains (B_x = 0, 2, 4, 6, 8, 10 B0)
#
# The paper: the particles whose anchored moments point against the field are turned by
# it, distort their chains and their neighbours, and the detachment mechanism is mostly
# deactivated: the plateau is gone at B_x = 6 B0 (snapshot: B_x = 6 at 30 %). Checked: a
# plateau at zero field, none at B_x = 6 (slope ratio ≥ 1/3).
#
# Run: `python demos/fig09_cov_alternating_Bx.py`
# (quick: fields 0, 1, 3 B0 for free, 0, 6, 10 B0 for cov), `--full` (the paper's fields and
# ensemble), `--tiny` (tests: zero and the weakest field only).

"""Fig. 9 — cov⇆, field parallel to the chains (B_x = 0, 2, 4, 6, 8, 10 B0)."""

# %%
import sys

import numpy as np
from figures_common import FIELDS_COV, field_figure

from ferrofem.curves import plateau_ratio


def checks(demo, table, fields):
    """The paper's statements for this figure, in numbers."""
    r0 = plateau_ratio(table[(fields[0], "force")][0])
    demo.check("a plateau at zero field", bool(r0 < 1 / 3) if np.isfinite(r0) else None,
               f"ratio {r0:.3f}")
    b = 6.0 if 6.0 in fields else fields[-1]
    r6 = plateau_ratio(table[(b, "force")][0])
    demo.check(f"the plateau is gone at B_x = {b:g} (slope ratio >= 1/3)",
               bool(r6 >= 1 / 3) if np.isfinite(r6) else None, f"ratio {r6:.3f}")


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    return field_figure("fig09", "cov-alternating", "x", FIELDS_COV, (6.0, 0.3), __doc__, argv,
                        checks)


if __name__ == "__main__":
    sys.exit(main())
