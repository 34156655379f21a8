"""The exponential map and its derivatives against closed forms and finite differences."""

import numpy as np
import pytest

from ferrofem import rotations


def _rodrigues(theta):
    t = np.linalg.norm(theta)
    k = theta / t
    K = rotations.skew(k)
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


@pytest.mark.parametrize("scale", [1e-9, 0.3, 1.5, 3.0])
def test_expm_and_logm(scale):
    theta = scale * np.array([0.3, -0.8, 0.5])
    R = rotations.expm(theta)
    assert np.allclose(R, _rodrigues(theta), atol=1e-14)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.allclose(rotations.logm(R), theta, atol=1e-10)


@pytest.mark.parametrize("theta", [np.zeros(3), np.array([0.2, -0.4, 0.7]),
                                   np.array([1.9, 0.5, -1.1])])
def test_derivatives_by_taylor_remainders(theta):
    """First and second derivatives: the Taylor remainders fall as h² and h³."""
    rng = np.random.default_rng(3)
    a = rng.normal(size=(5, 3))
    f = rng.normal(size=(5, 3))
    M = a.T @ f
    d = rng.normal(size=3)

    def phi(th):  # Σ f·exp([θ]×) a
        return np.sum(f * (a @ rotations.expm(th).T))

    g = rotations.first_contraction(theta, M)
    G = rotations.second_contraction(theta, M)
    J = rotations.jacobian(theta, a)
    assert np.allclose(g, np.einsum("ic,ick->k", f, J), atol=1e-14)
    assert np.allclose(G, G.T, atol=1e-14)
    r1, r2 = [], []
    for h in (1e-2, 5e-3, 2.5e-3):
        dphi = phi(theta + h * d) - phi(theta)
        r1.append(abs(dphi - h * g @ d))
        r2.append(abs(dphi - h * g @ d - 0.5 * h * h * d @ G @ d))
    assert np.all(np.log2(np.array(r1[:-1]) / r1[1:]) > 1.9)
    assert np.all(np.log2(np.array(r2[:-1]) / r2[1:]) > 2.8)


def test_geometric_term_at_zero():
    M = np.arange(9.0).reshape(3, 3)
    G = rotations.second_contraction(np.zeros(3), M)
    assert np.allclose(G, 0.5 * (M + M.T) - np.trace(M) * np.eye(3))


def test_batched_rotations_equal_the_scalar_ones():
    """The batched exponential map and its derivatives equal the one-θ functions.

    At angles on both sides of the series/closed-form switch (|θ|² = 1), at 0 and near it,
    to round-off (1e-14: entries of order 1, a different order of operations).
    """
    rng = np.random.default_rng(3)
    th = np.concatenate([1e-9 * rng.standard_normal((4, 3)), 0.3 * rng.standard_normal((10, 3)),
                         2.0 * rng.standard_normal((10, 3)), np.zeros((1, 3)),
                         [[0.9999999, 0.0, 0.0], [0.0, 1.0000001, 0.0]]])
    a = rng.standard_normal((len(th), 3))
    assert np.allclose(np.stack([rotations.expm(t) for t in th]), rotations.expm_many(th),
                       rtol=0, atol=1e-14)
    assert np.allclose(np.stack([rotations.jacobian_basis(t) for t in th]),
                       rotations.jacobian_basis_many(th), rtol=0, atol=1e-14)
    one = [rotations.jacobian(t, x[None])[0] for t, x in zip(th, a, strict=True)]
    assert np.allclose(np.stack(one), rotations.jacobian_many(th, a), rtol=0, atol=1e-14)
    many = rotations.coefficients_many(th)
    for k in range(3):
        assert np.allclose(np.stack([rotations.coefficients(t)[k] for t in th]), many[k],
                           rtol=1e-14, atol=1e-15)
