# %% [markdown]
# # Fig. 6 — nematic order parameters S_m and S_r of the four systems
#
# Paper Eq. 4: the largest eigenvalue of Q = (1/N) Σ (3/2 n̂⊗n̂ − ½ I) for the moment
# directions (S_m; for unmag the particle axes) and the nearest-neighbour vectors (S_r).
# The paper's statements checked here (margins as in Fig. 3: the seeds' 95 % interval,
# 15 % of the value for one seed):
# (a) unmag, cov⇉ and cov⇆ keep high magnetic order at low strain (S_m close to 1 up to
#     30 %; cov⇆ close to its less ordered start, and always below cov⇉);
# (b) "at ≈ 35 % in unmag and ≈ 50 % in cov⇉ and cov⇆ a crossover to a regime of declining
#     order": the strain where S_m has fallen 0.05 below its start within 0.35 ± 0.1 (unmag)
#     and 0.5 ± 0.1 (cov), and later in cov than in unmag;
# (c) the free system's S_m falls lowest (flip events), "a rapid initial decay up to a
#     minimum and afterwards recovers": its last value more than 0.05 above its minimum;
# (d) S_r's minimum comes later in the magnetised systems than in unmag (the chains hold
#     together); and "all curves have a minimum at the point where the preferred direction
#     switches from parallel to the stretching axis towards perpendicular" (the caption):
#     in each system the strain where the neighbour vectors' nematic tensor of Eq. 4 first
#     prefers a perpendicular direction (Q_xx below the largest eigenvalue of its y–z
#     block; the saved states, every 5 %; the seeds' estimate) within 0.1 strain of the
#     averaged S_r's minimum;
# (e) unmag: after the crossover "a regime of approximately linear decay of S_m", and "the
#     behavior in the cov⇉ and cov⇆ systems is very similar": from the onset of (b) to the
#     end (at least 0.3 strain of it, from 60 % on), S_m's rms distance from its
#     straight-line fit under a tenth of the fit's fall over that range, in each of the
#     three systems;
# (f) free: "S_m … afterwards recovers to reach a relatively low but constant level": over
#     100–150 % its mean below half its start, and its range (largest minus smallest) under
#     0.1;
# (g) "the strain regime where S_r changes a lot due to the changes in structural order
#     coincides with the strain interval of the superelastic plateau" (free, cov⇉, cov⇆):
#     the strain where S_r has first fallen half-way from its start to its minimum inside
#     each seed's plateau span (`figures_common.inside_plateau`: a FAIL more than a 5 %
#     window outside it, or where a seed has no plateau), in each system; a SKIP without
#     force curves to 150 %, or where a seed's soft windows lie beyond 50 % (the plateau
#     the paper means is not located there);
# (h) cov⇉ and cov⇆: the crossover of (b) "also roughly marks the end of the superelastic
#     plateau" (and Fig. 8's caption: "in the absence of an external magnetic field, the
#     crossover between both regimes occurs at the end of the superelastic plateau"): each
#     seed's onset within 0.1 strain (the paper's "≈", as in (b)) of its plateau's end
#     (`figures_common.at_plateau_end`: a FAIL more than a 5 % window further; undecided,
#     as in (g), where the soft windows lie beyond 50 %).
#
# Run: `python demos/fig06_order_all.py` (quick), `--full`, `--tiny` (tests).

"""Fig. 6 — nematic order parameters S_m and S_r of the four systems."""

# %%
import sys

import numpy as np
from figures_common import (
    COLOURS,
    LABELS,
    Demo,
    at_plateau_end,
    every,
    inside_plateau,
    parser,
    plot_branches,
    pyplot,
)

from ferrofem import curves, observables
from ferrofem.curves import Estimate, minimum_at

SYSTEMS = ("free", "cov-aligned", "cov-alternating", "unmag")


#: (b) the decline's onset: S_m this far below its start; the paper's "≈" as ± 0.1 strain.
ONSET_DROP = 0.05
ONSET = {"unmag": (0.25, 0.45), "cov-aligned": (0.4, 0.6), "cov-alternating": (0.4, 0.6)}


#: (d) the switch of the neighbours' preferred direction "at" S_r's minimum: within this.
SWITCH = 0.1


#: (e) "approximately linear": the rms misfit of the line under this share of its fall,
#: over at least `LINEAR_SPAN` strain after the onset. On the full sample unmag has 0.04–0.07,
#: cov⇉ 0.01–0.04, cov⇆ 0.03–0.07; an exponential decay to a level (decay length 0.05,
#: 0.1, 0.2 strain) has 0.53, 0.34, 0.20.
LINEAR = 0.1
LINEAR_SPAN = 0.3
#: (f) the free system's late level: over this window, "relatively low" as below half its
#: start, "constant" as a range under an order parameter's 0.1.
LEVEL = (1.0, 1.5)
LOW, CONSTANT = 0.5, 0.1
#: (g) the systems whose plateau the paper ties to S_r's change.
MAGNETISED = ("free", "cov-aligned", "cov-alternating")
STATEMENT_G = ("free, cov⇉, cov⇆: S_r changes a lot where the superelastic plateau lies (the "
               "strain where S_r has fallen half-way to its minimum inside the plateau's "
               "span, `plateau_extent`)")
#: (h) the crossover "roughly marks the end" of the plateau: within this strain of it.
END_WITHIN = 0.1
STATEMENT_H = (f"cov⇉, cov⇆: S_m's decline starts at the end of the superelastic plateau "
               f"(the onset of (b) within {END_WITHIN} strain of the plateau's end, "
               "`plateau_extent`)")


def linear_misfit(loading, drop: float = ONSET_DROP) -> float:
    """How far S_m's decline departs from a straight line: rms misfit over the fit's fall.

    From the onset (`ferrofem.curves.onset`) to the last strain. NaN where the branch has
    no onset or less than `LINEAR_SPAN` strain after it; +inf where the fitted line does
    not fall (no decay).
    """
    on = curves.onset(loading, drop)
    if not np.isfinite(on):
        return float("nan")
    ok = np.isfinite(loading.mean) & (loading.strain >= on - 1e-12)
    e, v = loading.strain[ok], loading.mean[ok]
    if e.size < 5 or e[-1] - e[0] < LINEAR_SPAN - 1e-9:
        return float("nan")
    slope, icept = np.polyfit(e, v, 1)
    fall = -slope * (e[-1] - e[0])
    if fall <= 0:
        return float("inf")
    return float(np.sqrt(np.mean((v - (slope * e + icept)) ** 2)) / fall)


def late_level(loading) -> tuple[float, float, float]:
    """(mean, range, start) of an order parameter over `LEVEL`; NaN where not reached."""
    ok = np.isfinite(loading.mean)
    sel = ok & (loading.strain >= LEVEL[0] - 1e-12) & (loading.strain <= LEVEL[1] + 1e-12)
    if not ok.any() or loading.strain[ok].max() < LEVEL[1] - 1e-9:
        return float("nan"), float("nan"), float("nan")
    v = loading.mean[sel]
    return float(v.mean()), float(np.ptp(v)), float(loading.mean[ok][0])


def switch_strain(demo, system: str, seed: int, top: float) -> float:
    """The first saved strain where the neighbour vectors prefer a direction across the axis.

    Their nematic tensor Q (Eq. 4, `ferrofem.observables.nematic_tensor`) with Q_xx below
    the largest eigenvalue of its y–z block, on the first loading, from the states every
    5 %. +inf if it never turns on a run whose states reach `top`; NaN without states, or
    where they end before `top` without a switch (an unfinished run cannot tell).
    """
    last = float("nan")
    for e in np.arange(0.0, top + 1e-9, 0.05):
        st = demo.state(system, float(e), seed=seed)
        if st is None:
            continue
        last = float(st["strain"])
        x = np.asarray(st["centers"]) + np.asarray(st["U"])
        q = observables.nematic_tensor(observables.nearest_neighbour_vectors(x))
        if q[0, 0] < np.linalg.eigvalsh(q[1:, 1:])[-1]:
            return last
    return float("inf") if last >= top - 0.05 - 1e-9 else float("nan")


def checks(demo, table, members, top: float, switches=None) -> None:
    """The statements (a)–(h) of the module docstring, for `demo.check`.

    Args:
        demo: has ``check(statement, passed, detail)``.
        table: {(system, "S_m" | "S_r"): (loading, unloading)} averaged over the members.
        members: {(system, "S_m"): [(loading, unloading), ...]} one pair per member.
        top: the largest strain of the protocol.
        switches: {system: [`switch_strain` per seed]} (None: no states saved).
    """
    upto = min(0.3, top)
    # (a) "a regime of high magnetic order at low strains": S_m close to 1 for unmag and cov⇉.
    # cov⇆ starts less ordered (the paper: "already the initial unstretched state is less
    # ordered", its chain ends keep the free state's tilt), so for it "high order kept" means
    # S_m within the same margin (0.1) of its own start; and its curve "is always below the
    # one for cov⇉" while loading.
    low = {}
    for s in ("unmag", "cov-aligned", "cov-alternating"):
        lo = table[(s, "S_m")][0]
        sel = lo.strain <= upto + 1e-12
        low[s] = float(np.nanmin(lo.mean[sel], initial=np.nan))
        if s != "cov-alternating":
            demo.check(f"{LABELS[s]}: high magnetic order up to {upto:g} strain (S_m > 0.9)",
                       bool(low[s] > 0.9), f"lowest S_m {low[s]:.3f}")
    alt = table[("cov-alternating", "S_m")][0]
    start = float(alt.mean[0])
    demo.check(f"{LABELS['cov-alternating']}: its magnetic order kept up to {upto:g} strain "
               "(S_m within 0.1 of its start)", bool(low["cov-alternating"] > start - 0.1),
               f"lowest S_m {low['cov-alternating']:.3f}, start {start:.3f}")
    ali = table[("cov-aligned", "S_m")][0]
    both = np.isfinite(alt.mean) & np.isfinite(ali.mean)
    gap = ali.mean[both] - alt.mean[both]
    demo.check(f"{LABELS['cov-alternating']} S_m below {LABELS['cov-aligned']}'s while loading",
               bool(gap.min() > 0) if both.any() else None,
               f"smallest gap {gap.min():.3f} at {alt.strain[both][int(np.argmin(gap))]:.2f}"
               if both.any() else "no common strains")
    # (b) the onsets of the decline
    on = {s: curves.onset_estimate([curves.onset(lo, ONSET_DROP)
                                    for lo, _ in members[(s, "S_m")]], top) for s in ONSET}
    for s, (a, b) in ONSET.items():
        beyond = on[s].lower is not None
        where = f"beyond {top:.0%}" if beyond else f"at {on[s]:.3g} strain"
        demo.check(f"{LABELS[s]}: S_m declines from ≈ {(a + b) / 2:.0%} (falls {ONSET_DROP} "
                   f"below its start at {a:.0%}–{b:.0%})",
                   curves.inside(on[s], a, b) if top >= b else None,
                   where if top >= b else f"{where}; the protocol ends at {top:.0%}")
    later = [curves.above(on[s], on["unmag"]) for s in ("cov-aligned", "cov-alternating")]
    demo.check("S_m declines later in cov⇉ and cov⇆ than in unmag",
               False if False in later else (True if all(later) else None),
               ", ".join(f"{LABELS[s]} " + (f"beyond {top:.0%}" if on[s].lower is not None
                                             else f"{on[s]:.3g}") for s in ONSET))
    # (c) the free system
    mins = {s: float(np.nanmin(table[(s, "S_m")][0].mean, initial=np.nan)) for s in SYSTEMS}
    demo.check("free has the lowest S_m (flip events)",
               bool(mins["free"] < min(mins[s] for s in SYSTEMS if s != "free"))
               if top >= 0.3 else None,
               ", ".join(f"{LABELS[s]} {v:.3f}" for s, v in mins.items()))
    rec = Estimate([curves.recovery(lo) for lo, _ in members[("free", "S_m")]])
    demo.check("free: S_m recovers after its minimum (its last value > 0.05 above it)",
               curves.above(rec, 0.05) if top >= 0.6 else None,
               f"rise {rec:.3g}" + ("" if top >= 0.6 else f"; the protocol ends at {top:.0%}"))
    # (d) S_r's minimum
    where = {s: minimum_at(table[(s, "S_r")][0]) for s in SYSTEMS}
    later = all(where[s] > where["unmag"] for s in SYSTEMS if s != "unmag")
    reached = where["unmag"] < top - 1e-9
    demo.check("the S_r minimum comes later in the magnetised systems than in unmag", bool(later)
               if (top >= 0.3 and reached) else None,
               ", ".join(f"{LABELS[s]} {v:.2f}" for s, v in where.items()))
    statement = (f"S_r's minimum is where the neighbours' preferred direction switches "
                 f"from the axis to across it (within {SWITCH} strain of it)")
    if not switches:
        demo.check(statement, None, "no states saved")
    else:
        at = {s: curves.onset_estimate(switches.get(s, []), top) for s in SYSTEMS}
        ok, shown = [], []
        for s in SYSTEMS:
            if at[s].n == 0 or not np.isfinite(where[s]):
                ok.append(None)
                shown.append(f"{LABELS[s]}: no states")
                continue
            ok.append(curves.inside(at[s], where[s] - SWITCH, where[s] + SWITCH))
            shown.append(f"{LABELS[s]} " + (f"beyond {top:.0%}" if at[s].lower is not None
                                             else f"{at[s]:.2g}") + f" against {where[s]:.2f}")
        demo.check(statement, False if False in ok else (True if all(ok) else None),
                   ", ".join(shown))
    # (e) the decline is approximately linear
    misfits = {s: [linear_misfit(lo) for lo, _ in members[(s, "S_m")]] for s in ONSET}
    lin = {s: Estimate(v) for s, v in misfits.items()}
    # a member whose decline does not fall along a line at all (+inf) contradicts it; the
    # estimate over the seeds would drop it as not finite
    ok = [False if np.isinf(misfits[s]).any() else curves.below(lin[s], LINEAR)
          for s in ONSET]
    enough = top >= max(b for _, b in ONSET.values()) + LINEAR_SPAN - 1e-9
    demo.check(f"unmag, and alike cov⇉ and cov⇆: S_m decays approximately linearly after "
               f"its onset (rms misfit of a line under {LINEAR:.0%} of its fall)",
               (False if False in ok else (True if all(ok) else None)) if enough else None,
               ", ".join(f"{LABELS[s]} " + ("no decay in a member" if np.isinf(misfits[s]).any()
                                            else f"{lin[s]:.2g}") for s in ONSET)
               + ("" if enough else f"; the protocol ends at {top:.0%}"))
    # (f) free's late level
    lv = [late_level(lo) for lo, _ in members[("free", "S_m")]]
    mean = Estimate([m for m, _, _ in lv])
    spread = Estimate([r for _, r, _ in lv])
    share = Estimate([m / s0 for m, _, s0 in lv])
    ok = [curves.below(share, LOW), curves.below(spread, CONSTANT)]
    enough = top >= LEVEL[1] - 1e-9
    demo.check(f"free: S_m reaches a relatively low but constant level (over "
               f"{LEVEL[0]:.0%}–{LEVEL[1]:.0%} below {LOW:g} of its start, range under "
               f"{CONSTANT:g})",
               (False if False in ok else (True if all(ok) else None)) if enough else None,
               f"level {mean:.3g} ({share:.2g} of the start), range {spread:.2g}"
               if enough else f"the protocol ends at {top:.0%}")
    # (g) S_r changes a lot on the plateau, in the magnetised systems
    if not all((s, "force") in members for s in MAGNETISED):
        demo.check(STATEMENT_G, None, "no force curves")
        demo.check(STATEMENT_H, None, "no force curves")
        return
    verdicts, details = [], []
    for s in MAGNETISED:
        forces = members[(s, "force")]
        v, d = inside_plateau(forces, {"S_r": [half_fall(lo) for lo, _ in members[(s, "S_r")]]})
        verdicts.append(v)
        details.append(f"{LABELS[s]}: {d}")
    demo.check(STATEMENT_G, every(verdicts, False), "; ".join(details))
    # (h) the cov systems' crossover at the plateau's end
    verdicts, details = [], []
    for s in ("cov-aligned", "cov-alternating"):
        v, d = at_plateau_end(members[(s, "force")], {
            "onset": [curves.onset(lo, ONSET_DROP) for lo, _ in members[(s, "S_m")]]},
            END_WITHIN)
        verdicts.append(v)
        details.append(f"{LABELS[s]}: {d}")
    demo.check(STATEMENT_H, every(verdicts, False), "; ".join(details))


def half_fall(loading) -> float:
    """The first strain where an order parameter has fallen half-way to its minimum.

    NaN where it never falls below its start.
    """
    ok = np.isfinite(loading.mean)
    if ok.sum() < 2:
        return float("nan")
    v, e = loading.mean[ok], loading.strain[ok]
    if v.min() >= v[0]:  # it never falls
        return float("nan")
    return float(e[np.argmax(v < v[0] - 0.5 * (v[0] - v.min()))])

def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    args = parser(__doc__).parse_args(argv)
    demo = Demo("fig06", args)
    demo.run(demo.members(SYSTEMS))
    grid = demo.grid()
    table = {(s, c): demo.curves(s, c, grid=grid) for s in SYSTEMS for c in ("S_m", "S_r")}
    demo.save_curves("fig06_order_all", {f"{LABELS[s]} {c}": v for (s, c), v in table.items()})

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.4), sharey=True)
    for ax, c in zip(axes, ("S_m", "S_r"), strict=True):
        for s in SYSTEMS:
            plot_branches(ax, *table[(s, c)], LABELS[s], COLOURS[s], band=False)
        ax.set_xlabel("strain ΔL / L0")
        ax.set_title({"S_m": "magnetic order S_m", "S_r": "structural order S_r"}[c],
                     fontsize=9)
    axes[0].set_ylabel("nematic order parameter")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Fig. 6 ({demo.mode.name})", fontsize=9)
    fig.tight_layout()
    demo.save_figure(fig, "fig06_order_all")

    members = {(s, c): demo.member_curves(s, c, grid=grid) for s in SYSTEMS
               for c in ("S_m", "S_r", "force")}
    top = demo.mode.scene.load.max_strain
    switches = {s: [switch_strain(demo, s, seed, top) for seed in demo.mode.seeds]
                for s in SYSTEMS}
    checks(demo, table, members, top, switches)
    return demo.finish()


if __name__ == "__main__":
    sys.exit(main())
