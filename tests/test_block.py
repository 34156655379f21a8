"""Pure matrix block under homogeneous uniaxial stretch with free lateral faces.

docs/theory.md, "Analytic references":

F = diag(s, t, t): J = s t² = 1 + μ(s − 1)/((λ + μ)s) and the nominal stress P₁₁ = μ(s − J/s²).
Symmetry rollers on x0, y0, z0 and ux = (s − 1)Lx on x1 admit exactly this homogeneous
solution, which P1 elements represent exactly: agreement to round-off (≤ 1e-8 relative).
"""

from mpi4py import MPI

import numpy as np
import pytest

from ferrofem.ferrogel import Ferrogel
from ferrofem.scene import scene_from_dict

L = (3.0, 2.0, 2.0)


def block_scene(s, nu=0.495):
    return scene_from_dict({
        "matrix": {"size": list(L), "poisson_ratio": nu},
        "mesh": {"size": 0.8},
        "load": {"face": [{"face": "x0", "ux": 0.0}, {"face": "y0", "uy": 0.0},
                          {"face": "z0", "uz": 0.0}, {"face": "x1", "ux": (s - 1) * L[0]}]},
        "solver": {"rtol": 1e-12, "atol": 1e-12},
    })


@pytest.mark.parametrize("s", [1.5, 2.0])
def test_uniaxial_stretch_matches_closed_form(s, tmp_path, monkeypatch):
    monkeypatch.setenv("FERROFEM_MESH_DIR", str(tmp_path))
    sc = block_scene(s)
    mu, lam = sc.matrix.mu, sc.matrix.lam
    J = 1 + mu * (s - 1) / ((lam + mu) * s)
    t = np.sqrt(J / s)
    P11 = mu * (s - J / s**2)
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    fg.relax()
    reac = fg.face_reactions()
    # the support on x1 pulls with P11 * (reference area); x0 pulls back equally
    assert reac["x1"][0] / (L[1] * L[2]) == pytest.approx(P11, rel=1e-8)
    assert reac["x0"][0] / (L[1] * L[2]) == pytest.approx(-P11, rel=1e-8)
    # the lateral contraction is homogeneous: t from J = s t²
    x = fg.V.tabulate_dof_coordinates()[:fg.n_nodes]
    u = fg.u.x.array[:fg.n_own].reshape(-1, 3)
    exact = np.column_stack([(s - 1) * x[:, 0], (t - 1) * x[:, 1], (t - 1) * x[:, 2]])
    err = fg.comm.allreduce(np.abs(u - exact).max(initial=0.0), op=MPI.MAX)
    assert err < 1e-8 * s
    assert fg.min_det_F() == pytest.approx(J, rel=1e-8)
    fg.destroy()


def test_run_reports_the_face_reactions(tmp_path, monkeypatch):
    """`ferrofem run` of the block: summary.json's face_reactions are P₁₁ times the area.

    Only the held faces (those of [[load.face]]) are reported. (A face's sum includes its
    edges, where a neighbouring face's prescription also acts: y0's x-component is x0's and
    x1's edge reactions, not zero.)
    """
    import json

    from ferrofem.run import run_relax

    monkeypatch.setenv("FERROFEM_MESH_DIR", str(tmp_path))
    s = 1.5
    sc = block_scene(s)
    mu, lam = sc.matrix.mu, sc.matrix.lam
    J = 1 + mu * (s - 1) / ((lam + mu) * s)
    P11 = mu * (s - J / s**2)
    run_relax(sc, tmp_path / "out", MPI.COMM_WORLD)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    reac = summary["face_reactions"]
    assert sorted(reac) == ["x0", "x1", "y0", "z0"]
    assert reac["x1"][0] == pytest.approx(P11 * L[1] * L[2], rel=1e-8)
    assert reac["x0"][0] == pytest.approx(-P11 * L[1] * L[2], rel=1e-8)
    assert abs(reac["x1"][1]) < 1e-8 * P11  # no shear in the homogeneous state
