"""FIRE, the minimiser the paper used (Bitzek et al., Phys. Rev. Lett. 97, 170201 (2006)).

FIRE ("fast inertial relaxation engine") runs damped molecular dynamics on the energy and
steers the velocity towards the force: with F = −∇Π and P = F·v,

    v ← (1 − α) v + α |v| F/|F|                       (every step)
    P > 0 for more than N_min steps:  Δt ← min(f_inc Δt, Δt_max),  α ← f_α α
    P ≤ 0:                            Δt ← f_dec Δt,  v ← 0,  α ← α_start

with Bitzek et al.'s parameters N_min = 5, f_inc = 1.1, f_dec = 0.5, α_start = 0.1,
f_α = 0.99 and the paper's Δt_max = 0.01 (Cremer et al. 2016, Sec. II). The dynamics is
integrated with the semi-implicit (Euler–Cromer) scheme, mixing applied after the velocity
update, as in Guénolé et al., Comput. Mater. Sci. 175, 109584 (2020).

Here FIRE works on ferrofem's reduced coordinates z (free matrix dofs, particle translations
and rotation increments, moment tangent coordinates) with unit masses, and uses only the
reduced gradient r_z = ∂Π/∂z that Newton uses: one residual assembly per step, no Jacobian
and no linear solve. It stops at the same tolerances as Newton, ‖r_z‖₂ ≤ atol or
‖r_z‖₂ ≤ rtol ‖r_z(start)‖₂. It is the reference for the Newton-versus-FIRE comparison
(benchmarks/fire_vs_newton.py), not a production path: it converges linearly.

A long minimisation (the field switched on at once on a large sample: hours) can be saved
and continued: every `progress_every` steps `minimise` hands its `FireState` and velocity to
a callback, and started from them with the same z it makes exactly the steps an
uninterrupted run makes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

N_MIN = 5
F_INC = 1.1
F_DEC = 0.5
ALPHA_START = 0.1
F_ALPHA = 0.99
#: The first time step as a fraction of Δt_max (FIRE grows it by f_inc while P > 0).
DT_START_FRACTION = 0.1
#: Keep every this many residual norms in the record (and the first and last).
NORM_EVERY = 1000


@dataclass
class FireState:
    """FIRE's scalars after `step` steps: with z and the velocity, all it continues from."""

    step: int
    evaluations: int
    dt: float
    alpha: float
    n_pos: int
    r0: float  # the first residual norm (the relative tolerance's reference)
    norms: list[float] = field(default_factory=list)


@dataclass
class FireResult:
    """What one FIRE minimisation did."""

    converged: str  # "atol", "rtol", "max_steps" or "nan"
    steps: int
    evaluations: int
    residual_norms: list[float] = field(default_factory=list)
    dt_final: float = 0.0


def minimise(evaluate, z, r, *, rtol: float, atol: float, dt_max: float, max_steps: int,
             resume: tuple[FireState, np.ndarray] | None = None, on_progress=None,
             progress_every: int = NORM_EVERY) -> FireResult:
    """Minimise with FIRE from z; z is updated in place.

    Args:
        evaluate: Callable(z, r) that sets the state to z and writes the gradient ∂Π/∂z
            into r (collective in parallel).
        z: The coordinates (PETSc Vec), the start on entry and the result on return.
        r: A PETSc Vec for the gradient (holds the final gradient on return).
        rtol: Stop when ‖r‖₂ ≤ rtol ‖r(start)‖₂ ...
        atol: ... or when ‖r‖₂ ≤ atol.
        dt_max: The largest time step.
        max_steps: Give up after this many steps (result ``converged = "max_steps"``).
        resume: (state, local velocity array) handed to `on_progress` by an earlier call
            on the same z: continue that minimisation where it was.
        on_progress: Callable(state, v) called every `progress_every` steps (v: the
            velocity Vec; collective in parallel), to save the minimisation.
        progress_every: Steps between calls of `on_progress`.

    Returns:
        A `FireResult`; the caller checks ``converged``.
    """
    v = z.duplicate()
    v.set(0.0)
    evaluate(z, r)
    rn = r.norm()
    if resume is None:
        evaluations, r0, norms = 1, rn, [float(rn)]
        dt, alpha, n_pos, step = DT_START_FRACTION * dt_max, ALPHA_START, 0, 0
    else:
        st, v_local = resume
        v.getArray()[:] = v_local
        evaluations, r0, norms = st.evaluations, st.r0, list(st.norms)
        dt, alpha, n_pos, step = st.dt, st.alpha, st.n_pos, st.step
    status = "max_steps"
    try:
        while True:
            if not np.isfinite(rn):
                status = "nan"
                break
            if rn <= atol:
                status = "atol"
                break
            if rn <= rtol * r0:
                status = "rtol"
                break
            if step >= max_steps:
                break
            step += 1
            power = -r.dot(v)  # P = F·v with F = −r
            if power > 0.0:
                n_pos += 1
                if n_pos > N_MIN:
                    dt = min(dt * F_INC, dt_max)
                    alpha *= F_ALPHA
            else:
                n_pos = 0
                dt *= F_DEC
                alpha = ALPHA_START
                v.set(0.0)
            v.axpy(-dt, r)  # v += Δt F (unit masses)
            vn = v.norm()
            if vn > 0.0 and rn > 0.0:
                v.scale(1.0 - alpha)
                v.axpy(-alpha * vn / rn, r)  # + α |v| F/|F|
            z.axpy(dt, v)
            evaluate(z, r)
            evaluations += 1
            rn = r.norm()
            if step % NORM_EVERY == 0:
                norms.append(float(rn))
                log.debug("FIRE %d: ‖r‖ = %.3e, Δt = %.2e, α = %.3f", step, rn, dt, alpha)
            if on_progress is not None and step % progress_every == 0:
                on_progress(FireState(step, evaluations, dt, alpha, n_pos, float(r0),
                                      list(norms)), v)
    finally:
        v.destroy()
    if norms[-1] != float(rn) or len(norms) == 1:
        norms.append(float(rn))
    return FireResult(status, step, evaluations, norms, dt)
