"""Is an equilibrium a local minimum? Inertia of the reduced Hessian, and escape from saddles.

At a converged state the reduced Jacobian K_z is the Hessian of the total energy in z. Its
inertia (numbers of negative, zero and positive eigenvalues) comes from a symmetric
factorisation K_z = L D Lᵀ (MUMPS, ICNTL(13) = 1 so that the count is exact in parallel,
ICNTL(24) = 1 to detect null pivots instead of failing; Sylvester's law of inertia: D has
the eigenvalue signs of K_z). A state with a negative eigenvalue is a saddle: Newton converges
to saddles as readily as to minima, and at snap-through (detachment, flips, paper Sec. IV)
it does. `escape` perturbs such a state along an unstable direction — found by inverse
iteration, shifted when the eigenvalue nearest zero is positive — and re-minimises.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from petsc4py import PETSc

import numpy as np

log = logging.getLogger(__name__)


@dataclass
class Inertia:
    """Eigenvalue sign counts of the reduced Hessian."""

    negative: int
    zero: int
    positive: int

    @property
    def stable(self) -> bool:
        """True for a (strict or flat) local minimum: no negative eigenvalue."""
        return self.negative == 0


def factor(A: PETSc.Mat, comm, cholesky: bool) -> PETSc.KSP:
    """Return a KSP with A factorised by MUMPS (analysis and numerical factorisation done).

    cholesky: LDLᵀ with the inertia exact in parallel and null pivots detected; else LU.
    """
    ksp = PETSc.KSP().create(comm)
    ksp.setOperators(A)
    ksp.setType("preonly")
    pc = ksp.getPC()
    pc.setType("cholesky" if cholesky else "lu")
    pc.setFactorSolverType("mumps")
    pc.setFactorSetUpSolverType()
    F = pc.getFactorMatrix()
    if cholesky:
        F.setMumpsIcntl(13, 1)  # inertia on the root node exact in parallel
        F.setMumpsIcntl(24, 1)  # null pivot detection
    ksp.setUp()
    return ksp


def _inertia_of(A: PETSc.Mat, comm, sigma: float = 0.0) -> Inertia:
    """Return the inertia of A − σI (σ = 0: of A itself) from an LDLᵀ factorisation."""
    B = A.duplicate(copy=True) if sigma else A
    if sigma:
        B.shift(-sigma)
    B.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    ksp = factor(B, comm, cholesky=True)
    try:
        neg, zero, pos = ksp.getPC().getFactorMatrix().getInertia()
    finally:
        ksp.destroy()
        if sigma:
            B.destroy()
    return Inertia(int(neg), int(zero), int(pos))


def inertia(fg) -> Inertia:
    """Return the inertia of the reduced Hessian of `fg` at its current state (collective).

    The LDLᵀ factorisation stays with `fg` (`Ferrogel.factorise`): the next load step's
    predictor and chord iterations solve with it instead of factorising again.
    """
    ksp = fg.factorise()
    neg, zero, pos = ksp.getPC().getFactorMatrix().getInertia()
    return Inertia(int(neg), int(zero), int(pos))


def _count_below(A: PETSc.Mat, sigma: float, comm) -> int:
    """Return the number of eigenvalues of A below sigma (inertia of A − σI)."""
    return _inertia_of(A, comm, sigma).negative


def _inverse_iteration(A: PETSc.Mat, sigma: float, x: PETSc.Vec, y: PETSc.Vec, comm,
                       iterations: int) -> float:
    """Run inverse iteration on A − σI from x (in place); return the Rayleigh quotient xᵀAx."""
    B = A.duplicate(copy=True) if sigma else A
    if sigma:
        B.shift(-sigma)
    ksp = factor(B, comm, cholesky=False)
    try:
        for _ in range(iterations):
            ksp.solve(x, y)
            y.copy(x)
            x.normalize()
    finally:
        ksp.destroy()
        if sigma:
            B.destroy()
    A.mult(x, y)
    return float(x.dot(y))


def unstable_direction(fg, iterations: int = 30, seed: int = 0) -> tuple[PETSc.Vec, float]:
    """Return a unit direction v (reduced space) with vᵀ K v < 0 and its Rayleigh quotient.

    First inverse iteration on K itself (the eigenvalue nearest zero, which near a
    snap-through is the unstable one). If that one is positive, the smallest eigenvalue λ_min
    is bracketed by inertia counts of K − σI (σ = −ρ·4^j until no eigenvalue lies below σ,
    then bisection to 5 %), and inverse iteration with σ inside the bracket targets it.
    Raises RuntimeError if no direction of negative curvature is found.
    """
    fg.set_state(fg.z)
    fg.residual(fg.r)
    A = fg.jacobian()
    x, y = fg.z.duplicate(), fg.z.duplicate()
    rng = np.random.default_rng(seed + fg.comm.rank)

    def start():
        x.getArray()[:] = rng.normal(size=x.getLocalSize())
        x.assemble()
        x.normalize()

    try:
        start()
        rho = _inverse_iteration(A, 0.0, x, y, fg.comm, iterations)
        log.debug("inverse iteration: Rayleigh quotient %.3e", rho)
        if rho < 0:
            return x.copy(), rho
        # bracket λ_min: count(σ) = #eigenvalues below σ; count(0) > 0 here
        hi, lo = 0.0, -max(abs(rho), 1e-12)
        for _ in range(60):
            if _count_below(A, lo, fg.comm) == 0:
                break
            hi, lo = lo, 4.0 * lo
        else:
            raise RuntimeError("no lower bound for the smallest eigenvalue")
        while hi - lo > 0.05 * abs(hi):  # λ_min ∈ [lo, hi)
            mid = 0.5 * (lo + hi)
            if _count_below(A, mid, fg.comm) == 0:
                lo = mid
            else:
                hi = mid
        start()
        rho = _inverse_iteration(A, 0.5 * (lo + hi), x, y, fg.comm, iterations)
        log.debug("inverse iteration at σ = %.3e: Rayleigh quotient %.3e", 0.5 * (lo + hi), rho)
        if rho < 0:
            return x.copy(), rho
        raise RuntimeError("no direction of negative curvature found by inverse iteration")
    finally:
        x.destroy()
        y.destroy()


def escape(fg, amplitude: float = 0.05, max_tries: int = 3) -> dict:
    """Leave a saddle: perturb along an unstable direction, re-minimise, keep the lower minimum.

    The direction v is scaled so that its largest component is `amplitude` (R or rad); both
    signs ±v are tried from the saddle, and the lower-energy stable result is kept. Repeats
    up to `max_tries` times if the result is again a saddle.

    Returns:
        A record: tries, negative eigenvalues before, energies, and whether a minimum was found.
    """
    from .solver import SolveError

    record = {"negative_before": None, "tries": 0, "energy_saddle": fg.energy(),
              "stable": False, "newton_its": 0}
    for _ in range(max_tries):
        ine = inertia(fg)
        if record["negative_before"] is None:
            record["negative_before"] = ine.negative
        if ine.stable:
            record["stable"] = True
            break
        record["tries"] += 1
        try:
            v, rho = unstable_direction(fg, seed=record["tries"])
        except RuntimeError as err:
            # the negative count comes from eigenvalues too close to zero to resolve (a near
            # null mode): keep the state, report it as not verified
            log.warning("inertia reports %d negative eigenvalues but %s; state kept, "
                        "marked unstable", ine.negative, err)
            break
        v.scale(amplitude / max(v.norm(PETSc.NormType.NORM_INFINITY), 1e-300))
        saddle = fg.snapshot()
        best = None
        why = []
        for sign in (1.0, -1.0):
            fg.restore(saddle)
            fg.z.axpy(sign, v)
            fg.set_state(fg.z)
            try:
                rec = fg.solve()
            except SolveError as err:
                log.info("escape along %+g v failed: %s", sign, err)
                why.append(f"{sign:+g}v: {err}")
                continue
            record["newton_its"] += rec.iterations
            E = fg.energy()
            if best is None or E < best[0]:
                if best is not None:
                    fg.drop(best[1])
                best = (E, fg.snapshot())
        v.destroy()
        if best is None:
            fg.restore(saddle)
            fg.drop(saddle)
            raise SolveError("escape from a saddle: no perturbed state re-minimised ("
                             + "; ".join(why) + ")")
        fg.restore(best[1])
        fg.drop(best[1])
        fg.drop(saddle)
        log.info("saddle (rho = %.3e) escaped to energy %.10g", rho, best[0])
    record["energy_after"] = fg.energy()
    return record
