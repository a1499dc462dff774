"""The uncertainty spec: validation names the field, sample i is the same in any batch, the
distributions have their moments, and every sample is a valid parameter set."""

import dataclasses
import math
import tomllib
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcool as jc
from jaxcool import _batch as B
from jaxcool import uncertainty as U
from jaxcool._simulate import PAPER_NOISE_SIGMA
from jaxcool.io.files import dumps_toml
from jaxcool.setup import quadratic_loads

SCEN = jc.get_scenario("paper-test2")
PARAMS = jc.bench()
KEY = jax.random.PRNGKey(7)


def _spec(params=None, scenario=None, noise=None):
    d = {"params": params or {}}
    if scenario:
        d["scenario"] = scenario
    if noise:
        d["noise"] = noise
    return U.parse_spec(d)


def _trunc_std(t):
    """Standard deviation of a standard normal truncated to [-t, t]."""
    phi = math.exp(-t * t / 2) / math.sqrt(2 * math.pi)
    return math.sqrt(1 - 2 * t * phi / math.erf(t / math.sqrt(2)))


def _file_names(table, prefix=""):
    """The dotted names of the entries of a spec file's table (a table with 'dist' is one)."""
    if "dist" in table:
        return [prefix.rstrip(".")]
    return [n for k, v in table.items() if isinstance(v, dict)
            for n in _file_names(v, f"{prefix}{k}.")]  # fmt: skip


def _default_file():
    from importlib import resources

    text = resources.files("jaxcool").joinpath("data", U.DEFAULT_SPEC_FILE).read_text()
    return tomllib.loads(text)


def test_default_spec_loads_and_round_trips():
    spec = U.load_spec()
    data = _default_file()
    # Every entry of the file is loaded, in the file's order, under its dotted name.
    in_file = (_file_names(data.get("params", {}))
               + [f"{sec}.{n}" for sec in ("scenario", "noise")
                  for n in _file_names(data.get(sec, {}))])  # fmt: skip
    assert spec.names == tuple(in_file)
    assert len(set(spec.names)) == len(spec.names)
    # The quantities a realistic spec must pose: ambient and load, the valve flow
    # gain, the supply pressure, the sensors' biases and lag, the load-torque shape.
    for name in ("scenario.T_inf", "scenario.Q_in", "pump.w", "fan.w", "pump.P_S", "fan.P_S",
                 "sensor.tau_T", "sensor.bias_Te", "sensor.bias_Tr", "sensor.bias_Tinf",
                 "pump.T_L0", "fan.T_L0", "pump.T_L2", "fan.T_L2"):  # fmt: skip
        assert name in spec.names, name
    assert spec.description == data["description"]
    text = dumps_toml({"u": U.spec_to_dict(spec)})
    assert U.parse_spec(tomllib.loads(text)["u"]) == spec
    assert U.check_spec(spec, PARAMS, SCEN) is spec


@pytest.mark.parametrize(
    "data, match",
    [
        ({"params": {"C_e": {"dist": "gauss", "std": 0.1}}},
         r"params.C_e.dist = 'gauss': must be one of normal, uniform, lognormal"),
        ({"params": {"C_e": {"dist": "normal", "std": 0.1, "mode": "rel"}}},
         r"params.C_e.mode = 'rel': must be one of relative, absolute, offset"),
        ({"params": {"pump": {"Cim": {"dist": "normal", "std": 0.1}}}},
         r"unknown parameter 'params.pump.Cim'.*valid: .*pump.C_im"),
        ({"params": {"C_e": {"dist": "normal", "sigma": 0.1}}},
         r"params.C_e: unknown key\(s\) \['sigma'\] for a normal; valid: dist, mode, std"),
        ({"params": {"C_e": {"dist": "normal"}}}, r"params.C_e \(normal\) needs 'std'"),
        ({"params": {"C_e": {"dist": "normal", "std": -0.1}}}, r"params.C_e.std = -0.1 must be > 0"),
        ({"params": {"C_e": {"dist": "uniform", "low": 1.2, "high": 0.8}}},
         r"'low' = 1.2 must be below 'high' = 0.8"),
        ({"params": {"C_e": {"dist": "uniform", "low": 0.8}}}, r"needs 'low' and 'high'"),
        ({"params": {"C_e": {"dist": "normal", "std": "x"}}}, r"params.C_e.std = 'x': must be a number"),
        ({"params": {"C_e": {"dist": "normal", "std": 0.1, "truncate": 0}}}, r"truncate.*\(0, 10\]"),
        ({"params": {"C_e": {"dist": "lognormal", "sigma": 0.1, "mode": "offset"}}},
         r"lognormal needs mode 'relative' or 'absolute'"),
        ({"scenario": {"T_inf": {"dist": "normal", "std": 0.01}}},
         r"scenario.T_inf.mode = 'relative' would scale kelvin"),
        ({"scenario": {"T_amb": {"dist": "normal", "std": 0.01}}},
         r"unknown quantity 'scenario.T_amb' in the uncertainty spec; valid: scenario.Q_in, scenario.Q_o, scenario.T_inf"),
        ({"noise": {"sigma": {"dist": "normal", "std": 0.01, "mode": "offset"}}},
         r"noise.sigma.mode = 'offset' is invalid"),
        ({"parameters": {}}, r"uncertainty spec: unknown field\(s\) parameters; valid: params"),
        ({}, r"samples nothing"),
        ({"params": {"pump.J": {"dist": "normal", "std": 0.1},
                     "pump": {"J": {"dist": "normal", "std": 0.2}}}},
         r"uncertainty for \['pump.J'\] is given twice"),
    ],
)  # fmt: skip
def test_spec_errors_name_the_field_and_valid_values(data, match):
    with pytest.raises(U.SpecError, match=match):
        U.parse_spec(data)


@pytest.mark.parametrize(
    "data, match",
    [
        ({"params": {"C_e": {"dist": "normal", "std": 0.5}}},
         r"'C_e' reaches \[-16500, 82500\] J/K, outside the valid \(0, inf\) J/K"),
        ({"params": {"pump.C_d": {"dist": "uniform", "low": 0.5, "high": 1.7}}},
         r"'pump.C_d' reaches .* outside the valid \(0, 1\] -"),
        ({"scenario": {"T_inf": {"dist": "uniform", "mode": "absolute", "low": 150, "high": 300}}},
         r"the T_inf profile would reach \[150, 300\] K, outside the valid \[200, 400\] K"),
        ({"scenario": {"Q_o": {"dist": "normal", "std": 0.1}}},
         r"'scenario.Q_o' is relative, but the scenario's Q_o starts at 0 W"),
        ({"params": {"omega_po": {"dist": "uniform", "mode": "absolute", "low": 30, "high": 160}}},
         r"omega_po < omega_p_max in every sample"),
    ],
)  # fmt: skip
def test_spec_that_leaves_the_valid_range_is_rejected(data, match):
    spec = U.parse_spec(data)
    with pytest.raises(U.SpecError, match=match):
        U.check_spec(spec, PARAMS, SCEN)
    with pytest.raises(ValueError, match=match):  # sample checks concrete nominals first
        U.sample(spec, PARAMS, SCEN, KEY, jnp.arange(2))


def test_spec_file_errors_name_the_file(tmp_path):
    f = tmp_path / "u.toml"
    f.write_text('[params.C_e]\ndist = "normal"\nstd = 0.1\nmode = "abs"\n')
    with pytest.raises(U.SpecError, match=r"u.toml: params.C_e.mode = 'abs'"):
        U.load_spec(f)
    with pytest.raises(ValueError, match="file not found"):
        U.load_spec(tmp_path / "missing.toml")


def test_relative_entry_on_a_zero_nominal_warns():
    spec = _spec({"pump.T_L0": {"dist": "normal", "std": 0.1}})
    with pytest.warns(UserWarning, match="'pump.T_L0' is relative but its nominal value is 0"):
        U.check_spec(spec, quadratic_loads(PARAMS), SCEN)


SMALL = _spec(
    {"C_e": {"dist": "normal", "std": 0.05}, "pump.C_im": {"dist": "lognormal", "sigma": 0.1}},
    {"T_inf": {"dist": "uniform", "mode": "absolute", "low": 290.0, "high": 315.0},
     "Q_in": {"dist": "normal", "std": 0.0333}},
)  # fmt: skip


def test_sample_i_does_not_depend_on_batch_chunks_or_other_quantities():
    full = U.sample(SMALL, PARAMS, SCEN, KEY, jnp.arange(12))
    f = jax.jit(lambda i: U.sample(SMALL, PARAMS, SCEN, KEY, i))  # one compile: (6,) batches
    chunks = [f(jnp.arange(a, a + 6)) for a in (0, 6)]
    pick = [11, 3, 0, 7, 7, 2]
    picked = f(jnp.array(pick))
    for name in SMALL.names:
        whole = np.asarray(full.values[name])
        np.testing.assert_array_equal(np.concatenate([c.values[name] for c in chunks]), whole)
        np.testing.assert_array_equal(picked.values[name], whole[pick])
    np.testing.assert_array_equal(picked.params.C_e, np.asarray(full.params.C_e)[pick])
    # Another quantity in the spec leaves the others' streams alone.
    more = _spec({"C_e": {"dist": "normal", "std": 0.05}, "M2": {"dist": "normal", "std": 0.1}})
    np.testing.assert_array_equal(U.sample(more, PARAMS, SCEN, KEY, jnp.arange(12)).values["C_e"],
                                  full.values["C_e"])  # fmt: skip
    # The vectorised draw equals the scalar draw from the quantity's own stream.
    k = jax.random.fold_in(jax.random.fold_in(KEY, 3), U.tag("scenario.T_inf"))
    u = jax.random.uniform(k, (), jnp.float32, -1.0, 1.0).astype(jnp.float64)
    assert full.values["scenario.T_inf"][3] == 302.5 + 12.5 * u
    # A different key gives different samples.
    other = U.sample(SMALL, PARAMS, SCEN, jax.random.PRNGKey(8), jnp.arange(12))
    assert not np.any(np.asarray(other.values["C_e"]) == np.asarray(full.values["C_e"]))


def test_mirror_sample_reflects_every_draw_about_its_centre():
    """``mirror=True`` (the antithetic twin): uniform and normal draws land at 2 c - v about
    their centre c (the nominal for relative and offset entries), lognormal ones at c^2 / v,
    and the twin of sample i is not another sample j."""
    spec = _spec({"C_e": {"dist": "uniform", "low": 0.8, "high": 1.2},
                  "C_r": {"dist": "normal", "std": 0.1},
                  "M1": {"dist": "lognormal", "sigma": 0.2}},
                 {"T_inf": {"dist": "normal", "mode": "offset", "std": 4.0}})  # fmt: skip
    idx = jnp.arange(64)
    a = U.sample(spec, PARAMS, SCEN, KEY, idx)
    b = U.sample(spec, PARAMS, SCEN, KEY, idx, mirror=True)
    v, w = ({k: np.asarray(x) for k, x in s.values.items()} for s in (a, b))
    for name, c in (("C_e", PARAMS.C_e), ("C_r", PARAMS.C_r), ("scenario.T_inf", 300.0)):
        np.testing.assert_allclose((v[name] + w[name]) / 2, c, rtol=1e-6)
        assert np.std(v[name] - w[name]) > 0  # the draws move, so the check is not vacuous
    np.testing.assert_allclose(np.sqrt(v["M1"] * w["M1"]), PARAMS.M1, rtol=1e-6)
    assert not np.any(np.isin(w["C_e"], v["C_e"]))
    np.testing.assert_array_equal(np.asarray(b.params.C_e), w["C_e"])


def test_distributions_have_their_moments():
    n = 20000
    spec = _spec(
        {"C_e": {"dist": "uniform", "low": 0.8, "high": 1.2},
         "C_r": {"dist": "normal", "std": 0.1},
         "M1": {"dist": "lognormal", "sigma": 0.2},
         "M2": {"dist": "normal", "mode": "absolute", "mean": 3.0, "std": 0.1, "truncate": 2.0},
         "pump.beta": {"dist": "uniform", "spread": 0.2}},
        {"T_inf": {"dist": "normal", "mode": "offset", "std": 4.0},
         "Q_in": {"dist": "lognormal", "mode": "absolute", "median": 1.1e4, "sigma": 0.05}},
    )  # fmt: skip
    s = U.sample(spec, PARAMS, SCEN, KEY, jnp.arange(n))
    v = {k: np.asarray(x) for k, x in s.values.items()}
    se = 1 / math.sqrt(n)

    def close(x, mean, std):
        assert abs(x.mean() - mean) < 5 * std * se, (x.mean(), mean)
        assert abs(x.std() - std) < 5 * std * se * 0.71, (
            x.std(),
            std,
        )  # SE of a std ~ 0.71 sd/sqrt(n)

    close(v["C_e"] / PARAMS.C_e, 1.0, 0.4 / math.sqrt(12))
    assert 0.8 <= (v["C_e"] / PARAMS.C_e).min() and (v["C_e"] / PARAMS.C_e).max() <= 1.2
    close(v["C_r"] / PARAMS.C_r, 1.0, 0.1 * _trunc_std(3.0))
    assert np.abs(v["C_r"] / PARAMS.C_r - 1).max() <= 0.3 + 1e-12
    close(np.log(v["M1"] / PARAMS.M1), 0.0, 0.2 * _trunc_std(3.0))
    close(v["M2"], 3.0, 0.1 * _trunc_std(2.0))
    assert np.abs(v["M2"] - 3.0).max() <= 0.2 + 1e-12
    close(v["pump.beta"] / PARAMS.pump.beta, 1.0, 0.4 / math.sqrt(12))
    close(v["scenario.T_inf"] - 300.0, 0.0, 4.0 * _trunc_std(3.0))
    close(np.log(v["scenario.Q_in"] / 1.1e4), 0.0, 0.05 * _trunc_std(3.0))
    # Independent streams: no correlation between quantities.
    assert abs(np.corrcoef(v["C_e"], v["C_r"])[0, 1]) < 5 * se


def _leaves(params):
    """{dotted name: leaf} of a PlantParams pytree."""
    flat = jax.tree_util.tree_flatten_with_path(params)[0]
    return {".".join(str(k.name) for k in path): x for path, x in flat}


def test_samples_are_valid_and_applied():
    """The bundled spec: every sample is a valid parameter set; each sampled value lies in the
    support its entry declares (and spreads over it), and is what the params, the scenario and
    the noise scale of that sample carry; nothing else moves."""
    spec = U.load_spec()
    n = 2000
    s = U.sample(spec, PARAMS, SCEN, KEY, jnp.arange(n))
    jc.validate_params(s.params)  # every sample is a valid parameter set
    np.testing.assert_array_equal(s.index, np.arange(n))
    for e in spec.entries:
        nominal = float(np.asarray(U._nominal(e, PARAMS, SCEN, PAPER_NOISE_SIGMA)))
        lo, hi = U.support(e, nominal)
        v = np.asarray(s.values[e.name])
        assert v.shape == (n,), e.name
        tol = 1e-12 * max(abs(lo), abs(hi))
        assert lo - tol <= v.min() and v.max() <= hi + tol, (e.name, v.min(), v.max(), lo, hi)
        # 2000 draws of a uniform or a 3-std truncated normal cover most of the support.
        assert v.max() - v.min() > 0.5 * (hi - lo), (e.name, v.min(), v.max(), lo, hi)
        if e.name.startswith("noise."):
            np.testing.assert_allclose(s.noise_scale, v / PAPER_NOISE_SIGMA, rtol=1e-15)
        elif e.name.startswith("scenario."):
            q = e.name.split(".", 1)[1]
            nom, got = getattr(SCEN, q), getattr(s.scenario, q)
            vals = np.asarray(got.values)
            np.testing.assert_allclose(vals[:, 0], v, rtol=1e-15)  # the first knot's level
            if e.mode == "relative":  # the whole profile (and its sinusoid) scaled
                f = v / float(nom.values[0])
                np.testing.assert_allclose(vals, np.outer(f, nom.values), rtol=1e-14)
                np.testing.assert_allclose(got.amplitude, f * float(nom.amplitude), rtol=1e-14)
            else:  # the whole profile shifted
                np.testing.assert_allclose(vals - vals[:, :1], np.broadcast_to(
                    np.asarray(nom.values) - nom.values[0], vals.shape), atol=1e-12)  # fmt: skip
        else:
            np.testing.assert_array_equal(U._get(s.params, e.name), v)
    # The parameters the spec does not name keep their nominal values in every sample.
    nominal, sampled = _leaves(PARAMS), _leaves(s.params)
    assert set(spec.names) - {n for n in spec.names if n.startswith(("scenario.", "noise."))} \
        <= set(nominal)
    for name, x in sampled.items():
        if name not in spec.names:
            np.testing.assert_array_equal(x, np.full(n, nominal[name]), err_msg=name)
    for q in ("Q_in", "Q_o", "T_inf", "T_ed"):  # and so do the scenario's other profiles
        if f"scenario.{q}" not in spec.names:
            np.testing.assert_array_equal(getattr(s.scenario, q).values, np.broadcast_to(
                getattr(SCEN, q).values, (n, *np.shape(getattr(SCEN, q).values))))  # fmt: skip
    if "noise.sigma" not in spec.names:
        np.testing.assert_array_equal(s.noise_scale, np.ones(n))


def test_profile_shapes_move_as_documented():
    scen = dataclasses.replace(SCEN, Q_in=dataclasses.replace(
        SCEN.Q_in, values=np.array([10e3, 14e3]), amplitude=1e3))  # fmt: skip
    spec = _spec(scenario={"Q_in": {"dist": "uniform", "low": 0.9, "high": 1.1},
                           "T_inf": {"dist": "uniform", "mode": "offset", "spread": 5.0}})  # fmt: skip
    s = U.sample(spec, PARAMS, scen, KEY, jnp.arange(4))
    f = np.asarray(s.values["scenario.Q_in"]) / 10e3
    np.testing.assert_allclose(s.scenario.Q_in.values, np.outer(f, [10e3, 14e3]), rtol=1e-14)
    np.testing.assert_allclose(s.scenario.Q_in.amplitude, 1e3 * f, rtol=1e-14)
    np.testing.assert_allclose(s.scenario.T_inf.values[:, 1], s.values["scenario.T_inf"])


def test_noise_sigma_is_drawn_as_a_scale():
    spec = _spec(noise={"sigma": {"dist": "lognormal", "sigma": 0.3}})
    s = U.sample(spec, PARAMS, SCEN, KEY, jnp.arange(5), noise_sigma=0.02)
    np.testing.assert_allclose(s.noise_scale, np.asarray(s.values["noise.sigma"]) / 0.02)
    assert np.all(np.asarray(s.noise_scale) > 0)


def test_sample_jits_and_follows_the_dtype():
    f = jax.jit(lambda p, k, i: U.sample(SMALL, p, SCEN, k, i))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = f(jc.cast(PARAMS, jnp.float32), KEY, jnp.arange(3))
    assert a.params.C_e.dtype == jnp.float32 and a.scenario.T_inf.values.dtype == jnp.float32
    b = U.sample(SMALL, PARAMS, SCEN, KEY, jnp.arange(3))
    assert b.params.C_e.dtype == jnp.float64
    # Draws are made in float32 whatever the dtype: a float32 run sees the same samples.
    for name in SMALL.names:
        np.testing.assert_allclose(a.values[name], b.values[name], rtol=2e-6)


def test_varying_scenario_leaves_are_exactly_the_sampled_ones():
    """The robust objective batches only the scenario leaves flagged here and shares the rest;
    so flagged-shared leaves must be identical across samples, and flagged-varying ones must
    vary (relative mode also scales the sinusoid's amplitude)."""
    sc = jc.get_scenario("paper-test2")
    spec = U.parse_spec({"scenario": {
        "T_inf": {"dist": "uniform", "mode": "absolute", "low": 290.0, "high": 315.0},
        "Q_in": {"dist": "normal", "mode": "relative", "std": 0.05},
    }})  # fmt: skip
    flags = B.varying_scenario_leaves(spec, sc)
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(sc)[0]]
    assert {p for p, f in zip(paths, flags, strict=True) if f} == {".T_inf.values", ".Q_in.values",
                                                       ".Q_in.amplitude"}  # fmt: skip
    S = U.sample(spec, jc.bench(), sc, jax.random.PRNGKey(0), jnp.arange(5))
    leaves = jax.tree_util.tree_leaves(S.scenario)
    for p, x, f in zip(paths, leaves, flags, strict=True):
        x = np.asarray(x)
        assert bool(np.any(x != x[:1])) == (f and p != ".Q_in.amplitude"), p  # amplitude 0 * f
    rows, shared = B.split_scenarios(S.scenario, flags)
    one = B.merge_scenario(jax.tree_util.tree_structure(S.scenario), flags,
                           [r[3] for r in rows], shared)  # fmt: skip
    ref = jax.tree_util.tree_map(lambda x: x[3], S.scenario)
    for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(ref), strict=True):
        np.testing.assert_array_equal(a, b)


# --- bundled specs by name, and specs built on a base ----------------------------------------


def test_hard_spec_is_the_default_with_its_own_entries_replaced():
    default, hard = U.load_spec("default"), U.load_spec("hard")
    assert U.load_spec() == default
    # Same quantities in the same order (so samples.csv columns line up between the two).
    assert hard.names == default.names
    changed = {e.name for e, d in zip(hard.entries, default.entries, strict=True) if e != d}
    assert changed == {"pump.w", "fan.w", "sensor.tau_T", "pump.P_S", "fan.P_S"}
    U.check_spec(hard, PARAMS, SCEN)
    s = U.sample(hard, PARAMS, SCEN, KEY, jnp.arange(4096))
    tau = np.asarray(s.params.sensor.tau_T)
    w = np.asarray(s.params.fan.w) / float(PARAMS.fan.w)
    ps = np.asarray(s.params.pump.P_S) / float(PARAMS.pump.P_S)
    assert 1.0 <= tau.min() < 1.1 and 9.9 < tau.max() <= 10.0
    assert 0.7 <= w.min() < 0.71 and 1.29 < w.max() <= 1.3
    assert 0.8 <= ps.min() < 0.81 and 0.99 < ps.max() <= 1.0


def test_a_spec_file_may_build_on_a_base(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text('[params.C_e]\ndist = "uniform"\nlow = 0.9\nhigh = 1.1\n'
                    '[params.C_r]\ndist = "normal"\nstd = 0.05\n')
    top = tmp_path / "sub" / "top.toml"
    top.parent.mkdir()
    top.write_text('base = "../base.toml"\n[params.C_r]\ndist = "normal"\nstd = 0.2\n'
                   '[scenario.T_inf]\ndist = "uniform"\nmode = "offset"\nlow = -1.0\nhigh = 1.0\n')
    spec = U.load_spec(top)
    assert spec.names == ("C_e", "C_r", "scenario.T_inf")
    assert spec.entries[0] == U.load_spec(base).entries[0]
    assert spec.entries[1].scale == pytest.approx(0.2)
    # The merged spec writes out (config.json) without its base and reads back equal.
    assert U.parse_spec(U.spec_to_dict(spec)) == spec


def test_unknown_bundled_spec_and_bad_base_are_named(tmp_path):
    with pytest.raises(U.SpecError, match=r"'hardest': not a bundled spec \(default, hard\)"):
        U.load_spec("hardest")
    f = tmp_path / "u.toml"
    f.write_text('base = "u.toml"\n[params.C_e]\ndist = "normal"\nstd = 0.1\n')
    with pytest.raises(U.SpecError, match="names this spec itself"):
        U.load_spec(f)
    f.write_text('base = 3\n[params.C_e]\ndist = "normal"\nstd = 0.1\n')
    with pytest.raises(U.SpecError, match=r"u.toml: base = 3: must be a bundled spec"):
        U.load_spec(f)
    # A sweep config's bundled name is checked against the config's own field.
    from jaxcool.sweep import read_sweep_config

    cfg = tmp_path / "sweep.toml"
    cfg.write_text('uncertainty = "hrd"\n')
    with pytest.raises(ValueError, match=r"sweep.toml: uncertainty = 'hrd': not a bundled spec"):
        read_sweep_config(cfg)
    cfg.write_text('uncertainty = "hard"\n')
    assert read_sweep_config(cfg).uncertainty == U.load_spec("hard")
