"""The matrix energies (paper Eq. 1 corrected; log): small-strain limit, stress-free reference."""

from mpi4py import MPI

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc

import numpy as np
import pytest

from ferrofem import elasticity, formulations


def _forms(nu, degree=1, formulation="displacement", energy="paper"):
    mesh = dolfinx.mesh.create_unit_cube(MPI.COMM_WORLD, 2, 2, 2)
    V = dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", degree))
    return formulations.make_forms(V, E=1.0, nu=nu, formulation=formulation, energy=energy)


@pytest.mark.parametrize("degree, formulation", [(1, "displacement"), (2, "mixed")])
@pytest.mark.parametrize("energy", ["paper", "log"])
@pytest.mark.parametrize("nu", [0.3, 0.495])
def test_small_strain_limit_is_linear_elasticity(nu, energy, degree, formulation):
    """ψ(I + εH) / ε² → λ/2 (tr e)² + μ e:e with e = sym H; the remainder falls as O(ε).

    For a homogeneous deformation the mixed formulation's cell mean of J − 1 is J − 1 itself,
    so it has the same energy as the displacement formulation.
    """
    f = _forms(nu, degree, formulation, energy)
    mu, lam = 1 / (2 * (1 + nu)), nu / ((1 + nu) * (1 - 2 * nu))
    H = np.random.default_rng(1).normal(size=(3, 3))
    e = 0.5 * (H + H.T)
    lin = lam / 2 * np.trace(e) ** 2 + mu * np.sum(e * e)
    errs = []
    for eps in (1e-2, 5e-3, 2.5e-3):
        f.u.interpolate(lambda x, eps=eps: eps * H @ x)
        psi = f.assemble_energy() / f.volume
        errs.append(abs(psi / eps**2 - lin) / lin)
    # first-order convergence of the remainder (cubic terms of ψ): ratio 2 per halving
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(rates > 0.9), (errs, rates)
    assert errs[-1] < 0.05, errs


@pytest.mark.parametrize("formulation", ["displacement", "mixed"])
@pytest.mark.parametrize("energy", ["paper", "log"])
def test_reference_state_is_stress_free(energy, formulation):
    """The residual vanishes identically at u = 0 (the corrected first bracket of Eq. 1)."""
    f = _forms(0.495, 2, formulation, energy)
    b = dolfinx.fem.petsc.create_vector(f.residual)
    f.assemble_residual(b)
    assert b.norm() < 1e-14


@pytest.mark.parametrize("formulation", ["displacement", "mixed"])
def test_log_energy_is_infinite_at_vanishing_volume(formulation):
    """With u = (s − 1) x, ψ_log = 3μ/2 (s² − 1) − 3μ ln s + 9λ/2 ln² s → ∞ as s → 0⁺.

    Once s ≤ 0 it is +∞ (not a number a line search could accept), where the paper's energy is
    finite.
    """
    nu = 0.45
    mu, lam = 1 / (2 * (1 + nu)), nu / ((1 + nu) * (1 - 2 * nu))
    f = _forms(nu, 2, formulation, "log")
    paper = _forms(nu, 2, formulation, "paper")
    vals = []
    for s in (0.5, 0.1, 1e-2, 1e-4):
        f.u.interpolate(lambda x, s=s: (s - 1) * x)
        exact = 1.5 * mu * (s**2 - 1) - 3 * mu * np.log(s) + 4.5 * lam * np.log(s) ** 2
        vals.append(f.assemble_energy() / f.volume)
        assert vals[-1] == pytest.approx(exact, rel=1e-10)
    assert np.all(np.diff(vals) > 0)
    for s in (0.0, -0.5):
        f.u.interpolate(lambda x, s=s: (s - 1) * x)
        paper.u.interpolate(lambda x, s=s: (s - 1) * x)
        assert f.assemble_energy() == np.inf
        assert np.isfinite(paper.assemble_energy())


def test_first_piola_matches_derivative_of_psi():
    """The closed-form P = ∂ψ/∂F agrees with a finite difference of ψ at a finite strain."""
    import ufl

    mesh = dolfinx.mesh.create_unit_cube(MPI.COMM_WORLD, 1, 1, 1)
    Fm = np.eye(3) + 0.3 * np.random.default_rng(2).normal(size=(3, 3))
    mu, lam = 0.35, 12.0

    def psi_num(Fn):
        Fc = ufl.as_matrix(Fn.tolist())
        val = dolfinx.fem.assemble_scalar(dolfinx.fem.form(
            elasticity.psi(Fc, mu, lam) * ufl.dx(domain=mesh)))
        return mesh.comm.allreduce(val, op=MPI.SUM)

    P = np.zeros((3, 3))
    Pc = ufl.as_matrix(Fm.tolist())
    for i in range(3):
        for j in range(3):
            P[i, j] = mesh.comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(
                elasticity.first_piola(Pc, mu, lam)[i, j] * ufl.dx(domain=mesh))), op=MPI.SUM)
    h = 1e-6
    Pfd = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            E = np.zeros((3, 3))
            E[i, j] = h
            Pfd[i, j] = (psi_num(Fm + E) - psi_num(Fm - E)) / (2 * h)
    assert np.allclose(P, Pfd, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("degree", [1, 2])
def test_inverted_cells_are_found_and_located(degree):
    """A fold u = −2x on x < 0.25 turns F into diag(−1, 1, 1) there: exactly those cells are found.

    Cells with all vertices at x ≤ 0.25 are inverted (det F = −1); the fold u = −2 min(x,
    0.25)·e_x is continuous, so the others keep det F = +1 (cells straddling x = 0.25 do not
    exist on this 4×4×4 grid). P2 samples the same values.
    """
    mesh = dolfinx.mesh.create_unit_cube(MPI.COMM_WORLD, 4, 4, 4)
    V = dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", degree))
    u = dolfinx.fem.Function(V)
    u.interpolate(lambda x: np.vstack([-2 * np.minimum(x[0], 0.25), 0 * x[1], 0 * x[2]]))
    d = elasticity.DetF(u)
    n, where = d.inverted()
    assert n == 6 * 4 * 4  # one slab of 16 cubes, 6 tetrahedra each
    assert where.shape == (5, 3) and np.all(where[:, 0] < 0.25)
    assert d.min() == pytest.approx(-1.0, abs=1e-12)
    u.x.array[:] = 0.0
    assert d.inverted()[0] == 0 and d.min() == pytest.approx(1.0, abs=1e-14)
