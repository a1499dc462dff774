"""The `paper` plant: eqs. (12)-(14) as the paper simulated them.

States T_e, T_r, omega_p, omega_f; the load pressures are prescribed constants
(``MotorParams.P_L_paper``, P_L-dot = 0), and the spool ratios X_p, X_f are the inputs:

    (J / x_m) d(omega)/dt = f - M X,
    f = (D_m^2 + B_m C_im) / (D_m x_m) P_L - T_L / x_m,   M = (B_m / D_m) C_d w sqrt((P_S - P_L)/rho).

With P_L held fixed, X acts on the speed directly (and with a negative sign). On the physical
motor it does not: substituting the true P_L-dot of eq. (7) cancels X exactly (docs/model.md
§5.1). This plant exists to reproduce the paper's numerical study, not as a model of the bench.

Sub-step: the thermal modes are slow (C_e/(M1 omega_p) ~ 8 s) and the speed equation is an
integrator of the held input, so RK4 is exact on it; 1 ms is ample (5 per 5 ms sample).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp

from .._motor import load_torque, orifice_root
from .._params import MotorParams, PlantParams
from ._base import Flows, Plant, PlantState, sensor_derivative, thermal_rhs
from ._sensors import sensor_init


def reduced_f_M(omega: Any, motor: MotorParams) -> tuple[Any, Any]:
    """f and M of eq. (14) at the prescribed load pressure, with P_L-dot = 0 [N]."""
    P_L = motor.P_L_paper
    f = ((motor.D_m**2 + motor.B_m * motor.C_im) * P_L / motor.D_m - load_torque(omega, motor))
    f = f / motor.x_m
    M = motor.B_m / motor.D_m * motor.C_d * motor.w * orifice_root(motor.P_S - P_L)
    M = M / jnp.sqrt(motor.rho)
    return f, M


@dataclasses.dataclass(frozen=True)
class PaperPlant(Plant):
    name = "paper"
    default_dt = 1.0e-3

    def init_state(self, params: PlantParams, init: Any, dtype: Any) -> PlantState:
        c = lambda v: jnp.asarray(v, dtype)  # noqa: E731
        return PlantState(
            dT_e=c(init.T_e - params.T_ref), dT_r=c(init.T_r - params.T_ref),
            omega_p=c(init.omega_p), omega_f=c(init.omega_f),
            P_Lp=c(params.pump.P_L_paper), P_Lf=c(params.fan.P_L_paper),
            sensor=sensor_init(c(init.T_e - params.T_ref), c(init.T_r - params.T_ref)),
        )  # fmt: skip

    def vector_field(self, t, state, u, params, dist, ctx=None):
        del ctx  # eq. (2)'s air side is linear: no slow context
        dTe, dTr, q_out = thermal_rhs(state, params, dist, "paper")
        rates, hyd, sup = [], [], []
        for motor, omega, X in ((params.pump, state.omega_p, u.X_p),
                                (params.fan, state.omega_f, u.X_f)):  # fmt: skip
            f, M = reduced_f_M(omega, motor)
            rates.append(motor.x_m / motor.J * (f - M * X))
            # With P_L-dot = 0 the motor-port flow is D_m omega + C_im P_L (eq. 6).
            # That flow comes from the supply (P_S Q_L: the valve's throttling included).
            Q_L = motor.D_m * omega + motor.C_im * motor.P_L_paper
            hyd.append(motor.P_L_paper * Q_L)
            sup.append(motor.P_S * Q_L)
        zero = jnp.zeros_like(state.P_Lp)
        d = PlantState(dT_e=dTe, dT_r=dTr, omega_p=rates[0], omega_f=rates[1],
                       P_Lp=zero, P_Lf=zero,
                       sensor=sensor_derivative(state, params, dist))  # fmt: skip
        flows = Flows(heat_in=dist.Q_in, heat_out=q_out, hyd_p=hyd[0], hyd_f=hyd[1],
                      mot_p=jnp.maximum(hyd[0], 0.0), mot_f=jnp.maximum(hyd[1], 0.0),
                      sup_p=sup[0], sup_f=sup[1])  # fmt: skip
        return d, flows
