"""The comparison controllers of Table 3: PID (case 2) and PWM (case 3).

The paper gives only the gains. The reading chosen here, as an engineer of that bench would set
it up (paper-audit notes §1.8):

- Both hold the pump at a fixed speed, 62.8 rad/s (600 rpm, stated for case 3; taken for case 2
  too), with a speed loop of their own: the steady-state valve opening of the motor model at
  that speed (feedforward) plus a PI on the speed error (k_p = 1e-3 per rad/s, k_i = 1e-2 per
  rad; the loop gain from X to speed is ~370 rad/s, so this is a ~0.4 s loop, slow against the
  5 ms sample and the 362 rad/s hydraulic mode).
- The temperature loop acts on the fan valve. Error e = T_e - T_ed [K] (positive when hot, so
  the fan opens); X_f = X_f0 + K_P e + K_I int(e) + K_D de/dt with X_f0 = 0.5 (mid-range bias,
  so the loop starts near the 12 kW operating point), the derivative of the *measurement* (no
  kick on set-point changes) through a first-order filter of tau_d = 2 s (the sensor noise is
  0.045 K per 5 ms sample: unfiltered, K_D de/dt would swing the valve by +-4), and a
  conditional-integration anti-windup (the integral stops while the output is saturated in the
  direction the error pushes it).
- PWM: the same PID structure with case 3's gains gives a duty cycle in [0, 1]; the fan's on/off
  poppet valve is fully open for duty x 1 s at the start of each 1 s period and closed for the
  rest; the duty is latched at the start of each period.

These controllers are built for the physical plants (hydraulic, hydraulic+valves). On the
`paper` plant the spool input acts on the speed with the opposite sign (the fictitious input of
eq. 14), so their pump and fan loops run away there; `jaxcool simulate` refuses the pairing.

Gradients: the PID is piecewise smooth (clips, anti-windup switch) and differentiable almost
everywhere. PWM's switching instant depends on the duty, but the opening is a step function of
time, so its derivative w.r.t. the gains is zero almost everywhere: reverse or forward mode
returns (near) zero gradients for its temperature-loop gains, and finite differences see a
staircase at the 5 ms sample resolution. Tuning PWM needs a smoothed switch (e.g. a sigmoid of
(duty - phase) with a temperature that is annealed to 0), its average model (X_f = duty), or a
derivative-free optimiser.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax.numpy as jnp

from .._pytree import pytree_dataclass
from ..plants._base import orifice_root, steady_pressure
from ._base import Command, Controller


@pytree_dataclass
class PIDGains:
    """Temperature-loop gains on e = T_e - T_ed [K] -> fan valve opening (or duty)."""

    K_P: Any = 0.26  # [1/K]
    K_I: Any = 0.01  # [1/(K*s)]
    K_D: Any = 0.44  # [s/K]


@pytree_dataclass
class PIDState:
    integral: Any  # int(e) dt [K*s]
    d_filt: Any  # filtered de/dt [K/s]
    e_prev: Any  # previous measured error [K]
    started: Any  # 0 before the first sample (no derivative kick), then 1
    pump_integral: Any  # int(omega* - omega_p) dt [rad]
    duty: Any  # latched PWM duty [-]


def _zero_state(dtype: Any) -> PIDState:
    z = jnp.zeros((), dtype)
    return PIDState(z, z, z, z, z, z)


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
                   pump_integral=s.pump_integral, duty=s.duty)  # fmt: skip
    return out, new


@dataclasses.dataclass(frozen=True)
class PID(Controller):
    """Table 3 case 2: PID on T_e - T_ed driving the fan valve; pump held at 62.8 rad/s."""

    name: ClassVar[str] = "pid"
    #: The paper plant's spool input acts with the opposite sign (see the module docstring).
    physical_plants_only: ClassVar[bool] = True
    omega_pump: float = 62.8  # [rad/s]
    bias: float = 0.5  # fan-valve bias X_f0 [-]
    tau_d: float = 2.0  # derivative filter [s]
    control_dt: float = 5.0e-3  # the sample period the controller is designed for [s]
    pump_kp: float = 1.0e-3  # [1/(rad/s)]
    pump_ki: float = 1.0e-2  # [1/rad]

    def default_gains(self) -> PIDGains:
        return PIDGains()

    def init_state(self, params: Any, gains: Any, dtype: Any) -> PIDState:
        return _zero_state(dtype)

    def _loops(self, meas: Any, ref: Any, state: PIDState, params: Any, gains: PIDGains):
        X_p, pump_int = pump_hold(self.omega_pump, meas.omega_p, state.pump_integral, params,
                                  self.control_dt, self.pump_kp, self.pump_ki)  # fmt: skip
        out, state = pid_step(gains, state, meas.T_e - ref.T_ed, self.bias, self.tau_d,
                              self.control_dt)  # fmt: skip
        return X_p, out, dataclasses.replace(state, pump_integral=pump_int)

    def __call__(self, t, meas, ref, state, params, gains):
        X_p, X_f, state = self._loops(meas, ref, state, params, gains)
        z = jnp.zeros_like(meas.T_e)
        limit = (X_f > 1.0).astype(z.dtype) + (X_f < 0.0).astype(z.dtype)
        return Command(X_p=X_p, X_f=X_f), state, {"guard": z, "limit": limit, "u_pid": X_f}


@dataclasses.dataclass(frozen=True)
class PWM(PID):
    """Table 3 case 3: 1 Hz on/off fan valve, duty from a PID; pump held at 62.8 rad/s."""

    name: ClassVar[str] = "pwm"
    period: float = 1.0  # PWM period [s]

    def default_gains(self) -> PIDGains:
        return PIDGains(K_P=0.02, K_I=7.6e-4, K_D=0.04)

    def __call__(self, t, meas, ref, state, params, gains):
        X_p, out, state = self._loops(meas, ref, state, params, gains)
        phase = jnp.mod(t, self.period)
        new_period = phase < 0.5 * self.control_dt
        duty = jnp.where(new_period, jnp.clip(out, 0.0, 1.0), state.duty)
        state = dataclasses.replace(state, duty=duty)
        X_f = jnp.where(phase < duty * self.period, 1.0, 0.0).astype(meas.T_e.dtype)
        z = jnp.zeros_like(meas.T_e)
        return Command(X_p=X_p, X_f=X_f), state, {"guard": z, "limit": z, "duty": duty}
