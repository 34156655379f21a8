# %% [markdown]
# # Fig. 2 — equilibrated samples, free and cov⇉
#
# The same particle placement equilibrated with free moments (a) and with moments anchored
# along +x (cov⇉, b), with a cut perpendicular to the chains (inset: y–z positions coloured
# by the sign of m_x). The paper's statements checked here: in the free system the moments
# "tend to align parallel to the chain axis" (checked inside the chains; the chain ends,
# with a neighbour on one side only, are reported), head to tail within a chain (one sign
# per chain), and different chains can be aligned oppositely; in cov⇉ every moment points
# along +x.
#
# Run: `python demos/fig02_snapshots_equilibrated.py` (quick), `--full`, `--tiny` (tests).
# The ParaView files of every run (particles.pvd, matrix_series.xdmf) are in the ensemble
# directory for renderings with the matrix.

"""Fig. 2 — equilibrated samples, free and cov⇉."""

# %%
import sys

import numpy as np
from figures_common import Demo, cross_section, parser, pyplot, snapshot

from ferrofem.magnetics import dipole_derivatives


def chains(st):
    """The chains (particles sharing y, z in the reference), each as indices sorted along x."""
    c = np.asarray(st["centers"])
    keys = {}
    for p in range(len(c)):
        key = (round(float(c[p, 1]), 6), round(float(c[p, 2]), 6))
        keys.setdefault(key, []).append(p)
    return [np.array(sorted(idx, key=lambda p: c[p, 0])) for idx in keys.values()]


def chain_signs(st):
    """Per chain, the signs of m_x."""
    m = np.asarray(st["moments"])
    return [np.sign(m[idx, 0]) for idx in chains(st)]


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    args = parser(__doc__).parse_args(argv)
    demo = Demo("fig02", args)
    demo.run(demo.members(["free", "cov-aligned"]))
    box = demo.mode.scene.matrix.size
    states = {s: demo.state(s, 0.0) for s in ("free", "cov-aligned")}
    absent = [s for s, v in states.items() if v is None]
    if absent:
        demo.missing("equilibrated states", absent)
        if len(absent) == len(states):
            return demo.finish()
    if demo.comm.rank == 0:
        for s, st in states.items():
            if st is None:
                continue
            x = st["centers"] + st["U"]
            np.savetxt(demo.out / f"fig02_{s}.csv", np.hstack([x, st["moments"], st["rot"]]),
                       delimiter=",", header="x,y,z,mx,my,mz,rx,ry,rz", comments="")

    plt = pyplot()
    fig = plt.figure(figsize=(9, 4))
    for k, (s, title) in enumerate((("free", "(a) free"), ("cov-aligned", "(b) cov ⇉"))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        snapshot(ax, states[s], f"{title}, equilibrated", box=box)
        if states[s] is not None:
            inset = fig.add_axes([0.05 + 0.5 * k, 0.68, 0.12, 0.25])
            cross_section(inset, states[s])
    fig.suptitle(f"Fig. 2 ({demo.mode.name})", fontsize=9)
    demo.save_figure(fig, "fig02_snapshots_equilibrated")

    if states["free"] is not None:
        free_checks(demo, states["free"])
    if states["cov-aligned"] is not None:
        cov_checks(demo, states["cov-aligned"])
    return demo.finish()


def cov_checks(demo, st) -> None:
    """cov⇉'s equilibrated state: every moment along +x (anchored along the chains)."""
    mc = np.asarray(st["moments"])
    size = np.linalg.norm(mc, axis=1)
    some = size > 0  # (not NaN, not zero: a moment with a direction)
    statement = "cov⇉: every moment along +x (n_x > 0.9)"
    if not some.any():
        demo.check(statement, None, f"no moment with a direction (of {len(size)})")
        return
    n_x = (mc[some, 0] / size[some]).min()
    without = int((~some).sum())
    # the others may still contradict it; they cannot confirm it for the ones without
    demo.check(statement, False if n_x <= 0.9 else None if without else True,
               f"smallest n_x {n_x:.3f}"
               + (f"; {without} of {len(size)} without a direction" if without else ""))


def free_checks(demo, st) -> None:
    """The free system's equilibrated state: head to tail along the chains, both senses."""
    mf = np.asarray(st["moments"])
    nx = np.abs(mf[:, 0]) / np.linalg.norm(mf, axis=1)
    # A free moment feels no elastic torque: at equilibrium it lies along its local field,
    # the other particles' dipole field b_i = −∂E/∂m_i (Fig. 2 is at zero external field).
    # Where a moment leaves the chain axis, the field there says why.
    x = np.asarray(st["centers"]) + np.asarray(st["U"])
    _, gm, *_ = dipole_derivatives(x, mf)
    b = -gm
    bn = np.linalg.norm(b, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):  # (a particle alone: NaN, below)
        cos = np.einsum("ij,ij->i", mf, b) / (np.linalg.norm(mf, axis=1) * bn)
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    # The paper (Sec. III): "within the particles constituting one chain, the magnetic moments
    # tend to align parallel to the chain axis". Checked on the chains' interior; a chain-end
    # moment has a neighbour on one side only, and its field is weaker and tilted (reported).
    ends = np.zeros(len(nx), dtype=bool)
    for idx in chains(st):
        ends[idx[[0, -1]]] = True
    inner = ~ends
    tilted = ends & (nx < 0.9)
    detail = (f"smallest |n_x| inside the chains {nx[inner].min():.3f}" if inner.any()
              else "no chain has an interior")
    detail += f"; chain ends: {int(tilted.sum())} of {int(ends.sum())} below 0.9"
    if tilted.any():
        rel = bn[tilted] / np.median(bn)
        bx = np.abs(b[tilted, 0]) / bn[tilted]
        detail += (f" (smallest {nx[ends].min():.3f}), where the local field is "
                   f"{rel.min():.2f}–{rel.max():.2f} of its median strength and "
                   f"|b_x|/|b| = {bx.min():.2f}–{bx.max():.2f}")
    demo.check("free: moments inside the chains along the chains (|n_x| > 0.9)",
               bool(nx[inner].min() > 0.9) if inner.any() else None, detail)
    # the equilibrium condition itself: 1e-3° is far below any tilt a figure shows and far
    # above the solver's tolerance (a residual torque of 1e-10 m B gives 1e-8 rad)
    felt = np.isfinite(angle)  # (a particle alone feels no field: no direction to lie along)
    alone = int((~felt).sum())
    worst = float(angle[felt].max()) if felt.any() else float("nan")
    demo.check("free: every moment along its local dipole field (within 1e-3°)",
               False if worst >= 1e-3 else None if alone else True,
               (f"largest angle {worst:.1e}°" if felt.any() else "no particle feels a field")
               + (f"; {alone} without a dipole field" if alone else ""))
    signs = chain_signs(st)
    uniform = all(abs(sg.sum()) == len(sg) for sg in signs)
    demo.check("free: head to tail within each chain (one sign of m_x per chain)", uniform,
               f"{len(signs)} chains, signs {[int(sg[0]) for sg in signs]}")
    both = len({int(sg[0]) for sg in signs}) == 2
    demo.check("free: chains aligned oppositely occur", both if len(signs) >= 2 else None,
               f"chain signs {[int(sg[0]) for sg in signs]}")


if __name__ == "__main__":
    sys.exit(main())
