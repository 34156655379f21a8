"""The set-up's continuation: the descent's H₀ refreshed or not, ramp stages by descent first.

Usage (from the repository root):

    .venv/bin/python benchmarks/descent_refresh.py --scene scenes/paper_stretch.toml \
        --coupling free --seed 2 --refresh 0 --refresh 100
    .venv/bin/python benchmarks/descent_refresh.py --coupling free --seed 2 \
        --ramp-descent 0 --ramp-descent 1

For each `--refresh N` (`SolverOptions.descent_refresh_it`; 0: the H₀ of the stage's
start throughout), or each `--ramp-descent K` (`SolverOptions.ramp_descent`: 0 Newton
first in every ramp stage, then the descent where it stalls; 1 the descent first; the other
constant at the module's value), the scene's set-up is run from scratch
(`Ferrogel.equilibrate`: the moments switched on by continuation, relaxed, anchored, the
field ramped), as the first step of every stretch member. Where a stage's Newton stalls
(Newton first) or in every stage (descent first), L-BFGS re-minimises it, and that is what
the refresh changes. A Markdown table gives per variant the wall time of the set-up, the
Newton iterations of the accepted stages, the L-BFGS iterations, the Jacobians and
residuals assembled, the descents after a stalled Newton (`descend_past_fold`), the fresh
H₀ factorisations (`Lbfgs.restart`, a descent's first included), and the energy reached
with its difference from the first variant's (the same minimum: round-off; another one: a
different branch of the set-up, which a multistable scene can take).
"""

import argparse
import time
from pathlib import Path

from mpi4py import MPI

from bench_common import add_scene_args, log_to_console, varied_scene

from ferrofem.continuation import Continuation
from ferrofem.ferrogel import Ferrogel
from ferrofem.options import SolverOptions
from ferrofem.quasinewton import Lbfgs


def run(sc, refresh: int, ramp_descent: bool, comm) -> dict:
    """Set the scene up with these descent_refresh_it and ramp_descent; costs, end state."""
    options = SolverOptions.from_scene(sc, descent_refresh_it=refresh, ramp_descent=ramp_descent)
    counted = {"descents": 0, "restarts": 0}
    real_descend, real_restart = Continuation.descend_past_fold, Lbfgs.restart

    def descend(self, *a, **kw):
        counted["descents"] += 1
        return real_descend(self, *a, **kw)

    def restart(self, *a, **kw):
        counted["restarts"] += 1
        return real_restart(self, *a, **kw)

    Continuation.descend_past_fold, Lbfgs.restart = descend, restart
    fg = Ferrogel(sc, comm, options=options)
    try:
        t0 = time.perf_counter()
        recs = fg.equilibrate()
        wall = time.perf_counter() - t0
        return {"refresh": refresh, "ramp_descent": int(ramp_descent), "wall_s": wall,
                "newton_its": sum(r.iterations for r in recs),
                "lbfgs_its": sum(r.chord_iterations for r in recs),
                "jacobians": fg.counts["jacobian"], "residuals": fg.counts["residual"],
                **counted, "energy": fg.energy()}
    finally:
        Continuation.descend_past_fold, Lbfgs.restart = real_descend, real_restart
        fg.destroy()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_scene_args(ap, coupling="free")
    ap.add_argument("--refresh", type=int, action="append",
                    help="descent_refresh_it values (repeat; default: 0 and the default, "
                    "unless --ramp-descent is given)")
    ap.add_argument("--ramp-descent", type=int, action="append", choices=(0, 1),
                    help="ramp_descent values (repeat)")
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    log_to_console(comm)
    sc, _ = varied_scene(args)
    refresh0, ramp0 = SolverOptions().descent_refresh_it, SolverOptions().ramp_descent
    variants = [(n, ramp0) for n in (args.refresh or ([] if args.ramp_descent
                                                      else [0, refresh0]))]
    variants += [(refresh0, bool(k)) for k in (args.ramp_descent or [])]
    rows = [run(sc, n, k, comm) for n, k in variants]
    if comm.rank:
        return
    print(f"\n{Path(args.scene).name}, {args.coupling}, B = ({args.field}) B0, seed "
          f"{args.seed}, {comm.size} rank(s)\n")
    print("| descent_refresh_it | ramp_descent | set-up s | Newton its | L-BFGS its | Jacobians "
          "| residuals | descents | restarts | energy | − first |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['refresh']} | {r['ramp_descent']} | {r['wall_s']:.1f} | {r['newton_its']} "
              f"| {r['lbfgs_its']} | {r['jacobians']} "
              f"| {r['residuals']} | {r['descents']} | {r['restarts']} | {r['energy']:.10g} "
              f"| {r['energy'] - rows[0]['energy']:.2e} |")


if __name__ == "__main__":
    main()
