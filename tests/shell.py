"""Test geometry: a rigid sphere (radius 1) at the centre of a spherical shell of radius b.

The concentric-shell problem has closed-form linear-elastic solutions (docs/theory.md,
"Analytic references"), so the single-sphere tests need no box-size extrapolation. The outer
sphere is tagged with the facet tag of box face "x0"; with ``matrix.outer = "fixed"``
ferrofem then clamps it (u = 0).
"""

from __future__ import annotations

import math
from pathlib import Path

from mpi4py import MPI

import gmsh

import numpy as np

from ferrofem.meshing import FACE_TAGS, MATRIX_TAG, MeshInfo, particle_tag
from ferrofem.scene import scene_from_dict


def shell_scene(b, nu, degree, size, far_size, order, formulation="displacement",
                energy="paper", **load):
    """Return a scene whose single particle sits at the centre of the shell's bounding box."""
    return scene_from_dict({
        "matrix": {"size": [2 * b] * 3, "poisson_ratio": nu, "outer": "fixed", "energy": energy},
        "particle": [{"center": [b, b, b]}],
        "mesh": {"size": size, "far_size": far_size, "degree": degree, "geometry_order": order,
                 "grading_distance": b - 1, "formulation": formulation},
        "load": {"particle": [{"index": 0, **load}]},
        "solver": {"rtol": 1e-11, "atol": 1e-12},
    })


def shell_mesh(scene, comm=MPI.COMM_WORLD):
    """Build the shell mesh for `shell_scene` (gmsh on rank 0) as ferrofem's mesh tuple."""
    from dolfinx.io import gmshio

    b = scene.matrix.size[0] / 2
    ms = scene.mesh
    if comm.rank == 0:
        gmsh.initialize()
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("shell")
        outer = gmsh.model.occ.addSphere(b, b, b, b)
        inner = gmsh.model.occ.addSphere(b, b, b, 1.0)
        vol, _ = gmsh.model.occ.cut([(3, outer)], [(3, inner)])
        gmsh.model.occ.synchronize()
        surfs = gmsh.model.getBoundary(vol, oriented=False)
        areas = {s[1]: gmsh.model.occ.getMass(2, s[1]) for s in surfs}
        s_in = min(areas, key=areas.get)
        s_out = max(areas, key=areas.get)
        gmsh.model.addPhysicalGroup(3, [vol[0][1]], MATRIX_TAG)
        gmsh.model.addPhysicalGroup(2, [s_in], particle_tag(0))
        gmsh.model.addPhysicalGroup(2, [s_out], FACE_TAGS["x0"])
        f = gmsh.model.mesh.field
        d = f.add("Distance")
        f.setNumbers(d, "SurfacesList", [s_in])
        th = f.add("Threshold")
        f.setNumber(th, "InField", d)
        f.setNumber(th, "SizeMin", ms.size)
        f.setNumber(th, "SizeMax", ms.far_size)
        f.setNumber(th, "DistMin", 0.0)
        f.setNumber(th, "DistMax", ms.grading_distance)
        f.setAsBackgroundMesh(th)
        for opt in ("MeshSizeExtendFromBoundary", "MeshSizeFromPoints", "MeshSizeFromCurvature"):
            gmsh.option.setNumber(f"Mesh.{opt}", 0)
        gmsh.option.setNumber("Mesh.Algorithm3D", 1)  # Delaunay: deterministic
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.model.mesh.generate(3)
        if ms.geometry_order == 2:
            gmsh.model.mesh.setOrder(2)
        ncells = sum(len(t) for t in gmsh.model.mesh.getElements(3)[1])
    mesh, ct, ft = gmshio.model_to_mesh(gmsh.model, comm, 0, gdim=3)
    if comm.rank == 0:
        gmsh.finalize()
        info = MeshInfo(Path("<shell>"), ncells, 0, math.nan, math.nan, math.nan, False)
    else:
        info = None
    return mesh, ct, ft, comm.bcast(info, root=0)


def translation_factor(k, nu):
    """F/F∞ for a rigid sphere in a rigid concentric shell, k = a/b.

    docs/theory.md, "Analytic references".
    """
    s = 1 + k + k**2 + k**3 + k**4
    return 1.0 / ((1 - k) * (1 - 5 * k * (1 + k) ** 2 / (4 * (2 - 3 * nu) * (5 - 6 * nu) * s)))


def stokes_like_force(nu, U, mu):
    """F∞ = 24πμa(1−ν)U/(5−6ν) for a = 1."""
    return 24 * np.pi * mu * (1 - nu) * U / (5 - 6 * nu)
