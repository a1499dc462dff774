"""A step cache for the report scripts: each step's result is a JSON file under the runs
folder, so an interrupted report resumes and a finished one is only rewritten on --fresh."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from jaxcool.io.files import write_json


def cached(runs: Path, name: str, fresh: bool, fn: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """``fn()``'s result, from ``runs/name.json`` if it is there (and not ``fresh``)."""
    path = runs / f"{name}.json"
    if path.exists() and not fresh:
        return json.loads(path.read_text())
    t0 = time.perf_counter()
    out = fn()
    out["step_wall_s"] = time.perf_counter() - t0
    write_json(path, out)
    return json.loads(path.read_text())
