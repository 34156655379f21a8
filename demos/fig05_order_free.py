# %% [markdown]
# # Fig. 5 — projected order parameters S̃_m and S̃_r of the free system
#
# Paper Eq. 5: the 2-D nematic tensor of (n∥, n⊥) with n∥ = n̂·x̂ and n⊥ = |n̂ − n∥ x̂|,
# for the moment directions (S̃_m) and the nearest-neighbour vectors (S̃_r), against strain.
# The paper's statements checked here: at zero strain both prefer the chain axis; stretching
# (detachment and flip events) drives them through a minimum, the mixed state (the paper:
# near 35 %); the two are strongly correlated.
#
# Run: `python demos/fig05_order_free.py` (quick), `--full`, `--tiny` (tests).

"""Fig. 5 — projected order parameters S̃_m and S̃_r of the free system."""

# %%
import sys

import numpy as np
from figures_common import Demo, parser, pyplot

COLUMNS = ("S_m_tilde", "S_r_tilde")


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    args = parser(__doc__).parse_args(argv)
    demo = Demo("fig05", args)
    demo.run(demo.members(["free"]))
    grid = demo.grid()
    table = {c: demo.curves("free", c, grid=grid) for c in COLUMNS}
    demo.save_curves("fig05_order_free", table)

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.4), sharey=True)
    for ax, c, title in zip(axes, COLUMNS, ("magnetic order S̃_m", "structural order S̃_r"),
                            strict=True):
        lo, un = table[c]
        ax.plot(lo.strain, lo.mean, "-", color="tab:red", label="loading")
        ax.plot(un.strain, un.mean, ":", color="tab:red", label="unloading")
        ax.set_xlabel("strain ΔL / L0")
        ax.set_title(title, fontsize=9)
    axes[0].set_ylabel("order parameter")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Fig. 5 ({demo.mode.name}): free system", fontsize=9)
    fig.tight_layout()
    demo.save_figure(fig, "fig05_order_free")

    top = demo.mode.scene.load.max_strain
    sm, sr = table["S_m_tilde"][0], table["S_r_tilde"][0]
    demo.check("at zero strain the chain axis is preferred (S̃_m, S̃_r > 0.5)",
               bool(sm.mean[0] > 0.5 and sr.mean[0] > 0.5),
               f"S̃_m {sm.mean[0]:.3f}, S̃_r {sr.mean[0]:.3f}")
    ok = np.isfinite(sm.mean)
    if ok.any():
        k = int(np.argmin(sm.mean[ok]))
        e_min, s_min = float(sm.strain[ok][k]), float(sm.mean[ok][k])
        interior = 0 < k < ok.sum() - 1
    else:  # no member computed (--plot-only)
        e_min = s_min = float("nan")
        interior = False
    demo.check("S̃_m passes through a minimum (the mixed state) while stretching",
               bool(interior and s_min < sm.mean[0] - 0.05) if top >= 0.3 else None,
               f"minimum {s_min:.3f} at {e_min:.2f} strain (paper: ≈ 0.35)")
    both = ok & np.isfinite(sr.mean)
    corr = float(np.corrcoef(sm.mean[both], sr.mean[both])[0, 1]) if both.sum() > 2 else np.nan
    demo.check("S̃_m and S̃_r are strongly correlated (r > 0.5)",
               bool(corr > 0.5) if top >= 0.3 else None, f"r = {corr:.3f}")
    return demo.finish()


if __name__ == "__main__":
    sys.exit(main())
