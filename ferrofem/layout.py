"""The reduced layout: which unknowns the nonlinear solver sees, and the maps to the matrix.

z = (free matrix dofs per rank, w on the owner rank): the displacement dofs that are neither
on a particle surface nor prescribed on a box face, then w = (w_rigid, s), the parametrised
particle unknowns of `ferrofem.rigid.parametrise` (q = q_d + T w) followed by the particle
terms' own unknowns s (moment directions). The w block lives on the last rank.

The prolongation P = ∂u_full/∂z has identity rows for the free dofs and, for a surface node i
of particle p, the rows B_i T_p with B_i = [I | ∂(exp([θ_p]×) a_i)/∂θ_p] (a_i its arm in the
current reference frame): docs/theory.md, "The reduced system".
"""

from __future__ import annotations

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx.la

import numpy as np

from . import rigid


class ReducedLayout:
    """The layout of z for one set of constraints and particle terms, with P and Pᵀ.

    Args:
        comm: the communicator of the mesh.
        n_own: owned scalar displacement dofs on this rank.
        free: the owned scalar dofs that are unknowns (not on a particle, not prescribed).
        surfaces: each particle's owned surface nodes and reference arms.
        par: the parametrisation q = q_d + T w of the particle constraints.
        n_extra: the particle terms' own unknowns (moment directions).
    """

    def __init__(self, comm: MPI.Comm, n_own: int, free: np.ndarray,
                 surfaces: list[rigid.SurfaceNodes], par, n_extra: int):
        self.comm, self.rank = comm, comm.rank
        self.owner = comm.size - 1  # rank holding the particle unknowns w
        self.n_own, self.free, self.n_free = n_own, free, free.size
        self.surfaces, self.par = surfaces, par
        self.N = len(surfaces)
        self.n_extra = n_extra
        self.n_w = par.n_w + n_extra
        self.T_aug = np.zeros((6 * self.N + n_extra, self.n_w))
        self.T_aug[:6 * self.N, :par.n_w] = par.T
        self.T_aug[6 * self.N:, par.n_w:] = np.eye(n_extra)
        self.n_local = self.n_free + (self.n_w if self.rank == self.owner else 0)
        self.z_start = comm.exscan(self.n_local) or 0
        self.N_z = comm.allreduce(self.n_local, op=MPI.SUM)
        self.w_start = comm.bcast(self.z_start + self.n_free if self.rank == self.owner
                                  else None, root=self.owner)
        # the local surface nodes of all particles in one array, for `restrict`
        sizes = np.array([s.nodes.size for s in surfaces], dtype=np.int64)
        self._rows = (np.concatenate([3 * s.nodes[:, None] + np.arange(3) for s in surfaces])
                      .ravel() if self.N else np.zeros(0, dtype=np.int64))
        self._arms = (np.concatenate([s.arms for s in surfaces]) if self.N
                      else np.zeros((0, 3)))
        self._pid = np.repeat(np.arange(self.N), sizes)
        self._segp = np.flatnonzero(sizes)  # particles with local nodes, and their starts
        self._seg = (np.cumsum(sizes) - sizes)[self._segp]
        self._build_prolongation()

    @property
    def is_owner(self) -> bool:
        """Whether this rank holds the particle unknowns w (and any of them exist)."""
        return self.rank == self.owner and self.n_w > 0

    def create_vector(self) -> PETSc.Vec:
        """Return a new vector of the layout (zeros)."""
        z = PETSc.Vec().createMPI((self.n_local, self.N_z), comm=self.comm)
        z.set(0.0)
        return z

    def fill(self, z: PETSc.Vec, u_full: np.ndarray, q_aug: np.ndarray) -> None:
        """Set z to the reduced coordinates of the full state (u_full, q_aug).

        Args:
            z: the vector set (of this layout).
            u_full: this rank's owned scalar displacement dofs, in R.
            q_aug: the particle unknowns q (6N) followed by the terms' own unknowns s.
        """
        arr = z.getArray()
        arr[:self.n_free] = u_full[self.free]
        if self.is_owner:
            w = np.zeros(self.n_w)
            w[:self.par.n_w] = self.par.w_of(q_aug[:6 * self.N])
            w[self.par.n_w:] = q_aug[6 * self.N:]
            arr[self.n_free:] = w
        z.assemble()

    def w_of(self, z: PETSc.Vec) -> np.ndarray:
        """Return the reduced particle unknowns w of z on every rank."""
        arr = z.getArray(readonly=True)
        w = arr[self.n_free:].copy() if self.rank == self.owner else None
        return self.comm.bcast(w, root=self.owner)

    def _build_prolongation(self) -> None:
        """Create P (n_full × N_z) with its fixed sparsity; values come from `update_P`."""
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
        self.P = PETSc.Mat().createAIJ(((self.n_own, None), (self.n_local, self.N_z)),
                                       csr=(indptr, indices, data), comm=self.comm)
        self.P.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
        self.P.assemble()

    def update_P(self, jb: np.ndarray, R_ref: np.ndarray) -> PETSc.Mat:
        """Set P's surface rows at the rotations of `jb`: B_i T_p (`rigid.slave_jacobian`).

        B_i = [I | ∂(exp([θ]×) a_i)/∂θ] with a_i = R_ref X̃_i is linear in a_i, so per
        particle B_i T_p = T_u + Σ_d a_i,d W_d with W_d = (∂(exp([θ]×) e_d)/∂θ) T_θ: one
        3 × 3 × 3 tensor per particle and a matrix product over its nodes.

        Args:
            jb: ∂(exp([θ_p]×) e_d)/∂θ_p per particle, [p, d, c, k].
            R_ref: the particles' reference rotations (N, 3, 3).
        """
        indptr, indices, data = self._P_csr
        T = self.par.T
        for s, cols, pos in zip(self.surfaces, self._pcols, self._ppos, strict=True):
            p = s.particle
            Tp = T[6 * p:6 * p + 6][:, cols]
            W = np.einsum("dck,km->dcm", jb[p], Tp[3:])
            a = s.arms @ R_ref[p].T
            data[pos] = Tp[None, :3] + (a @ W.reshape(3, -1)).reshape(len(a), 3, len(cols))
        self.P.setValuesCSR(indptr, indices, data)
        self.P.assemble()
        return self.P

    def restrict(self, b: PETSc.Vec, r: PETSc.Vec, jb: np.ndarray, R_ref: np.ndarray) -> None:
        """Set r = Pᵀ b at the rotations of `jb`, without assembling P (collective).

        Free rows pass through. A surface node i of particle p has P-rows B_i T_p with
        B_i = [I | J_i], J_i = Σ_d a_i,d W_d (`update_P`), so its particle's share is
        T_pᵀ (Σ_i b_i, Σ_{d,c} W_d[c, :] M[d, c]) with M = Σ_i a_i ⊗ b_i: one 3 × 3 moment per
        particle instead of a sparse product over P's rows. The 6N sums are reduced onto
        the rank that owns the particle unknowns. r's entries of the terms' own unknowns
        (moments) are zero, as P has no columns for them.

        Args:
            b: a full-space vector (e.g. the residual of the matrix energy).
            r: the vector of this layout set to Pᵀ b.
            jb: ∂(exp([θ_p]×) e_d)/∂θ_p per particle, [p, d, c, k] (as for `update_P`).
            R_ref: the particles' reference rotations (N, 3, 3).
        """
        barr = b.getArray(readonly=True)
        g = np.zeros((self.N, 6))
        f = barr[self._rows].reshape(-1, 3)
        if len(f):
            seg, ps = self._seg, self._segp
            a = np.einsum("nk,njk->nj", self._arms, R_ref[self._pid])
            g[ps, :3] = np.add.reduceat(f, seg, axis=0)
            M = np.add.reduceat((a[:, :, None] * f[:, None, :]).reshape(-1, 9), seg, axis=0)
            g[ps, 3:] = np.einsum("pdck,pdc->pk", jb[ps], M.reshape(-1, 3, 3))
        g = self.comm.reduce(g.ravel(), op=MPI.SUM, root=self.owner)
        rarr = r.getArray()
        rarr[:self.n_free] = barr[self.free]
        if self.is_owner:
            rarr[self.n_free:] = 0.0
            rarr[self.n_free:self.n_free + self.par.n_w] = self.par.T.T @ g
        r.assemble()

    def create_A(self, Kz: PETSc.Mat) -> PETSc.Mat:
        """A matrix with the pattern of K_z plus the dense particle block: K_z + D (D zeros).

        Preallocated by MatAXPY (inserting the block into a copy of K_z instead reallocates
        row by row: minutes for the paper's sample in serial).
        """
        n_loc = self.n_local
        d_nnz = np.zeros(n_loc, dtype=np.int32)
        owner = self.is_owner
        if owner:
            d_nnz[self.n_free:self.n_free + self.n_w] = self.n_w
        D = PETSc.Mat().createAIJ(((n_loc, self.N_z), (n_loc, self.N_z)),
                                  nnz=(d_nnz, np.zeros(n_loc, dtype=np.int32)), comm=self.comm)
        if owner:
            idx = np.arange(self.w_start, self.w_start + self.n_w, dtype=np.int32)
            D.setValues(idx, idx, np.zeros((self.n_w, self.n_w)))
        D.assemble()
        A = Kz.duplicate(copy=True)
        A.axpy(1.0, D, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
        D.destroy()
        A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
        A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        return A

    def rigid_body_modes(self, coords: np.ndarray, centers: np.ndarray
                         ) -> tuple[PETSc.NullSpace, list[PETSc.Vec]]:
        """The six rigid-body modes of the whole sample in z, orthonormal, as a null space.

        Args:
            coords: the owned nodes' coordinates (n_nodes, 3).
            centers: the particle centres (N, 3).

        Returns:
            The PETSc null space (for AMG's near-nullspace) and its vectors (to destroy).
        """
        n_nodes = coords.shape[0]
        modes = []
        for k in range(6):
            full = np.zeros((n_nodes, 3))
            qk = np.zeros((self.N, 6))
            if k < 3:
                full[:, k] = 1.0
                qk[:, k] = 1.0
            else:
                om = np.eye(3)[k - 3]
                full[:] = np.cross(om, coords)
                qk[:, :3] = np.cross(om, centers)
                qk[:, 3:] = om
            v = self.create_vector()
            arr = v.getArray()
            arr[:self.n_free] = full.ravel()[self.free]
            if self.is_owner:
                arr[self.n_free:self.n_free + self.par.n_w] = self.par.T.T @ qk.ravel()
            v.assemble()
            modes.append(v)
        dolfinx.la.orthonormalize(modes)
        return PETSc.NullSpace().create(vectors=modes, comm=self.comm), modes

    def destroy(self) -> None:
        """Destroy P (collective)."""
        self.P.destroy()
