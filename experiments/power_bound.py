"""The least power any controller needs to hold the engine near its set-point (docs/tuning.md,
"What any controller could achieve: the power bound"):

    python experiments/power_bound.py curve --out experiments/results/power_bound
    python experiments/power_bound.py check --e 0.35 --out experiments/results/power_bound

- ``curve``: for each band e of ``BANDS``, three figures on the scenario (paper-test2 by
  default), written to ``bound.md``, ``bound.json`` and ``bound.png`` with the measured
  controllers beside them:
  - the steady bound: the time average over the scenario of the least steady Remark 3 power
    (``jaxcool.steady.least_power``, the plant's own steady states) that holds
    T_ed(t) - e <= T_e <= T_ed(t) + e under Q_in(t), Q_o(t), T_inf(t) at each instant, over
    the whole run (against ``p_sys_W``) and over t >= settle (``p_sys_settled_W``);
  - the same with the heat Q_in - (C_e + C_r) dT_ed/dt, what must leave the coolant while both
    nodes follow the set-point ("with storage");
  - the trajectory optimum: the least mean power of a whole run of the reduced model
    (``steady.quasi_steady``: the plant's thermal model with both motors steady at the
    speeds) from the scenario's initial state, with |T_e - T_ed| <= e after the settling time
    only, over speed schedules piecewise linear on 5 s knots (L-BFGS-B, penalty continuation).
- ``check``: holds the trajectory optimum's openings of band e open loop (``open-loop``
  controller, 1 s knots) on the full plant and scenario, noise on, seed 0, and records the
  simulated |eta_ess| and P_sys beside the optimum in ``check.json`` (and on the plot).
"""

import argparse
import functools
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

jax.config.update("jax_enable_x64", True)

import jaxcool as jc  # noqa: E402
from jaxcool import steady  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: Bands e [K] of the curve: the targets' 0.35 K and Table 3's 0.7, 1.2 and 2.2 K among them.
BANDS = (0.0, 0.05, 0.1, 0.2, 0.35, 0.5, 0.7, 1.0, 1.2, 1.5, 2.0, 2.2, 2.5, 3.0)
#: Time step [s] of the scenario average: 60 samples per period of paper-test2's set-point
#: (the midpoint rule on a smooth periodic signal). At 2.5 s the 0.35 K band's steady bound
#: moved by 4e-7 W, with storage by 0.002 W (measured once, by setting DT_AVG).
DT_AVG = 5.0
#: Paper's Table 3 (|eta_ess| [K], P_sys [W]) and the issue's target box (the untuned default
#: controller's 206.6 W, measured by `jaxcool simulate --scenario paper-test2`, less 10 %).
PAPER_TABLE3 = {"backstepping": (0.7, 165.2), "PID": (1.2, 160.5), "PWM": (2.2, 127.9)}
TARGET_E, TARGET_P = 0.35, 0.9 * 206.6


def setup(scenario: str) -> tuple[jc.Plant, jc.PlantParams, jc.Scenario]:
    st = jc.resolve("hydraulic", "backstepping", "bench", scenario)
    return st.plant, jc.cast(st.params, jnp.float64), st.scenario


def samples(sc: jc.Scenario, t0: float) -> np.ndarray:
    """Midpoints of DT_AVG-long intervals covering [t0, duration]."""
    n = int(round((sc.duration - t0) / DT_AVG))
    return t0 + (np.arange(n) + 0.5) * (sc.duration - t0) / n


@functools.partial(jax.jit, static_argnums=0)
def least_many(plant, params, dist, T_lo, T_hi):
    """``least_power`` vmapped over (disturbances, T_lo, T_hi)."""
    return jax.vmap(lambda d, lo, hi: steady.least_power(plant, params, d, lo, hi))(
        dist, T_lo, T_hi)


def instants(plant, params, sc, t: np.ndarray, bands, storage: bool):
    """``least_power`` at each (band, time) (arrays of shape (len(bands), len(t))), and the
    disturbances used at each time."""
    t = jnp.asarray(t)
    dist = jax.vmap(lambda s: jc.disturbance_at(sc, s))(t)
    T_ed = jax.vmap(sc.T_ed)(t)
    if storage:  # the heat that must leave while both nodes follow dT_ed/dt
        rate = jax.vmap(jax.grad(lambda s: sc.T_ed(s)))(t)
        dist = jc.Disturbance(Q_in=dist.Q_in - (params.C_e + params.C_r) * rate,
                              Q_o=dist.Q_o, T_inf=dist.T_inf)  # fmt: skip
    e = jnp.asarray(bands)[:, None] + 0.0 * T_ed
    tile = jax.tree_util.tree_map(lambda x: jnp.tile(x, len(bands)), dist)
    best = least_many(plant, params, tile, (T_ed - e).ravel(), (T_ed + e).ravel())
    return jax.tree_util.tree_map(lambda x: x.reshape(e.shape), best), dist


#: The trajectory optimum ("dynamic"): the speeds are piecewise linear on knots KNOT_DT apart,
#: the reduced model (``steady.quasi_steady``: the thermal model with the motors steady at
#: the speeds) is integrated by RK4 at H_DYN, the band is checked at every step after the
#: settling time, and a quadratic penalty of weight MU_STAGES (continuation) enforces it.
KNOT_DT, H_DYN, MU_STAGES = 5.0, 1.0, (1e2, 1e4, 1e6)


def reduced_run(plant, params, sc, w_p, w_f):
    """(times, T_e - T_ed [K] at them, mean power [W]) of the reduced model over the run."""
    knots = jnp.linspace(0.0, sc.duration, w_p.shape[0])
    n = int(round(sc.duration / H_DYN))

    def f(t, T):
        wp, wf = jnp.interp(t, knots, w_p), jnp.interp(t, knots, w_f)
        a, b, P, _ = steady.quasi_steady(plant, params, jc.disturbance_at(sc, t), T[0], T[1],
                                         wp, wf)  # fmt: skip
        return jnp.stack([a, b]), P

    def step(T, k):
        t, h = k * H_DYN, H_DYN
        k1, p1 = f(t, T)
        k2, p2 = f(t + h / 2, T + h / 2 * k1)
        k3, p3 = f(t + h / 2, T + h / 2 * k2)
        k4, p4 = f(t + h, T + h * k3)
        T = T + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return T, (T[0] + params.T_ref - sc.T_ed(t + h), h / 6 * (p1 + 2 * p2 + 2 * p3 + p4))

    T0 = jnp.stack([sc.init.T_e - params.T_ref, sc.init.T_r - params.T_ref])
    _, (off, E) = jax.lax.scan(step, T0, jnp.arange(n, dtype=jnp.float64))
    return H_DYN * (1.0 + jnp.arange(n)), off, jnp.sum(E) / sc.duration


def optimise(plant, params, sc, e, x0, top):
    """The least mean power of the reduced model with |T_e - T_ed| <= e after the settling
    time, over the knot speeds (L-BFGS-B within [0, top]); returns (x, power, max |off|)."""
    n = x0.shape[0] // 2

    def parts(x):
        t, off, P = reduced_run(plant, params, sc, x[:n], x[n:])
        viol = jnp.where(t >= sc.settle, jnp.maximum(jnp.abs(off) - e, 0.0), 0.0)
        return P, viol

    def cost(x, mu):
        P, viol = parts(x)
        return P + mu * jnp.mean(viol**2)

    vg = jax.jit(jax.value_and_grad(cost))
    bounds = [(1.0, float(top[0]))] * n + [(0.0, float(top[1]))] * n
    x = np.asarray(x0, float)
    for mu in MU_STAGES:
        def fun(y, mu=mu):
            return tuple(np.asarray(v, float) for v in vg(jnp.asarray(y), mu))

        x = minimize(fun, x, jac=True, method="L-BFGS-B", bounds=bounds,
                     options={"maxiter": 400}).x  # fmt: skip
    P, viol = jax.jit(parts)(jnp.asarray(x))
    return x, float(P), e + float(jnp.max(viol))


def curve(args: argparse.Namespace) -> None:
    plant, params, sc = setup(args.scenario)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    t = samples(sc, 0.0)  # their part at t >= settle is the settled window's midpoints
    settled = t >= sc.settle
    bands = tuple(float(b) for b in args.bands.split(",")) if args.bands else BANDS
    rows = [{"e_K": e} for e in bands]
    for storage in (False, True):
        best, _ = instants(plant, params, sc, t, bands, storage)
        key = "_storage" if storage else ""
        for i, row in enumerate(rows):
            ok = bool(np.all(best.feasible[i]))
            row[f"p_run{key}_W"] = float(np.mean(best.power[i])) if ok else None
            row[f"p_settled{key}_W"] = float(np.mean(best.power[i][settled])) if ok else None
            if not storage:
                row["omega_p_rad_s"] = [float(np.min(best.omega_p[i])),
                                        float(np.max(best.omega_p[i]))]  # fmt: skip
                row["omega_f_rad_s"] = [float(np.min(best.omega_f[i])),
                                        float(np.max(best.omega_f[i]))]  # fmt: skip
        if not storage:
            static = best
    # the constant-reference bound at the set-point's mean: the cost of its sinusoid
    T_m = float(np.mean(jax.vmap(sc.T_ed)(jnp.asarray(t))))
    d0 = jax.tree_util.tree_map(lambda x: x[:1], jax.vmap(lambda s: jc.disturbance_at(sc, s))(
        jnp.asarray(t[:1])))
    for row in rows:
        e = row["e_K"]
        row["p_mean_setpoint_W"] = float(least_many(plant, params, d0, jnp.asarray([T_m - e]),
                                                    jnp.asarray([T_m + e])).power[0])
    t_static = time.perf_counter() - t_start
    # the trajectory optimum, band after band, each from the previous one's speeds
    knots = np.linspace(0.0, sc.duration, int(round(sc.duration / args.knot_dt)) + 1)
    x = np.concatenate([np.interp(knots, t, static.omega_p[0]),
                        np.interp(knots, t, static.omega_f[0])])  # fmt: skip
    top = static_top(params)
    for row in rows:
        x, P, worst = optimise(plant, params, sc, row["e_K"], x, top)
        row["p_dynamic_W"], row["dynamic_max_error_K"] = P, worst
        row["dynamic_speeds"] = {"knots_s": knots.tolist(), "omega_p": x[:len(knots)].tolist(),
                                 "omega_f": x[len(knots):].tolist()}  # fmt: skip
        print(f"e = {row['e_K']:.2f} K: steady {row['p_run_W']:.1f} W (settled "
              f"{row['p_settled_W']:.1f}), with storage {row['p_run_storage_W']:.1f}, "
              f"trajectory optimum {P:.1f} W at max |error| {worst:.3f} K", flush=True)
    wall = time.perf_counter() - t_start
    measured = measured_points()
    (out / "bound.json").write_text(json.dumps(
        {"scenario": args.scenario, "dt_avg_s": DT_AVG, "knot_dt_s": args.knot_dt,
         "h_dyn_s": H_DYN, "wall_s": wall, "wall_steady_s": t_static, "bands": rows,
         "measured": measured},
        indent=2) + "\n")  # fmt: skip
    write_table(out, args, rows, wall)
    f = out / "check.json"
    plot(out / "bound.png", rows, measured, args.scenario,
         json.loads(f.read_text()) if f.exists() else [])


def static_top(params) -> tuple[float, float]:
    """The drives' speed limits [rad/s] (``Plant`` hardware: ``reachable_speed``)."""
    top_p, top_f = steady.speed_limits(params)
    return float(top_p), float(top_f)


def measured_points() -> dict:
    """Measured (|eta_ess|, P_sys) of paper-test2 from experiments/results/results.json (the
    Table 3 reproduction, `jaxcool reproduce table3`): defaults and tuned gains."""
    t3 = json.loads((ROOT / "experiments/results/results.json").read_text())["table3"]
    pts = {}
    for c in ("backstepping", "pid", "pwm"):
        for label, m in (("default", t3[c]["metrics"]), ("tuned", t3["tuned"][c]["metrics"])):
            pts[f"{c} {label}"] = (m["eta_ess_K"], m["p_sys_W"])
    return pts


def write_table(out: Path, args: argparse.Namespace, rows: list, wall: float) -> None:
    def w(v):
        return "infeasible" if v is None else f"{v:.1f}"

    head = ("| e [K] | steady bound, whole run [W] | steady, t >= settle [W] | steady with "
            "storage, whole run [W] | constant set-point at its mean [W] | trajectory optimum, "
            "whole run [W] | its max \\|error\\| after settle [K] | steady bound's pump / fan "
            "speeds [rad/s] |")  # fmt: skip
    extra = (f" --bands {args.bands}" if args.bands else "") + (
        f" --knot-dt {args.knot_dt:g}" if args.knot_dt != KNOT_DT else "")
    lines = [f"Made by `python experiments/power_bound.py curve --scenario {args.scenario}"
             f"{extra} --out {out}` in {wall:.0f} s.", "", head,
             "|" + "---|" * 8]  # fmt: skip
    for r in rows:
        wp, wf = r["omega_p_rad_s"], r["omega_f_rad_s"]
        lines.append(
            f"| {r['e_K']:.2f} | {w(r['p_run_W'])} | {w(r['p_settled_W'])} | "
            f"{w(r['p_run_storage_W'])} | {w(r['p_mean_setpoint_W'])} | "
            f"{w(r['p_dynamic_W'])} | {r['dynamic_max_error_K']:.3f} | "
            f"{wp[0]:.1f}–{wp[1]:.1f} / {wf[0]:.1f}–{wf[1]:.1f} |")  # fmt: skip
    (out / "bound.md").write_text("\n".join(lines) + "\n")


def plot(path: Path, rows: list, measured: dict, scenario: str, checks: list) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = [r["e_K"] for r in rows]
    fig, ax = plt.subplots(figsize=(10.5, 5.5))
    ax.plot(e, [r["p_run_W"] for r in rows], "k-", lw=2, label="steady bound, whole run")
    ax.plot(e, [r["p_run_storage_W"] for r in rows], "k--", label="steady with storage")
    ax.plot([r["dynamic_max_error_K"] for r in rows], [r["p_dynamic_W"] for r in rows], "-",
            color="tab:red", lw=2, label="trajectory optimum (reduced model)")  # fmt: skip
    ax.plot(e, [r["p_mean_setpoint_W"] for r in rows], ":", color="grey",
            label="steady, constant set-point at its mean")  # fmt: skip
    ax.fill_between([0, TARGET_E], [0, 0], [TARGET_P, TARGET_P], color="tab:green", alpha=0.2,
                    label=f"target: <= {TARGET_E} K and <= {TARGET_P:.1f} W")  # fmt: skip
    for name, (x, y) in PAPER_TABLE3.items():
        ax.plot(x, y, "r*", ms=12)
        ax.annotate(f"paper {name}", (x, y), textcoords="offset points", xytext=(6, -10),
                    fontsize=8)  # fmt: skip
    marks = {"default": "o", "tuned": "s"}
    colors = {"backstepping": "tab:blue", "pid": "tab:orange", "pwm": "tab:purple"}
    for name, (x, y) in measured.items():
        c, label = name.split()
        ax.plot(x, y, marks[label], color=colors[c], ms=8, label=f"measured: {name}")
    for c in checks:
        ax.plot(c["sim_eta_ess_K"], c["sim_p_sys_W"], "x", color="k", ms=9, mew=2)
    if checks:
        ax.plot([], [], "x", color="k", mew=2, label="simulated: optimum's openings, open loop")
    ax.set_xlabel("|eta_ess| or band e [K]")
    ax.set_ylabel("P_sys [W]")
    ax.set_xlim(0, 3.1)
    ax.set_ylim(100, 300)
    ax.set_title(f"{scenario}: least power against the error band")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def check(args: argparse.Namespace) -> None:
    """Simulate the trajectory optimum of band ``args.e`` (from ``bound.json``) on the full
    plant: its speeds' steady openings, open loop, at 1 s knots."""
    plant, params, sc = setup(args.scenario)
    out = Path(args.out)
    data = json.loads((out / "bound.json").read_text())
    row = next(r for r in data["bands"] if abs(r["e_K"] - args.e) < 1e-9)
    sp = row["dynamic_speeds"]
    t = np.arange(0.0, sc.duration + 0.5, 1.0)
    w_p, w_f = (np.interp(t, sp["knots_s"], sp[k]) for k in ("omega_p", "omega_f"))
    X = jax.vmap(lambda a, b: steady.quasi_steady(plant, params, jc.disturbance_at(sc, 0.0),
                                                  0.0, 0.0, a, b)[3])(w_p, w_f)  # fmt: skip
    st = jc.resolve("hydraulic", "open-loop", "bench", args.scenario)
    gains = type(st.gains)(X_p=jc.Profile(t, np.asarray(X.X_p), 0.0, 1.0, 0.0),
                           X_f=jc.Profile(t, np.asarray(X.X_f), 0.0, 1.0, 0.0))  # fmt: skip
    t_start = time.perf_counter()
    traj = jc.simulate(st.plant, st.controller, st.params, gains, st.scenario,
                       jax.random.PRNGKey(0), st.sim)  # fmt: skip
    m = {k: float(v) for k, v in jc.metrics(traj).items()}
    result = {
        "e_K": args.e, "wall_s": time.perf_counter() - t_start,
        "optimum_p_W": row["p_dynamic_W"], "optimum_max_error_K": row["dynamic_max_error_K"],
        "sim_eta_ess_K": m["eta_ess_K"], "sim_p_sys_W": m["p_sys_W"],
        "sim_p_sys_settled_W": m["p_sys_settled_W"], "sound": bool(jc.status(traj)["sound"]),
        "sim_saturation_fraction": m["saturation_fraction"],
        "sim_valve_travel_f_per_s": m["valve_travel_f_per_s"],
    }  # fmt: skip
    print(json.dumps(result, indent=2))
    f = out / "check.json"
    old = json.loads(f.read_text()) if f.exists() else []
    old = [r for r in old if r["e_K"] != args.e] + [result]
    f.write_text(json.dumps(sorted(old, key=lambda r: r["e_K"]), indent=2) + "\n")
    plot(out / "bound.png", data["bands"], data["measured"], args.scenario, old)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("curve", "check"):
        q = sub.add_parser(name)
        q.add_argument("--scenario", default="paper-test2")
        q.add_argument("--out", default="experiments/results/power_bound")
    sub.choices["check"].add_argument("--e", type=float, default=0.35, help="band [K]")
    sub.choices["curve"].add_argument("--bands", default="",
                                      help="comma-separated bands [K] (default: BANDS)")
    sub.choices["curve"].add_argument("--knot-dt", type=float, default=KNOT_DT,
                                      help="knot spacing of the speed schedules [s]")
    args = p.parse_args()
    curve(args) if args.cmd == "curve" else check(args)


if __name__ == "__main__":
    main()
