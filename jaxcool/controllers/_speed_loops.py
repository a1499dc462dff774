"""Pump and fan speed loops: backstepping through the valve -> load pressure -> speed chain.

The paper's laws (14)/(19) treat the spool opening as if it acted on the speed directly; on the
valve-controlled motor (7)-(8) it acts only through the load pressure (relative degree 2), and
the published law stalls the pump (paper-audit notes §0 finding 2; ``docs/backstepping-design.md``
§5). This module replaces the speed layer by a two-step backstepping design with the load
pressure as the virtual control. The thermal layer (u_e, u_r, commutation (18)) is unchanged; it
supplies each loop's target speed and, through ``coupling``, the cross term to cancel.

Per motor (SI): ``eta_w = omega_target - omega`` [rad/s], ``eta_P = P_Ld - P_L`` [Pa] and

    V_m = 1/2 J eta_w^2 + 1/2 mu C_h eta_P^2   [J],   C_h = V_t / (2 beta)   [m^3/Pa],

a kinetic plus a (weighted) hydraulic energy. Along the plant, with the law unsaturated,

    dV_m/dt = -K_w eta_w^2 - mu K_P eta_P^2 - coupling * eta_w + (disturbance terms)

exactly (``docs/backstepping-design.md`` §3 lists the disturbance terms; the tests check this
identity by automatic differentiation). The composite Lyapunov function of the whole controller
is ``V = V_th + theta_p V_p + theta_f V_f`` with weights theta [K], so that every term is in J*K.

Everything here is a pure JAX function (jit / vmap / grad safe); the dtype follows the inputs.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp

from .._actuator import clip_opening
from .._params import MotorParams, PlantParams
from .._pytree import pytree_dataclass


@dataclasses.dataclass(frozen=True)
class SpeedLoopSettings:
    """Static design settings of a speed loop (hashable; changing one recompiles).

    ``mu`` weights the hydraulic energy of the pressure error against the kinetic energy of the
    speed error in V_m; it sets the cross-term cancellation ``D_m eta_w / mu`` in the flow
    command. mu = 1 keeps the open-loop hydraulic resonance in the loop (lightly damped at 5 ms
    sampling); mu = 5 is the default (design doc §6). ``dP_min`` guards the orifice root.
    """

    mu: float = 5.0  # weight of the hydraulic-energy term of V_m [-]
    dP_min: float = 1.0e5  # smallest valve pressure drop P_S - P_L the law uses [Pa]

    def __post_init__(self) -> None:
        for name in ("mu", "dP_min"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0.0):
                raise ValueError(f"SpeedLoopSettings.{name} must be a positive number, got {value!r}")


# Design rates (1/s) behind the default gains; see docs/backstepping-design.md §6.
_RATES = dict(a_p=20.0, b_p=100.0, a_f=20.0, b_f=300.0, c_p=10.0, c_f=2.0)


@pytree_dataclass
class SpeedLoopGains:
    """Gains of both speed loops (pytree: every field can be tuned, vmapped, differentiated).

    The defaults are ``SpeedLoopGains.from_rates(bench())`` rounded: speed damping
    ``K = a J``, pressure damping ``K_P = b V_t / (2 beta)`` and integral gains
    ``K_I = c * (K + D_m^2 / (mu K_P))`` (integral rate c against the loop's static stiffness).
    Set ``K_Ip = K_If = 0`` for the stateless law.
    """

    K_p: Any = 1.8e-3  # pump speed-error damping K_w [N*m*s/rad] (a_p = 20 1/s)
    K_f: Any = 0.40  # fan speed-error damping K_w [N*m*s/rad] (a_f = 20 1/s)
    K_Pp: Any = 8.6e-12  # pump pressure-error damping K_P [m^3/(s*Pa)] (b_p = 100 1/s)
    K_Pf: Any = 8.0e-12  # fan pressure-error damping K_P [m^3/(s*Pa)] (b_f = 300 1/s)
    K_Ip: Any = 0.26  # pump integral gain kappa [N*m/rad] (c_p = 10 1/s)
    K_If: Any = 0.97  # fan integral gain kappa [N*m/rad] (c_f = 2 1/s)

    @classmethod
    def from_rates(
        cls, params: PlantParams, settings: SpeedLoopSettings | None = None, **rates: float
    ) -> SpeedLoopGains:
        """Gains from design rates [1/s]: a_p, b_p, a_f, b_f (damping), c_p, c_f (integral)."""
        settings = SpeedLoopSettings() if settings is None else settings
        unknown = set(rates) - set(_RATES)
        if unknown:
            raise ValueError(f"unknown rate(s) {sorted(unknown)}; valid: {sorted(_RATES)}")
        r = {**_RATES, **rates}
        out = {}
        for tag, m in (("p", params.pump), ("f", params.fan)):
            K_w = r[f"a_{tag}"] * m.J
            K_P = r[f"b_{tag}"] * hydraulic_capacitance(m)
            stiffness = K_w + m.D_m**2 / (settings.mu * K_P)
            out[f"K_{tag}"] = K_w
            out[f"K_P{tag}"] = K_P
            out[f"K_I{tag}"] = r[f"c_{tag}"] * stiffness
        return cls(**out)


def hydraulic_capacitance(motor: MotorParams) -> Any:
    """C_h = V_t / (2 beta) [m^3/Pa]: C_h dP_L/dt is the net flow into the motor, eq. (7)."""
    return motor.V_t / (2.0 * motor.beta)


def load_torque_model(omega: Any, motor: MotorParams) -> tuple[Any, Any]:
    """The controller's load model T_L = T_L0 + T_L2 omega^2 [N*m] and dT_L/domega."""
    return motor.T_L0 + motor.T_L2 * omega * omega, 2.0 * motor.T_L2 * omega


def valve_root(P_L: Any, motor: MotorParams, dP_min: float) -> tuple[Any, Any]:
    """Guarded ``sqrt(max(P_S - P_L, dP_min))`` [sqrt(Pa)] and whether the guard acted.

    Double ``where``: the square root never sees an argument below ``dP_min`` > 0, so its value
    and its gradient stay finite for P_L >= P_S as well.
    """
    dP = motor.P_S - jnp.asarray(P_L)
    ok = dP > dP_min
    return jnp.sqrt(jnp.where(ok, dP, dP_min)), jnp.logical_not(ok)


def motor_speed_law(
    omega_target: Any,
    omega_target_dot: Any,
    omega: Any,
    P_L: Any,
    motor: MotorParams,
    K_w: Any,
    K_P: Any,
    coupling: Any,
    settings: SpeedLoopSettings,
    coupling_dot: Any = 0.0,
    flow_offset: Any = 0.0,
) -> dict[str, Any]:
    """Valve opening of one valve-controlled motor from the two-step backstepping law.

    **Arguments** (SI, scalars or arrays of one shape; measured = noisy samples):

    - ``omega_target`` [rad/s]: the speed target from the thermal layer.
    - ``omega_target_dot`` [rad/s^2]: its model-based time derivative, or 0 to treat it as a
      bounded disturbance (recommended; design doc §4). Never a difference of samples.
    - ``omega`` [rad/s], ``P_L`` [Pa]: measured speed and load pressure.
    - ``motor``: the motor's ``MotorParams``.
    - ``K_w`` [N*m*s/rad] > 0: speed-error damping (the paper's K_p / K_f role).
    - ``K_P`` [m^3/(s*Pa)] > 0: pressure-error damping.
    - ``coupling`` [N*m]: the torque ``c`` the loop cancels, i.e. dV_m/dt contains ``-c eta_w``.
      If the thermal layer's V_th has dV_th/dt = ... + Gamma * eta_w (Gamma in J*K/rad), pass
      ``c = Gamma / theta`` (theta [K]: this motor's weight in V = V_th + theta V_m); the cross
      term then cancels exactly. Paper cases I/III: Gamma_p = -(B18 eta_e + B19 eta_r),
      Gamma_f = -B27 eta_r; c > 0 lowers the speed. Integral action: add ``K_I * xi`` with
      ``d xi/dt = eta_w`` (see ``integral_coupling``).
    - ``settings``: ``SpeedLoopSettings`` (mu, dP_min).
    - ``coupling_dot`` [N*m/s]: the known part of dc/dt (e.g. ``K_I * eta_w``); default 0
      (then dc/dt is a disturbance).

    **Returns** a dict of arrays: ``X`` (opening clipped to [0, 1]), ``X_unclipped``, ``P_Ld``
    (virtual control [Pa]), ``P_Ld_dot`` (its computed derivative [Pa/s]), ``eta_w``, ``eta_P``,
    ``omega_dot`` (model acceleration from the measured P_L, omega [rad/s^2]), ``guard`` (1.0
    when the dP_min guard acted) and ``limit`` (number of limits that acted: X clipped, P_Ld
    above P_S - dP_min).

    The law (design doc §3):

        D_m P_Ld = J w_t' + B_m w + T_L(w) + K_w eta_w + c
        x_m q(P_L) X = C_h P_Ld' + C_im P_L + D_m w + (D_m / mu) eta_w + K_P eta_P

    with q = C_d w_v sqrt(max(P_S - P_L, dP_min)/rho) and P_Ld' computed through the motor
    model (no measured signal is differentiated).

    Example:
        >>> from jaxcool._params import bench
        >>> g, m = SpeedLoopGains(), bench().pump
        >>> out = motor_speed_law(45.0, 0.0, 40.0, 7e5, m, g.K_p, g.K_Pp, 0.0, SpeedLoopSettings())
    """
    m = motor
    omega, P_L = jnp.asarray(omega), jnp.asarray(P_L)
    C_h = hydraulic_capacitance(m)
    T_L, dT_L = load_torque_model(omega, m)
    eta_w = omega_target - omega
    # Step 1: the load pressure that makes J d(eta_w)/dt = -K_w eta_w - c + D_m eta_P.
    P_Ld = (m.J * omega_target_dot + m.B_m * omega + T_L + K_w * eta_w + coupling) / m.D_m
    eta_P = P_Ld - P_L
    # dP_Ld/dt through the model: omega' from eq. (8) at the measured P_L, omega.
    omega_dot = (m.D_m * P_L - m.B_m * omega - T_L) / m.J
    P_Ld_dot = ((m.B_m + dT_L - K_w) * omega_dot + K_w * omega_target_dot + coupling_dot) / m.D_m
    # Step 2: the valve flow that makes C_h d(eta_P)/dt = -K_P eta_P - (D_m/mu) eta_w.
    Q_cmd = (
        C_h * P_Ld_dot
        + m.C_im * P_L
        + m.D_m * omega
        + (m.D_m / settings.mu) * eta_w
        + K_P * eta_P
        + flow_offset
    )
    root, guarded = valve_root(P_L, m, settings.dP_min)
    q_full = m.C_d * m.w * m.x_m * root / jnp.sqrt(m.rho)  # flow at X = 1 [m^3/s], > 0
    X_unclipped = Q_cmd / q_full
    X, clipped = clip_opening(X_unclipped)
    unreachable = P_Ld > m.P_S - settings.dP_min
    dtype = X.dtype
    return dict(
        X=X,
        X_unclipped=X_unclipped,
        P_Ld=P_Ld,
        P_Ld_dot=P_Ld_dot,
        eta_w=eta_w,
        eta_P=eta_P,
        omega_dot=omega_dot,
        guard=guarded.astype(dtype),
        limit=clipped.astype(dtype) + unreachable.astype(dtype),
    )


def integral_coupling(xi: Any, eta_w: Any, K_I: Any) -> tuple[Any, Any, Any]:
    """Integral action through the coupling input: returns (c, dc/dt, dxi/dt).

    With ``xi`` the controller's integral of the speed error [rad] (``dxi/dt = eta_w``), the
    term 1/2 K_I xi^2 added to V_m has derivative K_I xi eta_w, which the coupling c = K_I xi
    cancels; dc/dt = K_I eta_w is known, so pass it as ``coupling_dot``. Any constant model
    error (load torque, valve gain, leakage) then leaves no steady speed error.
    """
    return K_I * xi, K_I * eta_w, eta_w
