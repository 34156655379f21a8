"""Dipole, Zeeman and WCA energies: closed forms, conservation laws and Taylor remainders."""

import numpy as np
import pytest

from ferrofem import magnetics, rotations

M = 10.0  # paper value of the moment (docs/theory.md, "Units")


def _rates(f, hs):
    """Return the observed convergence rates log2(e(h)/e(h/2)) of remainders e."""
    e = np.array([f(h) for h in hs])
    return np.log2(e[:-1] / e[1:]), e


def _taylor(energy, gradient, hessian, q, dq, h0=1e-2, n=5):
    """Return rates of the energy remainders (orders 2, 3) and the gradient remainder (2)."""
    hs = h0 * 0.5 ** np.arange(n)
    E0, g0, H0 = energy(q), gradient(q), hessian(q)
    r1, _ = _rates(lambda h: abs(energy(q + h * dq) - E0 - h * g0 @ dq), hs)
    r2, _ = _rates(lambda h: abs(energy(q + h * dq) - E0 - h * g0 @ dq
                                 - 0.5 * h * h * dq @ H0 @ dq), hs)
    r3, _ = _rates(lambda h: np.linalg.norm(gradient(q + h * dq) - g0 - h * H0 @ dq), hs)
    return r1, r2, r3


def _assert_rates(r1, r2, r3):
    assert np.all(r1 > 1.9), r1
    assert np.all(r2 > 2.8), r2
    assert np.all(r3 > 1.9), r3


def _random_config(n, rng, dmin=2.5, box=8.0):
    """Random positions with pair distances ≥ dmin, random moments of magnitude M."""
    x = []
    while len(x) < n:
        p = rng.uniform(0, box, 3)
        if all(np.linalg.norm(p - y) >= dmin for y in x):
            x.append(p)
    m = rng.normal(size=(n, 3))
    m *= M / np.linalg.norm(m, axis=1, keepdims=True)
    return np.array(x), m


# ----------------------------------------------------------------- closed forms
@pytest.mark.parametrize("d", [2.0, 3.7])
def test_closed_forms(d):
    x = np.array([[0.0, 0, 0], [d, 0, 0]])
    ex, ey = np.array([M, 0, 0]), np.array([0, M, 0])
    assert np.isclose(magnetics.dipole_energy(x, np.stack([ex, ex])), -2 * M**2 / d**3, rtol=1e-14)
    assert np.isclose(magnetics.dipole_energy(x, np.stack([ey, ey])), M**2 / d**3, rtol=1e-14)
    assert np.isclose(magnetics.dipole_energy(x, np.stack([ey, -ey])), -(M**2) / d**3,
                      rtol=1e-14)
    # head-to-tail force: particle 1 (at +d) is pulled towards particle 0 with 6m²/d⁴
    gx = magnetics.dipole_derivatives(x, np.stack([ex, ex]))[0]
    f1 = -gx[1]
    assert np.allclose(f1, [-6 * M**2 / d**4, 0, 0], rtol=1e-13, atol=0)
    assert np.allclose(-gx[0], -f1, rtol=1e-13)


def test_oblique_and_zeeman():
    """An oblique pair against the closed form.

    m1 = m x̂, m2 = m(cos φ, sin φ, 0), r = d(cos α, sin α, 0):
    U = m²[cos φ − 3 cos α cos(φ − α)]/d³ (hand evaluated from U_ij).
    """
    d, phi, alpha = 3.1, 0.7, -0.4
    x = np.array([[1.0, 2.0, -1.0], [1.0, 2.0, -1.0]])
    x[0] += d * np.array([np.cos(alpha), np.sin(alpha), 0.0])  # r = x0 − x1
    m = M * np.array([[1.0, 0, 0], [np.cos(phi), np.sin(phi), 0]])
    U = M**2 * (np.cos(phi) - 3 * np.cos(alpha) * np.cos(phi - alpha)) / d**3
    assert np.isclose(magnetics.dipole_energy(x, m), U, rtol=1e-13)
    # the same number typed out by hand:
    # cos 0.7 = 0.764842187, cos(−0.4) = 0.921060994, cos 1.1 = 0.453596121
    assert np.isclose(U, 100 * (0.764842187 - 3 * 0.921060994 * 0.453596121) / 3.1**3, rtol=1e-8)
    B = np.array([0.3, -2.0, 1.5])
    assert np.isclose(magnetics.dipole_energy(x, m, B), U - m.sum(axis=0) @ B, rtol=1e-13)


# ----------------------------------------------------------------- conservation laws
def test_newton_third_law_and_torque_balance():
    rng = np.random.default_rng(7)
    x, m = _random_config(5, rng)
    gx, gm, *_ = magnetics.dipole_derivatives(x, m)
    scale = np.abs(gx).max()
    assert np.linalg.norm(gx.sum(axis=0)) < 1e-12 * scale
    torque = np.sum(np.cross(m, -gm) + np.cross(x, -gx), axis=0)
    assert np.linalg.norm(torque) < 1e-12 * (np.abs(np.cross(m, gm)).max() + scale * 8)
    # a field breaks the torque balance (the test can tell)
    B = np.array([0.0, 0.0, 1.0])
    gx, gm, *_ = magnetics.dipole_derivatives(x, m, B)
    torque = np.sum(np.cross(m, -gm) + np.cross(x, -gx), axis=0)
    assert np.linalg.norm(torque - np.cross(m.sum(axis=0), B)) < 1e-10
    # WCA also conserves momentum
    xw = np.array([[0, 0, 0], [2.1, 0.1, 0], [1.0, 1.9, 0.2], [0.9, 0.8, 1.9], [3, 1, 1.0]])
    gw, _ = magnetics.wca_derivatives(xw, M**2 / 32)
    assert np.abs(gw).max() > 1.0
    assert np.linalg.norm(gw.sum(axis=0)) < 1e-12 * np.abs(gw).max()
    assert np.linalg.norm(np.cross(xw, gw).sum(axis=0)) < 1e-11 * np.abs(gw).max()


def test_wca_balances_dipole_at_contact():
    x = np.array([[0.0, 0, 0], [2.0, 0, 0]])
    m = np.array([[M, 0, 0], [M, 0, 0]])
    eps = M**2 / 32
    gd = magnetics.dipole_derivatives(x, m)[0]
    gw, _ = magnetics.wca_derivatives(x, eps)
    assert abs(gw[1, 0]) > 1.0  # both forces are large ...
    assert np.abs(gd + gw).max() < 1e-12  # ... and cancel
    # WCA energy at contact is ε and vanishes beyond the cutoff (continuous there)
    assert np.isclose(magnetics.wca_energy(x, eps), eps, rtol=1e-14)
    rc = 2 ** (1 / 6) * 2
    assert magnetics.wca_energy(np.array([[0, 0, 0], [rc + 1e-9, 0, 0]]), eps) == 0.0
    assert magnetics.wca_energy(np.array([[0, 0, 0], [rc - 1e-9, 0, 0]]), eps) < 1e-12


# ----------------------------------------------------------------- Taylor tests
@pytest.mark.parametrize("field", [None, np.array([1.0, -2.0, 0.5])])
def test_dipole_taylor(field):
    rng = np.random.default_rng(11)
    x, m = _random_config(5, rng)
    n = len(x)
    q = np.concatenate([x.ravel(), m.ravel()])

    def split(q):
        return q[: 3 * n].reshape(n, 3), q[3 * n:].reshape(n, 3)

    def energy(q):
        return magnetics.dipole_energy(*split(q), field)

    def gradient(q):
        gx, gm, *_ = magnetics.dipole_derivatives(*split(q), field)
        return np.concatenate([gx.ravel(), gm.ravel()])

    def hessian(q):
        _, _, Hxx, Hxm, Hmm = magnetics.dipole_derivatives(*split(q), field)
        for H in (Hxx, Hmm):
            assert np.allclose(H, H.T, rtol=0, atol=1e-12 * np.abs(H).max())
        return np.block([[Hxx, Hxm], [Hxm.T, Hmm]])

    dq = rng.normal(size=q.shape)
    _assert_rates(*_taylor(energy, gradient, hessian, q, dq, h0=2e-2))


def test_wca_taylor():
    x = np.array([[0, 0, 0], [2.1, 0.1, 0], [1.0, 1.9, 0.2], [0.9, 0.8, 1.6], [6, 1, 1.0]])
    eps = M**2 / 32
    # every pair distance well inside or well outside the cutoff: no kink crossed
    d = np.linalg.norm(x[:, None] - x[None], axis=2)[np.triu_indices(5, 1)]
    assert np.sum(d < 2.2) >= 3 and np.all(np.abs(d - 2 ** (1 / 6) * 2) > 0.08)
    rng = np.random.default_rng(5)
    dq = rng.normal(size=15)

    def hessian(q):
        H = magnetics.wca_derivatives(q.reshape(-1, 3), eps)[1]
        assert np.allclose(H, H.T, rtol=0, atol=1e-12 * np.abs(H).max())
        return H

    _assert_rates(*_taylor(lambda q: magnetics.wca_energy(q.reshape(-1, 3), eps),
                           lambda q: magnetics.wca_derivatives(q.reshape(-1, 3), eps)[0].ravel(),
                           hessian, x.ravel(), dq, h0=4e-3))


def _chain_model(field, wca, cls="cov"):
    """Four particles, two of them inside the WCA range, moments not all parallel."""
    centers = np.array([[0.0, 0, 0], [2.1, 0.05, -0.05], [4.6, 0.3, 0.1], [1.2, 3.0, 0.5]])
    dirs = np.array([[1.0, 0, 0], [1.0, 0.2, 0], [0.9, -0.3, 0.2], [0.0, 1.0, 0.3]])
    if cls == "cov":
        R_ref = np.stack([rotations.expm(t) for t in
                          ([0.1, 0.2, -0.3], [0, 0, 0], [-0.4, 0.1, 0.2], [0.3, -0.2, 0.1])])
        return magnetics.CovMagnetics(centers, dirs, M, field=field, R_ref=R_ref, wca=wca)
    return magnetics.FreeMoments(centers, dirs, M, field=field, wca=wca)


@pytest.mark.parametrize("field", [(0.0, 0.0, 0.0), (3.0, -5.0, 2.0)])
@pytest.mark.parametrize("wca", [True, False])
def test_cov_magnetics_taylor(field, wca):
    model = _chain_model(field, wca)
    rng = np.random.default_rng(13)
    q = np.zeros(24)
    for p in range(4):
        q[6 * p: 6 * p + 3] = 0.02 * rng.normal(size=3)
        th = rng.normal(size=3)
        q[6 * p + 3: 6 * p + 6] = 0.5 * th / np.linalg.norm(th)  # |θ| = 0.5
    dq = rng.normal(size=24)
    H = model.hessian(q)
    assert np.allclose(H, H.T, rtol=0, atol=1e-13 * np.abs(H).max())
    # moments keep their magnitude and follow the frames
    assert np.allclose(np.linalg.norm(model.moments(q), axis=1), M)
    _assert_rates(*_taylor(model.energy, model.gradient, model.hessian, q, dq, h0=1e-2))


def test_cov_magnetics_consistent_with_pair_energy():
    """At θ = 0, U = 0 the moments are m R_ref m̂0 and the energy is the raw sum."""
    field = np.array([0.5, 1.0, 0.0])
    model = _chain_model(field, True)
    m = model.moments(np.zeros(24))
    E = magnetics.dipole_energy(model.centers, m, field) + magnetics.wca_energy(
        model.centers, M**2 / 32)
    assert np.isclose(model.energy(np.zeros(24)), E, rtol=1e-14)
    # rigid rotation of the whole configuration without field leaves E unchanged: torque-free
    model0 = _chain_model((0.0, 0.0, 0.0), True)
    g = model0.gradient(np.zeros(24)).reshape(4, 6)
    torque = np.sum(g[:, 3:] + np.cross(model0.centers, g[:, :3]), axis=0)
    assert np.linalg.norm(torque) < 1e-10 * np.abs(g).max()


@pytest.mark.parametrize("field", [(0.0, 0.0, 0.0), (3.0, -5.0, 2.0)])
def test_free_moments_taylor(field):
    model = _chain_model(field, True, cls="free")
    rng = np.random.default_rng(17)
    q = np.zeros(32)  # 6N particle unknowns, then 2N moment tangent coordinates
    for p in range(4):
        q[6 * p: 6 * p + 3] = 0.02 * rng.normal(size=3)
        q[6 * p + 3: 6 * p + 6] = rng.normal(size=3)  # particle rotations: no effect
        q[24 + 2 * p: 26 + 2 * p] = 0.5 * rng.normal(size=2)
    # tangent basis is orthonormal and ⟂ n_ref
    E = model.E
    assert np.allclose(np.einsum("pki,pkj->pij", E, E), np.eye(2)[None], atol=1e-14)
    assert np.allclose(np.einsum("pki,pk->pi", E, model.a), 0, atol=1e-14)
    H = model.hessian(q)
    assert np.allclose(H, H.T, rtol=0, atol=1e-13 * np.abs(H).max())
    # the energy does not depend on the particle rotations
    rot = np.zeros(32, dtype=bool)
    rot[:24].reshape(4, 6)[:, 3:] = True
    assert np.all(model.gradient(q)[rot] == 0) and np.all(H[rot] == 0)
    dq = rng.normal(size=32)
    _assert_rates(*_taylor(model.energy, model.gradient, model.hessian, q, dq, h0=1e-2))
    # moments at s = 0 are the reference directions; rebase keeps the moments
    q0 = q.copy()
    q0[24:] = 0
    assert np.allclose(model.moments(q0), M * model.a, atol=1e-14)
    m = model.moments(q)
    model.rebase(q)
    assert np.allclose(model.moments(q0), m, atol=1e-13)


def test_search_directions_chain_and_side_by_side_chains():
    """Fixed positions: a chain orders head-to-tail; two side-by-side chains antiparallel.

    Known ground states: for a straight chain the moments lie along the chain axis (energy
    −2m² Σ_{i<j} 1/r_ij³); two parallel chains at axis distance 2.6 (less than the spacing of
    2.5 along the chain times a few) prefer opposite orientations (paper Fig. 2a).
    """
    x = np.array([[2.5 * k, 0.0, 0.0] for k in range(8)])
    n, energies = magnetics.search_directions(x, M, starts=4, seed=3)
    assert np.allclose(np.abs(n[:, 0]), 1.0, atol=1e-6)
    assert np.all(n[:, 0] * n[0, 0] > 0)  # one domain, head-to-tail
    d = np.linalg.norm(x[:, None] - x[None], axis=2)[np.triu_indices(8, 1)]
    assert np.isclose(min(energies), -2 * M**2 * np.sum(d**-3.0), rtol=1e-9)
    two = np.vstack([x, x + [0.0, 2.6, 0.0]])
    n2, _ = magnetics.search_directions(two, M, starts=8, seed=1)
    s1, s2 = np.sign(n2[:8, 0]), np.sign(n2[8:, 0])
    assert np.all(np.abs(n2[:, 0]) > 0.8)  # the chain ends splay (flux closure)
    assert np.all(s1 == s1[0]) and np.all(s2 == s2[0]) and s1[0] == -s2[0]
    E_anti = magnetics.dipole_energy(two, M * n2)
    E_par = magnetics.dipole_energy(two, M * np.tile([1.0, 0, 0], (16, 1)))
    assert E_anti < E_par


def test_taylor_detects_wrong_hessian():
    """The Taylor machinery can fail: dropping the geometric term breaks the third order."""
    model = _chain_model((3.0, -5.0, 2.0), False)
    rng = np.random.default_rng(13)
    q = np.concatenate([np.r_[0.0, 0, 0, 0.3, -0.3, 0.2] for _ in range(4)])
    dq = rng.normal(size=24)

    def bad_hessian(q):
        H = model.hessian(q).copy()
        U, th = model._split(q)
        gm = magnetics.dipole_derivatives(*model._state(U, th), model.field)[1]
        for p in range(4):
            G = rotations.second_contraction(th[p], M * np.outer(model.a[p], gm[p]))
            H[6 * p + 3: 6 * p + 6, 6 * p + 3: 6 * p + 6] -= G
        return H

    r1, r2, r3 = _taylor(model.energy, model.gradient, bad_hessian, q, dq)
    assert np.all(r1 > 1.9)
    assert np.all(r2 < 2.5) and np.all(r3 < 1.5)


def test_gradient_only_path_equals_the_full_one():
    """hessian=False (the residual's path) returns the full call's gradients, bitwise.

    The same expressions, only the Hessians skipped; with WCA pairs in contact.
    """
    rng = np.random.default_rng(7)
    x = np.array([[0.0, 0.0, 0.0], [2.05, 0.1, 0.0], [4.0, -0.2, 0.3], [0.5, 2.1, 0.0]])
    m = rng.standard_normal((4, 3))
    B = np.array([0.2, -0.1, 0.3])
    full = magnetics.dipole_derivatives(x, m, B)
    fast = magnetics.dipole_derivatives(x, m, B, hessian=False)
    assert np.array_equal(full[0], fast[0]) and np.array_equal(full[1], fast[1])
    assert all(h is None for h in fast[2:])
    gw, Hw = magnetics.wca_derivatives(x, 1.0 / 32, 2.0)
    gw2, none = magnetics.wca_derivatives(x, 1.0 / 32, 2.0, hessian=False)
    assert np.array_equal(gw, gw2) and none is None and np.abs(gw).max() > 0
