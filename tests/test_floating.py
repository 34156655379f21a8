"""A matrix held nowhere: its six rigid motions are gauged (rigid.ParticleConstraints.add_gauge).

Without a gauge K is singular along the sample's rigid motions, and a predictor or Newton step
could turn the whole sample by an amount round-off decides. The gauge fixes one particle.
Where the energy is invariant under rigid motions (no field) the gauge's reaction must vanish
in equilibrium; in a field it must carry exactly the net magnetic torque M × B (the only net
load on the sample: a uniform field exerts no net force).
"""

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest

from ferrofem import rigid
from ferrofem.ferrogel import Ferrogel
from ferrofem.scene import SceneError, scene_from_dict


def floating_pair(field=(0.0, 0.0, 0.0), **load):
    return scene_from_dict({
        "matrix": {"size": [10.0, 10.0, 10.0], "poisson_ratio": 0.3},
        "particle": [{"center": [3.0, 5.0, 5.0]}, {"center": [7.0, 5.0, 5.0]}],
        "magnetics": {"coupling": "cov-aligned", "moment": 2.0, "initial": "x",
                      "field": list(field)},
        "mesh": {"size": 0.5, "far_size": 2.5, "degree": 1},
        "solver": {"rtol": 1e-10, "atol": 1e-13},
        **({"load": load} if load else {}),
    })


def test_gauge_fixes_exactly_the_free_rigid_motions():
    """Six rows for a free sample, three with a prescribed translation, none with a fixed one.

    With the rows, no rigid motion is left (C V has full rank).
    """
    x = np.array([[0.0, 0.0, 0.0], [2.5, 0.0, 0.0], [5.0, 0.0, 0.0], [2.5, 3.0, 1.0]])
    V = rigid.rigid_modes(x)

    cons = rigid.ParticleConstraints(4)
    assert len(cons.add_gauge(x)) == 6
    assert np.linalg.matrix_rank(cons.dense() @ V) == 6
    anchor = {k // 6 for row in cons.rows for k in row}
    assert anchor == {1}  # the particle nearest the centroid

    cons = rigid.ParticleConstraints(4)
    cons.prescribe(0, translation=(0.1, 0.0, 0.0))
    rows = cons.add_gauge(x)
    assert len(rows) == 3 and np.linalg.matrix_rank(cons.dense() @ V) == 6  # the rotations

    cons = rigid.ParticleConstraints(4)
    cons.prescribe(2, translation=(0.0, 0.0, 0.0), rotation=(0.0, 0.0, 0.0))
    assert cons.add_gauge(x) == []


def test_rigid_modes_are_rigid_motions():
    """The rotation columns are e × (X_p − X̄) with rotation vector e on every particle."""
    x = np.array([[0.0, 0.0, 0.0], [2.5, 0.0, 0.0], [1.0, 3.0, 1.0]])
    V = rigid.rigid_modes(x)
    for j in range(3, 6):
        axis = np.eye(3)[j - 3]
        U = V[:, j].reshape(-1, 6)[:, :3]
        assert np.allclose(U, np.cross(axis, x - x.mean(axis=0)))
        assert np.allclose(V[:, j].reshape(-1, 6)[:, 3:], axis)


def test_scene_floating_flag_and_net_force_error():
    assert floating_pair().floating
    held = scene_from_dict({**floating_pair().to_dict(), "matrix": {
        "size": [10.0, 10.0, 10.0], "poisson_ratio": 0.3, "outer": "fixed"}})
    assert not held.floating
    # balanced forces are fine, a net force has no equilibrium
    floating_pair(particle=[{"index": 0, "force": [0.1, 0.0, 0.0]},
                            {"index": 1, "force": [-0.1, 0.0, 0.0]}])
    with pytest.raises(SceneError, match="held nowhere.*net force"):
        floating_pair(particle=[{"index": 0, "force": [0.1, 0.0, 0.0]}])
    with pytest.raises(SceneError, match="held nowhere"):  # a net torque about the centroid
        floating_pair(particle=[{"index": 0, "force": [0.0, 0.1, 0.0]},
                                {"index": 1, "force": [0.0, -0.1, 0.0]}])


def anchor_reaction(sc):
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    try:
        fg.equilibrate()
        F, T = fg.particle_reactions()
        g = fg.term_gradient()[:6 * fg.N].reshape(-1, 6)
        m = fg.terms[0].moments(fg.q_aug())
        return F[0] + g[0, :3], T[0] + g[0, 3:], np.abs(g[:, :3]).max(), m.sum(axis=0)
    finally:
        fg.destroy()


def test_gauge_reaction_vanishes_without_field_and_holds_m_cross_b_in_one():
    """The gauge particle needs no force or torque without field, and holds −M × B in one.

    The attracting pair pulls with ~0.1 F0 on each particle; the gauge particle (0) needs no
    external force or torque (≤ 1e-9 of that). With B ⊥ m the gauge holds −M × B: to 1e-6
    relative, and absolutely to 1e-8 of the pull where a component vanishes. The field's
    stage converges to ‖r‖ ≤ rtol = 1e-10 times its first residual (the torque, ≈ 2 F0R),
    so a component can be off by ~1e-10 (measured 1.0e-10 with the stages solved by
    descent, whose L-BFGS stops just below the goal where Newton overshoots it).
    """
    f, t, scale, _ = anchor_reaction(floating_pair())
    assert scale > 0.05
    assert np.abs(f).max() <= 1e-9 * scale and np.abs(t).max() <= 1e-9 * scale, (f, t)
    B = np.array([0.0, 0.5, 0.0])
    f, t, scale, M = anchor_reaction(floating_pair(field=B))
    assert np.abs(f).max() <= 1e-9 * scale, f
    assert np.allclose(t, -np.cross(M, B), rtol=1e-6, atol=1e-8 * scale), (t, np.cross(M, B))


def test_gauge_removes_the_zero_modes():
    """With the gauge, the equilibrated floating pair's K_z has no zero or negative eigenvalue.

    Without it (no constraints at all), even away from equilibrium the three rigid
    translations are exact null modes: K_z maps them to round-off, and MUMPS sees the
    singularity. Which pivots it reports for them varies with the mesh build: null or, by
    round-off, negative, and on one CI mesh one of the three came out as a tiny
    positive pivot; so the count is asserted to be at least one, and the null modes
    themselves are checked on K_z.
    """
    from ferrofem import stability

    sc = floating_pair()
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    try:
        fg.equilibrate()
        ine = stability.inertia(fg)
        assert ine.zero == 0 and ine.negative == 0, ine
    finally:
        fg.destroy()
    fg = Ferrogel(sc, MPI.COMM_WORLD, constraints=rigid.ParticleConstraints(2))
    try:
        fg.set_state(fg.z)
        ine = stability.inertia(fg)
        assert ine.zero + ine.negative >= 1, ine
        K = fg.jacobian()
        scale = K.norm(PETSc.NormType.NORM_INFINITY)
        Kv = K.createVecLeft()
        nns, modes = fg.near_nullspace()
        for v in nns.getVecs()[:3]:  # the rigid translations, in z
            K.mult(v, Kv)
            assert Kv.norm(PETSc.NormType.NORM_INFINITY) <= 1e-9 * scale * v.norm(
                PETSc.NormType.NORM_INFINITY), Kv.norm()
        for obj in (nns, Kv, *modes):
            obj.destroy()
    finally:
        fg.destroy()


def test_inverted_cells_at_the_gauge_in_a_field_are_blamed_on_the_gauge():
    """The advice for inverted cells next to a floating sample's gauge in a field.

    The gauge particle holds the net magnetic torque alone, so cells beside it invert under a
    strong field whatever the mesh (with outer = "fixed" the same scene converges): the
    message names the gauge and the remedy, not the mesh.
    Elsewhere, or without a field, the advice is the mesh's.
    """
    from ferrofem.loads import inversion_advice

    def advice(scene, where):
        return inversion_advice(scene, np.array(scene.centers), where)

    sc = floating_pair(field=(0.0, 30.0, 0.0))
    from ferrofem.rigid import gauge_anchor

    gauge = gauge_anchor(sc.centers)
    beside = [np.array(sc.centers[gauge]) + [1.2, 0.0, 0.0]]
    assert "gauge" in advice(sc, beside) and 'outer = "fixed"' in advice(sc, beside)
    assert "refine the mesh" in advice(sc, [np.array([9.5, 9.5, 9.5])])
    assert "refine the mesh" in advice(floating_pair(), beside)
    held = sc.replace(matrix={"size": [10.0, 10.0, 10.0], "poisson_ratio": 0.3,
                              "outer": "fixed"})
    assert "refine the mesh" in advice(held, beside)
