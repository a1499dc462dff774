"""The paper's backstepping robust controller, exactly as published ("backstepping-paper").

Salah, Frick, Wagner, Dawson (2009): Table 1 with the gains B1..B49 of Appendix A and the
commutation (18)-(19). B9-B11 are missing from the printed text and B12 is garbled; they are
reconstructed from the Lyapunov design (docs/backstepping-paper.md §6.3): B9-B11 = B18-B20, B12 = B21
with K_e^2. ``tests/test_backstepping_paper.py`` re-derives V-dot by automatic differentiation
and checks that every B cancels what it must; ``docs/backstepping-paper.md`` lists the evidence.

Evaluation order at one sample (docs/backstepping-paper.md §5); nothing is differentiated in time:

1. u_e = K_e eta_e; T_vr = T_vro + max(u_e, 0)/M, omega_pd = omega_po + max(-u_e, 0)/(M1 Delta).
2. eta_r = T_r - T_vr; u_r from Table 1 (it depends on sgn(u_e) only).
3. F = M1 Delta omega_bar_pd - u_r, omega_fd = max(F, 0)/(M2 Delta_inf); eta_p, eta_f.
4. The case I-IV from the signs of u_e and F; u_p, u_f from Table 1.
5. X_p = max(u_p, 0)/M_p, X_f = max(u_f, 0)/M_f, clipped at 1.

Guards (docs/backstepping-paper.md §7): Delta = T_e - T_r >= delta1, Delta_inf = T_e - T_inf >= delta2,
P_S - P_L >= dP_min under the root of M_p, M_f; every denominator is bounded away from zero, so
all four cases can be evaluated and selected with ``jnp.where`` without NaN in values or
gradients. Units: SI (K, W, W/K, rad/s, Pa, N).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, NamedTuple

import jax.numpy as jnp

from .._actuator import clip_fan_target, clip_opening, clip_pump_target
from .._pytree import pytree_dataclass
from .._signals import Command, ControllerInfo, Measurement, Reference
from ._base import Controller


@pytree_dataclass
class BacksteppingGains:
    """The four gains of Table 1, read as SI (Table 2 prints 1500, 1500, 2000, 2500 with no unit).

    ``K_e``, ``K_r`` [W/K]: u_e = K_e eta_e is a heat flow for a temperature error.
    ``K_p``, ``K_f`` [N*s/rad]: u_p = M_p X_p is a force per unit stroke [N] and enters as
    -K_p eta_p with eta_p in rad/s.
    """

    K_e: Any = 1500.0
    K_r: Any = 1500.0
    K_p: Any = 2000.0
    K_f: Any = 2500.0


class LawSignals(NamedTuple):
    """The measured signals the B terms depend on [K].

    ``D`` and ``D_inf`` are the guarded T_e - T_r and T_e - T_inf; every other temperature
    difference in Appendix A (T_r - T_ed, T_r - T_inf, T_e - T_vro) is a numerator and is used
    unguarded.
    """

    T_e: Any
    T_r: Any
    T_inf: Any
    T_ed: Any
    D: Any
    D_inf: Any


B_NAMES: tuple[str, ...] = tuple(f"B{i}" for i in range(1, 50))

# Which Table-1 case uses which B (each B belongs to exactly one case).
B_CASE: dict[str, int] = {
    **{f"B{i}": 1 for i in (1, 2, 9, 10, 11, 27, 28)},
    **{f"B{i}": 2 for i in (3, 4, *range(12, 18), 29, 30, 31)},
    **{f"B{i}": 3 for i in (5, 6, 18, 19, 20, *range(32, 41))},
    **{f"B{i}": 4 for i in (7, 8, *range(21, 27), *range(41, 50))},
}


def b_terms(sig: LawSignals, params: Any, gains: BacksteppingGains, T_vro: Any) -> dict[str, Any]:
    """B1..B49 of Appendix A at one sample, as a dict ``{"B1": ..., "B49": ...}``.

    The printed forms are used where they are legible (all but B9-B12, verified by the tests);
    B9-B11 and B12 are the reconstructed ones. Units follow the monomial each multiplies: the
    u_r terms are in W/K, the u_p, u_f terms in N per (K or rad/s) per error factor.
    """
    Ke, Kr, Kp, Kf = gains.K_e, gains.K_r, gains.K_p, gains.K_f
    Ce, Cr, M1, M2 = params.C_e, params.C_r, params.M1, params.M2
    M = M1 * params.omega_po
    Pj = params.pump.J / params.pump.x_m  # J_p / x_mp [kg*m]
    Fj = params.fan.J / params.fan.x_m  # J_f / x_mf [kg*m]
    D, Di = sig.D, sig.D_inf
    a = sig.T_r - sig.T_ed  # (T_r - T_ed)
    b = sig.T_e - T_vro  # (T_e - T_vro)
    c = sig.T_r - sig.T_inf  # (T_r - T_inf)
    M1D = M1 * D
    Phi1 = Fj / (M2 * Di)
    Phi2 = Fj / (M2 * Di**2)

    B: dict[str, Any] = {}
    # u_r (all cases): depends on sgn(u_e) only, so B5..B8 repeat B1..B4.
    for off in (0, 4):
        B[f"B{1 + off}"] = M - Ke**2 * Cr / (M * Ce)
        B[f"B{2 + off}"] = -Ke * Cr / Ce - Kr
        B[f"B{3 + off}"] = M
        B[f"B{4 + off}"] = -Kr
    # u_p, cases I and III (u_e > 0): B9-B11 are missing in print; they equal B18-B20.
    for first in (9, 18):
        B[f"B{first}"] = M1D
        B[f"B{first + 1}"] = M1D * (1.0 - Ke * Cr / (M * Ce))
        B[f"B{first + 2}"] = -Kp
    # u_p, cases II and IV (u_e <= 0): B12 is garbled in print; it equals B21 (with K_e^2).
    for first in (12, 21):
        B[f"B{first}"] = M1D + Pj * Ke * M / (M1 * Cr * D) + Pj * Ke**2 * a / (M1 * Ce * D**2)
        B[f"B{first + 1}"] = M1D + Pj * Ke * M * a / (M1 * Ce * D**2)
        B[f"B{first + 2}"] = Pj * Ke * a / (Ce * D) - Kp
        B[f"B{first + 3}"] = -Pj * Ke * Kr / (M1 * Cr * D**2)
        B[f"B{first + 4}"] = -Pj * Ke / (Cr * D)
        B[f"B{first + 5}"] = Pj * Ke * M / (M1 * Cr * D**2)
    # u_f, fan off (cases I and II).
    B["B27"] = -M2 * Di
    B["B28"] = -Kf
    B["B29"] = -M2 * Di
    B["B30"] = -Kf
    B["B31"] = Pj * Ke * M2 * Di / (M1 * Cr * D**2)
    # u_f, case III.
    B["B32"] = (
        Phi1 * (-2.0 * Ke * M / Ce + Ke**3 * Cr / (M * Ce**2) - Kr * M / Cr)
        + Phi2 * b * (M**2 / Ce - Ke**2 * Cr / Ce**2)
    )
    B["B33"] = (
        Phi1 * (Ke**2 * Cr / Ce**2 + Ke * Kr / Ce + Kr**2 / Cr - M**2 / Ce)
        - Phi2 * b * (Ke * M * Cr / Ce**2 + Kr * M / Ce)
        - M2 * Di
    )
    B["B34"] = Phi1 * M1D * (Ke / Ce + Kr / Cr - M / Ce - Ke * Kr / (M * Ce))
    B["B35"] = -Fj * Ke / Ce - Fj * Kr / Cr - Kf
    B["B36"] = Phi2 * (-(M**2) / Ce + 2.0 * Ke**2 * Cr / Ce**2 + Ke * Kr / Ce)
    B["B37"] = Phi2 * M1D * (-M / Ce + Ke**2 * Cr / (M * Ce**2))
    B["B38"] = Phi2 * M1D * (Ke * Cr / Ce**2 + Kr / Ce)
    B["B39"] = Phi2 * (-Ke * M / Ce + Ke**3 * Cr / (M * Ce**2))
    B["B40"] = Phi2 * M * (Cr * Ke / Ce**2 + Kr / Ce)
    # u_f, case IV.
    B["B41"] = Phi2 * M * b * (M / Ce - Ke * c / (Ce * D)) + Phi1 * (
        Ke**2 * a / (Ce * D) - Ke * M / Ce - Kr * M / Cr
    )
    B["B42"] = (
        -M2 * Di
        - Phi2 * Kr * M * b / Ce
        + Phi1 * (Ke * M * a / (Ce * D) - M**2 / Ce + Kr**2 / Cr)
    )
    B["B43"] = Phi1 * M1 * (Ke * a / Ce - M * D / Ce + Kr * D / Cr)
    B["B44"] = -Fj * Kr / Cr - Kf
    B["B45"] = Phi2 * (Ke * Kr / Ce + Ke * M * c / (Ce * D) - M**2 / Ce)
    B["B46"] = Pj * Ke * M2 * Di / (M1 * Cr * D**2) + Phi2 * M1 * (Ke * c / Ce - M * D / Ce)
    B["B47"] = Phi2 * Kr * M1D / Ce
    B["B48"] = Phi2 * (Ke**2 * c / (Ce * D) - Ke * M / Ce)
    B["B49"] = Phi2 * Kr * M / Ce
    return {k: B[k] for k in B_NAMES}


def case_laws(
    B: dict[str, Any], eta_e: Any, eta_r: Any, eta_p: Any, eta_f: Any
) -> dict[int, tuple[Any, Any, Any]]:
    """Table 1: ``{case: (u_r, u_p, u_f)}`` for the four cases, as polynomials in the errors.

    u_r [W], u_p and u_f [N]. Each case reads only its own B's (``B_CASE``).
    """
    e, r, p, f = eta_e, eta_r, eta_p, eta_f
    g = B.__getitem__

    def fan_on(k: int) -> Any:  # B_k .. B_{k+8}: the nine monomials of u_f in cases III, IV
        return (
            g(f"B{k}") * e + g(f"B{k + 1}") * r + g(f"B{k + 2}") * p + g(f"B{k + 3}") * f
            + g(f"B{k + 4}") * e * r + g(f"B{k + 5}") * e * p + g(f"B{k + 6}") * r * p
            + g(f"B{k + 7}") * e**2 + g(f"B{k + 8}") * r**2
        )  # fmt: skip

    def pump_cold(k: int) -> Any:  # B_k .. B_{k+5}: u_p in cases II, IV
        return (
            g(f"B{k}") * e + g(f"B{k + 1}") * r + g(f"B{k + 2}") * p
            + g(f"B{k + 3}") * e * r + g(f"B{k + 4}") * e * p + g(f"B{k + 5}") * e**2
        )  # fmt: skip

    return {
        1: (
            g("B1") * e + g("B2") * r,
            g("B9") * e + g("B10") * r + g("B11") * p,
            g("B27") * r + g("B28") * f,
        ),
        2: (
            g("B3") * e + g("B4") * r,
            pump_cold(12),
            g("B29") * r + g("B30") * f + g("B31") * e * p,
        ),
        3: (g("B5") * e + g("B6") * r, g("B18") * e + g("B19") * r + g("B20") * p, fan_on(32)),
        4: (g("B7") * e + g("B8") * r, pump_cold(21), fan_on(41)),
    }


def select_case(u_e: Any, F: Any) -> Any:
    """Table 1's case 1..4 (int32): u_e <= 0 gives II/IV, F <= 0 (fan off) gives I/II."""
    return jnp.where(u_e > 0, jnp.where(F > 0, 3, 1), jnp.where(F > 0, 4, 2)).astype(jnp.int32)


def valve_gain(motor: Any, P_L: Any, dP_min: Any) -> tuple[Any, Any]:
    """M of eq. (14), (B_m/D_m) C_d w sqrt((P_S - P_L)/rho) [N], and whether the guard acted.

    The pressure drop is floored at ``dP_min`` so M (a denominator of X) and its gradient stay
    finite when P_L reaches or exceeds P_S (assumption A4 violated).
    """
    dP = motor.P_S - P_L
    root = jnp.sqrt(jnp.maximum(dP, dP_min) / motor.rho)
    return motor.B_m / motor.D_m * motor.C_d * motor.w * root, dP < dP_min


@pytree_dataclass
class PaperLawOutput:
    """One evaluation of the published law (SI; arrays of one shape).

    Auxiliary laws ``u_e``, ``u_r`` [W], ``u_p``, ``u_f`` [N], ``F`` [W]; targets ``omega_pd``,
    ``omega_fd`` [rad/s] (clipped) and ``T_vr`` [K]; openings ``X_p``, ``X_f`` in [0, 1] and
    ``X_p_raw``, ``X_f_raw`` before the upper clip; valve gains ``M_p``, ``M_f`` [N]; errors
    ``eta_e``, ``eta_r`` [K], ``eta_p``, ``eta_f`` [rad/s]; ``case`` (int32, 1..4). ``guards``
    maps each guard (``guard_delta``, ``guard_delta_inf``, ``guard_Mp``, ``guard_Mf``) to whether
    it acted; ``limits`` each way the law was not realized (``limit_Xp``, ``limit_Xf``: X
    clipped at 1; ``limit_up``, ``limit_uf``: u < 0; ``limit_fan_off``: F <= 0;
    ``limit_omega_pd``, ``limit_omega_fd``: a speed target clipped).
    """

    u_e: Any
    u_r: Any
    u_p: Any
    u_f: Any
    F: Any
    omega_pd: Any
    omega_fd: Any
    omega_pd_raw: Any  # the targets of (18) before their clips [rad/s]
    omega_fd_raw: Any
    T_vr: Any
    X_p: Any
    X_f: Any
    X_p_raw: Any
    X_f_raw: Any
    M_p: Any
    M_f: Any
    case: Any
    eta_e: Any
    eta_r: Any
    eta_p: Any
    eta_f: Any
    guards: dict
    limits: dict

    @property
    def n_guard(self) -> Any:
        """How many guards acted (int32)."""
        return sum(jnp.asarray(v, jnp.int32) for v in self.guards.values())

    @property
    def n_limit(self) -> Any:
        """How many limits acted (int32)."""
        return sum(jnp.asarray(v, jnp.int32) for v in self.limits.values())

    @property
    def realized(self) -> Any:
        """No limit acted: the plant receives the law as designed."""
        return self.n_limit == 0


def backstepping_paper_law(
    meas: Measurement,
    ref: Reference,
    params: Any,
    gains: BacksteppingGains,
    settings: BacksteppingPaper,
) -> PaperLawOutput:
    """One evaluation of the published law for one measurement (pure; jit/vmap/grad-safe).

    **Arguments:** ``meas`` (SI), ``ref`` (T_ed [K]), ``params`` (``PlantParams``), ``gains``,
    ``settings`` (a ``BacksteppingPaper``: T_vro and the guard thresholds).

    **Returns** a ``PaperLawOutput``.

    Example::

        out = backstepping_paper_law(meas, Reference(T_ed=322.0), bench(), BacksteppingGains(),
                                     BacksteppingPaper())
    """
    M = params.M1 * params.omega_po
    D_raw = meas.T_e - meas.T_r
    Di_raw = meas.T_e - meas.T_inf
    sig = LawSignals(
        meas.T_e, meas.T_r, meas.T_inf, ref.T_ed,
        jnp.maximum(D_raw, settings.delta1), jnp.maximum(Di_raw, settings.delta2),
    )  # fmt: skip
    B = b_terms(sig, params, gains, settings.T_vro)

    # 1. u_e and its commutation (18); the split M T_bar_vr - M1 Delta omega_bar_pd = u_e is exact.
    eta_e = ref.T_ed - meas.T_e
    u_e = gains.K_e * eta_e
    hot = u_e > 0
    heat_pump = jnp.maximum(-u_e, 0.0)  # = M1 Delta omega_bar_pd [W]
    omega_pd_raw = params.omega_po + heat_pump / (params.M1 * sig.D)
    omega_pd, clip_pd = clip_pump_target(omega_pd_raw, params)
    T_vr = settings.T_vro + jnp.maximum(u_e, 0.0) / M
    eta_r = meas.T_r - T_vr

    # 2.-3. u_r depends on sgn(u_e) only. F is formed with the fan-on law (B5..B8), which is the
    # one (18) realizes through omega_fd; B1..B4 equal B5..B8, so the case is well defined.
    u_r_fan = jnp.where(hot, B["B5"] * eta_e + B["B6"] * eta_r, B["B7"] * eta_e + B["B8"] * eta_r)
    F = heat_pump - u_r_fan
    omega_fd_raw = jnp.maximum(F, 0.0) / (params.M2 * sig.D_inf)
    omega_fd, clip_fd = clip_fan_target(omega_fd_raw, params)
    # The errors are taken against the clipped targets: those are what the motors can follow.
    eta_p = omega_pd - meas.omega_p
    eta_f = omega_fd - meas.omega_f

    # 4. Case and Table 1. All four cases are finite (guarded denominators), so where is safe.
    case = select_case(u_e, F)
    laws = case_laws(B, eta_e, eta_r, eta_p, eta_f)

    def pick(i: int) -> Any:
        out = laws[4][i]
        for k in (3, 2, 1):
            out = jnp.where(case == k, laws[k][i], out)
        return out

    u_r, u_p, u_f = pick(0), pick(1), pick(2)

    # 5. Commutation (19) with the guarded M and the X <= 1 clip the paper does not impose.
    M_p, guard_Mp = valve_gain(params.pump, meas.P_Lp, settings.dP_min)
    M_f, guard_Mf = valve_gain(params.fan, meas.P_Lf, settings.dP_min)
    X_p_raw = jnp.maximum(u_p, 0.0) / M_p
    X_f_raw = jnp.maximum(u_f, 0.0) / M_f
    X_p, _ = clip_opening(X_p_raw)
    X_f, _ = clip_opening(X_f_raw)

    guards = {
        "guard_delta": D_raw < settings.delta1,
        "guard_delta_inf": Di_raw < settings.delta2,
        "guard_Mp": guard_Mp,
        "guard_Mf": guard_Mf,
    }
    limits = {
        "limit_Xp": X_p_raw > 1.0,
        "limit_Xf": X_f_raw > 1.0,
        "limit_up": u_p < 0.0,
        "limit_uf": u_f < 0.0,
        "limit_fan_off": F <= 0.0,  # omega_fd = 0 realizes u_r + F, not u_r (docs/backstepping-paper.md §3.2)
        "limit_omega_pd": clip_pd,
        "limit_omega_fd": clip_fd,
    }
    a = jnp.asarray
    return PaperLawOutput(
        u_e=a(u_e), u_r=a(u_r), u_p=a(u_p), u_f=a(u_f), F=a(F), omega_pd=a(omega_pd),
        omega_fd=a(omega_fd), omega_pd_raw=a(omega_pd_raw), omega_fd_raw=a(omega_fd_raw),
        T_vr=a(T_vr), X_p=a(X_p), X_f=a(X_f), X_p_raw=a(X_p_raw),
        X_f_raw=a(X_f_raw), M_p=a(M_p), M_f=a(M_f), case=a(case), eta_e=a(eta_e),
        eta_r=a(eta_r), eta_p=a(eta_p), eta_f=a(eta_f),
        guards={k: a(v) for k, v in guards.items()}, limits={k: a(v) for k, v in limits.items()},
    )  # fmt: skip


#: The law's signals a ``BacksteppingPaper`` run saves with its trajectory.
INFO_KEYS: tuple[str, ...] = ("u_e", "u_r", "u_p", "u_f", "F", "omega_pd", "omega_fd", "T_vr")


@dataclasses.dataclass(frozen=True)
class BacksteppingPaper(Controller):
    """Table 1 of the paper with the guards of docs/backstepping-paper.md §7 (stateless).

    Settings (static): ``T_vro`` [K], the radiator set-point offset of Table 2; ``delta1`` [K],
    the floor of T_e - T_r (~8 sigma of its sensor noise); ``delta2`` [K], the floor of
    T_e - T_inf; ``dP_min`` [Pa], the floor of P_S - P_L under the valve root.
    """

    name: ClassVar[str] = "backstepping-paper"
    #: Table 1: the four gains weight the Lyapunov function; each must be > 0 (Theorem 1).
    positive_gains: ClassVar[tuple[str, ...]] = ("K_e", "K_r", "K_p", "K_f")

    T_vro: float = 317.0
    delta1: float = 0.5
    delta2: float = 2.0
    dP_min: float = 1.0e5

    def default_gains(self) -> BacksteppingGains:
        """Table 2's gains read as SI: K_e = K_r = 1500 W/K; K_p, K_f = 2000, 2500 N*s/rad."""
        return BacksteppingGains()

    def __call__(
        self, t: Any, meas: Measurement, ref: Reference, state: Any, params: Any, gains: Any,
        dt: float,
    ) -> tuple[Command, Any, ControllerInfo]:
        out = backstepping_paper_law(meas, ref, params, gains, self)
        dtype = out.X_p.dtype
        signals = {k: getattr(out, k) for k in INFO_KEYS}
        signals["case"] = out.case.astype(dtype)
        info = ControllerInfo(guard=out.n_guard.astype(dtype), limit=out.n_limit.astype(dtype),
                              signals=signals)  # fmt: skip
        return Command(X_p=out.X_p, X_f=out.X_f), state, info
