"""The continuous-time controller mode (``SimConfig(control="continuous")``, docs/solvers.md §9)
and its integrator ``implicit-euler-ls``."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcool as jc
from jaxcool.setup import resolve

#: The check gains: speed loops J/(x_m K) of 1.5 ms (pump) and 2.7 ms (fan), slow
#: enough for a 0.2 ms sampled-data run to be near continuous itself.
_CHECK_GAINS = {"K_e": 6000.0, "K_r": 6000.0, "K_p": 20.0, "K_f": 2500.0}


def _hot_fig3(duration=10.0):
    """paper-fig3 started above the set-point (T_e 324 K > T_ed 322 K): the pump target rises
    above omega_po and the fan starts, so both speed loops move within the run."""
    sc = jc.shorten(jc.get_scenario("paper-fig3"), duration)
    return dataclasses.replace(sc, init=dataclasses.replace(sc.init, T_e=324.0, T_r=318.0))


def _paper_run(control, gains=None, scenario=None, **sim):
    st = resolve("paper", "backstepping-paper", "bench", scenario or _hot_fig3(), gains=gains,
                 sim={"control": control, "save_every": 1, "noise": False, **sim})
    return jc.simulate(*st.loop, jax.random.PRNGKey(0), st.sim)


def _on_grid(traj, every):
    """T_e, omega_p, omega_f at the 5 ms grid of a run saved every ``every`` samples."""
    return [np.asarray(x)[::every] for x in (traj.T_e, traj.state.omega_p, traj.state.omega_f)]


def test_control_mode_is_validated():
    with pytest.raises(ValueError, match="control = 'digital'; valid: sampled, continuous"):
        jc.SimConfig(control="digital")
    assert jc.SimConfig().control == "sampled"


def test_a_law_that_ignores_its_inputs_runs_the_same_in_both_modes():
    """With the constant law (its command reads neither the measurement nor the time) the
    continuous mode must reduce to the sampled one on the same solver: the noise goes to the
    measurement only, the plant runs on its own parameters and disturbances at each stage's
    time, and the records, energies, metrics and trust ratio are the sampled run's. (The mode
    being a different run for a law that reads its inputs is shown by the tests below.)"""
    sc = jc.shorten(jc.get_scenario("paper-test2"), 0.5)
    # a heat input that moves within a sample, so a disturbance held per sample would show
    sc = dataclasses.replace(sc, Q_in=dataclasses.replace(sc.Q_in, amplitude=3000.0,
                                                          period=0.02))  # fmt: skip
    st = resolve("paper", "constant", "bench", sc, sim={"save_every": 5, "solver": "rk4"})
    key = jax.random.PRNGKey(3)
    a = jc.simulate(*st.loop, key, st.sim)
    b = jc.simulate(*st.loop, key, dataclasses.replace(st.sim, control="continuous"))
    assert bool(a.sound) and bool(b.sound)
    assert float(np.ptp(np.asarray(a.meas.T_e))) > 0.05  # the noise is on
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-12, atol=1e-12)


def test_line_search_finds_the_band_between_two_clips():
    """A speed loop of 15 us between two clips (the printed pump gain on the paper plant): plain
    Newton from a clipped start cycles between the clips; the line-searched backward Euler lands
    on the exact backward Euler solution (here on the linear piece)."""
    c, K, M, r, h = 7700.0, 6.7e4, 4.0e4, 35.0, 2.5e-3

    def f(t, y):
        s = y[0]
        return (c - M * jnp.clip(K * (s - r) / M, 0.0, 1.0), 0.0 * s)

    s0 = jnp.asarray(r - 0.085)  # X = 0 at the start (clipped), the solution is inside the band
    exact = (s0 + h * c + h * K * r) / (1.0 + h * K)
    assert 0.0 < K * (exact - r) < M
    kw = dict(storage=lambda s: 0.0 * s, scale=1.0)
    y0 = (s0, jnp.asarray(0.0))
    ls = jc.SOLVERS["implicit-euler-ls"](f, 0.0, y0, jnp.asarray(h), 1, **kw)[0]
    plain = jc.SOLVERS["implicit-euler"](f, 0.0, y0, jnp.asarray(h), 1, **kw)[0]
    assert abs(float(ls - exact)) < 1e-9
    assert abs(float(plain - exact)) > 1.0


@pytest.mark.slow
def test_continuous_converges_to_a_fast_sampled_run():
    """The continuous mode (5 ms noise samples, implicit-euler-ls) against the same law sampled
    at 0.04 ms (one RK4 step per sample, 37 samples per pump time constant), noise off, 5 s
    from a hot start (the pump accelerates from 35 to 90 rad/s in 15 ms, then follows its
    target): the error falls with the step, 2 -> 10 steps per sample (first order), and at 10
    it is within 0.4 rad/s and 4e-4 K (measured 0.26 rad/s, 2.2e-4 K; docs/solvers.md §9)."""
    sc = _hot_fig3(5.0)
    ref = _on_grid(_paper_run("sampled", _CHECK_GAINS, scenario=sc, control_dt=4e-5, substeps=1,
                              solver="rk4"), 125)  # fmt: skip
    errs = {}
    for m in (2, 10):
        cont = _on_grid(_paper_run("continuous", _CHECK_GAINS, scenario=sc, substeps=m), 1)
        errs[m] = [float(np.max(np.abs(a - b))) for a, b in zip(cont, ref, strict=True)]
    assert float(np.ptp(ref[1])) > 40.0  # the pump loop really moved
    for k in (0, 1):  # T_e, omega_p
        assert errs[10][k] < 0.35 * errs[2][k], errs
    assert errs[10][0] < 4e-4 and errs[10][1] < 0.4, errs


@pytest.mark.slow
def test_continuous_printed_gains_step_is_converged_and_trusted():
    """The printed gains (15 us pump loop) with noise: two implicit-euler-ls steps per 5 ms
    sample agree with eight, and the run is sound (trusted: the check compares the same closed
    loop at twice the sub-steps)."""
    sc = jc.shorten(jc.get_scenario("paper-fig3"), 2.0)
    a = _paper_run("continuous", scenario=sc, noise=True)
    b = _paper_run("continuous", scenario=sc, noise=True, substeps=8)
    assert bool(a.sound) and bool(b.sound)
    wp = np.asarray(a.state.omega_p)
    assert wp.min() > 30.0  # no chatter: the pump holds omega_po = 35 rad/s
    np.testing.assert_allclose(wp, np.asarray(b.state.omega_p), atol=0.05)
    np.testing.assert_allclose(np.asarray(a.T_e), np.asarray(b.T_e), atol=1e-4)


def test_cli_control_flag_and_gain_file_sim_table(tmp_path, capsys):
    """``--control`` is refused with one line when unknown; a gain file's ``sim`` table sets
    the mode and ``--control`` wins over it; an unknown ``sim`` field names the file."""
    import argparse
    import json

    from jaxcool._cli_parser import build_parser
    from jaxcool._continuous import CONTROL_MODES
    from jaxcool.cli import _control, main
    from jaxcool.setup import load_gains_file

    # the parser spells the modes out (it must answer --help without loading jax): the same list
    for cmd in ("simulate", "reproduce", "sweep"):
        sub = build_parser()._subparsers._group_actions[0].choices[cmd]
        flag = next(a for a in sub._actions if "--control" in a.option_strings)
        assert tuple(flag.choices) == CONTROL_MODES, cmd

    with pytest.raises(SystemExit) as e:
        main(["simulate", "--control", "digital", "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "--control" in err and "continuous" in err and len(err.splitlines()) == 1
    f = tmp_path / "g.json"
    f.write_text(json.dumps({"controller": "backstepping-paper", "sim": {"control": "continuous"},
                             "gains": {"K_p": 20.0}}))
    sim = load_gains_file(f).sim
    def flags(control=None, air_side=None):  # the two flags _control reads, as parsed
        return argparse.Namespace(control=control, air_side=air_side)

    assert _control(flags(), sim) == {"control": "continuous"}
    assert _control(flags("sampled"), sim) == {"control": "sampled"}
    assert _control(flags("sampled", "per-sample"), sim) == {"control": "sampled",
                                                             "air_side": "per-sample"}
    f.write_text(json.dumps({"gains": {"K_p": 20.0}, "sim": {"mode": "continuous"}}))
    with pytest.raises(ValueError, match=r"g.json: sim: unknown field\(s\) mode; valid: .*control"):
        load_gains_file(f)
    # a bad value is refused on load, with the file named (not later as a bare "sim: ...")
    f.write_text(json.dumps({"gains": {"K_p": 20.0}, "sim": {"control": "digital"}}))
    with pytest.raises(ValueError, match=r"g.json: sim: control = 'digital'; valid: sampled"):
        load_gains_file(f)
    f.write_text(json.dumps({"gains": {"K_p": 20.0}, "sim": []}))
    with pytest.raises(ValueError, match=r"g.json: sim = \[\]: must be a table"):
        load_gains_file(f)
    f.write_text(json.dumps({"gains": {"K_p": 20.0}, "sim": None}))  # null: no sim table
    assert load_gains_file(f).sim == {}


def test_bundled_fig3_gains_load_for_their_controller():
    from jaxcool.reproduce import FIG3_GAINS, bundled_gains
    from jaxcool.setup import resolve_gains

    f = bundled_gains(FIG3_GAINS)
    assert (f.controller, f.plant, f.sim) == ("backstepping-paper", "paper",
                                              {"control": "continuous"})
    resolve_gains(jc.get_controller(f.controller), f.gains)  # names and signs valid


def test_steady_engine_temperature_and_pump_flow():
    """Fig. 3's pump-speed explanation: under eq. (2) the equilibrium T_e is
    T_inf + (Q_in - Q_o)/(M2 omega_f) whatever the pump speed; on the bounded (NTU) radiator a
    faster pump lowers it."""
    from jaxcool.reproduce import steady_T_e

    p = jc.bench()
    expected = 300.0 + (24e3 - 15e3) / (p.M2 * 150.0)
    for w in (40.0, 150.0):
        assert abs(steady_T_e("hydraulic/eq2", w, 150.0, 24e3, 15e3) - expected) < 1e-9
    assert steady_T_e("hydraulic", 150.0, 150.0, 24e3, 15e3) < \
        steady_T_e("hydraulic", 40.0, 150.0, 24e3, 15e3) - 1.0
