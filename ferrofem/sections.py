"""The sections of a scene: validated, frozen dataclasses, one per TOML table.

Each section (`Matrix`, `Particle`, `Chains`, `Magnetics`, `MeshOptions`, `ParticleLoad`,
`FaceLoad`, `Load`, `Solver`) normalises and checks its fields on construction with the
converters of its schema (`build_section`); every failure raises `SceneError` naming the key
(``section.key = value: requirement``). docs/scenes.md lists every key.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Particle radius; lengths are measured in R.
RADIUS = 1.0

FACES = ("x0", "x1", "y0", "y1", "z0", "z1")
COUPLINGS = ("free", "cov-aligned", "cov-alternating", "unmag")
#: gmsh Mesh.Algorithm3D values: 1 Delaunay, 3 initial mesh only, 4 Frontal, 7 MMG3D, 9 R-tree,
#: 10 HXT.
GMSH_ALGORITHMS_3D = (1, 3, 4, 7, 9, 10)


class SceneError(ValueError):
    """An invalid scene; the message names the offending key."""


# --- converters: (value, key) -> normalised value, idempotent -------------------------------


def fmt(value: Any) -> str:
    """Formats a value as it would appear in TOML, for error messages."""
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple | np.ndarray):
        return "[" + ", ".join(fmt(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {fmt(v)}" for k, v in value.items()) + "}"
    return repr(value) if not isinstance(value, float) else f"{value:g}"


def _float(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise SceneError(f"{key} = {fmt(value)}: must be a number")
    if not math.isfinite(value):
        raise SceneError(f"{key} = {fmt(value)}: must be finite")
    return float(value)


def _int(value: Any, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise SceneError(f"{key} = {fmt(value)}: must be an integer")
    return int(value)


def _vec3(value: Any, key: str) -> tuple[float, float, float]:
    if not isinstance(value, list | tuple | np.ndarray) or len(value) != 3:
        raise SceneError(f"{key} = {fmt(value)}: must be a list of 3 numbers")
    return tuple(_float(v, f"{key}[{i}]") for i, v in enumerate(value))


def _bool(value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise SceneError(f"{key} = {fmt(value)}: must be true or false")
    return value


def _pair(value: Any, key: str) -> tuple[float, float]:
    if not isinstance(value, list | tuple | np.ndarray) or len(value) != 2:
        raise SceneError(f"{key} = {fmt(value)}: must be a list of 2 numbers")
    return tuple(_float(v, f"{key}[{i}]") for i, v in enumerate(value))


def _choice(*options: Any) -> Callable[[Any, str], Any]:
    def convert(value: Any, key: str) -> Any:
        if all(isinstance(o, int) for o in options):
            value = _int(value, key)
        if isinstance(value, bool) or value not in options:
            known = ", ".join(fmt(o) for o in options)
            raise SceneError(f"{key} = {fmt(value)}: must be one of {known}")
        return value

    return convert


def _optional(convert: Callable[[Any, str], Any]) -> Callable[[Any, str], Any]:
    return lambda value, key: None if value is None else convert(value, key)


#: a MUMPS control among the PETSc options (names without prefix): mat_mumps_icntl_14, …
MUMPS_CONTROL = re.compile(r"mat_mumps_(icntl|cntl)_(\d+)")


def _petsc(value: Any, key: str) -> tuple[tuple[str, str], ...]:
    """PETSc options from an inline table or (key, value) pairs, as sorted string pairs."""
    if isinstance(value, Mapping):
        items = list(value.items())
    elif isinstance(value, list | tuple) and all(
        isinstance(p, list | tuple) and len(p) == 2 for p in value
    ):
        items = [tuple(p) for p in value]
    else:
        raise SceneError(f"{key} = {fmt(value)}: must be a table of PETSc options")
    pairs: dict[str, str] = {}
    for name, val in items:
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_]+", name):
            raise SceneError(
                f"{key}.{name}: PETSc option names are letters, digits and '_' "
                "(no leading '-', no prefix)"
            )
        if name in pairs:
            raise SceneError(f"{key}.{name}: given twice")
        if isinstance(val, bool):
            pairs[name] = "true" if val else "false"
        elif isinstance(val, int | float | str):
            pairs[name] = val if isinstance(val, str) else repr(val)
        else:
            raise SceneError(f"{key}.{name} = {fmt(val)}: must be a string, number or boolean")
    return tuple(sorted(pairs.items()))


def check(ok: bool, key: str, value: Any, requirement: str) -> None:
    """Raise `SceneError` ``key = value: requirement`` unless `ok`.

    Args:
        ok: whether the requirement is met.
        key: the scene key checked (e.g. ``matrix.size``).
        value: its value, shown in the message.
        requirement: what the value must satisfy, in words.

    Raises:
        SceneError: `ok` is false.
    """
    if not ok:
        raise SceneError(f"{key} = {fmt(value)}: {requirement}")


def _coerce(obj: Any, prefix: str) -> None:
    """Normalises the fields of a frozen section dataclass in place with its schema."""
    for name, convert in _SCHEMAS[type(obj)].items():
        object.__setattr__(obj, name, convert(getattr(obj, name), f"{prefix}.{name}"))


# --- sections -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Matrix:
    """The elastic matrix: a box [0, Lx] x [0, Ly] x [0, Lz] of neo-Hookean material.

    Attributes:
        size: Box edge lengths (Lx, Ly, Lz) in R.
        poisson_ratio: Poisson ratio ν, -1 < ν ≤ 0.5; ν = 0.5 (incompressible) needs
            ``mesh.formulation = "mixed"``.
        youngs_modulus: Young's modulus E, the unit of stress.
        outer: Boundary condition on the box faces, "free" (traction free) or "fixed".
        energy: The stored energy: "paper" (the paper's Eq. 1, finite at J → 0) or "log"
            (μ/2 (I₁ − 3) − μ ln J + λ/2 ln² J, infinite at J → 0: no cell can invert).
    """

    size: tuple[float, float, float] = (22.5, 10.4, 10.4)
    poisson_ratio: float = 0.495
    youngs_modulus: float = 1.0
    outer: str = "free"
    energy: str = "paper"

    def __post_init__(self) -> None:
        _coerce(self, "matrix")
        check(min(self.size) > 0, "matrix.size", self.size, "edge lengths must be positive")
        nu = self.poisson_ratio
        check(nu > -1, "matrix.poisson_ratio", nu, "must be > -1")
        check(nu <= 0.5, "matrix.poisson_ratio", nu, "must be <= 0.5")
        check(self.youngs_modulus > 0, "matrix.youngs_modulus", self.youngs_modulus, "must be > 0")

    @property
    def mu(self) -> float:
        """Shear modulus μ = E / (2 (1 + ν))."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def lam(self) -> float:
        """First Lamé parameter λ = E ν / ((1 + ν)(1 - 2ν))."""
        nu = self.poisson_ratio
        if nu >= 0.5:
            return math.inf
        return self.youngs_modulus * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))


@dataclass(frozen=True)
class Particle:
    """A rigid sphere of radius R = 1.

    Attributes:
        center: Reference centre in R.
        clamp: "left" or "right" to put the particle in that clamp of a stretch, or None.
    """

    center: tuple[float, float, float]
    clamp: str | None = None

    def __post_init__(self) -> None:
        _coerce(self, "particle")


@dataclass(frozen=True)
class Chains:
    """The paper's random chains of particles along x (Sec. II; docs/theory.md, "Meshes").

    Attributes:
        count: Number of chains.
        length: Particles per chain.
        gap: Surface-to-surface gap between neighbours in a chain (centre distance 2 + gap).
        wall_margin: Smallest surface-to-wall distance.
        max_shift: Each chain is shifted along x by U(0, max_shift).
        seed: Seed of ``numpy.random.default_rng``.
        min_axis_distance: Smallest distance between two chain axes in the yz plane;
            None resolves to 2 + gap.
    """

    count: int = 12
    length: int = 8
    gap: float = 0.5
    wall_margin: float = 0.25
    max_shift: float = 2.5
    seed: int = 1
    min_axis_distance: float | None = None

    def __post_init__(self) -> None:
        _coerce(self, "chains")
        if self.min_axis_distance is None:
            object.__setattr__(self, "min_axis_distance", 2.0 * RADIUS + self.gap)
        for name in ("count", "length"):
            check(getattr(self, name) >= 1, f"chains.{name}", getattr(self, name), "must be >= 1")
        for name in ("gap", "wall_margin", "max_shift", "seed"):
            check(getattr(self, name) >= 0, f"chains.{name}", getattr(self, name), "must be >= 0")
        check(
            self.min_axis_distance >= 2.0 * RADIUS,
            "chains.min_axis_distance",
            self.min_axis_distance,
            "must be >= 2 (chains closer than that overlap)",
        )


@dataclass(frozen=True)
class Magnetics:
    """Magnetic moments and the external field.

    Attributes:
        coupling: "free", "cov-aligned", "cov-alternating" or "unmag" (paper Sec. II).
        moment: Magnitude of every particle's moment, in m0.
        field: External field B, in B0. It is switched on after the moments are set up and
            equilibrated without it (paper Sec. III), as `apply_field` says.
        apply_field: "ramp" (default): by continuation from zero, a saddle at the end escaped
            (`Ferrogel.ramp_field`); "fire": at once, then FIRE and Newton re-equilibrate, as
            the paper does (`Ferrogel.switch_field`). The two can end in different minima.
        initial: Initial moment directions of the free and cov-alternating couplings:
            "search" (default) takes the lowest dipole energy, at the reference positions, of
            `starts` seeded random orientations and the all-+x one, each minimised over the
            moment directions alone; "x" starts with every moment along +x. cov-aligned always
            starts along +x.
        starts: Number of random starts of the "search" (0: only the all-+x start).
        seed: Seed of the random starts (numpy PCG64).
    """

    coupling: str = "unmag"
    moment: float = 10.0
    field: tuple[float, float, float] = (0.0, 0.0, 0.0)
    apply_field: str = "ramp"
    initial: str = "search"
    starts: int = 8
    seed: int = 1

    def __post_init__(self) -> None:
        _coerce(self, "magnetics")
        check(self.moment >= 0, "magnetics.moment", self.moment, "must be >= 0")
        check(self.starts >= 0, "magnetics.starts", self.starts, "must be >= 0")


@dataclass(frozen=True)
class MeshOptions:
    """Mesh and element options.

    Attributes:
        size: Element size at the particle surfaces, in R; smaller than R.
        far_size: Element size far from the particles (None resolves to ``size``).
        degree: Displacement element degree, 1 or 2.
        geometry_order: gmsh element order, 1 or 2 (curved quadratic tetrahedra).
        grading_distance: Distance from the particle surfaces over which the element size grows
            from ``size`` to ``far_size``.
        algorithm: gmsh ``Mesh.Algorithm3D`` (1 Delaunay, 4 Frontal, 7 MMG3D, 9 R-tree, 10 HXT).
        formulation: "displacement" (Π integrated pointwise; locks as ν → 0.5) or "mixed" (P2
            displacement with a cell-wise constant pressure, condensed; needs degree 2).
        gap_size: Element size in the gaps between neighbouring particles (surface gap below
            1 R, ``meshing.GAP_REGION``); None: no gap refinement (``size`` there as elsewhere).
    """

    size: float = 0.35
    far_size: float | None = None
    degree: int = 1
    geometry_order: int = 1
    grading_distance: float = 4.0
    algorithm: int = 10
    formulation: str = "displacement"
    gap_size: float | None = None

    def __post_init__(self) -> None:
        _coerce(self, "mesh")
        if self.far_size is None:
            object.__setattr__(self, "far_size", self.size)
        check(self.size > 0, "mesh.size", self.size, "must be > 0")
        check(
            self.far_size >= self.size,
            "mesh.far_size",
            self.far_size,
            f"must be >= mesh.size = {self.size:g}",
        )
        check(
            self.grading_distance > 0, "mesh.grading_distance", self.grading_distance, "must be > 0"
        )
        check(
            self.formulation != "mixed" or self.degree == 2,
            "mesh.formulation",
            self.formulation,
            "needs mesh.degree = 2 (P1 with a constant pressure locks)",
        )
        if self.gap_size is not None:
            check(
                0 < self.gap_size <= self.size,
                "mesh.gap_size",
                self.gap_size,
                f"must be > 0 and <= mesh.size = {self.size:g}",
            )


@dataclass(frozen=True)
class ParticleLoad:
    """A prescription on one particle (``[[load.particle]]``).

    Attributes:
        index: 0-based particle index.
        displacement: Prescribed translation in R (exclusive with ``force``).
        rotation: Prescribed rotation vector in radians (exclusive with ``torque``).
        force: Applied external force in F0.
        torque: Applied external torque in F0 R.
    """

    index: int
    displacement: tuple[float, float, float] | None = None
    rotation: tuple[float, float, float] | None = None
    force: tuple[float, float, float] | None = None
    torque: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        _coerce(self, "load.particle")
        where = f"load.particle (index = {self.index})"
        check(self.index >= 0, "load.particle.index", self.index, "must be >= 0")
        if self.displacement is not None and self.force is not None:
            raise SceneError(f"{where}: displacement and force are exclusive")
        if self.rotation is not None and self.torque is not None:
            raise SceneError(f"{where}: rotation and torque are exclusive")
        if all(getattr(self, k) is None for k in ("displacement", "rotation", "force", "torque")):
            raise SceneError(f"{where}: gives none of displacement, rotation, force, torque")


@dataclass(frozen=True)
class FaceLoad:
    """Prescribed displacement components on a box face (``[[load.face]]``).

    Attributes:
        face: "x0", "x1", "y0", "y1", "z0" or "z1": the face x = 0, x = Lx, ...
        ux: Prescribed x displacement, or None (free); likewise ``uy`` and ``uz``.
        uy: Prescribed y displacement or None.
        uz: Prescribed z displacement or None.
    """

    face: str
    ux: float | None = None
    uy: float | None = None
    uz: float | None = None

    def __post_init__(self) -> None:
        _coerce(self, "load.face")
        if self.ux is None and self.uy is None and self.uz is None:
            raise SceneError(f"load.face (face = {fmt(self.face)}): gives none of ux, uy, uz")


@dataclass(frozen=True)
class Load:
    """What is done to the scene.

    Attributes:
        kind: "relax" (one equilibrium) or "stretch" (the paper's clamp protocol).
        particle: Per-particle prescriptions.
        face: Per-face prescribed displacements.
        max_strain: Strain ΔL/L0 at the turning point of a stretch.
        step: Initial strain increment (adaptive afterwards).
        cycles: Number of loading + unloading cycles.
        clamped: For "relax": apply the paper's clamp constraints (Sec. II) to the clamp
            particles (always on for "stretch").
        clamp_displacement: For "relax" with clamps: prescribed x displacements (left, right)
            of the two clamps, in R; omitted: the clamps translate freely along x relative to
            each other (their mean x is held).
    """

    kind: str = "relax"
    particle: tuple[ParticleLoad, ...] = ()
    face: tuple[FaceLoad, ...] = ()
    max_strain: float = 1.5
    step: float = 0.01
    cycles: int = 1
    clamped: bool = False
    clamp_displacement: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        _coerce(self, "load")
        check(self.max_strain > 0, "load.max_strain", self.max_strain, "must be > 0")
        check(self.step > 0, "load.step", self.step, "must be > 0")
        check(
            self.step <= self.max_strain,
            "load.step",
            self.step,
            f"must be <= load.max_strain = {self.max_strain:g}",
        )
        check(self.cycles >= 1, "load.cycles", self.cycles, "must be >= 1")
        check(
            self.clamp_displacement is None or self.clamped or self.kind == "stretch",
            "load.clamp_displacement",
            self.clamp_displacement,
            "needs load.clamped = true",
        )
        faces = [f.face for f in self.face]
        for name in set(faces):
            if faces.count(name) > 1:
                raise SceneError(f"load.face: face {fmt(name)} is given more than once")


@dataclass(frozen=True)
class Solver:
    """Nonlinear solver options.

    Attributes:
        petsc: PETSc options as sorted (name, value) string pairs, names without '-' and prefix.
        linear: "direct" or "iterative" linear solver.
        max_it: Maximum number of Newton iterations.
        rtol: Relative tolerance of the residual.
        atol: Absolute tolerance of the reduced residual.
        method: "newton" (PETSc SNES, the default) or "fire" (the FIRE minimiser of Bitzek
            et al. 2006 on the same reduced energy and gradient, as the paper used; slow,
            for comparison). Both stop at the same tolerances rtol/atol on ‖r_z‖₂.
        fire_dt_max: FIRE's largest time step (the paper's Δt_max = 0.01; unit masses).
        fire_max_steps: FIRE steps per solve before it gives up.
        allow_inverted: Accept converged states with inverted cells (det F ≤ 0), as the
            paper did (Sec. II: "the inversion of individual tetrahedra" may occur in extreme
            deformations; its energy, Eq. 1, stays finite there). Off by default: such a
            state is refused and the step cut. When on, steps.csv counts them per step
            (``inverted_cells``); non-finite states are refused either way.
        chord_max_it: Chord iterations per load step before full Newton: Newton steps with
            the factorisation of K_z that the stability check made at the last accepted
            state, instead of a fresh assembly and factorisation each. They stop at the same
            rtol/atol, so the equilibrium is the same. When the residual falls by less than
            30 % in an iteration, or at the rate seen would not reach the tolerance within
            chord_max_it, K_z is refactorised at the best iterate (twice at most), then Newton
            finishes. One costs a residual and a triangular solve, some 1/20 of a Newton
            iteration. 0: Newton only.
        lbfgs_max_it: L-BFGS iterations where the chord iterations stall, before Newton,
            with the kept factorisation as the initial inverse Hessian (only where it is
            positive definite; no chord refreshes then); each costs a triangular solve and a
            residual. Also in the saddle escape. Unset: the default of `SolverOptions.lbfgs_max_it`;
            0: chord refreshes and Newton, as before.
        switch_fire_rtol: Where the field is switched on at once (``magnetics.apply_field =
            "fire"``), FIRE stops at this residual relative to its first and Newton polishes
            to rtol/atol. Unset: FIRE to rtol (the paper's way; `SolverOptions.switch_fire_rtol`).
        volume_tol: At ν = 0.5 (mixed form), the largest cell volume change |δ̄_e| a solve
            accepts: the cell pressures are updated and the state re-minimised until it holds
            (docs/theory.md, "Incompressible: ν = 0.5").
    """

    petsc: tuple[tuple[str, str], ...] = ()
    linear: str = "direct"
    max_it: int = 50
    rtol: float = 1e-9
    atol: float = 1e-10
    method: str = "newton"
    fire_dt_max: float = 0.01
    fire_max_steps: int = 200000
    allow_inverted: bool = False
    chord_max_it: int = 50
    lbfgs_max_it: int | None = None  # (None: not in the scene hash; the default applies)
    volume_tol: float = 1e-10
    switch_fire_rtol: float | None = None  # (None: not in the scene hash)

    def __post_init__(self) -> None:
        _coerce(self, "solver")
        check(self.max_it >= 1, "solver.max_it", self.max_it, "must be >= 1")
        check(self.rtol >= 0, "solver.rtol", self.rtol, "must be >= 0")
        check(self.atol >= 0, "solver.atol", self.atol, "must be >= 0")
        check(self.fire_dt_max > 0, "solver.fire_dt_max", self.fire_dt_max, "must be > 0")
        check(self.chord_max_it >= 0, "solver.chord_max_it", self.chord_max_it, "must be >= 0")
        check(self.lbfgs_max_it is None or self.lbfgs_max_it >= 0, "solver.lbfgs_max_it",
               self.lbfgs_max_it, "must be >= 0")
        check(self.volume_tol > 0, "solver.volume_tol", self.volume_tol, "must be > 0")
        check(self.switch_fire_rtol is None or 0 < self.switch_fire_rtol < 1,
               "solver.switch_fire_rtol", self.switch_fire_rtol, "must lie in (0, 1)")
        check(self.fire_max_steps >= 1, "solver.fire_max_steps", self.fire_max_steps,
               "must be >= 1")
        check(
            self.rtol > 0 or self.atol > 0,
            "solver.atol",
            self.atol,
            "solver.rtol and solver.atol cannot both be 0",
        )
        opts = dict(self.petsc)
        mumps = [k for k in opts if MUMPS_CONTROL.fullmatch(k)]
        check(not mumps or self.linear == "direct"
               or opts.get("pc_factor_mat_solver_type") == "mumps", "solver.petsc",
               ", ".join(mumps), 'sets MUMPS controls, which need solver.linear = "direct"')


def table_array(cls: type) -> Callable[[Any, str], tuple]:
    """The converter of an array of tables ([[key]]) into a tuple of `cls` sections."""
    def convert(value: Any, key: str) -> tuple:
        if not isinstance(value, list | tuple):
            raise SceneError(f"{key}: must be an array of tables ([[{key}]])")
        return tuple(
            v if isinstance(v, cls) else build_section(cls, v, f"{key}[{i}]")
            for i, v in enumerate(value)
        )

    return convert



# fmt: off
_SCHEMAS: dict[type, dict[str, Callable[[Any, str], Any]]] = {
    Matrix: {"size": _vec3, "poisson_ratio": _float, "youngs_modulus": _float,
             "outer": _choice("free", "fixed"), "energy": _choice("paper", "log")},
    Particle: {"center": _vec3, "clamp": _optional(_choice("left", "right"))},
    Chains: {"count": _int, "length": _int, "gap": _float, "wall_margin": _float,
             "max_shift": _float, "seed": _int, "min_axis_distance": _optional(_float)},
    Magnetics: {"coupling": _choice(*COUPLINGS), "moment": _float, "field": _vec3,
                "apply_field": _choice("ramp", "fire"), "initial": _choice("search", "x"),
                "starts": _int, "seed": _int},
    MeshOptions: {"size": _float, "far_size": _optional(_float), "degree": _choice(1, 2),
                  "geometry_order": _choice(1, 2), "grading_distance": _float,
                  "algorithm": _choice(*GMSH_ALGORITHMS_3D),
                  "formulation": _choice("displacement", "mixed"),
                  "gap_size": _optional(_float)},
    ParticleLoad: {"index": _int, "displacement": _optional(_vec3), "rotation": _optional(_vec3),
                   "force": _optional(_vec3), "torque": _optional(_vec3)},
    FaceLoad: {"face": _choice(*FACES), "ux": _optional(_float), "uy": _optional(_float),
               "uz": _optional(_float)},
    Load: {"kind": _choice("relax", "stretch"), "particle": table_array(ParticleLoad),
           "face": table_array(FaceLoad), "max_strain": _float, "step": _float, "cycles": _int,
           "clamped": _bool, "clamp_displacement": _optional(_pair)},
    Solver: {"petsc": _petsc, "linear": _choice("direct", "iterative"), "max_it": _int,
             "rtol": _float, "atol": _float, "method": _choice("newton", "fire"),
             "fire_dt_max": _float, "fire_max_steps": _int, "allow_inverted": _bool,
             "chord_max_it": _int, "lbfgs_max_it": _optional(_int), "volume_tol": _float,
             "switch_fire_rtol": _optional(_float)},
}
# fmt: on


def build_section(cls: type, table: Any, prefix: str) -> Any:
    """Builds a section dataclass from a TOML table, naming ``prefix.key`` in every error.

    Args:
        cls: the section dataclass (a key of the schemas).
        table: the TOML table; an instance of `cls` is returned as it is.
        prefix: the section's key in the scene (e.g. ``load.face[0]``).

    Raises:
        SceneError: the table is not a table, has an unknown key, lacks a required one, or a
            value fails its conversion or check.
    """
    if isinstance(table, cls):
        return table
    if not isinstance(table, Mapping):
        raise SceneError(f"{prefix}: must be a table, not {fmt(table)}")
    schema = _SCHEMAS[cls]
    for key in table:
        if key not in schema:
            raise SceneError(f"{prefix}.{key}: unknown key (known: {', '.join(schema)})")
    for f in dataclasses.fields(cls):
        if f.default is dataclasses.MISSING and f.name not in table:
            raise SceneError(f"{prefix}.{f.name}: missing (required)")
    return cls(**{key: schema[key](value, f"{prefix}.{key}") for key, value in table.items()})


