"""Monte Carlo sweeps: batched equals looped, a sample's result depends neither on the chunk
size nor on the device count, a failed sample is isolated and excluded, summaries are
NaN-safe, and the files and the command line work."""

import csv
import dataclasses
import json
import math
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcool as jc
from jaxcool import sweep as S
from jaxcool import uncertainty as U
from jaxcool.cli import main

ROOT = Path(__file__).resolve().parents[1]
# Short runs of the hydraulic plant with sampled parameters, scenario and noise level. The PID
# reads the noisy measurements, so every metric depends on the sample's noise key and scale
# too (a constant command would leave them untested).
SCEN = dataclasses.replace(jc.get_scenario("paper-test2"), duration=2.0, settle=1.0)
PLANT, CTRL = jc.get_plant("hydraulic"), jc.get_controller("pid")
PARAMS = dataclasses.replace(jc.bench(), omega_po=40.0)
GAINS = CTRL.default_gains()
SPEC = U.load_spec()
CFG = jc.SimConfig()
KEY = jax.random.PRNGKey(11)
N = 6


def _samples():
    """Samples 0..N-1 (int32 indices as in ``run_sweep``: the compiled sampler is reused)."""
    return jax.device_get(U.sample(SPEC, PARAMS, SCEN, KEY, np.arange(N, dtype=np.int32)))


@pytest.fixture(scope="module")
def base():
    return S.run_sweep(PLANT, CTRL, PARAMS, GAINS, SCEN, SPEC, N, KEY, CFG, progress=False)


def _assert_same(a, b, rtol=1e-12):
    for k in a.metrics:
        np.testing.assert_allclose(a.metrics[k], b.metrics[k], rtol=rtol, atol=1e-12, err_msg=k)
    for k in a.status:
        np.testing.assert_array_equal(a.status[k], b.status[k], err_msg=k)
    for k in a.values:
        np.testing.assert_array_equal(a.values[k], b.values[k], err_msg=k)
    np.testing.assert_allclose(a.T_e, b.T_e, rtol=rtol)


def test_batched_sweep_equals_looped_simulate(base):
    assert base.index.tolist() == list(range(N)) and not base.failed.any()
    assert base.T_e.shape == (N, base.t.size) and base.info["chunk"] == N
    s = _samples()
    for j in (1, 4):
        i = j
        one = lambda x, j=j: x[j]  # noqa: E731
        p, sc = jax.tree_util.tree_map(one, s.params), jax.tree_util.tree_map(one, s.scenario)
        ns = s.noise_scale[j]
        # The controller knows the nominal model (controller_model = "nominal"), not p.
        traj = jc.simulate(PLANT, CTRL, p, GAINS, sc, S.noise_key(KEY, i), CFG, noise_scale=ns,
                           controller_params=PARAMS)  # fmt: skip
        m = jc.metrics(traj)
        for k in m:
            np.testing.assert_allclose(base.metrics[k][i], m[k], rtol=1e-12, atol=1e-12, err_msg=k)
        # The sampled noise level reaches the run (and matters to the PID).
        one = np.float64(1.0)  # the same type as ns: no recompile
        nominal = jc.simulate(PLANT, CTRL, p, GAINS, sc, S.noise_key(KEY, i), CFG, noise_scale=one,
                              controller_params=PARAMS)  # fmt: skip
        assert ns != 1.0 and jc.metrics(nominal)["rms_error_K"] != m["rms_error_K"]
        np.testing.assert_allclose(base.T_e[i], traj.T_e[:: base.info["envelope_stride"]],
                                   rtol=1e-13)  # fmt: skip
        for k in base.values:
            assert base.values[k][i] == s.values[k][j]
    # The samples differ: parameters, not just noise keys, are batched.
    assert np.unique(base.metrics["p_sys_W"]).size == N


def test_controller_model_plant_gives_the_controller_each_sample(base):
    """controller_model = "plant": the law knows each sampled plant (the PID's feedforward uses
    the pump's parameters), which changes the runs against the nominal-model default."""
    known = S.run_sweep(PLANT, CTRL, PARAMS, GAINS, SCEN, SPEC, N, KEY, CFG, progress=False,
                        controller_model="plant")  # fmt: skip
    assert known.info["controller_model"] == "plant" and base.info["controller_model"] == "nominal"
    s = _samples()
    j = 2
    one = lambda x: x[j]  # noqa: E731
    p, sc = jax.tree_util.tree_map(one, s.params), jax.tree_util.tree_map(one, s.scenario)
    traj = jc.simulate(PLANT, CTRL, p, GAINS, sc, S.noise_key(KEY, j), CFG,
                       noise_scale=s.noise_scale[j])  # fmt: skip
    for k, v in jc.metrics(traj).items():
        np.testing.assert_allclose(known.metrics[k][j], v, rtol=1e-12, atol=1e-12, err_msg=k)
    assert np.all(known.metrics["rms_error_K"] != base.metrics["rms_error_K"])
    with pytest.raises(ValueError, match="controller_model = 'exact' must be one of nominal, plant"):
        S.run_sweep(PLANT, CTRL, PARAMS, GAINS, SCEN, SPEC, N, KEY, CFG, progress=False,
                    controller_model="exact")  # fmt: skip


def test_simulate_controller_params_default_is_the_plant():
    """controller_params=params is the default; other controller params change the command."""
    sc = dataclasses.replace(SCEN, duration=0.5, settle=0.2)
    a = jc.simulate(PLANT, CTRL, PARAMS, GAINS, sc, KEY, CFG)
    b = jc.simulate(PLANT, CTRL, PARAMS, GAINS, sc, KEY, CFG, controller_params=PARAMS)
    np.testing.assert_array_equal(a.T_e, b.T_e)
    np.testing.assert_array_equal(a.command.X_p, b.command.X_p)
    other = dataclasses.replace(PARAMS, pump=dataclasses.replace(PARAMS.pump,
                                                                 C_im=2 * PARAMS.pump.C_im))  # fmt: skip
    c = jc.simulate(PLANT, CTRL, PARAMS, GAINS, sc, KEY, CFG, controller_params=other)
    assert not np.allclose(a.command.X_p, c.command.X_p)


def test_chunking_position_and_padding_do_not_change_a_sample(base):
    """Samples 0..11 in two chunks of 6, and 3..8 in one: every sample sits at another place
    in its batch than in ``base`` (batch size 6 throughout, so nothing recompiles; the sharded
    test below runs batches of 8 with padding)."""
    two = S.run_sweep(PLANT, CTRL, PARAMS, GAINS, SCEN, SPEC, 2 * N, KEY, CFG, chunk=N,
                      progress=False)  # fmt: skip
    assert two.info["chunks"] == 2 and two.index.tolist() == list(range(2 * N))
    head = dataclasses.replace(two, **{f: getattr(two, f)[:N] for f in ("index", "T_e")},
                               **{f: {k: v[:N] for k, v in getattr(two, f).items()}
                                  for f in ("values", "metrics", "status")})  # fmt: skip
    _assert_same(head, base)
    shifted = S.run_sweep(PLANT, CTRL, PARAMS, GAINS, SCEN, SPEC, N, KEY, CFG, start=3,
                          progress=False)  # fmt: skip
    assert shifted.index.tolist() == list(range(3, 3 + N))
    for k in base.metrics:
        np.testing.assert_allclose(shifted.metrics[k], two.metrics[k][3 : 3 + N], rtol=1e-12,
                                   atol=1e-12, err_msg=k)  # fmt: skip
    padded = S.run_sweep(PLANT, CTRL, PARAMS, GAINS, SCEN, SPEC, 4, KEY, CFG, chunk=N, start=1,
                         progress=False)  # fmt: skip
    np.testing.assert_allclose(padded.metrics["eta_ess_K"], base.metrics["eta_ess_K"][1:5],
                               rtol=1e-12)  # fmt: skip


SHARDED = textwrap.dedent("""
    import dataclasses, sys
    import jax, numpy as np
    jax.config.update("jax_enable_x64", True)
    import jaxcool as jc
    from jaxcool import sweep as S, uncertainty as U
    assert len(jax.devices()) == 4, jax.devices()
    scen = dataclasses.replace(jc.get_scenario("paper-test2"), duration=2.0, settle=1.0)
    ctrl = jc.get_controller("pid")
    def run(devices):
        return S.run_sweep(jc.get_plant("hydraulic"), ctrl,
                           dataclasses.replace(jc.bench(), omega_po=40.0), ctrl.default_gains(),
                           scen, U.load_spec(), 6, jax.random.PRNGKey(11), jc.SimConfig(),
                           devices=devices, progress=False)
    for name, devices in [("four", jax.devices()), ("one", jax.devices()[:1])][:int(sys.argv[2])]:
        r = run(devices)
        np.savez(f"{sys.argv[1]}/{name}.npz", T_e=r.T_e, devices=r.info["devices"],
                 chunk=r.info["chunk"], **{"m_" + k: v for k, v in r.metrics.items()},
                 **{"v_" + k: v for k, v in r.values.items()})
""")


@pytest.mark.slow  # ~90 s; test_sharded_over_4_devices_equals_one_device stays in the default run
def test_cli_sweep_uses_one_cpu_device_per_core(tmp_path):
    """A fresh `jaxcool sweep` process on CPU shards over one host device per core (XLA runs a
    vmapped batch on about one core per device); XLA_FLAGS, when it sets the count, wins."""
    cores = len(os.sched_getaffinity(0))
    code = ("import sys; from jaxcool.cli import main; sys.exit(main(['sweep', '--n', '4', "
            "'--duration', '0.2', '--no-plots', '--no-progress', '--no-bound', '--out', "
            "sys.argv[1]]))")  # fmt: skip
    for flags, want in (("", cores), ("--xla_force_host_platform_device_count=1", 1)):
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
        env.update({"JAX_PLATFORMS": "cpu"}, **({"XLA_FLAGS": flags} if flags else {}))
        out = tmp_path / f"d{want}"
        proc = subprocess.run([sys.executable, "-c", code, str(out)], env=env, cwd=ROOT,
                              capture_output=True, text=True, timeout=300)  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-3000:]
        info = json.loads((out / "summary.json").read_text())["info"]
        assert info["devices"] == want and info["controller_model"] == "nominal"
        assert info["compile_s"] > 0 and info["run_s"] > 0  # timed apart


def test_sharded_over_4_devices_equals_one_device(base, tmp_path):
    # The parent's run is the one-device reference on CPU; elsewhere (a GPU) the child runs
    # its own one-device CPU reference too.
    runs = 1 if jax.default_backend() == "cpu" else 2
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", SHARDED, str(tmp_path), str(runs)], env=env,
                          cwd=ROOT, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = np.load(tmp_path / "four.npz")
    assert int(r["devices"]) == 4 and int(r["chunk"]) == 8  # 6 samples padded to 2 per device
    if runs == 2:
        one = np.load(tmp_path / "one.npz")
        ref_m, ref_v = (
            {k: one[p + k] for k in d} for p, d in (("m_", base.metrics), ("v_", base.values))
        )
        ref_T = one["T_e"]
    else:
        ref_m, ref_v, ref_T = base.metrics, base.values, base.T_e
    for k in base.metrics:
        np.testing.assert_allclose(r["m_" + k], ref_m[k], rtol=1e-12, atol=1e-12, err_msg=k)
    for k in base.values:
        np.testing.assert_array_equal(r["v_" + k], ref_v[k])
    np.testing.assert_allclose(r["T_e"], ref_T, rtol=1e-13)


def test_a_failed_sample_is_isolated_and_excluded(base):
    s = _samples()
    beta = np.asarray(s.params.pump.beta).copy()
    beta[2] = 1e14  # an absurd bulk modulus: the pressure mode is far past RK4's limit
    bad = dataclasses.replace(s, params=dataclasses.replace(
        s.params, pump=dataclasses.replace(s.params.pump, beta=beta)))  # fmt: skip
    m, st, T_e = S.simulate_samples(PLANT, CTRL, bad, GAINS, KEY, CFG, model=PARAMS)
    failed = S.failed_mask(m, st)
    assert failed.tolist() == [False, False, True, False, False, False]
    assert st["first_bad_sample"][2] >= 0 and np.isfinite(T_e[2]).all()  # frozen, not NaN
    ok = np.arange(N) != 2
    for k in m:  # the other samples are untouched
        np.testing.assert_allclose(m[k][ok], base.metrics[k][ok], rtol=1e-12, atol=1e-12)
    r = dataclasses.replace(base, metrics=m, status=st, failed=failed, T_e=T_e)
    summary = S.summarize(r)
    assert summary["n_failed"] == 1 and summary["failed_indices"] == [2]
    eta = base.metrics["eta_ess_K"][ok]
    assert summary["eta_ess_K"]["worst"] == eta.max()
    assert math.isclose(summary["eta_ess_K"]["mean"], eta.mean(), rel_tol=1e-12)
    np.testing.assert_allclose(S.envelope(r)["max"], base.T_e[ok].max(axis=0))


def _fake(metrics, finite):
    n = len(finite)
    return S.SweepResult(
        index=np.arange(n), values={"C_e": np.linspace(1, 2, n)}, noise_scale=np.ones(n),
        metrics={k: np.asarray(v, float) for k, v in metrics.items()},
        status={"finite": np.asarray(finite)}, failed=S.failed_mask(metrics, {"finite": finite}),
        t=np.arange(3.0), T_ed=np.full(3, 322.0), T_e=np.full((n, 3), 322.0), info={},
    )  # fmt: skip


def test_summary_is_nan_safe():
    m = {"eta_ess_K": [0.1, np.nan, 0.3, 5.0, 0.2], "rms_error_settled_K": [0.1, 0.2, np.inf, 1, 0.1],
         "p_sys_W": [100.0, 110.0, 120.0, 130.0, 140.0]}  # fmt: skip
    r = _fake(m, [True, True, True, False, True])
    assert r.failed.tolist() == [False, True, True, True, False]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = S.summarize(r)
        none = S.summarize(_fake(m, [False] * 5))
        S.envelope(_fake(m, [False] * 5))
    assert s["n_failed"] == 3 and s["failed_indices"] == [1, 2, 3]
    assert s["eta_ess_K"]["worst"] == 0.2 and s["eta_ess_K"]["worst_index"] == 4
    assert math.isclose(s["eta_ess_K"]["mean"], 0.15) and s["p_sys_W"]["p50"] == 120.0
    assert all(math.isnan(v) for k, v in none["eta_ess_K"].items() if k != "worst_index")
    assert math.isnan(none["spearman_eta_ess"]["C_e"])


def test_spearman_matches_scipy_with_ties():
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(0)
    x = rng.integers(0, 5, 40).astype(float)
    y = x + rng.normal(size=40)
    y[3] = np.nan
    ok = np.isfinite(y)
    assert math.isclose(S.spearman(x, y), stats.spearmanr(x[ok], y[ok]).statistic, rel_tol=1e-12)
    assert math.isnan(S.spearman(np.ones(5), np.arange(5.0)))


def test_plan_chunk():
    assert S.plan_chunk(10, 4, 100, 10**9, chunk=3) == 4
    assert S.plan_chunk(10, 1, 100, 10**9) == 10
    # 200 samples fit per device (2 x 1 MB each), so 1000 take 2 balanced chunks of 4 x 125
    assert S.plan_chunk(1000, 4, 10**6, 4 * 10**8) == 500
    assert S.plan_chunk(1001, 4, 10**6, 4 * 10**8) == 504  # 2 chunks, 7 samples of padding
    with pytest.raises(ValueError, match="chunk = 0"):
        S.plan_chunk(10, 1, 100, 10**9, chunk=0)


def test_write_sweep_files(base, tmp_path):
    summary = S.write_sweep(base, tmp_path, config={"n": N, "uncertainty": U.spec_to_dict(SPEC)})
    rows = list(csv.DictReader(open(tmp_path / "samples.csv")))
    assert len(rows) == N and rows[3]["index"] == "3" and rows[3]["failed"] == "false"
    assert float(rows[3]["scenario.T_inf"]) == base.values["scenario.T_inf"][3]
    assert float(rows[3]["eta_ess_K"]) == base.metrics["eta_ess_K"][3]
    js = json.loads((tmp_path / "summary.json").read_text())
    assert js["n_failed"] == 0 and set(js["eta_ess_K"]) >= {
        "mean",
        "p50",
        "p90",
        "p95",
        "p99",
        "worst",
    }
    assert js["p_sys_W"]["worst"] == summary["p_sys_W"]["worst"]
    env = np.load(tmp_path / "envelope.npz")
    assert env["T_e_K"].shape == base.T_e.shape and env["p50"].shape == base.t.shape
    for name in ("histograms.png", "envelope.png", "drivers.png", "config.toml"):
        assert (tmp_path / name).stat().st_size > 0


def test_cli_sweep_matches_the_api_and_rejects_bad_input(base, tmp_path, capsys):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text('controller = "pid"\nscenario = "paper-test2"\nduration = 2.0\n'
                   f'seed = 11\nn = {N}\n[gains]\nK_P = 0.26\n')  # fmt: skip
    out = tmp_path / "out"  # (the open-valve bound's command line: test_sweep_bound.py)
    assert main(["sweep", "--config", str(cfg), "--out", str(out), "--no-progress",
                 "--no-plots", "--no-bound"]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert f"{N} samples (0 failed)" in printed and "eta_ess_K" in printed
    rows = list(csv.DictReader(open(out / "samples.csv")))
    np.testing.assert_allclose([float(r["eta_ess_K"]) for r in rows], base.metrics["eta_ess_K"],
                               rtol=1e-12)  # fmt: skip
    assert 'controller = "pid"' in (out / "config.toml").read_text()

    def bad(text, *extra):
        f = tmp_path / "bad.toml"
        f.write_text(text)
        rc = main(["sweep", "--config", str(f), "--out", str(out), "--n", "2", *extra])
        return rc, capsys.readouterr().err

    rc, err = bad('controler = "pid"\n')
    assert rc == 2 and "bad.toml: unknown field(s) controler; valid: description" in err
    rc, err = bad('[uncertainty.params.C_e]\ndist = "gaussian"\nstd = 0.1\n')
    assert rc == 2 and "bad.toml: uncertainty.params.C_e.dist = 'gaussian': must be one of" in err
    rc, err = bad('gains = "nope.json"\n')
    assert rc == 2 and "file not found" in err
    rc, err = bad("", "--devices", "99")
    assert rc == 2 and "--devices 99" in err
    rc, err = bad("", "--uncertainty", str(tmp_path / "missing.toml"))
    assert rc == 2 and "file not found" in err
    assert len(err.strip().splitlines()) == 1


def test_gains_from_a_best_gains_json(tmp_path):
    (tmp_path / "best_gains.json").write_text(json.dumps({"gains": {"K_e": 5e3}, "cost": 1.0}))
    (tmp_path / "s.toml").write_text('gains = "best_gains.json"\n')  # relative to the config
    assert S.read_sweep_config(tmp_path / "s.toml").gains == {"K_e": 5e3}
    (tmp_path / "best_gains.json").write_text(json.dumps({"K_e": 5e3}))
    with pytest.raises(ValueError, match='no top-level "gains" table'):
        S.read_sweep_config(tmp_path / "s.toml")


def test_bundled_sweep_config_reads(tmp_path):
    cfg = S.read_sweep_config(ROOT / "tuning/sweep-paper-test2.toml")
    assert cfg.controller == "backstepping" and cfg.uncertainty == SPEC
    assert cfg.controller_model == "nominal"
    (tmp_path / "s.toml").write_text('controller_model = "exact"\n')
    with pytest.raises(S.SweepConfigError, match="s.toml: controller_model = 'exact': must be "
                       "one of nominal, plant"):  # fmt: skip
        S.read_sweep_config(tmp_path / "s.toml")


@pytest.mark.slow  # one forward-mode compile of simulate (~15 s); nothing else covers it
def test_gradient_sensitivity_matches_finite_differences(base):
    sens = S.gradient_sensitivity(PLANT, CTRL, PARAMS, GAINS, SCEN, SPEC, KEY, CFG, base, 2)
    worst = np.argsort(-base.metrics["eta_ess_K"])[:2]
    assert sens["index"].tolist() == worst.tolist()
    i = int(worst[0])
    values = {k: jnp.asarray(base.values[k][i]) for k in SPEC.names}

    def rms(name, h):
        v = dict(values, **{name: values[name] + h})
        p0 = jc.cast(PARAMS, jnp.float64)
        p, sc, ns = U.apply(SPEC, p0, SCEN, v)
        traj = jc.simulate(PLANT, CTRL, p, GAINS, sc, S.noise_key(KEY, i), CFG, noise_scale=ns,
                           controller_params=p0)  # fmt: skip
        return float(jc.metrics(traj)["rms_error_settled_K"])

    # noise.sigma's step: the rms error is curved in it, so a 1e-5 step's central difference is
    # 2.2e-5 off the gradient and a 1e-6 step's 9.4e-8 (measured on this sample): truncation,
    # not a gradient error, so the step is 1e-6
    for name, h in (("radiator.UA", 1e-2), ("scenario.T_inf", 1e-3), ("C_e", 1.0),
                    ("noise.sigma", 1e-6)):
        fd = (rms(name, h) - rms(name, -h)) / (2 * h)
        assert math.isclose(sens["grad"][name][0], fd, rel_tol=1e-6), (name, fd)
    std = np.std(base.values["radiator.UA"])
    assert math.isclose(sens["per_std"]["radiator.UA"][0], sens["grad"]["radiator.UA"][0] * std,
                        rel_tol=1e-12)
