"""Rigid particles as multipoint constraints, and the linear constraints between particles.

Each particle p has six physical unknowns q_p = (U_p, θ_p): translation and a rotation vector
relative to a reference rotation R_ref,p (rebased between solves). Every displacement dof at
reference point X on the surface of particle p is a slave of them (docs/theory.md, "Rigid
particles"):

    u(X) = U_p + (exp([θ_p]×) R_ref,p − I)(X − X_p).

Linear relations between the q of all particles — prescribed translations and rotations, the
paper's clamps (Sec. II), the constraint against rigid rotation about x — are collected as
rows C q = d and eliminated by an affine parametrisation q = q_d + T w, where T spans the
null space of C. T is built block by block (components linked by a constraint row form a
block; unconstrained components map to themselves), so w stays as local as the constraints.
`w` is what the Newton system solves for.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from . import rotations

log = logging.getLogger(__name__)


class ConstraintError(ValueError):
    """Inconsistent or impossible particle constraints."""


@dataclass
class ParticleConstraints:
    """Linear constraints C q = d on the particle unknowns q ∈ R^{6N}.

    Components are numbered 6p + j with j = 0, 1, 2 the translation and j = 3, 4, 5 the rotation
    vector of particle p. Rows are added with `add`; `d` values may change later (load
    continuation) through `set_rhs`, the structure may not.
    """

    n_particles: int
    rows: list[dict[int, float]] = field(default_factory=list)
    rhs: list[float] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)

    def add(self, coeffs: dict[int, float], value: float = 0.0, label: str = "") -> int:
        """Add the row Σ coeffs[k] q_k = value; return its index.

        Args:
            coeffs: {component 6p + j: coefficient}; zero coefficients are dropped.
            value: the right-hand side d of the row.
            label: what the row is, for messages.
        """
        self.rows.append({int(k): float(c) for k, c in coeffs.items() if c != 0.0})
        self.rhs.append(float(value))
        self.labels.append(label)
        return len(self.rows) - 1

    def dense(self) -> np.ndarray:
        """Return C as a dense (rows, 6N) array."""
        C = np.zeros((len(self.rows), 6 * self.n_particles))
        for i, row in enumerate(self.rows):
            for k, c in row.items():
                C[i, k] = c
        return C

    def set_rhs(self, row: int, value: float) -> None:
        """Change the right-hand side of one row (e.g. the clamp position).

        Args:
            row: the row's index (from `add`).
            value: its new right-hand side d.
        """
        self.rhs[row] = float(value)

    def prescribe(self, p: int, translation=None, rotation=None) -> None:
        """Prescribe the translation and/or rotation vector of particle p.

        One row per component given.

        Args:
            p: the particle's index.
            translation: its translation (3,), in R, or None (not prescribed).
            rotation: its rotation vector (3,), radians, or None (not prescribed).
        """
        for j0, vals, name in ((0, translation, "displacement"), (3, rotation, "rotation")):
            if vals is None:
                continue
            for c in range(3):
                self.add({6 * p + j0 + c: 1.0}, vals[c], f"particle {p} {name}[{c}]")

    def add_clamps(self, centers: np.ndarray, clamps: dict[str, np.ndarray],
                   x_rows: bool = True) -> dict[str, int]:
        """Add the paper's clamp constraints (Sec. II).

        docs/theory.md, "Constraints between particles".

        Per clamp: all particles share one x translation; the mean y and z translations are
        zero. Over both clamps: no rigid rotation about the x axis through each clamp's yz
        centroid, Σ_p [(Y_p − Ȳ) U_z,p − (Z_p − Z̄) U_y,p] = 0. Clamp particles rotate freely.

        Args:
            centers: (N, 3) reference centres.
            clamps: {"left": indices, "right": indices}.
            x_rows: also add one row per clamp fixing its x translation (value set later by
                `set_rhs`); if False, only the sum of the two clamp x translations is fixed
                (the initial equilibration: clamps translate relative to each other).

        Returns:
            {"left": row, "right": row} of the x rows (or {"sum": row}).
        """
        xrow = {}
        rot: dict[int, float] = {}
        firsts = []
        for side in ("left", "right"):
            idx = np.asarray(clamps.get(side, []), dtype=int)
            if idx.size == 0:
                raise ConstraintError(f"clamp '{side}' has no particles")
            p0 = int(idx[0])
            firsts.append(p0)
            for p in idx[1:]:
                self.add({6 * int(p): 1.0, 6 * p0: -1.0}, 0.0,
                         f"clamp {side}: x of {p} = x of {p0}")
            for c in (1, 2):
                self.add({6 * int(p) + c: 1.0 for p in idx}, 0.0, f"clamp {side}: mean u[{c}] = 0")
            yc, zc = centers[idx, 1].mean(), centers[idx, 2].mean()
            for p in idx:
                rot[6 * int(p) + 2] = rot.get(6 * int(p) + 2, 0.0) + centers[p, 1] - yc
                rot[6 * int(p) + 1] = rot.get(6 * int(p) + 1, 0.0) - (centers[p, 2] - zc)
            if x_rows:
                xrow[side] = self.add({6 * p0: 1.0}, 0.0, f"clamp {side}: x position")
        if any(abs(v) > 1e-12 for v in rot.values()):
            self.add(rot, 0.0, "no rigid rotation about x")
        else:
            # one particle column per clamp (a single chain): a rigid rotation of everything
            # about the line through the clamps costs no energy. Fix it through the x rotation
            # of the first left clamp particle; by the rotation symmetry its reaction torque
            # vanishes in equilibrium, so this removes the zero mode and nothing else.
            self.add({6 * firsts[0] + 3: 1.0}, 0.0, "no rigid rotation about x (via the "
                     f"x rotation of particle {firsts[0]})")
        if not x_rows:
            xrow["sum"] = self.add({6 * firsts[0]: 1.0, 6 * firsts[1]: 1.0}, 0.0,
                                   "clamps: x_left + x_right = 0")
        return xrow

    def add_gauge(self, centers: np.ndarray) -> list[int]:
        """Fix the rigid motions of a floating sample that the existing rows leave free.

        A matrix held nowhere (traction-free faces, no face load, no clamps) has the six
        rigid motions of the whole sample as zero-energy modes: K is singular, and the
        tangent predictor or a Newton step can move the sample along them by amounts set by
        round-off (a rigid rotation of ~50° of two free chains was seen). The gauge fixes the
        translation and rotation components of the particle nearest the centroid, one row
        each, keeping only rows that fix a rigid mode the existing rows (prescriptions) leave
        free. The rows are transversal to the rigid motions, so where the energy is invariant
        under them (no net applied force or torque, no field) their reaction vanishes in
        equilibrium: they remove the zero modes and change nothing else.

        Returns:
            The indices of the added rows.
        """
        centers = np.asarray(centers, dtype=float).reshape(-1, 3)
        if self.n_particles == 0:
            return []
        V = rigid_modes(centers)
        CV = self.dense() @ V
        rank = np.linalg.matrix_rank(CV) if CV.size else 0
        anchor = gauge_anchor(centers)
        added = []
        for j in range(6):
            if rank == 6:
                break
            trial = np.vstack([CV, V[6 * anchor + j]])
            if np.linalg.matrix_rank(trial) > rank:
                what = f"u[{j}]" if j < 3 else f"rotation[{j - 3}]"
                added.append(self.add({6 * anchor + j: 1.0}, 0.0,
                                      f"gauge: particle {anchor} {what} = 0"))
                CV, rank = trial, rank + 1
        return added


def gauge_anchor(centers: np.ndarray) -> int:
    """The particle a floating sample is gauged by: the one nearest the centroid."""
    centers = np.asarray(centers, dtype=float).reshape(-1, 3)
    return int(np.argmin(np.linalg.norm(centers - centers.mean(axis=0), axis=1)))


def rigid_modes(centers: np.ndarray) -> np.ndarray:
    """Return the six rigid motions of the whole sample in particle unknowns, (6N, 6).

    Columns: unit translations along x, y, z; unit (infinitesimal) rotations about x, y, z
    through the centroid X̄, U_p = e × (X_p − X̄) and rotation vector e.
    """
    centers = np.asarray(centers, dtype=float).reshape(-1, 3)
    n = centers.shape[0]
    V = np.zeros((6 * n, 6))
    arms = centers - centers.mean(axis=0)
    for c in range(3):
        e = np.eye(3)[c]
        V[np.arange(n) * 6 + c, c] = 1.0
        rot = np.cross(e, arms)
        for k in range(3):
            V[np.arange(n) * 6 + k, 3 + c] = rot[:, k]
        V[np.arange(n) * 6 + 3 + c, 3 + c] = 1.0
    return V


@dataclass
class Parametrisation:
    """q = q_d + T w: the affine null-space parametrisation of `ParticleConstraints`."""

    T: np.ndarray  # (6N, n_w)
    constraints: ParticleConstraints
    _pinv_blocks: list  # (components, rows, pseudo-inverse of the block) for q_d

    @property
    def n_w(self) -> int:
        """Number of reduced particle unknowns."""
        return self.T.shape[1]

    def q_d(self) -> np.ndarray:
        """Return the particular solution q_d (minimum norm) of the current C q = d."""
        q = np.zeros(self.T.shape[0])
        d = np.asarray(self.constraints.rhs)
        for comps, rows, pinv, C in self._pinv_blocks:
            qb = pinv @ d[rows]
            if np.linalg.norm(C @ qb - d[rows]) > 1e-10 * (1 + np.linalg.norm(d[rows])):
                labels = [self.constraints.labels[r] for r in rows]
                raise ConstraintError(f"inconsistent particle constraints: {labels}")
            q[comps] = qb
        return q

    def q(self, w: np.ndarray) -> np.ndarray:
        """Return q = q_d + T w."""
        return self.q_d() + self.T @ w

    def w_of(self, q: np.ndarray) -> np.ndarray:
        """Return the w whose q is closest to the given q (T has orthonormal columns)."""
        return self.T.T @ (q - self.q_d())


def parametrise(cons: ParticleConstraints) -> Parametrisation:
    """Build the block-structured null-space basis T of C and the blocks for q_d."""
    n = 6 * cons.n_particles
    # union-find over components linked by a row
    parent = list(range(n))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for row in cons.rows:
        ks = list(row)
        for k in ks[1:]:
            ra, rb = find(ks[0]), find(k)
            if ra != rb:
                parent[rb] = ra
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(find(i), []).append(i)
    rows_of: dict[int, list[int]] = {}
    for r, row in enumerate(cons.rows):
        if row:
            rows_of.setdefault(find(next(iter(row))), []).append(r)
        elif abs(cons.rhs[r]) > 0:
            raise ConstraintError(f"empty constraint row with non-zero value: {cons.labels[r]}")
    cols = []  # list of (components, basis block (len(comps), k))
    blocks = []
    for root in sorted(groups):
        comps = groups[root]
        rows = rows_of.get(root, [])
        if not rows:
            cols.append((comps, np.eye(len(comps))))
            continue
        C = np.zeros((len(rows), len(comps)))
        pos = {c: i for i, c in enumerate(comps)}
        for i, r in enumerate(rows):
            for k, v in cons.rows[r].items():
                C[i, pos[k]] = v
        U, s, Vt = np.linalg.svd(C)
        tol = max(C.shape) * np.finfo(float).eps * (s[0] if s.size else 0.0) * 10
        rank = int(np.sum(s > tol))
        null = Vt[rank:].T
        if null.shape[1]:
            cols.append((comps, null))
        blocks.append((np.array(comps), np.array(rows), np.linalg.pinv(C, rcond=1e-12), C))
    n_w = sum(b.shape[1] for _, b in cols)
    T = np.zeros((n, n_w))
    j = 0
    # order w by the first component of each column block (particle-major ordering)
    for comps, B in sorted(cols, key=lambda cb: cb[0][0]):
        T[np.ix_(comps, range(j, j + B.shape[1]))] = B
        j += B.shape[1]
    return Parametrisation(T=T, constraints=cons, _pinv_blocks=blocks)


@dataclass
class SurfaceNodes:
    """The owned displacement nodes on the surface of one particle."""

    particle: int
    nodes: np.ndarray  # local (owned) node indices in the displacement space
    arms: np.ndarray  # (n, 3) reference arms X − X_p


def slave_displacement(U: np.ndarray, theta: np.ndarray, R_ref: np.ndarray,
                       arms: np.ndarray) -> np.ndarray:
    """Return u = U + (exp([θ]×) R_ref − I) X̃ for the reference arms X̃ (n, 3).

    Args:
        U: the particle's translation (3,), in R.
        theta: its rotation vector θ (3,) relative to R_ref.
        R_ref: its reference rotation (3, 3).
        arms: the reference arms X̃ = X − X_p (n, 3) of its surface nodes, in R.

    Returns:
        The displacements (n, 3) of the surface nodes, in R.
    """
    return rigid_displacement(U, rotations.expm(theta) @ R_ref, arms)


def rigid_displacement(U: np.ndarray, R: np.ndarray, arms: np.ndarray) -> np.ndarray:
    """Return u = U + (R − I) X̃ for the reference arms X̃ (n, 3) and a rotation R.

    Args:
        U: the particle's translation (3,), in R.
        R: its total rotation (3, 3).
        arms: the reference arms X̃ = X − X_p (n, 3) of its surface nodes, in R.
    """
    return U[None, :] + arms @ (R - np.eye(3)).T


def slave_jacobian(theta: np.ndarray, R_ref: np.ndarray, arms: np.ndarray) -> np.ndarray:
    """Return B (n, 3, 6) with δu_i = B_i δq_p: [I | ∂(exp([θ]×) R_ref X̃_i)/∂θ].

    Args:
        theta: the particle's rotation vector θ (3,) relative to R_ref.
        R_ref: its reference rotation (3, 3).
        arms: the reference arms X̃ = X − X_p (n, 3) of its surface nodes, in R.
    """
    a = arms @ R_ref.T
    B = np.zeros((arms.shape[0], 3, 6))
    B[:, :, :3] = np.eye(3)[None]
    B[:, :, 3:] = rotations.jacobian(theta, a)
    return B
