"""The mixed formulation (P2 displacement, condensed P0 pressure) and the log energy.

Analytic references as in tests/test_single_sphere.py: a rigid sphere in a rigid concentric
shell (k = a/b = 0.25), translated by U and rotated by θ, against the exact linear-elastic
force and torque. The displacement formulation locks here: P2 at ν = 0.4999 and size 0.3 is
+17.8 % (force) and +72 % (torque) in a box (docs/accuracy.md); the mixed one must be within
1 % at the same mesh, the tolerance of the ν = 0.3 test.
"""

import dataclasses

from mpi4py import MPI

import numpy as np
import pytest
from shell import shell_mesh, shell_scene, stokes_like_force, translation_factor
from test_solver import assert_taylor_rates, taylor_rates, two_particle_scene

from ferrofem import stability
from ferrofem.ferrogel import Ferrogel
from ferrofem.scene import SceneError, scene_from_dict

B = 4.0  # shell radius: k = 0.25
U = THETA = 1e-3


def with_options(sc, formulation="mixed", energy="paper", degree=2):
    return sc.replace(mesh=dataclasses.replace(sc.mesh, formulation=formulation, degree=degree),
                      matrix=dataclasses.replace(sc.matrix, energy=energy))


def shell_reactions(nu, formulation, energy="paper", size=0.3, far=1.0):
    sc = shell_scene(B, nu, 2, size, far, 2, formulation, energy, displacement=[U, 0, 0],
                     rotation=[0, 0, THETA])
    fg = Ferrogel(sc, MPI.COMM_WORLD, mesh=shell_mesh(sc))
    fg.relax()
    F, T = fg.particle_reactions()
    mu, k = sc.matrix.mu, 1 / B
    rF = F[0, 0] / (stokes_like_force(nu, U, mu) * translation_factor(k, nu))
    rT = T[0, 2] / (8 * np.pi * mu * THETA / (1 - k**3))
    fg.destroy()
    return rF, rT


@pytest.mark.parametrize("energy", ["paper", "log"])
def test_sphere_nearly_incompressible_within_one_percent(energy):
    """ν = 0.4999 (λ/μ = 5000): measured +0.04 % (force), +0.55 % (torque) at size 0.3."""
    rF, rT = shell_reactions(0.4999, "mixed", energy)
    assert rF == pytest.approx(1.0, abs=0.01)
    assert rT == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("energy", ["paper", "log"])
def test_sphere_incompressible_within_one_percent(energy):
    """ν = 0.5 exactly: cell volumes held by multipliers (augmented Lagrangian, Uzawa).

    The exact solution at ν = ½ is the Stokes-like limit F∞ = 6πμaU; measured +0.05 % /
    +0.55 % at size 0.3, as at ν = 0.4999. Every cell keeps its volume to solver.volume_tol.
    """
    from ferrofem.options import SolverOptions

    sc = shell_scene(B, 0.5, 2, 0.3, 1.0, 2, "mixed", energy, displacement=[U, 0, 0],
                     rotation=[0, 0, THETA])
    fg = Ferrogel(sc, MPI.COMM_WORLD, mesh=shell_mesh(sc))
    assert fg.forms.incompressible and np.all(fg.multipliers() == 0)
    fg.relax()
    F, T = fg.particle_reactions()
    mu, k = sc.matrix.mu, 1 / B
    rF = F[0, 0] / (stokes_like_force(0.5, U, mu) * translation_factor(k, 0.5))
    rT = T[0, 2] / (8 * np.pi * mu * THETA / (1 - k**3))
    assert rF == pytest.approx(1.0, abs=0.01)
    assert rT == pytest.approx(1.0, abs=0.01)
    assert fg.volume_violation() <= SolverOptions().volume_tol
    # the pressures carry the load: p ~ μ U/a near the sphere, not zero
    assert np.abs(fg.multipliers()).max() > 1e-2 * mu * U
    fg.destroy()


def test_incompressible_needs_the_mixed_formulation():
    with pytest.raises(SceneError, match="poisson_ratio = 0.5 needs mesh.formulation"):
        scene_from_dict({"particle": [{"center": [5, 5, 5]}], "matrix": {"poisson_ratio": 0.5}})
    with pytest.raises(SceneError, match="matrix.poisson_ratio.*<= 0.5"):
        scene_from_dict({"particle": [{"center": [5, 5, 5]}], "matrix": {"poisson_ratio": 0.51},
                         "mesh": {"formulation": "mixed", "degree": 2}})


def test_mixed_and_displacement_agree_without_locking():
    """At ν = 0.3 both converge to the exact solution.

    They differ by their discretisation errors only (measured: displacement +0.28 % /
    +0.54 %, mixed 0.00 % / +0.45 %).
    """
    mixed = np.array(shell_reactions(0.3, "mixed"))
    disp = np.array(shell_reactions(0.3, "displacement"))
    assert np.abs(mixed - disp).max() < 0.01, (mixed, disp)
    assert np.abs(mixed - 1).max() < 0.01, mixed


def test_taylor_incompressible_energy_residual_jacobian():
    """ν = ½: the augmented Lagrangian Π(u; p) at fixed, non-zero cell pressures p.

    Its residual and Jacobian (with the terms p ∂²J and κ Gᵀ G) are those of the functional
    the solvers minimise between two pressure updates: rates 2, 3 and 2 at |θ| ~ 0.5.
    """
    sc = two_particle_scene(outer="fixed", torque=[0.1, 0.0, 0.2])
    d = sc.to_dict()
    sc = sc.replace(matrix={**d["matrix"], "poisson_ratio": 0.5},
                    mesh={**d["mesh"], "degree": 2, "formulation": "mixed"})
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    p = fg.multipliers()
    p[:] = np.random.default_rng(5).normal(scale=0.1, size=p.size)
    fg.set_multipliers(p)
    assert_taylor_rates(taylor_rates(fg, 7))
    fg.destroy()


@pytest.mark.parametrize("energy", ["paper", "log"])
@pytest.mark.parametrize("outer", ["fixed", "free"])
def test_taylor_mixed_energy_residual_jacobian(outer, energy):
    """Π → r_z → K_z of the condensed mixed form at finite rotations: rates 2, 3 and 2.

    The condensed pressure block Gᵀ D G is part of K.

    paper: at a random state with |θ| ~ 0.5 (as the displacement form's test). log: a random
    state that large inverts cells (Π = +∞), so the state is the equilibrium with particle 0
    turned by 0.6 rad, perturbed by 1e-4 (matrix) and 5e-3 (particle unknowns): small enough
    that no cell comes near J = 0 (a rotation of 0.05 rad against an unmoved matrix nearly
    inverts the cells at the surface, and whether one inverts then depends on the last digits
    of the relaxed state). Near the equilibrium Π's cubic term along dz can nearly vanish or
    cancel against the quartic one, so Π's second remainder is the even one (rate 4).
    """
    if energy == "paper":
        load0 = {"torque": [0.1, 0.0, 0.2]} if outer == "fixed" else {
            "displacement": [0, 0, 0], "rotation": [0.0, 0.0, 0.0]}
    else:
        load0 = {"displacement": [0, 0, 0], "rotation": [0.0, 0.3, 0.52]}
    sc = with_options(two_particle_scene(outer=outer, **load0), energy=energy)
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    assert type(fg.forms).__name__ == "MeanDilatationForms"
    if energy == "paper":
        assert_taylor_rates(taylor_rates(fg, 7))
    else:
        fg.relax()
        assert fg.inverted_cells() == 0
        assert_taylor_rates(taylor_rates(fg, 7, wscale=5e-3, scale=1e-4, around_state=True,
                                         symmetric=True), symmetric=True)
        assert np.isfinite(fg.energy())
    fg.destroy()


def free_pair(field, nu=0.4999):
    return scene_from_dict({
        "matrix": {"size": [9.0, 6.0, 6.0], "poisson_ratio": nu, "outer": "fixed"},
        "particle": [{"center": [3.2, 3.0, 3.0]}, {"center": [5.8, 3.0, 3.0]}],
        "magnetics": {"coupling": "free", "moment": 1.0, "field": list(field), "initial": "x"},
        "mesh": {"size": 0.5, "far_size": 1.0, "degree": 2, "formulation": "mixed"},
        "solver": {"rtol": 1e-12, "atol": 1e-13, "max_it": 20},
    })


@pytest.mark.parametrize("nu", [0.4999, 0.5])
def test_mixed_minimum_is_not_flagged_and_saddle_is_escaped(nu):
    """As tests/test_stability.py's saddle, at ν = 0.4999 and 0.5 in mixed form.

    Moments along +x in B = −2 x̂ are a saddle with 4 negative eigenvalues (2 tangent
    directions per moment); the escape ends in a minimum with the moments along the field,
    and the zero-field equilibrium is a minimum (the condensed system is displacement-only,
    so the inertia counts directly; at ν = 0.5 it is the augmented Lagrangian's Hessian, whose
    penalty κ GᵀG makes it positive off the volume constraints).
    """
    fg = Ferrogel(free_pair((0.0, 0.0, 0.0), nu), MPI.COMM_WORLD)
    fg.equilibrate()
    ine = stability.inertia(fg)
    assert ine.stable and ine.negative == 0 and ine.zero == 0, ine
    fg.set_field((-2.0, 0.0, 0.0))
    fg.set_line_search("basic")
    fg.solve()
    fg.set_line_search("bt")
    assert stability.inertia(fg).negative == 4
    rec = stability.escape(fg)
    assert rec["stable"] and stability.inertia(fg).negative == 0
    assert np.all(fg.terms[0].moments(fg.q_aug())[:, 0] < -0.99)
    fg.destroy()


def test_log_energy_never_accepts_an_inverted_state():
    """A state with cells of J ≤ 0 has Π = +∞ under "log" (at the quadrature points).

    Every line search rejects a non-finite energy and a solve that ends with one fails.
    """
    sc = with_options(two_particle_scene(torque=[0.0, 0.0, 0.1]), energy="log")
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    E0 = fg.energy()
    assert np.isfinite(E0)
    z = fg.z.copy()
    rng = np.random.default_rng(3)
    z.getArray()[:] = 2.0 * rng.normal(size=z.getLocalSize())  # |∇u| ~ 10: cells inverted
    z.assemble()
    fg.set_state(z)
    assert fg.inverted_cells() > 0
    assert fg.energy() == np.inf
    fg.destroy()
    z.destroy()


def test_mixed_needs_p2():
    with pytest.raises(SceneError, match="mesh.formulation.*degree = 2"):
        scene_from_dict({"particle": [{"center": [5, 5, 5]}],
                         "mesh": {"formulation": "mixed", "degree": 1}})


@pytest.mark.parametrize("nu, energy", [(0.4999, "log"), (0.5, "paper")])
def test_a_mixed_stretch_resumes_to_the_same_steps(tmp_path, nu, energy):
    """Stopped after 2 steps and resumed: the same rows.

    Two chains, P2 with the condensed pressure, to 2 % in 1 % steps; checkpoints every step.
    At ν = 0.4999 the state is z alone; at ν = 0.5 the cell pressures are part of it (saved
    per rank). Every column but the wall time agrees to 1e-10 relative with the
    uninterrupted run's (the same operations from the same state).
    """
    from test_stretch import STEP_COLUMNS, read_steps, small_stretch

    from ferrofem.protocol import run_stretch

    sc = small_stretch(max_strain=0.02, step=0.01)
    d = sc.to_dict()
    d["matrix"]["poisson_ratio"] = nu
    d["matrix"]["energy"] = energy
    sc = sc.replace(matrix=d["matrix"], mesh={"size": 0.5, "far_size": 1.5, "degree": 2,
                                              "formulation": "mixed"})
    full = run_stretch(sc, tmp_path / "full", MPI.COMM_WORLD, checkpoint_every=1)
    assert full["status"] == "completed"
    part = run_stretch(sc, tmp_path / "part", MPI.COMM_WORLD, checkpoint_every=1,
                       stop_after=2)
    assert part["status"].startswith("interrupted")
    if nu == 0.5:  # the pressures are prechecked as z is: a cut file is named, nothing runs
        import shutil

        from ferrofem.checkpoints import ResumeError

        shutil.copytree(tmp_path / "part", tmp_path / "cut")
        f = tmp_path / "cut" / "checkpoint" / "pressure_rank0.npy"
        f.write_bytes(f.read_bytes()[: len(f.read_bytes()) // 2])
        with pytest.raises(ResumeError, match="pressure_rank0.npy is unreadable"):
            run_stretch(sc, tmp_path / "cut", MPI.COMM_WORLD, checkpoint_every=1, resume=True)
    again = run_stretch(sc, tmp_path / "part", MPI.COMM_WORLD, checkpoint_every=1,
                        resume=True)
    assert again["status"] == "completed"
    a, b = read_steps(tmp_path / "full" / "steps.csv"), read_steps(tmp_path / "part" /
                                                                   "steps.csv")
    assert len(a) == len(b) == 5
    for ra, rb in zip(a, b, strict=True):
        for k in STEP_COLUMNS:
            if k == "phase":
                assert ra[k] == rb[k]
            elif k != "wall_s":
                assert float(rb[k]) == pytest.approx(float(ra[k]), rel=1e-10, abs=1e-13), k
