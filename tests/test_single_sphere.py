"""A rigid sphere translated or rotated inside a rigid concentric spherical shell.

References (docs/theory.md, "Analytic references"): in an infinite matrix
F∞ = 24πμa(1−ν)U/(5−6ν) and T∞ = 8πμa³θ; a rigid outer shell of radius b (k = a/b) stiffens
these by the exact factors `shell.translation_factor(k, ν)` and 1/(1 − k³). Comparing with
the shell solution removes the container correction exactly, so no box-size extrapolation
is needed.

Tolerance budget (1 %), measured on these meshes:
- linearity: U = θ = 1e-3; F(U) and T(θ) are odd in the load, so the nonlinear terms are
  O(U²) = 1e-6 relative;
- quadrature: degree 4 vs 6 for P2 changes F by < 0.1 %;
- geometry: order-2 (curved) tets, so the sphere's area and volume are right to < 0.1 %
  (straight tets would make the torque ∝ a³ about 2 % low at size 0.3);
- discretisation: P2 at ν = 0.3, size 0.3: +0.4 % (F), +0.75 % (T); P2 at ν = 0.495,
  size 0.15: +0.8 % (F), +0.6 % (T) (near-incompressible P2 converges slowly); P1 at ν = 0.3
  is +3.5 % / +5 % at size 0.15 and +1.7 % / +2.4 % at size 0.1 (O(h²)): a Richardson
  extrapolation of the two (order 2) leaves +0.25 % / +0.3 %.
Forces and torques are the consistent reactions (the reduced residual on the particle's
surface nodes), measured as far more accurate than ∫σn ds (docs/theory.md, "Analytic
references").
"""

from mpi4py import MPI

import numpy as np
import pytest
from shell import shell_mesh, shell_scene, stokes_like_force, translation_factor

from ferrofem.ferrogel import Ferrogel

B = B_SHELL = 4.0  # shell radius: k = 0.25
U = THETA = 1e-3


def reactions(nu, degree, size, far):
    sc = shell_scene(B, nu, degree, size, far, 2, displacement=[U, 0, 0], rotation=[0, 0, THETA])
    fg = Ferrogel(sc, MPI.COMM_WORLD, mesh=shell_mesh(sc))
    fg.relax()
    F, T = fg.particle_reactions()
    mu = sc.matrix.mu
    k = 1 / B
    ratio_F = F[0, 0] / (stokes_like_force(nu, U, mu) * translation_factor(k, nu))
    ratio_T = T[0, 2] / (8 * np.pi * mu * THETA / (1 - k**3))
    # the loads are pure: no spurious components
    assert abs(F[0, 1]) + abs(F[0, 2]) < 1e-2 * abs(F[0, 0])
    fg.destroy()
    return ratio_F, ratio_T


def test_translation_and_rotation_p2_nu03():
    rF, rT = reactions(0.3, 2, 0.3, 1.0)
    assert rF == pytest.approx(1.0, abs=0.01)
    assert rT == pytest.approx(1.0, abs=0.01)


def test_translation_and_rotation_p2_nu0495():
    rF, rT = reactions(0.495, 2, 0.15, 0.8)
    assert rF == pytest.approx(1.0, abs=0.01)
    assert rT == pytest.approx(1.0, abs=0.01)


def test_translation_and_rotation_p1_nu03_richardson():
    """P1 at ν = 0.3: two mesh sizes (ratio 1.5) extrapolated with order 2."""
    coarse = np.array(reactions(0.3, 1, 0.15, 0.5))
    fine = np.array(reactions(0.3, 1, 0.1, 0.35))
    # the error must fall by ≈ 1.5² (asymptotic regime), otherwise extrapolation is void
    order = np.log(np.abs(coarse - 1) / np.abs(fine - 1)) / np.log(1.5)
    assert np.all((order > 1.5) & (order < 2.5)), (coarse, fine, order)
    extrap = (2.25 * fine - coarse) / 1.25
    assert extrap == pytest.approx([1.0, 1.0], abs=0.01), (coarse, fine, order)


@pytest.mark.parametrize("apply_field", [
    "ramp", pytest.param("fire", marks=pytest.mark.slow)])  # FIRE: 250 s here
def test_cov_particle_turned_by_a_field(apply_field):
    """A cov particle turned by a field: the matrix torque balances the magnetic one.

    With m ∥ x and B ∥ y the particle turns about z until 8πμa³θ/(1 − k³) = m B cos θ
    (paper Sec. IV.C, single particle; 1/(1 − k³) is the exact rigid-shell correction of the
    rotation stiffness). P2, ν = 0.3: the torque discretisation error is 0.75 % (see above),
    so 2 % holds with margin. The minimum is unique, so the field ramped by continuation
    and switched on at once and relaxed by FIRE (the paper's way) must both reach it.
    """
    from ferrofem.scene import scene_from_dict

    nu, m, B = 0.3, 1.0, 0.3
    sc = scene_from_dict({
        "matrix": {"size": [2 * B_SHELL] * 3, "poisson_ratio": nu, "outer": "fixed"},
        "particle": [{"center": [B_SHELL] * 3}],
        "magnetics": {"coupling": "cov-aligned", "moment": m, "field": [0.0, B, 0.0],
                      "apply_field": apply_field},
        "mesh": {"size": 0.3, "far_size": 1.0, "degree": 2, "geometry_order": 2,
                 "grading_distance": B_SHELL - 1},
        "solver": {"rtol": 1e-11, "atol": 1e-14},
    })
    fg = Ferrogel(sc, MPI.COMM_WORLD, mesh=shell_mesh(sc))
    recs = fg.equilibrate()
    if apply_field == "fire":  # FIRE, then Newton's polish, were the field's solves
        assert recs[-2].residuals > 100 and recs[-1].iterations <= 3, recs[-2:]
    theta = fg.particle_state()[1][0]
    mu, k = sc.matrix.mu, 1 / B_SHELL
    # solve 8πμθ/(1−k³) = m B cos θ for θ by fixed-point iteration
    th = 0.0
    for _ in range(50):
        th = m * B * np.cos(th) * (1 - k**3) / (8 * np.pi * mu)
    assert 0 < np.degrees(th) < 3
    assert abs(theta[0]) + abs(theta[1]) < 1e-3 * th  # about z only (mesh asymmetry aside)
    assert theta[2] == pytest.approx(th, rel=0.02)
    m_now = fg.terms[0].moments(fg.q)[0]
    assert m_now[1] > 0  # the moment turned towards the field
    fg.destroy()


def test_field_switched_on_by_fire_reaches_the_ramps_minimum():
    """Field switched on at once + FIRE + Newton (the paper's way) = the ramp's minimum.

    A cov particle in a field perpendicular to its moment has one minimum (see above), so
    both ways of applying the field must end in it: the rotation to 1e-6 of its size (both
    end with Newton to atol 1e-12), on a coarse P1 shell that keeps FIRE short. FIRE stopped
    early (`switch_fire_rtol`) leaves the rest to Newton: the same minimum in fewer steps.
    """
    from ferrofem.options import SolverOptions
    from ferrofem.scene import scene_from_dict

    thetas, fire_steps = [], []
    for apply_field, fire_rtol in (("ramp", None), ("fire", None), ("fire", 1e-4)):
        sc = scene_from_dict({
            "matrix": {"size": [8.0] * 3, "poisson_ratio": 0.3, "outer": "fixed"},
            "particle": [{"center": [4.0] * 3}],
            "magnetics": {"coupling": "cov-aligned", "moment": 1.0, "field": [0.0, 0.3, 0.0],
                          "apply_field": apply_field},
            "mesh": {"size": 0.5, "far_size": 2.0},
            "solver": {"rtol": 1e-11, "atol": 1e-12},
        })
        opts = SolverOptions.from_scene(sc, switch_fire_rtol=fire_rtol)
        fg = Ferrogel(sc, MPI.COMM_WORLD, options=opts)
        recs = fg.equilibrate()
        if apply_field == "fire":
            assert recs[-2].residuals > 100, recs[-2]  # FIRE ran (then Newton polished)
            assert recs[-1].iterations >= 1 or fire_rtol is None, recs[-1]
            fire_steps.append(recs[-2].iterations)
            assert fg.switch_field() == []  # the field is on already: nothing to relax
        thetas.append(fg.particle_state()[1][0])
        fg.destroy()
    assert thetas[0][2] > 0.01
    for theta in thetas[1:]:
        assert np.allclose(theta, thetas[0], rtol=0, atol=1e-6 * thetas[0][2]), thetas
    assert fire_steps[1] < 0.7 * fire_steps[0], fire_steps
