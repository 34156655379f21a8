# %% [markdown]
# # Fig. 4 — stretched samples: free at 35 %, cov⇉, cov⇆ and unmag at 100 %
#
# Snapshots of the first loading (quick mode: the largest strain it reaches, 60 %, instead
# of 100 %). Free: moments flipped towards perpendicular directions (flip events); cov and
# unmag: the particles (axes shown for unmag) rotate under the inhomogeneous stresses. The
# caption's statements checked (margins as in Fig. 3, over the seeds' states): free at 35 %
# has about half of its moments flipped (30–70 % with |n_x| < 0.7) and, the caption's
# "about half of the particles are detached from the chains", about half of its particles
# with their nearest neighbour off the chain axis (30–70 % with |r̂_x| < cos 45°;
# unstretched every neighbour lies along it); cov⇉ and cov⇆ at 100 %
# show significant particle rotations (mean angle > 10°), and unmag "a similar pattern"
# (its mean angle within a factor 1.5 of theirs). The text: "these particle rotations,
# however, do not apparently lead to a configuration that minimizes the magnetic
# interaction energy": at the stretched positions, the dipole energy the rotations gain
# (the moments as they are against the moments as unstretched) is under half of what
# turning the moments freely to their lowest energy would gain
# (`ferrofem.magnetics.search_directions`); above 90 % of it, the rotations would minimise
# it (FAIL). The quick mode ends at 60 %: the statements at 100 % are SKIPs there.
#
# Run: `python demos/fig04_snapshots_stretched.py` (quick), `--full`, `--tiny` (tests).

"""Fig. 4 — stretched samples: free at 35 %, cov⇉, cov⇆ and unmag at 100 %."""

# %%
import sys

import numpy as np
from figures_common import LABELS, Demo, detached_share, parser, pyplot, snapshot

from ferrofem import curves
from ferrofem.curves import Estimate

SYSTEMS = ("free", "cov-aligned", "cov-alternating", "unmag")


#: "about half of the particles are detached ..., their magnetic moments having performed
#: a flip": a moment counts as flipped when |n_x| < 0.7 (more than 45° off the chain axis);
#: "about half" as 30–70 % of them.
FLIPPED_NX = 0.7
HALF = (0.3, 0.7)
#: "significant particle rotations" at 100 %: a mean rotation angle above 10°; unmag's
#: "similar pattern": its mean angle within a factor 1.5 of the cov systems'.
SIGNIFICANT_DEG = 10.0
SIMILAR = 1.5
#: "do not … minimize the magnetic interaction energy": the rotations gain under this share
#: of the dipole energy a free turn of the moments would (FAIL above `MINIMISED`).
NOT_MINIMISED, MINIMISED = 0.5, 0.9
#: random starts of the lowest-energy search (besides the all-+x one): on the full sample
#: the starts' lowest energies differ by under 3 %.
SEARCH_STARTS = 2


def magnetic_gain(unstretched, stretched) -> float:
    """The share of the available dipole energy the particle rotations gain.

    At the stretched positions x: (E(x, m₀) − E(x, m)) / (E(x, m₀) − E_min(x)), m₀ the
    moments of the unstretched state (the rotations since undone), m the stretched ones,
    E_min the lowest energy over free moment directions of the same magnitude (no field).
    NaN where nothing is to gain (no moments).
    """
    from ferrofem import magnetics

    x = np.asarray(stretched["centers"]) + np.asarray(stretched["U"])
    m, m0 = np.asarray(stretched["moments"]), np.asarray(unstretched["moments"])
    size = float(np.linalg.norm(m, axis=1).mean())
    if size == 0.0:
        return float("nan")
    e, e0 = magnetics.dipole_energy(x, m), magnetics.dipole_energy(x, m0)
    _, energies = magnetics.search_directions(x, size, starts=SEARCH_STARTS)
    room = e0 - min(min(energies), e)
    return float((e0 - e) / room) if room > 0 else float("nan")


def _mean_angle(st) -> float:
    return float(np.degrees(np.linalg.norm(np.asarray(st["rot"]), axis=1)).mean())


def checks(demo, states, top: float, gains=None) -> None:
    """The caption's statements, for `demo.check`, over the seeds' states.

    Args:
        demo: has ``check(statement, passed, detail)``.
        states: {system: [state at the figure's strain, one per seed computed]}.
        top: the largest strain of the protocol.
        gains: {cov system: [`magnetic_gain` per seed]} at the figure's strain (None: not
            measured).
    """
    def fraction(st):
        m = np.asarray(st["moments"])
        return float((np.abs(m[:, 0]) / np.linalg.norm(m, axis=1) < FLIPPED_NX).mean())

    f = Estimate([fraction(st) for st in states["free"]])
    demo.check(f"free at 35 %: about half of the moments flipped away from the chain axis "
               f"(|n_x| < {FLIPPED_NX}: {HALF[0]:.0%}–{HALF[1]:.0%} of them)",
               curves.inside(f, *HALF) if top >= 0.35 else None,
               f"fraction {f:.3g} over {f.n} seed(s)")
    d = Estimate([detached_share(st) for st in states["free"]])
    demo.check(f"free at 35 %: about half of the particles detached (nearest neighbour off "
               f"the chain axis, |r̂_x| < cos 45°: {HALF[0]:.0%}–{HALF[1]:.0%} of them)",
               curves.inside(d, *HALF) if top >= 0.35 else None,
               f"fraction {d:.3g} over {d.n} seed(s)")
    angle = {s: Estimate([_mean_angle(st) for st in states[s]]) for s in SYSTEMS[1:]}
    for s in ("cov-aligned", "cov-alternating"):
        demo.check(f"{LABELS[s]} at 100 %: significant particle rotations (mean angle > "
                   f"{SIGNIFICANT_DEG:g}°)",
                   curves.above(angle[s], SIGNIFICANT_DEG) if top >= 1.0 else None,
                   f"mean {angle[s]:.3g}°" if top >= 1.0 else f"the protocol ends at {top:.0%}")
    cov = Estimate([_mean_angle(st) for s in ("cov-aligned", "cov-alternating")
                    for st in states[s]])
    r = curves.quotient(angle["unmag"], cov)
    ok = curves.inside(r, 1 / SIMILAR, SIMILAR) if top >= 1.0 else None
    demo.check(f"unmag at 100 %: rotations similar to cov⇉'s and cov⇆'s although unmagnetised "
               f"(mean angles within a factor {SIMILAR:g})", ok,
               f"unmag {angle['unmag']:.3g}°, cov {cov:.3g}°: ratio {r:.3g}"
               + ("" if top >= 1.0 else f"; the protocol ends at {top:.0%}"))
    gain = {s: Estimate((gains or {}).get(s, [])) for s in ("cov-aligned", "cov-alternating")}
    ok = [True if curves.below(g, NOT_MINIMISED) else
          (False if curves.above(g, MINIMISED) else None) for g in gain.values()]
    demo.check(f"cov⇉, cov⇆ at 100 %: the rotations do not minimise the magnetic energy "
               f"(they gain under {NOT_MINIMISED:.0%} of the dipole energy a free turn of the "
               f"moments would)",
               (False if False in ok else (True if all(ok) else None)) if top >= 1.0 else None,
               ", ".join(f"{LABELS[s]} {g:.2g}" for s, g in gain.items())
               + ("" if top >= 1.0 else f"; the protocol ends at {top:.0%}"))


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

    seeds = {s: [demo.state(s, at[s], seed=k) for k in demo.mode.seeds] for s in SYSTEMS}
    gains = {}
    for s in ("cov-aligned", "cov-alternating"):
        starts = [demo.state(s, 0.0, seed=k) for k in demo.mode.seeds]
        gains[s] = [magnetic_gain(a, b) for a, b in zip(starts, seeds[s], strict=True)
                    if a is not None and b is not None and top >= 1.0]
    checks(demo, {s: [x for x in v if x is not None] for s, v in seeds.items()}, top, gains)
    return demo.finish()


if __name__ == "__main__":
    sys.exit(main())
