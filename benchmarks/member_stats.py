"""What a stretch run cost and where it ended: one Markdown row per run directory.

Usage (from the repository root):

    .venv/bin/python benchmarks/member_stats.py out/ensemble_full/free_B0,0,0_s2 [MORE ...]

Reads each run's `steps.csv` and `summary.json` (a live run's too: the row then stops at its
last step). Columns:

- steps, and the wall time: the whole run, and the equilibration (step 0) apart;
- the median and mean wall time per load step (differences of `wall_s`; the first load
  step is left out, as it carries form compilation);
- Newton iterations and Jacobians per load step, and the totals of saddle escapes and failed
  attempts (`summary.json`);
- the most inverted cells on the way, and those left at the end;
- the hysteresis area ∫F dε (loading minus unloading, first cycle, trapezoid on each
  branch's own strains: the member's, without the figures' common grid);
- the total energy at the start (step 0) and how far the end lies from it; the clamp force
  at the end; S_m at the start and the end.

The figures of `benchmarks/RESULTS.md` and `demos/README.md`'s member tables come from it.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ferrofem.ensemble import branches, read_steps

COLUMNS = ("run", "status", "steps", "wall (min)", "equil. (min)", "s/step median",
           "s/step mean", "Newton/step", "Jacobians/step", "escapes", "failed",
           "inverted max", "inverted end", "hysteresis (F0)", "E start", "E end − start",
           "F end (F0)", "S_m start", "S_m end")


def hysteresis(rows: list[dict]) -> float:
    """∫F dε on loading minus on unloading, each branch on its own strains (NaN if open)."""
    el, yl, eu, yu, complete = branches(rows, "force")
    if not complete:
        return float("nan")
    return float(np.trapz(yl, el) - np.trapz(yu, eu))


def stats(run: Path) -> dict:
    """The row of `run` as {column: value}."""
    rows = read_steps(run)
    if not rows:
        raise SystemExit(f"{run}: no steps.csv with any step")
    summ = json.loads((run / "summary.json").read_text()) if (run / "summary.json").exists() \
        else {}
    num = {k: np.array([float(r[k]) for r in rows]) for k in
           ("wall_s", "newton_its", "jacobians", "escaped", "inverted_cells", "energy_total",
            "force", "S_m")}
    step = np.diff(num["wall_s"])[1:]  # load steps after the first
    loads = len(rows) - 1
    return {
        "run": run.name,
        "status": summ.get("status", "running or interrupted"),
        "steps": loads,
        "wall (min)": num["wall_s"][-1] / 60,
        "equil. (min)": num["wall_s"][0] / 60,
        "s/step median": float(np.median(step)) if len(step) else float("nan"),
        "s/step mean": float(np.mean(step)) if len(step) else float("nan"),
        "Newton/step": num["newton_its"][1:].sum() / max(loads, 1),
        "Jacobians/step": num["jacobians"][1:].sum() / max(loads, 1),
        "escapes": int(num["escaped"].sum()),
        "failed": summ.get("failed_attempts", "?"),
        "inverted max": int(num["inverted_cells"].max()),
        "inverted end": int(num["inverted_cells"][-1]),
        "hysteresis (F0)": hysteresis(rows),
        "E start": num["energy_total"][0],
        "E end − start": num["energy_total"][-1] - num["energy_total"][0],
        "F end (F0)": num["force"][-1],
        "S_m start": num["S_m"][0],
        "S_m end": num["S_m"][-1],
    }


def fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"
    return str(v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run directories (with steps.csv)")
    args = ap.parse_args(argv)
    table = [stats(r) for r in args.runs]
    print("| " + " | ".join(COLUMNS) + " |")
    print("|" + "---|" * len(COLUMNS))
    for row in table:
        print("| " + " | ".join(fmt(row[c]) for c in COLUMNS) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
