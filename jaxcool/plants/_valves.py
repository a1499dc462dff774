"""The `hydraulic+valves` plant: the hydraulic plant plus servo-solenoid valve dynamics.

For each valve, eqs. (3)-(5) of the paper:

    L di/dt = V - R i,                        F_s = N_t^2 a mu0 / (4 l_g) i^2,
    m_s dv/dt = F_s - F_ss - F_tr - k_val x - b_val v,   dx/dt = v,
    F_ss = 2 C_d w cos(theta) (P_S - P_L) x_o  (steady flow force, closing),
    F_tr = L_d C_d w sqrt(2 rho (P_S - P_L)) v  (transient flow force, damping),

with the opening seen by the oil x_o = clip(x, 0, x_m): the spool's end stops are not modelled
as contact forces (the spring keeps x >= 0 when the coil is off, and the static map keeps the
commanded stroke within x_m), so x beyond them only saturates the flow. The two lands' forces
are lumped with the full valve drop P_S - P_L. Values: ``ValveParams`` (NG6 class).

The controller's X is mapped to a coil voltage by a static inverse, as the paper's "a priori
empirical relationships" do: at the calibration drop dP_cal the steady spool balance
F_s(i) = (k_val + 2 C_d w cos(theta) dP_cal) x gives i, and V = R i (clipped to [0, V_max]).
Away from dP_cal the realized opening differs from X; the controllers do not see these dynamics.

Sub-step (default 0.125 ms, as the hydraulic plant, whose load-pressure modes are the stiffest
here too; RK4 at 0.25 ms is also 2 % off in P_sys on paper-fig3 with the corrected
backstepping, docs/solvers.md §5): the spool's mode sqrt((k_val + flow
stiffness)/m_s) reaches ~620 rad/s with the fan valve and the coil's R/L is 500 1/s, both well
inside RK4's limit at this step (|lambda dt| < 0.1).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp

from .._motor import orifice_root
from .._params import MotorParams, PlantParams, ValveParams
from .._signals import Command
from ._base import PlantState, ValveState
from ._hydraulic import HydraulicPlant


def _force_constant(v: ValveParams) -> Any:
    """F_s / i^2 of eq. (3) [N/A^2]."""
    return v.N_t**2 * v.a * v.mu0 / (4.0 * v.l_g)


def _flow_stiffness(motor: MotorParams, dp: Any) -> Any:
    """Steady flow force per metre of opening at drop ``dp`` [N/m]."""
    return 2.0 * motor.C_d * motor.w * jnp.cos(motor.valve.theta) * dp


def _safe_sqrt(z: Any) -> Any:
    """sqrt with a finite gradient at 0 (double where)."""
    pos = z > 0.0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, z, 1.0)), 0.0)


def voltage_for_opening(X: Any, motor: MotorParams) -> Any:
    """Static inverse X -> coil voltage [V] at the calibration drop."""
    v = motor.valve
    x = jnp.clip(X, 0.0, 1.0) * motor.x_m
    force = (v.k_val + _flow_stiffness(motor, v.dP_cal)) * x
    i = _safe_sqrt(force / _force_constant(v))
    return jnp.clip(v.R * i, 0.0, v.V_max)


def steady_valve(x_open: Any, P_L: Any, motor: MotorParams) -> ValveState:
    """The valve state holding opening ``x_open`` at load pressure ``P_L``."""
    v = motor.valve
    force = (v.k_val + _flow_stiffness(motor, motor.P_S - P_L)) * x_open
    i = _safe_sqrt(force / _force_constant(v))
    return ValveState(i=i, x=x_open, v=jnp.zeros_like(x_open))


def valve_rhs(s: ValveState, V: Any, P_L: Any, motor: MotorParams) -> tuple[ValveState, Any]:
    """Eqs. (3)-(5): (d state/dt, opening seen by the oil [m])."""
    v = motor.valve
    x_o = jnp.clip(s.x, 0.0, motor.x_m)
    dp = motor.P_S - P_L
    f_ss = _flow_stiffness(motor, dp) * x_o
    f_tr = v.L_d * motor.C_d * motor.w * jnp.sqrt(2.0 * motor.rho) * orifice_root(dp) * s.v
    accel = (_force_constant(v) * s.i**2 - f_ss - f_tr - v.k_val * s.x - v.b_val * s.v) / v.m_s
    return ValveState(i=(V - v.R * s.i) / v.L, x=s.v, v=accel), x_o


@dataclasses.dataclass(frozen=True)
class ValvePlant(HydraulicPlant):
    name = "hydraulic+valves"
    #: not 0.25 ms: there RK4 is 2 % off in P_sys and 6 % in speed on paper-fig3 with
    #: backstepping, noise on, where 0.125 ms is 0.07 % and 0.6 % off (against 0.03125 ms),
    #: besides the hydraulic plant's start from rest (docs/solvers.md §5)
    default_dt = 1.25e-4
    #: The stiff solvers at 1-2 steps per sample miss the speed target by 18-21 % here, with
    #: noise off too (the spool's ~620 rad/s mode is not resolved at 2.5-5 ms), and per
    #: sample they agree with RK4 (docs/solvers.md §5): flagged, not trusted.
    stiff_validated = False

    def init_state(self, params: PlantParams, init: Any, dtype: Any) -> PlantState:
        """Motors at the scenario's speeds, valves holding the opening that keeps them there."""
        base = super().init_state(params, init, dtype)
        valves = []
        for motor, omega, P_L in ((params.pump, base.omega_p, base.P_Lp),
                                  (params.fan, base.omega_f, base.P_Lf)):  # fmt: skip
            q = motor.D_m * omega + motor.C_im * P_L
            x = q * jnp.sqrt(motor.rho) / (motor.C_d * motor.w * orifice_root(motor.P_S - P_L))
            valves.append(steady_valve(jnp.clip(x, 0.0, motor.x_m).astype(dtype), P_L, motor))
        return dataclasses.replace(base, valve_p=valves[0], valve_f=valves[1])

    def hold(self, command: Command, state: PlantState, params: PlantParams) -> Any:
        return (voltage_for_opening(command.X_p, params.pump),
                voltage_for_opening(command.X_f, params.fan))  # fmt: skip

    def vector_field(self, t, state, u, params, dist, ctx=None):
        V_p, V_f = u
        dvp, x_p = valve_rhs(state.valve_p, V_p, state.P_Lp, params.pump)
        dvf, x_f = valve_rhs(state.valve_f, V_f, state.P_Lf, params.fan)
        d, flows = self.drives(state, x_p, x_f, params, dist, ctx)
        return dataclasses.replace(d, valve_p=dvp, valve_f=dvf), flows


    def state_scale(self, params: PlantParams) -> PlantState:
        """As the hydraulic plant's, and per valve: the largest coil current V_max / R, the
        stroke x_m, and x_m per millisecond for the spool velocity."""
        def valve(m: MotorParams) -> ValveState:
            return ValveState(i=m.valve.V_max / m.valve.R, x=m.x_m, v=1.0e3 * m.x_m)

        return dataclasses.replace(super().state_scale(params), valve_p=valve(params.pump),
                                   valve_f=valve(params.fan))  # fmt: skip

    def trust_tolerance(self, params: PlantParams) -> PlantState:
        """As the hydraulic plant's; the valve states are fast and not compared."""
        inf = float("inf")
        return dataclasses.replace(super().trust_tolerance(params),
                                   valve_p=ValveState(i=inf, x=inf, v=inf),
                                   valve_f=ValveState(i=inf, x=inf, v=inf))  # fmt: skip
