"""The displacement model: matrix plus rigid particles as one reduced energy Π(z).

With the reduced layout z of `ferrofem.layout` and the prolongation P = ∂u_full/∂z (rebuilt
at the current rotations):

    Π(z) = Π_e(u(z)) + Π_ext(q),    r_z = Pᵀ r_e + Tᵀ ∂Π_ext/∂q,
    K_z = Pᵀ K_e P + Tᵀ (G + ∂²Π_ext/∂q²) T,

with r_e, K_e the residual and Jacobian of the matrix energy (UFL, `ferrofem.elasticity`), and
G the geometric stiffness of the rotating particles, G_p = Σ_i r_e,i · ∂²u_i/∂θ_p²
(docs/theory.md, "The reduced system"). PETSc forms Pᵀ K_e P in parallel, as Pᵀ(K_e P). Π_ext
holds the applied loads (−F·U − T·θ) and the particle terms (the magnetic energy), each a
`ParticleTerm`.

A nonlinear solver sees the model through a small interface: the state z (`z`, `set_state`),
`energy`, `residual`, `jacobian` (the matrix `A`), the kept factorisation (`factorise`,
`kept_ksp`, `jacobian_current`), and the bookkeeping of a solve (`snapshot`/`restore`,
`term_refs`, `rebase_moments`, `inverted_cells`).
"""

from __future__ import annotations

import gc
import logging
import time
from typing import Protocol

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc

import numpy as np

from . import elasticity, formulations, linalg, loads, rigid, rotations
from .distribute import load_mesh
from .layout import ReducedLayout
from .meshing import particle_tag
from .outputs import StateOutputs

log = logging.getLogger(__name__)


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


class DisplacementModel(StateOutputs):
    """The displacement formulation: Lagrange elements of ``mesh.degree`` for u.

    Args:
        scene: a validated `ferrofem.scene.Scene`.
        comm: MPI communicator (the mesh is distributed over it).
        constraints: particle constraints C q = d; default: those of the scene's load
            (prescribed particles; clamps when the scene asks for them).
        mesh: optionally a prebuilt (mesh, cell_tags, facet_tags, info) tuple.
        mesh_path: the ``.msh`` file to read instead of the cache's (`meshing.load_mesh`).
    """

    def __init__(self, scene, comm: MPI.Comm, constraints: rigid.ParticleConstraints | None = None,
                 mesh=None, mesh_path=None):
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
        self.forms = formulations.make_forms(
            self.V, scene.matrix.youngs_modulus, scene.matrix.poisson_ratio,
            formulation=scene.mesh.formulation, energy=scene.matrix.energy)
        self.u = self.forms.u
        self.detF = elasticity.DetF(self.u)
        im = self.V.dofmap.index_map
        self.n_nodes = im.size_local
        self.n_own = 3 * self.n_nodes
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
        counts = comm.allreduce(np.array([s.nodes.size for s in self.surfaces],
                                         dtype=np.int64), op=MPI.SUM)
        if self.N and np.any(counts == 0):
            raise RuntimeError(f"particles without surface nodes: {np.flatnonzero(counts == 0)}")

        # --- prescribed displacement dofs on box faces (values reached by load continuation)
        self.face_nodes = loads.face_nodes(self.V, self.facet_tags, self.n_nodes)
        self.dir_dofs, self.dir_target = loads.face_dirichlet(scene, self.face_nodes)
        if np.any(slave[self.dir_dofs]):
            raise RuntimeError("a particle surface touches a prescribed box face")
        self.dir_values = np.zeros_like(self.dir_target)  # currently applied values
        is_dir = np.zeros(self.n_own, dtype=bool)
        is_dir[self.dir_dofs] = True
        self.free = np.flatnonzero(~slave & ~is_dir)
        self.n_free = self.free.size

        # --- particle constraints, applied loads and particle terms
        self.clamp_rows: dict[str, int] = {}
        if constraints is None:
            constraints, self.clamp_rows = loads.scene_constraints(scene, self.centers, comm)
        self.constraints = constraints
        self.par = rigid.parametrise(self.constraints)
        # the run starts from the reference state; `relax` ramps the values to their targets
        self.d_target = np.array(self.constraints.rhs, dtype=float)
        for i in range(len(self.constraints.rhs)):
            self.constraints.set_rhs(i, 0.0)
        self.f_ext = scene.applied_loads()
        self.R_ref = np.tile(np.eye(3), (self.N, 1, 1))
        self.field_target = np.asarray(scene.magnetics.field, dtype=float)
        self.field = np.zeros(3)  # field currently applied (switched on by `equilibrate`)
        self.terms, self.fix_moments_pending = loads.magnetic_terms(scene.magnetics,
                                                                    self.centers, comm)

        # --- PETSc objects for the full system
        self.b = dolfinx.fem.petsc.create_vector(self.forms.residual)
        # K is assembled blockwise into a BAIJ matrix (block size 3) and converted into the
        # AIJ matrix K that the products and MUMPS take: dolfinx's blocked insertion into AIJ
        # searches every one of a cell's 144 entries (benchmarks/RESULTS.md, "K assembled
        # blockwise"; PETSc 3.18 has no BAIJ × AIJ product)
        self._Kb = dolfinx.fem.petsc.create_matrix(self.forms.jacobian, "baij")
        self.K = None  # (created by the first `assemble_K`)
        self.q = np.zeros(6 * self.N)
        self.s = np.zeros(0)
        self._JB = None  # `jacobian_basis` of the current state
        self._P_stale = True  # P not yet at the current state
        self.layout = self.A = self.Kz = self._KP = self.z = self.r = None
        self.layout_serial = 0  # counts the layouts (a solver rebuilds its SNES on a new one)
        self.load_scale = 0.0  # ‖f‖₁ of the last residual: the size of the loads
        self.counts = {"residual": 0, "jacobian": 0}
        self.jacobian_serial = 0  # counts every Jacobian assembly (never reset)
        self._kept = linalg.KeptFactorisation(comm)
        self._Hq = None  # the particle block of the last Jacobian (on the owner rank)
        self._setup_reduced()
        self.timings["setup"] = time.perf_counter() - t0
        log.info("ferrogel: %d particles, %d matrix dofs, %d reduced unknowns (%d particle)",
                 self.N, comm.allreduce(self.n_own, op=MPI.SUM), self.N_z, self.n_w)

    # ------------------------------------------------------------------ the reduced layout
    def _setup_reduced(self, u_full: np.ndarray | None = None, q_aug: np.ndarray | None = None
                       ) -> None:
        """(Re)build the reduced layout z, carrying the state (u_full, q_aug) over if given.

        At set-up, when the terms change (`fix_moments_to_frames`, `replace_terms`) and when
        the constraints change (`fix_clamps`).
        """
        self._kept.destroy()
        for obj in (self.A, self.Kz, self._KP, self.z, self.r, self.layout):
            if obj is not None:
                obj.destroy()
        self.A = self.Kz = self._KP = None
        n_extra = int(sum(t.n_extra for t in self.terms))
        self.layout = ReducedLayout(self.comm, self.n_own, self.free, self.surfaces, self.par,
                                    n_extra)
        self.layout_serial += 1
        self.z = self.layout.create_vector()
        if u_full is not None:
            self.layout.fill(self.z, u_full, q_aug)
        self.r = self.z.duplicate()
        self._scratch = self.z.duplicate()
        self.set_state(self.z)

    @property
    def n_extra(self) -> int:
        """The particle terms' own unknowns (moment directions)."""
        return self.layout.n_extra

    @property
    def n_w(self) -> int:
        """The reduced particle unknowns w (constrained rigid modes and moment directions)."""
        return self.layout.n_w

    @property
    def N_z(self) -> int:
        """The global number of reduced unknowns."""
        return self.layout.N_z

    @property
    def T_aug(self) -> np.ndarray:
        """∂q_aug/∂w: the constraints' T and the identity of the terms' own unknowns."""
        return self.layout.T_aug

    @property
    def P(self) -> PETSc.Mat:
        """The prolongation ∂u_full/∂z (its values at the last Jacobian's state)."""
        return self.layout.P

    def replace_terms(self, terms: list, fix_moments_pending: bool = False) -> None:
        """Replace the particle terms and rebuild the layout, keeping the displacement state.

        Args:
            terms: the new particle terms (magnetics).
            fix_moments_pending: whether the moments are still to be fixed to the particle
                frames (cov-alternating before its free equilibration).
        """
        u_full = self.u.x.array[:self.n_own].copy()
        q = self.q.copy()
        self.terms = list(terms)
        self.fix_moments_pending = fix_moments_pending
        self._setup_reduced(u_full, q)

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
        m = term.moments(self.q_aug())
        # body-frame directions a_p with expm(θ_p) a_p = n_p at the current increments θ_p
        a = np.stack([rotations.expm(self.q[6 * p + 3:6 * p + 6]).T @ m[p] for p in range(self.N)])
        cov = CovMagnetics(self.centers, a, term.moment, field=term.field, wca=term.wca)
        self.replace_terms([cov if t is term else t for t in self.terms])
        log.info("moments fixed to the particle frames (cov-alternating)")

    def fix_clamps(self) -> None:
        """Fix each clamp's x translation at its current value (the stretch's loaded phase).

        Replaces the initial equilibration's constraint x_left + x_right = 0 (clamps free to
        translate relative to each other) by one row per clamp; the state is kept. Afterwards
        `clamp_rows` = {"left": row, "right": row} and `set_clamp_x` moves them.
        """
        U = self.q.reshape(-1, 6)[:, :3]
        cons, self.clamp_rows = loads.stretch_constraints(self.scene, self.centers, U,
                                                          self.constraints)
        q_aug = self.q_aug()
        u_full = self.u.x.array[:self.n_own].copy()
        self.constraints = cons
        self.par = rigid.parametrise(cons)
        self.d_target = np.array(cons.rhs, dtype=float)
        self._setup_reduced(u_full, q_aug)

    def set_field(self, B) -> None:
        """Apply the external field B (B0) to every magnetic term."""
        self.field = np.asarray(B, dtype=float).reshape(3).copy()
        for t in self.terms:
            if hasattr(t, "set_field"):
                t.set_field(self.field)

    # ------------------------------------------------------------------ kept factorisation
    def _state_key(self) -> tuple:
        """What K_z depends on besides z (compared exactly).

        The loads, the field, the terms' references and the cell pressures (ν = ½).
        """
        dv, d = self.load_state()
        refs = [None if r is None else np.asarray(r).tobytes() for r in self.term_refs()]
        mult = self.multipliers()
        return (dv.tobytes(), d.tobytes(), self.field.tobytes(), tuple(refs),
                None if mult is None else mult.tobytes())

    def factorise(self) -> PETSc.KSP:
        """Factorise K_z at the current state (LDLᵀ, MUMPS) and keep the factorisation.

        See `linalg.KeptFactorisation`: the next load step's predictor and chord iterations
        use it if z, the loads, the field and the moment references are exactly those it was
        made at. Returns the KSP (its factor matrix holds the inertia: ICNTL(13) = 1 exact in
        parallel, ICNTL(24) = 1 null pivots). Leaves r = r(z) assembled.
        """
        self.set_state(self.z)
        self.residual(self.r)
        A = self.jacobian()  # (flagged symmetric when created)
        return self._kept.factorise(A, self.z, self._state_key(), self.jacobian_serial)

    def drop_factorisation(self) -> None:
        """Forget the kept factorisation (collective); the KSP itself is reused."""
        self._kept.drop()

    def reset_factorisation(self) -> None:
        """Destroy the kept factorisation and its KSP: the next `factorise` analyses anew."""
        self._kept.destroy()

    def kept_ksp(self) -> PETSc.KSP | None:
        """The kept factorisation if it belongs to the current state (collective)."""
        if self._kept.z is None:
            return None
        if not self._kept.matches(self.z, self._state_key(), self._scratch):
            self._kept.drop()
            return None
        return self._kept.ksp

    def jacobian_current(self) -> bool:
        """True if K, K_z and A still hold the Jacobian of the kept factorisation's state."""
        return self._kept.z is not None and self._kept.serial == self.jacobian_serial

    def confirm_kept_jacobian(self) -> None:
        """Declare the last Jacobian to be the kept factorisation's (assembled at its state)."""
        if self._kept.z is not None:
            self._kept.serial = self.jacobian_serial

    def hessian_at_state(self) -> PETSc.Mat:
        """Return A = K_z at the current state (factorised and kept if it was not current)."""
        if not self.jacobian_current():
            self.factorise()
        return self.A

    def mean_diagonal(self, assemble: bool = False) -> float:
        """The mean |diagonal| of K_z at z (assembled if `assemble` or not current)."""
        A = self.jacobian() if assemble or not self.jacobian_current() else self.A
        diag = A.getDiagonal()
        scale = diag.norm(PETSc.NormType.NORM_1) / diag.getSize()
        diag.destroy()
        return scale

    # ------------------------------------------------------------------ state
    def w_of(self, z: PETSc.Vec) -> np.ndarray:
        """Return the reduced particle unknowns w of z on every rank."""
        return self.layout.w_of(z)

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

    def jacobian_basis(self) -> np.ndarray:
        """∂(exp([θ_p]×) e_d)/∂θ_p at the current rotations, [p, d, c, k] (cached per state)."""
        if self._JB is None:
            self._JB = rotations.jacobian_basis_many(self.q.reshape(self.N, 6)[:, 3:])
        return self._JB

    def current_P(self) -> PETSc.Mat:
        """Return P at the current state, updated if `set_state` moved it.

        Only the Jacobian's PᵀKP needs the matrix; residuals restrict by `restrict`.
        """
        if self._P_stale:
            self.layout.update_P(self.jacobian_basis(), self.R_ref)
            self._P_stale = False
        return self.layout.P

    def restrict(self, b: PETSc.Vec, r: PETSc.Vec) -> None:
        """Set r = Pᵀ b at the current state (`ReducedLayout.restrict`; collective).

        Args:
            b: a full-space vector (e.g. the residual of the matrix energy).
            r: a reduced vector (the layout of z), set to Pᵀ b.
        """
        self.layout.restrict(b, r, self.jacobian_basis(), self.R_ref)

    def max_tangent(self) -> float:
        """The largest moment tangent coordinate |s_i| in z (0 without free moments)."""
        if not self.n_extra:
            return 0.0
        local = 0.0
        if self.rank == self.owner:
            ext = self.z.getArray(readonly=True)[self.n_free + self.par.n_w:]
            local = float(np.max(np.abs(ext))) if ext.size else 0.0
        return self.comm.allreduce(local, op=MPI.MAX)

    def rebase_moments(self) -> None:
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

    def term_refs(self) -> list:
        """The particle terms' reference frames (moment references; None for other terms)."""
        return [t.reference() if hasattr(t, "reference") else None for t in self.terms]

    def set_term_refs(self, refs: list) -> None:
        """Give the particle terms the references of `term_refs`."""
        for t, ref in zip(self.terms, refs, strict=True):
            if ref is not None:
                t.set_reference(ref)

    def multipliers(self) -> np.ndarray | None:
        """The cell pressures at ν = ½ (owned cells; part of the state), else None."""
        return self.forms.multipliers()

    def set_multipliers(self, p: np.ndarray | None) -> None:
        """Set the cell pressures from `multipliers` (the state z is not moved)."""
        self.forms.set_multipliers(p)

    def volume_violation(self) -> float:
        """The largest |δ̄_e| at the current state at ν = ½; 0 otherwise (global)."""
        return self.forms.volume_violation()

    def multiplier_step(self) -> np.ndarray | None:
        """Uzawa's step of the cell pressures at the current state (ν = ½), else None."""
        return self.forms.multiplier_step()

    def multiplier_weights(self) -> np.ndarray | None:
        """The weights of the cell pressures in inner products (owned cells), else None."""
        return self.forms.multiplier_weights()

    def snapshot(self) -> dict:
        """Return a copy of the whole state.

        z, the applied loads, the field, the terms' references and the cell pressures (ν = ½).
        """
        return {"z": self.z.copy(), "load": self.load_state(), "field": self.field.copy(),
                "refs": self.term_refs(), "mult": self.multipliers()}

    def restore(self, snap: dict) -> None:
        """Return to a `snapshot` (the snapshot stays valid; `drop` frees it)."""
        self.set_multipliers(snap.get("mult"))
        self.set_term_refs(snap["refs"])
        self.set_load(*snap["load"])
        self.set_field(snap["field"])
        snap["z"].copy(self.z)
        self.set_state(self.z)

    @staticmethod
    def drop(snap: dict) -> None:
        """Free the PETSc vector of a snapshot."""
        snap["z"].destroy()

    def load_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the currently applied (face values, constraint values)."""
        return self.dir_values.copy(), np.array(self.constraints.rhs, dtype=float)

    def set_load(self, dir_values: np.ndarray, d: np.ndarray) -> None:
        """Apply the prescribed face values and constraint values (the state is not moved).

        Args:
            dir_values: the values of the prescribed face dofs (``dir_dofs``), in R.
            d: the right-hand sides of the particle constraints C q = d, one per row.
        """
        self.dir_values = np.asarray(dir_values, dtype=float).copy()
        for i, v in enumerate(d):
            self.constraints.set_rhs(i, v)

    # ------------------------------------------------------------------ energy and derivatives
    def energy(self) -> float:
        """Return the total energy Π at the current state (global)."""
        e = self.forms.assemble_energy() - float(self.f_ext @ self.q)
        qa = self.q_aug()
        for t in self.terms:
            e += t.energy(qa)
        return e

    def assemble_b(self) -> None:
        """Assemble the full-space residual r_e of the matrix energy into `b`."""
        self.forms.assemble_residual(self.b)

    def term_gradient(self) -> np.ndarray:
        """Return ∂/∂q_aug of the particle terms (magnetics) alone (6N + n_extra)."""
        g = np.zeros(6 * self.N + self.n_extra)
        qa = self.q_aug()
        for t in self.terms:
            g += t.gradient(qa)
        return g

    def particle_q_gradient(self) -> np.ndarray:
        """Return ∂Π_ext/∂q_aug (6N + n_extra): applied loads plus particle terms."""
        g = self.term_gradient()
        g[:6 * self.N] -= self.f_ext
        return g

    def residual(self, r: PETSc.Vec) -> None:
        """Assemble the reduced residual r_z = ∂Π/∂z at the current state into r."""
        self.counts["residual"] += 1
        self.assemble_b()
        self.load_scale = max(self.b.norm(PETSc.NormType.NORM_1),
                              float(np.abs(self.f_ext).sum()))
        self.restrict(self.b, r)
        gw = self.T_aug.T @ self.particle_q_gradient()  # on every rank (terms may be collective)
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

    @property
    def particle_hessian(self) -> np.ndarray | None:
        """The `particle_block` of the last Jacobian (owner rank; None elsewhere)."""
        return self._Hq

    def assemble_K(self) -> None:
        """Assemble the full-space elastic Hessian K at the current u (into BAIJ, then AIJ)."""
        self.forms.prepare_jacobian()
        self._Kb.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(self._Kb, self.forms.jacobian)
        self._Kb.assemble()
        self.K = self._Kb.convert("aij", out=self.K if self.K is not None else PETSc.Mat())
        self.forms.add_condensed(self.K)

    def jacobian(self, A: PETSc.Mat | None = None, shift: float = 0.0) -> PETSc.Mat:
        """Assemble the reduced Jacobian K_z (+ shift·I) at the current state into A.

        Args:
            A: the matrix assembled into; default the model's `A`, created at the first call
                with the pattern of K_z plus the dense particle block.
            shift: μ of the modified Newton matrix K_z + μI (only a positive shift is added).

        Returns:
            The assembled matrix.
        """
        self.counts["jacobian"] += 1
        self.jacobian_serial += 1
        self.assemble_K()
        self.assemble_b()  # the geometric term needs r_e at this state
        # Pᵀ(KP) as two products: PETSc 3.18's sequential PtAP is slower by an order of
        # magnitude (benchmarks/RESULTS.md, "Set-up of the reduced matrix")
        if self.Kz is None:
            self._KP = self.K.matMult(self.current_P())
            self.Kz = self.P.transposeMatMult(self._KP)
        else:
            self.K.matMult(self.current_P(), result=self._KP)
            self.P.transposeMatMult(self._KP, result=self.Kz)
        if self.A is None:
            self.A = self.layout.create_A(self.Kz)
        A = self.A if A is None else A
        A.zeroEntries()
        A.axpy(1.0, self.Kz, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        Hq = self._Hq = self.particle_block()  # kept for the tangent predictor at this state
        if self.rank == self.owner and self.n_w:
            Hw = self.T_aug.T @ Hq @ self.T_aug
            idx = np.arange(self.layout.w_start, self.layout.w_start + self.n_w, dtype=np.int32)
            A.setValues(idx, idx, Hw, addv=PETSc.InsertMode.ADD_VALUES)
        A.assemble()
        if shift > 0.0:  # modified Newton: K_z + μI
            A.shift(shift)
        return A

    def near_nullspace(self) -> tuple[PETSc.NullSpace, list[PETSc.Vec]]:
        """The rigid-body modes in z (orthonormal) for AMG, and their vectors (to destroy)."""
        coords = self.V.tabulate_dof_coordinates()[:self.n_nodes]
        return self.layout.rigid_body_modes(coords, self.centers)

    def destroy(self) -> None:
        """Destroy the PETSc objects (collective)."""
        self._kept.destroy()
        for obj in (self.A, self.Kz, self._KP, self.K, self._Kb, self.layout, self.b,
                    self.r, self.z, self._scratch):
            if obj is not None:
                obj.destroy()
        self.forms.destroy()
        self.A = self.Kz = self._KP = None
        # PETSc 3.18 defers the destruction of objects freed by Python's garbage collector and
        # cleans them up in PetscFinalize with an allreduce that ranks can enter unevenly
        # (`mpirun -n 2` hanging at exit). Clean up collectively now instead.
        gc.collect()
        PETSc.garbage_cleanup(self.comm)
        PETSc.garbage_cleanup(self.mesh.comm)
