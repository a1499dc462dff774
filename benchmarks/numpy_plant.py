"""A NumPy port of the ``hydraulic`` plant's vector field (``jaxcool/plants/_hydraulic.py``,
``jaxcool/plants/_base.py``), for the SciPy and NumPy peers.

State vector y, shape (10,) or (10, batch): dT_e, dT_r [K], omega_p, omega_f [rad/s], P_Lp, P_Lf
[Pa], then the flow integrals heat_in, heat_out, hyd_p, hyd_f [J] that jaxcool integrates with the
state. Parameter-only products (C_d w / sqrt(rho), 2 beta / V_t) are formed once, as a NumPy
programmer would; the arithmetic per evaluation is otherwise eqs. (1), (2), (6)-(8) as jaxcool
writes them, regularised orifice root included.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

N_STATE = 10
DP_LAM = 2.0e5  # jaxcool.plants._base.orifice_root's default [Pa]


@dataclasses.dataclass(frozen=True)
class MotorNP:
    k_valve: Any  # C_d w x_m / sqrt(rho): flow per sqrt(Pa) at full opening [m^3/(s sqrt(Pa))]
    P_S: Any
    G_cv: Any
    k_P: Any  # 2 beta / V_t [Pa/m^3]
    C_im: Any
    D_m: Any
    B_m: Any
    T_L0: Any
    T_L2: Any
    inv_J: Any


@dataclasses.dataclass(frozen=True)
class PlantNP:
    C_e: Any
    C_r: Any
    M1: Any
    M2: Any
    T_ref: Any
    pump: MotorNP
    fan: MotorNP


def _motor(m: Any) -> MotorNP:
    a = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
    return MotorNP(k_valve=a(m.C_d) * a(m.w) * a(m.x_m) / np.sqrt(a(m.rho)), P_S=a(m.P_S),
                   G_cv=a(m.G_cv), k_P=2.0 * a(m.beta) / a(m.V_t), C_im=a(m.C_im), D_m=a(m.D_m),
                   B_m=a(m.B_m), T_L0=a(m.T_L0), T_L2=a(m.T_L2), inv_J=1.0 / a(m.J))  # fmt: skip


def from_params(params: Any) -> PlantNP:
    """From a jaxcool ``PlantParams`` (scalar or batched leaves)."""
    a = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
    return PlantNP(C_e=a(params.C_e), C_r=a(params.C_r), M1=a(params.M1), M2=a(params.M2),
                   T_ref=a(params.T_ref), pump=_motor(params.pump), fan=_motor(params.fan))  # fmt: skip


def profile(p: Any, t: Any) -> np.ndarray:
    """A jaxcool scenario ``Profile`` at time(s) ``t``."""
    times, values = np.asarray(p.times, float), np.asarray(p.values, float)
    return np.interp(t, times, values) + float(p.amplitude) * np.sin(
        2.0 * np.pi * np.asarray(t) / float(p.period) + float(p.phase))  # fmt: skip


def _motor_rhs(omega: Any, P_L: Any, X: Any, m: MotorNP) -> tuple[Any, Any, Any]:
    dp = m.P_S - P_L
    root = dp / np.sqrt(np.sqrt(dp * dp + DP_LAM * DP_LAM))
    Q = m.k_valve * X * root + m.G_cv * np.maximum(-P_L, 0.0)
    dP = m.k_P * (Q - m.C_im * P_L - m.D_m * omega)
    domega = (m.D_m * P_L - m.B_m * omega - (m.T_L0 + m.T_L2 * omega * omega)) * m.inv_J
    return domega, dP, P_L * Q


def vector_field(y: np.ndarray, X_p: Any, X_f: Any, p: PlantNP, Q_in: Any, Q_o: Any,
                 T_inf: Any) -> np.ndarray:  # fmt: skip
    """dy/dt for held valve openings (X_p, X_f) and the disturbances at the stage time."""
    dT_e, dT_r, w_p, w_f, P_p, P_f = y[0], y[1], y[2], y[3], y[4], y[5]
    q_cool = p.M1 * w_p * (dT_e - dT_r)
    q_air = p.M2 * w_f * (dT_e + (p.T_ref - T_inf))
    dwp, dPp, hyd_p = _motor_rhs(w_p, P_p, X_p, p.pump)
    dwf, dPf, hyd_f = _motor_rhs(w_f, P_f, X_f, p.fan)
    out = np.empty(np.shape(y), dtype=np.float64)
    out[0] = (Q_in - q_cool) / p.C_e
    out[1] = (-Q_o + q_cool - q_air) / p.C_r
    out[2], out[3], out[4], out[5] = dwp, dwf, dPp, dPf
    out[6], out[7], out[8], out[9] = Q_in, Q_o + q_air, hyd_p, hyd_f
    return out
