"""Gradient-based tuning: gradients vs finite differences, forward == reverse, the guard on
non-finite steps, exact resume, config validation and the CLI."""

import csv
import dataclasses
import json
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcool as jc
from jaxcool.cli import main
from jaxcool.setup import PAPER_SENSORS, load_params, scenario_params
from jaxcool.tuning import (
    LR_LINEAR,
    ConfigError,
    CostWeights,
    Data,
    Problem,
    build,
    cost_function,
    initial_state,
    iterate,
    new_record,
    objective,
    parse_config,
    run_tune,
    value_and_grad,
)


def _problem(controller, plant, tune, duration=1.0, scenario="paper-test2"):
    ctrl = jc.get_controller(controller)
    sc = dataclasses.replace(jc.get_scenario(scenario), duration=duration, settle=duration / 4)
    # On the `paper` plant, the paper's model in every piece, as `jaxcool reproduce` runs it
    # (docs/model.md §11): constant loads, ideal temperature sensors, noise-free pressures. The
    # bench set's own defaults (fan-law loads, 2.5 s sensor lag) are not the paper's: with the
    # fan-law load the fan's torque is 0 at rest, so over 1 s of paper-fig3 X_f sits at its
    # clip X_f = 1 and dJ/dK_f = 0 exactly.
    if plant == "paper":
        params = load_params("bench", overrides=PAPER_SENSORS, load="constant")
    else:
        params = jc.bench()
    prob = Problem(plant=jc.get_plant(plant), controller=ctrl,
                   sim=jc.SimConfig(save_every=10), tune=tune)
    data = Data(params=params, scenarios=(sc,), scenario_weights=jnp.ones(1),
                base_gains=ctrl.default_gains())
    w = CostWeights(rms=1.0, peak=0.5, power=0.5)
    return prob, data, w


def _fd_check(prob, data, w, h=1e-5):
    key = jax.random.PRNGKey(3)
    th = prob.theta(data.base_gains)
    f = jax.jit(lambda t: objective(prob, t, w, key, data)[0])
    g = jax.grad(f)(th)
    fd = np.array([(f(th.at[i].add(h)) - f(th.at[i].add(-h))) / (2 * h)
                   for i in range(th.shape[0])])
    return np.asarray(g), fd


@pytest.mark.parametrize("controller,plant,tune,scenario,duration,h", [
    # The published law on the paper's plant (eqs. 12-14). Over 1 s of paper-fig3 T_vr sits at
    # its clip (dJ/dK_r = 0 exactly); on paper-test2 K_r acts, but weakly (dJ/dlogK_r = 2.5e-8
    # against 4e-2 for K_e: a change of J at round-off level, where central differences
    # wander by 1 % with the step), so it is held to the vector-wise bound. Longer horizons are no check:
    # the loop runs away (eq. 14), and at 2 s of paper-fig3 a switch of the law inside the
    # difference interval gives FD -460 against AD 3.8e5; at 10 s the gradients reach 1e19.
    # ~95-110 s (its reverse pass's compile): the corrected law's hydraulic case below stays in
    # the default run; the published law's gradient is checked with -m slow
    pytest.param("backstepping-paper", "paper", ("K_e", "K_p", "K_f"), "paper-fig3", 1.0, 1e-5,
                 marks=pytest.mark.slow),
    pytest.param("backstepping-paper", "paper", ("K_e", "K_r", "K_p"), "paper-test2", 0.5, 1e-5,
                 marks=pytest.mark.slow),  # ~120 s; the same law's fig3 case stays in the default run
    ("backstepping", "hydraulic", ("K_e", "K_r", "K_p", "K_f", "K_Pp", "K_Pf"), "paper-test2",
     1.0, 1e-5),
])
def test_reverse_gradient_matches_central_differences(controller, plant, tune, scenario,
                                                      duration, h):
    """Reverse mode through the checkpointed scan (noise on, fixed key) vs central differences
    in log-gain, float64: relative error below 1e-4 for each gain whose sensitivity is at least
    1e-5 of the largest, and below 1e-4 of the largest for the rest."""
    prob, data, w = _problem(controller, plant, tune, duration, scenario)
    g, fd = _fd_check(prob, data, w, h)
    assert np.all(np.abs(g) > 0), g
    big = np.abs(fd) >= 1e-5 * np.max(np.abs(fd))
    np.testing.assert_allclose(g[big], fd[big], rtol=1e-4, atol=0)
    np.testing.assert_allclose(g, fd, rtol=0, atol=1e-4 * np.max(np.abs(fd)))
    if controller == "backstepping":
        # forward-mode sensitivities give the same gradient as reverse mode
        from jaxcool.tuning import value_and_grad

        th, key = prob.theta(data.base_gains), jax.random.PRNGKey(3)
        gf = jax.jit(value_and_grad(prob, "forward"))(th, w, key, data)[2]
        np.testing.assert_allclose(gf, g, rtol=1e-9, atol=1e-12 * np.max(np.abs(g)))


# One small PID problem for the run-level tests: they share its compiled step (the step is
# cached per problem and optimiser, and a constant schedule does not depend on the iterations).
PID_TOML = """
[run]
controller = "pid"
iterations = 4
checkpoint_every = 2
seed = 1
[[scenario]]
name = "paper-test2"
duration = 1.0
settle = 0.25
[noise]
keys = 2
[gains]
tune = ["K_P", "K_D"]
[[gains.starts]]
K_P = 0.5
[optimizer]
learning_rate = 0.3
"""


def _cfg(tmp_path, **over):
    data = tomllib.loads(PID_TOML)
    for k, v in over.items():
        data[k] = {**data.get(k, {}), **v}
    return parse_config(data)


def _resume_matches(cfg, tmp_path, stop):
    """Run ``cfg`` uninterrupted into a/, and stopped after ``stop`` steps then resumed into
    b/: the same gains (to 1e-12) and the same history but for the wall times. Returns the
    uninterrupted run's summary."""
    full = run_tune(cfg, tmp_path / "a", progress=False, plots=False)
    stopped = run_tune(cfg, tmp_path / "b", progress=False, plots=False, stop_after=stop)
    assert stopped == {"stopped_at": stop}
    resumed = run_tune(cfg, tmp_path / "b", resume=True, progress=False, plots=False)
    for r0, r1 in zip(full["runs"], resumed["runs"], strict=True):
        for k in r0["gains"]:
            assert r1["gains"][k] == pytest.approx(r0["gains"][k], rel=1e-12, abs=0)
    h0 = list(csv.DictReader(open(tmp_path / "a" / "history.csv")))
    h1 = list(csv.DictReader(open(tmp_path / "b" / "history.csv")))
    assert len(h0) == len(h1)
    for r0, r1 in zip(h0, h1, strict=True):
        r0.pop("wall_s"), r1.pop("wall_s")
        assert r0 == r1
    return full


def test_resume_equals_uninterrupted_run(tmp_path):
    cfg = _cfg(tmp_path)
    full = _resume_matches(cfg, tmp_path, 2)
    # the tuned gains are better than the initial ones on the tuning cost
    assert full["J"] < full["J_initial"]
    # a checkpoint from another config is refused with the differing field named
    other = dataclasses.replace(cfg, learning_rate=0.2)
    with pytest.raises(ValueError, match="learning_rate"):
        run_tune(other, tmp_path / "b", resume=True, progress=False, plots=False)


def _infinite_proposal(setup):
    """The initial state as if step 1 had proposed infinite gains (step 0's bad initial gains
    are an error)."""
    state = initial_state(setup)
    return dataclasses.replace(state, theta=state.theta + jnp.inf, prev_theta=state.theta,
                               iteration=jnp.asarray(1, jnp.int32))


def test_non_finite_step_is_rejected_and_backtracked():
    """A step whose cost or trajectory is not finite is never applied: the run returns to its
    last good gains with half the step. (The valve clips keep even absurd finite gains finite,
    so infinite gains stand in for a step that went wrong.)"""
    setup = build(_cfg(None))
    state = _infinite_proposal(setup)
    rec = new_record(setup)
    msgs = []
    state = iterate(setup, state, rec, 2, on_step=lambda s, rows, m: msgs.extend(m) or False)
    assert not rec["history"][-1]["accepted"]
    assert msgs and "step rejected" in msgs[0]
    np.testing.assert_array_equal(np.asarray(state.theta), np.asarray(setup.theta0))
    np.testing.assert_array_equal(np.asarray(state.scale), 0.5)


def test_rejected_step_messages_say_why():
    """The message of a rejected step names its cause: a NaN cost, an infinite gradient, or a
    finite run that was not sound (an untrusted step must not read as a NaN)."""
    from jaxcool.tuning._run import update_record

    info = {"J": np.array([np.nan, 1.0, 1.0]), "grad": np.array([[0.0], [np.inf], [0.5]]),
            "aux": {"finite": np.array([True, True, False])}, "theta": np.zeros((3, 1))}
    rows = [{"iteration": 4, "J": float(J), "accepted": False} for J in info["J"]]
    rec = {"history": [], "best_J": [np.inf] * 3, "best_theta": [[0.0]] * 3,
           "best_iteration": [-1] * 3, "rejected": [0] * 3}
    msgs = update_record(rec, info, rows)
    assert "run 0: cost not finite at these gains" in msgs[0]
    assert "run 1: gradient not finite at these gains" in msgs[1]
    assert "run 2: trajectory not sound" in msgs[2] and "untrusted" in msgs[2]
    assert "cost not finite" not in msgs[2] and rec["rejected"] == [1, 1, 1]


@pytest.mark.parametrize("over,match", [
    ({"run": {"controller": "nope"}}, "run.controller"),
    ({"gains": {"tune": ["K_X"]}}, "gains.tune"),
    ({"optimizer": {"name": "adamm"}}, "optimizer.name"),
    ({"optimizer": {"learning_rate": -1.0}}, "optimizer.learning_rate"),
    ({"cost": {"powr": 1.0}}, "cost: unknown field"),
    ({"noise": {"keys": 0}}, "noise.keys"),
    ({"noise": {"enabled": False, "keys": 2}}, "noise.keys = 2: with noise.enabled = false"),
    # options optax takes only inside the jitted step's trace: refused on load, not a traceback
    ({"optimizer": {"name": "sgd", "options": {"momentum": "a"}}},
     r"optimizer.options = \{'momentum': 'a'\}: optax.sgd refuses these keyword arguments"),
    ({"optimizer": {"options": {"b3": 0.5}}}, "optimizer.options = .*optax.adam"),
    ({"optimizer": {"options": {"learning_rate": 0.5}}}, "optimizer.options.learning_rate"),
])
def test_config_errors_name_the_field(tmp_path, over, match):
    with pytest.raises(ConfigError, match=match):
        _cfg(tmp_path, **over)


def _lbfgs_cfg(**options):
    data = tomllib.loads(PID_TOML)
    data["run"]["iterations"] = 3
    data["optimizer"] = {"name": "lbfgs", **({"options": options} if options else {})}
    return parse_config(data)


@pytest.mark.slow  # 220-390 s on 2 cores (compile of the line search); the gradient test below stays
def test_lbfgs_decreases_the_cost_and_resumes_identically(tmp_path):
    """L-BFGS with its zoom line search, two starts as one vmapped batch: the tuned cost is
    below the initial one on the fixed evaluation key, every accepted step's line-search step
    length is recorded (0 where the search was refused), and a run stopped after 1 step and
    resumed ends on the same gains
    and history as an uninterrupted one (the line search's state is in the checkpoint)."""
    cfg = _lbfgs_cfg(max_linesearch_steps=4)
    full = _resume_matches(cfg, tmp_path, 1)
    assert full["J"] < full["J_initial"]
    for run in full["runs"]:
        assert run["J"] < run["J_initial"]
    rows = list(csv.DictReader(open(tmp_path / "a" / "history.csv")))
    # a taken step has a positive length; a refused search (uphill) took none
    assert all(float(r["lr"]) > 0 for r in rows if r["accepted"] == "True"
               and r["uphill"] == "False")  # fmt: skip
    assert all(float(r["lr"]) == 0 for r in rows if r["uphill"] == "True")


@pytest.mark.slow  # ~170 s (the line search's compile); the L-BFGS guard test stays in the default run
def test_lbfgs_cost_function_gradient_is_the_tuners_gradient():
    """The cost function the line search differentiates (a custom VJP carrying the forward
    sensitivities) has the gradient of ``value_and_grad`` in both modes."""
    setup = build(_lbfgs_cfg())
    key = jax.random.PRNGKey(5)
    th = setup.theta0[1]
    w = jax.tree_util.tree_map(lambda x: x[1], setup.weights)
    J_ref, _, g_ref = value_and_grad(setup.problem, "reverse")(th, w, key, setup.data)
    for mode in ("forward", "reverse"):
        J, g = jax.jit(jax.value_and_grad(cost_function(setup.problem, mode, w, key,
                                                        setup.data)))(th)
        np.testing.assert_allclose(float(J), float(J_ref), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-8)


def test_lbfgs_non_finite_step_is_rejected_and_backtracked():
    """The guard works for L-BFGS as for Adam: an infinite proposal is not applied, the run
    goes back to its previous gains and optimiser state with half the step."""
    import optax

    setup = build(_lbfgs_cfg(max_linesearch_steps=4))  # the descent test's compiled step
    rec = new_record(setup)
    state = iterate(setup, _infinite_proposal(setup), rec, 2)
    assert not any(r["accepted"] for r in rec["history"])
    # a rejected run runs no line search (each trial a cost and gradient at bad gains): its
    # step length is still the initial state's
    lr0 = np.asarray(optax.tree.get(initial_state(setup).opt_state, "learning_rate"))
    assert [r["lr"] for r in rec["history"]] == [float(lr0[r["run"]]) for r in rec["history"]]
    np.testing.assert_array_equal(np.asarray(state.theta), np.asarray(setup.theta0))
    np.testing.assert_array_equal(np.asarray(state.scale), 0.5)


def test_lbfgs_steps_do_not_recompile_and_keep_to_their_trials():
    """Two accepted L-BFGS steps (the guard test's compiled step): the second adds nothing to
    the step's jit cache (a static argument or closure that changed per step would add an
    entry), and each line search ran between 1 and ``max_linesearch_steps`` trials: a step
    costs its trials plus one cost and gradient, and no more compiles. A search that found no
    lower cost (``uphill``) left its run where it was, with a fresh optimiser state."""
    import optax

    setup = build(_lbfgs_cfg(max_linesearch_steps=4))
    state, sizes = initial_state(setup), []
    for _ in range(2):
        state, info = setup.step(state, setup.weights, setup.seed_key, setup.data)
        jax.block_until_ready(state)
        sizes.append(setup.step.func._cache_size())
        assert np.all(np.asarray(info["ok"]))
        trials, uphill = np.asarray(info["trials"]), np.asarray(info["uphill"])
        assert np.all((trials >= 1) & (trials <= 4)), trials
        # a refused search (here run 0's second: 4 trials, none lower) leaves its run where
        # it was, with a fresh state (no trials counted yet) and step length 0
        np.testing.assert_array_equal(np.asarray(state.theta)[uphill],
                                      np.asarray(info["theta"])[uphill])  # fmt: skip
        fresh = np.asarray(optax.tree.get(state.opt_state, "num_linesearch_steps"))[uphill]
        np.testing.assert_array_equal(fresh, 0)
        np.testing.assert_array_equal(np.asarray(info["lr"])[uphill], 0.0)
    assert sizes[1] == sizes[0]


def _toy_lbfgs():
    from jaxcool.tuning._optimize import OptimizerSpec, make_optimizer

    return make_optimizer(OptimizerSpec("lbfgs", None, "constant", 0, None,
                                        (("max_linesearch_steps", 4),)))  # fmt: skip


def _guarded(opt, f, g, state, x):
    """``guarded_line_search`` at ``x`` with gradient ``g``, jitted, and optax's own update."""
    from jaxcool.tuning._optimize import guarded_line_search

    u, new_state, search = jax.jit(lambda s: guarded_line_search(opt, g, s, x, f(x), f))(state)
    plain_u, plain_state = opt.update(g, state, x, value=f(x), grad=g, value_fn=f)
    return u, new_state, jax.tree_util.tree_map(np.asarray, search), plain_u, plain_state


def _assert_trees_equal(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def optax_get(tree, name):
    import optax

    return np.asarray(optax.tree.get(tree, name))


_QUAD = lambda x: jnp.sum(x**2)  # noqa: E731
_X0 = jnp.array([1.0, -2.0])


def test_guarded_line_search_takes_a_descent_step_unchanged():
    """Where the zoom search finds a lower cost, the guard passes optax's update and state on,
    with the step length it chose and its trial count."""
    opt = _toy_lbfgs()
    state = opt.init(_X0)
    u, new_state, search, plain_u, plain_state = _guarded(opt, _QUAD, jax.grad(_QUAD)(_X0),
                                                          state, _X0)  # fmt: skip
    assert not search["uphill"] and float(_QUAD(_X0 + u)) < float(_QUAD(_X0))
    np.testing.assert_allclose(np.asarray(u), np.asarray(plain_u), rtol=1e-12)
    _assert_trees_equal(new_state, plain_state)
    assert float(search["lr"]) == float(optax_get(plain_state, "learning_rate")) > 0
    assert 1 <= int(search["trials"]) <= 4


def test_guarded_line_search_refuses_an_uphill_step():
    """After one descent step (so the state holds curvature memory), a gradient of the wrong
    sign makes every trial climb: optax alone would take its last trial (above the start's
    cost); the guard takes no step, reports step length 0 and the trials it spent, and
    restarts from ``opt.init`` at the current point."""
    opt = _toy_lbfgs()
    u0, s1, _, _, _ = _guarded(opt, _QUAD, jax.grad(_QUAD)(_X0), opt.init(_X0), _X0)
    x1 = _X0 + u0
    u, new_state, search, plain_u, _ = _guarded(opt, _QUAD, -jax.grad(_QUAD)(x1), s1, x1)
    assert float(_QUAD(x1 + plain_u)) > float(_QUAD(x1))  # what optax alone does: uphill
    assert search["uphill"] and float(search["lr"]) == 0.0 and int(search["trials"]) == 4
    np.testing.assert_array_equal(np.asarray(u), 0.0)
    _assert_trees_equal(new_state, opt.init(x1))


def test_guarded_line_search_refuses_a_search_whose_every_trial_is_infinite():
    """A cost that is +inf at every trial (every trial run unsound, as ``cost_function``
    returns it): optax answers with a step of length 0 at the start's own value, and would
    keep 0 as the next search's first guess, so the run would never move again. The guard
    treats it as a refusal (not strictly below J) and restarts the state."""
    opt = _toy_lbfgs()
    f = lambda x: jnp.where(jnp.all(x == _X0), _QUAD(x), jnp.inf)  # noqa: E731
    state = opt.init(_X0)
    u, new_state, search, plain_u, plain_state = _guarded(opt, f, jax.grad(_QUAD)(_X0), state,
                                                          _X0)  # fmt: skip
    assert float(optax_get(plain_state, "learning_rate")) == 0.0  # optax alone: stuck at 0
    np.testing.assert_array_equal(np.asarray(plain_u), 0.0)
    assert search["uphill"] and float(search["lr"]) == 0.0
    np.testing.assert_array_equal(np.asarray(u), 0.0)
    _assert_trees_equal(new_state, opt.init(_X0))


@pytest.mark.parametrize("optimizer,match", [
    ({"clip_norm": 1.0}, "optimizer.clip_norm"),
    ({"options": {"memory_sise": 5}}, "optimizer.options: unknown field"),
    ({"options": {"memory_size": 0}}, "optimizer.options.memory_size"),
    ({"options": {"max_linesearch_steps": 2.5}}, "optimizer.options.max_linesearch_steps"),
    ({"options": {"max_learning_rate": -1.0}}, "optimizer.options.max_learning_rate"),
    ({"learning_rate": 0.0}, "optimizer.learning_rate"),
    # a schedule of no learning rate would do nothing (and recompile on every --iterations)
    ({"schedule": "cosine"}, "optimizer.schedule = \"cosine\": a schedule scales"),
])
def test_lbfgs_config_errors_name_the_field(optimizer, match):
    data = tomllib.loads(PID_TOML)
    data["optimizer"] = {"name": "lbfgs", **optimizer}
    with pytest.raises(ConfigError, match=match):
        parse_config(data)


def test_zero_gain_cannot_be_tuned_in_log_space(tmp_path):
    with pytest.raises(ConfigError, match="gains.initial.K_I"):
        _cfg(tmp_path, gains={"tune": ["K_P", "K_I"], "initial": {"K_I": 0.0}})
    # a default gain of 0 (backstepping's pump pressure integral) is refused when tuned
    cfg = parse_config({"run": {"controller": "backstepping"},
                        "scenario": [{"name": "paper-test2"}],
                        "gains": {"tune": ["K_e", "K_IPp"]}})
    with pytest.raises(ValueError, match="gains.initial.K_IPp"):
        build(cfg)


def test_switch_gain_is_refused_as_tuned_and_off_its_two_values():
    """backstepping's hold_X_only selects the speed loops' anti-windup: a switch (0 or 1), set
    in gains.initial or by --gain, never tuned (no gradient flows through it)."""
    from jaxcool import get_controller
    from jaxcool.setup import resolve_gains

    base = {"run": {"controller": "backstepping"}, "scenario": [{"name": "paper-test2"}]}
    with pytest.raises(ConfigError, match=r"gains.tune = .*hold_X_only is a switch"):
        parse_config({**base, "gains": {"tune": ["K_e", "hold_X_only"]}})
    with pytest.raises(ConfigError, match=r"gains.initial.hold_X_only = 0.5: is a switch"):
        parse_config({**base, "gains": {"tune": ["K_e"], "initial": {"hold_X_only": 0.5}}})
    cfg = parse_config({**base, "gains": {"tune": ["K_e"], "initial": {"hold_X_only": 1.0}}})
    assert cfg.initial == {"hold_X_only": 1.0}
    ctrl = get_controller("backstepping")
    with pytest.raises(ValueError, match="hold_X_only = 2.0: is a switch.*valid: 0 or 1"):
        resolve_gains(ctrl, {"hold_X_only": 2.0})
    assert resolve_gains(ctrl, {"hold_X_only": 1.0}).hold_X_only == 1.0
    assert ctrl.default_gains().hold_X_only == 0.0  # the law as designed


def test_cli_tune_writes_results_and_bad_config_exits_2(tmp_path, capsys):
    cfgfile = tmp_path / "t.toml"
    cfgfile.write_text(PID_TOML.replace("iterations = 4", "iterations = 2"))
    out = tmp_path / "out"
    assert main(["tune", "--config", str(cfgfile), "--out", str(out), "--no-progress"]) == 0
    best = json.loads((out / "best_gains.json").read_text())
    # every gain of the controller, tuned or not, so `--gains FILE` reruns exactly this law
    assert set(best["gains"]) == {f.name for f in dataclasses.fields(jc.controllers.PIDGains)}
    assert best["gains"]["tau_T"] == 0.0  # not tuned (off at 0), kept at its value
    for f in ("history.csv", "cost_history.png", "tuned_vs_initial.png", "config.toml"):
        assert (out / f).exists(), f
    assert "gains:" in capsys.readouterr().out
    cfgfile.write_text('[run]\ncontroller = "pid"\niterations = 0\n')
    assert main(["tune", "--config", str(cfgfile), "--out", str(out)]) == 2
    assert "run.iterations" in capsys.readouterr().err


def test_pareto_front_over_lambda(tmp_path, capsys):
    """Two lambdas tuned as one batch: the larger power weight ends at lower P_sys; Table 3
    and the untuned point are in the front; bad config exits 2."""
    (tmp_path / "pid.toml").write_text(PID_TOML)
    (tmp_path / "p.toml").write_text('configs = ["pid.toml"]\nlambdas = [0.0, 20.0]\n')
    out = tmp_path / "front"
    assert main(["pareto", "--config", str(tmp_path / "p.toml"), "--out", str(out),
                 "--no-progress"]) == 0
    rows = list(csv.DictReader(open(out / "front.csv")))
    tuned = {float(r["lambda"]): r for r in rows if r["kind"] == "tuned"}
    assert set(tuned) == {0.0, 20.0}
    assert float(tuned[20.0]["p_sys_W"]) < float(tuned[0.0]["p_sys_W"])
    assert {r["kind"] for r in rows} == {"tuned", "untuned", "paper Table 3"}
    assert (out / "front.png").exists()
    (tmp_path / "p.toml").write_text('configs = ["pid.toml"]\nlambdas = [-1.0]\n')
    assert main(["pareto", "--config", str(tmp_path / "p.toml"), "--out", str(out)]) == 2
    assert "lambdas" in capsys.readouterr().err


def test_risk_measures():
    from jaxcool.tuning import RobustSpec, risk

    J = jnp.arange(1.0, 11.0)  # 1..10
    assert float(risk(J, RobustSpec(measure="mean"))) == pytest.approx(5.5)
    assert float(risk(J, RobustSpec(measure="mean_std", k=2.0))) == pytest.approx(
        5.5 + 2 * float(jnp.std(J)))
    # CVaR at 0.8: the mean of the worst ceil(0.2 * 10) = 2 costs
    assert float(risk(J, RobustSpec(measure="cvar", alpha=0.8))) == pytest.approx(9.5)


def test_cli_robust_tune_over_monte_carlo_batches(tmp_path, capsys):
    """--robust: J is the CVaR over a fresh batch of sampled plants each step; the run writes
    the risk spec and its history records the batch's p95 |eta_ess| and failures."""
    cfgfile = tmp_path / "t.toml"
    cfgfile.write_text(
        '[run]\ncontroller = "pid"\niterations = 2\n[[scenario]]\nname = "paper-test2"\n'
        'duration = 1.0\nsettle = 0.25\n[gains]\ntune = ["K_P", "K_D"]\n')
    (tmp_path / "r.toml").write_text('[risk]\nmeasure = "cvar"\nalpha = 0.5\nsamples = 4\n')
    out = tmp_path / "out"
    assert main(["tune", "--config", str(cfgfile), "--robust", str(tmp_path / "r.toml"),
                 "--out", str(out), "--no-progress"]) == 0
    best = json.loads((out / "best_gains.json").read_text())
    m = best["metrics"]["paper-test2"]
    assert m["failed"] == 0 and m["eta_ess_p95_K"] >= m["eta_ess_K"] > 0
    assert (out / "risk.toml").exists()
    (tmp_path / "r.toml").write_text('[risk]\nmeasure = "var"\n')
    assert main(["tune", "--config", str(cfgfile), "--robust", str(tmp_path / "r.toml"),
                 "--out", str(out)]) == 2
    assert "risk.measure" in capsys.readouterr().err
    (tmp_path / "r.toml").write_text('[risk]\ncontroller_model = "exact"\n')
    assert main(["tune", "--config", str(cfgfile), "--robust", str(tmp_path / "r.toml"),
                 "--out", str(out)]) == 2
    assert "risk.controller_model = 'exact': must be one of nominal, plant" in capsys.readouterr().err


def test_antithetic_batch_is_draws_and_their_mirror_images(tmp_path):
    """``antithetic = true``: a step's batch is samples / 2 draws followed by their mirror
    images (the same draws as without it, for the first half), and an odd batch is refused,
    naming the field."""
    from jaxcool import uncertainty as U
    from jaxcool.tuning import load_robust
    from jaxcool.tuning._robust import _batch

    (tmp_path / "r.toml").write_text('[risk]\nsamples = 6\nantithetic = true\n')
    rs = load_robust(tmp_path / "r.toml")
    assert rs.antithetic and rs.samples == 6
    sc, key = jc.get_scenario("paper-test2"), jax.random.PRNGKey(3)
    S = _batch(rs, jc.bench(), sc, key, jc.SimConfig().noise_sigma)
    plain = U.sample(rs.spec, jc.bench(), sc, key, jnp.arange(3))
    twin = U.sample(rs.spec, jc.bench(), sc, key, jnp.arange(3), mirror=True)
    for name in rs.spec.names:
        np.testing.assert_array_equal(S.values[name][:3], plain.values[name])
        np.testing.assert_array_equal(S.values[name][3:], twin.values[name])
    (tmp_path / "r.toml").write_text('[risk]\nsamples = 5\nantithetic = true\n')
    with pytest.raises(ConfigError, match=r"risk.samples = 5: must be even"):
        load_robust(tmp_path / "r.toml")


def test_robust_drops_average_over_only_where_the_spec_samples_it(tmp_path):
    """With --robust, ``cost.average_over`` over parameters the spec samples goes (a notice
    says so, no parameter grid is built); over one it does not sample, the config is
    refused, naming the field and the parameter."""
    from jaxcool.tuning import load_robust

    (tmp_path / "r.toml").write_text('[risk]\nsamples = 2\n')
    rs = load_robust(tmp_path / "r.toml")
    data = tomllib.loads(PID_TOML)
    data["cost"] = {"average_over": {"sensor.tau_T": [1.0, 5.0]}}
    setup = build(parse_config(data), robust=rs)
    assert setup.data.variants is None and not setup.cfg.average_over
    assert any("average_over (sensor.tau_T) is not used with --robust" in n
               for n in setup.notices)  # fmt: skip
    data["cost"] = {"average_over": {"pump.J": [1e-4, 2e-4]}}
    with pytest.raises(ConfigError, match=r"cost.average_over: .*samples pump.J"):
        build(parse_config(data), robust=rs)


def test_objective_is_weighted_mean_over_scenarios_and_keys():
    """Two scenarios with weights 3:1 and two noise keys: J is the weighted mean over the
    scenarios of each scenario's mean over the keys (the same keys for every scenario)."""
    ctrl = jc.get_controller("pid")
    base = jc.get_scenario("paper-test2")
    a = dataclasses.replace(base, duration=0.5, settle=0.1)
    b = dataclasses.replace(jc.get_scenario("paper-fig3"), duration=0.3, settle=0.1)
    w = CostWeights(rms=1.0, peak=0.5, power=0.5)
    key = jax.random.PRNGKey(4)

    def prob(keys):
        return Problem(plant=jc.get_plant("hydraulic"), controller=ctrl,
                       sim=jc.SimConfig(save_every=10), tune=("K_P",), noise_keys=keys)

    def J(problem, scenarios, weights, k):
        data = Data(params=jc.bench(), scenarios=scenarios,
                    scenario_weights=jnp.asarray(weights), base_gains=ctrl.default_gains())
        th = problem.theta(data.base_gains)
        return float(objective(problem, th, w, k, data)[0])

    both = J(prob(2), (a, b), [0.75, 0.25], key)
    from jaxcool.tuning import cost_and_metrics

    def direct(s, k):
        tr = jc.simulate(jc.get_plant("hydraulic"), ctrl, scenario_params(jc.bench(), s),
                         ctrl.default_gains(), s, k, jc.SimConfig(save_every=10))
        return float(cost_and_metrics(tr, w)[0])

    keys = jax.random.split(key, 2)
    per = {s.name: np.mean([direct(s, k) for k in keys]) for s in (a, b)}
    assert both == pytest.approx(0.75 * per["paper-test2"] + 0.25 * per["paper-fig3"], rel=1e-12)


def test_average_over_is_the_mean_over_parameter_sets_and_keys():
    """``cost.average_over`` with two sensor lags and two noise keys: J is the mean of the
    plain objective on each lagged plant (the same two keys for both), and the lag matters
    (the two costs differ), so the average is not one set's cost in disguise."""
    data = tomllib.loads(PID_TOML)
    data["cost"] = {"average_over": {"sensor.tau_T": [1.0, 5.0]}}
    setup = build(parse_config(data))
    assert setup.data.variants.sensor.tau_T.shape == (2,)
    th, key = setup.theta0[0], jax.random.PRNGKey(2)
    w = jax.tree_util.tree_map(lambda x: x[0], setup.weights)
    J_avg = float(objective(setup.problem, th, w, key, setup.data)[0])
    per = []
    for tau in (1.0, 5.0):
        p = jc.with_overrides(setup.data.params, {"sensor.tau_T": tau})
        d = dataclasses.replace(setup.data, params=p, variants=None)
        per.append(float(objective(setup.problem, th, w, key, d)[0]))
    assert abs(per[0] - per[1]) > 1e-3 * abs(per[0])
    assert J_avg == pytest.approx(np.mean(per), rel=1e-10)


@pytest.mark.parametrize("average_over,match", [
    ({"sensor.tau_X": [1.0]}, "cost.average_over: unknown parameter 'sensor.tau_X'"),
    ({"sensor.tau_T": []}, "cost.average_over.sensor.tau_T"),
    ({"sensor.tau_T": [1.0, "a"]}, r"cost.average_over.sensor.tau_T\[1\]"),
    ({"sensor.tau_T": [-1.0]}, "sensor.tau_T"),
    # the controller's parameter, with the controller on the nominal model: a no-op average
    ({"omega_po": [30.0, 40.0]}, "cost.average_over.omega_po: the controller's"),
    ({"sensor.tau_T": list(range(1, 9)), "fan.w": [1e-3 * i for i in range(1, 10)]},
     "72 parameter sets"),
])
def test_average_over_errors_name_the_field(average_over, match):
    data = tomllib.loads(PID_TOML)
    data["cost"] = {"average_over": average_over}
    with pytest.raises(ConfigError, match=match):
        build(parse_config(data))


@pytest.mark.parametrize("mode", [
    "forward",
    # ~100 s (its reverse pass's compile); the forward case (the tuner's mode for few gains)
    # stays in the default run
    pytest.param("reverse", marks=pytest.mark.slow),
])
def test_a_failed_sample_does_not_poison_the_robust_gradient(mode):
    """A batch where some sampled plants blow up (a bulk modulus far past RK4's limit): those
    samples cost the constant failure penalty, and J and its gradient stay finite, equal to
    the risk and gradient over the finite samples plus the penalty's share."""
    from jaxcool import uncertainty as U
    from jaxcool.tuning import RobustSpec, value_and_grad

    prob, data, w = _problem("pid", "hydraulic", ("K_P", "K_D"), duration=0.5)
    spec = U.parse_spec({"params": {"pump": {"beta": {"dist": "lognormal", "sigma": 5.0,
                                                      "truncate": 2.0}}}})  # fmt: skip
    rs = RobustSpec(measure="mean", samples=6, failure_penalty=10.0, spec=spec)
    prob = dataclasses.replace(prob, robust=rs)
    th, key = prob.theta(data.base_gains), jax.random.PRNGKey(5)
    J, aux, g = jax.jit(value_and_grad(prob, mode))(th, w, key, data)
    failed = int(aux["scenarios"][0]["failed"])
    assert 1 <= failed < rs.samples, failed  # the key gives a mix of blown-up and sound plants
    assert np.isfinite(float(J)) and np.all(np.isfinite(np.asarray(g))), (J, g)
    assert float(J) > failed * rs.failure_penalty / rs.samples


def test_noise_resample_false_holds_the_seed_keys_at_every_step():
    """``noise.resample = false``: steps 0 and 3 at the same gains both evaluate J on the seed
    key's realisations (the objective's value on ``PRNGKey(seed)``), not on the fresh keys
    ``fold_in(PRNGKey(seed), i)`` of the default, which give another J (so the noise matters
    here and the check is not vacuous)."""
    data = tomllib.loads(PID_TOML)
    data["scenario"][0].update(duration=0.2, settle=0.05)
    data["gains"] = {"tune": ["K_P"]}
    data["noise"] = {"keys": 1, "resample": False}
    setup = build(parse_config(data))
    state = initial_state(setup)
    J = [float(setup.step(dataclasses.replace(state, iteration=jnp.asarray(i, jnp.int32)),
                          setup.weights, setup.seed_key, setup.data)[1]["J"][0])
         for i in (0, 3)]  # fmt: skip
    w = jax.tree_util.tree_map(lambda x: x[0], setup.weights)

    def on(key):
        return float(objective(setup.problem, setup.theta0[0], w, key, setup.data)[0])

    assert J[0] == J[1] == pytest.approx(on(setup.seed_key), rel=1e-12)
    assert abs(on(jax.random.fold_in(setup.seed_key, 3)) - J[0]) > 1e-6 * abs(J[0])


def test_line_search_cost_is_infinite_where_the_run_is_not_sound():
    """The cost the L-BFGS line search sees is +inf (gradient 0) at gains whose run is not
    sound, in both modes, so the zoom search shortens the step instead of comparing a frozen
    run's cost. Here RK4 at two 2.5 ms steps per sample on the hydraulic plant, far past its
    stability limit (|lambda h| ~ 30 against 2.79): the run is unsound, while the objective's
    own J stays finite. (Two steps, not one: a one-step loop is inlined by XLA and the
    gradients' compile took 1.8x as long.)"""
    prob, data, w = _problem("pid", "hydraulic", ("K_P",), duration=0.2)
    prob = dataclasses.replace(prob, sim=jc.SimConfig(save_every=10, solver="rk4", substeps=2))
    th, key = prob.theta(data.base_gains), jax.random.PRNGKey(1)
    # unjitted, so that the primal calls share one compiled simulate
    J, aux = objective(prob, th, w, key, data)
    assert np.isfinite(float(J)) and not bool(aux["finite"])
    assert float(cost_function(prob, "reverse", w, key, data)(th)) == np.inf
    v, g = jax.value_and_grad(cost_function(prob, "forward", w, key, data))(th)  # the custom VJP
    assert float(v) == np.inf
    np.testing.assert_array_equal(np.asarray(g), 0.0)


@pytest.mark.parametrize("name", ["paper-test2-vehicle.toml", "paper-fig3-backstepping.toml",
                                  "paper-test2-pid.toml"])
def test_written_config_reloads_to_the_same_config(tmp_path, name):
    """The config.toml a tuning writes is itself a tuning config: loaded again it gives the same
    resolved config (scenarios as [[scenario]], starts as [[gains.starts]], dotted
    average_over keys quoted), so a user can rerun a run from its own record."""
    from jaxcool.io.files import write_toml
    from jaxcool.tuning import load_config

    cfg = load_config(Path(__file__).resolve().parents[1] / "tuning" / name)
    write_toml(tmp_path / "config.toml", cfg.to_dict())
    again = load_config(tmp_path / "config.toml")
    assert dataclasses.replace(again, source="") == dataclasses.replace(cfg, source="")


def test_dumps_toml_writes_arrays_of_tables_and_quotes_keys():
    from jaxcool.io.files import dumps_toml

    data = {"a": {"x": 1, "sensor.tau_T": [2.5, 5.0]},
            "s": [{"name": "p", "w": 1.0}, {"name": "q", "sub": {"k": 2}}]}
    assert tomllib.loads(dumps_toml(data)) == data


@pytest.mark.parametrize("name", LR_LINEAR)
def test_learning_rate_is_a_linear_factor_of_these_optimisers(name):
    """For every optimiser in ``LR_LINEAR`` the update at rate lr is lr x the update at rate 1
    (same gradients and parameters, a cosine schedule, clipping on): so the rate can be a
    run-time factor of one compiled step."""
    from jaxcool.tuning import OptimizerSpec, make_optimizer

    opts = {lr: make_optimizer(OptimizerSpec(name, lr, "cosine", 6, 1.0, ())) for lr in (1.0, 0.3)}
    rng = np.random.default_rng(0)
    params = jnp.asarray(rng.normal(size=4))
    states = {lr: o.init(params) for lr, o in opts.items()}
    for _ in range(6):
        g = jnp.asarray(rng.normal(size=4))
        u = {}
        for lr, o in opts.items():
            u[lr], states[lr] = o.update(g, states[lr], params)
        np.testing.assert_allclose(np.asarray(u[0.3]), 0.3 * np.asarray(u[1.0]), rtol=1e-12,
                                   atol=1e-15)
        params = params + u[1.0]


def test_a_new_learning_rate_does_not_recompile_the_step(tmp_path):
    """Two configs that differ only in learning_rate share one compiled step, and the rate
    still acts: the first step's gains move in proportion to it (Adam's first update is
    -lr * sign-like direction, the same at both rates)."""
    s1 = build(_cfg(tmp_path, optimizer={"learning_rate": 0.3}))
    s2 = build(_cfg(tmp_path, optimizer={"learning_rate": 0.15}))
    assert s1.step.func is s2.step.func
    # the step is cached per problem and optimiser, so other tests in this worker may have
    # compiled it already (for other argument shapes): what counts is that the second rate
    # adds no entry to the cache the first one left
    moves, sizes = [], []
    for s in (s1, s2):
        state = iterate(s, initial_state(s), new_record(s), 1)
        moves.append(np.asarray(state.theta - s.theta0))
        sizes.append(s.step.func._cache_size())
    assert sizes[1] == sizes[0], sizes
    np.testing.assert_allclose(moves[1], 0.5 * moves[0], rtol=1e-9)
