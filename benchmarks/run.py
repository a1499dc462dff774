"""Benchmark suite: jaxcool's closed loop against diffrax, SciPy and NumPy peers.

    python benchmarks/run.py --quick --out /tmp/bench-quick     # ~4 min on 2 cores
    python benchmarks/run.py --out benchmarks/results           # the full suite (hours)

Each case runs in a fresh ``worker.py`` process (its peak RSS is its own); this script plans the
cases, runs them one after the other, prints the tables and the target check, and writes
``OUT/bench.json`` after every case (a crash keeps what was measured). See benchmarks/README.md.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import report  # noqa: E402

SUITES = ("forward", "gradient", "diffrax", "scipy", "numpy", "roofline")

#: quick: a smoke run of every benchmark, minutes; the figures are not the target conditions
QUICK = dict(duration=2.0, batches=[1, 256], batches32=[256], grad_horizons=[2.0],
             grad_batches=[8], diffrax_horizon=2.0, diffrax_batches=[256],
             diffrax_grad_horizon=1.0, diffrax_grad_batches=[8], scipy_horizon=0.5,
             numpy_horizon=0.5, numpy_batches=[1, 256], fwd_ref_max_s=None, max_case_min=0.0,
             case_timeout=600.0)  # fmt: skip
#: full: the issue's conditions
FULL = dict(duration=600.0, batches=[1, 256, 1024], batches32=[1, 256, 1024],
            grad_horizons=[60.0, 600.0, 3000.0], grad_batches=[1, 256], diffrax_horizon=60.0,
            diffrax_batches=[1, 256], diffrax_grad_horizon=60.0, diffrax_grad_batches=[1, 256],
            scipy_horizon=20.0, numpy_horizon=10.0, numpy_batches=[1, 256], fwd_ref_max_s=60.0,
            max_case_min=120.0, case_timeout=None)  # fmt: skip
#: grad/forward time assumed before any case of that mode has been measured
DEFAULT_RATIO = {"reverse": 6.0, "forward": 10.0}
#: for --dry-run's duration estimate: float64 forward cost [us per control sample per trajectory]
#: measured on the 2-core development machine (141 at batch 1, ~6.3 from batch 64 up), float32
#: at ~0.6 of it, ~15 s per compile, and the grad/forward ratios above (2.3 for forward mode at
#: batch 1)
EST_US = {1: 141.0, 8: 30.0, 64: 6.3}


def _floats(s: str) -> list[float]:
    return [float(x) for x in s.split(",") if x]


def _ints(s: str) -> list[int]:
    return [int(x) for x in s.split(",") if x]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short horizons and small batches")
    ap.add_argument("--out", required=True, help="output folder (bench.json)")
    ap.add_argument("--duration", type=float, help="forward horizon [s] (default 600; quick 2)")
    ap.add_argument("--only", default=",".join(SUITES), help=f"comma list of {', '.join(SUITES)}")
    ap.add_argument("--batches", type=_ints, help="forward batch sizes, e.g. 1,256,1024")
    ap.add_argument("--batches32", type=_ints, help="float32 forward batch sizes")
    ap.add_argument("--grad-horizons", type=_floats, help="gradient horizons [s], e.g. 60,600")
    ap.add_argument("--grad-batches", type=_ints, help="gradient batch sizes, e.g. 1,256")
    ap.add_argument("--grad-modes", default="reverse,forward", help="reverse, forward or both")
    ap.add_argument(
        "--fwd-ref-max-s",
        type=float,
        help="run the gradient cases' forward reference on at most this horizon and "
        "scale it linearly (default 60 s in full mode; 0: the case's horizon)",
    )
    ap.add_argument(
        "--max-case-min",
        type=float,
        help="skip (and extrapolate) a gradient case predicted to run longer than this "
        "[min] (default 120 in full mode, 0: never skip)",
    )
    ap.add_argument(
        "--memory-limit-gb",
        type=float,
        default=16.0,
        help="skip a gradient whose estimated peak RSS exceeds this [GB]",
    )
    ap.add_argument("--diffrax-solver", choices=["rk4", "tsit5"], default="rk4")
    ap.add_argument("--case-timeout", type=float, help="kill a worker after this many seconds")
    ap.add_argument(
        "--dry-run",
        action="store_true",
        help="print the cases and a rough duration estimate; run nothing",
    )
    return ap.parse_args(argv)


def make_plan(args: argparse.Namespace) -> tuple[dict, list[tuple[str, dict]]]:
    P = dict(QUICK if args.quick else FULL)
    for k in ("duration", "batches", "batches32", "grad_horizons", "grad_batches",
              "fwd_ref_max_s", "max_case_min", "case_timeout"):  # fmt: skip
        v = getattr(args, k)
        if v is not None:
            P[k] = v
    if P["fwd_ref_max_s"] == 0:
        P["fwd_ref_max_s"] = None
    only = {s.strip() for s in args.only.split(",") if s.strip()}
    bad = only - set(SUITES)
    if bad:
        raise SystemExit(
            f"--only: unknown suite(s) {', '.join(sorted(bad))}; valid: {', '.join(SUITES)}"
        )
    out = str(Path(args.out).resolve())
    ref = str(Path(out) / "reference_T_e.npy")
    cases: list[tuple[str, dict]] = []
    needs_ref = only & {"forward", "diffrax", "scipy", "numpy"}
    if needs_ref:
        horizons = [P["duration"]] if "forward" in only else []
        horizons += [P["diffrax_horizon"]] * ("diffrax" in only)
        horizons += [P["scipy_horizon"]] * ("scipy" in only)
        horizons += [P["numpy_horizon"]] * ("numpy" in only)
        P["reference_duration"] = max(horizons)
        if "forward" not in only:
            cases.append(
                (
                    "reference",
                    dict(
                        kind="forward",
                        dtype="float64",
                        x64=True,
                        duration=1.0,
                        batches=[],
                        reference=True,
                        reference_duration=P["reference_duration"],
                        out=out,
                    ),
                )
            )
    if "forward" in only:
        common = dict(kind="forward", duration=P["duration"], out=out,
                      reference_duration=P.get("reference_duration"))  # fmt: skip
        cases.append(
            (
                "forward/float64",
                dict(
                    common,
                    dtype="float64",
                    x64=True,
                    reference=True,
                    batches=P["batches"],
                    recompile_check=True,
                ),
            )
        )
        # quick mode checks float32 accuracy once, on the command line's float32 (x64 off)
        cases.append(
            (
                "forward/float32-x64",
                dict(
                    common,
                    dtype="float32",
                    x64=True,
                    batches=P["batches32"],
                    precision_check=not args.quick,
                ),
            )
        )
        cases.append(
            (
                "forward/float32",
                dict(
                    common, dtype="float32", x64=False, batches=P["batches32"], precision_check=True
                ),
            )
        )
    if "gradient" in only:
        for H in sorted(P["grad_horizons"]):
            for B in P["grad_batches"]:
                for mode in [m.strip() for m in args.grad_modes.split(",") if m.strip()]:
                    cases.append((f"gradient/{mode}/{H:g}s/b{B}", dict(
                        kind="gradient", x64=True, horizon=H, batch=B, mode=mode,
                        fwd_ref_max_s=P["fwd_ref_max_s"],
                        memory_limit_MB=args.memory_limit_gb * 1024)))  # fmt: skip
    if "diffrax" in only:
        cases.append(("diffrax", dict(kind="diffrax", x64=True, horizon=P["diffrax_horizon"],
                                      batches=P["diffrax_batches"],
                                      grad_horizon=P["diffrax_grad_horizon"],
                                      grad_batches=P["diffrax_grad_batches"],
                                      solver=args.diffrax_solver, reference=ref)))  # fmt: skip
    if "scipy" in only:
        cases.append(
            (
                "scipy",
                dict(
                    kind="scipy",
                    x64=True,
                    horizon=P["scipy_horizon"],
                    full_horizon=report.PAPER_TEST2_S,
                    reference=ref,
                ),
            )
        )
    if "numpy" in only:
        cases.append(
            (
                "numpy",
                dict(
                    kind="numpy",
                    x64=True,
                    horizon=P["numpy_horizon"],
                    batches=P["numpy_batches"],
                    reference=ref,
                ),
            )
        )
    if "roofline" in only:
        cases.append(("roofline", dict(kind="roofline", x64=True)))
    return P, cases


def _us_per_sample(B: int) -> float:
    return EST_US[max(b for b in EST_US if b <= B)] if B >= 1 else 0.0


def estimate_s(P: dict, cases: list[tuple[str, dict]]) -> list[tuple[str, float]]:
    """A rough wall time per case on the development machine, from ``EST_US`` (for --dry-run)."""
    out = []
    for name, c in cases:
        n = lambda H: round(H / 5e-3)  # noqa: E731
        if c["kind"] == "forward":
            f = 1.0 if c["dtype"] == "float64" else 0.6
            t = sum(f * B * n(c["duration"]) * _us_per_sample(B) * 1e-6 + 15 for B in c["batches"])
            t += 15 + 8 * n(c.get("reference_duration") or 0) * 25e-6 if (
                c.get("reference") or c.get("precision_check")) else 0  # fmt: skip
            t += 15 if c.get("recompile_check") else 0
        elif c["kind"] == "gradient":
            B, H = c["batch"], c["horizon"]
            r = 2.3 if (c["mode"] == "forward" and B == 1) else DEFAULT_RATIO[c["mode"]]
            fwd = B * n(H) * _us_per_sample(B) * 1e-6
            ref = fwd * min(1.0, (c["fwd_ref_max_s"] or H) / H)
            t = 45 + ref + r * fwd
            if P["max_case_min"] and r * fwd > 60 * P["max_case_min"]:
                t = 0.0  # skipped by the budget
        elif c["kind"] == "diffrax":
            t = sum(B * n(c["horizon"]) * 2 * _us_per_sample(B) * 1e-6 + 10 for B in c["batches"])
            t += sum(B * n(c["grad_horizon"]) * 2 * 9 * _us_per_sample(B) * 1e-6 + 60
                     for B in c["grad_batches"])  # fmt: skip
        elif c["kind"] == "scipy":
            t = 5 + n(c["horizon"]) * (1.8e-3 + 4.2e-3)
        elif c["kind"] == "numpy":
            t = 5 + len(c["batches"]) * n(c["horizon"]) * 3e-3
        else:
            t = 10.0
        out.append((name, t))
    return out


def machine_info() -> dict:
    info = {"platform": platform.platform(), "python": platform.python_version(),
            "machine": platform.machine(), "cpu_count": os.cpu_count(),
            "cpus_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
            "hostname": platform.node()}  # fmt: skip
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                info["mem_total_GB"] = int(line.split()[1]) / 2**20
    except OSError:
        pass
    versions = {}
    for pkg in ("jax", "jaxlib", "jaxcool", "numpy", "scipy", "diffrax", "equinox"):
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            versions[pkg] = None
    info["versions"] = versions
    info["env"] = {k: os.environ.get(k) for k in ("JAX_PLATFORMS", "XLA_FLAGS",
                                                    "CUDA_VISIBLE_DEVICES")}  # fmt: skip
    return info


def predicted_gradient_s(case: dict, results: dict) -> tuple[float | None, str]:
    """Run time of a gradient case from the forward throughput and the grad/forward ratio of the
    longest shorter case of the same mode and batch already measured."""
    B, H, mode = case["batch"], case["horizon"], case["mode"]
    rate, _ = report._jaxcool_rate(results, batch=B)
    ratio, src = DEFAULT_RATIO[mode], "assumed"
    for c in results.values():
        if c.get("ok") and c.get("case", {}).get("kind") == "gradient" and c["batch"] == B:
            f = c["forward"]
            rate = rate or B * c["horizon_s"] / f["time_s"]
            if c["mode"] == mode and c.get("ratio_to_forward"):
                ratio, src = c["ratio_to_forward"], f"measured at {c['horizon_s']:g} s"
    if not rate:
        return None, "no forward throughput measured yet"
    return H * B / rate * ratio, f"grad/forward {ratio:.1f} ({src})"


def run_case(name: str, case: dict, timeout: float | None) -> dict:
    print(f"\n== {name}", flush=True)
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        result_path = f.name
    cmd = [sys.executable, str(HERE / "worker.py"), "--case", json.dumps(case),
           "--result", result_path]  # fmt: skip
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, timeout=timeout)
        rc = proc.returncode
    except subprocess.TimeoutExpired:
        rc = "timeout"
    try:
        result = json.loads(Path(result_path).read_text())
    except (OSError, json.JSONDecodeError):
        result = {"case": case, "ok": False, "error": f"worker ended without a result (rc {rc})"}
    finally:
        Path(result_path).unlink(missing_ok=True)
    result.setdefault("wall_s", time.perf_counter() - t0)
    result["returncode"] = rc
    if not result.get("ok") and not result.get("skipped"):
        print(f"  FAILED: {result.get('error')}")
    return result


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    P, cases = make_plan(args)
    if args.dry_run:
        est = estimate_s(P, cases)
        for name, t in est:
            print(
                f"  {name:32s} ~{t / 60:6.1f} min{'  (skipped by --max-case-min)' if t == 0 else ''}"
            )
        print(
            f"{len(cases)} cases, ~{sum(t for _, t in est) / 3600:.1f} h on an idle 2-core machine"
        )
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    doc = {
        "meta": {
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "command": " ".join(shlex.quote(a) for a in [sys.executable, *sys.argv]),
            "mode": "quick" if args.quick else "full",
            "machine": machine_info(),
            "load_average_start": os.getloadavg(),
        },
        "plan": {k: v for k, v in P.items()},
        "cases": {},
    }
    print(f"jaxcool benchmarks ({doc['meta']['mode']}): {len(cases)} cases -> {out}/bench.json")
    print(f"  machine: {doc['meta']['machine'].get('cpu_model')}, "
          f"{doc['meta']['machine']['cpu_count']} CPUs, load {os.getloadavg()[0]:.1f}; "
          f"jax {doc['meta']['machine']['versions']['jax']}")  # fmt: skip
    if args.quick:
        print("  quick mode: short horizons and small batches; not the targets' conditions")

    def save() -> None:
        (out / "bench.json").write_text(json.dumps(doc, indent=1, default=str))

    for name, case in cases:
        if case["kind"] == "gradient" and P["max_case_min"]:
            pred, how = predicted_gradient_s(case, doc["cases"])
            if pred is not None and pred > 60 * P["max_case_min"]:
                msg = (f"predicted {pred / 60:.3g} min ({how}) > --max-case-min "
                       f"{P['max_case_min']:g}; not run")  # fmt: skip
                print(f"\n== {name}\n  SKIPPED: {msg}")
                doc["cases"][name] = {"case": case, "ok": False, "skipped": msg,
                                      "predicted_gradient_s": pred}  # fmt: skip
                save()
                continue
        doc["cases"][name] = run_case(name, case, P["case_timeout"])
        save()

    cases_ok = doc["cases"]
    tabs = report.tables(cases_ok)
    T = report.targets(cases_ok)
    doc["summary"] = {"tables": tabs, "targets": T, "roofline": report.roofline_line(cases_ok)}
    doc["meta"]["load_average_end"] = os.getloadavg()
    doc["meta"]["total_wall_s"] = time.perf_counter() - t_start
    save()
    for title, text in tabs.items():
        print(f"\n-- {title}\n{text}")
    if doc["summary"]["roofline"]:
        print("\n" + doc["summary"]["roofline"])
    print(f"\n-- targets ({doc['meta']['mode']} mode)\n{report.targets_table(T)}")
    print(f"\nwrote {out / 'bench.json'} in {doc['meta']['total_wall_s'] / 60:.1f} min")
    return 0 if all(c.get("ok") or c.get("skipped") for c in cases_ok.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
