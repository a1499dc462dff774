"""A tuning run's files: the history CSV and the checkpoint (written atomically).

``DIR/checkpoint/`` holds ``state.npz`` (the tuning state's arrays: log-gains, optimiser state,
step scales, iteration) and ``record.json`` (history rows, each run's best point, the config it
belongs to). Both are written to a temporary name and renamed, so a run killed at any moment
leaves the previous checkpoint intact. The driver (``jaxcool.tuning``) decides what they hold.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from .outdir import atomic_write

CHECKPOINT_DIR = "checkpoint"


def save_checkpoint(out: Path, arrays: dict[str, Any], record: dict[str, Any],
                    config: dict[str, Any]) -> None:  # fmt: skip
    """Write ``arrays`` (NumPy) and the JSON ``record`` and ``config`` to ``out/checkpoint``."""
    d = out / CHECKPOINT_DIR
    d.mkdir(parents=True, exist_ok=True)

    def npz(p: Path) -> None:
        with open(p, "wb") as f:
            np.savez(f, **arrays)

    atomic_write(d / "state.npz", npz)
    # json writes floats with repr, which reads back bit-exactly.
    atomic_write(d / "record.json",
                  lambda p: p.write_text(json.dumps({"config": config, "record": record})))


def load_checkpoint(out: Path) -> tuple[dict[str, np.ndarray], dict[str, Any], dict[str, Any]]:
    """(arrays, config, record) from ``out/checkpoint``; ``ValueError`` if there is none."""
    d = out / CHECKPOINT_DIR
    if not (d / "state.npz").exists() or not (d / "record.json").exists():
        raise ValueError(f"--resume: no checkpoint in {d} (run without --resume to start)")
    saved = json.loads((d / "record.json").read_text())
    with np.load(d / "state.npz") as z:
        arrays = {k: z[k] for k in z.files}
    return arrays, saved["config"], saved["record"]


def write_history(path: Path, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    fields = list(dict.fromkeys(k for r in rows for k in r))  # a resumed older record may lack a column

    def w(p: Path) -> None:
        with open(p, "w", newline="") as f:
            wr = csv.DictWriter(f, fieldnames=fields)
            wr.writeheader()
            wr.writerows(rows)

    atomic_write(path, w)
