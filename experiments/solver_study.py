"""Solver study: every scenario x controller x plant x noise against the RK4-40 reference.

For each candidate (solver, sub-steps) it prints and writes (``--out``, markdown) max|dT_e| [K]
over the saved samples, |d eta_ess| [K], dP_sys [%], the max relative speed error (pointwise,
against max(|omega_ref|, 1 % of the rated speed)), the outcome and trust ratio of the
candidate's own trust check, its wall time per run and, apart, its compile time. Noise on and
off run as one vmapped batch of two (``noise_scale`` 1 and 0, the same key), so each
configuration compiles once per scenario.

    python experiments/solver_study.py --duration 60 --out experiments/results/solvers.md
    python experiments/solver_study.py --full --out runs/solvers-full.md   # ~15 min

``--full`` runs every scenario (paper-fig3 cut to its first 600 s, the others at --duration,
default 600 s), every controller and both hydraulic plants.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxcool as jc  # noqa: E402
from jaxcool.setup import resolve  # noqa: E402

REFERENCE = ("rk4", 40)
CANDIDATES = [("rk4", 20), ("rosenbrock-euler", 1), ("rosenbrock-euler", 2),
              ("rosenbrock-euler", 4), ("ros2", 1)]  # fmt: skip
TARGETS = {"dT": 0.01, "deta": 0.01, "dP": 0.5, "dw": 0.01}


def run_pair(study, solver: str, substeps: int) -> tuple[object, float, float]:
    """Noise on and off as one batch: (trajectory batch, compile s, run s)."""
    cfg = jc.SimConfig(solver=solver, substeps=substeps, noise=True)
    dtype = jnp.asarray(study.params.C_e).dtype
    scales = jnp.asarray([1.0, 0.0], dtype)
    key = jax.random.PRNGKey(0)

    def one(s):
        return jc.simulate(study.plant, study.controller, study.params, study.gains,
                           study.scenario, key, cfg, s)  # fmt: skip

    fn = jax.jit(jax.vmap(one))
    t0 = time.perf_counter()
    lowered = fn.lower(scales).compile()
    t1 = time.perf_counter()
    tr = jax.block_until_ready(lowered(scales))
    t2 = time.perf_counter()
    return tr, t1 - t0, (t2 - t1) / 2.0


def compare(study, ref, tr, i: int) -> dict[str, float]:
    mr, mc = jc.metrics(ref), jc.metrics(tr)
    scale = study.plant.state_scale(study.params)
    dw = 0.0
    for name in ("omega_p", "omega_f"):
        a = np.asarray(getattr(tr.state, name)[i])
        b = np.asarray(getattr(ref.state, name)[i])
        floor = 0.01 * float(getattr(scale, name))
        dw = max(dw, float(np.max(np.abs(a - b) / np.maximum(np.abs(b), floor))))
    return {
        "dT": float(np.max(np.abs(np.asarray(tr.T_e[i] - ref.T_e[i])))),
        "deta": abs(float(mc["eta_ess_K"][i] - mr["eta_ess_K"][i])),
        "dP": 100.0 * float(mc["p_sys_W"][i] / mr["p_sys_W"][i] - 1.0),
        "dw": dw,
        "outcome": int(tr.outcome[i]),
        "trust": float(tr.trust[i]),
    }


def passes(r: dict[str, float]) -> bool:
    return (r["dT"] <= TARGETS["dT"] and r["deta"] <= TARGETS["deta"]
            and abs(r["dP"]) <= TARGETS["dP"] and r["dw"] <= TARGETS["dw"])  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None, help="horizon [s] (default 600)")
    ap.add_argument("--scenarios", default="paper-test2,cold-start")
    ap.add_argument("--controllers", default="backstepping,pid")
    ap.add_argument("--plants", default="hydraulic,hydraulic+valves")
    ap.add_argument("--candidates", default=None,
                    help="solver:substeps,... (default: " +
                         ",".join(f"{s}:{m}" for s, m in CANDIDATES) + ")")  # fmt: skip
    ap.add_argument("--full", action="store_true", help="every scenario, controller and plant")
    ap.add_argument("--out", default=None, help="markdown table path")
    a = ap.parse_args(argv)
    scenarios = a.scenarios.split(",")
    controllers = a.controllers.split(",")
    if a.full:
        scenarios = ["paper-test2", "paper-fig3", "cold-start", "drive-cycle"]
        controllers = ["backstepping", "pid", "backstepping-paper"]
    cands = CANDIDATES
    if a.candidates:
        cands = [(c.split(":")[0], int(c.split(":")[1])) for c in a.candidates.split(",")]
    duration = a.duration if a.duration is not None else 600.0
    rows, verdict = [], {}
    for scen in scenarios:
        for plant in a.plants.split(","):
            for ctrl in controllers:
                study = resolve(plant, ctrl, "bench", scen, duration=duration)
                ref, c_ref, w_ref = run_pair(study, *REFERENCE)
                for i, noise in ((0, "on"), (1, "off")):
                    if int(ref.outcome[i]) != 0:
                        rows.append((scen, plant, ctrl, noise, "reference not sound: skipped"))
                        continue
                    rows.append((scen, plant, ctrl, noise,
                                 f"rk4:40 reference, {w_ref:.2f} s/run, compile {c_ref:.1f} s"))
                for solver, m in cands:
                    tr, c, w = run_pair(study, solver, m)
                    for i, noise in ((0, "on"), (1, "off")):
                        if int(ref.outcome[i]) != 0:
                            continue
                        r = compare(study, ref, tr, i)
                        ok = passes(r)
                        verdict.setdefault((plant, solver, m), []).append(ok)
                        rows.append((scen, plant, ctrl, noise, solver, m, r, w, c, ok))
                        print(f"{scen:12s} {plant:17s} {ctrl:18s} noise {noise:3s} "
                              f"{solver}:{m:<3d} dT {r['dT']:.1e} deta {r['deta']:.1e} "
                              f"dP {r['dP']:+.3f}% dw {r['dw']:.1e} out {r['outcome']} "
                              f"trust {r['trust']:.2g} run {w:.3f} s compile {c:.1f} s "
                              f"{'PASS' if ok else 'miss'}", flush=True)  # fmt: skip
    lines = ["# Solver study against RK4 at 0.125 ms (40 sub-steps per 5 ms sample)", "",
             "Command: `python " + " ".join(["experiments/solver_study.py"] +
                                            (argv if argv is not None else sys.argv[1:])) + "`",
             "", f"Horizon {duration:g} s, float64, bench parameters, key 0; noise on and off "
             "as one vmapped batch of 2 (run time is per run: batch time / 2). Targets: "
             "max|dT_e| <= 0.01 K, |d eta_ess| <= 0.01 K, |dP_sys| <= 0.5 %, max rel d omega "
             "<= 1 %. outcome: 0 sound, 3 untrusted (the trust check fired); trust: the "
             "largest trust-check ratio (<= 1 trusted).", "",
             "| scenario | plant | controller | noise | solver:sub | max dT_e [K] | d eta [K] "
             "| dP_sys [%] | max rel d omega | outcome | trust | run [s] | compile [s] | "
             "targets |", "|" + "---|" * 14]  # fmt: skip
    for row in rows:
        if len(row) == 5:
            lines.append(f"| {row[0]} | {row[1]} | {row[2]} | {row[3]} | {row[4]} |" + " |" * 9)
            continue
        scen, plant, ctrl, noise, solver, m, r, w, c, ok = row
        lines.append(f"| {scen} | {plant} | {ctrl} | {noise} | {solver}:{m} | {r['dT']:.1e} | "
                     f"{r['deta']:.1e} | {r['dP']:+.3f} | {r['dw']:.1e} | {r['outcome']} | "
                     f"{r['trust']:.2g} | {w:.3f} | {c:.1f} | {'pass' if ok else 'MISS'} |")
    lines += ["", "## Verdict per plant (every combination above)", "",
              "| plant | solver:sub | combinations passing |", "|---|---|---|"]
    for (plant, solver, m), oks in verdict.items():
        lines.append(f"| {plant} | {solver}:{m} | {sum(oks)}/{len(oks)} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
