"""The paper's quasi-static stretch (Sec. II): equilibrate, load, unload, repeat.

1. Initial equilibration (`Ferrogel.equilibrate`) with the clamps free to translate relative
   to each other along x; its result is the unstretched state, and L0 is the x-distance
   between the innermost clamped particles.
2. The clamps' x translations are fixed (`Ferrogel.fix_clamps`) and moved apart
   symmetrically, ΔL = ε L0: loading to `max_strain`, unloading to 0, `cycles` times. After
   each step the sample is re-equilibrated (tangent predictor, chord iterations with the
   last stability check's factorisation, Newton if they stall) and the clamp force
   recorded, F = (F_right − F_left)/2 in F0.
3. Steps adapt (`ferrofem.continuation.StepController`, options of `SolverOptions`): halve
   on failure (no convergence, inverted cells, or a saddle that could not be escaped) or
   after more than `hard_its` Newton iterations, double (up to `load.step`) after
   `grow_after` accepted steps in a row at the current size with at most `easy_its` each,
   and are clipped so that the turning point and the return to zero are hit exactly. A
   failed step is taken to be past a fold of the load path and re-minimised by descent
   (`_descend_past_fold`) at the `fold_descent_after`-th failed attempt since the last step
   accepted without one (once per such row of failures) and at the smallest step,
   `load.step / min_step_divisor`; below it the run stops cleanly,
   keeping everything computed. Every failed attempt is a row of attempts.csv
   (`ATTEMPT_COLUMNS`: the reason and the wall time it cost).
4. Every accepted state is checked to be a local minimum (`ferrofem.stability`): a saddle is
   escaped along its unstable direction and re-minimised, and that is recorded.
5. Outputs in DIR: steps.csv (one row per accepted step, header `STEP_COLUMNS`),
   attempts.csv (one row per failed attempt), states/ (particle state per step, npz),
   particles_series/ + particles.pvd and matrix_series/ + matrix_series.xdmf (ParaView time
   series; `io.MatrixSeries`: a kill loses at most one frame), checkpoint/ (every
   `checkpoint_every` steps or `checkpoint_minutes` of wall time, whichever comes first,
   and in the set-up at each point it can go on from:
   `Checkpoints.setup_saver`; atomic), summary.json, and mesh/: the `.msh` file (and its
   sidecar) the checkpoints were written on, a hard link to the cache's file where the file
   system allows it, else a copy.
   `resume=True` continues from the last checkpoint on the run's own mesh/ copy (a rebuilt
   mesh differs: gmsh's HXT is not reproducible), and reproduces the steps an uninterrupted
   run makes; the rows it recomputes go to steps_superseded.csv and
   attempts_superseded.csv.
6. Hard steps are kept for replays: after an accepted step that needed more than
   `keep_hard_newton` Newton iterations or had failed attempts, the last checkpoint before
   it (at most `checkpoint_every` steps back) is copied to hard_steps/step_NNNNN/ with
   scene.toml, steps.csv, why.json and mesh/ (at most `keep_hard_max` of them). Such a
   folder is a run copy that `benchmarks/replay.py` resumes with solver variants, on any
   machine.
"""

from __future__ import annotations

import logging
import resource
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from . import io, observables, stability
from .checkpoints import Checkpoints, Progress, ResumeError, SetupInterrupted, setup_line
from .continuation import StepController
from .errors import SolveError
from .ferrogel import Ferrogel
from .options import SolverOptions
from .records import ATTEMPT_COLUMNS, STEP_COLUMNS, RunRecords
from .run import held_faces, write_state
from .rundir import hold

__all__ = ["ATTEMPT_COLUMNS", "STEP_COLUMNS", "Progress", "ResumeError", "StretchRun",
           "run_stretch"]

log = logging.getLogger(__name__)


class StretchRun:
    """Runs the stretch protocol of a scene into an output directory.

    Args:
        scene: a validated scene with ``load.kind = "stretch"``.
        out: output directory.
        comm: MPI communicator.
        resume: continue from ``out/checkpoint`` (the scene must be the same).
        checkpoint_every: accepted steps between checkpoints.
        checkpoint_minutes: also a checkpoint after the first accepted step this much wall
            time after the last one (None: by steps only), so that a kill loses at most
            this much beside the step under way, however slow the steps are.
        matrix_every: accepted steps between matrix snapshots in matrix_series.xdmf.
        stop_after: stop (as if interrupted) after this many accepted steps (tests).
        stop_in_setup: stop (as if interrupted) after this many checkpoints of the set-up
            (tests).
        check_stability: verify every accepted state (inertia); off only for benchmarks.
        keep_hard: keep the checkpoint before each hard step in hard_steps/ (item 6 above).
        options: the solver options; default `SolverOptions.from_scene(scene)`.
    """

    def __init__(self, scene, out: Path, comm: MPI.Comm = MPI.COMM_WORLD, resume: bool = False,
                 checkpoint_every: int = 5, matrix_every: int = 10,
                 checkpoint_minutes: float | None = 10.0, stop_after: int | None = None,
                 check_stability: bool = True,
                 keep_hard: bool = True, options: SolverOptions | None = None,
                 stop_in_setup: int | None = None):
        if scene.load.kind != "stretch":
            raise ValueError('StretchRun needs load.kind = "stretch"')
        self.scene, self.comm, self.out = scene, comm, Path(out)
        self.resume = resume
        self.checkpoint_every = max(1, int(checkpoint_every))
        if checkpoint_minutes is not None and not checkpoint_minutes >= 0:
            raise ValueError(f"checkpoint_minutes must be >= 0 or None, not "
                             f"{checkpoint_minutes}")
        self.checkpoint_minutes = checkpoint_minutes
        self.matrix_every = max(1, int(matrix_every))
        self.stop_after = stop_after
        self.stop_in_setup = stop_in_setup
        self._wall_before = 0.0  # the wall time of the segments before a resumed set-up
        self.check_stability = check_stability
        self.keep_hard = keep_hard
        self.options = options if options is not None else SolverOptions.from_scene(scene)
        self.rank = comm.rank
        self.t0 = time.perf_counter()
        self.records = RunRecords(self.out, comm)
        self._held = held_faces(scene)  # the faces whose reactions each step records

    def resumed(self, fg: Ferrogel) -> Progress:
        """Restore `fg` to the run's last checkpoint and return its progress (`--resume`)."""
        return self.checkpoints.load(fg)

    # ------------------------------------------------------------------ one state
    def _record(self, fg: Ferrogel, prog: Progress, phase: str, its: int, stab: dict,
                counts: dict, chord_its: int = 0) -> dict:
        x = fg.centers + fg.q.reshape(-1, 6)[:, :3]
        m = fg.moments()
        if not np.any(m):
            # unmag: the particle axes that carry the moment in the cov systems
            m = np.array([fg.rotation(p)[:, 0] for p in range(fg.N)])
        order = observables.order_parameters(x, m)
        forces = fg.clamp_forces()
        energies = {f"energy_{k}": v for k, v in fg.energy_parts().items()}
        row = {"step": prog.step, "cycle": prog.cycle, "phase": phase, "strain": prog.strain,
               "force": 0.5 * (forces["right"] - forces["left"]),
               "force_left": forces["left"], "force_right": forces["right"],
               **energies, **order, "newton_its": its, "stable": int(stab["stable"]),
               "negative_eigs": stab["negative_before"], "escaped": int(stab["tries"] > 0),
               "min_J": fg.min_det_F(), "step_size": prog.h, "energy_total": fg.energy(),
               "wall_s": prog.wall_s + time.perf_counter() - self.t0,
               "residuals": fg.counts["residual"] - counts["residual"],
               "jacobians": fg.counts["jacobian"] - counts["jacobian"],
               "inverted_cells": fg.inverted_cells(), "chord_its": chord_its}
        if not all(np.isfinite(v) for v in row.values() if not isinstance(v, str)):
            raise SolveError(f"non-finite observable in step {prog.step}: {row}")
        return row

    def _verify(self, fg: Ferrogel) -> dict:
        if not self.check_stability:
            return {"stable": True, "negative_before": -1, "tries": 0}
        rec = stability.escape(fg)
        if rec["tries"] and self.rank == 0:
            log.warning("step state was a saddle (%d negative eigenvalues): escaped in %d "
                        "tries, energy %.8g -> %.8g", rec["negative_before"], rec["tries"],
                        rec["energy_saddle"], rec["energy_after"])
        return rec

    def _accept(self, fg: Ferrogel, prog: Progress, phase: str, its: int, stab: dict,
                counts: dict, chord_its: int = 0) -> None:
        """Record an accepted state; `counts` are fg.counts at the start of its step."""
        row = self._record(fg, prog, phase, its, stab, counts, chord_its)
        self.records.write_step(row)
        if self._held:  # the supports' forces on the matrix (collective)
            r = fg.face_reactions()
            self.records.write_face_reactions(prog.step, {f: r[f] for f in self._held})
        self.records.save_state(fg, prog.step, prog.strain)
        if prog.step % self.matrix_every == 0:
            self._matrix.write(prog.step)
        if self.rank == 0:
            log.info("%s", self._progress_line(row, prog))

    def _progress_line(self, row: dict, prog: Progress) -> str:
        total = 2 * self.scene.load.max_strain * self.scene.load.cycles
        done = (prog.cycle - 1) * 2 * self.scene.load.max_strain + (
            prog.strain if prog.phase == "load" else 2 * self.scene.load.max_strain - prog.strain)
        elapsed = row["wall_s"]
        if not hasattr(self, "_eta_ref"):  # the first row of this process: equilibration
            self._eta_ref = (elapsed, done)  # or resumed state, not a measure of the rate
        e0, d0 = self._eta_ref
        # no rate yet on the first row (equilibration or the resumed state): no ETA
        eta = (f"ETA {(elapsed - e0) * (total - done) / (done - d0):6.0f} s" if done > d0
               else "ETA      - ")
        return (f"step {prog.step:4d} cycle {prog.cycle} {row['phase']:>11s} "
                f"strain {prog.strain:7.4f}  F {row['force']:+.5e}  Newton {row['newton_its']:2d}"
                f"  h {prog.h:.3g}  stable {row['stable']}  {elapsed:7.1f} s  {eta}")

    # ------------------------------------------------------------------ the protocol
    def run(self) -> dict:
        """Run (or resume) the protocol; return the summary (also in summary.json).

        Raises:
            RunDirInUse: another live process runs in the directory (nothing written).
        """
        lock = hold(self.out, self.comm, self.resume)
        try:
            return self._run()
        finally:
            lock.release()

    def _run(self) -> dict:
        sc, comm = self.scene, self.comm
        if self.rank == 0:
            if not self.resume:  # (a resume needs its directory: `Checkpoints.opened`)
                self.out.mkdir(parents=True, exist_ok=True)
                self.records.clear()
                io.atomic_write_text(self.records.path("scene.toml"), sc.to_toml())
        # (also waits for rank 0's clean-up above)
        self.checkpoints, own = Checkpoints.opened(sc, self.out, comm, self.options,
                                                   self.records, self.resume)
        fg = Ferrogel(sc, comm, mesh_path=own, options=self.options)
        summary = {"versions": io.versions(), "scene_hash": sc.scene_hash(),
                   "geometry_hash": sc.geometry_hash(), "kind": "stretch",
                   "mesh": Checkpoints.mesh_stats(fg),
                   "dofs": {"matrix": comm.allreduce(fg.n_own, op=MPI.SUM),
                            "reduced": fg.N_z, "particle": fg.n_w}}
        clamps = sc.clamps
        try:
            if self.resume:
                prog = self.resumed(fg)
            if self.resume and prog.phase == "setup":  # a set-up's checkpoint: go on with it
                self._matrix = io.MatrixSeries(self.out, fg.u, resume_step=-1)
                log.info("resuming the set-up (%s)", setup_line(prog.setup))
                prog = self._equilibrate(fg, clamps, prog)
            elif self.resume:
                self._matrix = io.MatrixSeries(self.out, fg.u, resume_step=prog.step)
                log.info("resuming at step %d (%s, strain %.4f)", prog.step, prog.phase,
                            prog.strain)
                if self.check_stability:  # as after an accepted step: the factorisation the
                    stability.inertia(fg)  # next predictor reuses (same operations as before)
            else:
                self._matrix = io.MatrixSeries(self.out, fg.u)
                prog = self._equilibrate(fg, clamps)
            status = self._loop(fg, prog)
        except SolveError as err:
            status = f"stopped: {err}"
            log.error("%s", status)
        except SetupInterrupted as err:
            status = str(err)
        except BaseException:
            fg.destroy()
            raise
        if hasattr(self, "_prog"):  # the last accepted state (a failed step restores it)
            summary["final"] = write_state(fg, self.out, {"step": self._prog.step,
                                                          "strain": self._prog.strain})
        summary["status"] = status
        summary["L0"] = getattr(self, "_prog", Progress()).L0
        summary["steps"] = getattr(self, "_prog", Progress()).step
        # the whole run's wall time: the segments before a resume (up to their checkpoint)
        # and this process's (a resumed set-up that stopped again: the segments before it)
        summary["wall_s_process"] = time.perf_counter() - self.t0
        before = getattr(self, "_prog", None)
        before = before.wall_s if before is not None else self._wall_before
        summary["wall_s"] = before + summary["wall_s_process"]
        summary["timings"] = fg.timings
        summary["newton_its"] = sum(r.iterations for r in fg.records)
        summary["peak_rss_gib"] = comm.allreduce(
            resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, op=MPI.MAX) / 2**20
        if self.rank == 0:
            summary["failed_attempts"], summary["failed_s"] = self.records.attempts_total()
            # what resumes recomputed (their rows in *_superseded.csv)
            summary["superseded_steps"] = self.records.rows("steps_superseded.csv")
            summary["superseded_attempts"], summary["superseded_s"] = self.records.attempts_total(
                "attempts_superseded.csv")
            io.write_json(self.records.path("summary.json"), summary)
        fg.destroy()
        return summary

    def _equilibrate(self, fg: Ferrogel, clamps, saved: Progress | None = None) -> Progress:
        """The set-up and the unstretched state (step 0), checkpointed on the way.

        Every point the set-up can go on from is a checkpoint (phase "setup"); `saved` is
        one, restored: the set-up goes on from it, with the wall time spent before.
        """
        setup = fire_v = None
        wall_before = 0.0
        if saved is not None:
            setup, fire_v = self.checkpoints.setup_resumed(saved)
            wall_before = self._wall_before = saved.wall_s
        save = self.checkpoints.setup_saver(fg, self.t0, wall_before, self.stop_in_setup)
        fg.equilibrate(setup, save, fire_v)
        # verified (and a saddle escaped) while the clamps are still free: escaping with the
        # clamps fixed would leave the unstretched state under a clamp force
        stab = self._verify(fg)
        x = fg.centers + fg.q.reshape(-1, 6)[:, :3]
        L0 = float(np.min(x[clamps["right"], 0]) - np.max(x[clamps["left"], 0]))
        if L0 <= 0:
            raise SolveError(f"clamps overlap in x after the equilibration (L0 = {L0})")
        fg.fix_clamps()
        if self.check_stability:  # the factorisation the first predictor reuses (as resumed
            stability.inertia(fg)  # runs make it from the checkpoint: the same operations)
        cx = fg.clamp_x()
        prog = Progress(step=0, cycle=1, phase="load", strain=0.0, h=self.scene.load.step,
                        L0=L0, x0_left=cx["left"], x0_right=cx["right"], wall_s=wall_before)
        self._prog = prog
        its = sum(r.iterations for r in fg.records)
        if not stab["stable"]:
            log.warning("the equilibrated state could not be verified as a minimum "
                        "(stable = 0 in steps.csv)")
        self._accept(fg, prog, "equilibrate", its, stab, {"residual": 0, "jacobian": 0})
        self.checkpoints.write(fg, prog, self.t0)
        log.info("equilibrated: L0 = %.6g R", L0)
        return prog

    def clamp_values(self, fg: Ferrogel, prog: Progress, strain: float) -> np.ndarray:
        """The constraint values with the clamps moved apart symmetrically to `strain`.

        Args:
            fg: the `Ferrogel` (its current constraint values and clamp rows).
            prog: the progress (the clamp gap L0 and the clamps' x at zero strain, in R).
            strain: the target strain (a fraction of L0).

        Returns:
            The right-hand sides d of every constraint row, the clamps' x rows at
            x0 ∓ strain · L0 / 2.
        """
        d = np.array(fg.constraints.rhs, dtype=float)
        half = 0.5 * strain * prog.L0
        d[fg.clamp_rows["left"]] = prog.x0_left - half
        d[fg.clamp_rows["right"]] = prog.x0_right + half
        return d

    def _attempt_row(self, fg: Ferrogel, prog: Progress, target: float, h: float,
                     t_try: float, counts: dict, reason: str) -> dict:
        """A row of attempts.csv: the attempt since `t_try` and `counts`, up to now."""
        return {"step": prog.step + 1, "cycle": prog.cycle, "phase": prog.phase,
                "strain_from": prog.strain, "target": target, "step_size": h,
                "wall_s_lost": time.perf_counter() - t_try,
                "residuals": fg.counts["residual"] - counts["residual"],
                "jacobians": fg.counts["jacobian"] - counts["jacobian"],
                "reason": reason}

    def _fail_attempt(self, fg: Ferrogel, prog: Progress, target: float, h: float,
                      t_try: float, counts: dict, err: SolveError, control, h_min: float
                      ) -> None:
        """Record a failed step; cut the step, or stop (checkpointed) below the smallest."""
        self.records.write_attempt(self._attempt_row(fg, prog, target, h, t_try, counts, str(err)))
        if prog.h / 2 < h_min:
            self.checkpoints.write(fg, prog, self.t0)
            raise SolveError(f"step size below {h_min:.3g} at strain {prog.strain:.5g} "
                             f"({prog.phase}): {err}") from err
        control.failed()
        log.info("step to strain %.5g failed (%s); step %.3g", target, err, prog.h)

    def _descend_past_fold(self, fg: Ferrogel, prog: Progress, target: float, before: dict,
                           err: SolveError):
        """Past a fold of the load path: re-minimise the smallest step by descent.

        Where the equilibrium branch ends (a limit point), no state near the previous one
        balances the next load, and the step's Newton fails however small the step (the
        benchmarks/RESULTS.md, "Folds passed at the third failure"). As in a field ramp's fold
        (`Continuation.descend_past_fold`), L-BFGS with H₀ = (K + σI)⁻¹ from the predicted
        state only goes downhill, to the branch the sample snaps to. Returns (record,
        stability) of the accepted state, or (None, None) with the state restored to `before`
        (also when the failure was a linear solve or NaN, which the descent does not retry).
        """
        try:
            fg.step_load(fg.dir_values, self.clamp_values(fg, prog, target), solve=False)
        except SolveError:
            fg.restore(before)
            return None, None
        rec = fg.continuation.descend_past_fold("load step", target, err)
        if rec is not None:
            try:
                stab = self._verify(fg)
            except SolveError as err2:  # a saddle the escape could not leave
                log.info("strain %.5g: the descent's state is a saddle: %s", target, err2)
                stab = {"stable": False}
            if stab["stable"]:
                log.warning("strain %.5g: past a fold of the load path by descent "
                            "(%d L-BFGS iterations)", target, rec.chord_iterations)
                return rec, stab
        fg.restore(before)
        return None, None

    def _checkpoint_due(self, since: int, t_last: float, prog: Progress) -> bool:
        """Collective: whether to write a checkpoint after this accepted step.

        After `checkpoint_every` steps, at the end, or `checkpoint_minutes` after the last
        checkpoint by rank 0's clock (broadcast: every rank writes its part together).
        """
        if since >= self.checkpoint_every or prog.phase == "done":
            return True
        if self.checkpoint_minutes is None:
            return False
        late = time.perf_counter() - t_last >= 60.0 * self.checkpoint_minutes
        return bool(self.comm.bcast(late if self.rank == 0 else None, root=0))

    def _loop(self, fg: Ferrogel, prog: Progress) -> str:
        load = self.scene.load
        self._prog = prog
        h_nom = load.step
        o = self.options
        h_min = h_nom / o.min_step_divisor
        # FIRE's step counts say nothing about the load step: it is cut on failure only
        control = StepController(prog, h_nom, o.easy_its, o.hard_its, o.grow_after,
                                 grow=o.method != "fire")
        since_ckpt, t_ckpt = 0, time.perf_counter()
        failed = 0  # failed attempts since the last accepted step
        while prog.phase != "done":
            if self.stop_after is not None and prog.step >= self.stop_after:
                return f"interrupted after step {prog.step} (stop_after)"
            sign = 1.0 if prog.phase == "load" else -1.0
            goal = load.max_strain if prog.phase == "load" else 0.0
            h = min(prog.h, abs(goal - prog.strain))
            # the turning point and zero are hit exactly, never skipped
            last = abs(goal - prog.strain) - h <= 1e-12 * h_nom
            target = goal if last else prog.strain + sign * h
            before = fg.snapshot()
            counts = dict(fg.counts)
            t_try = time.perf_counter()
            try:
                rec = fg.step_load(fg.dir_values, self.clamp_values(fg, prog, target))
                stab = self._verify(fg)
                if not stab["stable"]:
                    fg.restore(before)
                    raise SolveError(f"no verified minimum at strain {target:.5g} "
                                     f"({stab['negative_before']} negative eigenvalues, "
                                     "escape failed)")
            except SolveError as err:
                rec = stab = None
                prog.troubled += 1
                early = (o.fold_descent_after > 0 and prog.troubled >= o.fold_descent_after
                         and not prog.early_descent)
                if prog.h / 2 < h_min or early:  # a fold? (at the smallest step: the last try)
                    prog.early_descent = prog.early_descent or early
                    fold_failed = self._attempt_row(fg, prog, target, h, t_try, counts,
                                                    f"{err} (then passed by descent)")
                    counts_fold = dict(fg.counts)
                    rec, stab = self._descend_past_fold(fg, prog, target, before, err)
                    if rec is not None:
                        # the solve that failed is a failed attempt like any other; the
                        # accepted step's row counts the descent only
                        self.records.write_attempt(fold_failed)
                        failed += 1
                        counts = counts_fold
                        prog.troubled, prog.early_descent = 0, False  # past it
                if rec is None:
                    fg.drop(before)
                    failed += 1
                    self._fail_attempt(fg, prog, target, h, t_try, counts, err, control,
                                       h_min)
                    continue
            prog.step += 1
            prev_strain, prog.strain = prog.strain, target
            its = rec.iterations
            try:
                self._accept(fg, prog, prog.phase, its, stab, counts, rec.chord_iterations)
            except SolveError:  # a state not fit to record: the run stops at the one before
                fg.restore(before)
                fg.drop(before)
                prog.step -= 1
                prog.strain = prev_strain
                raise
            fg.drop(before)
            if self.keep_hard and (its > o.keep_hard_newton or failed):
                self.checkpoints.keep_hard_step(prog, its, failed)  # before the next checkpoint
            if not failed:
                prog.troubled, prog.early_descent = 0, False
            failed = 0
            control.accepted(its)
            if target == goal:
                if prog.phase == "load":
                    prog.phase = "unload"
                elif prog.cycle < load.cycles:
                    prog.cycle += 1
                    prog.phase = "load"
                else:
                    prog.phase = "done"
            since_ckpt += 1
            if self._checkpoint_due(since_ckpt, t_ckpt, prog):
                self.checkpoints.write(fg, prog, self.t0)
                since_ckpt, t_ckpt = 0, time.perf_counter()
        return "completed"


def run_stretch(scene, out: Path, comm: MPI.Comm = MPI.COMM_WORLD, **options) -> dict:
    """Run the stretch protocol of `scene` into `out` (see `StretchRun` for the options).

    Args:
        scene: a validated scene with ``load.kind = "stretch"``.
        out: the output directory.
        comm: the MPI communicator of the run.
        **options: further keyword arguments of `StretchRun`.

    Returns:
        The summary (also in summary.json).
    """
    return StretchRun(scene, out, comm, **options).run()
