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

_NTERMS = 16  # (2·16)! ≈ 2.6e35: the truncation error at s < 1 is far below round-off
#: Power-series coefficients (−1)^n / (2n + shift)! for shift = 0, 1, 2 (plain floats: the
#: Horner loops below run on scalars, where numpy calls would cost more than the sums).
_SERIES = {shift: [(-1.0) ** n / math.factorial(2 * n + shift) for n in range(_NTERMS)]
           for shift in (0, 1, 2)}


def _series(s: float, shift: int) -> tuple[float, float, float]:
    """Return f, f', f'' (s-derivatives) of f(s) = Σ_n (−s)^n / (2n + shift)!."""
    c = _SERIES[shift]
    f = df = d2f = 0.0
    for n in range(_NTERMS - 1, -1, -1):  # Horner for f and, from it, f' and f''
        d2f = d2f * s + 2.0 * df
        df = df * s + f
        f = f * s + c[n]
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
    c = _closed_forms(s, t, math.cos(t), math.sin(t))
    return np.array(c[0:3]), np.array(c[3:6]), np.array(c[6:9])


def _closed_forms(s, t, cos_t, sin_t) -> tuple:
    """(α, β, γ, α', β', γ', α'', β'', γ'') at s = t² from cos t and sin t (floats or arrays)."""
    al, be, ga = cos_t, sin_t / t, (1.0 - cos_t) / s
    al1, be1, ga1 = -be / 2, (al - be) / (2 * s), (be - 2 * ga) / (2 * s)
    al2 = -be1 / 2
    be2 = (al1 - be1) / (2 * s) - (al - be) / (2 * s * s)
    ga2 = (be1 - 2 * ga1) / (2 * s) - (be - 2 * ga) / (2 * s * s)
    return al, be, ga, al1, be1, ga1, al2, be2, ga2


def skew(v: np.ndarray) -> np.ndarray:
    """Return the cross-product matrix [v]× with [v]× a = v × a."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


_EYE = np.eye(3)
_SKEW_E = np.array([skew(e) for e in _EYE])  # [d] = [e_d]×


def expm(theta: np.ndarray) -> np.ndarray:
    """Return the rotation matrix exp([θ]×)."""
    theta = np.asarray(theta, dtype=float)
    (a, b, g), _, _ = coefficients(theta)
    return a * np.eye(3) + b * skew(theta) + g * np.outer(theta, theta)


# ------------------------------------------------------------------ many rotations at once
# The same formulas over arrays of rotation vectors (N, 3): one numpy pass instead of N
# Python calls (a residual evaluates them for every particle; tests/test_rotations.py checks
# them against the scalar versions above).
def _series_many(s: np.ndarray, shift: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_series` for an array of s."""
    c = _SERIES[shift]
    f = np.zeros_like(s)
    df = np.zeros_like(s)
    d2f = np.zeros_like(s)
    for n in range(_NTERMS - 1, -1, -1):
        d2f = d2f * s + 2.0 * df
        df = df * s + f
        f = f * s + c[n]
    return f, df, d2f


def coefficients_many(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`coefficients` for rotation vectors theta (N, 3): c0, c1, c2, each (N, 3)."""
    theta = np.asarray(theta, dtype=float).reshape(-1, 3)
    s = np.einsum("pk,pk->p", theta, theta)
    series = [_series_many(s, shift) for shift in (0, 1, 2)]
    c = [np.stack([v[i] for v in series], axis=1) for i in range(3)]
    big = s >= 1.0
    if big.any():
        sb = s[big]
        t = np.sqrt(sb)
        f = _closed_forms(sb, t, np.cos(t), np.sin(t))
        for k in range(3):
            c[k][big] = np.stack(f[3 * k:3 * k + 3], axis=1)
    return c[0], c[1], c[2]


def skew_many(v: np.ndarray) -> np.ndarray:
    """[v_p]× for vectors v (N, 3): (N, 3, 3)."""
    v = np.asarray(v, dtype=float).reshape(-1, 3)
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -v[:, 2], v[:, 1]
    S[:, 1, 0], S[:, 1, 2] = v[:, 2], -v[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -v[:, 1], v[:, 0]
    return S


def expm_many(theta: np.ndarray) -> np.ndarray:
    """exp([θ_p]×) for rotation vectors theta (N, 3): (N, 3, 3)."""
    theta = np.asarray(theta, dtype=float).reshape(-1, 3)
    c0, _, _ = coefficients_many(theta)
    return (c0[:, 0, None, None] * _EYE + c0[:, 1, None, None] * skew_many(theta)
            + c0[:, 2, None, None] * theta[:, :, None] * theta[:, None, :])


def jacobian_basis_many(theta: np.ndarray) -> np.ndarray:
    """`jacobian_basis` for rotation vectors theta (N, 3): (N, 3, 3, 3), [p, d, c, k]."""
    theta = np.asarray(theta, dtype=float).reshape(-1, 3)
    c0, c1, _ = coefficients_many(theta)
    be, ga = c0[:, 1, None, None, None], c0[:, 2, None, None, None]
    outer = theta[:, :, None] * theta[:, None, :]
    v = (c1[:, 0, None, None] * _EYE + c1[:, 1, None, None] * skew_many(theta).transpose(0, 2, 1)
         + c1[:, 2, None, None] * outer)
    J = 2.0 * v[:, :, :, None] * theta[:, None, None, :] - be * _SKEW_E[None]
    J = J + ga * (theta[:, None, :, None] * _EYE[None, :, None, :]
                  + theta[:, :, None, None] * _EYE[None, None])
    return J


def jacobian_many(theta: np.ndarray, a: np.ndarray) -> np.ndarray:
    """∂(exp([θ_p]×) a_p)/∂θ_p for one vector a_p per rotation: (N, 3, 3), [p, c, k].

    Args:
        theta: rotation vectors θ_p (N, 3).
        a: one vector a_p per rotation (N, 3).
    """
    return np.einsum("pd,pdck->pck", np.asarray(a, dtype=float).reshape(-1, 3),
                     jacobian_basis_many(theta))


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


def jacobian_basis(theta: np.ndarray) -> np.ndarray:
    """Return ∂(exp([θ]×) e_d)/∂θ for the unit vectors e_d: (3, 3, 3), [d, c, k].

    exp([θ]×) a is linear in a, so ∂(exp([θ]×) a)_c/∂θ_k = Σ_d a_d · result[d, c, k]. From
    Rodrigues' formula with s-coefficients: ∂_k(α a + β θ×a + γ (θ·a) θ) =
    2θ_k(α' a + β' θ×a + γ' (θ·a) θ) + β e_k×a + γ (a_k θ + (θ·a) e_k).
    """
    theta = np.asarray(theta, dtype=float)
    (al, be, ga), (al1, be1, ga1), _ = coefficients(theta)
    # row d of v: α' e_d + β' θ × e_d + γ' θ_d θ  (θ × e_d is column d of [θ]×)
    v = al1 * _EYE + be1 * skew(theta).T + ga1 * np.outer(theta, theta)
    J = 2.0 * v[:, :, None] * theta[None, None, :] - be * _SKEW_E
    J += ga * (theta[None, :, None] * _EYE[:, None, :] + theta[:, None, None] * _EYE[None])
    return J


def jacobian(theta: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Return ∂(exp([θ]×) a_i)/∂θ for many vectors a at once.

    Args:
        theta: rotation vector (3,).
        a: vectors (n, 3).

    Returns:
        (n, 3, 3) array J with J[i, c, k] = ∂(exp([θ]×) a_i)_c / ∂θ_k.
    """
    a = np.atleast_2d(np.asarray(a, dtype=float))
    return (a @ jacobian_basis(theta).reshape(3, 9)).reshape(len(a), 3, 3)


def first_contraction(theta: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Return g_k = Σ_i f_i · ∂(exp([θ]×) a_i)/∂θ_k given only M = Σ_i a_i ⊗ f_i.

    The map a ↦ ∂(exp([θ]×) a)/∂θ_k is linear, so g_k = Σ_cd M[d, c] ∂_k(exp a)_c|_{a=e_d}.

    Args:
        theta: rotation vector θ (3,).
        M: the moment Σ_i a_i ⊗ f_i (3, 3) of the vectors a_i and the forces f_i on them.

    Returns:
        g (3,).
    """
    J = jacobian(theta, np.eye(3))  # J[d, c, k] for a = e_d
    return np.einsum("dc,dck->k", M, J)


def second_contraction(theta: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Return G_kl = Σ_i f_i · ∂²(exp([θ]×) a_i)/∂θ_k∂θ_l given only M = Σ_i a_i ⊗ f_i.

    This is the geometric stiffness of a rotating rigid body whose surface nodes feel the
    forces f_i (docs/theory.md, "The reduced system"). Differentiating Rodrigues' formula twice
    (coefficients as functions of s = |θ|², primes are d/ds) and contracting with M gives, with
    C_j = ε_jdc M_dc, S₁ = α' tr M + β' θ·C + γ' θᵀMθ, S₂ = α'' tr M + β'' θ·C + γ'' θᵀMθ
    and u = β' C + γ' (M + Mᵀ)θ,

        G = 2 S₁ I + 4 S₂ θθᵀ + 2 (θuᵀ + uθᵀ) + γ (M + Mᵀ).

    At θ = 0 it reduces to ½(M + Mᵀ) − tr(M) I.

    Args:
        theta: rotation vector θ (3,).
        M: the moment Σ_i a_i ⊗ f_i (3, 3) of the vectors a_i and the forces f_i on them.

    Returns:
        G (3, 3).
    """
    theta = np.asarray(theta, dtype=float)
    M = np.asarray(M, dtype=float)
    (_, _, ga), (al1, be1, ga1), (al2, be2, ga2) = coefficients(theta)
    C = np.array([M[1, 2] - M[2, 1], M[2, 0] - M[0, 2], M[0, 1] - M[1, 0]])
    tr, tC, tMt = np.trace(M), theta @ C, theta @ M @ theta
    S1 = al1 * tr + be1 * tC + ga1 * tMt
    S2 = al2 * tr + be2 * tC + ga2 * tMt
    u = be1 * C + ga1 * (M + M.T) @ theta
    return (2.0 * S1 * np.eye(3) + 4.0 * S2 * np.outer(theta, theta)
            + 2.0 * (np.outer(theta, u) + np.outer(u, theta)) + ga * (M + M.T))
