"""The batch-1 overhead changes (docs/solvers.md §6.2) change no result: the disturbances
evaluated before the RK4 sub-step loop and the motor's parameter-only factors apart give the
per-sample results of the revision before the changes to 1e-12 relative in float64. (Drawing
a saved block's noise at once was measured slower at batch 1 and taken out again: §6.2.)"""

import importlib
import subprocess
import sys
import tarfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcool as jc
from jaxcool._integrate import rk4_steps
from jaxcool._params import cast
from jaxcool._pytree import replace
from jaxcool._sample import disturbance_at
from jaxcool._scenario import Profile, steps
from jaxcool.plants._base import Flows
from jaxcool.setup import resolve

#: The last revision before the overhead changes (its simulator is the reference). A later
#: change that moves results on purpose (physics, a default) makes the comparison below fail
#: by design: it then retires ``test_simulate_equals_the_revision_before`` or names a newer
#: revision whose results it is meant to keep.
BEFORE = "10cf3e1"
ROOT = Path(__file__).resolve().parents[1]
#: Controller signals added after ``BEFORE`` that report, and change nothing the law computes.
NEW_SIGNALS = {"held_e", "held_p", "held_f"}


def test_rk4_inputs_equal_per_stage_evaluation():
    """``rk4_steps(..., inputs=)`` evaluates the disturbances at the loop's own stage times:
    bit for bit the state and flows of evaluating them inside the loop, on a sample holding a
    knot of a ramped step and a sinusoidal ambient."""
    st = resolve("hydraulic", "backstepping", "bench", "paper-test2", duration=1.0)
    scen = replace(
        st.scenario,
        Q_in=steps([(0.0, 12e3), (0.0123, 20e3)]),
        T_inf=Profile(np.array([0.0, 1.0]), np.array([300.0, 300.0]), 3.0, 0.7, 0.2),
    )  # fmt: skip
    params, scen = cast(st.params, jnp.float64), cast(scen, jnp.float64)
    plant = st.plant
    y0 = plant.init_state(params, scen.init, jnp.float64)
    y0 = (y0, Flows.zeros(y0.dT_e))
    u = jc.Command(X_p=jnp.asarray(0.6), X_f=jnp.asarray(0.4))

    def held(t, y, dist):
        return plant.vector_field(t, y[0], u, params, dist)

    def inline(t, y):
        return held(t, y, disturbance_at(scen, t))

    t0, dt = jnp.asarray(0.01), jnp.asarray(5e-3 / 40)
    a = jax.jit(lambda: rk4_steps(inline, t0, y0, dt, 40))()
    b = jax.jit(lambda: rk4_steps(held, t0, y0, dt, 40, inputs=lambda t: disturbance_at(scen, t)))()
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    assert not np.array_equal(np.asarray(a[0].dT_e), np.asarray(y0[0].dT_e))  # it moved


def _revision(rev: str):
    """``jaxcool`` at git revision ``rev``, imported as ``jaxcool_before`` (its imports inside
    the package are relative), or a skip where git or the revision is not available."""
    name = "jaxcool_before"
    if name in sys.modules:
        return sys.modules[name]
    try:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "jaxcool"],
                                 check=True, capture_output=True).stdout  # fmt: skip
    except (OSError, subprocess.CalledProcessError) as e:
        pytest.skip(f"needs git and revision {rev} of this repository ({e})")
    tmp = Path(__import__("tempfile").mkdtemp(prefix="jaxcool-before-"))
    (tmp / "a.tar").write_bytes(archive)
    with tarfile.open(tmp / "a.tar") as t:
        t.extractall(tmp, filter="data")
    (tmp / "jaxcool").rename(tmp / name)
    sys.path.insert(0, str(tmp))
    return importlib.import_module(name)


def _run(pkg, plant: str, controller: str, scenario: str, duration: float):
    setup = importlib.import_module(pkg.__name__ + ".setup")
    st = setup.resolve(plant, controller, "bench", scenario, duration=duration)
    # 410 samples: 20 saved blocks (trust check on) and a 10-sample tail; noise on
    tr = pkg.simulate(st.plant, st.controller, st.params, st.gains, st.scenario,
                      jax.random.PRNGKey(3), pkg.SimConfig())  # fmt: skip
    per_sample = {"t": tr.t, "state": tr.state, "meas": tr.meas, "command": tr.command,
                  "T_ed": tr.T_ed, "dist": tr.dist, "info": tr.info, "final": tr.final_state,
                  "quad": tr.quad, "acc": tr.acc}  # fmt: skip
    return per_sample, tr, {k: float(v) for k, v in pkg.metrics(tr).items()}


def _assert_same(new, ref, what):
    leaves = jax.tree_util.tree_leaves_with_path(new)
    ref_leaves = jax.tree_util.tree_leaves(ref)
    assert len(leaves) == len(ref_leaves), what
    for (path, x), y in zip(leaves, ref_leaves, strict=True):
        x, y = np.asarray(x, float), np.asarray(y, float)
        scale = np.max(np.abs(y)) if y.size else 0.0
        err = np.max(np.abs(x - y)) if y.size else 0.0
        assert err <= 1e-12 * scale, (what, jax.tree_util.keystr(path), err, scale)


@pytest.mark.parametrize("plant,controller", [
    ("hydraulic", "backstepping"),
    pytest.param("hydraulic+valves", "pid", marks=pytest.mark.slow),
])  # fmt: skip
def test_simulate_equals_the_revision_before(plant, controller):
    """Every saved per-sample result (states, noisy measurements, applied openings, the
    controller's signals, disturbances), the final state, the flow quadratures and the metric
    sums within 1e-12 of the channel's largest magnitude; the status exactly; the trust
    check's ratios (a difference of two integrations of one sample, ~1e-9 of the states, so
    round-off moves them by ~1e-6 of their own size) within 1e-10 of their threshold 1."""
    before = _revision(BEFORE)
    new, tr_n, met_n = _run(jc, plant, controller, "paper-test2", 2.05)
    ref, tr_r, met_r = _run(before, plant, controller, "paper-test2", 2.05)
    assert tr_n.t.shape == (20,)
    # Signals added to the law's report since (the anti-windup's per-sample holds, 0ff595d) are
    # new channels, not changed results: compared on the reference's channels, the additions named.
    added = set(new["info"].signals) - set(ref["info"].signals)
    assert added <= NEW_SIGNALS, added
    new["info"] = replace(new["info"], signals={k: new["info"].signals[k]
                                                for k in ref["info"].signals})  # fmt: skip
    _assert_same(new, ref, plant)
    assert int(tr_n.outcome) == int(tr_r.outcome) and int(tr_n.first_bad) == int(tr_r.first_bad)
    for name in ("trust", "trust_motoring"):
        assert abs(float(getattr(tr_n, name)) - float(getattr(tr_r, name))) <= 1e-10, name
    assert set(met_n) == set(met_r)
    for k, v in met_r.items():
        assert abs(met_n[k] - v) <= 1e-12 * max(abs(v), 1e-300), k
