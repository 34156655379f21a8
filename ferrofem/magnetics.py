"""Magnetic interactions of the particles: dipole pairs, Zeeman energy and WCA steric repulsion.

Units of docs/theory.md, "Units" (μ0/4π = 1, lengths in R). Following Cremer, Löwen &
Menzel (2016), Eqs. (2)–(3), the magnetic energy of N point dipoles m_i at positions x_i in a
field B is

    E = Σ_{i<j} [m_i·m_j − 3(m_i·r̂)(m_j·r̂)] / r³ − Σ_i m_i·B,     r = x_i − x_j, r = |r|,

and overlap of the spheres is prevented by the Weeks–Chandler–Andersen potential
(Weeks, Chandler & Andersen, J. Chem. Phys. 54, 5237 (1971))

    φ(r) = 4ε[(σ/r)¹² − (σ/r)⁶ + ¼]  for r ≤ 2^{1/6}σ,  else 0,    σ = 2R, ε = m²/32.

With ε = m²/32 the WCA force at contact r = σ = 2, −φ'(2) = 12ε/2 = 3m²/8, equals the
head-to-tail dipole attraction 6m²/2⁴ exactly.

All derivatives are analytic and vectorised over pairs. Writing a = m_i·r, b = m_j·r,
c = m_i·m_j, the pair energy U = c r⁻³ − 3ab r⁻⁵ has

    ∂U/∂r      = −3c r⁻⁵ r − 3(b m_i + a m_j) r⁻⁵ + 15ab r⁻⁷ r,
    ∂²U/∂r∂r   = −3c (I r⁻⁵ − 5 r⊗r r⁻⁷) − 3(m_i⊗m_j + m_j⊗m_i) r⁻⁵
                 + 15[(b m_i + a m_j)⊗r + r⊗(b m_i + a m_j) + ab I] r⁻⁷ − 105ab r⊗r r⁻⁹,
    ∂U/∂m_i    = m_j r⁻³ − 3b r r⁻⁵,
    ∂²U/∂m_i∂r = −3(m_j⊗r + r⊗m_j + b I) r⁻⁵ + 15b r⊗r r⁻⁷   (symmetric),
    ∂²U/∂m_i∂m_j = I r⁻³ − 3 r⊗r r⁻⁵,

and ∂/∂x_i = ∂/∂r, ∂/∂x_j = −∂/∂r. The WCA pair term has ∂φ/∂r = φ' r̂ and
∂²φ/∂r∂r = φ'' r̂⊗r̂ + (φ'/r)(I − r̂⊗r̂).

Particle-level energies (`CovMagnetics`, `FreeMoments`) chain these with the exponential map of
`ferrofem.rotations`: for m_p = m exp([θ_p]×) a_p,

    ∂E/∂θ_p = m J_pᵀ g_m,p,
    ∂²E/∂θ_p∂θ_q = m² J_pᵀ H_mm,pq J_q + δ_pq m G(θ_p, a_p ⊗ g_m,p),

with J_p = `rotations.jacobian(θ_p, a_p)` and G = `rotations.second_contraction`.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from . import rotations

WCA_CUTOFF_FACTOR = 2.0 ** (1.0 / 6.0)


def _pairs_all(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Return index arrays (i, j) of all pairs i < j."""
    i, j = np.triu_indices(n, k=1)
    return i, j


def _accumulate(n: int, idx: np.ndarray, vals: np.ndarray) -> np.ndarray:
    """Σ over entries e with idx[e] = p of vals[e], for p < n: (n,) + vals.shape[1:].

    np.bincount per component: an order of magnitude faster than np.add.at here.
    """
    flat = vals.reshape(len(vals), int(np.prod(vals.shape[1:])))
    out = np.empty((n, flat.shape[1]))
    for c in range(flat.shape[1]):
        out[:, c] = np.bincount(idx, weights=flat[:, c], minlength=n)
    return out.reshape((n,) + vals.shape[1:])


def _scatter_pair_blocks(n: int, i: np.ndarray, j: np.ndarray, Hii: np.ndarray,
                         Hij: np.ndarray, Hji: np.ndarray, Hjj: np.ndarray) -> np.ndarray:
    """Assemble per-pair 3×3 blocks into a dense (3n, 3n) matrix.

    Args:
        n: number of particles.
        i: first pair indices (P,); each unordered pair occurs at most once, i ≠ j.
        j: second pair indices (P,).
        Hii: blocks (P, 3, 3) added at (i, i).
        Hij: blocks set at (i, j).
        Hji: blocks set at (j, i).
        Hjj: blocks added at (j, j).

    Returns:
        Dense matrix (3n, 3n) with block (p, q) at rows 3p:3p+3, columns 3q:3q+3.
    """
    H = np.zeros((n, n, 3, 3))
    # off-diagonal blocks: each (i, j) once, so plain fancy-index assignment adds them
    H[i, j] = Hij
    H[j, i] = Hji
    diag = np.arange(n)
    H[diag, diag] = _accumulate(n, i, Hii) + _accumulate(n, j, Hjj)
    return H.transpose(0, 2, 1, 3).reshape(3 * n, 3 * n)


def _blocks_to_dense(H: np.ndarray) -> np.ndarray:
    """Reshape block array (n, n, a, b) to a dense (n a, n b) matrix."""
    n, m, a, b = H.shape
    return H.transpose(0, 2, 1, 3).reshape(n * a, m * b)


def _dense_to_blocks(H: np.ndarray, a: int, b: int) -> np.ndarray:
    """Reshape a dense (n a, m b) matrix to blocks (n, m, a, b)."""
    n, m = H.shape[0] // a, H.shape[1] // b
    return H.reshape(n, a, m, b).transpose(0, 2, 1, 3)


def dipole_energy(x: np.ndarray, m: np.ndarray, B=None) -> float:
    """Return the dipole–dipole plus Zeeman energy (Cremer et al. 2016, Eqs. 2–3).

    Args:
        x: positions (N, 3).
        m: moments (N, 3).
        B: external field (3,) or None (no Zeeman term).

    Returns:
        Σ_{i<j} [m_i·m_j − 3(m_i·r̂)(m_j·r̂)]/r³ − Σ_i m_i·B.
    """
    x = np.asarray(x, dtype=float)
    m = np.asarray(m, dtype=float)
    i, j = _pairs_all(len(x))
    r = x[i] - x[j]
    r2 = np.einsum("pk,pk->p", r, r)
    inv_r3 = r2 ** -1.5
    a = np.einsum("pk,pk->p", m[i], r)
    b = np.einsum("pk,pk->p", m[j], r)
    c = np.einsum("pk,pk->p", m[i], m[j])
    E = float(np.sum(c * inv_r3 - 3.0 * a * b * inv_r3 / r2))
    if B is not None:
        E -= float(np.sum(m @ np.asarray(B, dtype=float)))
    return E


def dipole_derivatives(x: np.ndarray, m: np.ndarray, B=None, hessian: bool = True):
    """Return the exact gradient and Hessian of `dipole_energy` with respect to x and m.

    Args:
        x: positions (N, 3).
        m: moments (N, 3).
        B: external field (3,) or None.
        hessian: False skips the Hessians (returned as None): a residual needs the gradient
            only, and the dense (3N, 3N) blocks cost most of the time.

    Returns:
        gx (N, 3), gm (N, 3), Hxx (3N, 3N), Hxm (3N, 3N), Hmm (3N, 3N), where
        Hxm[3p + k, 3q + c] = ∂²E/∂x_{p,k}∂m_{q,c}; particle p occupies rows 3p:3p+3.
    """
    x = np.asarray(x, dtype=float)
    m = np.asarray(m, dtype=float)
    n = len(x)
    i, j = _pairs_all(n)
    r = x[i] - x[j]
    mi, mj = m[i], m[j]
    r2 = np.einsum("pk,pk->p", r, r)
    r3 = r2 ** -1.5  # r⁻³
    r5 = r3 / r2  # r⁻⁵
    r7 = r5 / r2
    r9 = r7 / r2
    a = np.einsum("pk,pk->p", mi, r)
    b = np.einsum("pk,pk->p", mj, r)
    c = np.einsum("pk,pk->p", mi, mj)
    s = b[:, None] * mi + a[:, None] * mj  # b m_i + a m_j

    # gradients
    gr = (-3.0 * c * r5 + 15.0 * a * b * r7)[:, None] * r - 3.0 * r5[:, None] * s
    gx = _accumulate(n, i, gr) - _accumulate(n, j, gr)
    gmi = r3[:, None] * mj - 3.0 * (b * r5)[:, None] * r
    gmj = r3[:, None] * mi - 3.0 * (a * r5)[:, None] * r
    gm = _accumulate(n, i, gmi) + _accumulate(n, j, gmj)
    if B is not None:
        gm -= np.asarray(B, dtype=float)[None, :]
    if not hessian:
        return gx, gm, None, None, None

    # Hessians
    eye = np.eye(3)[None, :, :]
    rr = r[:, :, None] * r[:, None, :]
    Hrr = (
        -3.0 * c[:, None, None] * (r5[:, None, None] * eye - 5.0 * r7[:, None, None] * rr)
        - 3.0 * r5[:, None, None] * (mi[:, :, None] * mj[:, None, :]
                                     + mj[:, :, None] * mi[:, None, :])
        + 15.0 * r7[:, None, None] * (s[:, :, None] * r[:, None, :] + r[:, :, None] * s[:, None, :]
                                      + (a * b)[:, None, None] * eye)
        - 105.0 * (a * b * r9)[:, None, None] * rr
    )
    Hxx = _scatter_pair_blocks(n, i, j, Hrr, -Hrr, -Hrr, Hrr)

    def _mixed(mo, bo):
        # ∂²U/∂m_self∂r with the partner moment mo and bo = mo·r (symmetric 3×3)
        return (-3.0 * r5[:, None, None] * (mo[:, :, None] * r[:, None, :]
                                            + r[:, :, None] * mo[:, None, :]
                                            + bo[:, None, None] * eye)
                + 15.0 * (bo * r7)[:, None, None] * rr)

    Di = _mixed(mj, b)  # ∂²U/∂m_i∂r
    Dj = _mixed(mi, a)  # ∂²U/∂m_j∂r
    # rows x, columns m; D is symmetric so Dᵀ = D
    Hxm = _scatter_pair_blocks(n, i, j, Di, Dj, -Di, -Dj)

    Mij = r3[:, None, None] * eye - 3.0 * r5[:, None, None] * rr
    zero = np.zeros_like(Mij)
    Hmm = _scatter_pair_blocks(n, i, j, zero, Mij, Mij, zero)
    return gx, gm, Hxx, Hxm, Hmm


def _wca_pairs(x: np.ndarray, sigma: float):
    """Return pairs (i, j), separation vectors r = x_i − x_j and distances inside the cutoff."""
    rc = WCA_CUTOFF_FACTOR * sigma
    pairs = cKDTree(x).query_pairs(r=rc, output_type="ndarray")
    if len(pairs) == 0:
        empty = np.zeros(0, dtype=int)
        return empty, empty, np.zeros((0, 3)), np.zeros(0)
    i, j = pairs[:, 0], pairs[:, 1]
    r = x[i] - x[j]
    d = np.sqrt(np.einsum("pk,pk->p", r, r))
    keep = d <= rc
    return i[keep], j[keep], r[keep], d[keep]


def wca_energy(x: np.ndarray, eps: float, sigma: float = 2.0) -> float:
    """Return the WCA energy Σ_{pairs, r ≤ 2^{1/6}σ} 4ε[(σ/r)¹² − (σ/r)⁶ + ¼] (WCA 1971).

    Args:
        x: positions (N, 3).
        eps: energy scale ε (ε = m²/32 in ferrofem).
        sigma: diameter σ (2R).
    """
    x = np.asarray(x, dtype=float)
    _, _, _, d = _wca_pairs(x, sigma)
    s6 = (sigma / d) ** 6
    return float(np.sum(4.0 * eps * (s6 * s6 - s6 + 0.25)))


def wca_derivatives(x: np.ndarray, eps: float, sigma: float = 2.0, hessian: bool = True):
    """Return the gradient (N, 3) and Hessian (3N, 3N) of `wca_energy` with respect to x.

    Args:
        x: positions (N, 3).
        eps: energy scale ε (ε = m²/32 in ferrofem).
        sigma: diameter σ (2R).
        hessian: whether the Hessian is computed; if False it is None.
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    i, j, r, d = _wca_pairs(x, sigma)
    s6 = (sigma / d) ** 6
    d1 = 4.0 * eps * (-12.0 * s6 * s6 + 6.0 * s6) / d  # φ'(r)
    d2 = 4.0 * eps * (156.0 * s6 * s6 - 42.0 * s6) / (d * d)  # φ''(r)
    u = r / d[:, None]
    gr = d1[:, None] * u
    gx = _accumulate(n, i, gr) - _accumulate(n, j, gr)
    if not hessian:
        return gx, None
    uu = u[:, :, None] * u[:, None, :]
    Hrr = d2[:, None, None] * uu + (d1 / d)[:, None, None] * (np.eye(3)[None] - uu)
    Hxx = _scatter_pair_blocks(n, i, j, Hrr, -Hrr, -Hrr, Hrr)
    return gx, Hxx


class _RotatingMoments:
    """Shared machinery: positions x_p = X_p + U_p, moments m_p = m exp([θ_p]×) a_p.

    Subclasses map their unknown vector q to (U, θ) and the (U, θ) derivatives back to q.
    """

    def __init__(self, centers, a_dirs, moment: float, field=(0.0, 0.0, 0.0), wca: bool = True):
        self.centers = np.array(centers, dtype=float)
        self.a = np.array(a_dirs, dtype=float)
        self.moment = float(moment)
        self.moment_full = self.moment
        self.field = np.asarray(field, dtype=float)
        self.wca = bool(wca)
        self.eps = self.moment**2 / 32.0
        self.sigma = 2.0
        self.n = len(self.centers)
        self.n_extra = 0  # unknowns beyond the 6N particle ones (moment directions)

    def set_moment_scale(self, scale: float) -> None:
        """Scale every moment to scale·m (continuation in the moment; ε = (scale·m)²/32)."""
        self.moment = float(scale) * self.moment_full
        self.eps = self.moment**2 / 32.0

    def set_field(self, field) -> None:
        """Change the external field B (load continuation in the field)."""
        self.field = np.asarray(field, dtype=float).reshape(3)

    def _state(self, U, theta):
        x = self.centers + U
        m = self.moment * np.einsum("pij,pj->pi", rotations.expm_many(theta), self.a)
        return x, m

    def _energy_ut(self, U, theta) -> float:
        x, m = self._state(U, theta)
        E = dipole_energy(x, m, self.field)
        if self.wca:
            E += wca_energy(x, self.eps, self.sigma)
        return E

    def moments(self, q) -> np.ndarray:
        """Return the moments m_p (N, 3) at state q."""
        return self._state(*self._split(q))[1]

    def energy(self, q) -> float:
        """Return the dipole + Zeeman (+ WCA) energy at state q."""
        return self._energy_ut(*self._split(q))

    def energy_parts(self, q) -> dict[str, float]:
        """Return the dipole–dipole, Zeeman and WCA energies at state q separately."""
        x, m = self._state(*self._split(q))
        zeeman = -float(np.sum(m @ self.field))
        return {"dipole": dipole_energy(x, m, None), "zeeman": zeeman,
                "wca": wca_energy(x, self.eps, self.sigma) if self.wca else 0.0}

    def _derivs_ut(self, U, theta, hessian: bool):
        """Return the (U, θ) gradient blocks and optionally Hessian blocks (N, N, 3, 3)."""
        x, m = self._state(U, theta)
        gx, gm, Hxx, Hxm, Hmm = dipole_derivatives(x, m, self.field, hessian)
        if self.wca:
            gw, Hw = wca_derivatives(x, self.eps, self.sigma, hessian)
            gx = gx + gw
            if hessian:
                Hxx = Hxx + Hw
        J = self.moment * rotations.jacobian_many(theta, self.a)  # (N, 3, 3)
        gt = np.einsum("pck,pc->pk", J, gm)
        if not hessian:
            return gx, gt, None, None, None
        Huu = _dense_to_blocks(Hxx, 3, 3)
        # block products as batched matmul (np.einsum here took most of the Hessian's time)
        Jt = J.transpose(0, 2, 1)
        Hut = _dense_to_blocks(Hxm, 3, 3) @ J[None]  # [p, q] = Hxm[p, q] J_q
        Htt = Jt[:, None] @ _dense_to_blocks(Hmm, 3, 3) @ J[None]  # J_pᵀ Hmm[p, q] J_q
        for p in range(self.n):
            Htt[p, p] += rotations.second_contraction(
                theta[p], self.moment * np.outer(self.a[p], gm[p]))
        return gx, gt, Huu, Hut, Htt


class CovMagnetics(_RotatingMoments):
    """Moments fixed to the particle frames (the paper's 'cov' coupling).

    docs/theory.md, "Magnetics".

    m_p = m R_p m̂0_p with R_p = exp([θ_p]×) R_ref,p. The unknown vector q ∈ R^{6N} holds
    q[6p:6p+3] = U_p (translation) and q[6p+3:6p+6] = θ_p (rotation increment).

    Args:
        centers: reference particle centres X_p (N, 3).
        m0_dirs: unit moment directions in the particle reference frame (N, 3).
        moment: moment magnitude m.
        field: external field B (3,).
        R_ref: reference rotations (N, 3, 3); identity if None.
        wca: include the WCA repulsion with ε = m²/32, σ = 2.
    """

    def __init__(self, centers, m0_dirs, moment: float, field=(0.0, 0.0, 0.0), R_ref=None,
                 wca: bool = True):
        m0 = np.array(m0_dirs, dtype=float)
        m0 = m0 / np.linalg.norm(m0, axis=1, keepdims=True)
        if R_ref is None:
            a = m0
        else:
            a = np.einsum("pcd,pd->pc", np.asarray(R_ref, dtype=float), m0)
        super().__init__(centers, a, moment, field, wca)

    def _split(self, q):
        q = np.asarray(q, dtype=float).reshape(self.n, 6)
        return q[:, :3], q[:, 3:]

    def gradient(self, q) -> np.ndarray:
        """Return ∂E/∂q (6N,)."""
        gx, gt, _, _, _ = self._derivs_ut(*self._split(q), hessian=False)
        return np.hstack([gx, gt]).ravel()

    def hessian(self, q) -> np.ndarray:
        """Return the symmetric Hessian ∂²E/∂q∂q (6N, 6N)."""
        _, _, Huu, Hut, Htt = self._derivs_ut(*self._split(q), hessian=True)
        H = np.zeros((self.n, self.n, 6, 6))
        H[:, :, :3, :3] = Huu
        H[:, :, :3, 3:] = Hut
        H[:, :, 3:, :3] = Hut.transpose(1, 0, 3, 2)
        H[:, :, 3:, 3:] = Htt
        H = _blocks_to_dense(H)
        return 0.5 * (H + H.T)


def tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return orthonormal e1, e2 (each (N, 3)) perpendicular to the unit vectors n (N, 3)."""
    n = np.atleast_2d(np.asarray(n, dtype=float))
    # helper axis: the coordinate axis least aligned with n
    k = np.argmin(np.abs(n), axis=1)
    helper = np.eye(3)[k]
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    return e1, e2


class FreeMoments(_RotatingMoments):
    """Moments free to rotate relative to their particles (the paper's 'free' coupling).

    The moment directions are extra unknowns: n_p = exp([s_{p,1} e1_p + s_{p,2} e2_p]×) n_ref,p,
    with e1_p, e2_p an orthonormal basis ⟂ n_ref,p (exponential-map update,
    docs/theory.md, "Magnetics");
    `rebase` folds s into n_ref after each converged solve so that |s| stays small. Particle
    rotations do not enter the magnetic energy. The unknown vector is q_aug ∈ R^{6N+2N}: the 6N
    particle unknowns (U_p, θ_p) followed by s ∈ R^{2N}. The chain rule uses φ_p = E_p s_p with
    E_p = [e1_p e2_p] (3×2): ∂E/∂s = E_pᵀ ∂E/∂φ and ∂²E/∂s∂s = E_pᵀ (∂²E/∂φ∂φ) E_q.

    Args:
        centers: reference particle centres X_p (N, 3).
        n_ref: reference moment directions (N, 3), normalised here.
        moment: moment magnitude m.
        field: external field B (3,).
        wca: include the WCA repulsion with ε = m²/32, σ = 2.
    """

    def __init__(self, centers, n_ref, moment: float, field=(0.0, 0.0, 0.0), wca: bool = True):
        super().__init__(centers, np.zeros((len(centers), 3)), moment, field, wca)
        self.n_extra = 2 * self.n
        self.set_reference(n_ref)

    def set_reference(self, n_ref) -> None:
        """Set the reference directions n_ref (N, 3) and their tangent bases."""
        n_ref = np.array(n_ref, dtype=float).reshape(self.n, 3)
        self.a = n_ref / np.linalg.norm(n_ref, axis=1, keepdims=True)
        e1, e2 = tangent_basis(self.a)
        self.E = np.stack([e1, e2], axis=2)  # (N, 3, 2)

    def reference(self) -> np.ndarray:
        """Return the reference directions (the term's own state besides q_aug)."""
        return self.a.copy()

    def rebase(self, q) -> None:
        """Make the current directions (at q_aug) the reference: afterwards s = 0 means them."""
        _, phi = self._split(q)  # directions without the moment size (m may be 0)
        self.set_reference(np.einsum("pij,pj->pi", rotations.expm_many(phi), self.a))

    def _split(self, q):
        q = np.asarray(q, dtype=float)
        U = q[:6 * self.n].reshape(self.n, 6)[:, :3]
        s = q[6 * self.n:].reshape(self.n, 2)
        return U, np.einsum("pkj,pj->pk", self.E, s)

    def gradient(self, q) -> np.ndarray:
        """Return ∂E/∂q_aug (8N,); the rotation entries are zero."""
        gx, gt, _, _, _ = self._derivs_ut(*self._split(q), hessian=False)
        g = np.zeros((self.n, 6))
        g[:, :3] = gx
        gs = np.einsum("pkj,pk->pj", self.E, gt)
        return np.concatenate([g.ravel(), gs.ravel()])

    def hessian(self, q) -> np.ndarray:
        """Return the symmetric Hessian ∂²E/∂q_aug² (8N, 8N)."""
        n = self.n
        _, _, Huu, Hut, Htt = self._derivs_ut(*self._split(q), hessian=True)
        Hus = Hut @ self.E[None]  # [p, q] = Hut[p, q] E_q
        Hss = self.E.transpose(0, 2, 1)[:, None] @ Htt @ self.E[None]
        Hqq = np.zeros((n, n, 6, 6))
        Hqq[:, :, :3, :3] = Huu
        Hqs = np.zeros((n, n, 6, 2))
        Hqs[:, :, :3, :] = Hus
        H = np.zeros((8 * n, 8 * n))
        H[:6 * n, :6 * n] = _blocks_to_dense(Hqq)
        H[:6 * n, 6 * n:] = _blocks_to_dense(Hqs)
        H[6 * n:, :6 * n] = H[:6 * n, 6 * n:].T
        H[6 * n:, 6 * n:] = _blocks_to_dense(Hss)
        return 0.5 * (H + H.T)


def search_directions(x, moment: float, field=None, starts: int = 8, seed: int = 1,
                      wca: bool = False) -> tuple[np.ndarray, list[float]]:
    """Return low-energy moment directions at fixed positions x, and the energies of all starts.

    Each start (the all-+x orientation, then `starts` uniformly random ones from a PCG64
    generator seeded with `seed`) is minimised over the directions alone with L-BFGS in the
    scale-free parametrisation n = v/|v| (∂E/∂v = (I − n⊗n) ∂E/∂n / |v|); the lowest-energy
    result is returned. Positions do not change, so WCA is irrelevant and off by default.

    Args:
        x: the fixed positions (N, 3), in R.
        moment: the moment magnitude m, in m0.
        field: external field (3,) in B0, or None (no Zeeman term).
        starts: the number of random starts after the all-+x one.
        seed: seed of the random starts.
        wca: unused: at fixed positions the WCA energy does not depend on the directions.

    Returns:
        (directions, energies): the unit moment directions (N, 3) of the lowest energy, and
        the dipole and Zeeman energy reached from each start, in E R³.
    """
    from scipy.optimize import minimize

    x = np.asarray(x, dtype=float)
    n = len(x)
    rng = np.random.Generator(np.random.PCG64(seed))
    inits = [np.tile([1.0, 0.0, 0.0], (n, 1))]
    for _ in range(starts):
        v = rng.normal(size=(n, 3))
        inits.append(v / np.linalg.norm(v, axis=1, keepdims=True))

    def fun(vflat):
        v = vflat.reshape(n, 3)
        norm = np.linalg.norm(v, axis=1, keepdims=True)
        nn = v / norm
        m = moment * nn
        E = dipole_energy(x, m, field)
        _, gm, _, _, _ = dipole_derivatives(x, m, field, hessian=False)
        gn = moment * gm
        gv = (gn - np.sum(gn * nn, axis=1, keepdims=True) * nn) / norm
        return E, gv.ravel()

    best, best_E, energies = None, np.inf, []
    for v0 in inits:
        res = minimize(fun, v0.ravel(), jac=True, method="L-BFGS-B",
                       options={"maxiter": 5000, "gtol": 1e-10, "ftol": 1e-15})
        v = res.x.reshape(n, 3)
        nn = v / np.linalg.norm(v, axis=1, keepdims=True)
        E = float(res.fun)
        energies.append(E)
        if best is None or E < best_E - 1e-12 * abs(best_E):
            best, best_E = nn, E
    return best, energies
