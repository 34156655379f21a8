"""Shared by the MUMPS benchmarks: the paper sample's reduced Jacobian, and a timer.

`setup` parses the common options (--scene, --repeats) and builds, with
`reference_jacobian`, the unmag member of `scenes/paper_stretch.toml` (seed 1, clamps fixed)
with K_z assembled at its reference state; `timed` measures a collective call.
"""

import argparse
import statistics
import time
from pathlib import Path

from mpi4py import MPI

from ferrofem.ferrogel import Ferrogel
from ferrofem.scene import load_scene

TOP = Path(__file__).resolve().parents[1]
SCENE = TOP / "scenes" / "paper_stretch.toml"


def timed(comm, fn):
    """(wall seconds, result) of fn() between barriers."""
    comm.barrier()
    t0 = time.perf_counter()
    out = fn()
    comm.barrier()
    return time.perf_counter() - t0, out


def reference_jacobian(scene_path, comm, coupling: str = "unmag"):
    """(Ferrogel, K_z) of the paper sample, seed 1, at its reference state (unmag default)."""
    sc = load_scene(scene_path)
    d = sc.to_dict()
    d["magnetics"].update(coupling=coupling)
    d["chains"].update(seed=1)
    fg = Ferrogel(sc.replace(magnetics=d["magnetics"], chains=d["chains"]), comm)
    fg.fix_clamps()
    fg.set_state(fg.z)
    fg.residual(fg.r)
    return fg, fg.jacobian()


def setup(description: str, extra=None):
    """Parse --scene and --repeats; (args, comm, Ferrogel, K_z) on COMM_WORLD.

    extra: a function adding a benchmark's own options to the parser, or None.
    """
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--scene", default=str(SCENE))
    ap.add_argument("--repeats", type=int, default=3)
    if extra is not None:
        extra(ap)
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    fg, A = reference_jacobian(args.scene, comm)
    return args, comm, fg, A


def factor_timings(comm, A, make, b, x, repeats: int, solves: int):
    """Time `make()` (a KSP factorising A), `repeats` refactorisations and `solves` solves.

    Returns (first s, median refactorisation s, median solve s, the KSP); x = A⁻¹ b after.
    """
    first, ksp = timed(comm, make)
    numeric = []
    for _ in range(repeats):
        A.shift(1e-30)  # a new matrix state, set again: the set-up refactorises numerically
        ksp.setOperators(A)
        numeric.append(timed(comm, ksp.setUp)[0])
    times = [timed(comm, lambda: ksp.solve(b, x))[0] for _ in range(solves)]
    return first, statistics.median(numeric), statistics.median(times), ksp


def report(comm, fg, columns, rows, vectors, note: str = "") -> None:
    """Print the table (rank 0: a title line, the header of `columns`, `rows`); free all."""
    if comm.rank == 0:
        print(f"\nunmag paper sample, {fg.N_z} reduced unknowns, {comm.size} rank(s){note}\n")
        print("| " + " | ".join(columns) + " |")
        print("|" + "---|" * len(columns))
        print("\n".join(rows))
    for v in vectors:
        v.destroy()
    fg.destroy()
