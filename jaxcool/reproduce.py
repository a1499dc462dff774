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
from ._scenario import InitialState
from ._signals import Command, Disturbance
from ._simulate import simulate
from ._verdict import TABLE3_PAPER, TABLE3_READING, orders, table3_row
from ._verdict import fmt as _fmt
from ._verdict import upper as _upper
from .controllers import get_controller
from .io.files import write_json
from .io.outdir import write_text
from .io.plots_paper import plot_study
from .plants import get_plant
from .setup import load_gains_file, resolve

STUDIES = ("fig3", "test1", "test2", "table3")
#: Closed-loop runs per study (the progress bar's length).
RUNS = {"fig3": 3, "test1": 2, "test2": 11, "table3": 11}
#: The bundled gain files (``jaxcool simulate --gains FILE``), in the repository's tuning/gains.
GAINS_DIR = Path(__file__).resolve().parent.parent / "tuning" / "gains"
FIG3_GAINS = "paper-fig3-backstepping-paper.json"
TEST1_GAINS = "paper-test1-backstepping.json"
#: Table 3's tuned rows: each controller's bundled gains, all tuned on one cost and plant (the
#: backstepping's are the vehicle tuning's, the file Test one uses; docs/tuning.md).
TABLE3_GAINS = {"backstepping": TEST1_GAINS, "pid": "paper-test2-pid.json",
                "pwm": "paper-test2-pwm.json"}  # fmt: skip


@dataclasses.dataclass
class Options:
    """How the studies run: ``duration``/``settle`` [s] override every scenario's (a short
    smoke run; the report then says so), ``solver``: a ``jaxcool.SOLVERS`` name; ``control``:
    the controller mode (``SimConfig.control``) of every run that does not fix its own;
    ``air_side``: ``SimConfig.air_side`` of every sampled run (None: the plant's); ``tick``
    is called after each run (the progress bar) with its label; ``notices`` collects moved
    settling times."""

    duration: float | None = None
    settle: float | None = None
    solver: str | None = None
    control: str | None = None
    air_side: str | None = None
    tick: Any = None
    notices: list[str] = dataclasses.field(default_factory=list)


def run_case(plant: str, controller: str, scenario: str, params: Any = None, gains: Any = None,
             seed: int = 0, opts: Options | None = None, control: str | None = None,
             overrides: dict[str, float] | None = None,
             setting: dict[str, float] | None = None) -> dict[str, Any]:  # fmt: skip
    """One closed-loop run; returns the saved signals (every 0.5 s) and the metrics.
    ``gains``: a gain pytree, or a dict of overrides of the controller's defaults;
    ``control``: this run's controller mode (None: ``opts.control``, else sampled);
    ``overrides``: dotted-path parameter overrides; ``setting``: the controller's own fields
    (the PID's ``omega_pump``)."""
    opts = opts or Options()
    control = control or opts.control
    sim = {"save_every": 100, **({"solver": opts.solver} if opts.solver else {}),
           **({"control": control} if control else {}),
           **({"air_side": opts.air_side} if opts.air_side and control != "continuous" else {})}
    # The paper plant reproduces the paper's simulation: ``resolve`` gives it the paper's model
    # in every piece (constant loads, ideal temperature sensors, noise-free pressures;
    # docs/model.md §11).
    as_table = isinstance(gains, dict)
    st = resolve(plant, controller, "bench" if params is None else params, scenario,
                 overrides=overrides, gains=gains if as_table else None,
                 duration=opts.duration, settle=opts.settle, sim=sim,
                 names={"duration": "--duration"})  # fmt: skip
    opts.notices += [n for n in st.notices if n not in opts.notices]
    if setting:
        st = dataclasses.replace(st, controller=dataclasses.replace(st.controller, **setting))
    s, g = st.scenario, st.gains if gains is None or as_table else gains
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
            "control": st.sim.control, "omega_p_max": float(st.params.omega_p_max), **sig}  # fmt: skip


def _window(x: np.ndarray, mask: np.ndarray, how: str) -> float:
    """max or mean of ``x[mask]``; NaN for a window the (shortened) run does not reach."""
    v = x[mask]
    return float("nan") if v.size == 0 else float(getattr(np, how)(v))


def study_table3(out: Path, opts: Options | None = None) -> tuple[list[str], dict[str, Any]]:
    """Fig. 5 / Table 3 on the hydraulic plant: backstepping (corrected), PID, PWM with their
    default gains and tuned on one cost (``TABLE3_GAINS``); and the published law with the
    printed gains, literally."""
    runs = {name: run_case("hydraulic", name, "paper-test2", opts=opts) for name in TABLE3_PAPER}
    files = {n: bundled_gains(f) for n, f in TABLE3_GAINS.items()}
    tuned = {n: run_case("hydraulic", n, "paper-test2", gains=f.gains, opts=opts)
             for n, f in files.items()}  # fmt: skip
    rows = [table3_row(n, "default", runs[n]) for n in TABLE3_PAPER] + [
        table3_row(n, f"tuned, `{TABLE3_GAINS[n]}`", tuned[n]) for n in TABLE3_PAPER]  # fmt: skip
    lit = run_case("paper", "backstepping-paper", "paper-test2", params=_params.paper_printed(),
                   opts=opts)  # fmt: skip
    lit_b = run_case("paper", "backstepping-paper", "paper-test2", opts=opts)
    lit_h = run_case("hydraulic", "backstepping-paper", "paper-test2", opts=opts)
    # The PID and PWM hold the pump at 62.8 rad/s; backstepping at the scenario's omega_po.
    w_pid = float(get_controller("pid").omega_pump)
    same = run_case("hydraulic", "backstepping", "paper-test2", gains={"omega_po": w_pid},
                    opts=opts)  # fmt: skip
    # ... and the tuned PID with its pump held at the tuned backstepping's omega_po
    w_bt = files["backstepping"].gains["omega_po"]
    slow = run_case("hydraulic", "pid", "paper-test2", gains=files["pid"].gains, opts=opts,
                    setting={"omega_pump": w_bt})  # fmt: skip
    plot_study(runs, out / "fig5_table3.png", "paper-test2 (Fig. 5, Table 3), hydraulic plant")
    plot_study(tuned, out / "fig5_table3_tuned.png",
               "paper-test2 (Fig. 5, Table 3), hydraulic plant, each controller tuned")
    plot_study({"published law (printed gains)": lit_h,
                "corrected backstepping": runs["backstepping"]},
               out / "published_law_on_hydraulic.png",
               "paper-test2 on the physical plant: published pump/fan laws vs corrected")
    lm, bm, hm = lit["metrics"], lit_b["metrics"], lit_h["metrics"]
    sm, b0 = same["metrics"], runs["backstepping"]["metrics"]
    tm = {n: r["metrics"] for n, r in tuned.items()}
    pid_w = runs["pid"]["metrics"]["p_sys_W"]
    w_po = float(resolve(scenario="paper-test2").params.omega_po)
    lines = [
        "## Test two: Fig. 5 and Table 3", "",
        "Plant `hydraulic`, parameter set `bench`, scenario `paper-test2` (12 kW, parked, "
        "T_ed = 322 + 2 sin(pi t/150) K, 600 s, measured after 150 s), sensor noise on, seed 0. "
        "Each controller with its documented default gains, then tuned: all three on one cost "
        "(settled RMS and soft peak of eta_e over 0.35 K, plus 3 P_sys / 206.6 W, valve and "
        "target-excess terms), plant and 240 s cut of this scenario, averaged over a 2.5 and "
        "5 s temperature lag and the fan valve's flow gain at 0.8 and 1.2 of the bench "
        "(docs/tuning.md, \"Tuning the Table 3 baselines\"). One tuned row: `jaxcool simulate "
        "--scenario paper-test2 --gains tuning/gains/FILE`.", "",
        "| controller | gains | paper abs(eta_ess) [K] | ours [K] | verdict | paper P_sys [W] "
        "| ours [W] | verdict (±15 %, by construction: below) | ours: pump / fan [W] | mean "
        "T_e - T_ed [K] | fan speed, mean ± sd [rad/s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|", *rows, "",
        "The last two columns are over the settled window (t >= 150 s).", "",
        "**The P_sys verdict holds by construction.** It is not an independent check: every "
        "unit reading of the printed fan damping B_mf gives over 1 kW of friction, so B_mf was "
        "chosen so that the bench steady state lands near Table 3's 165 W "
        "(`docs/parameters.md`, B_mf). Agreement within ±15 % is then built in, and a miss "
        "says how far a controller's operating point moved from that steady state.", "",
        f"Ordering with the default gains: {orders(runs)}.", "",
        f"Ordering with each controller tuned: {orders(tuned)}.", "",
        f"**Pump speeds.** The PID and PWM hold the pump at {w_pid:g} rad/s; backstepping runs "
        f"it at omega_po and above ({w_po:g} rad/s, the scenario's, untuned; "
        f"{w_bt:.1f} rad/s tuned). The power comparison is therefore partly a comparison of "
        f"pump speeds: the pump column above. Default gains: backstepping with omega_po = "
        f"{w_pid:g} rad/s gives abs(eta_ess) {_fmt(sm['eta_ess_K'])} K, P_sys "
        f"{_fmt(sm['p_sys_W'])} W (pump {sm['p_pump_W']:.0f} W), against {_fmt(b0['eta_ess_K'])} K "
        f"and {_fmt(b0['p_sys_W'])} W at {w_po:g} rad/s, "
        f"{'above' if sm['p_sys_W'] > pid_w else 'below'} the default PID's {_fmt(pid_w)} W. "
        f"Tuned: the tuned PID with its pump held at the tuned backstepping's {w_bt:.1f} rad/s "
        f"gives abs(eta_ess) {_fmt(slow['metrics']['eta_ess_K'])} K, P_sys "
        f"{_fmt(slow['metrics']['p_sys_W'])} W (pump {slow['metrics']['p_pump_W']:.0f} W, fan "
        f"{slow['metrics']['p_fan_W']:.0f} W), against {_fmt(tm['pid']['eta_ess_K'])} K and "
        f"{_fmt(tm['pid']['p_sys_W'])} W at {w_pid:g} rad/s; the tuned backstepping: "
        f"{_fmt(tm['backstepping']['eta_ess_K'])} K, {_fmt(tm['backstepping']['p_sys_W'])} W. "
        "The slower pump alone " + ("does not give the PID the backstepping's power: its fan "
        "makes up for the cooler radiator (gains tuned at the faster pump)."
        if slow["metrics"]["p_sys_W"] > tm["backstepping"]["p_sys_W"] else
        "gives the PID the backstepping's power or less."),
        "", *TABLE3_READING, "",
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
        "![Fig. 5 / Table 3, tuned](fig5_table3_tuned.png)", "",
    ]  # fmt: skip
    res = {k: {"metrics": v["metrics"], "sound": v["sound"]} for k, v in runs.items()}
    res["tuned"] = {k: {"metrics": v["metrics"], "sound": v["sound"], "gains": TABLE3_GAINS[k]}
                    for k, v in tuned.items()}  # fmt: skip
    res["printed-gains"] = {"paper/paper-printed": lm, "paper/bench": bm, "hydraulic/bench": hm}
    res[f"backstepping omega_po={w_pid:g}"] = {"metrics": sm, "sound": same["sound"]}
    res[f"tuned pid omega_pump={w_bt:g}"] = {"metrics": slow["metrics"], "sound": slow["sound"]}
    return lines, res


#: A T_r excursion after a heat drop counts as the paper's spike from this size [K] (the scale
#: of its tracking bound).
SPIKE_K = 0.5
#: The pump "seeks its maximum" when it reaches this fraction of omega_p,max after 300 s.
SEEK_FRACTION = 0.95


def bundled_gains(name: str) -> Any:
    """A bundled gain file of ``GAINS_DIR`` (a ``GainsFile``: gains, controller, sim)."""
    return load_gains_file(GAINS_DIR / name, "bundled gains")


def fig3_measures(r: dict[str, Any]) -> dict[str, Any]:
    """Fig. 3's three readings of one run: |eta_ess|, the largest pump speed after the heat
    rise at 300 s, and the largest (signed) T_r excursion in the 100 s after each heat drop
    (1000, 1700 s) from its mean over the 50 s before."""
    t, T_r = r["t"], r["T_r"]
    spikes = []
    for a in (1000.0, 1700.0):
        post = T_r[(t > a) & (t < a + 100.0)]
        pre = _window(T_r, (t > a - 50.0) & (t < a), "mean")
        spikes.append(float("nan") if post.size == 0 else
                      float(post[np.argmax(np.abs(post - pre))] - pre))  # fmt: skip
    return {"eta_ess_K": r["metrics"]["eta_ess_K"],
            "omega_p_after_300s": _window(r["omega_p"], t > 300.0, "max"),
            "T_r_spikes_K": spikes, "saturation_fraction": r["metrics"]["saturation_fraction"],
            "sound": r["sound"], "control": r["control"]}  # fmt: skip


def _fig3_row(name: str, r: dict[str, Any], x: dict[str, Any]) -> str:
    wmax, top = x["omega_p_after_300s"], r["omega_p_max"]
    seek = ("seeks it" if wmax >= SEEK_FRACTION * top else
            f"misses: {100 * wmax / top:.0f} % of {top:.0f}")  # fmt: skip
    sp = x["T_r_spikes_K"]
    spike = "both" if all(abs(v) >= SPIKE_K for v in sp) else "misses"
    return (f"| {name} | {x['control']} | {_fmt(x['eta_ess_K'])} "
            f"({_upper(x['eta_ess_K'], 0.5)}) | {wmax:.1f} ({seek}) | {sp[0]:+.2f} / "
            f"{sp[1]:+.2f} ({spike}) | {100 * x['saturation_fraction']:.0f} % | {r['sound']} |")


def steady_T_e(plant: str, omega_p: float, omega_f: float, Q_in: float, Q_o: float = 0.0,
               T_inf: float = 300.0) -> float:
    """The engine temperature [K] at which the plant's two thermal nodes are in equilibrium
    with the pump and fan held at ``omega_p``, ``omega_f`` [rad/s] (bench parameters). The
    nodes are affine in (T_e, T_r) at fixed speeds, so one Newton step from any point is the
    equilibrium."""
    import jax.numpy as jnp  # deferred with the rest of jax's numerics

    pl, params = get_plant(plant), _params.cast(_params.bench(), np.float64)
    dist = Disturbance(Q_in=jnp.asarray(Q_in), Q_o=jnp.asarray(Q_o), T_inf=jnp.asarray(T_inf))
    s0 = pl.init_state(params, InitialState(T_e=320.0, T_r=315.0, omega_p=omega_p,
                                            omega_f=omega_f), np.float64)  # fmt: skip
    u = pl.hold(Command(X_p=jnp.asarray(0.5), X_f=jnp.asarray(0.5)), s0, params)

    def rates(x: Any) -> Any:
        st = dataclasses.replace(s0, dT_e=x[0], dT_r=x[1])
        d = pl.vector_field(0.0, st, u, params, dist)[0]
        return jnp.stack([d.dT_e, d.dT_r])

    x0 = jnp.stack([s0.dT_e, s0.dT_r])
    x = x0 - jnp.linalg.solve(jax.jacfwd(rates)(x0), rates(x0))
    return float(params.T_ref + x[0])


def study_fig3(out: Path, opts: Options | None = None) -> tuple[list[str], dict[str, Any]]:
    """Sec. 5.1 / Fig. 3: the published law on the paper plant in continuous time (the
    bundled gains, and the printed ones if those differ) and as a 5 ms sampled-data law; the
    corrected one on the physical plant for comparison."""
    f = bundled_gains(FIG3_GAINS)
    printed = dataclasses.asdict(get_controller("backstepping-paper").default_gains())
    mode = f.sim.get("control", "sampled")
    runs = {f"published law, {FIG3_GAINS}": run_case("paper", "backstepping-paper",
                                                      "paper-fig3", gains=f.gains, opts=opts,
                                                      control=mode)}  # fmt: skip
    if f.gains != printed:
        runs["published law, printed gains"] = run_case("paper", "backstepping-paper",
                                                        "paper-fig3", opts=opts,
                                                        control="continuous")  # fmt: skip
    runs["published law, printed gains, 5 ms sampled"] = run_case(
        "paper", "backstepping-paper", "paper-fig3", opts=opts, control="sampled")
    runs["backstepping on hydraulic"] = run_case("hydraulic", "backstepping", "paper-fig3",
                                                 opts=opts)  # fmt: skip
    plot_study(runs, out / "fig3.png", "paper-fig3 (Fig. 3)", disturbances=True)
    meas = {k: fig3_measures(r) for k, r in runs.items()}
    rows = [_fig3_row(k, runs[k], meas[k]) for k in runs]
    # Fig. 3's pump speed from the model: at equilibrium the pump carries Q_in across
    # Delta = T_e - T_r, and the law drives T_e to T_ed and (T_e > T_ed) T_r to T_vro.
    bench, law = _params.bench(), get_controller("backstepping-paper")
    first = next(iter(runs.values()))
    i_max = int(np.argmax(first["Q_in"]))
    q_max, q_o, T_ed = (float(first[k][i_max]) for k in ("Q_in", "Q_o", "T_ed"))
    w_need = q_max / (bench.M1 * (T_ed - law.T_vro))
    w_hyd = meas["backstepping on hydraulic"]["omega_p_after_300s"]
    w_ntu = {f"{p}@{w:.0f}": steady_T_e(p, w, 150.0, q_max, q_o)
             for p in ("hydraulic", "hydraulic/eq2") for w in (w_hyd, 150.0)}  # fmt: skip
    lo, hi = (f"{w_hyd:.0f}", "150")
    gains_txt = ", ".join(f"{k} = {v:g}" for k, v in f.gains.items())
    # The proportional thermal layer's offset in the peak phase (docs/backstepping-paper.md
    # §12): K_e |eta_e| = Q_in - M1 omega_po Delta at equilibrium, Delta = T_e - T_r.
    t, qin = first["t"], first["Q_in"]
    late = (qin == q_max) & (t > t[i_max] + 300.0)
    K_e = f.gains.get("K_e", printed["K_e"])
    T_e, T_r = _window(first["T_e"], late, "mean"), _window(first["T_r"], late, "mean")
    offset = (q_max - bench.M1 * float(resolve("paper", "backstepping-paper", scenario="paper-fig3")
                                          .params.omega_po) * (T_e - T_r)) / K_e
    lines = [
        "## Sec. 5.1 / Fig. 3: load and ram-air cycle", "",
        "Scenario `paper-fig3` (profiles reconstructed, see its docstring), 2500 s, measured "
        "after 200 s. Paper: abs(eta_ess) <= 0.5 K; the pump seeks its maximum 150 rad/s after "
        "the heat rise at 300 s; T_r spikes near 1000 s and 1700 s when Q_in drops. Sec. 5.1 "
        "gives 5 ms as the sampling time of the sensor noise, not of the controller: "
        "`continuous` runs the law at every integrator stage with the noise held over its 5 ms "
        "sample (docs/solvers.md §9); `sampled` is a digital implementation of the law at 5 ms.",
        "",
        f"Bundled gains `tuning/gains/{FIG3_GAINS}` ({gains_txt}; mode {mode}); one run of "
        f"them: `jaxcool simulate --plant paper --scenario paper-fig3 --gains "
        f"tuning/gains/{FIG3_GAINS}`.", "",
        f"| run | control | abs(eta_ess) [K] | max pump speed after 300 s [rad/s] | T_r "
        f"excursion after the drops at 1000 / 1700 s [K] (spike: >= {SPIKE_K:g} K) | samples "
        "at a limit | sound |", "|---|---|---|---|---|---|---|", *rows, "",
        f"**Why the bundled gains miss abs(eta_ess):** the law's thermal layer is proportional. "
        f"While T_e > T_ed it asks the pump for omega_po + K_e abs(eta_e) / (M1 Delta), and at "
        f"equilibrium the pump carries Q_in across Delta = T_e - T_r, so K_e abs(eta_e) = "
        f"Q_in - M1 omega_po Delta. In the {q_max / 1e3:.0f} kW phase the first run has "
        f"T_e = {T_e:.2f} K, T_r = {T_r:.2f} K: that predicts an offset of {offset:.2f} K, and "
        f"T_e - T_ed is {T_e - T_ed:.2f} K. Raising K_e = K_r shrinks it until the load steps' "
        "transients and the fan's limit dominate; no gain set measured was both trusted and "
        "within 0.5 K (docs/backstepping-paper.md §12 lists them). The 5 ms sampled law misses "
        "for another reason: its 15 us pump loop chatters between the valve limits.", "",
        f"**The pump speed is a miss of the model, not of the gains.** At equilibrium the pump "
        f"carries Q_in across Delta = T_e - T_r (eq. 1), and eq. (2) rejects "
        f"M2 omega_f (T_e - T_inf) whatever the coolant flow: pump flow does not change the "
        f"heat rejected, only T_r. The law drives T_e to T_ed and, when hot, T_r to T_vro, so "
        f"the pump settles at Q_in / (M1 (T_ed - T_vro)) = {w_need:.0f} rad/s at the "
        f"{q_max / 1e3:.0f} kW peak (M1 = {bench.M1:.1f} W s/(K rad), T_vro = "
        f"{law.T_vro:g} K); 150 rad/s would need T_ed - T_r = "
        f"{q_max / (bench.M1 * 150.0):.2f} K. The `hydraulic` plant's bounded (NTU) radiator "
        f"rejects eps_a C_a (T_r - T_inf), from the radiator outlet, so there pump flow does "
        f"matter: with the fan held at 150 rad/s, {q_max / 1e3:.0f} kW and the ram air of that "
        f"phase (Q_o = {q_o / 1e3:.0f} kW), raising the pump "
        f"from {lo} rad/s (the corrected law's largest speed on `hydraulic` here) to {hi} rad/s "
        f"lowers the equilibrium T_e from {w_ntu[f'hydraulic@{lo}']:.2f} to "
        f"{w_ntu[f'hydraulic@{hi}']:.2f} K; with eq. (2) (`hydraulic/eq2`) it stays at "
        f"{w_ntu[f'hydraulic/eq2@{lo}']:.2f} / {w_ntu[f'hydraulic/eq2@{hi}']:.2f} K.", "",
        "![Fig. 3](fig3.png)", "",
    ]  # fmt: skip
    res = {k: {"metrics": v["metrics"], "sound": v["sound"], "fig3": meas[k]}
           for k, v in runs.items()}  # fmt: skip
    res["steady_T_e_fan150"] = w_ntu
    res["pump_speed_needed"] = w_need
    return lines, res


def study_test1(out: Path, opts: Options | None = None) -> tuple[list[str], dict[str, Any]]:
    """Sec. 5.2 / Fig. 4 on the hydraulic plant with the corrected backstepping: its default
    gains, and the bundled tuned ones (``TEST1_GAINS``: tuned on paper-test2, held out here)."""
    f = bundled_gains(TEST1_GAINS)
    runs = {"default gains": run_case("hydraulic", "backstepping", "paper-test1", opts=opts),
            f"tuned, {TEST1_GAINS}": run_case("hydraulic", "backstepping", "paper-test1",
                                              gains=f.gains, opts=opts)}  # fmt: skip
    plot_study(runs, out / "fig4.png", "paper-test1 (Fig. 4)", disturbances=True)
    rows = []
    for name, r in runs.items():
        m, t = r["metrics"], r["t"]
        f1 = _window(r["omega_f"], (t > 1000) & (t < 1500), "mean")
        f2 = _window(r["omega_f"], (t > 2000) & (t < 3000), "mean")
        rows.append(f"| {name} | {_fmt(m['eta_ess_K'])} ({_upper(m['eta_ess_K'], 0.9)}) | "
                    f"{100 * (f2 / f1 - 1):+.0f} % | {m['p_sys_W']:.1f} | "
                    f"{m['valve_travel_f_per_s']:.2f} | {r['sound']} |")
    lines = [
        "## Sec. 5.2 / Fig. 4: experiment one", "",
        "Scenario `paper-test1` (Q_in 8 -> 12 kW at 1500 s, 4 kW ram air until 3000 s, "
        "sinusoidal set-point; profiles reconstructed), plant `hydraulic`, `backstepping`. "
        "The paper: peak steady-state error abs(eta_ep) <= 0.9 K, and the fan's effort about "
        "+10 % for 1500 < t < 3000 s (of air mass flow; ours is the mean fan speed, and our "
        "load step is a guess: docs/scenarios.md §4).", "",
        "| gains | abs(eta_ep) [K] (paper <= 0.9) | fan effort, 2000-3000 s vs 1000-1500 s "
        "(paper about +10 %) | P_sys [W] | fan valve travel [strokes/s] | sound |",
        "|---|---|---|---|---|---|", *rows, "",
        f"The tuned gains (`tuning/gains/{TEST1_GAINS}`) are the bundled vehicle tuning's "
        "(`tuning/paper-test2-vehicle.toml`, docs/tuning.md): tuned on a 240 s cut of "
        "paper-test2, never on this scenario. Rerun: `jaxcool simulate --scenario paper-test1 "
        f"--gains tuning/gains/{TEST1_GAINS}`.", "",
        "![Fig. 4](fig4.png)", "",
    ]  # fmt: skip
    return lines, {k: {"metrics": r["metrics"], "sound": r["sound"]} for k, r in runs.items()}


def check_study(which: str) -> tuple[str, ...]:
    """The studies ``which`` names; ``ValueError`` listing the valid ones."""
    if which not in (*STUDIES, "all"):
        raise ValueError(f"study '{which}': unknown; valid: {', '.join(STUDIES)}, all")
    return ("fig3", "test1", "table3") if which == "all" else (which,)


def reproduce(which: str, out: Path, duration: float | None = None, settle: float | None = None,
              solver: str | None = None, progress: bool = False,
              control: str | None = None, air_side: str | None = None
              ) -> dict[str, Any]:  # fmt: skip
    """Run the named study (or ``all``); write report.md, results.json and figures to ``out``.
    ``duration``, ``settle`` [s]: override every scenario's (a smoke run: the paper's figures
    need the full horizons); ``solver``: the integrator; ``control``: the controller mode of
    the runs that do not fix their own (Fig. 3's do); ``air_side``: ``SimConfig.air_side`` of
    the sampled runs; ``progress``: a bar over the runs."""
    names = check_study(which)
    funcs = {"fig3": study_fig3, "test1": study_test1, "test2": study_table3,
             "table3": study_table3}  # fmt: skip
    from tqdm import tqdm  # deferred: the bar only

    bar = tqdm(total=sum(RUNS[n] for n in names), desc="reproduce", unit="run", file=sys.stderr,
               disable=not progress, dynamic_ncols=True)  # fmt: skip

    def tick(label: str) -> None:
        bar.set_postfix_str(label, refresh=False)
        bar.update(1)

    opts = Options(duration=duration, settle=settle, solver=solver, control=control,
                   air_side=air_side, tick=tick)  # fmt: skip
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
                    if v is not None) + (f" --solver {solver}" if solver else "") + (
        f" --control {control}" if control else "") + (
        f" --air-side {air_side}" if air_side else "")  # fmt: skip
    head = ["# jaxcool: the paper reproduced", "",
            f"Generated by `jaxcool reproduce {which}{flags} --out {out}` in {wall:.0f} s. Gains "
            "are each controller's documented defaults, not tuned, unless a study names a "
            "bundled gain file (tuning/gains/). Parameter set `bench` "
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
