"""The `hydraulic` plant (default): eqs. (1), (2), (7), (8) with an ideal valve, x = X * x_m.

States T_e, T_r, omega_p, omega_f, P_Lp, P_Lf. This is the physical plant: the valve opening
sets the flow into the motor, the load pressure follows from the oil's compressibility (7), and
the pressure drives the motor (8). Its motor-port power P_L * Q_L is what Remark 3 measures.

Sub-step (default 0.125 ms, 40 per 5 ms sample; 0.25 ms was measured and rejected,
docs/solvers.md §5: a motor starting from rest is past RK4's limit there): the stiffest modes are the load-pressure
modes of (7). Linearised, their rate is (2 beta / V_t) dQ/dP_L: about 800 1/s (pump) and
1700 1/s (fan) at full opening in normal operation, but it grows as P_L approaches P_S (a motor
starting from rest or stalled with its valve open); the regularised orifice root bounds it at
~1.9e4 1/s for the fan (``orifice_root``). RK4 is stable for |lambda dt| < 2.78; 0.125 ms keeps
the worst case at 2.4 and normal operation at 0.2, and the pump's pressure-speed oscillation
(omega_h = D_m sqrt(2 beta / (V_t J)) = 362 rad/s) at 0.05. Measured on the fan spinning up
from rest with its valve fully open (``experiments/numerics_check.py``, against 160 sub-steps):
after 1 s a 0.25 ms step is 0.023 rad/s off in omega_f and 1.9e-4 K in T_r, 0.5 ms is 0.49
rad/s off, and 0.125 ms is 1.3e-5 rad/s and 1e-7 K off. (Before the orifice root was
regularised, a 5 ms step was 0.1 K off in T_r after 1 s, bounded, with no NaN to warn.)
A 4x finer sub-step changes T_e by < 1e-4 K (tested).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp

from .._motor import load_torque, steady_pressure, valve_flow
from .._params import MotorParams, PlantParams
from ._base import Flows, Plant, PlantState, thermal_rhs


def motor_rhs(omega: Any, P_L: Any, x: Any, motor: MotorParams) -> tuple[Any, Any, Any]:
    """Eqs. (7)-(8) for one valve-controlled motor: (d omega/dt, d P_L/dt, P_L * Q_L).

    Q_L is the valve flow plus the make-up check valve's (``MotorParams.G_cv``), which opens
    when the motor pulls its inlet below tank pressure (P_L < 0).
    """
    Q = valve_flow(x, P_L, motor) + motor.G_cv * jnp.maximum(-P_L, 0.0)
    dP = 2.0 * motor.beta / motor.V_t * (Q - motor.C_im * P_L - motor.D_m * omega)
    domega = (motor.D_m * P_L - motor.B_m * omega - load_torque(omega, motor)) / motor.J
    return domega, dP, P_L * Q


@dataclasses.dataclass(frozen=True)
class HydraulicPlant(Plant):
    name = "hydraulic"
    #: not 0.25 ms: there RK4 is past its stability limit when a motor starts from rest
    #: (|lambda dt| = 4.75 > 2.78): cold-start with pwm misses the speed target by 11 % and
    #: backstepping-paper runs are flagged at sample 0 (docs/solvers.md §5)
    default_dt = 1.25e-4
    stiff_validated = True

    def init_state(self, params: PlantParams, init: Any, dtype: Any) -> PlantState:
        """Motors start at the scenario's speeds with their steady load pressures."""
        c = lambda v: jnp.asarray(v, dtype)  # noqa: E731
        return PlantState(
            dT_e=c(init.T_e - params.T_ref), dT_r=c(init.T_r - params.T_ref),
            omega_p=c(init.omega_p), omega_f=c(init.omega_f),
            P_Lp=c(steady_pressure(init.omega_p, params.pump)),
            P_Lf=c(steady_pressure(init.omega_f, params.fan)),
        )  # fmt: skip

    def openings(self, state: PlantState, u: Any, params: PlantParams) -> tuple[Any, Any]:
        """Spool openings [m] from the held input (ideal valve)."""
        del state
        return u.X_p * params.pump.x_m, u.X_f * params.fan.x_m

    def vector_field(self, t, state, u, params, dist):
        dTe, dTr, q_air = thermal_rhs(state, params, dist)
        x_p, x_f = self.openings(state, u, params)
        dwp, dPp, hyd_p = motor_rhs(state.omega_p, state.P_Lp, x_p, params.pump)
        dwf, dPf, hyd_f = motor_rhs(state.omega_f, state.P_Lf, x_f, params.fan)
        d = PlantState(dT_e=dTe, dT_r=dTr, omega_p=dwp, omega_f=dwf, P_Lp=dPp, P_Lf=dPf)
        return d, Flows(heat_in=dist.Q_in, heat_out=dist.Q_o + q_air, hyd_p=hyd_p, hyd_f=hyd_f)


    def stored_energy(self, state: PlantState, params: PlantParams) -> Flows:
        """Kinetic J omega^2 / 2 plus compressed-oil V_t P_L^2 / (4 beta) energy of each motor
        drive [J]: by (7)-(8), P_L Q_L = d/dt(that) + B_m omega^2 + T_L omega + C_im P_L^2."""
        def drive(omega: Any, P_L: Any, m: MotorParams) -> Any:
            return 0.5 * m.J * omega * omega + m.V_t / (4.0 * m.beta) * P_L * P_L

        z = jnp.zeros_like(state.dT_e)
        return Flows(heat_in=z, heat_out=z, hyd_p=drive(state.omega_p, state.P_Lp, params.pump),
                     hyd_f=drive(state.omega_f, state.P_Lf, params.fan))  # fmt: skip
