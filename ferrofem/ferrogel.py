"""`Ferrogel`: a scene's model, its nonlinear solver and its continuation, joined.

The object scripts and the protocol hold. It builds the discretisation the scene asks for
(`ferrofem.model.DisplacementModel`), the `NonlinearSolver` over it and the `Continuation`
that drives both, all with one `SolverOptions`. The model's state and outputs (``z``, ``q``,
``energy()``, ``particle_reactions()``, ``clamp_forces()``, …) are read through the
`Ferrogel` as its own attributes; the solve and the continuation are its methods.
"""

from __future__ import annotations

from mpi4py import MPI

from . import rigid
from .continuation import Continuation
from .model import DisplacementModel
from .nonlinear import NonlinearSolver, SolveRecord
from .options import SolverOptions


class Ferrogel:
    """Matrix with rigid particles: model, nonlinear solver and continuation of a scene.

    Args:
        scene: a validated `ferrofem.scene.Scene`.
        comm: MPI communicator (the mesh is distributed over it).
        constraints: particle constraints C q = d; default: those of the scene's load.
        mesh: optionally a prebuilt (mesh, cell_tags, facet_tags, info) tuple.
        petsc_options: further PETSc options (without prefix) over the scene's.
        mesh_path: the ``.msh`` file to read instead of the cache's.
        options: the solver options; default `SolverOptions.from_scene(scene)`.
    """

    def __init__(self, scene, comm: MPI.Comm, constraints: rigid.ParticleConstraints | None = None,
                 mesh=None, petsc_options: dict[str, str] | None = None, mesh_path=None,
                 options: SolverOptions | None = None):
        self.options = options if options is not None else SolverOptions.from_scene(scene)
        self.model = DisplacementModel(scene, comm, constraints, mesh=mesh, mesh_path=mesh_path)
        self.solver = NonlinearSolver(self.model, self.options, petsc_options)
        self.continuation = Continuation(self.model, self.solver, self.options)

    def __getattr__(self, name: str):
        # only called for names the Ferrogel itself lacks: the model's state and outputs
        if name in ("model", "solver", "continuation", "options"):
            raise AttributeError(name)
        return getattr(self.model, name)

    @property
    def records(self) -> list[SolveRecord]:
        """Every nonlinear solve so far."""
        return self.solver.records

    @property
    def snes(self):
        """The Newton stage's PETSc SNES (made at the first use)."""
        return self.solver.newton.ensure()

    # ------------------------------------------------------------------ solving
    def solve(self, **kwargs) -> SolveRecord:
        """Minimise the energy from the current state (`NonlinearSolver.solve`)."""
        return self.solver.solve(**kwargs)

    def set_line_search(self, kind: str) -> None:
        """Newton's line search for later solves ("bt" or "basic")."""
        self.solver.set_line_search(kind)

    def step_load(self, dir_values, d, solve: bool = True) -> SolveRecord | None:
        """Move the prescriptions and re-equilibrate (`Continuation.step_load`).

        Args:
            dir_values: the new values of the prescribed face dofs, in R.
            d: the new right-hand sides of the particle constraints, one per row.
            solve: whether the nonlinear solve follows the tangent predictor.

        Returns:
            The nonlinear solve's record, or None when `solve` is False.
        """
        return self.continuation.step_load(dir_values, d, solve)

    def relax(self, min_fraction: float = 1.0 / 256) -> list[SolveRecord]:
        """Reach the scene's prescriptions (`Continuation.relax`)."""
        return self.continuation.relax(min_fraction)

    def ramp_moments(self) -> list[SolveRecord]:
        """Switch the moments on by continuation (`Continuation.ramp_moments`)."""
        return self.continuation.ramp_moments()

    def ramp_field(self, B=None) -> list[SolveRecord]:
        """Ramp the external field to B (`Continuation.ramp_field`)."""
        return self.continuation.ramp_field(B)

    def switch_field(self, B=None, fire_rtol: float | None = None) -> list[SolveRecord]:
        """Switch the field on at once, FIRE then Newton (`Continuation.switch_field`)."""
        return self.continuation.switch_field(B, fire_rtol)

    def equilibrate(self, setup=None, save=None, fire_v=None) -> list[SolveRecord]:
        """The paper's set-up sequence (`Continuation.equilibrate`; saved and continued)."""
        return self.continuation.equilibrate(setup, save, fire_v)

    def destroy(self) -> None:
        """Destroy the PETSc objects of solver, continuation and model (collective)."""
        self.solver.destroy()
        self.continuation.destroy()
        self.model.destroy()
