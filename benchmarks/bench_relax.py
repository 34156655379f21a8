"""Cost of one relax solve: mesh, assembly, PtAP, linear solve, Newton iterations, memory.

Usage (from the repository root; one solver per process so peak memory is per solver):

    .venv/bin/python benchmarks/bench_relax.py scenes/box32.toml --linear direct
    .venv/bin/python benchmarks/bench_relax.py scenes/paper_sample.toml --linear iterative
    mpirun -n 2 .venv/bin/python benchmarks/bench_relax.py scenes/box32.toml

Prints one Markdown table row. Times are wall seconds on rank 0 (median of 3 for the
assembly and PtAP); peak memory is the largest resident set over the ranks.
"""

import argparse
import resource
import statistics
import time

from mpi4py import MPI

from ferrofem.ferrogel import Ferrogel
from ferrofem.meshing import build_mesh
from ferrofem.scene import load_scene


def median_time(f, n=3):
    ts = []
    for _ in range(n):
        MPI.COMM_WORLD.barrier()
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--linear", default="direct", choices=["direct", "iterative"])
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    sc = load_scene(args.scene)
    sc = sc.replace(solver={**sc.to_dict()["solver"], "linear": args.linear})
    t0 = time.perf_counter()
    info = build_mesh(sc, force=True) if comm.rank == 0 else None
    info = comm.bcast(info, root=0)
    t_mesh = time.perf_counter() - t0
    fg = Ferrogel(sc, comm)
    t_assemble = median_time(fg.assemble_K)
    t_residual = median_time(lambda: fg.residual(fg.r))
    fg.jacobian()  # creates K P and K_z; then the numeric products as `jacobian` makes them
    KP = fg.K.matMult(fg.P)
    t_ptap = median_time(lambda: (fg.K.matMult(fg.P, result=KP),
                                  fg.P.transposeMatMult(KP, result=fg.Kz)))
    KP.destroy()
    # one linear solve (set-up/factorisation + solve) with the reduced Jacobian at the
    # reference state, right-hand side A x for a random x
    fg.residual(fg.r)
    A = fg.jacobian()
    ksp = fg.snes.getKSP()  # (made at the first use)
    ksp.setOperators(A)
    x, rhs, dz = fg.z.duplicate(), fg.z.duplicate(), fg.z.duplicate()
    x.setRandom()
    A.mult(x, rhs)
    comm.barrier()
    t0 = time.perf_counter()
    ksp.solve(rhs, dz)
    t_lin = time.perf_counter() - t0
    dz.axpy(-1.0, x)
    lin_err = dz.norm() / x.norm()
    x.destroy()
    rhs.destroy()
    lin_its = ksp.getIterationNumber()
    dz.destroy()
    t0 = time.perf_counter()
    fg.relax()
    t_relax = time.perf_counter() - t0
    its = sum(r.iterations for r in fg.records)
    mem = comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, op=MPI.MAX) / 2**20
    dofs = comm.allreduce(fg.n_own, op=MPI.SUM)
    fg.destroy()
    if comm.rank == 0:
        lin = f"{t_lin:.2f}" + (f" ({lin_its} its)" if args.linear == "iterative" else "")
        lin += f", err {lin_err:.0e}"
        print("| scene | ranks | linear | cells | dofs (full / reduced) | mesh s | K assembly s |"
              " residual s | PtAP s | one linear solve s | Newton its | relax s | peak GiB |")
        print(f"| {args.scene} | {comm.size} | {args.linear} | {info.cells} | {dofs} / {fg.N_z} |"
              f" {t_mesh:.1f} | {t_assemble:.2f} | {t_residual:.2f} | {t_ptap:.2f} | {lin} |"
              f" {its} | {t_relax:.1f} | {mem:.2f} |")


if __name__ == "__main__":
    main()
