"""The reduced Newton system of matrix plus rigid particles, solved by PETSc SNES.

Unknowns z = (free matrix dofs, w): the displacement dofs that are neither on a particle
surface nor prescribed on a box face, and the reduced particle unknowns w of
`ferrofem.rigid.parametrise` (q = q_d + T w, q = (U_p, θ_p) per particle). The w block lives on
the last rank. With the prolongation P = ∂u_full/∂z (rebuilt at the current rotations):

    Π(z) = Π_e(u(z)) + Π_ext(q),    r_z = Pᵀ r_e + Tᵀ ∂Π_ext/∂q,
    K_z = Pᵀ K_e P + Tᵀ (G + ∂²Π_ext/∂q²) T,

with r_e, K_e the residual and Jacobian of the matrix energy (UFL), and G the geometric
stiffness of the rotating particles, G_p = Σ_i r_e,i · ∂²u_i/∂θ_p² (DESIGN.md §4). PETSc
forms Pᵀ K_e P in parallel, as Pᵀ(K_e P). Π_ext holds the applied loads (−F·U − T·θ) and any
further particle terms (the magnetic energy plugs in through `ParticleTerm`).

SNES runs Newton with a backtracking line search on the total energy Π (objective), with all
options under the prefix ``ferrofem_`` (defaults < scene ``[solver.petsc]`` < command line).
Every solve checks the converged reason and raises `SolveError` on failure.
"""

from __future__ import annotations

import gc
import logging
import time
from dataclasses import dataclass, field
from typing import Protocol

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc

import numpy as np

from . import elasticity, fire, rigid, rotations, stability
from .meshing import FACE_TAGS, load_mesh, particle_tag
from .scene import MUMPS_CONTROL

log = logging.getLogger(__name__)

PREFIX = "ferrofem_"

#: Inside the quadratic basin, ‖r‖ ≤ POLISH_BASIN ‖f‖₁ (ℓ1 norm of the nodal forces: the size
#: of the resultant loads, however distributed), Newton finishes with full steps (at most
#: POLISH_STEPS) because the energy can no longer resolve the line search (see `solve`).
POLISH_BASIN = 1e-6
POLISH_STEPS = 5
#: When the energy line search fails (the Newton direction of an indefinite Hessian is no
#: descent direction), phase 1 retries with K_z + μI (a descent direction once K_z + μI is
#: positive definite): μ starts at SHIFT_START·mean|diag K_z|, grows ×10 on every failed line
#: search (at most SHIFT_TRIES) and halves on every accepted step (Levenberg–Marquardt-like).
SHIFT_START = 1e-4
SHIFT_TRIES = 12
#: In phase 2, a residual that stops decreasing below ROUNDOFF_FLOOR ‖f‖₁ has reached the
#: round-off of the assembled forces: converged, even if rtol/atol asked for less.
#: The same when phase 2 has already reduced the residual by ROUNDOFF_DROP from where it
#: started: Newton went through its quadratic steps and hit the round-off of the matrix forces
#: (an absolute floor ~ eps·E·h²·√dofs that a small load can lie near).
#: And below ROUNDOFF_ABS·E·R²·√(unknowns): the first Piola stress of the neo-Hookean energy
#: sums O(E) terms that cancel at small strain (F − F⁻ᵀ), so each nodal force carries an
#: absolute round-off ~ eps·E·h² whatever the load (measured floor: 1e-14 F0 at 5e4 unknowns).
ROUNDOFF_FLOOR = 1e-11
ROUNDOFF_DROP = 1e-3
ROUNDOFF_ABS = 64 * np.finfo(float).eps
#: A chord iteration (Newton step with the kept factorisation, `solver.chord_max_it`) must cut
#: the residual by at least CHORD_RATE; else full Newton takes over from the best iterate.
#: Also when, at the rate seen, the remaining iterations would not fit into chord_max_it.
CHORD_RATE = 0.7
#: A stage of a parameter ramp (moments, field: `Ferrogel._ramp`) gets at most this many Newton
#: iterations before it is halved: a stage that far from its basin costs more than the halved
#: stages together (the paper's sample: 60 failed iterations at full moment, 4 + 10 in halves).
RAMP_STAGE_IT = 15
#: Every ramp stage starts with the descent (`Ferrogel._ramp`, `solve(descend=True)`): L-BFGS
#: with H₀ factorised at the stage's start (K_z, or K_z + σI where indefinite), refreshed
#: every DESCENT_REFRESH_IT, up to DESCENT_LBFGS_IT iterations; Newton (RAMP_STAGE_IT) only
#: finishes where it stops short, and the stage halves if that fails too. Set-ups with
#: Newton first against the descent first (benchmarks/RESULTS.md): the quick free sample at
#: B_x = 3 B0 181 Jacobians, 73 s against 54, 34 s; the paper's sample, cov⇉, 38, 278 s
#: against 3, 60 s. False: Newton first, then `_ramp_descend` for stages after the first.
RAMP_DESCENT = True
#: A load step's Newton (after its chord and L-BFGS iterations) gets at most this many
#: iterations, its shifted retries included, before the step fails and the protocol halves
#: it, as it does after more than 8 anyway. The paper sample's unmag member, seed 1, unloading
#: from 67 %: Newton took 82 iterations (97 Jacobians, 13 min) and failed; halved, the step
#: took 2 L-BFGS iterations. 41 and 51 were the most in an accepted step (of about 1500).
STEP_NEWTON_IT = 30
#: Fresh factorisations a solve's chord iterations may make where the kept one converges too
#: slowly (each costs a Jacobian assembly and a factorisation, as a Newton iteration does).
CHORD_REFRESHES = 2
#: Quasi-Newton between the chord iterations and Newton (`solver.lbfgs_max_it`, this when
#: unset): L-BFGS (Nocedal, Math. Comp. 35 (1980) 773) with the last factorisation as its
#: initial inverse Hessian H₀ = K₀⁻¹, LBFGS_MEMORY pairs, Armijo backtracking on Π (sufficient
#: decrease LBFGS_ARMIJO, at most LBFGS_BACKTRACKS halvings). Each iteration costs a
#: triangular solve and a residual instead of an assembly and a factorisation; with H₀
#: positive definite every direction is a descent direction, so it goes downhill into a
#: minimum where Newton, solving r = 0, lands on saddles as readily.
LBFGS_MAX_IT = 40
#: L-BFGS iterations of a descent re-minimisation past a fold (`Ferrogel._ramp_descend`):
#: it may have far to go downhill (the paper sample's cov⇆ member at B_x = 6 B0, 86 %
#: strain, still had ‖r‖ = 1e-2 after LBFGS_MAX_IT), so it is not cut at LBFGS_MAX_IT.
DESCENT_LBFGS_IT = 2000
#: ... and refactorises its H₀ at the state it reached every DESCENT_REFRESH_IT iterations
#: (K_z there if positive definite, else K_z + σI, as `Ferrogel._lbfgs_restart`): the H₀ of
#: the stage's start ages as the descent travels (the paper sample's free member, seed 2:
#: its equilibration's descent took 402 iterations, 6 min, with one H₀). 0: one H₀ throughout.
DESCENT_REFRESH_IT = 100
#: L-BFGS at its limit but converging steadily gets up to LBFGS_EXTEND more iterations, once,
#: when the residual's rate over its last LBFGS_RATE_WINDOW iterations projects the goal
#: within them. Newton would finish instead, at the cost of a Jacobian, a factorisation and,
#: its state being new, the stability check's factorisation after it: on the paper's sample
#: about 8 s against 0.17 s per L-BFGS iteration (the free member's steps ended "Newton 1"
#: from ‖r‖ a few times the goal).
LBFGS_EXTEND = 20
LBFGS_RATE_WINDOW = 10
#: L-BFGS that stops short of the goal (a snap-through: the kept H₀ is the previous
#: minimum's) starts again, up to this many times, from a fresh H₀ at the state it reached:
#: K_z there, or K_z + σI if that is indefinite (σ as in the saddle escape), before Newton.
#: A restart costs a Jacobian and one or two factorisations; Newton through a cascade of
#: flips took 4–11 iterations of about that cost each.
LBFGS_RESTARTS = 2
#: Where the shifts from the unstable direction's Rayleigh quotient ρ leave K_z + σI
#: indefinite (ρ underestimates the most negative eigenvalue: the quick free sample's field
#: ramp, ρ = −1.1e-3), a restart goes on from the larger of 2e-3 × mean |diag K_z| and 4×
#: the last shift, ×4 for up to FALLBACK_SHIFT_TRIES more factorisations.
FALLBACK_SHIFT_TRIES = 8
#: the stops of L-BFGS after which a fresh H₀ can help (restarts, descent refreshes)
_LBFGS_RESTARTABLE = ("limit", "no acceptable step", "no descent direction")
LBFGS_MEMORY = 8
LBFGS_ARMIJO = 1e-4
LBFGS_BACKTRACKS = 12
#: When a moment's tangent coordinate exceeds this (rad), L-BFGS folds the coordinates into
#: the references (`_rebase_moments`: the moment map degenerates at π) and restarts its
#: memory (the pairs belong to the old coordinates); H₀ stays, positive definite as before.
LBFGS_MAX_TANGENT = 1.5

#: step lengths the tangent predictor is tried at, longest first (`_safeguard_predictor`)
PREDICTOR_BACKTRACK = (1.0, 0.5, 0.25, 0.125)
#: how much larger than the unpredicted state's residual the predicted one may be: a tangent
#: step can raise the residual and still lead into the right basin (the detachment scene's
#: moment continuation needs it), so only a gross overshoot is cut
PREDICTOR_TOLERANCE = 10.0

_REASONS = {getattr(PETSc.SNES.ConvergedReason, k): k for k in dir(PETSc.SNES.ConvergedReason)
            if not k.startswith("_")}


def norms_summary(norms, head: int = 3, tail: int = 5) -> str:
    """Residual norms for a message, shortened where a record is long.

    All of up to head + tail + 2 norms, else the first `head`, "…" and the last `tail`, with
    the count (a failed solve's record can hold hundreds: chord and L-BFGS iterations first).
    """
    shown = [f"{n:.3e}" for n in norms]
    if len(shown) <= head + tail + 2:
        return ", ".join(shown)
    return (", ".join(shown[:head]) + ", …, " + ", ".join(shown[-tail:])
            + f"; {len(shown)} in all")


class SolveError(RuntimeError):
    """A nonlinear solve did not converge (the message gives PETSc's reason)."""

    def __init__(self, message: str, reason: int = 0, iterations: int = 0):
        super().__init__(message)
        self.reason = reason
        self.iterations = iterations


class ParticleTerm(Protocol):
    """An energy of the particle unknowns (e.g. the magnetic energy) for the Newton system.

    The term sees q_aug = (q, s): the 6N particle unknowns q followed by `n_extra` unknowns
    of its own (the moment directions of the free coupling), which no constraint touches.
    """

    n_extra: int

    def energy(self, q: np.ndarray) -> float:
        """Return the energy."""

    def gradient(self, q: np.ndarray) -> np.ndarray:
        """Return ∂E/∂q_aug (6N + n_extra,)."""

    def hessian(self, q: np.ndarray) -> np.ndarray:
        """Return ∂²E/∂q_aug² (6N + n_extra, 6N + n_extra), symmetric."""


@dataclass
class SolveRecord:
    """What one nonlinear solve did."""

    reason: str
    iterations: int
    residual_norms: list[float] = field(default_factory=list)
    seconds: float = 0.0
    residuals: int = 0  # gradient (residual) assemblies
    jacobians: int = 0  # Jacobian assemblies
    chord_iterations: int = 0  # steps with the kept factorisation before Newton (if any)


def default_petsc_options(linear: str, rtol: float, atol: float, max_it: int) -> dict[str, str]:
    """Return ferrofem's default PETSc options (without prefix) for a linear solver choice."""
    opts = {
        "snes_type": "newtonls",
        # backtracking on the objective (the total energy), not on the residual norm
        "snes_linesearch_type": "bt",
        "snes_rtol": str(rtol),
        "snes_atol": str(atol),
        # ‖δz‖ ≤ stol‖z‖ would declare convergence on a tiny step with a large residual
        "snes_stol": "1e-14",
        "snes_max_it": str(max_it),
        "snes_max_funcs": "100000",
    }
    if linear == "direct":
        # K_z is the Hessian of the energy, symmetric (to round-off, tested) and indefinite
        # near saddles: LDLᵀ with MUMPS's symmetric pivoting, half the work of LU
        opts.update({"ksp_type": "preonly", "pc_type": "cholesky",
                     "pc_factor_mat_solver_type": "mumps"})
    elif linear == "iterative":
        # CG with smoothed aggregation AMG; the near-nullspace (rigid body modes in z) is set
        # on the matrix. The reduced matrix is SPD at a stable minimum.
        opts.update({"ksp_type": "cg", "pc_type": "gamg", "ksp_rtol": "1e-10",
                     "ksp_max_it": "2000", "pc_gamg_threshold": "0.01"})
    else:
        raise ValueError(f"solver.linear = {linear!r}: use 'direct' or 'iterative'")
    return opts


def set_mumps_controls(ksp: PETSc.KSP, A: PETSc.Mat, opts: dict[str, str]) -> None:
    """Give the KSP's MUMPS factor of A the controls mat_mumps_icntl_K / _cntl_K in `opts`.

    PETSc reads these options only at the first factorisation, from the options database;
    ferrofem removes the options it set there once the solver is configured (so that the
    next `Ferrogel` is not given this one's), which left them unread before 2026-12-18. They
    are set on the factor matrix here instead; options given on the command line stay in the
    database, and MUMPS reads those itself.
    """
    controls = []
    for k, v in opts.items():
        m = MUMPS_CONTROL.fullmatch(k)
        if m:
            controls.append((m.group(1), int(m.group(2)), v))
    if not controls:
        return
    pc = ksp.getPC()
    if not stability.is_mumps_factor(pc):
        names = ", ".join(f"mat_mumps_{kind}_{k}" for kind, k, _ in controls)
        raise ValueError(f"[solver.petsc] sets {names}, but the linear solver is "
                         f"{pc.getType()!r}, not a MUMPS factorisation")
    ksp.setOperators(A)
    stability.set_controls(ksp, {k: int(v) for kind, k, v in controls if kind == "icntl"},
                           {k: float(v) for kind, k, v in controls if kind == "cntl"})


class Ferrogel:
    """Matrix with rigid particles: the reduced energy, its derivatives and the SNES solver.

    Args:
        scene: a validated `ferrofem.scene.Scene`.
        comm: MPI communicator (the mesh is distributed over it).
        constraints: particle constraints C q = d; default: those of the scene's load
            (prescribed particles; clamps when the scene asks for them).
        mesh: optionally a prebuilt (mesh, cell_tags, facet_tags, info) tuple.
        mesh_path: the ``.msh`` file to read instead of the cache's (`meshing.load_mesh`).
    """

    def __init__(self, scene, comm: MPI.Comm, constraints: rigid.ParticleConstraints | None = None,
                 mesh=None, petsc_options: dict[str, str] | None = None,
                 mesh_path=None):
        t0 = time.perf_counter()
        self.scene = scene
        self.comm = comm
        self.rank = comm.rank
        self.owner = comm.size - 1  # rank holding the particle unknowns w
        self.mesh, self.cell_tags, self.facet_tags, self.mesh_info = (
            mesh if mesh is not None else load_mesh(scene, comm, mesh_path))
        self.timings: dict[str, float] = {"mesh": time.perf_counter() - t0}
        msh = self.mesh
        tdim = msh.topology.dim
        msh.topology.create_connectivity(tdim - 1, tdim)
        self.V = dolfinx.fem.VectorFunctionSpace(msh, ("Lagrange", scene.mesh.degree))
        self.forms = elasticity.make_forms(self.V, scene.matrix.youngs_modulus,
                                           scene.matrix.poisson_ratio)
        self.u = self.forms.u
        self._detF = elasticity.DetF(self.u)
        im = self.V.dofmap.index_map
        self.n_nodes = im.size_local
        self.n_own = 3 * self.n_nodes
        self.row_start = 3 * im.local_range[0]
        coords = self.V.tabulate_dof_coordinates()

        # --- particles: owned surface nodes and reference arms
        self.centers = np.asarray(scene.centers, dtype=float).reshape(-1, 3)
        self.N = self.centers.shape[0]
        self.surfaces: list[rigid.SurfaceNodes] = []
        slave = np.zeros(self.n_own, dtype=bool)
        for p in range(self.N):
            facets = self.facet_tags.indices[self.facet_tags.values == particle_tag(p)]
            nodes = dolfinx.fem.locate_dofs_topological(self.V, tdim - 1, facets)
            nodes = nodes[nodes < self.n_nodes]
            self.surfaces.append(rigid.SurfaceNodes(p, nodes, coords[nodes] - self.centers[p]))
            for c in range(3):
                slave[3 * nodes + c] = True
        # the local surface nodes of all particles in one array, for `_restrict`
        sizes = np.array([s.nodes.size for s in self.surfaces], dtype=np.int64)
        self._s_rows = (np.concatenate([3 * s.nodes[:, None] + np.arange(3) for s in self.surfaces])
                        .ravel() if self.N else np.zeros(0, dtype=np.int64))
        self._s_arms = (np.concatenate([s.arms for s in self.surfaces]) if self.N
                        else np.zeros((0, 3)))
        self._s_pid = np.repeat(np.arange(self.N), sizes)
        self._s_segp = np.flatnonzero(sizes)  # particles with local nodes, and their starts
        self._s_seg = (np.cumsum(sizes) - sizes)[self._s_segp]
        counts = comm.allreduce(sizes, op=MPI.SUM)
        if self.N and np.any(counts == 0):
            raise RuntimeError(f"particles without surface nodes: {np.flatnonzero(counts == 0)}")

        # --- prescribed displacement dofs on box faces (values reached by load continuation)
        self.dir_dofs, self.dir_target = self._face_dirichlet(scene)
        if np.any(slave[self.dir_dofs]):
            raise RuntimeError("a particle surface touches a prescribed box face")
        self.dir_values = np.zeros_like(self.dir_target)  # currently applied values
        is_dir = np.zeros(self.n_own, dtype=bool)
        is_dir[self.dir_dofs] = True
        self.free = np.flatnonzero(~slave & ~is_dir)
        self.n_free = self.free.size

        # --- particle constraints and applied loads
        self.constraints = constraints if constraints is not None else self._scene_constraints()
        self.par = rigid.parametrise(self.constraints)
        # the run starts from the reference state; `relax` ramps the values to their targets
        self.d_target = np.array(self.constraints.rhs, dtype=float)
        for i in range(len(self.constraints.rhs)):
            self.constraints.set_rhs(i, 0.0)
        self.f_ext = np.zeros(6 * self.N)
        for pl in scene.load.particle:
            if pl.force is not None:
                self.f_ext[6 * pl.index:6 * pl.index + 3] = pl.force
            if pl.torque is not None:
                self.f_ext[6 * pl.index + 3:6 * pl.index + 6] = pl.torque
        self.terms: list[ParticleTerm] = []
        self.R_ref = np.tile(np.eye(3), (self.N, 1, 1))
        self.field_target = np.asarray(scene.magnetics.field, dtype=float)
        self.field = np.zeros(3)  # field currently applied (switched on by `equilibrate`)
        self.fix_moments_pending = False
        self._descent_it = None  # L-BFGS iterations of a running descent (`_ramp_descend`)
        self._lbfgs_why = ""  # why the last L-BFGS stopped short (`_lbfgs_restartable`)
        self._add_magnetics(scene.magnetics)

        # --- PETSc objects for the full system
        self.b = dolfinx.fem.petsc.create_vector(self.forms.residual)
        # K is assembled blockwise into a BAIJ matrix (block size 3) and converted into the
        # AIJ matrix K that the products and MUMPS take: dolfinx's blocked insertion into AIJ
        # searches every one of a cell's 144 entries (0.93 s on the paper's sample against
        # 0.32 s into BAIJ, and 0.12 s to convert; PETSc 3.18 has no BAIJ × AIJ product)
        self._Kb = dolfinx.fem.petsc.create_matrix(self.forms.jacobian, "baij")
        self.K = None  # (created by the first `assemble_K`)
        # work vectors, created once and destroyed collectively in `destroy` (see there)
        self._du, self._Kdu = self.b.duplicate(), self.b.duplicate()
        self.q = np.zeros(6 * self.N)
        self._JB = None  # `_jacobian_basis` of the current state
        self._P_stale = True  # P (`_update_P`) not yet at the current state
        self._petsc_options = petsc_options
        self.snes = self.A = self.Kz = self._KP = self.P = self.z = self.r = None
        self._shift = self._shift_max = 0.0
        self._chord_its = 0
        self._zwork: tuple = ()
        self._nns: list[PETSc.Vec] = []
        self.records: list[SolveRecord] = []
        self.counts = {"residual": 0, "jacobian": 0}
        self._kept = None  # (z, key, Jacobian serial) of the factorisation in _ldlt
        self._ldlt = None  # the persistent LDLᵀ KSP of `factorise`
        self._jac_serial = 0  # counts every Jacobian assembly (never reset)
        self._Hq = None  # the particle block of the last Jacobian (on the owner rank)
        self._setup_reduced()
        self.timings["setup"] = time.perf_counter() - t0
        log.info("ferrogel: %d particles, %d matrix dofs, %d reduced unknowns (%d particle)",
                 self.N, comm.allreduce(self.n_own, op=MPI.SUM), self.N_z, self.n_w)

    # ------------------------------------------------------------------ set-up helpers
    def _setup_reduced(self, u_full: np.ndarray | None = None, q_aug: np.ndarray | None = None
                       ) -> None:
        """(Re)build the reduced layout z = (free matrix dofs per rank, w on the owner rank).

        w = (w_rigid, s): the parametrised particle unknowns of `rigid.parametrise`, then the
        terms' own unknowns (moment directions). Called at set-up and when the terms change
        (cov-alternating: `fix_moments_to_frames`); then the state (u_full, q_aug) is carried over.
        """
        self._destroy_factorisation()
        comm = self.comm
        for obj in (self.snes, self.A, self.Kz, self._KP, self.P, self.z, self.r, *self._zwork,
                    *self._nns):
            if obj is not None:
                obj.destroy()
        self.snes = self.A = self.Kz = self._KP = None
        self.n_extra = int(sum(t.n_extra for t in self.terms))
        self.n_w = self.par.n_w + self.n_extra
        T = self.par.T
        self.T_aug = np.zeros((6 * self.N + self.n_extra, self.n_w))
        self.T_aug[:6 * self.N, :self.par.n_w] = T
        self.T_aug[6 * self.N:, self.par.n_w:] = np.eye(self.n_extra)
        n_loc = self.n_free + (self.n_w if self.rank == self.owner else 0)
        self.z_start = comm.exscan(n_loc) or 0
        self.N_z = comm.allreduce(n_loc, op=MPI.SUM)
        self.w_start = comm.bcast(self.z_start + self.n_free if self.rank == self.owner else None,
                                  root=self.owner)
        self.z = PETSc.Vec().createMPI((n_loc, self.N_z), comm=comm)
        self.z.set(0.0)
        if u_full is not None:
            arr = self.z.getArray()
            arr[:self.n_free] = u_full[self.free]
            if self.rank == self.owner and self.n_w:
                w = np.zeros(self.n_w)
                w[:self.par.n_w] = self.par.w_of(q_aug[:6 * self.N])
                w[self.par.n_w:] = q_aug[6 * self.N:]
                arr[self.n_free:] = w
            self.z.assemble()
        self._build_prolongation()
        self.r = self.z.duplicate()
        self._rhs, self._dz = self.z.duplicate(), self.z.duplicate()
        self._zsave2 = self.z.duplicate()
        self._zsave, self._zstart = self.z.duplicate(), self.z.duplicate()
        self._zwork = (self._rhs, self._dz, self._zsave, self._zstart, self._zsave2)
        self._nns: list[PETSc.Vec] = []
        self.set_state(self.z)

    def _face_dirichlet(self, scene) -> tuple[np.ndarray, np.ndarray]:
        """Return owned scalar dofs with prescribed displacement and their target values."""
        tdim = self.mesh.topology.dim
        values: dict[int, float] = {}
        self._face_nodes = {}
        for face, tag in FACE_TAGS.items():
            facets = self.facet_tags.indices[self.facet_tags.values == tag]
            nodes = dolfinx.fem.locate_dofs_topological(self.V, tdim - 1, facets)
            self._face_nodes[face] = nodes[nodes < self.n_nodes]
        specs = []
        if scene.matrix.outer == "fixed":
            specs += [(face, (0.0, 0.0, 0.0)) for face in FACE_TAGS]
        for fl in scene.load.face:
            specs.append((fl.face, (fl.ux, fl.uy, fl.uz)))
        for face, comps in specs:
            nodes = self._face_nodes[face]
            for c, val in enumerate(comps):
                if val is None:
                    continue
                for dof in 3 * nodes + c:
                    values[int(dof)] = float(val)
        dofs = np.array(sorted(values), dtype=np.int64)
        return dofs, np.array([values[d] for d in dofs], dtype=float)

    def _add_magnetics(self, mag) -> None:
        """Add the magnetic particle terms the scene asks for (model only what it requires).

        unmag: nothing (no term, no moment unknowns). cov-aligned: dipoles, Zeeman and WCA
        with moments fixed to the particle frames, all along +x initially
        (`ferrofem.magnetics.CovMagnetics`, no extra unknowns). free: the moment directions
        are 2N extra unknowns (`ferrofem.magnetics.FreeMoments`), starting from
        `magnetics.initial` ("search": `ferrofem.magnetics.search_directions` at the
        reference positions). cov-alternating: as free until `fix_moments_to_frames`
        (called by `equilibrate` after the free equilibration, paper Sec. III). Every term
        starts without field; `equilibrate` switches it on last.
        """
        if mag.coupling == "unmag" or self.N == 0:
            return
        from . import magnetics

        if mag.coupling == "cov-aligned":
            dirs = np.tile([1.0, 0.0, 0.0], (self.N, 1))
            self.terms.append(magnetics.CovMagnetics(self.centers, dirs, mag.moment))
            return
        if mag.initial == "search":
            dirs = None
            if self.rank == 0:
                dirs, energies = magnetics.search_directions(self.centers, mag.moment,
                                                             starts=mag.starts, seed=mag.seed)
                log.info("initial moments: lowest dipole energy %.6g of %d starts (%s)",
                         min(energies), len(energies),
                         ", ".join(f"{e:.4g}" for e in energies))
            dirs = self.comm.bcast(dirs, root=0)
        else:
            dirs = np.tile([1.0, 0.0, 0.0], (self.N, 1))
        self.terms.append(magnetics.FreeMoments(self.centers, dirs, mag.moment))
        self.fix_moments_pending = mag.coupling == "cov-alternating"

    def fix_moments_to_frames(self) -> None:
        """Anchor the current moment directions to the particle frames (cov⇆, paper Sec. III).

        The free-moment term is replaced by a `CovMagnetics` term whose body-frame directions
        reproduce the current moments at the current rotations; the 2N moment unknowns leave
        the reduced system, the displacement state is kept.
        """
        from .magnetics import CovMagnetics, FreeMoments

        free = [t for t in self.terms if isinstance(t, FreeMoments)]
        if not free:
            raise RuntimeError("fix_moments_to_frames: no free moments to fix")
        term = free[0]
        q_aug = self.q_aug()
        m = term.moments(q_aug)
        # body-frame directions a_p with expm(θ_p) a_p = n_p at the current increments θ_p
        a = np.stack([rotations.expm(self.q[6 * p + 3:6 * p + 6]).T @ m[p] for p in range(self.N)])
        cov = CovMagnetics(self.centers, a, term.moment, field=term.field, wca=term.wca)
        self.terms = [cov if t is term else t for t in self.terms]
        u_full = self.u.x.array[:self.n_own].copy()
        self._setup_reduced(u_full, self.q.copy())
        self.fix_moments_pending = False
        log.info("moments fixed to the particle frames (cov-alternating)")

    def fix_clamps(self) -> None:
        """Fix each clamp's x translation at its current value (the stretch's loaded phase).

        Replaces the initial equilibration's constraint x_left + x_right = 0 (clamps free to
        translate relative to each other) by one row per clamp; the state is kept. Afterwards
        `clamp_rows` = {"left": row, "right": row} and `set_clamp_x` moves them.
        """
        cons = rigid.ParticleConstraints(self.N)
        for pl in self.scene.load.particle:
            cons.prescribe(pl.index, pl.displacement, pl.rotation)
        self.clamp_rows = cons.add_clamps(self.centers, self.scene.clamps, x_rows=True)
        U = self.q.reshape(-1, 6)[:, :3]
        for side, row in self.clamp_rows.items():
            p0 = int(self.scene.clamps[side][0])
            cons.set_rhs(row, float(U[p0, 0]))
        for i, v in enumerate(self.constraints.rhs[:len(cons.rhs)]):
            if not self.constraints.labels[i].startswith("clamp"):
                cons.set_rhs(i, v)  # prescriptions keep their current values
        q_aug = self.q_aug()
        u_full = self.u.x.array[:self.n_own].copy()
        self.constraints = cons
        self.par = rigid.parametrise(cons)
        self.d_target = np.array(cons.rhs, dtype=float)
        self._setup_reduced(u_full, q_aug)

    def clamp_x(self) -> dict[str, float]:
        """Return the current x translation of each clamp."""
        U = self.q.reshape(-1, 6)[:, :3]
        return {side: float(U[int(idx[0]), 0]) for side, idx in self.scene.clamps.items()}

    def clamp_forces(self) -> dict[str, float]:
        """Return the x force each clamp applies to hold the state (matrix + magnetic), F0.

        The consistent reaction: Σ over the clamp's particles of the matrix reaction
        (`particle_reactions`) plus the magnetic force gradient ∂E_mag/∂U_x.
        """
        F, _ = self.particle_reactions()
        gU = self.term_gradient()[:6 * self.N].reshape(-1, 6)[:, 0]
        return {side: float(np.sum(F[idx, 0] + gU[idx]))
                for side, idx in self.scene.clamps.items()}

    # ------------------------------------------------------------------ kept factorisation
    def _state_key(self) -> tuple:
        """What K_z depends on besides z: loads, field, term references (compared exactly)."""
        dv, d = self.load_state()
        refs = [None if r is None else np.asarray(r).tobytes() for r in self._term_refs()]
        return (dv.tobytes(), d.tobytes(), self.field.tobytes(), tuple(refs))

    def factorise(self) -> PETSc.KSP:
        """Factorise K_z at the current state (LDLᵀ, MUMPS) and keep the factorisation.

        The stability check factorises K_z of every accepted state; its factors then serve the
        next load step twice: its tangent predictor (a solve with exactly this matrix) and its
        chord iterations (`solver.chord_max_it`: Newton steps with this matrix instead of a
        fresh one). `step_load` uses them only if z, the loads, the field and the moment
        references are exactly those they were made at; anything else drops them. The
        KSP persists: MUMPS's analysis (ordering, symbolic factorisation) is done once per
        layout, later calls refactorise numerically. Returns the KSP (its factor matrix holds
        the inertia: ICNTL(13) = 1 exact in parallel, ICNTL(24) = 1 null pivots).
        """
        self.set_state(self.z)
        self.residual(self.r)
        A = self.jacobian()  # (flagged symmetric when created)
        self.drop_factorisation()
        if self._ldlt is None:
            self._ldlt = stability.factor(A, self.comm, cholesky=True)
        else:
            self._ldlt.getPC().setReusePreconditioner(False)  # A was reassembled: refactorise
            self._ldlt.setOperators(A)
            self._ldlt.setUp()
        ksp = self._ldlt
        # dynamic pivoting can outgrow MUMPS's workspace estimate (INFOG(1) = -9: seen on a
        # 2-rank mesh build of the MPI tier's unmag scene): a larger margin, else its status
        stability.retry_with_workspace(ksp, A)
        # until the next call the factors stay as they are, whatever happens to A
        ksp.getPC().setReusePreconditioner(True)
        self._kept = (self.z.copy(), self._state_key(), self._jac_serial)
        return ksp

    def drop_factorisation(self) -> None:
        """Forget the kept factorisation (collective); the KSP itself is reused."""
        if getattr(self, "_kept", None) is not None:
            self._kept[0].destroy()
            self._kept = None

    def _destroy_factorisation(self) -> None:
        self.drop_factorisation()
        if getattr(self, "_ldlt", None) is not None:
            self._ldlt.destroy()
            self._ldlt = None

    def _kept_ksp(self) -> PETSc.KSP | None:
        """The kept factorisation if it belongs to the current state (collective)."""
        if self._kept is None:
            return None
        z, key, _ = self._kept
        diff = self._dz
        self.z.copy(diff)
        diff.axpy(-1.0, z)
        same = diff.norm(PETSc.NormType.NORM_INFINITY) == 0.0 and key == self._state_key()
        if not self.comm.allreduce(same, op=MPI.LAND):
            self.drop_factorisation()
            return None
        return self._ldlt

    def _jacobian_current(self) -> bool:
        """True if K, K_z and A still hold the Jacobian of the kept factorisation's state."""
        return self._kept is not None and self._kept[2] == self._jac_serial

    def set_field(self, B) -> None:
        """Apply the external field B (B0) to every magnetic term."""
        self.field = np.asarray(B, dtype=float).reshape(3).copy()
        for t in self.terms:
            if hasattr(t, "set_field"):
                t.set_field(self.field)

    def _scene_constraints(self) -> rigid.ParticleConstraints:
        cons = rigid.ParticleConstraints(self.N)
        for pl in self.scene.load.particle:
            cons.prescribe(pl.index, pl.displacement, pl.rotation)
        load = self.scene.load
        self.clamp_rows = {}
        if load.kind == "stretch" or getattr(load, "clamped", False):
            clamps = self.scene.clamps
            disp = getattr(load, "clamp_displacement", None)
            self.clamp_rows = cons.add_clamps(self.centers, clamps, x_rows=disp is not None)
            if disp is not None:
                cons.set_rhs(self.clamp_rows["left"], disp[0])
                cons.set_rhs(self.clamp_rows["right"], disp[1])
        if self.scene.floating:
            rows = cons.add_gauge(self.centers)
            if rows:
                log.info("floating sample: %s", "; ".join(cons.labels[i] for i in rows))
            mag = self.scene.magnetics
            if rows and np.any(mag.field) and mag.coupling != "unmag" and self.comm.rank == 0:
                log.warning("floating sample in a field: the gauge particle holds the net "
                            "magnetic torque M × B (hold a face or use clamps to hold it "
                            "elsewhere)")
        return cons

    def _build_prolongation(self) -> None:
        """Create P (n_full × N_z) with its fixed sparsity; values come from `_update_P`."""
        T = self.par.T
        nnz = np.zeros(self.n_own, dtype=np.int64)
        nnz[self.free] = 1
        self._pcols = []
        for s in self.surfaces:
            Tp = T[6 * s.particle:6 * s.particle + 6]
            cols = np.flatnonzero(np.any(Tp != 0.0, axis=0))
            self._pcols.append(cols)
            for c in range(3):
                nnz[3 * s.nodes + c] = cols.size
        indptr = np.zeros(self.n_own + 1, dtype=np.int32)
        np.cumsum(nnz, out=indptr[1:])
        indices = np.zeros(indptr[-1], dtype=np.int32)
        data = np.zeros(indptr[-1])
        indices[indptr[self.free]] = self.z_start + np.arange(self.n_free)
        data[indptr[self.free]] = 1.0
        self._ppos = []
        for s, cols in zip(self.surfaces, self._pcols, strict=True):
            k = cols.size
            rows = 3 * s.nodes[:, None] + np.arange(3)[None, :]  # (n, 3)
            pos = indptr[rows][:, :, None] + np.arange(k)[None, None, :]  # (n, 3, k)
            indices[pos] = self.w_start + cols[None, None, :]
            self._ppos.append(pos)
        self._P_csr = (indptr, indices, data)
        n_loc = self.z.getLocalSize()
        self.P = PETSc.Mat().createAIJ(((self.n_own, None), (n_loc, self.N_z)),
                                       csr=(indptr, indices, data), comm=self.comm)
        self.P.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
        self.P.assemble()

    def _update_P(self) -> None:
        """P's surface rows at the current rotations: B_i T_p (`rigid.slave_jacobian`).

        B_i = [I | ∂(exp([θ]×) a_i)/∂θ] with a_i = R_ref X̃_i is linear in a_i, so per
        particle B_i T_p = T_u + Σ_d a_i,d W_d with W_d = (∂(exp([θ]×) e_d)/∂θ) T_θ: one
        3 × 3 × 3 tensor per particle and a matrix product over its nodes.
        """
        indptr, indices, data = self._P_csr
        T = self.par.T
        JB = self._jacobian_basis()
        for s, cols, pos in zip(self.surfaces, self._pcols, self._ppos, strict=True):
            p = s.particle
            Tp = T[6 * p:6 * p + 6][:, cols]
            Je = JB[p]
            W = np.einsum("dck,km->dcm", Je, Tp[3:])
            a = s.arms @ self.R_ref[p].T
            data[pos] = Tp[None, :3] + (a @ W.reshape(3, -1)).reshape(len(a), 3, len(cols))
        self.P.setValuesCSR(indptr, indices, data)
        self.P.assemble()
        self._P_stale = False

    def _current_P(self) -> PETSc.Mat:
        """Return P at the current state, updated if `set_state` moved it.

        Only the Jacobian's PᵀKP needs the matrix; residuals restrict by `_restrict`.
        """
        if self._P_stale:
            self._update_P()
        return self.P

    def _jacobian_basis(self) -> np.ndarray:
        """∂(exp([θ_p]×) e_d)/∂θ_p at the current rotations, [p, d, c, k] (cached per state)."""
        if self._JB is None:
            self._JB = rotations.jacobian_basis_many(self.q.reshape(self.N, 6)[:, 3:])
        return self._JB

    def _restrict(self, b: PETSc.Vec, r: PETSc.Vec) -> None:
        """Set r = Pᵀ b at the current state, without assembling P (collective).

        Free rows pass through. A surface node i of particle p has P-rows B_i T_p with
        B_i = [I | J_i], J_i = Σ_d a_i,d W_d (`_update_P`), so its particle's share is
        T_pᵀ (Σ_i b_i, Σ_{d,c} W_d[c, :] M[d, c]) with M = Σ_i a_i ⊗ b_i: one 3 × 3 moment per
        particle instead of a sparse product over P's rows. The 6N sums are reduced onto
        the rank that owns the particle unknowns. r's entries of the terms' own unknowns
        (moments) are zero, as P has no columns for them.
        """
        barr = b.getArray(readonly=True)
        g = np.zeros((self.N, 6))
        f = barr[self._s_rows].reshape(-1, 3)
        if len(f):
            seg, ps = self._s_seg, self._s_segp
            a = np.einsum("nk,njk->nj", self._s_arms, self.R_ref[self._s_pid])
            g[ps, :3] = np.add.reduceat(f, seg, axis=0)
            M = np.add.reduceat((a[:, :, None] * f[:, None, :]).reshape(-1, 9), seg, axis=0)
            g[ps, 3:] = np.einsum("pdck,pdc->pk", self._jacobian_basis()[ps],
                                  M.reshape(-1, 3, 3))
        g = self.comm.reduce(g.ravel(), op=MPI.SUM, root=self.owner)
        rarr = r.getArray()
        rarr[:self.n_free] = barr[self.free]
        if self.rank == self.owner and self.n_w:
            rarr[self.n_free:] = 0.0
            rarr[self.n_free:self.n_free + self.par.n_w] = self.par.T.T @ g
        r.assemble()

    # ------------------------------------------------------------------ state
    def w_of(self, z: PETSc.Vec) -> np.ndarray:
        """Return the reduced particle unknowns w of z on every rank."""
        arr = z.getArray(readonly=True)
        w = arr[self.n_free:].copy() if self.rank == self.owner else None
        return self.comm.bcast(w, root=self.owner)

    def set_state(self, z: PETSc.Vec) -> None:
        """Set u, q and P from the reduced vector z (all ranks)."""
        zarr = z.getArray(readonly=True)
        w = self.w_of(z)
        self.q = self.par.q(w[:self.par.n_w])
        self.s = w[self.par.n_w:]
        ua = self.u.x.array
        ua[self.free] = zarr[:self.n_free]
        ua[self.dir_dofs] = self.dir_values
        qp = self.q.reshape(self.N, 6)
        R = rotations.expm_many(qp[:, 3:]) @ self.R_ref  # all particles at once
        for s in self.surfaces:
            p = s.particle
            disp = rigid.rigid_displacement(qp[p, :3], R[p], s.arms)
            for c in range(3):
                ua[3 * s.nodes + c] = disp[:, c]
        self.u.x.scatter_forward()
        self._JB = None
        self._P_stale = True

    def q_aug(self) -> np.ndarray:
        """Return (q, s): the particle unknowns and the terms' own unknowns."""
        return np.concatenate([self.q, self.s])

    def rotation(self, p: int) -> np.ndarray:
        """Return the current rotation matrix of particle p."""
        return rotations.expm(self.q[6 * p + 3:6 * p + 6]) @ self.R_ref[p]

    # ------------------------------------------------------------------ energy and derivatives
    def energy(self) -> float:
        """Return the total energy Π at the current state (global)."""
        e = self.forms.assemble_energy() - float(self.f_ext @ self.q)
        qa = self.q_aug()
        for t in self.terms:
            e += t.energy(qa)
        return e

    def _assemble_b(self) -> None:
        with self.b.localForm() as bl:
            bl.set(0.0)
        dolfinx.fem.petsc.assemble_vector(self.b, self.forms.residual)
        self.b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def term_gradient(self) -> np.ndarray:
        """Return ∂/∂q_aug of the particle terms (magnetics) alone (6N + n_extra)."""
        g = np.zeros(6 * self.N + self.n_extra)
        qa = self.q_aug()
        for t in self.terms:
            g += t.gradient(qa)
        return g

    def _particle_q_gradient(self) -> np.ndarray:
        """Return ∂Π_ext/∂q_aug (6N + n_extra): applied loads plus particle terms."""
        g = self.term_gradient()
        g[:6 * self.N] -= self.f_ext
        return g

    def moments(self) -> np.ndarray:
        """Return the magnetic moments (N, 3); zeros for unmag."""
        for t in self.terms:
            if hasattr(t, "moments"):
                return t.moments(self.q_aug())
        return np.zeros((self.N, 3))

    def energy_parts(self) -> dict[str, float]:
        """Return the energies: elastic, dipole, Zeeman, WCA (zeros without magnetics)."""
        parts = {"elastic": self.forms.assemble_energy(), "dipole": 0.0, "zeeman": 0.0,
                 "wca": 0.0}
        for t in self.terms:
            for k, v in t.energy_parts(self.q_aug()).items():
                parts[k] += v
        return parts

    def residual(self, r: PETSc.Vec) -> None:
        """Assemble the reduced residual r_z = ∂Π/∂z at the current state into r."""
        self.counts["residual"] += 1
        self._assemble_b()
        self._scale = max(self.b.norm(PETSc.NormType.NORM_1), float(np.abs(self.f_ext).sum()))
        self._restrict(self.b, r)
        gw = self.T_aug.T @ self._particle_q_gradient()  # on every rank (terms may be collective)
        if self.rank == self.owner and self.n_w:
            arr = r.getArray()
            arr[self.n_free:] += gw
        r.assemble()

    def surface_moments(self) -> np.ndarray:
        """Return M_p = Σ_i a_i ⊗ r_e,i over each particle's surface nodes (N, 3, 3), global."""
        barr = self.b.getArray(readonly=True)
        M = np.zeros((self.N, 3, 3))
        for s in self.surfaces:
            f = barr[(3 * s.nodes[:, None] + np.arange(3)).ravel()].reshape(-1, 3)
            a = s.arms @ self.R_ref[s.particle].T
            M[s.particle] = a.T @ f
        return self.comm.allreduce(M, op=MPI.SUM)

    def particle_block(self) -> np.ndarray | None:
        """Return the dense q_aug-space Hessian part: geometric stiffness G plus particle terms.

        Collective (the surface moments are summed over ranks); the block is formed on the
        rank that owns the particle unknowns only, the others get None.
        """
        M = self.surface_moments()
        if self.rank != self.owner:
            return None
        H = np.zeros((6 * self.N + self.n_extra,) * 2)
        for p in range(self.N):
            sl = slice(6 * p + 3, 6 * p + 6)
            H[sl, sl] = rotations.second_contraction(self.q[sl], M[p])
        qa = self.q_aug()
        for t in self.terms:
            H += t.hessian(qa)
        return H

    def assemble_K(self) -> None:
        """Assemble the full-space elastic Hessian K at the current u (into BAIJ, then AIJ)."""
        self._Kb.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(self._Kb, self.forms.jacobian)
        self._Kb.assemble()
        self.K = self._Kb.convert("aij", out=self.K if self.K is not None else PETSc.Mat())

    def jacobian(self, A: PETSc.Mat | None = None) -> PETSc.Mat:
        """Assemble the reduced Jacobian K_z at the current state (requires b from `residual`)."""
        self.counts["jacobian"] += 1
        self._jac_serial += 1
        self.assemble_K()
        self._assemble_b()  # the geometric term needs r_e at this state
        # Pᵀ(KP) as two products: PETSc 3.18's sequential PtAP takes 2.1 s per numeric
        # product on the paper's sample, the two products 0.14 s (2 ranks: about equal)
        if self.Kz is None:
            self._KP = self.K.matMult(self._current_P())
            self.Kz = self.P.transposeMatMult(self._KP)
        else:
            self.K.matMult(self._current_P(), result=self._KP)
            self.P.transposeMatMult(self._KP, result=self.Kz)
        if self.A is None:
            # pattern of K_z plus the dense particle block: K_z + D with D that block of
            # zeros, preallocated by MatAXPY (inserting it into a copy of K_z instead
            # reallocates row by row: 3 minutes for the paper's sample in serial)
            n_loc = self.z.getLocalSize()
            d_nnz = np.zeros(n_loc, dtype=np.int32)
            owner = self.rank == self.owner and self.n_w
            if owner:
                d_nnz[self.n_free:self.n_free + self.n_w] = self.n_w
            D = PETSc.Mat().createAIJ(((n_loc, self.N_z), (n_loc, self.N_z)),
                                      nnz=(d_nnz, np.zeros(n_loc, dtype=np.int32)),
                                      comm=self.comm)
            if owner:
                idx = np.arange(self.w_start, self.w_start + self.n_w, dtype=np.int32)
                D.setValues(idx, idx, np.zeros((self.n_w, self.n_w)))
            D.assemble()
            self.A = self.Kz.duplicate(copy=True)
            self.A.axpy(1.0, D, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
            D.destroy()
            self.A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
            self.A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        A = self.A if A is None else A
        A.zeroEntries()
        A.axpy(1.0, self.Kz, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        Hq = self._Hq = self.particle_block()  # kept for the tangent predictor at this state
        if self.rank == self.owner and self.n_w:
            Hw = self.T_aug.T @ Hq @ self.T_aug
            idx = np.arange(self.w_start, self.w_start + self.n_w, dtype=np.int32)
            A.setValues(idx, idx, Hw, addv=PETSc.InsertMode.ADD_VALUES)
        A.assemble()
        if self._shift > 0.0:  # modified Newton (see `solve`): K_z + μI
            A.shift(self._shift)
        return A

    # ------------------------------------------------------------------ outputs of a state
    def particle_reactions(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the force (N, 3) and torque about the centre (N, 3) the matrix exerts back.

        These are the external force and torque that hold each particle in equilibrium:
        f_p = Σ_i r_e,i and τ_p = Σ_i (R_p X̃_i) × r_e,i over its surface nodes, i.e. the
        consistent reaction of the assembled residual (more accurate than ∫σn ds).
        """
        self._assemble_b()
        barr = self.b.getArray(readonly=True)
        F = np.zeros((self.N, 3))
        Tq = np.zeros((self.N, 3))
        for s in self.surfaces:
            p = s.particle
            f = barr[(3 * s.nodes[:, None] + np.arange(3)).ravel()].reshape(-1, 3)
            arm = s.arms @ self.rotation(p).T
            F[p] = f.sum(axis=0)
            Tq[p] = np.cross(arm, f).sum(axis=0)
        return self.comm.allreduce(F, op=MPI.SUM), self.comm.allreduce(Tq, op=MPI.SUM)

    def face_reactions(self) -> dict[str, np.ndarray]:
        """Return the total nodal force r_e summed over the nodes of each box face (global).

        On a face with prescribed displacement this is the reaction force the support exerts
        on the matrix (the nominal traction integrated over the face, consistently).
        """
        self._assemble_b()
        barr = self.b.getArray(readonly=True).reshape(-1, 3)
        out = {}
        for face, nodes in self._face_nodes.items():
            out[face] = self.comm.allreduce(barr[nodes].sum(axis=0), op=MPI.SUM)
        return out

    def particle_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Return translations (N, 3) and total rotation vectors (N, 3)."""
        U = self.q.reshape(-1, 6)[:, :3].copy() if self.N else np.zeros((0, 3))
        rot = np.array([rotations.logm(self.rotation(p)) for p in range(self.N)]).reshape(-1, 3)
        return U, rot

    def min_det_F(self) -> float:
        """Return the smallest det F in the matrix at the current state."""
        return self._detF.min()

    def inverted_cells(self) -> int:
        """Return the number of cells with det F ≤ 0 somewhere (global)."""
        return self._detF.inverted()[0]

    # ------------------------------------------------------------------ SNES
    def _make_snes(self) -> PETSc.SNES:
        sc = self.scene.solver
        opts = default_petsc_options(sc.linear, sc.rtol, sc.atol, sc.max_it)
        opts.update(dict(sc.petsc))
        if self._petsc_options:
            opts.update(self._petsc_options)
        db = PETSc.Options()
        set_here = []
        for k, v in opts.items():
            name = PREFIX + k
            if not db.hasName(name):  # the command line wins
                db.setValue(name, v)
                set_here.append(name)
        # the options are removed again even if the set-up fails: a later Ferrogel would
        # take them for the command line's
        try:
            snes = PETSc.SNES().create(self.comm)
            snes.setOptionsPrefix(PREFIX)
            snes.setFunction(self._snes_F, self.r)
            counts = dict(self.counts)  # set-up work is not a step's (resumed runs match)
            self.set_state(self.z)
            self.residual(self.r)
            A = self.jacobian()
            self.counts = counts
            snes.setJacobian(self._snes_J, A)
            snes.setObjective(self._snes_obj)
            snes.setConvergenceTest(self._converged)
            if sc.linear == "iterative":
                A.setNearNullSpace(self._near_nullspace())
            snes.setFromOptions()
            snes.getKSP().setFromOptions()
            ours = {k[len(PREFIX):]: db.getString(k) for k in set_here}
            set_mumps_controls(snes.getKSP(), A, ours)
            self._linesearch = db.getString(PREFIX + "snes_linesearch_type", "bt")
        finally:
            for name in set_here:
                db.delValue(name)
        self._res_norms: list[float] = []
        snes.setMonitor(self._monitor)
        return snes

    def _near_nullspace(self) -> PETSc.NullSpace:
        coords = self.V.tabulate_dof_coordinates()[:self.n_nodes]
        modes = []
        for k in range(6):
            full = np.zeros((self.n_nodes, 3))
            qk = np.zeros((self.N, 6))
            if k < 3:
                full[:, k] = 1.0
                qk[:, k] = 1.0
            else:
                om = np.eye(3)[k - 3]
                full[:] = np.cross(om, coords)
                qk[:, :3] = np.cross(om, self.centers)
                qk[:, 3:] = om
            v = self.z.duplicate()
            arr = v.getArray()
            arr[:self.n_free] = full.ravel()[self.free]
            if self.rank == self.owner and self.n_w:
                arr[self.n_free:self.n_free + self.par.n_w] = self.par.T.T @ qk.ravel()
            v.assemble()
            modes.append(v)
        self._nns = modes
        dolfinx.la.orthonormalize(modes)
        return PETSc.NullSpace().create(vectors=modes, comm=self.comm)

    def _snes_obj(self, snes, x) -> float:
        self.set_state(x)
        return self.energy()

    def _snes_F(self, snes, x, f) -> None:
        self.set_state(x)
        self.residual(f)

    def _snes_J(self, snes, x, J, P) -> None:
        self.set_state(x)
        self.jacobian(J)

    def _converged(self, snes, it, norms):
        """SNES convergence test of both phases of `solve`.

        Converged: ‖r‖ ≤ atol or ‖r‖ ≤ rtol ‖r_first‖ (r_first: the residual at the start of
        the solve). Phase 1 (energy line search) also stops, with CONVERGED_ITS, once
        ‖r‖ ≤ POLISH_BASIN ‖f‖₁; phase 2 (full steps) diverges if the residual grows, or
        runs out of its POLISH_STEPS, unless it already was at round-off (≤ ROUNDOFF_FLOOR
        ‖f‖₁, or ≤ ROUNDOFF_DROP times the residual phase 2 started from): then it has
        converged. (The paper sample unloading at 148 %: the full steps crept from 4.8e-9 to
        3.9e-9, below the floor of ≥ 8e-9 set by the clamp forces alone, ±390 F0, and the
        step used to be halved for it.)
        """
        fnorm = norms[2]
        if self._r_first is None:
            self._r_first = fnorm
        if not np.isfinite(fnorm):
            return PETSc.SNES.ConvergedReason.DIVERGED_FNORM_NAN
        # tolerances as SNES holds them: solver.rtol/atol, overridden by [solver.petsc]
        # snes_rtol/snes_atol and the command line
        rtol, atol, _, max_it = snes.getTolerances()
        if fnorm <= atol:
            return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS
        if fnorm <= rtol * self._r_first:
            return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_RELATIVE
        if it >= max_it:
            if self._phase == 2 and fnorm <= self._roundoff_floor():
                # the full steps crept on (linear rate) below the round-off of the forces
                log.debug("Newton ends at round-off: ‖r‖ = %.3e (load scale %.3e)",
                          fnorm, self._scale)
                return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS
            return PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT
        if self._phase == 1 and fnorm <= POLISH_BASIN * self._scale:
            self._r_phase2 = fnorm
            return PETSc.SNES.ConvergedReason.CONVERGED_ITS
        if self._phase == 2 and it > 0 and fnorm > self._r_last:
            if self._r_last <= self._roundoff_floor():
                log.debug("Newton stagnates at round-off: ‖r‖ = %.3e (load scale %.3e)",
                          fnorm, self._scale)
                return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS
            return PETSc.SNES.ConvergedReason.DIVERGED_DTOL
        self._r_last = fnorm
        return PETSc.SNES.ConvergedReason.ITERATING

    def _roundoff_floor(self) -> float:
        """The residual below which phase 2 counts as at round-off (see ROUNDOFF_FLOOR)."""
        return max(ROUNDOFF_FLOOR * self._scale, ROUNDOFF_DROP * self._r_phase2,
                   ROUNDOFF_ABS * self.scene.matrix.youngs_modulus * np.sqrt(self.N_z))

    def _monitor(self, snes, it, norm) -> None:
        if self._shift > 0.0 and it > 0:  # an accepted modified step: relax the shift
            self._shift = self._shift / 2.0 if self._shift > 1e-6 * self._shift_max else 0.0
        if self._phase == 2 and it == 0:
            return  # already recorded as the last iterate of phase 1
        self._res_norms.append(float(norm))
        log.debug("Newton %d (phase %d): ‖r‖ = %.3e", len(self._res_norms) - 1 - self._chord_its,
                  self._phase, norm)

    def set_line_search(self, kind: str) -> None:
        """Choose SNES's line search for later solves.

        "bt": backtracking on the energy (the default); "basic": full Newton steps, which
        converge to saddles as readily as to minima (tests construct saddles with it).
        """
        if self.snes is None:
            self.snes = self._make_snes()
        self._linesearch = kind
        self._set_linesearch(kind)

    def _set_linesearch(self, kind: str) -> None:
        db = PETSc.Options()
        name = PREFIX + "snes_linesearch_type"
        db.setValue(name, kind)
        self.snes.setFromOptions()
        db.delValue(name)

    def solve(self, chord: PETSc.KSP | None = None, max_it: int | None = None,
              qn: PETSc.KSP | None = None, method: str | None = None,
              descend: bool = False) -> SolveRecord:
        """Minimise Π over z from the current z; raise `SolveError` unless SNES converged.

        With `chord` (a factorisation of K_z at a nearby state, from `step_load`) up to
        ``solver.chord_max_it`` chord iterations z ← z − K₀⁻¹ r(z) come first. Each costs a
        residual and a triangular solve instead of an assembly and a factorisation; they stop
        at the same tolerances as Newton, and hand over from their best iterate as soon as one
        fails to cut the residual by CHORD_RATE: to L-BFGS with H₀ = K₀⁻¹ (`_lbfgs`,
        ``solver.lbfgs_max_it``), then to Newton (below) if that does not converge. K₀ is the
        Hessian of a verified minimum, positive definite, so a chord step is a descent
        direction. (Without L-BFGS, K_z is refactorised at the best iterate first: `_chord`.)
        `max_it` caps the Newton iterations of the energy line search phase below
        ``solver.max_it`` (ramp stages: `RAMP_STAGE_IT`). With `qn` (a positive definite
        factorisation; the saddle escape's shifted Hessian) and no `chord`, L-BFGS with it as
        H₀ comes first (`_lbfgs`), Newton only if that does not converge. With `descend`
        (ramp stages: `RAMP_DESCENT`; direct solver) and neither, the descent comes first:
        L-BFGS with H₀ factorised at the start (K_z, or K_z + σI if indefinite), refreshed
        on the way (`_descent_lbfgs`). `method` ("newton" or "fire") overrides
        ``solver.method`` for this solve.

        Phase 1: Newton with a backtracking line search on the energy Π. Near the minimum the
        energy decrease of a Newton step, ΔE ≈ E (‖r‖/‖f‖)², falls below the round-off of E
        (‖r‖/‖f‖ ≲ 1e-8), where an energy line search can only creep. So once inside the
        quadratic basin (‖r‖ ≤ POLISH_BASIN ‖f‖₁) phase 2 takes full Newton steps, judged by
        the residual alone and required to decrease it monotonically. On failure the state
        at the start of the solve is restored and `SolveError` is raised.
        """
        if self.snes is None:
            self.snes = self._make_snes()
        t0 = time.perf_counter()
        n0 = dict(self.counts)
        z_start = self._zstart
        self.z.copy(z_start)
        refs_start = self._term_refs()  # moment references move with `_rebase_moments`
        chord_its = 0
        method = method or self.scene.solver.method
        if method == "fire":
            reason, its = self._fire()
        else:
            reason, r_first = None, None
            if chord is not None and self.scene.solver.chord_max_it > 0:
                # with L-BFGS, the kept factorisation (a verified minimum's: positive
                # definite) stays its H₀ instead of being refreshed where the chord stalls
                qn_on = self._lbfgs_max_it() > 0
                reason, chord_its, r_first = self._chord(
                    chord, refreshes_max=0 if qn_on else CHORD_REFRESHES)
                if reason is None and qn_on and r_first is not None:  # (None: r not finite)
                    reason, chord_its = self._lbfgs_restarted(chord, r_first, chord_its)
            elif qn is not None and self._lbfgs_max_it() > 0:
                r_first = self._first_residual()
                reason, chord_its = (self._lbfgs(qn, r_first) if self._descent_it is None
                                     else self._descent_lbfgs(qn, r_first))
            elif (descend and self._lbfgs_max_it() > 0 and self._descent_it is None
                  and self.scene.solver.linear == "direct"):
                r_first = self._first_residual()
                if np.isfinite(r_first):
                    self._descent_it = DESCENT_LBFGS_IT
                    try:
                        reason, chord_its = self._descent_lbfgs(None, r_first)
                    finally:
                        self._descent_it = None
            if reason is None:
                reason, its = self._newton(r_first, max_it)
            else:
                its = 0
        self.set_state(self.z)
        rec = SolveRecord(_REASONS.get(reason, str(reason)), its, list(self._res_norms),
                          time.perf_counter() - t0,
                          self.counts["residual"] - n0["residual"],
                          self.counts["jacobian"] - n0["jacobian"], chord_its)
        self.records.append(rec)
        if reason == PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE and self.rank == 0:
            log.warning("Newton's linear solve failed: %s",
                        stability.mumps_status(self.snes.getKSP()) or "no MUMPS factor")
        if reason <= 0:
            self._set_term_refs(refs_start)
            z_start.copy(self.z)
            self.set_state(self.z)
            before = f", {chord_its} chord/L-BFGS before them" if chord_its else ""
            raise SolveError(f"{method} did not converge: {rec.reason} after {its} "
                             f"iterations{before} (residual norms "
                             f"{norms_summary(rec.residual_norms)})", reason, its)
        bad = None
        if not np.isfinite(self.energy()):
            bad = "non-finite energy after the solve"
        else:
            n_inv, where = self._detF.inverted()
            if n_inv and self.scene.solver.allow_inverted:
                log.debug("accepted with %d inverted cells (solver.allow_inverted)", n_inv)
            elif n_inv:
                pts = "; ".join(np.array2string(p, precision=3) for p in where)
                bad = (f"{n_inv} inverted cells (det F <= 0) in the converged state, e.g. at "
                       f"reference points {pts}: refine the mesh there or reduce the load")
        if bad is not None:
            self._set_term_refs(refs_start)
            z_start.copy(self.z)
            self.set_state(self.z)
            raise SolveError(bad, reason, its)
        self._rebase_moments()
        return rec

    def _fire(self) -> tuple[int, int]:
        """The FIRE minimiser (`ferrofem.fire`) on the reduced energy; (reason, steps)."""
        sc = self.scene.solver
        rtol, atol, _, _ = self.snes.getTolerances()  # as for Newton, options included

        def evaluate(z, r):
            self.set_state(z)
            self.residual(r)

        res = fire.minimise(evaluate, self.z, self.r, rtol=rtol, atol=atol,
                            dt_max=sc.fire_dt_max, max_steps=sc.fire_max_steps)
        self._res_norms = res.residual_norms
        R = PETSc.SNES.ConvergedReason
        reason = {"atol": R.CONVERGED_FNORM_ABS, "rtol": R.CONVERGED_FNORM_RELATIVE,
                  "max_steps": R.DIVERGED_MAX_IT, "nan": R.DIVERGED_FNORM_NAN}[res.converged]
        log.debug("FIRE: %s after %d steps (final Δt %.2e)", res.converged, res.steps,
                  res.dt_final)
        return reason, res.steps

    def _chord(self, ksp: PETSc.KSP, refreshes_max: int = CHORD_REFRESHES
               ) -> tuple[int | None, int, float]:
        """Chord iterations with `ksp` (see `solve`); (reason or None, iterations, ‖r_first‖).

        When an iteration cuts the residual by less than CHORD_RATE, K_z is refactorised at the
        best iterate (`factorise`, at most `refreshes_max` times per solve: Shamanskii's
        method) and the iterations go on with it. reason is None when L-BFGS or Newton has to
        finish: z is then the best iterate.
        """
        max_it = self.scene.solver.chord_max_it
        rtol, atol, _, _ = self.snes.getTolerances()
        R = PETSc.SNES.ConvergedReason
        self.set_state(self.z)
        self.residual(self.r)
        fn = self.r.norm()
        r_first = fn
        self._res_norms = [float(fn)]
        if not np.isfinite(fn):
            return None, 0, None
        if fn <= atol:
            return R.CONVERGED_FNORM_ABS, 0, r_first
        goal = max(atol, rtol * r_first)
        best = self._zsave2
        self.z.copy(best)
        f_best, its, since, refreshes, why = fn, 0, 0, 0, "limit"
        while its < max_it:
            ksp.solve(self.r, self._dz)
            if ksp.getConvergedReason() <= 0:
                why = (f"KSP reason {ksp.getConvergedReason()} "
                       f"{stability.mumps_status(ksp)}")
                break
            self.z.axpy(-1.0, self._dz)
            self.set_state(self.z)
            self.residual(self.r)
            its += 1
            since += 1
            fnew = self.r.norm()
            self._res_norms.append(float(fnew))
            log.debug("chord %d: ‖r‖ = %.3e", its, fnew)
            if not np.isfinite(fnew):
                why = "non-finite residual"
            elif fnew <= goal:
                return (R.CONVERGED_FNORM_ABS if fnew <= atol else R.CONVERGED_FNORM_RELATIVE,
                        its, r_first)
            else:
                rate = fnew / fn
                if fnew < f_best:
                    self.z.copy(best)
                    f_best = fnew
                if rate > CHORD_RATE:
                    why = f"rate {rate:.2f}"
                # (the first rates include the predictor's error: judged from the third on)
                elif since >= 3 and np.log(goal / fnew) / np.log(rate) > max_it - its:
                    why = f"rate {rate:.2f} too slow for the remaining iterations"
                else:
                    fn = fnew
                    continue
            if refreshes >= refreshes_max:
                break
            # a fresh factorisation at the best iterate, and on from there
            refreshes += 1
            log.debug("chord %d: %s; K_z refactorised at ‖r‖ = %.3e", its, why, f_best)
            best.copy(self.z)
            ksp = self.factorise()  # (leaves r = r(z) assembled)
            fn, since = f_best, 0
        log.debug("chord iterations stop after %d (%s): Newton from ‖r‖ = %.3e", its, why,
                  f_best)
        best.copy(self.z)
        self.set_state(self.z)
        return None, its, r_first

    def _first_residual(self) -> float:
        """‖r‖ at z, which starts the solve's residual history."""
        self.set_state(self.z)
        self.residual(self.r)
        r_first = float(self.r.norm())
        self._res_norms = [r_first]
        return r_first

    def _lbfgs_restarted(self, ksp: PETSc.KSP, r_first: float, its: int = 0
                         ) -> tuple[int | None, int]:
        """L-BFGS with H₀ = `ksp`, then up to LBFGS_RESTARTS restarts from a fresh H₀.

        (reason, its + the L-BFGS iterations); reason None: Newton has to finish.
        """
        reason, n = self._lbfgs(ksp, r_first)
        its += n
        for _ in range(LBFGS_RESTARTS):
            if reason is not None or not self._lbfgs_restartable():
                break
            reason, n = self._lbfgs_restart(r_first)
            its += n
        return reason, its

    def _lbfgs_max_it(self) -> int:
        v = self.scene.solver.lbfgs_max_it
        v = LBFGS_MAX_IT if v is None else v
        return v if v == 0 or self._descent_it is None else self._descent_it

    def _lbfgs_restartable(self) -> bool:
        """Whether the last L-BFGS stopped where a fresh H₀ can help (LBFGS_RESTARTS)."""
        return (self._descent_it is None and self.scene.solver.linear == "direct"
                and self._lbfgs_why in _LBFGS_RESTARTABLE)

    def _descent_lbfgs(self, qn: PETSc.KSP | None, r_first: float) -> tuple[int | None, int]:
        """A descent's L-BFGS (`_descent_it` iterations in all), H₀ refreshed as it travels.

        The first DESCENT_REFRESH_IT iterations use `qn` (None: H₀ factorised at z, as
        `_lbfgs_restart` does); each further stretch starts from
        H₀ factorised at the state reached (`_lbfgs_restart`), also after a stop where a
        fresh H₀ can help (no acceptable step, no descent direction). Every H₀ is positive
        definite, so every iteration goes downhill. (reason, its) as `_lbfgs`.
        """
        total = self._descent_it
        refresh = DESCENT_REFRESH_IT > 0 and self.scene.solver.linear == "direct"
        chunk = min(DESCENT_REFRESH_IT, total) if refresh else total
        reason, its = (self._lbfgs(qn, r_first, limit=chunk) if qn is not None
                       else self._lbfgs_restart(r_first, limit=chunk, what="starts"))
        while (refresh and reason is None and its < total
               and self._lbfgs_why in _LBFGS_RESTARTABLE):
            reason, n = self._lbfgs_restart(r_first, limit=min(chunk, total - its))
            its += n
            if reason is None and n == 0:
                break
        return reason, its

    def _lbfgs_restart(self, r_first: float, limit: int | None = None, what: str = "restarts"
                       ) -> tuple[int | None, int]:
        """L-BFGS again from z with H₀ factorised here (see LBFGS_RESTARTS); (reason, its).

        H₀ = K_z⁻¹ if K_z is positive definite there, else (K_z + σI)⁻¹ with σ from the
        Rayleigh quotient of an unstable direction, as the saddle escape's
        (`stability._shifted_hessian`). `limit`: as `_lbfgs`'s; `what`: for the log.
        """
        ksp = self.factorise()
        if stability.inertia_of(ksp).negative == 0:
            log.info("L-BFGS %s with H0 = K_z at ‖r‖ = %.3e", what, self._res_norms[-1])
            return self._lbfgs(ksp, r_first, limit)
        try:
            v, rho = stability.unstable_direction(self)
            v.destroy()
        except RuntimeError:
            rho = None
        H = None if rho is None else stability._shifted_hessian(self, rho)
        if H is None:  # the Rayleigh quotient underestimates the most negative eigenvalue
            top = stability.ESCAPE_SHIFT_FACTOR * 4 ** (stability.ESCAPE_SHIFT_TRIES - 1)
            base = max(self._diagonal_shift(), 4 * top * abs(rho or 0.0)
                       / stability.ESCAPE_SHIFT_FACTOR)
            log.info("L-BFGS %s: K_z + σI indefinite for σ up to %.0f|ρ|; σ scaled from "
                     "%.3e (2e-3 × mean |diag K_z| or 4× the last), %d more tries", what, top,
                     stability.ESCAPE_SHIFT_FACTOR * base, FALLBACK_SHIFT_TRIES)
            H = stability._shifted_hessian(self, base, tries=FALLBACK_SHIFT_TRIES)
        if H is None:
            self._lbfgs_why = "no positive definite H0"
            return None, 0
        try:
            log.info("L-BFGS %s with H0 = (K_z + σI) at ‖r‖ = %.3e", what, self._res_norms[-1])
            return self._lbfgs(H.ksp, r_first, limit)
        finally:
            H.destroy()

    def _diagonal_shift(self, assemble: bool = False) -> float:
        """1e-3 × the mean |diagonal| of K_z at z: the ρ `stability._shifted_hessian` scales σ by.

        K_z is assembled if `assemble` or if the last Jacobian is not at z.
        """
        A = self.jacobian() if assemble or not self._jacobian_current() else self.A
        diag = A.getDiagonal()
        scale = diag.norm(PETSc.NormType.NORM_1) / diag.getSize()
        diag.destroy()
        return 1e-3 * scale

    @staticmethod
    def _lbfgs_extension(hist: list[float], goal: float) -> int:
        """Iterations to add at L-BFGS's limit (0 or LBFGS_EXTEND; see LBFGS_EXTEND).

        `hist`: ‖r‖ before the first iteration and after each. The mean rate over the last
        w = LBFGS_RATE_WINDOW iterations (all of them, if fewer; at least 2),
        ρ = (‖r_n‖ / ‖r_{n−w}‖)^{1/w}, projects ln(goal / ‖r_n‖) / ln ρ more iterations;
        within LBFGS_EXTEND they are granted.
        """
        w = min(LBFGS_RATE_WINDOW, len(hist) - 1)
        if LBFGS_EXTEND <= 0 or w < 2 or not hist[-1] > 0 or not hist[-1 - w] > 0:
            return 0
        rate = (hist[-1] / hist[-1 - w]) ** (1.0 / w)
        if not rate < 1.0:
            return 0
        need = np.log(goal / hist[-1]) / np.log(rate)
        if need > LBFGS_EXTEND:
            return 0
        log.info("L-BFGS at its limit with ‖r‖ = %.3e, %.2f per iteration: %d more "
                 "(the goal %.1e in about %.0f)", hist[-1], rate, LBFGS_EXTEND, goal, need)
        return LBFGS_EXTEND

    def _max_tangent(self) -> float:
        """The largest moment tangent coordinate |s_i| in z (0 without free moments)."""
        if not self.n_extra:
            return 0.0
        local = 0.0
        if self.rank == self.owner:
            ext = self.z.getArray(readonly=True)[self.n_free + self.par.n_w:]
            local = float(np.max(np.abs(ext))) if ext.size else 0.0
        return self.comm.allreduce(local, op=MPI.MAX)

    def _lbfgs(self, ksp: PETSc.KSP, r_first: float, limit: int | None = None
               ) -> tuple[int | None, int]:
        """L-BFGS from z with H₀ = `ksp`'s factorisation (see LBFGS_MAX_IT); (reason, its).

        `limit`: the iteration limit, default `_lbfgs_max_it()`.

        Only with H₀ positive definite (its LDLᵀ inertia): then −H r is a descent direction.
        The step is accepted by Armijo's test on Π, or, where the predicted decrease is below
        the round-off of Π, by a smaller residual. Pairs (s, y) with sᵀy ≤ 0 are skipped.
        reason is None when Newton has to finish (iteration limit, no acceptable step;
        with a moment coordinate beyond LBFGS_MAX_TANGENT the coordinates are rebased and the
        memory cleared): z is then the last accepted iterate, the lowest energy reached.
        """
        from .stability import inertia_of

        R = PETSc.SNES.ConvergedReason
        if inertia_of(ksp).negative > 0:
            log.info("L-BFGS skipped: the last factorisation is indefinite")
            self._lbfgs_why = "indefinite H0"
            return None, 0
        rtol, atol, _, _ = self.snes.getTolerances()
        goal = max(atol, rtol * r_first)
        z, r = self.z, self.r
        self.set_state(z)
        E = self.energy()
        self.residual(r)
        fn = r.norm()
        if fn <= goal:
            return R.CONVERGED_FNORM_ABS if fn <= atol else R.CONVERGED_FNORM_RELATIVE, 0
        S, Y, rho = [], [], []
        d, q, z_old, r_old = z.duplicate(), z.duplicate(), z.duplicate(), z.duplicate()
        its, why = 0, "limit"
        limit = self._lbfgs_max_it() if limit is None else limit
        hist, extended = [float(fn)], False
        try:
            while True:
                if its >= limit:
                    if extended or self._descent_it is not None:
                        break
                    extended = True
                    limit += self._lbfgs_extension(hist, goal)
                    if its >= limit:
                        break
                # two-loop recursion: d = −H r
                r.copy(q)
                alphas = []
                for s_k, y_k, rho_k in zip(reversed(S), reversed(Y), reversed(rho),
                                           strict=True):
                    a = rho_k * s_k.dot(q)
                    alphas.append(a)
                    q.axpy(-a, y_k)
                ksp.solve(q, d)
                if ksp.getConvergedReason() <= 0:
                    why = (f"KSP reason {ksp.getConvergedReason()} "
                           f"{stability.mumps_status(ksp)}")
                    break
                for s_k, y_k, rho_k, a in zip(S, Y, rho, reversed(alphas), strict=True):
                    d.axpy(a - rho_k * y_k.dot(d), s_k)
                d.scale(-1.0)
                gd = r.dot(d)
                if not gd < 0:
                    why = "no descent direction"
                    break
                z.copy(z_old)
                r.copy(r_old)
                tiny = abs(gd) < 1e3 * np.finfo(float).eps * max(abs(E), 1.0)
                alpha, accepted = 1.0, False
                for _ in range(LBFGS_BACKTRACKS + 1):
                    z_old.copy(z)
                    z.axpy(alpha, d)
                    self.set_state(z)
                    E_new = self.energy()
                    if np.isfinite(E_new):
                        if tiny:  # Π cannot resolve the step: judge it by the residual
                            self.residual(r)
                            if r.norm() < fn:
                                accepted = True
                                break
                        elif E_new <= E + LBFGS_ARMIJO * alpha * gd:
                            self.residual(r)
                            accepted = True
                            break
                    alpha *= 0.5
                if not accepted:
                    z_old.copy(z)
                    r_old.copy(r)
                    self.set_state(z)
                    why = "no acceptable step"
                    break
                its += 1
                fnew = r.norm()
                self._res_norms.append(float(fnew))
                hist.append(float(fnew))
                log.debug("L-BFGS %d: ‖r‖ = %.3e, step %.3g", its, fnew, alpha)
                if not np.isfinite(fnew):
                    why = "non-finite residual"
                    break
                if fnew <= goal:
                    log.info("L-BFGS converged in %d iterations (‖r‖ = %.3e)", its, fnew)
                    return (R.CONVERGED_FNORM_ABS if fnew <= atol
                            else R.CONVERGED_FNORM_RELATIVE), its
                s_new, y_new = z.copy(), r.copy()
                s_new.axpy(-1.0, z_old)
                y_new.axpy(-1.0, r_old)
                sy = s_new.dot(y_new)
                if sy > 0:
                    S.append(s_new)
                    Y.append(y_new)
                    rho.append(1.0 / sy)
                    if len(S) > LBFGS_MEMORY:
                        for v in (S.pop(0), Y.pop(0)):
                            v.destroy()
                        rho.pop(0)
                else:
                    s_new.destroy()
                    y_new.destroy()
                E, fn = E_new, fnew
                if self._max_tangent() > LBFGS_MAX_TANGENT:
                    self._rebase_moments()
                    self.residual(r)  # the same state in the new coordinates
                    fn = r.norm()
                    for v in (*S, *Y):
                        v.destroy()
                    S, Y, rho = [], [], []
                    log.debug("L-BFGS %d: moment coordinates rebased, memory cleared", its)
        finally:
            for v in (d, q, z_old, r_old, *S, *Y):
                v.destroy()
        self._lbfgs_why = why
        log.info("L-BFGS stops after %d (%s) at ‖r‖ = %.3e", its, why, fn)
        self.set_state(z)
        return None, its

    def _newton(self, r_first: float | None = None, budget: int | None = None
                ) -> tuple[int, int]:
        """SNES Newton in two phases (see `solve`); (reason, iterations).

        `r_first`: the residual the solve started from, if chord iterations came first (the
        relative tolerance refers to it; their residual norms are kept in the record).
        `budget`: at most this many iterations in phase 1 (all its shifted retries).
        """
        if r_first is None:
            self._res_norms = []
        self._chord_its = len(self._res_norms) - 1 if r_first is not None else 0
        self._r_first = r_first
        self._r_phase2 = np.inf
        self._r_last = np.inf
        # phase 1: energy line search; where the Newton direction is no descent direction
        # (indefinite Hessian near a saddle or snap-through) retry with K_z + μI, μ growing
        self._phase = 1
        self.set_state(self.z)
        self.residual(self.r)
        its = 0
        mu_scale = None
        try:
            for attempt in range(SHIFT_TRIES + 1):
                its += self._snes_solve(None if budget is None else budget - its)
                reason = self._snes_reason()
                if reason != PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH:
                    break
                if attempt == SHIFT_TRIES or (budget is not None and its >= budget):
                    break
                if mu_scale is None:
                    diag = self.jacobian().getDiagonal()
                    mu_scale = diag.norm(PETSc.NormType.NORM_1) / diag.getSize()
                    diag.destroy()
                self._rebase_moments()  # keep |s| small: the moment map degenerates at π
                # grow from the current shift (an accepted step may have relaxed it)
                self._shift = max(10.0 * self._shift, mu_scale * SHIFT_START)
                self._shift_max = max(self._shift_max, self._shift)
                log.debug("line search failed: modified Newton with shift %.3e", self._shift)
        finally:
            self._shift = self._shift_max = 0.0
        if reason == PETSc.SNES.ConvergedReason.CONVERGED_ITS:
            # phase 2: full Newton steps inside the quadratic basin
            self._rebase_moments()
            self._phase = 2
            self._r_last = np.inf
            z_basin = self._zsave2
            self.z.copy(z_basin)
            self._set_linesearch("basic")
            old_max = self.snes.getTolerances()[3]
            self.snes.setTolerances(max_it=POLISH_STEPS)
            try:
                its += self._snes_solve()
            finally:
                self.snes.setTolerances(max_it=old_max)
                self._set_linesearch(self._linesearch)
            reason = self._snes_reason()
            if reason == PETSc.SNES.ConvergedReason.CONVERGED_ITS:  # not expected in phase 2
                reason = PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT
            if reason <= 0:
                # phase 3: full steps left the basin (seen with inverted cells, where K_z can
                # be indefinite near the minimum): back to where phase 2 started and on with
                # the energy line search, now to the tolerances themselves
                log.debug("full Newton steps diverged (%s): line search to the tolerance",
                          _REASONS.get(reason, reason))
                z_basin.copy(self.z)
                self._phase = 3
                its += self._snes_solve()
                reason = self._snes_reason()
                if reason == PETSc.SNES.ConvergedReason.CONVERGED_ITS:
                    reason = PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT
        return reason, its

    def _snes_reason(self) -> int:
        """SNES's converged reason, where CONVERGED_SNORM_RELATIVE is judged by the residual.

        PETSc's newtonls (SNESSolve_NEWTONLS, 3.18) returns CONVERGED_SNORM_RELATIVE without
        calling the convergence test when the line search fails on a step below stol ‖z‖. That
        is convergence only if the residual meets the tolerances or lies at the round-off of
        the forces (ROUNDOFF_FLOOR ‖f‖₁, ROUNDOFF_ABS E R² √unknowns); otherwise it is the
        line search's failure, DIVERGED_LINE_SEARCH (phase 1 then retries with a shift).
        """
        reason = self.snes.getConvergedReason()
        if reason != PETSc.SNES.ConvergedReason.CONVERGED_SNORM_RELATIVE:
            return reason
        fnorm = float(self.snes.getFunctionNorm())
        rtol, atol, _, _ = self.snes.getTolerances()
        r_first = self._r_first if self._r_first is not None else np.inf
        floor = max(ROUNDOFF_FLOOR * self._scale,
                    ROUNDOFF_ABS * self.scene.matrix.youngs_modulus * np.sqrt(self.N_z))
        if np.isfinite(fnorm) and (fnorm <= atol or fnorm <= rtol * r_first or fnorm <= floor):
            log.debug("Newton's step fell below stol ‖z‖ at ‖r‖ = %.3e: converged", fnorm)
            return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS
        log.debug("line search failed on a step below stol ‖z‖ at ‖r‖ = %.3e", fnorm)
        return PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH

    def _snes_solve(self, max_it: int | None = None) -> int:
        """snes.solve from z, with at most `max_it` iterations (≥ 1) if given; its iterations.

        If the linear solve failed for lack of MUMPS workspace (dynamic pivoting outgrew the
        analysis' estimate, INFOG(1) = -9: the paper sample's cov⇉ member at seed 4, 131.5 %,
        where every Newton then failed at its first factorisation), the factorisation is
        redone with a larger ICNTL(14), which the later ones keep, and the solve goes on
        once from where it stopped.
        """
        its = 0
        for _ in range(2):
            if max_it is None:
                self.snes.solve(None, self.z)
            else:
                old = self.snes.getTolerances()[3]
                self.snes.setTolerances(max_it=max(1, min(old, max_it - its)))
                try:
                    self.snes.solve(None, self.z)
                finally:
                    self.snes.setTolerances(max_it=old)
            its += self.snes.getIterationNumber()
            if (self.snes.getConvergedReason() != PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE
                    or (max_it is not None and its >= max_it)):
                break
            ksp = self.snes.getKSP()
            if not stability.retry_with_workspace(ksp, ksp.getOperators()[0]):
                break
        return its

    def _term_refs(self) -> list:
        return [t.reference() if hasattr(t, "reference") else None for t in self.terms]

    def _set_term_refs(self, refs: list) -> None:
        for t, ref in zip(self.terms, refs, strict=True):
            if ref is not None:
                t.set_reference(ref)

    def snapshot(self) -> dict:
        """Return a copy of the whole state: z, applied loads and the terms' references."""
        return {"z": self.z.copy(), "load": self.load_state(), "field": self.field.copy(),
                "refs": self._term_refs()}

    def restore(self, snap: dict) -> None:
        """Return to a `snapshot` (the snapshot stays valid; `drop` frees it)."""
        self._set_term_refs(snap["refs"])
        self._set_load(*snap["load"])
        self.set_field(snap["field"])
        snap["z"].copy(self.z)
        self.set_state(self.z)

    @staticmethod
    def drop(snap: dict) -> None:
        """Free the PETSc vector of a snapshot."""
        snap["z"].destroy()

    def _rebase_moments(self) -> None:
        """Fold the moment tangent coordinates s into the terms' references (s = 0 after)."""
        if not self.n_extra:
            return
        qa = self.q_aug()
        for t in self.terms:
            if getattr(t, "n_extra", 0):
                t.rebase(qa)
        if self.rank == self.owner:
            self.z.getArray()[self.n_free + self.par.n_w:] = 0.0
        self.z.assemble()
        self.set_state(self.z)

    # ------------------------------------------------------------------ load continuation seam
    def load_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the currently applied (face values, constraint values)."""
        return self.dir_values.copy(), np.array(self.constraints.rhs, dtype=float)

    def _set_load(self, dir_values: np.ndarray, d: np.ndarray) -> None:
        self.dir_values = np.asarray(dir_values, dtype=float).copy()
        for i, v in enumerate(d):
            self.constraints.set_rhs(i, v)

    def step_load(self, dir_values: np.ndarray, d: np.ndarray, solve: bool = True
                  ) -> SolveRecord | None:
        """Move the prescribed values to (dir_values, d) and re-equilibrate.

        A tangent predictor moves the free unknowns with the prescribed increment (one linear
        solve with K_z), then chord iterations with the same factorisation and SNES correct
        (`solve`; unless `solve` is False: predictor only, for tests). K_z and its
        factorisation are those of the stability check at this state when it made them
        (`factorise`); else they are made here (`factorise`, for a direct solver with chord
        iterations; otherwise SNES's own solver for the predictor and no chord). On failure
        the previous state is restored and `SolveError` propagates (the caller cuts the step).
        """
        kept = self._kept_ksp()  # a factorisation of K_z at this state (stability check)
        current = kept is not None and self._jacobian_current()
        if self.snes is None:  # before the load changes: set-up assembles at the current state
            self.snes = self._make_snes()
            if current:  # at the same state: K and K_z still are the kept ones
                self._kept = (*self._kept[:2], self._jac_serial)
        z_old = self._zsave
        self.z.copy(z_old)
        old = self.load_state()
        qd_old = self.par.q_d()
        sc = self.scene.solver
        if kept is None and sc.method == "newton" and sc.linear == "direct" and sc.chord_max_it:
            kept, current = self.factorise(), True  # for the predictor and the chord
        self.set_state(self.z)
        self.residual(self.r)
        if not current:
            A = self.jacobian()  # (else K and K_z are those of the kept factorisation)
        self._set_load(dir_values, d)
        try:
            dq = self.par.q_d() - qd_old
        except rigid.ConstraintError:
            self._set_load(*old)
            raise
        # the prescribed increment in full space, exact on the particle surfaces (a linearised
        # rotation would leave O(θ²) gaps next to the surface that strain the first cell layer)
        du = self._du
        with du.localForm() as dl:
            dl.set(0.0)
        arr = du.getArray()
        arr[self.dir_dofs] = self.dir_values - old[0]
        q_new = self.q + dq
        for s in self.surfaces:
            p = s.particle
            sl_u, sl_t = slice(6 * p, 6 * p + 3), slice(6 * p + 3, 6 * p + 6)
            d_p = (rigid.slave_displacement(q_new[sl_u], q_new[sl_t], self.R_ref[p], s.arms)
                   - rigid.slave_displacement(self.q[sl_u], self.q[sl_t], self.R_ref[p], s.arms))
            for c in range(3):
                arr[3 * s.nodes + c] = d_p[:, c]
        du.assemble()
        Kdu = self._Kdu
        self.K.mult(du, Kdu)
        rhs = self._rhs
        self._restrict(Kdu, rhs)
        # K and K_z are the last Jacobian's, at this state (kept, or assembled above): so is
        # its particle block
        Hq = self._Hq
        if self.rank == self.owner and self.n_w:
            rarr = rhs.getArray()
            dqa = np.concatenate([dq, np.zeros(self.n_extra)])
            rarr[self.n_free:] += self.T_aug.T @ (Hq @ dqa)
        rhs.axpy(1.0, self.r)
        rhs.scale(-1.0)
        if kept is not None:
            ksp = kept
        else:
            ksp = self.snes.getKSP()
            ksp.setOperators(A)
        dz = self._dz
        ksp.solve(rhs, dz)
        if (ksp.getConvergedReason() <= 0 and kept is None
                and stability.retry_with_workspace(ksp, A)):
            ksp.solve(rhs, dz)
        if ksp.getConvergedReason() <= 0:
            self._set_load(*old)
            z_old.copy(self.z)
            self.set_state(self.z)
            raise SolveError(f"predictor linear solve failed: KSP reason "
                             f"{ksp.getConvergedReason()} {stability.mumps_status(ksp)}")
        self.z.axpy(1.0, dz)
        if not solve:
            self.set_state(self.z)
            return None
        self._safeguard_predictor(z_old, dz)
        try:
            return self.solve(chord=kept, max_it=STEP_NEWTON_IT)
        except SolveError:
            self._set_load(*old)
            z_old.copy(self.z)
            self.set_state(self.z)
            raise

    def _safeguard_predictor(self, z_old: PETSc.Vec, dz: PETSc.Vec) -> float:
        """Keep the tangent predictor z_old + dz only where it beats no predictor at all.

        Near an instability K_z is nearly singular and the tangent step can overshoot by
        orders of magnitude (the free member of the paper's sample, unloading at 29 %: a
        residual of 1e6 against 1e1 without a predictor; neither L-BFGS nor Newton recovered).
        The residual at z_old + α dz is compared with that at z_old (the new loads on the
        old state) for α = 1, 1/2, 1/4, 1/8, and the first α whose residual is at most
        `PREDICTOR_TOLERANCE` times it is taken; α = 0 if none. Sets self.z (and the
        state) and returns α. Costs two residual assemblies per step when the tangent step
        is good (α = 1, the usual case).
        """
        def norm_at(alpha: float) -> float:
            z_old.copy(self.z)
            if alpha:
                self.z.axpy(alpha, dz)
            self.set_state(self.z)
            self.residual(self.r)
            return self.r.norm()

        r0 = norm_at(0.0)
        chosen, tried = 0.0, []
        for alpha in PREDICTOR_BACKTRACK:
            ra = norm_at(alpha)
            tried.append((alpha, ra))
            if np.isfinite(ra) and ra <= PREDICTOR_TOLERANCE * r0:
                chosen = alpha
                break
        if chosen != 1.0:
            log.info("tangent predictor cut to α = %g: residual %s, %.3e without a predictor",
                     chosen, ", ".join(f"{r:.3e} at α = {a:g}" for a, r in tried), r0)
            if chosen == 0.0:
                norm_at(0.0)
            # (else self.z is z_old + chosen dz, the state set at it)
        return chosen

    def relax(self, min_fraction: float = 1.0 / 256) -> list[SolveRecord]:
        """Reach the scene's prescriptions from the current state by adaptive continuation.

        The prescribed values are ramped by a load factor t from 0 (current) to 1 (target):
        one step if it converges, otherwise halving steps, growing again after easy ones.
        """
        start = self.load_state()
        target = (self.dir_target, self.d_target)
        t, dt = 0.0, 1.0
        recs = []
        while t < 1.0 - 1e-14:
            dt = min(dt, 1.0 - t)
            tn = t + dt
            try:
                rec = self.step_load(start[0] + tn * (target[0] - start[0]),
                                     start[1] + tn * (target[1] - start[1]))
            except SolveError as err:
                if dt / 2 < min_fraction:
                    raise SolveError(f"load continuation stalled at fraction {t:.4g}: {err}",
                                     err.reason, err.iterations) from err
                log.info("step to load fraction %.4g failed (%s); halving", tn, err)
                dt /= 2
                continue
            recs.append(rec)
            log.info("load fraction %.4g: %s in %d Newton iterations", tn, rec.reason,
                     rec.iterations)
            t = tn
            if rec.iterations <= 4:
                dt *= 2
        if not recs:  # nothing prescribed: still equilibrate
            recs.append(self.solve())
        return recs

    def _ramp(self, apply, what: str, min_fraction: float = 1.0 / 1024) -> list[SolveRecord]:
        """Adaptive continuation in a parameter: apply(t) sets it at t ∈ [0, 1], t = 0 current.

        Tries t = 1 first. A stage starts with the descent (`RAMP_DESCENT`), Newton finishes
        where it stops short; steps halve on failure (also after `RAMP_STAGE_IT` Newton
        iterations without convergence) and double after easy solves (≤ 4 Newton
        iterations). Without RAMP_DESCENT a stage starts with Newton and, if it is not the
        first, whole jump, is re-minimised by descent (`_ramp_descend`) before it halves.
        On a stall the last converged t stays applied and `SolveError` says where.
        """
        t, dt, recs = 0.0, 1.0, []
        while t < 1.0 - 1e-14:
            dt = min(dt, 1.0 - t)
            tn = t + dt
            apply(tn)
            failure = None
            try:
                rec = self.solve(max_it=RAMP_STAGE_IT, descend=RAMP_DESCENT)
            except SolveError as err:
                failure = err
                # not for the first, whole jump: from that far, halving is cheaper (the
                # paper's sample switching its moments on: 4 + 10 iterations in halves,
                # 15 + 26 with a descent at full moment)
                rec = (self._ramp_descend(what, tn, err)
                       if dt < 1.0 and not RAMP_DESCENT else None)
            if rec is None:
                err = failure
                apply(t)
                if dt / 2 < min_fraction:
                    raise SolveError(f"{what} continuation stalled at fraction {t:.4g}: {err}",
                                     err.reason, err.iterations) from err
                log.info("%s step to fraction %.4g failed (%s); halving", what, tn, err)
                dt /= 2
                continue
            recs.append(rec)
            log.info("%s fraction %.4g: %s in %d Newton iterations (%d L-BFGS)", what, tn,
                     rec.reason, rec.iterations, rec.chord_iterations)
            t = tn
            if rec.iterations <= 4:
                dt *= 2
        return recs

    def _ramp_descend(self, what: str, tn: float, err: SolveError) -> SolveRecord | None:
        """Re-minimise a ramp stage whose Newton failed, by L-BFGS from the stage's start.

        Where the branch a ramp follows folds (moments flipping under the field), Newton's
        direction stops being a descent direction, its line search fails, and the shifted
        retries use up the stage's iterations (the quick free sample at B_x = 3 B0 stalled
        at ‖r‖ = 2e-2 with the field at 51 %). L-BFGS with H₀ = (K + σI)⁻¹, σ grown until
        K + σI is positive definite (`stability._shifted_hessian`, as the saddle escape
        does), only goes downhill: it finds the minimum past the fold at the same t. Returns
        its record, or None (the caller halves the stage) if that fails too or is off.
        """
        if err.reason in (PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE,
                          PETSc.SNES.ConvergedReason.DIVERGED_FNORM_NAN):
            return None
        from . import stability

        H = stability._shifted_hessian(self, self._diagonal_shift(assemble=True))
        if H is None:
            return None
        self._descent_it = DESCENT_LBFGS_IT
        try:
            rec = self.solve(qn=H.ksp)
        except SolveError as err2:
            log.info("%s step to fraction %.4g: descent re-minimisation failed too (%s)",
                     what, tn, err2)
            return None
        finally:
            self._descent_it = None
            H.destroy()
        log.info("%s step to fraction %.4g: Newton stalled (%s); re-minimised by descent",
                 what, tn, err)
        return rec

    def ramp_field(self, B=None) -> list[SolveRecord]:
        """Switch the external field on, from the applied one to B, by adaptive continuation.

        Default B: the scene's ``magnetics.field``.
        """
        target = self.field_target if B is None else np.asarray(B, dtype=float)
        start = self.field.copy()
        if not self.terms or np.array_equal(start, target):
            self.set_field(target)
            return []
        return self._ramp(lambda t: self.set_field(start + t * (target - start)), "field")

    def switch_field(self, B=None) -> list[SolveRecord]:
        """Switch the field on at once and re-equilibrate by FIRE, then Newton: the paper's way.

        The paper applies the field to the equilibrated, anchored sample and lets FIRE relax it
        (Sec. II–III), a damped dynamics from the zero-field state. The minimum it ends in can
        differ from the one the continuation of `ramp_field` follows (benchmarks/
        field_switch.py). FIRE stops at ``solver.rtol`` relative to its first residual; a
        Newton solve then polishes to the solver's tolerances. Default B: the scene's
        ``magnetics.field``.
        """
        target = self.field_target if B is None else np.asarray(B, dtype=float)
        unchanged = np.array_equal(self.field, target)
        self.set_field(target)
        if not self.terms or unchanged:
            return []
        recs = [self.solve(method="fire")]
        log.info("field switched on: FIRE %s in %d steps", recs[0].reason, recs[0].iterations)
        recs.append(self.solve(method="newton"))
        return recs

    def ramp_moments(self) -> list[SolveRecord]:
        """Switch the moments on (dipoles and WCA at scale t·m, t: 0 → 1) from a rest state.

        One solve at full moment when it converges; strong attraction (large m, small gaps)
        takes several steps. The state at t = 0 must be an equilibrium without magnetism
        (the reference state before any prescription).
        """
        terms = [t for t in self.terms if hasattr(t, "set_moment_scale")]
        if not terms:
            return []

        def apply(t):
            for term in terms:
                term.set_moment_scale(t)

        return self._ramp(apply, "moment")

    def equilibrate(self) -> list[SolveRecord]:
        """The paper's set-up (Sec. III): moments on, equilibrate, anchor, then add the field.

        1. Switch the moments on by continuation from the reference state (`ramp_moments`).
        2. Reach the scene's prescriptions (`relax`), still without field.
        3. cov-alternating: fix the equilibrated free moments to the particle frames and
           re-equilibrate (a no-op solve when nothing changes).
        4. Ramp the field to ``magnetics.field`` (`ramp_field`) and re-equilibrate; with
           ``magnetics.apply_field = "fire"`` switch it on at once instead (`switch_field`).
        """
        recs = self.ramp_moments()
        recs += self.relax()
        if self.fix_moments_pending:
            self.fix_moments_to_frames()
            recs.append(self.solve())
        if self.scene.magnetics.apply_field == "fire":
            recs += self.switch_field()
        else:
            recs += self.ramp_field()
        return recs

    def rebase(self) -> None:
        """Fold the rotation increments into R_ref and reset them (between load steps).

        Only for free rotations: a prescribed rotation vector is defined relative to the
        reference configuration, so a scene that prescribes one cannot be rebased.
        """
        for row in self.constraints.rows:
            if any(k % 6 >= 3 for k in row):
                raise RuntimeError("rebase: particle rotations are constrained (prescribed)")
        if self.terms:
            raise RuntimeError("rebase: particle terms keep their own reference frames")
        for p in range(self.N):
            self.R_ref[p] = self.rotation(p)
        qnew = self.q.copy()
        qnew.reshape(-1, 6)[:, 3:] = 0.0
        w = self.par.w_of(qnew)
        if self.rank == self.owner and self.n_w:
            self.z.getArray()[self.n_free:self.n_free + self.par.n_w] = w
        self.z.assemble()
        self.set_state(self.z)

    def destroy(self) -> None:
        """Destroy the PETSc objects (collective)."""
        self._destroy_factorisation()
        for obj in (self.snes, self.A, self.Kz, self._KP, self.K, self._Kb, self.P, self.b,
                    self.r, self.z,
                    self._du, self._Kdu, *self._zwork, *self._nns):
            if obj is not None:
                obj.destroy()
        self.snes = self.A = self.Kz = self._KP = None
        # PETSc 3.18 defers the destruction of objects freed by Python's garbage collector and
        # cleans them up in PetscFinalize with an allreduce that ranks can enter unevenly
        # (seen here: `mpirun -n 2` hanging at exit). Clean up collectively now instead.
        gc.collect()
        PETSc.garbage_cleanup(self.comm)
        PETSc.garbage_cleanup(self.mesh.comm)
