"""Plant physics: energy balance, steady state of the bench set, sub-step convergence."""

import dataclasses

import numpy as np
import pytest

import jaxcool as jc
from jaxcool import steady_pressure
from jaxcool._motor import load_torque

from .helpers import run

PLANTS = ["paper", "hydraulic", "hydraulic+valves"]


def _fig3_compressed(k=50.0):
    """paper-fig3's load and ram-air cycle compressed ``k`` times in time: every step of Q_in
    (10 -> 24 -> 17 -> 10 kW) and Q_o inside 2500/k s, with harsher transients than the real
    run's."""
    s = jc.get_scenario("paper-fig3")
    return dataclasses.replace(
        s, Q_in=dataclasses.replace(s.Q_in, times=s.Q_in.times / k),
        Q_o=dataclasses.replace(s.Q_o, times=s.Q_o.times / k), duration=s.duration / k,
        settle=0.0)  # fmt: skip


@pytest.mark.parametrize("plant", ["paper", "hydraulic"])
def test_energy_balance_closes(plant):
    """C_e dT_e + C_r dT_r equals the integrated heat in minus heat out (RK4 keeps linear
    invariants exactly), over the whole paper-fig3 load cycle compressed 50 times (50 s: every
    load step, the 24 kW one included). The balance is an identity of the discrete scheme at
    every step, so a short cycle tests it as well as the 2500 s one."""
    p = jc.bench()
    tr = run(plant, _fig3_compressed(), save_every=1000)
    s0 = jc.get_scenario("paper-fig3").init
    dU = p.C_e * (float(tr.final_state.dT_e + p.T_ref) - s0.T_e) + p.C_r * (
        float(tr.final_state.dT_r + p.T_ref) - s0.T_r)
    net = float(tr.quad.heat_in - tr.quad.heat_out)
    assert float(tr.quad.heat_in) > 7e5  # a real load cycle went through (~15 kW x 50 s)
    assert abs(dU) > 1e4  # and it moved the stored energy
    assert abs(dU - net) <= 1e-9 * float(tr.quad.heat_in), (dU, net)


def hand_steady_state(p, Q_in=12e3, T_inf=300.0, X_p=0.113, X_f=0.49, radiator="ntu"):
    """Solve the bench steady state by hand (numpy, no jaxcool integrator).

    Motor: D_m P = B_m w + T_L0 + T_L2 w^2 and C_d w x sqrt((P_S - P)/rho) = D_m w + C_im P,
    solved for w by bisection; then T_e - T_r = Q_in / (M1 w_p) and, with the paper's eq. (2),
    T_e - T_inf = Q_in / (M2 w_f); with the bounded radiator T_r - T_inf = Q_in / (eps C_a),
    C_a = c_air w_f, eps = 1 - exp(-UA_a / C_a), UA_a = UA (C_a / (c_air w_f,max))^n_air.
    """
    def speed(m, X):
        lo, hi = 0.0, 1000.0
        for _ in range(200):
            w = 0.5 * (lo + hi)
            P = (m.B_m * w + m.T_L0 + m.T_L2 * w * w) / m.D_m
            dp = m.P_S - P  # the documented regularised orifice law (plants/_base.orifice_root)
            q_valve = m.C_d * m.w * X * m.x_m * dp / (dp**2 + 2e5**2) ** 0.25 / np.sqrt(m.rho)
            lo, hi = (w, hi) if q_valve > m.D_m * w + m.C_im * P else (lo, w)
        return w

    wp, wf = speed(p.pump, X_p), speed(p.fan, X_f)
    if radiator == "paper":
        T_e = T_inf + Q_in / (p.M2 * wf)
        return T_e, T_e - Q_in / (p.M1 * wp), wp, wf
    r = p.radiator
    C_a = r.c_air * wf
    UA_a = r.UA * (C_a / (r.c_air * p.omega_f_max)) ** r.n_air
    T_r = T_inf + Q_in / (C_a * (1.0 - np.exp(-UA_a / C_a)))
    return T_r + Q_in / (p.M1 * wp), T_r, wp, wf


def _drift_bound(duration, tau=120.0):
    """The drift [K] over ``duration`` of a start 1.02e-3 K off along the slowest thermal mode
    (time constant ``tau``): what a hand point just past the 1e-3 K aim would show."""
    return 1.02e-3 * (1.0 - np.exp(-duration / tau))


@pytest.mark.parametrize("plant,radiator,load,offset,duration", [
    # The bench default (bounded radiator, fan-law loads), started on the hand-computed point:
    # over 60 s a hand point off by delta along the slowest thermal mode (~120 s, below) drifts
    # by (1 - exp(-1/2)) delta = 0.39 delta, and faster modes by more, so the bound
    # 4e-4 K (``_drift_bound``) fails for any delta > 1.02e-3 K: the detection power of
    # three time constants (360 s) against 1e-3 K, at a sixth of the run.
    ("hydraulic", "ntu", None, 0.0, 60.0),
    # Started one kelvin off, 1200 s (ten time constants): the point is also the one the
    # simulator converges to. ~100 s each, so these run with -m slow.
    pytest.param("hydraulic", "ntu", None, 1.0, 1200.0, marks=pytest.mark.slow),
    pytest.param("hydraulic/eq2", "paper", "constant", 1.0, 1200.0,  # the paper's eq. (2)
                 marks=pytest.mark.slow),  # and constant torques
])  # fmt: skip
def test_bench_steady_state_matches_hand_calculation(plant, radiator, load, offset, duration):
    p = jc.bench() if load is None else jc.constant_loads(jc.bench())
    T_e, T_r, wp, wf = hand_steady_state(p, radiator=radiator)
    # The brief's targets for the bench set at 12 kW: T_e ~ 322 K, a few K drop, 100-200 W.
    assert 320.0 < T_e < 325.0 and 1.5 < T_e - T_r < 4.0
    # Start the simulator `offset` kelvin off the hand-computed point, constant 12 kW, T_inf 300 K.
    scen = dataclasses.replace(
        jc.get_scenario("paper-test2"),
        init=jc.InitialState(T_e=T_e + offset, T_r=T_r + offset, omega_p=wp, omega_f=wf))
    tr = run(plant, scen, params=p, duration=duration,
             gains=jc.controllers.ConstantGains(X_p=0.113, X_f=0.49), save_every=1000)
    fs = tr.final_state
    assert abs(float(fs.omega_p) - wp) < 1e-3 and abs(float(fs.omega_f) - wf) < 1e-3
    # Slowest thermal time constant ~ (C_e + C_r)/(M2 w_f) = 120 s.
    tol = 1e-3 if offset else _drift_bound(duration)
    assert abs(float(fs.dT_e + p.T_ref) - T_e) < tol
    assert abs(float(fs.dT_r + p.T_ref) - T_r) < tol
    P_hyd = sum((m.B_m * w + load_torque(w, m)) * w for m, w in ((p.pump, wp), (p.fan, wf)))
    m = jc.metrics(tr)
    assert 100.0 < float(m["p_sys_settled_W"]) < 200.0
    assert abs(float(m["p_sys_settled_W"]) - P_hyd) / P_hyd < 2e-3


@pytest.mark.parametrize("plant", [
    "paper", "hydraulic",
    pytest.param("hydraulic+valves", marks=pytest.mark.slow),  # ~70 s; solvers cover it too
])
def test_finer_substep_changes_little_short(plant):
    """A 4x finer sub-step changes T_e by < 1e-4 K and pressures by < 0.1 %, on paper-fig3's
    load and ram-air cycle compressed 50x in time (every step of Q_in and Q_o in 50 s, so the
    transients are harsher than the real run's). The full 2500 s run is the slow test below."""
    _check_substeps(plant, _fig3_compressed())


@pytest.mark.slow
@pytest.mark.parametrize("plant", PLANTS)
def test_finer_substep_changes_little_full_fig3(plant):
    _check_substeps(plant, jc.get_scenario("paper-fig3"))


def _check_substeps(plant, scenario):
    base = jc.SimConfig().n_substeps(jc.get_plant(plant))
    a = run(plant, scenario)
    b = run(plant, scenario, substeps=4 * base)
    assert int(a.first_bad) == -1 and bool(a.sound)
    assert np.max(np.abs(np.asarray(a.T_e - b.T_e))) < 1e-4
    p = jc.bench()
    for name, P_S in (("P_Lp", p.pump.P_S), ("P_Lf", p.fan.P_S)):
        pa, pb = np.asarray(getattr(a.state, name)), np.asarray(getattr(b.state, name))
        # relative to |P_L|, floored at 1 % of P_S: a motor at rest under a fan-law load has
        # P_L = 0 (0/0 otherwise)
        assert np.max(np.abs(pa - pb) / np.maximum(np.abs(pb), 0.01 * P_S)) < 1e-3, name


def test_initial_pressures_are_steady():
    p = jc.bench()
    state = jc.get_plant("hydraulic").init_state(p, jc.get_scenario("paper-test2").init, float)
    assert abs(float(state.P_Lp) - float(steady_pressure(40.0, p.pump))) < 1e-6
    # D_m P = B_m w + T_L: the motor torque balance of eq. (8)
    torque = p.fan.B_m * 150.0 + float(load_torque(150.0, p.fan))
    assert abs(p.fan.D_m * float(state.P_Lf) - torque) < 1e-9


def test_valve_static_inverse_realises_opening_at_calibration():
    """On hydraulic+valves the static X -> V map gives the commanded opening when the valve
    drop equals its calibration drop, and a different one elsewhere (documented)."""
    from jaxcool.plants._valves import steady_valve, voltage_for_opening

    p = jc.bench()
    for X in (0.1, 0.5, 0.9):
        V = voltage_for_opening(X, p.fan)
        s = steady_valve(X * p.fan.x_m, p.fan.P_S - p.fan.valve.dP_cal, p.fan)
        assert abs(float(s.i) * p.fan.valve.R - float(V)) < 1e-9
