"""Does the way the field is applied decide the state? Ramp + escape against switch + FIRE.

Usage (from the repository root):

    .venv/bin/python benchmarks/field_switch.py [--coupling cov-alternating] [--field 6,0,0]

The paper applies the field to the anchored, equilibrated sample and "reequilibrates" it
with FIRE (its Sec. II–III): the field is switched on at once and a damped dynamics finds a
minimum. ferrofem ramps the field by continuation (`Ferrogel.ramp_field`) and escapes the
saddles the ramp may end on (`stability.escape`, as the stretch protocol's verification
does). For `scenes/quick_sample.toml` with the given coupling and field this prints, for
both ways from the same zero-field state: the energy, S_m, S_r, inverted cells, the number
of negative eigenvalues of the reduced Hessian, the share of the moments pointing along the
field (m·B > 0) and the wall time; with `--fire-rtols`, also for FIRE stopped early
(`SolverOptions.switch_fire_rtol`) and polished by Newton (`--early-only`: not the full
FIRE relaxation, which takes long for free moments).
"""

import argparse
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from ferrofem import observables, stability
from ferrofem.ensemble import Member
from ferrofem.ferrogel import Ferrogel
from ferrofem.scene import load_scene

TOP = Path(__file__).resolve().parents[1]


def report(fg, tag: str, t0: float, B) -> None:
    """One line: energy, order parameters, cells, negative eigenvalues, along B, time."""
    x = fg.centers + fg.q.reshape(-1, 6)[:, :3]
    m = fg.moments()
    op = observables.order_parameters(x, m)
    neg = stability.inertia(fg).negative
    along = float(np.mean(m @ np.asarray(B, dtype=float) > 0)) if np.any(B) else float("nan")
    if fg.comm.rank == 0:
        print(f"| {tag} | {fg.energy():.6f} | {op['S_m']:.4f} | {op['S_r']:.4f} | "
              f"{fg.inverted_cells()} | {neg} | {along:.0%} | {time.perf_counter() - t0:.1f} |",
              flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default=str(TOP / "scenes" / "quick_sample.toml"))
    ap.add_argument("--coupling", default="cov-alternating")
    ap.add_argument("--field", default="6,0,0", help="B in B0, as x,y,z")
    ap.add_argument("--fire-rtols", default="",
                    help="also switch with FIRE stopped at these relative residuals "
                         "(comma-separated; SolverOptions.switch_fire_rtol), Newton after")
    ap.add_argument("--early-only", action="store_true",
                    help="skip FIRE to solver.rtol (only the --fire-rtols switches)")
    args = ap.parse_args()
    B = tuple(float(v) for v in args.field.split(","))
    sc = Member(args.coupling, B).scene(load_scene(args.scene))
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    fg.set_field((0.0, 0.0, 0.0))
    # the protocol's set-up up to the field (Ferrogel.equilibrate, steps 1–3)
    fg.ramp_moments()
    fg.relax()
    if fg.fix_moments_pending:
        fg.fix_moments_to_frames()
        fg.solve()
    start = fg.snapshot()
    if fg.comm.rank == 0:
        print(f"\n{args.coupling}, B = {B} B0, {fg.N} particles\n")
        print("| way | energy E R³ | S_m | S_r | inverted cells | negative eigenvalues | "
              "along B | s |")
        print("|---|---|---|---|---|---|---|---|")
    report(fg, "zero field", time.perf_counter(), B)
    t0 = time.perf_counter()
    fg.ramp_field(np.array(B))
    report(fg, "ramp (end of the continuation)", t0, B)
    stability.escape(fg)
    report(fg, "ramp + escape (ferrofem's protocol)", t0, B)
    if not args.early_only:
        fg.restore(start)
        t0 = time.perf_counter()
        recs = fg.switch_field(np.array(B))  # as magnetics.apply_field = "fire"
        report(fg, f"switched on + FIRE ({recs[0].iterations} steps) + Newton", t0, B)
    for rtol in [float(x) for x in args.fire_rtols.split(",") if x]:
        fg.restore(start)
        t0 = time.perf_counter()
        recs = fg.switch_field(np.array(B), fire_rtol=rtol)
        report(fg, f"switched on + FIRE to {rtol:g} ({recs[0].iterations} steps) + Newton "
                   f"({recs[1].iterations} iterations)", t0, B)
    fg.destroy()


if __name__ == "__main__":
    main()
