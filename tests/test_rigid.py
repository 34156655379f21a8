"""Particle constraints: the affine null-space parametrisation q = q_d + T w."""

import numpy as np
import pytest

from ferrofem import rigid


def _two_chain_clamps():
    centers = np.array([[2.0, 3.0, 3.0], [4.5, 3.0, 3.0], [7.0, 3.0, 3.0],
                        [2.0, 6.0, 3.5], [4.5, 6.0, 3.5], [7.0, 6.0, 3.5]])
    return centers, {"left": np.array([0, 3]), "right": np.array([2, 5])}


def _dense_C(cons):
    C = np.zeros((len(cons.rows), 6 * cons.n_particles))
    for i, row in enumerate(cons.rows):
        for k, v in row.items():
            C[i, k] = v
    return C


@pytest.mark.parametrize("x_rows", [True, False])
def test_clamp_parametrisation_satisfies_constraints(x_rows):
    centers, clamps = _two_chain_clamps()
    cons = rigid.ParticleConstraints(len(centers))
    rows = cons.add_clamps(centers, clamps, x_rows=x_rows)
    if x_rows:
        cons.set_rhs(rows["left"], -0.1)
        cons.set_rhs(rows["right"], 0.2)
    par = rigid.parametrise(cons)
    C = _dense_C(cons)
    assert np.allclose(C @ par.T, 0.0, atol=1e-13)
    assert np.allclose(par.T.T @ par.T, np.eye(par.n_w), atol=1e-13)  # orthonormal
    w = np.random.default_rng(0).normal(size=par.n_w)
    q = par.q(w).reshape(-1, 6)
    assert np.allclose(C @ q.ravel(), cons.rhs, atol=1e-13)
    # clamps move as one in x; mean yz displacement zero; no rigid rotation about x
    for idx in clamps.values():
        assert np.ptp(q[idx, 0]) < 1e-13
        assert np.allclose(q[idx, 1:3].mean(axis=0), 0.0, atol=1e-13)
    if x_rows:
        assert np.isclose(q[0, 0], -0.1) and np.isclose(q[2, 0], 0.2)
    # the 6 - 4 = 2 middle particles are untouched: 12 identity columns
    assert par.n_w == 6 * 6 - len(cons.rows)
    # rigid rotation of the clamps about x is not in the range of T
    rot = np.zeros((6, 6))
    om = 1e-3
    for p in np.r_[clamps["left"], clamps["right"]]:
        rot[p, 1] = -om * (centers[p, 2] - 3.25)
        rot[p, 2] = om * (centers[p, 1] - 4.5)
    qr = rot.ravel()
    assert np.linalg.norm(qr - par.T @ (par.T.T @ qr)) > 0.5 * np.linalg.norm(qr)


def test_prescription_and_conflict():
    cons = rigid.ParticleConstraints(2)
    cons.prescribe(1, translation=[0.1, 0.0, -0.2], rotation=[0.0, 0.0, 0.5])
    par = rigid.parametrise(cons)
    q = par.q(np.zeros(par.n_w)).reshape(-1, 6)
    assert np.allclose(q[1], [0.1, 0.0, -0.2, 0.0, 0.0, 0.5])
    assert par.n_w == 6 + 0
    cons.add({6: 1.0}, 0.3, "conflicting x")
    with pytest.raises(rigid.ConstraintError, match="inconsistent"):
        rigid.parametrise(cons).q_d()


def test_slave_kinematics_linearisation():
    """B = ∂u/∂q of the slave map agrees with a central difference."""
    rng = np.random.default_rng(5)
    arms = rng.normal(size=(7, 3))
    R_ref = rigid.rotations.expm(np.array([0.2, 0.1, -0.3]))
    U, th = rng.normal(size=3), np.array([0.4, -0.2, 0.3])
    B = rigid.slave_jacobian(th, R_ref, arms)
    h = 1e-6
    for k in range(6):
        dq = np.zeros(6)
        dq[k] = h
        up = rigid.slave_displacement(U + dq[:3], th + dq[3:], R_ref, arms)
        um = rigid.slave_displacement(U - dq[:3], th - dq[3:], R_ref, arms)
        assert np.allclose((up - um) / (2 * h), B[:, :, k], atol=1e-8)
