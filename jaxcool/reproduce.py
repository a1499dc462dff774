"""Reproductions of the paper's results: ``jaxcool reproduce fig3|test1|test2|table3|all``.

Each study runs the closed loops the paper reports, measures them the way the paper states its
numbers (|eta_ess|: max |T_ed - T_e| after the scenario's settling time; P_sys: Remark 3, the
mean motor-port hydraulic power over the run), and writes ``report.md`` with the paper's number
beside ours and a verdict, ``results.json`` and PNG figures in the manner of Figs. 3-5. Gains are
each controller's documented defaults (not tuned) unless a study says otherwise. Float64, the
paper's sensor noise, seed 0.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from . import _params
from ._metrics import metrics, status
from ._simulate import simulate
from .io.files import write_json
from .io.outdir import write_text
from .io.plots_paper import plot_study
from .setup import resolve

STUDIES = ("fig3", "test1", "test2", "table3")
#: The paper's ideal sensors (no lag, noise-free pressures), as ``--set`` overrides.
#: Closed-loop runs per study (the progress bar's length).
RUNS = {"fig3": 2, "test1": 1, "test2": 6, "table3": 6}


@dataclasses.dataclass
class Options:
    """How the studies run: ``duration``/``settle`` [s] override every scenario's (a short
    smoke run; the report then says so), ``solver``: a ``jaxcool.SOLVERS`` name; ``tick`` is
    called after each run (the progress bar) with its label; ``notices`` collects moved
    settling times."""

    duration: float | None = None
    settle: float | None = None
    solver: str | None = None
    tick: Any = None
    notices: list[str] = dataclasses.field(default_factory=list)


def run_case(plant: str, controller: str, scenario: str, params: Any = None, gains: Any = None,
             seed: int = 0, opts: Options | None = None) -> dict[str, Any]:  # fmt: skip
    """One closed-loop run; returns the saved signals (every 0.5 s) and the metrics."""
    opts = opts or Options()
    sim = {"save_every": 100, **({"solver": opts.solver} if opts.solver else {})}
    # The paper plant reproduces the paper's simulation: ``resolve`` gives it the paper's model
    # in every piece (constant loads, ideal temperature sensors, noise-free pressures;
    # docs/model.md §11).
    st = resolve(plant, controller, "bench" if params is None else params, scenario,
                 duration=opts.duration, settle=opts.settle, sim=sim,
                 names={"duration": "--duration"})  # fmt: skip
    opts.notices += [n for n in st.notices if n not in opts.notices]
    s, g = st.scenario, st.gains if gains is None else gains
    t0 = time.perf_counter()
    tr = jax.block_until_ready(simulate(st.plant, st.controller, _params.cast(st.params, np.float64),
                                        g, s, jax.random.PRNGKey(seed), st.sim))  # fmt: skip
    wall = time.perf_counter() - t0
    m = {k: float(v) for k, v in metrics(tr).items()}
    health = status(tr)
    sig = {k: np.asarray(v) for k, v in dict(
        t=tr.t, T_e=tr.T_e, T_r=tr.T_r, T_ed=tr.T_ed, omega_p=tr.state.omega_p,
        omega_f=tr.state.omega_f, Q_in=tr.dist.Q_in, Q_o=tr.dist.Q_o, X_p=tr.command.X_p,
        X_f=tr.command.X_f).items()}  # fmt: skip
    if opts.tick:
        opts.tick(f"{controller} on {plant}, {scenario}")
    return {"label": f"{controller} on {plant}", "wall_s": wall, "metrics": m,
            "sound": bool(health["sound"]), "outcome": int(health["outcome"]), "settle": s.settle,
            **sig}  # fmt: skip


def _window(x: np.ndarray, mask: np.ndarray, how: str) -> float:
    """max or mean of ``x[mask]``; NaN for a window the (shortened) run does not reach."""
    v = x[mask]
    return float("nan") if v.size == 0 else float(getattr(np, how)(v))


def _fmt(x: float) -> str:
    return f"{x:.2f}" if abs(x) < 1e4 else f"{x:.3g}"


def _upper(ours: float, bound: float) -> str:
    return "meets" if ours <= bound else f"misses by {ours - bound:.2f} K"


def _within(ours: float, paper: float, rel: float) -> str:
    d = (ours - paper) / paper
    return "within" if abs(d) <= rel else f"off by {100 * d:+.0f} %"


def study_table3(out: Path, opts: Options | None = None) -> tuple[list[str], dict[str, Any]]:
    """Fig. 5 / Table 3 on the hydraulic plant: backstepping (corrected), PID, PWM; and the
    published law with the printed gains, literally."""
    paper = {"backstepping": (0.7, 165.2), "pid": (1.2, 160.5), "pwm": (2.2, 127.9)}
    runs = {name: run_case("hydraulic", name, "paper-test2", opts=opts) for name in paper}
    rows = []
    for name, (e, pw) in paper.items():
        m = runs[name]["metrics"]
        rows.append(f"| {name} | {e} | {_fmt(m['eta_ess_K'])} | {_upper(m['eta_ess_K'], e)} | "
                    f"{pw} | {_fmt(m['p_sys_W'])} | {_within(m['p_sys_W'], pw, 0.15)} |")
    lit = run_case("paper", "backstepping-paper", "paper-test2", params=_params.paper_printed(),
                   opts=opts)  # fmt: skip
    lit_b = run_case("paper", "backstepping-paper", "paper-test2", opts=opts)
    lit_h = run_case("hydraulic", "backstepping-paper", "paper-test2", opts=opts)
    plot_study(runs, out / "fig5_table3.png", "paper-test2 (Fig. 5, Table 3), hydraulic plant")
    plot_study({"published law (printed gains)": lit_h,
                "corrected backstepping": runs["backstepping"]},
               out / "published_law_on_hydraulic.png",
               "paper-test2 on the physical (hydraulic) plant: published pump/fan laws vs corrected")
    by_err = sorted(runs, key=lambda k: runs[k]["metrics"]["eta_ess_K"])
    by_pow = sorted(runs, key=lambda k: runs[k]["metrics"]["p_sys_W"])
    lm, bm, hm = lit["metrics"], lit_b["metrics"], lit_h["metrics"]
    lines = [
        "## Test two: Fig. 5 and Table 3", "",
        "Plant `hydraulic`, parameter set `bench`, scenario `paper-test2` (12 kW, parked, "
        "T_ed = 322 + 2 sin(pi t/150) K, 600 s, measured after 150 s).", "",
        "| controller | paper abs(eta_ess) [K] | ours [K] | verdict | paper P_sys [W] | ours [W] "
        "| verdict (±15 %) |", "|---|---|---|---|---|---|---|", *rows, "",
        f"Ordering by tracking error, best first: ours {by_err}, paper "
        "['backstepping', 'pid', 'pwm']. By power, lowest first: ours "
        f"{by_pow}, paper ['pwm', 'pid', 'backstepping'].", "",
        "What we can say about the differences (measured, not tuned): the backstepping "
        "controller's thermal layer is proportional (u_e = K_e eta_e, K_e = K_r = 6000 W/K), so "
        "it lags the sinusoidal set-point, and its fan target hits omega_f,max = 200 rad/s on "
        "part of each period (see saturation in results.json); the PID integrates the error and "
        "holds the pump at 62.8 rad/s, so it tracks better here, at more power. PWM's power "
        "includes the fan's on/off acceleration. Tuning compares them on one cost (`jaxcool pareto`, `docs/tuning.md`); "
        "the paper's ordering of errors is not reproduced with untuned gains.", "",
        "### The printed gains tried literally (`backstepping-paper`, K = 1500, 1500, 2000, 2500)",
        "", "| plant | parameters | abs(eta_ess) [K] | P_sys [W] | sound |", "|---|---|---|---|---|",
        f"| paper | paper-printed | {_fmt(lm['eta_ess_K'])} | {_fmt(lm['p_sys_W'])} | "
        f"{lit['sound']} |",
        f"| paper | bench | {_fmt(bm['eta_ess_K'])} | {_fmt(bm['p_sys_W'])} | {lit_b['sound']} |",
        f"| hydraulic | bench | {_fmt(hm['eta_ess_K'])} | {_fmt(hm['p_sys_W'])} | "
        f"{lit_h['sound']} |", "",
        "On the `paper` plant the printed K_p, K_f give speed-loop time constants J/(x_m K) of "
        "15 us and 2.7 ms, far below the 5 ms control period: the valves go bang-bang and the "
        "speeds chatter. On the physical plant the published pump law is positive feedback (the "
        "valve input of eq. 14 is fictitious): the pump runs away or stalls (here it stalls and the "
        "fan runs away). With the pump stopped, the model's eq. (2) still takes "
        "M2 omega_f (T_e - T_inf) from the radiator node although no coolant flows through it, "
        "so T_r falls without bound (to thousands of kelvin below zero in the figure): eq. (2) is "
        "only valid while coolant flows (its epsilon-NTU form assumes the air is C_min). The "
        "model is kept as the paper's; a run like this is flagged by its metrics, not by a NaN.",
        "",
        "![published law on the physical plant](published_law_on_hydraulic.png)", "",
        "![Fig. 5 / Table 3](fig5_table3.png)", "",
    ]  # fmt: skip
    res = {k: {"metrics": v["metrics"], "sound": v["sound"]} for k, v in runs.items()}
    res["printed-gains"] = {"paper/paper-printed": lm, "paper/bench": bm, "hydraulic/bench": hm}
    return lines, res


def study_fig3(out: Path, opts: Options | None = None) -> tuple[list[str], dict[str, Any]]:
    """Sec. 5.1 / Fig. 3: the published law on the paper plant; the corrected one on the
    physical plant for comparison."""
    runs = {"backstepping-paper on paper": run_case("paper", "backstepping-paper", "paper-fig3",
                                                    opts=opts),
            "backstepping on hydraulic": run_case("hydraulic", "backstepping", "paper-fig3",
                                                  opts=opts)}  # fmt: skip
    plot_study(runs, out / "fig3.png", "paper-fig3 (Fig. 3)", disturbances=True)
    rows = []
    for name, r in runs.items():
        m, t = r["metrics"], r["t"]
        wmax = _window(r["omega_p"], t > 300.0, "max")
        spike = [_window(r["T_r"], (t > a) & (t < a + 100), "max")
                 - _window(r["T_r"], (t > a - 50) & (t < a), "mean")
                 for a in (1000.0, 1700.0)]  # fmt: skip
        rows.append(f"| {name} | {_fmt(m['eta_ess_K'])} ({_upper(m['eta_ess_K'], 0.5)}) | "
                    f"{wmax:.1f} | {spike[0]:+.2f} / {spike[1]:+.2f} | "
                    f"{100 * m['saturation_fraction']:.0f} % |")
    lines = [
        "## Sec. 5.1 / Fig. 3: load and ram-air cycle", "",
        "Scenario `paper-fig3` (profiles reconstructed, see its docstring), 2500 s, measured "
        "after 200 s. Paper: abs(eta_ess) <= 0.5 K; the pump seeks 150 rad/s after the heat rise "
        "at 300 s; T_r spikes near 1000 s and 1700 s when Q_in drops.", "",
        "| run | abs(eta_ess) [K] | max pump speed after 300 s [rad/s] | T_r rise after the "
        "drops at 1000 / 1700 s [K] | samples at a limit |", "|---|---|---|---|---|", *rows, "",
        "![Fig. 3](fig3.png)", "",
    ]  # fmt: skip
    return lines, {k: {"metrics": v["metrics"], "sound": v["sound"]} for k, v in runs.items()}


def study_test1(out: Path, opts: Options | None = None) -> tuple[list[str], dict[str, Any]]:
    """Sec. 5.2 / Fig. 4 on the hydraulic plant with the corrected backstepping."""
    r = run_case("hydraulic", "backstepping", "paper-test1", opts=opts)
    plot_study({"backstepping": r}, out / "fig4.png", "paper-test1 (Fig. 4)", disturbances=True)
    m, t = r["metrics"], r["t"]
    f1 = _window(r["omega_f"], (t > 1000) & (t < 1500), "mean")
    f2 = _window(r["omega_f"], (t > 2000) & (t < 3000), "mean")
    lines = [
        "## Sec. 5.2 / Fig. 4: experiment one", "",
        "Scenario `paper-test1` (Q_in 8 -> 12 kW at 1500 s, 4 kW ram air until 3000 s, "
        "sinusoidal set-point; profiles reconstructed), plant `hydraulic`, `backstepping`.", "",
        "| quantity | paper | ours | verdict |", "|---|---|---|---|",
        f"| peak steady-state error abs(eta_ep) [K] | <= 0.9 | {_fmt(m['eta_ess_K'])} | "
        f"{_upper(m['eta_ess_K'], 0.9)} |",
        f"| fan effort change, 1500-3000 s vs before | about +10 % | {100 * (f2 / f1 - 1):+.0f} % "
        "(mean fan speed) | the paper's +10 % is of mass flow; our load step is a guess |", "",
        "![Fig. 4](fig4.png)", "",
    ]  # fmt: skip
    return lines, {"backstepping": {"metrics": m, "sound": r["sound"]}}


def check_study(which: str) -> tuple[str, ...]:
    """The studies ``which`` names; ``ValueError`` listing the valid ones."""
    if which not in (*STUDIES, "all"):
        raise ValueError(f"study '{which}': unknown; valid: {', '.join(STUDIES)}, all")
    return ("fig3", "test1", "table3") if which == "all" else (which,)


def reproduce(which: str, out: Path, duration: float | None = None, settle: float | None = None,
              solver: str | None = None, progress: bool = False) -> dict[str, Any]:  # fmt: skip
    """Run the named study (or ``all``); write report.md, results.json and figures to ``out``.
    ``duration``, ``settle`` [s]: override every scenario's (a smoke run: the paper's figures
    need the full horizons); ``solver``: the integrator; ``progress``: a bar over the runs."""
    names = check_study(which)
    funcs = {"fig3": study_fig3, "test1": study_test1, "test2": study_table3,
             "table3": study_table3}  # fmt: skip
    from tqdm import tqdm  # deferred: the bar only

    bar = tqdm(total=sum(RUNS[n] for n in names), desc="reproduce", unit="run", file=sys.stderr,
               disable=not progress, dynamic_ncols=True)  # fmt: skip

    def tick(label: str) -> None:
        bar.set_postfix_str(label, refresh=False)
        bar.update(1)

    opts = Options(duration=duration, settle=settle, solver=solver, tick=tick)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    report: list[str] = []
    results: dict[str, Any] = {}
    try:
        for n in names:
            bar.set_description_str(f"reproduce {n}")
            lines, res = funcs[n](out, opts)
            report += lines
            results[n] = res
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    flags = "".join(f" --{k} {v:g}" for k, v in (("duration", duration), ("settle", settle))
                    if v is not None) + (f" --solver {solver}" if solver else "")  # fmt: skip
    head = ["# jaxcool: the paper reproduced", "",
            f"Generated by `jaxcool reproduce {which}{flags} --out {out}` in {wall:.0f} s. Gains "
            "are each controller's documented defaults, not tuned. Parameter set `bench` "
            "(`docs/parameters.md`) unless stated.", ""]  # fmt: skip
    if duration is not None or settle is not None:
        head += ["**A shortened run** (smoke test): the paper's figures and verdicts need the "
                 "full horizons; the comparisons below do not hold for it.", "",
                 *[f"- {n}" for n in opts.notices], ""]  # fmt: skip
    results["notices"] = list(opts.notices)
    write_text(out / "report.md", "\n".join(head + report) + "\n")
    results["wall_s"] = wall
    write_json(out / "results.json", results)
    return results
