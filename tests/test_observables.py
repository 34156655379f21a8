"""Order parameters (paper Eqs. 4–5) on configurations with known values."""

import numpy as np
import pytest

from ferrofem import observables as ob


def test_aligned_vectors_give_one_either_sign():
    n = np.array([[1.0, 0, 0], [-1.0, 0, 0], [2.0, 0, 0]])
    assert ob.nematic_order(n) == pytest.approx(1.0, abs=1e-14)
    assert ob.projected_order(n) == pytest.approx(1.0, abs=1e-14)


def test_isotropic_vectors_give_zero():
    """Random isotropic unit vectors: S ~ N^(-1/2) (here N = 2e5: S < 0.01)."""
    rng = np.random.default_rng(4)
    n = rng.normal(size=(200_000, 3))
    assert ob.nematic_order(n) < 0.01
    assert np.trace(ob.nematic_tensor(n)) == pytest.approx(0.0, abs=1e-12)


def test_known_eigenvalues():
    """Half along x, half along y: Q = diag(1/4, 1/4, −1/2), S = 1/4 (degenerate)."""
    n = np.array([[1.0, 0, 0], [0, 1.0, 0]] * 5)
    Q = ob.nematic_tensor(n)
    assert np.allclose(Q, np.diag([0.25, 0.25, -0.5]), atol=1e-14)
    assert ob.nematic_order(n) == pytest.approx(0.25)
    # one along each axis: Q = 0, S = 0
    assert np.allclose(ob.nematic_tensor(np.eye(3)), 0, atol=1e-14)
    assert ob.nematic_order(np.eye(3)) == pytest.approx(0.0, abs=1e-14)


def test_projected_order_of_perpendicular_vectors_is_one():
    """All perpendicular directions count as one: y, z, (0, 1, 1)/√2 … give S̃ = 1."""
    rng = np.random.default_rng(2)
    phi = rng.uniform(0, 2 * np.pi, size=50)
    n = np.stack([0 * phi, np.cos(phi), np.sin(phi)], axis=1)
    assert ob.projected_order(n) == pytest.approx(1.0, abs=1e-14)
    assert ob.nematic_order(n) == pytest.approx(0.25, abs=0.1)  # 3-D S sees a disc, not a line
    # at 45° to the axis: n∥ = n⊥ = 1/√2, Q̃ = [[0, 1], [1, 0]], S̃ = 1
    n45 = np.array([[1.0, 1.0, 0.0], [1.0, 0.0, -1.0]])
    assert np.allclose(ob.projected_tensor(n45), [[0, 1], [1, 0]], atol=1e-14)
    # half parallel, half perpendicular: Q̃ = 0 → S̃ = 0
    assert ob.projected_order([[1.0, 0, 0], [0, 1.0, 0]]) == pytest.approx(0.0, abs=1e-14)


def test_nearest_neighbours_of_a_chain_point_along_it():
    x = np.array([[2.5 * k, 0.01 * k**2, 0.0] for k in range(6)])
    r = ob.nearest_neighbour_vectors(x)
    assert np.all(np.abs(r[:, 0]) > 0.99)
    p = ob.order_parameters(x, np.tile([0.0, 1.0, 0.0], (6, 1)))
    assert p["S_r"] > 0.99 and p["S_r_tilde"] > 0.99
    assert p["S_m"] == pytest.approx(1.0) and p["S_m_tilde"] == pytest.approx(1.0)


def test_axis_preference_tells_along_from_across_where_s_tilde_cannot():
    """S̃ is 1 both for directions all along x and all across it; Q̃_∥∥ is +1 and −1.

    A mix with cos²θ = 3/4 on average (θ = 30° to x) gives 2·3/4 − 1 = 1/2.
    """
    along = np.tile([1.0, 0.0, 0.0], (6, 1))
    rng = np.random.default_rng(3)
    phi = rng.uniform(0, 2 * np.pi, 6)
    across = np.stack([0 * phi, np.cos(phi), np.sin(phi)], axis=1)
    assert ob.projected_order(along) == pytest.approx(ob.projected_order(across), abs=1e-14)
    assert ob.axis_preference(along) == pytest.approx(1.0, abs=1e-14)
    assert ob.axis_preference(across) == pytest.approx(-1.0, abs=1e-14)
    tilted = np.tile([np.cos(np.pi / 6), np.sin(np.pi / 6), 0.0], (4, 1))
    assert ob.axis_preference(tilted) == pytest.approx(0.5, abs=1e-14)
