"""Continuation: load steps with a tangent predictor, parameter ramps, the set-up sequence.

One adaptive step controller (`StepController`) sizes the steps of `relax` (the scene's
prescriptions), of the moment and field ramps and of the stretch protocol's load steps: it
halves a step that failed and doubles it again after easy ones. A load step predicts the new
state along the tangent (one solve with the kept factorisation, `step_load`) before the
nonlinear solve corrects it; a stage whose branch has ended (a fold) is re-minimised by the
long descent (`descend_past_fold`). docs/theory.md, "Continuation".

The set-up (`equilibrate`) can be saved and continued: at each accepted ramp stage, between
its parts and every ``fire_save_every`` FIRE steps it hands a `Setup` (where it is) to a
callback, and started from one it goes on from there (a stretch run's checkpoints during its
set-up; docs/outputs.md).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field

from petsc4py import PETSc

import numpy as np

from . import linalg, rigid
from .errors import SolveError
from .fire import FireState
from .nonlinear import NonlinearSolver, SolveRecord
from .options import SolverOptions
from .quasinewton import shifted_h0

log = logging.getLogger(__name__)


@dataclass
class StepState:
    """A step size and the count of easy steps in a row made at it."""

    h: float
    calm: int = 0


@dataclass
class Setup:
    """Where the set-up (`Continuation.equilibrate`) stands: what a checkpoint keeps of it.

    ``stage`` is the part in progress: "moments" (the moment ramp), "relax" (the
    prescriptions, then cov⇆'s anchoring), "field" (the field ramp or switch) or "done".
    A ramp stands at fraction ``t`` with step ``h`` and ``calm`` easy steps in a row; a
    field ramp goes from ``field_from``; a field switch's FIRE is at ``fire`` (the fields
    of `ferrofem.fire.FireState`; its velocity is saved beside).
    """

    stage: str = "moments"
    t: float = 0.0
    h: float = 1.0
    calm: int = 0
    field_from: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    fire: dict | None = None


class StepController:
    """The adaptive step rule, on a state with ``h`` and ``calm``.

    The state is a `StepState` or a protocol's progress record. `failed` halves the step.
    `accepted(its)` halves it after a hard step (more than `hard_its` Newton iterations, if
    given), and doubles it (up to `h_max`) once `grow_after` easy steps (at most `easy_its`)
    in a row were made at the current size; `grow=False` keeps the size after accepted steps
    (FIRE: its step counts say nothing about the load).

    Args:
        state: holds ``h`` and ``calm`` (changed in place).
        h_max: the largest step.
        easy_its: Newton iterations of an easy step.
        hard_its: more than this is a hard step (None: no step is).
        grow_after: easy steps in a row before the step doubles.
        grow: whether accepted steps change the size at all.
    """

    def __init__(self, state, h_max: float, easy_its: int, hard_its: int | None = None,
                 grow_after: int = 1, grow: bool = True):
        self.state, self.h_max = state, h_max
        self.easy_its, self.hard_its, self.grow_after, self.grow = (easy_its, hard_its,
                                                                    grow_after, grow)

    def failed(self) -> None:
        """An attempt failed: halve the step."""
        self.state.h /= 2
        self.state.calm = 0

    def accepted(self, its: int) -> None:
        """A step was accepted after `its` Newton iterations: the size for the next one."""
        s = self.state
        if not self.grow:
            return
        if self.hard_its is not None and its > self.hard_its:
            s.h /= 2
            s.calm = 0
        elif its <= self.easy_its:
            s.calm += 1
            if s.calm >= self.grow_after and s.h < self.h_max:
                s.h = min(2 * s.h, self.h_max)
                s.calm = 0
        else:
            s.calm = 0


class Continuation:
    """Load steps, ramps and the set-up of one model with its nonlinear solver.

    Args:
        model: the discretisation.
        solver: its `NonlinearSolver`.
        options: the solver options.
    """

    def __init__(self, model, solver: NonlinearSolver, options: SolverOptions):
        self.model, self.solver, self.opts = model, solver, options
        self._du = self._Kdu = None  # full-space work vectors of the predictor

    # ------------------------------------------------------------------ load steps
    def step_load(self, dir_values: np.ndarray, d: np.ndarray, solve: bool = True
                  ) -> SolveRecord | None:
        """Move the prescribed values to (dir_values, d) and re-equilibrate.

        A tangent predictor moves the free unknowns with the prescribed increment (one linear
        solve with K_z), then the nonlinear solve corrects with the same factorisation as its
        chord (unless `solve` is False: predictor only). K_z and its factorisation are those
        of the stability check at this state when it made them (`model.factorise`); else
        they are made here (direct Newton with chord iterations), or SNES's own solver does
        the predictor. On failure the previous state is restored and `SolveError` propagates
        (the caller cuts the step).

        Args:
            dir_values: the new values of the prescribed face dofs (``dir_dofs``), in R.
            d: the new right-hand sides of the particle constraints C q = d, one per row.
            solve: whether the nonlinear solve follows the predictor.

        Returns:
            The nonlinear solve's record, or None when `solve` is False.

        Raises:
            SolveError: the predictor's linear solve or the nonlinear solve failed.
            rigid.ConstraintError: the new constraint values are inconsistent (the previous
                loads are restored).
        """
        m = self.model
        kept = m.kept_ksp()  # a factorisation of K_z at this state (stability check)
        current = kept is not None and m.jacobian_current()
        if not self.solver.newton.is_ready():  # before the load changes: set-up assembles
            self.solver.newton.ensure()  # at the current state
            if current:  # at the same state: K and K_z still are the kept ones
                m.confirm_kept_jacobian()
        z_old = m.z.copy()
        try:
            return self._step(dir_values, d, solve, kept, current, z_old)
        finally:
            z_old.destroy()

    def _step(self, dir_values, d, solve, kept, current, z_old) -> SolveRecord | None:
        m, o = self.model, self.opts
        old = m.load_state()
        qd_old = m.par.q_d()
        if kept is None and o.method == "newton" and o.linear == "direct" and o.chord_max_it:
            kept, current = m.factorise(), True  # for the predictor and the chord
        m.set_state(m.z)
        m.residual(m.r)
        A = None
        if not current:
            A = m.jacobian()  # (else K and K_z are those of the kept factorisation)
        m.set_load(dir_values, d)
        try:
            dq = m.par.q_d() - qd_old
        except rigid.ConstraintError:
            m.set_load(*old)
            raise
        rhs = self._predictor_rhs(old[0], dq)
        dz = m.z.duplicate()
        try:
            if kept is not None:
                ksp = kept
            else:
                ksp = self.solver.newton.snes.getKSP()
                ksp.setOperators(A)
            ksp.solve(rhs, dz)
            if (ksp.getConvergedReason() <= 0 and kept is None
                    and linalg.retry_with_workspace(ksp, A)):
                ksp.solve(rhs, dz)
            if ksp.getConvergedReason() <= 0:
                self._back(old, z_old)
                raise SolveError(f"predictor linear solve failed: KSP reason "
                                 f"{ksp.getConvergedReason()} {linalg.mumps_status(ksp)}")
            m.z.axpy(1.0, dz)
            if not solve:
                m.set_state(m.z)
                return None
            self.safeguard_predictor(z_old, dz)
        finally:
            rhs.destroy()
            dz.destroy()
        try:
            return self.solver.solve(chord=kept, max_it=o.step_newton_it)
        except SolveError:
            self._back(old, z_old)
            raise

    def _back(self, old: tuple, z_old: PETSc.Vec) -> None:
        m = self.model
        m.set_load(*old)
        z_old.copy(m.z)
        m.set_state(m.z)

    def _predictor_rhs(self, dir_old: np.ndarray, dq: np.ndarray) -> PETSc.Vec:
        """−(r + K_z-coupling of the prescribed increment): the tangent predictor's rhs.

        The prescribed increment in full space is exact on the particle surfaces (a
        linearised rotation would leave O(θ²) gaps next to the surface that strain the first
        cell layer). K and the particle block are the last Jacobian's, at this state.
        """
        m = self.model
        if self._du is None:
            self._du, self._Kdu = m.b.duplicate(), m.b.duplicate()
        du = self._du
        with du.localForm() as dl:
            dl.set(0.0)
        arr = du.getArray()
        arr[m.dir_dofs] = m.dir_values - dir_old
        q_new = m.q + dq
        for s in m.surfaces:
            p = s.particle
            sl_u, sl_t = slice(6 * p, 6 * p + 3), slice(6 * p + 3, 6 * p + 6)
            d_p = (rigid.slave_displacement(q_new[sl_u], q_new[sl_t], m.R_ref[p], s.arms)
                   - rigid.slave_displacement(m.q[sl_u], m.q[sl_t], m.R_ref[p], s.arms))
            for c in range(3):
                arr[3 * s.nodes + c] = d_p[:, c]
        du.assemble()
        m.K.mult(du, self._Kdu)
        rhs = m.z.duplicate()
        m.restrict(self._Kdu, rhs)
        Hq = m.particle_hessian
        if m.rank == m.owner and m.n_w:
            rarr = rhs.getArray()
            dqa = np.concatenate([dq, np.zeros(m.n_extra)])
            rarr[m.n_free:] += m.T_aug.T @ (Hq @ dqa)
        rhs.axpy(1.0, m.r)
        rhs.scale(-1.0)
        return rhs

    def safeguard_predictor(self, z_old: PETSc.Vec, dz: PETSc.Vec) -> float:
        """Keep the tangent predictor z_old + dz only where it beats no predictor at all.

        Near an instability K_z is nearly singular and the tangent step can overshoot by
        orders of magnitude. The residual at z_old + α dz is compared with that at z_old (the
        new loads on the old state) for α in ``predictor_backtrack``, and the first α whose
        residual is at most ``predictor_tolerance`` times it is taken; α = 0 if none. Sets
        the model's z (and state) and returns α. Costs two residual assemblies per step when
        the tangent step is good (α = 1, the usual case).

        Args:
            z_old: the state before the predictor (the new loads already applied).
            dz: the tangent predictor's step.

        Returns:
            The fraction α of `dz` kept (0 if none is).
        """
        m = self.model

        def norm_at(alpha: float) -> float:
            z_old.copy(m.z)
            if alpha:
                m.z.axpy(alpha, dz)
            m.set_state(m.z)
            m.residual(m.r)
            return m.r.norm()

        r0 = norm_at(0.0)
        chosen, tried = 0.0, []
        for alpha in self.opts.predictor_backtrack:
            ra = norm_at(alpha)
            tried.append((alpha, ra))
            if np.isfinite(ra) and ra <= self.opts.predictor_tolerance * r0:
                chosen = alpha
                break
        if chosen != 1.0:
            log.info("tangent predictor cut to α = %g: residual %s, %.3e without a predictor",
                     chosen, ", ".join(f"{r:.3e} at α = {a:g}" for a, r in tried), r0)
            if chosen == 0.0:
                norm_at(0.0)
            # (else z is z_old + chosen dz, the state set at it)
        return chosen

    def relax(self, min_fraction: float = 1.0 / 256) -> list[SolveRecord]:
        """Reach the scene's prescriptions from the current state by adaptive continuation.

        The prescribed values are ramped by a load factor t from 0 (current) to 1 (target):
        one step if it converges, otherwise halving steps, growing again after easy ones.
        """
        m = self.model
        start = m.load_state()
        target = (m.dir_target, m.d_target)
        t, step = 0.0, StepState(1.0)
        control = StepController(step, 1.0, self.opts.ramp_easy_its)
        recs = []
        while t < 1.0 - 1e-14:
            step.h = min(step.h, 1.0 - t)
            tn = t + step.h
            try:
                rec = self.step_load(start[0] + tn * (target[0] - start[0]),
                                     start[1] + tn * (target[1] - start[1]))
            except SolveError as err:
                if step.h / 2 < min_fraction:
                    raise SolveError(f"load continuation stalled at fraction {t:.4g}: {err}",
                                     err.reason, err.iterations) from err
                log.info("step to load fraction %.4g failed (%s); halving", tn, err)
                control.failed()
                continue
            recs.append(rec)
            log.info("load fraction %.4g: %s in %d Newton iterations", tn, rec.reason,
                     rec.iterations)
            t = tn
            control.accepted(rec.iterations)
        if not recs:  # nothing prescribed: still equilibrate
            recs.append(self.solver.solve())
        return recs

    # ------------------------------------------------------------------ parameter ramps
    def ramp(self, apply, what: str, min_fraction: float = 1.0 / 1024,
             start: tuple[float, float, int] | None = None, save=None) -> list[SolveRecord]:
        """Adaptive continuation in a parameter: apply(t) sets it at t ∈ [0, 1], t = 0 current.

        Tries t = 1 first. A stage starts with the descent (``ramp_descent``), Newton
        finishes where it stops short; steps halve on failure (also after ``ramp_stage_it``
        Newton iterations without convergence) and double after easy solves. Without
        ramp_descent a stage starts with Newton and, if it is not the first, whole jump, is
        re-minimised by descent (`descend_past_fold`) before it halves. On a stall the last
        converged t stays applied and `SolveError` says where.

        Args:
            apply: callable setting the parameter at fraction t ∈ [0, 1].
            what: the parameter's name, for the log and the error messages.
            min_fraction: the smallest step in t before the ramp stalls.
            start: (t, h, calm) of a ramp saved by `save`, the state at t: go on from there.
            save: Callable(t, step) after each accepted stage short of t = 1 (`StepState`
                step: its h and calm).

        Returns:
            The records of the accepted stages' solves.

        Raises:
            SolveError: the step fell below `min_fraction`.
        """
        o = self.opts
        t, step, recs = 0.0, StepState(1.0), []
        if start is not None:
            t, step = float(start[0]), StepState(float(start[1]), int(start[2]))
            apply(t)
        control = StepController(step, 1.0, self.opts.ramp_easy_its)
        while t < 1.0 - 1e-14:
            step.h = min(step.h, 1.0 - t)
            tn = t + step.h
            apply(tn)
            failure = None
            try:
                rec = self.solver.solve(max_it=o.ramp_stage_it, descend=o.ramp_descent)
            except SolveError as err:
                failure = err
                # not for the first, whole jump: from that far, halving is cheaper
                # (benchmarks/RESULTS.md, "Ramp stages by descent first")
                rec = (self.descend_past_fold(what, tn, err)
                       if step.h < 1.0 and not o.ramp_descent else None)
            if rec is None:
                err = failure
                apply(t)
                if step.h / 2 < min_fraction:
                    raise SolveError(f"{what} continuation stalled at fraction {t:.4g}: {err}",
                                     err.reason, err.iterations) from err
                log.info("%s step to fraction %.4g failed (%s); halving", what, tn, err)
                control.failed()
                continue
            recs.append(rec)
            log.info("%s fraction %.4g: %s in %d Newton iterations (%d L-BFGS)", what, tn,
                     rec.reason, rec.iterations, rec.chord_iterations)
            t = tn
            control.accepted(rec.iterations)
            if save is not None and t < 1.0 - 1e-14:
                save(t, step)
        return recs

    def descend_past_fold(self, what: str, tn: float, err: SolveError) -> SolveRecord | None:
        """Re-minimise a stage whose Newton failed, by the long descent from its start.

        Where the branch a ramp or a load path follows folds (moments flipping under the
        field, a snap under load), Newton's direction stops being a descent direction, its
        line search fails, and the shifted retries use up the stage's iterations. L-BFGS with
        H₀ = (K + σI)⁻¹, σ grown until K + σI is positive definite (`shifted_h0`, as the
        saddle escape does), only goes downhill: it finds the minimum past the fold at the
        same t. Returns its record, or None (the caller halves the stage) if that fails too,
        or the failure was a linear solve or NaN.

        Args:
            what: the ramped parameter's name, for the log.
            tn: the stage's fraction t, for the log.
            err: the failure of the stage's Newton solve.
        """
        if err.reason in (PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE,
                          PETSc.SNES.ConvergedReason.DIVERGED_FNORM_NAN):
            return None
        H = shifted_h0(self.model, self.opts, 1e-3 * self.model.mean_diagonal(assemble=True))
        if H is None:
            return None
        try:
            rec = self.solver.solve(qn=H.ksp, descend=True)
        except SolveError as err2:
            log.info("%s step to fraction %.4g: descent re-minimisation failed too (%s)",
                     what, tn, err2)
            return None
        finally:
            H.destroy()
        log.info("%s step to fraction %.4g: Newton stalled (%s); re-minimised by descent",
                 what, tn, err)
        return rec

    def ramp_field(self, B=None, start: tuple[float, float, int] | None = None, save=None,
                   field_from=None) -> list[SolveRecord]:
        """Switch the external field on, from the applied one to B, by adaptive continuation.

        Default B: the scene's ``magnetics.field``. `start`, `save`: as in `ramp`; a resumed
        ramp goes from `field_from` (the field its first stage started from).
        """
        m = self.model
        target = m.field_target if B is None else np.asarray(B, dtype=float)
        begin = m.field.copy() if field_from is None else np.asarray(field_from, dtype=float)
        if not m.terms or (start is None and np.array_equal(begin, target)):
            m.set_field(target)
            return []
        return self.ramp(lambda t: m.set_field(begin + t * (target - begin)), "field",
                         start=start, save=save)

    def switch_field(self, B=None, fire_rtol: float | None = None, fire_resume=None,
                     fire_save=None) -> list[SolveRecord]:
        """Switch the field on at once and re-equilibrate by FIRE, then Newton: the paper's way.

        The paper applies the field to the equilibrated, anchored sample and lets FIRE relax it
        (Sec. II–III), a damped dynamics from the zero-field state. The minimum it ends in can
        differ from the one the continuation of `ramp_field` follows (benchmarks/
        field_switch.py). FIRE stops at ``switch_fire_rtol`` (default ``solver.rtol``)
        relative to its first residual; a Newton solve then polishes to the solver's
        tolerances. Default B: the scene's ``magnetics.field``; `fire_rtol` overrides
        ``switch_fire_rtol`` for this switch. `fire_resume`, `fire_save`: FIRE's `resume`
        and `on_progress` (`ferrofem.fire.minimise`), a switch saved as it goes and
        continued (the field is then applied already).
        """
        m = self.model
        target = m.field_target if B is None else np.asarray(B, dtype=float)
        unchanged = np.array_equal(m.field, target) and fire_resume is None
        m.set_field(target)
        if not m.terms or unchanged:
            return []
        if fire_rtol is None:
            fire_rtol = self.opts.switch_fire_rtol
        recs = [self.solver.solve(method="fire", fire_rtol=fire_rtol, fire_resume=fire_resume,
                                  fire_progress=fire_save)]
        log.info("field switched on: FIRE %s in %d steps", recs[0].reason, recs[0].iterations)
        recs.append(self.solver.solve(method="newton"))
        return recs

    def ramp_moments(self, start: tuple[float, float, int] | None = None, save=None
                     ) -> list[SolveRecord]:
        """Switch the moments on (dipoles and WCA at scale t·m, t: 0 → 1) from a rest state.

        One solve at full moment when it converges; strong attraction (large m, small gaps)
        takes several steps. The state at t = 0 must be an equilibrium without magnetism
        (the reference state before any prescription). `start`, `save`: as in `ramp`.
        """
        terms = [t for t in self.model.terms if hasattr(t, "set_moment_scale")]
        if not terms:
            return []

        def apply(t):
            for term in terms:
                term.set_moment_scale(t)

        return self.ramp(apply, "moment", start=start, save=save)

    def equilibrate(self, setup: Setup | None = None, save=None, fire_v=None
                    ) -> list[SolveRecord]:
        """The paper's set-up (Sec. III): moments on, equilibrate, anchor, then add the field.

        1. Switch the moments on by continuation from the reference state (`ramp_moments`).
        2. Reach the scene's prescriptions (`relax`), still without field.
        3. cov-alternating: fix the equilibrated free moments to the particle frames and
           re-equilibrate (a no-op solve when nothing changes).
        4. Ramp the field to ``magnetics.field`` (`ramp_field`) and re-equilibrate; with
           ``magnetics.apply_field = "fire"`` switch it on at once instead (`switch_field`).

        Args:
            setup: where a saved set-up stood (the state is there already): go on from it.
            save: Callable(setup, v) at every point the set-up can go on from: after each
                accepted ramp stage, before parts 2 and 4, and every ``fire_save_every``
                FIRE steps (v: FIRE's velocity Vec, else None). Collective.
            fire_v: the velocity (this rank's part) saved with ``setup.fire``.

        Returns:
            The records of this call's solves.
        """
        m = self.model
        s = setup or Setup()
        recs: list[SolveRecord] = []

        def saver(stage: str, **more):
            if save is None:
                return None

            def on_stage(t, step):
                save(Setup(stage, t, step.h, step.calm, **more), None)
            return on_stage

        if s.stage == "moments":
            start = (s.t, s.h, s.calm) if setup is not None else None
            recs += self.ramp_moments(start=start, save=saver("moments"))
            s = Setup("relax")
            if save is not None:
                save(s, None)
        if s.stage == "relax":
            recs += self.relax()
            if m.fix_moments_pending:
                m.fix_moments_to_frames()
                recs.append(self.solver.solve())
            s = Setup("field", field_from=m.field.tolist())
            if save is not None:
                save(s, None)
        if s.stage == "field":
            if m.scene.magnetics.apply_field == "fire":
                recs += self._switch_saved(s, save, fire_v)
            else:
                going = s.t > 0.0
                recs += self.ramp_field(start=(s.t, s.h, s.calm) if going else None,
                                        save=saver("field", field_from=s.field_from),
                                        field_from=s.field_from)
        return recs

    def _switch_saved(self, s: Setup, save, fire_v) -> list[SolveRecord]:
        """`switch_field` from a saved FIRE state in `s` (if any), saving as it goes."""
        resume = None
        if s.fire is not None:
            resume = (FireState(**s.fire), fire_v)
        on_progress = None
        if save is not None:
            def on_progress(state, v):
                save(Setup("field", field_from=s.field_from, fire=asdict(state)), v)
        return self.switch_field(fire_resume=resume, fire_save=on_progress)

    def destroy(self) -> None:
        """Destroy the predictor's work vectors (collective)."""
        for v in (self._du, self._Kdu):
            if v is not None:
                v.destroy()
        self._du = self._Kdu = None
