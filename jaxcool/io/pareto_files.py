"""The files of ``jaxcool pareto``: front.csv, front.json and front.png from the front's rows."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

from .files import write_json
from .outdir import atomic_write
from .plots_tuning import plot_front


def write_front(rows: list[dict[str, Any]], out: Path, scenario: str) -> None:
    """front.csv (the union of the rows' fields), front.json and the front.png plot."""
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]

    def w(p: Path) -> None:
        with open(p, "w", newline="") as f:
            wr = csv.DictWriter(f, fieldnames=fields)
            wr.writeheader()
            wr.writerows(rows)

    atomic_write(out / "front.csv", w)
    write_json(out / "front.json", rows)
    plot_front(rows, out / "front.png", scenario)
