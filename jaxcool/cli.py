"""The jaxcool command line: jaxcool simulate | tune | pareto | sweep | reproduce | list.

Every run writes its results (metrics.json, trajectory.npz, config.toml, PNG plots) to ``--out``
and prints a short summary. Bad input exits with status 2 and a one-line reason.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Any

from ._cli_parser import EXIT_BAD_INPUT, build_parser

# Modules that load jax (and matplotlib) are imported inside the commands: `jaxcool --help`
# and argument errors then answer at once, and `sweep` sets XLA_FLAGS before jax starts.


class InputError(ValueError):
    """A user error: reported in one line, exit status 2."""


def _parse_assignments(items: list[str] | None, what: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items or []:
        if "=" not in item:
            raise InputError(f"--{what} expects NAME=VALUE, got '{item}'")
        k, v = item.split("=", 1)
        if not k.strip():
            raise InputError(f"--{what} '{item}': the name before '=' is empty; give NAME=VALUE")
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

    def first_line(doc: str | None) -> str:  # a docstring's summary, without reST quoting
        return (doc or "").strip().splitlines()[0].replace("``", "").replace("`", "")

    print("scenarios:")
    for name, make in SCENARIOS.items():
        s = make()
        print(f"  {name:<14} {s.duration:7.0f} s  {s.description}")
    print("plants (--plant):")
    for name, cls in PLANTS.items():
        doc = first_line(sys.modules[cls.__module__].__doc__)
        if name.endswith("/eq2"):
            doc = f"as '{cls.name}', with the paper's radiator, eq. (2), not the bounded one"
        print(f"  {name:<22} {doc}")
    print("parameter sets (--params):")
    for name, make in PARAM_SETS.items():
        print(f"  {name:<14} {first_line(make.__doc__)}")
    print("controllers (--controller):")
    for name, cls in CONTROLLERS.items():
        print(f"  {name:<19} {first_line(cls.__doc__)}")
    return 0


def _out(args: argparse.Namespace, resumable: bool = False) -> Path:
    """The output-folder policy (``jaxcool.io.outdir``), applied before any computation."""
    from .io.outdir import prepare  # deferred: the standard library only, but keep --help fast

    od = prepare(args.out, force=args.force, resume=getattr(args, "resume", False),
                 resumable=resumable)  # fmt: skip
    args.outdir = od  # main() removes the folder again if the command fails before writing
    return od.path


def _solver(name: str | None) -> dict[str, str]:
    """``{"solver": name}`` for a ``[sim]`` table, checked against ``jaxcool.SOLVERS`` (the
    registry of the installed version, so new solvers need no change here)."""
    if name is None:
        return {}
    from ._integrate import SOLVERS  # deferred: loads jax

    if name not in SOLVERS:
        raise InputError(f"--solver {name!r}: unknown; valid: {', '.join(SOLVERS)}")
    return {"solver": name}


def _control(args: argparse.Namespace, file_sim: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``[sim]`` entries of ``--gains FILE``'s ``sim`` table (``control``), then of
    ``--control`` and ``--air-side`` (which win; ``SimConfig`` checks the values)."""
    out = dict(file_sim or {})
    if args.control is not None:
        out["control"] = args.control
    if args.air_side is not None:
        out["air_side"] = args.air_side
    return out


def _tuned(path: str | None, controller: str | None, default: str = "backstepping"
           ) -> tuple[str, dict[str, float], dict[str, Any]]:  # fmt: skip
    """The controller to run, the gains and the ``sim`` table of ``--gains FILE`` (a
    ``best_gains.json``, or a bundled ``tuning/gains/*.json``). The file's controller is used
    when ``--controller`` is not given; a different one is refused, since its gains would mean
    nothing to that law."""
    if path is None:
        return controller or default, {}, {}
    from .setup import load_gains_file  # deferred: loads jax

    f = load_gains_file(path)
    if controller is not None and f.controller is not None and controller != f.controller:
        raise InputError(f"--gains {path!r} holds gains of controller {f.controller!r}, not "
                         f"--controller {controller!r}; drop --controller or pick another file")
    return controller or f.controller or default, f.gains, f.sim


def _bar(progress: bool, total: int, desc: str) -> Any:
    from tqdm import tqdm  # deferred: only a command that reports progress needs it

    return tqdm(total=total, desc=desc, unit="phase", file=sys.stderr, disable=not progress,
                dynamic_ncols=True, leave=False)  # fmt: skip


def cmd_simulate(args: argparse.Namespace) -> int:
    # deferred: these load jax and matplotlib
    import jax
    import jax.numpy as jnp
    import numpy as np

    from . import _params
    from ._metrics import metrics, status
    from ._scenario import scenario_to_dict
    from ._simulate import hydraulic_power, simulate
    from ._summaries import simulate_lines
    from .io.files import to_python, trajectory_arrays, write_json, write_toml
    from .io.outdir import write_npz
    from .setup import resolve

    controller_name, tuned, file_sim = _tuned(args.gains, args.controller)
    study = resolve(args.plant, controller_name, args.params, args.scenario,
                    overrides=_parse_assignments(args.set, "set"),
                    gains={**tuned, **_parse_assignments(args.gain, "gain")}, load=args.load,
                    duration=args.duration, settle=args.settle,
                    sim={"noise": not args.no_noise, "save_every": args.save_every,
                         "substeps": args.substeps, **_solver(args.solver),
                         **_control(args, file_sim)},
                    names={"controller": "--controller", "duration": "--duration",
                           "gains": "--gain"})  # fmt: skip
    _check_saves_a_point(study.scenario, study.sim)
    out = _out(args)
    _notify(study.notices)
    plant, controller, params, gains, scenario = study.loop
    config = study.sim
    dtype = jnp.float32 if args.float32 else jnp.float64
    params_d = _params.cast(params, dtype)
    key = jax.random.PRNGKey(args.seed)

    bar = _bar(not args.no_progress, 3, "simulate: compiling and running")
    # Compile ahead of time, so the run time excludes it (both are reported).
    t0 = time.perf_counter()
    run = simulate.lower(plant, controller, params_d, gains, scenario, key, config).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    traj = jax.block_until_ready(run(params_d, gains, scenario, key))
    run_s = time.perf_counter() - t0
    bar.update(1)
    bar.set_description_str("simulate: writing files")
    m = {k: float(v) for k, v in to_python(metrics(traj)).items() if v is not None}
    st = to_python(status(traj))
    result = {**to_python(metrics(traj)), "status": st, "compile_s": compile_s, "run_s": run_s,
              "plant": plant.label, "controller": controller.name, "scenario": scenario.name,
              "params": args.params, "seed": args.seed, "settle_s": scenario.settle}  # fmt: skip
    write_json(out / "metrics.json", result)
    arrays = trajectory_arrays(traj)
    power = np.asarray(hydraulic_power(plant, traj, params_d))
    write_npz(out / "trajectory.npz", hyd_power_W=power, **arrays)
    config_out = {
        "plant": plant.label, "controller": controller.name, "seed": args.seed,
        "dtype": "float32" if args.float32 else "float64",
        "sim": {k: v for k, v in dataclasses.asdict(config).items() if v is not None},
        "gains": to_python(dataclasses.asdict(gains)) if dataclasses.is_dataclass(gains) else {},
        "params": _params.to_dict(params), "scenario": scenario_to_dict(scenario),
    }  # fmt: skip
    write_toml(out / "config.toml", config_out)
    bar.update(1)
    bar.set_description_str("simulate: plots")
    title = f"{scenario.name} | {plant.label} | {controller.name} | {args.params}"
    from .io.plots import plot_run  # deferred: matplotlib loads only to draw

    plot_run(arrays, power, out, title, settle=scenario.settle, limits=_limits(params),
             p_sys=m.get("p_sys_W"))  # fmt: skip
    bar.close()

    nan = {k: float("nan") for k in result if k.endswith(("_K", "_W", "fraction"))}
    lines, sound = simulate_lines(title, {**nan, **m}, st, scenario.duration, scenario.settle,
                                  compile_s, run_s, config.control_dt)  # fmt: skip
    print("\n".join(lines))
    print(f"  results in {out}/")
    return 0 if sound else 1


def _check_saves_a_point(scenario: Any, config: Any) -> None:
    """Refuse a run too short to save a point (the trajectory files and plots would be empty)."""
    from ._simulate import n_samples  # deferred: loads jax

    if n_samples(scenario, config) < config.save_every:
        every = config.save_every * config.control_dt
        raise InputError(f"the run of {scenario.duration:g} s saves no point: one is kept every "
                         f"--save-every {config.save_every} samples of {config.control_dt:g} s "
                         f"= {every:g} s; give a --duration of at least {every:g} s or a "
                         "smaller --save-every")  # fmt: skip


def _limits(params: Any) -> dict[str, float]:
    """The actuator and speed limits the plots draw as lines (SI)."""
    lim = {"X_min": 0.0, "X_max": 1.0}
    for k in ("omega_p_max", "omega_f_max", "omega_po"):
        v = getattr(params, k, None)
        if v is not None:
            lim[k] = float(v)
    return lim


def cmd_tune(args: argparse.Namespace) -> int:
    # deferred: tuning loads jax
    from ._summaries import tune_lines
    from .tuning import load_config, run_robust, run_tune
    from .tuning._driver import override

    cfg = override(load_config(args.config), args.iterations, args.duration, args.settle)
    if args.robust:
        from .tuning._robust import load_robust

        load_robust(args.robust)  # a bad risk file fails before the folder is touched
    out = _out(args, resumable=True)
    progress = not args.no_progress
    try:
        if args.robust:
            summary = run_robust(cfg, args.robust, out, resume=args.resume, progress=progress)
        else:
            summary = run_tune(cfg, out, resume=args.resume, progress=progress)
    except KeyboardInterrupt:
        return 130
    print("\n".join(tune_lines(summary)))
    print(f"  results in {out}/ (best_gains.json, history.csv, cost_history.png, "
          "tuned_vs_initial.png)")
    return 0


def cmd_pareto(args: argparse.Namespace) -> int:
    # deferred: tuning loads jax
    from .tuning import run_pareto
    from .tuning._pareto import load_pareto_config

    load_pareto_config(args.config)  # a bad config fails before the folder is touched
    out = _out(args, resumable=True)
    try:
        rows = run_pareto(args.config, out, resume=args.resume, progress=not args.no_progress,
                          iterations=args.iterations, duration=args.duration,
                          settle=args.settle)  # fmt: skip
    except KeyboardInterrupt:
        return 130
    print(f"{'controller':<13} {'point':<14} {'lambda':>6} {'|eta_ess| [K]':>13} {'P_sys [W]':>9}")
    for r in rows:
        lam = f"{r['lambda']:g}" if r["lambda"] != "" else ""
        flag = "  (dominated)" if r.get("dominated") else ""
        print(f"{r['controller']:<13} {r['kind']:<14} {lam:>6} {r['eta_ess_K']:>13.3f} "
              f"{r['p_sys_W']:>9.1f}{flag}")  # fmt: skip
    print("  |eta_ess| after each scenario's settling time; P_sys the mean over the run")
    print(f"  results in {out}/ (front.csv, front.png, one tuning folder per controller)")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    # deferred: the reproductions load jax
    from .reproduce import check_study, reproduce

    check_study(args.study)
    solver = _solver(args.solver).get("solver")
    out = _out(args)
    res = reproduce(args.study, out, duration=args.duration, settle=args.settle, solver=solver,
                    control=args.control, air_side=args.air_side,
                    progress=not args.no_progress)  # fmt: skip
    _notify(res.get("notices", ()))
    print((out / "report.md").read_text())
    print(f"results in {out}/")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from ._host_devices import one_host_device_per_core  # no jax: it must run before jax

    one_host_device_per_core()
    # deferred: after XLA_FLAGS is set, these load jax
    import jax
    import jax.numpy as jnp

    _join_processes(args)  # before anything starts jax's backends

    from . import _params, sweep
    from ._scenario import scenario_to_dict
    from ._summaries import sweep_lines
    from .io.files import to_python
    from .setup import resolve
    from .sweep import SUMMARY_METRICS, read_sweep_config, run_sweep, write_sweep
    from .uncertainty import load_spec, spec_to_dict

    cfg = read_sweep_config(args.config)
    spec = load_spec(args.uncertainty, "--uncertainty") if args.uncertainty else cfg.uncertainty
    n = args.n if args.n is not None else cfg.n
    if n is None:
        raise InputError("give the number of samples with --n N (or n = N in the config)")
    seed = args.seed if args.seed is not None else cfg.seed
    for flag, v in (("--n", n), ("--chunk", args.chunk), ("--devices", args.devices)):
        if v is not None and v < 1:
            raise InputError(f"{flag} {v} must be an integer >= 1")
    src = cfg.source or None
    if args.gains is not None:
        controller_name, tuned, file_sim = _tuned(args.gains, None)
        cfg = dataclasses.replace(cfg, sim={**cfg.sim, **file_sim})
        if controller_name != cfg.controller and args.config is not None:
            raise InputError(f"--gains {args.gains!r} holds gains of controller "
                             f"{controller_name!r}; the sweep config runs {cfg.controller!r}")
        cfg = dataclasses.replace(cfg, controller=controller_name, gains={**cfg.gains, **tuned})
    study = resolve(cfg.plant, cfg.controller, cfg.params, cfg.scenario, gains=cfg.gains,
                    load=cfg.load, settle=args.settle if args.settle is not None else cfg.settle,
                    sim={"noise": cfg.noise, **cfg.sim, **_solver(args.solver), **_control(args)},
                    duration=args.duration if args.duration is not None else cfg.duration,
                    source=src,
                    names={"duration": "--duration"} if args.duration is not None else None)
    _notify(study.notices)
    plant, controller, params, gains, scenario = study.loop
    config = study.sim
    bound = cfg.bound and not args.no_bound
    if bound and (why := sweep.bound_skip_reason(plant)):
        _notify([why])
        bound = False
    devices = jax.local_devices()
    if args.devices is not None:
        if args.devices > len(devices):
            raise InputError(f"--devices {args.devices}: only {len(devices)} local device(s) "
                             "(on CPU, XLA_FLAGS=--xla_force_host_platform_device_count=K "
                             "makes K)")  # fmt: skip
        devices = devices[: args.devices]
    if jax.process_count() > 1:  # --num-processes: every device of every process
        devices = jax.devices()
    lead = jax.process_index() == 0  # the process that writes the files
    out = _out(args) if lead else None  # after every check of the input, before any computation
    params_d = _params.cast(params, jnp.float64)

    t0 = time.perf_counter()
    result = run_sweep(plant, controller, params_d, gains, scenario, spec, n,
                       jax.random.PRNGKey(seed), config, chunk=args.chunk, devices=devices,
                       progress=lead and not args.no_progress, envelope_points=cfg.envelope_points,
                       grad_worst=args.grad_worst, controller_model=cfg.controller_model,
                       bound=bound)  # fmt: skip
    wall = time.perf_counter() - t0
    if not lead:
        print(f"sweep: process {jax.process_index()} of {jax.process_count()} done in "
              f"{wall:.1f} s; process 0 writes the results")  # fmt: skip
        return 0
    config_out = {
        "description": cfg.description, "plant": plant.label, "controller": controller.name,
        "params_name": cfg.params, "load": cfg.load, "n": n, "seed": seed,
        "chunk": result.info["chunk"], "devices": len(devices), "noise": config.noise,
        "controller_model": cfg.controller_model, "bound": bound,
        "sim": {k: v for k, v in dataclasses.asdict(config).items() if v is not None},
        "gains": to_python(dataclasses.asdict(gains)) if dataclasses.is_dataclass(gains) else {},
        "params": _params.to_dict(params), "scenario": scenario_to_dict(scenario),
        "uncertainty": spec_to_dict(spec),
    }  # fmt: skip
    bar = _bar(not args.no_progress and not args.no_plots, 1, "sweep: files and plots")
    summary = write_sweep(result, out, config_out, plots=not args.no_plots)
    bar.close()

    info = result.info
    print(f"sweep {scenario.name} | {plant.label} | {controller.name} | {cfg.params}: {n} "
          f"samples ({summary['n_failed']} failed) in {wall:.1f} s (compile "
          f"{info['compile_s']:.1f} s), {info['devices']} device(s), chunks of {info['chunk']}")  # fmt: skip
    print("\n".join(sweep_lines(summary, SUMMARY_METRICS, n) + sweep.bound_lines(summary)))
    print(f"  results in {out}/")
    return 0


def _join_processes(args: argparse.Namespace) -> None:
    """``sweep --coordinator``: join the other processes of the sweep (``jax.distributed``)."""
    given = (args.coordinator, args.num_processes, args.process_id)
    if all(v is None for v in given):
        return
    if any(v is None for v in given):
        raise InputError("--coordinator, --num-processes and --process-id go together")
    if args.devices is not None:
        raise InputError("--devices picks local devices of one process; with --num-processes "
                         "the sweep runs on every device of every process")  # fmt: skip
    from .sweep import join_processes

    join_processes(args.coordinator, args.num_processes, args.process_id)


def _one_line(e: BaseException) -> str:
    """The error as one line: a multi-line message is joined, an OSError names its file."""
    if isinstance(e, OSError) and not isinstance(e, FileExistsError) and e.filename:
        msg = f"{e.filename}: {e.strerror or e}"
    else:
        msg = str(e) or type(e).__name__
    return " ".join(part.strip() for part in msg.splitlines() if part.strip())


#: Where the command line keeps compiled programs between runs (``JAXCOOL_CACHE_DIR``), and
#: the most it keeps there: beyond it, the programs written longest ago go first.
CACHE_DIR_DEFAULT = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "jaxcool"
CACHE_MAX_BYTES = 2 << 30


def compile_cache_dir() -> str | None:
    """The on-disk compilation cache the command line uses, or None when it is off.

    A run compiles its closed loop once (10-30 s here); the same command again, with any new
    values, is the same program, and XLA's persistent cache then loads it from disk instead.
    The cache key is the program together with the jax and XLA versions and flags, so a hit is
    the same executable and changes no result. jax's own ``JAX_COMPILATION_CACHE_DIR`` wins
    when set; else ``JAXCOOL_CACHE_DIR`` (empty or ``off``: no cache); else ~/.cache/jaxcool.
    """
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    d = os.environ.get("JAXCOOL_CACHE_DIR", str(CACHE_DIR_DEFAULT))
    return None if d.strip().lower() in ("", "off", "0", "none") else d


def prune_cache(folder: str, max_bytes: int = CACHE_MAX_BYTES) -> None:
    """Delete the oldest entries of ``folder`` until it holds at most ``max_bytes``. (jax's own
    size limit needs the ``filelock`` package; a run that finds an entry gone compiles again.)"""
    try:
        files = sorted((f for f in Path(folder).iterdir() if f.is_file()),
                       key=lambda f: f.stat().st_mtime)  # fmt: skip
        total = sum(f.stat().st_size for f in files)
        for f in files:
            if total <= max_bytes:
                break
            total -= f.stat().st_size
            f.unlink(missing_ok=True)
    except OSError:  # no folder yet, or another run pruned it first
        pass


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # The command line chooses the precision once, at start-up; the library never does.
    import jax  # deferred: --help and argument errors need no jax

    jax.config.update("jax_enable_x64", not getattr(args, "float32", False))
    if jax.config.jax_compilation_cache_dir is None and (cache := compile_cache_dir()):
        jax.config.update("jax_compilation_cache_dir", cache)
        prune_cache(cache)
    commands = {"simulate": cmd_simulate, "reproduce": cmd_reproduce, "tune": cmd_tune,
                "sweep": cmd_sweep, "pareto": cmd_pareto, "list": cmd_list}
    try:
        return commands[args.command](args)
    except (ValueError, OSError) as e:  # bad input: the message names the field and its range
        od = getattr(args, "outdir", None)
        if od is not None:
            od.discard_if_empty()
        print(f"jaxcool {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"jaxcool {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
