"""What a user would write instead of jgsmc, for the Monte-Carlo benchmark.

The same closed loop as ``jgsmc.rollout`` with GSMC (Eqs. 10-18, boundary-layer
smoothing, the paper's Section 4.1 true arm: m_i(t) = m_i (1 + a cos(w t + p)),
f_i = b cos(v t + r)), fixed-step RK4 with the control evaluated at every
stage, written three ways:

(a) ``solve_ivp_rollout``: scipy.integrate.solve_ivp per sample (what a
    MATLAB/SciPy user writes; adaptive steps, so its throughput is quoted in
    equivalent 1 ms steps);
(b) ``numpy_rk4``: RK4 vectorised over samples with NumPy arrays;
(c) ``numba_rk4``: a numba ``prange`` loop over samples, RK4 inside.

One vector field, ``field``, serves all three: it is written with scalar
arithmetic and NumPy ufuncs, so it runs on floats (solve_ivp), on arrays of
samples (NumPy) and compiled by numba. Only the arm's state and the
controller's auxiliary state are integrated (8 numbers); jgsmc also
integrates its metric integrals and statistics, which the peers skip.
numba and scipy are benchmark-only dependencies.
"""

from __future__ import annotations

import numpy as np

# Per-sample parameters: the true arm (constant part, after offsets and payload)
# and the uncertainty's time-varying terms, one row per sample.
TRUE = (
    "m1",
    "m2",
    "l1",
    "c1",
    "c2",
    "i1",
    "i2",
    "g",
    "ma1",
    "ma2",
    "mw1",
    "mw2",
    "mp1",
    "mp2",
    "fa1",
    "fa2",
    "fw1",
    "fw2",
    "fp1",
    "fp2",
    "bv1",
    "bv2",
    "bc1",
    "bc2",
    "cv",
)
# Shared by every sample: nominal model, reference, GSMC gains.
SHARED = (
    "nm1",
    "nm2",
    "nl1",
    "nc1",
    "nc2",
    "ni1",
    "ni2",
    "ng",
    "ra1",
    "ra2",
    "rw1",
    "rw2",
    "rp1",
    "rp2",
    "ro1",
    "ro2",
    "gam1",
    "gam2",
    "kap1",
    "kap2",
    "l1g",
    "l2g",
    "rho1",
    "rho2",
    "zeta",
)


def parameters(scenarios, gains) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(true (B, 25), shared (25,), x0 (B, 8)) from a batched jgsmc ``Scenario``
    and ``GSMCGains``, so the peers run exactly the study's arms."""
    import jax

    from jgsmc.scenario import static_true_params

    p = jax.vmap(static_true_params)(scenarios)
    u, nom, ref = scenarios.uncertainty, scenarios.nominal, scenarios.reference
    a = lambda x: np.asarray(x, np.float64)  # noqa: E731
    cols = [
        a(p.mass[:, 0]),
        a(p.mass[:, 1]),
        a(p.length[:, 0]),
        a(p.com[:, 0]),
        a(p.com[:, 1]),
        a(p.inertia[:, 0]),
        a(p.inertia[:, 1]),
        a(p.gravity),
    ]
    for f in (
        u.mod_amp,
        u.mod_freq,
        u.mod_phase,
        u.dist_amp,
        u.dist_freq,
        u.dist_phase,
        u.viscous,
        u.coulomb,
    ):
        cols += [a(f[:, 0]), a(f[:, 1])]
    cols.append(a(u.coulomb_vel))
    true = np.stack(cols, axis=1)
    first = lambda x: a(x)[0]  # noqa: E731 - shared leaves are the same for every sample
    shared = np.concatenate(
        [
            first(nom.mass),
            first(nom.length)[:1],
            first(nom.com),
            first(nom.inertia),
            first(nom.gravity)[None],
            first(ref.amplitude),
            first(ref.frequency),
            first(ref.phase),
            first(ref.offset),
            a(gains.gamma),
            a(gains.kappa),
            a(gains.l),
            a(gains.rho),
            a(gains.zeta)[None],
        ]
    )
    q0, dq0 = a(scenarios.q0), a(scenarios.dq0)
    x0 = np.concatenate([q0, dq0, q0, dq0], axis=1)  # the auxiliary arm starts on the real one
    return true, shared, x0


def field(t, x, p, s):
    """d/dt of x = (q1, q2, dq1, dq2, qa1, qa2, dqa1, dqa2); p: TRUE row(s), s: SHARED."""
    q1, q2, dq1, dq2, qa1, qa2, dqa1, dqa2 = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    # Reference Theta_d = offset + A sin(w t + phase).
    arg1, arg2 = s[10] * t + s[12], s[11] * t + s[13]
    qd1, qd2 = s[14] + s[8] * np.sin(arg1), s[15] + s[9] * np.sin(arg2)
    dqd1, dqd2 = s[8] * s[10] * np.cos(arg1), s[9] * s[11] * np.cos(arg2)
    ddqd1, ddqd2 = -s[8] * s[10] ** 2 * np.sin(arg1), -s[9] * s[11] ** 2 * np.sin(arg2)
    # Ideal controller on the nominal model (Eqs. 5-9 with Baumgarte kappa).
    e1, e2, de1, de2 = q1 - qd1, q2 - qd2, dq1 - dqd1, dq2 - dqd2
    b1 = ddqd1 - s[16] * de1 - s[18] * (de1 + s[16] * e1)
    b2 = ddqd2 - s[17] * de2 - s[19] * (de2 + s[17] * e2)
    cos2, sin2 = np.cos(q2), np.sin(q2)
    cos1, cos12 = np.cos(q1), np.cos(q1 + q2)
    n11, n12, n22 = _mass(s[0], s[1], s[2], s[3], s[4], s[5], s[6], cos2)
    nb1, nb2 = _bias(s[0], s[1], s[2], s[3], s[4], s[7], sin2, cos1, cos12, dq1, dq2)
    u1 = n11 * b1 + n12 * b2 + nb1
    u2 = n12 * b1 + n22 * b2 + nb2
    # Switching term on sigma = deps + l eps, boundary layer on ||sigma|| (Eq. 18).
    sg1 = (dq1 - dqa1) + s[20] * (q1 - qa1)
    sg2 = (dq2 - dqa2) + s[21] * (q2 - qa2)
    scale = np.maximum(np.sqrt(sg1 * sg1 + sg2 * sg2), s[24])
    tau1, tau2 = u1 - s[22] * sg1 / scale, u2 - s[23] * sg2 / scale
    # True arm at time t (masses modulated), disturbance and friction on the left of Eq. 1.
    m1 = p[0] * (1 + p[8] * np.cos(p[10] * t + p[12]))
    m2 = p[1] * (1 + p[9] * np.cos(p[11] * t + p[13]))
    d11, d12, d22 = _mass(m1, m2, p[2], p[3], p[4], p[5], p[6], cos2)
    tb1, tb2 = _bias(m1, m2, p[2], p[3], p[4], p[7], sin2, cos1, cos12, dq1, dq2)
    f1 = p[14] * np.cos(p[16] * t + p[18]) + p[20] * dq1 + p[22] * np.tanh(dq1 / p[24])
    f2 = p[15] * np.cos(p[17] * t + p[19]) + p[21] * dq2 + p[23] * np.tanh(dq2 / p[24])
    r1, r2 = tau1 - tb1 - f1, tau2 - tb2 - f2
    det = d11 * d22 - d12 * d12
    ddq1, ddq2 = (d22 * r1 - d12 * r2) / det, (d11 * r2 - d12 * r1) / det
    return dq1, dq2, ddq1, ddq2, dqa1, dqa2, b1, b2


def _mass(m1, m2, l1, c1, c2, i1, i2, cos2):
    """D(q) of Eq. 30 (entries 11, 12, 22)."""
    d22 = i2 + m2 * c2 * c2
    d12 = d22 + m2 * l1 * c2 * cos2
    d11 = i1 + i2 + m1 * c1 * c1 + m2 * (l1 * l1 + c2 * c2 + 2 * l1 * c2 * cos2)
    return d11, d12, d22


def _bias(m1, m2, l1, c1, c2, g, sin2, cos1, cos12, dq1, dq2):
    """V dq + G (Eqs. 31-32, G1 with l1: reading note 1)."""
    h = m2 * l1 * c2 * sin2
    g2 = m2 * c2 * g * cos12
    g1 = (m1 * c1 + m2 * l1) * g * cos1 + g2
    return -h * dq2 * dq1 - h * (dq1 + dq2) * dq2 + g1, h * dq1 * dq1 + g2


def _rk4(f, t, x, dt, p, s):
    k1 = f(t, x, p, s)
    k2 = f(t + 0.5 * dt, [a + 0.5 * dt * b for a, b in zip(x, k1, strict=True)], p, s)
    k3 = f(t + 0.5 * dt, [a + 0.5 * dt * b for a, b in zip(x, k2, strict=True)], p, s)
    k4 = f(t + dt, [a + dt * b for a, b in zip(x, k3, strict=True)], p, s)
    return [
        a + dt * (b1 + 2 * b2 + 2 * b3 + b4) / 6
        for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
    ]


# ---------------------------------------------------------------------------
# (b) NumPy, vectorised over samples


def numpy_rk4(true, shared, x0, dt: float, steps: int, save: bool = False):
    """Final state (B, 8), and with ``save`` q at every step start (steps, B, 2)."""
    p = [true[:, j] for j in range(true.shape[1])]
    x = [x0[:, j].copy() for j in range(8)]
    saved = []
    for k in range(steps):
        if save:
            saved.append(np.stack([x[0], x[1]], axis=-1))
        x = _rk4(field, k * dt, x, dt, p, shared)
    return np.stack(x, axis=-1), (np.stack(saved) if save else None)


def rk4_scan(f, x0, steps: int, dt: float):
    """The state after ``steps`` RK4 steps of dx/dt = f(t, x) from ``x0``, as one
    ``jax.lax.scan`` (``field`` traced by JAX: the per-scalar peer under XLA)."""
    import jax
    import jax.numpy as jnp

    def step(x, k):
        t = k * dt
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

    return jax.lax.scan(step, x0, jnp.arange(steps))[0]


# ---------------------------------------------------------------------------
# (c) numba, prange over samples


def numba_rk4_kernel():
    """Compile the numba kernel (first call compiles; the benchmark times it apart)."""
    import types

    import numba

    # The same source as the NumPy peer: field's helpers swapped for their njit versions.
    jit = numba.njit(inline="always")
    scope = {**field.__globals__, "_mass": jit(_mass), "_bias": jit(_bias)}
    nfield = jit(types.FunctionType(field.__code__, scope, "field"))

    @jit
    def axpy(x, a, k):
        # The state as a tuple of 8 floats: no heap allocation inside the loop.
        return (
            x[0] + a * k[0],
            x[1] + a * k[1],
            x[2] + a * k[2],
            x[3] + a * k[3],
            x[4] + a * k[4],
            x[5] + a * k[5],
            x[6] + a * k[6],
            x[7] + a * k[7],
        )

    @jit
    def step(t, x, dt, p, s):
        k1 = nfield(t, x, p, s)
        k2 = nfield(t + 0.5 * dt, axpy(x, 0.5 * dt, k1), p, s)
        k3 = nfield(t + 0.5 * dt, axpy(x, 0.5 * dt, k2), p, s)
        k4 = nfield(t + dt, axpy(x, dt, k3), p, s)
        inc = axpy(axpy(axpy(k1, 2.0, k2), 2.0, k3), 1.0, k4)
        return axpy(x, dt / 6, inc)

    @numba.njit(parallel=True)
    def run(true, shared, x0, dt, steps, save_q):
        out = np.empty_like(x0)
        for i in numba.prange(true.shape[0]):
            p, r = true[i], x0[i]
            x = (r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7])
            for k in range(steps):
                if save_q.shape[0] > 0:
                    save_q[k, i, 0], save_q[k, i, 1] = x[0], x[1]
                x = step(k * dt, x, dt, p, shared)
            for j in range(8):
                out[i, j] = x[j]
        return out

    return run


def numba_rk4(kernel, true, shared, x0, dt: float, steps: int, save: bool = False):
    """Final state (B, 8), and with ``save`` q at every step start (steps, B, 2)."""
    save_q = np.empty((steps if save else 0, true.shape[0], 2))
    final = kernel(true, shared, x0, dt, steps, save_q)
    return final, (save_q if save else None)


# ---------------------------------------------------------------------------
# (a) scipy solve_ivp, one sample at a time


def solve_ivp_rollout(
    true_row, shared, x0_row, t_end: float, t_eval=None, rtol=1e-6, atol=1e-9, method="RK45"
):
    """One sample's state at ``t_eval`` (8, len(t_eval)) by adaptive ``solve_ivp``."""
    from scipy.integrate import solve_ivp

    def fun(t, y):
        return field(t, y, true_row, shared)

    sol = solve_ivp(fun, (0.0, t_end), x0_row, method=method, t_eval=t_eval, rtol=rtol, atol=atol)
    return sol.y, sol.nfev
