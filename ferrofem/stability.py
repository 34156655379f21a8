"""Is an equilibrium a local minimum? Inertia of the reduced Hessian, and escape from saddles.

At a converged state the reduced Jacobian K_z is the Hessian of the total energy in z. Its
inertia (numbers of negative, zero and positive eigenvalues) comes from a symmetric
factorisation K_z = L D Lᵀ (`ferrofem.linalg`: MUMPS with an exact count in parallel and null
pivots detected; Sylvester's law of inertia: D has the eigenvalue signs of K_z). A state with
a negative eigenvalue is a saddle: Newton converges to saddles as readily as to minima, and
at snap-through (detachment, flips, paper Sec. IV) it does. `escape` perturbs such a state
along an unstable direction (`ferrofem.eigen`) and re-minimises with the nonlinear solver.
This layer sits above the solver: it uses a `Ferrogel`'s model, solver and options.
"""

from __future__ import annotations

import logging

from petsc4py import PETSc

import numpy as np

from .eigen import unstable_direction
from .errors import SolveError
from .linalg import Inertia, inertia_of
from .quasinewton import shifted_h0

log = logging.getLogger(__name__)


def inertia(model) -> Inertia:
    """Return the inertia of the reduced Hessian of `model` at its current state (collective).

    The LDLᵀ factorisation stays with the model (`factorise`): the next load step's
    predictor and chord iterations solve with it instead of factorising again.
    """
    return inertia_of(model.factorise())


def _descend(fg, v: PETSc.Vec, sign: float, max_t: float = 16.0) -> float:
    """Go from the saddle (the state) to z + t·sign·v, t = 1, 2, 4, … ≤ max_t, while Π falls.

    A saddle's unstable direction leads downhill for a while; following it by energy
    evaluations alone lets Newton start from further down the slope (fewer iterations, and
    fewer failures, on two moments flipping against a field: tests/test_stability.py). Stops
    before a step
    that raises Π, makes it non-finite or inverts more cells. Leaves the state at the last
    accepted t (at least t = 1, the plain perturbation) and returns t.
    """
    z0 = fg.z.copy()
    inverted = fg.inverted_cells()
    best, E_best, t = 1.0, fg.energy(), 1.0
    try:
        while t <= max_t:
            z0.copy(fg.z)
            fg.z.axpy(sign * t, v)
            fg.set_state(fg.z)
            E = fg.energy()
            if not np.isfinite(E) or E >= E_best or fg.inverted_cells() > inverted:
                break
            best, E_best, t = t, E, 2.0 * t
        z0.copy(fg.z)
        fg.z.axpy(sign * best, v)
        fg.set_state(fg.z)
        return best
    finally:
        z0.destroy()


def _reminimise(fg, H, long: bool):
    """Re-minimise a perturbed saddle: the solver as configured, or (long) the long descent.

    The solver's L-BFGS stops after ``lbfgs_max_it`` iterations and hands over to Newton,
    which fails where the perturbed state is still far from the basin of a minimum. The long
    descent lets L-BFGS with H₀ = (K + σI)⁻¹ run for ``descent_lbfgs_it`` iterations, as past
    a fold (`Continuation.descend_past_fold`): it only goes downhill, and Newton finishes
    from its end.
    """
    return fg.solver.solve(qn=None if H is None else H.ksp, descend=long)


def escape(fg, amplitude: float | None = None, max_tries: int | None = None) -> dict:
    """Leave a saddle: perturb along an unstable direction, re-minimise, until a minimum.

    The direction v is scaled so that its largest component is `amplitude` (R or rad). Both
    signs ±v are followed downhill from the saddle (`_descend`, energy evaluations only); the
    one that got lower is re-minimised by Newton first, and the other only if that fails;
    if both fail, the lower one again by a long descent (`_reminimise`).
    If the result is again a saddle — a cascade of snap-throughs, where each escape releases
    the next event — it is escaped in turn, up to `max_tries` escapes. An escape that ends
    where it started (Newton back on the saddle) is retried from the saddle with 4× the
    amplitude, up to ``escape_max_amplitude``.

    Args:
        fg: a `ferrofem.ferrogel.Ferrogel` (its model, solver and options).
        amplitude: default ``escape_amplitude`` of its options.
        max_tries: default ``escape_max_tries``.

    Returns:
        A record: tries, negative eigenvalues before, energies, and whether a minimum was found.
    """
    opts = fg.options
    amplitude = opts.escape_amplitude if amplitude is None else amplitude
    max_tries = opts.escape_max_tries if max_tries is None else max_tries
    max_amplitude = opts.escape_max_amplitude
    record = {"negative_before": None, "tries": 0, "energy_saddle": fg.energy(),
              "stable": False, "newton_its": 0}
    amp = amplitude
    for _ in range(max_tries + 1):
        ine = inertia(fg.model)
        if record["negative_before"] is None:
            record["negative_before"] = ine.negative
        if ine.stable:
            record["stable"] = True
            break
        if record["tries"] == max_tries:
            break
        record["tries"] += 1
        try:
            v, rho = unstable_direction(fg.model, seed=record["tries"])
        except RuntimeError as err:
            # the negative count comes from eigenvalues too close to zero to resolve (a near
            # null mode): keep the state, report it as not verified
            if fg.comm.rank == 0:
                log.warning("inertia reports %d negative eigenvalues but %s; state kept, "
                            "marked unstable", ine.negative, err)
            break
        v.scale(amp / max(v.norm(PETSc.NormType.NORM_INFINITY), 1e-300))
        H = shifted_h0(fg.model, opts, rho)
        saddle = fg.snapshot()
        E_saddle = fg.energy()
        downhill = []
        for sign in (1.0, -1.0):
            fg.restore(saddle)
            t = _descend(fg, v, sign, max_t=max(1.0, min(16.0, max_amplitude / amp)))
            downhill.append((fg.energy(), sign, t))
        downhill.sort()
        found, why = None, []
        # the lower side first, then the other; then, if both failed, the lower side again
        # by a long descent (`_reminimise`)
        tries = [(sign, t, False) for _, sign, t in downhill]
        if H is not None:
            tries.append((downhill[0][1], downhill[0][2], True))
        for sign, t, long in tries:
            fg.restore(saddle)
            fg.z.axpy(sign * t, v)
            fg.set_state(fg.z)
            try:
                rec = _reminimise(fg, H, long)
            except SolveError as err:
                log.info("escape along %+g v failed%s: %s", sign,
                         " by descent too" if long else "", err)
                why.append(f"{sign:+g}v{' by descent' if long else ''}: {err}")
                continue
            if long:
                log.info("escape along %+g v: re-minimised by descent (%d L-BFGS "
                         "iterations)", sign, rec.chord_iterations)
            record["newton_its"] += rec.iterations
            found = fg.energy()
            break
        v.destroy()
        if H is not None:
            H.destroy()
        if found is None:
            fg.restore(saddle)
            fg.drop(saddle)
            raise SolveError("escape from a saddle: no perturbed state re-minimised ("
                             + "; ".join(why) + ")")
        if found < E_saddle - 1e-12 * abs(E_saddle):
            fg.drop(saddle)
            log.info("saddle (rho = %.3e) escaped to energy %.10g", rho, found)
            amp = amplitude
            continue
        # back at (or above) the saddle: near a saddle of small |λ| the residual is small,
        # Newton's full steps see the basin and return; perturb further and try again
        fg.restore(saddle)
        fg.drop(saddle)
        amp *= 4.0
        if amp > max_amplitude:
            if fg.comm.rank == 0:
                log.warning("escape returned to the saddle (energy %.10g -> %.10g) at every "
                            "amplitude up to %g", E_saddle, found, amp / 4.0)
            break
        log.info("escape returned to the saddle (energy %.10g -> %.10g): amplitude %g",
                 E_saddle, found, amp)
    record["energy_after"] = fg.energy()
    return record
