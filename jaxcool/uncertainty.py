"""Uncertainty of the plant, the scenario and the sensors: a TOML spec and a pure-JAX sampler.

A spec gives each uncertain quantity a distribution (``jaxcool/data/uncertainty-default.toml``
is the bundled one, its ranges justified in its comments)::

    [params.C_e]            # a dotted path into PlantParams: C_e, pump.C_im, fan.valve.R, ...
    dist = "uniform"        # normal | uniform | lognormal
    mode = "relative"       # relative (nominal * q) | absolute (q) | offset (nominal + q)
    low = 0.85              # uniform: bounds of q (or `spread`: q in center -/+ spread)
    high = 1.15

    [params."pump.beta"]    # quoted dotted keys and nested tables ([params.pump.beta]) both work
    dist = "normal"
    std = 0.067             # normal: standard deviation of q; optional `mean`
    truncate = 3.0          # normal and lognormal are truncated at -/+ truncate std (default 3)

    [scenario.T_inf]        # Q_in, Q_o or T_inf: the whole profile moves
    dist = "uniform"
    mode = "absolute"       # the level (the profile's first knot) is set to q [K]
    low = 290.0
    high = 315.0

    [noise.sigma]           # sensor-noise standard deviation (sensor units), see below
    dist = "lognormal"
    sigma = 0.2             # lognormal: std of ln q; optional `median`

``q`` is the drawn number. Its center (the normal's ``mean``, the middle of a ``spread``, the
lognormal's ``median``) defaults to 1 (relative), the nominal value (absolute) or 0 (offset).
On a scenario profile ``relative`` scales its values and sinusoid amplitude, ``offset`` adds
to its values and ``absolute`` shifts it so that its first knot is ``q``; the recorded value
of a scenario quantity is that first-knot level (W or K), of a parameter its value (SI), of
the noise its sigma.

Every sample stays in the valid range of its field: the distributions have bounded support
(uniform, or truncated at ``truncate`` standard deviations) and ``check_spec`` rejects a spec
whose support leaves ``jaxcool._params``' range table (or the scenario signal ranges, or the
cross-field constraints omega_po < omega_p_max and P_L_paper < P_S) for the given nominal
values. Truncation keeps the draw exact (``jax.random.truncated_normal``), not clipped, so no
probability piles up at a bound; a normal truncated at 3 std has a std 0.987 times ``std``.

Sample i is drawn from ``jax.random.fold_in(key, i)`` and each quantity from a further
``fold_in`` by a hash of its name, so a sample's values depend neither on the batch size,
chunking or device count, nor on which other quantities the spec lists. The standard draws are
made in float32 and cast to the nominals' dtype, so float32 and float64 runs see the same
samples (to float32 rounding).

Sensor noise: ``SimConfig.noise_sigma`` is static (it recompiles), so ``noise.sigma`` reaches
a run as the dynamic factor ``Samples.noise_scale`` = sigma / nominal sigma, which ``simulate``
takes as its ``noise_scale`` argument.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
import zlib
from importlib import resources
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._params import _RANGES, PlantParams, _range_text, bench, cast, field_paths
from ._pytree import pytree_dataclass, replace
from ._scenario import _SIGNAL_UNITS, Profile, Scenario
from ._simulate import PAPER_NOISE_SIGMA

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
_TOP_KEYS = ("params", "scenario", "noise", "description")
DEFAULT_SPEC_FILE = "uncertainty-default.toml"


class SpecError(ValueError):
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


@pytree_dataclass
class Samples:
    """A batch of samples (every leaf has a leading sample axis).

    ``values``: each sampled quantity as applied (a parameter's SI value, a scenario profile's
    first-knot level [W or K], the noise sigma); ``params``, ``scenario``: the batched pytrees
    to simulate; ``noise_scale``: sampled sigma / nominal sigma [-] (see the module docstring).
    """

    index: Any
    values: dict
    params: PlantParams
    scenario: Scenario
    noise_scale: Any


# ---------------------------------------------------------------------------------------------
# Parsing and validation.


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"uncertainty '{where}' must be a number, got {value!r}")
    if not math.isfinite(value):
        raise SpecError(f"uncertainty '{where}' = {value!r} must be finite")
    return float(value)


def _entry(name: str, table: Any) -> Entry:
    where = name if name.startswith(("scenario.", "noise.")) else f"params.{name}"
    if not isinstance(table, dict):
        raise SpecError(f"uncertainty '{where}' must be a table with 'dist', got {table!r}")
    dist = table.get("dist")
    if dist not in DISTRIBUTIONS:
        raise SpecError(f"uncertainty '{where}.dist' = {dist!r} is invalid; valid: "
                        f"{', '.join(DISTRIBUTIONS)}")  # fmt: skip
    mode = table.get("mode", "relative")
    if mode not in MODES:
        raise SpecError(
            f"uncertainty '{where}.mode' = {mode!r} is invalid; valid: {', '.join(MODES)}"
        )
    allowed = ("dist", "mode", *_DIST_KEYS[dist])
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise SpecError(f"unknown key(s) {unknown} in uncertainty '{where}' ({dist}); valid: "
                        f"{', '.join(allowed)}")  # fmt: skip
    if name == "scenario.T_inf" and mode == "relative":
        raise SpecError(f"uncertainty '{where}.mode' = 'relative' would scale kelvin; valid for "
                        "T_inf: absolute (the ambient level), offset (added to the profile)")  # fmt: skip
    if dist == "lognormal" and mode == "offset":
        raise SpecError(f"uncertainty '{where}': a lognormal needs mode 'relative' or "
                        "'absolute' (it is positive, an offset is not)")  # fmt: skip
    if name.startswith("noise.") and mode == "offset":
        raise SpecError(f"uncertainty '{where}.mode' = 'offset' is invalid; valid for the "
                        "noise: relative, absolute")  # fmt: skip
    truncate = 3.0
    if "truncate" in table:
        truncate = _number(f"{where}.truncate", table["truncate"])
        if not 0.0 < truncate <= 10.0:
            raise SpecError(f"uncertainty '{where}.truncate' = {truncate:g} must be in (0, 10] "
                            "standard deviations")  # fmt: skip
    num = {k: _number(f"{where}.{k}", v) for k, v in table.items() if k not in ("dist", "mode")}
    num.pop("truncate", None)
    loc: float | None
    if dist == "uniform":
        if "spread" in num:
            if "low" in num or "high" in num:
                raise SpecError(
                    f"uncertainty '{where}': give 'low' and 'high', or 'spread', not both"
                )
            loc, scale = None, num["spread"]
            if scale <= 0:
                raise SpecError(f"uncertainty '{where}.spread' = {scale:g} must be > 0")
        else:
            if "low" not in num or "high" not in num:
                raise SpecError(f"uncertainty '{where}' (uniform) needs 'low' and 'high' "
                                "(or 'spread')")  # fmt: skip
            if not num["low"] < num["high"]:
                raise SpecError(f"uncertainty '{where}': 'low' = {num['low']:g} must be below "
                                f"'high' = {num['high']:g}")  # fmt: skip
            loc, scale = (num["low"] + num["high"]) / 2, (num["high"] - num["low"]) / 2
    else:
        width = "std" if dist == "normal" else "sigma"
        if width not in num:
            raise SpecError(f"uncertainty '{where}' ({dist}) needs '{width}'")
        scale = num[width]
        if scale <= 0:
            raise SpecError(f"uncertainty '{where}.{width}' = {scale:g} must be > 0")
        loc = num.get("mean" if dist == "normal" else "median")
        if dist == "lognormal" and loc is not None and loc <= 0:
            raise SpecError(f"uncertainty '{where}.median' = {loc:g} must be > 0")
    return Entry(name, dist, mode, loc, scale, truncate, tuple(sorted(table.items())))


def _param_entries(table: Any, prefix: str, valid: set[str]) -> list[tuple[str, Any]]:
    """Flatten ``params``: a table with ``dist`` is an entry, any other table a path prefix."""
    if not isinstance(table, dict):
        raise SpecError(
            f"uncertainty 'params{'.' + prefix[:-1] if prefix else ''}' must be a table"
        )
    out = []
    for k, v in table.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict) and "dist" not in v and path not in valid:
            out += _param_entries(v, path + ".", valid)
        else:
            if path not in valid:
                raise SpecError(f"unknown parameter 'params.{path}' in the uncertainty spec; "
                                f"valid: {', '.join(sorted(valid))}")  # fmt: skip
            out.append((path, v))
    return out


def parse_spec(data: dict[str, Any]) -> UncertaintySpec:
    """Validate a spec dict (as read from TOML) into an ``UncertaintySpec``.

    Raises ``SpecError`` (a ``ValueError``) naming the field and its valid values. The checks
    that need the nominal values (the sampled range stays valid) are ``check_spec``'s.

    Example:
        >>> spec = parse_spec({"params": {"C_e": {"dist": "normal", "std": 0.05}}})
    """
    if not isinstance(data, dict):
        raise SpecError(f"an uncertainty spec must be a table, got {type(data).__name__}")
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise SpecError(f"unknown uncertainty section(s) {unknown}; valid: {', '.join(_TOP_KEYS)}")
    valid = set(field_paths(bench()))
    items = _param_entries(data.get("params", {}), "", valid)
    for section, quantities in (("scenario", SCENARIO_QUANTITIES), ("noise", NOISE_QUANTITIES)):
        table = data.get(section, {})
        if not isinstance(table, dict):
            raise SpecError(f"uncertainty '{section}' must be a table")
        for k, v in table.items():
            if k not in quantities:
                raise SpecError(f"unknown quantity '{section}.{k}' in the uncertainty spec; "
                                f"valid: {', '.join(f'{section}.{q}' for q in quantities)}")  # fmt: skip
            items.append((f"{section}.{k}", v))
    names = [name for name, _ in items]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise SpecError(f"uncertainty for {twice} is given twice (a dotted key and a nested "
                        "table name the same parameter)")  # fmt: skip
    entries = tuple(_entry(name, table) for name, table in items)
    if not entries:
        raise SpecError("the uncertainty spec samples nothing: give at least one of "
                        "[params.*], [scenario.*], [noise.sigma]")  # fmt: skip
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SpecError("uncertainty 'description' must be a string")
    return UncertaintySpec(entries, description)


def load_spec(path: str | Path | None = None) -> UncertaintySpec:
    """Read and validate a spec TOML file; ``None`` or ``"default"`` is the bundled one."""
    from .io.files import read_toml

    if path is None or str(path) == "default":
        import tomllib

        text = resources.files("jaxcool").joinpath("data", DEFAULT_SPEC_FILE).read_text()
        return parse_spec(tomllib.loads(text))
    try:
        return parse_spec(read_toml(path))
    except SpecError as e:
        raise SpecError(f"{path}: {e}") from None


def spec_to_dict(spec: UncertaintySpec) -> dict[str, Any]:
    """The spec as a TOML-ready dict that ``parse_spec`` reads back to an equal spec."""
    out: dict[str, Any] = {"description": spec.description} if spec.description else {}
    for e in spec.entries:
        section, name = (e.name.split(".", 1) if e.name.startswith(("scenario.", "noise."))
                         else ("params", e.name))  # fmt: skip
        out.setdefault(section, {})[name] = dict(e.source)
    return out


def _nominal(e: Entry, params: PlantParams, scenario: Scenario, noise_sigma: float) -> Any:
    """The nominal value a relative or offset entry acts on (a profile's first knot)."""
    if e.name.startswith("scenario."):
        return getattr(scenario, e.name.split(".", 1)[1]).values[0]
    if e.name.startswith("noise."):
        return noise_sigma
    return _get(params, e.name)


def _get(obj: Any, path: str) -> Any:
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _set(obj: Any, parts: list[str], value: Any) -> Any:
    if len(parts) == 1:
        return replace(obj, **{parts[0]: value})
    return replace(obj, **{parts[0]: _set(getattr(obj, parts[0]), parts[1:], value)})


def _center(e: Entry, nominal: Any) -> Any:
    """The distribution's center: given, or the mode's default (1, the nominal, 0)."""
    if e.loc is not None:
        return e.loc
    return {"relative": 1.0, "absolute": nominal, "offset": 0.0}[e.mode]


def support(e: Entry, nominal: float) -> tuple[float, float]:
    """The smallest and largest value entry ``e`` can give for a nominal value."""
    t = e.truncate
    loc = _center(e, nominal)
    if e.dist == "uniform":
        q = (loc - e.scale, loc + e.scale)
    elif e.dist == "normal":
        q = (loc - t * e.scale, loc + t * e.scale)
    else:
        q = (loc * math.exp(-t * e.scale), loc * math.exp(t * e.scale))
    if e.mode == "relative":
        v = (nominal * q[0], nominal * q[1])
    elif e.mode == "offset":
        v = (nominal + q[0], nominal + q[1])
    else:
        v = q
    return min(v), max(v)


def _outside(lo: float, hi: float, rng: tuple[float, float, bool, bool]) -> bool:
    a, b, a_open, b_open = rng
    return (lo <= a if a_open else lo < a) or (hi >= b if b_open else hi > b)


def check_spec(spec: UncertaintySpec, params: PlantParams, scenario: Scenario,
               noise_sigma: float = PAPER_NOISE_SIGMA) -> UncertaintySpec:  # fmt: skip
    """Check that every sample of ``spec`` is valid around these nominal values.

    Needs concrete values (call it outside jit); raises ``SpecError`` naming the quantity, the
    value its distribution reaches and the valid range. A relative entry on a zero nominal
    (e.g. ``pump.T_L0`` with quadratic loads) only warns: it samples zero. Returns ``spec``.
    """
    bounds: dict[str, tuple[float, float]] = {}
    for e in spec.entries:
        nominal = np.asarray(_nominal(e, params, scenario, noise_sigma), dtype=float)
        if nominal.ndim:
            raise SpecError(f"uncertainty '{e.name}' needs a scalar nominal value (got an array "
                            f"of shape {nominal.shape}: sample around one parameter set)")  # fmt: skip
        nominal = float(nominal)
        is_param = not e.name.startswith(("scenario.", "noise."))
        if is_param and e.mode == "relative" and nominal == 0.0:
            warnings.warn(f"uncertainty '{e.name}' is relative but its nominal value is 0, so it "
                          "never changes (use mode = 'absolute' or 'offset' to vary it)",
                          stacklevel=2)  # fmt: skip
        lo, hi = support(e, nominal)
        bounds[e.name] = (lo, hi)
        why = f"the distribution of uncertainty '{e.name}' reaches [{lo:g}, {hi:g}]"
        if e.name.startswith("scenario."):
            q = e.name.split(".", 1)[1]
            unit, (a, b) = _SIGNAL_UNITS[q]
            if e.mode == "relative" and nominal == 0.0:
                raise SpecError(f"uncertainty '{e.name}' is relative, but the scenario's {q} "
                                f"starts at 0 {unit}: use mode = 'offset' or 'absolute'")  # fmt: skip
            prof = getattr(scenario, q)
            vals, amp = np.asarray(prof.values, float), abs(float(prof.amplitude))
            if e.mode == "relative":
                moved = [vals * f + sign * amp * abs(f) for f in (lo / nominal, hi / nominal)
                         for sign in (-1, 1)]  # fmt: skip
            else:
                moved = [vals + d + sign * amp for d in (lo - nominal, hi - nominal)
                         for sign in (-1, 1)]  # fmt: skip
            ext = [min(m.min() for m in moved), max(m.max() for m in moved)]
            if ext[0] < a or ext[1] > b:
                raise SpecError(f"{why} {unit}: the {q} profile would reach [{ext[0]:g}, "
                                f"{ext[1]:g}] {unit}, outside the valid [{a:g}, {b:g}] {unit}")  # fmt: skip
        elif e.name.startswith("noise."):
            if lo < 0.0:
                raise SpecError(f"{why}: a noise sigma must be >= 0")
            if nominal <= 0.0:
                raise SpecError(f"uncertainty '{e.name}' needs a nominal noise sigma > 0 "
                                f"(got {nominal:g}): the sample is a scale of it")  # fmt: skip
        else:
            unit, rng = _RANGES[e.name.rsplit(".", 1)[-1]]
            if _outside(lo, hi, rng):
                raise SpecError(f"{why} {unit}, outside the valid {_range_text(*rng)} {unit}: "
                                "narrow it (or lower 'truncate')")  # fmt: skip

    def span(name: str) -> tuple[float, float]:
        v = float(np.asarray(_get(params, name)))
        return bounds.get(name, (v, v))

    if span("omega_po")[1] >= span("omega_p_max")[0]:
        raise SpecError("the uncertainty of 'omega_po' and 'omega_p_max' lets omega_po reach "
                        "omega_p_max; valid: omega_po < omega_p_max in every sample")  # fmt: skip
    for m in ("pump", "fan"):
        if span(f"{m}.P_L_paper")[1] >= span(f"{m}.P_S")[0]:
            raise SpecError(f"the uncertainty of '{m}.P_L_paper' and '{m}.P_S' lets P_L_paper "
                            "reach P_S; valid: P_L_paper < P_S in every sample")  # fmt: skip
    return spec


# ---------------------------------------------------------------------------------------------
# Sampling.

_TAG_MASK = 0x7FFFFFFF


def tag(name: str) -> int:
    """The ``fold_in`` datum of a quantity's stream: a hash of its name (31 bits)."""
    return zlib.crc32(name.encode()) & _TAG_MASK


def _standard_draws(spec: UncertaintySpec, key: Any) -> tuple[Any, Any]:
    """Every entry's standard draws from its own stream ``fold_in(key, tag(name))``: a uniform
    on [-1, 1] and a normal truncated to [-truncate, truncate], shape (E,) each, float32 (so
    float32 and float64 runs get the same samples). One vmapped call each keeps the compile
    small; each element equals the scalar draw from its key."""
    tags = jnp.asarray([tag(e.name) for e in spec.entries], jnp.uint32)
    t = jnp.asarray([e.truncate for e in spec.entries], jnp.float32)
    keys = jax.vmap(lambda d: jax.random.fold_in(key, d))(tags)
    u = jax.vmap(lambda k: jax.random.uniform(k, (), jnp.float32, -1.0, 1.0))(keys)
    z = jax.vmap(lambda k, b: jax.random.truncated_normal(k, -b, b, (), jnp.float32))(keys, t)
    return u, z


def _value(e: Entry, nominal: Any, u: Any, z: Any, dtype: Any) -> Any:
    """Entry ``e``'s value from its standard draws (``u`` uniform, ``z`` truncated normal)."""
    loc = _center(e, nominal)
    if e.dist == "uniform":
        q = loc + e.scale * u.astype(dtype)
    elif e.dist == "normal":
        q = loc + e.scale * z.astype(dtype)
    else:
        q = loc * jnp.exp(e.scale * z.astype(dtype))
    if e.mode == "relative":
        return nominal * q
    return nominal + q if e.mode == "offset" else q


def apply(spec: UncertaintySpec, params: PlantParams, scenario: Scenario, values: dict[str, Any],
          noise_sigma: float = PAPER_NOISE_SIGMA) -> tuple[PlantParams, Scenario, Any]:  # fmt: skip
    """Put one sample's ``values`` (as in ``Samples.values``) into the nominal pytrees.

    Pure and differentiable in ``values``: ``jax.grad`` through ``apply`` and ``simulate``
    gives a metric's sensitivity to each sampled quantity. Returns (params, scenario,
    noise_scale).
    """
    noise_scale = jnp.ones((), jnp.asarray(params.C_e).dtype)
    for e in spec.entries:
        v = values[e.name]
        if e.name.startswith("noise."):
            noise_scale = v / noise_sigma
        elif e.name.startswith("scenario."):
            q = e.name.split(".", 1)[1]
            prof: Profile = getattr(scenario, q)
            if e.mode == "relative":
                f = v / prof.values[0]
                prof = replace(prof, values=prof.values * f, amplitude=prof.amplitude * f)
            else:
                prof = replace(prof, values=prof.values + (v - prof.values[0]))
            scenario = replace(scenario, **{q: prof})
        else:
            params = _set(params, e.name.split("."), v)
    return params, scenario, noise_scale


def _concrete(tree: Any) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


#: What the controller may know of a sampled plant (``controller_model`` of ``run_sweep`` and
#: of a robust tuning's ``[risk]``): the nominal model, or each sample's own parameters.
CONTROLLER_MODELS = ("nominal", "plant")


def varying_scenario_leaves(spec: UncertaintySpec, scenario: Scenario) -> tuple[bool, ...]:
    """Which leaves of ``scenario`` (in ``jax.tree_util`` order) differ between samples of
    ``spec``: what ``apply`` writes, the ``values`` of a sampled profile and, in relative mode,
    its ``amplitude``. A batch can share the other leaves instead of repeating them per sample;
    that matters for speed: a profile's sinusoid is then evaluated once per time for the whole
    batch, not once per sample (``sweep._batch``)."""
    mode = {e.name.split(".", 1)[1]: e.mode for e in spec.entries if e.name.startswith("scenario.")}
    flags = []
    for path, _ in jax.tree_util.tree_flatten_with_path(scenario)[0]:
        names = [k.name for k in path if isinstance(k, jax.tree_util.GetAttrKey)]
        field, leaf = names[0], names[-1]
        flags.append(field in mode and (leaf == "values"
                                        or (leaf == "amplitude" and mode[field] == "relative")))
    return tuple(flags)


def split_scenarios(batch: Scenario, flags: tuple[bool, ...]) -> tuple[list, list]:
    """A batched ``Scenario`` -> (its varying leaves, batched; the others, from sample 0)."""
    leaves = jax.tree_util.tree_leaves(batch)
    return ([x for x, f in zip(leaves, flags, strict=True) if f],
            [x[0] for x, f in zip(leaves, flags, strict=True) if not f])  # fmt: skip


def merge_scenario(treedef: Any, flags: tuple[bool, ...], rows: list, shared: list) -> Scenario:
    """One sample's ``Scenario`` from ``split_scenarios``'s parts (``rows`` already indexed)."""
    r, s = iter(rows), iter(shared)
    return jax.tree_util.tree_unflatten(treedef, [next(r) if f else next(s) for f in flags])


def sample(spec: UncertaintySpec, nominal_params: PlantParams, nominal_scenario: Scenario,
           key: Any, indices: Any, noise_sigma: float = PAPER_NOISE_SIGMA) -> Samples:  # fmt: skip
    """Draw the samples ``indices`` (integers, shape (B,)) of ``spec`` around the nominals.

    Pure JAX and jitted (``spec`` and ``noise_sigma`` are static; call it inside jit, vmap or
    with sharded ``indices``): sample i comes from ``jax.random.fold_in(key, i)`` alone, so it
    is the same in any batch, chunk or device layout. The dtype follows ``nominal_params``.
    With concrete nominals ``check_spec`` runs first. ``noise_sigma`` is the nominal sensor
    sigma that ``noise.sigma`` scales (``SimConfig.noise_sigma``).

    **Returns:** a ``Samples`` batch: leading axis B on every leaf.

    Example:
        >>> s = sample(load_spec(), bench(), get_scenario("paper-test2"),
        ...            jax.random.PRNGKey(0), jnp.arange(8))
        >>> s.params.C_e.shape
        (8,)
    """
    if _concrete((nominal_params, nominal_scenario)):
        check_spec(spec, nominal_params, nominal_scenario, noise_sigma)
    return _sample(spec, nominal_params, nominal_scenario, key, jnp.asarray(indices), noise_sigma)


@functools.partial(jax.jit, static_argnums=(0, 5))
def _sample(spec: UncertaintySpec, nominal_params: PlantParams, nominal_scenario: Scenario,
            key: Any, indices: Any, noise_sigma: float) -> Samples:  # fmt: skip
    dtype = jnp.asarray(nominal_params.C_e).dtype
    params = cast(nominal_params, dtype)
    scenario = cast(nominal_scenario, dtype)
    nominals = {e.name: _nominal(e, params, scenario, noise_sigma) for e in spec.entries}

    def one(i: Any) -> Samples:
        u, z = _standard_draws(spec, jax.random.fold_in(key, i))
        values = {e.name: _value(e, nominals[e.name], u[j], z[j], dtype)
                  for j, e in enumerate(spec.entries)}  # fmt: skip
        p, s, ns = apply(spec, params, scenario, values, noise_sigma)
        return Samples(index=i, values=values, params=p, scenario=s, noise_scale=ns)

    return jax.vmap(one)(indices)
