"""The command line's arguments (``jaxcool.cli`` runs the commands): one parser, the CLI's
error contract for usage errors, and the options every command shares."""

from __future__ import annotations

import argparse
from typing import Any

#: Exit status of every user error (bad flag, bad file, bad value).
EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    """argparse with the CLI's error contract: one line on stderr, exit status 2."""

    def error(self, message: str) -> Any:  # argparse's hook for every usage error
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _common(sp: argparse.ArgumentParser, default_out: str, resume: bool = False,
            duration: bool = True, solver: bool = False) -> None:
    sp.add_argument("--out", default=default_out, help=f"output folder (default {default_out})")
    sp.add_argument("--force", action="store_true",
                    help="replace the files jaxcool wrote in a non-empty --out (others are kept)")
    if resume:
        sp.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its checkpoint")
    if duration:
        sp.add_argument("--duration", type=float, metavar="S",
                        help="override every scenario's duration [s] (settling time capped at "
                             "half of it, with a notice)")  # fmt: skip
        sp.add_argument("--settle", type=float, metavar="S",
                        help="override the settling time [s] after which metrics are taken")
    if solver:
        sp.add_argument("--solver", metavar="NAME",
                        help="integrator (a name of jaxcool.SOLVERS; default rk4, "
                             "implicit-euler-ls with --control continuous)")
        sp.add_argument("--control", choices=["sampled", "continuous"], default=None,
                        help="sampled: the law once per 5 ms sample, its command held "
                             "(default); continuous: the law at every integrator stage, the "
                             "sensor noise held over its 5 ms sample (docs/solvers.md §9)")
        sp.add_argument("--air-side", metavar="MODE", default=None,
                        help="the radiator's air-side conductance: exact (at every integrator "
                             "stage, the reference) or per-sample (once per 5 ms sample, to "
                             "first order inside it; docs/solvers.md §6.4); default: the "
                             "plant's")  # fmt: skip
    sp.add_argument("--no-progress", action="store_true", help="no progress bar")


DESCRIPTION = """jaxcool: simulate, tune and sweep the hydraulic-actuated engine cooling system.

Every command writes its results to --out and prints a short summary. A non-empty --out is
refused unless --force (replaces the files jaxcool wrote there) or --resume (tune, pareto).
Bad input exits with status 2 and one line naming the field, the value and what is valid."""


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="jaxcool", description=DESCRIPTION,
                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="simulate one closed-loop run and write its results")
    s.add_argument("--scenario", default="paper-test2", help="scenario name or TOML file")
    s.add_argument("--plant", default="hydraulic",
                   help="paper | hydraulic (default) | hydraulic+valves")
    s.add_argument("--params", default="bench", help="bench | paper-printed | TOML file")
    s.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="override a parameter, e.g. --set pump.J=1e-4 (repeatable)")
    s.add_argument("--load", choices=["constant", "quadratic"], default=None,
                   help="load torque model of pump and fan (default: the parameter set's; "
                        "bench: quadratic; paper-printed: constant, the paper's)")
    s.add_argument("--controller", help="controller name (jaxcool list; default backstepping, "
                   "or the controller of --gains)")
    s.add_argument("--gains", metavar="FILE", help="gains from a tuning run's best_gains.json "
                   "(every tuned value: gains, filter constants, rates); --gain overrides them")
    s.add_argument("--gain", action="append", metavar="NAME=VALUE", help="override a gain")
    s.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    s.add_argument("--no-noise", action="store_true", help="switch the sensor noise off")
    s.add_argument("--save-every", type=int, default=20, help="keep every N-th control sample")
    s.add_argument("--substeps", type=int, help="integrator sub-steps per 5 ms sample")
    s.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    _common(s, "runs/simulate", solver=True)

    r = sub.add_parser("reproduce", help="reproduce the paper's results (report.md, figures)")
    r.add_argument("study", help="fig3 | test1 | test2 | table3 | all")
    _common(r, "runs/reproduce", solver=True)

    t = sub.add_parser("tune", help="tune controller gains by gradient descent (optax)")
    t.add_argument("--config", required=True, help="tuning config TOML (see tuning/)")
    t.add_argument("--iterations", type=int, help="override run.iterations")
    t.add_argument("--robust", metavar="RISK.toml",
                   help="robust tuning over Monte Carlo batches: a TOML with the risk measure "
                        "and uncertainty spec (see tuning/robust-*.toml)")  # fmt: skip
    t.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    _common(t, "runs/tune", resume=True)

    sw = sub.add_parser("sweep", help="Monte Carlo sweep over parameter and scenario uncertainty")
    sw.add_argument("--config", help="sweep config TOML (see tuning/sweep-paper-test2.toml); "
                    "default: hydraulic, backstepping, bench, paper-test2")
    sw.add_argument("--n", type=int, help="number of samples (default: the config's n)")
    sw.add_argument("--seed", type=int, help="seed of the samples and their noise (default 0)")
    sw.add_argument("--chunk", type=int, help="samples per batch (default: fit 1 GiB per device)")
    sw.add_argument("--devices", type=int, metavar="K",
                    help="shard the samples over the first K local devices (default: all; "
                         "on CPU one per core, unless XLA_FLAGS sets "
                         "--xla_force_host_platform_device_count)")
    sw.add_argument("--gains", metavar="FILE", help="gains from a tuning run's best_gains.json "
                    "(replacing the config's controller and gains)")
    sw.add_argument("--uncertainty", metavar="FILE",
                    help="uncertainty spec: a TOML file or a bundled name (default, hard; "
                    "default: the config's, else the bundled default)")
    sw.add_argument("--grad-worst", type=int, default=0, metavar="K",
                    help="also the gradient sensitivity of the K worst samples (forward-mode AD)")
    sw.add_argument("--no-plots", action="store_true", help="write no PNG plots")
    sw.add_argument("--no-bound", action="store_true",
                    help="skip each sample's open-valve lower bound (a second batch with both "
                         "valves fully open; default: on, as bound = true in the config)")
    hosts = sw.add_argument_group("several processes (jax.distributed): run the same command "
                                  "in each, with its --process-id; process 0 writes --out")
    hosts.add_argument("--coordinator", metavar="HOST:PORT",
                       help="process 0's host and a free port on it, the same for every process")
    hosts.add_argument("--num-processes", type=int, metavar="N", help="number of processes")
    hosts.add_argument("--process-id", type=int, metavar="I", help="this process: 0 .. N-1")
    _common(sw, "runs/sweep", solver=True)

    pa = sub.add_parser("pareto", help="tracking-power front: tune for a sweep of lambda")
    pa.add_argument("--config", required=True, help="Pareto config TOML (tuning/pareto-*.toml)")
    pa.add_argument("--iterations", type=int, help="override every tuning config's iterations")
    pa.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    _common(pa, "runs/pareto", resume=True)

    sub.add_parser("list", help="list scenarios, plants, parameter sets and controllers")
    return p
