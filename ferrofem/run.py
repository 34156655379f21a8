"""Drivers: run a scene and write its outputs (docs/outputs.md)."""

from __future__ import annotations

import logging
import shutil
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from . import io, stability
from .errors import SolveError
from .ferrogel import Ferrogel
from .records import RunRecords
from .rundir import hold

log = logging.getLogger(__name__)


def held_faces(scene) -> list[str]:
    """The box faces with a prescribed displacement, in the order of `loads.FACE_TAGS`.

    All of them with ``outer = "fixed"``, else the faces of ``[[load.face]]``.
    """
    from .loads import FACE_TAGS

    named = {fl.face for fl in scene.load.face}
    return [f for f in FACE_TAGS if scene.matrix.outer == "fixed" or f in named]


def write_state(fg: Ferrogel, out: Path, extra: dict | None = None, matrix_file: bool = True
                ) -> dict:
    """Write particles.csv, particles.vtk and (optionally) matrix.xdmf of the current state.

    The returned figures include ``face_reactions``, the total force on each held face
    (`held_faces`), where there is one.

    Args:
        fg: the `Ferrogel`, at the state written.
        out: the run directory.
        extra: further entries added to the returned dict.
        matrix_file: whether matrix.xdmf is written.

    Returns:
        A dict of per-state figures for summary.json.
    """
    comm = fg.comm
    U, rot = fg.particle_state()
    F, Tq = fg.particle_reactions()
    R = np.array([fg.rotation(p) for p in range(fg.N)]).reshape(-1, 3, 3)
    moments = fg.moments()
    min_J = fg.min_det_F()
    if comm.rank == 0:
        io.write_particles_csv(out / "particles.csv",
                               io.particle_table(fg.centers, U, rot, moments, F, Tq))
        io.write_particles_vtk(out / "particles.vtk", fg.centers, U, R, moments)
    if matrix_file:
        w = io.MatrixWriter(out / "matrix.xdmf", fg.u)
        w.write(0.0)
        w.close()
    state = {"energy_total": fg.energy(), "min_J": min_J,
             **{f"energy_{k}": v for k, v in fg.energy_parts().items()}}
    held = held_faces(fg.scene)
    if held:  # the supports' forces on the matrix, in F0 (docs/outputs.md)
        reactions = fg.face_reactions()
        state["face_reactions"] = {face: [float(c) for c in reactions[face]] for face in held}
    if extra:
        state.update(extra)
    return state


def run_relax(scene, out: Path, comm: MPI.Comm = MPI.COMM_WORLD, resume: bool = False,
              options=None, stop_in_setup: int | None = None) -> dict:
    """Solve one equilibrium (load.kind = "relax") and write the outputs to `out`.

    The equilibrium is verified as a minimum (the inertia of the reduced Hessian), and a
    saddle is escaped along its unstable direction (`stability.escape`), as the stretch
    protocol does for each state: a converged equilibrium can be a saddle (a field ramp past a
    fold can end in one). summary.json's ``stability`` records it.

    The set-up is checkpointed as a stretch's is (`Checkpoints.setup_saver`: after each
    ramp stage, between its parts, every ``fire_save_every`` FIRE steps), with the mesh in
    mesh/; `resume` goes on from the last checkpoint.

    Args:
        scene: the scene to solve.
        out: the run directory (made if missing).
        comm: the communicator of the run.
        resume: continue from ``out/checkpoint`` (the same scene and rank count).
        options: the solver options; default `SolverOptions.from_scene(scene)`.
        stop_in_setup: stop (as if interrupted) after this many checkpoints (tests).

    Returns:
        The content of summary.json.

    Raises:
        SolveError: if the equilibrium could not be reached, or is not a verified minimum
            (summary.json says why).
        ResumeError: `resume` without a checkpoint that fits (before any mesh is built).
        RunDirInUse: another live process runs in `out` (nothing written).
    """
    lock = hold(out, comm, resume)
    try:
        return _relax(scene, out, comm, resume, options, stop_in_setup)
    finally:
        lock.release()


def _relax(scene, out, comm, resume, options, stop_in_setup) -> dict:
    from .checkpoints import Checkpoints, SetupInterrupted, setup_line
    from .options import SolverOptions

    t0 = time.perf_counter()
    out = Path(out)
    options = options if options is not None else SolverOptions.from_scene(scene)
    records = RunRecords(out, comm)
    if comm.rank == 0 and not resume:  # (a resume needs its directory: `Checkpoints.opened`)
        out.mkdir(parents=True, exist_ok=True)
        records.clear()  # an earlier run's files (`ferrofem run --overwrite`)
        io.atomic_write_text(out / "scene.toml", scene.to_toml())
    ckpt, own = Checkpoints.opened(scene, out, comm, options, records, resume)
    fg = Ferrogel(scene, comm, mesh_path=own, options=options)
    setup = fire_v = None
    wall_before = 0.0
    if resume:
        prog = ckpt.load(fg)
        setup, fire_v = ckpt.setup_resumed(prog)
        wall_before = prog.wall_s
        log.info("resuming the set-up (%s)", setup_line(prog.setup))
    save = ckpt.setup_saver(fg, t0, wall_before, stop_in_setup)
    summary = {
        "versions": io.versions(), "scene_hash": scene.scene_hash(),
        "geometry_hash": scene.geometry_hash(), "kind": scene.load.kind,
        "mesh": {"cells": fg.mesh_info.cells, "vertices": fg.mesh_info.vertices,
                 "quality_min": fg.mesh_info.quality_min, "file": str(fg.mesh_info.path)},
        "dofs": {"matrix": comm.allreduce(fg.n_own, op=MPI.SUM), "reduced": fg.N_z,
                 "particle": fg.n_w},
    }
    status = "converged"
    stab = None
    solved = True
    try:
        fg.equilibrate(setup, save, fire_v)
    except SolveError as err:
        status = f"failed: {err}"
        solved = False
        log.error("relax failed: %s", err)
    except SetupInterrupted as err:
        summary.update(status=str(err), wall_s=wall_before + time.perf_counter() - t0)
        if comm.rank == 0:
            io.write_json(out / "summary.json", summary)
        fg.destroy()
        return summary
    except BaseException:
        fg.destroy()
        raise
    if solved:
        try:
            stab = stability.escape(fg)
        except SolveError as err:  # the saddle is kept (escape restores it)
            stab = {"stable": False, "tries": 0, "escape_failed": str(err),
                    "negative_before": stability.inertia(fg).negative}
        if stab["tries"] and comm.rank == 0:
            log.warning("the equilibrium was a saddle (%d negative eigenvalues): escaped in "
                        "%d tries, energy %.10g -> %.10g", stab["negative_before"],
                        stab["tries"], stab["energy_saddle"], stab["energy_after"])
        if not stab["stable"]:
            status = (f"converged, not a verified minimum ({stab['negative_before']} negative "
                      "eigenvalues" + (f"; {stab['escape_failed']}" if "escape_failed" in stab
                                       else "") + ")")
            if comm.rank == 0:
                log.error("relax: %s", status)
    summary["status"] = status
    summary["stability"] = stab
    summary["convergence"] = [
        {"reason": r.reason, "iterations": r.iterations, "chord_iterations": r.chord_iterations,
         "residual_norms": r.residual_norms, "seconds": r.seconds} for r in fg.records]
    summary.update(write_state(fg, out))
    summary["wall_s"] = wall_before + time.perf_counter() - t0  # (earlier segments' too)
    summary["timings"] = fg.timings
    if comm.rank == 0:
        io.write_json(out / "summary.json", summary)
        if solved and stab["stable"]:  # done: nothing to resume (a failure keeps it)
            shutil.rmtree(out / "checkpoint", ignore_errors=True)
    fg.destroy()
    if not solved:
        raise SolveError(f"relax did not converge; partial outputs in {out}")
    if not stab["stable"]:
        raise SolveError(f"relax {status}; its outputs are in {out}")
    return summary
