"""The comparison controllers on the physical plant, and the documented failure of the
published pump law on it (docs/model.md §5.3)."""

import dataclasses

import jax
import jax.numpy as jnp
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
    duty = np.asarray(tr.info.signals["duty"])
    per_period = X.reshape(10, 200).mean(axis=1)
    np.testing.assert_allclose(per_period, duty.reshape(10, 200)[:, 0], atol=1.0 / 200 + 1e-12)


@pytest.mark.parametrize("omega_p0,direction", [(40.0, "runaway"), (30.0, "stall")])
def test_published_pump_law_is_unstable_on_the_physical_pump(omega_p0, direction):
    """On the hydraulic plant the spool opening speeds the pump up, while the published u_p
    (eq. 19, designed on eq. 14 where it slows it down) opens the valve when the pump is too
    fast: positive feedback. Depending on the start the pump stalls (valve shut, P_L decays) or
    runs away at full opening to its hardware limit, far above the ~42 rad/s it should hold
    (docs/model.md §5.3): the supply's top speed under the fan-law load (111.8 rad/s), below
    its 150 rad/s rating, which the flow regulator keeps it under."""
    s = jc.get_scenario("paper-test2")
    scen = dataclasses.replace(s, duration=20.0,
                               init=dataclasses.replace(s.init, omega_p=omega_p0))
    ctrl = jc.get_controller("backstepping-paper")
    tr = run("hydraulic", scen, controller="backstepping-paper", gains=ctrl.default_gains())
    wp = np.asarray(tr.state.omega_p)
    Xp = np.asarray(tr.command.X_p)[-50:]
    if direction == "runaway":
        p = jc.bench()
        top = float(jc._motor.supply_top_speed(p.pump))
        assert wp[-1] > 0.97 * min(top, p.omega_p_max) and np.all(Xp == 1.0)
        assert np.max(wp) <= p.omega_p_max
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


@pytest.mark.parametrize("plant", [
    "hydraulic",
    # 114 s in a loaded suite run: 150 s of the valves plant at RK4-40; its closed loop stays in
    # the default run in test_solvers.py and test_simulator.py (short horizons)
    pytest.param("hydraulic+valves", marks=pytest.mark.slow),
])  # fmt: skip
def test_corrected_backstepping_holds_speeds_and_temperature(plant):
    """The default controller on both physical plants (on hydraulic+valves the valve dynamics
    are outside its design model): finite, speeds on their targets, temperature near T_ed."""
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=150.0, settle=75.0)
    p = dataclasses.replace(jc.bench(), omega_po=40.0)
    ctrl = jc.get_controller("backstepping")
    tr = run(plant, scen, params=p, controller="backstepping", gains=ctrl.default_gains(),
             noise=True, save_every=20)
    assert bool(jc.status(tr)["finite"])
    m = jc.metrics(tr)
    assert float(m["eta_ess_K"]) < 1.6
    assert 100.0 < float(m["p_sys_W"]) < 250.0
    half = len(tr.t) // 2
    wp, wpd = np.asarray(tr.state.omega_p)[half:], np.asarray(tr.info.signals["omega_pd"])[half:]
    assert np.mean(np.abs(wp - wpd)) < 1.0


@pytest.mark.slow  # ~85 s; test_tuning.py's reverse-gradient check of the same law (K_e among
# six gains, against central differences) stays in the default run
def test_corrected_backstepping_gradient_matches_finite_differences():
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=3.0, settle=0.0)
    plant, ctrl = jc.get_plant("hydraulic"), jc.get_controller("backstepping")
    p = dataclasses.replace(jc.bench(), omega_po=40.0)

    def cost(K_e):
        g = dataclasses.replace(ctrl.default_gains(), K_e=K_e)
        tr = jc.simulate(plant, ctrl, p, g, scen, jax.random.PRNGKey(0),
                         jc.SimConfig(noise=False, save_every=50))
        return jc.metrics(tr)["p_sys_W"]

    g = float(jax.grad(cost)(6000.0))
    h = 1.0
    fd = (float(cost(6000.0 + h)) - float(cost(6000.0 - h))) / (2 * h)
    assert np.isfinite(g) and abs(g - fd) <= 1e-4 * abs(fd) + 1e-10


def test_check_valve_lets_a_closed_fan_coast():
    """Closing the fan valve at speed: the make-up check valve holds P_L near -D_m w / G_cv
    instead of locking the motor hydraulically (tens of MPa)."""
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=1.0)
    tr = run("hydraulic", scen, gains=jc.controllers.ConstantGains(X_p=0.113, X_f=0.0),
             save_every=1)
    f = jc.bench().fan
    P = np.asarray(tr.state.P_Lf)
    assert P.min() > -1.2 * f.D_m * 150.0 / f.G_cv
    w = np.asarray(tr.state.omega_f)
    assert 0.0 < w[-1] < w[0]  # decelerating, not stopped dead within a second


def test_the_configured_sample_period_reaches_every_controller():
    """SimConfig.control_dt is the one source of the sample period: simulate hands it to the
    controller at every call, and the PID's integrators and the PWM latch use it."""

    @dataclasses.dataclass(frozen=True)
    class Probe(jc.controllers.ConstantCommand):
        def __call__(self, t, meas, ref, state, params, gains, dt):
            cmd, state, _ = super().__call__(t, meas, ref, state, params, gains, dt)
            return cmd, state, jc.ControllerInfo.quiet(meas.T_e, dt=meas.T_e * 0 + dt)

    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=0.2, settle=0.0)
    for Ts in (5e-3, 1e-2):
        tr = jc.simulate(jc.get_plant("hydraulic"), Probe(), jc.bench(), Probe().default_gains(),
                         scen, jax.random.PRNGKey(0),
                         jc.SimConfig(control_dt=Ts, noise=False, save_every=1))  # fmt: skip
        np.testing.assert_array_equal(np.asarray(tr.info.signals["dt"]), Ts)
        np.testing.assert_allclose(np.diff(np.asarray(tr.t)), Ts, rtol=1e-12)
    # the PID integrates e dt with the period it is given
    pid = jc.get_controller("pid")
    meas = jc.Measurement(T_e=323.0, T_r=318.0, T_inf=300.0, omega_p=62.8, omega_f=150.0,
                          P_Lp=7e5, P_Lf=4.5e5)
    ref = jc.Reference(T_ed=322.0)
    s0 = pid.init_state(jc.bench(), pid.default_gains(), jnp.float64)
    for Ts in (5e-3, 2e-2):
        _, s1, _ = pid(0.0, meas, ref, s0, jc.bench(), pid.default_gains(), Ts)
        np.testing.assert_allclose(float(s1.integral), 1.0 * Ts, rtol=1e-12)
