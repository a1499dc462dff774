"""The bundled vehicle tuning (tuning/paper-test2-vehicle.toml) and the result committed from it
(experiments/results/tuning/best_gains.json): the config loads and asks for what the issue
asks of it, the committed file belongs to it, and its gains, run again through the path of
`jaxcool simulate --gains`, give back the metrics the tune recorded for them."""

import json
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxcool as jc
from jaxcool.setup import load_gains_file
from jaxcool.tuning import load_config

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "tuning" / "paper-test2-vehicle.toml"
BEST = ROOT / "experiments" / "results" / "tuning" / "best_gains.json"
#: What the tune records per scenario that a single simulation's ``metrics`` also reports.
RERUN_KEYS = ("eta_ess_K", "rms_error_settled_K", "p_sys_W", "saturation_fraction",
              "valve_travel_f_per_s", "valve_travel_p_per_s", "target_excess")


def test_vehicle_config_loads_with_conditioning_setpoints_and_robust_cost():
    cfg = load_config(CFG)
    assert cfg.controller == "backstepping" and cfg.noise
    assert {"K_e", "K_r", "K_p", "K_f", "tau_T", "rate_p", "rate_f", "K_Ie", "omega_po",
            "T_vro"} <= set(cfg.tune)
    assert cfg.cost["valve"] > 0 and cfg.cost["excess"] > 0 and cfg.cost["power"] > 0
    # the 5 s lag of the target's check, and the fan valve's flow gain at -20 % and +20 %
    w = jc.bench().fan.w
    assert 5.0 in cfg.average_over["sensor.tau_T"]
    np.testing.assert_allclose(sorted(cfg.average_over["fan.w"]), [0.8 * w, 1.2 * w])


def test_robust_vehicle_config_builds_on_the_vehicle_config_and_its_start():
    """tuning/robust-vehicle.toml with the vehicle config (as the README's command runs it):
    the spec samples what the vehicle config's average_over grid names, so the grid goes
    with a notice; the risk batch is fresh per step with the controller on the nominal model;
    the start is the committed nominal-tuned gains, and the committed robust-tuned file holds
    the same tuned parameters."""
    from jaxcool.tuning import build, load_robust

    rs = load_robust(ROOT / "tuning" / "robust-vehicle.toml")
    assert rs.controller_model == "nominal" and rs.samples >= 2
    assert set(load_config(CFG).average_over) <= set(rs.spec.names)
    setup = build(load_config(CFG), robust=rs)
    assert setup.data.variants is None
    assert any("not used with --robust" in n for n in setup.notices)
    best = json.loads(BEST.read_text())["gains"]
    start = setup.gains_dict(setup.theta0[0])
    for k in setup.problem.tune:
        assert start[k] == pytest.approx(best[k], rel=1e-9), k
    robust = json.loads((ROOT / "experiments" / "results" / "robust" /
                         "robust_best_gains.json").read_text())  # fmt: skip
    assert robust["tuned"] == list(setup.problem.tune) and robust["robust"]["samples"] == rs.samples


def test_committed_best_gains_come_from_the_vehicle_config():
    best = json.loads(BEST.read_text())
    cfg = load_config(CFG)
    assert best["controller"] == cfg.controller and best["plant"] == cfg.plant
    assert best["tuned"] == list(cfg.tune)
    assert set(best["metrics"]) == {s.name for s in cfg.scenarios}
    f = load_gains_file(BEST)  # the loader of `simulate --gains`
    assert f.controller == "backstepping" and set(cfg.tune) <= set(f.gains)


@pytest.mark.slow  # four 240 s runs of the tuned law: ~1-2 min on 2 cores
def test_committed_best_gains_rerun_the_recorded_metrics():
    """Each plant set of ``cost.average_over``, simulated with the file's gains as
    `simulate --gains` resolves them, the controller on the nominal model (as in the tune),
    on the tune's evaluation noise: the mean of each metric over the sets is the recorded one."""
    cfg = load_config(CFG)
    best = json.loads(BEST.read_text())
    (spec,) = cfg.scenarios
    recorded = best["metrics"][spec.name]
    gains = load_gains_file(BEST).gains
    key = jax.random.split(jax.random.PRNGKey(cfg.seed + 10_000), cfg.noise_keys)[0]
    assert cfg.noise_keys == 1
    nominal = jc.resolve(cfg.plant, cfg.controller, cfg.params, spec.name, gains=gains,
                         duration=spec.duration, settle=spec.settle)
    paths = list(cfg.average_over)
    combos = np.array(np.meshgrid(*cfg.average_over.values(), indexing="ij")).reshape(len(paths), -1).T
    runs = []
    for combo in combos:
        study = jc.resolve(cfg.plant, cfg.controller, cfg.params, spec.name, gains=gains,
                           overrides=dict(zip(paths, map(float, combo), strict=True)),
                           duration=spec.duration, settle=spec.settle,
                           sim={"noise": cfg.noise, "soft_peak_tau": cfg.peak_tau_K})
        plant, controller, params, g, scenario = study.loop
        traj = jc.simulate(plant, controller, params, g, scenario, key, study.sim,
                           controller_params=nominal.params)
        assert bool(jc.status(traj)["finite"])
        runs.append({k: float(v) for k, v in jc.metrics(traj).items() if k in RERUN_KEYS})
    for k in RERUN_KEYS:
        np.testing.assert_allclose(np.mean([r[k] for r in runs]), recorded[k], rtol=1e-6,
                                   atol=1e-12, err_msg=k)


def test_bundled_test1_gains_are_the_vehicle_tuning_and_load_for_their_controller():
    """tuning/gains/paper-test1-backstepping.json (Fig. 4's tuned row in `jaxcool reproduce
    test1`) holds exactly the committed vehicle tuning's gains, for the controller and plant it
    was tuned on, and every name and sign is one the controller accepts."""
    from jaxcool.reproduce import GAINS_DIR, TEST1_GAINS, bundled_gains
    from jaxcool.setup import resolve_gains

    f, best = bundled_gains(TEST1_GAINS), load_gains_file(BEST)
    assert (GAINS_DIR / TEST1_GAINS).is_file()
    assert (f.controller, f.plant) == (best.controller, best.plant) == ("backstepping",
                                                                        "hydraulic")
    assert f.gains == best.gains
    resolve_gains(jc.get_controller(f.controller), f.gains)


#: Table 3's tuned baselines (`jaxcool reproduce table3`): file -> the config that made it.
TABLE3_FILES = {"paper-test2-pid.json": "paper-test2-vehicle-pid.toml",
                "paper-test2-pwm.json": "paper-test2-vehicle-pwm.toml"}


@pytest.mark.parametrize("name", sorted(TABLE3_FILES))
def test_table3_gains_load_through_the_gains_path_and_say_how_they_were_made(name):
    """Each baseline's file loads as `simulate --gains` loads it, for the controller its config
    tunes, with every tuned gain in it; it records the config, the command and the 600 s
    paper-test2 metrics that reproduce's tuned row reports."""
    from jaxcool.reproduce import GAINS_DIR, TABLE3_GAINS, bundled_gains
    from jaxcool.setup import resolve_gains

    f, doc = bundled_gains(name), json.loads((GAINS_DIR / name).read_text())
    cfg = load_config(ROOT / "tuning" / TABLE3_FILES[name])
    assert TABLE3_GAINS[cfg.controller] == name
    assert (f.controller, f.plant) == (cfg.controller, cfg.plant)
    assert set(cfg.tune) <= set(f.gains) and doc["tuning"]["config"] == f"tuning/{TABLE3_FILES[name]}"
    resolve_gains(jc.get_controller(f.controller), f.gains)
    # the same cost, cut and robustness average as the backstepping's vehicle tuning
    vehicle = load_config(CFG)
    assert cfg.cost == vehicle.cost and cfg.average_over == vehicle.average_over
    assert [(s.name, s.duration, s.settle) for s in cfg.scenarios] == [
        (s.name, s.duration, s.settle) for s in vehicle.scenarios]
    assert {"eta_ess_K", "p_sys_W"} <= set(doc["paper_test2"]["metrics"])


@pytest.mark.slow  # one 600 s run per file: ~1 min each on 2 shared cores
@pytest.mark.parametrize("name", sorted(TABLE3_FILES))
def test_table3_gains_rerun_their_recorded_metrics(name, tmp_path):
    """`jaxcool simulate --scenario paper-test2 --gains tuning/gains/FILE` gives back the
    metrics the file records."""
    from jaxcool.cli import main
    from jaxcool.reproduce import GAINS_DIR

    doc = json.loads((GAINS_DIR / name).read_text())
    rec = doc["paper_test2"]
    assert rec["command"] == f"jaxcool simulate --scenario paper-test2 --gains tuning/gains/{name}"
    assert main(["simulate", "--scenario", "paper-test2", "--gains", str(GAINS_DIR / name),
                 "--out", str(tmp_path / "run"), "--no-progress"]) == 0
    got = json.loads((tmp_path / "run" / "metrics.json").read_text())
    for k, v in rec["metrics"].items():
        np.testing.assert_allclose(got[k], v, rtol=1e-6, atol=1e-12, err_msg=k)


def test_reproduce_table3_runs_each_tuned_row_with_its_bundled_gains(tmp_path, monkeypatch):
    """study_table3 runs every controller with its defaults and with its TABLE3_GAINS file
    (the gains passed as that file holds them), and reports one row for each, with the
    orderings of both sets; the closed loops themselves are stubbed (the full study is
    `jaxcool reproduce table3`, ~10 min)."""
    import jaxcool.reproduce as rp

    calls = []

    def fake_run(plant, controller, scenario, params=None, gains=None, opts=None, **kw):
        calls.append((plant, controller, gains, kw.get("setting")))
        i = len(calls)
        m = {"eta_ess_K": 0.1 * i, "p_sys_W": 100.0 + i, "p_pump_W": 50.0, "p_fan_W": 50.0 + i}
        t = np.arange(0.0, 600.0, 0.5)
        return {"metrics": m, "sound": True, "t": t, "settle": 150.0, "T_e": 322.0 + 0 * t,
                "T_ed": 322.0 + 0 * t, "omega_f": 150.0 + 0 * t}

    monkeypatch.setattr(rp, "run_case", fake_run)
    monkeypatch.setattr(rp, "plot_study", lambda *a, **k: None)
    lines, res = rp.study_table3(tmp_path)
    for name, file in rp.TABLE3_GAINS.items():
        g = rp.bundled_gains(file).gains
        assert ("hydraulic", name, g, None) in calls
        assert ("hydraulic", name, None, None) in calls
        assert sum(line.startswith(f"| {name} | tuned, `{file}` |") for line in lines) == 1
        assert res["tuned"][name]["gains"] == file
    w = rp.bundled_gains(rp.TABLE3_GAINS["backstepping"]).gains["omega_po"]
    assert ("hydraulic", "pid", rp.bundled_gains(rp.TABLE3_GAINS["pid"]).gains,
            {"omega_pump": w}) in calls
    assert len(calls) == rp.RUNS["table3"]  # the progress bar's length
    text = "\n".join(lines)
    assert "Ordering with the default gains" in text and "Ordering with each controller tuned" in text
    assert "by construction" in text


def test_front_config_is_the_vehicle_tuning_without_its_robustness_average():
    """tuning/pareto-vehicle.toml tunes tuning/paper-test2-vehicle-front.toml, which is the
    bundled vehicle tuning but for what docs/tuning.md ("The vehicle's front") says differs:
    no average_over, 10 steps, a first step of 0.2; lambdas reach past ~45, where the
    least-power bound's slope says running hotter starts to pay."""
    import dataclasses

    from jaxcool.tuning._pareto import load_pareto_config

    spec = load_pareto_config(ROOT / "tuning" / "pareto-vehicle.toml")
    (front,) = spec.configs
    base = load_config(CFG)
    assert front.average_over == {} and base.average_over
    assert (front.iterations, front.learning_rate) == (10, 0.2)
    same = dataclasses.replace(front, average_over=base.average_over, iterations=base.iterations,
                               learning_rate=base.learning_rate, source=base.source)
    assert same == base
    assert min(spec.lambdas) <= base.cost["power"] and max(spec.lambdas) > 45.0


def test_cheap_end_config_is_the_front_config_from_the_continued_point_with_hold_x_only():
    """tuning/pareto-vehicle-cheap.toml tunes tuning/paper-test2-vehicle-front-cheap.toml: the
    front config's cut, cost terms, tuned names and bounds, started from the continued
    lambda = 100 gains with the speed loops holding on the valve clip only (hold_X_only = 1,
    docs/tuning.md "The vehicle's front"), for lambda = 100 and 300."""
    import dataclasses

    from jaxcool.tuning._pareto import load_pareto_config

    spec = load_pareto_config(ROOT / "tuning" / "pareto-vehicle-cheap.toml")
    (cheap,) = spec.configs
    front = load_config(ROOT / "tuning" / "paper-test2-vehicle-front.toml")
    continued = json.loads((ROOT / "experiments" / "results" / "front-vehicle"
                            / "gains-lambda-100-continued.json").read_text())["gains"]  # fmt: skip
    assert cheap.initial == {"hold_X_only": 1.0, **{k: continued[k] for k in cheap.tune}}
    assert spec.lambdas == (100.0, 300.0) and (cheap.iterations, cheap.learning_rate) == (15, 0.1)
    same = dataclasses.replace(cheap, initial=front.initial, iterations=front.iterations,
                               learning_rate=front.learning_rate, cost=front.cost,
                               source=front.source)  # fmt: skip
    assert same == front
    assert {**cheap.cost, "power": front.cost["power"]} == front.cost


def test_low_pump_floor_config_is_the_cheap_config_from_its_lambda_100_point_at_omega_po_20():
    """tuning/pareto-vehicle-lowpo.toml tunes tuning/paper-test2-vehicle-front-lowpo.toml: the
    cheap-end config (cut, cost terms, tuned names, bounds, hold_X_only = 1) started from its
    own tuned lambda = 100 gains with only omega_po lowered, to 20 rad/s (above the 14.7 rad/s
    that engine_dT_max_K = 8 allows; docs/tuning.md "The vehicle's front"), for 20 steps."""
    import dataclasses

    from jaxcool.tuning._pareto import load_pareto_config

    spec = load_pareto_config(ROOT / "tuning" / "pareto-vehicle-lowpo.toml")
    (low,) = spec.configs
    cheap = load_config(ROOT / "tuning" / "paper-test2-vehicle-front-cheap.toml")
    tuned = json.loads((ROOT / "experiments" / "results" / "front-vehicle" / "cheap"
                        / "gains-lambda-100.json").read_text())["gains"]  # fmt: skip
    assert low.initial == {"hold_X_only": 1.0, **{k: tuned[k] for k in low.tune},
                           "omega_po": 20.0}  # fmt: skip
    assert tuned["omega_po"] > 30.0  # the cheap run kept it near 32
    assert spec.lambdas == (100.0, 300.0) and low.iterations == 20
    same = dataclasses.replace(low, initial=cheap.initial, iterations=cheap.iterations,
                               source=cheap.source)
    assert same == cheap
