"""Saddle detection and escape (inertia of the reduced Hessian, MUMPS LDLᵀ)."""

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest

from ferrofem import eigen, linalg, stability
from ferrofem.errors import SolveError
from ferrofem.ferrogel import Ferrogel
from ferrofem.newton import Newton
from ferrofem.options import SolverOptions
from ferrofem.quasinewton import Lbfgs, shifted_h0
from ferrofem.scene import scene_from_dict


def pair(field):
    return scene_from_dict({
        "matrix": {"size": [9.0, 6.0, 6.0], "poisson_ratio": 0.45, "outer": "fixed"},
        "particle": [{"center": [3.2, 3.0, 3.0]}, {"center": [5.8, 3.0, 3.0]}],
        "magnetics": {"coupling": "free", "moment": 1.0, "field": list(field), "initial": "x"},
        "mesh": {"size": 0.5, "far_size": 1.0},
        "solver": {"rtol": 1e-12, "atol": 1e-13, "max_it": 20},
    })


def test_equilibrium_is_a_minimum():
    fg = Ferrogel(pair((0.0, 0.0, 0.0)), MPI.COMM_WORLD)
    fg.equilibrate()
    ine = stability.inertia(fg)
    assert ine.stable and ine.zero == 0 and ine.positive == fg.N_z
    fg.destroy()


def test_saddle_is_flagged_and_escaped():
    """Free moments along +x in a field B = −2 x̂ (≫ the pair field): torque-free but a maximum.

    Newton stays on the symmetric saddle (the moment gradient vanishes there exactly); its
    Hessian has two negative eigenvalues per moment (both tangent directions). The escape
    leaves along one of them and ends in a minimum with the moments along the field.
    """
    fg = Ferrogel(pair((0.0, 0.0, 0.0)), MPI.COMM_WORLD)
    fg.equilibrate()
    fg.set_field((-2.0, 0.0, 0.0))
    fg.set_line_search("basic")  # full Newton steps: converge to the saddle
    fg.solve()
    fg.set_line_search("bt")
    m = fg.terms[0].moments(fg.q_aug())
    assert np.all(m[:, 0] > 0.999)  # still against the field: a saddle
    ine = stability.inertia(fg)
    assert ine.negative == 4, ine
    E_saddle = fg.energy()
    rec = stability.escape(fg)
    assert rec["negative_before"] == 4 and rec["stable"] and rec["tries"] >= 1
    # the steeper sign re-minimised after the descent along v: measured 8-18 Newton
    # iterations over remeshings (HXT meshes differ run to run); without the descent 11-20
    # per sign, or a failure
    assert rec["newton_its"] <= 24
    assert stability.inertia(fg).negative == 0
    assert fg.energy() < E_saddle - 3.0  # each moment gains ≈ 2 m |B| = 4 on flipping
    m = fg.terms[0].moments(fg.q_aug())
    assert np.all(m[:, 0] < -0.99)
    fg.destroy()


def diagonal(eigs):
    """A distributed diagonal PETSc matrix with the given eigenvalues (the same on all ranks)."""
    from petsc4py import PETSc

    comm = MPI.COMM_WORLD
    n = len(eigs)
    A = PETSc.Mat().createAIJ(((PETSc.DECIDE, n), (PETSc.DECIDE, n)), nnz=(1, 0), comm=comm)
    lo, hi = A.getOwnershipRange()
    for i in range(lo, hi):
        A.setValue(i, i, eigs[i])
    A.assemble()
    A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    x0 = A.createVecLeft()
    x0.getArray()[:] = np.random.default_rng(comm.rank).normal(size=hi - lo)
    return A, x0, lo, hi


def overlap(v, lo, hi, i):
    """|v_i| (the cosine of v with the unit vector e_i), gathered from its owner."""
    a = v.getArray(readonly=True)
    return MPI.COMM_WORLD.allreduce(abs(a[i - lo]) if lo <= i < hi else 0.0)


@pytest.mark.parametrize("where", ["nearest_zero", "far_below"])
def test_negative_curvature_direction(where):
    """The eigenvector of a diagonal matrix's only negative eigenvalue is found, cheaply.

    nearest_zero: λ_min = −1e-3 is the eigenvalue nearest zero, so Lanczos with the kept
    factorisation finds it without a shifted one. far_below: λ_min = −50 lies below 1000
    positive eigenvalues spread over [1e-3, 1e3]: the shifts (σ = −ρ·4^j) must get below it,
    after which it is the eigenvalue nearest σ. The escape needs vᵀAv < 0 (recomputed here)
    and a v mostly along e_min: cos > 0.95 puts 90 % of the perturbation's square along it
    (measured: 1.000 and 0.986, the latter stopped at 40 vectors). θ ≥ λ_min always (Ritz
    values bound from above); within 10 % of it here.
    """
    pos = np.geomspace(1e-3, 1e3, 1000) * (1.0 + 1e-3 * np.arange(1000))  # distinct
    lam = -1e-3 / 2 if where == "nearest_zero" else -50.0
    eigs = np.concatenate([[lam], pos])
    perm = np.random.default_rng(7).permutation(len(eigs))
    eigs = eigs[perm]
    i_min = int(np.argmin(eigs))
    A, x0, lo, hi = diagonal(eigs)
    ksp = linalg.factor(A, MPI.COMM_WORLD, cholesky=True)
    v, theta, shifts = eigen.negative_curvature(A, ksp.solve, x0)
    Av = v.duplicate()
    A.mult(v, Av)
    assert theta < 0 and abs(v.dot(Av) - theta) <= 1e-10 * abs(theta)
    assert overlap(v, lo, hi, i_min) > 0.95
    assert lam <= theta <= 0.9 * lam
    if where == "nearest_zero":
        assert shifts == 0
    else:
        assert 1 <= shifts <= 12  # ρ ≥ 1e-3: −1e-3·4^j < −50 by j = 8
    for o in (ksp, A, x0, v, Av):
        o.destroy()


class _ToySaddle:
    """A stand-in for `Ferrogel` on which `stability.escape`'s amplitude retry is exact.

    One unknown z, the saddle at z = 0, the unstable direction e_0. The energy falls only
    within |z| ≤ 0.06 (so `_descend` keeps the plain perturbation t = 1), and "Newton"
    returns to the saddle from |z| < `basin`, else reaches the minimum (energy −1). The
    inertia reports one negative eigenvalue at the saddle and none at the minimum.
    """

    def __init__(self, basin):
        from petsc4py import PETSc

        self.basin = basin
        self.comm = MPI.COMM_SELF  # (escape logs its collective warnings on rank 0)
        self.z = PETSc.Vec().createSeq(1, comm=MPI.COMM_SELF)
        self.z.set(0.0)
        self.starts = []  # |z| each Newton solve started from
        # no L-BFGS: the escape's solve is "Newton" from the start
        self.options = SolverOptions(lbfgs_max_it=0)
        self.model = self.solver = self  # (escape asks the model and the solver)

    def value(self):
        return float(self.z.getArray(readonly=True)[0])

    def energy(self):
        d = abs(self.value())
        if d == 1.0:
            return -1.0
        return -d * d if d <= 0.06 else -0.0036 + (d - 0.06)

    def snapshot(self):
        return self.value()

    def restore(self, s):
        self.z.set(s)

    def drop(self, s):
        pass

    def set_state(self, z):
        pass

    def inverted_cells(self):
        return 0

    def solve(self, qn=None, descend=False):
        from types import SimpleNamespace

        d = self.value()
        self.starts.append(abs(d))
        self.z.set(0.0 if abs(d) < self.basin else np.sign(d))
        return SimpleNamespace(iterations=3)


def toy_escape(monkeypatch, basin):
    from petsc4py import PETSc

    fg = _ToySaddle(basin)

    def direction(fg_, seed=0):
        v = PETSc.Vec().createSeq(1, comm=MPI.COMM_SELF)
        v.set(1.0)
        return v, -1.0

    monkeypatch.setattr(stability, "inertia",
                        lambda f: linalg.Inertia(int(f.value() == 0.0), 0, 1))
    monkeypatch.setattr(stability, "unstable_direction", direction)
    return fg, stability.escape(fg, amplitude=0.05)


def test_escape_back_on_its_saddle_retries_with_four_times_the_amplitude(monkeypatch):
    """Newton returns to the saddle from 0.05 and 0.2 (basin 0.5): the third try, at 0.8, escapes.

    Each retry starts from the saddle with 4× the amplitude (0.05 → 0.2 → 0.8); the retries
    count as tries, and the amplitude is reset once the saddle is left.
    """
    fg, rec = toy_escape(monkeypatch, basin=0.5)
    assert rec["stable"] and rec["negative_before"] == 1
    assert rec["tries"] == 3
    # one Newton solve per try: a return to the saddle is no failure, the other sign is
    # tried only when Newton fails
    assert fg.starts == pytest.approx([0.05, 0.2, 0.8])
    assert rec["energy_after"] == -1.0 and rec["newton_its"] == 9


def test_escape_back_on_its_saddle_at_every_amplitude_gives_up_on_the_saddle(monkeypatch,
                                                                              caplog):
    """Beyond escape_max_amplitude the escape stops: the saddle is kept, reported unstable."""
    top = SolverOptions().escape_max_amplitude
    fg, rec = toy_escape(monkeypatch, basin=2 * top)
    assert not rec["stable"]
    amplitudes = [0.05 * 4 ** k for k in range(8) if 0.05 * 4 ** k <= top]
    assert fg.starts == pytest.approx(amplitudes)  # 0.05, 0.2, 0.8; 3.2 is never tried
    assert fg.value() == 0.0 and rec["energy_after"] == 0.0
    assert "at every amplitude" in caplog.text


def test_escape_with_lbfgs_reaches_newtons_minimum():
    """The escape's re-minimisation with L-BFGS (H₀ = (K + σI)⁻¹ at the saddle) or Newton alone.

    The pair's moments flipped against the field (as above): both end in the same minimum
    (energy to 1e-9 relative, moments to 1e-6), and L-BFGS needs no more Jacobians than
    Newton alone (measured 7 against 15). The shifted factorisation is positive definite.
    """
    out = {}
    sc = pair((0.0, 0.0, 0.0))
    for n in (0, SolverOptions().lbfgs_max_it):
        fg = Ferrogel(sc, MPI.COMM_WORLD, options=SolverOptions.from_scene(sc, lbfgs_max_it=n))
        fg.equilibrate()
        fg.set_field((-2.0, 0.0, 0.0))
        fg.set_line_search("basic")
        fg.solve()
        fg.set_line_search("bt")
        if n:
            stability.inertia(fg)
            H = shifted_h0(fg.model, fg.options, eigen.unstable_direction(fg.model)[1])
            assert H is not None and linalg.inertia_of(H.ksp).negative == 0
            H.destroy()
        jac = fg.counts["jacobian"]
        rec = stability.escape(fg)
        assert rec["stable"]
        out[n] = (fg.energy(), fg.terms[0].moments(fg.q_aug()).copy(),
                  fg.counts["jacobian"] - jac)
        fg.destroy()
    (e0, m0, j0), (e1, m1, j1) = out.values()
    assert e1 == pytest.approx(e0, rel=1e-9)
    assert np.allclose(m1, m0, atol=1e-6)
    assert j1 <= j0, (j0, j1)


@pytest.mark.parametrize("underestimated", [False, True])
def test_lbfgs_restart_from_an_indefinite_state_goes_down_with_a_shifted_h0(
        caplog, monkeypatch, underestimated):
    """A restart where K_z is indefinite: H₀ = (K_z + σI)⁻¹ and L-BFGS goes downhill.

    The pair's moments against the field (the saddle above), pushed 0.05 rad along an
    unstable direction: K_z there has negative eigenvalues, so L-BFGS cannot start from
    K_z⁻¹. The restart shifts it (σ from the Rayleigh quotient) and descends into the
    minimum with both moments along the field: each gains ≈ 2 m |B| = 4 in energy.
    `underestimated`: the Rayleigh quotient the restart sees is 1e-6 of the true one, so its
    shifts leave K_z + σI indefinite (as on the quick free sample's field ramp, ρ = −1.1e-3);
    the restart must fall back to the diagonal shift and go down all the same.
    """
    import logging

    fg = Ferrogel(pair((0.0, 0.0, 0.0)), MPI.COMM_WORLD)
    fg.equilibrate()
    fg.set_field((-2.0, 0.0, 0.0))
    fg.set_line_search("basic")
    fg.solve()
    E_saddle = fg.energy()
    v, _ = eigen.unstable_direction(fg)
    fg.z.axpy(0.05 / v.norm(PETSc.NormType.NORM_INFINITY), v)
    v.destroy()
    fg.set_state(fg.z)
    fg.residual(fg.r)
    r0 = fg.r.norm()
    jac = fg.counts["jacobian"]
    if underestimated:
        true_direction = eigen.unstable_direction

        def weak(fg_, seed=0):
            v_, rho = true_direction(fg_, seed)
            return v_, 1e-6 * rho

        monkeypatch.setattr(eigen, "unstable_direction", weak)
    with caplog.at_level(logging.INFO, logger="ferrofem.quasinewton"):
        res = fg.solver.lbfgs.restart([r0], fg.solver.tolerances(), r0)
    reason, its = res.reason, res.iterations
    assert "H0 = (K_z + σI)" in caplog.text
    assert ("σ scaled from" in caplog.text) == underestimated
    assert (reason is None or reason > 0) and its > 0
    assert fg.counts["jacobian"] - jac == 1
    assert fg.energy() < E_saddle - 7.0
    assert np.all(fg.terms[0].moments(fg.q_aug())[:, 0] < -0.99)
    assert stability.inertia(fg).negative == 0
    fg.destroy()

def _indefinite_matrix(n=2000, seed=1):
    """Sparse symmetric, nearly zero diagonal: MUMPS's LDLᵀ must delay pivots."""
    from petsc4py import PETSc
    rng = np.random.default_rng(seed)
    A = PETSc.Mat().createAIJ([n, n], nnz=30, comm=MPI.COMM_SELF)
    for i in range(n):
        A.setValue(i, i, 1e-12 * rng.standard_normal(), addv=True)
        for j in rng.integers(0, n, 6):
            if j != i:
                v = rng.standard_normal()
                A.setValue(i, j, v, addv=True)
                A.setValue(j, i, v, addv=True)
    A.assemble()
    return A


def test_mumps_workspace_error_is_named_and_retried():
    """A workspace below MUMPS's estimate fails with INFOG(1) = −9, and the retry cures it.

    ICNTL(14) = −50 % makes the workspace too small. The status names the error; the
    retry's larger margin factorises the same matrix, whose solve then satisfies A x = b to
    1e-8 relative (round-off, with entries of order 1 and pivots delayed by a near-zero
    diagonal).
    """
    A = _indefinite_matrix()
    ksp = linalg.factor(A, MPI.COMM_SELF, cholesky=True, icntl={14: -50}, cntl={1: 0.05})
    assert linalg.mumps_infog(ksp)[0] == -9
    assert "INFOG(1) = -9 (real workspace too small" in linalg.mumps_status(ksp)
    assert linalg.retry_with_workspace(ksp, A)
    F = ksp.getPC().getFactorMatrix()
    assert F.getMumpsIcntl(14) == 40 and linalg.mumps_infog(ksp)[0] == 0
    # the fresh factorisation keeps ferrofem's controls (exact inertia, null pivots) and
    # the caller's (a pivoting threshold of 0.05 against MUMPS's default 0.01)
    assert F.getMumpsIcntl(13) == 1 and F.getMumpsIcntl(24) == 1
    assert F.getMumpsCntl(1) == pytest.approx(0.05)
    b, x = A.createVecs()
    b.setArray(np.linspace(-1.0, 1.0, b.getSize()))
    ksp.solve(b, x)
    assert ksp.getConvergedReason() > 0
    r = b.duplicate()
    A.mult(x, r)
    r.axpy(-1.0, b)
    assert r.norm() < 1e-8 * b.norm()
    for v in (A, b, x, r):
        v.destroy()
    ksp.destroy()


def test_mumps_singular_matrix_is_named_and_not_retried():
    """LU of a matrix with a zero row: INFOG(1) = −10, not a workspace error (no retry)."""
    from petsc4py import PETSc

    n = 50
    A = PETSc.Mat().createAIJ([n, n], nnz=1, comm=MPI.COMM_SELF)
    for i in range(n - 1):
        A.setValue(i, i, 1.0)
    A.assemble()
    ksp = linalg.factor(A, MPI.COMM_SELF, cholesky=False)
    assert linalg.mumps_infog(ksp)[0] == -10
    assert "numerically singular" in linalg.mumps_status(ksp)
    assert not linalg.retry_with_workspace(ksp, A)
    ksp.destroy()
    A.destroy()


def _escape_by_long_descent(monkeypatch, refresh: int):
    """The pair's moments against the field, its saddle left by the long descent alone.

    The solver's usual re-minimisation (L-BFGS with its iteration limit, then Newton) is
    made to fail, so that only the long descent (``descent_lbfgs_it``) is left, with
    ``descent_refresh_it = refresh``. Returns (escape record, saddle energy, energy,
    moments, whether each solve was a descent, L-BFGS restarts), the Ferrogel destroyed.
    """
    from ferrofem.nonlinear import NonlinearSolver

    sc = pair((0.0, 0.0, 0.0))
    fg = Ferrogel(sc, MPI.COMM_WORLD,
                  options=SolverOptions.from_scene(sc, descent_refresh_it=refresh))
    try:
        fg.equilibrate()
        fg.set_field((-2.0, 0.0, 0.0))
        fg.set_line_search("basic")
        fg.solve()
        fg.set_line_search("bt")
        E_saddle = fg.energy()
        seen, restarts = [], []
        real, real_restart = NonlinearSolver.solve, Lbfgs.restart

        def solve(self, *args, **kw):
            seen.append(kw.get("descend", False))
            if not kw.get("descend", False):
                raise SolveError("made to fail")
            return real(self, *args, **kw)

        def restart(self, *args, **kw):
            restarts.append(args)
            return real_restart(self, *args, **kw)

        monkeypatch.setattr(NonlinearSolver, "solve", solve)
        monkeypatch.setattr(Lbfgs, "restart", restart)
        rec = stability.escape(fg)
        monkeypatch.undo()
        assert stability.inertia(fg).negative == 0
        return (rec, E_saddle, fg.energy(), fg.terms[0].moments(fg.q_aug()).copy(), seen,
                len(restarts))
    finally:
        fg.destroy()


def test_escape_falls_back_to_a_long_descent_when_newton_fails_on_both_sides(monkeypatch):
    """Both signs' re-minimisation fails: the escape falls back to a long descent.

    The pair's moments against the field (as above). The solver's usual re-minimisation is
    made to fail, L-BFGS with its iteration limit then Newton, so that only the long descent
    (L-BFGS for ``descent_lbfgs_it`` iterations) is left: it must be tried last, once, on
    the lower side, and reach the minimum with the moments along the field.
    """
    rec, E_saddle, E, m, seen, _ = _escape_by_long_descent(monkeypatch, 0)
    assert rec["stable"] and rec["tries"] == 1
    assert seen == [False, False, True]
    assert E < E_saddle - 3.0
    assert np.all(m[:, 0] < -0.99)


def test_long_descent_refreshes_its_h0_on_the_way_and_reaches_the_same_minimum(monkeypatch):
    """``descent_refresh_it``: the descent's H₀ is refactorised on the way.

    Every so many iterations the descent's H₀ is factorised anew where it stands. With a
    refresh every 2 iterations the descent of the test above restarts (it takes more than
    2) and ends in the same minimum: the energy equal to 1e-9 relative (both converged to
    the solver's tolerance), the moments to 1e-6.
    """
    _, _, E_one, m_one, _, n_one = _escape_by_long_descent(monkeypatch, 0)
    rec, E_saddle, E, m, _, n = _escape_by_long_descent(monkeypatch, 2)
    assert n_one == 0 and n >= 1
    assert rec["stable"] and E < E_saddle - 3.0
    assert abs(E - E_one) <= 1e-9 * abs(E_one)
    assert np.allclose(m, m_one, atol=1e-6)


def test_factorise_retries_a_mumps_workspace_error(monkeypatch):
    """`Ferrogel.factorise` cures INFOG(1) = −9 by `retry_with_workspace`, as Newton does.

    The first factorisation gets a workspace half MUMPS's estimate (ICNTL(14) = −50 %), as
    a mesh build can outgrow it with delayed pivots. The kept factorisation must then be
    valid (INFOG(1) = 0) and its inertia the positive definite one of the equilibrated pair.
    """
    real = linalg.factor

    def small(A, comm, cholesky, **kw):
        return real(A, comm, cholesky, icntl={14: -50})

    fg = Ferrogel(pair((0.0, 0.0, 0.0)), MPI.COMM_WORLD)
    try:
        fg.equilibrate()
        fg.model.reset_factorisation()  # the next factorise makes its KSP (small workspace)
        monkeypatch.setattr(linalg, "factor", small)
        ksp = fg.factorise()
        assert linalg.mumps_infog(ksp)[0] == 0
        assert ksp.getPC().getFactorMatrix().getMumpsIcntl(14) == 40
        assert linalg.inertia_of(ksp).negative == 0
    finally:
        fg.destroy()


def _kkt_matrix(n=300, per_row=5, seed=0, comm=MPI.COMM_SELF):
    """[[0, B], [Bᵀ, 0]] with B a random sparse n×n matrix (entries set on rank 0).

    Zero diagonal; inertia (n, 0, n) when B is nonsingular (its eigenvalues are ± the
    singular values of B). MUMPS's LDLᵀ must delay pivots on it and outgrows its default
    workspace (INFOG(1) = -9, measured serially and on 2 ranks).
    """
    rng = np.random.default_rng(seed)
    A = PETSc.Mat().createAIJ([2 * n, 2 * n], nnz=4 * per_row, comm=comm)
    A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
    for i in range(n if comm.rank == 0 else 0):
        for j in rng.choice(n, per_row, replace=False):
            v = rng.standard_normal()
            A.setValue(i, n + j, v, addv=True)
            A.setValue(n + j, i, v, addv=True)
        A.setValue(i, i, 0.0, addv=True)
        A.setValue(n + i, n + i, 0.0, addv=True)
    A.assemble()
    A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    return A


def test_a_failed_factorisation_has_no_inertia_and_a_larger_workspace_cures_it():
    """inertia_of refuses a failed LDLᵀ; `Shifted` retries it with a larger workspace.

    `Shifted` (the saddle escape's and L-BFGS's H₀) redoes the factorisation with a larger
    ICNTL(14) and then gives the exact inertia. A failed factorisation's pivot counts are
    meaningless: read as an inertia, it can look positive definite (benchmarks/RESULTS.md,
    "MUMPS's workspace at an indefinite Hessian").
    """
    A = _kkt_matrix()
    ksp = linalg.factor(A, MPI.COMM_SELF, cholesky=True)
    assert linalg.mumps_infog(ksp)[0] == -9  # the premise: the default margin is short
    with pytest.raises(SolveError, match="INFOG\\(1\\) = -9"):
        linalg.inertia_of(ksp)
    ksp.destroy()
    shifted = linalg.Shifted(A)
    try:
        assert shifted.factorise(0.0) == linalg.Inertia(300, 0, 300)
        # a shift below every eigenvalue: positive definite
        assert shifted.factorise(-1e3).negative == 0
    finally:
        shifted.destroy()
        A.destroy()


def test_newton_redoes_a_factorisation_that_outgrew_its_workspace():
    """Newton's SNES solve retries a MUMPS workspace failure with a larger ICNTL(14).

    SNES on r(x) = A x − b with A the KKT matrix above: its first factorisation fails with
    INFOG(1) = −9 at MUMPS's default margin (the premise, checked on a copy), so Newton
    stops on DIVERGED_LINEAR_SOLVE. The Newton stage factorises again with the larger margin
    and goes on from there: it must solve the system. A scene's MUMPS control (CNTL(1), set
    as the Newton stage sets it) must survive the fresh factorisation.
    """
    from types import SimpleNamespace

    A = _kkt_matrix()
    b = A.createVecLeft()
    b.setArray(np.random.default_rng(1).standard_normal(b.getLocalSize()))

    def make_snes():
        snes = PETSc.SNES().create(MPI.COMM_SELF)
        snes.setFunction(lambda s, x, r: (A.mult(x, r), r.axpy(-1.0, b)), A.createVecLeft())
        snes.setJacobian(lambda s, x, J, P: None, A)
        snes.setTolerances(rtol=1e-12, atol=1e-10, max_it=5)
        ksp = snes.getKSP()
        ksp.setType("preonly")
        ksp.getPC().setType("cholesky")
        ksp.getPC().setFactorSolverType("mumps")
        linalg.set_mumps_controls(ksp, A, {"mat_mumps_cntl_1": "0.05"})  # as a scene's
        return snes

    plain = make_snes()
    x = A.createVecRight()
    plain.solve(None, x)
    assert plain.getConvergedReason() == PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE
    assert linalg.mumps_infog(plain.getKSP())[0] == -9
    plain.destroy()

    snes = make_snes()
    x.zeroEntries()
    newton = Newton(SimpleNamespace(z=x), SolverOptions())
    newton.snes = snes
    its = newton.snes_solve()
    assert snes.getConvergedReason() > 0 and its >= 1
    r = b.duplicate()
    A.mult(x, r)
    r.axpy(-1.0, b)
    assert r.norm() <= 1e-9 * b.norm()
    F = snes.getKSP().getPC().getFactorMatrix()
    assert F.getMumpsIcntl(14) >= 40
    assert F.getMumpsCntl(1) == pytest.approx(0.05)  # the scene's control survived the retry
    snes.destroy()
    A.destroy()


@pytest.mark.mpi
def test_a_workspace_retry_on_2_ranks_is_logged_once_and_succeeds(caplog):
    """On the ranks of a distributed matrix, the workspace retry succeeds and warns once.

    The KKT matrix distributed over the ranks fails at the default margin; on 2 ranks it needs
    ICNTL(14) = 160, three doublings, which the default `tries` allows.
    The warning is the same on every rank, so only rank 0 logs it.
    """
    comm = MPI.COMM_WORLD
    A = _kkt_matrix(comm=comm)
    ksp = linalg.factor(A, comm, cholesky=True)
    try:
        assert linalg.mumps_infog(ksp)[0] == -9
        with caplog.at_level("WARNING", logger="ferrofem.linalg"):
            assert linalg.retry_with_workspace(ksp, A)
        assert linalg.mumps_infog(ksp)[0] == 0
        assert linalg.inertia_of(ksp) == linalg.Inertia(300, 0, 300)
        said = [r for r in caplog.records if "factorising again" in r.getMessage()]
        assert (len(said) >= 1) if comm.rank == 0 else not said
    finally:
        ksp.destroy()
        A.destroy()
