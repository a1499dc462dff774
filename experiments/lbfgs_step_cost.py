"""What one L-BFGS step of the tuner costs, against one Adam step, on a short cut of the
optimiser comparison's 4-gain problem (``optimizer_comparison.py``'s config):

    python experiments/lbfgs_step_cost.py --duration 10 --steps 3

Prints, for the Adam and the L-BFGS step: the trace-and-lower and the XLA compile time (wall
and CPU) and the size of the lowered program; then, for each L-BFGS step, whether the step's
jit cache grew (a recompile), and for each line-search trial its cost-and-gradient time inside
the compiled step (host callbacks before and after it) beside the same point's time in the
standalone jitted cost and gradient, run right after the step. CPU time (the process's, all
threads) is printed beside wall time because the machine is shared: CPU time moves less with
the other jobs' load.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxcool.tuning._optimize as _optimize  # noqa: E402
from jaxcool.tuning import build, initial_state, parse_config, value_and_grad  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import optimizer_comparison as oc  # noqa: E402

ADAM = {"name": "adam", "learning_rate": 0.15, "clip_norm": 1.0}


def clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def since(t: tuple[float, float]) -> tuple[float, float]:
    return time.perf_counter() - t[0], time.process_time() - t[1]


TRIALS: list[dict] = []


def _start(theta: np.ndarray) -> np.ndarray:
    TRIALS.append({"theta": np.array(theta), "t": clock()})
    return theta


def _end(J: np.ndarray) -> np.ndarray:
    TRIALS[-1].update(J=float(J), cost=since(TRIALS[-1]["t"]))
    return J


def timed_cost_function(problem: Any, mode: str, weights: Any, key: Any, data: Any) -> Any:
    """The library's line-search cost function with a host callback before and after each
    trial's cost and gradient (the callbacks' data dependence orders them around it)."""
    J0 = _library_cost_function(problem, mode, weights, key, data)

    @jax.custom_vjp
    def J(theta: Any) -> Any:
        return J0(theta)

    def fwd(theta: Any) -> tuple[Any, Any]:
        theta = jax.pure_callback(_start, jax.ShapeDtypeStruct(theta.shape, theta.dtype), theta)
        v, g = jax.value_and_grad(J0)(theta)
        v = jax.pure_callback(_end, jax.ShapeDtypeStruct(v.shape, v.dtype), v)
        return v, g

    J.defvjp(fwd, lambda g, ct: (ct * g,))
    return J


_library_cost_function = _optimize.cost_function


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="horizon of the cut [s]")
    ap.add_argument("--steps", type=int, default=3, help="L-BFGS steps timed after the first")
    a = ap.parse_args()
    oc.SCENARIO.update(duration=a.duration, settle=a.duration / 4)
    _optimize.cost_function = timed_cost_function  # before build: the step is traced with it
    for name, opt in (("adam", ADAM), ("lbfgs", oc.LBFGS)):
        setup = build(parse_config(oc.config("4gain", opt)))
        st = initial_state(setup)
        args = (st, setup.weights, setup.seed_key, setup.data, setup.step.keywords["lr_scale"])
        t = clock()
        text = setup.step.func.lower(*args).as_text()
        tl = since(t)
        t = clock()  # the call reuses the trace and lowering: XLA's compile and one step
        jax.block_until_ready(setup.step(st, setup.weights, setup.seed_key, setup.data))
        tc = since(t)
        print(f"{name}: trace+lower {tl[0]:.1f} s wall {tl[1]:.1f} s CPU; first call (XLA "
              f"compile and one step) {tc[0]:.1f} s wall {tc[1]:.1f} s CPU; lowered program "
              f"{len(text)} characters, {text.count('stablehlo.while')} while loops",
              flush=True)  # fmt: skip
    vg = jax.jit(value_and_grad(setup.problem, "forward"))
    w0 = jax.tree_util.tree_map(lambda x: x[0], setup.weights)
    jax.block_until_ready(vg(setup.theta0[0], w0, setup.seed_key, setup.data))  # compile
    st = initial_state(setup)
    TRIALS.clear()
    for i in range(a.steps + 1):
        n0, size0 = len(TRIALS), setup.step.func._cache_size()
        t = clock()
        st, info = setup.step(st, setup.weights, setup.seed_key, setup.data)
        jax.block_until_ready(st)
        ts = since(t)
        trials = int(np.asarray(info["trials"])[0])  # the search's, refused or not
        uphill = bool(np.asarray(info["uphill"])[0])
        print(f"step {i}: {ts[0]:.1f} s wall {ts[1]:.1f} s CPU, J at its start "
              f"{float(np.asarray(info['J'])[0]):.4f}, {trials} line-search trials "
              f"({len(TRIALS) - n0} timed), "
              f"{'refused (no trial below J: the run stays, memory reset)' if uphill else 'taken'}"
              f", jit cache {size0} -> "
              f"{setup.step.func._cache_size()}", flush=True)  # fmt: skip
        for tr in TRIALS[n0:]:
            t = clock()
            jax.block_until_ready(vg(jnp.asarray(tr["theta"]), w0, setup.seed_key, setup.data))
            alone = since(t)
            c = tr["cost"]
            print(f"  trial J {tr['J']:.4f}: in the step {c[0]:5.2f} s wall {c[1]:5.2f} s CPU;"
                  f" standalone {alone[0]:5.2f} s wall {alone[1]:5.2f} s CPU", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
