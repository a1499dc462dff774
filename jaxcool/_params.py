"""Plant parameters: pytrees in SI units, the bundled parameter sets and their validation.

Every field is a JAX leaf, so a parameter set can be vmapped (Monte Carlo), differentiated and
changed between calls without recompiling. The paper's printed units (Table 2) are converted
once, here, in ``paper_printed()``; everything else in the library is SI.

Units: K, W, J/K, rad/s, Pa, m, m^3/rad, N*m, kg*m^2, s.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._pytree import pytree_dataclass, replace


@pytree_dataclass
class ValveParams:
    """A single-solenoid proportional (servo-solenoid) valve, eqs. (3)-(5) of the paper.

    Table 2 gives none of these values; they are chosen for an NG6-class valve (see
    ``docs/parameters.md``): 3 mm stroke, ~100 Hz mechanical mode, 2 ms coil time constant, and a
    centering spring stiffer than the steady flow force (2 C_d w cos(theta) dP ~ 1e4 N/m at the
    fan's 6.4 MPa drop) so that the open-loop spool is stable: with a weaker spring the flow force
    falling with P_L opens the spool further and the fan circuit enters a limit cycle.
    """

    R: Any = 4.0  # coil resistance [Ohm]
    L: Any = 8.0e-3  # coil inductance [H]; L/R = 2 ms
    N_t: Any = 1000.0  # coil turns [-]
    a: Any = 1.2e-4  # pole face area [m^2]
    mu0: Any = 4.0e-7 * math.pi  # vacuum permeability [H/m]
    l_g: Any = 1.25e-5  # effective length of eq. (3) [m]: 3.0 N/A^2, 108 N at 6 A (eq. 3 has
    #                     1/l_g, not 1/gap^2, so this lumps the magnetic circuit, not a real gap)
    m_s: Any = 0.08  # spool + armature mass [kg]
    k_val: Any = 2.0e4  # centering spring [N/m]: 60 N at full stroke
    b_val: Any = 56.0  # viscous damping [N*s/m]; zeta ~ 0.7 on the spring alone
    L_d: Any = 0.01  # damping length of the transient flow force, eq. (4) [m]
    theta: Any = 69.0 * math.pi / 180.0  # jet angle [rad] (the classic 69 deg)
    V_max: Any = 24.0  # largest coil voltage the driver applies [V]
    dP_cal: Any = 2.76e6  # pressure drop at which the static X -> V map was calibrated [Pa]


@pytree_dataclass
class MotorParams:
    """A hydraulic gear motor driving the coolant pump or the radiator fan, eqs. (6)-(9)."""

    D_m: Any  # motor displacement [m^3/rad]
    B_m: Any  # viscous friction [N*m*s/rad]
    T_L0: Any  # constant part of the load torque [N*m]
    T_L2: Any  # quadratic load coefficient: T_L = T_L0 + T_L2 * omega^2 [N*m*s^2/rad^2]
    C_im: Any  # internal leakage coefficient [m^3/(s*Pa)]
    J: Any  # rotor + load inertia [kg*m^2]
    V_t: Any  # total trapped oil volume [m^3]
    beta: Any  # effective bulk modulus [Pa]
    rho: Any  # oil density [kg/m^3]
    C_d: Any  # valve discharge coefficient [-]
    w: Any  # valve area gradient [m^2/m = m]
    x_m: Any  # maximum spool stroke [m]
    P_S: Any  # supply pressure [Pa]
    P_L_paper: Any  # load pressure prescribed on the `paper` plant (held constant) [Pa]
    # Anti-cavitation (make-up) check valve from tank to the motor inlet: flow G_cv * max(-P_L, 0)
    # [m^3/(s*Pa)]. Every fan drive has one: without it a closing valve locks a spinning motor
    # hydraulically (P_L -> -75 MPa seen). P_L floors at about -D_m omega / G_cv. Its mode
    # (2 beta / V_t) G_cv must stay inside RK4's limit at the 0.125 ms sub-step (docs/model.md
    # §3.5): the bench sets it per motor (``bench``); this default is the old, limited value.
    G_cv: Any = 2.0e-10
    valve: ValveParams = dataclasses.field(default_factory=ValveParams)


@pytree_dataclass
class SensorParams:
    """Temperature and pressure sensors (docs/model.md §7.4).

    Each temperature sensor (T_e, T_r, T_inf) is a first-order lag of time constant ``tau_T``
    integrated with the plant, plus a constant bias; ``tau_T = 0`` reads the true temperature
    (the paper's ideal sensors). The pressure transducers get white noise of ``sigma_P`` when
    the run has sensor noise.
    """

    tau_T: Any = 2.5  # temperature-sensor time constant [s]: a thermistor in a thermowell
    bias_Te: Any = 0.0  # constant error of the T_e sensor [K]
    bias_Tr: Any = 0.0  # constant error of the T_r sensor [K]
    bias_Tinf: Any = 0.0  # constant error of the ambient sensor [K]
    sigma_P: Any = 1.0e4  # pressure-transducer noise, standard deviation [Pa]


@pytree_dataclass
class RadiatorParams:
    """The bounded (NTU) radiator of the physical plants (docs/model.md §1.5).

    The coolant capacity rate is M1 omega_p; the air's is c_air omega_f plus ram air
    Q_o / dT_o; the radiator node rejects eps_a C_a (T_r - T_inf) with
    eps_a = 1 - exp(-UA_a / C_a), UA_a = UA (C_a / (c_air omega_f_max))^n_air.
    """

    c_air: Any = 1010.0 * 1.18 * 42.0 / 60.0 / 200.0  # c_pa rho_a c_a [W/(K*rad/s)]: 4.171
    UA: Any = 1756.0  # air-side conductance at the rated fan flow [W/K] (calibrated, 12 kW)
    n_air: Any = 0.5  # exponent of UA on the air flow (air-side h ~ velocity^0.5) [-]
    dT_o: Any = 20.0  # T_r - T_inf at which a scenario's ram-air heat Q_o is stated [K]


@pytree_dataclass
class PlantParams:
    """Everything the plant needs, in SI.

    ``M1 = c_pc * rho_c * c_c`` and ``M2 = eps * c_pa * rho_a * c_a`` are kept as the primary
    thermal constants because the model and the control law only ever use those products.
    """

    C_e: Any  # engine-side thermal capacity [J/K]
    C_r: Any  # radiator-side thermal capacity [J/K]
    M1: Any  # coolant heat-transport constant [W/(K*rad/s)]
    M2: Any  # air-side constant, includes the radiator effectiveness [W/(K*rad/s)]
    omega_po: Any  # minimum pump speed (also the controller's nominal pump speed) [rad/s]
    omega_p_max: Any  # largest pump speed target [rad/s]
    omega_f_max: Any  # largest fan speed target [rad/s]
    pump: MotorParams
    fan: MotorParams
    T_ref: Any = 320.0  # offset of the temperature states, numerics only (float32 accuracy) [K]
    sensor: SensorParams = dataclasses.field(default_factory=SensorParams)
    radiator: RadiatorParams = dataclasses.field(default_factory=RadiatorParams)


# ---------------------------------------------------------------------------------------------
# Validation: one table with every field's unit and valid range.
# (lo, hi, lo_open, hi_open): lo < x (open) or lo <= x (closed).
_POS = (0.0, math.inf, True, True)
_NONNEG = (0.0, math.inf, False, True)
RANGES: dict[str, tuple[str, tuple[float, float, bool, bool]]] = {
    "C_e": ("J/K", _POS),
    "C_r": ("J/K", _POS),
    "M1": ("W/(K*rad/s)", _POS),
    "M2": ("W/(K*rad/s)", _POS),
    "omega_po": ("rad/s", _POS),
    "omega_p_max": ("rad/s", _POS),
    "omega_f_max": ("rad/s", _POS),
    "T_ref": ("K", (150.0, 600.0, False, False)),
    "D_m": ("m^3/rad", _POS),
    "B_m": ("N*m*s/rad", _NONNEG),
    "T_L0": ("N*m", _NONNEG),
    "T_L2": ("N*m*s^2/rad^2", _NONNEG),
    "C_im": ("m^3/(s*Pa)", _NONNEG),
    "J": ("kg*m^2", _POS),
    "V_t": ("m^3", _POS),
    "beta": ("Pa", _POS),
    "rho": ("kg/m^3", _POS),
    "C_d": ("-", (0.0, 1.0, True, False)),
    "w": ("m", _POS),
    "x_m": ("m", _POS),
    "P_S": ("Pa", _POS),
    "P_L_paper": ("Pa", _NONNEG),
    "G_cv": ("m^3/(s*Pa)", _NONNEG),
    "R": ("Ohm", _POS),
    "L": ("H", _POS),
    "N_t": ("-", _POS),
    "a": ("m^2", _POS),
    "mu0": ("H/m", _POS),
    "l_g": ("m", _POS),
    "m_s": ("kg", _POS),
    "k_val": ("N/m", _POS),
    "b_val": ("N*s/m", _NONNEG),
    "L_d": ("m", _NONNEG),
    "theta": ("rad", (0.0, math.pi / 2, False, True)),
    "V_max": ("V", _POS),
    "dP_cal": ("Pa", _POS),
    "tau_T": ("s", _NONNEG),
    "bias_Te": ("K", (-20.0, 20.0, False, False)),
    "bias_Tr": ("K", (-20.0, 20.0, False, False)),
    "bias_Tinf": ("K", (-20.0, 20.0, False, False)),
    "sigma_P": ("Pa", _NONNEG),
    "c_air": ("W/(K*rad/s)", _POS),
    "UA": ("W/K", _POS),
    "n_air": ("-", (0.0, 1.0, False, False)),
    "dT_o": ("K", _POS),
}
#: Shortest temperature-sensor lag [s] other than 0 (ideal): a lag state faster than this would
#: be the stiffest mode of the `paper` plant's 1 ms RK4 step (|lambda dt| < 2.78).
TAU_T_MIN = 0.01


def range_text(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def check_value(path: str, value: Any, spec: tuple[float, float, bool, bool], unit: str) -> None:
    """Raise ``ValueError`` naming ``path`` unless every element of ``value`` is finite and in range."""
    lo, hi, lo_open, hi_open = spec
    arr = np.asarray(value, dtype=float)
    bad = ~np.isfinite(arr)
    bad |= (arr <= lo) if lo_open else (arr < lo)
    if math.isfinite(hi):
        bad |= (arr >= hi) if hi_open else (arr > hi)
    if bad.any():
        shown = float(arr[bad].flat[0])
        raise ValueError(
            f"parameter '{path}' = {shown:g} {unit} is invalid: it must be finite and in "
            f"{range_text(lo, hi, lo_open, hi_open)} {unit}"
        )


def _walk(obj: Any, prefix: str = ""):
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        path = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            yield from _walk(value, path + ".")
        else:
            yield path, f.name, value


def validate_params(params: PlantParams) -> PlantParams:
    """Check every field (finite, sign, range) and the cross-field constraints.

    Works on concrete values only (call it outside jit). Returns ``params`` unchanged.
    """
    for path, name, value in _walk(params):
        if isinstance(value, jax.core.Tracer):
            raise TypeError("validate_params needs concrete values; call it outside jit")
        unit, spec = RANGES[name]
        check_value(path, value, spec, unit)
    po = np.asarray(params.omega_po, dtype=float)
    pmax = np.asarray(params.omega_p_max, dtype=float)
    if np.any(po >= pmax):
        raise ValueError(
            f"parameter 'omega_po' = {po.flat[0]:g} rad/s must be below "
            f"'omega_p_max' = {pmax.flat[0]:g} rad/s"
        )
    tau = np.asarray(params.sensor.tau_T, dtype=float)
    if np.any((tau > 0) & (tau < TAU_T_MIN)):
        raise ValueError(
            f"parameter 'sensor.tau_T' = {float(tau[(tau > 0) & (tau < TAU_T_MIN)].flat[0]):g} s "
            f"is invalid: it must be 0 (an ideal sensor) or >= {TAU_T_MIN:g} s"
        )
    for m in ("pump", "fan"):
        mp = getattr(params, m)
        if np.any(np.asarray(mp.P_L_paper) >= np.asarray(mp.P_S)):
            raise ValueError(
                f"parameter '{m}.P_L_paper' must be below '{m}.P_S' "
                f"({float(np.max(mp.P_S)):g} Pa): the valve needs P_S > P_L (assumption A4)"
            )
    return params


# ---------------------------------------------------------------------------------------------
# Bundled sets.

#: The bench set's operating point at 12 kW [rad/s], where its quadratic load torques equal the
#: printed constant ones (``jaxcool.setup.constant_loads`` converts between the two).
QUADRATIC_NOMINAL_SPEED = {"pump": 42.0, "fan": 155.0}


def bench() -> PlantParams:
    """The physically consistent SI set (``docs/parameters.md`` §3).

    Printed Table 2 values are kept where their unit reading is plausible; the rest are repaired
    with the reason given beside each value. At Q_in = 12 kW, Q_o = 0, T_inf = 300 K this gives
    T_e ~ 322 K, T_e - T_r ~ 2.8 K and ~160 W of motor-port hydraulic power.
    """
    c_pc, rho_c = 4180.0, 997.0  # water [J/(kg K)], [kg/m^3] (printed)
    c_c = 220e-3 / 60.0 / 150.0  # 220 L/min at omega_p,max = 150 rad/s [m^3/rad] (GUESS)
    c_pa, rho_a = 1010.0, 1.18  # air (printed)
    c_a = 42.0 / 60.0 / 200.0  # 42 m^3/min at omega_f,max = 200 rad/s [m^3/rad] (GUESS)
    eps = 0.80  # radiator effectiveness; >= 0.65 is needed to reject 12 kW at 22 K (GUESS)
    oil = dict(beta=6.89e8, rho=900.0, C_d=0.63, x_m=3.0e-3, C_im=2.5e-13)
    pump = MotorParams(
        D_m=6.36e-6 / (2 * math.pi),  # 6.36 cm^3/rev gear motor (printed 1.01 cm^3/rad)
        B_m=9.5e-3,  # printed 0.95, read as N*cm*s/rad
        # printed 30 N*cm (nomenclature) at the 12 kW point, as a centrifugal pump's T ~ omega^2
        T_L0=0.0,
        T_L2=0.30 / QUADRATIC_NOMINAL_SPEED["pump"] ** 2,
        G_cv=1.0e-9,  # make-up valve: floor -D_m omega / G_cv = -0.15 MPa at 150 rad/s (§3.5)
        J=9.04e-5,  # printed 0.904 kg*cm^2
        V_t=1.19e-4,  # printed 1.19e5, read as mm^3 (119 cm^3)
        w=3.62e-3,  # printed 3.62, read as mm^2/mm
        P_S=3.45e6,  # 500 psi (printed)
        P_L_paper=6.9e5,  # steady-state load pressure of this set (GUESS for the paper plant)
        valve=ValveParams(dP_cal=3.45e6 - 6.9e5),
        **oil,
    )
    fan = MotorParams(
        D_m=11.65e-6 / (2 * math.pi),  # 11.65 cm^3/rev (printed 1.85 cm^3/rad)
        B_m=1.5e-3,  # revised: printed 5.31 gives > 1 kW of friction; ~36 W at 155 rad/s
        # printed 60 N*cm at the 12 kW point, as a fan's (fan law) T ~ omega^2
        T_L0=0.0,
        T_L2=0.60 / QUADRATIC_NOMINAL_SPEED["fan"] ** 2,
        # RK4-40 keeps it trusted up to beta +20 % (the uncertainty spec's range): -0.84 MPa at
        # 150 rad/s (docs/model.md §3.5)
        G_cv=3.33e-10,
        J=2.0e-2,  # ~0.4 m fan blade (GUESS; printed 1.13e-4 is a rotor's)
        V_t=3.68e-5,  # printed 3.68e4, read as mm^3
        w=3.62e-3,
        P_S=6.89e6,  # 1000 psi (printed)
        P_L_paper=4.5e5,  # steady-state load pressure of this set (GUESS)
        valve=ValveParams(dP_cal=6.89e6 - 4.5e5),
        **oil,
    )
    return PlantParams(
        C_e=3.30e4,  # printed 0.33 kJ/K x 100 (exponent lost; GUESS)
        C_r=2.84e4,  # 6.8 L radiator of water
        M1=c_pc * rho_c * c_c,
        M2=eps * c_pa * rho_a * c_a,
        omega_po=35.0,
        omega_p_max=150.0,
        omega_f_max=200.0,
        pump=pump,
        fan=fan,
    )


def paper_printed() -> PlantParams:
    """Table 2 converted literally, every value in the unit printed beside it.

    It is physically inconsistent (docs/parameters.md §2.2): 2106 L/min of coolant at 35 rad/s,
    2 ms thermal time constants, 4.5 kW of pump load torque. It exists so users can see that.
    """
    cm, cm2, cm3 = 1e-2, 1e-4, 1e-6
    common = dict(beta=689e6, rho=900.0, C_d=0.63, x_m=3e-3, C_im=2.5e-3 * cm**5, T_L2=0.0)
    pump = MotorParams(
        D_m=1.01 * cm3, B_m=0.95 / cm, T_L0=30.0, J=0.904 * cm2, V_t=1.19e5 * cm3,
        w=3.62 * cm2 / cm, P_S=3.45e6, P_L_paper=6.9e5,
        valve=ValveParams(dP_cal=3.45e6 - 6.9e5), **common,
    )  # fmt: skip
    fan = MotorParams(
        D_m=1.85 * cm3, B_m=5.31 / cm, T_L0=60.0, J=1.13 * cm2, V_t=3.68e4 * cm3,
        w=3.62 * cm2 / cm, P_S=6.89e6, P_L_paper=4.5e5,
        valve=ValveParams(dP_cal=6.89e6 - 4.5e5), **common,
    )  # fmt: skip
    return PlantParams(
        C_e=0.33e3, C_r=0.25e3, M1=4.18e3, M2=0.633e3, omega_po=35.0, omega_p_max=150.0,
        omega_f_max=200.0, pump=pump, fan=fan, sensor=SensorParams(tau_T=0.0, sigma_P=0.0),
    )  # fmt: skip


PARAM_SETS = {"bench": bench, "paper-printed": paper_printed}


def get_params(name: str) -> PlantParams:
    """A bundled parameter set by name (``jaxcool list`` shows them)."""
    try:
        return PARAM_SETS[name]()
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown parameter set '{name}'; valid: {', '.join(sorted(PARAM_SETS))}"
        ) from None


def field_paths(params: PlantParams) -> list[str]:
    """All dotted field paths, e.g. ``['C_e', ..., 'pump.D_m', ..., 'fan.valve.R']``."""
    return [p for p, _, _ in _walk(params)]


def with_overrides(params: PlantParams, overrides: dict[str, Any]) -> PlantParams:
    """Return ``params`` with dotted-path overrides applied, e.g. ``{'pump.J': 1e-4}``.

    Unknown paths raise ``ValueError`` listing the valid ones. Nested dicts (from TOML tables)
    are flattened first. The result is validated.
    """
    flat = flatten_dict(overrides)
    valid = set(field_paths(params))
    for path, value in flat.items():
        if path not in valid:
            raise ValueError(_unknown_parameter(path, value, valid))
        params = _set_path(params, path.split("."), value, path)
    return validate_params(params)


def flatten_dict(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{'pump': {'J': 1}}`` -> ``{'pump.J': 1}``."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten_dict(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _unknown_parameter(path: str, value: Any, valid: set[str]) -> str:
    """One line: what is wrong with ``path`` and the nearest valid names (not all ~70)."""
    if not path.strip(". "):
        return f"parameter name is empty (value {value!r}); give NAME=VALUE, e.g. pump.J=1e-4"
    inner = sorted(v for v in valid if v.startswith(path + "."))
    if inner:
        shown = ", ".join(inner[:6]) + (", ..." if len(inner) > 6 else "")
        return (f"parameter '{path}' = {value!r}: '{path}' is a table, not a number; set one "
                f"of its fields ({shown})")  # fmt: skip
    near = difflib.get_close_matches(path, sorted(valid), n=5, cutoff=0.5)
    hint = f"did you mean {', '.join(near)}? " if near else ""
    return (f"unknown parameter '{path}'; {hint}valid names: docs/parameters.md "
            "(e.g. C_e, M1, pump.J, fan.D_m, omega_po)")  # fmt: skip


def _set_path(obj: Any, parts: list[str], value: Any, full: str = "") -> Any:
    if len(parts) == 1:
        return replace(obj, **{parts[0]: _as_number(full or parts[0], value)})
    return replace(obj, **{parts[0]: _set_path(getattr(obj, parts[0]), parts[1:], value, full)})


def _as_number(name: str, value: Any) -> Any:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.ndarray, jnp.ndarray)):
        raise ValueError(f"parameter '{name}' = {value!r}: must be a number")
    return float(value) if isinstance(value, (int, float)) else value


def to_dict(params: PlantParams) -> dict[str, Any]:
    """Nested plain-float dict (for TOML/JSON output)."""

    def conv(obj: Any) -> Any:
        if dataclasses.is_dataclass(obj):
            return {f.name: conv(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
        arr = np.asarray(obj)
        return float(arr) if arr.ndim == 0 else arr.tolist()

    return conv(params)


def cast(tree: Any, dtype: Any) -> Any:
    """Cast every floating leaf of a pytree to ``dtype`` (float32 or float64); others unchanged."""

    def c(x: Any) -> Any:
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(c, tree)
