"""The functions a load step spends its time in, per rank: where 2 ranks lose to 1.

Usage (from the repository root; run it serially and on 2 ranks, quiet machine):

    .venv/bin/python benchmarks/profile_top.py scenes/paper_stretch.toml --steps 5 \
        --json /tmp/top1.json
    mpirun -n 2 .venv/bin/python -m mpi4py benchmarks/profile_top.py \
        scenes/paper_stretch.toml --steps 5 --json /tmp/top2.json --against /tmp/top1.json

The equilibration runs unprofiled and leaves its checkpoint. Two copies of it are resumed
under cProfile, one for 1 load step and one for 1 + `--steps`; their difference, divided by
`--steps`, is the load steps' own (the set-up of a resumed run, the first step's symbolic
factorisation and the checkpoint reading cancel). Prints the `--top`
functions by own time (tottime) per load step on each rank, and with `--against` (the
serial run's JSON) the serial figure and the speed-up beside them, then the same for the
groups of `benchmarks/profile_step.py` (cumulative time). A function that costs as much on
2 ranks as serially is a serial part of the step; one that costs more, communication or
waiting (MPI calls show up under their petsc4py / mpi4py names).
"""

import argparse
import cProfile
import json
import pstats
import shutil
import tempfile
import time
from pathlib import Path

from mpi4py import MPI

from ferrofem.protocol import StretchRun
from ferrofem.scene import load_scene

try:
    from profile_step import PARTS
except ImportError:  # run from elsewhere
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from profile_step import PARTS


def key_name(k) -> str:
    file, line, name = k
    if file == "~":
        return name
    return f"{Path(file).name}:{line} {name}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--json", type=Path, default=None, help="write the per-function figures")
    ap.add_argument("--against", type=Path, default=None, help="a serial run's --json")
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    sc = load_scene(args.scene)
    out = Path(comm.bcast(tempfile.mkdtemp(prefix="profile_top_") if comm.rank == 0 else None))
    StretchRun(sc, out / "eq", comm, stop_after=0).run()
    comm.barrier()

    def profiled(name, steps):
        if comm.rank == 0:
            shutil.copytree(out / "eq", out / name)
        comm.barrier()
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        s = StretchRun(sc, out / name, comm, resume=True, stop_after=steps).run()
        prof.disable()
        wall = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
        return wall, s["steps"], pstats.Stats(prof).stats

    wa, na, sa = profiled("a", 1)
    wb, nb, sb = profiled("b", 1 + args.steps)
    n = nb - na
    if n < 1:
        raise SystemExit(f"no load steps between the two runs ({na}, {nb})")
    wall = wb - wa

    def per_step(field):
        a = {key_name(k): v[field] for k, v in sa.items()}
        b = {key_name(k): v[field] for k, v in sb.items()}
        return {k: (b[k] - a.get(k, 0.0)) / n for k in b}

    own, calls = per_step(2), per_step(1)
    parts = {label: (sum(v[3] for k, v in sb.items() if pred(k))
                     - sum(v[3] for k, v in sa.items() if pred(k))) / n
             for label, pred in PARTS}
    every = comm.gather({"own": own, "calls": calls, "parts": parts}, root=0)
    if comm.rank:
        return
    rec = {"ranks": comm.size, "steps": n, "step_s": wall / n, "per_rank": every}
    if args.json:
        args.json.write_text(json.dumps(rec))
    ref = json.loads(args.against.read_text()) if args.against else None
    r0 = every[0]
    print(f"{args.scene}: {comm.size} rank(s), {n} load steps, {wall / n:.3f} s per step"
          + (f" (serial {ref['step_s']:.3f} s: {ref['step_s'] / (wall / n):.2f}×)" if ref
             else "") + "\n")
    head = "| function | calls | " + " | ".join(f"rank {r} s" for r in range(comm.size))
    if ref:
        head += " | serial s | speed-up"
    print(head + " |")
    print("|---" * (head.count("|")) + "|")
    top = sorted(r0["own"], key=r0["own"].get, reverse=True)[:args.top]
    if ref:  # and the serial run's heaviest, should they be light here
        top += [k for k in sorted(ref["per_rank"][0]["own"], key=ref["per_rank"][0]["own"].get,
                                  reverse=True)[:10] if k not in top]
    for k in top:
        row = f"| `{k}` | {r0['calls'].get(k, 0):.0f} | " + " | ".join(
            f"{e['own'].get(k, 0.0):.4f}" for e in every)
        if ref:
            x = ref["per_rank"][0]["own"].get(k, 0.0)
            y = r0["own"].get(k, 0.0)
            row += f" | {x:.4f} | {x / y:.2f}×" if y > 0 else f" | {x:.4f} | —"
        print(row + " |")
    print("\n| group (cumulative) | " + " | ".join(f"rank {r} s" for r in range(comm.size))
          + (" | serial s | speed-up" if ref else "") + " |")
    print("|---" * (comm.size + (3 if ref else 1)) + "|")
    for label in r0["parts"]:
        row = f"| {label} | " + " | ".join(f"{e['parts'][label]:.3f}" for e in every)
        if ref:
            x = ref["per_rank"][0]["parts"][label]
            y = r0["parts"][label]
            row += f" | {x:.3f} | {x / y:.2f}×" if y > 0 else f" | {x:.3f} | —"
        print(row + " |")


if __name__ == "__main__":
    main()
