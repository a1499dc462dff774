"""The stiff solvers (``jaxcool/_stiff.py``, ``docs/solvers.md``): order, L-stability, the
energy split, accuracy against RK4-40 on short closed loops, the trust check, gradients."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxcool as jc
from jaxcool._metrics import Outcome
from jaxcool._params import cast
from jaxcool._stiff import (
    exp_euler_steps,
    implicit_euler_steps,
    ros2_steps,
    rosenbrock_euler_steps,
)
from jaxcool.setup import resolve

A = np.array([[-0.3, 2.0], [-2.0, -0.3]])
Y0 = np.array([1.0, 0.5])


def _linear(solver, n, A=A, T=4.0):
    """dy/dt = A y with the flow |y|^2 integrated alongside; nothing stored."""

    def f(t, y):
        s = y[0]["y"]
        return {"y": jnp.asarray(A) @ s}, {"e": s @ s}

    y0 = ({"y": jnp.asarray(Y0)}, {"e": jnp.asarray(0.0)})
    storage = lambda s: {"e": jnp.zeros(())}  # noqa: E731
    s, q = solver(f, jnp.asarray(0.0), y0, jnp.asarray(T / n), n, storage=storage,
                  scale={"y": 1.0})  # fmt: skip
    return np.asarray(s["y"]), float(q["e"])


def _exact(T=4.0):
    ts = np.linspace(0.0, T, 4001)
    ys = np.stack([scipy.linalg.expm(A * t) @ Y0 for t in ts])
    e = np.sum(ys * ys, axis=1)
    return ys[-1], float(np.sum((e[1:] + e[:-1]) / 2) * (ts[1] - ts[0]))


@pytest.mark.parametrize(
    "solver, order", [(rosenbrock_euler_steps, 1), (ros2_steps, 2), (implicit_euler_steps, 1)]
)
def test_order_on_a_linear_system(solver, order):
    y_ex, _ = _exact()
    ns = [n * 2 ** (3 - order) for n in (80, 160, 320, 640)]  # asymptotic range
    errs = [np.linalg.norm(_linear(solver, n)[0] - y_ex) for n in ns]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(orders - order) < 0.1), orders


def test_flow_quadrature_converges():
    _, e_ex = _exact()
    errs = [abs(_linear(rosenbrock_euler_steps, n)[1] - e_ex) for n in (320, 640, 1280)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(orders - 1.0) < 0.1), orders  # first order, as the state


def test_exp_euler_is_exact_on_a_linear_system():
    """One exponential step of any length is the exact solution of dy/dt = A y."""
    y, _ = _linear(exp_euler_steps, 1)
    np.testing.assert_allclose(y, _exact()[0], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize(
    "solver", [rosenbrock_euler_steps, ros2_steps, implicit_euler_steps, exp_euler_steps]
)
def test_l_stable_on_a_stiff_mode(solver):
    """h lambda = -1e4: one step damps the mode (no ringing, unlike the trapezoidal rule)."""
    stiff = np.diag([-2.5e4, -0.1])
    y, _ = _linear(solver, 1, A=stiff, T=0.4)
    assert abs(y[0]) < 1e-3 and abs(y[1] - 0.5 * np.exp(-0.04)) < 1e-3


def _kink(solver, y0=1.0, k=1.0e3, G=4.0e3, target=-1.0, h=0.1):
    """dy/dt = -k (y - target) + G max(-y, 0): a make-up valve's kink at y = 0, crossed by one
    stiff step (h k = 100) from y0 > 0. Returns the end point and backward Euler's solution
    on the branch the step ends on, (y0 + h k target) / (1 + h (k + G))."""

    def f(t, y):
        s = y[0]["y"]
        return {"y": -k * (s - target) + G * jnp.maximum(-s, 0.0)}, {"e": jnp.zeros(())}

    y = ({"y": jnp.asarray(y0)}, {"e": jnp.asarray(0.0)})
    s, _ = solver(f, jnp.asarray(0.0), y, jnp.asarray(h), 1,
                  storage=lambda s: {"e": jnp.zeros(())}, scale={"y": 1.0})  # fmt: skip
    return float(s["y"]), (y0 + h * k * target) / (1.0 + h * (k + G))


def test_implicit_euler_lands_on_the_right_side_of_a_kink():
    """Why ``implicit-euler`` meets the speed target with noise on and ``rosenbrock-euler``
    does not (docs/solvers.md §3): a step across the make-up valve's kink keeps the slope of
    the side it started on in the linearly implicit step, and takes the end side's in the
    Newton-corrected one."""
    y_li, y_be = _kink(rosenbrock_euler_steps)
    y_ie, _ = _kink(implicit_euler_steps)
    assert abs(y_ie - y_be) < 1e-12, (y_ie, y_be)  # Newton is exact on a piecewise-linear term
    assert abs(y_li - y_be) > 3.0 * abs(y_be), (y_li, y_be)  # -0.98 (no make-up), not -0.198


#: The make-up check valves the solver claims here were first measured with: G_cv = 2e-10 on
#: both motors (``MotorParams``' default). The bench set's stiffer ones (pump 1e-9, fan
#: 3.33e-10) make the open valve's mode 2 beta G_cv / V_t 1.16e4 and 1.25e4 1/s (2.3e3 and
#: 7.5e3 with these), i.e. |lambda h| = 2.9 and 3.1 at RK4-20's 0.25 ms, past RK4's 2.78 (1.45
#: and 1.56 at the default 0.125 ms; docs/model.md §3.5), and 5.8 and 6.2 at 0.5 ms.
OLD_CHECK_VALVES = {"pump.G_cv": 2.0e-10, "fan.G_cv": 2.0e-10}

#: Configurations (``resolve`` options): "default" is the bundled one (``hydraulic``: the
#: bounded radiator, fan-law loads, 2.5 s temperature-sensor lags, pressure-transducer noise,
#: the bench check valves); "paper" the paper's model (README: the eq. 2 radiator, constant
#: loads, ideal sensors, noise-free pressures) with ``OLD_CHECK_VALVES``, the plant the solver
#: targets were first measured on but for the flow regulators (docs/model.md §3.8), which no option
#: removes.
CONFIGS = {
    "default": {},
    "paper": dict(plant="hydraulic/eq2", load="constant",
                  overrides={"sensor.tau_T": 0.0, "sensor.sigma_P": 0.0, **OLD_CHECK_VALVES}),
}  # fmt: skip


def _study(plant, ctrl, duration, scenario="paper-test2", config="default"):
    opts = dict(CONFIGS[config])
    plant = opts.pop("plant", plant)
    return resolve(plant, ctrl, "bench", scenario, duration=duration, **opts)


def _sim(st, noise, params=None, **cfg):
    return jc.simulate(st.plant, st.controller, st.params if params is None else params,
                       st.gains, st.scenario, jax.random.PRNGKey(0),
                       jc.SimConfig(noise=noise, **cfg))  # fmt: skip


def _errors(st, ref, tr):
    mr, mc = jc.metrics(ref), jc.metrics(tr)
    scale = st.plant.state_scale(st.params)
    dw = max(float(np.max(np.abs(np.asarray(getattr(tr.state, n) - getattr(ref.state, n)))
                          / np.maximum(np.abs(np.asarray(getattr(ref.state, n))),
                                       0.01 * float(getattr(scale, n)))))
             for n in ("omega_p", "omega_f"))  # fmt: skip
    return (
        float(np.max(np.abs(np.asarray(tr.T_e - ref.T_e)))),
        abs(float(mc["eta_ess_K"] - mr["eta_ess_K"])),
        abs(float(mc["p_sys_W"] / mr["p_sys_W"] - 1.0)),
        dw,
    )


@functools.cache
def _pair(ctrl, scenario, solver, m, config="default"):
    """Noise on and off (noise_scale 1 and 0, key 0) as one vmapped batch: one compile."""
    st = _study("hydraulic", ctrl, 20.0, scenario, config)
    cfg = jc.SimConfig(noise=True, solver=solver, substeps=m)

    def one(scale):
        return jc.simulate(st.plant, st.controller, st.params, st.gains, st.scenario,
                           jax.random.PRNGKey(0), cfg, scale)  # fmt: skip

    return st, jax.vmap(one)(jnp.asarray([1.0, 0.0]))


def _errors_pair(ctrl, scenario, solver, m, config="default"):
    st, ref = _pair(ctrl, scenario, "rk4", 40, config)
    _, tr = _pair(ctrl, scenario, solver, m, config)
    take = lambda t, i: jax.tree_util.tree_map(lambda x: x[i], t)  # noqa: E731
    return [(_errors(st, take(ref, i), take(tr, i)), int(tr.outcome[i]), int(tr.first_bad[i]))
            for i in (0, 1)]  # fmt: skip


CASES = [("backstepping", "paper-test2"), ("pid", "cold-start")]


@pytest.mark.slow  # 65-80 s per case; the stability bound and blow-up tests stay in the default run
@pytest.mark.parametrize("ctrl, scenario", CASES)
def test_rosenbrock_euler_misses_the_speed_target_with_noise(ctrl, scenario):
    """rosenbrock-euler at 2 steps per sample against RK4-40 on the default hydraulic plant,
    20 s: max|dT_e| <= 0.01 K, |d eta_ess| <= 0.01 K, |dP_sys| <= 0.5 %; the speed target
    (max rel d omega <= 1 %) is met without noise and missed with it (backstepping, 20 s:
    1.02 % with noise, 0.52 % without; docs/solvers.md §5.4), so it is asserted without noise
    only.

    The trust check (docs/solvers.md §4): the backstepping run with noise, the one that misses,
    is flagged (at 13.2 s, ratio 1.2, the supply power's make-up-valve term), the one without
    is trusted (0.06); the PID's runs are flagged at sample 0 (its start transient is off
    pointwise, ratio 1.9). The motoring power, which the verdict leaves out, is unresolved
    with noise (ratio 360: the step does not resolve the pressure transient of a command
    jump, where max(P_L Q_L, 0) switches)."""
    st, tr = _pair(ctrl, scenario, "rosenbrock-euler", 2)
    rows = _errors_pair(ctrl, scenario, "rosenbrock-euler", 2)
    for noise, ((dT, deta, dP, dw), outcome, first) in zip((True, False), rows, strict=True):
        assert dT <= 0.01 and deta <= 0.01 and dP <= 5e-3, (noise, dT, deta, dP, dw)
        assert dw <= (0.02 if noise else 0.01), (noise, dw)
        if ctrl == "pid":
            assert outcome == Outcome.UNTRUSTED_STEP and first == 0, (noise, outcome, first)
        elif noise:
            assert outcome == Outcome.UNTRUSTED_STEP and first > 0, (noise, outcome, first)
        else:
            assert outcome == Outcome.SOUND, (noise, outcome, first)
    if ctrl == "backstepping":
        assert float(tr.trust_motoring[0]) > 1.0 and not bool(tr.motoring_resolved[0])


@pytest.mark.slow  # 40-80 s per case; implicit-euler at two steps on the default plant stays
@pytest.mark.parametrize("ctrl, scenario, config", [
    pytest.param("backstepping", "paper-test2", "paper", id="backstepping-paper-test2"),
    pytest.param("pid", "cold-start", "default", id="pid-cold-start"),
])  # fmt: skip
def test_implicit_euler_meets_every_target_at_one_step(ctrl, scenario, config):
    """``implicit-euler`` at one step per sample against RK4-40, 20 s, noise on and off:
    every accuracy target, the speed's included. Measured on the configuration each claim was
    made for (``CONFIGS``): backstepping on the paper's model (speed 0.55 % with noise, 0.47 %
    without), the PID on the default plant. On the default plant the backstepping run misses
    the speed target without noise (1.17 %, at 13 s: the fan's flow regulator, new in issue
    13, caps its command until 11.3 s, then the fan slows with its make-up valve open; 0.24 %
    with the regulator removed): two steps per sample meet it there
    (``test_implicit_euler_at_two_steps_meets_every_target_on_the_default_plant``).

    The backstepping runs are trusted (ratios 0.24 and 0.08), their motoring power unresolved
    with noise (16.5; see the rosenbrock-euler test); the PID's are flagged at sample 0 (its
    start transient, 4.4)."""
    _, tr = _pair(ctrl, scenario, "implicit-euler", 1, config)
    rows = _errors_pair(ctrl, scenario, "implicit-euler", 1, config)
    for noise, ((dT, deta, dP, dw), outcome, first) in zip((True, False), rows, strict=True):
        assert dT <= 0.01 and deta <= 0.01 and dP <= 5e-3 and dw <= 0.01, (noise, dT, deta,
                                                                            dP, dw)  # fmt: skip
        if ctrl == "backstepping":
            assert outcome == Outcome.SOUND, (noise, outcome, first)
        else:
            assert outcome == Outcome.UNTRUSTED_STEP and first == 0, (noise, outcome, first)
    if ctrl == "backstepping":
        assert not bool(tr.motoring_resolved[0])


def test_implicit_euler_at_two_steps_meets_every_target_on_the_default_plant():
    """``implicit-euler`` at two steps per sample (``Plant.stiff_dt``, its default) with the
    backstepping on paper-test2, default plant, 20 s, noise on and off: every accuracy target
    (speed 0.46 % with noise, 0.58 % without), where one step misses the speed without noise
    (1.17 %, test above). Both runs are trusted (ratios 0.22 and 0.07), so the tuner takes
    them; their motoring power is unresolved (14.7 and 1.06: see the rosenbrock-euler test),
    so a cost on it refuses them."""
    _, tr = _pair("backstepping", "paper-test2", "implicit-euler", 2)
    rows = _errors_pair("backstepping", "paper-test2", "implicit-euler", 2)
    for noise, ((dT, deta, dP, dw), outcome, _) in zip((True, False), rows, strict=True):
        assert dT <= 0.01 and deta <= 0.01 and dP <= 5e-3 and dw <= 0.01, (noise, dT, deta,
                                                                            dP, dw)  # fmt: skip
        assert outcome == Outcome.SOUND, noise
    assert not bool(tr.motoring_resolved[0])


def test_defaults_come_from_the_plant():
    """``SimConfig(solver=None, substeps=None)`` means the plant's default solver and sub-step
    (``Plant.default_solver``, ``default_dt``; a stiff solver picked without substeps:
    ``stiff_dt``). ``simulate`` reads both through ``solver_name``/``n_substeps`` (the
    accuracy and trust tests here run the defaults)."""
    cfg = jc.SimConfig()
    assert cfg.solver is None and cfg.substeps is None
    for name, m in (("hydraulic", 40), ("hydraulic+valves", 40), ("paper", 5)):
        plant = jc.get_plant(name)
        assert cfg.solver_name(plant) == plant.default_solver == "rk4"
        assert cfg.n_substeps(plant) == m, name
        assert jc.SimConfig(solver="implicit-euler").n_substeps(plant) == 2
        assert jc.SimConfig(solver="rk4", substeps=40).n_substeps(plant) == 40


def test_stiff_solvers_are_flagged_where_not_validated():
    """On hydraulic+valves the stiff solvers miss the speed target by 18-21 % (backstepping,
    noise off too) in a way the per-sample check cannot see: every run is untrusted."""
    st = _study("hydraulic+valves", "pid", 0.2)
    tr = _sim(st, False, solver="rosenbrock-euler", substeps=1, trust_check=False)
    assert int(tr.outcome) == Outcome.UNTRUSTED_STEP and int(tr.first_bad) == 0


@functools.cache
def _tuning_gradient(solver, m):
    """d J / d (log loop-gain scale) of a tuning-like cost (settled RMS error + soft peak +
    power), forward mode, noise on, 5 s of paper-test2 (settled after 2.5 s), trust check on,
    for the default plant and the default with ``OLD_CHECK_VALVES`` as one vmapped batch (one
    compile). Returns ``{config: (gradient, outcome, first_bad)}``."""
    st = _study("hydraulic", "backstepping", 5.0)
    batch = jc.stack([st.params, jc.with_overrides(st.params, OLD_CHECK_VALVES)])
    cfg = jc.SimConfig(noise=True, solver=solver, substeps=m)

    # The loop gains, not the design set-points (``Controller.setpoints``: the tuner bounds those
    # and tunes them only when named).
    loop = [f.name for f in dataclasses.fields(st.gains)
            if f.name not in getattr(st.controller, "setpoints", ())]  # fmt: skip

    def one(params):
        def cost(s):
            gains = dataclasses.replace(st.gains, **{n: getattr(st.gains, n) * jnp.exp(s)
                                                     for n in loop})  # fmt: skip
            tr = jc.simulate(st.plant, st.controller, params, gains, st.scenario,
                             jax.random.PRNGKey(0), cfg)  # fmt: skip
            m_ = jc.metrics(tr)
            J = m_["rms_error_settled_K"] + m_["soft_peak_K"] + 0.5 * m_["p_sys_W"] / 200.0
            return J, (tr.outcome, tr.first_bad)

        _, dJ, (outcome, first) = jax.jvp(cost, (0.0,), (1.0,), has_aux=True)
        return dJ, outcome, first

    g, outcome, first = jax.vmap(one)(batch)
    return {c: (float(g[i]), int(outcome[i]), int(first[i]))
            for i, c in enumerate(("default", "old-valves"))}  # fmt: skip


@pytest.mark.slow  # 90-150 s per case; test_gradient_finite_and_matches_central_differences stays
@pytest.mark.parametrize("solver, m, config", [
    pytest.param("rk4", 20, "old-valves", id="rk4-20"),
    pytest.param("implicit-euler", 2, "default", id="implicit-euler-2"),
])  # fmt: skip
def test_tuning_gradient_within_1pc_of_the_reference(solver, m, config):
    """RK4 at 20 sub-steps and the fast solver: tuning gradient within 1 % of RK4-40's (RK4-40
    on the default plant: within 0.05 % of RK4-80's, docs/solvers.md §5.4), RK4's runs trusted.

    RK4-20 is measured with ``OLD_CHECK_VALVES`` (0.07 %), inside its stability limit: with the
    bench's stiffer check valves its run is past it wherever noise opens the fan's make-up valve
    and is flagged (the test below; its gradient is 0.09 % off there all the same, not a claim).
    ``implicit-euler`` takes two steps per sample (``Plant.stiff_dt``; 0.5 % on the default
    plant): at one step its gradient is 1-6 % off wherever the fan's flow regulator (docs/model.md §3.8)
    caps the noisy fan command (3.1 % on the default, 4.4 % on the paper's model; 0.01-0.3 %
    with the regulator removed)."""
    g_ref, out_ref, _ = _tuning_gradient("rk4", 40)[config]
    g, out, first = _tuning_gradient(solver, m)[config]
    assert out_ref == Outcome.SOUND
    if solver == "rk4":
        assert out == Outcome.SOUND, first
    assert abs(g - g_ref) <= 1e-2 * abs(g_ref), (g, g_ref)


def test_rk4_20_is_flagged_where_a_make_up_valve_opens():
    """RK4 at 0.25 ms (20 sub-steps) on the default plant, 5 s of paper-test2 with noise: the
    noise opens the fan's make-up check valve (P_Lf < 0 in 2 % of RK4-40's samples, down to
    -0.07 MPa), whose mode (``Plant.stiffest_rate``) is past RK4-20's stability limit with the
    bench's check valve (|lambda h| = 3.1 > 2.785, see ``OLD_CHECK_VALVES``): RK4-20's P_Lf
    chatters at 0 instead of dipping below, and over 60 s without noise the fan's speed is
    2.6 % off (docs/solvers.md §5.4) while every per-sample comparison of the speeds and the
    flows but the motoring power agrees (ratio 0.57). Flagged from sample 0 by the stability
    bound; with the old valves (|lambda h| = 1.9) trusted. The same runs as the gradient
    test's."""
    runs = _tuning_gradient("rk4", 20)
    _, out, first = runs["default"]
    assert out == Outcome.UNTRUSTED_STEP and first == 0, (out, first)
    assert runs["old-valves"][1] == Outcome.SOUND


@pytest.mark.slow  # ~50 s (two compiles of the implicit solver, float32 and float64); float32
# runs through the simulator in the default run (test_simulator.py, test_dtype_follows_inputs)
def test_float32_within_0p05_K_of_float64():
    st = _study("hydraulic", "backstepping", 30.0)
    t64 = _sim(st, True, solver="implicit-euler", substeps=1)
    t32 = _sim(st, True, params=cast(st.params, jnp.float32), solver="implicit-euler",
               substeps=1)  # fmt: skip
    assert t32.T_e.dtype == jnp.float32
    assert float(np.max(np.abs(np.asarray(t32.T_e, float) - np.asarray(t64.T_e)))) < 0.05


def test_stability_bound_of_the_open_make_up_valve():
    """``Plant.stiffest_rate``: the fan's open make-up valve, 2 beta (G_cv + C_im) / V_t =
    1.25e4 1/s with the bench's check valve, inside RK4's limit at the default 0.125 ms even
    at beta + 20 % (the sweep's range: |lambda h| 1.56, 1.87), past it at 0.25 ms (3.1); with
    ``OLD_CHECK_VALVES`` inside it at 0.25 ms (1.9); the paper plant has no such mode."""
    from jaxcool._integrate import STABILITY_LIMIT

    limit, p = STABILITY_LIMIT["rk4"], jc.bench()
    plant = jc.get_plant("hydraulic")
    rate = float(plant.stiffest_rate(p))
    assert 1.2e4 < rate < 1.3e4, rate
    hot = jc.with_overrides(p, {"fan.beta": 1.2 * float(p.fan.beta),
                                "pump.beta": 1.2 * float(p.pump.beta)})  # fmt: skip
    assert float(plant.stiffest_rate(hot)) * 1.25e-4 < limit < rate * 2.5e-4
    assert float(plant.stiffest_rate(jc.with_overrides(p, OLD_CHECK_VALVES))) * 2.5e-4 < limit
    assert float(jc.get_plant("hydraulic+valves").stiffest_rate(p)) == rate
    assert float(jc.get_plant("paper").stiffest_rate(p)) == 0.0


def test_rk4_past_its_stability_limit_is_flagged():
    """RK4 at 0.5 ms (10 sub-steps) on paper-test2, noise off, 200 s: flagged, not silently
    wrong. With the bench's check valves and with ``OLD_CHECK_VALVES`` the open make-up
    valve's mode is past RK4's limit at 0.5 ms (|lambda h| 6.2 and 3.7 for the fan): flagged
    from sample 0 by the stability bound (``Plant.stiffest_rate``). Those runs chatter on the
    fan's load pressure from 11.4 s on (P_sys -3.1 kW with the bench's valves); the trust
    check sees it by itself where the bound does not: with check valves of 1.4e-10 (|lambda h|
    2.6, just inside the bound) the same step is flagged by the trust check at 164.7 s
    (ratio 25); at 1e-10 (1.9) the run is trusted (0.014)."""
    st = _study("hydraulic", "backstepping", 200.0)
    soft = {"pump.G_cv": 1.4e-10, "fan.G_cv": 1.4e-10}
    batch = jc.stack([st.params, jc.with_overrides(st.params, OLD_CHECK_VALVES),
                      jc.with_overrides(st.params, soft)])  # fmt: skip
    cfg = jc.SimConfig(noise=False, substeps=10)
    tr = jax.vmap(lambda p: jc.simulate(st.plant, st.controller, p, st.gains, st.scenario,
                                        jax.random.PRNGKey(0), cfg))(batch)  # fmt: skip
    outcome, first = np.asarray(tr.outcome), np.asarray(tr.first_bad)
    assert list(outcome[:2]) == [Outcome.UNTRUSTED_STEP] * 2 and list(first[:2]) == [0, 0]
    assert outcome[2] in (Outcome.UNTRUSTED_STEP, Outcome.OUT_OF_BOUNDS) and first[2] > 0, (
        outcome, first, np.asarray(tr.trust))


def test_blow_up_is_flagged():
    st = _study("hydraulic", "backstepping", 2.0)
    tr = _sim(st, False, substeps=1)
    assert int(tr.outcome) in (Outcome.NONFINITE, Outcome.OUT_OF_BOUNDS)


def test_a_stiff_solver_running_away_is_flagged(monkeypatch):
    """A ROS2-style blow-up: an L-stable step that stays finite while a motor runs away (the
    prototype's ROS2 took the fan to 5.6e7 rad/s at a kink and reported "finite"). Here a
    solver that runs ROS2 and then multiplies the fan's speed by 1e3 on every sample: the
    physical bounds (10 x the rated speeds, ``Plant.within_bounds``) flag it OUT_OF_BOUNDS
    within a sample or two, not the 1e12 clamp."""
    from jaxcool import _integrate

    def runaway(f, t0, y0, dt, n, **kw):
        state, quad = ros2_steps(f, t0, y0, dt, n, **kw)
        return dataclasses.replace(state, omega_f=state.omega_f * 1.0e3), quad

    monkeypatch.setitem(_integrate.SOLVERS, "runaway", runaway)
    monkeypatch.setattr(_integrate, "PLANT_AWARE", _integrate.PLANT_AWARE | {"runaway"})
    from jaxcool import _simulate

    monkeypatch.setattr(_simulate, "SOLVERS", _integrate.SOLVERS)
    monkeypatch.setattr(_simulate, "PLANT_AWARE", _integrate.PLANT_AWARE)
    st = _study("hydraulic", "backstepping", 0.5)
    tr = _sim(st, False, solver="runaway", substeps=1)
    assert int(tr.outcome) == Outcome.OUT_OF_BOUNDS and 0 <= int(tr.first_bad) <= 2, (
        int(tr.outcome), int(tr.first_bad))
    assert bool(jnp.all(jnp.abs(tr.final_state.omega_f) <= 10 * st.params.omega_f_max))


def test_a_cost_on_the_motoring_power_refuses_a_run_that_did_not_resolve_it():
    """The verdict leaves the motoring power out (docs/solvers.md §4); the tuner's cost
    refuses a run whose motoring power is unresolved only when it weighs that power."""
    from jaxcool.tuning import CostWeights, cost_and_metrics

    st = _study("hydraulic", "backstepping", 0.2)
    tr = _sim(st, True)
    assert bool(tr.sound) and bool(tr.motoring_resolved)
    bad = dataclasses.replace(tr, trust_motoring=jnp.asarray(2.0, jnp.asarray(tr.trust).dtype))
    assert bool(bad.sound) and not bool(jc.status(bad)["motoring_resolved"])
    for metric in ("p_sys", "p_supply", "p_motoring"):
        w = CostWeights(power_metric=metric)
        assert bool(cost_and_metrics(tr, w)[1]["finite"])
        assert bool(cost_and_metrics(bad, w)[1]["finite"]) == (metric != "p_motoring"), metric


def test_sound_runs_are_trusted_and_the_check_changes_no_value():
    st = _study("hydraulic", "backstepping", 10.0)
    a = _sim(st, True)
    b = _sim(st, True, trust_check=False)
    assert int(a.outcome) == Outcome.SOUND and float(a.trust) < 1.0
    assert bool(a.motoring_resolved) and 0.0 < float(a.trust_motoring) < 1.0
    for x, y in zip(jax.tree_util.tree_leaves((a.state, a.quad, a.acc)),
                    jax.tree_util.tree_leaves((b.state, b.quad, b.acc)), strict=True):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow  # ~110 s; the default solver's gradients are checked in the default run
def test_gradient_finite_and_matches_central_differences():
    """d P_sys / d (a gain scale) through rosenbrock-euler: finite, and equal to central
    differences of the same discrete model."""
    st = _study("hydraulic", "backstepping", 1.0)
    cfg = jc.SimConfig(noise=False, solver="rosenbrock-euler", substeps=1)

    def cost(s):
        gains = jax.tree_util.tree_map(lambda g: g * s, st.gains)
        tr = jc.simulate(st.plant, st.controller, st.params, gains, st.scenario,
                         jax.random.PRNGKey(0), cfg)  # fmt: skip
        m = jc.metrics(tr)
        return m["p_sys_W"] + m["soft_peak_K"]

    s0, h = 1.0, 1e-5
    g = float(jax.grad(cost)(s0))
    fd = (float(cost(s0 + h)) - float(cost(s0 - h))) / (2 * h)
    assert np.isfinite(g)
    assert abs(g - fd) <= 1e-4 * max(abs(fd), 1e-6) + 1e-8, (g, fd)
