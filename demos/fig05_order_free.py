# %% [markdown]
# # Fig. 5 — projected order parameters S̃_m and S̃_r of the free system
#
# Paper Eq. 5: the 2-D nematic tensor of (n∥, n⊥) with n∥ = n̂·x̂ and n⊥ = |n̂ − n∥ x̂|,
# for the moment directions (S̃_m) and the nearest-neighbour vectors (S̃_r), against strain.
# The paper's statements checked here (margins as in Fig. 3):
# 1. "for vanishing strain, alignment along the initial anisotropy axis is preferred both
#    magnetically and structurally": in the unstretched state the axis component of Eq. 5's
#    tensor, Q̃_∥∥ = ⟨2n∥² − 1⟩, above 0 for the moments and for the nearest-neighbour
#    vectors (S̃ itself, Q̃'s largest eigenvalue, is never negative and is the same for all
#    along x and all across it, so it cannot tell);
# 2. "S̃_m and S̃_r simultaneously decrease and reach a minimum at ≈ 35 %": the minimum of
#    S̃_m at 0.35 ± 0.1 strain, S̃_r's within 0.1 strain of it;
# 3. "where they almost vanish": both minima below 0.2 (from starts of 0.8–1);
# 4. "from there on, both S̃_m and S̃_r increase again": each one's last value more than
#    0.05 above its minimum;
# 5. the two are strongly correlated (r > 0.5 over the loading branch);
# 6. "Finally, at the highest strains, both order parameters again decrease slightly when
#    the lateral contraction of the system squeezes the particles together": each one's
#    last value more than 0.01 (an order parameter's resolution) below its largest at the
#    highest strains (from 120 % on), and "slightly": that fall under half of the rise
#    from the minimum to that largest value (the seeds' estimates); a SKIP on a protocol
#    that ends before 150 %, where the highest strains are not reached;
# 7. "the hysteretic behavior observed for the stress-strain curves … shows up as well in
#    the order parameters": for S̃_m and S̃_r the mean distance between the loading and
#    unloading branches (`ferrofem.curves.loop_gap`, the seeds' estimate) above 0.02; the
#    reversible systems' S̃ loops on the full sample stay under 0.017 per seed;
# 8. "the strain regime where the order parameters change significantly coincides with the
#    position of the superelastic plateau": the minima of S̃_m and S̃_r (the middle of that
#    regime) lie inside each seed's plateau span (`ferrofem.curves.plateau_extent`: the
#    longest run of 5 % windows of the loading curve up to 100 % softer than the gel over
#    100–150 %; `figures_common.inside_plateau`: a FAIL more than a window outside it, or
#    where a seed has no plateau), a SKIP without curves to 150 %.
#
# Run: `python demos/fig05_order_free.py` (quick), `--full`, `--tiny` (tests).

"""Fig. 5 — projected order parameters S̃_m and S̃_r of the free system."""

# %%
import sys

import numpy as np
from figures_common import Demo, inside_plateau, parser, pyplot

from ferrofem import curves, observables
from ferrofem.curves import Estimate

COLUMNS = ("S_m_tilde", "S_r_tilde")


#: Statement 2: the paper's "≈ 35 %" as ± 0.1 strain; "simultaneously" as within 0.1.
MINIMUM = (0.25, 0.45)
TOGETHER = 0.1
#: Statement 3: "almost vanish".
VANISH = 0.2
#: Statement 6: a fall counts above an order parameter's resolution; "the highest strains"
#: from HIGHEST on; "slightly": under SLIGHT of the rise before it.
LATE_FALL = 0.01
HIGHEST = 1.2
SLIGHT = 0.5
#: Statement 7: an order parameter's loop is open above this mean distance between the
#: branches. On the full sample the systems without hysteresis (cov⇉, cov⇆, unmag) have
#: S̃_m and S̃_r loops of 0.000–0.017 per seed (S_m and S_r up to 0.041), free's seeds
#: 0.055–0.100 for S̃_m and 0.042–0.085 for S̃_r (benchmarks/RESULTS.md, "Seed spread of
#: the figure measures").
OPEN_LOOP = 0.02


def late_fall(loading) -> tuple[float, float]:
    """(fall, rise): how far an order parameter falls at the end of its rise.

    fall: its largest value from `HIGHEST` on minus its last value; rise: that largest
    value minus the minimum before it. NaN where the branch does not reach `HIGHEST`.
    """
    ok = np.isfinite(loading.mean)
    v, e = loading.mean[ok], loading.strain[ok]
    late = e >= HIGHEST - 1e-9
    if v.size < 3 or not late.any():
        return float("nan"), float("nan")
    j = int(np.flatnonzero(late)[0] + np.argmax(v[late]))
    return float(v[j] - v[-1]), float(v[j] - v[: j + 1].min())


def preferences(states) -> dict[str, list[float]]:
    """Q̃_∥∥ of the moments and of the nearest-neighbour vectors, one per state (seed)."""
    out = {"S_m_tilde": [], "S_r_tilde": []}
    for st in states:
        x = np.asarray(st["centers"]) + np.asarray(st["U"])
        out["S_m_tilde"].append(observables.axis_preference(st["moments"]))
        out["S_r_tilde"].append(
            observables.axis_preference(observables.nearest_neighbour_vectors(x)))
    return out


def checks(demo, table, members, top: float, starts=None) -> None:
    """Statements 1–8 of the module docstring, for `demo.check`.

    Args:
        demo: has ``check(statement, passed, detail)``.
        table: {column: (loading, unloading)} averaged over the members.
        members: {column: [(loading, unloading), ...]} one pair per member, for the columns
            of `COLUMNS` and (statement 8) ``"force"``; without ``"force"`` statement 8 is a
            SKIP.
        top: the largest strain of the protocol.
        starts: `preferences` of the members' unstretched states (None: none saved).
    """
    statement = ("at zero strain the chain axis is preferred (Q̃_∥∥ = ⟨2n∥² − 1⟩ > 0 for the "
                 "moments and the neighbour vectors)")
    if not starts or not starts["S_m_tilde"]:
        demo.check(statement, None, "no unstretched state saved")
    else:
        pref = {c: Estimate(starts[c]) for c in COLUMNS}
        n = len(starts["S_m_tilde"])
        ok = [curves.above(pref[c], 0.0) for c in COLUMNS]
        demo.check(statement, False if False in ok else (True if all(ok) else None),
                   f"moments {pref['S_m_tilde']:.3f}, neighbours {pref['S_r_tilde']:.3f} "
                   f"({n} seed{'s' if n > 1 else ''})")
    at = {c: Estimate([curves.minimum_at(lo) for lo, _ in members[c]]) for c in COLUMNS}
    low = {c: Estimate([float(np.nanmin(lo.mean, initial=np.nan)) for lo, _ in members[c]])
           for c in COLUMNS}
    enough = top >= MINIMUM[1] + 0.1
    far = "" if enough else f" (the protocol ends at {top:.0%})"
    demo.check(f"S̃_m reaches its minimum at ≈ 35 % ({MINIMUM[0]:.0%}–{MINIMUM[1]:.0%})",
               curves.inside(at["S_m_tilde"], *MINIMUM) if enough else None,
               f"at {at['S_m_tilde']:.3g} strain{far}")
    gap = Estimate([abs(curves.minimum_at(a) - curves.minimum_at(b))
                    for (a, _), (b, _) in zip(members["S_m_tilde"], members["S_r_tilde"],
                                              strict=True)], tolerance=0.0)
    demo.check(f"S̃_m and S̃_r reach their minima together (within {TOGETHER} strain)",
               curves.below(gap, TOGETHER) if enough else None,
               f"S̃_r's at {at['S_r_tilde']:.3g}; apart by {gap:.3g}{far}")
    ok = [curves.below(low[c], VANISH) for c in COLUMNS]
    demo.check(f"at the minimum they almost vanish (S̃_m, S̃_r < {VANISH})",
               (False if False in ok else (True if all(ok) else None)) if enough else None,
               f"S̃_m {low['S_m_tilde']:.3g}, S̃_r {low['S_r_tilde']:.3g}{far}")
    rise = {c: Estimate([curves.recovery(lo) for lo, _ in members[c]]) for c in COLUMNS}
    ok = [curves.above(rise[c], 0.05) for c in COLUMNS]
    demo.check("S̃_m and S̃_r increase again after their minima (last value > 0.05 above it)",
               (False if False in ok else (True if all(ok) else None)) if enough else None,
               f"rise S̃_m {rise['S_m_tilde']:.3g}, S̃_r {rise['S_r_tilde']:.3g}{far}")
    pairs = {c: [late_fall(lo) for lo, _ in members[c]] for c in COLUMNS}
    fall = {c: Estimate([f for f, _ in pairs[c]]) for c in COLUMNS}
    share = {c: Estimate([f / r if r > 0 else np.nan for f, r in pairs[c]], tolerance=0.0)
             for c in COLUMNS}
    ok = [v for c in COLUMNS for v in (curves.inside(fall[c], LATE_FALL, float("inf")),
                                       curves.below(share[c], SLIGHT))]
    highest = top >= 1.5 - 1e-9
    demo.check(f"at the highest strains both decrease slightly again (last value more than "
               f"{LATE_FALL} below the largest from {HIGHEST:.0%} on, by under "
               f"{SLIGHT:.0%} of the rise before it)",
               (False if False in ok else (True if all(ok) else None)) if highest else None,
               f"fall S̃_m {fall['S_m_tilde']:.3g} ({share['S_m_tilde']:.2g} of its rise), "
               f"S̃_r {fall['S_r_tilde']:.3g} ({share['S_r_tilde']:.2g})" if highest
               else f"the protocol ends at {top:.0%}")
    sm, sr = table["S_m_tilde"][0], table["S_r_tilde"][0]
    both = np.isfinite(sm.mean) & np.isfinite(sr.mean)
    corr = float(np.corrcoef(sm.mean[both], sr.mean[both])[0, 1]) if both.sum() > 2 else np.nan
    demo.check("S̃_m and S̃_r are strongly correlated (r > 0.5)",
               bool(corr > 0.5) if top >= 0.3 else None, f"r = {corr:.3f}")
    gap = {c: Estimate([curves.loop_gap(lo, un) for lo, un in members[c]]) for c in COLUMNS}
    ok = [curves.above(gap[c], OPEN_LOOP) for c in COLUMNS]
    demo.check(f"the hysteresis shows up in the order parameters too (mean distance between "
               f"loading and unloading > {OPEN_LOOP}, S̃_m and S̃_r)",
               False if False in ok else (True if all(ok) else None),
               f"S̃_m {gap['S_m_tilde']:.3g}, S̃_r {gap['S_r_tilde']:.3g}")
    coincide(demo, members)


def coincide(demo, members) -> None:
    """Statement 8: the minima of S̃_m and S̃_r inside each seed's plateau."""
    forces = members.get("force", [])
    verdict, detail = inside_plateau(forces, {
        c.replace("_tilde", "~"): [curves.minimum_at(lo) for lo, _ in members[c]]
        for c in COLUMNS})
    demo.check("the order changes where the superelastic plateau lies (the minima of S̃_m "
               "and S̃_r inside the span of the plateau, `plateau_extent`)", verdict, detail)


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

    members = {c: demo.member_curves("free", c, grid=grid) for c in (*COLUMNS, "force")}
    states = [demo.state("free", 0.0, seed=s) for s in demo.mode.seeds]
    checks(demo, table, members, demo.mode.scene.load.max_strain,
           preferences([st for st in states if st is not None]))
    return demo.finish()


if __name__ == "__main__":
    sys.exit(main())
