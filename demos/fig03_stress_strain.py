# %% [markdown]
# # Fig. 3 — stress–strain curves of the four systems (no field)
#
# Cremer, Löwen and Menzel (2016), Fig. 3: the clamp force F (in F0 = E R²) against the
# strain ΔL/L0 for *free*, *cov⇉*, *cov⇆* and *unmag*, loading solid and unloading dotted.
# The paper's statements checked here:
#
# 1. the magnetised systems show a superelastic plateau: after a steep initial rise the mean
#    slope over 10–50 % strain is below a third of the initial slope; *unmag* does not;
# 2. "in contrast to the other systems" *free* shows considerable hysteresis: its area between
#    loading and unloading is larger than that of *cov⇉*, *cov⇆* and *unmag*;
# 3. *unmag* is reversible: no hysteresis.
#
# Run: `python demos/fig03_stress_strain.py` (quick, a few minutes here),
# `--full` for the paper's ensemble (a cluster job), `--tiny` for the tests.

"""Fig. 3 — stress–strain curves of the four systems (no field)."""

# %%
import sys

import numpy as np
from figures_common import COLOURS, LABELS, Demo, parser, plot_branches, pyplot

from ferrofem.curves import hysteresis_area, mean_slope
from ferrofem.ensemble import branch_difference

SYSTEMS = ("free", "cov-aligned", "cov-alternating", "unmag")
#: Strain window of the plateau check and the "initial" slope window.
PLATEAU = (0.1, 0.5)
INITIAL = (0.0, 0.02)


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    args = parser(__doc__).parse_args(argv)
    demo = Demo("fig03", args)

    # %% compute: one stretch run per system and seed (reused when done)
    demo.run(demo.members(SYSTEMS))

    # %% data: ensemble averages on the common strain grid
    grid = demo.grid()
    table = {s: demo.curves(s, "force", grid=grid) for s in SYSTEMS}
    demo.save_curves("fig03_stress_strain", {LABELS[s]: table[s] for s in SYSTEMS})

    # %% figure
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.2, 3.8))
    for s in SYSTEMS:
        plot_branches(ax, *table[s], LABELS[s], COLOURS[s])
    ax.set_xlabel("strain ΔL / L0")
    ax.set_ylabel("force F / F0")
    ax.set_title(f"Fig. 3 ({demo.mode.name}): loading solid, unloading dotted", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    demo.save_figure(fig, "fig03_stress_strain")

    # %% checks
    top = demo.mode.scene.load.max_strain
    a, b = PLATEAU
    b = min(b, top)
    can_plateau = top >= 0.3
    for s in SYSTEMS:
        lo = table[s][0]
        k0 = mean_slope(lo, *INITIAL)
        kp = mean_slope(lo, a, b)
        if s == "unmag":
            ok = kp >= k0 / 3 if can_plateau else None
            demo.check("unmag has no superelastic plateau (slope over "
                       f"{a:g}–{b:g} ≥ initial/3)", ok, f"initial {k0:.4g}, plateau {kp:.4g}")
        else:
            ok = kp < k0 / 3 if can_plateau else None
            demo.check(f"{LABELS[s]}: superelastic plateau (slope over {a:g}–{b:g} < "
                       "initial/3)", ok, f"initial {k0:.4g}, plateau {kp:.4g} F0")
    area = {s: hysteresis_area(*table[s]) for s in SYSTEMS}
    others = [s for s in SYSTEMS if s != "free"]
    finite = all(np.isfinite(area[s]) for s in SYSTEMS)
    demo.check("free has more hysteresis than every other system (cov⇉, cov⇆, unmag)",
               all(area["free"] > area[s] for s in others) if can_plateau and finite
               else None,
               ", ".join(f"{LABELS[s]} {area[s]:.4g}" for s in SYSTEMS) + " F0")
    scale = max((abs(float(v)) for v in table["unmag"][0].mean if v == v), default=1.0) or 1.0
    # Where the branches part: the member whose loading and unloading particle states differ
    # most (saved states at the same strain), so a FAIL names its particles.
    diffs = [d for d in map(branch_difference, demo.dirs("unmag")) if d is not None]
    where = max(diffs, key=lambda d: d.angle).describe() if diffs else "no unloading states"
    demo.check("unmag is reversible (hysteresis area < 1e-4 × max F × max strain)",
               abs(area["unmag"]) < 1e-4 * scale * top, f"area {area['unmag']:.3g}; {where}")
    return demo.finish()


if __name__ == "__main__":
    sys.exit(main())
