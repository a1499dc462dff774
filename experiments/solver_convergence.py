"""Is the RK4-40 reference converged, and how far is each candidate from the finest one?

For each case (scenario x plant x controller) runs every configuration with the trajectory kept
at every control sample (``save_every=1``, trust check off: neither changes a value), noise on
and off as one vmapped batch of two (``noise_scale`` 1 and 0, key 0), and compares each against
the finest reference (the last of ``--refs``). Speed errors are reported three ways
(``docs/solvers.md`` §5):

- ``dw_strict``: max over the saved points of the default decimation (every 20th sample) of
  |d omega| / max(|omega_ref|, 1 % rated): the issue's figure;
- ``dw_all``: the same over every control sample;
- ``dw_mean``: the same on the 0.1 s moving mean (20 samples) of each speed;
- ``dw_rms``: RMS over the run of d omega / rated speed.

The power figures: ``dP`` (P_sys, Remark 3), ``dPmot`` (p_motoring_W) and ``dPsup``
(p_supply_W), each relative to the reference.

Candidates run with the trust check on every sample (``save_every=1``: each sample is its own
block), a stricter check than the default one sample in 20; ``out``/``trust``/``first_bad``
are its outcome, largest ratio (and the motoring powers' apart, docs/solvers.md §4) and first
flagged sample.

A candidate ``solver:m+p`` runs with C_e changed by ``PERTURB`` (1e-9 relative): how far a
perturbation far below any solver error moves the run, i.e. whether the pointwise comparison is
well posed at all (a loop that amplifies it to the solver's difference is sensitive, and only
its statistics can be compared).

    python experiments/solver_convergence.py --duration 60 --out runs/conv.md
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxcool as jc  # noqa: E402
from jaxcool.setup import resolve  # noqa: E402

TARGETS = {"dT": 0.01, "deta": 0.01, "dP": 0.5, "dw": 0.01}


#: relative change of C_e for the sensitivity runs (``solver:m+p``): far below any solver error
PERTURB = 1.0e-9


def run_pair(study, solver: str, m: int, perturbed: bool = False, trust: bool = False):
    if perturbed:
        study = dataclasses.replace(
            study, params=dataclasses.replace(study.params, C_e=study.params.C_e * (1.0 + PERTURB))
        )
    cfg = jc.SimConfig(solver=solver, substeps=m, noise=True, save_every=1, trust_check=trust)
    dtype = jnp.asarray(study.params.C_e).dtype
    scales = jnp.asarray([1.0, 0.0], dtype)
    key = jax.random.PRNGKey(0)

    def one(s):
        return jc.simulate(study.plant, study.controller, study.params, study.gains,
                           study.scenario, key, cfg, s)  # fmt: skip

    t0 = time.perf_counter()
    fn = jax.jit(jax.vmap(one)).lower(scales).compile()
    t1 = time.perf_counter()
    tr = jax.block_until_ready(fn(scales))
    return tr, t1 - t0, (time.perf_counter() - t1) / 2


def moving_mean(x: np.ndarray, w: int = 20) -> np.ndarray:
    c = np.cumsum(np.concatenate([[0.0], x]))
    return (c[w:] - c[:-w]) / w


def compare(study, ref, tr, i: int) -> dict:
    mr, mc = jc.metrics(ref), jc.metrics(tr)
    scale = study.plant.state_scale(study.params)
    out = {"dw_strict": 0.0, "dw_all": 0.0, "dw_mean": 0.0, "dw_rms": 0.0}
    for name in ("omega_p", "omega_f"):
        a = np.asarray(getattr(tr.state, name)[i])
        b = np.asarray(getattr(ref.state, name)[i])
        rated = float(getattr(scale, name))
        floor = 0.01 * rated
        rel = np.abs(a - b) / np.maximum(np.abs(b), floor)
        ma, mb = moving_mean(a), moving_mean(b)
        out["dw_strict"] = max(out["dw_strict"], float(np.max(rel[::20])))
        out["dw_all"] = max(out["dw_all"], float(np.max(rel)))
        out["dw_mean"] = max(
            out["dw_mean"], float(np.max(np.abs(ma - mb) / np.maximum(np.abs(mb), floor)))
        )
        out["dw_rms"] = max(out["dw_rms"], float(np.sqrt(np.mean((a - b) ** 2)) / rated))
        where = int(np.argmax(rel[::20])) * 20
        if float(np.max(rel[::20])) >= out["dw_strict"]:
            out["dw_at"] = f"{name}@{where * 5e-3:.1f}s ref {b[where]:.2f}"
    out.update(
        dT=float(np.max(np.abs(np.asarray(tr.T_e[i] - ref.T_e[i])))),
        deta=abs(float(mc["eta_ess_K"][i] - mr["eta_ess_K"][i])),
        dP=100.0 * float(mc["p_sys_W"][i] / mr["p_sys_W"][i] - 1.0),
        dPmot=100.0 * float(mc["p_motoring_W"][i] / mr["p_motoring_W"][i] - 1.0),
        dPsup=100.0 * float(mc["p_supply_W"][i] / mr["p_supply_W"][i] - 1.0),
        outcome=int(tr.outcome[i]),
        trust=float(tr.trust[i]),
        trust_mot=float(tr.trust_motoring[i]),
        first_bad=int(tr.first_bad[i]),
    )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument(
        "--cases",
        default="paper-test2/hydraulic/backstepping,"
        "paper-test2/hydraulic/pid,paper-test2/hydraulic+valves/backstepping,"
        "paper-test2/hydraulic+valves/pid",
    )
    ap.add_argument("--refs", default="rk4:40,rk4:80,rk4:160")
    ap.add_argument(
        "--candidates",
        default="rk4:20,rosenbrock-euler:1,rosenbrock-euler:2,exp-euler:1,exp-euler:2",
    )
    ap.add_argument("--plant-candidates", default="",
                    help="per-plant candidate lists replacing --candidates, e.g. "
                         "'hydraulic+valves=rk4:20;paper=rk4:1,rk4:2'")  # fmt: skip
    ap.add_argument("--load", default=None, choices=("constant", "quadratic"),
                    help="the load-torque model (default: the parameter set's own)")  # fmt: skip
    ap.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                    help="a parameter override, e.g. sensor.tau_T=0 (repeatable)")  # fmt: skip
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)

    def parse(s: str) -> list[tuple]:
        out = []
        for c in filter(None, s.split(",")):
            name, m = c.split(":")
            out.append((name, int(m.rstrip("+p")), True) if m.endswith("+p") else (name, int(m)))
        return out

    refs, cands = parse(a.refs), parse(a.candidates)
    overrides = {k: float(v) for k, v in (kv.split("=", 1) for kv in a.set)}
    per_plant = dict(kv.split("=") for kv in filter(None, a.plant_candidates.split(";")))
    lines = [
        f"Horizon {a.duration:g} s, float64, bench, key 0; against {refs[-1][0]}:"
        f"{refs[-1][1]}. Columns: max|dT_e| K, |d eta| K, dP_sys %, dP_motoring %, "
        "dP_supply %, dw strict / all samples / 0.1 s mean / rms (fractions), outcome, run s, "
        "compile s",
        "",
    ]
    for case in a.cases.split(","):
        scen, plant, ctrl = case.split("/")
        try:
            study = resolve(plant, ctrl, "bench", scen, duration=a.duration, load=a.load,
                            overrides=overrides)  # fmt: skip
        except ValueError as e:  # an invalid pairing (jaxcool.setup.check_compatible)
            print(f"{case}: skipped ({e})", flush=True)
            continue
        runs = {}
        for cfg in refs[::-1]:
            runs[cfg] = run_pair(study, *cfg)
        plant_cands = parse(per_plant[plant]) if plant in per_plant else cands
        for cfg in plant_cands:  # with the trust check on every sample (it changes no value)
            runs[cfg] = run_pair(study, *cfg[:2], perturbed=len(cfg) > 2, trust=True)
        fine = runs[refs[-1]][0]
        for cfg in refs[:-1][::-1] + plant_cands:
            tr, c, w = runs[cfg]
            for i, noise in ((0, "on"), (1, "off")):
                r = compare(study, fine, tr, i)
                line = (
                    f"{scen:12s} {plant:17s} {ctrl:18s} noise {noise:3s} "
                    f"{cfg[0]}:{cfg[1]}{'+p' if len(cfg) > 2 else '':<3s} dT {r['dT']:.1e} deta {r['deta']:.1e} "
                    f"dP {r['dP']:+.3f}% dPmot {r['dPmot']:+.3f}% dPsup {r['dPsup']:+.3f}% "
                    f"dw {r['dw_strict']:.1e}/{r['dw_all']:.1e}/"
                    f"{r['dw_mean']:.1e}/{r['dw_rms']:.1e} [{r.get('dw_at', '')}] "
                    f"out {r['outcome']} trust {r['trust']:.2g} (motoring {r['trust_mot']:.2g}) "
                    f"first_bad {r['first_bad']} "
                    f"run {w:.2f} compile {c:.1f}"
                )
                print(line, flush=True)
                lines.append(line)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
