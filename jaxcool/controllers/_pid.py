"""The comparison controllers of Table 3: PID (case 2) and PWM (case 3).

The paper gives only their gains; the engineering reading chosen here (docs/controllers.md §2,
§3): a PID on e = T_e - T_ed drives the fan valve (bias 0.5, derivative of the measurement
through a 2 s filter, conditional-integration anti-windup); PWM latches the same PID's output
as the duty of a 1 Hz on/off fan valve; both hold the pump at 62.8 rad/s with a feed-forward +
PI speed loop. Built for the physical plants only (docs/controllers.md §2.5). PWM's gradient
with respect to its gains is zero almost everywhere (docs/controllers.md §3.3).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax.numpy as jnp

from .._motor import orifice_root, steady_pressure
from .._pytree import pytree_dataclass
from .._signals import Command, ControllerInfo
from ._base import Controller
from ._conditioning import FilteredTemperatures, filter_temperatures


@pytree_dataclass
class PIDGains:
    """Temperature-loop gains on e = T_e - T_ed [K] -> fan valve opening (or duty)."""

    K_P: Any = 0.26  # [1/K]
    K_I: Any = 0.01  # [1/(K*s)]
    K_D: Any = 0.44  # [s/K]
    tau_T: Any = 0.0  # temperature-measurement filter [s] (0: off; docs/controllers.md §5)


@pytree_dataclass
class PIDState:
    integral: Any  # int(e) dt [K*s]
    d_filt: Any  # filtered de/dt [K/s]
    e_prev: Any  # previous measured error [K]
    started: Any  # 0 before the first sample (no derivative kick), then 1
    pump_integral: Any  # int(omega* - omega_p) dt [rad]
    duty: Any  # latched PWM duty [-]
    filt: FilteredTemperatures  # the temperature filter


def _zero_state(dtype: Any) -> PIDState:
    z = jnp.zeros((), dtype)
    return PIDState(z, z, z, z, z, z, FilteredTemperatures.zeros(dtype))


def pump_hold(omega_target: float, omega: Any, integral: Any, params: Any, dt: float,
              k_p: float, k_i: float) -> tuple[Any, Any]:  # fmt: skip
    """Valve opening that holds the pump at ``omega_target``: model feedforward + PI."""
    m = params.pump
    P = steady_pressure(omega_target, m)
    flow = m.D_m * omega_target + m.C_im * P
    X_ff = flow * jnp.sqrt(m.rho) / (m.C_d * m.w * m.x_m * orifice_root(m.P_S - P))
    err = omega_target - omega
    X = X_ff + k_p * err + k_i * integral
    saturated = ((X >= 1.0) & (err > 0)) | ((X <= 0.0) & (err < 0))
    return X, jnp.where(saturated, integral, integral + err * dt)


def pid_step(gains: PIDGains, s: PIDState, e: Any, bias: float, tau_d: float, dt: float
             ) -> tuple[Any, PIDState]:  # fmt: skip
    """One PID sample with derivative filtering and conditional-integration anti-windup."""
    raw_d = jnp.where(s.started > 0, (e - s.e_prev) / dt, 0.0)
    a = dt / (tau_d + dt)
    d = s.d_filt + a * (raw_d - s.d_filt)
    out = bias + gains.K_P * e + gains.K_I * s.integral + gains.K_D * d
    saturated = ((out >= 1.0) & (e > 0)) | ((out <= 0.0) & (e < 0))
    integral = jnp.where(saturated, s.integral, s.integral + e * dt)
    new = PIDState(integral=integral, d_filt=d, e_prev=e, started=jnp.ones_like(e),
                   pump_integral=s.pump_integral, duty=s.duty, filt=s.filt)  # fmt: skip
    return out, new


@dataclasses.dataclass(frozen=True)
class PID(Controller):
    """Table 3 case 2: PID on T_e - T_ed driving the fan valve; pump held at 62.8 rad/s."""

    name: ClassVar[str] = "pid"
    #: e = T_e - T_ed opens the fan valve when hot (docs/controllers.md §2): a negative gain
    #: is positive feedback; a zero one switches its term off.
    nonnegative_gains: ClassVar[tuple[str, ...]] = ("K_P", "K_I", "K_D", "tau_T")
    #: The paper plant's spool input acts with the opposite sign (see the module docstring).
    physical_plants_only: ClassVar[bool] = True
    omega_pump: float = 62.8  # [rad/s]
    bias: float = 0.5  # fan-valve bias X_f0 [-]
    tau_d: float = 2.0  # derivative filter [s]
    pump_kp: float = 1.0e-3  # [1/(rad/s)]
    pump_ki: float = 1.0e-2  # [1/rad]

    def default_gains(self) -> PIDGains:
        return PIDGains()

    def init_state(self, params: Any, gains: Any, dtype: Any) -> PIDState:
        return _zero_state(dtype)

    def _loops(self, meas: Any, ref: Any, state: PIDState, params: Any, gains: PIDGains,
               dt: float):  # fmt: skip
        X_p, pump_int = pump_hold(self.omega_pump, meas.omega_p, state.pump_integral, params,
                                  dt, self.pump_kp, self.pump_ki)  # fmt: skip
        meas, filt = filter_temperatures(meas, state.filt, gains.tau_T, dt)
        out, state = pid_step(gains, state, meas.T_e - ref.T_ed, self.bias, self.tau_d, dt)
        return X_p, out, dataclasses.replace(state, pump_integral=pump_int, filt=filt)

    def __call__(self, t, meas, ref, state, params, gains, dt):
        X_p, X_f, state = self._loops(meas, ref, state, params, gains, dt)
        z = jnp.zeros_like(meas.T_e)
        limit = (X_f > 1.0).astype(z.dtype) + (X_f < 0.0).astype(z.dtype)
        return (Command(X_p=X_p, X_f=X_f), state,
                ControllerInfo(guard=z, limit=limit, signals={"u_pid": X_f}))  # fmt: skip


@dataclasses.dataclass(frozen=True)
class PWM(PID):
    """Table 3 case 3: 1 Hz on/off fan valve, duty from a PID; pump held at 62.8 rad/s."""

    name: ClassVar[str] = "pwm"
    #: e = T_e - T_ed opens the fan valve when hot (docs/controllers.md §2): a negative gain
    #: is positive feedback; a zero one switches its term off.
    nonnegative_gains: ClassVar[tuple[str, ...]] = ("K_P", "K_I", "K_D", "tau_T")
    period: float = 1.0  # PWM period [s]

    def default_gains(self) -> PIDGains:
        return PIDGains(K_P=0.02, K_I=7.6e-4, K_D=0.04)

    def __call__(self, t, meas, ref, state, params, gains, dt):
        X_p, out, state = self._loops(meas, ref, state, params, gains, dt)
        phase = jnp.mod(t, self.period)
        new_period = phase < 0.5 * dt
        duty = jnp.where(new_period, jnp.clip(out, 0.0, 1.0), state.duty)
        state = dataclasses.replace(state, duty=duty)
        X_f = jnp.where(phase < duty * self.period, 1.0, 0.0).astype(meas.T_e.dtype)
        return Command(X_p=X_p, X_f=X_f), state, ControllerInfo.quiet(meas.T_e, duty=duty)
