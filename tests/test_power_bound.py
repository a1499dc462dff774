"""jaxcool.steady: the steady operating points are the plant's steady states, the least power
is the least over the reachable points, and a simulation holding a point measures its power."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcool as jc
from jaxcool import steady

PLANT = jc.get_plant("hydraulic")
PARAMS = jc.cast(jc.bench(), jnp.float64)
DIST = jc.Disturbance(Q_in=jnp.float64(12e3), Q_o=jnp.float64(0.0), T_inf=jnp.float64(300.0))


_POINT = jax.jit(lambda d, a, b: steady.operating_point(PLANT, PARAMS, d, a, b))
_LEAST = jax.jit(lambda d, lo, hi: steady.least_power(PLANT, PARAMS, d, lo, hi))


def _point(omega_p, omega_f, dist=DIST):
    return _POINT(dist, jnp.float64(omega_p), jnp.float64(omega_f))


@pytest.mark.parametrize("speeds", [(42.0, 154.0), (25.0, 190.0), (90.0, 120.0)])
def test_operating_point_is_a_steady_state(speeds):
    pt = _point(*speeds)
    assert bool(pt.feasible)
    assert float(pt.residual) < 1e-10  # every rate, scaled by the state's size, per second
    d, _ = PLANT.vector_field(0.0, pt.state, pt.command, PARAMS, DIST)
    assert abs(float(d.dT_e)) < 1e-10 and abs(float(d.omega_f)) < 1e-8
    assert float(pt.state.omega_p) == pytest.approx(speeds[0], rel=1e-9)
    # the heat balance of eq. (1) at rest: the coolant carries Q_in across T_e - T_r
    carried = PARAMS.M1 * pt.state.omega_p * (pt.state.dT_e - pt.state.dT_r)
    assert float(carried) == pytest.approx(12e3, rel=1e-9)


def test_simulation_holding_the_point_measures_its_power():
    """Start the plant at the point, hold its openings: nothing moves and P_sys is its power
    (to 1e-6: the fast states start exactly at rest, so only rounding and RK4 remain)."""
    pt = _point(45.0, 160.0)
    T_ref = float(PARAMS.T_ref)
    sc = jc.scenario_from_dict({
        "duration": 1.0, "Q_in": 12e3, "Q_o": 0.0, "T_inf": 300.0, "T_ed": 322.0,
        "initial": {"T_e": T_ref + float(pt.state.dT_e), "T_r": T_ref + float(pt.state.dT_r),
                    "omega_p": float(pt.state.omega_p), "omega_f": float(pt.state.omega_f)}})
    ctrl = jc.get_controller("constant")
    gains = type(ctrl.default_gains())(X_p=pt.command.X_p, X_f=pt.command.X_f)
    traj = jc.simulate(PLANT, ctrl, PARAMS, gains, sc, jax.random.PRNGKey(0),
                       jc.SimConfig(noise=False))
    m = jc.metrics(traj)
    assert float(m["p_sys_W"]) == pytest.approx(float(pt.power), rel=1e-6)
    end = traj.final_state
    assert abs(float(end.dT_e - pt.state.dT_e)) < 1e-6
    assert abs(float(end.omega_f - pt.state.omega_f)) < 1e-6


def _least(T_lo, T_hi, dist=DIST):
    return _LEAST(dist, jnp.float64(T_lo), jnp.float64(T_hi))


def test_least_power_falls_as_the_band_widens_and_sits_at_its_hot_edge():
    e = jnp.asarray([0.0, 0.2, 0.5, 1.0, 2.0])
    best = jax.vmap(_LEAST, in_axes=(None, 0, 0))(DIST, 322.0 - e, 322.0 + e)
    P = np.asarray(best.power)
    assert np.all(np.diff(P) < 0.0), P
    # no ram air: the least power runs the engine at the band's hot edge
    np.testing.assert_allclose(np.asarray(best.T_e), 322.0 + np.asarray(e), atol=1e-6)


def test_least_power_is_the_least_over_an_independent_grid():
    """No point of a 2-D grid of reachable speeds inside the band beats the search (its fine
    step is ~0.02 rad/s in pump speed; the grid's is ~2 rad/s)."""
    best = _least(321.5, 322.5)
    top_p, top_f = (float(v) for v in steady.speed_limits(PARAMS))
    wp, wf = np.meshgrid(np.linspace(20.0, top_p, 40), np.linspace(100.0, top_f, 50))
    pts = jax.jit(jax.vmap(lambda a, b: steady.operating_point(PLANT, PARAMS, DIST, a, b)))(
        jnp.asarray(wp.ravel()), jnp.asarray(wf.ravel()))
    T_e = np.asarray(pts.state.dT_e) + float(PARAMS.T_ref)
    inside = (T_e >= 321.5) & (T_e <= 322.5) & np.asarray(pts.feasible)
    assert inside.sum() > 20  # the grid does cross the band
    assert float(best.power) <= float(np.min(np.asarray(pts.power)[inside])) + 1e-9


def test_a_band_no_reachable_point_holds_is_infeasible():
    hot = jc.Disturbance(Q_in=jnp.float64(40e3), Q_o=jnp.float64(0.0), T_inf=jnp.float64(300.0))
    best = _least(321.0, 323.0, hot)  # the radiator rejects ~15 kW at 322 K at full speeds
    assert not bool(best.feasible)
    assert np.isinf(float(best.power))


def test_other_plants_are_refused_by_name():
    with pytest.raises(ValueError, match="hydraulic\\+valves"):
        steady.operating_point(jc.get_plant("hydraulic+valves"), PARAMS, DIST, 40.0, 150.0)
