"""The plant interface, its state pytree, and the two-node thermal model shared by all plants.

A plant is a frozen (static) dataclass; its parameters are a ``PlantParams`` pytree. The
simulator holds the plant input for a whole control sample (zero-order hold) and integrates

    d(state)/dt, flows = plant.vector_field(t, state, u, params, dist)

where ``flows`` are the power flows the simulator integrates alongside the state (heat in and
out, hydraulic power), so energies are exact quadratures of the same RK4 steps.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import jax.numpy as jnp

from .._params import MotorParams, PlantParams
from .._pytree import pytree_dataclass
from .._scenario import InitialState
from ..controllers._base import Command, Measurement


@pytree_dataclass
class ValveState:
    """Servo-solenoid valve state, eqs. (3)-(5)."""

    i: Any  # coil current [A]
    x: Any  # spool position [m]
    v: Any  # spool velocity [m/s]


@pytree_dataclass
class PlantState:
    """Plant state. Temperatures are stored as deviations from ``params.T_ref``.

    Near 300 K a sub-step's temperature increment is ~1e-5 K, close to float32 rounding of an
    absolute temperature (~2e-5 K); a deviation of a few kelvin carries it ~100x more precisely.
    """

    dT_e: Any  # T_e - T_ref [K]
    dT_r: Any  # T_r - T_ref [K]
    omega_p: Any  # pump speed [rad/s]
    omega_f: Any  # fan speed [rad/s]
    P_Lp: Any  # pump motor load pressure [Pa]
    P_Lf: Any  # fan motor load pressure [Pa]
    valve_p: ValveState | None = None
    valve_f: ValveState | None = None


@pytree_dataclass
class Flows:
    """Power flows integrated with the state [W]."""

    heat_in: Any  # Q_in
    heat_out: Any  # Q_o + heat carried away by the air
    hyd_p: Any  # P_Lp * Q_Lp, pump motor-port hydraulic power (Remark 3)
    hyd_f: Any  # P_Lf * Q_Lf


@pytree_dataclass
class Disturbance:
    """Exogenous inputs at one time."""

    Q_in: Any  # [W]
    Q_o: Any  # [W]
    T_inf: Any  # [K]


def thermal_rhs(state: PlantState, params: PlantParams, dist: Disturbance):
    """Eqs. (1)-(2): returns (dT_e/dt, dT_r/dt, heat carried to the air [W])."""
    delta = state.dT_e - state.dT_r  # T_e - T_r, exact in deviation coordinates
    delta_inf = state.dT_e + (params.T_ref - dist.T_inf)  # T_e - T_inf
    q_coolant = params.M1 * state.omega_p * delta
    q_air = params.M2 * state.omega_f * delta_inf
    dTe = (dist.Q_in - q_coolant) / params.C_e
    dTr = (-dist.Q_o + q_coolant - q_air) / params.C_r
    return dTe, dTr, q_air


def load_torque(omega: Any, motor: MotorParams) -> Any:
    """T_L = T_L0 + T_L2 * omega^2 [N*m] (constant when T_L2 = 0, as in the paper)."""
    return motor.T_L0 + motor.T_L2 * omega * omega


def orifice_root(dp: Any, dp_lam: float = 2.0e5) -> Any:
    """Signed, smooth square root for orifice flow: dp / (dp^2 + dp_lam^2)^(1/4) [sqrt(Pa)].

    Equal to sign(dp) sqrt(|dp|) to within (dp_lam/dp)^2/4 (0.13 % at the pump's 2.76 MPa valve
    drop, 0.02 % at the fan's 6.4 MPa), linear below ~dp_lam, and smooth at 0. Why: with a plain
    square root the load-pressure mode of eq. (7) gets infinitely fast as P_L -> P_S (a motor
    starting from rest or stalled with its valve open), so any fixed-step explicit integrator
    chatters there, silently. With dp_lam = 0.2 MPa its slope is at most 1/sqrt(dp_lam), which
    bounds that mode at (2 beta/V_t) C_d w x_m / sqrt(rho) / sqrt(dp_lam) ~ 1.9e4 1/s for the
    bench fan at full opening (5.9e3 1/s for the pump), inside RK4's stability limit at the
    hydraulic plant's 0.125 ms sub-step. For P_L > P_S the flow reverses, as a real orifice's.
    """
    return dp / jnp.sqrt(jnp.sqrt(dp * dp + dp_lam * dp_lam))


def valve_flow(x: Any, P_L: Any, motor: MotorParams) -> Any:
    """Eq. (6): Q = C_d w x sqrt((P_S - P_L)/rho) [m^3/s] for an opening x in [0, x_m]."""
    return motor.C_d * motor.w * x * orifice_root(motor.P_S - P_L) / jnp.sqrt(motor.rho)


class Plant(abc.ABC):
    """Base class; subclasses are frozen dataclasses."""

    name: ClassVar[str]
    #: default integrator sub-step [s] (chosen from the stiffest mode; see each plant)
    default_dt: ClassVar[float]

    @abc.abstractmethod
    def init_state(self, params: PlantParams, init: InitialState, dtype: Any) -> PlantState:
        """State at t = 0 from the scenario's initial temperatures and speeds."""

    def hold(self, command: Command, state: PlantState, params: PlantParams) -> Any:
        """The input held over one control sample (zero-order hold); valve openings by default."""
        del state, params
        return command

    @abc.abstractmethod
    def vector_field(
        self, t: Any, state: PlantState, u: Any, params: PlantParams, dist: Disturbance
    ) -> tuple[PlantState, Flows]:
        """Time derivative of the state and the power flows."""

    def measure(self, state: PlantState, params: PlantParams, dist: Disturbance) -> Measurement:
        """Noise-free sensor values (the simulator adds noise)."""
        return Measurement(
            T_e=params.T_ref + state.dT_e,
            T_r=params.T_ref + state.dT_r,
            T_inf=dist.T_inf,
            omega_p=state.omega_p,
            omega_f=state.omega_f,
            P_Lp=state.P_Lp,
            P_Lf=state.P_Lf,
        )


def steady_pressure(omega: Any, motor: MotorParams) -> Any:
    """Load pressure that holds ``omega`` constant: (B_m omega + T_L) / D_m [Pa] (eq. 8)."""
    return (motor.B_m * omega + load_torque(omega, motor)) / motor.D_m
