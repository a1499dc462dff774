"""The simulator: against SciPy, batched == looped, jit == no jit, no recompilation, float32."""

import dataclasses

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcool as jc
from jaxcool.controllers import ConstantGains

from .helpers import run


def test_matches_scipy_radau_open_loop():
    """Same vector field, same open-loop command (held per 5 ms sample): Radau at rtol 1e-10
    solved sample by sample agrees with the simulator's RK4 (default sub-step) to 1e-7 K on the
    temperatures and 2e-5 relative on speeds and pressures, over 2 s of paper-fig3: the fan
    spins up from rest with P_Lf near P_S, where the pressure mode is at its stiffest (|lambda
    dt| ~ 2, RK4's worst accuracy; the largest errors fall in the first
    0.15 s); it then decays, below 1e-9 from 1.5 s on (held there: the last 0.5 s)."""
    from scipy.integrate import solve_ivp

    from jaxcool import Disturbance

    p = jc.bench()
    scen = dataclasses.replace(jc.get_scenario("paper-fig3"), duration=2.0)
    plant, ctrl = jc.get_plant("hydraulic"), jc.get_controller("open-loop")
    gains = ctrl.default_gains()
    tr = jc.simulate(plant, ctrl, p, gains, scen, jax.random.PRNGKey(0),
                     jc.SimConfig(noise=False, save_every=1))
    state0 = plant.init_state(p, scen.init, jnp.float64)
    flat0, unravel = jax.flatten_util.ravel_pytree(state0)

    @jax.jit
    def rhs(t, y, Xp, Xf):
        d = Disturbance(*scen.disturbances(t))
        dx, _ = plant.vector_field(t, unravel(y), jc.Command(Xp, Xf), p, d)
        return jax.flatten_util.ravel_pytree(dx)[0]

    jac = jax.jit(jax.jacfwd(rhs, argnums=1))
    y = np.asarray(flat0)
    atol = np.maximum(np.abs(y), 1.0) * 1e-11  # per component: temperatures, speeds, pressures
    Ts, n = 5e-3, 400
    ys = [y]
    for k in range(n - 1):
        Xp, Xf = float(gains.X_p(k * Ts)), float(gains.X_f(k * Ts))
        sol = solve_ivp(lambda t, y: np.asarray(rhs(t, y, Xp, Xf)), (k * Ts, (k + 1) * Ts), y,
                        method="Radau", rtol=1e-10, atol=atol,
                        jac=lambda t, y: np.asarray(jac(t, y, Xp, Xf)))
        y = sol.y[:, -1]
        ys.append(y)
    ref = jax.vmap(unravel)(jnp.asarray(np.array(ys)))
    assert np.max(np.abs(np.asarray(ref.dT_e - tr.state.dT_e))) < 1e-7
    for name in ("omega_p", "omega_f", "P_Lp", "P_Lf"):
        a, b = np.asarray(getattr(tr.state, name)), np.asarray(getattr(ref, name))
        assert np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0)) < 2e-5, name
        assert np.max(np.abs(a - b)[300:] / np.maximum(np.abs(b), 1.0)[300:]) < 1e-9, name


def _batch_params(B):
    p = jc.bench()
    p = jax.tree_util.tree_map(lambda x: jnp.full((B,), x), p)
    scale = jnp.linspace(0.8, 1.2, B)
    return dataclasses.replace(p, C_e=p.C_e * scale, M2=p.M2 * scale[::-1])


def test_vmap_equals_loop():
    B = 3
    pb = _batch_params(B)
    keys = jax.random.split(jax.random.PRNGKey(3), B)
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=5.0)
    plant, ctrl = jc.get_plant("hydraulic"), jc.get_controller("constant")
    g = ctrl.default_gains()
    cfg = jc.SimConfig(noise=True, save_every=10)
    batched = jax.vmap(lambda p, k: jc.simulate(plant, ctrl, p, g, scen, k, cfg))(pb, keys)
    for i in range(B):
        pi = jax.tree_util.tree_map(lambda x: x[i], pb)
        one = jc.simulate(plant, ctrl, pi, g, scen, keys[i], cfg)
        for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(batched), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b)[i], rtol=1e-12, atol=1e-12)


def test_jit_equals_disable_jit():
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=0.02)
    a = run("hydraulic", scen, noise=True, save_every=2, substeps=4)
    with jax.disable_jit():
        b = run("hydraulic", scen, noise=True, save_every=2, substeps=4)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-10, atol=1e-9)


def test_no_recompile_with_new_values():
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=0.5)
    plant, ctrl = jc.get_plant("hydraulic"), jc.get_controller("constant")
    cfg = jc.SimConfig(save_every=10)
    p = jc.bench()
    jc.simulate(plant, ctrl, p, ctrl.default_gains(), scen, jax.random.PRNGKey(0), cfg)
    n0 = jc.simulate._cache_size()
    p2 = dataclasses.replace(p, C_e=4.0e4, pump=dataclasses.replace(p.pump, J=1e-4))
    scen2 = dataclasses.replace(scen, Q_in=dataclasses.replace(scen.Q_in, values=np.array([9e3, 9e3])))
    jc.simulate(plant, ctrl, p2, ConstantGains(0.2, 0.3), scen2, jax.random.PRNGKey(5), cfg)
    assert jc.simulate._cache_size() == n0


@pytest.mark.slow  # ~115 s; test_solvers.py::test_float32_within_0p05_K_of_float64 stays in the default run
def test_float32_tracks_float64_on_paper_test2():
    """A float32 run of paper-test2 (noise off) stays within 0.05 K of the float64 run."""
    p = jc.bench()
    scen = jc.get_scenario("paper-test2")
    a = run("hydraulic", scen, params=p, save_every=100)
    b = run("hydraulic", scen, params=jc._params.cast(p, jnp.float32), save_every=100)
    assert b.T_e.dtype == jnp.float32 and a.T_e.dtype == jnp.float64
    assert np.max(np.abs(np.asarray(b.T_e, float) - np.asarray(a.T_e))) < 0.05


def test_decimation_keeps_metrics_exact():
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=20.0)
    a = jc.metrics(run("hydraulic", scen, save_every=1))
    b = jc.metrics(run("hydraulic", scen, save_every=37))  # 4000 samples: a remainder block
    for k in a:
        np.testing.assert_allclose(float(a[k]), float(b[k]), rtol=1e-12, atol=1e-12)


def test_status_reports_nonfinite_and_freezes():
    """An unstable open-loop paper plant (constant X far from equilibrium) runs away; the
    trajectory reports where it stopped being finite instead of returning NaN silently."""
    p = jc.bench()
    p = dataclasses.replace(p, fan=dataclasses.replace(p.fan, J=1e-9))
    tr = run("paper", jc.get_scenario("paper-test2"), duration=5.0, params=p,
             gains=ConstantGains(0.0, 1.0))
    st = jc.status(tr)
    assert not bool(st["sound"]) and int(st["outcome"]) in (jc.Outcome.NONFINITE,
                                                             jc.Outcome.OUT_OF_BOUNDS)
    assert int(st["first_bad_sample"]) >= 0
    leaves = jax.tree_util.tree_leaves(tr.final_state)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in leaves)


def test_noise_is_reproducible_and_per_sample():
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=1.0)
    a = run("hydraulic", scen, noise=True, save_every=1, key=7)
    b = run("hydraulic", scen, noise=True, save_every=1, key=7)
    c = run("hydraulic", scen, noise=True, save_every=1, key=8)
    np.testing.assert_array_equal(np.asarray(a.meas.T_e), np.asarray(b.meas.T_e))
    assert not np.allclose(np.asarray(a.meas.T_e), np.asarray(c.meas.T_e))
    # The noise rides on the lagged sensor's reading (bench: tau_T = 2.5 s), not on T_e itself.
    p = jc.bench()
    resid = np.asarray(a.meas.T_e - (a.state.sensor.T_e + p.T_ref))
    assert 0.03 < resid.std() < 0.06  # sigma = sqrt(1e-5 / 5e-3) = 0.0447 K
    # The pressure transducers' own white noise, sigma_P (bench: 10 kPa).
    resid_P = np.asarray(a.meas.P_Lp - a.state.P_Lp)
    assert 0.8 * p.sensor.sigma_P < resid_P.std() < 1.2 * p.sensor.sigma_P
    quiet = run("hydraulic", scen, noise=False, save_every=1, key=7)
    np.testing.assert_array_equal(np.asarray(quiet.meas.P_Lp), np.asarray(quiet.state.P_Lp))


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_dtype_follows_inputs(dtype):
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=0.5)
    tr = run("hydraulic+valves", scen, params=jc._params.cast(jc.bench(), dtype))
    assert tr.T_e.dtype == dtype and tr.state.valve_p.x.dtype == dtype
