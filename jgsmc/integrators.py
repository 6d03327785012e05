"""Fixed-step explicit integrators over pytree states (the solver, apart from the problem).

A vector field is ``f(t, x) -> (dx, aux)``: ``dx`` has the structure of ``x``;
``aux`` is whatever the caller wants logged at the step's start.
"""

from __future__ import annotations

import jax


def _axpy(a, x, y):
    # y + a x, leaf by leaf.
    return jax.tree.map(lambda xi, yi: yi + a * xi, x, y)


def rk4_step(f, t, x, dt):
    """Classical 4th-order Runge-Kutta; returns (x(t + dt), aux at (t, x))."""
    k1, aux = f(t, x)
    k2, _ = f(t + 0.5 * dt, _axpy(0.5 * dt, k1, x))
    k3, _ = f(t + 0.5 * dt, _axpy(0.5 * dt, k2, x))
    k4, _ = f(t + dt, _axpy(dt, k3, x))
    incr = jax.tree.map(lambda a, b, c, d: (a + 2 * b + 2 * c + d) / 6, k1, k2, k3, k4)
    return _axpy(dt, incr, x), aux


def euler_step(f, t, x, dt):
    """Forward Euler; 1st order, for the convergence-order test's contrast."""
    k1, aux = f(t, x)
    return _axpy(dt, k1, x), aux


STEPPERS = {"rk4": rk4_step, "euler": euler_step}

# Where each method's stability region meets the negative real axis: |R(-x)| = 1
# for R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 (RK4) and 1 + z (Euler). A linear mode
# of rate a (dx/dt = -a x) is integrated stably only for a dt below this.
REAL_AXIS_LIMIT = {"rk4": 2.785293563405282, "euler": 2.0}
