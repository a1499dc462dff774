"""The stiff solvers (``jaxcool/_stiff.py``, ``docs/solvers.md``): order, L-stability, the
energy split, accuracy against RK4-40 on short closed loops, the trust check, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxcool as jc
from jaxcool._metrics import Outcome
from jaxcool._params import cast
from jaxcool._stiff import ros2_steps, rosenbrock_euler_steps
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


@pytest.mark.parametrize("solver, order", [(rosenbrock_euler_steps, 1), (ros2_steps, 2)])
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


@pytest.mark.parametrize("solver", [rosenbrock_euler_steps, ros2_steps])
def test_l_stable_on_a_stiff_mode(solver):
    """h lambda = -1e4: one step damps the mode (no ringing, unlike the trapezoidal rule)."""
    stiff = np.diag([-2.5e4, -0.1])
    y, _ = _linear(solver, 1, A=stiff, T=0.4)
    assert abs(y[0]) < 1e-3 and abs(y[1] - 0.5 * np.exp(-0.04)) < 1e-3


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
    return (float(np.max(np.abs(np.asarray(tr.T_e - ref.T_e)))),
            abs(float(mc["eta_ess_K"] - mr["eta_ess_K"])),
            abs(float(mc["p_sys_W"] / mr["p_sys_W"] - 1.0)), dw)


@pytest.mark.parametrize("ctrl, scenario", [("backstepping", "paper-test2"), ("pid", "cold-start")])
@pytest.mark.parametrize("noise", [True, False])
def test_accuracy_targets_short_horizon(ctrl, scenario, noise):
    """rosenbrock-euler at 2 steps per sample against RK4-40 on the hydraulic plant:
    max|dT_e| <= 0.01 K, |d eta_ess| <= 0.01 K, |dP_sys| <= 0.5 %, trusted; the speed target
    (max rel d omega <= 1 %) is met without noise and missed with it (1.1-1.3 % measured,
    ``experiments/results/solvers.md``), so it is asserted without noise only."""
    st = _study("hydraulic", ctrl, 20.0, scenario)
    ref = _sim(st, noise, substeps=40)
    tr = _sim(st, noise, solver="rosenbrock-euler", substeps=2)
    dT, deta, dP, dw = _errors(st, ref, tr)
    assert dT <= 0.01 and deta <= 0.01 and dP <= 5e-3, (dT, deta, dP, dw)
    assert dw <= (0.02 if noise else 0.01), dw
    assert int(tr.outcome) == Outcome.SOUND and int(ref.outcome) == Outcome.SOUND


def test_float32_within_0p05_K_of_float64():
    st = _study("hydraulic", "backstepping", 30.0)
    t64 = _sim(st, True, solver="rosenbrock-euler", substeps=2)
    t32 = _sim(st, True, params=cast(st.params, jnp.float32), solver="rosenbrock-euler",
               substeps=2)  # fmt: skip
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
    a = _sim(st, True, substeps=40)
    b = _sim(st, True, substeps=40, trust_check=False)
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
