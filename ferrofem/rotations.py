"""Finite rotations: the exponential map of SO(3) with its first and second derivatives.

A particle's rotation is parametrised as R = exp([θ]×) R_ref, with θ a rotation vector relative
to a reference rotation R_ref that is rebased (R_ref ← R, θ ← 0) between solves. For a vector a,
Rodrigues' formula reads

    exp([θ]×) a = α(s) a + β(s) θ × a + γ(s) (θ·a) θ,     s = |θ|²,
    α = cos t,  β = sin t / t,  γ = (1 − cos t) / t²,     t = |θ|.

Writing the coefficients as functions of s makes every derivative smooth at θ = 0:
∂f(s)/∂θ_k = 2 θ_k f'(s). The coefficients and their s-derivatives are evaluated from their
power series at small angles and from closed forms otherwise.

Because exp([θ]×) a is linear in a, every contraction Σ_dofs f·∂²(exp([θ]×) a)/∂θ∂θ over the
surface nodes of a particle depends on (a, f) only through the 3×3 moment M = Σ a ⊗ f; this
is what makes the geometric stiffness of a rotating particle cheap (see `second_contraction`).
"""

from __future__ import annotations

import math

import numpy as np

_NTERMS = 30
_FACT = np.array([math.factorial(k) for k in range(2 * _NTERMS + 4)], dtype=float)


def _series(s: float, shift: int) -> tuple[float, float, float]:
    """Return f, f', f'' (s-derivatives) of f(s) = Σ_n (−s)^n / (2n + shift)!."""
    f = df = d2f = 0.0
    for n in range(_NTERMS):
        c = (-1.0) ** n / _FACT[2 * n + shift]
        f += c * s**n
        if n >= 1:
            df += c * n * s ** (n - 1)
        if n >= 2:
            d2f += c * n * (n - 1) * s ** (n - 2)
    return f, df, d2f


def coefficients(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (α, β, γ) and their first and second s-derivatives as three 3-vectors.

    Power series for s = |θ|² < 1 (no cancellation at small angles); the closed forms
    α' = −β/2, β' = (α − β)/(2s), γ' = (β − 2γ)/(2s) and their derivatives otherwise.

    Returns:
        c0 = (α, β, γ), c1 = (α', β', γ'), c2 = (α'', β'', γ'').
    """
    s = float(np.dot(theta, theta))
    if s < 1.0:
        vals = [_series(s, shift) for shift in (0, 1, 2)]
        return tuple(np.array([v[i] for v in vals]) for i in range(3))
    t = math.sqrt(s)
    al, be, ga = math.cos(t), math.sin(t) / t, (1.0 - math.cos(t)) / s
    al1, be1, ga1 = -be / 2, (al - be) / (2 * s), (be - 2 * ga) / (2 * s)
    al2 = -be1 / 2
    be2 = (al1 - be1) / (2 * s) - (al - be) / (2 * s * s)
    ga2 = (be1 - 2 * ga1) / (2 * s) - (be - 2 * ga) / (2 * s * s)
    return np.array([al, be, ga]), np.array([al1, be1, ga1]), np.array([al2, be2, ga2])


def skew(v: np.ndarray) -> np.ndarray:
    """Return the cross-product matrix [v]× with [v]× a = v × a."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def expm(theta: np.ndarray) -> np.ndarray:
    """Return the rotation matrix exp([θ]×)."""
    theta = np.asarray(theta, dtype=float)
    (a, b, g), _, _ = coefficients(theta)
    return a * np.eye(3) + b * skew(theta) + g * np.outer(theta, theta)


def logm(R: np.ndarray) -> np.ndarray:
    """Return the rotation vector θ with exp([θ]×) = R (|θ| ≤ π)."""
    c = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    t = math.acos(c)
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if t < 1e-8:
        return w
    if math.pi - t < 1e-6:
        # near π: axis from the symmetric part
        B = 0.5 * (R + np.eye(3))
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / math.sqrt(B[k, k])
        if np.dot(axis, w) < 0:
            axis = -axis
        return t * axis
    return w * (t / math.sin(t))


def jacobian(theta: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Return ∂(exp([θ]×) a_i)/∂θ for many vectors a at once.

    Args:
        theta: rotation vector (3,).
        a: vectors (n, 3).

    Returns:
        (n, 3, 3) array J with J[i, c, k] = ∂(exp([θ]×) a_i)_c / ∂θ_k.
    """
    theta = np.asarray(theta, dtype=float)
    a = np.atleast_2d(a)
    (al, be, ga), (al1, be1, ga1), _ = coefficients(theta)
    ta = a @ theta  # θ·a, (n,)
    txa = np.cross(theta, a)  # θ × a, (n, 3)
    v = al1 * a + be1 * txa + ga1 * ta[:, None] * theta[None, :]  # (n, 3)
    J = 2.0 * v[:, :, None] * theta[None, None, :]
    # −β [a]×: column k is β e_k × a
    J += be * np.cross(np.eye(3)[None, :, :], a[:, None, :]).transpose(0, 2, 1)
    J += ga * (theta[None, :, None] * a[:, None, :])
    J += ga * ta[:, None, None] * np.eye(3)[None, :, :]
    return J


def first_contraction(theta: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Return g_k = Σ_i f_i · ∂(exp([θ]×) a_i)/∂θ_k given only M = Σ_i a_i ⊗ f_i.

    The map a ↦ ∂(exp([θ]×) a)/∂θ_k is linear, so g_k = Σ_cd M[d, c] ∂_k(exp a)_c|_{a=e_d}.
    """
    J = jacobian(theta, np.eye(3))  # J[d, c, k] for a = e_d
    return np.einsum("dc,dck->k", M, J)


def second_contraction(theta: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Return G_kl = Σ_i f_i · ∂²(exp([θ]×) a_i)/∂θ_k∂θ_l given only M = Σ_i a_i ⊗ f_i.

    This is the geometric stiffness of a rotating rigid body whose surface nodes feel the
    forces f_i (DESIGN.md §4). At θ = 0 it reduces to ½(M + Mᵀ) − tr(M) I.
    """
    theta = np.asarray(theta, dtype=float)
    (al, be, ga), (al1, be1, ga1), (al2, be2, ga2) = coefficients(theta)
    G = np.zeros((3, 3))
    E = np.eye(3)
    for d in range(3):
        a = E[d]
        f = M[d]  # the force paired with a = e_d
        ta = float(theta @ a)
        txa = np.cross(theta, a)
        v = al1 * a + be1 * txa + ga1 * ta * theta
        H = np.zeros((3, 3, 3))  # H[c, k, l]
        for k in range(3):
            for l in range(3):
                dv_l = (
                    2.0 * theta[l] * (al2 * a + be2 * txa + ga2 * ta * theta)
                    + be1 * np.cross(E[l], a)
                    + ga1 * (a[l] * theta + ta * E[l])
                )
                H[:, k, l] = (
                    2.0 * (k == l) * v
                    + 2.0 * theta[k] * dv_l
                    + 2.0 * theta[l] * be1 * np.cross(E[k], a)
                    + 2.0 * theta[l] * ga1 * (a[k] * theta + ta * E[k])
                    + ga * (a[k] * E[l] + a[l] * E[k])
                )
        G += np.einsum("c,ckl->kl", f, H)
    return G
