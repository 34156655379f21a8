"""Linear algebra: MUMPS factorisations, their controls and inertia, shifted Hessians.

Every factorisation of the reduced Hessian K_z goes through here: `factor` (LDLᵀ or LU with
MUMPS), `set_controls` (MUMPS ICNTL/CNTL on the factor matrix), `retry_with_workspace` (a
larger workspace after INFOG(1) = -9 and its kin), `inertia_of` (the eigenvalue sign counts of
an LDLᵀ, Sylvester's law of inertia), `Shifted` (factorisations of A − σI for a sequence of
shifts), `KeptFactorisation` (the LDLᵀ of an accepted state, reused by the next load step),
and PETSc's default options for the Newton solver.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from mpi4py import MPI
from petsc4py import PETSc

from .errors import SolveError
from .scene import MUMPS_CONTROL

log = logging.getLogger(__name__)


@dataclass
class Inertia:
    """Eigenvalue sign counts of the reduced Hessian."""

    negative: int
    zero: int
    positive: int

    @property
    def stable(self) -> bool:
        """True for a (strict or flat) local minimum: no negative eigenvalue."""
        return self.negative == 0


def factor(A: PETSc.Mat, comm, cholesky: bool, sequential_root: bool = True,
           icntl: dict | None = None, cntl: dict | None = None) -> PETSc.KSP:
    """Return a KSP with A factorised by MUMPS (analysis and numerical factorisation done).

    Args:
        A: the matrix factorised.
        comm: the communicator of the KSP.
        cholesky: LDLᵀ with null pivots detected; else LU.
        sequential_root: (LDLᵀ only) the root front is not given to ScaLAPACK
            (ICNTL(13) = 1), so that the inertia is exact in parallel; it costs nothing
            measurable on the paper's sample (benchmarks/mumps_root.py).
        icntl: further MUMPS integer controls {index: value}, set before the analysis
            (benchmarks/mumps_blr.py).
        cntl: further MUMPS real controls {index: value}, set before the analysis.
    """
    ksp = PETSc.KSP().create(comm)
    ksp.setOperators(A)
    ksp.setType("preonly")
    pc = ksp.getPC()
    pc.setType("cholesky" if cholesky else "lu")
    pc.setFactorSolverType("mumps")
    pc.setFactorSetUpSolverType()
    if cholesky:
        # sequential root (exact inertia in parallel), null pivot detection
        icntl = {13: 1 if sequential_root else 0, 24: 1, **(icntl or {})}
    set_controls(ksp, icntl, cntl)
    ksp.setUp()
    return ksp


#: the KSP attribute in which `set_controls` keeps the MUMPS controls it set
_CONTROLS = "ferrofem_mumps_controls"


def set_controls(ksp: PETSc.KSP, icntl: dict | None = None, cntl: dict | None = None) -> None:
    """Set MUMPS controls {index: value} on the KSP's factor matrix, before its analysis.

    They are remembered on the KSP, so that `retry_with_workspace`, which has to make a
    fresh factor matrix, gives them to that one too.

    Args:
        ksp: the KSP whose PC is a MUMPS factorisation.
        icntl: MUMPS integer controls ICNTL {index: value}.
        cntl: MUMPS real controls CNTL {index: value}.
    """
    pc = ksp.getPC()
    pc.setFactorSetUpSolverType()
    F = pc.getFactorMatrix()
    held = dict(ksp.getAttr(_CONTROLS) or {})
    for k, v in (icntl or {}).items():
        F.setMumpsIcntl(k, int(v))
        held["icntl", int(k)] = int(v)
    for k, v in (cntl or {}).items():
        F.setMumpsCntl(k, float(v))
        held["cntl", int(k)] = float(v)
    ksp.setAttr(_CONTROLS, held)


#: MUMPS's INFOG(1) error codes (MUMPS 5 user's guide, Sec. "Error diagnostics") that a
#: larger workspace (ICNTL(14), percent above the analysis's estimate) can cure
MUMPS_WORKSPACE_ERRORS = {-8: "integer workspace too small for factorisation",
                          -9: "real workspace too small for factorisation",
                          -11: "real workspace too small for the solution",
                          -12: "real workspace too small for iterative refinement",
                          -14: "integer workspace too small for the solution",
                          -15: "integer workspace too small for refinement",
                          -17: "internal send buffer too small",
                          -20: "internal reception buffer too small"}
MUMPS_ERRORS = {-10: "numerically singular matrix", -13: "memory allocation failed",
                -5: "memory allocation failed in the analysis",
                -6: "matrix structurally singular", **MUMPS_WORKSPACE_ERRORS}


def is_mumps_factor(pc: PETSc.PC) -> bool:
    """Whether the PC is a MUMPS factorisation (LU or Cholesky)."""
    return pc.getType() in ("lu", "cholesky") and pc.getFactorSolverType() == "mumps"


def mumps_infog(ksp: PETSc.KSP) -> tuple[int, int] | None:
    """MUMPS's (INFOG(1), INFOG(2)) of the KSP's factorisation.

    None if the KSP has no MUMPS factor. INFOG is global: the same on every rank.
    """
    try:
        pc = ksp.getPC()
        if not is_mumps_factor(pc):
            return None
        F = pc.getFactorMatrix()
        return int(F.getMumpsInfog(1)), int(F.getMumpsInfog(2))
    except PETSc.Error:
        return None


def mumps_status(ksp: PETSc.KSP) -> str:
    """A readable account of MUMPS's last status on `ksp` ("" without a MUMPS factor)."""
    info = mumps_infog(ksp)
    if info is None:
        return ""
    what = MUMPS_ERRORS.get(info[0], "ok" if info[0] == 0 else "see the MUMPS user's guide")
    return f"MUMPS INFOG(1) = {info[0]} ({what}), INFOG(2) = {info[1]}"


#: the MUMPS controls `retry_with_workspace` carries over to the fresh factorisation
#: (ordering, sequential root, null pivots, block low-rank and its precision)
_KEPT_ICNTL = (7, 13, 24, 35, 36)


def retry_with_workspace(ksp: PETSc.KSP, A: PETSc.Mat, tries: int = 4) -> bool:
    """Factorise A afresh with a larger workspace after a MUMPS workspace error.

    After a failed factorisation of A on `ksp`, the margin ICNTL(14) is doubled (at least
    40 %) while MUMPS reports a workspace error, up to `tries` times (so up to 320 % from
    the default 20 %: the zero-diagonal KKT matrix of the tests needs 40 % serially and 160 %
    on 2 ranks; benchmarks/RESULTS.md, "MUMPS's workspace at an indefinite Hessian").

    Returns True once a factorisation succeeded. MUMPS sizes its workspace from the analysis'
    estimate plus ICNTL(14) percent; dynamic pivoting in a nearly singular matrix can
    exceed it (INFOG(1) = -9). Other failures are not retried (False). PETSc skips the
    numerical factorisation after a failed one (INFOG(1) < 0 is kept), so the PC is reset
    and analyses A again. The fresh factor gets the controls set by `set_controls` (a
    scene's [solver.petsc] MUMPS controls, `factor`'s) and those in `_KEPT_ICNTL`, with the
    values the failed one had; options from the command line it reads itself.

    Args:
        ksp: the KSP whose MUMPS factorisation of A failed.
        A: the matrix factorised again.
        tries: the most factorisations tried.
    """
    for _ in range(tries):
        info = mumps_infog(ksp)
        if info is None or info[0] not in MUMPS_WORKSPACE_ERRORS:
            return False
        pc = ksp.getPC()
        F = pc.getFactorMatrix()
        kept = {k: int(F.getMumpsIcntl(k)) for k in _KEPT_ICNTL}
        cntl7 = float(F.getMumpsCntl(7))
        margin = max(2 * int(F.getMumpsIcntl(14)), 40)
        if ksp.getComm().tompi4py().rank == 0:  # (the same on every rank: once)
            log.warning("%s: factorising again with ICNTL(14) = %d", mumps_status(ksp), margin)
        pc.reset()
        ksp.setOperators(A)
        pc.setFactorSetUpSolverType()
        F = pc.getFactorMatrix()
        for (kind, k), v in (ksp.getAttr(_CONTROLS) or {}).items():
            if kind == "icntl":
                F.setMumpsIcntl(k, v)
            else:
                F.setMumpsCntl(k, v)
        for k, v in kept.items():
            F.setMumpsIcntl(k, v)
        if kept[35]:
            F.setMumpsCntl(7, cntl7)
        F.setMumpsIcntl(14, margin)
        ksp.setUp()
        info = mumps_infog(ksp)
        if info is not None and info[0] >= 0:
            return True
    return False


def inertia_of(ksp: PETSc.KSP) -> Inertia:
    """The inertia of a matrix from the KSP holding its LDLᵀ factorisation (`factor`).

    Raises `SolveError` if MUMPS reports the factorisation failed: its pivot counts are then
    meaningless (benchmarks/RESULTS.md, "MUMPS's workspace at an indefinite Hessian").
    """
    info = mumps_infog(ksp)
    if info is not None and info[0] < 0:
        raise SolveError(f"the LDLᵀ factorisation failed: {mumps_status(ksp)}")
    neg, zero, pos = ksp.getPC().getFactorMatrix().getInertia()
    return Inertia(int(neg), int(zero), int(pos))


class Shifted:
    """LDLᵀ factorisations of A − σI for a sequence of shifts σ (one copy of A, one KSP)."""

    def __init__(self, A: PETSc.Mat):
        self.A, self.comm = A, A.getComm().tompi4py()
        self.B = A.duplicate(copy=True)
        self.ksp = None

    def factorise(self, sigma: float) -> Inertia:
        """Factorise A − σI; return its inertia (the count of eigenvalues of A below σ)."""
        self.A.copy(self.B, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        self.B.shift(-sigma)
        self.B.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        if self.ksp is None:  # analysis once, numerical refactorisations after
            self.ksp = factor(self.B, self.comm, cholesky=True)
        else:
            self.ksp.setOperators(self.B)
            self.ksp.setUp()
        retry_with_workspace(self.ksp, self.B)  # a workspace error: a larger margin
        return inertia_of(self.ksp)

    def destroy(self) -> None:
        """Destroy the copy of A and the KSP (collective)."""
        if self.ksp is not None:
            self.ksp.destroy()
        self.B.destroy()


def petsc_options_problem(options: dict[str, str]) -> str | None:
    """What PETSc refuses in `options` (names without prefix), or None; before any work.

    The options are set under a throwaway prefix and a serial SNES with its KSP, PC and line
    search is set from them: an unknown type (error 86) or a malformed value raises there,
    where it would otherwise stop a run after its mesh was built. The last line of PETSc's
    message is returned (e.g. "Unable to find requested KSP type cgg").
    """
    prefix = "ferrofem_check_"
    db = PETSc.Options()
    names = [prefix + k for k in options]
    for name, v in zip(names, options.values(), strict=True):
        db.setValue(name, v)
    snes = PETSc.SNES().create(PETSc.COMM_SELF)
    try:
        snes.setOptionsPrefix(prefix)
        snes.setFromOptions()
        return None
    except PETSc.Error as err:
        lines = [ln.split("] ", 1)[-1] for ln in str(err).splitlines() if ln.strip()]
        return lines[-1] if lines else f"PETSc error {err.ierr}"
    finally:
        snes.destroy()
        for name in names:
            db.delValue(name)


def default_petsc_options(linear: str, rtol: float, atol: float, max_it: int) -> dict[str, str]:
    """Return ferrofem's default PETSc options (without prefix) for a linear solver choice.

    Args:
        linear: "direct" (LDLᵀ with MUMPS) or "iterative" (CG with GAMG).
        rtol: SNES relative tolerance on the residual norm.
        atol: SNES absolute tolerance on the residual norm.
        max_it: the most Newton iterations.

    Raises:
        ValueError: `linear` is neither.
    """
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
    next solver is not given this one's), so they are set on the factor matrix here instead.
    Options given on the command line stay in the database, and MUMPS reads those itself.

    Args:
        ksp: the solver's KSP.
        A: the matrix the KSP factorises.
        opts: the solver's PETSc options (without prefix); other keys are ignored.

    Raises:
        ValueError: MUMPS controls are given but the KSP is not a MUMPS factorisation.
    """
    controls = []
    for k, v in opts.items():
        m = MUMPS_CONTROL.fullmatch(k)
        if m:
            controls.append((m.group(1), int(m.group(2)), v))
    if not controls:
        return
    pc = ksp.getPC()
    if not is_mumps_factor(pc):
        names = ", ".join(f"mat_mumps_{kind}_{k}" for kind, k, _ in controls)
        raise ValueError(f"[solver.petsc] sets {names}, but the linear solver is "
                         f"{pc.getType()!r}, not a MUMPS factorisation")
    ksp.setOperators(A)
    set_controls(ksp, {k: int(v) for kind, k, v in controls if kind == "icntl"},
                           {k: float(v) for kind, k, v in controls if kind == "cntl"})


class KeptFactorisation:
    """The LDLᵀ factorisation of K_z at one state, kept for the next load step.

    The stability check factorises K_z of every accepted state; its factors then serve the
    next load step twice: the tangent predictor (a solve with exactly this matrix) and the
    chord iterations (Newton steps with it). They are valid only for the state (z, `key`:
    loads, field, moment references) they were made at; `matches` compares exactly. The KSP
    persists across states: MUMPS's analysis (ordering, symbolic factorisation) is done once
    per layout, later calls refactorise numerically. `serial` is the model's Jacobian count at
    the factorisation: while it is unchanged, the model's assembled K, K_z and A are this
    factorisation's matrices.
    """

    def __init__(self, comm: MPI.Comm):
        self.comm = comm
        self.ksp: PETSc.KSP | None = None
        self.z: PETSc.Vec | None = None
        self.key: tuple | None = None
        self.serial: int | None = None

    def factorise(self, A: PETSc.Mat, z: PETSc.Vec, key: tuple, serial: int) -> PETSc.KSP:
        """Factorise A (K_z at z) and keep it; return the KSP (its factor holds the inertia).

        Args:
            A: the reduced Hessian K_z at z.
            z: the state (copied).
            key: the loads, field and moment references of the state.
            serial: the model's Jacobian count at the factorisation.
        """
        self.drop()
        if self.ksp is None:
            self.ksp = factor(A, self.comm, cholesky=True)
        else:
            self.ksp.getPC().setReusePreconditioner(False)  # A was reassembled: refactorise
            self.ksp.setOperators(A)
            self.ksp.setUp()
        # dynamic pivoting can outgrow MUMPS's workspace estimate (INFOG(1) = -9): a larger
        # margin, else its status
        retry_with_workspace(self.ksp, A)
        # until the next call the factors stay as they are, whatever happens to A
        self.ksp.getPC().setReusePreconditioner(True)
        self.z, self.key, self.serial = z.copy(), key, serial
        return self.ksp

    def matches(self, z: PETSc.Vec, key: tuple, scratch: PETSc.Vec) -> bool:
        """Whether a factorisation is kept for exactly this state (collective).

        Args:
            z: the state.
            key: its loads, field and moment references.
            scratch: a work vector of z's layout (overwritten).
        """
        same = False
        if self.z is not None:
            z.copy(scratch)
            scratch.axpy(-1.0, self.z)
            same = scratch.norm(PETSc.NormType.NORM_INFINITY) == 0.0 and key == self.key
        return bool(self.comm.allreduce(same, op=MPI.LAND))

    def drop(self) -> None:
        """Forget the factorised state (collective); the KSP itself is reused."""
        if self.z is not None:
            self.z.destroy()
        self.z = self.key = self.serial = None

    def destroy(self) -> None:
        """Drop the state and destroy the KSP (collective)."""
        self.drop()
        if self.ksp is not None:
            self.ksp.destroy()
            self.ksp = None


def positive_shift(A: PETSc.Mat, sigma: float, tries: int, growth: float = 4.0
                   ) -> Shifted | None:
    """A positive definite factorisation of A + σI, σ grown ×`growth` up to `tries` times.

    Args:
        A: the symmetric matrix.
        sigma: the first shift σ tried.
        tries: the most shifts tried.
        growth: the factor σ grows by after each indefinite A + σI.

    Returns:
        The `Shifted` holding it (its ``ksp`` applies (A + σI)⁻¹), or None if no tried
        shift made A + σI positive definite or MUMPS could not factorise it even with a
        larger workspace (`inertia_of` raises).
    """
    shifted = Shifted(A)
    for _ in range(tries):
        try:
            negative = shifted.factorise(-sigma).negative
        except SolveError as err:
            log.info("K + %.3e I not factorised: %s", sigma, err)
            break
        if negative == 0:
            log.debug("H0 = (K + %.3e I)^-1", sigma)
            return shifted
        sigma *= growth
    shifted.destroy()
    return None
