"""The backstepping speed loops (jaxcool/controllers/_speed_loops.py; docs/backstepping-design.md).

These tests are self-contained. They use their own valve-controlled motor (eqs. 7-8), their own
RK4 integrator and their own zero-order hold, so that they test the law, not the simulator.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcool import constant_loads
from jaxcool._params import bench, replace
from jaxcool.controllers._speed_loops import (
    ROBUST_RATES,
    LoopIntegrators,
    SpeedLoopGains,
    SpeedLoopSettings,
    hydraulic_capacitance,
    integral_action,
    integral_update,
    motor_speed_law,
)

P = bench()
S = SpeedLoopSettings()
G = SpeedLoopGains()  # the stateless law (no integral action)
GR = SpeedLoopGains.from_rates(P, **ROBUST_RATES)  # with integral action
TS = 5e-3  # control sample [s]
NSUB = 20  # RK4 sub-steps per sample: 0.25 ms
SIGMA = 0.045  # speed-measurement noise [rad/s]
MOTORS = {
    # name: (params, gains (K_w, K_P, K_I, K_IP), nominal target [rad/s])
    "pump": (P.pump, (G.K_p, G.K_Pp, G.K_Ip, G.K_IPp), 45.0),
    "fan": (P.fan, (G.K_f, G.K_Pf, G.K_If, G.K_IPf), 155.0),
}
ROBUST = {
    "pump": (GR.K_p, GR.K_Pp, GR.K_Ip, GR.K_IPp),
    "fan": (GR.K_f, GR.K_Pf, GR.K_If, GR.K_IPf),
}


def plant_rhs(omega, P_L, X, m):
    """Eqs. (7)-(8) of the paper with the valve flow C_d w sqrt(max(P_S - P_L, 0)/rho) x_m X."""
    dp = m.P_S - P_L
    pos = dp > 0.0
    root = jnp.where(pos, jnp.sqrt(jnp.where(pos, dp, 1.0)), 0.0)
    Q = m.C_d * m.w * root / jnp.sqrt(m.rho) * m.x_m * X
    domega = (m.D_m * P_L - m.B_m * omega - m.T_L0 - m.T_L2 * omega**2) / m.J
    dP = 2.0 * m.beta / m.V_t * (Q - m.C_im * P_L - m.D_m * omega)
    return domega, dP


def steady_P(omega, m):
    return (m.B_m * omega + m.T_L0 + m.T_L2 * omega**2) / m.D_m


def hold(x, X, m):
    """One control sample of RK4 sub-steps with X held (zero-order hold)."""
    h = TS / NSUB

    def f(x):
        return jnp.stack(plant_rhs(x[0], x[1], X, m))

    def step(x, _):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4), None

    return jax.lax.scan(step, x, None, NSUB)[0]


def _speed_loop(x, target, noise, xi, m_ctrl, gains, hold_unreachable):
    K_w, K_P, K_I, K_IP = gains
    omega = x[0] + noise
    c, c_dot, q_off = integral_action(xi[0], xi[1], target - omega, K_I, K_IP)
    out = motor_speed_law(target, 0.0, omega, x[1], m_ctrl, K_w, K_P, c, S, c_dot, q_off)
    new = integral_update(LoopIntegrators(xi[0], xi[1]), out, TS, hold_unreachable)
    return out, jnp.stack([new.xi_w, new.xi_P])


def backstepping(k, x, target, noise, xi, m_ctrl, gains):
    """The speed loop with its integral action, as a controller would run it."""
    out, xi = _speed_loop(x, target, noise, xi, m_ctrl, gains, True)
    return out.X, xi, out.limit


def backstepping_hold_x_only(k, x, target, noise, xi, m_ctrl, gains):
    """``backstepping`` whose integrators hold on the X clip only (``hold_unreachable=False``);
    returns the P_Ld-unreachable flag as its limit."""
    out, xi = _speed_loop(x, target, noise, xi, m_ctrl, gains, False)
    return out.X, xi, out.unreachable


def paper_law(k, x, target, noise, xi, m_ctrl, gains):
    """The published pump law with the thermal terms at zero (docs/model.md §5.3):
    u_p = -K_p eta_p (B20 = -K_p), X = max(u_p, 0) / M_p, M_p = (B_m/D_m) C_d w sqrt(dP/rho)."""
    K_p = gains[0]
    m = m_ctrl
    eta_p = target - (x[0] + noise)
    M_p = m.B_m / m.D_m * m.C_d * m.w * jnp.sqrt(jnp.maximum(m.P_S - x[1], S.dP_min) / m.rho)
    X = jnp.clip(jnp.maximum(-K_p * eta_p, 0.0) / M_p, 0.0, 1.0)
    return X, xi, jnp.zeros_like(X)


@functools.partial(jax.jit, static_argnums=(0,))
def simulate(law, m_plant, m_ctrl, gains, omega0, targets, noise):
    """Sampled-data closed loop; returns omega and the limit count at each sample."""
    x0 = jnp.stack([omega0, steady_P(omega0, m_plant)])

    def sample(carry, inp):
        x, xi = carry
        k, target, n = inp
        X, xi, limit = law(k, x, target, n, xi, m_ctrl, gains)
        x = hold(x, X, m_plant)
        return (x, xi), (x[0], limit)

    ks = jnp.arange(targets.shape[0])
    _, (omega, limit) = jax.lax.scan(sample, (x0, jnp.zeros(2)), (ks, targets, noise))
    return omega, limit


def noise(n, key=0):
    return SIGMA * jax.random.normal(jax.random.PRNGKey(key), (n,))


def settling_time(omega, target, band):
    """The first time after which |omega - target| stays within ``band``."""
    out = np.nonzero(np.abs(np.asarray(omega) - target) > band)[0]
    return 0.0 if out.size == 0 else (out[-1] + 1) * TS


# ---------------------------------------------------------------------------------------------
# 1. The Lyapunov identity, by automatic differentiation.
#
# State z = (omega, P_L, w_t, v, c_ext, xi_w, xi_P): w_t is the target, v = dw_t/dt, c_ext the
# thermal coupling and xi the integrators. Exogenous rates: dv/dt = a, dc_ext/dt = g. V is
# defined through the law's virtual control P_Ld only; its derivative along the closed loop
# comes from jax.grad, not from any formula of the law.


def _field(z, m, gains, a, g, feedforward, corrupt):
    K_w, K_P, K_I, K_IP = gains
    omega, P_L, w_t, v, c_ext, xi_w, xi_P = z
    c, c_dot, q_off = integral_action(xi_w, xi_P, w_t - omega, K_I, K_IP)
    if feedforward:  # the caller passes the exact target derivative and dc_ext/dt
        out = motor_speed_law(w_t, v, omega, P_L, m, K_w, K_P, c + c_ext, S, c_dot + g, q_off)
    else:  # both are left to the law as disturbances
        out = motor_speed_law(w_t, 0.0, omega, P_L, m, K_w, K_P, c + c_ext, S, c_dot, q_off)
    X = out.X_unclipped
    q_full = m.C_d * m.w * m.x_m * jnp.sqrt((m.P_S - P_L) / m.rho)
    if corrupt == "cross":  # flip the sign of the (D_m / mu) eta_w cross-term cancellation
        X = X - 2.0 * (m.D_m / S.mu) * out.eta_w / q_full
    elif corrupt == "pld_dot":  # flip the sign of the K_w term of the model-based dP_Ld/dt
        C_h = hydraulic_capacitance(m)
        X = X + 2.0 * C_h * K_w * out.omega_dot / m.D_m / q_full
    domega, dP = plant_rhs(omega, P_L, X, m)
    dz = jnp.stack([domega, dP, v, a, g, out.eta_w, out.eta_P])
    return dz, out


def _V(z, m, gains, feedforward):
    K_w, K_P, K_I, K_IP = gains
    _, out = _field(z, m, gains, 0.0, 0.0, feedforward, None)
    C_h = hydraulic_capacitance(m)
    return (
        0.5 * m.J * out.eta_w ** 2
        + 0.5 * S.mu * C_h * out.eta_P ** 2
        + 0.5 * K_I * z[5] ** 2
        + 0.5 * S.mu * K_IP * z[6] ** 2
    )


def _random_states(m, w0, n, rng):
    omega = w0 * rng.uniform(0.3, 1.2, n)
    return np.stack(
        [
            omega,
            steady_P(omega, m) * rng.uniform(0.8, 1.2, n),
            omega + rng.uniform(-5.0, 5.0, n),  # target
            rng.uniform(-20.0, 20.0, n),  # target rate [rad/s^2]
            rng.uniform(-0.02, 0.02, n),  # thermal coupling torque [N*m]
            rng.uniform(-0.5, 0.5, n),  # xi_w [rad]
            rng.uniform(-2e3, 2e3, n),  # xi_P [Pa*s]
        ],
        axis=1,
    )


def _identity_residual(name, feedforward, corrupt=None, n=400, seed=1):
    m, _, w0 = MOTORS[name]
    gains = ROBUST[name]  # integrals on, so their terms of V are exercised too
    K_w, K_P, _, _ = gains
    rng = np.random.default_rng(seed)
    Z = jnp.asarray(_random_states(m, w0, n, rng))
    A = jnp.asarray(rng.uniform(-200.0, 200.0, n))  # d^2 w_t / dt^2
    Gd = jnp.asarray(rng.uniform(-1.0, 1.0, n))  # dc_ext/dt [N*m/s]
    C_h = hydraulic_capacitance(m)

    def one(z, a, g):
        dz, out = _field(z, m, gains, a, g, feedforward, corrupt)
        Vdot = jnp.dot(jax.grad(_V)(z, m, gains, feedforward), dz)
        ew, eP, v, c_ext = out.eta_w, out.eta_P, z[3], z[4]
        terms = [-K_w * ew**2, -S.mu * K_P * eP**2, -c_ext * ew]
        if feedforward:  # left over: only the target's second derivative
            terms.append(S.mu * C_h * eP * m.J * a / m.D_m)
        else:  # left over: the unpassed target rate and dc_ext/dt
            terms += [m.J * v * ew, S.mu * C_h * eP * (K_w * v + g) / m.D_m]
        expected = sum(terms)
        scale = sum(jnp.abs(t) for t in terms)
        ok = (out.X_unclipped > 0.0) & (out.X_unclipped < 1.0) & (out.guard == 0)
        return (Vdot - expected) / scale, ok

    rel, ok = jax.vmap(one)(Z, A, Gd)
    assert int(ok.sum()) > 0.9 * n, "the random states should leave the valve unsaturated"
    return np.asarray(rel)[np.asarray(ok)]


@pytest.mark.parametrize("name", ["pump", "fan"])
@pytest.mark.parametrize("feedforward", [True, False])
def test_lyapunov_identity_by_autodiff(name, feedforward):
    rel = _identity_residual(name, feedforward)
    assert np.max(np.abs(rel)) < 1e-9


@pytest.mark.parametrize("name", ["pump", "fan"])
@pytest.mark.parametrize("corrupt", ["cross", "pld_dot"])
def test_lyapunov_identity_detects_a_sign_error(name, corrupt):
    rel = _identity_residual(name, True, corrupt)
    assert np.median(np.abs(rel)) > 1e-3


# ---------------------------------------------------------------------------------------------
# 2. Sampled-data stability at 5 ms: the spectral radius of the one-sample map's Jacobian.


def _sample_map(s, target, m, gains):
    x, xi = s[:2], s[2:]
    X, xi, _ = backstepping(0, x, target, 0.0, xi, m, gains)
    return jnp.concatenate([hold(x, X, m), xi])


@jax.jit
def _spectral_radius(target, m, gains):
    s = jnp.array([target, steady_P(target, m), 0.0, 0.0])
    s = jax.lax.fori_loop(0, 400, lambda i, s: _sample_map(s, target, m, gains), s)
    J = jax.jacobian(_sample_map)(s, target, m, gains)
    return s, J


@pytest.mark.parametrize(
    "name, targets, bound",
    # The fan up to its 200 rad/s rating. The pump over its working range under the bench's
    # fan-law load, and up to its 150 rad/s rating with the paper's constant load. Near its
    # supply-limited top speed under the fan-law load (110.6 rad/s) the valve has little drop
    # left and the loop slows: spectral radius 0.64 at 80 rad/s, 0.93 at 110 rad/s.
    [("pump", (35.0, 45.0, 60.0), 0.5), ("pump-constant-load", (35.0, 45.0, 150.0), 0.5),
     ("fan", (5.0, 155.0, 200.0), 0.92)],
)  # fmt: skip
def test_sampled_data_loop_is_stable_and_damped(name, targets, bound):
    if name == "pump-constant-load":
        name, m = "pump", constant_loads(P).pump
    else:
        m = MOTORS[name][0]
    gains = MOTORS[name][1]
    for target in targets:
        # the default (stateless) loop: states (omega, P_L)
        s, J = _spectral_radius(target, m, gains)
        assert abs(float(s[0]) - target) < 1e-6
        assert np.max(np.abs(np.linalg.eigvals(np.asarray(J)[:2, :2]))) < bound
        # with the integrators in use: slow (rates ~ c_w, c_P) but stable
        gains_i = ROBUST[name]
        s, J = _spectral_radius(target, m, gains_i)
        assert abs(float(s[0]) - target) < 1e-6
        used = [0, 1] + [2 + i for i in range(2) if gains_i[2 + i] > 0]  # drop dead integrators
        assert np.max(np.abs(np.linalg.eigvals(np.asarray(J)[np.ix_(used, used)]))) < 1.0


# ---------------------------------------------------------------------------------------------
# 3. Closed loop on bench(): convergence, target steps, and the paper law's stall.

TRACKING = {
    # name: (start speeds, first target, stepped target, step time [s], horizon [s],
    #        settle bound [s] (2% band of the first target), steady error bound [rad/s])
    "pump": ((0.0, 35.0), 45.0, 60.0, 0.5, 1.0, 0.05, 0.02),
    "fan": ((0.0,), 155.0, 120.0, 2.0, 4.0, 0.40, 0.02),
}


@pytest.mark.parametrize("name", ["pump", "fan"])
def test_closed_loop_tracks_targets(name):
    m, gains, _ = MOTORS[name]
    starts, w1, w2, t_step, horizon, t_settle, e_ss = TRACKING[name]
    n, k_step = int(round(horizon / TS)), int(round(t_step / TS))
    targets = jnp.where(jnp.arange(n) < k_step, w1, w2)
    for w0 in starts:
        omega, _ = simulate(backstepping, m, m, gains, jnp.asarray(w0), targets, noise(n))
        omega = np.asarray(omega)
        # from rest (or omega_po) to the first target
        assert settling_time(omega[:k_step], w1, 0.02 * w1) < t_settle
        # after the target step
        assert settling_time(omega[k_step:], w2, 0.02 * abs(w2 - w1)) < t_settle
        # small steady error (mean over the last 20% of each phase; noise is zero-mean)
        k1, k2 = int(0.8 * k_step), int(k_step + 0.8 * (n - k_step))
        assert abs(np.mean(omega[k1:k_step]) - w1) < e_ss
        assert abs(np.mean(omega[k2:]) - w2) < e_ss
        assert np.all(np.isfinite(omega))


def test_paper_pump_law_stalls_the_physical_pump():
    m, gains, _ = MOTORS["pump"]
    n = int(2.0 / TS)
    targets = jnp.full(n, 45.0)
    paper_gains = (2000.0, 0.0, 0.0, 0.0)  # K_p as printed in Table 2
    for w0 in (35.0, 45.0):  # from omega_po, and even from the target itself
        omega, _ = simulate(paper_law, m, m, paper_gains, jnp.asarray(w0), targets, noise(n))
        assert abs(float(omega[-1])) < 1.0  # stalled: the valve closed and P_L collapsed
    # the backstepping law on the same plant, from the same start, holds the target
    omega, _ = simulate(backstepping, m, m, gains, jnp.asarray(35.0), targets, noise(n))
    assert abs(float(jnp.mean(omega[-100:])) - 45.0) < 0.05


@pytest.mark.parametrize("name", ["pump", "fan"])
def test_integral_action_removes_model_errors(name):
    """Plant valve gain x0.8 and load torque x1.2 against the nominal controller model."""
    m, gains, w = MOTORS[name]
    m_plant = replace(m, w=0.8 * m.w, T_L0=1.2 * m.T_L0)
    n = int(12.0 / TS)
    targets = jnp.full(n, w)
    without, _ = simulate(backstepping, m_plant, m, gains, jnp.asarray(w), targets, noise(n))
    with_i, _ = simulate(backstepping, m_plant, m, ROBUST[name], jnp.asarray(w), targets, noise(n))
    assert abs(float(jnp.mean(without[-200:])) - w) > 5.0  # the proportional law is off ...
    assert abs(float(jnp.mean(with_i[-200:])) - w) < 0.05  # ... the integrals remove it


def test_integral_update_holds_as_designed_by_default():
    """The default hold (X clipped or P_Ld unreachable) is the rule ``limit == 0`` runs, as the
    law had it, for every combination of the two flags; hold_unreachable=False holds on the
    clip only, and a traced flag gives the same as a Python bool."""
    xi = LoopIntegrators(jnp.asarray(1.0), jnp.asarray(2.0))
    m, gains, w = MOTORS["fan"]
    for omega, P_L in ((w, 4.5e5), (0.0, 0.0), (w - 20.0, 4.5e5), (w + 60.0, 6e6)):
        out = motor_speed_law(w, 0.0, omega, P_L, m, 1.45, gains[1], 0.0, S)
        run = out.limit == 0
        old = LoopIntegrators(xi.xi_w + TS * jnp.where(run, out.eta_w, 0.0),
                              xi.xi_P + TS * jnp.where(run, out.eta_P, 0.0))  # fmt: skip
        new = integral_update(xi, out, TS)
        assert float(new.xi_w) == float(old.xi_w) and float(new.xi_P) == float(old.xi_P)
        free = integral_update(xi, out, TS, hold_unreachable=False)
        traced = jax.jit(lambda h, o=out: integral_update(xi, o, TS, hold_unreachable=h))(False)
        assert float(free.xi_w) == float(traced.xi_w)
        moved = float(free.xi_w) != float(xi.xi_w)
        assert moved == (float(out.clipped) == 0.0 and float(out.eta_w) != 0.0)
    # the cases above include each flag alone: unreachable but not clipped, and clipped
    outs = [motor_speed_law(w, 0.0, om, P_L, m, 1.45, gains[1], 0.0, S)
            for om, P_L in ((w - 20.0, 4.5e5), (0.0, 0.0))]
    assert float(outs[0].unreachable) == 1.0 and float(outs[0].clipped) == 0.0
    assert float(outs[1].clipped) == 1.0


def test_unreachable_hold_latches_a_model_error_and_hold_x_only_removes_it():
    """A stiff fan loop (K_w = 1.45, the vehicle front's tuned K_f) on a valve 30 % weaker than
    its model, from 0.8x the target: the default anti-windup, which also holds on P_Ld above
    P_S - dP_min, freezes the integrators at a steady error whose K_w e keeps P_Ld there; the
    same loop holding on the X clip only removes the error."""
    m, _, w = MOTORS["fan"]
    m_plant = replace(m, w=0.7 * m.w)
    gains = (1.45, *ROBUST["fan"][1:])
    n = int(12.0 / TS)
    targets = jnp.full(n, w)
    w0 = jnp.asarray(0.8 * w)

    held, lim_held = simulate(backstepping, m_plant, m, gains, w0, targets, noise(n))
    free, unr_free = simulate(backstepping_hold_x_only, m_plant, m, gains, w0, targets, noise(n))
    assert float(jnp.mean(held[-200:])) < w - 10.0  # latched (15.4 rad/s) below the target ...
    assert float(jnp.min(lim_held[-200:])) >= 1.0  # ... with a limit acting on every sample
    # held on the X clip only: the integrators remove it, with the slow tail of the fan's
    # integral rate (docs/backstepping-design.md §3.5: +0.9 rad/s at 4 s, +0.3 at 12 s)
    late, mid = (abs(float(jnp.mean(free[k - 200:k])) - w) for k in (n, n // 2))
    assert late < 0.5 and late < 0.6 * mid
    assert float(jnp.max(unr_free[n // 2:])) == 0.0  # and P_Ld is back within the supply


# ---------------------------------------------------------------------------------------------
# 4. Gradients of the closed-loop tracking error against central finite differences.


@pytest.mark.parametrize("name, horizon", [("pump", 0.1), ("fan", 0.5)])
def test_gradient_matches_finite_differences(name, horizon):
    m, gains, w = MOTORS[name]
    n = int(round(horizon / TS))
    targets = jnp.full(n, w)
    nz = noise(n)

    def cost(K):
        omega, limit = simulate(backstepping, m, m, (K[0], K[1], 0.0, 0.0), jnp.asarray(0.9 * w),
                                targets, nz)  # fmt: skip
        return jnp.mean((omega - w) ** 2), jnp.sum(limit)

    K0 = jnp.array(gains[:2])
    (value, limits), grad = jax.value_and_grad(cost, has_aux=True)(K0)
    assert float(limits) == 0.0  # no clipping: the cost is smooth here
    assert np.all(np.isfinite(np.asarray(grad)))
    for i in range(2):
        h = 1e-5 * K0[i]
        e = jnp.zeros(2).at[i].set(h)
        fd = (cost(K0 + e)[0] - cost(K0 - e)[0]) / (2 * h)
        assert abs(float(grad[i] - fd)) < 1e-4 * abs(float(fd))


# ---------------------------------------------------------------------------------------------
# 5. Guards, dtype and batching.


@pytest.mark.parametrize("P_L", [P.pump.P_S - 0.5 * S.dP_min, P.pump.P_S, P.pump.P_S + 1e6])
def test_guards_keep_values_and_gradients_finite(P_L):
    m, gains, _ = MOTORS["pump"]

    def law(args):
        omega, P, K_w, K_P = args
        out = motor_speed_law(45.0, 0.0, omega, P, m, K_w, K_P, 0.0, S)
        return out.X_unclipped, out

    args = (jnp.asarray(40.0), jnp.asarray(P_L), jnp.asarray(gains[0]), jnp.asarray(gains[1]))
    X, out = law(args)
    for k, v in dataclasses.asdict(out).items():
        assert np.all(np.isfinite(np.asarray(v))), k
    assert float(out.guard) == 1.0
    grads = jax.grad(lambda a: law(a)[0])(args)
    assert all(np.isfinite(float(g)) for g in grads)
    # the plant side of the tests is guarded too
    assert all(np.isfinite(float(d)) for d in jax.grad(lambda p: plant_rhs(40.0, p, 0.3, m)[1])(
        jnp.asarray(P_L)).reshape(-1))  # fmt: skip


def test_dtype_follows_inputs_and_vmap_matches_loop():
    m, gains, _ = MOTORS["fan"]
    f32 = jnp.float32
    out = motor_speed_law(f32(155.0), f32(0.0), f32(150.0), f32(4.5e5), m, gains[0], gains[1],
                          f32(0.0), S)  # fmt: skip
    assert all(v.dtype == f32 for v in jax.tree_util.tree_leaves(out))
    omega = jnp.linspace(100.0, 160.0, 5)
    P_L = steady_P(omega, m)
    batched = jax.vmap(lambda w, p: motor_speed_law(155.0, 0.0, w, p, m, *gains[:2], 0.0, S))(
        omega, P_L
    )
    for i in range(5):
        one = motor_speed_law(155.0, 0.0, omega[i], P_L[i], m, *gains[:2], 0.0, S)
        np.testing.assert_allclose(batched.X[i], one.X, rtol=1e-12)


def test_settings_and_gains_validation():
    with pytest.raises(ValueError, match="mu"):
        SpeedLoopSettings(mu=0.0)
    with pytest.raises(ValueError, match="unknown rate"):
        SpeedLoopGains.from_rates(P, a_x=1.0)
    fresh = SpeedLoopGains.from_rates(P)
    for field in ("K_p", "K_f", "K_Pp", "K_Pf", "K_Ip", "K_If", "K_IPp", "K_IPf"):
        np.testing.assert_allclose(getattr(G, field), getattr(fresh, field), rtol=5e-3)
    assert GR.K_Ip > 0 and GR.K_If > 0 and GR.K_IPf > 0
