"""Steady operating points of the physical plant, and the least power that holds a temperature.

A steady operating point is a state x and held valve openings u with ``vector_field(x, u) = 0``
under constant disturbances. On the ``hydraulic`` plants it is fixed by the two speeds: each
motor's load pressure follows from its load (``steady_pressure``), the opening that passes its
flow from the valve law (which is linear in the opening), and the two temperatures from the
thermal model, which is affine in them at fixed speeds. ``operating_point`` builds that point
and then polishes it with Newton's method on the plant's own ``vector_field``, so the point is
the plant's steady state, not a re-derivation of it; the residual is returned.

``least_power`` minimises the power of Remark 3, P_Lp Q_Lp + P_Lf Q_Lf (the integrand of
``p_sys_W``), over the operating points the drives can hold (each speed within
``reachable_speed``, each opening within [0, 1]) whose engine temperature lies in
[T_lo, T_hi]: a grid over the pump speed, for each pump speed the slowest fan that keeps
T_e <= T_hi (bisection: the steady T_e falls as the fan speeds up), and a finer grid around the
best. Everything is JAX: vmap it over disturbances, temperatures or parameters.

Example:
    >>> plant, params = get_plant("hydraulic"), bench()
    >>> dist = Disturbance(Q_in=12e3, Q_o=0.0, T_inf=300.0)
    >>> best = least_power(plant, params, dist, T_lo=321.65, T_hi=322.35)
    >>> best.power, best.omega_p, best.omega_f  # [W], [rad/s], [rad/s]
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from ._motor import reachable_speed, regulator_flow, steady_pressure, valve_flow
from ._params import MotorParams, PlantParams
from ._pytree import pytree_dataclass
from ._signals import Command, Disturbance
from .plants import HydraulicPlant, Plant, PlantState
from .plants._sensors import SensorState

#: Newton iterations of ``operating_point``: the built point is already a root of the motor
#: equations and one step solves the affine thermal part, so 3 leave only rounding.
NEWTON_STEPS = 3
#: Bisection steps on the fan speed: 2^-50 of its range, far below any power resolution.
BISECTION_STEPS = 50


@pytree_dataclass
class OperatingPoint:
    """A steady operating point (arrays under vmap)."""

    state: PlantState  # the steady state (temperatures as deviations from params.T_ref)
    command: Command  # the held openings X_p, X_f [-]
    power: Any  # P_Lp Q_Lp + P_Lf Q_Lf at the point [W] (Remark 3, ``p_sys_W``'s integrand)
    residual: Any  # max |d(state)/dt| / state scale after Newton [1/s]
    feasible: Any  # both openings within [0, 1] and both flows within the regulators'


def _check_plant(plant: Plant) -> None:
    if type(plant) is not HydraulicPlant:
        raise ValueError(f"plant '{plant.label}': steady operating points are built for the "
                         "'hydraulic' plants (hydraulic, hydraulic/eq2); the valve dynamics of "
                         "'hydraulic+valves' and the paper plant's prescribed pressures are "
                         "not covered")  # fmt: skip


def _drive(omega: Any, motor: MotorParams, omega_max: Any) -> tuple[Any, Any, Any]:
    """(load pressure [Pa], opening X [-], whether the drive holds omega) in steady state."""
    P_L = steady_pressure(omega, motor)
    q = motor.D_m * omega + motor.C_im * P_L  # the motor's flow, eq. (6) with dP_L/dt = 0
    X = q / valve_flow(motor.x_m, P_L, motor)  # the valve law is linear in the opening
    ok = (X >= 0.0) & (X <= 1.0) & (q <= regulator_flow(P_L, omega_max, motor))
    return P_L, X, ok


def _state(template: PlantState, z: Any) -> PlantState:
    """The state with (dT_e, dT_r, omega_p, omega_f, P_Lp, P_Lf) = z, its sensors settled."""
    sensor = SensorState(T_e=z[0], T_r=z[1])
    return dataclasses.replace(template, dT_e=z[0], dT_r=z[1], omega_p=z[2], omega_f=z[3],
                               P_Lp=z[4], P_Lf=z[5], sensor=sensor)  # fmt: skip


def _rates(d: PlantState) -> Any:
    return jnp.stack([d.dT_e, d.dT_r, d.omega_p, d.omega_f, d.P_Lp, d.P_Lf])


def _template(like: Any) -> PlantState:
    z = jnp.zeros_like(like)
    return PlantState(dT_e=z, dT_r=z, omega_p=z, omega_f=z, P_Lp=z, P_Lf=z,
                      sensor=SensorState(T_e=z, T_r=z))  # fmt: skip


def quasi_steady(plant: Plant, params: PlantParams, dist: Disturbance, dT_e: Any, dT_r: Any,
                 omega_p: Any, omega_f: Any) -> tuple[Any, Any, Any, Command]:  # fmt: skip
    """The plant with both motors held steady at these speeds [rad/s] (each at its steady load
    pressure, fed the opening that holds it) and the temperatures dT_e, dT_r [K, deviations
    from ``params.T_ref``], sensors settled: (dT_e/dt, dT_r/dt [K/s], power [W], openings).

    The thermal rates are the plant's ``vector_field``; the power is its P_Lp Q_Lp + P_Lf Q_Lf,
    which at steady motors is their friction, load and leakage. The motors' own transients
    (milliseconds) are left out: the reduced model of a slow thermal trajectory."""
    P_Lp, X_p, _ = _drive(omega_p, params.pump, params.omega_p_max)
    P_Lf, X_f, _ = _drive(omega_f, params.fan, params.omega_f_max)
    u = Command(X_p=X_p, X_f=X_f)
    z = jnp.stack(jnp.broadcast_arrays(dT_e, dT_r, omega_p, omega_f, P_Lp, P_Lf))
    d, flows = plant.vector_field(0.0, _state(_template(z[0]), z), u, params, dist)
    return d.dT_e, d.dT_r, flows.hyd_p + flows.hyd_f, u


def steady_temperatures(plant: Plant, params: PlantParams, dist: Disturbance, omega_p: Any,
                        omega_f: Any) -> tuple[Any, Any]:  # fmt: skip
    """(dT_e, dT_r) [K, deviations from ``params.T_ref``] where the thermal model is at rest
    with both motors steady at these speeds: one Newton step of ``quasi_steady`` in the two
    temperatures, exact because the thermal model is affine in them at fixed speeds."""
    def thermal(T: Any) -> Any:
        dTe, dTr, _, _ = quasi_steady(plant, params, dist, T[0], T[1], omega_p, omega_f)
        return jnp.stack([dTe, dTr])

    T0 = jnp.zeros(2, jnp.result_type(omega_p))
    T = T0 - jnp.linalg.solve(jax.jacfwd(thermal)(T0), thermal(T0))
    return T[0], T[1]


def operating_point(plant: Plant, params: PlantParams, dist: Disturbance, omega_p: Any,
                    omega_f: Any) -> OperatingPoint:  # fmt: skip
    """The steady operating point with the pump at ``omega_p`` and the fan at ``omega_f``
    [rad/s] under the constant disturbances ``dist``, polished by Newton's method on
    ``plant.vector_field`` with the openings held."""
    _check_plant(plant)
    P_Lp, X_p, ok_p = _drive(omega_p, params.pump, params.omega_p_max)
    P_Lf, X_f, ok_f = _drive(omega_f, params.fan, params.omega_f_max)
    dT_e, dT_r = steady_temperatures(plant, params, dist, omega_p, omega_f)
    u = Command(X_p=X_p, X_f=X_f)
    base = _template(omega_p * 0.0)
    s = plant.state_scale(params)
    scale = jnp.stack([jnp.asarray(v, jnp.result_type(omega_p)) + 0.0 * omega_p for v in
                       (s.dT_e, s.dT_r, s.omega_p, s.omega_f, s.P_Lp, s.P_Lf)])  # fmt: skip

    def residual(y: Any) -> Any:
        d, _ = plant.vector_field(0.0, _state(base, y * scale), u, params, dist)
        return _rates(d) / scale

    y = jnp.stack([dT_e, dT_r, omega_p, omega_f, P_Lp, P_Lf]) / scale
    for _ in range(NEWTON_STEPS):
        y = y - jnp.linalg.solve(jax.jacfwd(residual)(y), residual(y))
    state = _state(base, y * scale)
    d, flows = plant.vector_field(0.0, state, u, params, dist)
    s_full = jnp.abs(jnp.stack([d.sensor.T_e, d.sensor.T_r]) / scale[:2])
    res = jnp.maximum(jnp.max(jnp.abs(residual(y))), jnp.max(s_full))
    return OperatingPoint(state=state, command=u, power=flows.hyd_p + flows.hyd_f,
                          residual=res, feasible=ok_p & ok_f)  # fmt: skip


@pytree_dataclass
class LeastPower:
    """The result of ``least_power`` (arrays under vmap)."""

    power: Any  # the least P_Lp Q_Lp + P_Lf Q_Lf [W]; inf where no point is feasible
    omega_p: Any  # its pump speed [rad/s]
    omega_f: Any  # its fan speed [rad/s]
    T_e: Any  # its engine temperature [K]
    feasible: Any  # whether any reachable point holds T_e in [T_lo, T_hi]


def _fan_for(plant: Plant, params: PlantParams, dist: Disturbance, omega_p: Any, T_hi: Any,
             top_f: Any) -> Any:  # fmt: skip
    """The slowest fan speed in [0, top_f] with steady T_e <= T_hi at this pump speed; top_f
    where even that is too hot (the caller marks it infeasible)."""
    def T_e(omega_f: Any) -> Any:
        return steady_temperatures(plant, params, dist, omega_p, omega_f)[0] + params.T_ref

    def step(_: int, lohi: tuple[Any, Any]) -> tuple[Any, Any]:
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        hot = T_e(mid) > T_hi
        return jnp.where(hot, mid, lo), jnp.where(hot, hi, mid)

    zero = 0.0 * omega_p
    _, hi = jax.lax.fori_loop(0, BISECTION_STEPS, step, (zero, zero + top_f))
    # A stopped fan holds a steady state only with ram air (else no air takes the heat and
    # the thermal model is singular: T_e is not finite, or lies below the air)
    T_0 = T_e(zero)
    stopped = jnp.isfinite(T_0) & (T_0 >= dist.T_inf) & (T_0 <= T_hi)
    return jnp.where(stopped, zero, hi)


def speed_limits(params: PlantParams) -> tuple[Any, Any]:
    """The fastest pump and fan speeds the drives hold [rad/s] (``reachable_speed``)."""
    return (reachable_speed(params.omega_p_max, params.pump),
            reachable_speed(params.omega_f_max, params.fan))  # fmt: skip


def least_power(plant: Plant, params: PlantParams, dist: Disturbance, T_lo: Any, T_hi: Any,
                n_grid: int = 96, dT_max: float | None = None) -> LeastPower:  # fmt: skip
    """The least Remark 3 power [W] of a steady operating point with T_lo <= T_e <= T_hi [K]
    under the constant disturbances ``dist``, over every pump speed up to the drive's limit
    and the fan speed each needs. ``dT_max`` [K]: also require T_e - T_r <= dT_max (an engine
    temperature-spread limit); None: no such limit. ``n_grid`` pump speeds, then ``n_grid``
    more between the best one's neighbours."""
    _check_plant(plant)
    top_p, top_f = speed_limits(params)

    def at(omega_p: Any) -> tuple[Any, Any, Any, Any]:
        omega_f = _fan_for(plant, params, dist, omega_p, T_hi, top_f)
        dT_e, dT_r = steady_temperatures(plant, params, dist, omega_p, omega_f)
        T_e = dT_e + params.T_ref
        ok = (T_e <= T_hi * (1.0 + 1e-12)) & (T_e >= T_lo)
        if dT_max is not None:
            ok &= dT_e - dT_r <= dT_max
        pt = operating_point(plant, params, dist, omega_p, omega_f)
        ok &= pt.feasible
        return jnp.where(ok, pt.power, jnp.inf), omega_f, T_e, ok

    def search(grid: Any) -> tuple[Any, ...]:
        P, wf, T_e, ok = jax.vmap(at)(grid)
        i = jnp.argmin(P)
        return i, P[i], grid[i], wf[i], T_e[i], jnp.any(ok)

    frac = jnp.linspace(0.0, 1.0, n_grid + 1)[1:]
    coarse = top_p * frac
    i, *_ = search(coarse)
    h = top_p / n_grid
    fine = jnp.clip(coarse[i] + h * jnp.linspace(-1.0, 1.0, n_grid), h * 1e-3, top_p)
    _, P, w_p, w_f, T_e, ok = search(fine)
    return LeastPower(power=P, omega_p=w_p, omega_f=w_f, T_e=T_e, feasible=ok)
