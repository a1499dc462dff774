"""The figures of docs/solvers.md §9 and docs/backstepping-paper.md §12 (continuous control).

    python experiments/continuous_mode.py convergence   # §9's table, ~3 min here
    python experiments/continuous_mode.py gains         # §12's K_e = K_r sweep, ~25 min here

``convergence``: the paper plant and the published law with the check gains (K_e = K_r = 6000,
K_p = 20, K_f = 2500), noise off, 5 s of paper-fig3 from T_e = 324 K: the largest error of
T_e and omega_p on the 5 ms grid against the same law sampled at 0.04 ms (one RK4 step each).
``gains``: the whole paper-fig3 in continuous mode with noise (seed 0), K_p = 2000,
K_f = 2500 and K_e = K_r from 1500 (printed) to 96000, batched with vmap.
"""

import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxcool as jc  # noqa: E402
from jaxcool.reproduce import fig3_measures  # noqa: E402
from jaxcool.setup import resolve  # noqa: E402

CHECK = {"K_e": 6000.0, "K_r": 6000.0, "K_p": 20.0, "K_f": 2500.0}


def run(control, scenario, gains=None, **sim):
    st = resolve("paper", "backstepping-paper", "bench", scenario, gains=gains,
                 sim={"control": control, "save_every": 1, "noise": False, **sim})
    return jc.simulate(*st.loop, jax.random.PRNGKey(0), st.sim)


def convergence():
    sc = jc.shorten(jc.get_scenario("paper-fig3"), 5.0)
    sc = dataclasses.replace(sc, init=dataclasses.replace(sc.init, T_e=324.0, T_r=318.0))

    def grid(tr, every):
        return [np.asarray(x)[::every] for x in (tr.T_e, tr.state.omega_p)]

    ref = grid(run("sampled", sc, CHECK, control_dt=4e-5, substeps=1, solver="rk4"), 125)
    rows = [(f"continuous, {m} steps", grid(run("continuous", sc, CHECK, substeps=m), 1))
            for m in (2, 10, 40)]
    rows += [(f"sampled at {dt * 1e3:g} ms", grid(run("sampled", sc, CHECK, control_dt=dt,
                                                      substeps=1, solver="rk4"),
                                                  int(round(5e-3 / dt))))
             for dt in (1e-3, 2e-4)]  # fmt: skip
    for name, g in rows:
        e = [float(np.max(np.abs(a - b))) for a, b in zip(g, ref, strict=True)]
        print(f"| {name} | {e[0]:.2g} | {e[1]:.2g} |")


def gains():
    sets = [1500.0, 3000.0, 6000.0, 12000.0, 24000.0, 48000.0, 96000.0]
    st = resolve("paper", "backstepping-paper", "bench", "paper-fig3",
                 sim={"control": "continuous", "save_every": 100})
    g = dataclasses.replace(st.gains, K_e=jnp.asarray(sets), K_r=jnp.asarray(sets),
                            K_p=jnp.full(len(sets), 2000.0), K_f=jnp.full(len(sets), 2500.0))
    tr = jax.vmap(lambda gi: jc.simulate(st.plant, st.controller, st.params, gi, st.scenario,
                                         jax.random.PRNGKey(0), st.sim))(g)  # fmt: skip
    m = jax.vmap(jc.metrics)(tr)
    for i, k in enumerate(sets):
        r = {"t": np.asarray(tr.t[i]), "T_r": np.asarray(tr.T_r[i]),
             "omega_p": np.asarray(tr.state.omega_p[i]), "sound": bool(tr.outcome[i] == 0),
             "control": "continuous",
             "metrics": {key: float(v[i]) for key, v in m.items()}}  # fmt: skip
        x = fig3_measures(r)
        print(f"| {k:g} | {x['eta_ess_K']:.2f} | {x['omega_p_after_300s']:.1f} | "
              f"{x['T_r_spikes_K'][0]:+.2f} / {x['T_r_spikes_K'][1]:+.2f} | "
              f"{int(tr.outcome[i])} ({float(tr.trust[i]):.2f}) |")


if __name__ == "__main__":
    {"convergence": convergence, "gains": gains}[sys.argv[1]]()
