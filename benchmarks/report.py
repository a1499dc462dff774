"""Tables and the target check, from the workers' results (``bench.json``'s ``cases``)."""

from __future__ import annotations

import math
from typing import Any

PAPER_TEST2_S = 600.0
SWEEP_SAMPLES = 4096


def _fmt(x: Any, spec: str = ".3g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def table(headers: list[str], rows: list[list[Any]]) -> str:
    cells = [[str(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h)
              for i, h in enumerate(headers)]  # fmt: skip
    line = lambda r: "  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True))  # noqa: E731
    return "\n".join([line(headers), line(["-" * w for w in widths]), *map(line, cells)])


def _forward_rows(cases: dict) -> list[dict]:
    rows = []
    for name, c in cases.items():
        if name.startswith("forward/") and c.get("ok"):
            for r in c["batches"]:
                rows.append({"name": name, "dtype": c["dtype"], "x64": c["x64"], **r})
    return rows


def _jaxcool_rate(cases: dict, batch: int | None = None, dtype: str = "float64",
                  min_batch: int = 256) -> tuple[float | None, int | None]:  # fmt: skip
    """Trajectory-seconds simulated per wall second: at ``batch``, or the best at >= min_batch."""
    best, at = None, None
    for r in _forward_rows(cases):
        if r["dtype"] != dtype or (dtype == "float32" and r["x64"]):
            continue
        if (batch is not None and r["batch"] == batch) or (
            batch is None and r["batch"] >= min_batch
        ):
            if best is None or r["traj_sim_s_per_s"] > best:
                best, at = r["traj_sim_s_per_s"], r["batch"]
    return best, at


def tables(cases: dict) -> dict[str, str]:
    out = {}
    rows = [[r["dtype"], "on" if r["x64"] else "off", r["batch"], _fmt(r["lower_s"], ".1f"),
             _fmt(r["compile_s"], ".1f"), _fmt(r["min_s"], ".3f"), _fmt(r["rk4_steps_per_s"]),
             _fmt(r["us_per_sample_per_traj"], ".2f"), r["state_dtype"], r.get("all_sound", r.get("all_finite"))]
            for r in _forward_rows(cases)]  # fmt: skip
    if rows:
        out["forward"] = table(["dtype", "x64", "batch", "lower s", "compile s", "run s",
                                "RK4 steps/s", "us/sample/traj", "state", "sound"], rows)  # fmt: skip

    rows = []
    for name, c in sorted(cases.items(), key=lambda kv: (kv[1].get("case", {}).get("mode", ""),
                                                         kv[1].get("case", {}).get("horizon", 0),
                                                         kv[1].get("case", {}).get("batch", 0))):  # fmt: skip
        if not name.startswith("gradient/"):
            continue
        cs = c.get("case", {})
        if not c.get("ok"):
            rows.append([cs.get("mode"), _fmt(cs.get("horizon"), "g"), cs.get("batch"), "-", "-", "-", "-",
                         "-", "-", c.get("skipped") or c.get("error", "failed")])  # fmt: skip
            continue
        g = c.get("gradient")
        fwd = c["forward"]
        rows.append([c["mode"], _fmt(c["horizon_s"], "g"), c["batch"],
                     _fmt(c["grad_compile"]["total_s"], ".1f"),
                     _fmt(fwd["time_s"], ".3f") + ("*" if fwd["scaled_by"] != 1 else ""),
                     _fmt(g["time_s"], ".3f") if g else "-",
                     _fmt(c.get("ratio_to_forward"), ".2f"),
                     _fmt(c["rss_after_compile_MB"], ".0f"),
                     _fmt(g["peak_rss_MB"], ".0f") if g else "-",
                     c.get("skipped", "")])  # fmt: skip
    agree = []
    for name, c in cases.items():
        if name.startswith("gradient/reverse/") and c.get("gradient"):
            f = cases.get(name.replace("/reverse/", "/forward/"), {}).get("gradient")
            if f:
                r, g = c["gradient"]["value"], f["value"]
                scale = max(abs(x) for x in r) or 1.0
                d = max(abs(a - b) for a, b in zip(r, g, strict=True)) / scale
                agree.append(f"{c['horizon_s']:g} s batch {c['batch']}: {d:.1e}")
    head = "\nreverse vs forward mode gradients, max |diff| / max |grad|: "
    rows_note = head + ", ".join(agree) if agree else ""
    if rows:
        out["gradient"] = table(["mode", "horizon s", "batch", "compile s", "forward s",
                                 "gradient s", "grad/fwd", "RSS compiled MB", "peak RSS MB",
                                 "note"], rows) + (
            "\n(* forward time measured on a shorter horizon and scaled linearly; RSS compiled: "
            "the process after both compiles, before any run)") + rows_note  # fmt: skip

    rows = []
    jx = lambda b: _jaxcool_rate(cases, batch=b)[0]  # noqa: E731
    d = cases.get("diffrax", {})
    for r in d.get("forward", []):
        j = jx(r["batch"])
        rows.append([f"diffrax {d['solver']} fwd", r["batch"], _fmt(r["horizon_s"], "g"),
                     _fmt(r["traj_sim_s_per_s"]), _fmt(j / r["traj_sim_s_per_s"] if j else None),
                     _fmt(r["max_abs_dT_e_vs_jaxcool_K"], ".2e"), ""])  # fmt: skip
    for r in d.get("gradient", []):
        rows.append([f"diffrax {d['solver']} grad", r["batch"], _fmt(r["horizon_s"], "g"), "-", "-",
                     "-", f"grad/fwd {r['ratio_to_forward']:.2f}"])  # fmt: skip
    if d.get("skipped"):
        rows.append(["diffrax", "-", "-", "-", "-", "-", d["skipped"]])
    s = cases.get("scipy", {})
    for r in s.get("methods", []):
        j = jx(256) or _jaxcool_rate(cases)[0]
        rows.append([f"SciPy {r['method']} loop", 1, _fmt(s["horizon_s"], "g"),
                     _fmt(r["traj_sim_s_per_s"]), _fmt(j / r["traj_sim_s_per_s"] if j else None),
                     _fmt(r["max_abs_dT_e_vs_jaxcool_K"], ".2e"),
                     f"{r['full_horizon_s_per_traj']:.0f} s per 600-s traj, "
                     f"{256 * r['full_horizon_s_per_traj'] / 3600:.0f} h for 256"])  # fmt: skip
    n = cases.get("numpy", {})
    for r in n.get("batches", []):
        j = jx(r["batch"])
        rows.append(["NumPy RK4 vectorised", r["batch"], _fmt(n["horizon_s"], "g"),
                     _fmt(r["traj_sim_s_per_s"]), _fmt(j / r["traj_sim_s_per_s"] if j else None),
                     _fmt(r["max_abs_dT_e_vs_jaxcool_K"], ".2e"),
                     f"controller {100 * r['controller_s'] / r['wall_s']:.0f} %"])  # fmt: skip
    if rows:
        out["peers"] = table(["peer", "batch", "horizon s", "traj-s/s", "jaxcool speed-up",
                              "max|dT_e| K", "note"], rows) + (
            "\n(traj-s/s: trajectory-seconds simulated per wall second; speed-up: jaxcool float64 "
            "at the same batch, SciPy against jaxcool at batch 256)")  # fmt: skip
    checks = [[n_, _fmt(c.get("precision_check", {}).get("max_abs_dT_e_K"), ".2e")]
              for n_, c in cases.items()
              if n_.startswith("forward/float32") and c.get("ok") and c.get("precision_check")]  # fmt: skip
    if checks:
        out["float32"] = table(["float32 run", "max|dT_e| vs float64 K (noise off)"], checks)
    return out


def _grad_cases(cases: dict, mode: str) -> list[dict]:
    return [c for n, c in cases.items() if n.startswith("gradient/") and c.get("ok")
            and c.get("mode") == mode]  # fmt: skip


def targets(cases: dict) -> list[dict]:
    """Each target with its measured figure, ratio vs target and pass/miss (or n/a: why)."""
    T: list[dict] = []

    def add(name: str, measured: float | None, target: float, higher_better: bool, unit: str,
            note: str = "") -> None:  # fmt: skip
        goal = f"{'>=' if higher_better else '<='} {target:g} {unit}".strip()
        if measured is None or not math.isfinite(measured):
            T.append({"target": name, "measured": None, "goal": goal, "unit": unit,
                      "ratio_vs_target": None, "status": "n/a", "note": note})  # fmt: skip
            return
        ratio = measured / target if higher_better else target / measured
        T.append({"target": name, "measured": measured, "goal": goal, "unit": unit,
                  "ratio_vs_target": ratio, "status": "pass" if ratio >= 1 else "MISS",
                  "note": note})  # fmt: skip

    j256, _ = _jaxcool_rate(cases, batch=256)
    d = {r["batch"]: r for r in cases.get("diffrax", {}).get("forward", [])}
    add("forward b256 f64 vs diffrax per-period loop", j256 / d[256]["traj_sim_s_per_s"]
        if j256 and 256 in d else None, 5.0, True, "x", "same batch")  # fmt: skip
    radau = [r for r in cases.get("scipy", {}).get("methods", []) if r["method"] == "Radau"]
    add("forward b256 f64 vs SciPy Radau loop", j256 / radau[0]["traj_sim_s_per_s"]
        if j256 and radau else None, 500.0, True, "x", "per trajectory")  # fmt: skip
    nb = {r["batch"]: r for r in cases.get("numpy", {}).get("batches", [])}
    add("forward b256 f64 vs NumPy vectorised RK4", j256 / nb[256]["traj_sim_s_per_s"]
        if j256 and 256 in nb else None, 5.0, True, "x", "same batch")  # fmt: skip

    roof = cases.get("roofline", {})
    best = [r for r in _forward_rows(cases) if r["dtype"] == "float64" and r["batch"] >= 256]
    if roof.get("ok") and best:
        r = max(best, key=lambda r: r["rk4_steps_per_s"])
        achieved = r["rk4_steps_per_s"] * roof["flops_per_rk4_step"]
        peak = roof["fma_float64"]["best_flop_per_s"]
        add("fraction of elementwise roofline (f64)", achieved / peak, 0.25, True, "",
            f"{achieved / 1e9:.2f} of {peak / 1e9:.1f} GFLOP/s at batch {r['batch']}")  # fmt: skip
    else:
        add("fraction of elementwise roofline (f64)", None, 0.25, True, "", "not measured")

    for mode in ("reverse", "forward"):
        gc = [c for c in _grad_cases(cases, mode) if c.get("ratio_to_forward")]
        if gc:
            w = max(gc, key=lambda c: c["ratio_to_forward"])
            add(f"gradient/forward time, {mode} mode (worst case)", w["ratio_to_forward"], 5.0,
                False, "x", f"{w['horizon_s']:g} s batch {w['batch']}; "
                f"{len(gc)} case(s)")  # fmt: skip
        else:
            add(f"gradient/forward time, {mode} mode (worst case)", None, 5.0, False, "x",
                "not measured")  # fmt: skip
    for mode in ("reverse", "forward"):
        gc = [c for c in _grad_cases(cases, mode) if c.get("gradient")]
        tgt = [c for c in gc if c["horizon_s"] >= 3000 and c["batch"] >= 256]
        skipped = [c for n, c in cases.items() if n.startswith("gradient/")
                   and c.get("case", {}).get("mode") == mode and c.get("skipped")
                   and c["case"]["horizon"] >= 3000 and c["case"]["batch"] >= 256]  # fmt: skip
        name = f"gradient 3000 s batch 256 peak RSS, {mode} mode"
        if tgt:
            add(name, tgt[0]["gradient"]["peak_rss_MB"] / 1024, 4.0, False, "GB")
        elif skipped:
            add(name, None, 4.0, False, "GB", skipped[0]["skipped"])
        elif gc:
            w = max(gc, key=lambda c: c["horizon_s"] * c["batch"])
            add(name, None, 4.0, False, "GB", f"not run; largest measured {w['horizon_s']:g} s "
                f"batch {w['batch']}: {w['gradient']['peak_rss_MB'] / 1024:.2f} GB")  # fmt: skip
        else:
            add(name, None, 4.0, False, "GB", "not measured")

    fr = _forward_rows(cases)
    if fr:
        w = max(fr, key=lambda r: r["total_s"])
        add("closed-loop compile time (worst forward case)", w["total_s"], 10.0, False, "s",
            f"lower+compile, {w['dtype']} batch {w['batch']}")  # fmt: skip
    else:
        add("closed-loop compile time (worst forward case)", None, 10.0, False, "s", "not measured")
    rc = cases.get("forward/float64", {}).get("recompile")
    T.append({"target": "no recompilation on new params/gains/keys", "measured": None, "goal": "0 compiles",
              "unit": "", "ratio_vs_target": None,
              "status": ("pass" if rc["no_recompilation"] else "MISS") if rc else "n/a",
              "note": (f"compiles on new values: batched {rc['batched']['new_values_compiles']}, "
                       f"simulate {rc['simulate']['new_values_compiles']}") if rc else ""})  # fmt: skip
    rate, at = _jaxcool_rate(cases)
    add(f"{SWEEP_SAMPLES}-sample paper-test2 sweep (f64, extrapolated)",
        SWEEP_SAMPLES * PAPER_TEST2_S / rate / 60 if rate else None, 10.0, False, "min",
        f"from batch {at} throughput" if at else "")  # fmt: skip
    rate32, at32 = _jaxcool_rate(cases, dtype="float32")
    if rate32:
        T.append({"target": "(info) the same sweep in float32, x64 off", "goal": None,
                  "measured": SWEEP_SAMPLES * PAPER_TEST2_S / rate32 / 60, "unit": "min",
                  "ratio_vs_target": None, "status": "info",
                  "note": f"from batch {at32} throughput"})  # fmt: skip
    return T


def targets_table(T: list[dict]) -> str:
    rows = [[t["target"], "-" if t["measured"] is None else f"{t['measured']:.3g} {t['unit']}",
             t["goal"] or "", _fmt(t["ratio_vs_target"], ".2f"), t["status"], t["note"]]
            for t in T]  # fmt: skip
    return table(["target", "measured", "goal", "ratio vs goal", "status", "note"], rows) + (
        "\n(ratio vs goal >= 1 passes; for '<=' goals it is goal / measured)"
    )


def roofline_line(cases: dict) -> str | None:
    roof = cases.get("roofline", {})
    best = [r for r in _forward_rows(cases) if r["dtype"] == "float64" and r["batch"] >= 256]
    if not (roof.get("ok") and best):
        return None
    r = max(best, key=lambda r: r["rk4_steps_per_s"])
    achieved = r["rk4_steps_per_s"] * roof["flops_per_rk4_step"]
    peak = roof["fma_float64"]["best_flop_per_s"]
    m = roof.get("substeps", 40)
    return (f"roofline: {roof['flops_per_rk4_step']:.0f} flops per RK4 sub-step (XLA cost "
            f"analysis: {roof['rk4_step']['flops']:.0f} for the 4 stages + "
            f"{roof['control_sample']['flops']:.0f} per control sample / {m}) x "
            f"{r['rk4_steps_per_s']:.3g} steps/s (batch {r['batch']}) = {achieved / 1e9:.2f} GFLOP/s "
            f"against {peak / 1e9:.1f} GFLOP/s measured elementwise FMA (float64): "
            f"{100 * achieved / peak:.0f} %")  # fmt: skip
