"""Bundle a tuning result as a gain file of tuning/gains/ (loadable by ``jaxcool simulate
--gains``), with how it was made and the full paper-test2 run it gives:

    python experiments/bundle_gains.py runs/tune-vehicle-pid/best_gains.json \\
        --config tuning/paper-test2-vehicle-pid.toml \\
        --made-by "jaxcool tune --config tuning/paper-test2-vehicle-pid.toml --out runs/tune-vehicle-pid" \\
        --out tuning/gains/paper-test2-pid.json

Reads a ``best_gains.json`` (``jaxcool tune``'s or ``experiments/dfree_tune.py``'s), runs
``jaxcool simulate --scenario paper-test2 --gains OUT`` (600 s, noise on, seed 0) and writes
OUT with the gains, the tuning record (config, command, J at the start and at the result,
the metrics on the tuning cut) and that run's metrics. ``tests/test_bundled_tuning.py`` reruns
the command and compares.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from jaxcool.cli import main as cli
from jaxcool.io.files import write_json

#: The metrics of the full run that the file records (and the test compares).
KEYS = ("eta_ess_K", "rms_error_settled_K", "p_sys_W", "p_pump_W", "p_fan_W",
        "soft_peak_K", "saturation_fraction", "valve_travel_f_per_s", "valve_travel_p_per_s",
        "valve_activity_per_s2")  # fmt: skip
#: What a tuning record keeps of the result file (the rest is the search's trace).
RECORD = ("J_initial", "J", "evaluation", "tuned", "gradient", "iterations", "method",
          "max_evals", "evaluations", "wall_s", "metrics", "initial_metrics", "initial",
          "gradient_check")  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("best", type=Path, help="a best_gains.json")
    ap.add_argument("--config", required=True, help="the tuning config, repository-relative")
    ap.add_argument("--made-by", required=True, help="the command that wrote BEST")
    ap.add_argument("--about", default="", help="one paragraph: what the gains are for")
    ap.add_argument("--out", type=Path, required=True, help="tuning/gains/NAME.json")
    a = ap.parse_args()
    best = json.loads(a.best.read_text())
    doc = {"controller": best["controller"], "plant": best["plant"], "gains": best["gains"],
           "about": a.about,
           "tuning": {"config": a.config, "command": a.made_by,
                      **{k: best[k] for k in RECORD if k in best}}}  # fmt: skip
    write_json(a.out, doc)
    command = f"jaxcool simulate --scenario paper-test2 --gains {a.out}"
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        rc = cli(["simulate", "--scenario", "paper-test2", "--gains", str(a.out), "--out",
                  str(run), "--no-progress"])  # fmt: skip
        if rc != 0:
            return rc
        m = json.loads((run / "metrics.json").read_text())
    doc["paper_test2"] = {"command": command, "metrics": {k: m[k] for k in KEYS}}
    write_json(a.out, doc)
    print(json.dumps(doc["paper_test2"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
