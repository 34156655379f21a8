"""Tests of ferrofem.scene: parsing, validation, random chains, clamps, hashes, round trip."""

import dataclasses
import itertools

import numpy as np
import pytest

from ferrofem.scene import (
    Chains,
    FaceLoad,
    Load,
    Magnetics,
    Matrix,
    MeshOptions,
    Particle,
    ParticleLoad,
    Scene,
    SceneError,
    Solver,
    load_scene,
    load_scene_string,
    scene_from_dict,
)

PAPER = scene_from_dict({"chains": {}})


def chain_toml(n, x0=2.0, y=5.2, z=5.2, spacing=2.5):
    """TOML of an explicit chain of ``n`` particles along x."""
    return "".join(f"[[particle]]\ncenter = [{x0 + k * spacing}, {y}, {z}]\n" for k in range(n))


def test_defaults():
    """One particle and the documented defaults, with far_size and min_axis_distance resolved."""
    scene = load_scene_string("[[particle]]\ncenter = [5.0, 5.2, 5.2]")
    assert scene == Scene(particles=(Particle((5.0, 5.2, 5.2)),))
    assert scene.chains is None
    assert scene.matrix == Matrix((22.5, 10.4, 10.4), 0.495, 1.0, "free")
    assert scene.magnetics == Magnetics("unmag", 10.0, (0.0, 0.0, 0.0))
    assert scene.mesh == MeshOptions(0.35, 0.35, 1, 1, 4.0, 10)
    assert scene.mesh.far_size == 0.35  # None resolves to size
    assert scene.load == Load("relax", (), (), 1.5, 0.01, 1)
    assert scene.solver == Solver((), "direct", 50, 1e-9, 1e-10)
    assert scene.centers.shape == (1, 3) and scene.centers.dtype == np.float64
    assert Chains().min_axis_distance == 2.5
    assert Chains(gap=1.0).min_axis_distance == 3.0


@pytest.mark.parametrize("text", ["", "[matrix]\nsize = [5.0, 5.0, 5.0]\nouter = \"fixed\""])
def test_a_scene_without_particles_or_face_loads_is_refused(text):
    """An empty file, or a box with nothing in it and nothing prescribed, has nothing to do."""
    with pytest.raises(SceneError, match="nothing to simulate"):
        load_scene_string(text)
    # a particle-less box with a prescribed face is a scene (the homogeneous block); held
    # by that face alone (outer = "free") it could still move rigidly: refused
    held = text + '\n[[load.face]]\nface = "x1"\nux = 0.01\n'
    if "fixed" in text:
        assert load_scene_string(held).particles == ()
    else:
        with pytest.raises(SceneError, match=r"3 rigid motion\(s\) of the sample free "
                                             r"\(translation along y, translation along z, "
                                             r"rotation about x\)"):
            load_scene_string(held)
        rollers = held + ''.join(f'[[load.face]]\nface = "{f}"\nu{f[0]} = 0.0\n'
                                 for f in ("x0", "y0", "z0"))
        assert load_scene_string(rollers).particles == ()


def test_lame_parameters():
    """μ and λ against hand values."""
    m = Matrix(poisson_ratio=0.3, youngs_modulus=1.0)
    assert m.mu == pytest.approx(1 / 2.6, rel=1e-15)  # E / (2 (1 + ν))
    assert m.lam == pytest.approx(0.3 / (1.3 * 0.4), rel=1e-15)  # E ν / ((1 + ν)(1 - 2ν))
    assert Matrix(poisson_ratio=0.25, youngs_modulus=2.5).mu == pytest.approx(1.0)
    assert Matrix(poisson_ratio=0.25, youngs_modulus=2.5).lam == pytest.approx(1.0)


ONE = "[[particle]]\ncenter = [5.0, 5.2, 5.2]\n"  # the least a scene needs


def test_ints_accepted_for_floats_and_vectors_become_tuples():
    """Ints pass as floats, vectors are stored as float tuples, floats do not pass as ints."""
    scene = load_scene_string(ONE + "[matrix]\nsize = [22, 10, 10]\nyoungs_modulus = 2\n")
    assert scene.matrix.size == (22.0, 10.0, 10.0)
    assert all(type(v) is float for v in scene.matrix.size)
    assert type(scene.matrix.youngs_modulus) is float
    assert Particle(center=np.array([5, 5.2, 5.2])).center == (5.0, 5.2, 5.2)
    with pytest.raises(SceneError, match="mesh.degree"):
        load_scene_string(ONE + "[mesh]\ndegree = 2.0\n")


def test_petsc_options_inline_table():
    """PETSc options become sorted string pairs; a leading '-' is an error."""
    scene = load_scene_string(
        ONE + '[solver]\npetsc = { snes_rtol = 1e-10, snes_monitor = true, pc_type = "lu", '
        "ksp_max_it = 5 }\n"
    )
    assert scene.solver.petsc == (
        ("ksp_max_it", "5"),
        ("pc_type", "lu"),
        ("snes_monitor", "true"),
        ("snes_rtol", "1e-10"),
    )
    hash(scene)  # hashable: petsc is stored as a tuple
    with pytest.raises(SceneError, match="solver.petsc.-snes_rtol"):
        load_scene_string('[solver]\npetsc = { "-snes_rtol" = 1e-10 }\n')


def full_explicit_scene():
    """A scene that sets every key to a non-default value."""
    text = (
        "[matrix]\nsize = [20.0, 8.0, 9.0]\npoisson_ratio = 0.45\nyoungs_modulus = 2.0\n"
        'outer = "fixed"\n'
        + chain_toml(3, x0=3.0, y=4.0, z=4.5)
        + '[magnetics]\ncoupling = "cov-alternating"\nmoment = 4.0\nfield = [0.0, 0.1, 0.0]\n'
        "[mesh]\nsize = 0.3\nfar_size = 1.2\ndegree = 2\ngeometry_order = 2\n"
        "grading_distance = 3.0\nalgorithm = 1\n"
        '[load]\nkind = "relax"\n'
        "[[load.particle]]\nindex = 0\ndisplacement = [0.01, 0.0, 0.0]\n"
        "rotation = [0.0, 0.0, 0.1]\n"
        "[[load.particle]]\nindex = 2\nforce = [1.0, 0.0, 0.0]\ntorque = [0.0, 0.5, 0.0]\n"
        '[[load.face]]\nface = "x1"\nux = 0.5\n'
        '[solver]\npetsc = { snes_rtol = 1e-10, snes_monitor = true, "pc_type" = "lu" }\n'
        'linear = "iterative"\nmax_it = 20\nrtol = 1e-8\natol = 1e-12\n'
    )
    return load_scene_string(text)


@pytest.mark.parametrize("make", [full_explicit_scene, lambda: PAPER,
                                  lambda: Scene(particles=(Particle((5.0, 5.2, 5.2)),))])
def test_toml_round_trip(make):
    """to_toml then load_scene_string gives an equal scene."""
    scene = make()
    text = scene.to_toml()
    again = load_scene_string(text)
    assert again == scene
    assert again.to_dict() == scene.to_dict()
    assert again.scene_hash() == scene.scene_hash()
    assert again.geometry_hash() == scene.geometry_hash()
    assert load_scene_string(again.to_toml()) == scene


def test_round_trip_keeps_values():
    """The parsed values and the resolved dict hold what the file says."""
    scene = full_explicit_scene()
    assert scene.load.particle[0] == ParticleLoad(0, (0.01, 0, 0), (0, 0, 0.1), None, None)
    assert scene.load.particle[1] == ParticleLoad(2, None, None, (1, 0, 0), (0, 0.5, 0))
    assert scene.load.face == (FaceLoad("x1", ux=0.5),)
    d = scene.to_dict()
    assert d["mesh"]["far_size"] == 1.2
    assert d["solver"]["petsc"] == {"pc_type": "lu", "snes_monitor": "true", "snes_rtol": "1e-10"}
    assert "chains" not in d and len(d["particle"]) == 3
    paper = PAPER.to_dict()
    assert len(paper["particle"]) == 96 and paper["chains"]["min_axis_distance"] == 2.5


def test_load_scene_file(tmp_path):
    """load_scene reads a file and prefixes errors with its path."""
    path = tmp_path / "scene.toml"
    path.write_text(chain_toml(2))
    assert len(load_scene(path).particles) == 2
    path.write_text("[mesh]\nsise = 0.3\n")
    with pytest.raises(SceneError, match=r"scene\.toml: mesh\.sise: unknown key"):
        load_scene(path)
    path.write_text("[mesh\n")
    with pytest.raises(SceneError, match="invalid TOML"):
        load_scene(path)


def test_seed_reproducible():
    """The same seed gives identical centres, another seed different ones."""
    a = scene_from_dict({"chains": {"seed": 7}})
    b = scene_from_dict({"chains": {"seed": 7}})
    c = scene_from_dict({"chains": {"seed": 8}})
    np.testing.assert_array_equal(a.centers, b.centers)
    assert not np.allclose(a.centers, c.centers)
    assert a.geometry_hash() == b.geometry_hash() != c.geometry_hash()


def test_chain_stream_pinned():
    """The centres of a seed are part of the scene format: scene files must reproduce."""
    np.testing.assert_allclose(
        PAPER.centers[0], [3.0041030679865424, 6.33308948360653, 8.899902259467943], atol=1e-12
    )


@pytest.mark.parametrize("seed", range(1, 21))
def test_paper_chains(seed):
    """The paper's 20 samples: 12 chains of 8, spacing 2.5, margins, no overlap."""
    scene = PAPER if seed == 1 else scene_from_dict({"chains": {"seed": seed}})
    c, size = scene.centers, np.array(scene.matrix.size)
    assert c.shape == (96, 3)
    ids = scene.chain_ids
    np.testing.assert_array_equal(ids, np.repeat(np.arange(12), 8))
    # No overlap, and no gap thinner than the chain gap (which exceeds mesh.size).
    dist = np.linalg.norm(c[:, None] - c[None], axis=2)[np.triu_indices(96, 1)]
    assert dist.min() >= 2.5 - 1e-12
    # Surface-to-wall distance at least wall_margin on every wall.
    assert (c - 1).min() >= 0.25 - 1e-12
    assert (size - c - 1).min() >= 0.25 - 1e-12
    for k in range(12):
        chain = c[ids == k]
        np.testing.assert_allclose(np.diff(chain[:, 0]), 2.5, rtol=0, atol=1e-12)
        assert np.ptp(chain[:, 1]) == 0 and np.ptp(chain[:, 2]) == 0
        assert 1.25 <= chain[0, 0] <= 1.25 + 2.5  # shift in [0, max_shift]
        assert chain[-1, 0] + 1 + 0.25 <= 22.5 + 1e-9
    axes = c[::8, 1:]
    axis_dist = [np.linalg.norm(p - q) for p, q in itertools.combinations(axes, 2)]
    assert min(axis_dist) >= 2.5
    clamps = scene.clamps
    np.testing.assert_array_equal(clamps["left"], np.arange(0, 96, 8))
    np.testing.assert_array_equal(clamps["right"], np.arange(7, 96, 8))


def test_chains_cannot_be_placed():
    """Too many chains for the cross-section is an error, not a hang."""
    with pytest.raises(SceneError, match="chains: could not place 30 chains.*larger box"):
        scene_from_dict({"chains": {"count": 30}})
    # Passes the area bound but jams: at most 4 axes fit in a 3.5 x 3.5 square at distance 2.5.
    with pytest.raises(SceneError, match="could not place 5 chains"):
        scene_from_dict({"matrix": {"size": [22.5, 6.0, 6.0]}, "chains": {"count": 5}})


def test_chains_must_fit_along_x():
    """A chain longer than the box is an error naming chains and matrix.size."""
    with pytest.raises(SceneError, match=r"chains: .*matrix\.size\[0\] = 22"):
        scene_from_dict({"matrix": {"size": [22.0, 10.4, 10.4]}, "chains": {}})
    # The paper's chains fit exactly with max_shift 2.5; any more does not.
    with pytest.raises(SceneError, match="chains"):
        scene_from_dict({"chains": {"max_shift": 2.6}})


def test_clamps_single_explicit_chain():
    """An explicit chain of 8 is clamped at its ends."""
    scene = load_scene_string(chain_toml(8))
    np.testing.assert_array_equal(scene.chain_ids, np.zeros(8))
    np.testing.assert_array_equal(scene.clamps["left"], [0])
    np.testing.assert_array_equal(scene.clamps["right"], [7])


def test_clamps_two_chains_and_order():
    """Chains are grouped by (y, z) in order of first appearance, clamped by x."""
    # Chain A at (3, 3) listed with decreasing x, chain B at (7, 7), a lone particle, then
    # one more particle of chain A.
    text = (
        chain_toml(3, x0=9.0, y=3.0, z=3.0, spacing=-2.5)
        + chain_toml(2, x0=4.0, y=7.0, z=7.0)
        + chain_toml(1, x0=15.0, y=7.0, z=3.0)
        + chain_toml(1, x0=12.0, y=3.0, z=3.0)
    )
    scene = load_scene_string(text)
    np.testing.assert_array_equal(scene.chain_ids, [0, 0, 0, 1, 1, 2, 0])
    np.testing.assert_array_equal(scene.clamps["left"], [2, 3])  # smallest x of each chain
    np.testing.assert_array_equal(scene.clamps["right"], [6, 4])


def test_explicit_clamps_override_chains():
    """Particles with clamp set are exactly the clamps."""
    text = chain_toml(4).replace("center = [4.5", 'clamp = "left"\ncenter = [4.5', 1)
    text = text.replace("center = [7.0", 'clamp = "right"\ncenter = [7.0', 1)
    scene = load_scene_string(text + '[load]\nkind = "stretch"\n')
    np.testing.assert_array_equal(scene.clamps["left"], [1])
    np.testing.assert_array_equal(scene.clamps["right"], [2])


def test_stretch_with_chain_is_valid():
    """A stretch of one explicit chain of two is valid."""
    scene = load_scene_string(chain_toml(2) + '[load]\nkind = "stretch"\n')
    assert scene.load.kind == "stretch"


def test_pure_matrix_block_is_valid():
    """A scene without particles is valid."""
    scene = load_scene_string('[load]\n[[load.face]]\nface = "x1"\nux = 0.5\n'
                              '[[load.face]]\nface = "x0"\nux = 0.0\nuy = 0.0\nuz = 0.0\n')
    assert scene.particles == () and scene.load.face[0].ux == 0.5


ONE = "[[particle]]\ncenter = [5.0, 5.2, 5.2]\n"

BAD_SCENES = [
    (
        "[[particle]]\ncenter = [5.0, 5.2, 5.2]\n[[particle]]\ncenter = [6.5, 5.2, 5.2]\n",
        r"particle\[0\] and particle\[1\] overlap: centre distance 1.5",
    ),
    (
        "[[particle]]\ncenter = [5.0, 5.2, 5.2]\n[[particle]]\ncenter = [7.2, 5.2, 5.2]\n",
        r"particle\[0\] and particle\[1\]: surface gap 0.2 is thinner than mesh.size",
    ),
    ("[[particle]]\ncenter = [0.5, 5.2, 5.2]\n", r"particle\[0\].*outside the box.*x0"),
    ("[[particle]]\ncenter = [5.0, 5.2, 30.0]\n", r"particle\[0\].*outside the box.*z1"),
    ("[[particle]]\ncenter = [5.0, 1.1, 5.2]\n", r"particle\[0\].*too close to wall y0"),
    ("[matrix]\npoisson_ratio = 0.5\n", "matrix.poisson_ratio = 0.5 needs mesh.formulation"),
    ("[matrix]\npoisson_ratio = 0.6\n", r"matrix.poisson_ratio = 0.6: must be <= 0.5"),
    ("[matrix]\npoisson_ratio = -1.0\n", "matrix.poisson_ratio"),
    ("[matrix]\nyoungs_modulus = 0\n", "matrix.youngs_modulus = 0: must be > 0"),
    ("[matrix]\nsize = [10.0, -1.0, 10.0]\n", "matrix.size"),
    ('[matrix]\nouter = "clamped"\n', "matrix.outer"),
    (ONE + "[mesh]\nsize = 1.2\n", "mesh.size = 1.2: must be smaller than the particle radius 1"),
    ("[mesh]\nsize = 0\n", "mesh.size"),
    ("[mesh]\nsize = 0.3\nfar_size = 0.2\n", "mesh.far_size"),
    ("[mesh]\ndegree = 3\n", "mesh.degree"),
    ("[mesh]\ngeometry_order = 3\n", "mesh.geometry_order"),
    ("[mesh]\nalgorithm = 2\n", "mesh.algorithm"),
    ("[mesh]\nsise = 0.3\n", r"mesh.sise: unknown key \(known: size, far_size"),
    ("[meshes]\nsize = 0.3\n", "meshes: unknown key"),
    ("particles = []\n", "particles: unknown key"),
    ('[[particle]]\ncenter = [5.0, 5.2, 5.2]\ncolour = "red"\n', r"particle\[0\].colour: unknown"),
    ('[[particle]]\nclamp = "left"\n', r"particle\[0\].center: missing"),
    ('[[particle]]\ncenter = [5.0, 5.2, 5.2]\nclamp = "middle"\n', r"particle\[0\].clamp"),
    ("[[particle]]\ncenter = [5.0, 5.2]\n", r"particle\[0\].center"),
    ("[magnetics]\nfield = [0.0, 1.0]\n", "magnetics.field"),
    ('[magnetics]\nmoment = "ten"\n', "magnetics.moment"),
    ('[magnetics]\ncoupling = "glued"\n', "magnetics.coupling"),
    ("[magnetics]\ncoupling = 1\n", "magnetics.coupling"),
    ("[magnetics]\nmoment = nan\n", "magnetics.moment"),
    ('[load]\nkind = "stretch"\n', 'load.kind = "stretch": needs particles in both'),
    (ONE + '[load]\nkind = "stretch"\n', "stretch"),
    ('[load]\nkind = "shear"\n', "load.kind"),
    ("[load]\nmax_strain = 0\n", "load.max_strain"),
    ("[load]\nstep = 2.0\nmax_strain = 1.5\n", "load.step = 2: must be <= load.max_strain"),
    ("[load]\nstep = 0\n", "load.step"),
    ("[load]\ncycles = 0\n", "load.cycles"),
    ('[load]\n[[load.face]]\nface = "x2"\nux = 0.1\n', r"load.face\[0\].face"),
    ('[load]\n[[load.face]]\nface = "x1"\n', "load.face"),
    (
        '[load]\n[[load.face]]\nface = "x1"\nux = 0.1\n[[load.face]]\nface = "x1"\nuy = 0.0\n',
        "load.face",
    ),
    (
        ONE + "[load]\n[[load.particle]]\nindex = 1\nforce = [1.0, 0.0, 0.0]\n",
        r"load.particle\[0\].index = 1: out of range",
    ),
    (
        ONE + "[load]\n[[load.particle]]\nindex = 0\nforce = [1.0, 0.0, 0.0]\n"
        "displacement = [0.1, 0.0, 0.0]\n",
        "displacement and force are exclusive",
    ),
    (
        ONE + "[load]\n[[load.particle]]\nindex = 0\ntorque = [1.0, 0.0, 0.0]\n"
        "rotation = [0.1, 0.0, 0.0]\n",
        "rotation and torque are exclusive",
    ),
    (
        ONE + "[load]\n[[load.particle]]\nindex = 0\nforce = [1.0, 0.0]\n",
        r"load.particle\[0\].force",
    ),
    (ONE + "[load]\n[[load.particle]]\nindex = 0\nspeed = 1.0\n", r"load.particle\[0\].speed"),
    (ONE + "[chains]\n", "mutually exclusive"),
    ("[chains]\ncount = 0\n", "chains.count"),
    ("[chains]\nlength = 0\n", "chains.length"),
    ("[chains]\ngap = -0.1\n", "chains.gap"),
    ("[chains]\nmin_axis_distance = 1.5\n", "chains.min_axis_distance"),
    ("[chains]\nseed = 1.5\n", "chains.seed"),
    ("[chains]\ncolor = 1\n", "chains.color: unknown key"),
    ("[chains]\ngap = 0.2\n", "thinner than mesh.size"),
    ('[solver]\nlinear = "magic"\n', "solver.linear"),
    ("[solver]\nmax_it = 0\n", "solver.max_it"),
    ("[solver]\npetsc = 3\n", "solver.petsc"),
    ('[solver]\nlinear = "iterative"\npetsc = { mat_mumps_icntl_14 = 60 }\n',
     "solver.petsc.*mat_mumps_icntl_14.*MUMPS controls"),
    ("matrix = 3\n", "matrix: must be a table"),
]


@pytest.mark.parametrize(("text", "message"), BAD_SCENES)
def test_bad_scene(text, message):
    """Every invalid scene raises SceneError naming the offending key."""
    with pytest.raises(SceneError, match=message):
        load_scene_string(text)


def test_scene_error_is_value_error():
    """SceneError is a ValueError."""
    assert issubclass(SceneError, ValueError)


def test_geometry_hash():
    """The mesh cache key follows the geometry and mesh sizes, nothing else."""
    scene = load_scene_string(chain_toml(3))
    h = scene.geometry_hash()
    assert len(h) == 16 and int(h, 16) >= 0
    mesh = scene.mesh
    assert scene.replace(mesh=dataclasses.replace(mesh, size=0.3)).geometry_hash() != h
    assert scene.replace(mesh=dataclasses.replace(mesh, far_size=1.0)).geometry_hash() != h
    assert scene.replace(mesh=dataclasses.replace(mesh, geometry_order=2)).geometry_hash() != h
    assert scene.replace(mesh=dataclasses.replace(mesh, algorithm=1)).geometry_hash() != h
    assert scene.replace(matrix=Matrix(size=(22.5, 10.4, 11.0))).geometry_hash() != h
    moved = load_scene_string(chain_toml(3, x0=2.5))
    assert moved.geometry_hash() != h
    # Not part of the mesh: element degree, magnetics, material, load, solver.
    assert scene.replace(mesh=dataclasses.replace(mesh, degree=2)).geometry_hash() == h
    assert scene.replace(magnetics=Magnetics(coupling="free", moment=3.0)).geometry_hash() == h
    assert scene.replace(matrix=Matrix(poisson_ratio=0.3)).geometry_hash() == h
    assert scene.replace(load=Load(kind="stretch")).geometry_hash() == h
    # Rounding to 12 decimals hides round-off in the centres.
    nudged = Particle(center=(2.0 + 1e-14, 5.2, 5.2))
    assert scene.replace(particles=(nudged, *scene.particles[1:])).geometry_hash() == h


def test_scene_hash():
    """The scene hash follows every resolved value."""
    scene = load_scene_string(chain_toml(3))
    assert len(scene.scene_hash()) == 16
    assert scene.replace(mesh=MeshOptions(degree=2)).scene_hash() != scene.scene_hash()
    assert scene.replace(magnetics=Magnetics(moment=3.0)).scene_hash() != scene.scene_hash()
    assert load_scene_string(chain_toml(3)).scene_hash() == scene.scene_hash()


def test_apply_field_default_keeps_the_hash_of_runs_made_before_it():
    """Keys added later (apply_field, energy, formulation, volume_tol): default, same hash."""
    from ferrofem.scene import _hash

    scene = load_scene_string(chain_toml(3))
    d = scene.to_dict()
    assert d["magnetics"].pop("apply_field") == "ramp"
    assert d["matrix"].pop("energy") == "paper"
    assert d["mesh"].pop("formulation") == "displacement"
    assert d["solver"].pop("volume_tol") == 1e-10
    assert "gap_size" not in d["mesh"] and "switch_fire_rtol" not in d["solver"]
    assert scene.scene_hash() == _hash(d)
    mixed = scene.replace(mesh={**scene.to_dict()["mesh"], "degree": 2,
                                "formulation": "mixed"})
    assert mixed.scene_hash() != scene.replace(mesh={**scene.to_dict()["mesh"],
                                                     "degree": 2}).scene_hash()
    assert mixed.geometry_hash() == scene.replace(mesh={**scene.to_dict()["mesh"],
                                                        "degree": 2}).geometry_hash()
    fire = scene.replace(magnetics=Magnetics(apply_field="fire"))
    assert fire.scene_hash() != scene.scene_hash()
    assert load_scene_string(fire.to_toml()).magnetics.apply_field == "fire"
    with pytest.raises(SceneError, match="magnetics.apply_field"):
        load_scene_string('[magnetics]\napply_field = "jump"\n')


def test_switch_fire_rtol_reaches_the_solver_options():
    """`solver.switch_fire_rtol`: into `SolverOptions`, the hash, and refused outside (0, 1)."""
    from ferrofem.options import SolverOptions

    scene = load_scene_string(chain_toml(3))
    assert SolverOptions.from_scene(scene).switch_fire_rtol is None
    early = load_scene_string(chain_toml(3) + "\n[solver]\nswitch_fire_rtol = 1e-5\n")
    assert SolverOptions.from_scene(early).switch_fire_rtol == 1e-5
    assert early.scene_hash() != scene.scene_hash()
    assert load_scene_string(early.to_toml()).solver.switch_fire_rtol == 1e-5
    for bad in ("0.0", "1.0", "-1e-3"):
        with pytest.raises(SceneError, match="solver.switch_fire_rtol"):
            load_scene_string(f"[solver]\nswitch_fire_rtol = {bad}\n")


def test_replace_revalidates_and_regenerates():
    """Scene.replace validates again and regenerates chains."""
    scene = load_scene_string(chain_toml(3))
    with pytest.raises(SceneError, match="mesh.size = 1.2"):
        scene.replace(mesh=MeshOptions(size=1.2))
    with pytest.raises(SceneError, match="unknown scene section"):
        scene.replace(meshes=MeshOptions())
    assert scene.replace(mesh={"size": 0.25}).mesh.far_size == 0.25
    other = PAPER.replace(chains=Chains(seed=2))
    assert other.chains.seed == 2 and not np.allclose(other.centers, PAPER.centers)
    explicit = PAPER.replace(particles=scene.particles)
    assert explicit.chains is None and len(explicit.particles) == 3
    with pytest.raises(SceneError, match="mutually exclusive"):
        Scene(particles=scene.particles, chains=Chains())


def test_frozen_and_hashable():
    """Scenes are immutable and hashable."""
    with pytest.raises(dataclasses.FrozenInstanceError):
        PAPER.mesh = MeshOptions()  # type: ignore[misc]
    assert hash(PAPER) == hash(load_scene_string(PAPER.to_toml()))
    assert PAPER.centers is not PAPER.centers  # a fresh array: callers cannot corrupt the scene
