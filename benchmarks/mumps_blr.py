"""Block low-rank (BLR) MUMPS and the fill-reducing ordering on the paper sample's K_z.

Usage (from the repository root):

    .venv/bin/python benchmarks/mumps_blr.py [--repeats 3] [--only "full rank"]
    mpirun -n 2 .venv/bin/python -m mpi4py benchmarks/mumps_blr.py --only "full rank"

Every Jacobian of a load step costs one MUMPS LDLᵀ factorisation of K_z (93 680 unknowns on
the paper's sample); it is the largest single cost of a step. MUMPS can compress the
off-diagonal blocks of its fronts to low rank (ICNTL(35), dropping at relative accuracy
CNTL(7); Amestoy et al., SIAM J. Sci. Comput. 37 (2015) A1451) and orders by METIS or SCOTCH
(ICNTL(7)); its parallel analysis (ICNTL(28) = 2) needs PT-SCOTCH or ParMETIS, which
Debian's MUMPS 5.5 is not built with (INFOG(1) = -38). For the unmag member of
`scenes/paper_stretch.toml` (seed 1, fixed clamps, the reference state) this prints, per
setting, side by side in one run: the first factorisation (analysis included), the median
refactorisation and triangular solve, the solve's relative residual ‖K x − b‖/‖b‖, and the
inertia of K − σI with σ = 1e-3 · mean diag K (a matrix with negative eigenvalues, as at a
saddle) against the full-rank count.
"""


from petsc4py import PETSc

from paper_matrix import factor_timings, setup

from ferrofem import stability

SETTINGS = (
    ("full rank, ordering auto", {}, {}),
    ("full rank, METIS", {7: 5}, {}),
    ("full rank, SCOTCH", {7: 3}, {}),
    ("full rank, PORD", {7: 4}, {}),
    ("full rank, AMD", {7: 0}, {}),
    ("full rank, QAMD", {7: 6}, {}),
    ("full rank, no threshold pivoting (CNTL(1) = 0)", {}, {1: 0.0}),
    ("BLR 1e-10", {35: 2}, {7: 1e-10}),
    ("BLR 1e-8", {35: 2}, {7: 1e-8}),
    ("BLR 1e-6", {35: 2}, {7: 1e-6}),
)



def main():
    args, comm, fg, A = setup(__doc__.splitlines()[0], lambda ap: ap.add_argument(
        "--only", default="",
        help="run only the settings whose name contains this text (texts separated by |)"))
    diag = A.getDiagonal()
    sigma = 1e-3 * diag.norm(PETSc.NormType.NORM_1) / diag.getSize()
    diag.destroy()
    b, x, r = fg.z.duplicate(), fg.z.duplicate(), fg.z.duplicate()
    b.setRandom()
    rows = []
    wanted = args.only.split("|")
    for name, icntl, cntl in (s for s in SETTINGS if any(w in s[0] for w in wanted)):
        first, refactor, solve, ksp = factor_timings(
            comm, A, lambda icntl=icntl, cntl=cntl: stability.factor(
                A, comm, cholesky=True, icntl=icntl, cntl=cntl), b, x, args.repeats,
            3 * args.repeats)
        A.mult(x, r)
        r.axpy(-1.0, b)
        resid = r.norm() / b.norm()
        A.shift(-sigma)  # in place: the same factor matrix (and controls) refactorises
        ksp.setOperators(A)
        ksp.setUp()
        try:
            neg = stability.inertia_of(ksp).negative
        except PETSc.Error:  # the factorisation of K − σI failed
            neg = f"failed ({stability.mumps_status(ksp)})"
        A.shift(sigma)
        rows.append(f"| {name} | {first:.2f} | {refactor:.2f} | "
                    f"{solve:.3f} | {resid:.1e} | {neg} |")
        if comm.rank == 0:
            print(rows[-1], flush=True)
        ksp.destroy()
    if comm.rank == 0:
        print(f"\nunmag paper sample, {fg.N_z} reduced unknowns, {comm.size} rank(s), "
              f"sigma = {sigma:.3e}\n")
        print("| setting | analysis + factorisation s | refactorisation s (median) "
              "| solve s (median) | ‖Kx − b‖/‖b‖ | negative pivots of K − σI |")
        print("|---|---|---|---|---|---|")
        print("\n".join(rows))
    for v in (b, x, r):
        v.destroy()
    fg.destroy()


if __name__ == "__main__":
    main()
