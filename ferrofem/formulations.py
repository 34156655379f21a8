"""Discretisations of the matrix energy Π_e(u): displacement and mixed (mean dilatation).

Both give the model (`ferrofem.model.DisplacementModel`) the same four operations on the
displacement u alone: `assemble_energy`, `assemble_residual`, `assemble_jacobian` and the
forms its PETSc objects are created from. The nonlinear solvers, the stability check and
the continuation therefore see a symmetric displacement-only system in either case.

``formulation = "displacement"``: Π_e = ∫ ψ(F) dX with Lagrange elements of degree 1 or 2.
Near ν = ½ the volume term λ/2 (J − 1)² forces J ≈ 1 at every quadrature point, which
Lagrange elements cannot satisfy without stiffening: they lock (docs/accuracy.md).

``formulation = "mixed"``: P2 displacement with a piecewise constant (P0) pressure, the
pressure eliminated cell by cell. With ψ = ψ₀(F) + U(J − 1) (`elasticity.split_energy`) the
perturbed Lagrangian p (J − 1) − p²/(2U″) with a P0 pressure, condensed, evaluates U at the
cell mean δ̄_e = (1/|e|) ∫_e (J − 1) dX of each cell e (the mean-dilatation method of
Nagtegaal, Parks & Rice, Comput. Methods Appl. Mech. Eng. 4, 153 (1974), and Simo, Taylor &
Pister, CMAME 51, 177 (1985)):

    Π_e(u) = ∫ ψ₀(F) dX + Σ_e |e| U(δ̄_e).

Its derivatives, with g_e = ∂δ̄_e|e|/∂u = ∫_e ∂J/∂u dX (the rows of the matrix G):

    r = ∫ ∂ψ₀/∂F : ∇v dX + Σ_e U′(δ̄_e) g_e,
    K = ∂r₀/∂u + Σ_e U′(δ̄_e) ∫_e ∂²J/∂u² dX + Gᵀ diag(U″(δ̄_e)/|e|) G.

The first two terms are UFL forms with the cell pressure p̄ = U′(δ̄) as a DG0 coefficient; the
last is the condensed pressure block, formed by PETSc as Gᵀ (D G). P2–P0 satisfies the
discrete inf–sup condition (Boffi, Brezzi & Fortin, *Mixed Finite Element Methods and
Applications*, Springer 2013, Sec. 8.4 in 2D; the 3D case is checked here against the exact
rigid-sphere solutions at ν = 0.4999: tests/test_mixed.py), so the displacement converges
uniformly in ν; the condensed stiffness grows like λ, which the direct solver absorbs.

At ν = ½ exactly (λ = ∞; `incompressible`) the cells' volumes are constraints, δ̄_e = 0, with
the cell pressures p_e as their Lagrange multipliers. The forms then evaluate the augmented
Lagrangian (Hestenes, J. Optim. Theory Appl. 4, 303 (1969); Powell 1969; for incompressible
elasticity Glowinski & Le Tallec, *Augmented Lagrangian and Operator-Splitting Methods in
Nonlinear Mechanics*, SIAM 1989, Ch. 4)

    Π_e(u; p) = ∫ ψ₀(F) dX + Σ_e |e| (p_e δ̄_e + κ/2 δ̄_e²),       κ = `AL_PENALTY` μ,

a displacement-only, symmetric functional at fixed p, minimised by the same solvers. The
nonlinear solve (`ferrofem.nonlinear`) then updates p_e ← p_e + κ δ̄_e (Uzawa's iteration)
and minimises again until max |δ̄_e| ≤ ``solver.volume_tol``, the updates accelerated
by Anderson mixing (`ferrofem.nonlinear`). At a constrained minimum the
Hessian of the augmented functional is positive definite for κ large enough (Finsler's
lemma: K₀ is positive on the constraints' tangent space, κ GᵀG on its complement), so the
stability check counts its inertia as for ν < ½.
"""

from __future__ import annotations

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import ufl

import numpy as np

from . import elasticity

FORMULATIONS = ("displacement", "mixed")

#: κ/μ of the augmented Lagrangian at ν = ½. Each multiplier update contracts max |δ̄| by
#: about κ-fold; a larger κ contracts faster but raises the residual's round-off floor with
#: the condensed stiffness: on the rigid sphere in its shell (tests/test_mixed.py) κ = 1e3 μ
#: took 4 updates (×0.05 each) and 3.9 s, κ = 1e4 μ 2 updates and 18 s, the solves stalling
#: at round-off (benchmarks/RESULTS.md, "Incompressible: ν = 0.5")
AL_PENALTY = 1.0e3


class DisplacementForms:
    """Π_e = ∫ψ dX, integrated pointwise (Lagrange elements of any degree).

    Args:
        V: the displacement function space.
        E: Young's modulus of the matrix (1 in the paper's units).
        nu: Poisson's ratio of the matrix.
        energy: "paper" (Eq. 1) or "log" (`ferrofem.elasticity`).
        qdegree: the quadrature degree; None: `elasticity.quadrature_degree`.
        jit_params: options for the form compiler (dolfinx ``jit_params``).
    """

    formulation = "displacement"

    def __init__(self, V: dolfinx.fem.FunctionSpace, E: float, nu: float, energy: str = "paper",
                 qdegree: int | None = None, jit_params: dict | None = None):
        mesh = V.mesh
        self.comm = mesh.comm
        self.energy_kind = energy
        self.u = dolfinx.fem.Function(V, name="displacement")
        self.v = ufl.TestFunction(V)
        self.du = ufl.TrialFunction(V)
        self.mu = dolfinx.fem.Constant(mesh, PETSc.ScalarType(E / (2 * (1 + nu))))
        #: ν = ½: the cell volumes are constraints (mixed form only; `MeanDilatationForms`)
        self.incompressible = nu >= 0.5
        self.lam_value = np.inf if self.incompressible else E * nu / ((1 + nu) * (1 - 2 * nu))
        self.lam = dolfinx.fem.Constant(mesh, PETSc.ScalarType(self.lam_value))
        deg = V.ufl_element().degree()
        q = qdegree if qdegree is not None else elasticity.quadrature_degree(
            deg, mesh.geometry.cmap.degree)
        self.dx = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": q})
        self.F = ufl.Identity(3) + ufl.grad(self.u)
        self._kw = {"jit_params": jit_params or {}}
        if self.incompressible and self.formulation != "mixed":
            raise ValueError("ν = 0.5 needs the mixed formulation (mesh.formulation = \"mixed\")")
        self.volume = self.comm.allreduce(
            dolfinx.fem.assemble_scalar(dolfinx.fem.form(1.0 * ufl.dx(domain=mesh))), op=MPI.SUM)
        self._build()

    def _build(self) -> None:
        if self.energy_kind == "paper":  # the long-standing expression (bit-identical runs)
            psi = elasticity.psi(self.F, self.mu, self.lam)
        else:
            psi = elasticity.psi_energy(self.F, self.mu, self.lam, self.energy_kind)
        Pi = psi * self.dx
        R = ufl.derivative(Pi, self.u, self.v)
        self.energy = self._form(Pi)
        self.residual = self._form(R)
        self.jacobian = self._form(ufl.derivative(R, self.u, self.du))

    def _form(self, expr) -> dolfinx.fem.Form:
        return dolfinx.fem.form(expr, **self._kw)

    # ------------------------------------------------------------------ assembly
    def assemble_energy(self) -> float:
        """Return the global elastic energy Π_e (+∞ where it is undefined, J ≤ 0 for "log")."""
        e = self.comm.allreduce(dolfinx.fem.assemble_scalar(self.energy), op=MPI.SUM)
        return e if np.isfinite(e) else np.inf

    def assemble_residual(self, b: PETSc.Vec) -> None:
        """Assemble r_e = ∂Π_e/∂u into the full-space vector b (ghosts summed)."""
        with b.localForm() as bl:
            bl.set(0.0)
        dolfinx.fem.petsc.assemble_vector(b, self.residual)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def prepare_jacobian(self) -> None:
        """Set the Jacobian form's coefficients from the current u (nothing here)."""

    def add_condensed(self, K: PETSc.Mat) -> None:
        """Add what the UFL Jacobian form leaves out (nothing here) to the assembled K."""

    # ------------------------------------------------------------------ multipliers (ν = ½)
    def multipliers(self) -> np.ndarray | None:
        """A copy of the cell pressures p_e (owned cells), or None without constraints."""
        return None

    def set_multipliers(self, p: np.ndarray | None) -> None:
        """Set the cell pressures from `multipliers` (None: nothing to set)."""

    def volume_violation(self) -> float:
        """max_e |δ̄_e| over all ranks at the current u (0 without constraints)."""
        return 0.0

    def multiplier_step(self) -> np.ndarray | None:
        """Uzawa's step κ δ̄_e at the current u (owned cells), or None without constraints."""
        return None

    def multiplier_weights(self) -> np.ndarray | None:
        """The cell pressures' weights in inner products (the owned cells' volumes), or None."""
        return None

    def destroy(self) -> None:
        """Destroy the PETSc objects (collective)."""


class MeanDilatationForms(DisplacementForms):
    """Π_e = ∫ψ₀ dX + Σ_e |e| U(δ̄_e): P2 displacement, P0 pressure condensed (module docstring).

    Args: as `DisplacementForms`. The state u must be set before each assembly; δ̄ and the cell
    pressure are recomputed from it by every `assemble_*` call.
    """

    formulation = "mixed"

    def _build(self) -> None:
        mesh = self.u.function_space.mesh
        self.Q = dolfinx.fem.FunctionSpace(mesh, ("DG", 0))
        self.pbar = dolfinx.fem.Function(self.Q, name="pressure")  # U′(δ̄) per cell
        q = ufl.TestFunction(self.Q)
        psi0, delta = elasticity.split_energy(self.F, self.mu, self.energy_kind)
        self.energy = self._form(psi0 * self.dx)
        R = ufl.derivative(psi0 * self.dx, self.u, self.v) \
            + self.pbar * ufl.derivative(delta, self.u, self.v) * self.dx
        self.residual = self._form(R)
        self.jacobian = self._form(ufl.derivative(R, self.u, self.du))
        self._delta_form = self._form(delta * q * self.dx)
        # the cell mean of J itself, accurate where J is small (the log energy's barrier)
        self._J_form = (self._form(ufl.det(self.F) * q * self.dx)
                        if self.energy_kind == "log" else None)
        self._G_form = self._form(ufl.derivative(delta * q * self.dx, self.u, self.du))
        n_cells = self.Q.dofmap.index_map.size_local
        vol = dolfinx.fem.petsc.assemble_vector(self._form(q * ufl.dx(domain=mesh)))
        self.cell_volume = vol.getArray(readonly=True)[:n_cells].copy()
        vol.destroy()
        self._dmean = dolfinx.fem.petsc.create_vector(self._delta_form)
        self.G = dolfinx.fem.petsc.create_matrix(self._G_form)
        self._DG = self._Kvol = None
        self._dvec = self.G.createVecLeft()
        self.kappa = AL_PENALTY * float(self.mu.value)
        self.p_mult = np.zeros(n_cells) if self.incompressible else None

    def _cell_mean(self, form) -> np.ndarray:
        b = self._dmean
        with b.localForm() as bl:
            bl.set(0.0)
        dolfinx.fem.petsc.assemble_vector(b, form)
        return b.getArray(readonly=True)[:self.cell_volume.size] / self.cell_volume

    def mean_dilatation(self) -> np.ndarray:
        """Return δ̄_e = (1/|e|) ∫_e (J − 1) dX of the owned cells at the current u."""
        return self._cell_mean(self._delta_form)

    def _volume_terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """U, U′, U″ at the cells' δ̄ (owned cells); sets the pressure coefficient p̄ = U′."""
        Jbar = self._cell_mean(self._J_form) if self._J_form is not None else None
        delta = self.mean_dilatation()
        if self.incompressible:  # the augmented Lagrangian p δ̄ + κ/2 δ̄²
            p, k = self.p_mult, self.kappa
            U, dU, d2U = p * delta + k / 2 * delta**2, p + k * delta, np.full_like(delta, k)
            if Jbar is not None:  # the log energy: no cell of non-positive volume
                U = np.where(Jbar > 0, U, np.nan)
        else:
            U, dU, d2U = elasticity.volume_energy_np(delta, self.lam_value, self.energy_kind,
                                                     Jbar)
        n = self.cell_volume.size
        self.pbar.x.array[:n] = dU
        self.pbar.x.scatter_forward()
        return U, dU, d2U

    def assemble_energy(self) -> float:
        """Return Π_e = ∫ψ₀ dX + Σ_e |e| U(δ̄_e) (+∞ where undefined)."""
        U, _, _ = self._volume_terms()
        local = dolfinx.fem.assemble_scalar(self.energy) + float(self.cell_volume @ U)
        e = self.comm.allreduce(local, op=MPI.SUM)
        return e if np.isfinite(e) else np.inf

    def assemble_residual(self, b: PETSc.Vec) -> None:
        """Assemble r_e with the cell pressures of the current u into b."""
        self._volume_terms()
        super().assemble_residual(b)

    def prepare_jacobian(self) -> None:
        """Set p̄ and U″ from the current u before the Jacobian form is assembled."""
        _, _, d2U = self._volume_terms()
        self._d2U = d2U

    def add_condensed(self, K: PETSc.Mat) -> None:
        """Add the condensed pressure block Gᵀ diag(U″(δ̄_e)/|e|) G to the assembled K (AIJ).

        Needs `prepare_jacobian` at the same state (the model calls it before assembling the
        Jacobian form).
        """
        self.G.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(self.G, self._G_form)
        self.G.assemble()
        self._dvec.getArray()[:] = self._d2U / self.cell_volume
        if self._DG is None:
            self._DG = self.G.duplicate(copy=True)
        else:
            self.G.copy(self._DG, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        self._DG.diagonalScale(L=self._dvec)
        if self._Kvol is None:
            self._Kvol = self.G.transposeMatMult(self._DG)
        else:
            self.G.transposeMatMult(self._DG, result=self._Kvol)
        K.axpy(1.0, self._Kvol, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)

    def multipliers(self) -> np.ndarray | None:
        """A copy of the cell pressures p_e (owned cells), or None below ν = ½."""
        return None if self.p_mult is None else self.p_mult.copy()

    def set_multipliers(self, p: np.ndarray | None) -> None:
        """Set the cell pressures (owned cells) from `multipliers`."""
        if self.p_mult is not None and p is not None:
            if p.shape != self.p_mult.shape:
                raise ValueError(f"{p.size} cell pressures for {self.p_mult.size} owned cells")
            self.p_mult[:] = p

    def volume_violation(self) -> float:
        """max_e |δ̄_e| over all ranks at the current u (0 below ν = ½)."""
        if self.p_mult is None:
            return 0.0
        d = self.mean_dilatation()
        local = float(np.max(np.abs(d))) if d.size else 0.0
        return self.comm.allreduce(local, op=MPI.MAX)

    def multiplier_step(self) -> np.ndarray | None:
        """Uzawa's step κ δ̄_e at the current u (owned cells; module docstring)."""
        return None if self.p_mult is None else self.kappa * self.mean_dilatation()

    def multiplier_weights(self) -> np.ndarray | None:
        """The owned cells' volumes (the pressures' weights), or None below ν = ½."""
        return None if self.p_mult is None else self.cell_volume

    def destroy(self) -> None:
        """Destroy the PETSc objects (collective)."""
        for obj in (self.G, self._DG, self._Kvol, self._dvec, self._dmean):
            if obj is not None:
                obj.destroy()
        self._DG = self._Kvol = None


def make_forms(V: dolfinx.fem.FunctionSpace, E: float, nu: float,
               formulation: str = "displacement", energy: str = "paper",
               qdegree: int | None = None, jit_params: dict | None = None) -> DisplacementForms:
    """Build the discretised matrix energy on the displacement space V.

    Args:
        V: the displacement function space (degree 2 for ``formulation = "mixed"``).
        E: Young's modulus of the matrix.
        nu: Poisson's ratio of the matrix.
        formulation: "displacement" or "mixed" (module docstring).
        energy: "paper" or "log" (`ferrofem.elasticity`).
        qdegree: the quadrature degree; None: `elasticity.quadrature_degree`.
        jit_params: options for the form compiler.
    """
    if formulation == "displacement":
        return DisplacementForms(V, E, nu, energy, qdegree, jit_params)
    if formulation == "mixed":
        if V.ufl_element().degree() != 2:
            raise ValueError("the mixed formulation needs P2 displacements (mesh.degree = 2)")
        return MeanDilatationForms(V, E, nu, energy, qdegree, jit_params)
    raise ValueError(f"unknown formulation {formulation!r} (known: {', '.join(FORMULATIONS)})")
