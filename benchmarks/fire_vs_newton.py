"""Newton (PETSc SNES) against FIRE on the same scene, load steps and force tolerance.

Usage (from the repository root):

    .venv/bin/python benchmarks/fire_vs_newton.py scenes/detachment.toml \
        --max-strain 0.04 --step 0.02 --atol 1e-8

Runs the stretch protocol twice (stability checks off, so both do only the minimisation
and the tangent predictor), then prints a Markdown table per accepted state: clamp force of
each method and their relative difference, largest particle position difference, wall time,
Newton iterations or FIRE steps, and residual / Jacobian assemblies; then the Newton/FIRE
ratios of the mean wall time per load step (equilibration excluded).
"""

import argparse
import csv
import tempfile
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from ferrofem.protocol import run_stretch
from ferrofem.scene import load_scene


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--max-strain", type=float, default=0.04)
    ap.add_argument("--step", type=float, default=0.02)
    ap.add_argument("--atol", type=float, default=1e-8)
    ap.add_argument("--size", type=float, default=None,
                    help="mesh.size in R (default: the scene's)")
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temp dir)")
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    base = Path(args.out or tempfile.mkdtemp(prefix="fire_vs_newton_"))
    sc0 = load_scene(args.scene).replace(
        load={"kind": "stretch", "max_strain": args.max_strain, "step": args.step})
    if args.size is not None:
        sc0 = sc0.replace(mesh={**sc0.to_dict()["mesh"], "size": args.size})
    rows, total = {}, {}
    for method in ("newton", "fire"):
        sc = sc0.replace(solver={"method": method, "atol": args.atol, "rtol": 0.0})
        t0 = time.perf_counter()
        s = run_stretch(sc, base / method, comm, check_stability=False)
        total[method] = time.perf_counter() - t0
        if s["status"] != "completed":
            raise SystemExit(f"{method}: {s['status']}")
        with open(base / method / "steps.csv") as f:
            rows[method] = list(csv.DictReader(f))
    if comm.rank:
        return
    n, f = rows["newton"], rows["fire"]
    print(f"scene {args.scene}, steps of {args.step} to {args.max_strain} and back, "
          f"‖r_z‖ ≤ {args.atol:g}; runs in {base}\n")
    print("| step | phase | strain | force Newton | force FIRE | rel. diff | max Δx (R) "
          "| wall s N / F | N its / FIRE steps | residuals N / F | Jacobians N / F |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    prev = {"newton": 0.0, "fire": 0.0}
    walls = {"newton": [], "fire": []}
    for a, b in zip(n, f, strict=True):
        i = int(a["step"])
        sa = np.load(base / "newton" / "states" / f"step_{i:05d}.npz")
        sb = np.load(base / "fire" / "states" / f"step_{i:05d}.npz")
        dx = float(np.abs(sa["U"] - sb["U"]).max())
        Fa, Fb = float(a["force"]), float(b["force"])
        rel = abs(Fa - Fb) / max(abs(Fa), 1e-300)
        w = {}
        for m, r in (("newton", a), ("fire", b)):
            w[m] = float(r["wall_s"]) - prev[m]
            prev[m] = float(r["wall_s"])
            if a["phase"] != "equilibrate":
                walls[m].append(w[m])
        print(f"| {i} | {a['phase']} | {float(a['strain']):.3f} | {Fa:.8g} | {Fb:.8g} | "
              f"{rel:.1e} | {dx:.1e} | {w['newton']:.2f} / {w['fire']:.1f} | "
              f"{a['newton_its']} / {b['newton_its']} | {a['residuals']} / {b['residuals']} | "
              f"{a['jacobians']} / {b['jacobians']} |")
    mn, mf = np.mean(walls["newton"]), np.mean(walls["fire"])
    print(f"\nmean wall time per load step: Newton {mn:.3f} s, FIRE {mf:.1f} s; "
          f"FIRE/Newton = {mf / mn:.0f}x (whole runs: {total['newton']:.1f} s, "
          f"{total['fire']:.1f} s)")


if __name__ == "__main__":
    main()
