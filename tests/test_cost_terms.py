"""The tuning cost's smooth terms and the bounded set-points (docs/tuning.md): valve activity, target
excess and the selectable power against central differences; the scaled-sigmoid map; config
errors naming the field; the default trajectory unchanged; best_gains.json rerunning the
tuned set-points."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcool as jc
from jaxcool.controllers._backstepping_paper import BacksteppingPaper, backstepping_paper_law
from jaxcool.setup import load_gains_file, resolve, scenario_params
from jaxcool.tuning import (
    ConfigError,
    CostWeights,
    Data,
    Problem,
    build,
    cost_terms,
    objective,
    parse_config,
    run_tune,
)
from jaxcool.tuning._problem import bounded_coordinate, bounded_value

jax.config.update("jax_enable_x64", True)

TUNE = ("K_e", "K_r", "K_f", "omega_po", "T_vro")
BOUNDS = {"omega_po": (20.0, 100.0), "T_vro": (315.0, 319.5)}


def _problem(duration=1.0):
    ctrl = jc.get_controller("backstepping")
    sc = dataclasses.replace(jc.get_scenario("paper-test2"), duration=duration,
                             settle=duration / 4)  # fmt: skip
    params = scenario_params(jc.bench(), sc)
    base = dataclasses.replace(ctrl.default_gains(), omega_po=40.0)
    prob = Problem(plant=jc.get_plant("hydraulic"), controller=ctrl,
                   sim=jc.SimConfig(save_every=10), tune=TUNE, bounded=tuple(BOUNDS))  # fmt: skip
    data = Data(params=params, scenarios=(sc,), scenario_weights=jnp.ones(1),
                base_gains=jax.tree_util.tree_map(jnp.asarray, base),
                bounds={k: (jnp.asarray(lo), jnp.asarray(hi)) for k, (lo, hi) in BOUNDS.items()})
    return prob, data


#: The metrics behind the new smooth terms: valve activity, target excess, the two new powers.
NEW_TERMS = ("valve_activity_per_s2", "target_excess", "p_motoring_W", "p_supply_W")


def test_new_cost_terms_match_central_differences():
    """Each new term's metric, reverse mode through the checkpointed scan (noise on, fixed key,
    float64, 1 s of paper-test2) against central differences in the tuning coordinates (log
    gains and the set-points' logits): relative error below 1e-4 on every coordinate whose
    sensitivity is at least 1e-4 of the largest, below 1e-4 of the largest on the rest. (The
    cost is linear in them: ``cost_terms``.)"""
    prob, data = _problem()
    key = jax.random.PRNGKey(3)
    th = prob.theta(data.base_gains, data.bounds)
    w = CostWeights(power=0.5, valve=0.1, excess=1.0)

    def terms(t):
        m = objective(prob, t, w, key, data)[1]["scenarios"][0]
        return jnp.stack([m[k] for k in NEW_TERMS])

    f = jax.jit(terms)
    jac = np.asarray(jax.jit(jax.jacrev(terms))(th))  # [term, coordinate]
    h = 1e-5
    fd = np.stack([(f(th.at[i].add(h)) - f(th.at[i].add(-h))) / (2 * h)
                   for i in range(th.shape[0])], axis=1)  # fmt: skip
    assert np.all(np.asarray(f(th)) > 0)
    for name, g, d in zip(NEW_TERMS, jac, fd, strict=True):
        assert np.all(np.isfinite(g)) and np.max(np.abs(g)) > 0, (name, g)
        big = np.abs(d) >= 1e-4 * np.max(np.abs(d))
        np.testing.assert_allclose(g[big], d[big], rtol=1e-4, atol=0, err_msg=name)
        np.testing.assert_allclose(g, d, rtol=0, atol=1e-4 * np.max(np.abs(d)), err_msg=name)


def test_sigmoid_map_respects_its_bounds_and_round_trips():
    lo, hi = 14.7, 110.6
    z = jnp.linspace(-40.0, 40.0, 801)
    v = bounded_value(z, lo, hi)
    assert float(v.min()) >= lo and float(v.max()) <= hi
    assert np.all(np.diff(np.asarray(v)) >= 0)  # monotone
    inner = jnp.linspace(-12.0, 12.0, 97)
    np.testing.assert_allclose(bounded_coordinate(bounded_value(inner, lo, hi), lo, hi), inner,
                               rtol=0, atol=1e-9)  # fmt: skip
    # the gradient never vanishes inside and stays finite far out
    dv = jax.vmap(jax.grad(lambda s: bounded_value(s, lo, hi)))(z)
    assert np.all(np.isfinite(dv)) and float(dv[400]) == pytest.approx((hi - lo) / 4)
    # the problem's coordinates: log for the gains, logit for the set-points, both ways
    prob, data = _problem()
    g = dataclasses.replace(data.base_gains, K_e=jnp.asarray(9000.0), omega_po=jnp.asarray(33.0),
                            T_vro=jnp.asarray(318.2))  # fmt: skip
    back = prob.gains(prob.theta(g, data.bounds), data.base_gains, data.bounds)
    for name in TUNE:
        assert float(getattr(back, name)) == pytest.approx(float(getattr(g, name)), rel=1e-12)


def _cfg(**over):
    d = {"run": {"controller": "backstepping"},
         "scenario": [{"name": "paper-test2", "duration": 1.0}],
         "gains": {"tune": ["K_e", "omega_po", "T_vro"]}}  # fmt: skip
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v}
    return d


@pytest.mark.parametrize("over,match", [
    ({"cost": {"power_metric": "p_shaft"}}, r"cost\.power_metric = 'p_shaft'.*p_sys"),
    ({"cost": {"P_ref_W": "first"}}, r"cost\.P_ref_W = 'first'.*initial"),
    ({"cost": {"e_ref_K": 0.0}}, r"cost\.e_ref_K = 0"),
    ({"cost": {"valve": -1.0}}, r"cost\.valve = -1"),
    ({"cost": {"valve_rate_ref_per_s": 0.0}}, r"cost\.valve_rate_ref_per_s = 0"),
    ({"cost": {"excess": float("nan")}}, r"cost\.excess = nan"),
    ({"cost": {"rms": 0.0, "power": 0.0}}, r"cost: rms, peak, power, valve, excess are all 0"),
    ({"gains": {"tune": ["K_e"], "bounds": {"T_vro": [319.0]}}}, r"gains\.bounds\.T_vro = \[319"),
    ({"gains": {"tune": ["K_e"], "bounds": {"T_vro": [319.0, 318.0]}}}, r"lo < hi"),
    ({"gains": {"tune": ["K_e"], "bounds": {"T_vr": [1.0, 2.0]}}}, r"gains\.bounds.*T_vr"),
    ({"gains": {"tune": ["K_e"], "engine_dT_max_K": 0.0}}, r"gains\.engine_dT_max_K = 0"),
    # bounds of a gain that is not tuned would be ignored: refused
    ({"gains": {"tune": ["K_e"], "bounds": {"K_r": [1e3, 1e4]}}},
     r"t\.toml: gains\.bounds\.K_r = \[1000.0, 10000.0\]: K_r is not tuned"),
])
def test_cost_and_bound_errors_name_the_field(over, match):
    with pytest.raises(ConfigError, match=match):
        parse_config(_cfg(**over), source="t.toml")


@pytest.mark.parametrize("gains,match", [
    # below the engine-dT bound: 12 kW / (M1 101.9 W/(K rad/s) * 8 K) = 14.7 rad/s
    ({"bounds": {"omega_po": [10.0, 60.0]}}, r"t\.toml: gains\.bounds\.omega_po = \[10, 60\].*14\.72"),
    # above the pump's hardware limit (its supply drives it to 110.6 rad/s)
    ({"bounds": {"omega_po": [20.0, 140.0]}}, r"gains\.bounds\.omega_po.*110\.6"),
    ({"initial": {"T_vro": 319.8}}, r"gains\.initial\.T_vro = 319\.8: outside the bounds \(316, 319\.5\)"),
])
def test_set_point_bounds_are_checked_against_the_physics(gains, match):
    cfg = parse_config(_cfg(gains=gains), source="t.toml")
    with pytest.raises(ConfigError, match=match):
        build(cfg)


def test_set_points_as_gains_keep_the_default_trajectory_bit_identical():
    """T_vro and omega_po are gains now: the default (T_vro = 317 K, omega_po = 0: the
    scenario's) runs the law of the static setting it replaces, and naming the scenario's
    omega_po explicitly changes no bit of the trajectory; the accumulator's new sums never
    feed back."""
    study = resolve(scenario="paper-test2", duration=4.0)
    plant, ctrl, params, gains, sc = study.loop
    assert float(gains.T_vro) == BacksteppingPaper().T_vro and float(gains.omega_po) == 0.0
    key = jax.random.PRNGKey(1)
    a = jc.simulate(plant, ctrl, params, gains, sc, key, study.sim)
    b = jc.simulate(plant, ctrl, params,
                    dataclasses.replace(gains, omega_po=jnp.asarray(sc.omega_po),
                                        T_vro=jnp.asarray(317.0)), sc, key, study.sim)
    for x, y in zip(jax.tree_util.tree_leaves((a.state, a.command, a.info)),
                    jax.tree_util.tree_leaves((b.state, b.command, b.info)), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # the thermal layer is the published law at its static default T_vro
    meas = jc.Measurement(T_e=322.4, T_r=319.0, T_inf=300.0, omega_p=40.0, omega_f=80.0,
                          P_Lp=2e6, P_Lf=4e6)  # fmt: skip
    ref = jc.Reference(T_ed=322.0)
    _, _, info = ctrl(0.0, meas, ref, ctrl.init_state(params, gains, jnp.float64), params,
                      gains, 5e-3)  # fmt: skip
    th = backstepping_paper_law(meas, ref, params, jc.controllers.BacksteppingGains(
        K_e=gains.K_e, K_r=gains.K_r, K_p=gains.K_p, K_f=gains.K_f), BacksteppingPaper())
    assert float(info.signals["T_vr"]) == float(th.T_vr)
    assert float(info.signals["F"]) == float(th.F)
    # with the new weights at 0 the cost is the old formula, bit for bit
    m = jc.metrics(a)
    w = CostWeights(rms=1.0, peak=0.5, power=0.7)
    t = cost_terms(a, w)
    assert float(t["valve"]) == 0.0 and float(t["excess"]) == 0.0
    assert float(sum(t.values())) == float(m["rms_error_settled_K"] / 1.0 + 0.5 * m["soft_peak_K"]
                                           / 1.0 + 0.7 * m["p_sys_W"] / 200.0)  # fmt: skip


def test_valve_metrics_count_the_applied_openings():
    """The travel is sum |dX| of the applied openings between samples, the activity the mean
    of (dX/dt)^2: recomputed from a run saved at every sample."""
    study = resolve(scenario="paper-test2", duration=1.0, sim={"save_every": 1})
    tr = jc.simulate(*study.loop, jax.random.PRNGKey(0), study.sim)
    m = jc.metrics(tr)
    dt = study.sim.control_dt
    dXp, dXf = np.diff(np.asarray(tr.command.X_p)), np.diff(np.asarray(tr.command.X_f))
    assert float(m["valve_travel_f_per_s"]) == pytest.approx(np.abs(dXf).sum() / 1.0, rel=1e-12)
    assert float(m["valve_travel_p_per_s"]) == pytest.approx(np.abs(dXp).sum() / 1.0, rel=1e-12)
    act = ((dXp**2).sum() + (dXf**2).sum()) / (dXp.size + 1) / dt**2
    assert float(m["valve_activity_per_s2"]) == pytest.approx(act, rel=1e-12)
    assert float(m["valve_travel_f_per_s"]) > 0
    # the target excess is the mean of what the controller reported
    ex = np.asarray(tr.info.signals["target_excess"])
    assert float(m["target_excess"]) == pytest.approx(ex.mean(), rel=1e-12)


@pytest.mark.slow  # ~90-120 s (a 2-step tuning); the --gains rerun of a tuned file stays in the
# default run (test_cli.py::test_gains_file_runs_the_tuned_controller, test_bundled_tuning.py)
def test_tuned_set_points_land_in_best_gains_and_rerun(tmp_path):
    """A tuning of K_e and both set-points (references "initial": J = 1 + lambda at the
    start) writes them to best_gains.json; `--gains FILE`'s loader and the setup rerun them
    and reproduce the summary's |eta_ess| on the evaluation key."""
    cfg = parse_config(_cfg(
        run={"iterations": 2, "checkpoint_every": 2},
        cost={"power": 0.5, "P_ref_W": "initial", "e_ref_K": "initial", "valve": 0.01,
              "excess": 1.0},
        sim={"save_every": 10}))  # fmt: skip
    s = run_tune(cfg, tmp_path, progress=False, plots=False)
    m0 = s["initial_metrics"]["paper-test2"]
    assert s["J_initial"] == pytest.approx(
        1.0 + 0.5 + 0.01 * m0["valve_activity_per_s2"] + m0["target_excess"], rel=1e-9)
    assert s["references"]["P_ref_W"] == pytest.approx(m0["p_sys_W"], rel=1e-12)
    f = load_gains_file(tmp_path / "best_gains.json")
    assert 316.0 < f.gains["T_vro"] < 319.5 and 14.7 < f.gains["omega_po"] < 110.6
    assert f.gains["omega_po"] != 40.0  # tuned away from the scenario's
    study = resolve(scenario="paper-test2", duration=1.0, gains=f.gains,
                    sim={"save_every": 10})  # fmt: skip
    key = jax.random.split(jax.random.PRNGKey(cfg.seed + 10_000), 1)[0]
    tr = jc.simulate(*study.loop, key, study.sim)
    assert float(jc.metrics(tr)["eta_ess_K"]) == pytest.approx(
        s["metrics"]["paper-test2"]["eta_ess_K"], rel=1e-9)
    assert json.loads((tmp_path / "best_gains.json").read_text())["gains"] == f.gains
