"""The reduced Newton system: rigid kinematics, Taylor tests, clamps, convergence."""

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest

from ferrofem import magnetics, rotations
from ferrofem.continuation import Continuation
from ferrofem.ferrogel import Ferrogel
from ferrofem.options import SolverOptions
from ferrofem.scene import scene_from_dict


def two_particle_scene(outer="fixed", degree=1, **load0):
    return scene_from_dict({
        "matrix": {"size": [9.0, 6.0, 6.0], "poisson_ratio": 0.45, "outer": outer},
        "particle": [{"center": [3.2, 3.0, 3.0]}, {"center": [5.8, 3.1, 2.9]}],
        "mesh": {"size": 0.5, "far_size": 1.0, "degree": degree},
        "load": {"particle": [
            {"index": 0, **load0},
            {"index": 1, "force": [0.02, -0.01, 0.0], "torque": [0.0, 0.03, 0.05]}]},
        "solver": {"rtol": 1e-12, "atol": 1e-13, "max_it": 20},
    })


def surface_error(fg):
    """Largest deviation of surface dofs from U + (R − I)(X − X_p) over all particles."""
    err = 0.0
    ua = fg.u.x.array
    for s in fg.surfaces:
        p = s.particle
        R = fg.rotation(p)
        U = fg.q[6 * p:6 * p + 3]
        got = ua[(3 * s.nodes[:, None] + np.arange(3)).ravel()].reshape(-1, 3)
        want = U + s.arms @ (R - np.eye(3)).T
        err = max(err, float(np.abs(got - want).max(initial=0.0)))
    return fg.comm.allreduce(err, op=MPI.MAX)


@pytest.mark.parametrize("degree", [1, 2])
def test_prescribed_rotation_moves_surfaces_rigidly(degree):
    """30° about a tilted axis plus a translation; the other particle is free under loads."""
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    theta = np.deg2rad(30.0) * axis
    fg = Ferrogel(two_particle_scene(degree=degree, displacement=[0.1, -0.05, 0.02],
                                     rotation=theta.tolist()), MPI.COMM_WORLD)
    recs = fg.relax()
    assert recs[-1].reason.startswith("CONVERGED")
    assert surface_error(fg) <= 1e-10
    R0 = fg.rotation(0)
    assert np.allclose(R0, rotations.expm(theta), atol=1e-12)
    assert np.allclose(fg.q[:3], [0.1, -0.05, 0.02], atol=1e-14)
    # the loaded free particle is in equilibrium: its reaction equals the applied force; the
    # applied torque is conjugate to the rotation vector θ (potential −T·θ), so the balance
    # is J(θ)ᵀ τ-moments = T, i.e. Σ_i r_i · ∂(exp([θ]×) a_i)/∂θ = T; the spatial torque
    # differs from T at O(|θ| |T|)
    F, T = fg.particle_reactions()
    assert np.allclose(F[1], [0.02, -0.01, 0.0], atol=1e-9)
    M = fg.surface_moments()
    gen = rotations.first_contraction(fg.q[9:12], M[1])
    assert np.allclose(gen, [0.0, 0.03, 0.05], atol=1e-9)
    th1 = np.linalg.norm(fg.q[9:12])
    assert np.linalg.norm(T[1] - [0.0, 0.03, 0.05]) <= th1 * 0.06
    assert fg.min_det_F() > 0
    fg.destroy()


def _random_z(fg, rng, scale, wscale):
    v = fg.z.duplicate()
    a = v.getArray()
    a[:] = scale * rng.normal(size=a.size)
    if fg.rank == fg.owner:
        a[fg.n_free:] = wscale * rng.normal(size=fg.n_w)
    v.assemble()
    return v


def taylor_rates(fg, seed, wscale=0.3, scale=0.01, around_state=False, h0=4e-3,
                 symmetric=False):
    """Taylor remainders of Π and r_z at a random state, for h halving from `h0`.

    Returns |Π(z+h dz) − Π − h r·dz| (rate 2), |… − ½h² dz·K dz| (rate 3) and
    ‖r(z+h dz) − r − h K dz‖ (rate 2). With `symmetric` the second is the even remainder
    |Π(z+h dz) + Π(z−h dz) − 2Π − h² dz·K dz| (rate 4), free of the cubic term, which near
    an equilibrium can nearly vanish or cancel against the quartic one. The state's matrix
    dofs are random of size `scale`, its particle unknowns of size `wscale` (rotations in
    rad), added to the current state if `around_state`.
    """
    rng = np.random.default_rng(fg.comm.rank + seed)
    z0 = _random_z(fg, rng, scale, wscale)
    if around_state:
        z0.axpy(1.0, fg.z)
    dz = _random_z(fg, rng, 0.01, 1.0)
    fg.set_state(z0)
    E0 = fg.energy()
    assert np.isfinite(E0), "the Taylor test's state inverts a cell (log energy: +inf)"
    r0 = z0.duplicate()
    fg.residual(r0)
    Adz = z0.duplicate()
    fg.jacobian().mult(dz, Adz)
    g, H = r0.dot(dz), Adz.dot(dz)
    zz, rh = z0.duplicate(), z0.duplicate()
    rem1, rem2, remr = [], [], []
    for h in h0 * 0.5 ** np.arange(4):
        z0.copy(zz)
        zz.axpy(h, dz)
        fg.set_state(zz)
        E = fg.energy()
        rem1.append(abs(E - E0 - h * g))
        fg.residual(rh)
        if symmetric:
            z0.copy(zz)
            zz.axpy(-h, dz)
            fg.set_state(zz)
            rem2.append(abs(E + fg.energy() - 2 * E0 - h * h * H))
        else:
            rem2.append(abs(E - E0 - h * g - 0.5 * h * h * H))
        rh.axpy(-1.0, r0)
        rh.axpy(-h, Adz)
        remr.append(rh.norm())
    for v in (z0, dz, r0, Adz, zz, rh):
        v.destroy()
    return np.array(rem1), np.array(rem2), np.array(remr)


def assert_taylor_rates(remainders, symmetric=False):
    """The rates approach 2, 3, 2 as h → 0; the first halving may still be pre-asymptotic.

    The energy's second remainder is O(h³) with the coefficient Π‴(dz, dz, dz)/6, which for
    some random states and meshes nearly vanishes: then it sits at h⁴ or round-off and its
    rate says nothing. So a halving also passes where that remainder is below 1e-4 of the
    first one (½h² dzᵀK dz is matched to 1e-4; an error in K that small is caught by the
    residual's remainder, whose rate judges K directly). `symmetric`: the even remainder of
    `taylor_rates`, rate 4.
    """
    rem1, rem2, remr = remainders
    r1, r2, rr = (np.log2(r[:-1] / r[1:]) for r in (rem1, rem2, remr))
    assert np.all(r1[1:] > 1.9), r1
    tiny = rem2[1:] <= 1e-4 * rem1[1:]
    late, first = (3.7, 3.2) if symmetric else (2.8, 2.3)
    assert np.all((r2[1:] > late) | tiny[1:]) and (r2[0] > first or tiny[0]), (r2, rem2 / rem1)
    assert np.all(rr[1:] > 1.9), rr


@pytest.mark.parametrize("outer", ["fixed", "free"])
def test_taylor_energy_residual_jacobian(outer):
    """Π → r_z → K_z at a state with finite rotations (|θ| ~ 0.5): remainders O(h²), O(h³)."""
    load0 = {"torque": [0.1, 0.0, 0.2]} if outer == "fixed" else {"displacement": [0, 0, 0],
                                                                 "rotation": [0.0, 0.0, 0.0]}
    fg = Ferrogel(two_particle_scene(outer=outer, **load0), MPI.COMM_WORLD)
    assert_taylor_rates(taylor_rates(fg, 7))
    fg.destroy()


def test_newton_converges_quadratically():
    sc = two_particle_scene(displacement=[0.2, 0.0, 0.0], rotation=[0.0, 0.0, 0.4])
    # Newton alone (no chord iterations): its rate tests the exactness of the Jacobian
    sc = sc.replace(solver={**sc.to_dict()["solver"], "chord_max_it": 0})
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    fg.relax()
    norms = np.array(fg.records[-1].residual_norms)
    norms = norms[norms > 1e-11 * norms[0]]
    # quadratic: log r_{k+1} ≈ 2 log r_k (relative to the first), once in the basin
    assert len(norms) <= 6
    k = np.log(norms / norms[0])
    assert k[-1] / k[-2] > 1.6, norms
    fg.destroy()


def clamp_scene(disp):
    load = {"clamped": True,
            "particle": [{"index": 1, "torque": [0.05, 0.0, 0.0]},
                         {"index": 4, "force": [0.0, 0.01, -0.02]}]}
    if disp is not None:
        load["clamp_displacement"] = disp
    return scene_from_dict({
        "matrix": {"size": [11.0, 7.6, 6.0], "poisson_ratio": 0.45},
        "particle": [{"center": [x, y, 3.0]} for y in (2.5, 5.1) for x in (3.0, 5.5, 8.0)],
        "mesh": {"size": 0.5, "far_size": 1.0},
        "load": load,
        "solver": {"rtol": 1e-12, "atol": 1e-12},
    })


@pytest.mark.parametrize("disp", [(-0.1, 0.15), None])
def test_clamps_hold(disp):
    """Two chains of 3: clamp x moves as one, mean yz displacement 0, no rigid x-rotation."""
    sc = clamp_scene(disp)
    clamps = sc.clamps
    assert clamps["left"].tolist() == [0, 3] and clamps["right"].tolist() == [2, 5]
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    fg.relax()
    U = fg.q.reshape(-1, 6)[:, :3]
    F, T = fg.particle_reactions()
    c = sc.centers
    for idx in clamps.values():
        assert np.ptp(U[idx, 0]) < 1e-12
        assert np.allclose(U[idx, 1:].mean(axis=0), 0.0, atol=1e-12)
        assert np.allclose(T[idx], 0.0, atol=1e-9)  # clamp particles rotate freely
    both = np.r_[clamps["left"], clamps["right"]]
    yc = c[both, 1].mean()
    zc = c[both, 2].mean()
    twist = np.sum((c[both, 1] - yc) * U[both, 2] - (c[both, 2] - zc) * U[both, 1])
    assert abs(twist) < 1e-12
    # the twist constraint carries the applied x-torque: the clamps' yz reactions balance it
    assert abs(np.sum((c[both, 1] - yc) * F[both, 2] - (c[both, 2] - zc) * F[both, 1])) > 1e-3
    Fl, Fr = F[clamps["left"], 0].sum(), F[clamps["right"], 0].sum()
    if disp is not None:
        assert np.allclose(U[clamps["left"], 0], disp[0]) and np.allclose(U[clamps["right"], 0],
                                                                          disp[1])
        assert Fr > 0 > Fl  # pulled apart: the clamps must pull outwards
        assert Fl + Fr == pytest.approx(0.0, abs=1e-8 * abs(Fr))  # free outer faces: balance
    else:
        assert U[clamps["left"][0], 0] + U[clamps["right"][0], 0] == pytest.approx(0, abs=1e-12)
        assert abs(Fl) < 1e-9 and abs(Fr) < 1e-9  # relative x translation is free
    fg.destroy()


def test_tangent_predictor_is_second_order_and_independent_of_set_up():
    """The predictor leaves a residual O(Δ²) of the load step Δ, first step included.

    Regression: the SNES set-up, when done inside the first step, assembled the predictor's
    Jacobian (its geometric term) at the already-moved prescriptions; on box32 that first
    residual was 117 instead of 0.08. Now a fresh solver predicts exactly as one whose SNES
    exists already; and the residual falls by 4 per halving of Δ (2 would be first order).
    """
    def scene(t):
        sc = two_particle_scene(displacement=[0.1 * t, 0.05 * t, 0.0])  # rotation free
        return sc.replace(load={"particle": [{"index": 0,
                                              "displacement": [0.1 * t, 0.05 * t, 0.0]}]})

    norms = []
    for t, warm in ((0.5, False), (0.25, False), (0.5, True)):
        fg = Ferrogel(scene(t), MPI.COMM_WORLD)
        if warm:
            assert fg.solve().iterations == 0  # the reference state is the equilibrium
        fg.step_load(fg.dir_target, fg.d_target, solve=False)
        fg.residual(fg.r)
        norms.append(fg.r.norm())
        fg.destroy()
    assert norms[0] / norms[1] == pytest.approx(4.0, rel=0.15), norms
    assert norms[0] == pytest.approx(norms[2], rel=1e-9), norms


def test_iterative_solver_matches_direct():
    """CG + GAMG (rigid-body near-nullspace) reaches the same equilibrium as MUMPS."""
    load0 = {"displacement": [0.05, 0.0, 0.0], "rotation": [0.0, 0.1, 0.0]}
    out = []
    for linear in ("direct", "iterative"):
        sc = two_particle_scene(**load0)
        sc = sc.replace(solver={"linear": linear, "rtol": 1e-10, "atol": 1e-12})
        fg = Ferrogel(sc, MPI.COMM_WORLD)
        fg.relax()
        out.append(fg.particle_reactions())
        fg.destroy()
    (Fd, Td), (Fi, Ti) = out
    assert np.allclose(Fi, Fd, rtol=1e-7, atol=1e-9 * np.abs(Fd).max())
    assert np.allclose(Ti, Td, rtol=1e-7, atol=1e-9 * np.abs(Td).max())


def test_rebase_keeps_the_state():
    """Folding θ into R_ref (between load steps) changes the parametrisation, not the state."""
    fg = Ferrogel(two_particle_scene(torque=[0.0, 0.0, 0.2]), MPI.COMM_WORLD)
    fg.relax()
    u0 = fg.u.x.array.copy()
    E0 = fg.energy() + float(fg.f_ext @ fg.q)  # elastic part (the load potential uses θ)
    R0 = [fg.rotation(p) for p in range(fg.N)]
    assert np.linalg.norm(fg.q[3:6]) > 1e-3
    fg.rebase()
    assert np.allclose(fg.q.reshape(-1, 6)[:, 3:], 0.0, atol=1e-15)
    assert np.allclose(fg.u.x.array, u0, atol=1e-13)
    assert np.allclose([fg.rotation(p) for p in range(fg.N)], R0, atol=1e-14)
    assert fg.forms.assemble_energy() == pytest.approx(E0, rel=1e-12)
    fg.destroy()


def test_petsc_options_override_scene_tolerances():
    """[solver.petsc] snes_atol beats solver.atol: a loose atol stops Newton earlier."""
    load0 = {"displacement": [0.05, 0.0, 0.0]}
    its = []
    for petsc in ({}, {"snes_atol": 1e-3, "snes_rtol": 0.0}):
        sc = two_particle_scene(**load0)
        # (Newton alone: the iteration counts compared are SNES's)
        sc = sc.replace(solver={"rtol": 1e-12, "atol": 1e-13, "petsc": petsc, "chord_max_it": 0})
        fg = Ferrogel(sc, MPI.COMM_WORLD)
        fg.relax()
        its.append((fg.records[-1].iterations, fg.records[-1].residual_norms[-1]))
        fg.destroy()
    assert its[1][0] < its[0][0]
    assert 1e-13 < its[1][1] <= 1e-3 and its[0][1] <= 1e-12


@pytest.mark.mpi
def test_scene_mumps_controls_reach_the_factorisation():
    """[solver.petsc] mat_mumps_icntl_K / cntl_K are MUMPS's controls at Newton's solves.

    PETSc reads them only at the first factorisation, by which time ferrofem has removed
    its options from the database: unless set on the factor, they would be silently ignored
    (ICNTL(14) would stay 20). With another linear solver they are refused by name.
    """
    petsc = {"mat_mumps_icntl_14": 33, "mat_mumps_cntl_1": 0.05}
    sc = two_particle_scene(displacement=[0.05, 0.0, 0.0])
    sc = sc.replace(solver={**sc.to_dict()["solver"], "petsc": petsc, "chord_max_it": 0})
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    fg.relax()
    assert fg.records[-1].iterations >= 1
    F = fg.snes.getKSP().getPC().getFactorMatrix()
    assert F.getMumpsIcntl(14) == 33
    assert F.getMumpsCntl(1) == pytest.approx(0.05)
    fg.destroy()
    # a scene refuses them with an iterative solver (test_scene); given directly, so does
    # the solver's set-up, which leaves none of its options behind for the next Ferrogel
    sc = sc.replace(solver={**sc.to_dict()["solver"], "petsc": {}})
    cg = {"ksp_type": "cg", "pc_type": "gamg", "mat_mumps_icntl_14": "33"}
    with pytest.raises(ValueError, match="mat_mumps_icntl_14, .*'gamg', not a MUMPS"):
        Ferrogel(sc, MPI.COMM_WORLD, petsc_options=cg).relax()
    assert not PETSc.Options().hasName("ferrofem_ksp_type")


def cov_pair_scene(field=(0.0, 0.0, 0.0), coupling="cov-aligned"):
    return scene_from_dict({
        "matrix": {"size": [9.0, 6.0, 6.0], "poisson_ratio": 0.45, "outer": "fixed"},
        "particle": [{"center": [3.2, 3.0, 3.0]}, {"center": [5.8, 3.1, 2.9]}],
        "magnetics": {"coupling": coupling, "moment": 1.0, "field": list(field),
                      "initial": "x"},
        "mesh": {"size": 0.5, "far_size": 1.0},
        "solver": {"rtol": 1e-12, "atol": 1e-13, "max_it": 20},
    })


@pytest.mark.parametrize("coupling", ["cov-aligned", "free"])
@pytest.mark.parametrize("field", [(0.0, 0.0, 0.0), (0.0, 0.5, 0.0)])
def test_taylor_with_magnetics(field, coupling):
    """The magnetic gradient and dense Hessian enter the reduced system consistently.

    free: the 2N moment unknowns sit at the end of w (random values of size 0.3 there too).
    """
    fg = Ferrogel(cov_pair_scene(field, coupling), MPI.COMM_WORLD)
    fg.set_field(field)
    assert len(fg.terms) == 1
    assert fg.n_extra == (4 if coupling == "free" else 0)
    assert_taylor_rates(taylor_rates(fg, 11))
    fg.destroy()


def test_unmag_models_nothing_magnetic():
    fg = Ferrogel(cov_pair_scene(coupling="unmag"), MPI.COMM_WORLD)
    assert fg.terms == [] and fg.n_extra == 0 and fg.n_w == 12
    fg.destroy()


def assert_quadratic(norms, floor=1e-12):
    """Newton's quadratic convergence: e_{k+1} ≤ 10 e_k² (e = ‖r‖/‖r_0‖) once e_k < 0.1.

    Pairs whose next residual is at round-off (≤ floor) are not judged; at least one is.
    """
    norms = np.asarray(norms)
    e = norms / norms[0]
    judged = [k for k in range(len(e) - 1) if e[k] < 0.1 and norms[k + 1] > floor]
    assert judged, norms
    for k in judged:
        assert e[k + 1] <= 10 * e[k] ** 2, (k, norms)


@pytest.mark.parametrize("coupling", ["cov-aligned", "free"])
def test_magnetic_pair_attracts_and_newton_converges_quadratically(coupling):
    """Two moments along +x attract along x; Newton converges quadratically (m = 3, B ∥ y).

    The set-up's ramp stages are solved by Newton here (`ramp_descent` off: by default they
    are solved by descent, which can stop just below the tolerance where Newton overshoots
    it, so that no Newton iterations are left to judge).
    """
    sc = cov_pair_scene((0.0, 0.3, 0.0), coupling)
    sc = sc.replace(magnetics={"coupling": coupling, "moment": 3.0, "field": [0, 0.3, 0],
                               "initial": "x"})
    fg = Ferrogel(sc, MPI.COMM_WORLD, options=SolverOptions.from_scene(sc, ramp_descent=False))
    fg.equilibrate()
    U = fg.q.reshape(-1, 6)[:, :3]
    assert U[0, 0] > 0 > U[1, 0]  # they approach each other along x
    judged = 0
    for rec in fg.records:  # Newton's part (after any chord iterations: linear)
        newton = rec.residual_norms[rec.chord_iterations + 1:] if rec.chord_iterations else \
            rec.residual_norms
        if rec.iterations and len(newton) > 2:
            assert_quadratic(newton)
            judged += 1
    assert judged
    assert fg.records[-1].residual_norms[-1] < 1e-12
    F, _ = fg.particle_reactions()
    # equilibrium: the matrix holds each particle against the magnetic force
    g = fg.terms[0].gradient(fg.q_aug())[:12].reshape(-1, 6)[:, :3]
    assert np.allclose(F, -g, atol=1e-9)
    fg.destroy()


def test_free_pair_in_field_along_y():
    """Free moments turn fully into a strong field; the particles do not rotate (no torque).

    With B = 5 ∥ y ≫ the pair field (~ 2m/d³ ≈ 0.1), each moment settles where its total
    torque m × (B + B_dip) vanishes: along y up to the small dipole field of the partner.
    The magnetic energy does not depend on the particle rotations: they only follow the
    translations (mesh asymmetry, walls) at O(|U|), far below the ≈ mB/(8πμ) ≈ 0.6 rad a cov
    particle would turn.
    """
    fg = Ferrogel(cov_pair_scene((0.0, 5.0, 0.0), "free"), MPI.COMM_WORLD)
    fg.equilibrate()
    m = fg.terms[0].moments(fg.q_aug())
    assert np.all(m[:, 1] > 0.995)
    assert np.allclose(np.linalg.norm(m, axis=1), 1.0, rtol=1e-13)
    x = fg.centers + fg.q.reshape(-1, 6)[:, :3]
    for p in range(2):  # torque balance on each moment, exactly (to the solver tolerance)
        _, gm, _, _, _ = magnetics.dipole_derivatives(x, m, fg.field)
        assert np.linalg.norm(np.cross(m[p], gm[p])) < 1e-9
    U = fg.q.reshape(-1, 6)[:, :3]
    assert np.abs(fg.particle_state()[1]).max() < 0.1 * np.abs(U).max() < 1e-3
    fg.destroy()


def test_cov_alternating_fixes_equilibrated_moments():
    """cov⇆: free equilibration, then the moments ride with the particles."""
    fg = Ferrogel(cov_pair_scene((0.0, 0.0, 0.0), "cov-alternating"), MPI.COMM_WORLD)
    assert fg.n_extra == 4 and fg.fix_moments_pending
    fg.relax()
    m_free = fg.terms[0].moments(fg.q_aug())
    E_free = fg.energy()
    R_fix = [fg.rotation(p) for p in range(2)]
    fg.fix_moments_to_frames()
    assert fg.n_extra == 0 and not fg.fix_moments_pending
    assert fg.energy() == pytest.approx(E_free, rel=1e-13)
    assert np.allclose(fg.terms[0].moments(fg.q), m_free, atol=1e-13)
    rec = fg.solve()  # already in equilibrium: the free minimum is one with fixed moments too
    assert rec.iterations <= 1
    fg.ramp_field((0.0, 0.3, 0.0))
    # now the field turns the particles themselves (the moments are anchored)
    rot = fg.particle_state()[1]
    assert np.all(rot[:, 2] > 1e-4)
    # anchored: each moment turned with its particle, m_p = R_p R_p,fixᵀ m_p,fix
    m = fg.terms[0].moments(fg.q)
    rode = np.stack([fg.rotation(p) @ R_fix[p].T @ m_free[p] for p in range(2)])
    assert np.allclose(m, rode, atol=1e-12)
    assert np.abs(m - m_free).max() > 1e-4  # and they did turn
    fg.destroy()


def test_capped_ramp_stages_reach_the_same_equilibrium(monkeypatch):
    """A ramp stage over `ramp_stage_it` Newton iterations is halved (or re-minimised), alike.

    The tiny magnetised sample (cov-aligned, m = 10) switches its moments on in one stage of
    several iterations; capped at 4 the ramp must split into more, smaller stages (each with
    at most 4 line-search iterations plus the full-step polish) and end in the same state:
    particle positions to 1e-7 R, energy to 1e-9 relative (solver tolerance level).
    """
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from samples import tiny_sample

    sc = tiny_sample(coupling="cov-aligned")
    results, default = {}, SolverOptions().ramp_stage_it
    descend = Continuation.descend_past_fold
    for cap, rescue in ((default, True), (4, False), (4, True)):
        # Newton's stages are capped (no descent first)
        opts = SolverOptions.from_scene(sc, ramp_descent=False, ramp_stage_it=cap)
        # without the descent re-minimisation (`descend_past_fold`) a capped stage is halved
        monkeypatch.setattr(Continuation, "descend_past_fold",
                            descend if rescue else (lambda self, *args: None))
        fg = Ferrogel(sc, MPI.COMM_WORLD, options=opts)
        recs = fg.ramp_moments()
        results[cap, rescue] = (recs, fg.energy(), fg.q.copy())
        fg.destroy()
    free, e_free, q_free = results[default, True]
    capped, e_cap, q_cap = results[4, False]
    assert max(r.iterations for r in free) > 4  # the cap can bite
    assert len(capped) > len(free)
    assert all(r.iterations <= 4 + SolverOptions().polish_steps for r in capped)
    assert e_cap == pytest.approx(e_free, rel=1e-9)
    assert np.max(np.abs(q_cap - q_free)) < 1e-7
    # with it, the capped stage is re-minimised by L-BFGS instead, to the same minimum
    _, e_desc, q_desc = results[4, True]
    assert e_desc == pytest.approx(e_free, rel=1e-9)
    assert np.max(np.abs(q_desc - q_free)) < 1e-7


def test_ramp_stages_start_with_the_descent_and_reach_newtons_minimum():
    """`ramp_descent`: ramp stages by descent first end where Newton's stages do, cheaper.

    The tiny magnetised sample (cov-aligned, m = 10) switching its moments on. With
    ramp_descent off every stage is solved by Newton; on, by L-BFGS from H₀ factorised at the
    stage's start. Required: the descent's ramp takes no Newton iteration and fewer Jacobians
    (measured on one mesh: 1 against 6), and ends in the same minimum (positions to 1e-7 R,
    energy to 1e-9 relative, the solver's level).
    """
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from samples import tiny_sample

    sc = tiny_sample(coupling="cov-aligned")
    results = {}
    for descent in (False, True):
        fg = Ferrogel(sc, MPI.COMM_WORLD,
                      options=SolverOptions.from_scene(sc, ramp_descent=descent))
        recs = fg.ramp_moments()
        results[descent] = (recs, fg.counts["jacobian"], fg.energy(), fg.q.copy())
        fg.destroy()
    (newton, jac_n, e_n, q_n), (desc, jac_d, e_d, q_d) = results[False], results[True]
    assert all(r.chord_iterations == 0 for r in newton) and sum(r.iterations for r in newton)
    assert sum(r.chord_iterations for r in desc) > 0
    assert sum(r.iterations for r in desc) == 0
    assert jac_d < jac_n
    assert e_d == pytest.approx(e_n, rel=1e-9)
    assert np.max(np.abs(q_d - q_n)) < 1e-7


def test_full_steps_out_of_budget_at_roundoff_count_as_converged():
    """Phase 2 (full Newton steps) that runs out of polish_steps converges only at round-off.

    The decision of `Newton.convergence_test` on the last allowed iteration: below the
    round-off floor (here roundoff_drop × the residual phase 2 started from, 1e-6) it has
    converged; above, it has not; and phase 1 at its iteration limit never counts as
    converged.
    """
    from petsc4py import PETSc

    fg = Ferrogel(two_particle_scene(displacement=[0.2, 0.0, 0.0]), MPI.COMM_WORLD)
    opts, newton = fg.options, fg.solver.newton

    class Snes:
        def getTolerances(self):
            return 1e-9, 1e-10, 0.0, opts.polish_steps

    Reason = PETSc.SNES.ConvergedReason
    newton.phase, newton.r_first, newton.r_phase2, newton.r_last = 2, 1.0, 1e-3, 1e-6
    fg.model.load_scale = 1e3
    floor = newton.roundoff_floor()
    assert floor == pytest.approx(opts.roundoff_drop * 1e-3)
    last = opts.polish_steps
    test = newton.convergence_test
    assert test(Snes(), last, (0, 0, 0.5 * floor)) == Reason.CONVERGED_FNORM_ABS
    assert test(Snes(), last, (0, 0, 2.0 * floor)) == Reason.DIVERGED_MAX_IT
    assert test(Snes(), last - 1, (0, 0, 0.5 * floor)) == Reason.ITERATING
    newton.phase = 1
    assert test(Snes(), last, (0, 0, 0.5 * floor)) == Reason.DIVERGED_MAX_IT
    fg.destroy()


def test_snorm_relative_counts_only_at_the_tolerances_or_round_off():
    """PETSc's CONVERGED_SNORM_RELATIVE (a failed line search on a tiny step) is judged.

    SNESSolve_NEWTONLS returns it without asking the convergence test. `Newton.reason` makes
    it a convergence below atol, rtol ‖r_first‖ or the round-off floor (roundoff_floor ‖f‖₁),
    and DIVERGED_LINE_SEARCH above; other reasons pass unchanged.
    """
    from petsc4py import PETSc

    fg = Ferrogel(two_particle_scene(displacement=[0.2, 0.0, 0.0]), MPI.COMM_WORLD)
    Reason = PETSc.SNES.ConvergedReason

    class Snes:
        def __init__(self, fnorm, reason=Reason.CONVERGED_SNORM_RELATIVE):
            self.fnorm, self.reason = fnorm, reason

        def getConvergedReason(self):
            return self.reason

        def getFunctionNorm(self):
            return self.fnorm

        def getTolerances(self):
            return 1e-9, 1e-10, 1e-14, 50

    newton = fg.solver.newton
    real = newton.ensure()
    try:
        newton.r_first, fg.model.load_scale = 1e-2, 1e3
        floor = fg.options.roundoff_floor * 1e3  # 1e-8, above atol and rtol × r_first
        cases = [(1e-3, Reason.DIVERGED_LINE_SEARCH), (2.0 * floor, Reason.DIVERGED_LINE_SEARCH),
                 (0.5 * floor, Reason.CONVERGED_FNORM_ABS), (np.nan, Reason.DIVERGED_LINE_SEARCH)]
        for fnorm, expected in cases:
            newton.snes = Snes(fnorm)
            assert newton.reason() == expected, fnorm
        fg.model.load_scale = 1.0  # now the floor (1e-11) is below atol: atol decides
        newton.snes = Snes(0.5e-10)
        assert newton.reason() == Reason.CONVERGED_FNORM_ABS
        newton.snes = Snes(2e-10)
        assert newton.reason() == Reason.DIVERGED_LINE_SEARCH
        newton.snes = Snes(1e-3, Reason.DIVERGED_MAX_IT)
        assert newton.reason() == Reason.DIVERGED_MAX_IT
    finally:
        newton.snes = real
        fg.destroy()


def test_predictor_safeguard_keeps_a_good_step_and_cuts_a_bad_one():
    """`Continuation.safeguard_predictor` on a pair at its equilibrium z*, from z_old = z* + δ.

    The problem is nearly linear for a small δ, so the residual at z* + kδ is about |k|
    times that at z_old. dz = −δ leads to z* (residual ≈ 0): kept, α = 1. dz = −30δ
    overshoots to z* − 29δ, beyond `predictor_tolerance` = 10 times the residual at z_old;
    α = 1/2 gives z* − 14δ, still beyond; α = 1/4 gives z* − 6.5δ, within. dz of
    1e3 × random entries: every α is far worse than no predictor, so α = 0 and the state is
    z_old again.
    """
    from ferrofem.scene import scene_from_dict

    sc = scene_from_dict({
        "matrix": {"size": [9.0, 6.0, 6.0], "poisson_ratio": 0.45, "outer": "fixed"},
        "particle": [{"center": [3.2, 3.0, 3.0]}, {"center": [5.8, 3.0, 3.0]}],
        "magnetics": {"coupling": "free", "moment": 1.0, "field": [0.0, 0.0, 0.0],
                      "initial": "x"},
        "mesh": {"size": 0.5, "far_size": 1.0},
        "solver": {"rtol": 1e-12, "atol": 1e-13, "max_it": 20},
    })
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    fg.equilibrate()
    z_star = fg.z.copy()
    delta = z_star.duplicate()
    delta.setRandom()  # (PETSc's generator: the same on every run and rank count)
    delta.scale(1e-4 / delta.norm())
    z_old = z_star.copy()
    z_old.axpy(1.0, delta)

    def run(dz):
        alpha = fg.continuation.safeguard_predictor(z_old, dz)
        d = fg.z.copy()
        d.axpy(-1.0, z_old)
        return alpha, d

    dz = delta.copy()
    dz.scale(-1.0)
    alpha, moved = run(dz)
    assert alpha == 1.0
    moved.axpy(-1.0, dz)
    assert moved.norm() < 1e-14
    dz.scale(30.0)
    alpha, moved = run(dz)
    assert alpha == 0.25
    moved.axpy(-0.25, dz)
    assert moved.norm() < 1e-14
    rng = np.random.default_rng(0)
    dz.setArray(1e3 * rng.standard_normal(dz.getLocalSize()))
    alpha, moved = run(dz)
    assert alpha == 0.0 and moved.norm() == 0.0
    fg.destroy()


@pytest.mark.parametrize("descent_first", [False, True])
def test_field_ramp_past_a_fold_is_re_minimised_by_descent(monkeypatch, descent_first):
    """A field ramp past the folds of its branch converges at full field by descent.

    cov⇆, 2 chains of 3, B_x = 10 B0: the particles whose moments point against the field
    turn over while it is ramped, and Newton stalls at the folds of that branch.

    With `descend_past_fold` (L-BFGS, H₀ = (K + σI)⁻¹ positive definite) the ramp uses it
    and reaches the full field in a converged state. The descent only goes downhill, but a
    converged critical point need not be a minimum: on most meshes it is stable, on some it
    is a saddle with one negative eigenvalue (HXT builds a new mesh every time). The protocol
    verifies the equilibrated state and escapes a saddle (`stability.escape`), which is what is
    asserted here: a minimum at full field, at or below the ramp's energy. (Without the
    descent, halving the stages stalled at 95 % of the field here, but not on a freshly
    built mesh of a clean clone: whether halving alone gets past the fold depends on
    round-off, so that is not asserted.)

    Both ways of the ramp (`ramp_descent`): Newton first and the descent where it stalls
    (`descend_past_fold`, which must be used), or every stage by descent first (no
    `descend_past_fold`; some stage must take L-BFGS iterations).
    """
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from samples import tiny_sample

    from ferrofem import stability

    sc = tiny_sample(coupling="cov-alternating", field=[10.0, 0.0, 0.0])
    sc = sc.replace(load={"kind": "relax", "clamped": True})
    calls = []
    descend = Continuation.descend_past_fold

    def counted(self, *args):
        rec = descend(self, *args)
        calls.append(rec is not None)
        return rec

    monkeypatch.setattr(Continuation, "descend_past_fold", counted)
    fg = Ferrogel(sc, MPI.COMM_WORLD,
                  options=SolverOptions.from_scene(sc, ramp_descent=descent_first))
    try:
        recs = fg.equilibrate()
        if descent_first:
            assert not calls and any(r.chord_iterations for r in recs)
        else:
            assert any(calls)
        assert np.array_equal(fg.field, [10.0, 0.0, 0.0])
        rec = fg.records[-1]
        assert rec.reason in ("CONVERGED_FNORM_ABS", "CONVERGED_FNORM_RELATIVE"), rec.reason
        assert rec.residual_norms[-1] <= max(sc.solver.atol, sc.solver.rtol * rec.residual_norms[0])
        esc = stability.escape(fg)
        assert esc["stable"], esc
        assert np.array_equal(fg.field, [10.0, 0.0, 0.0])
        assert stability.inertia(fg).negative == 0
        E = esc["energy_saddle"]
        if esc["negative_before"]:  # a saddle escaped: strictly downhill
            assert esc["energy_after"] < E - 1e-10 * abs(E), esc
        else:  # the ramp ended in a minimum: escape leaves it as it is
            assert esc["tries"] == 0 and esc["energy_after"] == E, esc
    finally:
        fg.destroy()


def test_a_failed_solve_names_its_norms_briefly():
    """A failure's message keeps the first 3 and last 5 residual norms of a long record.

    The paper sample's cov⇆ member at B_x = 10 B0 failed a step after 23 Newton iterations
    with 170 norms in its record (chord and L-BFGS iterations first), all in one log line.
    """
    from ferrofem.nonlinear import norms_summary

    assert norms_summary([1.0, 0.5]) == "1.000e+00, 5.000e-01"
    assert norms_summary(np.arange(1.0, 11.0)).count(",") == 9  # 10: all of them
    long = norms_summary(np.arange(1.0, 171.0))
    assert long == ("1.000e+00, 2.000e+00, 3.000e+00, …, 1.660e+02, 1.670e+02, 1.680e+02, "
                    "1.690e+02, 1.700e+02; 170 in all")
    # and a real failure's message: Newton cut at 1 iteration
    from ferrofem.errors import SolveError

    sc = two_particle_scene(displacement=[0.2, 0.0, 0.0], rotation=[0.0, 0.0, 0.4])
    sc = sc.replace(solver={**sc.to_dict()["solver"], "chord_max_it": 0, "max_it": 1})
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    try:
        with pytest.raises(SolveError, match=r"did not converge: \S+ after 1 iterations "
                                             r"\(residual norms \d\.\d{3}e[+-]\d\d, "):
            fg.relax()
    finally:
        fg.destroy()
