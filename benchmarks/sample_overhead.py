"""Per-sample cost outside the integrator (``docs/solvers.md`` §6.1): batch 1, paper-test2,
backstepping, hydraulic, noise on, float64. RK4 at one sub-step (four vector-field
evaluations) bounds what a control sample costs without its integration (controller, noise,
metrics accumulation, freeze checks); RK4-40 and ``implicit-euler:2`` are timed beside it,
with and without the trust check. Compile timed apart; each figure the fastest of
``--repeats`` runs.

    python benchmarks/sample_overhead.py --horizon 60
    python benchmarks/sample_overhead.py --cases rk4:40:1 --air-side exact --air-side per-sample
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
    for (solver, m, check), mode in ((c, md) for c in cases for md in (a.air_side or [None])):
        cfg = jc.SimConfig(solver=solver, substeps=m, noise=True, trust_check=check,
                           air_side=mode)  # fmt: skip

        def run(k, cfg=cfg):
            tr = jc.simulate(st.plant, st.controller, st.params, st.gains, st.scenario, k, cfg)
            return jc.metrics(tr)["p_sys_W"]

        t0 = time.perf_counter()
        exe = jax.jit(run).lower(key).compile()
        comp = time.perf_counter() - t0
        best = float("inf")
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(exe(key))
            best = min(best, time.perf_counter() - t0)
        n = jc._simulate.n_samples(st.scenario, cfg)
        print(f"{solver}:{m} trust_check={check} air_side={cfg.air_side}: {best:.3f} s per "
              f"{a.horizon:g} s "
              f"({best / n * 1e6:.1f} us/sample), compile {comp:.1f} s", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
