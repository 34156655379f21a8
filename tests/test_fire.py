"""FIRE (ferrofem.fire, `solver.method = "fire"`) against known minima and against Newton."""

import csv
from pathlib import Path

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest

from ferrofem import fire
from ferrofem.ferrogel import Ferrogel
from ferrofem.protocol import run_stretch
from ferrofem.scene import load_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def _vec(values):
    v = PETSc.Vec().createSeq(len(values), comm=MPI.COMM_SELF)
    v.setArray(np.asarray(values, dtype=float))
    return v


def test_fire_finds_the_minimum_of_a_stiff_quadratic():
    """E = ½ Σ k_i x_i² − b·x with stiffnesses over three decades: x* = b/k.

    Stopping at ‖∇E‖ ≤ atol puts x within atol/k_min of x*; FIRE must get there, and the
    number of steps must stay far below plain gradient descent at the stable step
    (≈ k_max/k_min · ln(1/tol) ≈ 2e4), which it beats by its inertia.
    """
    k = np.logspace(0, 3, 20)
    b = np.linspace(-1.0, 1.0, 20)

    def evaluate(z, r):
        r.setArray(k * z.getArray() - b)

    z, r = _vec(np.zeros(20)), _vec(np.zeros(20))
    res = fire.minimise(evaluate, z, r, rtol=0.0, atol=1e-10, dt_max=0.05, max_steps=100000)
    assert res.converged == "atol"
    assert np.abs(z.getArray() - b / k).max() <= 1e-10 / k.min()
    assert res.evaluations == res.steps + 1
    assert res.steps < 5000, res.steps


def test_fire_continued_from_its_saved_state_makes_the_same_steps():
    """Stopped at a `on_progress` call and restarted from its state: the same minimisation.

    The stiff quadratic above; the callback saves (state, velocity) every 50 steps and the
    first run stops at step 150 (an exception, as a kill). Started again from z and the
    saved state, FIRE must end at the uninterrupted run's z bit for bit, after the same
    number of steps and with the same recorded norms (its Δt, α and restart count carried
    over: without them the trajectory differs).
    """
    k = np.logspace(0, 3, 20)
    b = np.linspace(-1.0, 1.0, 20)

    def evaluate(z, r):
        r.setArray(k * z.getArray() - b)

    def fresh():
        return _vec(np.zeros(20)), _vec(np.zeros(20))

    z, r = fresh()
    ref = fire.minimise(evaluate, z, r, rtol=1e-10, atol=0.0, dt_max=0.05, max_steps=10000)
    z_ref = z.getArray().copy()
    saved = []

    class Killed(Exception):
        pass

    def keep(state, v):
        saved.append((state, v.getArray().copy(), z.getArray().copy()))
        if state.step >= 150:
            raise Killed

    z, r = fresh()
    with pytest.raises(Killed):
        fire.minimise(evaluate, z, r, rtol=1e-10, atol=0.0, dt_max=0.05, max_steps=10000,
                      on_progress=keep, progress_every=50)
    assert [s.step for s, _, _ in saved] == [50, 100, 150]
    state, v, z_saved = saved[-1]
    z2, r2 = _vec(z_saved), _vec(np.zeros(20))
    res = fire.minimise(evaluate, z2, r2, rtol=1e-10, atol=0.0, dt_max=0.05,
                        max_steps=10000, resume=(state, v))
    assert res.converged == ref.converged == "rtol"
    assert res.steps == ref.steps and res.residual_norms == ref.residual_norms
    assert np.array_equal(z2.getArray(), z_ref)


def test_fire_reports_failure():
    """Too few steps: "max_steps", and the gradient norm is not below the tolerance."""
    k = np.logspace(0, 3, 5)

    def evaluate(z, r):
        r.setArray(k * (z.getArray() - 1.0))

    z, r = _vec(np.zeros(5)), _vec(np.zeros(5))
    res = fire.minimise(evaluate, z, r, rtol=0.0, atol=1e-12, dt_max=0.05, max_steps=10)
    assert res.converged == "max_steps" and res.steps == 10
    assert r.norm() > 1e-12


def _pair(method):
    sc = load_scene(SCENES / "magnetic_pair.toml")
    return sc.replace(mesh={"size": 0.5, "far_size": 2.0, "grading_distance": 4.0},
                      solver={"method": method, "atol": 1e-9, "rtol": 0.0})


def test_fire_and_newton_reach_the_same_equilibrium():
    """Magnetic pair (cov-aligned, m = 5) relaxed in the matrix by Newton and by FIRE.

    Same mesh (cached by geometry), same reduced energy, same stop ‖r_z‖ ≤ 1e-9: the particle
    positions agree to 1e-6 R and the forces the matrix exerts on the particles (which balance
    the dipole attraction) to 1e-4 relative (issue 6). Measured: 1e-9 R and 1e-8.
    """
    out = {}
    for method in ("newton", "fire"):
        fg = Ferrogel(_pair(method), MPI.COMM_WORLD)
        recs = fg.relax()
        F, _ = fg.particle_reactions()
        out[method] = (fg.particle_state()[0], F, recs, fg.energy())
        fg.destroy()
    (Un, Fn, _, En), (Uf, Ff, rf, Ef) = out["newton"], out["fire"]
    assert all(r.jacobians == 0 for r in rf) and sum(r.residuals for r in rf) > 100
    assert np.abs(Un).max() > 1e-3  # the particles moved
    assert np.abs(Un - Uf).max() <= 1e-6
    assert np.abs(Fn - Ff).max() <= 1e-4 * np.abs(Fn).max()
    assert abs(En - Ef) <= 1e-8 * abs(En)


@pytest.mark.slow
def test_fire_stretch_step_matches_newton(tmp_path):
    """One stretch step of scenes/detachment.toml (and back): clamp forces agree to 1e-4.

    Measured on the scene's mesh (size 0.15, 9.4k unknowns): 2e-10 relative, positions
    1e-8 R; FIRE took 3.4e4–4.8e4 steps per state against Newton's one Jacobian. About 11
    minutes (at size 0.25, 4 minutes; benchmarks/fire_vs_newton.py).
    """
    forces = {}
    for method in ("newton", "fire"):
        sc = load_scene(SCENES / "detachment.toml").replace(
            load={"kind": "stretch", "max_strain": 0.02, "step": 0.02},
            solver={"method": method, "atol": 1e-8, "rtol": 0.0})
        s = run_stretch(sc, tmp_path / method, MPI.COMM_WORLD, check_stability=False)
        assert s["status"] == "completed"
        with open(tmp_path / method / "steps.csv") as f:
            forces[method] = np.array([float(r["force"]) for r in csv.DictReader(f)])
    assert forces["newton"][1] > 1.0
    # the unloaded end state's force is zero up to the solvers' tolerance (measured: FIRE
    # 3.1e-8, Newton 7e-10 F0), where a relative comparison means nothing: there the
    # forces must agree to 1e-6 of the loaded step's force
    assert np.allclose(forces["fire"][1:], forces["newton"][1:], rtol=1e-4,
                       atol=1e-6 * abs(forces["newton"][1]))
