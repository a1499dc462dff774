"""Runs one benchmark case in a fresh process (so its peak RSS is its own) and writes its result.

    python benchmarks/worker.py --case '{"kind": "forward", ...}' --result FILE.json

``run.py`` starts one of these per case. The case's ``x64`` field sets ``jax_enable_x64`` before
anything else touches JAX, as ``jaxcool simulate`` does (``--float32`` runs with it off).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def _device_memory() -> dict | None:
    import jax

    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:  # CPU devices report none
        return None
    if not stats:
        return None
    keep = ("peak_bytes_in_use", "bytes_in_use", "bytes_limit")
    return {k: stats[k] / 2**20 for k in keep if k in stats}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", required=True, help="the case as JSON")
    ap.add_argument("--result", required=True, help="where to write the result JSON")
    args = ap.parse_args()
    case = json.loads(args.case)

    import jax

    jax.config.update("jax_enable_x64", bool(case.get("x64", True)))
    from common import rss_mb

    kinds = {
        "forward": ("bench_jaxcool", "forward"),
        "gradient": ("bench_jaxcool", "gradient"),
        "roofline": ("bench_jaxcool", "roofline"),
        "diffrax": ("bench_diffrax", "diffrax_case"),
        "scipy": ("bench_numpy", "scipy_case"),
        "numpy": ("bench_numpy", "numpy_case"),
    }
    module, fn = kinds[case["kind"]]
    t0 = time.perf_counter()
    result: dict = {"case": case}
    try:
        result.update(getattr(__import__(module), fn)(case))
        result["ok"] = True
    except Exception as e:  # reported in bench.json, never hidden
        traceback.print_exc()
        result.update(ok=False, error=f"{type(e).__name__}: {e}")
    result["wall_s"] = time.perf_counter() - t0
    result["peak_rss_MB"] = rss_mb()
    result["device"] = str(jax.devices()[0])
    result["device_memory_MB"] = _device_memory()
    with open(args.result, "w") as f:
        json.dump(result, f, indent=1, default=str)
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
