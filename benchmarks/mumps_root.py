"""What the exact parallel inertia costs: MUMPS LDLᵀ of the paper sample's K_z, ICNTL(13) = 1 vs 0.

Usage (from the repository root), serially and on 2 ranks, one after the other:

    .venv/bin/python benchmarks/mumps_root.py
    mpirun -n 2 .venv/bin/python benchmarks/mumps_root.py

ferrofem factorises K_z with ICNTL(13) = 1 (the root front is factorised sequentially, not by
ScaLAPACK) because only then is MUMPS's count of negative pivots — the inertia the stability
check reads — exact in parallel. This measures what that costs: for the unmag member of
`scenes/paper_stretch.toml` (seed 1, fixed clamps, the reference state), the median over
`--repeats` of the numerical refactorisation (the symbolic analysis is done once) and of a
triangular solve, with ICNTL(13) = 1 and 0, and prints a Markdown row per setting. On one
rank ScaLAPACK is not used either way; the serial rows are the baseline of the speed-up.
"""

import argparse
import statistics
import time
from pathlib import Path

from mpi4py import MPI

from ferrofem import stability
from ferrofem.scene import load_scene
from ferrofem.solver import Ferrogel

TOP = Path(__file__).resolve().parents[1]


def timed(comm, fn):
    """(wall seconds, result) of fn() between barriers."""
    comm.barrier()
    t0 = time.perf_counter()
    out = fn()
    comm.barrier()
    return time.perf_counter() - t0, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(TOP / "scenes" / "paper_stretch.toml"))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    sc = load_scene(args.scene)
    d = sc.to_dict()
    d["magnetics"].update(coupling="unmag")
    d["chains"].update(seed=1)
    fg = Ferrogel(sc.replace(magnetics=d["magnetics"], chains=d["chains"]), comm)
    fg.fix_clamps()
    fg.set_state(fg.z)
    fg.residual(fg.r)
    A = fg.jacobian()
    b, x = fg.z.duplicate(), fg.z.duplicate()
    b.set(1.0)
    rows = []
    for root in (1, 0):
        first, ksp = timed(comm, lambda root=root: stability.factor(
            A, comm, cholesky=True, sequential_root=bool(root)))
        numeric = []
        for _ in range(args.repeats):
            A.shift(1e-30)  # a new matrix state, set again: the set-up refactorises numerically
            ksp.setOperators(A)
            numeric.append(timed(comm, ksp.setUp)[0])
        solves = [timed(comm, lambda ksp=ksp: ksp.solve(b, x))[0] for _ in range(5 * args.repeats)]
        neg = stability.inertia_of(ksp).negative
        rows.append(f"| {comm.size} | {root} | {first:.2f} | {statistics.median(numeric):.2f} | "
                    f"{statistics.median(solves):.3f} | {neg} |")
        ksp.destroy()
    if comm.rank == 0:
        print(f"\nunmag paper sample, {fg.N_z} reduced unknowns, {comm.size} rank(s)\n")
        print("| ranks | ICNTL(13) | analysis + factorisation s | refactorisation s (median) "
              "| solve s (median) | negative pivots |")
        print("|---|---|---|---|---|---|")
        print("\n".join(rows))
    for v in (b, x):
        v.destroy()
    fg.destroy()


if __name__ == "__main__":
    main()
