# %% [markdown]
# # Fig. 7 — free system, field parallel to the chains (B_x = 0, 1, 2, 3 B0)
#
# The paper: a parallel field does not impede the detachment mechanism (the moments stay
# along the chains), but it hinders the flip events, so the hysteresis shrinks and a flat
# plateau remains. Checked: (1) the plateau remains at the largest field (mean slope over
# 10–50 % below a third of the initial slope); (2) the hysteresis area at the largest field
# is below that at zero field.
#
# Run: `python demos/fig07_free_Bx.py`
# (quick: fields 0, 1, 3 B0 for free, 0, 6, 10 B0 for cov), `--full` (the paper's fields and
# ensemble), `--tiny` (tests: zero and the weakest field only).

"""Fig. 7 — free system, field parallel to the chains (B_x = 0, 1, 2, 3 B0)."""

# %%
import sys

import numpy as np
from figures_common import FIELDS_FREE, field_figure, hysteresis_area, plateau_ratio


def checks(demo, table, fields):
    """The paper's statements for this figure, in numbers."""
    lo, hi = fields[0], fields[-1]
    r = plateau_ratio(table[(hi, "force")][0])
    demo.check(f"the plateau remains at B_x = {hi:g} (slope ratio < 1/3)",
               bool(r < 1 / 3) if np.isfinite(r) else None, f"ratio {r:.3f}")
    a0, a1 = (hysteresis_area(*table[(b, "force")]) for b in (lo, hi))
    demo.check(f"less hysteresis at B_x = {hi:g} than at {lo:g} (flips hindered)",
               bool(a1 < a0) if np.isfinite(r) else None, f"areas {a0:.4g} -> {a1:.4g}")


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    return field_figure("fig07", "free", "x", FIELDS_FREE, (3.0, 0.35), __doc__, argv,
                        checks)


if __name__ == "__main__":
    sys.exit(main())
