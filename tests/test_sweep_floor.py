"""The per-sample floor of a sweep (a law with integral action on the measured T_e cannot beat
|bias_Te|, nor any law the open-valve bound) and the gradient sensitivities of chosen samples
(``sample_gradients``) against central finite differences on a short run."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

import jaxcool as jc
from jaxcool import sweep as S
from jaxcool import uncertainty as U


def test_a_known_bias_gives_its_floor_and_the_bound_wins_where_it_is_larger():
    b = np.array([0.5, -0.7, 0.2, -0.3, 0.0])
    bound = np.array([0.0, 0.0, 1.0, 0.3, np.nan])
    np.testing.assert_array_equal(S.bias_floor(b, bound)[:4], [0.5, 0.7, 1.0, 0.3])
    np.testing.assert_array_equal(S.excess_floor(b, bound)[:4], [0.5, 0.7, 0.0, 0.0])
    assert np.isnan(S.bias_floor(b, bound)[4]) and np.isnan(S.excess_floor(b, bound)[4])
    np.testing.assert_array_equal(S.bias_floor(b), np.abs(b))  # no bound: |b| alone


def test_the_floor_grows_with_the_bias_and_the_bound_and_its_excess_shrinks_with_the_bound():
    b = np.linspace(-1.0, 1.0, 41)
    for bound in (0.0, 0.4, 2.0):
        f = S.bias_floor(b, np.full_like(b, bound))
        up = b >= 0  # the floor is even in b and non-decreasing in |b|
        assert np.all(np.diff(f[up]) >= 0) and np.allclose(f, f[::-1])
        assert np.all(f >= bound) and np.all(f >= np.abs(b))
    bounds = np.linspace(0.0, 1.5, 31)
    f = S.bias_floor(np.full_like(bounds, 0.6), bounds)
    x = S.excess_floor(np.full_like(bounds, 0.6), bounds)
    assert np.all(np.diff(f) >= 0) and np.all(np.diff(x) <= 0) and np.all(x >= 0)
    np.testing.assert_allclose(f - bounds, x, atol=0.0)
    assert x[0] == 0.6 and x[-1] == 0.0  # |b| over a zero bound, then none once it exceeds |b|


# A short run of the PID on the hydraulic plant (it reads the noisy, biased measurements), the
# spec cut to four quantities so that the forward-mode compile stays small.
SCEN = dataclasses.replace(jc.get_scenario("paper-test2"), duration=2.0, settle=1.0)
PLANT, CTRL = jc.get_plant("hydraulic"), jc.get_controller("pid")
PARAMS = jc.cast(dataclasses.replace(jc.bench(), omega_po=40.0), jnp.float64)
GAINS = CTRL.default_gains()
SPEC = U.parse_spec({
    "params": {"sensor.bias_Te": {"dist": "normal", "mode": "offset", "std": 0.333},
               "C_e": {"dist": "uniform", "low": 0.85, "high": 1.15}},
    "scenario": {"Q_in": {"dist": "normal", "std": 0.0333}},
    "noise": {"sigma": {"dist": "lognormal", "sigma": 0.231}},
})  # fmt: skip
CFG = jc.SimConfig(trust_check=False)
KEY = jax.random.PRNGKey(3)


def test_sample_gradients_match_central_differences_and_the_run_is_the_sweeps():
    idx = np.array([4, 1], np.int32)
    s = jax.device_get(U.sample(SPEC, PARAMS, SCEN, KEY, idx))
    eta, grad = S.sample_gradients(PLANT, CTRL, PARAMS, GAINS, SCEN, SPEC, KEY, CFG, s.values,
                                   idx, "eta_ess_K")  # fmt: skip
    assert set(grad) == set(SPEC.names) and all(g.shape == (2,) for g in grad.values())

    @jax.jit
    def eta_at(v, i):
        p, sc, ns = U.apply(SPEC, PARAMS, SCEN, v, CFG.noise_sigma)
        traj = jc.simulate(PLANT, CTRL, p, GAINS, sc, S.noise_key(KEY, i), CFG, noise_scale=ns,
                           controller_params=PARAMS)  # fmt: skip
        return jc.metrics(traj)["eta_ess_K"]

    j = 0
    v0 = {k: jnp.asarray(s.values[k][j]) for k in SPEC.names}
    # the value is that of the sample's own run (its values, its noise key)
    assert abs(float(eta_at(v0, int(idx[j]))) - eta[j]) <= 1e-12
    for name, h in (("sensor.bias_Te", 1e-4), ("C_e", 1e-4 * float(v0["C_e"]))):
        fd = (float(eta_at({**v0, name: v0[name] + h}, int(idx[j])))
              - float(eta_at({**v0, name: v0[name] - h}, int(idx[j])))) / (2 * h)  # fmt: skip
        assert abs(fd) > 0  # the metric moves with it: the check is not 0 == 0
        assert math.isclose(grad[name][j], fd, rel_tol=1e-5), (name, grad[name][j], fd)
