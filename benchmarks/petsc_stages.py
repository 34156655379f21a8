"""PETSc's own stages against ferrofem's hand-written chord and L-BFGS stages (issue 28).

Usage (from the repository root):

    nice .venv/bin/python benchmarks/petsc_stages.py [--max-strain 0.2] [--coupling cov-aligned]

One stretch scene (default: scenes/quick_sample.toml with the given coupling and
``load.max_strain``, loaded and unloaded once) is run from scratch in each variant, each in its
own temporary output directory, in this process one after the other (the mesh and the
compiled forms come from the caches, so every variant solves on the same mesh). PETSc's
options go either to the whole run (``-all`` variants: `SolverOptions.petsc`, so the set-up's
moment and load ramps use them too) or, in the other variants, to the Newton stage's SNES when
the load steps start (set into the options database under its prefix ``ferrofem_``, then
``SNESSetFromOptions``; the set-up ran as in `newton`):

- `default`: the hand-written stages, chord iterations with the kept LDLᵀ factorisation of the
  last stability check, then L-BFGS with it as H₀, then SNES Newton (`NonlinearSolver.solve`);
- `newton`: ``chord_max_it = lbfgs_max_it = 0``: SNES newtonls alone (energy line search);
- `lagged`, `lagged-all`: as `newton`, with ``snes_lag_jacobian`` (``--lag``, default -2: the
  Jacobian once, then never again) and ``snes_lag_jacobian_persists``: PETSc's chord
  iterations. SNES's Jacobian is the model's matrix A, which the stability check reassembles
  at every accepted state (`model.factorise`); PETSc then skips the Jacobian callback but its
  own KSP refactorises the changed matrix; `lagged-basic`: `lagged` with full steps (line
  search ``basic``), judged by the residual alone as the hand-written chord iterations are;
- `qn`, `qn-cp`, `qn-all`: as `newton`, with ``snes_type qn``, ``snes_qn_type lbfgs``,
  ``snes_qn_scale_type jacobian`` (H₀ = K_z⁻¹ assembled and factorised by SNES at the start of
  every SNES solve and at every restart) and the line search ``bt`` (on the energy, SNES's
  objective; `qn`, `qn-all`) or ``cp`` (`qn-cp`);
- `lagged-keep-h`, `qn-keep-h`, `lagged-basic-keep-h`: `lagged`, `qn` and `lagged-basic`
  with ``easy_its = hard_its = 10**6``. The load steps' rule (`StepController`) counts SNES's
  iterations as Newton iterations: it halves the step after more than ``hard_its`` = 8 and
  grows it after ``easy_its`` = 3 or fewer. PETSc's chord and L-BFGS iterations are counted
  there, the hand-written ones are not (steps.csv ``chord_its``). These variants keep the step
  at ``load.step`` unless an attempt fails, as the default variant did.

Every run stops after ``--cap`` × the nominal number of load steps (``stop_after``): a rule
that halves the step after accepted steps would otherwise take very long to reach the end.

For each variant a Markdown table row gives the status, the accepted load steps, the failed
attempts (summary.json), the wall time of the load steps (the last row's ``wall_s`` minus the
equilibration row's: failed attempts and stability checks included), the Jacobian assemblies
and residual assemblies (steps.csv, load steps), the numeric LDLᵀ factorisations (PETSc's
MatCholFctrNum events during the load steps: SNES's own, the stability checks' and the
predictor's), the chord/L-BFGS and Newton (SNES) iterations, and the largest difference of
the clamp force and the total energy from the default variant's at the same strain, cycle and
phase, relative to the largest |value| of the default run's load steps.
"""

import argparse
import csv
import json
import logging
import shutil
import tempfile
import time
import traceback
from pathlib import Path

from mpi4py import MPI
from petsc4py import PETSc

from bench_common import TOP, log_to_console

from ferrofem import protocol
from ferrofem.newton import PREFIX
from ferrofem.options import SolverOptions
from ferrofem.scene import load_scene

log = logging.getLogger("petsc_stages")

#: PETSc log events counted over the load steps of each variant
EVENTS = {"factorisations": "MatCholFctrNum", "snes_jacobian": "SNESJacobianEval",
          "snes_solves": "SNESSolve", "ksp_solves": "KSPSolve"}

OFF = {"chord_max_it": 0, "lbfgs_max_it": 0}
KEEP_H = {"easy_its": 10**6, "hard_its": 10**6}


def variants(args) -> dict[str, dict]:
    """Each variant's `SolverOptions` overrides and PETSc options.

    ``petsc``: the whole run's PETSc options (without prefix); ``load``: PETSc options for the
    Newton stage's SNES from the load steps on.
    """
    lag = (("snes_lag_jacobian", str(args.lag)), ("snes_lag_jacobian_persists", "true"))
    qn = (("snes_type", "qn"), ("snes_qn_type", "lbfgs"), ("snes_qn_scale_type", "jacobian"))
    bt, cp = (("snes_linesearch_type", "bt"),), (("snes_linesearch_type", "cp"),)
    return {
        "default": {},
        "newton": dict(OFF),
        "lagged": {**OFF, "load": lag},
        "lagged-all": {**OFF, "petsc": lag},
        "lagged-basic": {**OFF, "load": lag + (("snes_linesearch_type", "basic"),)},
        "qn": {**OFF, "load": qn + bt},
        "qn-cp": {**OFF, "load": qn + cp},
        "qn-all": {**OFF, "petsc": qn + bt},
        "lagged-keep-h": {**OFF, **KEEP_H, "load": lag},
        "qn-keep-h": {**OFF, **KEEP_H, "load": qn + bt},
        "lagged-basic-keep-h": {**OFF, **KEEP_H,
                                "load": lag + (("snes_linesearch_type", "basic"),)},
    }


def event_counts() -> dict[str, int]:
    return {k: int(PETSc.Log.Event(e).getPerfInfo()["count"]) for k, e in EVENTS.items()}


class _Counted(protocol.StretchRun):
    """A stretch run that notes PETSc's event counts when the load steps start.

    It also gives the Newton stage's SNES the options `load_petsc` then.
    """

    load_petsc: tuple = ()

    def _loop(self, fg, prog):
        if self.load_petsc:
            newton = fg.solver.newton
            snes = newton.ensure()
            db = PETSc.Options()
            names = [PREFIX + k for k, _ in self.load_petsc]
            for (_, v), name in zip(self.load_petsc, names, strict=True):
                db.setValue(name, v)
            try:
                snes.setFromOptions()
            finally:
                for name in names:
                    db.delValue(name)
            # the line search Newton's phase 2 returns to (it switches to "basic" for it)
            # (petsc4py 3.18 has no SNES.getLineSearch: the type as given, else as it was)
            newton.line_search = dict(self.load_petsc).get("snes_linesearch_type",
                                                           newton.line_search)
            log.info("load steps: SNES %s, line search %s, options %s", snes.getType(),
                     newton.line_search, self.load_petsc)
        self.events_start = event_counts()
        return super()._loop(fg, prog)


def read(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def run_variant(scene, name: str, overrides: dict, comm, stop_after: int) -> dict:
    """A fresh stretch run of `scene` with `overrides`; its rows, summary and counts."""
    scratch = Path(tempfile.mkdtemp(prefix=f"petsc_stages_{name}_")) if comm.rank == 0 else None
    scratch = Path(comm.bcast(str(scratch) if scratch else None, root=0))
    base = SolverOptions.from_scene(scene)
    overrides = dict(overrides)
    if "petsc" in overrides:  # on top of the scene's [solver.petsc], not instead of it
        overrides = {**overrides, "petsc": base.petsc + tuple(overrides["petsc"])}
    load_petsc = overrides.pop("load", ())
    options = base.replace(**{k: v for k, v in overrides.items() if k != "load"})
    log.info("variant %s: %s; load steps: %s", name, overrides or "default options",
             load_petsc or "as set up")
    t0 = time.perf_counter()
    run = _Counted(scene, scratch, comm, options=options, stop_after=stop_after)
    run.load_petsc = tuple(load_petsc)
    try:
        try:
            summary = run.run()
        except Exception as err:  # a variant that crashes is a result too
            log.error("variant %s raised: %s", name, traceback.format_exc())
            summary = {"status": f"raised {type(err).__name__}: {err}"}
        wall = time.perf_counter() - t0
        end = event_counts()
        start = getattr(run, "events_start", None)
        events = {k: end[k] - start[k] for k in end} if start else {}
        rows = read(scratch / "steps.csv")
        attempts = read(scratch / "attempts.csv")
        if comm.rank == 0 and (scratch / "summary.json").exists():
            summary = {**json.loads((scratch / "summary.json").read_text()),
                       "status": summary["status"]}
        return {"rows": rows, "attempts": attempts, "summary": summary, "wall": wall,
                "events": events}
    finally:
        comm.barrier()
        if comm.rank == 0:
            shutil.rmtree(scratch, ignore_errors=True)


def key(row: dict) -> tuple:
    return row["cycle"], row["phase"], round(float(row["strain"]), 9)


def largest_difference(rows: list[dict], ref: list[dict], column: str) -> str:
    """Max |x − x_ref| at the strains both reached, over max |x_ref| of the load steps."""
    ref_steps = [r for r in ref if r["phase"] != "equilibrate"]
    if not ref_steps:
        return "—"
    scale = max(abs(float(r[column])) for r in ref_steps)
    at = {key(r): float(r[column]) for r in ref_steps}
    diffs = [abs(float(r[column]) - at[key(r)]) for r in rows
             if r["phase"] != "equilibrate" and key(r) in at]
    if not diffs or scale == 0.0:
        return "—"
    shared = len(diffs)
    return f"{max(diffs) / scale:.1e}" + ("" if shared == len(ref_steps) else f" ({shared})")


def table(results: dict, ref_name: str) -> None:
    ref = results[ref_name]["rows"] if ref_name in results else []
    print("| variant | status | steps | failed attempts | load steps wall s | Jacobians | "
          "residuals | LDLᵀ factorisations | chord + L-BFGS its | Newton (SNES) its | "
          "SNES solves | unstable rows | Δforce | Δenergy |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, res in results.items():
        rows = res["rows"]
        eq = [r for r in rows if r["phase"] == "equilibrate"]
        steps = [r for r in rows if r["phase"] != "equilibrate"]
        wall = (float(steps[-1]["wall_s"]) - float(eq[0]["wall_s"])
                if steps and eq else float("nan"))
        s = res["summary"]
        status = s.get("status", "?")
        if len(status) > 200:
            status = status[:200] + " …"
        ev = res["events"]

        def total(col, steps=steps):
            return sum(int(r[col]) for r in steps)

        print(f"| {name} | {status.replace('|', '/')} | {len(steps)} | "
              f"{s.get('failed_attempts', '?')} | {wall:.1f} | {total('jacobians')} | "
              f"{total('residuals')} | {ev.get('factorisations', '?')} | "
              f"{total('chord_its')} | {total('newton_its')} | {ev.get('snes_solves', '?')} | "
              f"{sum(1 for r in steps if r['stable'] != '1')} | "
              f"{largest_difference(rows, ref, 'force')} | "
              f"{largest_difference(rows, ref, 'energy_total')} |")


def attempts_table(results: dict) -> None:
    lines = []
    for name, res in results.items():
        for a in res["attempts"]:
            lines.append(f"| {name} | {a['step']} | {float(a['target']):.4f} | "
                         f"{float(a['wall_s_lost']):.1f} | "
                         f"{a['reason'][:220].replace('|', '/')} |")
    if lines:
        print("\n| variant | failed attempt before step | target strain | wall s lost | reason |")
        print("|---|---|---|---|---|")
        print("\n".join(lines))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(TOP / "scenes" / "quick_sample.toml"))
    ap.add_argument("--coupling", default="cov-aligned")
    ap.add_argument("--max-strain", type=float, default=0.2)
    ap.add_argument("--lag", type=int, default=-2,
                    help="snes_lag_jacobian of the lagged variant (-2: once, then never)")
    ap.add_argument("--variants",
                    default="default,newton,lagged,lagged-all,lagged-basic,qn,qn-cp,qn-all,"
                    "lagged-keep-h,qn-keep-h,lagged-basic-keep-h",
                    help="comma-separated, from default, newton, lagged, lagged-all, "
                    "lagged-basic, qn, qn-cp, qn-all, lagged-keep-h, qn-keep-h, "
                    "lagged-basic-keep-h")
    ap.add_argument("--cap", type=float, default=3.0,
                    help="stop a run after this many times the nominal load steps")
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    log_to_console(comm)
    PETSc.Log.begin()
    sc = load_scene(args.scene)
    d = sc.to_dict()
    d["magnetics"].update(coupling=args.coupling)
    d["load"].update(max_strain=args.max_strain)
    sc = sc.replace(magnetics=d["magnetics"], load=d["load"])
    known = variants(args)
    chosen = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = set(chosen) - set(known)
    if unknown:
        ap.error(f"unknown variants: {', '.join(sorted(unknown))}")
    nominal = 2 * sc.load.cycles * round(sc.load.max_strain / sc.load.step)
    stop_after = max(1, round(args.cap * nominal))
    results = {}
    for name in chosen:
        results[name] = run_variant(sc, name, known[name], comm, stop_after)
        if comm.rank == 0:  # as it goes: a later variant may take long
            print(f"\n(after {name}: {results[name]['wall']:.0f} s with set-up)\n")
            table({name: results[name]}, chosen[0])
    if comm.rank:
        return
    print(f"\n{Path(args.scene).name}, coupling {args.coupling}, max strain {args.max_strain}, "
          f"step {sc.load.step}, {sc.load.cycles} cycle(s), {comm.size} rank(s); lagged: "
          f"snes_lag_jacobian {args.lag}; runs stop after {stop_after} steps\n")
    print(f"(Δforce, Δenergy: largest |x − x_{chosen[0]}| at the same strain over the largest "
          f"|x_{chosen[0]}| of its load steps; (n): only n strains shared)\n")
    table(results, chosen[0])
    attempts_table(results)
    print("\n| variant | wall s with set-up | SNES Jacobian evaluations | KSP solves |")
    print("|---|---|---|---|")
    for name, res in results.items():
        ev = res["events"]
        print(f"| {name} | {res['wall']:.0f} | {ev.get('snes_jacobian', '?')} | "
              f"{ev.get('ksp_solves', '?')} |")


if __name__ == "__main__":
    main()
