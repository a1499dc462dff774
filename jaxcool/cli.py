"""The ``jaxcool`` command line: ``jaxcool simulate``, ``jaxcool list``, ...

Every run writes its results (metrics.json, trajectory.npz, config.toml, PNG plots) to ``--out``
and prints a short summary. Bad input exits with status 2 and a one-line reason.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

# Modules that load jax (and matplotlib) are imported inside the commands: `jaxcool --help`
# and argument errors then answer at once, and `sweep` sets XLA_FLAGS before jax starts.

EXIT_BAD_INPUT = 2


class InputError(ValueError):
    """A user error: reported in one line, exit status 2."""


def _parse_assignments(items: list[str] | None, what: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items or []:
        if "=" not in item:
            raise InputError(f"--{what} expects NAME=VALUE, got '{item}'")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise InputError(f"--{what} {k}: '{v}' is not a number") from None
    return out


def _notify(notices: Any) -> None:
    for note in notices:
        print(f"note: {note}", file=sys.stderr)


def cmd_list(args: argparse.Namespace) -> int:
    # deferred: the registries load jax
    from ._params import PARAM_SETS
    from ._scenario import SCENARIOS
    from .controllers import CONTROLLERS
    from .plants import PLANTS

    print("scenarios:")
    for name, make in SCENARIOS.items():
        s = make()
        print(f"  {name:<14} {s.duration:7.0f} s  {s.description}")
    print("plants (--plant):")
    for name, cls in PLANTS.items():
        doc = (sys.modules[cls.__module__].__doc__ or "").strip().splitlines()[0]
        print(f"  {name:<18} {doc}")
    print("parameter sets (--params):")
    for name, make in PARAM_SETS.items():
        print(f"  {name:<14} {(make.__doc__ or '').strip().splitlines()[0]}")
    print("controllers (--controller):")
    for name, cls in CONTROLLERS.items():
        print(f"  {name:<19} {(cls.__doc__ or '').strip().splitlines()[0]}")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    # deferred: these load jax and matplotlib
    import jax
    import jax.numpy as jnp
    import numpy as np

    from . import _params
    from ._metrics import metrics, status
    from ._scenario import scenario_to_dict
    from ._simulate import hydraulic_power, simulate
    from .io.files import dumps_toml, to_python, trajectory_arrays, write_json
    from .io.plots import plot_run
    from .setup import resolve

    study = resolve(args.plant, args.controller, args.params, args.scenario,
                    overrides=_parse_assignments(args.set, "set"),
                    gains=_parse_assignments(args.gain, "gain"), load=args.load,
                    duration=args.duration,
                    sim={"noise": not args.no_noise, "save_every": args.save_every,
                         "substeps": args.substeps},
                    names={"controller": "--controller", "duration": "--duration",
                           "gains": "--gain"})  # fmt: skip
    _notify(study.notices)
    plant, controller, params, gains, scenario = study.loop
    config = study.sim
    dtype = jnp.float32 if args.float32 else jnp.float64
    params_d = _params.cast(params, dtype)
    key = jax.random.PRNGKey(args.seed)

    t0 = time.perf_counter()
    traj = jax.block_until_ready(simulate(plant, controller, params_d, gains, scenario, key, config))
    wall = time.perf_counter() - t0
    m = metrics(traj)
    st = status(traj)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {**to_python(m), "status": to_python(st), "wall_time_s": wall,
              "plant": plant.name, "controller": controller.name, "scenario": scenario.name,
              "params": args.params, "seed": args.seed}  # fmt: skip
    write_json(out / "metrics.json", result)
    arrays = trajectory_arrays(traj)
    power = np.asarray(hydraulic_power(plant, traj, params_d))
    np.savez_compressed(out / "trajectory.npz", hyd_power_W=power, **arrays)
    config_out = {
        "plant": plant.name, "controller": controller.name, "seed": args.seed,
        "dtype": "float32" if args.float32 else "float64",
        "sim": {k: v for k, v in dataclasses.asdict(config).items() if v is not None},
        "gains": to_python(dataclasses.asdict(gains)) if dataclasses.is_dataclass(gains) else {},
        "params": _params.to_dict(params), "scenario": scenario_to_dict(scenario),
    }  # fmt: skip
    (out / "config.toml").write_text(dumps_toml(config_out))
    title = f"{scenario.name} | {plant.name} | {controller.name} | {args.params}"
    plot_run(arrays, power, out, title)

    sound = bool(st.get("sound", st["finite"]))
    first = st.get("first_bad_sample", st.get("first_nonfinite_sample"))
    ok = "finite" if sound else f"NOT SOUND from sample {int(first)}"
    print(f"{title}: {scenario.duration:g} s simulated in {wall:.1f} s ({ok})")
    print(f"  eta_ess = {result['eta_ess_K']:.3f} K  rms = {result['rms_error_K']:.3f} K  "
          f"peak = {result['peak_error_K']:.3f} K  P_sys = {result['p_sys_W']:.1f} W  "
          f"saturated {100 * result['saturation_fraction']:.1f} % of samples")  # fmt: skip
    print(f"  results in {out}/")
    return 0 if sound else 1


def _print_tuning(summary: dict[str, Any], out: Path) -> None:
    print(f"tuned {', '.join(summary['tuned'])} of '{summary['controller']}' on "
          f"'{summary['plant']}' ({summary['gradient']}-mode gradients, "
          f"{summary['iterations']} iterations): J {summary['J_initial']:.4g} -> {summary['J']:.4g}")
    for name, m in summary["metrics"].items():
        m0 = summary["initial_metrics"][name]
        print(f"  {name}: |eta_ess| {m0['eta_ess_K']:.3f} -> {m['eta_ess_K']:.3f} K, "
              f"P_sys {m0['p_sys_W']:.1f} -> {m['p_sys_W']:.1f} W")
    print("  gains: " + ", ".join(f"{k}={v:.4g}" for k, v in summary["gains"].items()))
    print(f"  results in {out}/ (best_gains.json, history.csv, cost_history.png)")


def cmd_tune(args: argparse.Namespace) -> int:
    # deferred: tuning loads jax
    from .tuning import load_config, run_robust, run_tune

    cfg = load_config(args.config)
    if args.iterations is not None:
        if args.iterations < 1:
            raise InputError(f"--iterations {args.iterations} must be an integer >= 1")
        cfg = dataclasses.replace(cfg, iterations=args.iterations)
    out = Path(args.out)
    progress = not args.no_progress
    try:
        if args.robust:
            summary = run_robust(cfg, args.robust, out, resume=args.resume, progress=progress)
        else:
            summary = run_tune(cfg, out, resume=args.resume, progress=progress)
    except KeyboardInterrupt:
        return 130
    _print_tuning(summary, out)
    return 0


def cmd_pareto(args: argparse.Namespace) -> int:
    # deferred: tuning loads jax
    from .tuning import run_pareto

    out = Path(args.out)
    try:
        rows = run_pareto(args.config, out, resume=args.resume, progress=not args.no_progress)
    except KeyboardInterrupt:
        return 130
    print(f"{'controller':<13} {'point':<14} {'lambda':>6} {'|eta_ess| [K]':>13} {'P_sys [W]':>9}")
    for r in rows:
        lam = f"{r['lambda']:g}" if r["lambda"] != "" else ""
        flag = "  (dominated)" if r.get("dominated") else ""
        print(f"{r['controller']:<13} {r['kind']:<14} {lam:>6} {r['eta_ess_K']:>13.3f} "
              f"{r['p_sys_W']:>9.1f}{flag}")  # fmt: skip
    print(f"  results in {out}/ (front.csv, front.png, one tuning folder per controller)")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    # deferred: the reproductions load jax
    from .reproduce import reproduce

    out = Path(args.out)
    reproduce(args.study, out)
    print((out / "report.md").read_text())
    print(f"results in {out}/")
    return 0


def _one_host_device_per_core() -> None:
    """Before JAX starts its backends: make one CPU device per core, unless XLA_FLAGS already
    sets the count. XLA runs a vmapped batch on one CPU device on about one core, so the sweep
    shards its samples over these devices (``python benchmarks/sweep_devices.py --counts 0,2``
    measures the gain). On a GPU machine the GPUs stay the default devices."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" in flags:
        return
    try:  # deferred: a private JAX hook, asked without starting a backend
        from jax._src import xla_bridge

        started = xla_bridge.backends_are_initialized()
    except (ImportError, AttributeError):  # a JAX without this private hook: leave it alone
        return
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if not started and cores and cores > 1:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={cores}".strip()


def cmd_sweep(args: argparse.Namespace) -> int:
    _one_host_device_per_core()
    # deferred: after XLA_FLAGS is set, these load jax
    import jax
    import jax.numpy as jnp

    from . import _params
    from ._scenario import scenario_to_dict
    from .io.files import to_python
    from .setup import resolve
    from .sweep import SUMMARY_METRICS, read_sweep_config, run_sweep, write_sweep
    from .uncertainty import load_spec, spec_to_dict

    cfg = read_sweep_config(args.config)
    spec = load_spec(args.uncertainty) if args.uncertainty else cfg.uncertainty
    n = args.n if args.n is not None else cfg.n
    if n is None:
        raise InputError("give the number of samples with --n N (or n = N in the config)")
    seed = args.seed if args.seed is not None else cfg.seed
    for flag, v in (("--n", n), ("--chunk", args.chunk), ("--devices", args.devices)):
        if v is not None and v < 1:
            raise InputError(f"{flag} {v} must be an integer >= 1")
    src = cfg.source or None
    study = resolve(cfg.plant, cfg.controller, cfg.params, cfg.scenario, gains=cfg.gains,
                    load=cfg.load, settle=cfg.settle, sim={"noise": cfg.noise, **cfg.sim},
                    duration=args.duration if args.duration is not None else cfg.duration,
                    source=src,
                    names={"duration": "--duration"} if args.duration is not None else None)
    _notify(study.notices)
    plant, controller, params, gains, scenario = study.loop
    config = study.sim
    devices = jax.local_devices()
    if args.devices is not None:
        if args.devices > len(devices):
            raise InputError(f"--devices {args.devices}: only {len(devices)} local device(s) "
                             "(on CPU, XLA_FLAGS=--xla_force_host_platform_device_count=K "
                             "makes K)")  # fmt: skip
        devices = devices[: args.devices]
    params_d = _params.cast(params, jnp.float64)

    t0 = time.perf_counter()
    result = run_sweep(plant, controller, params_d, gains, scenario, spec, n,
                       jax.random.PRNGKey(seed), config, chunk=args.chunk, devices=devices,
                       progress=not args.no_progress, envelope_points=cfg.envelope_points,
                       grad_worst=args.grad_worst,
                       controller_model=cfg.controller_model)  # fmt: skip
    wall = time.perf_counter() - t0
    config_out = {
        "description": cfg.description, "plant": plant.name, "controller": controller.name,
        "params_name": cfg.params, "load": cfg.load, "n": n, "seed": seed,
        "chunk": result.info["chunk"], "devices": len(devices), "noise": config.noise,
        "controller_model": cfg.controller_model,
        "sim": {k: v for k, v in dataclasses.asdict(config).items() if v is not None},
        "gains": to_python(dataclasses.asdict(gains)) if dataclasses.is_dataclass(gains) else {},
        "params": _params.to_dict(params), "scenario": scenario_to_dict(scenario),
        "uncertainty": spec_to_dict(spec),
    }  # fmt: skip
    out = Path(args.out)
    summary = write_sweep(result, out, config_out, plots=not args.no_plots)

    info = result.info
    print(f"sweep {scenario.name} | {plant.name} | {controller.name} | {cfg.params}: {n} "
          f"samples ({summary['n_failed']} failed) in {wall:.1f} s (compile "
          f"{info['compile_s']:.1f} s), {info['devices']} device(s), chunks of {info['chunk']}")  # fmt: skip
    for name in SUMMARY_METRICS:
        s = summary[name]
        print(f"  {name:<20} mean {s['mean']:.4g}  p50 {s['p50']:.4g}  p95 {s['p95']:.4g}  "
              f"p99 {s['p99']:.4g}  worst {s['worst']:.4g} (sample {s['worst_index']})")  # fmt: skip
    rho = {k: v for k, v in summary["spearman_eta_ess"].items() if math.isfinite(v)}
    top = sorted(rho, key=lambda k: -abs(rho[k]))[:4]
    print("  eta_ess rank correlation: " + ", ".join(f"{k} {rho[k]:+.2f}" for k in top))
    print(f"  results in {out}/")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="jaxcool", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="simulate one closed-loop run and write its results")
    s.add_argument("--scenario", default="paper-test2", help="scenario name or TOML file")
    s.add_argument("--plant", default="hydraulic",
                   help="paper | hydraulic (default) | hydraulic+valves")
    s.add_argument("--params", default="bench", help="bench | paper-printed | TOML file")
    s.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="override a parameter, e.g. --set pump.J=1e-4 (repeatable)")
    s.add_argument("--load", choices=["constant", "quadratic"], default="constant",
                   help="load torque model of pump and fan")
    s.add_argument("--controller", default="backstepping", help="controller name (jaxcool list)")
    s.add_argument("--gain", action="append", metavar="NAME=VALUE", help="override a gain")
    s.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    s.add_argument("--no-noise", action="store_true", help="switch the sensor noise off")
    s.add_argument("--duration", type=float, help="override the scenario's duration [s]")
    s.add_argument("--save-every", type=int, default=20, help="keep every N-th control sample")
    s.add_argument("--substeps", type=int, help="RK4 sub-steps per 5 ms sample")
    s.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    s.add_argument("--out", default="runs/simulate", help="output folder")
    s.set_defaults(func=cmd_simulate)

    r = sub.add_parser("reproduce", help="reproduce the paper's results (report.md, figures)")
    r.add_argument("study", help="fig3 | test1 | test2 | table3 | all")
    r.add_argument("--out", default="experiments/results", help="output folder")
    r.set_defaults(func=cmd_reproduce)

    t = sub.add_parser("tune", help="tune controller gains by gradient descent (optax)")
    t.add_argument("--config", required=True, help="tuning config TOML (see tuning/)")
    t.add_argument("--out", default="runs/tune", help="output folder")
    t.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint")
    t.add_argument("--iterations", type=int, help="override run.iterations")
    t.add_argument("--robust", metavar="RISK.toml",
                   help="robust tuning over Monte Carlo batches: a TOML with the risk measure "
                        "and uncertainty spec (see tuning/robust-*.toml)")  # fmt: skip
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    t.set_defaults(func=cmd_tune)

    sw = sub.add_parser("sweep", help="Monte Carlo sweep over parameter and scenario uncertainty")
    sw.add_argument("--config", help="sweep config TOML (see tuning/sweep-paper-test2.toml); "
                    "default: hydraulic, backstepping, bench, paper-test2")
    sw.add_argument("--n", type=int, help="number of samples (default: the config's n)")
    sw.add_argument("--out", default="runs/sweep", help="output folder")
    sw.add_argument("--seed", type=int, help="seed of the samples and their noise (default 0)")
    sw.add_argument("--chunk", type=int, help="samples per batch (default: fit 1 GiB per device)")
    sw.add_argument("--devices", type=int, metavar="K",
                    help="shard the samples over the first K local devices (default: all; "
                         "on CPU one per core, unless XLA_FLAGS sets "
                         "--xla_force_host_platform_device_count)")
    sw.add_argument("--uncertainty", metavar="FILE",
                    help="uncertainty spec TOML (default: the config's, else the bundled one)")
    sw.add_argument("--duration", type=float, help="override the scenario's duration [s]")
    sw.add_argument("--grad-worst", type=int, default=0, metavar="K",
                    help="also the gradient sensitivity of the K worst samples (forward-mode AD)")
    sw.add_argument("--no-plots", action="store_true", help="write no PNG plots")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)

    pa = sub.add_parser("pareto", help="tracking-power front: tune for a sweep of lambda")
    pa.add_argument("--config", required=True, help="Pareto config TOML (tuning/pareto-*.toml)")
    pa.add_argument("--out", default="runs/pareto", help="output folder")
    pa.add_argument("--resume", action="store_true", help="continue each tuning from its checkpoint")
    pa.add_argument("--no-progress", action="store_true", help="no progress bar")
    pa.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    pa.set_defaults(func=cmd_pareto)

    ls = sub.add_parser("list", help="list scenarios, plants, parameter sets and controllers")
    ls.set_defaults(func=cmd_list)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # The command line chooses the precision once, at start-up; the library never does.
    import jax  # deferred: --help and argument errors need no jax

    jax.config.update("jax_enable_x64", not getattr(args, "float32", False))
    try:
        return args.func(args)
    except ValueError as e:  # validation errors name the field and its valid range
        print(f"jaxcool {args.command}: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"jaxcool {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
