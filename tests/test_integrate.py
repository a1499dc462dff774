"""The integrator: RK4's convergence order on a linear system with a known solution."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxcool import rk4_steps

A = jnp.array([[-0.3, 2.0], [-2.0, -0.3]])  # damped rotation: exp(At) known in closed form


def exact(t):
    c, s = np.cos(2.0 * t), np.sin(2.0 * t)
    return np.exp(-0.3 * t) * np.array([[c, s], [-s, c]]) @ np.array([1.0, 0.5])


def solve(n):
    f = lambda t, y: {"y": A @ y["y"]}  # noqa: E731  pytree state on purpose
    y = rk4_steps(f, jnp.asarray(0.0), {"y": jnp.array([1.0, 0.5])}, jnp.asarray(4.0 / n), n)
    return np.asarray(y["y"])


def test_rk4_order_is_four():
    ns = [20, 40, 80, 160]
    errs = [np.linalg.norm(solve(n) - exact(4.0)) for n in ns]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(orders - 4.0) < 0.2), orders


def test_time_dependent_rhs_order():
    # y' = cos(t) y: y = exp(sin t). Checks that stage times t + dt/2, t + dt are right.
    def err(n):
        f = lambda t, y: jnp.cos(t) * y  # noqa: E731
        y = rk4_steps(f, jnp.asarray(0.0), jnp.asarray(1.0), jnp.asarray(3.0 / n), n)
        return abs(float(y) - np.exp(np.sin(3.0)))

    order = np.log2(err(30) / err(60))
    assert abs(order - 4.0) < 0.2, order


def test_increment_form_keeps_float32_precision():
    # Many tiny steps on a large offset: rounding once per call, not once per step.
    f = lambda t, y: jnp.asarray(1e-3, jnp.float32) * jnp.ones_like(y)  # noqa: E731
    y = rk4_steps(f, jnp.asarray(0.0, jnp.float32), jnp.asarray(300.0, jnp.float32),
                  jnp.asarray(1e-4, jnp.float32), 10000)
    assert abs(float(y) - (300.0 + 1e-3)) < 2e-5
    assert jax.numpy.asarray(y).dtype == jnp.float32
