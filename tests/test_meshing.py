"""Tests of ferrofem.meshing: geometry, tags, size grading, cache, quality, dolfinx loading.

Tolerances for the faceted sphere (geometry order 1): a flat triangle of edge h inscribed in
the unit sphere has circumradius ρ = h/√3 and lies below the sphere by (ρ² − r²)/2 at
distance r from its centre; the mean of r² over an equilateral triangle is ρ²/4, so the mean
depth is 3ρ²/8 = h²/8. The hole therefore loses the volume fraction ≈ 3·h²/8 (3.4 % at
h = 0.3) and the area fraction ≈ h²/4 (2.3 %). The bound 5 % allows surface edges ~20 %
longer than the requested size. Quadratic (order 2) geometry has an O(h⁴) error: we require
it to be at least 5× more accurate (measured: > 100×).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

from mpi4py import MPI

import dolfinx
import ufl
from dolfinx import fem

import numpy as np
import pytest

from ferrofem import meshing
from ferrofem.distribute import load_mesh
from ferrofem.meshing import (
    FACE_TAGS,
    MATRIX_TAG,
    MeshError,
    build_mesh,
    mesh_file,
    mesh_summary,
    particle_tag,
)
from ferrofem.scene import scene_from_dict

SPHERE_VOLUME = 4.0 * math.pi / 3.0
SPHERE_AREA = 4.0 * math.pi


def scene_dict(size, centers, h, far=None, grading=2.0, order=1, algorithm=10):
    """Return the dict of a Scene with a fixed outer boundary and the given mesh options."""
    d = {
        "matrix": {"size": [float(x) for x in size], "outer": "fixed"},
        "particle": [{"center": [float(x) for x in c]} for c in centers],
        "mesh": {"size": h, "far_size": far if far is not None else h,
                 "grading_distance": grading, "geometry_order": order,
                 "algorithm": algorithm},
    }
    if not centers:  # a box alone has nothing to simulate unless a face is prescribed
        d["load"] = {"face": [{"face": "x1", "ux": 0.0}]}
    return d


def make_scene(*args, **kwargs):
    """Return the Scene of :func:`scene_dict`."""
    return scene_from_dict(scene_dict(*args, **kwargs))


@pytest.fixture(scope="module", autouse=True)
def mesh_dir(tmp_path_factory):
    """Keep every mesh of this module in a temporary cache directory."""
    path = tmp_path_factory.mktemp("meshes")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FERROFEM_MESH_DIR", str(path))
        yield path


def integrate(mesh, form):
    """Assemble a scalar form and sum over ranks."""
    return mesh.comm.allreduce(fem.assemble_scalar(fem.form(form)), op=MPI.SUM)


# Box 5 × 5 × 5, one sphere in the centre, size 0.3 at the sphere growing to 1.0.
SPHERE_BOX = (5.0, 5.0, 5.0)
SPHERE_CENTER = (2.5, 2.5, 2.5)


@pytest.fixture(scope="module")
def sphere_meshes(mesh_dir):
    """Load the single-sphere mesh for geometry order 1 and 2; return measured quantities."""
    out = {}
    for order in (1, 2):
        scene = make_scene(SPHERE_BOX, [SPHERE_CENTER], 0.3, far=1.0, grading=1.5, order=order)
        mesh, cell_tags, facet_tags, info = load_mesh(scene, MPI.COMM_WORLD)
        ds = ufl.Measure("ds", domain=mesh, subdomain_data=facet_tags)
        out[order] = {
            "mesh": mesh, "cell_tags": cell_tags, "facet_tags": facet_tags, "info": info,
            "volume": integrate(mesh, fem.Constant(mesh, 1.0) * ufl.dx),
            "area": integrate(mesh, fem.Constant(mesh, 1.0) * ds(particle_tag(0))),
            "faces": {name: integrate(mesh, fem.Constant(mesh, 1.0) * ds(tag))
                      for name, tag in FACE_TAGS.items()},
        }
    return out


def test_sphere_volume(sphere_meshes):
    """The matrix volume is box − 4π/3 up to the faceting error of the sphere."""
    box = np.prod(SPHERE_BOX)
    err = {o: (box - sphere_meshes[o]["volume"]) / SPHERE_VOLUME - 1.0 for o in (1, 2)}
    # Inscribed facets make the hole smaller (matrix bigger): negative, of size 3h²/8.
    assert -0.05 < err[1] < 0.0
    assert abs(err[2]) * 5 < abs(err[1])


def test_sphere_area(sphere_meshes):
    """The surface tagged particle_0 has area ≈ 4π; quadratic geometry is much better."""
    err = {o: sphere_meshes[o]["area"] / SPHERE_AREA - 1.0 for o in (1, 2)}
    assert -0.05 < err[1] < 0.0
    assert abs(err[2]) * 5 < abs(err[1])


def test_box_face_areas(sphere_meshes):
    """Flat faces are exact: every box face area equals its analytic value."""
    lx, ly, lz = SPHERE_BOX
    exact = {"x0": ly * lz, "x1": ly * lz, "y0": lx * lz, "y1": lx * lz,
             "z0": lx * ly, "z1": lx * ly}
    for order in (1, 2):
        for name, area in sphere_meshes[order]["faces"].items():
            assert area == pytest.approx(exact[name], rel=1e-10), (order, name)


def test_tags_present(sphere_meshes):
    """Cells carry MATRIX_TAG; facets carry all face tags and the particle tag."""
    for order in (1, 2):
        data = sphere_meshes[order]
        mesh = data["mesh"]
        owned = mesh.topology.index_map(3).size_local
        tags = data["cell_tags"]
        assert np.all(tags.values == MATRIX_TAG)
        assert mesh.comm.allreduce(np.count_nonzero(tags.indices < owned),
                                   op=MPI.SUM) == data["info"].cells
        assert mesh.topology.index_map(3).size_global == data["info"].cells
        values = set(np.concatenate(mesh.comm.allgather(data["facet_tags"].values)).tolist())
        assert values == set(FACE_TAGS.values()) | {particle_tag(0)}


def test_particles_matched_to_their_surfaces(mesh_dir):
    """Each particle tag sits on the sphere around that particle's own centre."""
    centers = [(2.0, 2.5, 2.5), (4.5, 2.5, 2.5), (7.0, 2.0, 3.0)]
    scene = make_scene((9.0, 5.0, 5.0), centers, 0.5, far=1.0)
    mesh, _, facet_tags, _ = load_mesh(scene, MPI.COMM_WORLD)
    for i, c in enumerate(centers):
        facets = facet_tags.indices[facet_tags.values == particle_tag(i)]
        mid = dolfinx.mesh.compute_midpoints(mesh, 2, facets)
        r = np.linalg.norm(mid - np.array(c), axis=1)
        assert len(r) > 0
        assert np.all(np.abs(r - 1.0) < 0.1), i


def test_quality_and_summary(sphere_meshes):
    """HXT gives reasonable tets; the summary reports cells and the file."""
    for order in (1, 2):
        info = sphere_meshes[order]["info"]
        assert info.quality_min > 0.1
        assert 0.5 < info.quality_mean <= 1.0
        text = mesh_summary(info)
        assert str(info.cells) in text and str(info.path) in text
        assert len(text.splitlines()) <= 2


def test_tet_quality_reference():
    """Mean ratio is 1 for a regular tetrahedron, scale invariant, → 0 for a flat one."""
    regular = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
    flat = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 1e-9]], dtype=float)
    q = meshing.tet_quality(np.stack([regular, 7.3 * regular + 2.0, flat]))
    assert q[0] == pytest.approx(1.0, rel=1e-12)
    assert q[1] == pytest.approx(1.0, rel=1e-12)
    assert q[2] < 1e-5


def test_size_grading(mesh_dir):
    """Graded meshes are fine at the sphere, coarse far away, and cheaper than uniform ones."""
    size, far, grading = 0.3, 1.2, 2.0
    box, center = (10.0, 5.0, 5.0), (2.5, 2.5, 2.5)
    graded = make_scene(box, [center], size, far=far, grading=grading)
    uniform = make_scene(box, [center], size)
    mesh, _, facet_tags, info = load_mesh(graded, MPI.COMM_WORLD)
    uniform_info = build_mesh(uniform) if MPI.COMM_WORLD.rank == 0 else None
    uniform_info = MPI.COMM_WORLD.bcast(uniform_info, root=0)
    assert info.cells * 2 < uniform_info.cells

    # Edges of the triangles on the particle surface.
    mesh.topology.create_connectivity(2, 1)
    f2e = mesh.topology.connectivity(2, 1)
    facets = facet_tags.indices[facet_tags.values == particle_tag(0)]
    edges = np.unique(np.concatenate([f2e.links(f) for f in facets])).astype(np.int32)
    near = dolfinx.cpp.mesh.h(mesh._mesh, 1, edges)
    # Edges well outside the graded zone.
    mesh.topology.create_entities(1)
    n_edges = mesh.topology.index_map(1).size_local
    all_edges = np.arange(n_edges, dtype=np.int32)
    mid = dolfinx.mesh.compute_midpoints(mesh, 1, all_edges)
    far_edges = all_edges[np.linalg.norm(mid - center, axis=1) > 1.0 + grading + 1.0]
    far_h = dolfinx.cpp.mesh.h(mesh._mesh, 1, far_edges)

    comm = mesh.comm
    near_mean = comm.allreduce(near.sum(), op=MPI.SUM) / comm.allreduce(len(near), op=MPI.SUM)
    far_mean = comm.allreduce(far_h.sum(), op=MPI.SUM) / comm.allreduce(len(far_h), op=MPI.SUM)
    assert near_mean == pytest.approx(size, rel=0.3)
    assert far_mean == pytest.approx(far, rel=0.3)
    assert far_mean > 2.0 * near_mean


def test_gap_refinement(mesh_dir):
    """mesh.gap_size: the edges in the 0.5 R gaps of a chain of three are as asked.

    Measured in the necks |x − x_mid| < 0.25, ρ < 0.5 between neighbours: with size 0.35 and
    gap_size 0.2 the mean edge there is that of a uniform mesh of size 0.2 (gmsh's sizes give
    mean tetrahedron edges of about 1.4 times the size in either case) within 15 %, and under
    half of the unrefined mesh's; the cache key changes with gap_size alone.
    """
    box, centers = (9.0, 4.0, 4.0), [(2.0, 2.0, 2.0), (4.5, 2.0, 2.0), (7.0, 2.0, 2.0)]
    base = scene_dict(box, centers, 0.35, far=1.0)

    def neck_edges(mesh_options):
        sc = scene_from_dict({**base, "mesh": {**base["mesh"], **mesh_options}})
        mesh, _, _, _ = load_mesh(sc, MPI.COMM_WORLD)
        mesh.topology.create_entities(1)
        edges = np.arange(mesh.topology.index_map(1).size_local, dtype=np.int32)
        mid = dolfinx.mesh.compute_midpoints(mesh, 1, edges)
        rho = np.hypot(mid[:, 1] - 2.0, mid[:, 2] - 2.0)
        neck = edges[((np.abs(mid[:, 0] - 3.25) < 0.25) | (np.abs(mid[:, 0] - 5.75) < 0.25))
                     & (rho < 0.5)]
        h = dolfinx.cpp.mesh.h(mesh._mesh, 1, neck)
        comm = mesh.comm
        return (comm.allreduce(h.sum(), op=MPI.SUM) / comm.allreduce(len(h), op=MPI.SUM),
                sc.geometry_hash())

    plain, key_plain = neck_edges({})
    gap, key_gap = neck_edges({"gap_size": 0.2})
    uniform, _ = neck_edges({"size": 0.2, "far_size": 0.2})
    assert gap == pytest.approx(uniform, rel=0.15), (gap, uniform)
    assert gap < 0.5 * plain, (gap, plain)
    assert key_gap != key_plain
    # gap_size unset keeps the key of meshes cached before the option existed
    assert "gap_size" not in make_scene(box, centers, 0.35, far=1.0).to_dict()["mesh"]


def test_cache(mesh_dir):
    """A second build is a cache hit; the key changes with the size; force rebuilds."""
    scene = make_scene((4.0, 4.0, 4.0), [(2.0, 2.0, 2.0)], 0.6)
    path = mesh_file(scene)
    assert path.parent == mesh_dir
    assert path.name == f"ferrogel-{scene.geometry_hash()}.msh"
    first = build_mesh(scene)
    assert not first.cached and first.path == path and path.exists()
    second = build_mesh(scene)
    assert second.cached
    assert (second.cells, second.vertices) == (first.cells, first.vertices)
    assert second.quality_min == pytest.approx(first.quality_min)
    assert "cached" in mesh_summary(second)
    # No temporary files are left behind.
    assert not [p for p in mesh_dir.iterdir() if ".tmp-" in p.name]

    # Without the sidecar the statistics are recomputed from the file itself.
    path.with_suffix(".json").unlink()
    third = build_mesh(scene)
    assert third.cached and third.cells == first.cells
    assert third.quality_min == pytest.approx(first.quality_min)
    assert json.loads(path.with_suffix(".json").read_text())["cells"] == first.cells

    assert not build_mesh(scene, force=True).cached
    finer = make_scene((4.0, 4.0, 4.0), [(2.0, 2.0, 2.0)], 0.5)
    assert mesh_file(finer) != path


def test_cache_rebuilds_a_changed_file_of_the_same_size(mesh_dir, tmp_path, caplog):
    """A cached .msh changed after it was built (same size) is rebuilt with a warning.

    A check by size alone would use it. A run's own copy (an explicit path) is refused
    instead, naming the remedy: rebuilt, it would be another mesh than its checkpoints'. A
    sidecar from before the content hash is upgraded.
    """
    scene = make_scene((4.0, 4.0, 4.0), [(2.0, 2.0, 2.0)], 0.7)
    path = build_mesh(scene).path
    side = path.with_suffix(".json")
    old = json.loads(side.read_text())
    assert len(old["msh_sha256"]) == 64
    del old["msh_sha256"]
    side.write_text(json.dumps(old))
    assert build_mesh(scene).cached  # upgraded: the hash is added
    assert len(json.loads(side.read_text())["msh_sha256"]) == 64
    own = tmp_path / "own.msh"
    build_mesh(scene, own)
    for p in (path, own):
        data = bytearray(p.read_bytes())
        data[len(data) // 2] ^= 0xFF  # in the binary node or element block
        p.write_bytes(bytes(data))
    with caplog.at_level("WARNING", logger="ferrofem.meshing"):
        assert not build_mesh(scene).cached  # rebuilt
    assert "changed after it was built" in caplog.text
    assert build_mesh(scene).cached
    with pytest.raises(MeshError, match=r"changed after it was built.*ferrofem mesh SCENE --force"):
        build_mesh(scene, own)


def test_explicit_path(tmp_path):
    """An explicit output path is honoured and must end in .msh."""
    scene = make_scene((4.0, 4.0, 4.0), [(2.0, 2.0, 2.0)], 0.7)
    info = build_mesh(scene, tmp_path / "sub" / "m.msh")
    assert info.path == tmp_path / "sub" / "m.msh" and info.path.exists()
    with pytest.raises(MeshError):
        build_mesh(scene, tmp_path / "m.vtk")


def test_pure_matrix_block(mesh_dir):
    """Without particles the mesh is the box, with its six faces tagged."""
    scene = make_scene((3.0, 2.0, 1.0), [], 0.5)
    mesh, _, facet_tags, info = load_mesh(scene, MPI.COMM_WORLD)
    assert integrate(mesh, fem.Constant(mesh, 1.0) * ufl.dx) == pytest.approx(6.0, rel=1e-12)
    values = set(np.concatenate(mesh.comm.allgather(facet_tags.values)).tolist())
    assert values == set(FACE_TAGS.values())
    assert info.quality_min > 0.1


class UncheckedScene:
    """Stand-in with the Scene interface used by meshing, without the Scene's validation.

    Scene refuses bad geometry itself; this lets us check that meshing refuses it too.
    """

    def __init__(self, size, centers, mesh_size):
        valid = make_scene(size, [], mesh_size)
        self.matrix = valid.matrix
        self.mesh = valid.mesh
        self.centers = np.asarray(centers, dtype=float).reshape(-1, 3)

    def geometry_hash(self):
        """Return a 16-hex-digit key of the box and centres."""
        return f"{abs(hash((self.matrix.size, self.centers.tobytes()))):016x}"[:16]


@pytest.mark.parametrize("centers", [
    [(0.5, 2.0, 2.0)],  # cut by the wall x = 0
    [(6.0, 2.0, 2.0)],  # outside the box
    [(1.6, 2.0, 2.0), (2.4, 2.0, 2.0)],  # overlapping
    [(2.0, 2.0, 2.0), (2.0, 2.0, 2.0)],  # duplicated
], ids=["cut", "outside", "overlap", "duplicate"])
def test_bad_geometry_raises(centers):
    """Particles that are not complete, separate spheres inside the box are refused."""
    scene = UncheckedScene((4.0, 4.0, 4.0), centers, 0.5)
    with pytest.raises(MeshError, match=scene.geometry_hash()) as excinfo:
        build_mesh(scene)
    assert "geometry" in str(excinfo.value)
    with pytest.raises(MeshError):
        load_mesh(scene, MPI.COMM_WORLD)


def test_caller_gmsh_session_is_left_alone():
    """If the caller initialized gmsh, build_mesh neither finalizes it nor leaks options."""
    import gmsh

    gmsh.initialize(readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("caller")
        gmsh.option.setNumber("Mesh.MeshSizeMax", 7.0)
        build_mesh(make_scene((4.0, 4.0, 4.0), [(2.0, 2.0, 2.0)], 0.8), force=True)
        assert gmsh.model.getCurrent() == "caller"
        assert gmsh.option.getNumber("Mesh.MeshSizeMax") == 7.0
    finally:
        gmsh.finalize()


MPI_SCRIPT = """
import faulthandler, json, sys
faulthandler.dump_traceback_later(60, exit=True)  # a hang shows where it is
from mpi4py import MPI
import ufl
from dolfinx import fem
from ferrofem.distribute import load_mesh
from ferrofem.meshing import particle_tag
from ferrofem.scene import scene_from_dict
scene = scene_from_dict(json.loads(sys.argv[1]))
mesh, ct, ft, info = load_mesh(scene, MPI.COMM_WORLD)
comm = mesh.comm
vol = comm.allreduce(fem.assemble_scalar(fem.form(fem.Constant(mesh, 1.0) * ufl.dx)), op=MPI.SUM)
ds = ufl.Measure("ds", domain=mesh, subdomain_data=ft)
area = comm.allreduce(fem.assemble_scalar(fem.form(fem.Constant(mesh, 1.0)
                                                   * ds(particle_tag(0)))), op=MPI.SUM)
local = mesh.topology.index_map(3).size_local
assert comm.allreduce(local, op=MPI.MIN) > 0, "a rank got no cells"
import numpy as np
from dolfinx.mesh import compute_midpoints
mid = compute_midpoints(mesh, 3, np.arange(local, dtype=np.int32))
parts = comm.gather([local, float(mid.sum()), mid.min(axis=0).tolist(), mid.max(axis=0).tolist()])
if comm.rank == 0:
    print(json.dumps(parts))
    print(repr(vol), repr(area), info.cells)
"""


@pytest.mark.mpi
def test_load_mesh_two_ranks(sphere_meshes, mesh_dir):
    """Under mpirun -n 2 the distributed mesh has the serial volume and sphere area.

    Its partition is the coordinate bisection of `distribute.bisect_cells`, the same on every
    launch.
    """
    mpirun = shutil.which("mpirun")
    if mpirun is None or MPI.COMM_WORLD.size > 1:
        pytest.skip("needs mpirun and a serial pytest")
    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ, FERROFEM_MESH_DIR=str(mesh_dir),
               PYTHONPATH=os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")]))
    for order in (1, 2):
        # The same scene as the serial fixture: the same cached file is distributed.
        spec = scene_dict(SPHERE_BOX, [SPHERE_CENTER], 0.3, far=1.0, grading=1.5, order=order)
        cmd = [mpirun, "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable,
               "-c", MPI_SCRIPT, json.dumps(spec)]
        launches = []
        for _ in range(2 if order == 1 else 1):
            run = subprocess.run(cmd, env=env, stdin=subprocess.DEVNULL, capture_output=True,
                                 text=True, timeout=120)
            assert run.returncode == 0, run.stderr[-5000:]
            lines = run.stdout.strip().splitlines()
            vol, area, cells = lines[-1].split()
            launches.append(json.loads(lines[-2]))
            serial = sphere_meshes[order]
            assert float(vol) == pytest.approx(serial["volume"], rel=1e-12)
            assert float(area) == pytest.approx(serial["area"], rel=1e-12)
            assert int(cells) == serial["info"].cells
        # coordinate bisection: the ranks' cells are separated by a plane normal to an axis
        (n0, _, lo0, hi0), (n1, _, lo1, hi1) = launches[0]
        assert abs(n0 - n1) <= 1
        assert any(hi0[a] <= lo1[a] for a in range(3)), launches[0]
        # and the same partition on every launch (per-rank checkpoints rely on it; PT-SCOTCH
        # had given 3 partitions in 3 launches of the paper's sample)
        assert launches[-1] == launches[0]


BUILD_SCRIPT = """
import json, sys
from ferrofem.meshing import build_mesh
from ferrofem.scene import scene_from_dict
print(build_mesh(scene_from_dict(json.loads(sys.argv[1])), force=True).cells)
"""


def test_concurrent_builds(mesh_dir):
    """Two processes building the same mesh at once both succeed; the result is readable."""
    spec = scene_dict((4.0, 4.0, 4.0), [(2.0, 2.0, 2.0)], 0.4)
    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ, FERROFEM_MESH_DIR=str(mesh_dir),
               PYTHONPATH=os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")]))
    procs = [subprocess.Popen([sys.executable, "-c", BUILD_SCRIPT, json.dumps(spec)], env=env,
                              stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outputs = [p.communicate(timeout=120) for p in procs]
    for p, (_out, err) in zip(procs, outputs, strict=True):
        assert p.returncode == 0, err[-2000:]
    scene = scene_from_dict(spec)
    assert not [p for p in mesh_dir.iterdir() if ".tmp-" in p.name]
    info = build_mesh(scene)
    assert info.cached
    assert info.cells in {int(out.split()[-1]) for out, _ in outputs}
    mesh, _, _, _ = load_mesh(scene, MPI.COMM_WORLD)
    assert mesh.topology.index_map(3).size_global == info.cells


def test_bisect_cells_balanced_and_planar():
    """Coordinate bisection: balanced parts separated by planes.

    Parts differ by at most one cell per level and are cut across the longest extent (x for
    2 parts of a 4 × 2 × 1 block).
    """
    from ferrofem.distribute import bisect_cells

    rng = np.random.default_rng(3)
    mid = rng.random((1001, 3)) * [4.0, 2.0, 1.0]
    two = bisect_cells(mid, 2)
    assert sorted(np.bincount(two)) == [500, 501]
    assert mid[two == 0, 0].max() <= mid[two == 1, 0].min()
    four = bisect_cells(mid, 4)
    assert np.bincount(four).max() - np.bincount(four).min() <= 2
    for a, b in ((0, 1), (2, 3)):  # within each x-half (2 × 2 × 1), a cut across x or y
        assert any(mid[four == a, k].max() <= mid[four == b, k].min() for k in (0, 1))
    assert mid[np.isin(four, (0, 1)), 0].max() <= mid[np.isin(four, (2, 3)), 0].min()
    three = bisect_cells(mid, 3)
    assert sorted(np.bincount(three)) == [333, 334, 334]
    assert np.array_equal(bisect_cells(mid, 3), three)  # deterministic
