"""The text the commands print: each figure says what it measures (settled or whole run), each
run says whether it can be trusted (``verdict``), each statistic how many samples it rests on.

Plain functions of the dicts the drivers return, so the CLI stays a parser and they are tested
without running a simulation.
"""

from __future__ import annotations

import math
from typing import Any

from ._metrics import Outcome

#: Above this fraction of control samples with an actuator limit acting, a run is reported as
#: saturated: the actuators, not the law, set the result.
SATURATED_FRACTION = 0.5
#: Below this many samples, tail statistics (p95, p99, worst) and rank correlations of a sweep
#: move from one seed to the next.
FEW_SAMPLES = 100


def verdict(status: dict[str, Any], saturation_fraction: float, control_dt: float | None = None
            ) -> tuple[str, bool]:  # fmt: skip
    """(``sound`` | ``saturated N % of samples`` | ``FAILED: ...``, trustworthy) of one run from
    ``jaxcool.status`` and its ``saturation_fraction``."""
    code = int(status.get("outcome", 0 if status.get("sound", True) else 1))
    if code != Outcome.SOUND:
        first = int(status.get("first_bad_sample", -1))
        at = ""
        if first >= 0:
            at = f" from control sample {first}"
            at += f" (t = {first * control_dt:g} s)" if control_dt else ""
        if code == Outcome.UNTRUSTED_STEP:  # not frozen: the values are the integrator's own
            return (f"UNTRUSTED (the integrator's step is past its stability limit or disagreed "
                    f"with a finer step{at}; use more --substeps or the plant's default solver)"
                    ), False  # fmt: skip
        what = {Outcome.NONFINITE: "a step went non-finite",
                Outcome.OUT_OF_BOUNDS: "the state left its physical bounds"}.get(
                    code, f"outcome {Outcome(code).name}" if code in set(Outcome) else f"outcome {code}")  # fmt: skip
        return f"FAILED ({what}{at}; the metrics describe a frozen run)", False
    note = ("" if status.get("motoring_resolved", True) else
            " (p_motoring_W unresolved by this step: use the plant's default solver for it)")
    if saturation_fraction >= SATURATED_FRACTION:
        return f"sound but saturated {100 * saturation_fraction:.0f} % of samples{note}", True
    return "sound" + note, True


def simulate_lines(title: str, m: dict[str, Any], st: dict[str, Any], duration: float,
                   settle: float, compile_s: float, run_s: float, control_dt: float
                   ) -> tuple[list[str], bool]:  # fmt: skip
    """The summary of ``jaxcool simulate``; returns (lines, sound)."""
    v, ok = verdict(st, m["saturation_fraction"], control_dt)
    return [
        f"{title}: {duration:g} s simulated in {run_s:.1f} s (compile {compile_s:.1f} s): {v}",
        f"  settled (t >= {settle:g} s): |eta_ess| = {m['eta_ess_K']:.3f} K, RMS error = "
        f"{m['rms_error_settled_K']:.3f} K, P_sys = {m['p_sys_settled_W']:.1f} W",
        f"  whole run (0-{duration:g} s): RMS error = {m['rms_error_K']:.3f} K, peak error = "
        f"{m['peak_error_K']:.3f} K, P_sys = {m['p_sys_W']:.1f} W, an actuator limit acted in "
        f"{100 * m['saturation_fraction']:.1f} % of samples",
        f"  valve travel: pump {m['valve_travel_p_per_s']:.2f}, fan "
        f"{m['valve_travel_f_per_s']:.2f} full strokes/s over the run",
    ], ok  # fmt: skip


def _eta_p(m: dict[str, Any]) -> str:
    """|eta_ess|, P_sys and, when the summary has them (files written before they were
    metrics do not), the fan valve's travel and the fraction of samples at a limit."""
    out = f"|eta_ess| {m['eta_ess_K']:.3f} K, P_sys {m['p_sys_W']:.1f} W"
    if "valve_travel_f_per_s" in m:
        out += f", fan valve {m['valve_travel_f_per_s']:.2f} strokes/s"
    if "saturation_fraction" in m:
        out += f", at a limit {100 * m['saturation_fraction']:.0f} %"
    return out


def tune_lines(s: dict[str, Any]) -> list[str]:
    """The summary of ``jaxcool tune``: the best run against its own start and against the
    controller's default gains, on the same evaluation key; the robust measure if any."""
    lines = [f"tuned {', '.join(s['tuned'])} of '{s['controller']}' on '{s['plant']}' "
             f"({s['gradient']}-mode gradients, {s['iterations']} iterations); best run "
             f"{s['best_run']} (start: {s.get('start_label', 'gains.initial')}"
             f"{', lambda ' + format(s['lambda'], 'g') if 'lambda' in s else ''})"]  # fmt: skip
    rob = s.get("robust")
    if rob:
        lines.append(f"  J = {rob['measure_text']} over {rob['samples']} Monte Carlo samples "
                     "per step (a fresh batch each step)")  # fmt: skip
    d = s.get("default")
    lines.append(f"  J: its start {s['J_initial']:.4g}"
                 + (f", default gains {d['J']:.4g}" if d else "") + f" -> tuned {s['J']:.4g} "
                 f"({s.get('evaluation', 'fixed evaluation key')})")  # fmt: skip
    for name, m in s["metrics"].items():
        lines.append(f"  {name} (settled metrics; P_sys over the run):")
        if d:
            lines.append(f"    default gains  {_eta_p(d['metrics'][name])}")
        lines.append(f"    its start      {_eta_p(s['initial_metrics'][name])}")
        lines.append(f"    tuned          {_eta_p(m)}")
    lines.append("  gains: " + ", ".join(f"{k}={v:.4g}" for k, v in s["gains"].items()))
    return lines


def sweep_warning(n_ok: int) -> str | None:
    """A caveat when the sample is too small for tail statistics, else None."""
    if n_ok >= FEW_SAMPLES:
        return None
    return (f"  caution: {n_ok} usable samples; p95/p99, the worst case and the rank "
            f"correlations are unreliable below ~{FEW_SAMPLES} (use --n {FEW_SAMPLES * 2} or more)")


def sweep_lines(summary: dict[str, Any], metrics: tuple[str, ...], n: int) -> list[str]:
    """The statistics lines of ``jaxcool sweep``, with the sample count they rest on."""
    n_ok = n - int(summary["n_failed"])
    lines = [f"  statistics over {n_ok} sound samples ({summary['n_failed']} failed, excluded); "
             "eta_ess and RMS error are settled, P_sys over the run:"]  # fmt: skip
    for name in metrics:
        s = summary[name]
        lines.append(f"  {name:<20} mean {s['mean']:.4g}  p50 {s['p50']:.4g}  p95 {s['p95']:.4g}"
                     f"  p99 {s['p99']:.4g}  worst {s['worst']:.4g} (sample {s['worst_index']})")  # fmt: skip
    rho = {k: v for k, v in summary["spearman_eta_ess"].items()
           if v is not None and math.isfinite(v)}  # fmt: skip
    top = sorted(rho, key=lambda k: -abs(rho[k]))[:4]
    lines.append(f"  eta_ess rank correlation (Spearman, N = {n_ok}): "
                 + ", ".join(f"{k} {rho[k]:+.2f}" for k in top))  # fmt: skip
    w = sweep_warning(n_ok)
    return lines + ([w] if w else [])
