"""What a model reports of its state: reactions, clamp forces, moments, energies, det F.

`StateOutputs` is shared by the discretisations: it needs of its model the assembled
full-space residual `b` (`assemble_b`), the particles' `surfaces`, `rotation`, `q`, `terms`
and `q_aug`, the mesh's `face_nodes`, `forms.assemble_energy` and `detF` (an `elasticity.DetF`).
"""

from __future__ import annotations

from mpi4py import MPI

import numpy as np

from . import rotations


class StateOutputs:
    """Outputs of the current state, for a model that has the attributes named above."""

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

    def particle_reactions(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the force (N, 3) and torque about the centre (N, 3) the matrix exerts back.

        These are the external force and torque that hold each particle in equilibrium:
        f_p = Σ_i r_e,i and τ_p = Σ_i (R_p X̃_i) × r_e,i over its surface nodes, i.e. the
        consistent reaction of the assembled residual (more accurate than ∫σn ds).
        """
        self.assemble_b()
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
        self.assemble_b()
        barr = self.b.getArray(readonly=True).reshape(-1, 3)
        return {face: self.comm.allreduce(barr[nodes].sum(axis=0), op=MPI.SUM)
                for face, nodes in self.face_nodes.items()}

    def particle_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Return translations (N, 3) and total rotation vectors (N, 3)."""
        U = self.q.reshape(-1, 6)[:, :3].copy() if self.N else np.zeros((0, 3))
        rot = np.array([rotations.logm(self.rotation(p)) for p in range(self.N)]).reshape(-1, 3)
        return U, rot

    def min_det_F(self) -> float:
        """Return the smallest det F in the matrix at the current state."""
        return self.detF.min()

    def inverted_cells(self) -> int:
        """Return the number of cells with det F ≤ 0 somewhere (global)."""
        return self.detF.inverted()[0]

    def inverted_where(self) -> tuple[int, list]:
        """Return the number of inverted cells and reference points of some of them."""
        return self.detF.inverted()
