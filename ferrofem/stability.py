"""Is an equilibrium a local minimum? Inertia of the reduced Hessian, and escape from saddles.

At a converged state the reduced Jacobian K_z is the Hessian of the total energy in z. Its
inertia (numbers of negative, zero and positive eigenvalues) comes from a symmetric
factorisation K_z = L D Lᵀ (MUMPS, ICNTL(13) = 1 so that the count is exact in parallel,
ICNTL(24) = 1 to detect null pivots instead of failing; Sylvester's law of inertia: D has
the eigenvalue signs of K_z). A state with a negative eigenvalue is a saddle: Newton converges
to saddles as readily as to minima, and at snap-through (detachment, flips, paper Sec. IV)
it does. `escape` perturbs such a state along an unstable direction — found by Lanczos with
the kept factorisation (shift-invert at zero, then at negative shifts if the eigenvalues
nearest zero are all positive) — and re-minimises.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from petsc4py import PETSc

import numpy as np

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

    cholesky: LDLᵀ with null pivots detected; else LU. sequential_root (LDLᵀ only): the root
    front is not given to ScaLAPACK (ICNTL(13) = 1), so that the inertia is exact in parallel;
    it costs nothing measurable on the paper's sample (benchmarks/mumps_root.py). icntl, cntl:
    further MUMPS controls {index: value}, set before the analysis (benchmarks/mumps_blr.py).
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
    on 2 ranks, measured 2026-12-18; the paper sample's saddle at 131.5 % needed 40 %).

    Returns True once a factorisation succeeded. MUMPS sizes its workspace from the analysis'
    estimate plus ICNTL(14) percent; dynamic pivoting in a nearly singular matrix can
    exceed it (INFOG(1) = -9). Other failures are not retried (False). PETSc skips the
    numerical factorisation after a failed one (INFOG(1) < 0 is kept), so the PC is reset
    and analyses A again. The fresh factor gets the controls set by `set_controls` (a
    scene's [solver.petsc] MUMPS controls, `factor`'s) and those in `_KEPT_ICNTL`, with the
    values the failed one had; options from the command line it reads itself.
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


def inertia(fg) -> Inertia:
    """Return the inertia of the reduced Hessian of `fg` at its current state (collective).

    The LDLᵀ factorisation stays with `fg` (`Ferrogel.factorise`): the next load step's
    predictor and chord iterations solve with it instead of factorising again.
    """
    return inertia_of(fg.factorise())


def inertia_of(ksp: PETSc.KSP) -> Inertia:
    """The inertia of a matrix from the KSP holding its LDLᵀ factorisation (`factor`).

    Raises `SolveError` if MUMPS reports the factorisation failed: its pivot counts are then
    meaningless (the paper sample's cov⇉ member at seed 4 read "positive definite" from a
    shifted factorisation that had failed with INFOG(1) = -9 at 131.5 %).
    """
    info = mumps_infog(ksp)
    if info is not None and info[0] < 0:
        from .solver import SolveError

        raise SolveError(f"the LDLᵀ factorisation failed: {mumps_status(ksp)}")
    neg, zero, pos = ksp.getPC().getFactorMatrix().getInertia()
    return Inertia(int(neg), int(zero), int(pos))


class _Shifted:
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
        if self.ksp is not None:
            self.ksp.destroy()
        self.B.destroy()


def lanczos_negative(A: PETSc.Mat, solve, x0: PETSc.Vec, max_dim: int = 40,
                     tol: float = 0.05) -> tuple[PETSc.Vec | None, float, int]:
    """Search a shift-invert Krylov space for a direction of negative curvature of A.

    The Krylov space of the operator (A − σI)⁻¹ (applied by ``solve(b, x)``: x = (A − σI)⁻¹b)
    from x0 is built with full reorthogonalisation (Lanczos; Parlett, *The Symmetric
    Eigenvalue Problem*, 1998, ch. 13), and A itself is projected onto it (Rayleigh–Ritz:
    H = VᵀAV). Its Ritz values converge first to the eigenvalues of A nearest σ. It stops as
    soon as the smallest Ritz value θ is negative with its residual ‖Ax − θx‖ ≤ tol |θ|, or
    at ``max_dim`` vectors. The basis is held as local arrays (one reduction per product).

    Returns:
        (x, θ, dimension): the Ritz vector (unit norm; xᵀAx = θ < 0) of the smallest Ritz
        value, or None if no Ritz value was negative (then θ is the smallest one).
    """
    comm = A.getComm().tompi4py()
    n = x0.getLocalSize()
    V = np.zeros((max_dim, n))
    AV = np.zeros((max_dim, n))
    H = np.zeros((max_dim, max_dim))

    def dots(M, u):  # Mᵀ-rows · u, summed over the ranks
        return comm.allreduce(M @ u)

    v, w = x0.duplicate(), x0.duplicate()
    x = x0.getArray(readonly=True)
    V[0] = x / np.sqrt(comm.allreduce(x @ x))
    theta, y, k = np.inf, None, 0
    try:
        for k in range(max_dim):
            v.getArray()[:] = V[k]
            A.mult(v, w)
            AV[k] = w.getArray(readonly=True)
            h = dots(V[:k + 1], AV[k])
            H[:k + 1, k] = h
            H[k, :k + 1] = h
            vals, vecs = np.linalg.eigh(H[:k + 1, :k + 1])
            theta, y = float(vals[0]), vecs[:, 0]
            if theta < 0.0:
                r = y @ AV[:k + 1] - theta * (y @ V[:k + 1])
                if np.sqrt(comm.allreduce(r @ r)) <= tol * abs(theta):
                    break
            if k + 1 == max_dim:
                break
            solve(v, w)
            u = w.getArray(readonly=True).copy()
            for _ in range(2):  # classical Gram–Schmidt, twice ("twice is enough")
                u -= dots(V[:k + 1], u) @ V[:k + 1]
            nu = np.sqrt(comm.allreduce(u @ u))
            if not np.isfinite(nu) or nu == 0.0:
                break  # invariant subspace (or a failed solve): V is all there is
            V[k + 1] = u / nu
        dim = k + 1
        if theta >= 0.0:
            return None, theta, dim
        out = x0.duplicate()
        xa = y @ V[:dim]
        out.getArray()[:] = xa / np.sqrt(comm.allreduce(xa @ xa))
        return out, theta, dim
    finally:
        v.destroy()
        w.destroy()


def negative_curvature(A: PETSc.Mat, solve, x0: PETSc.Vec, max_dim: int = 40,
                       max_shifts: int = 30) -> tuple[PETSc.Vec, float, int]:
    """Return (v, vᵀAv < 0, shifted factorisations) for a symmetric A with λ_min < 0.

    ``solve(b, x)`` applies A⁻¹ (a factorisation of A the caller has). `lanczos_negative`
    with it finds the eigenvalues nearest zero, which near a snap-through include the
    unstable one, at the cost of triangular solves only. If none of them is negative,
    A − σI is factorised for σ = −ρ, −4ρ, −16ρ, … (ρ: the smallest Ritz value found) and the
    search repeated around each σ. Once σ lies below λ_min (the inertia of A − σI counts no
    eigenvalue below σ), λ_min is the eigenvalue nearest σ and the search converges to it.
    One factorisation per shift, instead of a bisection of λ_min by inertia counts.
    Raises RuntimeError if no direction of negative curvature is found.
    """
    v, theta, dim = lanczos_negative(A, solve, x0, max_dim)
    log.debug("Lanczos with A^-1: %d vectors, smallest Ritz value %.3e", dim, theta)
    if v is not None:
        return v, theta, 0
    rho = max(abs(theta), 1e-12)
    shifted = _Shifted(A)
    try:
        for j in range(max_shifts):
            sigma = -rho * 4.0 ** j
            below = shifted.factorise(sigma).negative
            v, theta, dim = lanczos_negative(A, shifted.ksp.solve, x0, max_dim)
            log.debug("Lanczos with (A - sigma I)^-1, sigma = %.3e (%d eigenvalues below): "
                      "%d vectors, smallest Ritz value %.3e", sigma, below, dim, theta)
            if v is not None:
                return v, theta, j + 1
            if below == 0:
                raise RuntimeError("no direction of negative curvature found, although no "
                                   f"eigenvalue lies below σ = {sigma:.3e}")
        raise RuntimeError(f"no direction of negative curvature within σ ≥ {sigma:.3e}")
    finally:
        shifted.destroy()


def unstable_direction(fg, seed: int = 0) -> tuple[PETSc.Vec, float]:
    """Return a unit direction v (reduced space) with vᵀ K v < 0 and its Rayleigh quotient.

    `negative_curvature` of the reduced Hessian K at the state, starting from the LDLᵀ
    factorisation the stability check kept (`Ferrogel.factorise`), so the common case costs
    triangular solves only. Raises RuntimeError if no such direction is found.
    """
    ksp = fg._kept_ksp()
    if ksp is None or not fg._jacobian_current():
        ksp = fg.factorise()  # assembles A = K_z at the state and factorises it
    x0 = fg.z.duplicate()
    rng = np.random.default_rng(seed + fg.comm.rank)
    x0.getArray()[:] = rng.normal(size=x0.getLocalSize())
    try:
        v, theta, shifts = negative_curvature(fg.A, ksp.solve, x0)
        log.info("unstable direction: Rayleigh quotient %.3e (%d shifted factorisations)",
                 theta, shifts)
        return v, theta
    finally:
        x0.destroy()


#: The largest perturbation (largest component of the unstable direction, R or rad) an escape
#: that keeps returning to its saddle grows to (×4 per retry from `escape`'s amplitude).
MAX_AMPLITUDE = 1.0


def _descend(fg, v: PETSc.Vec, sign: float, max_t: float = 16.0) -> float:
    """Go from the saddle (the state) to z + t·sign·v, t = 1, 2, 4, … ≤ max_t, while Π falls.

    A saddle's unstable direction leads downhill for a while; following it by energy
    evaluations alone before Newton starts from further down the slope (two moments flipping
    against a field, tests/test_stability.py: 8–18 Newton iterations over remeshings, against
    11–20 per sign, or a failure, without). Stops before a step
    that raises Π, makes it non-finite or inverts more cells. Leaves the state at the last
    accepted t (at least t = 1, the plain perturbation) and returns t.
    """
    z0 = fg.z.copy()
    inverted = fg.inverted_cells()
    best, E_best, t = 1.0, fg.energy(), 1.0
    try:
        while t <= max_t:
            z0.copy(fg.z)
            fg.z.axpy(sign * t, v)
            fg.set_state(fg.z)
            E = fg.energy()
            if not np.isfinite(E) or E >= E_best or fg.inverted_cells() > inverted:
                break
            best, E_best, t = t, E, 2.0 * t
        z0.copy(fg.z)
        fg.z.axpy(sign * best, v)
        fg.set_state(fg.z)
        return best
    finally:
        z0.destroy()


#: The escape's L-BFGS starts from H₀ = (K + σI)⁻¹ at the saddle, σ = SHIFT_FACTOR·|ρ| (ρ the
#: unstable direction's Rayleigh quotient, ≥ λ_min), ×4 until the inertia shows K + σI
#: positive definite (at most SHIFT_TRIES factorisations; else Newton alone).
ESCAPE_SHIFT_FACTOR = 2.0
ESCAPE_SHIFT_TRIES = 3


def _shifted_hessian(fg, rho: float, tries: int | None = None):
    """A positive definite factorisation of K + σI at the saddle (see ESCAPE_SHIFT_FACTOR).

    None if L-BFGS is off (`solver.lbfgs_max_it = 0`), the solver is not direct Newton, no
    tried shift (`tries`, default ESCAPE_SHIFT_TRIES) made K + σI positive definite, or
    MUMPS could not factorise K + σI even with a larger workspace (`inertia_of` raises):
    the callers then go on as without H₀ (halve the step, try the other side, ...).
    """
    from .solver import SolveError

    if fg._lbfgs_max_it() == 0 or fg.scene.solver.linear != "direct":
        return None
    if not fg._jacobian_current():
        fg.factorise()
    shifted = _Shifted(fg.A)
    sigma = ESCAPE_SHIFT_FACTOR * abs(rho)
    for _ in range(ESCAPE_SHIFT_TRIES if tries is None else tries):
        try:
            negative = shifted.factorise(-sigma).negative
        except SolveError as err:
            log.info("K + %.3e I not factorised: %s", sigma, err)
            break
        if negative == 0:
            log.debug("escape: H0 = (K + %.3e I)^-1", sigma)
            return shifted
        sigma *= 4.0
    shifted.destroy()
    return None


def _reminimise(fg, H, long: bool):
    """Re-minimise a perturbed saddle: the solver as configured, or (long) a long descent.

    The solver's L-BFGS stops after ``solver.lbfgs_max_it`` iterations and hands over to
    Newton, which fails where the perturbed state is still far from the basin of a minimum
    (the paper sample's cov⇉ member, seed 2, at 137 % strain: Newton's line search failed
    from both sides of the saddle, 6–11 iterations each). The long descent lets L-BFGS with
    H₀ = (K + σI)⁻¹ run for `solver.DESCENT_LBFGS_IT` iterations, as past a fold
    (`Ferrogel._ramp_descend`): it only goes downhill, and Newton finishes from its end.
    """
    from .solver import DESCENT_LBFGS_IT

    qn = None if H is None else H.ksp
    if not long:
        return fg.solve(qn=qn)
    fg._descent_it = DESCENT_LBFGS_IT
    try:
        return fg.solve(qn=qn)
    finally:
        fg._descent_it = None


def escape(fg, amplitude: float = 0.05, max_tries: int = 12) -> dict:
    """Leave a saddle: perturb along an unstable direction, re-minimise, until a minimum.

    The direction v is scaled so that its largest component is `amplitude` (R or rad). Both
    signs ±v are followed downhill from the saddle (`_descend`, energy evaluations only); the
    one that got lower is re-minimised by Newton first, and the other only if that fails;
    if both fail, the lower one again by a long descent (`_reminimise`).
    If the result is again a saddle — a cascade of snap-throughs, where each escape releases
    the next event (the paper sample at 133 % strain: 3 in a row) — it is escaped in
    turn, up to `max_tries` escapes. An escape that ends where it started (Newton back on
    the saddle: seen on the paper sample unloading at 142 %) is retried from the saddle with
    4× the amplitude, up to MAX_AMPLITUDE.

    Returns:
        A record: tries, negative eigenvalues before, energies, and whether a minimum was found.
    """
    from .solver import SolveError

    record = {"negative_before": None, "tries": 0, "energy_saddle": fg.energy(),
              "stable": False, "newton_its": 0}
    amp = amplitude
    for _ in range(max_tries + 1):
        ine = inertia(fg)
        if record["negative_before"] is None:
            record["negative_before"] = ine.negative
        if ine.stable:
            record["stable"] = True
            break
        if record["tries"] == max_tries:
            break
        record["tries"] += 1
        try:
            v, rho = unstable_direction(fg, seed=record["tries"])
        except RuntimeError as err:
            # the negative count comes from eigenvalues too close to zero to resolve (a near
            # null mode): keep the state, report it as not verified
            if fg.comm.rank == 0:
                log.warning("inertia reports %d negative eigenvalues but %s; state kept, "
                            "marked unstable", ine.negative, err)
            break
        v.scale(amp / max(v.norm(PETSc.NormType.NORM_INFINITY), 1e-300))
        H = _shifted_hessian(fg, rho)
        saddle = fg.snapshot()
        E_saddle = fg.energy()
        downhill = []
        for sign in (1.0, -1.0):
            fg.restore(saddle)
            t = _descend(fg, v, sign, max_t=max(1.0, min(16.0, MAX_AMPLITUDE / amp)))
            downhill.append((fg.energy(), sign, t))
        downhill.sort()
        found, why = None, []
        # the lower side first, then the other; then, if both failed, the lower side again
        # by a long descent (`_reminimise`)
        tries = [(sign, t, False) for _, sign, t in downhill]
        if H is not None:
            tries.append((downhill[0][1], downhill[0][2], True))
        for sign, t, long in tries:
            fg.restore(saddle)
            fg.z.axpy(sign * t, v)
            fg.set_state(fg.z)
            try:
                rec = _reminimise(fg, H, long)
            except SolveError as err:
                log.info("escape along %+g v failed%s: %s", sign,
                         " by descent too" if long else "", err)
                why.append(f"{sign:+g}v{' by descent' if long else ''}: {err}")
                continue
            if long:
                log.info("escape along %+g v: re-minimised by descent (%d L-BFGS "
                         "iterations)", sign, rec.chord_iterations)
            record["newton_its"] += rec.iterations
            found = fg.energy()
            break
        v.destroy()
        if H is not None:
            H.destroy()
        if found is None:
            fg.restore(saddle)
            fg.drop(saddle)
            raise SolveError("escape from a saddle: no perturbed state re-minimised ("
                             + "; ".join(why) + ")")
        if found < E_saddle - 1e-12 * abs(E_saddle):
            fg.drop(saddle)
            log.info("saddle (rho = %.3e) escaped to energy %.10g", rho, found)
            amp = amplitude
            continue
        # back at (or above) the saddle: near a saddle of small |λ| the residual is small,
        # Newton's full steps see the basin and return; perturb further and try again
        fg.restore(saddle)
        fg.drop(saddle)
        amp *= 4.0
        if amp > MAX_AMPLITUDE:
            if fg.comm.rank == 0:
                log.warning("escape returned to the saddle (energy %.10g -> %.10g) at every "
                            "amplitude up to %g", E_saddle, found, amp / 4.0)
            break
        log.info("escape returned to the saddle (energy %.10g -> %.10g): amplitude %g",
                 E_saddle, found, amp)
    record["energy_after"] = fg.energy()
    return record
