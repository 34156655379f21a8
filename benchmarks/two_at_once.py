"""What two processes at once get from this machine: the ceiling of any 2-rank speed-up.

Usage (from the repository root, on a quiet machine):

    .venv/bin/python benchmarks/two_at_once.py                  # dgemm, triad, MUMPS
    .venv/bin/python benchmarks/two_at_once.py --kernels mumps --repeats 5

Each kernel runs in one process alone, then in two independent processes at the same time
(started together; each waits for the other's set-up before its timed loop). If one copy
takes t₁ alone and t₂ when two run at once, two ranks sharing the same work perfectly can
gain at most 2·t₁/t₂ over one: that is the machine's ceiling for `mpirun -n 2`, and for an
ensemble of serial members run two at a time it is the throughput gain itself.

Kernels:

- ``dgemm``: C = A·B, 2000 × 2000 doubles (compute-bound; the BLAS MUMPS calls);
- ``triad``: a = b + s·c over 3 × 20 M doubles (memory-bound, 480 MB per pass, as STREAM);
- ``mumps``: the numerical LDLᵀ refactorisation of the paper sample's K_z (93 680 reduced
  unknowns; `paper_matrix.reference_jacobian`), serial MUMPS as a serial member uses it.

Prints per kernel the median time alone and two at once (each copy), the slowdown t₂/t₁ and
the ceiling 2·t₁/t₂.
"""

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TOP = Path(__file__).resolve().parents[1]


def _kernel(name: str):
    """(set-up, one timed call) of a kernel."""
    if name == "dgemm":
        rng = np.random.default_rng(0)
        a, b = rng.random((2000, 2000)), rng.random((2000, 2000))
        return lambda: a @ b
    if name == "triad":
        b, c = np.ones(20_000_000), np.full(20_000_000, 2.0)
        a = np.empty_like(b)

        def triad():
            np.multiply(c, 3.0, out=a)
            np.add(a, b, out=a)
        return triad
    if name == "mumps":
        sys.path.insert(0, str(TOP / "benchmarks"))
        from mpi4py import MPI

        from paper_matrix import SCENE, reference_jacobian

        from ferrofem import stability

        fg, A = reference_jacobian(SCENE, MPI.COMM_SELF)
        ksp = stability.factor(A, MPI.COMM_SELF, cholesky=True)
        ksp.setUp()

        def refactor():
            A.shift(1e-30)  # a new matrix state: setUp refactorises numerically
            ksp.setOperators(A)
            ksp.setUp()
        return refactor
    raise SystemExit(f"unknown kernel {name!r}; expected dgemm, triad or mumps")


def worker(name: str, repeats: int, ready: Path, others: list[Path], out: Path) -> None:
    """Set the kernel up, wait until every other copy is set up too, time `repeats` calls."""
    call = _kernel(name)
    call()  # warm-up
    ready.touch()
    while not all(p.exists() for p in others):
        time.sleep(0.05)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    out.write_text(json.dumps(times))


def run(name: str, copies: int, repeats: int) -> list[float]:
    """Median time per call of each of `copies` simultaneous worker processes."""
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        ready = [d / f"ready{i}" for i in range(copies)]
        outs = [d / f"out{i}.json" for i in range(copies)]
        procs = [subprocess.Popen(
            [sys.executable, __file__, "--worker", name, "--repeats", str(repeats),
             "--ready", str(ready[i]), "--out", str(outs[i]),
             "--others", *[str(p) for p in ready if p != ready[i]]])
            for i in range(copies)]
        for p in procs:
            if p.wait() != 0:
                raise SystemExit(f"{name}: a worker failed (exit {p.returncode})")
        return [statistics.median(json.loads(o.read_text())) for o in outs]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kernels", default="dgemm,triad,mumps")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--ready", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--others", type=Path, nargs="*", default=[], help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args.worker, args.repeats, args.ready, args.others, args.out)
        return
    print("| kernel | alone s | two at once s (each) | slowdown | ceiling of 2 ranks |")
    print("|---|---|---|---|---|")
    for name in args.kernels.split(","):
        (t1,) = run(name, 1, args.repeats)
        t2 = run(name, 2, args.repeats)
        slow = statistics.fmean(t2) / t1
        print(f"| {name} | {t1:.4f} | {t2[0]:.4f}, {t2[1]:.4f} | {slow:.2f} | "
              f"{2 / slow:.2f}× |", flush=True)


if __name__ == "__main__":
    main()
