"""Which parts of a load step gain on more ranks: time each part serially and on N ranks.

Usage (from the repository root; run serially first, then on 2 ranks against its output):

    .venv/bin/python benchmarks/parallel_parts.py --json /tmp/parts1.json
    mpirun -n 2 .venv/bin/python -m mpi4py benchmarks/parallel_parts.py \
        --json /tmp/parts2.json --against /tmp/parts1.json

Builds the paper's sample (`scenes/paper_stretch.toml`, seed 1, clamps fixed; cov⇉ by
default) at its reference state and times, as medians of --repeats calls between barriers,
the parts a load step is made of: `set_state` (z → u, q), the prolongation P's update (for
the Jacobian only), the residual's FE assembly, PᵀR, the particle terms' gradient, the
whole residual, the energy, the Jacobian (assembly, PᵀKP, particle block) and its dense
particle block alone, the LDLᵀ refactorisation (MUMPS, as the stability check makes it)
and one solve with it. With --against, a column gives the speed-up over that earlier run's
figures. A load step of the present solver is one Jacobian, one refactorisation and, per
chord or L-BFGS iteration, one solve, one `set_state` and one residual (plus energies in
L-BFGS's line search).
"""

import argparse
import json
import platform
import statistics
import time

from mpi4py import MPI

from paper_matrix import SCENE, reference_jacobian, timed

from ferrofem import stability


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(SCENE))
    ap.add_argument("--coupling", default="cov-aligned")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--json", help="write the medians here")
    ap.add_argument("--against", help="a serial run's --json: add the speed-up column")
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    t0 = time.perf_counter()
    fg, A = reference_jacobian(args.scene, comm, args.coupling)
    setup_s = time.perf_counter() - t0
    ksp = stability.factor(A, comm, cholesky=True)
    b, x = A.createVecs()
    b.set(1.0)

    def refactorise():
        ksp.getPC().setReusePreconditioner(False)
        A.shift(1e-30)  # a new matrix state: the set-up refactorises numerically
        ksp.setOperators(A)
        ksp.setUp()

    parts = {
        "set_state (u, q from z; P only for the Jacobian)": lambda: fg.set_state(fg.z),
        "residual: FE assembly": fg.assemble_b,
        "residual: PᵀR (without P, `restrict`)": lambda: fg.restrict(fg.b, fg.r),
        "P at a new state (`update_P`, once per Jacobian)":
            lambda: fg.layout.update_P(fg.jacobian_basis(), fg.R_ref),
        "residual: particle terms' gradient": lambda: fg.T_aug.T @ fg.particle_q_gradient(),
        "residual (whole)": lambda: fg.residual(fg.r),
        "energy": fg.energy,
        "Jacobian (K, PᵀKP, particle block)": fg.jacobian,
        "Jacobian: particle block (dense, on the owner rank)": fg.particle_block,
        "LDLᵀ refactorisation (MUMPS)": refactorise,
        "solve with the factors": lambda: ksp.solve(b, x),
    }
    med = {}
    for label, fn in parts.items():
        med[label] = statistics.median(timed(comm, fn)[0] for _ in range(args.repeats))
    if comm.rank:
        return
    ref = json.load(open(args.against))["parts"] if args.against else None
    print(f"paper sample, {args.coupling}, {fg.N_z} reduced unknowns, {comm.size} rank(s), "
          f"{platform.node()}; set-up {setup_s:.0f} s; medians of {args.repeats}\n")
    head = "| part | s |" + (f" serial s | speed-up on {comm.size} |" if ref else "")
    print(head)
    print("|---|---|" + ("---|---|" if ref else ""))
    for label, t in med.items():
        row = f"| {label} | {t:.4f} |"
        if ref and label in ref:
            row += f" {ref[label]:.4f} | {ref[label] / t:.2f}× |"
        print(row)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"ranks": comm.size, "coupling": args.coupling, "parts": med}, f,
                      indent=1)


if __name__ == "__main__":
    main()
