"""Saddle detection and escape (inertia of the reduced Hessian, MUMPS LDLᵀ)."""

from mpi4py import MPI

import numpy as np

from ferrofem import stability
from ferrofem.scene import scene_from_dict
from ferrofem.solver import Ferrogel


def pair(field):
    return scene_from_dict({
        "matrix": {"size": [9.0, 6.0, 6.0], "poisson_ratio": 0.45, "outer": "fixed"},
        "particle": [{"center": [3.2, 3.0, 3.0]}, {"center": [5.8, 3.0, 3.0]}],
        "magnetics": {"coupling": "free", "moment": 1.0, "field": list(field), "initial": "x"},
        "mesh": {"size": 0.5, "far_size": 1.0},
        "solver": {"rtol": 1e-12, "atol": 1e-13, "max_it": 20},
    })


def test_equilibrium_is_a_minimum():
    fg = Ferrogel(pair((0.0, 0.0, 0.0)), MPI.COMM_WORLD)
    fg.equilibrate()
    ine = stability.inertia(fg)
    assert ine.stable and ine.zero == 0 and ine.positive == fg.N_z
    fg.destroy()


def test_saddle_is_flagged_and_escaped():
    """Free moments along +x in a field B = −2 x̂ (≫ the pair field): torque-free but a maximum.

    Newton stays on the symmetric saddle (the moment gradient vanishes there exactly); its
    Hessian has two negative eigenvalues per moment (both tangent directions). The escape
    leaves along one of them and ends in a minimum with the moments along the field.
    """
    fg = Ferrogel(pair((0.0, 0.0, 0.0)), MPI.COMM_WORLD)
    fg.equilibrate()
    fg.set_field((-2.0, 0.0, 0.0))
    fg.set_line_search("basic")  # full Newton steps: converge to the saddle
    fg.solve()
    fg.set_line_search("bt")
    m = fg.terms[0].moments(fg.q_aug())
    assert np.all(m[:, 0] > 0.999)  # still against the field: a saddle
    ine = stability.inertia(fg)
    assert ine.negative == 4, ine
    E_saddle = fg.energy()
    rec = stability.escape(fg)
    assert rec["negative_before"] == 4 and rec["stable"] and rec["tries"] >= 1
    assert stability.inertia(fg).negative == 0
    assert fg.energy() < E_saddle - 3.0  # each moment gains ≈ 2 m |B| = 4 on flipping
    m = fg.terms[0].moments(fg.q_aug())
    assert np.all(m[:, 0] < -0.99)
    fg.destroy()
