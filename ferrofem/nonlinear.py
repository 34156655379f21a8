"""The nonlinear solve: minimise the model's energy Π(z) from its z, by stages.

`NonlinearSolver.solve` composes the stages of `ferrofem.quasinewton` (chord iterations,
L-BFGS, the long descent), `ferrofem.newton` (SNES Newton) and `ferrofem.fire` (FIRE): the
cheap stages first, each handing over to the next from the best state it reached. Every solve
checks its outcome — the converged reason, a finite energy, no inverted cell unless
``solver.allow_inverted`` — restores the start on failure and raises `SolveError`.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

from . import fire, linalg, loads
from .errors import SolveError
from .newton import REASONS, Newton
from .options import SolverOptions
from .quasinewton import Chord, Lbfgs

log = logging.getLogger(__name__)


def norms_summary(norms, head: int = 3, tail: int = 5) -> str:
    """Residual norms for a message, shortened where a record is long.

    All of up to head + tail + 2 norms, else the first `head`, "…" and the last `tail`, with
    the count (a failed solve's record can hold hundreds: chord and L-BFGS iterations first).

    Args:
        norms: the residual norms.
        head: the first norms shown when the list is shortened.
        tail: the last norms shown when the list is shortened.
    """
    shown = [f"{n:.3e}" for n in norms]
    if len(shown) <= head + tail + 2:
        return ", ".join(shown)
    return (", ".join(shown[:head]) + ", …, " + ", ".join(shown[-tail:])
            + f"; {len(shown)} in all")


@dataclass
class SolveRecord:
    """What one nonlinear solve did."""

    reason: str
    iterations: int
    residual_norms: list[float] = field(default_factory=list)
    seconds: float = 0.0
    residuals: int = 0  # gradient (residual) assemblies
    jacobians: int = 0  # Jacobian assemblies
    chord_iterations: int = 0  # steps with the kept factorisation before Newton (if any)


class NonlinearSolver:
    """The stages and their composition for one model.

    Args:
        model: the discretisation (state z, `energy`, `residual`, `jacobian`, kept
            factorisation; `ferrofem.model.DisplacementModel`).
        options: the solver options.
        petsc_options: further PETSc options (without prefix) over the scene's.
    """

    def __init__(self, model, options: SolverOptions,
                 petsc_options: dict[str, str] | None = None):
        self.model, self.opts = model, options
        self.newton = Newton(model, options, petsc_options)
        self.chord = Chord(model, options)
        self.lbfgs = Lbfgs(model, options)
        self.records: list[SolveRecord] = []
        self.norms: list[float] = []  # the residual history of the last solve

    def tolerances(self) -> tuple[float, float]:
        """(rtol, atol) of every stage: SNES's, with [solver.petsc] and the command line."""
        return self.newton.tolerances()

    def set_line_search(self, kind: str) -> None:
        """Newton's line search for later solves (`Newton.set_line_search`)."""
        self.newton.set_line_search(kind)

    def first_residual(self) -> float:
        """‖r‖ at z, which starts the solve's residual history."""
        m = self.model
        m.set_state(m.z)
        m.residual(m.r)
        r_first = float(m.r.norm())
        self.norms[:] = [r_first]
        return r_first

    def solve(self, chord: PETSc.KSP | None = None, max_it: int | None = None,
              qn: PETSc.KSP | None = None, method: str | None = None,
              descend: bool = False, fire_rtol: float | None = None,
              fire_resume=None, fire_progress=None) -> SolveRecord:
        """Minimise Π over z from the current z; raise `SolveError` unless it converged.

        Args:
            chord: a factorisation of K_z at a nearby state (a load step's): chord iterations
                come first (``solver.chord_max_it``), handing over to L-BFGS with it as H₀
                (with restarts), then to Newton. Without L-BFGS, the chord iterations
                refactorise at their best iterate instead (``chord_refreshes``).
            max_it: caps Newton's energy line search phase (ramp stages, load steps).
            qn: a positive definite factorisation (the saddle escape's or a fold's shifted
                Hessian): L-BFGS with it as H₀ first (with `descend`: the long descent).
            method: "newton" or "fire", overriding ``solver.method`` for this solve.
            descend: the long descent first (ramp stages; direct solver): from `qn`, or
                from H₀ factorised at the start (K_z, or K_z + σI if indefinite).
            fire_rtol: FIRE's relative tolerance instead of the solver's (a FIRE solve that
                a Newton solve polishes afterwards).
            fire_resume: FIRE's `resume` (`ferrofem.fire.minimise`): a saved FIRE solve
                continued.
            fire_progress: FIRE's `on_progress`: the solve saved as it goes.

        At ν = ½ the minimisation alternates with Uzawa's update of the cell pressures
        (`ferrofem.formulations`) until every cell keeps its volume to ``solver.volume_tol``;
        the re-minimisations after an update are chord iterations with `chord`, or with a
        factorisation at the first minimum.

        On failure the state at the start of the solve is restored (and the cell pressures).
        """
        m = self.model
        self.newton.ensure()
        t0 = time.perf_counter()
        n0 = dict(m.counts)
        z_start = m.z.copy()
        p_start, refs_start = m.multipliers(), m.term_refs()
        try:
            rec = self._solve(chord, max_it, qn, method, descend, t0, n0, z_start,
                              fire_rtol=fire_rtol, fire_resume=fire_resume,
                              fire_progress=fire_progress)
            if p_start is not None:
                rec = self._hold_volumes(rec, chord, max_it, method, t0, n0, z_start,
                                         p_start, refs_start)
            return rec
        finally:
            z_start.destroy()

    def _hold_volumes(self, rec, chord, max_it, method, t0, n0, z_start, p_start,
                      refs_start) -> SolveRecord:
        """Uzawa's iteration at ν = ½ after the first minimum `rec` (`solve`).

        The cell pressures p are a fixed point of p ↦ p + κ δ̄(u*(p)), u*(p) the minimum at
        p. Plain Uzawa contracts the volume error by 1/(1 + κ s) per update for each
        eigenvalue s of the pressure Schur complement; the few small ones make it slow
        (0.68 per update on two chains at h 0.5). Anderson mixing over the last
        `uzawa_memory` updates (Walker & Ni, SIAM J. Numer. Anal. 49, 1715 (2011)) removes
        them as GMRES would (benchmarks/RESULTS.md, "Incompressible: ν = 0.5").
        """
        m, o = self.model, self.opts
        recs = [rec]
        # the re-minimisations stop where the first one's relative tolerance does: their own
        # start (a pressure update's small residual) would put the goal below round-off
        r_ref = rec.residual_norms[0] if rec.residual_norms else None
        w = m.multiplier_weights()
        comm = m.comm

        def dot(a, b):
            return comm.allreduce(float(np.sum(w * a * b)), op=MPI.SUM)

        violation = m.volume_violation()
        log.debug("first minimum: max |δ̄| %.3e", violation)
        updates = 0
        dP: list[np.ndarray] = []
        dF: list[np.ndarray] = []
        p_old = f_old = None
        while violation > o.volume_tol:
            if updates == o.uzawa_max_it:
                m.set_multipliers(p_start)
                self._back_to(z_start, refs_start)
                raise SolveError(
                    f"the cell volumes were not held after {updates} pressure updates: max "
                    f"|δ̄| = {violation:.3e} > solver.volume_tol = {o.volume_tol:g}",
                    PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT, sum(r.iterations for r in recs))
            p, f = m.multipliers(), m.multiplier_step()
            if p_old is not None and o.uzawa_memory > 0:
                dP.append(p - p_old)
                dF.append(f - f_old)
                del dP[:-o.uzawa_memory], dF[:-o.uzawa_memory]
            p_old, f_old = p, f
            p_new = p + f
            if dF:
                G = np.array([[dot(a, b) for b in dF] for a in dF])
                rhs = np.array([dot(a, f) for a in dF])
                gamma = np.linalg.lstsq(G, rhs, rcond=1e-12)[0]
                for g, a, b in zip(gamma, dP, dF, strict=True):
                    p_new -= g * (a + b)
            m.set_multipliers(p_new)
            updates += 1
            try:
                if (updates == 1 and (method or o.method) != "fire" and o.linear == "direct"
                        and o.chord_max_it > 0):
                    chord = m.factorise()  # near the first minimum
                recs.append(self._solve(chord, max_it, None, method, False, t0, n0, z_start,
                                        r_ref))
            except SolveError as err:
                m.set_multipliers(p_start)
                self._back_to(z_start, refs_start)
                its = sum(r.iterations for r in recs) + err.iterations
                raise SolveError(f"after {updates} cell-pressure updates (max |δ̄| "
                                 f"{violation:.3e}): {err}", err.reason, its) from err
            violation = m.volume_violation()
            log.debug("pressure update %d: max |δ̄| %.3e", updates, violation)
        log.debug("volumes held to %.2e after %d pressure updates", violation, updates)
        if len(recs) == 1:
            return rec
        last = recs[-1]
        merged = SolveRecord(last.reason, sum(r.iterations for r in recs),
                             [n for r in recs for n in r.residual_norms], last.seconds,
                             last.residuals, last.jacobians,
                             sum(r.chord_iterations for r in recs))
        del self.records[-len(recs):]
        self.records.append(merged)
        return merged

    def _solve(self, chord, max_it, qn, method, descend, t0, n0, z_start,
               r_ref: float | None = None, fire_rtol: float | None = None,
               fire_resume=None, fire_progress=None) -> SolveRecord:
        """One minimisation by stages.

        `r_ref`: the residual the relative tolerance refers to (a re-minimisation after a
        pressure update: the first minimisation's start). `fire_*`: as in `solve`.
        """
        m, o = self.model, self.opts
        refs_start = m.term_refs()  # moment references move with `rebase_moments`
        chord_its = 0
        method = method or o.method
        norms = self.norms
        if method == "fire":
            reason, its = self._fire(r_ref, fire_rtol, fire_resume, fire_progress)
        else:
            reason, r_first = None, None
            tol = self.tolerances()
            if r_ref is not None:
                tol = (tol[0], max(tol[1], tol[0] * r_ref))
            if chord is not None and o.chord_max_it > 0:
                # with L-BFGS, the kept factorisation (a verified minimum's: positive
                # definite) stays its H₀ instead of being refreshed where the chord stalls
                qn_on = o.lbfgs_max_it > 0
                res, r_first = self.chord.run(chord, norms, tol,
                                              refreshes_max=0 if qn_on else o.chord_refreshes)
                reason, chord_its = res.reason, res.iterations
                if reason is None and qn_on and r_first is not None:  # (None: r not finite)
                    res = self.lbfgs.restarted(chord, norms, tol, r_first)
                    reason, chord_its = res.reason, chord_its + res.iterations
            elif qn is not None and o.lbfgs_max_it > 0:
                r_first = self.first_residual()
                res = (self.lbfgs.descent(qn, norms, tol, r_first) if descend
                       else self.lbfgs.run(qn, norms, tol, r_first))
                reason, chord_its = res.reason, res.iterations
            elif descend and o.lbfgs_max_it > 0 and o.linear == "direct":
                r_first = self.first_residual()
                if np.isfinite(r_first):
                    res = self.lbfgs.descent(None, norms, tol, r_first)
                    reason, chord_its = res.reason, res.iterations
            if reason is None:
                reason, its = self.newton.run(norms, r_first, max_it, r_ref)
            else:
                its = 0
        m.set_state(m.z)
        rec = SolveRecord(REASONS.get(reason, str(reason)), its, list(norms),
                          time.perf_counter() - t0,
                          m.counts["residual"] - n0["residual"],
                          m.counts["jacobian"] - n0["jacobian"], chord_its)
        self.records.append(rec)
        if reason == PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE and m.rank == 0:
            log.warning("Newton's linear solve failed: %s",
                        linalg.mumps_status(self.newton.snes.getKSP()) or "no MUMPS factor")
        if reason <= 0:
            self._back_to(z_start, refs_start)
            before = f", {chord_its} chord/L-BFGS before them" if chord_its else ""
            raise SolveError(f"{method} did not converge: {rec.reason} after {its} "
                             f"iterations{before} (residual norms "
                             f"{norms_summary(rec.residual_norms)})", reason, its)
        bad = None
        if not np.isfinite(m.energy()):
            bad = "non-finite energy after the solve"
        else:
            n_inv, where = m.inverted_where()
            if n_inv and o.allow_inverted:
                log.debug("accepted with %d inverted cells (solver.allow_inverted)", n_inv)
            elif n_inv:
                pts = "; ".join(np.array2string(p, precision=3) for p in where)
                advice = loads.inversion_advice(m.scene, m.centers, where)
                bad = (f"{n_inv} inverted cells (det F <= 0) in the converged state, e.g. at "
                       f"reference points {pts}: {advice}")
        if bad is not None:
            self._back_to(z_start, refs_start)
            raise SolveError(bad, reason, its)
        m.rebase_moments()
        return rec

    def _back_to(self, z_start: PETSc.Vec, refs_start: list) -> None:
        m = self.model
        m.set_term_refs(refs_start)
        z_start.copy(m.z)
        m.set_state(m.z)

    def _fire(self, r_ref: float | None = None, fire_rtol: float | None = None,
              resume=None, on_progress=None) -> tuple[int, int]:
        """The FIRE minimiser (`ferrofem.fire`) on the reduced energy; (reason, steps).

        `r_ref`: as in `_solve` (the goal rtol·r_ref instead of rtol times FIRE's own start).
        `fire_rtol`: the relative tolerance instead of the solver's; `resume`,
        `on_progress`: as in `ferrofem.fire.minimise`.
        """
        m, o = self.model, self.opts
        rtol, atol = self.tolerances()  # as for Newton, options included
        if fire_rtol is not None:
            rtol = fire_rtol
        if r_ref is not None:
            atol = max(atol, rtol * r_ref)

        def evaluate(z, r):
            m.set_state(z)
            m.residual(r)

        res = fire.minimise(evaluate, m.z, m.r, rtol=rtol, atol=atol,
                            dt_max=o.fire_dt_max, max_steps=o.fire_max_steps,
                            resume=resume, on_progress=on_progress,
                            progress_every=o.fire_save_every)
        self.norms[:] = res.residual_norms
        R = PETSc.SNES.ConvergedReason
        reason = {"atol": R.CONVERGED_FNORM_ABS, "rtol": R.CONVERGED_FNORM_RELATIVE,
                  "max_steps": R.DIVERGED_MAX_IT, "nan": R.DIVERGED_FNORM_NAN}[res.converged]
        log.debug("FIRE: %s after %d steps (final Δt %.2e)", res.converged, res.steps,
                  res.dt_final)
        return reason, res.steps

    def destroy(self) -> None:
        """Destroy the PETSc objects of the stages (collective)."""
        self.newton.destroy()
