"""The comparison controllers on the physical plant, and the documented failure of the
published pump law on it (paper-audit notes §0 finding 2)."""

import dataclasses

import jax
import numpy as np
import pytest

import jaxcool as jc

from .helpers import run


def test_pid_tracks_on_hydraulic_plant_and_holds_pump():
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=200.0, settle=100.0)
    tr = run("hydraulic", scen, controller="pid", gains=jc.controllers.PIDGains(), noise=True)
    m = jc.metrics(tr)
    assert bool(jc.status(tr)["finite"])
    assert float(m["eta_ess_K"]) < 1.0
    wp = np.asarray(tr.state.omega_p)[len(tr.t) // 2:]
    assert np.all(np.abs(wp - 62.8) < 1.0)


def test_pwm_switches_fan_valve_at_1hz():
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=10.0)
    tr = run("hydraulic", scen, controller="pwm", gains=jc.get_controller("pwm").default_gains(),
             save_every=1)
    X = np.asarray(tr.command.X_f)
    assert set(np.unique(X)) <= {0.0, 1.0}
    # at most one rising edge per 1 s period
    rises = np.flatnonzero(np.diff(X) > 0.5)
    assert len(rises) <= 10
    duty = np.asarray(tr.info["duty"])
    per_period = X.reshape(10, 200).mean(axis=1)
    np.testing.assert_allclose(per_period, duty.reshape(10, 200)[:, 0], atol=1.0 / 200 + 1e-12)


@pytest.mark.parametrize("omega_p0,direction", [(40.0, "runaway"), (30.0, "stall")])
def test_published_pump_law_is_unstable_on_the_physical_pump(omega_p0, direction):
    """On the hydraulic plant the spool opening speeds the pump up, while the published u_p
    (eq. 19, designed on eq. 14 where it slows it down) opens the valve when the pump is too
    fast: positive feedback. Depending on the start the pump stalls (valve shut, P_L decays) or
    runs away at full opening past its 150 rad/s limit (paper-audit notes §0 finding 2)."""
    s = jc.get_scenario("paper-test2")
    scen = dataclasses.replace(s, duration=20.0,
                               init=dataclasses.replace(s.init, omega_p=omega_p0))
    ctrl = jc.get_controller("backstepping-paper")
    tr = run("hydraulic", scen, controller="backstepping-paper", gains=ctrl.default_gains())
    wp = np.asarray(tr.state.omega_p)
    Xp = np.asarray(tr.command.X_p)[-50:]
    if direction == "runaway":
        assert wp[-1] > 200.0 and np.all(Xp == 1.0)
    else:
        assert wp[-1] < 5.0 and np.all(Xp == 0.0)


def test_pid_gradient_is_finite():
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=2.0, settle=0.0)
    plant, ctrl = jc.get_plant("hydraulic"), jc.get_controller("pid")

    def cost(K_P):
        g = dataclasses.replace(ctrl.default_gains(), K_P=K_P)
        tr = jc.simulate(plant, ctrl, jc.bench(), g, scen, jax.random.PRNGKey(0),
                         jc.SimConfig(save_every=50))
        return jc.metrics(tr)["rms_error_K"]

    g = jax.grad(cost)(0.26)
    assert np.isfinite(float(g))
