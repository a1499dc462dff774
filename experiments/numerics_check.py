"""Reproduces the numerical figures quoted for the simulator (README).

    python experiments/numerics_check.py

1. Sub-step sweep on the hydraulic plant, fan spinning up from rest (first 1 s of paper-fig3,
   open-loop valve command): T_e and T_r error against 80 sub-steps per 5 ms sample.
2. A 4x finer sub-step on each plant over the first 400 s of paper-fig3: max change of T_e [K]
   and of the load pressures [relative].
3. float32 against float64 on paper-test2 (hydraulic plant, PID, noise off): max |dT_e| [K].
"""

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxcool as jc  # noqa: E402
from jaxcool import cast, reduced_f_M  # noqa: E402
from jaxcool.controllers import ConstantGains  # noqa: E402


def sim(plant, ctrl, p, g, s, **cfg):
    cfg.setdefault("noise", False)
    return jc.simulate(jc.get_plant(plant), jc.get_controller(ctrl), p, g, s,
                       jax.random.PRNGKey(0), jc.SimConfig(**cfg))


def main():
    p = jc.bench()
    print("1. hydraulic, fan spin-up, 1 s: error vs 80 sub-steps")
    s = jc.shorten(jc.get_scenario("paper-fig3"), 1.0)
    g = jc.get_controller("open-loop").default_gains()
    ref = sim("hydraulic", "open-loop", p, g, s, substeps=80).final_state
    for n in (1, 2, 4, 20, 40):
        fs = sim("hydraulic", "open-loop", p, g, s, substeps=n).final_state
        print(f"   {n:3d} sub-steps ({5e-3 / n * 1e3:.3f} ms): dT_e {float(fs.dT_e - ref.dT_e):+.2e} K"
              f"  dT_r {float(fs.dT_r - ref.dT_r):+.2e} K")

    print("1b. same, fan valve fully open (X_f = 1: the stiffest case, P_Lf -> P_S)")
    g1 = ConstantGains(X_p=0.113, X_f=1.0)
    ref = sim("hydraulic", "constant", p, g1, s, substeps=160).final_state
    for n in (10, 20, 40):
        fs = sim("hydraulic", "constant", p, g1, s, substeps=n).final_state
        print(f"   {n:3d} sub-steps: dT_r {float(fs.dT_r - ref.dT_r):+.2e} K  "
              f"domega_f {float(fs.omega_f - ref.omega_f):+.2e} rad/s  "
              f"dP_Lf {float(fs.P_Lf - ref.P_Lf):+.2e} Pa")

    print("2. 4x finer sub-step, first 400 s of paper-fig3 (constant openings)")
    s = jc.shorten(jc.get_scenario("paper-fig3"), 400.0)
    for plant in ("paper", "hydraulic", "hydraulic+valves"):
        if plant == "paper":
            fp, Mp = reduced_f_M(35.0, p.pump)
            g = ConstantGains(X_p=fp / Mp, X_f=0.4)
        else:
            g = ConstantGains()
        base = jc.SimConfig().n_substeps(jc.get_plant(plant))
        t0 = time.perf_counter()
        a = sim(plant, "constant", p, g, s)
        wall = time.perf_counter() - t0
        b = sim(plant, "constant", p, g, s, substeps=4 * base)
        dP = max(float(np.max(np.abs(getattr(a.state, k) - getattr(b.state, k))
                              / np.abs(getattr(b.state, k)))) for k in ("P_Lp", "P_Lf"))
        print(f"   {plant:17s} max|dT_e| {float(np.max(np.abs(a.T_e - b.T_e))):.2e} K  "
              f"max rel dP_L {dP:.2e}  ({wall:.1f} s for 400 s at {base} sub-steps, incl. compile)")

    print("3. float32 vs float64, paper-test2, hydraulic, PID, noise off")
    s = jc.get_scenario("paper-test2")
    p40 = dataclasses.replace(p, omega_po=40.0)
    g = jc.get_controller("pid").default_gains()
    a = sim("hydraulic", "pid", p40, g, s, save_every=100)
    b = sim("hydraulic", "pid", cast(p40, jnp.float32), g, s, save_every=100)
    print(f"   max|dT_e| = {float(np.max(np.abs(np.asarray(b.T_e, float) - a.T_e))):.2e} K")


if __name__ == "__main__":
    main()
