"""Bad input gets a clear error naming the field and its valid range; TOML scenarios."""

import dataclasses
import math
from pathlib import Path

import pytest

import jaxcool as jc
from jaxcool._params import to_dict, validate_params
from jaxcool.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_negative_capacity_is_rejected_with_range():
    with pytest.raises(ValueError, match=r"'C_e' = -1 J/K is invalid.*\(0, inf\) J/K"):
        jc.with_overrides(jc.bench(), {"C_e": -1.0})


def test_nan_is_rejected():
    with pytest.raises(ValueError, match="'pump.J' = nan"):
        jc.with_overrides(jc.bench(), {"pump": {"J": math.nan}})


def test_nested_valve_field_and_range():
    with pytest.raises(ValueError, match=r"'fan.valve.theta'.*\[0, 1.5708\) rad"):
        validate_params(dataclasses.replace(
            jc.bench(), fan=dataclasses.replace(
                jc.bench().fan, valve=dataclasses.replace(jc.bench().fan.valve, theta=2.0))))


def test_unknown_parameter_lists_valid_ones():
    with pytest.raises(ValueError, match="unknown parameter 'pump.Jx'.*pump.J"):
        jc.with_overrides(jc.bench(), {"pump.Jx": 1.0})


def test_cross_field_checks():
    with pytest.raises(ValueError, match="omega_po"):
        jc.with_overrides(jc.bench(), {"omega_po": 200.0})
    with pytest.raises(ValueError, match="P_L_paper.*P_S"):
        jc.with_overrides(jc.bench(), {"pump.P_L_paper": 4e6})


def test_bundled_sets_validate():
    validate_params(jc.bench())
    validate_params(jc.paper_printed())


def test_paper_printed_is_inconsistent_as_the_notes_say():
    """Why paper-printed fails: 2106 L/min of coolant at 35 rad/s, 0.08 K drop at 12 kW,
    2 ms thermal time constants, kW of load torque."""
    p = jc.paper_printed()
    flow_L_min = p.M1 * 35.0 / (997.0 * 4180.0) * 1000 * 60
    assert 2000 < flow_L_min < 2200
    assert abs(12e3 / (p.M1 * 35.0) - 0.082) < 0.001
    assert p.C_e / (p.M1 * 35.0) < 3e-3
    assert p.pump.T_L0 * 150.0 > 4000.0
    b = jc.bench()
    assert 2.0 < 12e3 / (b.M1 * 42.0) < 3.5  # the bench set: a few kelvin


def test_unknown_scenario():
    with pytest.raises(ValueError, match="unknown scenario 'nope'; valid: cold-start"):
        jc.get_scenario("nope")


def test_toml_scenario_loads_and_evaluates():
    from jaxcool.io.files import read_toml

    s = jc.scenario_from_dict(read_toml(ROOT / "tuning/scenarios/example-hot-day.toml"))
    assert s.duration == 1200.0 and s.name == "hot-day-highway"
    assert abs(float(s.Q_in(630.0)) - 17000.0) < 1e-6
    assert abs(float(s.T_ed(100.0)) - 323.0) < 1e-9  # 322 + sin(pi/2)
    assert float(s.T_inf(5.0)) == 308.0


def test_toml_scenario_missing_field(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('duration = 100.0\nQ_in = 1e4\nT_ed = 322.0\n')
    from jaxcool.io.files import read_toml

    with pytest.raises(ValueError, match="missing the required field 'initial'"):
        jc.scenario_from_dict(read_toml(f))
    f.write_text('duration = 100.0\nQ_in = 1e4\nT_ed = 322.0\n[initial]\nT_e = 300.0\n')
    with pytest.raises(ValueError, match=r"'initial.T_r' \[K\]"):
        jc.scenario_from_dict(read_toml(f))


def test_toml_scenario_bad_values(tmp_path):
    from jaxcool.io.files import read_toml

    base = 'duration = 100.0\nT_ed = 322.0\n[initial]\nT_e = 300.0\nT_r = 299.0\n'
    f = tmp_path / "s.toml"
    f.write_text(base + '[Q_in]\ntimes = [0.0, 10.0]\nvalues = [1e4, -5.0]\n')
    with pytest.raises(ValueError, match=r"'scenario.Q_in.values' = -5 W.*\[0, 1e\+06\] W"):
        jc.scenario_from_dict(read_toml(f))
    f.write_text(base + '[Q_in]\ntimes = [10.0, 0.0]\nvalues = [1e4, 1e4]\n')
    with pytest.raises(ValueError, match="strictly increasing"):
        jc.scenario_from_dict(read_toml(f))


def test_sim_config_rejects_bad_values():
    with pytest.raises(ValueError, match="substeps"):
        jc.SimConfig(substeps=0)
    with pytest.raises(ValueError, match="control_dt"):
        jc.SimConfig(control_dt=float("nan"))


def test_params_round_trip_through_dict():
    p = jc.bench()
    assert to_dict(jc.with_overrides(p, to_dict(p))) == to_dict(p)


# ---- the command line -----------------------------------------------------------------------


def test_cli_bad_arguments_exit_2(capsys, tmp_path):
    assert main(["simulate", "--controller", "constant", "--set", "C_e=-5", "--out",
                 str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'C_e' = -5 J/K is invalid" in err[0]
    assert main(["simulate", "--scenario", "nope", "--out", str(tmp_path)]) == 2
    assert main(["simulate", "--controller", "nope", "--out", str(tmp_path)]) == 2
    assert main(["simulate", "--scenario", str(tmp_path / "missing.toml")]) == 2
    assert main(["simulate", "--controller", "constant", "--gain", "Q=1"]) == 2
    assert main(["simulate", "--controller", "pwm", "--plant", "paper"]) == 2
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--seed", "abc"])
    assert e.value.code == 2


def test_cli_simulate_writes_results(tmp_path, capsys):
    import json
    import tomllib

    import numpy as np

    out = tmp_path / "run"
    rc = main(["simulate", "--controller", "constant", "--scenario", "paper-test2",
               "--duration", "2", "--load", "quadratic", "--set", "fan.J=0.03", "--out", str(out)])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("eta_ess_K", "mean_abs_error_K", "rms_error_K", "peak_error_K", "p_sys_W",
                "energy_J", "saturation_fraction", "status"):
        assert key in m
    assert m["status"]["sound"] is True and m["status"]["outcome"] == 0
    # compile and run are timed apart (the run excludes compilation)
    assert m["compile_s"] > 0.0 and m["run_s"] > 0.0 and "wall_time_s" not in m
    cfg = tomllib.loads((out / "config.toml").read_text())
    assert cfg["params"]["fan"]["J"] == 0.03 and cfg["params"]["pump"]["T_L0"] == 0.0
    assert cfg["params"]["omega_po"] == 40.0  # paper-test2's minimum pump speed
    arr = np.load(out / "trajectory.npz")
    assert arr["T_e_K"].shape == arr["t_s"].shape and arr["t_s"].shape[0] == 20
    for png in ("temperatures.png", "actuators.png", "hydraulic_power.png"):
        assert (out / png).stat().st_size > 1000
    printed = capsys.readouterr().out
    assert "eta_ess" in printed and "(compile " in printed


def test_cli_reproduce_rejects_unknown_study(capsys, tmp_path):
    assert main(["reproduce", "fig9", "--out", str(tmp_path)]) == 2
    assert "study 'fig9': unknown" in capsys.readouterr().err


def test_profile_interp_equals_jnp_interp():
    """Profiles find their segment by comparing t with every knot (fast under vmap over
    per-sample knots); values and gradients are jnp.interp's to rounding (the same formula;
    XLA may fuse it differently): at knots, between, outside, on a zero-length step, and
    vmapped over batched knots."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxcool._scenario import interp_knots

    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(3)
    times = np.array([0.0, 1.0, 1.0, 2.5, 4.0, 7.0])  # a zero-length step at t = 1
    values = rng.normal(size=times.size)
    t = np.concatenate([times, [-1.0, 0.3, 1.0 - 1e-15, 3.1, 6.999, 9.0], rng.uniform(-1, 8, 50)])
    same = lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-15)  # noqa: E731
    same(jax.jit(interp_knots)(t, times, values), jnp.interp(t, times, values))
    batch_t = times + rng.uniform(0, 0.1, (8, times.size)).cumsum(axis=1)
    batch_v = rng.normal(size=(8, times.size))
    ours = jax.vmap(lambda x, v: jax.vmap(lambda s: interp_knots(s, x, v))(t))(batch_t, batch_v)
    ref = jax.vmap(lambda x, v: jnp.interp(t, x, v))(batch_t, batch_v)
    same(ours, ref)
    for argnum in (0, 2):
        g_ours = jax.vmap(jax.grad(interp_knots, argnum), (0, None, None))(t, times, values)
        g_ref = jax.vmap(jax.grad(jnp.interp, argnum), (0, None, None))(t, times, values)
        same(g_ours, g_ref)
    assert float(interp_knots(2.0, np.array([1.0]), np.array([5.0]))) == 5.0
