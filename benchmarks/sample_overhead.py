"""Per-sample cost outside the integrator (``docs/solvers.md`` §6.1): batch 1, paper-test2,
backstepping, hydraulic, noise on, float64. RK4 at one sub-step (four vector-field
evaluations) bounds what a control sample costs without its integration (controller, noise,
metrics accumulation, freeze checks); RK4-40 and ``implicit-euler:2`` are timed beside it,
with and without the trust check. Compile timed apart; each figure the fastest of
``--repeats`` runs, the cases timed in alternation.

    python benchmarks/sample_overhead.py --horizon 60
    python benchmarks/sample_overhead.py --cases rk4:40:1 --air-side exact --air-side per-sample
    python benchmarks/sample_overhead.py --batch 64 --horizon 10 --cases rk4:40:1 \
        --air-side exact --air-side per-sample
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import jaxcool as jc  # noqa: E402
from jaxcool.setup import resolve  # noqa: E402

CASES = (("rk4", 40, True), ("rk4", 40, False), ("rk4", 1, False),
         ("implicit-euler", 2, True), ("implicit-euler", 2, False))  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch", type=int, default=1,
                    help="noise keys per call (jit(vmap(simulate)) when > 1)")
    ap.add_argument("--cases", default=None, metavar="SOLVER:M:CHECK,...",
                    help="a subset of the cases, e.g. rk4:40:1 (CHECK 1: trust check on)")
    ap.add_argument("--air-side", action="append", default=None, metavar="MODE",
                    help="SimConfig(air_side=MODE), repeatable: each case once per mode "
                         "(default: the plant's own)")  # fmt: skip
    a = ap.parse_args(argv)
    cases = CASES
    if a.cases:
        cases = [(s, int(m), c == "1") for s, m, c in (x.split(":") for x in a.cases.split(","))]
    st = resolve("hydraulic", "backstepping", "bench", "paper-test2", duration=a.horizon)
    key = jax.random.PRNGKey(0)
    if a.batch > 1:
        key = jax.random.split(key, a.batch)
    compiled = []
    for (solver, m, check), mode in ((c, md) for c in cases for md in (a.air_side or [None])):
        cfg = jc.SimConfig(solver=solver, substeps=m, noise=True, trust_check=check,
                           air_side=mode)  # fmt: skip

        def run(k, cfg=cfg):
            tr = jc.simulate(st.plant, st.controller, st.params, st.gains, st.scenario, k, cfg)
            return jc.metrics(tr)["p_sys_W"]

        t0 = time.perf_counter()
        exe = jax.jit(jax.vmap(run) if a.batch > 1 else run).lower(key).compile()
        compiled.append((f"{solver}:{m} trust_check={check} air_side={cfg.air_side}", exe,
                         time.perf_counter() - t0, jc._simulate.n_samples(st.scenario, cfg)))
    # timed in alternation, so a change of the shared machine's load reaches every case alike
    best = [float("inf")] * len(compiled)
    for _ in range(a.repeats):
        for i, (_, exe, _, _) in enumerate(compiled):
            t0 = time.perf_counter()
            jax.block_until_ready(exe(key))
            best[i] = min(best[i], time.perf_counter() - t0)
    for (label, _, comp, n), b in zip(compiled, best, strict=True):
        print(f"{label}: {b:.3f} s per {a.batch} x {a.horizon:g} s "
              f"({b / (n * a.batch) * 1e6:.2f} us/sample, "
              f"{b / best[0]:.2f} x the first), compile {comp:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
