"""What a scene prescribes, turned into the model's pieces.

Prescribed displacements on box faces (`face_dirichlet`), particle constraints with clamps and
the floating sample's gauge (`scene_constraints`, `stretch_constraints`), and the particle
terms of the magnetic coupling (`magnetic_terms`): only what the scene requires is built. The
applied particle forces and torques come from `Scene.applied_loads`.
"""

from __future__ import annotations

import logging

import dolfinx.fem

import numpy as np

from . import magnetics, rigid
from .meshing import FACE_TAGS

log = logging.getLogger(__name__)


def face_nodes(V, facet_tags, n_nodes: int) -> dict[str, np.ndarray]:
    """Return the owned nodes of each box face {face: nodes}.

    Args:
        V: the displacement function space.
        facet_tags: the mesh's facet tags (box faces tagged by `FACE_TAGS`).
        n_nodes: the number of owned nodes (nodes at or above it are ghosts, dropped).
    """
    tdim = V.mesh.topology.dim
    out = {}
    for face, tag in FACE_TAGS.items():
        facets = facet_tags.indices[facet_tags.values == tag]
        nodes = dolfinx.fem.locate_dofs_topological(V, tdim - 1, facets)
        out[face] = nodes[nodes < n_nodes]
    return out


def face_dirichlet(scene, nodes_of_face: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Return the owned scalar dofs with prescribed displacement and their target values.

    ``matrix.outer = "fixed"`` holds every face at zero; each ``[[load.face]]`` prescribes
    the components it names (a later prescription of a dof wins).

    Args:
        scene: the scene.
        nodes_of_face: the owned nodes of each box face (`face_nodes`).

    Returns:
        (dofs, values): the owned scalar dofs, sorted, and their prescribed displacements,
        in R.
    """
    values: dict[int, float] = {}
    specs = []
    if scene.matrix.outer == "fixed":
        specs += [(face, (0.0, 0.0, 0.0)) for face in FACE_TAGS]
    for fl in scene.load.face:
        specs.append((fl.face, (fl.ux, fl.uy, fl.uz)))
    for face, comps in specs:
        nodes = nodes_of_face[face]
        for c, val in enumerate(comps):
            if val is None:
                continue
            for dof in 3 * nodes + c:
                values[int(dof)] = float(val)
    dofs = np.array(sorted(values), dtype=np.int64)
    return dofs, np.array([values[d] for d in dofs], dtype=float)


def scene_constraints(scene, centers: np.ndarray, comm
                      ) -> tuple[rigid.ParticleConstraints, dict[str, int]]:
    """Return the particle constraints C q = d of the scene and the clamps' x rows.

    Prescribed particles; for a stretch (or ``load.clamped``) the clamps, with their x rows
    where the scene prescribes the clamp displacement; on a floating sample the gauge rows
    that remove its rigid-body modes.

    Args:
        scene: the scene.
        centers: (N, 3) reference centres, in R.
        comm: the communicator (rank 0 warns of a gauge particle in a field).

    Returns:
        The constraints and the clamps' x rows {"left": row, "right": row} (or {"sum": row};
        empty without clamps).
    """
    cons = rigid.ParticleConstraints(len(centers))
    for pl in scene.load.particle:
        cons.prescribe(pl.index, pl.displacement, pl.rotation)
    load = scene.load
    clamp_rows: dict[str, int] = {}
    if load.kind == "stretch" or getattr(load, "clamped", False):
        disp = getattr(load, "clamp_displacement", None)
        clamp_rows = cons.add_clamps(centers, scene.clamps, x_rows=disp is not None)
        if disp is not None:
            cons.set_rhs(clamp_rows["left"], disp[0])
            cons.set_rhs(clamp_rows["right"], disp[1])
    if scene.floating:
        rows = cons.add_gauge(centers)
        if rows:
            log.info("floating sample: %s", "; ".join(cons.labels[i] for i in rows))
        mag = scene.magnetics
        if rows and np.any(mag.field) and mag.coupling != "unmag" and comm.rank == 0:
            log.warning("floating sample in a field: the gauge particle holds the net "
                        "magnetic torque M × B (hold a face or use clamps to hold it "
                        "elsewhere)")
    return cons, clamp_rows


def gauge_particle(scene, centers: np.ndarray) -> int | None:
    """The particle a floating sample is gauged by (`rigid.ParticleConstraints.add_gauge`).

    None if the scene is not floating or has no particles. In a field, that particle holds
    the sample's net magnetic torque, so the matrix around it is loaded by it.
    """
    centers = np.asarray(centers, dtype=float).reshape(-1, 3)
    if not scene.floating or not len(centers):
        return None
    return rigid.gauge_anchor(centers)


def inversion_advice(scene, centers: np.ndarray, where) -> str:
    """What to do about inverted cells at the reference points `where`.

    Next to the gauge particle of a floating sample in a field the cause is the gauge (it
    holds the sample's net magnetic torque alone), not the mesh.
    """
    p = gauge_particle(scene, centers)
    near = p is not None and any(np.linalg.norm(np.asarray(x) - centers[p]) < 2.0
                                 for x in where)
    if near and np.any(scene.magnetics.field) and scene.magnetics.coupling != "unmag":
        return (f"they are next to particle {p}, the gauge of this floating sample, which "
                "holds the sample's net magnetic torque in the field: hold the matrix "
                'instead (matrix.outer = "fixed", a [[load.face]] or clamps)')
    return "refine the mesh there or reduce the load"


def stretch_constraints(scene, centers: np.ndarray, U: np.ndarray,
                        current: rigid.ParticleConstraints
                        ) -> tuple[rigid.ParticleConstraints, dict[str, int]]:
    """Constraints of the stretch's loaded phase: each clamp's x held at its value in U.

    Replaces the equilibration's x_left + x_right = 0 (clamps free to translate relative to
    each other) by one row per clamp.

    Args:
        scene: the scene.
        centers: (N, 3) reference centres, in R.
        U: (N, 3) current particle translations, in R.
        current: the constraints so far; prescriptions keep their current values from them.

    Returns:
        The constraints and the clamps' x rows {"left": row, "right": row}.
    """
    cons = rigid.ParticleConstraints(len(centers))
    for pl in scene.load.particle:
        cons.prescribe(pl.index, pl.displacement, pl.rotation)
    clamp_rows = cons.add_clamps(centers, scene.clamps, x_rows=True)
    for side, row in clamp_rows.items():
        p0 = int(scene.clamps[side][0])
        cons.set_rhs(row, float(U[p0, 0]))
    for i, v in enumerate(current.rhs[:len(cons.rhs)]):
        if not current.labels[i].startswith("clamp"):
            cons.set_rhs(i, v)  # prescriptions keep their current values
    return cons, clamp_rows


def magnetic_terms(mag, centers: np.ndarray, comm) -> tuple[list, bool]:
    """The particle terms of the magnetic coupling, and whether the moments fix later.

    unmag: nothing (no term, no moment unknowns). cov-aligned: dipoles, Zeeman and WCA with
    moments fixed to the particle frames, all along +x initially (`magnetics.CovMagnetics`,
    no extra unknowns). free: the moment directions are 2N extra unknowns
    (`magnetics.FreeMoments`), starting from ``magnetics.initial`` ("search":
    `magnetics.search_directions` at the reference positions, on rank 0, broadcast).
    cov-alternating: as free until the moments are fixed to the frames after the free
    equilibration (paper Sec. III): the second value is then True. Every term starts
    without field.

    Args:
        mag: the scene's ``magnetics`` section.
        centers: (N, 3) reference centres, in R.
        comm: the communicator (the direction search runs on rank 0).
    """
    n = len(centers)
    if mag.coupling == "unmag" or n == 0:
        return [], False
    if mag.coupling == "cov-aligned":
        dirs = np.tile([1.0, 0.0, 0.0], (n, 1))
        return [magnetics.CovMagnetics(centers, dirs, mag.moment)], False
    if mag.initial == "search":
        dirs = None
        if comm.rank == 0:
            dirs, energies = magnetics.search_directions(centers, mag.moment,
                                                         starts=mag.starts, seed=mag.seed)
            log.info("initial moments: lowest dipole energy %.6g of %d starts (%s)",
                     min(energies), len(energies), ", ".join(f"{e:.4g}" for e in energies))
        dirs = comm.bcast(dirs, root=0)
    else:
        dirs = np.tile([1.0, 0.0, 0.0], (n, 1))
    return ([magnetics.FreeMoments(centers, dirs, mag.moment)],
            mag.coupling == "cov-alternating")
