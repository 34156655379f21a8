# %% [markdown]
# # Fig. 4 — stretched samples: free at 35 %, cov⇉, cov⇆ and unmag at 100 %
#
# Snapshots of the first loading (quick mode: the largest strain it reaches, 60 %, instead
# of 100 %). Free: moments flipped towards perpendicular directions (flip events); cov and
# unmag: the particles (axes shown for unmag) rotate under the inhomogeneous stresses. The
# numbers checked: free has moments flipped away from the chain axis at 35 % (|n_x| < 0.7),
# and the particles of unmag rotate (largest rotation angle above 1°) by the largest strain.
#
# Run: `python demos/fig04_snapshots_stretched.py` (quick), `--full`, `--tiny` (tests).

"""Fig. 4 — stretched samples: free at 35 %, cov⇉, cov⇆ and unmag at 100 %."""

# %%
import sys

import numpy as np
from figures_common import LABELS, Demo, parser, pyplot, snapshot

SYSTEMS = ("free", "cov-aligned", "cov-alternating", "unmag")


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    args = parser(__doc__).parse_args(argv)
    demo = Demo("fig04", args)
    demo.run(demo.members(SYSTEMS))
    top = demo.mode.scene.load.max_strain
    at = {"free": min(0.35, top), "cov-aligned": min(1.0, top),
          "cov-alternating": min(1.0, top), "unmag": min(1.0, top)}
    states = {s: demo.state(s, at[s]) for s in SYSTEMS}
    absent = [s for s, v in states.items() if v is None]
    if absent:
        demo.missing("stretched states", [f"{s} at {at[s]:g}" for s in absent])
        if len(absent) == len(states):
            return demo.finish()
    plt = pyplot()
    fig = plt.figure(figsize=(10, 7.5))
    for k, s in enumerate(SYSTEMS):
        ax = fig.add_subplot(2, 2, k + 1, projection="3d")
        st = states[s]
        snapshot(ax, st, f"{LABELS[s]} at {float(st['strain'] if st else at[s]):.2f} strain",
                 axes=(s == "unmag"))
        if demo.comm.rank == 0 and st is not None:
            x = st["centers"] + st["U"]
            np.savetxt(demo.out / f"fig04_{s}.csv", np.hstack([x, st["moments"], st["rot"]]),
                       delimiter=",", header="x,y,z,mx,my,mz,rx,ry,rz", comments="")
    fig.suptitle(f"Fig. 4 ({demo.mode.name})", fontsize=9)
    fig.tight_layout()
    demo.save_figure(fig, "fig04_snapshots_stretched")

    if states["free"] is not None:
        mf = np.asarray(states["free"]["moments"])
        nx = np.abs(mf[:, 0]) / np.linalg.norm(mf, axis=1)
        flipped = int((nx < 0.7).sum())
        demo.check("free at 35 %: some moments flipped away from the chain axis (|n_x| < 0.7)",
                   flipped > 0 if top >= 0.35 else None, f"{flipped} of {len(nx)} flipped")
    if states["unmag"] is not None:
        angle = float(np.degrees(np.linalg.norm(states["unmag"]["rot"], axis=1).max()))
        demo.check("unmag: the particles rotate when stretched (largest angle > 1°)",
                   angle > 1.0 if top >= 0.3 else None, f"largest rotation {angle:.2f}°")
    return demo.finish()


if __name__ == "__main__":
    sys.exit(main())
