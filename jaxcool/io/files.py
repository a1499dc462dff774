"""Writing run results: JSON metrics, NPZ arrays, and the resolved config as TOML."""

from __future__ import annotations

import json
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .outdir import atomic_write, write_text


def to_python(tree: Any) -> Any:
    """JAX/NumPy leaves -> plain Python numbers/lists (JSON-safe; NaN/inf become None)."""

    def conv(x: Any) -> Any:
        if isinstance(x, (str, bool)) or x is None:
            return x
        arr = np.asarray(x)
        if arr.dtype == bool:
            return bool(arr) if arr.ndim == 0 else arr.tolist()
        if np.issubdtype(arr.dtype, np.integer):
            return int(arr) if arr.ndim == 0 else arr.tolist()
        if arr.ndim == 0:
            v = float(arr)
            return v if math.isfinite(v) else None
        return [None if not math.isfinite(v) else v for v in arr.astype(float).ravel()]

    return jax.tree_util.tree_map(conv, tree, is_leaf=lambda x: isinstance(x, (str, bool)))


def write_json(path: Path, data: Any) -> None:
    """``data`` as JSON (NaN/inf as null), atomically."""
    write_text(path, json.dumps(to_python(data), indent=2, sort_keys=False) + "\n")


def write_toml(path: Path, data: dict[str, Any]) -> None:
    """``data`` as TOML (``dumps_toml``), atomically."""
    write_text(path, dumps_toml(to_python(data)))


def save_png(fig: Any, path: Path, dpi: int = 110) -> Path:
    """A matplotlib figure to ``path`` as PNG, atomically."""
    return atomic_write(path, lambda t: fig.savefig(t, dpi=dpi, format="png"))


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in list(v)) + "]"
    if v is None:
        return '""'
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_key(k: str) -> str:
    """A key as TOML writes it: bare where it may be, quoted otherwise (``"sensor.tau_T"`` is one
    key, not a dotted path)."""
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def dumps_toml(data: dict[str, Any]) -> str:
    """A minimal TOML writer for nested dicts of numbers, strings and lists; a list of dicts is
    an array of tables (``[[scenario]]``)."""
    lines: list[str] = []

    def is_tables(v: Any) -> bool:
        return isinstance(v, (list, tuple)) and len(v) > 0 and all(isinstance(x, dict) for x in v)

    def emit(table: dict[str, Any], prefix: str, header: str = "[{}]") -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict) and not is_tables(v)}
        if prefix and (scalars or header != "[{}]"):
            lines.append("\n" + header.format(prefix))
        for k, v in scalars.items():
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for k, v in table.items():
            name = f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k)
            if isinstance(v, dict):
                emit(v, name)
            elif is_tables(v):
                for item in v:
                    emit(item, name, "[[{}]]")

    emit(data, "")
    text = "\n".join(lines).lstrip("\n") + "\n"
    tomllib.loads(text)  # what we write must read back
    return text


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, with a clear error naming the file."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"file not found: '{p}'")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError as e:
        raise ValueError(f"'{p}' is not a TOML text file (not UTF-8: byte {e.object[e.start]:#04x} "
                         f"at offset {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"'{p}' is not valid TOML: {e}") from None
    except OSError as e:
        raise ValueError(f"'{p}' cannot be read ({e.strerror or e})") from None


def trajectory_arrays(traj: Any) -> dict[str, np.ndarray]:
    """Flat dict of the saved signals, SI, for ``trajectory.npz``."""
    out = {
        "t_s": traj.t, "T_e_K": traj.T_e, "T_r_K": traj.T_r, "T_ed_K": traj.T_ed,
        "omega_p_rad_s": traj.state.omega_p, "omega_f_rad_s": traj.state.omega_f,
        "P_Lp_Pa": traj.state.P_Lp, "P_Lf_Pa": traj.state.P_Lf,
        "X_p": traj.command.X_p, "X_f": traj.command.X_f,
        "Q_in_W": traj.dist.Q_in, "Q_o_W": traj.dist.Q_o, "T_inf_K": traj.dist.T_inf,
        "meas_T_e_K": traj.meas.T_e,
    }  # fmt: skip
    info = {"guard": traj.info.guard, "limit": traj.info.limit, **traj.info.signals}
    for k, v in info.items():
        out[f"info_{k}"] = v
    return {k: np.asarray(v) for k, v in out.items()}
