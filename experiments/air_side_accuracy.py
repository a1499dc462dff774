"""How far the per-sample air side (``SimConfig(air_side="per-sample")``) is from the exact
per-stage one (``docs/solvers.md`` §6.4), beside RK4-40's own error against RK4-80.

For each case (scenario/plant/controller) the same solver and sub-steps (``--solver``, default
rk4:40) run with ``air_side="exact"`` and ``"per-sample"``, noise on and off as one vmapped
batch of two (``noise_scale`` 1 and 0, key 0), the default decimation (every 20th sample saved)
and the default trust check; with ``--ref80`` also exact RK4 at twice the sub-steps, the
integrator's own error as the yardstick. Columns (each against the exact run): max|dT_e| [K]
over the saved points, |d eta_ess| [K], dP_sys, dP_motoring, dP_supply [%], strict d omega
(max over the saved points of |d omega| / max(|omega|, 1 % rated), both motors), and each
run's outcome and trust ratio (``jaxcool.status``: 0 sound).

    python experiments/air_side_accuracy.py --duration 600 --out runs/air_side.md
    python experiments/air_side_accuracy.py --cases paper-test2/hydraulic/backstepping --ref80
    python experiments/air_side_accuracy.py --gradient   # the tuning-cost gradient, 5 s

``--gradient``: d J / d (log loop-gain scale) of the tuning-like cost of
``tests/test_solvers.py`` (settled RMS error + soft peak + P_sys / 400 W; forward mode, noise
on, 5 s of paper-test2 settled after 2.5 s, backstepping on the default plant), exact and
per-sample at the solver's sub-steps, exact at twice them.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxcool as jc  # noqa: E402
from jaxcool.setup import resolve  # noqa: E402

CASES = ",".join(f"{s}/hydraulic/{c}" for s in ("paper-test2", "paper-fig3", "cold-start",
                                                 "drive-cycle")
                 for c in ("backstepping", "pid", "pwm")) + "".join(
    f",paper-test2/hydraulic+valves/{c}" for c in ("backstepping", "pid"))  # fmt: skip
#: the issue's accuracy targets, and a tenth of them (the bar for a default, docs/solvers.md §6.4)
TARGETS = {"dT": 0.01, "deta": 0.01, "dP": 0.5, "dw": 0.01}


def run_pair(study, solver: str, m: int, air_side: str):
    cfg = jc.SimConfig(solver=solver, substeps=m, noise=True, air_side=air_side)
    scales = jnp.asarray([1.0, 0.0], jnp.asarray(study.params.C_e).dtype)

    def one(s):
        return jc.simulate(study.plant, study.controller, study.params, study.gains,
                           study.scenario, jax.random.PRNGKey(0), cfg, s)  # fmt: skip

    t0 = time.perf_counter()
    fn = jax.jit(jax.vmap(one)).lower(scales).compile()
    t1 = time.perf_counter()
    tr = jax.block_until_ready(fn(scales))
    return tr, t1 - t0, time.perf_counter() - t1


def compare(study, ref, tr, i: int) -> dict:
    mr, mc = jc.metrics(ref), jc.metrics(tr)
    scale = study.plant.state_scale(study.params)
    dw = 0.0
    for name in ("omega_p", "omega_f"):
        a, b = np.asarray(getattr(tr.state, name)[i]), np.asarray(getattr(ref.state, name)[i])
        floor = 0.01 * float(getattr(scale, name))
        dw = max(dw, float(np.max(np.abs(a - b) / np.maximum(np.abs(b), floor))))

    def rel(k):
        return 100.0 * float(mc[k][i] / mr[k][i] - 1.0)

    return dict(dT=float(np.max(np.abs(np.asarray(tr.T_e[i] - ref.T_e[i])))),
                deta=abs(float(mc["eta_ess_K"][i] - mr["eta_ess_K"][i])), dP=rel("p_sys_W"),
                dPmot=rel("p_motoring_W"), dPsup=rel("p_supply_W"), dw=dw,
                outcome=int(tr.outcome[i]), trust=float(tr.trust[i]))  # fmt: skip


def tenth_inside(r: dict) -> bool:
    """Whether a difference is at least 10x inside every accuracy target."""
    return (r["dT"] <= 0.1 * TARGETS["dT"] and r["deta"] <= 0.1 * TARGETS["deta"]
            and abs(r["dP"]) <= 0.1 * TARGETS["dP"] and r["dw"] <= 0.1 * TARGETS["dw"])  # fmt: skip


def tuning_gradient(solver: str, m: int, air_side: str) -> tuple[float, int]:
    """(d J / d log gain scale, outcome), as ``tests/test_solvers.py::_tuning_gradient``."""
    st = resolve("hydraulic", "backstepping", "bench", "paper-test2", duration=5.0)
    cfg = jc.SimConfig(noise=True, solver=solver, substeps=m, air_side=air_side)
    loop = [f.name for f in dataclasses.fields(st.gains)
            if f.name not in getattr(st.controller, "setpoints", ())]  # fmt: skip

    def cost(s):
        gains = dataclasses.replace(st.gains, **{n: getattr(st.gains, n) * jnp.exp(s)
                                                 for n in loop})  # fmt: skip
        tr = jc.simulate(st.plant, st.controller, st.params, gains, st.scenario,
                         jax.random.PRNGKey(0), cfg)  # fmt: skip
        mt = jc.metrics(tr)
        return mt["rms_error_settled_K"] + mt["soft_peak_K"] + 0.5 * mt["p_sys_W"] / 200.0, \
            tr.outcome

    _, dJ, outcome = jax.jit(lambda: jax.jvp(cost, (0.0,), (1.0,), has_aux=True))()
    return float(dJ), int(outcome)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0,
                    help="seconds of each scenario (its first ones; capped at its duration)")
    ap.add_argument("--cases", default=CASES)
    ap.add_argument("--solver", default="rk4:40", metavar="NAME:M")
    ap.add_argument("--ref80", action="store_true",
                    help="also the exact run at twice the sub-steps (the solver's own error)")
    ap.add_argument("--gradient", action="store_true", help="the tuning-cost gradient only")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    solver, m = a.solver.split(":")
    m = int(m)
    if a.gradient:
        g_ref, out_ref = tuning_gradient(solver, m, "exact")
        print(f"exact {solver}:{m}: dJ = {g_ref:.8g} (outcome {out_ref})", flush=True)
        for label, mm, mode in (("per-sample", m, "per-sample"), ("exact", 2 * m, "exact")):
            g, out = tuning_gradient(solver, mm, mode)
            print(f"{label} {solver}:{mm}: dJ = {g:.8g} (outcome {out}), "
                  f"{100 * (g / g_ref - 1):+.2e} % against exact {solver}:{m}", flush=True)
        return 0
    head = ("| case | noise | run | max\\|dT_e\\| K | \\|d eta\\| K | dP_sys % | dP_mot % | "
            "dP_sup % | strict dw | outcome (trust) | exact outcome (trust) | 10x inside |")
    lines = [f"{solver}:{m}, float64, bench, key 0, first {a.duration:g} s; against exact "
             f"{solver}:{m}", "", head, "|" + "---|" * 12]  # fmt: skip
    print("\n".join(lines), flush=True)
    for case in a.cases.split(","):
        scen, plant, ctrl = case.split("/")
        dur = min(a.duration, jc.get_scenario(scen).duration)
        try:
            study = resolve(plant, ctrl, "bench", scen, duration=dur)
        except ValueError as e:  # an invalid pairing (jaxcool.setup.check_compatible)
            print(f"{case}: skipped ({e})", flush=True)
            continue
        ref, c_ex, w_ex = run_pair(study, solver, m, "exact")
        runs = [("per-sample", run_pair(study, solver, m, "per-sample"))]
        if a.ref80:
            runs.append((f"exact {solver}:{2 * m}", run_pair(study, solver, 2 * m, "exact")))
        for label, (tr, c, w) in runs:
            for i, noise in ((0, "on"), (1, "off")):
                r = compare(study, ref, tr, i)
                line = (f"| {scen} {dur:g} s / {plant} / {ctrl} | {noise} | {label} | "
                        f"{r['dT']:.1e} | {r['deta']:.1e} | {r['dP']:+.1e} | {r['dPmot']:+.1e} | "
                        f"{r['dPsup']:+.1e} | {r['dw']:.1e} | {r['outcome']} ({r['trust']:.2g}) | "
                        f"{int(ref.outcome[i])} ({float(ref.trust[i]):.2g}) | "
                        f"{'yes' if tenth_inside(r) else 'NO'} |")  # fmt: skip
                print(line, flush=True)
                lines.append(line)
            print(f"  [{case} {label}: run {w:.1f} s (exact {w_ex:.1f} s), compile {c:.1f} s "
                  f"(exact {c_ex:.1f} s)]", flush=True)
    if a.out:
        Path(a.out).write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
