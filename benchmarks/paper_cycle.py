"""Time the paper's sample through its stretch cycle (0 → 150 % → 0) and report per step.

Usage (from the repository root; 2 ranks is this machine's size):

    mpirun -n 2 .venv/bin/python benchmarks/paper_cycle.py --coupling cov-aligned \
        --out /tmp/paper_cycle
    mpirun -n 2 .venv/bin/python benchmarks/paper_cycle.py --coupling cov-aligned \
        --out /tmp/paper_cycle_newton --chord-max-it 0 --stop-after 10

Runs `scenes/paper_stretch.toml` (96 particles, P1 lc 0.35 R, steps of 1 %) with the given
coupling and field through the stretch protocol, stability check on, as the figure demos'
``--full`` mode does. The run is resumable: started again with the same --out it continues
from its last checkpoint (the timings then cover the resumed part only). At the end it prints,
from steps.csv, the equilibration time and, per phase (loading, unloading), the number of
steps, the median and mean wall time per step, Newton and chord iterations and Jacobian
assemblies per step, and the whole cycle's wall time (or its extrapolation with
--stop-after).
"""

import argparse
import csv
import statistics
import time
from pathlib import Path

from mpi4py import MPI

from bench_common import add_scene_args, log_to_console, varied_scene

from ferrofem.protocol import StretchRun


def table(rows: list[dict], total_steps: int) -> str:
    """Markdown summary of a steps.csv (rows as dicts of strings)."""
    wall = [float(r["wall_s"]) for r in rows]
    per = [b - a for a, b in zip(wall, wall[1:], strict=False)]
    out = [f"equilibration: {wall[0]:.0f} s, {rows[0]['newton_its']} Newton iterations", "",
           "| phase | steps | s per step (median / mean) | Newton its | chord its | "
           "Jacobians | max strain |", "|---|---|---|---|---|---|---|"]
    for phase in ("load", "unload"):
        idx = [i for i in range(1, len(rows)) if rows[i]["phase"] == phase]
        if not idx:
            continue
        t = [per[i - 1] for i in idx]

        def mean(key, idx=idx):
            return statistics.fmean(float(rows[i][key]) for i in idx)

        out.append(f"| {phase} | {len(idx)} | {statistics.median(t):.2f} / "
                   f"{statistics.fmean(t):.2f} | {mean('newton_its'):.2f} | "
                   f"{mean('chord_its'):.1f} | {mean('jacobians'):.2f} | "
                   f"{max(float(rows[i]['strain']) for i in idx):.2f} |")
    steps = len(rows) - 1
    if steps:
        mean_step = (wall[-1] - wall[0]) / steps
        done = "" if steps >= total_steps else (
            f" (extrapolated from {steps} of {total_steps} steps: "
            f"{wall[0] + mean_step * total_steps:.0f} s)")
        out.append("")
        out.append(f"cycle: {wall[-1]:.0f} s for {steps} load steps{done}")
    return "\n".join(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_scene_args(ap)
    ap.add_argument("--chord-max-it", type=int, default=None,
                    help="solver.chord_max_it (default: the scene's)")
    ap.add_argument("--stop-after", type=int, default=None, help="stop after N load steps")
    ap.add_argument("--max-strain", type=float, default=None)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    log_to_console(MPI.COMM_WORLD)
    sc, d = varied_scene(args)
    if args.chord_max_it is not None:
        d["solver"].update(chord_max_it=args.chord_max_it)
    if args.max_strain is not None:
        d["load"].update(max_strain=args.max_strain)
    sc = sc.replace(magnetics=d["magnetics"], chains=d["chains"], solver=d["solver"],
                    load=d["load"])
    resume = (args.out / "checkpoint" / "meta.json").exists()
    t0 = time.perf_counter()
    summary = StretchRun(sc, args.out, MPI.COMM_WORLD, resume=resume,
                         stop_after=args.stop_after).run()
    wall = time.perf_counter() - t0
    if MPI.COMM_WORLD.rank:
        return
    with open(args.out / "steps.csv") as f:
        rows = list(csv.DictReader(f))
    total = round(2 * sc.load.max_strain * sc.load.cycles / sc.load.step)
    print(f"\n{args.coupling}, B = ({args.field}) B0, seed {args.seed}, "
          f"{MPI.COMM_WORLD.size} rank(s), {summary['dofs']['reduced']} reduced unknowns; "
          f"status: {summary['status']}; this process {wall:.0f} s, "
          f"peak {summary['peak_rss_gib']:.2f} GiB per rank\n")
    print(table(rows, total))


if __name__ == "__main__":
    main()
