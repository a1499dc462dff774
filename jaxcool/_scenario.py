"""Scenarios: the disturbances Q_in, Q_o, T_inf and the reference T_ed as pure functions of time.

Each signal is a ``Profile``: a piecewise-linear curve through knots plus an optional sinusoid,

    value(t) = interp(t, times, values) + amplitude * sin(2*pi*t/period + phase),

so both the paper's step/ramp cycles and its sinusoidal set-point are data, not code: a scenario
is a pytree that can be vmapped (e.g. over ambient temperatures) and written in TOML. Steps are
written as two knots a tiny time apart (``step`` helper); put them on control-sample boundaries.
The duration and settling time are static (they fix the number of steps).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from ._params import check_value
from ._pytree import pytree_dataclass, static_field
from .io.files import read_toml


@pytree_dataclass
class Profile:
    """A signal of time: piecewise-linear knots plus a sinusoid. Units are the signal's (SI)."""

    times: Any  # knot times [s], increasing, shape (n,)
    values: Any  # knot values, shape (n,); held constant outside the knots
    amplitude: Any = 0.0  # sinusoid amplitude (same unit as values)
    period: Any = 1.0  # sinusoid period [s]
    phase: Any = 0.0  # sinusoid phase [rad]

    def __call__(self, t: Any) -> Any:
        base = interp_knots(t, self.times, self.values)
        return base + self.amplitude * jnp.sin(2.0 * jnp.pi * t / self.period + self.phase)


def interp_knots(t: Any, times: Any, values: Any) -> Any:
    """Piecewise-linear through (times, values), held at the end values outside them: the
    formula of ``jnp.interp`` (equal to rounding; tested). The segment is found by comparing
    ``t`` with every knot instead of a binary search: a profile has a handful of knots, and the
    search runs at every RK4 stage (``benchmarks/sweep_devices.py`` measures the sweep)."""
    times, values = jnp.asarray(times), jnp.asarray(values)
    t = jnp.asarray(t, jnp.result_type(times, values, t, float))
    n = times.shape[-1]
    if n == 1:
        return jnp.broadcast_to(values[0], t.shape).astype(t.dtype)
    count = jnp.sum(times <= t[..., None], axis=-1)  # knots at or before t
    i = jnp.clip(count, 1, n - 1)
    x0, x1 = times[i - 1], times[i]
    f0, f1 = values[i - 1], values[i]
    dx = x1 - x0
    flat = jnp.abs(dx) <= np.spacing(np.finfo(dx.dtype).eps)  # a zero-length step
    f = jnp.where(flat, f0, f0 + ((t - x0) / jnp.where(flat, 1, dx)) * (f1 - f0))
    f = jnp.where(t < times[0], values[0], f)
    return jnp.where(t > times[-1], values[-1], f)


def constant(value: float) -> Profile:
    return Profile(times=np.array([0.0, 1.0]), values=np.array([value, value], dtype=float))


def steps(levels: list[tuple[float, float]], ramp: float = 1e-3) -> Profile:
    """Piecewise-constant profile from ``[(t_start, level), ...]``; each change ramps over ``ramp`` s.

    The first entry must start at t = 0.
    """
    times, values = [], []
    for i, (t0, v) in enumerate(levels):
        if i == 0:
            times.append(t0)
        else:
            times.append(t0 - ramp)
            values.append(levels[i - 1][1])
            times.append(t0)
        values.append(v)
    return Profile(times=np.array(times, dtype=float), values=np.array(values, dtype=float))


@pytree_dataclass
class InitialState:
    """Initial plant state. Unset actuator states start at their steady values."""

    T_e: Any  # [K]
    T_r: Any  # [K]
    omega_p: Any  # [rad/s]
    omega_f: Any  # [rad/s]


@pytree_dataclass
class Scenario:
    """Disturbances, reference, initial state and timing of one test."""

    Q_in: Profile  # engine heat into the coolant [W]
    Q_o: Profile  # heat removed by ram air at the radiator [W]
    T_inf: Profile  # ambient air temperature [K]
    T_ed: Profile  # desired engine temperature [K]
    init: InitialState
    duration: float = static_field(default=600.0)  # [s]
    settle: float = static_field(default=0.0)  # eta_ess is measured after this time [s]
    name: str = static_field(default="custom")
    omega_po: float | None = static_field(default=None)  # the test's minimum pump speed [rad/s]
    description: str = static_field(default="")

    def disturbances(self, t: Any) -> tuple[Any, Any, Any]:
        return self.Q_in(t), self.Q_o(t), self.T_inf(t)


# ---------------------------------------------------------------------------------------------
# The paper's tests. Every assumption beyond the text is stated (docs/scenarios.md §2-§5).


def paper_fig3() -> Scenario:
    """Section 5.1 / Fig. 3: variable heat 10-24 kW with ram air 0-15 kW, T_ed = 322 K.

    The text fixes Q_in in [10, 24] kW with a rise at t = 300 s and significant drops near
    t = 1000 s and 1700 s, Q_o in [0, 15] kW, T_e(0) = 313.7 K, T_r(0) = 310.9 K, omega_po = 35.
    Assumed (docs/scenarios.md §3.3): Q_in = 10 / 24 / 17 / 10 kW from 0 / 300 / 1000 / 1700 s;
    Q_o = 0 / 15 / 5 / 0 kW on the same phases (Q_o >= 9.3 kW is needed while Q_in = 24 kW, or
    no fan of this bench can hold 322 K); T_inf = 300 K; duration 2500 s; omega_p(0) = omega_po,
    omega_f(0) = 0; eta_ess measured after 200 s.
    """
    return Scenario(
        Q_in=steps([(0.0, 10e3), (300.0, 24e3), (1000.0, 17e3), (1700.0, 10e3)]),
        Q_o=steps([(0.0, 0.0), (300.0, 15e3), (1000.0, 5e3), (1700.0, 0.0)]),
        T_inf=constant(300.0),
        T_ed=constant(322.0),
        init=InitialState(T_e=313.7, T_r=310.9, omega_p=35.0, omega_f=0.0),
        duration=2500.0,
        settle=200.0,
        name="paper-fig3",
        omega_po=35.0,
        description="Sec. 5.1/Fig. 3: heat 10-24 kW, ram air 0-15 kW, T_ed = 322 K",
    )


def paper_test1() -> Scenario:
    """Section 5.2 / Fig. 4 (experiment one): Q_in 8 -> 12 kW, ram air of a vehicle at 35 km/h.

    The text: omega_po = 40 rad/s, T_ed = 322 + 2 sin(pi t/150) K, Q_in from 8 to 12 kW, Q_o
    emulating 35 km/h until t = 3000 s, fan effort +10 % for 1500 < t < 3000 s. Assumed (GUESS):
    Q_in = 8 kW before 1500 s and 12 kW after; Q_o = 4 kW until 3000 s, then 0; duration 3500 s;
    initial temperatures as Fig. 3's; eta_ess measured after 300 s.
    """
    return Scenario(
        Q_in=steps([(0.0, 8e3), (1500.0, 12e3)]),
        Q_o=steps([(0.0, 4e3), (3000.0, 0.0)]),
        T_inf=constant(300.0),
        T_ed=Profile(np.array([0.0, 1.0]), np.array([322.0, 322.0]), 2.0, 300.0, 0.0),
        init=InitialState(T_e=313.7, T_r=310.9, omega_p=40.0, omega_f=0.0),
        duration=3500.0,
        settle=300.0,
        name="paper-test1",
        omega_po=40.0,
        description="Sec. 5.2/Fig. 4: heat 8->12 kW, ram air 4 kW, sinusoidal set-point",
    )


def paper_test2() -> Scenario:
    """Section 5.2 / Fig. 5 / Table 3 (experiment two): Q_in = 12 kW, Q_o = 0 (parked).

    The text: T_ed = 322 + 2 sin(pi t/150) K, omega_po = 40 rad/s. Assumed (GUESS): the test
    starts from a warm engine at the set-point (T_e(0) = 322 K, T_r(0) = 319.2 K, i.e. the
    steady drop at 12 kW), duration 600 s (two set-point periods after the transient), eta_ess
    and P_sys measured after 150 s (half a period).
    """
    return Scenario(
        Q_in=constant(12e3),
        Q_o=constant(0.0),
        T_inf=constant(300.0),
        T_ed=Profile(np.array([0.0, 1.0]), np.array([322.0, 322.0]), 2.0, 300.0, 0.0),
        init=InitialState(T_e=322.0, T_r=319.2, omega_p=40.0, omega_f=150.0),
        duration=600.0,
        settle=150.0,
        name="paper-test2",
        omega_po=40.0,
        description="Sec. 5.2/Fig. 5/Table 3: 12 kW, parked, T_ed = 322 + 2 sin(pi t/150) K",
    )


def cold_start() -> Scenario:
    """Cold start from ambient: engine and radiator at 290 K, T_ed = 322 K.

    T_inf = 290 K, the coolant starts at ambient, Q_in = 15 kW (fast idle + warm-up enrichment) for 300 s then 10 kW.
    The interesting part is the warm-up (T_e - T_r and T_e - T_inf are small, so the controller's
    singularity guards act) and the first overshoot. Duration 1500 s; eta_ess after 900 s.
    """
    return Scenario(
        Q_in=steps([(0.0, 15e3), (300.0, 10e3)]),
        Q_o=constant(0.0),
        T_inf=constant(290.0),
        T_ed=constant(322.0),
        init=InitialState(T_e=290.0, T_r=290.0, omega_p=35.0, omega_f=0.0),
        duration=1500.0,
        settle=900.0,
        name="cold-start",
        omega_po=35.0,
        description="cold start from 290 K ambient, 15 kW then 10 kW, T_ed = 322 K",
    )


def drive_cycle() -> Scenario:
    """A drive cycle: city, highway, hill climb and idle, with matching ram air.

    Phases (Q_in / Q_o): city 0-400 s 9 / 2 kW; highway 400-900 s 14 / 8 kW; hill climb
    900-1300 s 22 / 6 kW (slow, loaded: little ram air); idle 1300-1800 s 6 / 0 kW. T_inf = 305 K
    (a warm day), T_ed = 322 K, starting warm at the set-point. eta_ess after 200 s.
    """
    return Scenario(
        Q_in=steps([(0.0, 9e3), (400.0, 14e3), (900.0, 22e3), (1300.0, 6e3)], ramp=20.0),
        Q_o=steps([(0.0, 2e3), (400.0, 8e3), (900.0, 6e3), (1300.0, 0.0)], ramp=20.0),
        T_inf=constant(305.0),
        T_ed=constant(322.0),
        init=InitialState(T_e=322.0, T_r=320.0, omega_p=35.0, omega_f=100.0),
        duration=1800.0,
        settle=200.0,
        name="drive-cycle",
        omega_po=35.0,
        description="city / highway / hill climb / idle at 305 K ambient, T_ed = 322 K",
    )


SCENARIOS = {
    "paper-fig3": paper_fig3,
    "paper-test1": paper_test1,
    "paper-test2": paper_test2,
    "cold-start": cold_start,
    "drive-cycle": drive_cycle,
}


def get_scenario(name: str | Path) -> Scenario:
    """A bundled scenario by name (``jaxcool list`` shows them), or a scenario TOML file
    (``docs/scenarios.md``)."""
    if str(name).endswith(".toml"):
        return scenario_from_dict(read_toml(name))
    try:
        return SCENARIOS[name]()
    except KeyError:
        raise ValueError(
            f"unknown scenario '{name}'; valid: {', '.join(sorted(SCENARIOS))} "
            "(or a path to a scenario TOML file)"
        ) from None


# ---------------------------------------------------------------------------------------------
# TOML scenarios.

SIGNAL_UNITS = {"Q_in": ("W", (0.0, 1e6)), "Q_o": ("W", (0.0, 1e6)),
                 "T_inf": ("K", (200.0, 400.0)), "T_ed": ("K", (250.0, 420.0))}  # fmt: skip


def _profile_from_dict(name: str, spec: Any) -> Profile:
    """``spec`` is a number, or a table with ``times``/``values`` and/or a sinusoid."""
    unit, (lo, hi) = SIGNAL_UNITS[name]
    where = f"scenario.{name}"
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        check_value(where, spec, (lo, hi, False, False), unit)
        return constant(float(spec))
    if not isinstance(spec, dict):
        raise ValueError(f"'{where}' must be a number or a table, got {spec!r}")
    allowed = {"times", "values", "value", "amplitude", "period", "phase"}
    unknown = set(spec) - allowed
    if unknown:
        raise ValueError(f"unknown key(s) {sorted(unknown)} in '{where}'; valid: {sorted(allowed)}")
    if "value" in spec:
        base = _profile_from_dict(name, spec["value"])
    elif "times" in spec or "values" in spec:
        if "times" not in spec or "values" not in spec:
            raise ValueError(f"'{where}' needs both 'times' [s] and 'values' [{unit}]")
        times = np.asarray(spec["times"], dtype=float)
        values = np.asarray(spec["values"], dtype=float)
        if times.ndim != 1 or times.shape != values.shape or times.size < 1:
            raise ValueError(f"'{where}.times' and '.values' must be equal-length lists")
        check_value(f"{where}.times", times, (0.0, math.inf, False, True), "s")
        if np.any(np.diff(times) <= 0):
            raise ValueError(f"'{where}.times' must be strictly increasing")
        check_value(f"{where}.values", values, (lo, hi, False, False), unit)
        if times.size == 1:
            times, values = np.array([times[0], times[0] + 1.0]), np.repeat(values, 2)
        base = Profile(times, values)
    else:
        raise ValueError(f"'{where}' needs 'value' or 'times'/'values'")
    amp = float(spec.get("amplitude", 0.0))
    period = float(spec.get("period", 1.0))
    check_value(f"{where}.amplitude", amp, (-math.inf, math.inf, True, True), unit)
    check_value(f"{where}.period", period, (0.0, math.inf, True, True), "s")
    return dataclasses.replace(base, amplitude=amp, period=period,
                               phase=float(spec.get("phase", 0.0)))  # fmt: skip


def scenario_from_dict(d: dict[str, Any]) -> Scenario:
    """Build a scenario from a TOML-like dict (see ``docs/scenarios.md`` for the format)."""
    required = ["duration", "Q_in", "T_ed", "initial"]
    for key in required:
        if key not in d:
            raise ValueError(f"scenario is missing the required field '{key}'")
    allowed = set(required) | {"name", "description", "settle", "Q_o", "T_inf", "omega_po"}
    unknown = set(d) - allowed
    if unknown:
        raise ValueError(f"unknown scenario field(s) {sorted(unknown)}; valid: {sorted(allowed)}")
    duration = float(d["duration"])
    check_value("scenario.duration", duration, (0.0, 1e6, True, False), "s")
    settle = float(d.get("settle", 0.0))
    check_value("scenario.settle", settle, (0.0, duration, False, True), "s")
    ini = d["initial"]
    if not isinstance(ini, dict):
        raise ValueError("'scenario.initial' must be a table with T_e, T_r [K]")
    for key in ("T_e", "T_r"):
        if key not in ini:
            raise ValueError(f"scenario is missing the required field 'initial.{key}' [K]")
        check_value(f"scenario.initial.{key}", ini[key], (200.0, 420.0, False, False), "K")
    omega_po = d.get("omega_po")
    if omega_po is not None:
        check_value("scenario.omega_po", omega_po, (0.0, math.inf, True, True), "rad/s")
        omega_po = float(omega_po)
    init = InitialState(
        T_e=float(ini["T_e"]), T_r=float(ini["T_r"]),
        omega_p=float(ini.get("omega_p", omega_po or 35.0)),
        omega_f=float(ini.get("omega_f", 0.0)),
    )  # fmt: skip
    check_value("scenario.initial.omega_p", init.omega_p, (0.0, 1e3, False, False), "rad/s")
    check_value("scenario.initial.omega_f", init.omega_f, (0.0, 1e3, False, False), "rad/s")
    return Scenario(
        Q_in=_profile_from_dict("Q_in", d["Q_in"]),
        Q_o=_profile_from_dict("Q_o", d.get("Q_o", 0.0)),
        T_inf=_profile_from_dict("T_inf", d.get("T_inf", 300.0)),
        T_ed=_profile_from_dict("T_ed", d["T_ed"]),
        init=init, duration=duration, settle=settle, name=str(d.get("name", "custom")),
        omega_po=omega_po, description=str(d.get("description", "")),
    )  # fmt: skip


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """The inverse of ``scenario_from_dict`` (used to write the resolved config)."""

    def prof(p: Profile) -> dict[str, Any]:
        return {"times": np.asarray(p.times).tolist(), "values": np.asarray(p.values).tolist(),
                "amplitude": float(p.amplitude), "period": float(p.period),
                "phase": float(p.phase)}  # fmt: skip

    out = {
        "name": s.name, "description": s.description, "duration": s.duration,
        "settle": s.settle, "Q_in": prof(s.Q_in), "Q_o": prof(s.Q_o), "T_inf": prof(s.T_inf),
        "T_ed": prof(s.T_ed),
        "initial": {k: float(getattr(s.init, k)) for k in ("T_e", "T_r", "omega_p", "omega_f")},
    }  # fmt: skip
    if s.omega_po is not None:
        out["omega_po"] = s.omega_po
    return out
