"""Every tuning constant of the nonlinear solvers, continuation and stability, in one place.

`SolverOptions` is frozen: a `Ferrogel` (and a stretch run) takes one, built from the scene's
``[solver]`` table by `SolverOptions.from_scene` with the documented defaults below for the
rest. Tests and benchmarks change a constant with ``dataclasses.replace(options, name=value)``
or ``SolverOptions.from_scene(scene, name=value)``. The measurements that chose the defaults
are in benchmarks/RESULTS.md (sections named in each field's comment); docs/theory.md explains
the algorithms they tune.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SolverOptions:
    """Options of the nonlinear solve, continuation and stability check.

    The first block comes from the scene's ``[solver]`` table (docs/scenes.md); the others are
    the defaults of the algorithms, overridable for studies and tests.
    """

    # --- from the scene's [solver] table
    method: str = "newton"  # "newton" (SNES) or "fire"
    linear: str = "direct"  # "direct" (MUMPS LDLᵀ) or "iterative" (CG + GAMG)
    rtol: float = 1e-9
    atol: float = 1e-10
    max_it: int = 50
    chord_max_it: int = 50
    lbfgs_max_it: int = 40  # the scene's value, or this default where it leaves it unset
    fire_dt_max: float = 0.01
    fire_max_steps: int = 200000
    allow_inverted: bool = False
    petsc: tuple[tuple[str, str], ...] = ()
    volume_tol: float = 1e-10  # ν = ½: max |δ̄_e| a solve accepts (`ferrofem.formulations`)

    # --- the multiplier updates at ν = ½ (`NonlinearSolver.solve`)
    #: pressure updates per solve before it fails, and the updates Anderson mixing combines
    uzawa_max_it: int = 30
    uzawa_memory: int = 5

    # --- Newton (`ferrofem.newton`)
    #: inside the quadratic basin, ‖r‖ ≤ polish_basin ‖f‖₁ (ℓ1 norm of the nodal forces),
    #: Newton finishes with at most polish_steps full steps: the energy can no longer resolve
    #: a line search there
    polish_basin: float = 1e-6
    polish_steps: int = 5
    #: a failed energy line search retries with K_z + μI: μ starts at shift_start·mean|diag K_z|,
    #: ×10 per failure (at most shift_tries), halved per accepted step
    shift_start: float = 1e-4
    shift_tries: int = 12
    #: the full steps count as converged at round-off: below roundoff_floor ‖f‖₁, below
    #: roundoff_drop × the residual they started from, or below roundoff_abs·E·R²·√unknowns
    #: (the first Piola stress sums O(E) terms that cancel at small strain)
    roundoff_floor: float = 1e-11
    roundoff_drop: float = 1e-3
    roundoff_abs: float = float(64 * np.finfo(float).eps)

    # --- chord iterations (`ferrofem.quasinewton.Chord`)
    #: a chord iteration must cut the residual by this factor, else the next stage takes over
    chord_rate: float = 0.7
    #: fresh factorisations the chord iterations may make when L-BFGS is off (Shamanskii)
    chord_refreshes: int = 2

    # --- L-BFGS (`ferrofem.quasinewton.Lbfgs`; Nocedal, Math. Comp. 35 (1980) 773)
    lbfgs_memory: int = 8
    lbfgs_armijo: float = 1e-4
    lbfgs_backtracks: int = 12
    #: a moment tangent coordinate beyond this (rad) is folded into the references and the
    #: memory restarts (the moment map degenerates at π)
    lbfgs_max_tangent: float = 1.5
    #: L-BFGS at its limit but converging steadily gets lbfgs_extend more iterations, once, when
    #: the rate of its last lbfgs_rate_window iterations projects the goal within them
    #: (benchmarks/RESULTS.md, "L-BFGS near the tolerance finishes instead of Newton")
    lbfgs_extend: int = 20
    lbfgs_rate_window: int = 10
    #: restarts from a fresh H₀ at the state reached, after L-BFGS stopped short
    lbfgs_restarts: int = 2
    #: further shifted factorisations (×4 each) where the Rayleigh quotient's shifts leave
    #: K_z + σI indefinite
    fallback_shift_tries: int = 8

    # --- descent: long L-BFGS runs past folds and in saddle escapes
    descent_lbfgs_it: int = 2000
    #: a descent refactorises its H₀ where it stands every this many iterations (0: never)
    #: (benchmarks/RESULTS.md, "The descent's H₀ refreshed on the way")
    descent_refresh_it: int = 100

    # --- the field switched on at once (`Continuation.switch_field`)
    #: FIRE stops at this residual relative to its first one (None: rtol); Newton then
    #: polishes to rtol/atol. Below it FIRE only converges inside the basin it has reached
    #: (benchmarks/RESULTS.md, "FIRE's stop when the field is switched on")
    switch_fire_rtol: float | None = None
    #: a stretch run's set-up saves its FIRE minimisation every this many steps (to
    #: checkpoint/, resumable; about 80 s of FIRE on the paper's sample against writing z
    #: and the velocity, 2 × 1.2 MB there)
    fire_save_every: int = 1000

    # --- continuation (`ferrofem.continuation`)
    #: Newton iterations of a ramp stage before it is halved, and at most this many make a
    #: relax or ramp step easy: the next one doubles
    ramp_stage_it: int = 15
    ramp_easy_its: int = 4
    #: ramp stages start with the descent (else Newton first, descent only after it failed)
    #: (benchmarks/RESULTS.md, "Ramp stages by descent first")
    ramp_descent: bool = True
    #: Newton iterations of a load step before it fails and the step is cut
    #: (benchmarks/RESULTS.md, "A fold's failed load steps: Newton's budget 10 against 30")
    step_newton_it: int = 30
    #: step lengths the tangent predictor is tried at, longest first, and how much larger than
    #: the unpredicted state's residual the predicted one may be
    predictor_backtrack: tuple[float, ...] = (1.0, 0.5, 0.25, 0.125)
    predictor_tolerance: float = 10.0

    # --- stability (`ferrofem.stability`)
    #: the escape's H₀ = (K + σI)⁻¹, σ = escape_shift_factor·|ρ|, ×4 up to escape_shift_tries
    escape_shift_factor: float = 2.0
    escape_shift_tries: int = 3
    #: perturbation along the unstable direction (largest component, R or rad), its growth
    #: limit when an escape returns to its saddle, and the escapes of one cascade
    escape_amplitude: float = 0.05
    escape_max_amplitude: float = 1.0
    escape_max_tries: int = 12

    # --- the stretch protocol's load steps (`ferrofem.protocol`)
    #: a step is easy with at most easy_its Newton iterations and hard with more than hard_its;
    #: a halved step doubles again after grow_after easy steps in a row (after one, the
    #: paper's sample alternated between a failed full step and a passing half step)
    easy_its: int = 3
    hard_its: int = 8
    grow_after: int = 2
    min_step_divisor: int = 64
    #: at this many failed attempts in a row a step is re-minimised by descent (0: at the
    #: smallest step only) (benchmarks/RESULTS.md, "Folds passed at the third failure")
    fold_descent_after: int = 3
    #: steps with more Newton iterations (or failed attempts) keep their checkpoint in
    #: hard_steps/, at most keep_hard_max per run (a negative value keeps every step)
    keep_hard_newton: int = 10
    keep_hard_max: int = 50

    @classmethod
    def from_scene(cls, scene, **overrides) -> SolverOptions:
        """Return the options of `scene`'s ``[solver]`` table, with `overrides` on top.

        Args:
            scene: a validated `ferrofem.scene.Scene`.
            **overrides: any field of `SolverOptions` (unknown names raise TypeError).
        """
        sc = scene.solver
        base = {"method": sc.method, "linear": sc.linear, "rtol": sc.rtol, "atol": sc.atol,
                "max_it": sc.max_it, "chord_max_it": sc.chord_max_it,
                "fire_dt_max": sc.fire_dt_max, "fire_max_steps": sc.fire_max_steps,
                "allow_inverted": sc.allow_inverted, "petsc": tuple(sc.petsc),
                "volume_tol": sc.volume_tol}
        if sc.lbfgs_max_it is not None:
            base["lbfgs_max_it"] = sc.lbfgs_max_it
        if sc.switch_fire_rtol is not None:
            base["switch_fire_rtol"] = sc.switch_fire_rtol
        unknown = set(overrides) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise TypeError(f"unknown solver options: {', '.join(sorted(unknown))}")
        return cls(**{**base, **overrides})

    def replace(self, **changes) -> SolverOptions:
        """Return a copy with `changes` (field names as in the class)."""
        return dataclasses.replace(self, **changes)
