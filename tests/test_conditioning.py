"""Signal conditioning in the controllers (jaxcool/controllers/_conditioning.py): the
temperature filter, the soft rate limit of the speed targets and the thermal integral."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import jaxcool as jc
from jaxcool.controllers._conditioning import (
    FilteredTemperatures,
    filter_temperatures,
    soft_rate_limit,
)

DT = 5e-3


def _meas(T_e):
    return jc.Measurement(T_e=jnp.asarray(T_e), T_r=jnp.asarray(318.0), T_inf=jnp.asarray(300.0),
                          omega_p=jnp.asarray(40.0), omega_f=jnp.asarray(150.0),
                          P_Lp=jnp.asarray(7e5), P_Lf=jnp.asarray(4.5e5))  # fmt: skip


def test_filter_step_response_and_off_setting():
    s = FilteredTemperatures.zeros(jnp.float64)
    out, s = filter_temperatures(_meas(320.0), s, 1.0, DT)  # starts at the first measurement
    assert float(out.T_e) == 320.0
    a = DT / (1.0 + DT)
    for n in range(1, 401):
        out, s = filter_temperatures(_meas(321.0), s, 1.0, DT)
        np.testing.assert_allclose(float(out.T_e), 321.0 - (1.0 - a) ** n, rtol=0, atol=1e-12)
    # ~ exp(-t / tau) after t = 2 s: the backward-Euler filter's time constant is tau
    assert abs((321.0 - float(out.T_e)) - np.exp(-2.0)) < 0.01
    # tau = 0 returns the measurement bit for bit, however the state got there
    raw = _meas(321.123456789)
    off, _ = filter_temperatures(raw, s, 0.0, DT)
    assert all(float(getattr(off, f)) == float(getattr(raw, f))
               for f in ("T_e", "T_r", "T_inf", "omega_p"))  # fmt: skip


def test_soft_rate_limit_bounds_the_step_and_passes_slow_targets():
    rate = 20.0
    for jump in (1e3, -1e3, 5.0, -0.5):
        out = float(soft_rate_limit(100.0 + jump, 100.0, 1.0, rate, DT))
        assert abs(out - 100.0) <= rate * DT + 1e-12
    slow = float(soft_rate_limit(100.0 + 1e-3, 100.0, 1.0, rate, DT))
    # slope 1 at small steps: the deviation is the cubic term, step * (step / (r dt))^2 / 3
    np.testing.assert_allclose(slow, 100.0 + 1e-3, rtol=0, atol=1e-3 * (1e-3 / (rate * DT)) ** 2 / 3 * 1.01)
    assert float(soft_rate_limit(180.0, 100.0, 1.0, 0.0, DT)) == 180.0  # off
    assert float(soft_rate_limit(180.0, 0.0, 0.0, rate, DT)) == 180.0  # first sample
    g = jax.grad(lambda r: soft_rate_limit(180.0, 100.0, 1.0, r, DT))
    assert np.isfinite(float(g(20.0))) and np.isfinite(float(g(0.0)))


def test_thermal_integral_removes_the_steady_offset():
    """The proportional thermal layer leaves eta_e ~ -0.09 K at 12 kW with the default gains
    (docs/parameters.md §3.6); integral action drives it to zero."""
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=300.0, settle=250.0,
                               T_ed=jc.Profile(np.array([0.0, 1.0]), np.array([322.0, 322.0])))
    plant, ctrl = jc.get_plant("hydraulic"), jc.get_controller("backstepping")
    p = dataclasses.replace(jc.bench(), omega_po=40.0)
    cfg = jc.SimConfig(noise=False, save_every=200)

    # both integral gains as one vmapped batch: one run of a batch of two costs about one run
    g = dataclasses.replace(ctrl.default_gains(), K_Ie=jnp.array([0.0, 600.0]))
    axes = dataclasses.replace(jax.tree_util.tree_map(lambda _: None, g), K_Ie=0)
    tr = jax.vmap(lambda gi: jc.simulate(plant, ctrl, p, gi, scen, jax.random.PRNGKey(0), cfg),
                  in_axes=(axes,))(g)  # fmt: skip
    assert np.all(np.asarray(tr.sound))
    without, with_ = np.asarray(tr.T_ed[:, -1] - tr.T_e[:, -1])
    assert abs(without) > 0.05
    assert abs(with_) < 0.1 * abs(without)


def test_conditioned_backstepping_and_pid_stay_bit_identical_when_off():
    """tau_T = rate = K_Ie = 0 (the defaults) is the unconditioned law, bit for bit."""
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=2.0, settle=1.0)
    plant = jc.get_plant("hydraulic")
    p = dataclasses.replace(jc.bench(), omega_po=40.0)
    for name in ("backstepping", "pid"):
        ctrl = jc.get_controller(name)
        g = ctrl.default_gains()
        assert g.tau_T == 0.0
        a = jc.simulate(plant, ctrl, p, g, scen, jax.random.PRNGKey(1), jc.SimConfig())
        # the same law with a filter whose constant is 0 but traced as a new array value
        g0 = dataclasses.replace(g, tau_T=jnp.asarray(0.0))
        b = jc.simulate(plant, ctrl, p, g0, scen, jax.random.PRNGKey(1), jc.SimConfig())
        np.testing.assert_array_equal(np.asarray(a.T_e), np.asarray(b.T_e))
        f = dataclasses.replace(g, tau_T=2.0)
        c = jc.simulate(plant, ctrl, p, f, scen, jax.random.PRNGKey(1), jc.SimConfig())
        assert not np.array_equal(np.asarray(a.command.X_f), np.asarray(c.command.X_f))


def test_filter_quiets_the_fan_valve_under_noise():
    """With the paper's sensor noise, a 1 s filter cuts the fan valve's travel several-fold."""
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=20.0, settle=10.0)
    plant, ctrl = jc.get_plant("hydraulic"), jc.get_controller("backstepping")
    p = dataclasses.replace(jc.bench(), omega_po=40.0)

    def travel(tau):
        g = dataclasses.replace(ctrl.default_gains(), tau_T=tau)
        tr = jc.simulate(plant, ctrl, p, g, scen, jax.random.PRNGKey(0),
                         jc.SimConfig(save_every=1))  # fmt: skip
        return float(jnp.sum(jnp.abs(jnp.diff(tr.command.X_f))))

    assert travel(1.0) < 0.3 * travel(0.0)
