"""Check a tracking-power front on the full scenario, against the power bound.

    python experiments/front_check.py runs/pareto-vehicle --out experiments/results/front-vehicle

``jaxcool pareto`` reports each lambda's point on the tuning cut (240 s of paper-test2 for the
vehicle configs). This script writes each tuned point's gains as a ``--gains`` file, runs the
user's command on the whole scenario (``jaxcool simulate --scenario S --gains F``, noise on,
seed 0, the plant's defaults), and puts the measured |eta_ess| and P_sys beside the trajectory
optimum of ``experiments/power_bound.py`` (``experiments/results/power_bound/bound.json``): the
least power found for a controller whose settled error stays inside each band. Writes
``front.md``, ``front.json``, ``front.png`` and the gain files; every command it ran is listed.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BOUND = ROOT / "experiments" / "results" / "power_bound" / "bound.json"
TABLE3 = {"backstepping": (0.7, 165.2), "pid": (1.2, 160.5), "pwm": (2.2, 127.9)}


def _rows(front: Path) -> list[dict]:
    with open(front / "front.csv") as f:
        return [r for r in csv.DictReader(f) if r["kind"] == "tuned"]


def _gains_file(row: dict, path: Path) -> Path:
    gains = {k[5:]: float(v) for k, v in row.items() if k.startswith("gain_") and v != ""}
    path.write_text(json.dumps({"controller": row["controller"], "gains": gains,
                                "source": f"lambda = {row['lambda']} of a jaxcool pareto run"},
                               indent=2) + "\n")  # fmt: skip
    return path


def _simulate(scenario: str, gains: Path | None, out: Path) -> tuple[dict, list[str]]:
    cmd = ["jaxcool", "simulate", "--scenario", scenario, "--out", str(out)]
    if gains is not None:
        cmd += ["--gains", str(gains)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads((out / "metrics.json").read_text()), cmd


def _bound_at(e: float) -> float:
    """The trajectory optimum's whole-run power at band e [K], linear between the bands."""
    bands = json.loads(BOUND.read_text())["bands"]
    es = np.array([b["e_K"] for b in bands])
    ps = np.array([b["p_dynamic_W"] for b in bands])
    return float(np.interp(e, es, ps, right=np.nan))


def _plot(points: list[dict], untuned: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bands = json.loads(BOUND.read_text())["bands"]
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot([b["e_K"] for b in bands], [b["p_dynamic_W"] for b in bands], "k-",
            label="least power found (power_bound.py)")
    ax.plot([p["eta_ess_K"] for p in points], [p["p_sys_W"] for p in points], "o-",
            label="tuned front, full 600 s")
    for i, p in enumerate(points):  # alternate the labels' side: close points overlap
        star = "*" if "source" in p else ""  # merged from an earlier check
        ax.annotate(f"λ={p['lambda']:g}{star}", (p["eta_ess_K"], p["p_sys_W"]), fontsize=8,
                    xytext=(4, 4 if i % 2 else -10), textcoords="offset points")
    ax.plot([untuned["eta_ess_K"]], [untuned["p_sys_W"]], "s", label="untuned default")
    for c, (e, p) in TABLE3.items():
        ax.plot([e], [p], "x", label=f"paper Table 3, {c}")
    ax.set_xlabel("|η_ess| [K]")
    ax.set_ylabel("P_sys [W]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "front.png", dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("front", type=Path, help="a jaxcool pareto output folder (front.csv)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--scenario", default="paper-test2")
    ap.add_argument("--runs", type=Path, default=Path("runs/front-check"),
                    help="where the simulate folders go (not under --out: they are large)")
    ap.add_argument("--merge", type=Path, action="append", default=[],
                    help="an earlier front_check's front.json whose points join this front "
                         "(as measured there, not rerun), e.g. its expensive end")
    a = ap.parse_args(argv)
    for d in (a.out / "front.json", a.runs):
        if d.exists():
            print(f"{d} exists: choose another --out / --runs", file=sys.stderr)
            return 2
    a.out.mkdir(parents=True, exist_ok=True)
    t0, cmds, points = time.perf_counter(), [], []
    m0, cmd = _simulate(a.scenario, None, a.runs / "untuned")
    cmds.append(" ".join(cmd))
    untuned = {"eta_ess_K": m0["eta_ess_K"], "p_sys_W": m0["p_sys_W"]}
    for row in _rows(a.front):
        lam = float(row["lambda"])
        g = _gains_file(row, a.out / f"gains-lambda-{lam:g}.json")
        m, cmd = _simulate(a.scenario, g, a.runs / f"lambda-{lam:g}")
        cmds.append(" ".join(cmd))
        points.append({"lambda": lam, "cut_eta_ess_K": float(row["eta_ess_K"]),
                       "cut_p_sys_W": float(row["p_sys_W"]), "eta_ess_K": m["eta_ess_K"],
                       "p_sys_W": m["p_sys_W"], "bound_W": _bound_at(m["eta_ess_K"]),
                       "saturation_fraction": m.get("saturation_fraction"),
                       "valve_travel_f_per_s": m.get("valve_travel_f_per_s")})  # fmt: skip
    for f in a.merge:
        earlier = json.loads(f.read_text())
        if earlier["scenario"] != a.scenario:
            print(f"{f}: scenario {earlier['scenario']!r}, not {a.scenario!r}", file=sys.stderr)
            return 2
        points += [{**p, "source": str(f)} for p in earlier["points"]]
    points.sort(key=lambda p: p["eta_ess_K"])
    ps = [p["p_sys_W"] for p in points]
    span = (max(ps) - min(ps)) / max(ps)
    doc = {"front": str(a.front), "scenario": a.scenario, "untuned": untuned, "points": points,
           "span": span, "merged": [str(f) for f in a.merge], "commands": cmds,
           "wall_s": time.perf_counter() - t0}
    (a.out / "front.json").write_text(json.dumps(doc, indent=2) + "\n")
    merged = "".join(f" --merge {f}" for f in a.merge)
    lines = [f"Made by `python experiments/front_check.py {a.front} --out {a.out} --runs {a.runs}"
             f"{merged}` in {doc['wall_s']:.0f} s. Full {a.scenario}, noise on, seed 0."
             + (" Points marked * are merged from the earlier check named, as measured there."
                if a.merge else ""), "",
             "| λ | cut \\|η_ess\\| [K] | cut P_sys [W] | full \\|η_ess\\| [K] | full P_sys [W] "
             "| least power found at that error [W] | above it | at a clip | fan strokes/s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for p in points:
        star = "*" if "source" in p else ""
        lines.append(f"| {p['lambda']:g}{star} | {p['cut_eta_ess_K']:.3f} | {p['cut_p_sys_W']:.1f} | "
                     f"{p['eta_ess_K']:.3f} | {p['p_sys_W']:.1f} | {p['bound_W']:.1f} | "
                     f"{p['p_sys_W'] - p['bound_W']:+.1f} W | "
                     f"{100 * (p['saturation_fraction'] or 0):.1f} % | "
                     f"{p['valve_travel_f_per_s'] or 0:.2f} |")
    lines += ["", f"Untuned default: {untuned['eta_ess_K']:.3f} K, {untuned['p_sys_W']:.1f} W. "
              f"Span of the front's P_sys: {100 * span:.1f} % of its highest point.", "",
              "Commands:", "", *[f"    {c}" for c in cmds]]
    (a.out / "front.md").write_text("\n".join(lines) + "\n")
    _plot(points, untuned, a.out)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
