"""The matrix energies in UFL: the paper's Eq. (1) and an inversion-safe variant.

``energy = "paper"`` (default): Hartmann & Neff (2003), as used by Cremer, Löwen & Menzel
(2016), Eq. (1) with the typo in the first bracket corrected (docs/theory.md, "Matrix
energy") so that the reference state is stress free:

    ψ(F) = μ/2 (tr FᵀF − 3) − μ (J − 1) + (λ + μ)/2 (J − 1)²,     J = det F,

with μ = E/(2(1+ν)) and λ = Eν/((1+ν)(1−2ν)). ψ stays finite at J → 0, so inverted cells are
possible; `min_det_F` measures them.

``energy = "log"``: the compressible neo-Hookean energy with a logarithmic volume term
(e.g. Bonet & Wood, *Nonlinear continuum mechanics for finite element analysis*, Eq. 6.28),

    ψ(F) = μ/2 (tr FᵀF − 3) − μ ln J + λ/2 (ln J)²,

infinite as J → 0⁺ and undefined (treated as +∞) for J ≤ 0, so no state with an inverted
cell can be a minimum. Both energies equal the linear elastic energy with Lamé constants λ, μ
to second order in the displacement gradient (tested).

Each energy is split as ψ = ψ₀(F) + U(J − 1), with U(δ) the term carrying λ (the only
coefficient that grows without bound as ν → ½) and ψ₀ of order μ: the displacement
formulation integrates ψ₀ + U pointwise, the mixed one (`ferrofem.formulations`) evaluates U
at the cell mean of J − 1.

The residual and the Jacobian are derived by UFL (`ufl.derivative`), never by hand.
"""

from __future__ import annotations

from mpi4py import MPI

import dolfinx
import dolfinx.fem
import ufl

import numpy as np

ENERGIES = ("paper", "log")

#: Below this |δ| = |J − 1| the logarithms are evaluated by their Taylor series (to δ⁵ and
#: δ⁶): ln(1 + δ) from the rounded 1 + δ carries an absolute error of 1e-16, which at small
#: strain is a relative error 1e-16/δ of an energy of order δ² (an energy line search stalls
#: on it). The series' truncation error at the switch is below 3e-16 relative.
_SERIES_BELOW = 1e-3


def _kinematics(F):
    """Return (H, j₂, δ) with H = F − I, δ = J − 1 = tr H + j₂ evaluated without cancellation.

    (Near J = 0 it is J = det F that is accurate, not 1 + δ: the logarithms take det F there.)
    """
    d = F.ufl_shape[0]
    H = F - ufl.Identity(d)
    trH = ufl.tr(H)
    j2 = 0.5 * (trH**2 - ufl.tr(H * H)) + ufl.det(H)
    return H, j2, trH + j2


def log1p(delta, J=None):
    """ln(1 + δ) in UFL, accurate for small δ (`_SERIES_BELOW`) and, given J = 1 + δ, near 0."""
    series = delta - delta**2 / 2 + delta**3 / 3 - delta**4 / 4 + delta**5 / 5
    return ufl.conditional(ufl.lt(abs(delta), _SERIES_BELOW), series,
                           ufl.ln(1 + delta if J is None else J))


def _delta_minus_log1p(delta, J):
    """δ − ln J ≥ 0 (J = 1 + δ) in UFL, accurate for small δ (`_SERIES_BELOW`)."""
    series = delta**2 / 2 - delta**3 / 3 + delta**4 / 4 - delta**5 / 5 + delta**6 / 6
    return ufl.conditional(ufl.lt(abs(delta), _SERIES_BELOW), series, delta - ufl.ln(J))


def split_energy(F, mu, energy: str = "paper"):
    """Return (ψ₀(F), δ) with ψ = ψ₀ + U(δ), δ = J − 1, and U = `volume_energy`.

    paper: ψ₀ = μ/2 H:H − μ j₂ + μ/2 δ²,      U = λ/2 δ²;
    log:   ψ₀ = μ/2 H:H − μ j₂ + μ (δ − ln(1+δ)),  U = λ/2 ln²(1+δ);
    with H = F − I and j₂ = ½[(tr H)² − tr H²] + det H, so that tr FᵀF − 3 = 2 tr H + H:H
    and J − 1 = tr H + j₂ exactly: the linear terms cancel symbolically.

    Args:
        F: the deformation gradient (UFL).
        mu: the shear modulus μ, in E (ψ₀ does not depend on λ).
        energy: "paper" or "log".
    """
    H, j2, delta = _kinematics(F)
    if energy == "paper":
        return mu / 2 * ufl.inner(H, H) - mu * j2 + mu / 2 * delta**2, delta
    if energy == "log":
        J = ufl.det(F)
        return mu / 2 * ufl.inner(H, H) - mu * j2 + mu * _delta_minus_log1p(delta, J), delta
    raise ValueError(f"unknown matrix energy {energy!r} (known: {', '.join(ENERGIES)})")


def volume_energy(delta, lam, energy: str = "paper", J=None):
    """U(δ) of `split_energy` in UFL: λ/2 δ² (paper) or λ/2 ln²(1 + δ) (log; J = 1 + δ)."""
    if energy == "paper":
        return lam / 2 * delta**2
    return lam / 2 * log1p(delta, J) ** 2


def volume_energy_np(delta: np.ndarray, lam: float, energy: str = "paper",
                     J: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """U, U′ and U″ of `volume_energy` at the values δ (numpy); non-finite where J ≤ 0 (log).

    For "log", J (the same values as 1 + δ, computed directly) is used where |δ| is not small.
    """
    delta = np.asarray(delta, dtype=float)
    if energy == "paper":
        return lam / 2 * delta**2, lam * delta, np.full_like(delta, lam)
    J = 1.0 + delta if J is None else np.asarray(J, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        ell = np.where(np.abs(delta) < _SERIES_BELOW, np.log1p(delta),
                       np.where(J > 0, np.log(np.maximum(J, 0.0)), np.nan))
        return lam / 2 * ell**2, lam * ell / J, lam * (1.0 - ell) / J**2


def psi_energy(F, mu, lam, energy: str = "paper"):
    """Return ψ(F) of the named energy (`split_energy` recombined)."""
    psi0, delta = split_energy(F, mu, energy)
    return psi0 + volume_energy(delta, lam, energy, ufl.det(F))


def psi(F: ufl.core.expr.Expr, mu, lam) -> ufl.core.expr.Expr:
    """Return the stored energy density ψ(F) of the paper's Eq. (1) (corrected).

    Evaluated in terms of H = F − I without cancellation: with
    tr FᵀF − 3 = 2 tr H + H:H and J − 1 = tr H + j₂, j₂ = ½[(tr H)² − tr H²] + det H
    (exact), the linear terms of μ/2(tr FᵀF − 3) and −μ(J − 1) cancel symbolically and

        ψ = μ/2 H:H − μ j₂ + (λ + μ)/2 (tr H + j₂)².

    Written naively, ψ ~ |H|² is the difference of O(|H|) terms, so at small strains the
    energy carries round-off of relative size 1e-16/|H| and an energy line search stalls.

    Args:
        F: the deformation gradient.
        mu: the shear modulus μ, in E.
        lam: the Lamé constant λ, in E.

    Returns:
        ψ, in E (energy per reference volume R³).
    """
    d = F.ufl_shape[0]
    H = F - ufl.Identity(d)
    trH = ufl.tr(H)
    j2 = 0.5 * (trH**2 - ufl.tr(H * H)) + ufl.det(H)
    return mu / 2 * ufl.inner(H, H) - mu * j2 + (lam + mu) / 2 * (trH + j2) ** 2


def first_piola(F: ufl.core.expr.Expr, mu, lam) -> ufl.core.expr.Expr:
    """Return P = ∂ψ/∂F = μ F − μ J F⁻ᵀ + (λ+μ)(J−1) J F⁻ᵀ.

    Args:
        F: the deformation gradient.
        mu: the shear modulus μ, in E.
        lam: the Lamé constant λ, in E.
    """
    J = ufl.det(F)
    FinvT = ufl.inv(F).T
    return mu * F - mu * J * FinvT + (lam + mu) * (J - 1) * J * FinvT


def quadrature_degree(degree: int, geometry_degree: int = 1) -> int:
    """Quadrature degree for the energy with displacement degree `degree`.

    P1 on affine cells: ∇u is constant per cell and ψ is exact with one point (degree 1).
    P2: the integrand is polynomial of degree 4 in ∇u (the (J − 1)² term), so UFL's estimate
    (6 and more) over-integrates; degree 4 changes the energy in the 6th digit only, at 40 %
    less residual time than 6, and the analytic single-sphere tests pass with it. On curved
    (order-2) cells the integrand is rational anyway; degree 2 (P1) and 4 (P2) are used.

    Args:
        degree: the polynomial degree of the displacement.
        geometry_degree: the degree of the mesh geometry (1: affine cells, 2: curved).
    """
    if degree == 1:
        return 1 if geometry_degree == 1 else 2
    return 4


class DetF:
    """det F of a displacement field per cell, sampled at the DG(p−1) interpolation points.

    For P1 on affine cells det F is constant per cell and this is exact; for P2 it samples the
    vertices and midpoint proxies. The expression is compiled once and re-evaluated on demand.
    """

    def __init__(self, u: dolfinx.fem.Function):
        self.mesh = u.function_space.mesh
        F = ufl.Identity(3) + ufl.grad(u)
        deg = max(u.function_space.ufl_element().degree() - 1, 0)
        self.W = dolfinx.fem.FunctionSpace(self.mesh, ("DG", deg))
        self.expr = dolfinx.fem.Expression(ufl.det(F), self.W.element.interpolation_points())
        self.J = dolfinx.fem.Function(self.W)

    def cell_min(self) -> np.ndarray:
        """Return the smallest sampled det F of every owned cell (local array)."""
        self.J.interpolate(self.expr)
        n_cells = self.mesh.topology.index_map(self.mesh.topology.dim).size_local
        dofs = self.W.dofmap.list.array.reshape(-1, self.W.dofmap.dof_layout.num_dofs)
        return self.J.x.array[dofs[:n_cells]].min(axis=1)

    def min(self) -> float:
        """Return the smallest det F over the matrix (global)."""
        cm = self.cell_min()
        return self.mesh.comm.allreduce(float(cm.min()) if cm.size else np.inf, op=MPI.MIN)

    def inverted(self, limit: float = 0.0, show: int = 5) -> tuple[int, np.ndarray]:
        """Return the number of cells with det F ≤ limit (or non-finite) and where they are.

        Args:
            limit: cells whose smallest sampled det F is at most this count as inverted.
            show: the most midpoints returned.

        Returns:
            The global count and the reference midpoints of up to `show` of them (every rank).
        """
        cm = self.cell_min()
        bad = np.flatnonzero(~(cm > limit))
        mid = np.zeros((0, 3))
        if bad.size:
            mid = dolfinx.mesh.compute_midpoints(self.mesh, self.mesh.topology.dim,
                                                 bad[:show].astype(np.int32))
        comm = self.mesh.comm
        count = comm.allreduce(int(bad.size), op=MPI.SUM)
        mids = np.vstack(comm.allgather(mid))[:show]
        return count, mids


def min_det_F(u: dolfinx.fem.Function) -> float:
    """Return the smallest det F over the matrix (global); see `DetF`."""
    return DetF(u).min()
