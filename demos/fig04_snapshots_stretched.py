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
# interaction energy. In fact, the primary reason for these rotations is not the magnetic
# interaction between particles, but inhomogeneities in the stiffness": at the stretched
# positions, the dipole energy the cov rotations gain (the moments as they are against the
# moments as unstretched) is no larger than the gain of the rotations the same sample makes
# unmagnetised (unmag's, the stiffness alone, applied to the same unstretched moments):
# their difference, over |E| of the unrotated moments, under 0.1 (FAIL above it, beyond
# the seeds' margins). The detail adds the share of the lowest dipole energy the
# rotations reach (`ferrofem.magnetics.search_directions`, the moments turned freely).
# The quick mode ends at 60 %: the statements at 100 % are SKIPs there.
#
# Run: `python demos/fig04_snapshots_stretched.py` (quick), `--full`, `--tiny` (tests).

"""Fig. 4 — stretched samples: free at 35 %, cov⇉, cov⇆ and unmag at 100 %."""

# %%
import sys

import numpy as np
from figures_common import (
    LABELS,
    SIGNIFICANT_DEG,
    Demo,
    detached_share,
    mean_rotation_deg,
    parser,
    pyplot,
    snapshot,
)

from ferrofem import curves, magnetics
from ferrofem.curves import Estimate
from ferrofem.rotations import expm_many

SYSTEMS = ("free", "cov-aligned", "cov-alternating", "unmag")


#: "about half of the particles are detached ..., their magnetic moments having performed
#: a flip": a moment counts as flipped when |n_x| < 0.7 (more than 45° off the chain axis);
#: "about half" as 30–70 % of them.
FLIPPED_NX = 0.7
HALF = (0.3, 0.7)
#: "significant particle rotations" at 100 %: a mean rotation angle above 10°; unmag's
#: "similar pattern": its mean angle within a factor 1.5 of the cov systems'.
SIMILAR = 1.5
#: "the primary reason for these rotations is not the magnetic interaction": the cov
#: rotations' dipole-energy gain above unmag's rotations' by under this share of |E|.
MAGNETIC = 0.1
#: random starts of the lowest-energy search (besides the all-+x one): on the full sample
#: the starts' lowest energies differ by under 3 %.
SEARCH_STARTS = 2


def magnetic_gains(start, stretched, unmag_start, unmag_stretched) -> dict[str, float]:
    """What the particle rotations do to the dipole energy at the stretched positions x.

    With m₀ the unstretched moments (the rotations since undone), m the stretched ones, and
    m_u = R_u R_u0ᵀ m₀ the unstretched moments turned by the same sample's unmagnetised
    rotations (`rot` of unmag's states, same seed, same particles):

    - ``own``: (E(x, m₀) − E(x, m)) / |E(x, m₀)|, the gain of the rotations made;
    - ``matrix``: (E(x, m₀) − E(x, m_u)) / |E(x, m₀)|, the gain of the stiffness's rotations;
    - ``share``: (E(x, m₀) − E(x, m)) / (E(x, m₀) − E_min(x)), E_min the lowest energy over
      free directions of the same magnitude (no field): how far towards the minimum.

    NaN throughout without moments.
    """
    x = np.asarray(stretched["centers"]) + np.asarray(stretched["U"])
    m, m0 = np.asarray(stretched["moments"]), np.asarray(start["moments"])
    size = float(np.linalg.norm(m, axis=1).mean())
    nan = {"own": float("nan"), "matrix": float("nan"), "share": float("nan")}
    e0 = magnetics.dipole_energy(x, m0)
    if size == 0.0 or e0 == 0.0:
        return nan
    rel = np.einsum("pij,pkj->pik", expm_many(np.asarray(unmag_stretched["rot"])),
                    expm_many(np.asarray(unmag_start["rot"])))
    mu = np.einsum("pij,pj->pi", rel, m0)
    e, eu = magnetics.dipole_energy(x, m), magnetics.dipole_energy(x, mu)
    _, energies = magnetics.search_directions(x, size, starts=SEARCH_STARTS)
    room = e0 - min(min(energies), e)
    return {"own": float((e0 - e) / abs(e0)), "matrix": float((e0 - eu) / abs(e0)),
            "share": float((e0 - e) / room) if room > 0 else float("nan")}


def checks(demo, states, top: float, gains=None) -> None:
    """The caption's statements, for `demo.check`, over the seeds' states.

    Args:
        demo: has ``check(statement, passed, detail)``.
        states: {system: [state at the figure's strain, one per seed computed]}.
        top: the largest strain of the protocol.
        gains: {cov system: [`magnetic_gains` per seed]} at the figure's strain (None: not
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
    angle = {s: Estimate([mean_rotation_deg(st) for st in states[s]]) for s in SYSTEMS[1:]}
    for s in ("cov-aligned", "cov-alternating"):
        demo.check(f"{LABELS[s]} at 100 %: significant particle rotations (mean angle > "
                   f"{SIGNIFICANT_DEG:g}°)",
                   curves.above(angle[s], SIGNIFICANT_DEG) if top >= 1.0 else None,
                   f"mean {angle[s]:.3g}°" if top >= 1.0 else f"the protocol ends at {top:.0%}")
    cov = Estimate([mean_rotation_deg(st) for s in ("cov-aligned", "cov-alternating")
                    for st in states[s]])
    r = curves.quotient(angle["unmag"], cov)
    ok = curves.inside(r, 1 / SIMILAR, SIMILAR) if top >= 1.0 else None
    demo.check(f"unmag at 100 %: rotations similar to cov⇉'s and cov⇆'s although unmagnetised "
               f"(mean angles within a factor {SIMILAR:g})", ok,
               f"unmag {angle['unmag']:.3g}°, cov {cov:.3g}°: ratio {r:.3g}"
               + ("" if top >= 1.0 else f"; the protocol ends at {top:.0%}"))
    cov = ("cov-aligned", "cov-alternating")
    per = {s: (gains or {}).get(s, []) for s in cov}
    extra = {s: Estimate([g["own"] - g["matrix"] for g in per[s]]) for s in cov}
    ok = [curves.below(extra[s], MAGNETIC) for s in cov]
    shown = ", ".join(
        f"{LABELS[s]} {extra[s]:.2g} (own {Estimate([g['own'] for g in per[s]]):.2g}, "
        f"unmag's rotations {Estimate([g['matrix'] for g in per[s]]):.2g}; "
        f"{Estimate([g['share'] for g in per[s]]):.2g} of the way to the lowest energy)"
        for s in cov)
    demo.check(f"cov⇉, cov⇆ at 100 %: the rotations are not driven by the magnetic "
               f"interaction (their dipole-energy gain above that of the unmagnetised "
               f"sample's rotations by under {MAGNETIC:g} of |E|)",
               (False if False in ok else (True if all(ok) else None)) if top >= 1.0 else None,
               shown + ("" if top >= 1.0 else f"; the protocol ends at {top:.0%}"))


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
    if top >= 1.0:
        starts = {s: [demo.state(s, 0.0, seed=k) for k in demo.mode.seeds]
                  for s in ("cov-aligned", "cov-alternating", "unmag")}
        for s in ("cov-aligned", "cov-alternating"):
            gains[s] = [magnetic_gains(*four) for four in
                        zip(starts[s], seeds[s], starts["unmag"], seeds["unmag"], strict=True)
                        if all(st is not None for st in four)]
    checks(demo, {s: [x for x in v if x is not None] for s, v in seeds.items()}, top, gains)
    return demo.finish()


if __name__ == "__main__":
    sys.exit(main())
