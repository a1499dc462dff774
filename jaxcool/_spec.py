"""Uncertainty specs: parsing and validating the TOML format of ``docs/uncertainty.md`` into a
hashable ``UncertaintySpec`` (the sampler is ``jaxcool.uncertainty``)."""

from __future__ import annotations

import dataclasses
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from ._params import bench, field_paths
from ._validate import ConfigError, check_choice, check_keys, check_number
from .io.files import read_toml

DISTRIBUTIONS = ("normal", "uniform", "lognormal")
MODES = ("relative", "absolute", "offset")
SCENARIO_QUANTITIES = ("Q_in", "Q_o", "T_inf")
NOISE_QUANTITIES = ("sigma",)
#: The keys each distribution takes besides ``dist`` and ``mode``.
_DIST_KEYS = {
    "normal": ("std", "mean", "truncate"),
    "uniform": ("low", "high", "spread"),
    "lognormal": ("sigma", "median", "truncate"),
}
_TOP_KEYS = ("params", "scenario", "noise", "description", "base")
#: The specs bundled in ``jaxcool/data`` (``uncertainty-<name>.toml``), selectable by name.
BUNDLED_SPECS = ("default", "hard")
DEFAULT_SPEC_FILE = "uncertainty-default.toml"


class SpecError(ConfigError):
    """A bad uncertainty spec: the message names the field, the value and what is valid."""


@dataclasses.dataclass(frozen=True)
class Entry:
    """One uncertain quantity, normalised: ``q = loc + scale * u`` (uniform, u in [-1, 1]),
    ``loc + scale * z`` (normal) or ``loc * exp(scale * z)`` (lognormal), z a standard normal
    truncated to [-truncate, truncate]. ``loc`` None is the mode's default center."""

    name: str  # "C_e", "pump.C_im", "scenario.T_inf", "noise.sigma"
    dist: str
    mode: str
    loc: float | None
    scale: float
    truncate: float
    source: tuple  # the entry's table as given, sorted (key, value) pairs (for the config)


@dataclasses.dataclass(frozen=True)
class UncertaintySpec:
    """A validated spec: a tuple of ``Entry`` (hashable, so it can be a static argument)."""

    entries: tuple[Entry, ...]
    description: str = ""

    @property
    def names(self) -> tuple[str, ...]:
        """The sampled quantities, in spec order (the columns of a sweep's samples.csv)."""
        return tuple(e.name for e in self.entries)


# ---------------------------------------------------------------------------------------------
# Parsing and validation.


def _number(where: str, value: Any) -> float:
    return float(check_number(where, value, error=SpecError))


def _entry(name: str, table: Any, prefix: str = "") -> Entry:
    where = prefix + (name if name.startswith(("scenario.", "noise.")) else f"params.{name}")
    if not isinstance(table, dict):
        raise SpecError(f"{where} = {table!r}: must be a table with 'dist'")
    dist = check_choice(f"{where}.dist", table.get("dist"), DISTRIBUTIONS, SpecError)
    mode = check_choice(f"{where}.mode", table.get("mode", "relative"), MODES, SpecError)
    allowed = ("dist", "mode", *_DIST_KEYS[dist])
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise SpecError(f"{where}: unknown key(s) {unknown} for a {dist}; valid: "
                        f"{', '.join(allowed)}")  # fmt: skip
    if name == "scenario.T_inf" and mode == "relative":
        raise SpecError(f"{where}.mode = 'relative' would scale kelvin; valid for "
                        "T_inf: absolute (the ambient level), offset (added to the profile)")  # fmt: skip
    if dist == "lognormal" and mode == "offset":
        raise SpecError(f"{where}: a lognormal needs mode 'relative' or "
                        "'absolute' (it is positive, an offset is not)")  # fmt: skip
    if name.startswith("noise.") and mode == "offset":
        raise SpecError(f"{where}.mode = 'offset' is invalid; valid for the "
                        "noise: relative, absolute")  # fmt: skip
    truncate = 3.0
    if "truncate" in table:
        truncate = _number(f"{where}.truncate", table["truncate"])
        if not 0.0 < truncate <= 10.0:
            raise SpecError(f"{where}.truncate = {truncate:g} must be in (0, 10] "
                            "standard deviations")  # fmt: skip
    num = {k: _number(f"{where}.{k}", v) for k, v in table.items() if k not in ("dist", "mode")}
    num.pop("truncate", None)
    loc: float | None
    if dist == "uniform":
        if "spread" in num:
            if "low" in num or "high" in num:
                raise SpecError(
                    f"{where}: give 'low' and 'high', or 'spread', not both"
                )
            loc, scale = None, num["spread"]
            if scale <= 0:
                raise SpecError(f"{where}.spread = {scale:g} must be > 0")
        else:
            if "low" not in num or "high" not in num:
                raise SpecError(f"{where} (uniform) needs 'low' and 'high' "
                                "(or 'spread')")  # fmt: skip
            if not num["low"] < num["high"]:
                raise SpecError(f"{where}: 'low' = {num['low']:g} must be below "
                                f"'high' = {num['high']:g}")  # fmt: skip
            loc, scale = (num["low"] + num["high"]) / 2, (num["high"] - num["low"]) / 2
    else:
        width = "std" if dist == "normal" else "sigma"
        if width not in num:
            raise SpecError(f"{where} ({dist}) needs '{width}'")
        scale = num[width]
        if scale <= 0:
            raise SpecError(f"{where}.{width} = {scale:g} must be > 0")
        loc = num.get("mean" if dist == "normal" else "median")
        if dist == "lognormal" and loc is not None and loc <= 0:
            raise SpecError(f"{where}.median = {loc:g} must be > 0")
    return Entry(name, dist, mode, loc, scale, truncate, tuple(sorted(table.items())))


def _param_entries(table: Any, prefix: str, valid: set[str], top: str = ""
                   ) -> list[tuple[str, Any]]:  # fmt: skip
    """Flatten ``params``: a table with ``dist`` is an entry, any other table a path prefix."""
    if not isinstance(table, dict):
        raise SpecError(f"{top}params{'.' + prefix[:-1] if prefix else ''} must be a table")
    out = []
    for k, v in table.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict) and "dist" not in v and path not in valid:
            out += _param_entries(v, path + ".", valid, top)
        else:
            if path not in valid:
                raise SpecError(f"{top}params: unknown parameter 'params.{path}'; "
                                f"valid: {', '.join(sorted(valid))}")  # fmt: skip
            out.append((path, v))
    return out


def parse_spec(data: dict[str, Any], prefix: str = "", source: str | Path | None = None
               ) -> UncertaintySpec:  # fmt: skip
    """Validate a spec dict (as read from TOML) into an ``UncertaintySpec``.

    ``base`` (optional): a bundled spec's name or a spec file (relative to the folder of
    ``source``, the file that holds ``data``); this spec is that one with each quantity it
    lists replaced (in the base's order) or added (after the base's).

    Raises ``SpecError`` (a ``ConfigError``) naming the field (under ``prefix``, e.g.
    ``"sweep.toml: uncertainty."``) and its valid values. The checks that need the nominal
    values (the sampled range stays valid) are ``check_spec``'s.

    Example:
        >>> spec = parse_spec({"params": {"C_e": {"dist": "normal", "std": 0.05}}})
    """
    top = prefix.rstrip(". ") or "uncertainty spec"
    check_keys(top, data, _TOP_KEYS, SpecError)
    valid = set(field_paths(bench()))
    items = _param_entries(data.get("params", {}), "", valid, prefix)
    for section, quantities in (("scenario", SCENARIO_QUANTITIES), ("noise", NOISE_QUANTITIES)):
        table = data.get(section, {})
        if not isinstance(table, dict):
            raise SpecError(f"{prefix}{section} must be a table")
        for k, v in table.items():
            if k not in quantities:
                raise SpecError(f"{prefix}{section}: unknown quantity '{section}.{k}' in the "
                                "uncertainty spec; "
                                f"valid: {', '.join(f'{section}.{q}' for q in quantities)}")  # fmt: skip
            items.append((f"{section}.{k}", v))
    names = [name for name, _ in items]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise SpecError(f"{top}: uncertainty for {twice} is given twice (a dotted key and a nested "
                        "table name the same parameter)")  # fmt: skip
    entries = tuple(_entry(name, table, prefix) for name, table in items)
    if "base" in data:
        entries = _on_base(data["base"], entries, prefix, source)
    if not entries:
        raise SpecError(f"{top}: the uncertainty spec samples nothing: give at least one of "
                        "[params.*], [scenario.*], [noise.sigma]")  # fmt: skip
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SpecError(f"{prefix}description = {description!r}: must be a string")
    return UncertaintySpec(entries, description)


def _on_base(base: Any, entries: tuple[Entry, ...], prefix: str,
             source: str | Path | None) -> tuple[Entry, ...]:  # fmt: skip
    """``entries`` laid over the spec named by ``base``: same name replaces, new ones append."""
    if not isinstance(base, str) or not base:
        raise SpecError(f"{prefix}base = {base!r}: must be a bundled spec's name "
                        f"({', '.join(BUNDLED_SPECS)}) or a spec file (.toml)")  # fmt: skip
    if base.endswith(".toml") and source is not None and not Path(base).is_absolute():
        base = str(Path(source).parent / base)
    if source is not None and Path(base).resolve() == Path(source).resolve():
        raise SpecError(f"{prefix}base = {base!r} names this spec itself")
    own = {e.name: e for e in entries}
    under = load_spec(base, f"{prefix}base").entries
    merged = tuple(own.pop(e.name, e) for e in under)
    return merged + tuple(e for e in entries if e.name in own)


def load_spec(path: str | Path | None = None, where: str = "uncertainty spec") -> UncertaintySpec:
    """Read and validate a spec: a TOML file, or a bundled spec by name (``BUNDLED_SPECS``;
    ``None`` is ``"default"``). ``where`` names the field that gave ``path`` in errors."""
    name = "default" if path is None else str(path)
    if not name.endswith(".toml") and not Path(name).exists():
        if name not in BUNDLED_SPECS:
            raise SpecError(f"{where} = {name!r}: not a bundled spec "
                            f"({', '.join(BUNDLED_SPECS)}) nor a .toml file")  # fmt: skip
        with resources.as_file(resources.files("jaxcool").joinpath(
                "data", f"uncertainty-{name}.toml")) as f:  # fmt: skip
            return parse_spec(tomllib.loads(f.read_text()), prefix=f"bundled spec {name!r}: ",
                              source=f)  # fmt: skip
    return parse_spec(read_toml(path), prefix=f"{path}: ", source=path)


def spec_to_dict(spec: UncertaintySpec) -> dict[str, Any]:
    """The spec as a TOML-ready dict that ``parse_spec`` reads back to an equal spec."""
    out: dict[str, Any] = {"description": spec.description} if spec.description else {}
    for e in spec.entries:
        section, name = (e.name.split(".", 1) if e.name.startswith(("scenario.", "noise."))
                         else ("params", e.name))  # fmt: skip
        out.setdefault(section, {})[name] = dict(e.source)
    return out
