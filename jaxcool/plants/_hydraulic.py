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

from .._motor import load_torque, regulator_flow, steady_pressure, valve_flow
from .._params import MotorParams, PlantParams
from ._base import (
    RADIATORS,
    AirSideExpansion,
    Flows,
    Plant,
    PlantState,
    air_side_expansion,
    sensor_derivative,
    thermal_rhs,
)
from ._sensors import sensor_init


def motor_rhs(omega: Any, P_L: Any, x: Any, motor: MotorParams,
              omega_max: Any) -> tuple[Any, Any, Any, Any]:  # fmt: skip
    """Eqs. (7)-(8) for one valve-controlled motor: (d omega/dt, d P_L/dt, P_L * Q_L,
    P_S * Q_S), Q_S the flow drawn from the supply.

    The servo valve's flow passes a pressure-compensated flow regulator set to the motor's
    flow at its rated speed ``omega_max`` (``flow_cap``): Q_S = min(valve flow, cap), the
    hardware speed limit every controller meets. Q_L is Q_S plus the make-up check valve's
    (``MotorParams.G_cv``), which opens when the motor pulls its inlet below tank pressure.
    """
    Q_S = jnp.minimum(valve_flow(x, P_L, motor), regulator_flow(P_L, omega_max, motor))
    Q = Q_S + motor.G_cv * jnp.maximum(-P_L, 0.0)
    dP = 2.0 * motor.beta / motor.V_t * (Q - motor.C_im * P_L - motor.D_m * omega)
    # 1 / J, like 2 beta / V_t, is a parameter-only factor hoisted out of the loops (valve_flow)
    domega = (motor.D_m * P_L - motor.B_m * omega - load_torque(omega, motor)) * (1.0 / motor.J)
    return domega, dP, P_L * Q, motor.P_S * Q_S


def motor_flows(heat_in: Any, heat_out: Any, hyd: tuple[Any, Any], sup: tuple[Any, Any]) -> Flows:
    """The power flows of the two motor drives (motoring power: max(P_L Q_L, 0), braking is
    not recovered)."""
    return Flows(heat_in=heat_in, heat_out=heat_out, hyd_p=hyd[0], hyd_f=hyd[1],
                 mot_p=jnp.maximum(hyd[0], 0.0), mot_f=jnp.maximum(hyd[1], 0.0),
                 sup_p=sup[0], sup_f=sup[1])  # fmt: skip


@dataclasses.dataclass(frozen=True)
class HydraulicPlant(Plant):
    """``radiator``: ``"ntu"`` (default, the bounded radiator of docs/model.md §1.5) or
    ``"paper"`` (eq. 2); registered as ``hydraulic`` and ``hydraulic/eq2``."""

    name = "hydraulic"
    #: not 0.25 ms: there RK4 is past its stability limit when a motor starts from rest
    #: (|lambda dt| = 4.75 > 2.78): cold-start with pwm misses the speed target by 11 % and
    #: backstepping-paper runs are flagged at sample 0 (docs/solvers.md §5)
    default_dt = 1.25e-4
    stiff_validated = True
    radiator: str = "ntu"

    def __post_init__(self) -> None:
        if self.radiator not in RADIATORS:
            raise ValueError(f"radiator = {self.radiator!r}; valid: {', '.join(RADIATORS)}")

    @property
    def label(self) -> str:
        """The registry name of this plant (``jaxcool.get_plant``)."""
        return self.name + ("/eq2" if self.radiator == "paper" else "")

    def init_state(self, params: PlantParams, init: Any, dtype: Any) -> PlantState:
        """Motors start at the scenario's speeds with their steady load pressures."""
        c = lambda v: jnp.asarray(v, dtype)  # noqa: E731
        return PlantState(
            dT_e=c(init.T_e - params.T_ref), dT_r=c(init.T_r - params.T_ref),
            omega_p=c(init.omega_p), omega_f=c(init.omega_f),
            P_Lp=c(steady_pressure(init.omega_p, params.pump)),
            P_Lf=c(steady_pressure(init.omega_f, params.fan)),
            sensor=sensor_init(c(init.T_e - params.T_ref), c(init.T_r - params.T_ref)),
        )  # fmt: skip

    def openings(self, state: PlantState, u: Any, params: PlantParams) -> tuple[Any, Any]:
        """Spool openings [m] from the held input (ideal valve)."""
        del state
        return u.X_p * params.pump.x_m, u.X_f * params.fan.x_m

    def drives(self, state: PlantState, x_p: Any, x_f: Any, params: PlantParams, dist: Any,
               air: AirSideExpansion | None = None) -> tuple[PlantState, Flows]:  # fmt: skip
        """The thermal model, the sensors and both motor drives at spool openings x_p, x_f;
        ``air``: the sample's air-side expansion (None: exact)."""
        dTe, dTr, q_out = thermal_rhs(state, params, dist, self.radiator, air)
        dwp, dPp, hyd_p, sup_p = motor_rhs(state.omega_p, state.P_Lp, x_p, params.pump,
                                           params.omega_p_max)  # fmt: skip
        dwf, dPf, hyd_f, sup_f = motor_rhs(state.omega_f, state.P_Lf, x_f, params.fan,
                                           params.omega_f_max)  # fmt: skip
        d = PlantState(dT_e=dTe, dT_r=dTr, omega_p=dwp, omega_f=dwf, P_Lp=dPp, P_Lf=dPf,
                       sensor=sensor_derivative(state, params, dist))  # fmt: skip
        return d, motor_flows(dist.Q_in, q_out, (hyd_p, hyd_f), (sup_p, sup_f))

    def vector_field(self, t, state, u, params, dist, ctx=None):
        x_p, x_f = self.openings(state, u, params)
        return self.drives(state, x_p, x_f, params, dist, ctx)

    def slow_context(self, state: PlantState, params: PlantParams,
                     dist: Any) -> AirSideExpansion | None:  # fmt: skip
        """The bounded radiator's air-side conductance and its slope at the sample's start
        (``air_side_expansion``); eq. (2)'s air side is linear in omega_f and needs none."""
        if self.radiator != "ntu":
            return None
        return air_side_expansion(params, state.omega_f, dist.Q_o)

    def stiffest_rate(self, params: PlantParams) -> Any:
        """The load-pressure mode with the make-up check valve open, 2 beta (G_cv + C_im) /
        V_t, of the stiffer motor [1/s]: a lower bound of that mode's rate (the valve's own
        flow only steepens it), and the plant enters it whenever noise or a falling command
        pulls a motor's inlet below tank (the fan: 1.25e4 1/s with the bench's check valve)."""
        def rate(m: MotorParams) -> Any:
            return 2.0 * m.beta * (m.G_cv + m.C_im) / m.V_t

        return jnp.maximum(rate(params.pump), rate(params.fan))

    def stored_energy(self, state: PlantState, params: PlantParams) -> Flows:
        """Kinetic J omega^2 / 2 plus compressed-oil V_t P_L^2 / (4 beta) energy of each motor
        drive [J]: by (7)-(8), P_L Q_L = d/dt(that) + B_m omega^2 + T_L omega + C_im P_L^2.
        The supply power P_S Q_S stores P_S V_t P_L / (2 beta): by (7), P_S Q_S = d/dt(that) +
        P_S (D_m omega + C_im P_L - Q_cv). The motoring power max(P_L Q_L, 0) is not the rate
        of any state function (a max), so it stores nothing: the stiff solvers integrate it
        by their plain rule. Relief-free: the flow regulator and check valve only dissipate."""
        def drive(omega: Any, P_L: Any, m: MotorParams) -> Any:
            return 0.5 * m.J * omega * omega + m.V_t / (4.0 * m.beta) * P_L * P_L

        def supply(P_L: Any, m: MotorParams) -> Any:
            return m.P_S * m.V_t / (2.0 * m.beta) * P_L

        return dataclasses.replace(
            Flows.zeros(state.dT_e), hyd_p=drive(state.omega_p, state.P_Lp, params.pump),
            hyd_f=drive(state.omega_f, state.P_Lf, params.fan),
            sup_p=supply(state.P_Lp, params.pump), sup_f=supply(state.P_Lf, params.fan))
