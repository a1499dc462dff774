"""Uncertainty of the plant, the scenario and the sensors: a TOML spec and a pure-JAX sampler.

A spec gives each uncertain quantity (a ``PlantParams`` path, ``scenario.Q_in|Q_o|T_inf`` or
``noise.sigma``) a distribution (normal, uniform or lognormal; the normal and lognormal
truncated) in a mode (relative, absolute or offset); ``check_spec`` rejects one whose support
leaves a valid range. Sample i comes from ``fold_in(key, i)`` alone. The format, the modes and
the guarantees: ``docs/uncertainty.md``; the bundled spec:
``jaxcool/data/uncertainty-default.toml``.
"""

from __future__ import annotations

import functools
import math
import warnings
import zlib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._params import RANGES, PlantParams, cast, range_text
from ._pytree import pytree_dataclass, replace
from ._scenario import SIGNAL_UNITS, Profile, Scenario
from ._simulate import PAPER_NOISE_SIGMA
from ._spec import DEFAULT_SPEC_FILE as DEFAULT_SPEC_FILE
from ._spec import DISTRIBUTIONS as DISTRIBUTIONS
from ._spec import MODES as MODES
from ._spec import NOISE_QUANTITIES as NOISE_QUANTITIES
from ._spec import SCENARIO_QUANTITIES as SCENARIO_QUANTITIES
from ._spec import Entry as Entry
from ._spec import SpecError as SpecError
from ._spec import UncertaintySpec as UncertaintySpec
from ._spec import load_spec as load_spec
from ._spec import parse_spec as parse_spec
from ._spec import spec_to_dict as spec_to_dict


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
            unit, (a, b) = SIGNAL_UNITS[q]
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
            unit, rng = RANGES[e.name.rsplit(".", 1)[-1]]
            if _outside(lo, hi, rng):
                raise SpecError(f"{why} {unit}, outside the valid {range_text(*rng)} {unit}: "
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


def sample(spec: UncertaintySpec, nominal_params: PlantParams, nominal_scenario: Scenario,
           key: Any, indices: Any, noise_sigma: float = PAPER_NOISE_SIGMA,
           mirror: bool = False) -> Samples:  # fmt: skip
    """Draw the samples ``indices`` (integers, shape (B,)) of ``spec`` around the nominals.

    Pure JAX and jitted (``spec``, ``noise_sigma`` and ``mirror`` are static; call it inside
    jit, vmap or with sharded ``indices``): sample i comes from ``jax.random.fold_in(key, i)``
    alone, so it is the same in any batch, chunk or device layout. The dtype follows
    ``nominal_params``. With concrete nominals ``check_spec`` runs first. ``noise_sigma`` is
    the nominal sensor sigma that ``noise.sigma`` scales (``SimConfig.noise_sigma``).
    ``mirror``: the antithetic twin of each sample, every standard draw negated (u -> -u on
    [-1, 1], z -> -z truncated symmetrically), so it has the same distribution and lies on the
    other side of each entry's centre.

    **Returns:** a ``Samples`` batch: leading axis B on every leaf.

    Example:
        >>> s = sample(load_spec(), bench(), get_scenario("paper-test2"),
        ...            jax.random.PRNGKey(0), jnp.arange(8))
        >>> s.params.C_e.shape
        (8,)
    """
    if _concrete((nominal_params, nominal_scenario)):
        check_spec(spec, nominal_params, nominal_scenario, noise_sigma)
    return draw(spec, nominal_params, nominal_scenario, key, jnp.asarray(indices), noise_sigma,
                mirror)


@functools.partial(jax.jit, static_argnums=(0, 5, 6))
def draw(spec: UncertaintySpec, nominal_params: PlantParams, nominal_scenario: Scenario,
            key: Any, indices: Any, noise_sigma: float, mirror: bool = False) -> Samples:  # fmt: skip
    dtype = jnp.asarray(nominal_params.C_e).dtype
    params = cast(nominal_params, dtype)
    scenario = cast(nominal_scenario, dtype)
    nominals = {e.name: _nominal(e, params, scenario, noise_sigma) for e in spec.entries}

    def one(i: Any) -> Samples:
        u, z = _standard_draws(spec, jax.random.fold_in(key, i))
        if mirror:
            u, z = -u, -z
        values = {e.name: _value(e, nominals[e.name], u[j], z[j], dtype)
                  for j, e in enumerate(spec.entries)}  # fmt: skip
        p, s, ns = apply(spec, params, scenario, values, noise_sigma)
        return Samples(index=i, values=values, params=p, scenario=s, noise_scale=ns)

    return jax.vmap(one)(indices)
