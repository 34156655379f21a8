"""The matrix: the nearly incompressible neo-Hookean energy of the paper's Eq. (1) in UFL.

Hartmann & Neff (2003), as used by Cremer, Löwen & Menzel (2016), Eq. (1) with the typo in the
first bracket corrected (docs/theory.md, "Matrix energy") so that the reference state is
stress free:

    ψ(F) = μ/2 (tr FᵀF − 3) − μ (J − 1) + (λ + μ)/2 (J − 1)²,     J = det F,

with μ = E/(2(1+ν)) and λ = Eν/((1+ν)(1−2ν)). To second order in the displacement gradient
ψ equals the linear elastic energy with Lamé constants λ and μ (tested). ψ stays finite at
J → 0, so inverted cells are possible; `min_det_F` measures them.

The residual and the Jacobian are derived by UFL (`ufl.derivative`), never by hand.
"""

from __future__ import annotations

from dataclasses import dataclass

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import ufl

import numpy as np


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


@dataclass
class ElasticForms:
    """Compiled forms of the matrix energy for one displacement function."""

    u: dolfinx.fem.Function
    mu: dolfinx.fem.Constant
    lam: dolfinx.fem.Constant
    energy: dolfinx.fem.Form
    residual: dolfinx.fem.Form
    jacobian: dolfinx.fem.Form
    volume: float

    def assemble_energy(self) -> float:
        """Return the global elastic energy Π_e = ∫ψ dX (reduced over ranks)."""
        comm = self.u.function_space.mesh.comm
        return comm.allreduce(dolfinx.fem.assemble_scalar(self.energy), op=MPI.SUM)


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


def make_forms(V: dolfinx.fem.FunctionSpace, E: float, nu: float, qdegree: int | None = None,
               jit_params: dict | None = None) -> ElasticForms:
    """Build energy, residual and Jacobian forms of Π_e on the displacement space V.

    Args:
        V: the displacement function space.
        E: Young's modulus of the matrix (1 in the paper's units).
        nu: Poisson's ratio of the matrix.
        qdegree: the quadrature degree; None: `quadrature_degree` of V's degree and the
            mesh geometry's.
        jit_params: options for the form compiler (dolfinx ``jit_params``).
    """
    mesh = V.mesh
    u = dolfinx.fem.Function(V, name="displacement")
    v = ufl.TestFunction(V)
    du = ufl.TrialFunction(V)
    mu = dolfinx.fem.Constant(mesh, PETSc.ScalarType(E / (2 * (1 + nu))))
    lam = dolfinx.fem.Constant(mesh, PETSc.ScalarType(E * nu / ((1 + nu) * (1 - 2 * nu))))
    deg = V.ufl_element().degree()
    q = qdegree if qdegree is not None else quadrature_degree(deg, mesh.geometry.cmap.degree)
    dx = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": q})
    F = ufl.Identity(3) + ufl.grad(u)
    Pi = psi(F, mu, lam) * dx
    R = ufl.derivative(Pi, u, v)
    K = ufl.derivative(R, u, du)
    kw = {"jit_params": jit_params or {}}
    vol = mesh.comm.allreduce(
        dolfinx.fem.assemble_scalar(dolfinx.fem.form(1.0 * ufl.dx(domain=mesh))), op=MPI.SUM)
    return ElasticForms(u=u, mu=mu, lam=lam, energy=dolfinx.fem.form(Pi, **kw),
                        residual=dolfinx.fem.form(R, **kw), jacobian=dolfinx.fem.form(K, **kw),
                        volume=vol)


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
