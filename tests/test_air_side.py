"""The per-sample air side (``SimConfig(air_side="per-sample")``, docs/solvers.md §6.4): the
expansion's order, its gradients, the exact path untouched, and the option's validation."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcool as jc
from jaxcool.cli import main
from jaxcool.plants._base import _air_side, air_side_expansion
from jaxcool.setup import resolve, sim_config


@pytest.mark.parametrize("omega_f0, Q_o, d_omega", [
    (150.0, 0.0, 2.0),  # the fan at its bench speed, parked
    (40.0, 5.0e3, 2.0),  # a slow fan with ram air (C_a linear in both)
    # near rest G_a ~ C_a (eps_a ~ 1): G'' is small and the third-order term shows until
    # d omega is small (at 3 rad/s the ratio is 5.8 at d omega = 1)
    (10.0, 0.0, 0.5),
])  # fmt: skip
def test_expansion_error_is_second_order(omega_f0, Q_o, d_omega):
    """G_a0 + G_a1 (C_a - C_a0) misses the exact G_a by 1/2 G'' dC^2: halving d omega quarters
    the error, and at the expansion point it is exact."""
    p = jc.bench()
    ex = air_side_expansion(p, omega_f0, Q_o)
    assert float(_air_side(p, omega_f0, Q_o, ex)[1]) == float(_air_side(p, omega_f0, Q_o)[1])

    def err(d):
        return abs(float(_air_side(p, omega_f0 + d, Q_o, ex)[1] - _air_side(p, omega_f0 + d,
                                                                            Q_o)[1]))  # fmt: skip

    e1, e2, e4 = err(d_omega), err(d_omega / 2), err(d_omega / 4)
    assert e1 > 0.0
    assert 3.5 < e1 / e2 < 4.5 and 3.5 < e2 / e4 < 4.5, (e1, e2, e4)


def test_ram_air_change_is_covered_by_the_same_slope():
    """A disturbance Q_o that moves inside the sample (evaluated at every stage) moves C_a;
    the expansion in C_a follows it to first order too (the error quarters with the step)."""
    p = jc.bench()
    ex = air_side_expansion(p, 100.0, 2.0e3)

    def err(dQ):
        return abs(float(_air_side(p, 100.0, 2.0e3 + dQ, ex)[1]
                         - _air_side(p, 100.0, 2.0e3 + dQ)[1]))  # fmt: skip

    assert 3.5 < err(400.0) / err(200.0) < 4.5


def _study(plant="hydraulic", duration=0.5, scenario="paper-test2"):
    return resolve(plant, "backstepping", "bench", scenario, duration=duration)


def _sim(st, **cfg):
    return jc.simulate(*st.loop, jax.random.PRNGKey(0), jc.SimConfig(**cfg))


def test_exact_path_never_consults_the_context(monkeypatch):
    """``air_side="exact"`` (today's default) integrates the plant's exact per-stage vector
    field: ``slow_context`` is never called, so the run is the one before the option existed
    (checked bit for bit against main's code when it was added, docs/solvers.md §6.4)."""
    plant = jc.get_plant("hydraulic")

    def fail(*a, **k):
        raise AssertionError("slow_context called on the exact path")

    monkeypatch.setattr(type(plant), "slow_context", fail)
    st = _study(duration=0.1)
    tr = _sim(st, air_side="exact", noise=False, save_every=1)
    assert int(tr.outcome) == jc.Outcome.SOUND


@pytest.mark.parametrize("solver, m", [("rk4", 40), ("implicit-euler", 2)])
def test_per_sample_runs_with_every_solver_and_stays_close(solver, m):
    """With rk4 and a stiff solver the per-sample run is sound, differs from the exact one
    (the expansion is used) and by far less than the accuracy targets over 0.5 s."""
    st = _study()
    a = _sim(st, solver=solver, substeps=m, air_side="exact", noise=False, save_every=1)
    b = _sim(st, solver=solver, substeps=m, air_side="per-sample", noise=False, save_every=1)
    assert int(b.outcome) == jc.Outcome.SOUND
    dT = np.max(np.abs(np.asarray(a.state.dT_r - b.state.dT_r)))
    dw = np.max(np.abs(np.asarray(a.state.omega_f - b.state.omega_f)))
    assert 0.0 < dT < 1.0e-4 and dw < 1.0e-3, (dT, dw)


def test_paper_radiator_has_no_context_and_runs_bit_for_bit():
    """eq. (2)'s air side is linear in omega_f: no context, and per-sample is the exact run."""
    st = _study("hydraulic/eq2", duration=0.1)
    a = _sim(st, air_side="exact", noise=False)
    b = _sim(st, air_side="per-sample", noise=False)
    for x, y in zip(jax.tree_util.tree_leaves((a.state, a.quad)),
                    jax.tree_util.tree_leaves((b.state, b.quad)), strict=True):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("scenario, omega_f0", [("paper-test2", None), ("cold-start", 0.0)])
def test_gradient_finite_and_matches_central_differences(scenario, omega_f0):
    """d(heat rejected + final T_r)/d(UA scale) through the per-sample model: finite and equal
    to central differences of the same discrete model. Also with the fan at rest and no ram
    air (cold-start: C_a = 0, the conductance's double-where branch inside ``jax.jvp``), where
    no heat leaves (T_r = T_inf, G_a = 0) and the gradient is 0: there the check is that it is
    finite (not NaN) and agrees with the differences."""
    st = _study(duration=0.2, scenario=scenario)
    cfg = jc.SimConfig(noise=False, air_side="per-sample", save_every=1, trust_check=False)
    if omega_f0 is not None:
        assert float(st.scenario.init.omega_f) == omega_f0

    def cost(s):
        rad = dataclasses.replace(st.params.radiator, UA=st.params.radiator.UA * s)
        params = dataclasses.replace(st.params, radiator=rad)
        tr = jc.simulate(st.plant, st.controller, params, st.gains, st.scenario,
                         jax.random.PRNGKey(0), cfg)  # fmt: skip
        return tr.quad.heat_out + 1.0e3 * tr.final_state.dT_r

    s0, h = 1.0, 1.0e-5
    g = float(jax.grad(cost)(jnp.asarray(s0)))
    fd = (float(cost(s0 + h)) - float(cost(s0 - h))) / (2 * h)
    assert np.isfinite(g) and (g != 0.0 or omega_f0 == 0.0)
    assert abs(g - fd) <= 1e-5 * abs(fd) + 1e-9, (g, fd)


def test_option_is_validated_at_the_edge():
    with pytest.raises(ValueError, match=r"air_side = 'bogus'; valid: exact, per-sample"):
        jc.SimConfig(air_side="bogus")
    with pytest.raises(ValueError, match="needs control = 'sampled'"):
        jc.SimConfig(air_side="per-sample", control="continuous")
    with pytest.raises(ValueError, match=r"cfg\.toml.*air_side"):
        sim_config({"air_side": 3}, "cfg.toml")
    # continuous control keeps the exact air side whatever the plant's default
    plant = jc.get_plant("hydraulic")
    assert not jc.SimConfig(control="continuous").per_sample_air_side(plant)
    assert jc.SimConfig(air_side="per-sample").per_sample_air_side(plant)
    assert not jc.SimConfig(air_side="exact").per_sample_air_side(plant)


def test_cli_refuses_a_bad_mode_in_one_line(tmp_path, capsys):
    assert main(["simulate", "--air-side", "sometimes", "--duration", "0.1",
                 "--no-progress", "--out", str(tmp_path / "o")]) == 2  # fmt: skip
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "air_side" in err[0] and "per-sample" in err[0], err
