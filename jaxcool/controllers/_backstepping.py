"""``backstepping`` (the default): the paper's thermal layer on top of speed loops redesigned
for the valve -> load pressure -> speed chain of the physical plant.

Thermal layer, as published (``_backstepping_paper``): u_e = K_e eta_e, the commutation (18) to
omega_pd, T_vr, the u_r law of Table 1 and the fan target omega_fd = max(F, 0)/(M2 Delta_inf),
with the same guards and clips. Speed layer: ``_speed_loops.motor_speed_law`` per motor, a
two-step backstepping with the load pressure as virtual control, receiving the thermal layer's
cross terms through ``coupling`` so that the composite Lyapunov function
V = V_th + theta (V_p + V_f) keeps V_dot = -sum K eta^2 + disturbances
(``docs/backstepping-design.md`` §3-§4):

    Gamma_p = -M1 Delta (eta_e + (1 - K_e C_r / (M C_e)) eta_r)   (u_e > 0: cases I, III)
    Gamma_p = -M1 Delta (eta_e + eta_r)                           (u_e <= 0: cases II, IV)
    Gamma_f = +M2 Delta_inf eta_r,          coupling = Gamma / theta.

The targets' derivatives are left to the speed loops' damping (design doc §5), so nothing is
differentiated. Speed-loop integral action (design doc §3.5) is on by default with the
``ROBUST_RATES`` of the design: the controller's motor model is never exact (on
``hydraulic+valves`` the valve realises a different opening than commanded), and without it a
20 % valve-gain error leaves the pump 15 rad/s off its target.

Default thermal gains K_e = K_r = 6000 W/K, 4x the printed 1500: with the bench set the printed
gains leave eta_e = -1.33 K at the 12 kW equilibrium, 6000 W/K leaves -0.09 K (docs/parameters.md
§3.6), and the thermal loop stays far slower than the speed loops (C_e/K_e = 5.5 s).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax.numpy as jnp

from .._metrics import TARGET_EXCESS
from .._params import bench
from .._pytree import pytree_dataclass, replace
from .._signals import Command, ControllerInfo, Reference
from ._backstepping_paper import BacksteppingGains, BacksteppingPaper, backstepping_paper_law
from ._base import Controller
from ._conditioning import FilteredTemperatures, filter_temperatures, soft_rate_limit
from ._speed_loops import (
    ROBUST_RATES,
    LoopIntegrators,
    SpeedLoopGains,
    SpeedLoopSettings,
    integral_action,
    integral_update,
    integrators_held,
    motor_speed_law,
)


@pytree_dataclass
class CorrectedGains:
    """Thermal gains K_e, K_r [W/K]; speed-loop gains (see ``SpeedLoopGains`` for units)."""

    K_e: Any
    K_r: Any
    K_p: Any  # pump speed damping [N*m*s/rad] (the role of the paper's K_p)
    K_f: Any  # fan speed damping [N*m*s/rad] (the role of the paper's K_f)
    K_Pp: Any  # pump pressure damping [m^3/(s*Pa)]
    K_Pf: Any  # fan pressure damping [m^3/(s*Pa)]
    K_Ip: Any  # pump speed integral [N*m/rad]
    K_If: Any  # fan speed integral [N*m/rad]
    K_IPp: Any  # pump pressure integral [m^3/(s^2*Pa)]
    K_IPf: Any  # fan pressure integral [m^3/(s^2*Pa)]
    # Conditioning for real sensors (docs/controllers.md §5); 0 = off, the paper's law:
    tau_T: Any = 0.0  # time constant of the temperature-measurement filter [s]
    rate_p: Any = 0.0  # soft rate limit of the pump speed target [rad/s^2]
    rate_f: Any = 0.0  # soft rate limit of the fan speed target [rad/s^2]
    K_Ie: Any = 0.0  # integral action on eta_e [W/(K*s)]: shifts the set-point by (K_Ie/K_e) int eta_e
    # Design set-points (``Backstepping.setpoints``), dynamic so that they can be tuned
    # (bounded: docs/tuning.md, "Set-points"):
    T_vro: Any = 317.0  # radiator set-point offset [K] (Table 2)
    omega_po: Any = 0.0  # nominal (and minimum) pump speed [rad/s]; 0: the plant's omega_po
    # Anti-windup of the speed loops' integrators (a switch, 0 or 1; docs/backstepping-design.md
    # §3.5): 0 holds them while X is clipped or P_Ld is above P_S - dP_min (the law as
    # designed), 1 while X is clipped only (the P_Ld hold can latch a steady speed error).
    hold_X_only: Any = 0.0

    def pump_loop(self) -> tuple[Any, Any, Any, Any]:
        """The pump loop's (K_w, K_P, K_I, K_IP)."""
        return self.K_p, self.K_Pp, self.K_Ip, self.K_IPp

    def fan_loop(self) -> tuple[Any, Any, Any, Any]:
        """The fan loop's (K_w, K_P, K_I, K_IP)."""
        return self.K_f, self.K_Pf, self.K_If, self.K_IPf


@pytree_dataclass
class CorrectedState:
    """The speed loops' integrators, the temperature filter, the thermal integral
    int eta_e dt [K*s] and the previous (rate-limited) speed targets [rad/s]."""

    pump: LoopIntegrators
    fan: LoopIntegrators
    filt: FilteredTemperatures
    xi_e: Any
    omega_pd: Any
    omega_fd: Any


@dataclasses.dataclass(frozen=True)
class Backstepping(Controller):
    """Paper's thermal layer + speed loops through the load pressure (physically valid)."""

    name: ClassVar[str] = "backstepping"
    physical_plants_only: ClassVar[bool] = True
    paper_plant_reason: ClassVar[str] = (
        "its speed loops steer each motor through its load pressure P_L (the virtual control), "
        "which the 'paper' plant holds constant (eq. 14 with dP_L/dt = 0), so the speed is "
        "uncontrolled there and the run goes non-finite; use backstepping-paper on 'paper'")
    #: docs/backstepping-design.md: K_e, K_r weight the thermal Lyapunov terms and the speed /
    #: pressure dampings make V_m decrease; the integral gains may be 0 (the stateless law).
    positive_gains: ClassVar[tuple[str, ...]] = ("K_e", "K_r", "K_p", "K_f", "K_Pp", "K_Pf")
    nonnegative_gains: ClassVar[tuple[str, ...]] = ("K_Ip", "K_If", "K_IPp", "K_IPf", "tau_T",
                                                    "rate_p", "rate_f", "K_Ie", "T_vro",
                                                    "omega_po")  # fmt: skip
    #: Gains that are design set-points, not loop gains: the tuner bounds them (a scaled
    #: sigmoid) instead of working in their log, and tunes them only when named.
    setpoints: ClassVar[tuple[str, ...]] = ("T_vro", "omega_po")
    switches: ClassVar[tuple[str, ...]] = ("hold_X_only",)
    delta1: float = 0.5  # floor of T_e - T_r [K]
    delta2: float = 2.0  # floor of T_e - T_inf [K]
    theta: float = 2.0e4  # weight of the speed loops in V [K] (design doc §4.2)
    mu: float = 2.0  # weight of the hydraulic-energy term of V_m [-]
    dP_min: float = 1.0e5  # floor of P_S - P_L under the valve root [Pa]
    integral: bool = True  # speed-loop integral action (ROBUST_RATES)

    def default_gains(self) -> CorrectedGains:
        rates = ROBUST_RATES if self.integral else {}
        s = SpeedLoopGains.from_rates(bench(), SpeedLoopSettings(mu=self.mu), **rates)
        return CorrectedGains(K_e=6000.0, K_r=6000.0,
                              **{k: float(getattr(s, k)) for k in dataclasses.asdict(s)})  # fmt: skip

    def init_state(self, params: Any, gains: Any, dtype: Any) -> CorrectedState:
        z = jnp.zeros((), dtype)
        return CorrectedState(pump=LoopIntegrators(z, z), fan=LoopIntegrators(z, z),
                              filt=FilteredTemperatures.zeros(dtype), xi_e=z, omega_pd=z,
                              omega_fd=z)  # fmt: skip

    def __call__(self, t, meas, ref, state, params, gains, dt):
        # The nominal pump speed: the gains' when set (> 0), else the plant's (the scenario's).
        params = replace(params, omega_po=jnp.where(gains.omega_po > 0, gains.omega_po,
                                                    params.omega_po))  # fmt: skip
        started = state.filt.started
        meas, filt = filter_temperatures(meas, state.filt, gains.tau_T, dt)
        # Integral action as a set-point shift: u_e = K_e eta_e + K_Ie int eta_e exactly, and
        # every other use of eta_e in the law sees the same shifted error.
        shifted = Reference(T_ed=ref.T_ed + gains.K_Ie / gains.K_e * state.xi_e)
        th = backstepping_paper_law(
            meas, shifted, params,
            BacksteppingGains(K_e=gains.K_e, K_r=gains.K_r, K_p=gains.K_p, K_f=gains.K_f),
            BacksteppingPaper(T_vro=gains.T_vro, delta1=self.delta1, delta2=self.delta2),
        )  # fmt: skip
        M = params.M1 * params.omega_po
        M1D = params.M1 * jnp.maximum(meas.T_e - meas.T_r, self.delta1)
        M2Di = params.M2 * jnp.maximum(meas.T_e - meas.T_inf, self.delta2)
        hot = th.u_e > 0
        r_coef = jnp.where(hot, 1.0 - gains.K_e * params.C_r / (M * params.C_e), 1.0)
        gamma_p = -M1D * (th.eta_e + r_coef * th.eta_r)
        gamma_f = M2Di * th.eta_r
        settings = SpeedLoopSettings(mu=self.mu, dP_min=self.dP_min)
        omega_pd = soft_rate_limit(th.omega_pd, state.omega_pd, started, gains.rate_p, dt)
        omega_fd = soft_rate_limit(th.omega_fd, state.omega_fd, started, gains.rate_f, dt)
        hold_unreachable = gains.hold_X_only <= 0  # the speed loops' anti-windup

        def loop(motor, target, omega, P_L, gamma, xi, loop_gains):
            K_w, K_P, K_I, K_IP = loop_gains
            c_I, c_I_dot, Q_I = integral_action(xi.xi_w, xi.xi_P, target - omega, K_I, K_IP)
            out = motor_speed_law(target, 0.0, omega, P_L, motor, K_w, K_P,
                                  gamma / self.theta + c_I, settings, coupling_dot=c_I_dot,
                                  flow_offset=Q_I)  # fmt: skip
            return out, integral_update(xi, out, dt, hold_unreachable)

        pump, xi_p = loop(params.pump, omega_pd, meas.omega_p, meas.P_Lp, gamma_p, state.pump,
                          gains.pump_loop())  # fmt: skip
        fan, xi_f = loop(params.fan, omega_fd, meas.omega_f, meas.P_Lf, gamma_f, state.fan,
                         gains.fan_loop())  # fmt: skip
        dtype = pump.X.dtype
        g, lim = th.guards, th.limits
        guard = (g["guard_delta"].astype(dtype) + g["guard_delta_inf"].astype(dtype)
                 + pump.guard + fan.guard)  # fmt: skip
        limit = (lim["limit_fan_off"].astype(dtype) + lim["limit_omega_pd"].astype(dtype)
                 + lim["limit_omega_fd"].astype(dtype) + pump.limit + fan.limit)
        # conditional integration (anti-windup): hold while a thermal-layer target is clipped
        clipped = lim["limit_fan_off"] | lim["limit_omega_pd"] | lim["limit_omega_fd"]
        xi_e = jnp.where(clipped, state.xi_e, state.xi_e + dt * (ref.T_ed - meas.T_e))
        # The speed targets' excess beyond their clips, relative to the motor's rated speed,
        # squared (smooth in the gains).
        excess = (((th.omega_pd_raw - th.omega_pd) / params.omega_p_max) ** 2
                  + ((th.omega_fd_raw - th.omega_fd) / params.omega_f_max) ** 2)  # fmt: skip
        signals = {
            "case": th.case.astype(dtype), "omega_pd": omega_pd, "omega_fd": omega_fd,
            "T_vr": th.T_vr, "u_e": th.u_e, "F": th.F, "P_Ldp": pump.P_Ld, "P_Ldf": fan.P_Ld,
            TARGET_EXCESS: excess.astype(dtype),
            # which integrators the anti-windup held at this sample (1.0) or ran (0.0)
            "held_e": clipped.astype(dtype),
            "held_p": integrators_held(pump, hold_unreachable).astype(dtype),
            "held_f": integrators_held(fan, hold_unreachable).astype(dtype),
        }  # fmt: skip
        new = CorrectedState(pump=xi_p, fan=xi_f, filt=filt, xi_e=xi_e, omega_pd=omega_pd,
                             omega_fd=omega_fd)  # fmt: skip
        return (Command(X_p=pump.X, X_f=fan.X), new,
                ControllerInfo(guard=guard, limit=limit, signals=signals))  # fmt: skip
