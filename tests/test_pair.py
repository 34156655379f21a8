"""Two magnetic particles in a matrix: the linear-elastic pair result and a strong pair.

Analytic reference (docs/theory.md, "Analytic references"; Puljiz et al., PRL 117, 238003
(2016); Puljiz & Menzel, PRE 95, 053002 (2017)): rigid spheres of radius a at centre distance
d in an infinite matrix, loaded by equal and opposite forces ±f along the line of centres,
change their separation by

    Δd = 2f [M₀(1 − A∥(a/d)⁴) − 1/(4πμd) + a²/(12πμ(1−ν)d³)],
    M₀ = (5 − 6ν)/(24πμa(1 − ν)),  A∥ = 3(47 − 84ν + 40ν²)/(4(4 − 5ν)(5 − 6ν)),

(negative: attraction). Two head-to-tail dipoles m ∥ x attract with f = 6m²/d⁴ at the final
distance d + Δd (iterated to self-consistency; here Δd/d ~ 1e-4, so one evaluation suffices).
"""

from mpi4py import MPI

import numpy as np
import pytest

from ferrofem.errors import SolveError
from ferrofem.ferrogel import Ferrogel
from ferrofem.scene import scene_from_dict

NU = 0.3
M = 0.2  # small moment: Δd/d ~ 5e-5, the linear regime (finite-strain terms O(Δd/d))


def pair_scene(d, L, moment=M, coupling="cov-aligned", nu=NU, size=0.3, far=2.5, degree=2,
               outer="fixed"):
    c = L / 2
    return scene_from_dict({
        "matrix": {"size": [L, L, L], "poisson_ratio": nu, "outer": outer},
        "particle": [{"center": [c - d / 2, c, c]}, {"center": [c + d / 2, c, c]}],
        "magnetics": {"coupling": coupling, "moment": moment, "initial": "x"},
        "mesh": {"size": size, "far_size": far, "degree": degree,
                 "geometry_order": 2 if degree == 2 else 1, "grading_distance": c - 2.0},
        "solver": {"rtol": 1e-10, "atol": 1e-14},
    })


def analytic_dd(d, m, nu, mu, a=1.0):
    M0 = (5 - 6 * nu) / (24 * np.pi * mu * a * (1 - nu))
    A = 3 * (47 - 84 * nu + 40 * nu**2) / (4 * (4 - 5 * nu) * (5 - 6 * nu))
    dd = 0.0
    for _ in range(20):  # self-consistent: the force at the final distance
        r = d + dd
        f = 6 * m**2 / r**4
        dd = -2 * f * (M0 * (1 - A * (a / r) ** 4) - 1 / (4 * np.pi * mu * r)
                       + a**2 / (12 * np.pi * mu * (1 - nu) * r**3))
    return dd


def separation_change(sc):
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    fg.equilibrate()
    U = fg.q.reshape(-1, 6)[:, :3]
    rot = fg.particle_state()[1]
    assert np.abs(rot).max() < 0.05 * abs(U[1, 0] - U[0, 0])  # no rotation but mesh asymmetry
    dd = U[1, 0] - U[0, 0]
    fg.destroy()
    return dd


@pytest.mark.parametrize("d", [4.0, 6.0])
def test_pair_matches_linear_elastic_reflection_result(d):
    """Δd within 2 % of the analytic pair result after extrapolation in the box size.

    In a fixed cubic box of side L centred on the pair, the image field of the two opposite
    forces is smooth and centrally symmetric near the centre, so its O(1/L) parts are the
    same at both particles and cancel in Δd; the first surviving term is O(f d²/(μL³)).
    Measured (P2, size 0.3, ν = 0.3): the L = 16 → 24 → 32 differences fall by 4.1 (d = 4)
    and 4.3 (d = 6), against 4.1 for L⁻³. Budget: reflection series truncated at (a/d)⁴, next
    term O((a/d)⁶) ≲ 0.1 % at d = 4; mesh (P2, size 0.3 at the spheres) ≈ 0.4 % (the single
    sphere's translation error); box extrapolation with L⁻³ from L = 16, 24: ≲ 0.1 % (it
    differs by that from the one from L = 24, 32); finite strain O(Δd/d) ~ 1e-4. Total ≲ 0.6 %
    against the 2 % tolerance; the raw L = 16 results are 3.4 % (d = 4) and 6.3 % (d = 6) low,
    so the extrapolation is needed and the test can fail.
    """
    sizes = (16.0, 24.0)
    dd = np.array([separation_change(pair_scene(d, L)) for L in sizes])
    mu = pair_scene(d, 16.0).matrix.mu
    ref = analytic_dd(d, M, NU, mu)
    assert np.all(dd < 0)  # attraction
    assert abs(dd[1] - ref) < abs(dd[0] - ref)  # box convergence from below
    w = np.array(sizes) ** 3
    extrap = (w[1] * dd[1] - w[0] * dd[0]) / (w[1] - w[0])
    assert extrap == pytest.approx(ref, rel=0.02), (dd, extrap, ref)


def test_strong_pair_reaches_contact_or_stops_cleanly():
    """A strong pair, m = 10 m0 at a gap of 0.5R: the particles squeeze the matrix between them.

    Either the equilibrium is reached — then the spheres do not interpenetrate
    (r ≥ 2R(1 − 1e-3)), every cell keeps det F > 0 and the force balance holds — or the
    solver stops with an error that says why (inverted cells or a stalled continuation),
    restoring the last good state. Never a wrong answer silently.
    """
    sc = pair_scene(2.5, 12.0, moment=10.0, nu=0.495, size=0.15, far=2.0, degree=1)
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    try:
        fg.equilibrate()
    except SolveError as err:
        assert "det F" in str(err) or "stalled" in str(err) or "converge" in str(err)
        assert fg.min_det_F() > 0  # the kept state is a valid one
        fg.destroy()
        return
    x = fg.centers + fg.q.reshape(-1, 6)[:, :3]
    r = np.linalg.norm(x[1] - x[0])
    assert r >= 2.0 * (1 - 1e-3)
    assert r < 2.5  # they did approach
    assert fg.min_det_F() > 0
    F, _ = fg.particle_reactions()
    g = fg.terms[0].gradient(fg.q).reshape(-1, 6)[:, :3]
    assert np.allclose(F, -g, atol=1e-8 * np.abs(g).max())
    fg.destroy()
