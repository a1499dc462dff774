"""The stiff solvers (``jaxcool/_stiff.py``, ``docs/solvers.md``): order, L-stability, the
energy split, accuracy against RK4-40 on short closed loops, the trust check, gradients."""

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


def _study(plant, ctrl, duration, scenario="paper-test2"):
    return resolve(plant, ctrl, "bench", scenario, duration=duration)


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
def _pair(ctrl, scenario, solver, m):
    """Noise on and off (noise_scale 1 and 0, key 0) as one vmapped batch: one compile."""
    st = _study("hydraulic", ctrl, 20.0, scenario)
    cfg = jc.SimConfig(noise=True, solver=solver, substeps=m)

    def one(scale):
        return jc.simulate(st.plant, st.controller, st.params, st.gains, st.scenario,
                           jax.random.PRNGKey(0), cfg, scale)  # fmt: skip

    return st, jax.vmap(one)(jnp.asarray([1.0, 0.0]))


def _errors_pair(ctrl, scenario, solver, m):
    st, ref = _pair(ctrl, scenario, "rk4", 40)
    _, tr = _pair(ctrl, scenario, solver, m)
    take = lambda t, i: jax.tree_util.tree_map(lambda x: x[i], t)  # noqa: E731
    return [(_errors(st, take(ref, i), take(tr, i)), int(tr.outcome[i]), int(tr.first_bad[i]))
            for i in (0, 1)]  # fmt: skip


CASES = [("backstepping", "paper-test2"), ("pid", "cold-start")]


@pytest.mark.parametrize("ctrl, scenario", CASES)
def test_rosenbrock_euler_misses_the_speed_target_with_noise(ctrl, scenario):
    """rosenbrock-euler at 2 steps per sample against RK4-40 on the hydraulic plant:
    max|dT_e| <= 0.01 K, |d eta_ess| <= 0.01 K, |dP_sys| <= 0.5 %; the speed target
    (max rel d omega <= 1 %) is met without noise and missed with it (1.1-1.3 % measured,
    ``experiments/results/solvers.md``), so it is asserted without noise only."""
    rows = _errors_pair(ctrl, scenario, "rosenbrock-euler", 2)
    for noise, ((dT, deta, dP, dw), outcome, first) in zip((True, False), rows, strict=True):
        assert dT <= 0.01 and deta <= 0.01 and dP <= 5e-3, (noise, dT, deta, dP, dw)
        assert dw <= (0.02 if noise else 0.01), (noise, dw)
        # The PID's start transient is off pointwise (docs/solvers.md §4): flagged at once.
        assert outcome == (Outcome.SOUND if ctrl == "backstepping" else Outcome.UNTRUSTED_STEP)
        assert first == (-1 if ctrl == "backstepping" else 0)


@pytest.mark.parametrize("ctrl, scenario", CASES)
def test_implicit_euler_meets_every_target_at_one_step(ctrl, scenario):
    """``implicit-euler`` at one step per sample against RK4-40 on the hydraulic plant, noise
    on and off: every accuracy target, the speed's included (0.25-0.56 % measured over 60 s,
    ``experiments/results/solvers.md``); trusted with backstepping."""
    rows = _errors_pair(ctrl, scenario, "implicit-euler", 1)
    for noise, ((dT, deta, dP, dw), outcome, _) in zip((True, False), rows, strict=True):
        assert dT <= 0.01 and deta <= 0.01 and dP <= 5e-3 and dw <= 0.01, (noise, dT, deta,
                                                                            dP, dw)  # fmt: skip
        if ctrl == "backstepping":
            assert outcome == Outcome.SOUND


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
    """d J / d (log gain scale) of a tuning-like cost (settled RMS error + soft peak + power),
    forward mode, noise on, 5 s of paper-test2 (settled after 2.5 s)."""
    st = _study("hydraulic", "backstepping", 5.0)
    cfg = jc.SimConfig(noise=True, solver=solver, substeps=m, trust_check=False)

    def cost(s):
        gains = jax.tree_util.tree_map(lambda g: g * jnp.exp(s), st.gains)
        tr = jc.simulate(st.plant, st.controller, st.params, gains, st.scenario,
                         jax.random.PRNGKey(0), cfg)  # fmt: skip
        m_ = jc.metrics(tr)
        return m_["rms_error_settled_K"] + m_["soft_peak_K"] + 0.5 * m_["p_sys_W"] / 200.0

    return float(jax.jvp(cost, (0.0,), (1.0,))[1])


@pytest.mark.parametrize("solver, m", [("rk4", 20), ("implicit-euler", 1)])
def test_tuning_gradient_within_1pc_of_the_reference(solver, m):
    """RK4 at 20 sub-steps and the fast solver: tuning gradient within 1 % of RK4-40's."""
    g_ref, g = _tuning_gradient("rk4", 40), _tuning_gradient(solver, m)
    assert abs(g - g_ref) <= 1e-2 * abs(g_ref), (g, g_ref)


def test_float32_within_0p05_K_of_float64():
    st = _study("hydraulic", "backstepping", 30.0)
    t64 = _sim(st, True, solver="implicit-euler", substeps=1)
    t32 = _sim(st, True, params=cast(st.params, jnp.float32), solver="implicit-euler",
               substeps=1)  # fmt: skip
    assert t32.T_e.dtype == jnp.float32
    assert float(np.max(np.abs(np.asarray(t32.T_e, float) - np.asarray(t64.T_e)))) < 0.05


def test_rk4_past_its_stability_limit_is_flagged():
    """RK4 at 0.5 ms (10 sub-steps) on paper-test2 chatters on the fan's load pressure from
    ~167 s on (P_sys 296 W instead of 174 W over 600 s): flagged, not silently wrong."""
    st = _study("hydraulic", "backstepping", 200.0)
    tr = _sim(st, False, substeps=10)
    assert int(tr.outcome) == Outcome.UNTRUSTED_STEP, float(tr.trust)
    assert int(tr.first_bad) > 0


def test_blow_up_is_flagged():
    st = _study("hydraulic", "backstepping", 2.0)
    tr = _sim(st, False, substeps=1)
    assert int(tr.outcome) in (Outcome.NONFINITE, Outcome.OUT_OF_BOUNDS)


def test_sound_runs_are_trusted_and_the_check_changes_no_value():
    st = _study("hydraulic", "backstepping", 10.0)
    a = _sim(st, True)
    b = _sim(st, True, trust_check=False)
    assert int(a.outcome) == Outcome.SOUND and float(a.trust) < 1.0
    for x, y in zip(jax.tree_util.tree_leaves((a.state, a.quad, a.acc)),
                    jax.tree_util.tree_leaves((b.state, b.quad, b.acc)), strict=True):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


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
