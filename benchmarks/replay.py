"""Replay load steps of a run from a saved checkpoint, with solver variants side by side.

Usage (from the repository root):

    .venv/bin/python benchmarks/replay.py RUN_COPY --steps 5 --variant lbfgs=0 --variant lbfgs=40

RUN_COPY is a directory holding a run's `checkpoint/`, `scene.toml`, `steps.csv` and, in
newer copies, `mesh/` (the mesh the checkpoint was written on; a copy without it resumes on
the cache's mesh, which must then be the same build; the run itself is never touched), e.g. a
run's `hard_steps/step_NNNNN/`, which the stretch
protocol keeps before each step that needed more than 10 Newton iterations or failed
(its why.json gives the `--steps` that reach the hard step). For each
variant the directory is copied to a scratch folder and resumed for `--steps` load steps
(`StretchRun(resume=True)`, the rank count of the checkpoint), and a Markdown table compares,
per step, the strain, clamp force and energy with the original run's at that strain, and the
Newton and chord/L-BFGS iterations, Jacobians, escapes, failed attempts and wall time.
Variants set module constants, not scene keys (a scene key would change the scene hash that
resuming checks):

- `lbfgs=N`: `SolverOptions.lbfgs_max_it` (0: chord iterations, then Newton);
- `grow=N`: `ferrofem.protocol.GROW_AFTER`;
- `refresh=N`: `SolverOptions.chord_refreshes` (0: L-BFGS straight after the chord
  iterations with the kept factorisation, positive definite at a verified minimum).
- `extend=N`: `SolverOptions.lbfgs_extend` (0: Newton as soon as L-BFGS reaches its limit,
  however close to the goal).
- `restart=N`: `SolverOptions.lbfgs_restarts`;
- `newton=N`: `SolverOptions.step_newton_it` (a load step's Newton budget).
- `fold=N`: `SolverOptions.fold_descent_after` (the failed attempt in a row at which a
  step is re-minimised by descent; 0: at the smallest step only).
- `descent=N`: `SolverOptions.descent_lbfgs_it` (the descent's L-BFGS iterations in all);
- `drefresh=N`: `SolverOptions.descent_refresh_it` (the descent's iterations between
  fresh factorisations of H₀).

The equilibria the variants reach can differ after an instability (another basin); the force
and energy columns show where.
"""

import argparse
import csv
import json
import logging
import shutil
import tempfile
import time
from pathlib import Path

from mpi4py import MPI

from bench_common import log_to_console

from ferrofem import protocol
from ferrofem.options import SolverOptions
from ferrofem.scene import load_scene

#: the variants' knobs: fields of `SolverOptions`
KNOBS = {"lbfgs": "lbfgs_max_it", "grow": "grow_after", "refresh": "chord_refreshes",
         "extend": "lbfgs_extend", "restart": "lbfgs_restarts", "newton": "step_newton_it",
         "fold": "fold_descent_after", "descent": "descent_lbfgs_it",
         "drefresh": "descent_refresh_it"}


def read(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def replay(src: Path, variant: str, steps: int, comm) -> dict:
    """Resume a copy of `src` for `steps` steps with `variant` set; its rows and costs."""
    knobs = {}
    for item in filter(None, variant.split(",")):
        key, value = item.split("=")
        knobs[key] = int(value)
    scratch = Path(tempfile.mkdtemp(prefix="replay_")) if comm.rank == 0 else None
    scratch = Path(comm.bcast(str(scratch) if scratch else None, root=0))
    if comm.rank == 0:
        for name in ("checkpoint", "scene.toml", "steps.csv", "mesh"):
            if name == "mesh" and not (src / name).is_dir():
                continue  # older run copies have none (they read the cache's)
            (shutil.copytree if (src / name).is_dir() else shutil.copy)(src / name,
                                                                        scratch / name)
    comm.barrier()
    logging.getLogger("replay").info("variant %s", variant)
    try:
        sc = load_scene(scratch / "scene.toml")
        options = SolverOptions.from_scene(sc, **{KNOBS[k]: v for k, v in knobs.items()})
        t0 = time.perf_counter()
        meta_step, wall0 = run_progress(scratch)
        run = _Timed(sc, scratch, comm, resume=True, stop_after=meta_step + steps,
                     options=options)
        summary = run.run()
        wall = time.perf_counter() - t0
        rows = [r for r in read(scratch / "steps.csv") if int(r["step"]) > meta_step]
        attempts = read(scratch / "attempts.csv")  # (only this replay's: none before)
        return {"rows": rows, "attempts": attempts, "wall": wall, "status": summary["status"],
                "from": meta_step, "wall0": wall0}
    finally:
        comm.barrier()
        if comm.rank == 0:
            shutil.rmtree(scratch, ignore_errors=True)


class _Timed(protocol.StretchRun):
    """A resumed run whose step clock starts after the set-up (mesh, forms, checkpoint)."""

    def resumed(self, fg):
        prog = super().resumed(fg)
        self.t0 = time.perf_counter()
        return prog


def at_strain(original: list[dict], row: dict, column: str) -> str:
    """The original run's `column` at `row`'s strain on its branch (cycle and phase).

    Exact where the original has that strain, "~" linearly interpolated between its
    neighbouring steps, "—" outside its range.
    """
    branch = [r for r in original if r["cycle"] == row["cycle"] and r["phase"] == row["phase"]]
    e = float(row["strain"])
    for r in branch:
        if abs(float(r["strain"]) - e) < 1e-9:
            return f"{float(r[column]):.7g}"
    for a, b in zip(branch[:-1], branch[1:], strict=True):
        ea, eb = float(a["strain"]), float(b["strain"])
        if min(ea, eb) < e < max(ea, eb):
            t = (e - ea) / (eb - ea)
            return f"~{(1 - t) * float(a[column]) + t * float(b[column]):.7g}"
    return "—"


def run_progress(d: Path) -> tuple[int, float]:
    """(step, wall_s) of the checkpoint in `d`."""
    prog = json.loads((d / "checkpoint" / "meta.json").read_text())["progress"]
    return int(prog["step"]), float(prog["wall_s"])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--original", type=Path, default=None,
                    help="the original run's steps.csv or run directory (default: "
                    "RUN/steps.csv)")
    ap.add_argument("--variant", action="append", default=None,
                    help="comma-separated knob=value (lbfgs, grow, refresh, extend, "
                    "restart, newton, fold); repeatable")
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    log_to_console(comm)
    variants = args.variant or ["lbfgs=0", f"lbfgs={SolverOptions().lbfgs_max_it}"]
    original = args.original or args.run / "steps.csv"
    if original.is_dir():
        original = original / "steps.csv"
    original = read(original)
    results = {v: replay(args.run, v, args.steps, comm) for v in variants}
    if comm.rank:
        return
    print(f"\nreplay of {args.run} from step {results[variants[0]]['from']}, "
          f"{args.steps} steps, {comm.size} rank(s)\n")
    print("(original: the original run at the same strain, cycle and phase; ~ interpolated "
          "linearly between its neighbouring steps)\n")
    print("| variant | step | strain | force (original) | force | energy (original) | energy "
          "| Newton its | chord + L-BFGS its | Jacobians | escaped | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for v, res in results.items():
        prev = res["wall0"]
        for r in res["rows"]:
            w = float(r["wall_s"])
            dt = w - prev
            prev = w
            f_o, e_o = at_strain(original, r, "force"), at_strain(original, r, "energy_total")
            print(f"| {v} | {r['step']} | {float(r['strain']):.6g} | {f_o} | "
                  f"{float(r['force']):.6g} | {e_o} | {float(r['energy_total']):.7g} | "
                  f"{r['newton_its']} | {r['chord_its']} | {r['jacobians']} | {r['escaped']} | "
                  f"{dt:.1f} |")
    print("\n| variant | failed attempt before step | target | wall s lost | reason |")
    print("|---|---|---|---|---|")
    for v, res in results.items():
        for a in res["attempts"]:
            if int(a["step"]) > res["from"]:
                print(f"| {v} | {a['step']} | {float(a['target']):.4f} | "
                      f"{float(a['wall_s_lost']):.1f} | {a['reason'][:160]} |")
    print("\n| variant | status | steps | failed attempts | Jacobians | wall s (resume incl.) |")
    print("|---|---|---|---|---|---|")
    for v, res in results.items():
        jac = sum(int(r["jacobians"]) for r in res["rows"])
        print(f"| {v} | {res['status']} | {len(res['rows'])} | {len(res['attempts'])} | {jac} | "
              f"{res['wall']:.0f} |")


if __name__ == "__main__":
    main()
