"""How ``jaxcool reproduce`` writes its figures and verdicts beside the paper's numbers, and
Table 3's rows and readings (the study itself: ``reproduce.study_table3``)."""

from __future__ import annotations

from typing import Any

import numpy as np

#: Table 3 as printed: |eta_ess| [K], P_sys [W] per controller.
TABLE3_PAPER = {"backstepping": (0.7, 165.2), "pid": (1.2, 160.5), "pwm": (2.2, 127.9)}
#: Why the tuned power ordering is what it is (the table's columns carry the figures).
TABLE3_READING = [
    "**Why the power ordering differs from the paper's.** With T_e held at T_ed, the 12 kW "
    "leave through the radiator whatever the controller, so the mean air flow the fan must "
    "move is set by the heat balance. A controller lowers P_sys only by (a) a slower pump "
    "(the pump column: the backstepping law chooses its pump speed, the PID and PWM hold "
    "62.8 rad/s), (b) running the engine hot (a warmer radiator needs less air: the mean "
    "offset column), or (c) a steadier fan: the fan's load torque grows with the square of its "
    "speed, so its power is convex in the speed, and a fan that alternates between fast and "
    "slow spends more than a steady one moving the same mean air flow (the fan-speed spread "
    "column). The paper's PWM had both the lowest power and the largest error; untuned, ours "
    "also runs hot and costs less than the PID. Tuned on a cost that prices the error, its hot "
    "offset shrinks and it becomes a thermostat (duty 0 or 1, the fan valve switching far "
    "less often: docs/tuning.md, \"Tuning the Table 3 baselines\"): its fan swings widely "
    "about a mean speed near the "
    "PID's, and (c) makes it the most expensive. (a) and the law's coordination of pump and "
    "fan leave the backstepping lowest (the pump paragraph above). The paper gives neither "
    "its PWM's operating point nor its fan speeds, so which of these its 127.9 W reflects is "
    "not known.",
]


def fmt(x: float) -> str:
    return f"{x:.2f}" if abs(x) < 1e4 else f"{x:.3g}"


def upper(ours: float, bound: float) -> str:
    return "meets" if ours <= bound else f"misses by {ours - bound:.2f} K"


def within(ours: float, paper: float, rel: float) -> str:
    d = (ours - paper) / paper
    return "within" if abs(d) <= rel else f"off by {100 * d:+.0f} %"


def table3_row(name: str, gains: str, r: dict[str, Any]) -> str:
    """One controller's row: the paper's figures, ours and the verdicts, the pump/fan power
    split, and over the settled window the mean T_e - T_ed and the fan speed's mean and
    standard deviation."""
    e, pw = TABLE3_PAPER[name]
    m, settled = r["metrics"], r["t"] >= r["settle"]
    w = r["omega_f"][settled]
    off = float(np.mean(r["T_e"][settled] - r["T_ed"][settled]))
    return (f"| {name} | {gains} | {e} | {fmt(m['eta_ess_K'])} | {upper(m['eta_ess_K'], e)} | "
            f"{pw} | {fmt(m['p_sys_W'])} | {within(m['p_sys_W'], pw, 0.15)} | "
            f"{m['p_pump_W']:.0f} / {m['p_fan_W']:.0f} | {off:+.2f} | {np.mean(w):.0f} ± "
            f"{np.std(w):.0f} |")  # fmt: skip


def orders(runs: dict[str, Any]) -> str:
    """The controllers ranked by |eta_ess| and by P_sys, beside the paper's ranking."""
    by = {k: sorted(runs, key=lambda n: runs[n]["metrics"][k]) for k in ("eta_ess_K", "p_sys_W")}
    return (f"by tracking error, best first: {by['eta_ess_K']} (paper ['backstepping', 'pid', "
            f"'pwm']); by power, lowest first: {by['p_sys_W']} (paper ['pwm', 'pid', "
            "'backstepping'])")  # fmt: skip
