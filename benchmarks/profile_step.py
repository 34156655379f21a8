"""Where the time of a load step goes: profile the first load steps of a stretch run.

Usage (from the repository root):

    .venv/bin/python benchmarks/profile_step.py scenes/quick_sample.toml --steps 3
    .venv/bin/python benchmarks/profile_step.py scenes/paper_stretch.toml --steps 2

Runs the stretch protocol (equilibration, then `--steps` load steps) under cProfile and
prints a Markdown table of the time per accepted load step spent in: residual assembly
(with PᵀR), Jacobian (K assembly, PᵀKP), the particle terms (magnetics), linear solves
(MUMPS factorisation and solve, predictor and Newton), the inertia check (an extra LDLᵀ),
and output (states, ParaView, checkpoints), from cProfile; and from PETSc's log the
factorisations (PCSetUp), KSP solves and PtAP products. The parts overlap (the Jacobian
holds the particle block and PtAP; the inertia check holds its own factorisation). The
equilibration is profiled separately and subtracted, so the figures are per load step.
"""

import argparse
import cProfile
import pstats
import tempfile
import time
from pathlib import Path

from mpi4py import MPI
from petsc4py import PETSc

from ferrofem.protocol import StretchRun
from ferrofem.scene import load_scene

#: (label, predicate on a pstats function key (file, line, name)).
PARTS = [
    ("residual assembly + PᵀR", lambda f: f[2] == "residual" and f[0].endswith("model.py")),
    ("Jacobian: K assembly + PᵀKP", lambda f: f[2] == "jacobian" and f[0].endswith("model.py")),
    ("particle terms (magnetics)", lambda f: f[2] in ("particle_block", "particle_q_gradient")
     and f[0].endswith("model.py")),
    ("inertia check (stability.escape)", lambda f: f[2] == "escape"
     and f[0].endswith("stability.py")),
    ("output (states, ParaView, checkpoints)", lambda f: f[2] in ("save_state", "write",
                                                                 "write_step")
     and any(m in f[0] for m in ("records.py", "checkpoints.py", "io.py"))),
]


def cumulative(stats: pstats.Stats) -> dict[str, float]:
    out = {}
    for label, pred in PARTS:
        out[label] = sum(v[3] for k, v in stats.stats.items() if pred(k))
    return out


#: PETSc log events of the linear algebra (PCSetUp holds the factorisations; KSPSolve the
#: triangular solves, and the factorisation when KSPSolve sets the PC up itself).
EVENTS = ("PCSetUp", "KSPSolve", "MatPtAPNumeric")


def petsc_times() -> dict[str, float]:
    out = {}
    for e in EVENTS:
        info = PETSc.Log.Event(e).getPerfInfo()
        out[e] = info.get("time", 0.0)
        out[f"{e} calls"] = info.get("count", 0)
    return out


def profiled(scene, steps, out):
    prof = cProfile.Profile()
    t_petsc = petsc_times()
    t0 = time.perf_counter()
    prof.enable()
    run = StretchRun(scene, out, MPI.COMM_WORLD, stop_after=steps)
    s = run.run()
    prof.disable()
    now = petsc_times()
    stats = cumulative(pstats.Stats(prof))
    for e in now:
        stats[f"PETSc {e}"] = now[e] - t_petsc[e]
    return time.perf_counter() - t0, s, stats


def main():
    PETSc.Log.begin()
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--steps", type=int, default=3)
    args = ap.parse_args()
    sc = load_scene(args.scene)
    base = Path(tempfile.mkdtemp(prefix="profile_step_"))
    # the mesh is built (or found) before timing, and the equilibration profiled on its own
    t_eq, s_eq, st_eq = profiled(sc, 0, base / "eq")
    t_all, s_all, st_all = profiled(sc, args.steps, base / "all")
    n = s_all["steps"]
    if MPI.COMM_WORLD.rank:
        return
    a, e = st_all, st_eq
    per = (t_all - t_eq) / n
    print(f"scene {args.scene}: {s_all['dofs']['reduced']} reduced unknowns, "
          f"{MPI.COMM_WORLD.size} rank(s); {n} load steps; equilibration {t_eq:.1f} s\n")
    print("| part | s per load step | share |")
    print("|---|---|---|")
    for label in a:
        x = (a[label] - e[label]) / n
        if label.endswith("calls"):
            print(f"| {label} | {x:.2f} per step | |")
        else:
            print(f"| {label} | {x:.3f} | {100 * x / per:.0f} % |")
    print(f"| **whole step** | **{per:.3f}** | 100 % |")


if __name__ == "__main__":
    main()
