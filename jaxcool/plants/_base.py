"""The plant interface, its state pytree, and the two-node thermal model shared by all plants.

A plant is a frozen (static) dataclass; its parameters are a ``PlantParams`` pytree. The
simulator holds the plant input for a whole control sample (zero-order hold) and integrates

    d(state)/dt, flows = plant.vector_field(t, state, u, params, dist, ctx)

where ``flows`` are the power flows the simulator integrates alongside the state (heat in and
out, hydraulic power), so energies are exact quadratures of the same RK4 steps, and ``ctx`` is
the sample's slow context (``Plant.slow_context``: slow, costly terms evaluated once per
sample; None: every term exact at every stage).
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import jax
import jax.numpy as jnp

from .._params import PlantParams
from .._pytree import pytree_dataclass
from .._scenario import InitialState
from .._signals import Command, Disturbance, Measurement
from ._sensors import SensorState, sensor_init, sensor_read, sensor_rhs  # noqa: F401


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
    sensor: SensorState | None = None  # temperature-sensor elements (``_sensors``)


@pytree_dataclass
class Flows:
    """Power flows integrated with the state [W]."""

    heat_in: Any  # Q_in
    heat_out: Any  # heat leaving the coolant: to the air (and Q_o on eq. 2)
    hyd_p: Any  # P_Lp * Q_Lp, pump motor-port hydraulic power (Remark 3)
    hyd_f: Any  # P_Lf * Q_Lf
    mot_p: Any  # max(P_Lp * Q_Lp, 0): motoring power only (braking is not recovered)
    mot_f: Any  # max(P_Lf * Q_Lf, 0)
    sup_p: Any  # P_Sp * Q_p, power drawn from the pump circuit's supply
    sup_f: Any  # P_Sf * Q_f

    @classmethod
    def zeros(cls, like: Any) -> Flows:
        z = jnp.zeros_like(like)
        return cls(**{f: z for f in cls.__dataclass_fields__})


#: The motoring powers max(P_L Q_L, 0): no state function's rate (a max), and their integrand
#: switches sign within the ~0.5 ms pressure transient of a command jump, which a step that
#: does not resolve it cannot integrate per sample. The trust check reports them apart
#: (``Trajectory.trust_motoring``, docs/solvers.md §4); every other flow is in the verdict.
MOTORING_FLOWS = ("mot_p", "mot_f")


#: How the simulator evaluates a plant's slow terms (``SimConfig.air_side``): ``"exact"`` at
#: every integrator stage (the reference), or ``"per-sample"``: the plant's ``slow_context``
#: once per control sample, expanded to first order inside it (docs/solvers.md §6.4).
AIR_SIDE_MODES = ("exact", "per-sample")


#: Radiator models (``HydraulicPlant.radiator``): the paper's eq. (2), or the bounded
#: two-capacity-rate radiator (docs/model.md §1.5).
RADIATORS = ("paper", "ntu")


def _air_capacity(params: PlantParams, omega_f: Any, Q_o: Any) -> Any:
    """Air capacity rate C_a [W/K]: the fan's flow plus ram air."""
    r = params.radiator
    return r.c_air * jnp.maximum(omega_f, 0.0) + jnp.maximum(Q_o, 0.0) / r.dT_o


def _conductance(params: PlantParams, C_a: Any) -> Any:
    """eps_a C_a [W/K] at air capacity rate C_a: the one formula of the air side."""
    r = params.radiator
    pos = C_a > 0.0
    C_safe = jnp.where(pos, C_a, 1.0)  # double where: no 0 ** (n - 1) in the gradient
    UA = r.UA * (C_safe / (r.c_air * params.omega_f_max)) ** r.n_air
    return jnp.where(pos, -C_safe * jnp.expm1(-UA / C_safe), 0.0)


@pytree_dataclass
class AirSideExpansion:
    """The air-side conductance to first order in C_a about a control sample's start
    (``air_side_expansion``; ``SimConfig.air_side = "per-sample"``, docs/solvers.md §6.4)."""

    C_a: Any  # air capacity rate at the sample's start [W/K]
    G_a: Any  # eps_a C_a there [W/K]
    dG_dC: Any  # d(eps_a C_a)/dC_a there [-]


def air_side_expansion(params: PlantParams, omega_f: Any, Q_o: Any) -> AirSideExpansion:
    """G_a and its slope in C_a at (omega_f, Q_o), one power and one expm1 with their
    derivative (``jax.jvp``). Expanded in C_a, not omega_f: C_a is linear in both fast inputs
    (omega_f, and Q_o, which the integrator evaluates at every stage time), so the one slope
    covers both, and only the smooth part G(C_a) is approximated."""
    C_a = _air_capacity(params, omega_f, Q_o)
    G_a, dG = jax.jvp(lambda c: _conductance(params, c), (C_a,), (jnp.ones_like(C_a),))
    return AirSideExpansion(C_a=C_a, G_a=G_a, dG_dC=dG)


def _air_side(params: PlantParams, omega_f: Any, Q_o: Any,
              expansion: AirSideExpansion | None = None) -> tuple[Any, Any]:  # fmt: skip
    """Air capacity rate C_a [W/K] (fan plus ram air) and eps_a C_a [W/K], the conductance from
    the radiator node to the ambient air: exact (``expansion`` None), or G_a0 + G_a1 (C_a -
    C_a0) from a sample's ``AirSideExpansion`` (its error 1/2 G'' dC_a^2)."""
    C_a = _air_capacity(params, omega_f, Q_o)
    if expansion is None:
        return C_a, _conductance(params, C_a)
    return C_a, expansion.G_a + expansion.dG_dC * (C_a - expansion.C_a)


def thermal_rhs(state: PlantState, params: PlantParams, dist: Disturbance,
                radiator: str = "paper", air: AirSideExpansion | None = None):  # fmt: skip
    """The two-node thermal model: returns (dT_e/dt, dT_r/dt, heat leaving the coolant [W]).

    ``radiator="paper"``: eqs. (1)-(2), the air takes M2 omega_f (T_e - T_inf) from the radiator
    node whatever the coolant flow, and Q_o is a fixed loss. ``"ntu"``: the coolant brings
    M1 omega_p (T_e - T_r) and the air takes eps_a C_a (T_r - T_inf) from the node, ram air
    included in C_a, so T_inf <= T_r <= T_e is invariant (docs/model.md §1.5); ``air``: a
    sample's ``AirSideExpansion`` in place of the exact air side (ntu only).
    """
    delta = state.dT_e - state.dT_r  # T_e - T_r, exact in deviation coordinates
    q_coolant = params.M1 * state.omega_p * delta
    if radiator == "paper":
        delta_inf = state.dT_e + (params.T_ref - dist.T_inf)  # T_e - T_inf
        q_out = dist.Q_o + params.M2 * state.omega_f * delta_inf
    else:
        q_coolant = params.M1 * jnp.maximum(state.omega_p, 0.0) * delta
        _, G_a = _air_side(params, state.omega_f, dist.Q_o, air)
        q_out = G_a * (state.dT_r + (params.T_ref - dist.T_inf))  # eps_a C_a (T_r - T_inf)
    dTe = (dist.Q_in - q_coolant) / params.C_e
    dTr = (q_coolant - q_out) / params.C_r
    return dTe, dTr, q_out


def sensor_derivative(state: PlantState, params: PlantParams, dist: Disturbance) -> SensorState:
    """The temperature-sensor elements' rates (``_sensors.sensor_rhs``)."""
    del dist
    return sensor_rhs(state.sensor, state.dT_e, state.dT_r, params)


#: Physical bounds of a sound state (``Plant.within_bounds``): the hottest coolant [K] ...
T_MAX = 1000.0
#: ... speeds up to this many times the rated maximum (omega_p_max, omega_f_max) ...
OMEGA_MAX_FACTOR = 10.0
#: ... and load pressures up to this many times the supply pressure P_S.
PRESSURE_FACTOR = 4.0


class Plant(abc.ABC):
    """Base class; subclasses are frozen dataclasses."""

    name: ClassVar[str]
    #: The integrator ``simulate`` uses when ``SimConfig.solver`` is None (a key of
    #: ``jaxcool.SOLVERS``), and its sub-step [s] when ``SimConfig.substeps`` is None: the
    #: fastest configuration measured to meet the accuracy targets on this plant
    #: (``docs/solvers.md`` §7). ``default_dt`` is also the sub-step of any explicit solver.
    default_solver: ClassVar[str] = "rk4"
    default_dt: ClassVar[float]
    #: Sub-step [s] of a stiff (``PLANT_AWARE``) solver picked without ``substeps``: two steps
    #: per 5 ms sample (``docs/solvers.md`` §5).
    stiff_dt: ClassVar[float] = 2.5e-3
    #: Whether the stiff solvers were measured to meet the accuracy targets on this plant. On
    #: a plant where they were not (and where the trust check cannot see the miss, because
    #: the error accumulates over many samples), every run of a stiff solver is reported
    #: ``Outcome.UNTRUSTED_STEP`` from sample 0 (``docs/solvers.md`` §4).
    stiff_validated: ClassVar[bool] = False

    @property
    def label(self) -> str:
        """The registry name of this plant (``jaxcool.get_plant``); a variant's differs from
        ``name``."""
        return self.name

    @abc.abstractmethod
    def init_state(self, params: PlantParams, init: InitialState, dtype: Any) -> PlantState:
        """State at t = 0 from the scenario's initial temperatures and speeds."""

    def hold(self, command: Command, state: PlantState, params: PlantParams) -> Any:
        """The input held over one control sample (zero-order hold); valve openings by default."""
        del state, params
        return command

    #: How ``simulate`` evaluates the slow terms when ``SimConfig.air_side`` is None (a key
    #: of ``AIR_SIDE_MODES``): exact at every stage, or from a per-sample expansion
    #: (``slow_context``, docs/solvers.md §6.4).
    default_air_side: ClassVar[str] = "exact"

    @abc.abstractmethod
    def vector_field(
        self, t: Any, state: PlantState, u: Any, params: PlantParams, dist: Disturbance,
        ctx: Any = None,
    ) -> tuple[PlantState, Flows]:
        """Time derivative of the state and the power flows; ``ctx``: the sample's
        ``slow_context`` (None: exact)."""

    def slow_context(self, state: PlantState, params: PlantParams, dist: Disturbance) -> Any:
        """Terms of the vector field that move slowly and cost much, evaluated once at a
        control sample's start and handed by the simulator to every stage of the sample's
        sub-steps (``vector_field``'s ``ctx``), for any solver: a pytree, differentiable in
        the state. The default has none (None)."""
        del state, params, dist
        return None

    def within_bounds(self, state: PlantState, params: PlantParams) -> Any:
        """Whether ``state`` is physically possible; a step that leaves these bounds has blown up
        (a step past the integrator's stability limit), and the simulator stops trusting it.

        The bounds are wide (no sound run comes near them) but physical: temperatures between
        0 K and ``T_MAX``, speeds within ``OMEGA_MAX_FACTOR`` times each motor's rated maximum,
        load pressures within ``PRESSURE_FACTOR`` times the supply pressure.
        """
        T_e, T_r = params.T_ref + state.dT_e, params.T_ref + state.dT_r
        ok = (T_e > 0.0) & (T_e < T_MAX) & (T_r > 0.0) & (T_r < T_MAX)
        for omega, omega_max in ((state.omega_p, params.omega_p_max),
                                 (state.omega_f, params.omega_f_max)):  # fmt: skip
            ok &= jnp.abs(omega) <= OMEGA_MAX_FACTOR * omega_max
        for P_L, motor in ((state.P_Lp, params.pump), (state.P_Lf, params.fan)):
            ok &= jnp.abs(P_L) <= PRESSURE_FACTOR * motor.P_S
        return ok

    def stored_energy(self, state: PlantState, params: PlantParams) -> Flows:
        """Energy [J] held in ``state`` per power flow, such that each flow minus the rate of
        change of its stored energy depends only on slow states (``docs/solvers.md`` §2). The
        stiff solvers integrate that remainder and add the exact change of the storage; the
        default stores nothing (every flow integrated as it is)."""
        del params
        return Flows.zeros(state.dT_e)

    def stiffest_rate(self, params: PlantParams) -> Any:
        """The rate [1/s] of the stiffest linear mode the plant enters in normal operation,
        known from the parameters alone: an explicit sub-step dt with ``rate * dt`` past the
        solver's stability limit (``jaxcool._integrate.STABILITY_LIMIT``) is untrusted from
        sample 0 (docs/solvers.md §4). The default knows none (0)."""
        return jnp.zeros_like(params.C_e)

    def state_scale(self, params: PlantParams) -> PlantState:
        """Typical magnitude of each state component (SI), for scaling a Jacobian and the
        trust check's tolerances (``docs/solvers.md`` §4): 10 K on temperatures, the rated
        speeds, the supply pressures; 10 K on the temperature-sensor elements."""
        return PlantState(dT_e=10.0, dT_r=10.0, omega_p=params.omega_p_max,
                          omega_f=params.omega_f_max, P_Lp=params.pump.P_S,
                          P_Lf=params.fan.P_S,
                          sensor=SensorState(T_e=10.0, T_r=10.0))  # fmt: skip

    def trust_tolerance(self, params: PlantParams) -> PlantState:
        """How far the trust check lets one sample's end state differ between the run's step
        and half that step (``docs/solvers.md`` §4): 0.01 K on temperatures, 3 % of the rated
        speeds; inf (not compared) on the fast states, whose end-of-sample error does not
        accumulate (a fast mode that went wrong shows in the speeds and the energy); the
        sensor elements are slow and compared as temperatures."""
        inf = float("inf")
        return PlantState(dT_e=1.0e-2, dT_r=1.0e-2, omega_p=3.0e-2 * params.omega_p_max,
                          omega_f=3.0e-2 * params.omega_f_max, P_Lp=inf, P_Lf=inf,
                          sensor=SensorState(T_e=1.0e-2, T_r=1.0e-2))  # fmt: skip

    def measure(self, state: PlantState, params: PlantParams, dist: Disturbance) -> Measurement:
        """Noise-free sensor values: the temperature sensors' lagged elements plus their biases
        (``_sensors``); the simulator adds noise."""
        T_e, T_r, T_inf = sensor_read(state.sensor, state.dT_e, state.dT_r, dist, params)
        return Measurement(
            T_e=T_e,
            T_r=T_r,
            T_inf=T_inf,
            omega_p=state.omega_p,
            omega_f=state.omega_f,
            P_Lp=state.P_Lp,
            P_Lf=state.P_Lf,
        )
