"""Order parameters of the particle configuration (Cremer, Löwen & Menzel 2016, Sec. IV).

Nematic tensor of unit vectors n̂_i (paper Eq. 4; de Gennes & Prost 1995):

    Q = (1/N) Σ_i (3/2 n̂_i⊗n̂_i − 1/2 I),    S = largest eigenvalue of Q,

S = 1 for perfect alignment, S → 0 without orientational order; n̂ and −n̂ count alike.
Projected two-dimensional tensor (paper Eq. 5), with n∥ = n̂·x̂ along the stretching axis and
n⊥ = |n̂ − n∥ x̂| in the plane perpendicular to it:

    Q̃ = (1/N) Σ_i [[2n∥² − 1, 2n∥n⊥], [2n∥n⊥, 2n⊥² − 1]],    S̃ = largest eigenvalue of Q̃,

so all perpendicular directions count as one. S_m, S̃_m use the moment directions (for unmag,
the particle axes R_p x̂ that carry the moment in the cov systems), S_r, S̃_r the unit vectors
from each particle to its nearest neighbour.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.atleast_2d(np.asarray(v, dtype=float))
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    if np.any(norm == 0):
        raise ValueError("order parameter of a zero vector")
    return v / norm


def nematic_tensor(n: np.ndarray) -> np.ndarray:
    """Return Q = (1/N) Σ (3/2 n̂⊗n̂ − 1/2 I) of the directions n (N, 3)."""
    u = _unit(n)
    return 1.5 * np.einsum("pi,pj->ij", u, u) / len(u) - 0.5 * np.eye(3)


def nematic_order(n: np.ndarray) -> float:
    """Return S, the largest eigenvalue of `nematic_tensor` (paper Eq. 4)."""
    return float(np.linalg.eigvalsh(nematic_tensor(n))[-1])


def projected_tensor(n: np.ndarray, axis=(1.0, 0.0, 0.0)) -> np.ndarray:
    """Return the 2-D tensor Q̃ of paper Eq. 5 for directions n (N, 3) and the stretching axis.

    Args:
        n: the directions (N, 3), any length but zero.
        axis: the stretching axis (normalised here).

    Raises:
        ValueError: a direction or the axis is a zero vector.
    """
    u = _unit(n)
    a = _unit(axis)[0]
    par = u @ a
    perp = np.linalg.norm(u - par[:, None] * a[None, :], axis=1)
    return np.array([[np.mean(2 * par**2 - 1), np.mean(2 * par * perp)],
                     [np.mean(2 * par * perp), np.mean(2 * perp**2 - 1)]])


def projected_order(n: np.ndarray, axis=(1.0, 0.0, 0.0)) -> float:
    """Return S̃, the largest eigenvalue of `projected_tensor` (paper Eq. 5).

    Args:
        n: the directions (N, 3), any length but zero.
        axis: the stretching axis (normalised here).
    """
    return float(np.linalg.eigvalsh(projected_tensor(n, axis))[-1])


def axis_preference(n: np.ndarray, axis=(1.0, 0.0, 0.0)) -> float:
    """Return Q̃_∥∥ = ⟨2n∥² − 1⟩, the axis component of `projected_tensor` (paper Eq. 5).

    Q̃ is traceless, so S̃ (its largest eigenvalue) is never negative and is the same for
    directions all along the axis and all perpendicular to it; Q̃_∥∥ tells them apart:
    +1 all along the axis, −1 all perpendicular, > 0 where the axis is preferred.
    """
    return float(projected_tensor(n, axis)[0, 0])


def nearest_neighbour_vectors(x: np.ndarray) -> np.ndarray:
    """Return, for every particle, the unit vector to its nearest neighbour (N, 3)."""
    x = np.asarray(x, dtype=float)
    if len(x) < 2:
        raise ValueError("nearest neighbours need at least two particles")
    _, idx = cKDTree(x).query(x, k=2)
    return _unit(x[idx[:, 1]] - x)


def order_parameters(x: np.ndarray, m: np.ndarray) -> dict[str, float]:
    """Return S_m, S_r, S_m_tilde, S_r_tilde for positions x (N, 3) and moment directions m.

    The projected parameters take x as the stretching axis.

    Args:
        x: the particle positions (N, 3), in R (at least two particles).
        m: the moments or moment directions (N, 3), any length but zero.
    """
    r = nearest_neighbour_vectors(x)
    return {"S_m": nematic_order(m), "S_r": nematic_order(r),
            "S_m_tilde": projected_order(m), "S_r_tilde": projected_order(r)}
