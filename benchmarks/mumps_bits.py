"""Is MUMPS's LDLᵀ solve of the paper sample's K_z bit-reproducible, serially and on 2 ranks?

Usage (from the repository root):

    .venv/bin/python benchmarks/mumps_bits.py
    mpirun -n 2 .venv/bin/python -m mpi4py benchmarks/mumps_bits.py

A resumed serial run repeats its steps bit for bit (tests/test_stretch.py), but replays of
the same checkpoint on 2 ranks took 20, 22 and 27 Newton iterations through a flip cascade
(benchmarks/RESULTS.md, "Newton's budget 10 against 30"). This looks for the parts that
differ between repeats: the assembly of K_z and of the residual, and MUMPS. For the unmag
member of `scenes/paper_stretch.toml` (seed 1, fixed clamps, every unknown moved off the
reference state by up to 1e-3) it assembles the residual and K_z `--repeats` times, and
factorises and solves K_z x = b (b = 1) that many times with new factorisations (analysis
included) and with numerical refactorisations of one, and prints, against the first
repeat, the largest difference of each (0 means bit-identical).
"""

from petsc4py import PETSc

import numpy as np
from paper_matrix import report, setup

from ferrofem import stability


def _max_abs(comm, a) -> float:
    from mpi4py import MPI

    return comm.allreduce(float(np.abs(a).max()) if a.size else 0.0, op=MPI.MAX)


def main():
    args, comm, fg, A = setup(__doc__.splitlines()[0])
    b, x = fg.z.duplicate(), fg.z.duplicate()
    b.set(1.0)
    rows = []

    def differences(name, arrays):
        ref = arrays[0]
        scale = _max_abs(comm, ref) or 1.0
        d = [_max_abs(comm, a - ref) / scale for a in arrays[1:]]
        rows.append(f"| {name} | {len(arrays)} | {max(d):.1e} | "
                    f"{sum(v == 0.0 for v in d)} of {len(d)} |")

    # the residual and K_z, assembled again at the same state: off the reference state
    # (where the residual is 0), every unknown moved by up to 1e-3 (R or rad)
    lo, hi = fg.z.getOwnershipRange()
    fg.z.setArray(1e-3 * np.sin(np.arange(lo, hi, dtype=float)))
    res, mats = [], []
    for _ in range(args.repeats):
        fg.set_state(fg.z)
        fg.residual(fg.r)
        res.append(fg.r.getArray(readonly=True).copy())
        K = fg.jacobian()
        mats.append(K.getValuesCSR()[2].copy())
    differences("residual", res)
    differences("K_z entries", mats)
    # new factorisations (symbolic analysis each time)
    sols = []
    for _ in range(args.repeats):
        ksp = stability.factor(A, comm, cholesky=True)
        ksp.solve(b, x)
        sols.append(x.getArray(readonly=True).copy())
        ksp.destroy()
    differences("solve, new factorisation each time", sols)
    # numerical refactorisations of one analysis
    ksp = stability.factor(A, comm, cholesky=True)
    sols = []
    for _ in range(args.repeats):
        A.shift(1e-30)  # a new matrix state (below the entries' last bit): refactorise
        ksp.setOperators(A)
        ksp.setUp()
        ksp.solve(b, x)
        sols.append(x.getArray(readonly=True).copy())
    differences("solve, numerical refactorisations", sols)
    # repeated solves with one factorisation
    sols = []
    for _ in range(args.repeats):
        ksp.solve(b, x)
        sols.append(x.getArray(readonly=True).copy())
    differences("solve, one factorisation", sols)
    ksp.destroy()
    report(comm, fg, ("quantity", "repeats", "largest difference / max",
                      "bit-identical repeats"), rows, (b, x),
           f", PETSc {'.'.join(map(str, PETSc.Sys.getVersion()))}")


if __name__ == "__main__":
    main()
