# %% [markdown]
# # Fig. 10 — free system, field perpendicular to the chains (B_y = 0, 1, 2, 3 B0)
#
# The paper: the perpendicular field turns the moments, lowers the initial slope, and at
# B_y = 3 B0 removes all superelastic nonlinearities (snapshot: B_y = 2, unstretched, many
# moments already flipped). Checked: (1) the initial slope falls with the field; (2) no
# plateau at B_y = 3 (slope ratio ≥ 1/3).
#
# Run: `python demos/fig10_free_By.py`
# (quick: fields 0, 1, 3 B0 for free, 0, 6, 10 B0 for cov), `--full` (the paper's fields and
# ensemble), `--tiny` (tests: zero and the weakest field only).

"""Fig. 10 — free system, field perpendicular to the chains (B_y = 0, 1, 2, 3 B0)."""

# %%
import sys

import numpy as np
from figures_common import FIELDS_FREE, field_figure, mean_slope, plateau_ratio


def checks(demo, table, fields):
    """The paper's statements for this figure, in numbers."""
    k0, k1 = (mean_slope(table[(b, "force")][0], 0.0, 0.02) for b in (fields[0], fields[-1]))
    demo.check(f"the initial slope is lower at B_y = {fields[-1]:g} than at 0", bool(k1 < k0),
               f"{k0:.4g} -> {k1:.4g} F0")
    r = plateau_ratio(table[(fields[-1], "force")][0])
    demo.check(f"no plateau at B_y = {fields[-1]:g} (slope ratio >= 1/3)",
               bool(r >= 1 / 3) if np.isfinite(r) else None, f"ratio {r:.3f}")


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    return field_figure("fig10", "free", "y", FIELDS_FREE, (2.0, 0.0), __doc__, argv,
                        checks)


if __name__ == "__main__":
    sys.exit(main())
