"""The Newton stage: PETSc SNES on the model's energy, in two phases.

SNES runs Newton with a backtracking line search on the total energy Π (its objective), with
all options under the prefix ``ferrofem_`` (ferrofem's defaults < the scene's
``[solver.petsc]`` < the command line). Phase 1 uses the energy line search; where it fails
(the Newton direction of an indefinite Hessian is no descent direction) it retries with
K_z + μI. Near the minimum the energy decrease of a Newton step, ΔE ≈ E (‖r‖/‖f‖)², falls
below the round-off of E, where an energy line search can only creep: inside the quadratic
basin (‖r‖ ≤ polish_basin ‖f‖₁) phase 2 takes full Newton steps, judged by the residual
alone. docs/theory.md, "Nonlinear solve".
"""

from __future__ import annotations

import logging

from petsc4py import PETSc

import numpy as np

from . import linalg
from .options import SolverOptions

log = logging.getLogger(__name__)

PREFIX = "ferrofem_"

REASONS = {getattr(PETSc.SNES.ConvergedReason, k): k for k in dir(PETSc.SNES.ConvergedReason)
           if not k.startswith("_")}


class Newton:
    """SNES Newton on a model (its `energy`, `residual`, `jacobian` at `set_state`).

    Args:
        model: the discretisation (`ferrofem.model.DisplacementModel` or alike).
        options: the solver options.
        petsc_options: further PETSc options (without prefix) over the scene's.
    """

    def __init__(self, model, options: SolverOptions, petsc_options: dict[str, str] | None
                 = None):
        self.model, self.opts = model, options
        self.petsc_options = petsc_options
        self.snes: PETSc.SNES | None = None
        self._layout = None  # the model's layout the SNES was made for
        self.shift = self._shift_max = 0.0  # modified Newton's μ (phase 1 retries)
        self.norms: list[float] = []  # the residual norms of the running solve
        self.phase = 1
        self.r_first: float | None = None  # the residual the solve started from
        self.r_phase2 = np.inf  # the residual phase 2 started from
        self.r_last = np.inf
        self.chord_its = 0  # iterations of earlier stages in `norms` (for the log)
        self.line_search = "bt"
        self._nns: list[PETSc.Vec] = []

    # ------------------------------------------------------------------ set-up
    def ensure(self) -> PETSc.SNES:
        """Return the SNES, (re)made where the model's layout is new (collective)."""
        if not self.is_ready():
            self.destroy()
            self.snes = self._make_snes()
            self._layout = self.model.layout_serial
        return self.snes

    def is_ready(self) -> bool:
        """Whether the SNES exists for the model's current layout."""
        return self.snes is not None and self._layout == self.model.layout_serial

    def _make_snes(self) -> PETSc.SNES:
        m, o = self.model, self.opts
        opts = linalg.default_petsc_options(o.linear, o.rtol, o.atol, o.max_it)
        opts.update(dict(o.petsc))
        if self.petsc_options:
            opts.update(self.petsc_options)
        db = PETSc.Options()
        set_here = []
        for k, v in opts.items():
            name = PREFIX + k
            if not db.hasName(name):  # the command line wins
                db.setValue(name, v)
                set_here.append(name)
        # the options are removed again even if the set-up fails: a later solver would take
        # them for the command line's
        try:
            snes = PETSc.SNES().create(m.comm)
            snes.setOptionsPrefix(PREFIX)
            snes.setFunction(self._snes_F, m.r)
            counts = dict(m.counts)  # set-up work is not a step's (resumed runs match)
            m.set_state(m.z)
            m.residual(m.r)
            A = m.jacobian()
            m.counts = counts
            snes.setJacobian(self._snes_J, A)
            snes.setObjective(self._snes_obj)
            snes.setConvergenceTest(self.convergence_test)
            if o.linear == "iterative":
                nns, self._nns = m.near_nullspace()
                A.setNearNullSpace(nns)
            snes.setFromOptions()
            snes.getKSP().setFromOptions()
            ours = {k[len(PREFIX):]: db.getString(k) for k in set_here}
            linalg.set_mumps_controls(snes.getKSP(), A, ours)
            self.line_search = db.getString(PREFIX + "snes_linesearch_type", "bt")
        finally:
            for name in set_here:
                db.delValue(name)
        snes.setMonitor(self._monitor)
        return snes

    def tolerances(self) -> tuple[float, float]:
        """(rtol, atol) as SNES holds them: the scene's, [solver.petsc]'s, the command line's."""
        rtol, atol, _, _ = self.ensure().getTolerances()
        return rtol, atol

    def set_line_search(self, kind: str) -> None:
        """Choose SNES's line search for later solves.

        "bt": backtracking on the energy (the default); "basic": full Newton steps, which
        converge to saddles as readily as to minima (tests construct saddles with it).
        """
        self.ensure()
        self.line_search = kind
        self._set_linesearch(kind)

    def _set_linesearch(self, kind: str) -> None:
        db = PETSc.Options()
        name = PREFIX + "snes_linesearch_type"
        db.setValue(name, kind)
        self.snes.setFromOptions()
        db.delValue(name)

    # ------------------------------------------------------------------ callbacks
    def _snes_obj(self, snes, x) -> float:
        self.model.set_state(x)
        return self.model.energy()

    def _snes_F(self, snes, x, f) -> None:
        self.model.set_state(x)
        self.model.residual(f)

    def _snes_J(self, snes, x, J, P) -> None:
        self.model.set_state(x)
        self.model.jacobian(J, shift=self.shift)

    def convergence_test(self, snes, it, norms):
        """SNES convergence test of both phases (see the module docstring).

        Converged: ‖r‖ ≤ atol or ‖r‖ ≤ rtol ‖r_first‖ (r_first: the residual at the start of
        the solve). Phase 1 (energy line search) also stops, with CONVERGED_ITS, once
        ‖r‖ ≤ polish_basin ‖f‖₁; phase 2 (full steps) diverges if the residual grows, or
        runs out of its polish_steps, unless it already was at round-off (`roundoff_floor`):
        then it has converged (benchmarks/RESULTS.md, "The paper's sample through a whole
        cycle, and the cheaper escape").

        Args:
            snes: the SNES (its tolerances are read).
            it: the SNES iteration number.
            norms: (‖x‖, ‖step‖, ‖r‖) as PETSc passes them; only ‖r‖ is used.

        Returns:
            The SNES converged reason (ITERATING to go on).
        """
        fnorm = norms[2]
        if self.r_first is None:
            self.r_first = fnorm
        if not np.isfinite(fnorm):
            return PETSc.SNES.ConvergedReason.DIVERGED_FNORM_NAN
        rtol, atol, _, max_it = snes.getTolerances()
        if fnorm <= atol:
            return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS
        if fnorm <= rtol * self.r_first:
            return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_RELATIVE
        if it >= max_it:
            if self.phase == 2 and fnorm <= self.roundoff_floor():
                # the full steps crept on (linear rate) below the round-off of the forces
                log.debug("Newton ends at round-off: ‖r‖ = %.3e (load scale %.3e)",
                          fnorm, self.model.load_scale)
                return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS
            return PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT
        if self.phase == 1 and fnorm <= self.opts.polish_basin * self.model.load_scale:
            self.r_phase2 = fnorm
            return PETSc.SNES.ConvergedReason.CONVERGED_ITS
        if self.phase == 2 and it > 0 and fnorm > self.r_last:
            if self.r_last <= self.roundoff_floor():
                log.debug("Newton stagnates at round-off: ‖r‖ = %.3e (load scale %.3e)",
                          fnorm, self.model.load_scale)
                return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS
            return PETSc.SNES.ConvergedReason.DIVERGED_DTOL
        self.r_last = fnorm
        return PETSc.SNES.ConvergedReason.ITERATING

    def _absolute_floor(self) -> float:
        o, m = self.opts, self.model
        return max(o.roundoff_floor * m.load_scale,
                   o.roundoff_abs * m.scene.matrix.youngs_modulus * np.sqrt(m.N_z))

    def roundoff_floor(self) -> float:
        """The residual below which phase 2 counts as at round-off (`SolverOptions`)."""
        return max(self._absolute_floor(), self.opts.roundoff_drop * self.r_phase2)

    def _monitor(self, snes, it, norm) -> None:
        if self.shift > 0.0 and it > 0:  # an accepted modified step: relax the shift
            self.shift = self.shift / 2.0 if self.shift > 1e-6 * self._shift_max else 0.0
        if self.phase == 2 and it == 0:
            return  # already recorded as the last iterate of phase 1
        self.norms.append(float(norm))
        log.debug("Newton %d (phase %d): ‖r‖ = %.3e", len(self.norms) - 1 - self.chord_its,
                  self.phase, norm)

    # ------------------------------------------------------------------ the solve
    def run(self, norms: list[float], r_first: float | None = None, budget: int | None = None,
            r_ref: float | None = None) -> tuple[int, int]:
        """Newton from the model's z in phases 1–3; return (reason, iterations).

        Args:
            norms: the solve's residual history, appended to (cleared when `r_first` is None).
            r_first: the residual the solve started from, if other stages came first (the
                relative tolerance refers to it).
            budget: at most this many iterations in phase 1 (all its shifted retries).
            r_ref: a larger residual the relative tolerance refers to instead (a
                re-minimisation after a pressure update: `NonlinearSolver.solve`).
        """
        m, o = self.model, self.opts
        snes = self.ensure()
        if r_first is None:
            norms.clear()
        self.norms = norms
        self.chord_its = len(norms) - 1 if r_first is not None else 0
        self.r_first = r_first if r_ref is None else max(r_ref, r_first or 0.0)
        self.r_phase2 = np.inf
        self.r_last = np.inf
        # phase 1: energy line search; where the Newton direction is no descent direction
        # (indefinite Hessian near a saddle or snap-through) retry with K_z + μI, μ growing
        self.phase = 1
        m.set_state(m.z)
        m.residual(m.r)
        its = 0
        mu_scale = None
        try:
            for attempt in range(o.shift_tries + 1):
                its += self.snes_solve(None if budget is None else budget - its)
                reason = self.reason()
                if reason != PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH:
                    break
                if attempt == o.shift_tries or (budget is not None and its >= budget):
                    break
                if mu_scale is None:
                    mu_scale = m.mean_diagonal(assemble=True)
                m.rebase_moments()  # keep |s| small: the moment map degenerates at π
                # grow from the current shift (an accepted step may have relaxed it)
                self.shift = max(10.0 * self.shift, mu_scale * o.shift_start)
                self._shift_max = max(self._shift_max, self.shift)
                log.debug("line search failed: modified Newton with shift %.3e", self.shift)
        finally:
            self.shift = self._shift_max = 0.0
        if reason == PETSc.SNES.ConvergedReason.CONVERGED_ITS:
            # phase 2: full Newton steps inside the quadratic basin
            m.rebase_moments()
            self.phase = 2
            self.r_last = np.inf
            z_basin = m.z.copy()
            try:
                self._set_linesearch("basic")
                old_max = snes.getTolerances()[3]
                snes.setTolerances(max_it=o.polish_steps)
                try:
                    its += self.snes_solve()
                finally:
                    snes.setTolerances(max_it=old_max)
                    self._set_linesearch(self.line_search)
                reason = self.reason()
                if reason == PETSc.SNES.ConvergedReason.CONVERGED_ITS:  # not expected here
                    reason = PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT
                if reason <= 0:
                    # phase 3: full steps left the basin (seen with inverted cells, where K_z
                    # can be indefinite near the minimum): back to where phase 2 started and
                    # on with the energy line search, now to the tolerances themselves
                    log.debug("full Newton steps diverged (%s): line search to the tolerance",
                              REASONS.get(reason, reason))
                    z_basin.copy(m.z)
                    self.phase = 3
                    its += self.snes_solve()
                    reason = self.reason()
                    if reason == PETSc.SNES.ConvergedReason.CONVERGED_ITS:
                        reason = PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT
            finally:
                z_basin.destroy()
        return reason, its

    def reason(self) -> int:
        """SNES's converged reason, where CONVERGED_SNORM_RELATIVE is judged by the residual.

        PETSc's newtonls (SNESSolve_NEWTONLS, 3.18) returns CONVERGED_SNORM_RELATIVE without
        calling the convergence test when the line search fails on a step below stol ‖z‖. That
        is convergence only if the residual meets the tolerances or lies at the round-off of
        the forces (roundoff_floor ‖f‖₁, roundoff_abs E R² √unknowns); otherwise it is the
        line search's failure, DIVERGED_LINE_SEARCH (phase 1 then retries with a shift).
        """
        reason = self.snes.getConvergedReason()
        if reason != PETSc.SNES.ConvergedReason.CONVERGED_SNORM_RELATIVE:
            return reason
        fnorm = float(self.snes.getFunctionNorm())
        rtol, atol, _, _ = self.snes.getTolerances()
        r_first = self.r_first if self.r_first is not None else np.inf
        if np.isfinite(fnorm) and (fnorm <= atol or fnorm <= rtol * r_first
                                   or fnorm <= self._absolute_floor()):
            log.debug("Newton's step fell below stol ‖z‖ at ‖r‖ = %.3e: converged", fnorm)
            return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS
        log.debug("line search failed on a step below stol ‖z‖ at ‖r‖ = %.3e", fnorm)
        return PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH

    def snes_solve(self, max_it: int | None = None) -> int:
        """snes.solve from z, with at most `max_it` iterations (≥ 1) if given; its iterations.

        If the linear solve failed for lack of MUMPS workspace (dynamic pivoting outgrew the
        analysis' estimate, INFOG(1) = -9), the factorisation is redone with a larger
        ICNTL(14), which the later ones keep, and the solve goes on once from where it
        stopped (benchmarks/RESULTS.md, "MUMPS's workspace at an indefinite Hessian").
        """
        snes, z = self.snes, self.model.z
        its = 0
        for _ in range(2):
            if max_it is None:
                snes.solve(None, z)
            else:
                old = snes.getTolerances()[3]
                snes.setTolerances(max_it=max(1, min(old, max_it - its)))
                try:
                    snes.solve(None, z)
                finally:
                    snes.setTolerances(max_it=old)
            its += snes.getIterationNumber()
            if (snes.getConvergedReason() != PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE
                    or (max_it is not None and its >= max_it)):
                break
            ksp = snes.getKSP()
            if not linalg.retry_with_workspace(ksp, ksp.getOperators()[0]):
                break
        return its

    def destroy(self) -> None:
        """Destroy the SNES and the near-nullspace vectors (collective)."""
        if self.snes is not None:
            self.snes.destroy()
            self.snes = None
        for v in self._nns:
            v.destroy()
        self._nns = []
