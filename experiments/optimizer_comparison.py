"""Optimisers at an equal wall-clock budget on one tuning cost:

    python experiments/optimizer_comparison.py --budget 150 --out experiments/results/tuning

L-BFGS (optax, zoom line search) and Adam (the tuner's own steps, forward-mode gradients)
against Nelder-Mead (SciPy), CMA-ES (the ``cma`` package, extra ``compare``) and random search,
on two problems built by the tuner from one config each (``PROBLEMS``):

- ``4gain``: K_e, K_r, K_p, K_f of the corrected backstepping law;
- ``full``: every loop gain of that law that is > 0 by default, the two set-points (T_vro,
  omega_po, scaled sigmoids in their physical bounds), the temperature filter tau_T, the
  target rate limits and the thermal integral gain K_Ie: 15 parameters.

Both on a 120 s cut of paper-test2 (settled after 30 s), the bench plant's default sensors and
loads, sensor noise on, the cost of the bundled paper-test2 config. Every
method minimises the same deterministic function: J(theta) on the same 2 noise realisations
(``noise.resample = false``), in the tuner's coordinates (log gains, logits of the bounded
parameters), from the same start. Each method gets ``--budget`` seconds of wall clock after its
functions are compiled (compile time is reported apart); a step or batch that starts inside the
budget is allowed to finish. The best point each method evaluated is then re-evaluated on 4
held-out noise realisations (keys never used in the search).

Writes ``optimizers.json``, ``optimizers.md`` and ``optimizers.png`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxcool.io.files import write_json  # noqa: E402
from jaxcool.tuning import build, evaluate, initial_state, parse_config  # noqa: E402

SCENARIO = {"name": "paper-test2", "duration": 120.0, "settle": 30.0}
#: The bundled tuning/paper-test2-backstepping.toml's cost (the issue's comparison used it).
COST = {"rms": 1.0, "peak": 1.0, "peak_tau_K": 0.05, "power": 0.5, "P_ref_W": 200.0,
        "e_ref_K": 1.0}  # fmt: skip
FULL_INITIAL = {"tau_T": 0.2, "rate_p": 500.0, "rate_f": 2000.0, "K_Ie": 60.0}
PROBLEMS = {
    "4gain": {"tune": ["K_e", "K_r", "K_p", "K_f"]},
    "full": {"tune": ["K_e", "K_r", "K_p", "K_f", "K_Pp", "K_Pf", "K_Ip", "K_If", "K_IPf",
                      "tau_T", "rate_p", "rate_f", "K_Ie", "T_vro", "omega_po"],
             "initial": FULL_INITIAL},
}  # fmt: skip
#: Gradient mode per problem: forward for 4 gains (3.4 runs per gradient at 600 s,
#: results/tuning/report.md), reverse for 15 (5.5 runs, where forward grows with the count).
GRADIENT = {"4gain": "forward", "full": "reverse"}
#: L-BFGS's line search: at most 6 trials (each a cost and its gradient), so one step cannot
#: eat the budget.
LBFGS = {"name": "lbfgs", "options": {"max_linesearch_steps": 6}}
ADAM = {"name": "adam", "learning_rate": 0.15, "clip_norm": 1.0}
#: Batch of the population methods (CMA-ES, random search): one vmapped evaluation.
POP = 8
#: Held-out evaluation keys (the search uses PRNGKey(seed) with seed 0).
HELD_OUT = (10_000, 10_001)


def config(problem: str, optimizer: dict) -> dict:
    return {"run": {"controller": "backstepping", "seed": 0, "iterations": 10_000,
                    "gradient": GRADIENT[problem]},
            "scenario": [dict(SCENARIO)], "cost": dict(COST),
            "noise": {"enabled": True, "keys": 2, "resample": False},
            "gains": dict(PROBLEMS[problem]), "optimizer": optimizer}  # fmt: skip


class Clock:
    """Best-so-far trace against wall time since ``start``; ``over`` once the budget (seconds)
    or ``max_evals`` (cost evaluations) is spent."""

    def __init__(self, budget: float, max_evals: float = np.inf) -> None:
        self.budget, self.trace, self.best_J, self.best_x, self.evals = budget, [], np.inf, None, 0
        self.max_evals = max_evals
        self.t0 = time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def over(self) -> bool:
        return self.elapsed() >= self.budget or self.evals >= self.max_evals

    def add(self, xs: np.ndarray, Js: np.ndarray, sims: float) -> None:
        self.evals += sims
        for x, J in zip(xs, Js, strict=True):
            if np.isfinite(J) and J < self.best_J:
                self.best_J, self.best_x = float(J), np.array(x)
        self.trace.append({"t_s": self.elapsed(), "best_J": self.best_J, "sims": self.evals})


def batch_fn(setup, n: int):
    """thetas [n, p] -> J [n] on the search keys (PRNGKey(seed): what the tuner's steps use)."""
    w = jax.tree_util.tree_map(lambda x: jnp.repeat(x[:1], n, axis=0), setup.weights)

    def f(xs: np.ndarray) -> np.ndarray:
        J, _ = evaluate(setup.problem, jnp.asarray(xs), w, setup.seed_key, setup.data)
        return np.asarray(J)

    return f


def multi_start(base, problem: str) -> dict:
    """Adam's config with ``POP`` starts: the common start x0 and ``POP - 1`` draws from
    random search's box (x0 +- 2 in every coordinate, its own seed), as gain values."""
    x0 = np.asarray(base.theta0[0])
    draws = x0 + np.random.default_rng(1).uniform(-2.0, 2.0, (POP - 1, len(x0)))
    cfg = config(problem, ADAM)
    cfg["gains"] = {**cfg["gains"], "starts": [base.values(x) for x in draws]}
    return cfg


def run_tuner(setup, budget: float) -> tuple[Clock, float]:
    """The tuner's jitted step (Adam or L-BFGS) until the budget is spent."""
    st = initial_state(setup)
    t0 = time.perf_counter()
    st1, info = setup.step(st, setup.weights, setup.seed_key, setup.data)  # compile
    jax.block_until_ready(st1)
    compile_s = time.perf_counter() - t0
    clock = Clock(budget)
    while not clock.over():
        st, info = setup.step(st, setup.weights, setup.seed_key, setup.data)
        jax.block_until_ready(st)
        # J at the point the step started from, and the cost and gradient evaluations the step
        # ran: 1, plus for L-BFGS one per line-search trial (the zoom loop's iteration count)
        # (the search's own count: a refused search's state restarts with none counted)
        trials = int(np.asarray(info["trials"])[0]) if "trials" in info else 0
        runs = np.asarray(info["J"]).shape[0]  # a multi-start step evaluates every start
        clock.add(np.asarray(info["theta"]), np.where(np.asarray(info["ok"]),
                                                      np.asarray(info["J"]), np.inf),
                  runs * (1.0 + trials))  # fmt: skip
        if "lr" in info:  # the step length L-BFGS's line search chose, and its trials
            clock.trace[-1].update(line_search_step=float(np.asarray(info["lr"])[0]),
                                   line_search_trials=trials)
    return clock, compile_s


def run_nelder_mead(f1, x0: np.ndarray, budget: float, max_evals: float = np.inf) -> Clock:
    import scipy.optimize as so

    clock = Clock(budget, max_evals)

    class Spent(Exception):
        pass

    def fn(x: np.ndarray) -> float:
        if clock.over():
            raise Spent
        J = float(f1(x[None])[0])
        clock.add(x[None], np.array([J]), 1.0)
        return J if np.isfinite(J) else 1e3

    simplex = np.vstack([x0] + [x0 + 0.5 * np.eye(len(x0))[i] for i in range(len(x0))])
    try:
        so.minimize(fn, x0, method="Nelder-Mead",
                    options={"maxfev": 10**9, "initial_simplex": simplex, "xatol": 1e-6,
                             "fatol": 1e-9})  # fmt: skip
    except Spent:
        pass
    return clock


def run_cma(fP, x0: np.ndarray, budget: float, max_evals: float = np.inf) -> Clock:
    import cma

    clock = Clock(budget, max_evals)
    es = cma.CMAEvolutionStrategy(list(x0), 0.5, {"popsize": POP, "seed": 1, "verbose": -9})
    while not clock.over() and not es.stop():
        xs = np.array(es.ask())
        J = fP(xs)
        clock.add(xs, J, float(POP))
        es.tell(list(xs), [float(j) if np.isfinite(j) else 1e3 for j in J])
    return clock


def run_random(fP, x0: np.ndarray, budget: float) -> Clock:
    """Uniform in x0 +- 2 in every coordinate (log gains: a factor e^2 ~ 7.4 either way;
    logits: most of each bounded range)."""
    rng = np.random.default_rng(0)
    clock = Clock(budget)
    while not clock.over():
        xs = x0 + rng.uniform(-2.0, 2.0, (POP, len(x0)))
        clock.add(xs, fP(xs), float(POP))
    return clock


def held_out(setup, x: np.ndarray) -> dict:
    """Mean J and metrics of ``x`` over the held-out keys (2 realisations each)."""
    w = jax.tree_util.tree_map(lambda a: a[:1], setup.weights)
    Js, ms = [], []
    for s in HELD_OUT:
        J, aux = evaluate(setup.problem, jnp.asarray(x)[None], w, jax.random.PRNGKey(s),
                          setup.data)  # fmt: skip
        Js.append(float(J[0]))
        ms.append({k: float(np.asarray(v)[0]) for k, v in aux["scenarios"][0].items()})
    keys = ("eta_ess_K", "rms_error_settled_K", "p_sys_W", "saturation_fraction",
            "valve_travel_f_per_s", "valve_travel_p_per_s")  # fmt: skip
    return {"J": float(np.mean(Js)), **{k: float(np.mean([m[k] for m in ms])) for k in keys}}


def compare(problem: str, budget: float, methods: tuple[str, ...]) -> dict:
    out: dict = {"parameters": PROBLEMS[problem]["tune"], "methods": {}}
    base = build(parse_config(config(problem, ADAM)))
    x0 = np.asarray(base.theta0[0])
    f1, fP = batch_fn(base, 1), batch_fn(base, POP)
    population = {"cma_es", "random"} & set(methods)
    t0 = time.perf_counter()
    J0 = float(f1(x0[None])[0])
    out["compile_evaluate_s"] = time.perf_counter() - t0
    out["J_initial"] = J0
    out["initial"] = {"gains": base.values(x0), "held_out": held_out(base, x0)}
    t0 = time.perf_counter()
    f1(x0[None])
    out["t_one_run_s"] = time.perf_counter() - t0
    if population:
        fP(np.tile(x0, (POP, 1)))  # compile
        t0 = time.perf_counter()
        fP(np.tile(x0, (POP, 1)))
        out[f"t_batch_{POP}_s"] = time.perf_counter() - t0
    for m in methods:
        print(f"[{problem}] {m} ...", file=sys.stderr, flush=True)
        compile_s = 0.0
        try:
            if m == "adam":
                clock, compile_s = run_tuner(base, budget)
            elif m == "lbfgs":
                setup = build(parse_config(config(problem, LBFGS)))
                clock, compile_s = run_tuner(setup, budget)
            elif m == "adam8":  # the tuner's batched multi-start: POP starts, one vmapped step
                clock, compile_s = run_tuner(build(parse_config(multi_start(base, problem))),
                                             budget)  # fmt: skip
            elif m == "nelder_mead":
                clock = run_nelder_mead(f1, x0, budget)
            elif m == "cma_es":
                clock = run_cma(fP, x0, budget)
            else:
                clock = run_random(fP, x0, budget)
        except Exception as e:  # one method's failure must not lose the others' results
            print(f"[{problem}] {m} FAILED: {e!r}", file=sys.stderr, flush=True)
            out["methods"][m] = {"error": repr(e)}
            continue
        x = clock.best_x if clock.best_x is not None else x0
        out["methods"][m] = {"J_search": clock.best_J, "wall_s": clock.elapsed(),
                             "compile_s": compile_s, "evaluations": clock.evals,
                             "steps_or_batches": len(clock.trace), "trace": clock.trace,
                             "gains": base.values(x), "held_out": held_out(base, x)}  # fmt: skip
        print(f"[{problem}] {m}: J_search {clock.best_J:.4f}, held-out "
              f"{out['methods'][m]['held_out']['J']:.4f}", file=sys.stderr, flush=True)
    return out


LABELS = {"lbfgs": "L-BFGS (zoom line search)", "adam": "Adam",
          "adam8": f"Adam, {POP} starts (one vmapped batch)", "nelder_mead": "Nelder-Mead",
          "cma_es": f"CMA-ES (popsize {POP})", "random": f"random search (batches of {POP})"}  # fmt: skip


def report(res: dict, out: Path, command: str) -> None:
    lines = ["# Optimisers at an equal wall-clock budget", "",
             f"    {command}", "",
             f"Machine: {res['machine']}; the budget (below, per problem) is wall clock per "
             "method after compilation. A cut of paper-test2 (horizon below, settled after a "
             "quarter of it), "
             "bench plant, noise on; cost " + ", ".join(f"{k} = {v}" for k, v in COST.items())
             + "; the same 2 noise realisations for every method during the search "
             "(`noise.resample = false`), then the best point of each on 4 held-out "
             "realisations. `evaluations` counts cost evaluations for the derivative-free "
             "methods and cost-and-gradient evaluations for Adam and L-BFGS (an Adam step is "
             "one; an L-BFGS step one plus one per line-search trial); `steps` counts tuner "
             "steps or evaluated batches; `wall` is the time a method used (a step or batch "
             "that starts inside the budget finishes, so a slow step overruns it).", ""]  # fmt: skip
    for p, r in res["problems"].items():
        lines += [f"## {p}: {len(r['parameters'])} parameters, "
                  f"{r.get('budget_s', res['budget_s']):g} s per method", "",
                  f"{', '.join(r['parameters'])}. Horizon {r.get('duration_s', 120):g} s. One "
                  f"run {r['t_one_run_s']:.1f} s"
                  + (f", a batch of {POP} {r[f't_batch_{POP}_s']:.1f} s" if f"t_batch_{POP}_s" in r
                     else "") + f". Initial J {r['J_initial']:.4f} "
                  f"(held out {r['initial']['held_out']['J']:.4f}).", "",
                  "| method | J (search keys) | J (held out) | \\|eta_ess\\| [K] | P_sys [W] | "
                  "fan valve [strokes/s] | at a clip | evaluations | steps | wall [s] | "
                  "s per evaluation | compile [s] |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        failed = {m: v for m, v in r["methods"].items() if "error" in v}
        ranked = sorted(((m, v) for m, v in r["methods"].items() if m not in failed),
                        key=lambda kv: kv[1]["held_out"]["J"])  # fmt: skip
        for m, v in failed.items():
            lines.append(f"| {LABELS[m]} | failed: {v['error']} | | | | | | | | | | |")
        for m, v in ranked:
            h = v["held_out"]
            lines.append(f"| {LABELS[m]} | {v['J_search']:.4f} | {h['J']:.4f} | "
                         f"{h['eta_ess_K']:.3f} | {h['p_sys_W']:.1f} | "
                         f"{h['valve_travel_f_per_s']:.2f} | {100 * h['saturation_fraction']:.0f} % | "
                         f"{v['evaluations']:g} | {v['steps_or_batches']} | {v['wall_s']:.0f} | "
                         f"{v['wall_s'] / max(v['evaluations'], 1):.2f} | {v['compile_s']:.0f} |")  # fmt: skip
        h = r["initial"]["held_out"]
        lines += [f"| (initial) | {r['J_initial']:.4f} | {h['J']:.4f} | {h['eta_ess_K']:.3f} | "
                  f"{h['p_sys_W']:.1f} | {h['valve_travel_f_per_s']:.2f} | "
                  f"{100 * h['saturation_fraction']:.0f} % | | | | | |", ""]  # fmt: skip
        ls = r["methods"].get("lbfgs", {}).get("trace", [])
        if ls:
            lines.append("L-BFGS line-search trials per step: "
                         + ", ".join(str(x.get("line_search_trials", "?")) for x in ls) + ".")
        if "load_average_end" in r:
            lines.append("Load average (1, 5, 15 min) when this problem ended: "
                         + ", ".join(f"{x:.1f}" for x in r["load_average_end"]) + ".")
        lines.append("")
    (out / "optimizers.md").write_text("\n".join(lines) + "\n")


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    probs = list(res["problems"])
    fig, axes = plt.subplots(1, len(probs), figsize=(5.5 * len(probs), 4), squeeze=False)
    for ax, p in zip(axes[0], probs, strict=True):
        for m, v in res["problems"][p]["methods"].items():
            if "error" in v:
                continue
            tr = [x for x in v["trace"] if np.isfinite(x["best_J"])]
            ax.step([x["t_s"] for x in tr], [x["best_J"] for x in tr], where="post", label=LABELS[m])
        ax.set_title(f"{p} ({len(res['problems'][p]['parameters'])} parameters)")
        ax.set_xlabel("wall time after compilation [s]")
        ax.set_ylabel("best J so far (search keys)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=float, default=150.0, help="seconds per method and problem")
    ap.add_argument("--problems", default="4gain,full")
    ap.add_argument("--methods", default="lbfgs,adam,nelder_mead,cma_es,random")
    ap.add_argument("--out", type=Path, default=Path("experiments/results/tuning"))
    ap.add_argument("--duration", type=float, default=SCENARIO["duration"],
                    help="horizon of the paper-test2 cut [s] (settled after a quarter of it)")
    ap.add_argument("--report-only", action="store_true",
                    help="rewrite optimizers.md and .png from the --out folder's optimizers.json")
    ap.add_argument("--append", action="store_true",
                    help="add these problems (or, for a problem it holds, these methods) to "
                         "the --out folder's optimizers.json")
    a = ap.parse_args()
    if a.report_only:
        res = json.loads((a.out / "optimizers.json").read_text())
        report(res, a.out, res["command"])
        plot(res, a.out / "optimizers.png")
        return 0
    a.out.mkdir(parents=True, exist_ok=True)
    command = "python experiments/optimizer_comparison.py " + " ".join(sys.argv[1:])
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    machine = (f"{platform.machine()}, {jax.devices()[0].platform}, {os.cpu_count()} cores "
               f"shared with other jobs (load average {load} at the start)")  # fmt: skip
    res = {"command": command, "budget_s": a.budget, "machine": machine, "problems": {}}
    if a.append:
        res = json.loads((a.out / "optimizers.json").read_text())
        res["command"] += f"; then {command}"
    SCENARIO.update(duration=a.duration, settle=a.duration / 4)
    for p in a.problems.split(","):
        new = compare(p, a.budget, tuple(a.methods.split(",")))
        new.update(budget_s=a.budget, duration_s=a.duration,
                   load_average_end=list(os.getloadavg()))
        if a.append and p in res["problems"]:  # these methods join the problem's others,
            # whose timings (one run, a batch) and load stay in the problem's header
            new = {**res["problems"][p],
                   "methods": {**res["problems"][p]["methods"], **new["methods"]}}  # fmt: skip
        res["problems"][p] = new
        write_json(a.out / "optimizers.json", res)
    report(res, a.out, res["command"])
    plot(res, a.out / "optimizers.png")
    print(json.dumps({p: {m: v.get("held_out", v).get("J") for m, v in r["methods"].items()}
                      for p, r in res["problems"].items()}, indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
