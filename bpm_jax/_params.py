"""Scaled model parameters of the borehole propagation model (model D).

Lengths are scaled by the bit-to-first-stabilizer distance ``ℓ1``, forces by
``F* = 3 EI / ℓ1²`` and moments by ``M* = F* ℓ1`` (seed, §2.4.3).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Params"]

#: The array leaves of `Params`, in pytree order: the one list every front end uses.
LEAF_NAMES = ("rss_position", "eta_pi", "epsilon", "walk", "flip", "weight", "clearance", "tilt_limit",
              "clearance_minor", "clearance_angle")
#: The leaves with one value per non-ideal stabilizer (the others are scalars).
PER_STABILIZER = ("clearance", "clearance_minor", "clearance_angle")
_LEAF_NAMES = LEAF_NAMES


def _is_concrete(x: Any) -> bool:
    """True for values whose numbers can be inspected before tracing."""
    if isinstance(x, jax.core.Tracer):
        return False
    return isinstance(x, (int, float, np.ndarray, np.generic, jax.Array, list, tuple))


def _as_leaf(x: Any) -> Any:
    # Python numbers, lists and NumPy arrays become JAX arrays of the default
    # float dtype; tracers and foreign objects (pytree sentinels) pass through.
    if isinstance(x, (bool,)):
        raise ValueError("boolean given where a number was expected")
    if isinstance(x, (int, float, list, tuple, np.ndarray, np.generic)):
        return jnp.asarray(x, dtype=jnp.result_type(float))
    return x


def _float(x: Any):
    """A JAX float array (the default float dtype for Python and NumPy inputs and
    for integer arrays; other float arrays and tracers keep theirs)."""
    if isinstance(x, (int, float, list, tuple, np.ndarray, np.generic)):
        return jnp.asarray(x, dtype=jnp.result_type(float))
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return x


def _values(x: Any) -> np.ndarray | None:
    if not _is_concrete(x):
        return None
    try:
        return np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        return None


def register_validated_pytree(cls, leaf_fields, static_fields=()):
    """Register a frozen dataclass whose constructor validates.

    Unflattening (JAX rebuilding the object from transformed leaves: gradients,
    tangents, optimizer states, vmap axis specs) bypasses ``__init__``, so only
    objects built by the user are validated.
    """
    keys = tuple(jax.tree_util.GetAttrKey(f) for f in leaf_fields)

    def flatten_with_keys(obj):
        return [(k, getattr(obj, f)) for k, f in zip(keys, leaf_fields)], tuple(getattr(obj, f) for f in static_fields)

    def flatten(obj):
        return [getattr(obj, f) for f in leaf_fields], tuple(getattr(obj, f) for f in static_fields)

    def unflatten(aux, leaves):
        obj = object.__new__(cls)
        for f, v in zip(static_fields, aux):
            object.__setattr__(obj, f, v)
        for f, v in zip(leaf_fields, leaves):
            object.__setattr__(obj, f, v)
        return obj

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)
    return cls


@dataclasses.dataclass(frozen=True)
class Params:
    """Scaled parameters of a BHA with ``n`` stabilizers (``n - 1`` non-ideal).

    **Arguments:**

    - `segments`: static tuple ``(λ_(1), …, λ_(n))`` of segment lengths; segment 1
      runs from the bit to stabilizer 1, segment ``k`` from stabilizer ``k-1`` to
      ``k``. ``λ_(1) = 1`` by the scaling. They fix the delay indices, so they are
      static (changing them recompiles).
    - `rss_position`: Δ, distance of the RSS pads from the bit, in (0, 1).
    - `eta_pi`: ηΠ > 0, lateral steering resistance times scaled weight on bit.
    - `epsilon`: ε = χ/η > 0, angular over lateral steering resistance (Πχ = ε·ηΠ).
    - `walk`: bit walk angle ϖ in radians, |ϖ| < π/2 (positive walks right).
    - `flip`: bit flip angle ς in radians, |ς| < π/2.
    - `weight`: scaled distributed weight w̃ = w ℓ1 / F* ≥ 0.
    - `clearance`: scaled radial clearance R̃* ≥ 0 of the non-ideal stabilizers
      1..n-1: a scalar (same for all) or one value per stabilizer; ``()`` when
      ``n = 1``. ``0`` makes a stabilizer ideal.
    - `tilt_limit`: bit-tilt saturation ψ* in radians, ``0 ≤ ψ* ≤ ∞``, or ``None``
      (default: no saturation, model D bit for bit). With a value the bit tilt
      ψ = θ0 − Θ0 is confined to the disc ``|ψ| ≤ ψ*``, the bit gauge carrying
      whatever lateral force would tilt it further (see `bpm_jax._step`; ψ* ≈
      gauge clearance / gauge length). ``None`` versus a value is static (the
      step solves one more contact row); ``inf`` is a value that never saturates,
      for sweeps that mix saturated and unsaturated cases.
    - `clearance_minor`: ``None`` (default: circular holes) or the minor semi-axis
      ``b`` of an elliptical clearance per non-ideal stabilizer (scalar or one per
      stabilizer), ``0 ≤ b ≤ clearance``; `clearance` is then the major semi-axis
      ``a``. The stabilizer centre is confined to that ellipse (`bpm_jax.contact.Ellipse`);
      ``b = clearance`` is the circle. Static like `tilt_limit` (``None`` or not).
    - `clearance_angle`: direction of the major axis from the high side (plane 2)
      toward plane 3, radians (scalar or one per stabilizer; default 0). Used only
      with `clearance_minor`.

    Every argument except `segments` is an array leaf, so `Params` can be built
    inside `jax.jit`, `jax.vmap` and `jax.grad`, and is itself a pytree (``grad``
    w.r.t. a `Params`, optax states, ``tree_map`` all work). Construction validates
    concrete values and raises `ValueError`; traced values are let through
    unchecked, and pytrees JAX rebuilds (gradients, tangents) are not validated.
    A batch axis may lead every leaf (for ``vmap`` over a stacked `Params`); the
    clearance then needs its stabilizer axis last, shape ``(B, n - 1)``.
    """

    segments: tuple[float, ...] = dataclasses.field(metadata=dict(static=True))
    rss_position: Any = 1.0 / 6.0
    eta_pi: Any = 0.5
    epsilon: Any = 0.1
    walk: Any = 0.0
    flip: Any = 0.0
    weight: Any = 0.0
    clearance: Any = ()
    tilt_limit: Any = None
    clearance_minor: Any = None
    clearance_angle: Any = None

    def __post_init__(self):
        segs = self.segments
        if not isinstance(segs, tuple):
            try:
                segs = tuple(float(s) for s in segs)
            except TypeError as e:
                raise ValueError("segments must be a tuple of floats (λ_(1), …, λ_(n))") from e
            object.__setattr__(self, "segments", segs)
        if len(segs) < 1:
            raise ValueError("segments must have at least one entry (n ≥ 1)")
        for k, s in enumerate(segs, start=1):
            if isinstance(s, (np.integer, np.floating)):
                s = float(s)
            if not (isinstance(s, (int, float)) and not isinstance(s, bool) and math.isfinite(s) and s > 0):
                raise ValueError(f"segment λ_({k}) = {s!r} must be a finite number > 0")
        if abs(segs[0] - 1.0) > 1e-12:
            raise ValueError(
                f"λ_(1) = {segs[0]!r}, but the scaling makes λ_(1) = 1 exactly: divide all "
                "segment lengths by the bit-to-first-stabilizer distance"
            )
        object.__setattr__(self, "segments", tuple(float(s) for s in segs))
        # validate what the user wrote (a Python 0.1 stays 0.1 in messages, even when
        # the leaves are stored in float32)
        given = {name: getattr(self, name) for name in _LEAF_NAMES}
        for name in _LEAF_NAMES:
            object.__setattr__(self, name, _as_leaf(getattr(self, name)))
        self._check(given)

    # -- validation of concrete values -------------------------------------------------
    def _check(self, given) -> None:
        m = len(self.segments) - 1

        def scalar(name):
            v = _values(given[name])
            if v is None:
                return None
            # a leading batch shape is allowed (for vmap over a batched Params); every
            # value is checked
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{name} = {v.tolist()!r} is not finite")
            return v

        d = scalar("rss_position")
        if d is not None and not np.all((0.0 < d) & (d < 1.0)):
            raise ValueError(
                f"rss_position Δ = {d!r} must lie strictly between 0 (bit) and 1 (first stabilizer)"
            )
        for name, sym in (("eta_pi", "ηΠ"), ("epsilon", "ε")):
            v = scalar(name)
            if v is not None and not np.all(v > 0):
                raise ValueError(f"{name} {sym} = {v.tolist()!r} must be > 0")
        for name in ("walk", "flip"):
            v = scalar(name)
            if v is not None and not np.all(np.abs(v) < math.pi / 2):
                raise ValueError(f"{name} = {v.tolist()!r} rad must satisfy |{name}| < π/2 (angles are in radians)")
        w = scalar("weight")
        if w is not None and np.any(w < 0):
            raise ValueError(f"weight w̃ = {w.tolist()!r} must be ≥ 0")
        c = _values(given["clearance"])
        if c is not None:
            if m == 0:
                if c.size != 0:
                    raise ValueError(
                        "a BHA with a single (ideal) stabilizer has no non-ideal stabilizers: "
                        "pass clearance=()"
                    )
            else:
                if c.ndim == 0 or c.shape[-1] == m:
                    pass
                else:
                    raise ValueError(
                        f"clearance must be a scalar or have one value per non-ideal stabilizer "
                        f"(n - 1 = {m}; a batch axis may lead), got shape {c.shape}"
                    )
                if not np.all(np.isfinite(c)):
                    raise ValueError("clearance contains a non-finite value")
                if np.any(c < 0):
                    raise ValueError(f"clearance R̃* must be ≥ 0, got {c.tolist()}")

        b = _values(given["clearance_minor"])
        if b is not None:
            if m == 0:
                raise ValueError("clearance_minor given, but the BHA has no non-ideal stabilizer")
            if not (b.ndim == 0 or b.shape[-1] == m):
                raise ValueError(f"clearance_minor must be a scalar or have n - 1 = {m} values, got shape {b.shape}")
            if not np.all(np.isfinite(b)) or np.any(b < 0):
                raise ValueError(f"clearance_minor b = {b.tolist()!r} must be finite and ≥ 0")
            if c is not None and np.any(np.broadcast_to(b, np.broadcast_shapes(b.shape, c.shape))
                                        > np.broadcast_to(c, np.broadcast_shapes(b.shape, c.shape))):
                raise ValueError(
                    f"clearance_minor b = {b.tolist()!r} must not exceed clearance a = {c.tolist()!r} (the major "
                    "semi-axis); swap them and add π/2 to clearance_angle")
        ang = _values(given["clearance_angle"])
        if ang is not None:
            if m == 0:
                raise ValueError("clearance_angle given, but the BHA has no non-ideal stabilizer")
            if not (ang.ndim == 0 or ang.shape[-1] == m) or not np.all(np.isfinite(ang)):
                raise ValueError(f"clearance_angle must be finite, a scalar or {m} values, got {ang.tolist()!r}")
        t = _values(given["tilt_limit"])
        if t is not None and not np.all(t >= 0):  # NaN fails too
            raise ValueError(
                f"tilt_limit ψ* = {t.tolist()!r} rad must be ≥ 0 (None, the default, or inf: no saturation)"
            )

    # -- derived, static geometry ------------------------------------------------------
    @property
    def n_stabilizers(self) -> int:
        """Number of stabilizers ``n`` (the last one is ideal)."""
        return len(self.segments)

    @property
    def n_nonideal(self) -> int:
        """Number of non-ideal stabilizers ``n - 1``."""
        return len(self.segments) - 1

    @property
    def stabilizer_positions(self) -> tuple[float, ...]:
        """Scaled stabilizer positions ``s̃_i = Σ_{k≤i} λ_(k)`` measured from the bit."""
        return tuple(float(x) for x in np.cumsum(self.segments))

    @property
    def bha_length(self) -> float:
        """Scaled BHA length ``λ = Σ λ_(k)``."""
        return float(sum(self.segments))

    @property
    def dtype(self):
        """The float dtype the simulator computes in for these parameters: JAX's
        promotion of every leaf's dtype (float32 leaves give a float32 rollout, also
        with x64 enabled; one float64 leaf makes it float64)."""
        leaves = [getattr(self, k) for k in _LEAF_NAMES]
        return jnp.result_type(*[v for v in leaves if v is not None and not isinstance(v, tuple)], float)

    def clearances(self) -> jax.Array:
        """Clearance per non-ideal stabilizer, shape ``(n - 1,)``."""
        m = self.n_nonideal
        c = jnp.asarray(self.clearance)
        if m == 0:
            return jnp.zeros((0,), dtype=self.dtype)
        return jnp.broadcast_to(c, (m,))

    @property
    def has_tilt_limit(self) -> bool:
        """Whether the bit-tilt saturation is modelled (`tilt_limit` is not ``None``)."""
        return self.tilt_limit is not None

    @property
    def has_ellipse(self) -> bool:
        """Whether the clearances are elliptical (`clearance_minor` is not ``None``)."""
        return self.clearance_minor is not None

    def walls(self):
        """Elliptical clearances: semi-axes ``(n - 1, 2)`` = (a, b) and major-axis
        angles ``(n - 1,)`` (a circle has ``a = b``)."""
        a = self.clearances()
        m = self.n_nonideal
        b = a if self.clearance_minor is None else jnp.broadcast_to(jnp.asarray(self.clearance_minor), (m,))
        ang = jnp.zeros_like(a) if self.clearance_angle is None else jnp.broadcast_to(
            jnp.asarray(self.clearance_angle), (m,))
        return jnp.stack([a, jnp.broadcast_to(b, a.shape).astype(a.dtype)], axis=-1), ang.astype(a.dtype)

    def replace(self, **changes) -> Params:
        """Copy with some fields changed (validated like the constructor)."""
        return dataclasses.replace(self, **changes)

    def _replace_unchecked(self, **changes) -> Params:
        # internal: a copy with leaves swapped and no validation (for values an
        # iteration produces, which may stray out of range before it converges)
        obj = object.__new__(type(self))
        for f in dataclasses.fields(self):
            object.__setattr__(obj, f.name, changes.get(f.name, getattr(self, f.name)))
        return obj


register_validated_pytree(Params, _LEAF_NAMES, ("segments",))
