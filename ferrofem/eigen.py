"""Directions of negative curvature of the reduced Hessian: shift-invert Lanczos.

Near a snap-through the Hessian K_z has an eigenvalue below zero; the saddle escape and the
L-BFGS restarts need its direction. `lanczos_negative` searches a shift-invert Krylov space
with a factorisation the caller already has; `negative_curvature` adds shifted
factorisations where the eigenvalues nearest zero are all positive; `unstable_direction`
applies them to a model at its state.
"""

from __future__ import annotations

import logging

from petsc4py import PETSc

import numpy as np

from .linalg import Shifted

log = logging.getLogger(__name__)


def lanczos_negative(A: PETSc.Mat, solve, x0: PETSc.Vec, max_dim: int = 40,
                     tol: float = 0.05) -> tuple[PETSc.Vec | None, float, int]:
    """Search a shift-invert Krylov space for a direction of negative curvature of A.

    The Krylov space of the operator (A − σI)⁻¹ (applied by ``solve(b, x)``: x = (A − σI)⁻¹b)
    from x0 is built with full reorthogonalisation (Lanczos; Parlett, *The Symmetric
    Eigenvalue Problem*, 1998, ch. 13), and A itself is projected onto it (Rayleigh–Ritz:
    H = VᵀAV). Its Ritz values converge first to the eigenvalues of A nearest σ. It stops as
    soon as the smallest Ritz value θ is negative with its residual ‖Ax − θx‖ ≤ tol |θ|, or
    at ``max_dim`` vectors. The basis is held as local arrays (one reduction per product).

    Args:
        A: the symmetric matrix.
        solve: ``solve(b, x)`` sets x = (A − σI)⁻¹b for the factorisation's shift σ.
        x0: the start vector (any norm).
        max_dim: the largest dimension of the Krylov space.
        tol: the relative residual ‖Ax − θx‖ / |θ| at which a negative Ritz value is
            accepted.

    Returns:
        (x, θ, dimension): the Ritz vector (unit norm; xᵀAx = θ < 0) of the smallest Ritz
        value, or None if no Ritz value was negative (then θ is the smallest one).
    """
    comm = A.getComm().tompi4py()
    n = x0.getLocalSize()
    V = np.zeros((max_dim, n))
    AV = np.zeros((max_dim, n))
    H = np.zeros((max_dim, max_dim))

    def dots(M, u):  # Mᵀ-rows · u, summed over the ranks
        return comm.allreduce(M @ u)

    v, w = x0.duplicate(), x0.duplicate()
    x = x0.getArray(readonly=True)
    V[0] = x / np.sqrt(comm.allreduce(x @ x))
    theta, y, k = np.inf, None, 0
    try:
        for k in range(max_dim):
            v.getArray()[:] = V[k]
            A.mult(v, w)
            AV[k] = w.getArray(readonly=True)
            h = dots(V[:k + 1], AV[k])
            H[:k + 1, k] = h
            H[k, :k + 1] = h
            vals, vecs = np.linalg.eigh(H[:k + 1, :k + 1])
            theta, y = float(vals[0]), vecs[:, 0]
            if theta < 0.0:
                r = y @ AV[:k + 1] - theta * (y @ V[:k + 1])
                if np.sqrt(comm.allreduce(r @ r)) <= tol * abs(theta):
                    break
            if k + 1 == max_dim:
                break
            solve(v, w)
            u = w.getArray(readonly=True).copy()
            for _ in range(2):  # classical Gram–Schmidt, twice ("twice is enough")
                u -= dots(V[:k + 1], u) @ V[:k + 1]
            nu = np.sqrt(comm.allreduce(u @ u))
            if not np.isfinite(nu) or nu == 0.0:
                break  # invariant subspace (or a failed solve): V is all there is
            V[k + 1] = u / nu
        dim = k + 1
        if theta >= 0.0:
            return None, theta, dim
        out = x0.duplicate()
        xa = y @ V[:dim]
        out.getArray()[:] = xa / np.sqrt(comm.allreduce(xa @ xa))
        return out, theta, dim
    finally:
        v.destroy()
        w.destroy()


def negative_curvature(A: PETSc.Mat, solve, x0: PETSc.Vec, max_dim: int = 40,
                       max_shifts: int = 30) -> tuple[PETSc.Vec, float, int]:
    """Return (v, vᵀAv < 0, shifted factorisations) for a symmetric A with λ_min < 0.

    ``solve(b, x)`` applies A⁻¹ (a factorisation of A the caller has). `lanczos_negative`
    with it finds the eigenvalues nearest zero, which near a snap-through include the
    unstable one, at the cost of triangular solves only. If none of them is negative,
    A − σI is factorised for σ = −ρ, −4ρ, −16ρ, … (ρ: the smallest Ritz value found) and the
    search repeated around each σ. Once σ lies below λ_min (the inertia of A − σI counts no
    eigenvalue below σ), λ_min is the eigenvalue nearest σ and the search converges to it.
    One factorisation per shift, instead of a bisection of λ_min by inertia counts.

    Args:
        A: the symmetric matrix.
        solve: ``solve(b, x)`` sets x = A⁻¹b.
        x0: the start vector of every Lanczos search.
        max_dim: the largest Krylov dimension of each search.
        max_shifts: the most shifted factorisations tried.

    Returns:
        (v, θ, shifts): the unit direction, its Rayleigh quotient θ = vᵀAv < 0 and the
        number of shifted factorisations made.

    Raises:
        RuntimeError: no direction of negative curvature is found.
    """
    v, theta, dim = lanczos_negative(A, solve, x0, max_dim)
    log.debug("Lanczos with A^-1: %d vectors, smallest Ritz value %.3e", dim, theta)
    if v is not None:
        return v, theta, 0
    rho = max(abs(theta), 1e-12)
    shifted = Shifted(A)
    try:
        for j in range(max_shifts):
            sigma = -rho * 4.0 ** j
            below = shifted.factorise(sigma).negative
            v, theta, dim = lanczos_negative(A, shifted.ksp.solve, x0, max_dim)
            log.debug("Lanczos with (A - sigma I)^-1, sigma = %.3e (%d eigenvalues below): "
                      "%d vectors, smallest Ritz value %.3e", sigma, below, dim, theta)
            if v is not None:
                return v, theta, j + 1
            if below == 0:
                raise RuntimeError("no direction of negative curvature found, although no "
                                   f"eigenvalue lies below σ = {sigma:.3e}")
        raise RuntimeError(f"no direction of negative curvature within σ ≥ {sigma:.3e}")
    finally:
        shifted.destroy()


def unstable_direction(model, seed: int = 0) -> tuple[PETSc.Vec, float]:
    """Return a unit direction v (reduced space) with vᵀ K v < 0 and its Rayleigh quotient.

    `negative_curvature` of the reduced Hessian K of `model` at its state, starting from the
    LDLᵀ factorisation the stability check kept (`model.factorise`), so the common case costs
    triangular solves only.

    Args:
        model: the `DisplacementModel`, at the state to examine.
        seed: seed of the random start vector (offset by the rank).

    Returns:
        (v, θ): the unit direction and its Rayleigh quotient θ = vᵀKv < 0.

    Raises:
        RuntimeError: no such direction is found.
    """
    ksp = model.kept_ksp()
    if ksp is None or not model.jacobian_current():
        ksp = model.factorise()  # assembles A = K_z at the state and factorises it
    x0 = model.z.duplicate()
    rng = np.random.default_rng(seed + model.comm.rank)
    x0.getArray()[:] = rng.normal(size=x0.getLocalSize())
    try:
        v, theta, shifts = negative_curvature(model.A, ksp.solve, x0)
        log.info("unstable direction: Rayleigh quotient %.3e (%d shifted factorisations)",
                 theta, shifts)
        return v, theta
    finally:
        x0.destroy()
