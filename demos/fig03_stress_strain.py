# %% [markdown]
# # Fig. 3 — stress–strain curves of the four systems (no field)
#
# Cremer, Löwen and Menzel (2016), Fig. 3: the clamp force F (in F0 = E R²) against the
# strain ΔL/L0 for *free*, *cov⇉*, *cov⇆* and *unmag*, loading solid and unloading dotted.
# The paper's statements (Sec. III A) checked here, each with a margin: the 95 % interval
# over the seeds (Student's t), or 15 % of the value for a single seed (`ferrofem.curves.Estimate`);
# a statement that holds within the margin only is a SKIP that says so.
#
# 1. "in the beginning, all systems show an almost identically steep increase": the initial
#    slopes (0–2 %) of free, cov⇉ and cov⇆ within 25 % of their mean (the paragraph is about
#    "the three systems" it stretches; unmag is the separate reference of the figure, a
#    quarter as steep);
# 2. "from ≈ 10 % up to ≈ 50 % a pronounced superelastic plateau": the mean slope over
#    10–50 % below a third of the initial slope, for the magnetised systems; not for unmag;
# 3. "in cov⇉ and cov⇆ the plateau is almost completely flat": below a tenth of it;
# 4. "a regime of negative slope for the free system": its loading force falls by more than
#    1 % of its running maximum somewhere in 10–60 %;
# 5. "in contrast to the other systems, considerable hysteresis for the free system": the
#    loop's area above 1 % of the loading work for free, below it for the other three (the
#    same rule for all four);
# 6. "subsequent to the plateau, the slope partially recovers": the slope over 60–100 %
#    exceeds that over 10–50 % by more than 2 % of the initial slope, and stays below the
#    initial one (each magnetised system; needs 100 %);
# 7. "[the slope] does not differ much among the different systems": the slopes over
#    100–150 % of all four within 25 % of their mean (needs 150 %);
# 8. "a small increase in the applied load leads to a huge deformation that is completely
#    reversible": each magnetised system's members back at zero strain with a force under
#    1 % of their largest loading force (the paper's protocol returns to the start; a
#    member left in another state there shows it);
# 9. "[the slope] becomes relatively constant": for each system the slopes over 60–100 % and
#    over 100–150 % within 25 % of their mean (needs 150 %).
#
# With `--cycles N` each member loads and unloads N times (in folders of their own); then
# also: loops 2 and 3 of the first seed computed coincide (their mean force difference
# within the seeds' spread of the one-cycle members' loading, a FAIL beyond twice it; with
# one seed, as in the quick mode, under 2 % of the peak force; a SKIP while the third
# cycle is under way), and the first loop's hysteresis is or is not the steady one
# (reported).
#
# Run: `python demos/fig03_stress_strain.py` (quick, a few minutes here),
# `--full` for the paper's ensemble (a cluster job), `--tiny` for the tests.

"""Fig. 3 — stress–strain curves of the four systems (no field)."""

# %%
import sys

import numpy as np
from figures_common import COLOURS, LABELS, Demo, parser, plot_branches, pyplot, seed_spread

from ferrofem import curves
from ferrofem.curves import CONSIDERABLE_HYSTERESIS, Estimate, above, below, mean_slope, within
from ferrofem.ensemble import branch_difference

SYSTEMS = ("free", "cov-aligned", "cov-alternating", "unmag")
MAGNETISED = SYSTEMS[:3]
#: Strain windows: the initial slope, the plateau, after the plateau, the end.
INITIAL = (0.0, 0.02)
PLATEAU = (0.1, 0.5)
AFTER = (0.6, 1.0)
END = (1.0, 1.5)
#: Statement 1 and 7: "almost identical", "does not differ much" (relative to the mean).
SAME = 0.25
#: Statement 4: a fall of the loading force by more than this fraction of its maximum.
DIP = 0.01
#: Statement 6: the slope rises after the plateau by more than this fraction of the initial.
RECOVERY = 0.02
#: Statement 8: "completely reversible": the force back at zero strain under this fraction
#: of the largest loading force.
REVERSIBLE = 0.01


def _per_member(members, fn):
    """An Estimate of fn(loading, unloading) over a system's members."""
    return Estimate([fn(lo, un) for lo, un in members])


def checks(demo, table, members, top: float) -> None:
    """The statements of the module docstring, for `demo.check`.

    Args:
        demo: has ``check(statement, passed, detail)``.
        table: {system: (loading, unloading)} averaged over the members.
        members: {system: [(loading, unloading), ...]} one pair per member (the margins).
        top: the largest strain of the protocol.
    """
    k0 = {s: _per_member(members[s], lambda lo, un: mean_slope(lo, *INITIAL)) for s in SYSTEMS}
    ok, detail = within({LABELS[s]: k0[s] for s in MAGNETISED}, SAME)
    demo.check("the magnetised systems start almost identically steeply (initial slopes "
               f"within {SAME:.0%} of their mean)", ok, detail + " F0")

    b = min(PLATEAU[1], top)
    can_plateau = top >= 0.3

    def ratio(lo, un):
        k = mean_slope(lo, *INITIAL)
        return mean_slope(lo, PLATEAU[0], b) / k if k else float("nan")

    r = {s: _per_member(members[s], ratio) for s in SYSTEMS}
    short = "" if can_plateau else f"; the protocol ends at {top:.0%}"
    for s in MAGNETISED:
        demo.check(f"{LABELS[s]}: superelastic plateau (slope over {PLATEAU[0]:g}–{b:g} < "
                   "initial/3)", below(r[s], 1 / 3) if can_plateau else None,
                   f"slope ratio {r[s]:.3g}{short}")
    demo.check(f"unmag has no superelastic plateau (slope over {PLATEAU[0]:g}–{b:g} ≥ "
               "initial/3)", above(r["unmag"], 1 / 3) if can_plateau else None,
               f"slope ratio {r['unmag']:.3g}{short}")
    for s in ("cov-aligned", "cov-alternating"):
        demo.check(f"{LABELS[s]}: the plateau is almost completely flat (slope ratio < 0.1)",
                   below(r[s], 0.1) if can_plateau else None,
                   f"slope ratio {r[s]:.3g}{short}")

    def dip(lo, un):
        part = curves.window(lo, PLATEAU[0], min(0.6, top))
        return curves.drawdown(part) / np.nanmax(part.mean, initial=np.nan)

    d = _per_member(members["free"], dip)
    demo.check(f"free: a regime of negative slope (the force falls by > {DIP:.0%} of its "
               "maximum in 10–60 %)", above(d, DIP) if can_plateau else None,
               f"largest fall {d:.3g} of the maximum{short}")

    h = {s: _per_member(members[s], curves.relative_hysteresis) for s in SYSTEMS}
    detail = ", ".join(f"{LABELS[s]} {h[s]:.2g}" for s in SYSTEMS) + " of the loading work"
    demo.check(f"free: considerable hysteresis (loop > {CONSIDERABLE_HYSTERESIS:.0%} of the "
               "loading work)", above(h["free"], CONSIDERABLE_HYSTERESIS), detail)
    others = [below(h[s], CONSIDERABLE_HYSTERESIS) for s in SYSTEMS[1:]]
    ok = False if False in others else (True if all(others) else None)
    demo.check("in contrast to free, cov⇉, cov⇆ and unmag have no considerable hysteresis "
               f"(loop < {CONSIDERABLE_HYSTERESIS:.0%} of the loading work)", ok, detail)
    if ok is not True:  # where unmag's branches part, to read the verdict
        diffs = [x for x in map(branch_difference, demo.dirs("unmag")) if x is not None]
        if diffs:
            demo.say("    unmag: " + max(diffs, key=lambda x: x.angle).describe())

    for s in MAGNETISED:
        def rise(lo, un):
            return ((mean_slope(lo, *AFTER) - mean_slope(lo, *PLATEAU))
                    / mean_slope(lo, *INITIAL))

        def after(lo, un):
            return mean_slope(lo, *AFTER) / mean_slope(lo, *INITIAL)

        x, y = _per_member(members[s], rise), _per_member(members[s], after)
        ok = None
        if top >= AFTER[1]:
            up, partial = above(x, RECOVERY), below(y, 1.0)
            ok = False if False in (up, partial) else (True if up and partial else None)
        demo.check(f"{LABELS[s]}: the slope partially recovers after the plateau (slope over "
                   f"60–100 % above that over 10–50 % by > {RECOVERY:.0%} of the initial, "
                   "below the initial)", ok,
                   f"rise {x:.3g}, slope over 60–100 % {y:.3g} of the initial"
                   if top >= AFTER[1] else f"the protocol ends at {top:.0%}")
    k_end = {LABELS[s]: _per_member(members[s], lambda lo, un: mean_slope(lo, *END))
             for s in SYSTEMS}
    ok, detail = within(k_end, SAME) if top >= END[1] else (None, f"the protocol ends at "
                                                                  f"{top:.0%}")
    demo.check(f"the slopes over 100–150 % do not differ much among the systems (within "
               f"{SAME:.0%} of their mean)", ok, detail)
    constant = {}
    for s in SYSTEMS:
        pair = {w: _per_member(members[s], lambda lo, un, w=w: mean_slope(lo, *w))
                for w in (AFTER, END)}
        constant[s] = (within({f"{a:.0%}–{b:.0%}": v for (a, b), v in pair.items()}, SAME)
                       if top >= END[1] else (None, ""))
    verdicts = [ok for ok, _ in constant.values()]
    demo.check(f"after the plateau the slope becomes relatively constant (over 60–100 % and "
               f"100–150 % within {SAME:.0%} of their mean, each system)",
               False if False in verdicts else (True if all(verdicts) else None),
               "; ".join(f"{LABELS[s]}: {d}" for s, (_, d) in constant.items())
               if top >= END[1] else f"the protocol ends at {top:.0%}")
    back = {s: _per_member(members[s], returned) for s in MAGNETISED}
    verdicts = [below(back[s], REVERSIBLE) for s in MAGNETISED]
    demo.check("the plateau's deformation is completely reversible (back at 0 % the force "
               f"under {REVERSIBLE:.0%} of the largest loading force)",
               False if False in verdicts else (True if all(verdicts) else None),
               ", ".join(f"{LABELS[s]} {back[s]:.2g}" for s in MAGNETISED)
               + " of the largest force")


def returned(loading, unloading) -> float:
    """|F| back at zero strain over the largest loading force (NaN: not unloaded to 0)."""
    ok = np.isfinite(unloading.mean)
    if not ok.any() or unloading.strain[ok].min() > 1e-9:
        return float("nan")
    end = unloading.mean[ok][np.argmin(unloading.strain[ok])]
    return abs(float(end)) / float(np.nanmax(np.abs(loading.mean)))


#: Loops 2 and 3 coincide: their mean force difference within the seeds' spread of the first
#: loading (one member's two loops against different samples' curves: the issue's "within
#: the seed spread"), a FAIL beyond twice it; with one seed, within this share of the peak.
LOOPS_ONE_SEED = 0.02


def cycle_checks(demo, cycles: dict, spread: dict | None = None) -> None:
    """With several cycles: the later loops coincide; is the first loop the steady one?

    Args:
        demo: has ``check(statement, passed, detail)`` and ``say``.
        cycles: {system: [(loading, unloading) of cycle 1, 2, ...]} of one member (the
            first seed computed: `Demo.cycle_curves`).
        spread: {system: σ}, the seeds' standard deviation of the first loading's force
            averaged over its strains (`Demo.first_cycle_curves`); NaN or missing with one
            seed, where `LOOPS_ONE_SEED` of the peak is the tolerance.
    """
    spread = spread or {}
    for s, loops in cycles.items():
        statement = f"{LABELS[s]}: loops 2 and 3 coincide (the mean force difference"
        sigma = spread.get(s, float("nan"))
        statement += (" within the seeds' spread of the first loading)" if np.isfinite(sigma)
                      else f" under {LOOPS_ONE_SEED:.0%} of the peak)")
        if len(loops) < 3 or not np.isfinite(returned(*loops[2])):
            demo.check(statement, None, f"{len(loops)} cycle(s) computed"
                       + (", the third under way" if len(loops) >= 3 else ""))
            continue
        peak = max(np.nanmax(np.abs(lo.mean), initial=0.0) for lo, _ in loops)
        diffs = np.concatenate([np.abs(a.mean - b.mean) for a, b in
                                zip(loops[1], loops[2], strict=True)])
        diffs = diffs[np.isfinite(diffs)]
        gap = float(diffs.mean()) if diffs.size else float("nan")
        worst = float(diffs.max()) if diffs.size else float("nan")
        detail = f"mean difference {gap:.3g} F0 (largest {worst:.3g}), peak {peak:.3g} F0"
        if not np.isfinite(gap):
            passed = None
        elif np.isfinite(sigma):
            passed = True if gap <= sigma else False if gap > 2 * sigma else None
            detail += f", the seeds' spread σ = {sigma:.3g} F0"
        else:
            passed = bool(gap < LOOPS_ONE_SEED * peak)
        demo.check(statement, passed, detail)
        h = [curves.relative_hysteresis(lo, un) for lo, un in loops]
        steady = abs(h[0] - h[-1]) <= 0.2 * abs(h[-1]) + 1e-3
        demo.say(f"    {LABELS[s]}: loop areas {', '.join(f'{x:.3g}' for x in h)} of the "
                 f"loading work: the first loop {'is' if steady else 'is not'} the steady one")


def main(argv=None) -> int:
    """Compute (or reuse) the runs, write data and figure, check; the exit code."""
    ap = parser(__doc__)
    ap.add_argument("--cycles", type=int, default=1,
                    help="loading cycles of each member (default 1)")
    args = ap.parse_args(argv)
    demo = Demo("fig03", args)
    if args.cycles > 1:
        demo.with_cycles(args.cycles)

    # %% compute: one stretch run per system and seed (reused when done)
    demo.run(demo.members(SYSTEMS))

    # %% data: ensemble averages on the common strain grid
    grid = demo.grid()
    table = {s: demo.curves(s, "force", grid=grid) for s in SYSTEMS}
    members = {s: demo.member_curves(s, "force", grid=grid) for s in SYSTEMS}
    demo.save_curves("fig03_stress_strain", {LABELS[s]: table[s] for s in SYSTEMS})
    loops = ({s: demo.cycle_curves(s, "force", grid) for s in SYSTEMS} if args.cycles > 1
             else {})

    # %% figure
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.2, 3.8))
    for s in SYSTEMS:
        plot_branches(ax, *table[s], LABELS[s], COLOURS[s])
        for lo, un in loops.get(s, [])[1:]:
            ax.plot(lo.strain, lo.mean, "-", color=COLOURS[s], lw=0.6, alpha=0.6)
            ax.plot(un.strain, un.mean, ":", color=COLOURS[s], lw=0.6, alpha=0.6)
    ax.set_xlabel("strain ΔL / L0")
    ax.set_ylabel("force F / F0")
    more = f"; thin: cycles 2–{args.cycles}" if loops else ""
    ax.set_title(f"Fig. 3 ({demo.mode.name}): loading solid, unloading dotted{more}",
                 fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    demo.save_figure(fig, "fig03_stress_strain")

    # %% checks
    checks(demo, table, members, demo.mode.scene.load.max_strain)
    if loops:
        spread = {s: seed_spread(demo.first_cycle_curves(s, "force", grid=grid)[0], 0.0)
                  for s in SYSTEMS}
        cycle_checks(demo, loops, {s: v if v > 0 else float("nan")
                                   for s, v in spread.items()})
    return demo.finish()


if __name__ == "__main__":
    sys.exit(main())
