"""Stages with a fixed factorisation: chord iterations, L-BFGS, and the long descent.

Each stage starts from the model's z and returns a `StageResult`: converged (a positive PETSc
reason), or handed over to the next stage (reason None, z at the best or lowest iterate,
`why` says what stopped it). They cost a residual and a triangular solve per iteration
instead of an assembly and a factorisation.

- `Chord`: Newton steps z ← z − K₀⁻¹ r(z) with the kept factorisation K₀ of the last
  accepted state; with refreshes of K₀ at the best iterate (Shamanskii's method) where
  L-BFGS is off.
- `Lbfgs`: L-BFGS (Nocedal, Math. Comp. 35 (1980) 773) with H₀ = K₀⁻¹ positive definite, so
  every direction goes downhill; restarts from a fresh H₀ (K_z, or K_z + σI where that is
  indefinite) where it stops short, and the long descent that refreshes H₀ as it travels.

They are kept instead of PETSc's lagged-Jacobian Newton and SNESQN, which cannot reuse the
kept factorisation (SNES factorises its own matrix): on the quick sample those took 3× the
factorisations, or failed (benchmarks/RESULTS.md, "PETSc's stages against the hand-written
ones"). docs/theory.md, "Nonlinear solve".
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from petsc4py import PETSc

import numpy as np

from . import eigen, linalg
from .options import SolverOptions

log = logging.getLogger(__name__)

#: the stops of L-BFGS after which a fresh H₀ can help (restarts, descent refreshes)
RESTARTABLE = ("limit", "no acceptable step", "no descent direction")

_R = PETSc.SNES.ConvergedReason


@dataclass
class StageResult:
    """What a stage did: `reason` > 0 converged, None handed over (`why`); its iterations."""

    reason: int | None
    iterations: int
    why: str = ""


def converged_reason(fnorm: float, atol: float) -> int:
    """The PETSc reason of a residual that met the goal: absolute or relative.

    Args:
        fnorm: the residual norm reached.
        atol: the absolute tolerance; at or below it the reason is CONVERGED_FNORM_ABS,
            else CONVERGED_FNORM_RELATIVE.
    """
    return _R.CONVERGED_FNORM_ABS if fnorm <= atol else _R.CONVERGED_FNORM_RELATIVE


def shifted_h0(model, options: SolverOptions, rho: float, tries: int | None = None
               ) -> linalg.Shifted | None:
    """A positive definite factorisation of K_z + σI at the model's state, σ from ρ.

    σ = escape_shift_factor·|ρ| (ρ: an unstable direction's Rayleigh quotient, ≥ λ_min),
    ×4 until the inertia shows K_z + σI positive definite, at most `tries` factorisations
    (default escape_shift_tries). None if L-BFGS is off, the solver is not direct, or no
    tried shift succeeded: the callers then go on without H₀.

    Args:
        model: the `DisplacementModel`, at the state.
        options: the solver options (lbfgs_max_it, linear, escape_shift_*).
        rho: the scale ρ of the first shift (an unstable direction's Rayleigh quotient, or
            another estimate of |λ_min|).
        tries: the most factorisations; default escape_shift_tries.
    """
    if options.lbfgs_max_it == 0 or options.linear != "direct":
        return None
    A = model.hessian_at_state()
    return linalg.positive_shift(A, options.escape_shift_factor * abs(rho),
                                 options.escape_shift_tries if tries is None else tries)


class Chord:
    """Chord iterations with a given factorisation (`SolverOptions.chord_max_it`)."""

    def __init__(self, model, options: SolverOptions):
        self.model, self.opts = model, options

    def run(self, ksp: PETSc.KSP, norms: list[float], tolerances: tuple[float, float],
            refreshes_max: int) -> tuple[StageResult, float | None]:
        """Chord iterations from z; return (result, ‖r_first‖ or None if r is not finite).

        Each iteration must cut the residual by chord_rate; from the third on it must also
        reach the goal within the remaining iterations at the rate seen. Otherwise K_z is
        refactorised at the best iterate (`model.factorise`, at most `refreshes_max` times),
        or the stage hands over with z at the best iterate.

        Args:
            ksp: the kept factorisation K₀.
            norms: the solve's residual norms; it starts anew here, and each iteration's
                ‖r‖ is appended.
            tolerances: (rtol, atol); the goal is max(atol, rtol ‖r_first‖).
            refreshes_max: the most refactorisations of K_z.
        """
        m, o = self.model, self.opts
        max_it = o.chord_max_it
        rtol, atol = tolerances
        m.set_state(m.z)
        m.residual(m.r)
        fn = m.r.norm()
        r_first = fn
        norms[:] = [float(fn)]
        if not np.isfinite(fn):
            return StageResult(None, 0, "non-finite residual"), None
        if fn <= atol:
            return StageResult(_R.CONVERGED_FNORM_ABS, 0), r_first
        goal = max(atol, rtol * r_first)
        best, dz = m.z.copy(), m.z.duplicate()
        try:
            f_best, its, since, refreshes, why = fn, 0, 0, 0, "limit"
            while its < max_it:
                ksp.solve(m.r, dz)
                if ksp.getConvergedReason() <= 0:
                    why = (f"KSP reason {ksp.getConvergedReason()} "
                           f"{linalg.mumps_status(ksp)}")
                    break
                m.z.axpy(-1.0, dz)
                m.set_state(m.z)
                m.residual(m.r)
                its += 1
                since += 1
                fnew = m.r.norm()
                norms.append(float(fnew))
                log.debug("chord %d: ‖r‖ = %.3e", its, fnew)
                if not np.isfinite(fnew):
                    why = "non-finite residual"
                elif fnew <= goal:
                    return StageResult(converged_reason(fnew, atol), its), r_first
                else:
                    rate = fnew / fn
                    if fnew < f_best:
                        m.z.copy(best)
                        f_best = fnew
                    if rate > o.chord_rate:
                        why = f"rate {rate:.2f}"
                    # (the first rates include the predictor's error: judged from the third on)
                    elif since >= 3 and np.log(goal / fnew) / np.log(rate) > max_it - its:
                        why = f"rate {rate:.2f} too slow for the remaining iterations"
                    else:
                        fn = fnew
                        continue
                if refreshes >= refreshes_max:
                    break
                # a fresh factorisation at the best iterate, and on from there
                refreshes += 1
                log.debug("chord %d: %s; K_z refactorised at ‖r‖ = %.3e", its, why, f_best)
                best.copy(m.z)
                ksp = m.factorise()  # (leaves r = r(z) assembled)
                fn, since = f_best, 0
            log.debug("chord iterations stop after %d (%s): Newton from ‖r‖ = %.3e", its, why,
                      f_best)
            best.copy(m.z)
            m.set_state(m.z)
            return StageResult(None, its, why), r_first
        finally:
            best.destroy()
            dz.destroy()


class Lbfgs:
    """L-BFGS on the model's energy with a factorised H₀ (`SolverOptions` lbfgs_*)."""

    def __init__(self, model, options: SolverOptions):
        self.model, self.opts = model, options

    # ------------------------------------------------------------------ compositions
    def restarted(self, ksp: PETSc.KSP, norms: list[float], tolerances: tuple[float, float],
                  r_first: float) -> StageResult:
        """L-BFGS with H₀ = `ksp`, then up to lbfgs_restarts restarts from a fresh H₀.

        Restarts only for the direct solver, after a stop where a fresh H₀ can help
        (`RESTARTABLE`).

        Args:
            ksp: the factorisation applied as H₀ first.
            norms: the solve's residual norms (each iteration's ‖r‖ is appended).
            tolerances: (rtol, atol); the goal is max(atol, rtol · r_first).
            r_first: the residual norm at the start of the solve.
        """
        res = self.run(ksp, norms, tolerances, r_first)
        its = res.iterations
        for _ in range(self.opts.lbfgs_restarts):
            if (res.reason is not None or self.opts.linear != "direct"
                    or res.why not in RESTARTABLE):
                break
            res = self.restart(norms, tolerances, r_first)
            its += res.iterations
        return StageResult(res.reason, its, res.why)

    def descent(self, qn: PETSc.KSP | None, norms: list[float],
                tolerances: tuple[float, float], r_first: float) -> StageResult:
        """The long descent: descent_lbfgs_it iterations in all, H₀ refreshed as it travels.

        The first descent_refresh_it iterations use `qn` (None: H₀ factorised at z, as
        `restart` does); each further stretch starts from H₀ factorised at the state reached
        (`restart`), also after a stop where a fresh H₀ can help. Every H₀ is positive
        definite, so every iteration goes downhill. No extension at the limit.

        Args:
            qn: the factorisation applied as the first H₀, or None.
            norms: the solve's residual norms (each iteration's ‖r‖ is appended).
            tolerances: (rtol, atol); the goal is max(atol, rtol · r_first).
            r_first: the residual norm at the start of the solve.
        """
        o = self.opts
        total = o.descent_lbfgs_it
        refresh = o.descent_refresh_it > 0 and o.linear == "direct"
        chunk = min(o.descent_refresh_it, total) if refresh else total
        res = (self.run(qn, norms, tolerances, r_first, limit=chunk, extend=False)
               if qn is not None else
               self.restart(norms, tolerances, r_first, limit=chunk, what="starts",
                            extend=False))
        its = res.iterations
        while refresh and res.reason is None and its < total and res.why in RESTARTABLE:
            res = self.restart(norms, tolerances, r_first, limit=min(chunk, total - its),
                               extend=False)
            its += res.iterations
            if res.reason is None and res.iterations == 0:
                break
        return StageResult(res.reason, its, res.why)

    def restart(self, norms: list[float], tolerances: tuple[float, float], r_first: float,
                limit: int | None = None, what: str = "restarts", extend: bool = True
                ) -> StageResult:
        """L-BFGS again from z with H₀ factorised here.

        H₀ = K_z⁻¹ if K_z is positive definite there, else (K_z + σI)⁻¹ with σ from the
        Rayleigh quotient of an unstable direction, as the saddle escape's (`shifted_h0`);
        where those shifts leave K_z + σI indefinite, σ grows from the larger of
        2e-3 × mean |diag K_z| and 4× the last shift, fallback_shift_tries more times.

        Args:
            norms: the solve's residual norms (each iteration's ‖r‖ is appended).
            tolerances: (rtol, atol); the goal is max(atol, rtol · r_first).
            r_first: the residual norm at the start of the solve.
            limit: as `run`'s.
            what: what the run is, for the log.
            extend: as `run`'s.

        Returns:
            The run's result; reason None with "no positive definite H0" if no shift made
            K_z + σI positive definite.
        """
        m, o = self.model, self.opts
        ksp = m.factorise()
        if linalg.inertia_of(ksp).negative == 0:
            log.info("L-BFGS %s with H0 = K_z at ‖r‖ = %.3e", what, norms[-1])
            return self.run(ksp, norms, tolerances, r_first, limit, extend)
        try:
            v, rho = eigen.unstable_direction(m)
            v.destroy()
        except RuntimeError:
            rho = None
        H = None if rho is None else shifted_h0(m, o, rho)
        if H is None:  # the Rayleigh quotient underestimates the most negative eigenvalue
            top = o.escape_shift_factor * 4 ** (o.escape_shift_tries - 1)
            base = max(1e-3 * m.mean_diagonal(), 4 * top * abs(rho or 0.0)
                       / o.escape_shift_factor)
            log.info("L-BFGS %s: K_z + σI indefinite for σ up to %.0f|ρ|; σ scaled from "
                     "%.3e (2e-3 × mean |diag K_z| or 4× the last), %d more tries", what, top,
                     o.escape_shift_factor * base, o.fallback_shift_tries)
            H = shifted_h0(m, o, base, tries=o.fallback_shift_tries)
        if H is None:
            return StageResult(None, 0, "no positive definite H0")
        try:
            log.info("L-BFGS %s with H0 = (K_z + σI) at ‖r‖ = %.3e", what, norms[-1])
            return self.run(H.ksp, norms, tolerances, r_first, limit, extend)
        finally:
            H.destroy()

    # ------------------------------------------------------------------ one run
    def extension(self, hist: list[float], goal: float) -> int:
        """Iterations to add at L-BFGS's limit (0 or lbfgs_extend).

        The mean rate over the last w = lbfgs_rate_window iterations (all of them, if fewer;
        at least 2), ρ = (‖r_n‖ / ‖r_{n−w}‖)^{1/w}, projects ln(goal / ‖r_n‖) / ln ρ more
        iterations; within lbfgs_extend they are granted.

        Args:
            hist: ‖r‖ before the first iteration and after each.
            goal: the residual norm to reach.
        """
        o = self.opts
        w = min(o.lbfgs_rate_window, len(hist) - 1)
        if o.lbfgs_extend <= 0 or w < 2 or not hist[-1] > 0 or not hist[-1 - w] > 0:
            return 0
        rate = (hist[-1] / hist[-1 - w]) ** (1.0 / w)
        if not rate < 1.0:
            return 0
        need = np.log(goal / hist[-1]) / np.log(rate)
        if need > o.lbfgs_extend:
            return 0
        log.info("L-BFGS at its limit with ‖r‖ = %.3e, %.2f per iteration: %d more "
                 "(the goal %.1e in about %.0f)", hist[-1], rate, o.lbfgs_extend, goal, need)
        return o.lbfgs_extend

    def run(self, ksp: PETSc.KSP, norms: list[float], tolerances: tuple[float, float],
            r_first: float, limit: int | None = None, extend: bool = True) -> StageResult:
        """L-BFGS from z with H₀ = `ksp`'s factorisation.

        Only with H₀ positive definite (its LDLᵀ inertia): then −H r is a descent direction.
        The step is accepted by Armijo's test on Π, or, where the predicted decrease is below
        the round-off of Π, by a smaller residual. Pairs (s, y) with sᵀy ≤ 0 are skipped.
        It hands over at the iteration limit (`limit`, default lbfgs_max_it; with `extend`,
        once extended by `extension`) or without an acceptable step; with a moment
        coordinate beyond lbfgs_max_tangent the coordinates are rebased and the memory
        cleared. z is then the last accepted iterate, the lowest energy reached.

        Args:
            ksp: the factorisation applied as H₀ (skipped if its inertia is indefinite).
            norms: the solve's residual norms (each iteration's ‖r‖ is appended).
            tolerances: (rtol, atol); the goal is max(atol, rtol · r_first).
            r_first: the residual norm at the start of the solve.
            limit: the iteration limit; default lbfgs_max_it.
            extend: whether the limit may be extended once (`extension`).
        """
        m, o = self.model, self.opts
        if linalg.inertia_of(ksp).negative > 0:
            log.info("L-BFGS skipped: the last factorisation is indefinite")
            return StageResult(None, 0, "indefinite H0")
        rtol, atol = tolerances
        goal = max(atol, rtol * r_first)
        z, r = m.z, m.r
        m.set_state(z)
        E = m.energy()
        m.residual(r)
        fn = r.norm()
        if fn <= goal:
            return StageResult(converged_reason(fn, atol), 0)
        S, Y, rho = [], [], []
        d, q, z_old, r_old = z.duplicate(), z.duplicate(), z.duplicate(), z.duplicate()
        its, why = 0, "limit"
        limit = o.lbfgs_max_it if limit is None else limit
        hist, extended = [float(fn)], False
        try:
            while True:
                if its >= limit:
                    if extended or not extend:
                        break
                    extended = True
                    limit += self.extension(hist, goal)
                    if its >= limit:
                        break
                # two-loop recursion: d = −H r
                r.copy(q)
                alphas = []
                for s_k, y_k, rho_k in zip(reversed(S), reversed(Y), reversed(rho),
                                           strict=True):
                    a = rho_k * s_k.dot(q)
                    alphas.append(a)
                    q.axpy(-a, y_k)
                ksp.solve(q, d)
                if ksp.getConvergedReason() <= 0:
                    why = (f"KSP reason {ksp.getConvergedReason()} "
                           f"{linalg.mumps_status(ksp)}")
                    break
                for s_k, y_k, rho_k, a in zip(S, Y, rho, reversed(alphas), strict=True):
                    d.axpy(a - rho_k * y_k.dot(d), s_k)
                d.scale(-1.0)
                gd = r.dot(d)
                if not gd < 0:
                    why = "no descent direction"
                    break
                z.copy(z_old)
                r.copy(r_old)
                tiny = abs(gd) < 1e3 * np.finfo(float).eps * max(abs(E), 1.0)
                alpha, accepted = 1.0, False
                for _ in range(o.lbfgs_backtracks + 1):
                    z_old.copy(z)
                    z.axpy(alpha, d)
                    m.set_state(z)
                    E_new = m.energy()
                    if np.isfinite(E_new):
                        if tiny:  # Π cannot resolve the step: judge it by the residual
                            m.residual(r)
                            if r.norm() < fn:
                                accepted = True
                                break
                        elif E_new <= E + o.lbfgs_armijo * alpha * gd:
                            m.residual(r)
                            accepted = True
                            break
                    alpha *= 0.5
                if not accepted:
                    z_old.copy(z)
                    r_old.copy(r)
                    m.set_state(z)
                    why = "no acceptable step"
                    break
                its += 1
                fnew = r.norm()
                norms.append(float(fnew))
                hist.append(float(fnew))
                log.debug("L-BFGS %d: ‖r‖ = %.3e, step %.3g", its, fnew, alpha)
                if not np.isfinite(fnew):
                    why = "non-finite residual"
                    break
                if fnew <= goal:
                    log.info("L-BFGS converged in %d iterations (‖r‖ = %.3e)", its, fnew)
                    return StageResult(converged_reason(fnew, atol), its)
                s_new, y_new = z.copy(), r.copy()
                s_new.axpy(-1.0, z_old)
                y_new.axpy(-1.0, r_old)
                sy = s_new.dot(y_new)
                if sy > 0:
                    S.append(s_new)
                    Y.append(y_new)
                    rho.append(1.0 / sy)
                    if len(S) > o.lbfgs_memory:
                        for v in (S.pop(0), Y.pop(0)):
                            v.destroy()
                        rho.pop(0)
                else:
                    s_new.destroy()
                    y_new.destroy()
                E, fn = E_new, fnew
                if m.max_tangent() > o.lbfgs_max_tangent:
                    m.rebase_moments()
                    m.residual(r)  # the same state in the new coordinates
                    fn = r.norm()
                    for v in (*S, *Y):
                        v.destroy()
                    S, Y, rho = [], [], []
                    log.debug("L-BFGS %d: moment coordinates rebased, memory cleared", its)
        finally:
            for v in (d, q, z_old, r_old, *S, *Y):
                v.destroy()
        log.info("L-BFGS stops after %d (%s) at ‖r‖ = %.3e", its, why, fn)
        m.set_state(z)
        return StageResult(None, its, why)
