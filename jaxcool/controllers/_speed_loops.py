"""Pump and fan speed loops: backstepping through the valve -> load pressure -> speed chain.

The paper's laws (14)/(19) treat the spool opening as if it acted on the speed directly. On the
valve-controlled motor (7)-(8) it acts only through the load pressure (relative degree 2), and
the published law stalls the pump (``docs/model.md`` §5.3; ``docs/backstepping-design.md``
§5). This module replaces the speed layer with a two-step backstepping design that uses the load
pressure as the virtual control. The thermal layer (u_e, u_r, commutation (18)) is unchanged: it
supplies each loop's speed target and, through ``coupling``, the cross term the loop cancels.

Per motor (SI), with ``eta_w = omega_target - omega`` [rad/s] and ``eta_P = P_Ld - P_L`` [Pa]:

    V_m = 1/2 J eta_w^2 + 1/2 mu C_h eta_P^2   [J],   C_h = V_t / (2 beta)   [m^3/Pa].

This is the kinetic energy of the speed error plus a weighted hydraulic energy of the pressure
error. Along the plant, with the law unsaturated,

    dV_m/dt = -K_w eta_w^2 - mu K_P eta_P^2 - coupling * eta_w + (disturbance terms)

holds exactly (``docs/backstepping-design.md`` §3 lists the disturbance terms; the tests check
the identity by automatic differentiation). The whole controller's Lyapunov function is
``V = V_th + theta_p V_p + theta_f V_f``, with weights theta [K] so that every term is in J*K.

Everything here is a pure JAX function (safe under jit, vmap and grad); the dtype follows the
inputs.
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

    ``mu`` weights the pressure error's hydraulic energy against the speed error's kinetic
    energy in V_m, and sets the cross-term cancellation ``(D_m / mu) eta_w`` in the flow
    command. The choice trades sensitivity for bandwidth (design doc §6):
    - mu = 1 keeps the open-loop hydraulic resonance in the loop, which is lightly damped at
      5 ms sampling;
    - a large mu makes the loop slow and very sensitive to valve-gain errors;
    - mu = 2 is the default.

    ``dP_min`` guards the orifice root.
    """

    mu: float = 2.0  # weight of the hydraulic-energy term of V_m [-]
    dP_min: float = 1.0e5  # smallest valve pressure drop P_S - P_L the law uses [Pa]

    def __post_init__(self) -> None:
        for name in ("mu", "dP_min"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise ValueError(
                    f"SpeedLoopSettings.{name} must be a positive number, got {value!r}"
                )


# Design rates [1/s] behind the default gains (docs/backstepping-design.md §6):
# a = K_w / J (speed damping), b = K_P / C_h (pressure damping), c_w and c_P (integral rates).
DEFAULT_RATES = dict(
    a_p=20.0, b_p=200.0, cw_p=0.0, cP_p=0.0, a_f=10.0, b_f=300.0, cw_f=0.0, cP_f=0.0
)  # fmt: skip
# Recommended integral rates when the controller model may be wrong (design doc §3.5, §8):
# ``SpeedLoopGains.from_rates(params, **ROBUST_RATES)``.
ROBUST_RATES = dict(cw_p=1.0, cP_p=0.0, cw_f=0.5, cP_f=2.0)


@pytree_dataclass
class SpeedLoopGains:
    """Gains of both speed loops. As a pytree, every field can be tuned, vmapped and differentiated.

    The defaults are ``SpeedLoopGains.from_rates(bench())``, rounded to 3 digits:
    - speed damping ``K = a J``;
    - pressure damping ``K_P = b C_h``;
    - integral gains 0, i.e. the stateless law.

    With integral rates (``ROBUST_RATES``) the gains become:
    - speed integral ``K_I = c_w (K + D_m^2 / (mu K_P))``, i.e. the rate times the loop's static
      stiffness;
    - pressure integral ``K_IP = c_P K_P``.

    Integral action needs two controller states per motor (``integral_action``).
    """

    K_p: Any = 1.81e-3  # pump speed-error damping K_w [N*m*s/rad]       (a = 20 1/s)
    K_f: Any = 0.200  # fan speed-error damping K_w [N*m*s/rad]          (a = 10 1/s)
    K_Pp: Any = 1.73e-11  # pump pressure-error damping K_P [m^3/(s*Pa)] (b = 200 1/s)
    K_Pf: Any = 8.01e-12  # fan pressure-error damping K_P [m^3/(s*Pa)]  (b = 300 1/s)
    K_Ip: Any = 0.0  # pump speed-integral gain [N*m/rad]   (ROBUST_RATES: 3.15e-2)
    K_If: Any = 0.0  # fan speed-integral gain [N*m/rad]    (ROBUST_RATES: 0.207)
    K_IPp: Any = 0.0  # pump pressure-integral gain [m^3/(s^2*Pa)] (ROBUST_RATES: 0)
    K_IPf: Any = 0.0  # fan pressure-integral gain [m^3/(s^2*Pa)]  (ROBUST_RATES: 1.60e-11)

    @classmethod
    def from_rates(
        cls, params: PlantParams, settings: SpeedLoopSettings | None = None, **rates: float
    ) -> SpeedLoopGains:
        """Gains from design rates [1/s] (keys of ``DEFAULT_RATES``) for a parameter set."""
        settings = SpeedLoopSettings() if settings is None else settings
        unknown = set(rates) - set(DEFAULT_RATES)
        if unknown:
            raise ValueError(f"unknown rate(s) {sorted(unknown)}; valid: {sorted(DEFAULT_RATES)}")
        r = {**DEFAULT_RATES, **rates}
        out = {}
        for tag, m in (("p", params.pump), ("f", params.fan)):
            K_w = r[f"a_{tag}"] * m.J
            K_P = r[f"b_{tag}"] * hydraulic_capacitance(m)
            out[f"K_{tag}"] = K_w
            out[f"K_P{tag}"] = K_P
            out[f"K_I{tag}"] = r[f"cw_{tag}"] * static_stiffness(m, K_w, K_P, settings)
            out[f"K_IP{tag}"] = r[f"cP_{tag}"] * K_P
        return cls(**out)


def hydraulic_capacitance(motor: MotorParams) -> Any:
    """C_h = V_t / (2 beta) [m^3/Pa]: C_h dP_L/dt is the net oil flow into the motor, eq. (7)."""
    return motor.V_t / (2.0 * motor.beta)


def static_stiffness(motor: MotorParams, K_w: Any, K_P: Any, settings: SpeedLoopSettings) -> Any:
    """d(load torque)/d(speed error) of the proportional loop at rest [N*m*s/rad].

    K_w + D_m^2 / (mu K_P): the law's damping plus the hydraulic stiffness of the flow command.
    """
    return K_w + motor.D_m**2 / (settings.mu * K_P)


def load_torque_model(omega: Any, motor: MotorParams) -> tuple[Any, Any]:
    """The controller's load model T_L = T_L0 + T_L2 omega^2 [N*m], and dT_L/domega."""
    return motor.T_L0 + motor.T_L2 * omega * omega, 2.0 * motor.T_L2 * omega


def valve_root(P_L: Any, motor: MotorParams, dP_min: float) -> tuple[Any, Any]:
    """The guarded ``sqrt(max(P_S - P_L, dP_min))`` [sqrt(Pa)], and whether the guard acted.

    This is the double-``where`` trick: the square root never sees an argument below
    ``dP_min`` > 0, so its value and its gradient stay finite for P_L >= P_S as well.
    """
    dP = motor.P_S - jnp.asarray(P_L)
    ok = dP > dP_min
    return jnp.sqrt(jnp.where(ok, dP, dP_min)), jnp.logical_not(ok)


@pytree_dataclass
class SpeedLawOutput:
    """One evaluation of ``motor_speed_law`` (SI)."""

    X: Any  # the opening, clipped to [0, 1]
    X_unclipped: Any  # the opening before clipping
    P_Ld: Any  # the virtual control [Pa]
    P_Ld_dot: Any  # its computed derivative [Pa/s]
    eta_w: Any  # speed error omega_target - omega [rad/s]
    eta_P: Any  # pressure error P_Ld - P_L [Pa]
    omega_dot: Any  # model acceleration from the measured P_L and omega [rad/s^2]
    guard: Any  # 1.0 when the dP_min guard acted
    clipped: Any  # 1.0 when X was clipped to [0, 1]
    unreachable: Any  # 1.0 when P_Ld was above P_S - dP_min

    @property
    def limit(self) -> Any:
        """Number of limits that acted (X clipped; P_Ld above P_S - dP_min)."""
        return self.clipped + self.unreachable


@pytree_dataclass
class LoopIntegrators:
    """A speed loop's integral states: int eta_w dt [rad], int eta_P dt [Pa*s]."""

    xi_w: Any
    xi_P: Any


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
) -> SpeedLawOutput:
    """The valve opening of one valve-controlled motor, from the two-step backstepping law.

    **Arguments** (SI; scalars, or arrays of one shape; "measured" means noisy samples):

    - ``omega_target`` [rad/s]: the speed target from the thermal layer.
    - ``omega_target_dot`` [rad/s^2]: its model-based time derivative, or 0 to treat it as a
      bounded disturbance (recommended; design doc §4). Never pass a difference of samples.
    - ``omega`` [rad/s] and ``P_L`` [Pa]: the measured speed and load pressure.
    - ``motor``: the motor's ``MotorParams`` (the controller's model).
    - ``K_w`` [N*m*s/rad] > 0: speed-error damping (the role of the paper's K_p and K_f).
    - ``K_P`` [m^3/(s*Pa)] > 0: pressure-error damping.
    - ``coupling`` [N*m]: the torque ``c`` the loop cancels; dV_m/dt contains ``-c * eta_w``.
      Sign: c > 0 raises P_Ld, so the motor runs faster than the target (at rest
      eta_w = -c / k_s, with k_s from ``static_stiffness``).
      - From the thermal layer: if its V_th has dV_th/dt = ... + Gamma * eta_w (Gamma in
        J*K/rad), pass ``c = Gamma / theta``, where theta [K] is this motor's weight in
        V = V_th + theta V_m. The cross term then cancels exactly. In the paper's cases I and
        III, Gamma_p = -(B18 eta_e + B19 eta_r) and Gamma_f = -B27 eta_r.
      - Integral action: add ``K_I * xi_w``; see ``integral_action``.
    - ``settings``: ``SpeedLoopSettings`` (mu, dP_min).
    - ``coupling_dot`` [N*m/s]: the known part of dc/dt, e.g. ``K_I * eta_w``. The default 0
      leaves all of dc/dt as a disturbance.
    - ``flow_offset`` [m^3/s]: extra flow command, e.g. the pressure integral ``K_IP * xi_P``.

    **Returns** a ``SpeedLawOutput``.

    The law (design doc §3):

        D_m P_Ld = J w_t' + B_m w + T_L(w) + K_w eta_w + c
        x_m q(P_L) X = C_h P_Ld' + C_im P_L + D_m w + (D_m / mu) eta_w + K_P eta_P + flow_offset

    Here q = C_d w_v sqrt(max(P_S - P_L, dP_min) / rho), and P_Ld' is computed through the
    motor model (no measured signal is differentiated).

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
    # dP_Ld/dt through the model: omega' from eq. (8) at the measured P_L and omega.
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
    return SpeedLawOutput(
        X=X,
        X_unclipped=X_unclipped,
        P_Ld=P_Ld,
        P_Ld_dot=P_Ld_dot,
        eta_w=eta_w,
        eta_P=eta_P,
        omega_dot=omega_dot,
        guard=guarded.astype(dtype),
        clipped=clipped.astype(dtype),
        unreachable=unreachable.astype(dtype),
    )


def integral_action(xi_w: Any, xi_P: Any, eta_w: Any, K_I: Any, K_IP: Any) -> tuple[Any, Any, Any]:
    """Integral action through the law's inputs; returns ``(coupling, coupling_dot, flow_offset)``.

    The controller carries ``xi_w`` = ∫ eta_w dt [rad] and ``xi_P`` = ∫ eta_P dt [Pa*s]; update
    them with ``integral_update``. Adding 1/2 K_I xi_w^2 + 1/2 mu K_IP xi_P^2 to V_m leaves the
    dV/dt identity exact:
    - the speed integral enters as the torque c = K_I xi_w, whose derivative K_I eta_w is known;
    - the pressure integral enters as the flow K_IP xi_P.

    Any constant error in the load torque or the valve flow then leaves no steady speed error.
    Add the thermal layer's coupling to the first output.
    """
    return K_I * xi_w, K_I * eta_w, K_IP * xi_P


def integrators_held(law_out: SpeedLawOutput, hold_unreachable: Any = True) -> Any:
    """Whether the integrator states hold at this sample (bool): the conditional integration
    that is their anti-windup. They hold while X is clipped, because the law is not realised
    then, and, with ``hold_unreachable`` (the default; a bool, or a traced bool so that it can
    be a gain), while P_Ld is above P_S - dP_min. That second hold can latch: a steady speed
    error e from a model error that only the integrators remove keeps K_w e, and so P_Ld, above
    the supply while the valve itself is not clipped (docs/backstepping-design.md §3.5).
    Without it the states hold on the X clip only."""
    return (law_out.clipped > 0) | ((law_out.unreachable > 0) & hold_unreachable)


def integral_update(xi: LoopIntegrators, law_out: SpeedLawOutput, dt: Any,
                    hold_unreachable: Any = True) -> LoopIntegrators:  # fmt: skip
    """Advance the integrator states by one control sample (forward Euler, ``dt`` [s]), unless
    ``integrators_held`` (the anti-windup)."""
    held = integrators_held(law_out, hold_unreachable)
    return LoopIntegrators(xi_w=xi.xi_w + dt * jnp.where(held, 0.0, law_out.eta_w),
                           xi_P=xi.xi_P + dt * jnp.where(held, 0.0, law_out.eta_P))  # fmt: skip
