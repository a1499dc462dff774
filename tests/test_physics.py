"""The physical plant's limits and sensors: the bounded radiator, the hardware speed limits,
the sensor lag, the supply-side energy balance, the power metrics and the paper's options."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcool as jc
from jaxcool._integrate import rk4_steps
from jaxcool._signals import Command, Disturbance
from jaxcool.cli import main
from jaxcool.controllers import ConstantGains
from jaxcool.plants._base import _air_side
from jaxcool.plants._sensors import SensorState
from jaxcool.setup import resolve

from .helpers import run

TOW = "tuning/scenarios/hot-day-tow.toml"


def _T_inf(tr):
    return np.asarray(tr.dist.T_inf)


def test_ntu_radiator_stays_between_ambient_and_engine_with_the_pump_stopped():
    """The valve of the pump shut and the fan's fully open (the case where eq. 2 drives T_r to
    -632 K): the bounded radiator keeps T_inf <= T_r <= T_e at every saved sample."""
    tr = run("hydraulic", jc.get_scenario("paper-test2"), duration=300.0,
             gains=ConstantGains(X_p=0.0, X_f=1.0), save_every=20)  # fmt: skip
    assert int(tr.outcome) == 0
    T_e, T_r, T_inf = np.asarray(tr.T_e), np.asarray(tr.T_r), _T_inf(tr)
    assert float(tr.state.omega_p[-1]) < 1.0  # the pump has stopped
    assert np.all(T_r >= T_inf - 1e-9) and np.all(T_r <= T_e + 1e-9)
    assert float(T_r[-1] - T_inf[-1]) < 1.0  # the stagnant radiator cooled to ambient


def test_eq2_radiator_remains_selectable_and_cools_below_ambient():
    """``hydraulic/eq2`` is the paper's eq. (2): with the pump stopped it drives T_r below T_inf."""
    tr = run("hydraulic/eq2", jc.get_scenario("paper-test2"), duration=60.0,
             gains=ConstantGains(X_p=0.0, X_f=1.0), save_every=20)  # fmt: skip
    assert float(np.min(np.asarray(tr.T_r) - _T_inf(tr))) < -5.0


def test_ntu_radiator_pump_flow_matters_in_steady_state():
    """With eq. (2) the heat rejected at a given T_e does not depend on the pump; with the
    bounded radiator the coolant and air conductances are in series, so a faster pump rejects
    more. Calibrated at the bench point: the same heat as eq. (2) at 42 and 154 rad/s."""
    p = jc.bench()
    _, G_a = _air_side(p, 154.0, 0.0)

    def G_tot(omega_p):  # steady Q / (T_e - T_inf) [W/K]
        return 1.0 / (1.0 / (p.M1 * omega_p) + 1.0 / float(G_a))

    assert G_tot(80.0) > 1.03 * G_tot(42.0)
    assert abs(G_tot(42.0) / (p.M2 * 154.0) - 1.0) < 2e-3


@pytest.mark.parametrize("controller,gains", [
    ("backstepping", None), ("pid", None), ("pwm", None),
    ("constant", {"X_p": 1.0, "X_f": 1.0}),
])  # fmt: skip
def test_every_controller_meets_the_hardware_speed_limits(controller, gains):
    """On the hot-day tow (beyond the system's capacity) no controller drives a motor past its
    rating: the flow regulators cap every opening (before: the PID ran the fan at 310 rad/s).
    30 s is enough: every controller's fan passes 0.95 of its rating inside the window (the
    last assertion), so the spin-up, where a missing cap would let it overshoot, is checked."""
    st = resolve(controller=controller, scenario=TOW, duration=30.0, gains=gains,
                 sim={"noise": True, "save_every": 1})  # fmt: skip
    tr = jc.simulate(*st.loop, jax.random.PRNGKey(0), st.sim)
    assert int(tr.outcome) == 0
    p = st.params
    assert float(jnp.max(tr.state.omega_p)) <= p.omega_p_max * (1 + 1e-3)
    assert float(jnp.max(tr.state.omega_f)) <= p.omega_f_max * (1 + 1e-3)
    assert float(jnp.max(tr.state.omega_f)) > 0.95 * p.omega_f_max  # the fan did saturate


def test_sensor_lag_matches_its_analytic_step_response():
    """A sensor element 1 K off a held coolant temperature relaxes as exp(-t / tau_T) under the
    zero-order hold (temperatures held by huge capacities), to 1e-9 K, sample by sample."""
    tau = 2.5
    p = jc.with_overrides(jc.bench(), {"C_e": 1e15, "C_r": 1e15, "sensor.tau_T": tau})
    plant = jc.get_plant("hydraulic")
    s0 = plant.init_state(p, jc.InitialState(T_e=322.0, T_r=319.0, omega_p=42.0,
                                             omega_f=154.0), jnp.float64)  # fmt: skip
    s0 = dataclasses.replace(s0, sensor=SensorState(T_e=s0.dT_e - 1.0, T_r=s0.dT_r + 0.5))
    d = Disturbance(Q_in=12e3, Q_o=0.0, T_inf=300.0)
    u = Command(X_p=0.113, X_f=0.49)

    def f(t, y):
        return plant.vector_field(t, y[0], u, p, d)

    Ts = 5e-3
    step = jax.jit(lambda t, y: rk4_steps(f, t, y, jnp.asarray(Ts / 40), 40))
    y = (s0, jc.Flows.zeros(jnp.zeros(())))
    for k in range(1, 401):
        y = step(jnp.asarray((k - 1) * Ts), y)
        if k % 100 == 0:
            meas = plant.measure(y[0], p, d)
            decay = math.exp(-k * Ts / tau)
            assert abs(float(meas.T_e) - (322.0 - 1.0 * decay)) < 1e-9
            assert abs(float(meas.T_r) - (319.0 + 0.5 * decay)) < 1e-9


def test_measurement_is_the_lagged_sensor_plus_bias_and_ideal_with_tau_zero():
    # an identity at every sample: 5 s (1000 samples, the lag's state well away from T_e's
    # start) tests it as a longer run would
    sc = jc.shorten(jc.get_scenario("paper-test2"), 5.0)
    lag = run("hydraulic", sc, params=jc.with_overrides(jc.bench(), {"sensor.bias_Te": 0.7}),
              save_every=1)  # fmt: skip
    np.testing.assert_allclose(np.asarray(lag.meas.T_e),
                               np.asarray(lag.state.sensor.T_e) + lag.T_ref + 0.7, atol=1e-12)
    ideal = run("hydraulic", sc, params=jc.with_overrides(jc.bench(), {"sensor.tau_T": 0.0}),
                save_every=1)  # fmt: skip
    np.testing.assert_allclose(np.asarray(ideal.meas.T_e), np.asarray(ideal.T_e), atol=1e-12)


def test_sensor_parameters_go_through_the_field_table(capsys, tmp_path):
    assert float(jc.with_overrides(jc.bench(), {"sensor.tau_T": 5}).sensor.tau_T) == 5.0
    with pytest.raises(ValueError, match="sensor.tau_T"):
        jc.with_overrides(jc.bench(), {"sensor.tau_T": 1e-3})
    assert main(["simulate", "--set", "sensor.tau_T=5", "--duration", "1", "--no-progress",
                 "--out", str(tmp_path / "o")]) == 0  # fmt: skip


def test_pressure_noise_only_on_the_pressure_channels():
    m = jc.Measurement(T_e=1.0, T_r=1.0, T_inf=1.0, omega_p=1.0, omega_f=1.0, P_Lp=1.0, P_Lf=1.0)
    key = jax.random.PRNGKey(3)
    quiet = jc.add_noise(m, key, 5, 0.1)
    loud = jc.add_noise(m, key, 5, 0.1, 1e4)
    assert float(quiet.P_Lp) == 1.0 and abs(float(loud.P_Lp) - 1.0) > 1.0
    assert float(quiet.T_e) == float(loud.T_e)  # the other channels' draws are unchanged


def test_supply_energy_balance_closes_with_valve_and_check_valve_losses():
    """Over a transient (valves snapped open then shut, so the flow regulators and the make-up
    valve act), the supply's power equals the throttling loss in the valves and regulators,
    the rate of the drives' stored energy and their friction, load and leakage, minus the
    make-up valve's inflow at P_L < 0, all computed independently of the plant's flows: at
    every state to 1e-9 (the identity), and integrated over the run as far as RK4's
    quadrature allows, with the closure error falling at 4th order in the sub-step."""
    p, plant = jc.bench(), jc.get_plant("hydraulic")
    d = Disturbance(Q_in=12e3, Q_o=0.0, T_inf=300.0)
    s = plant.init_state(p, jc.InitialState(T_e=322.0, T_r=319.0, omega_p=42.0,
                                            omega_f=154.0), jnp.float64)  # fmt: skip
    motors = ((p.pump, p.omega_p_max), (p.fan, p.omega_f_max))

    def losses(state, u):
        """Throttling + dissipation [W] per motor, from the state (not from the plant)."""
        out = []
        for (m, wmax), w, P, X in zip(motors, (state.omega_p, state.omega_f),
                                      (state.P_Lp, state.P_Lf), (u.X_p, u.X_f), strict=True):
            Q_S = jnp.minimum(jc.valve_flow(X * m.x_m, P, m), jc.regulator_flow(P, wmax, m))
            Q_cv = m.G_cv * jnp.maximum(-P, 0.0)
            T_L = m.T_L0 + m.T_L2 * w * w
            out.append((m.P_S - P) * Q_S + m.B_m * w * w + T_L * w + m.C_im * P * P - P * Q_cv)
        return out

    def stored(state):
        return [0.5 * m.J * w * w + m.V_t / (4 * m.beta) * P * P
                for (m, _), w, P in zip(motors, (state.omega_p, state.omega_f),
                                        (state.P_Lp, state.P_Lf), strict=True)]  # fmt: skip

    def closure(n, check_rates):
        @jax.jit
        def step(t, y, u):
            def f(t, y):
                ds, fl = plant.vector_field(t, y[0], u, p, d)
                return ds, fl, jnp.stack(losses(y[0], u))

            return rk4_steps(f, t, y, jnp.asarray(5e-3 / n), n)

        @jax.jit
        def rates(state, u):
            """(supply power, losses + d(stored)/dt) per motor at one state [W]."""
            ds, fl = plant.vector_field(0.0, state, u, p, d)
            dS = jax.jvp(lambda x: jnp.stack(stored(x)), (state,), (ds,))[1]
            return jnp.stack([fl.sup_p, fl.sup_f]), jnp.stack(losses(state, u)) + dS

        y = (s, jc.Flows.zeros(jnp.zeros(())), jnp.zeros(2))
        lowest, worst = 0.0, 0.0
        for k in range(600):
            u = Command(X_p=jnp.asarray(1.0 if k < 300 else 0.05),
                        X_f=jnp.asarray(1.0 if k < 300 else 0.0))  # fmt: skip
            if check_rates:
                lhs, rhs = rates(y[0], u)
                worst = max(worst, float(jnp.max(jnp.abs(lhs - rhs) / jnp.maximum(jnp.abs(lhs), 1.0))))
            y = step(jnp.asarray(k * 5e-3), y, u)
            lowest = min(lowest, float(y[0].P_Lf))
        s1, q, lost = y
        sup = np.array([float(q.sup_p), float(q.sup_f)])
        rhs = np.array(lost) + np.array(stored(s1)) - np.array(stored(s))
        return lowest, worst, np.abs(sup - rhs) / np.abs(sup)

    lowest, worst, err40 = closure(40, check_rates=True)
    assert lowest < -1e5  # the make-up valve carried the fan's braking
    assert worst <= 1e-9, worst  # the power identity at every sampled state (W; 1 W floor)
    _, _, err80 = closure(80, check_rates=False)
    _, _, err160 = closure(160, check_rates=False)
    assert np.all(err160 <= 1e-8), err160  # measured 1.1e-10 (pump), 3.5e-9 (fan)
    assert np.all(err80 / err160 >= 8.0), (err40, err80, err160)  # 4th order: ~16x per halving

def test_power_metrics_bound_each_other_and_are_differentiable():
    """p_supply >= p_motoring >= p_sys on the bench, and the reverse-mode derivative of each new
    metric w.r.t. a valve opening matches central differences (one jacrev for both: one reverse
    compile instead of one per metric)."""
    sc = jc.shorten(jc.get_scenario("paper-test2"), 2.0)
    plant, ctrl = jc.get_plant("hydraulic"), jc.get_controller("constant")
    cfg = jc.SimConfig(noise=False, save_every=100)
    names = ("p_sys_W", "p_motoring_W", "p_supply_W")

    def powers(X_f):
        tr = jc.simulate(plant, ctrl, jc.bench(), ConstantGains(X_p=0.113, X_f=X_f), sc,
                         jax.random.PRNGKey(0), cfg)  # fmt: skip
        m = jc.metrics(tr)
        return jnp.stack([m[k] for k in names])

    f = jax.jit(powers)
    m = dict(zip(names, np.asarray(f(0.3)).tolist(), strict=True))
    assert m["p_supply_W"] > 5 * m["p_motoring_W"] and m["p_motoring_W"] >= m["p_sys_W"] - 1e-9
    g = np.asarray(jax.jit(jax.jacrev(powers))(jnp.asarray(0.3)))
    h = 1e-5
    fd = (np.asarray(f(0.3 + h)) - np.asarray(f(0.3 - h))) / (2 * h)
    for i, name in enumerate(names):
        if name == "p_sys_W":
            continue
        assert math.isfinite(g[i]) and abs(g[i] - fd[i]) <= 1e-4 * abs(fd[i]) + 1e-6, (name, g, fd)


def test_paper_plant_refuses_the_corrected_backstepping_up_front(capsys):
    with pytest.raises(ValueError, match="load pressure P_L"):
        resolve("paper", "backstepping")
    assert main(["simulate", "--scenario", "paper-fig3", "--plant", "paper"]) == 2
    assert "backstepping-paper" in capsys.readouterr().err


def test_bench_loads_are_quadratic_and_constant_recovers_the_printed_torques():
    p = jc.bench()
    assert p.fan.T_L0 == 0.0 and abs(p.fan.T_L2 * 155.0**2 - 0.60) < 1e-12
    c = jc.constant_loads(p)
    assert (c.pump.T_L0, c.fan.T_L0, c.fan.T_L2) == pytest.approx((0.30, 0.60, 0.0))
    assert jc.quadratic_loads(c).fan.T_L2 == pytest.approx(p.fan.T_L2)


def test_paper_plant_gets_the_papers_model_in_every_piece_unless_overridden():
    """resolve gives the `paper` plant constant loads and ideal sensors (docs/model.md §11);
    an explicit override still wins, and the physical plants keep the physical defaults."""
    paper = resolve(plant="paper", controller="backstepping-paper").params
    assert paper.sensor.tau_T == 0.0 and paper.sensor.sigma_P == 0.0
    assert paper.pump.T_L2 == 0.0 and paper.fan.T_L2 == 0.0 and paper.fan.T_L0 > 0.0
    lagged = resolve(plant="paper", controller="backstepping-paper",
                     overrides={"sensor.tau_T": 2.0}, load="quadratic").params  # fmt: skip
    assert lagged.sensor.tau_T == 2.0 and lagged.fan.T_L2 > 0.0 and lagged.fan.T_L0 == 0.0
    physical = resolve(plant="hydraulic").params
    assert physical.sensor.tau_T == 2.5 and physical.fan.T_L2 > 0.0
