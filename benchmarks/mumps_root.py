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


from paper_matrix import factor_timings, report, setup

from ferrofem import stability


def main():
    args, comm, fg, A = setup(__doc__.splitlines()[0])
    b, x = fg.z.duplicate(), fg.z.duplicate()
    b.set(1.0)
    rows = []
    for root in (1, 0):
        first, refactor, solve, ksp = factor_timings(
            comm, A, lambda root=root: stability.factor(
                A, comm, cholesky=True, sequential_root=bool(root)), b, x, args.repeats,
            5 * args.repeats)
        neg = stability.inertia_of(ksp).negative
        rows.append(f"| {comm.size} | {root} | {first:.2f} | {refactor:.2f} | "
                    f"{solve:.3f} | {neg} |")
        ksp.destroy()
    report(comm, fg, ("ranks", "ICNTL(13)", "analysis + factorisation s",
                      "refactorisation s (median)", "solve s (median)", "negative pivots"),
           rows, (b, x))


if __name__ == "__main__":
    main()
