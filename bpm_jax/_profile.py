"""Clearance profiles along the borehole: washouts, hole enlargement, elliptical zones.

A `ClearanceProfile` holds, for each of the ``m`` non-ideal stabilizers, its hole
clearance as a function of the scaled borehole length ξ (the depth along the hole,
in units of the BHA length scale), sampled on a uniform grid

``ξ_k = origin + k · spacing``,   ``k = 0, …, K − 1``:

- `major` ``(K, m)``: semi-axis ``a`` (the radial clearance ``R̃*`` for a circular hole),
- `minor` ``(K, m)``: semi-axis ``b ≤ a`` (defaults to `major`: a circle),
- `angle` ``(K, m)``: direction of the ``a``-axis, radians from the high side (plane 2)
  toward plane 3 (defaults to 0).

Column ``i`` belongs to stabilizer ``i`` (clearance = hole radius − stabilizer radius,
so stabilizers of different gauge see different clearances in the same hole). A ``(K,)``
or ``(K, 1)`` input is shared by all stabilizers (broadcast at lookup).

**Lookup** (`ClearanceProfile.at`): ``kind="linear"`` interpolates linearly between
samples (continuous; differentiable in ξ as well as in the samples); ``kind="step"`` is
piecewise constant, sample ``k`` holding on ``[ξ_k, ξ_{k+1})`` (a zone that starts at a
grid point is seen exactly from that depth on). Outside the grid the first/last sample
holds: depths above ``origin`` (including the pre-drilled hole at ξ < 0) see the first
sample. Angles are interpolated as numbers (unwrap them yourself; ``ψ`` and ``ψ + π``
are the same ellipse).

**Where a stabilizer is.** With the bit at ξ, stabilizer ``k`` sits at depth
``ξ − s̃_k`` (``s̃_k`` its distance behind the bit, the cumulative segment length), so
it sees ``profile.at(ξ − s̃_k)`` (`stabilizer_clearances`). A washout therefore reaches
the stabilizers one after another, each ``s̃_k`` after the bit.

All array fields are pytree leaves: a profile can be traced, vmapped over (batched
samples, ``origin`` or ``spacing``) and differentiated w.r.t. its samples. `kind` is static.
Concrete values are validated at construction (finite, ``a ≥ b ≥ 0``, ``spacing > 0``).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from ._params import _float as _float_any
from ._params import _values as _concrete
from ._params import register_validated_pytree

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._typing import ArrayLike


__all__ = ["ClearanceProfile", "stabilizer_clearances"]

_KINDS = ("linear", "step")


def _float(x):
    if isinstance(x, (bool, np.bool_)):
        raise ValueError("boolean given where a number was expected")
    return _float_any(x)


def _as_samples(name, x):
    x = _float(x)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"{name} must have shape (K,) or (K, m) (samples × stabilizers), got {tuple(x.shape)}")
    return x


@dataclasses.dataclass(frozen=True, init=False)
class ClearanceProfile:
    """Clearance (semi-axes and orientation) of each non-ideal stabilizer versus depth ξ.

    **Arguments:**

    - `major`: ``(K,)`` or ``(K, m)`` semi-axis ``a`` at ``ξ_k = origin + k·spacing``.
    - `minor`: same shape, semi-axis ``b`` with ``0 ≤ b ≤ a`` (default: `major`, a circle).
    - `angle`: same shape, ``a``-axis direction from the high side in rad (default 0).
    - `origin`: ξ of the first sample (default 0).
    - `spacing`: grid step ``> 0`` (default 1; irrelevant for ``K = 1``).
    - `kind`: ``"linear"`` (default) or ``"step"`` (module docstring).
    """

    major: Any
    minor: Any
    angle: Any
    origin: Any
    spacing: Any
    kind: str = dataclasses.field(metadata=dict(static=True))

    def __init__(self, major, minor=None, angle=None, *, origin=0.0, spacing=1.0, kind: str = "linear"):
        if kind not in _KINDS:
            raise ValueError(f"kind must be one of {_KINDS}, got {kind!r}")
        major = _as_samples("major", major)
        minor = major if minor is None else _as_samples("minor", minor)
        angle = jnp.zeros((1, 1), major.dtype) if angle is None else _as_samples("angle", angle)
        K = major.shape[0]
        if K < 1:
            raise ValueError("a clearance profile needs at least one sample (K ≥ 1)")
        if minor.shape[0] != K:
            raise ValueError(f"minor has {minor.shape[0]} samples, major has {K}")
        if angle.shape[0] not in (1, K):
            raise ValueError(f"angle has {angle.shape[0]} samples, major has {K}")
        m = max(major.shape[1], minor.shape[1], angle.shape[1])
        for name, x in (("major", major), ("minor", minor), ("angle", angle)):
            if x.shape[1] not in (1, m):
                raise ValueError(f"{name} has {x.shape[1]} stabilizer columns, expected 1 or {m}")
        major, minor, angle = (jnp.broadcast_to(x, (K, m)) for x in (major, minor, angle))
        origin = _float(origin)
        spacing = _float(spacing)
        object.__setattr__(self, "major", major)
        object.__setattr__(self, "minor", minor)
        object.__setattr__(self, "angle", angle)
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "spacing", spacing)
        object.__setattr__(self, "kind", kind)
        self._check()

    def _check(self) -> None:
        for name in ("major", "minor", "angle", "origin", "spacing"):
            v = _concrete(getattr(self, name))
            if v is not None and not np.all(np.isfinite(v)):
                raise ValueError(f"clearance profile {name} contains a non-finite value")
        for name in ("origin", "spacing"):
            v = getattr(self, name)
            if jnp.ndim(v) != 0:
                raise ValueError(f"{name} must be a scalar, got shape {jnp.shape(v)}")
        sp = _concrete(self.spacing)
        if sp is not None and not sp > 0:
            raise ValueError(f"spacing = {float(sp)!r} must be > 0")
        a, b = _concrete(self.major), _concrete(self.minor)
        if b is not None and np.any(b < 0):
            k, i = np.argwhere(b < 0)[0]
            raise ValueError(f"minor semi-axis must be ≥ 0; sample {k}, stabilizer {i} is {b[k, i]!r}")
        if a is not None and b is not None and np.any(a < b):
            k, i = np.argwhere(a < b)[0]
            raise ValueError(
                f"major semi-axis must be ≥ minor; sample {k}, stabilizer {i} has a = {a[k, i]!r} < b = {b[k, i]!r} "
                "(swap them and add π/2 to the angle)")

    # -- constructors ------------------------------------------------------------------------
    @classmethod
    def constant(cls, clearance, minor=None, angle=None) -> ClearanceProfile:
        """The same clearance at every depth: `clearance` scalar or ``(m,)`` (semi-axis ``a``),
        optional `minor` ``b`` and `angle`, same shapes."""
        row = lambda x: None if x is None else jnp.atleast_1d(_float(x))[None, :]
        return cls(row(clearance), row(minor), row(angle), kind="step")

    @classmethod
    def from_samples(cls, xi, major, minor=None, angle=None, *, kind: str = "linear") -> ClearanceProfile:
        """From samples at depths `xi` ``(K,)``, which must be increasing and uniformly spaced
        (resample with `numpy.interp` first otherwise). `major`/`minor`/`angle` as in the class."""
        x = _concrete(xi)
        if x is None:
            raise ValueError("from_samples needs concrete depths xi (use the constructor with origin/spacing under jit)")
        if x.ndim != 1 or x.size < 1:
            raise ValueError(f"xi must be a non-empty 1-D array of depths, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("xi contains a non-finite value")
        if x.size == 1:
            return cls(major, minor, angle, origin=float(x[0]), spacing=1.0, kind=kind)
        d = np.diff(x)
        if not np.all(d > 0):
            raise ValueError("xi must be strictly increasing")
        h = (x[-1] - x[0]) / (x.size - 1)
        if not np.allclose(d, h, rtol=1e-6, atol=0.0):
            raise ValueError(
                f"xi must be uniformly spaced (steps range {d.min():.6g}..{d.max():.6g}); "
                "resample the profile onto a uniform grid, e.g. with numpy.interp")
        if _as_samples("major", major).shape[0] != x.size:
            raise ValueError(f"xi has {x.size} depths but major has {_as_samples('major', major).shape[0]} samples")
        return cls(major, minor, angle, origin=float(x[0]), spacing=float(h), kind=kind)

    @classmethod
    def washout(cls, clearance, start, end, enlargement, *, spacing, length=None, minor=None,
                minor_enlargement=None, angle=None, origin=0.0, kind: str = "step") -> ClearanceProfile:
        """A gauge hole with an enlarged zone ``start ≤ ξ < end``.

        **Arguments:** `clearance` (scalar or ``(m,)``) the in-gauge semi-axis ``a``; `minor`
        (default `clearance`) the in-gauge ``b``; `enlargement` added to ``a`` and
        `minor_enlargement` (default `enlargement`; 0 gives a key-seat-like zone elongated
        along `angle`) added to ``b`` inside the zone; `angle` (scalar or ``(m,)``) the
        ``a``-axis direction; grid `origin`, `spacing` and `length` (default: up to one zone
        length past `end`). With ``kind="step"`` the zone covers the grid points in
        ``[start, end)``, i.e. ``start``/``end`` rounded up to the grid; with ``"linear"`` the
        edges ramp over one `spacing`.
        """
        for name, v in (("start", start), ("end", end), ("spacing", spacing), ("origin", origin)):
            if _concrete(v) is None or np.ndim(v) != 0 or not np.isfinite(float(v)):
                raise ValueError(f"washout {name} must be a concrete finite number, got {v!r}")
        start, end, spacing, origin = float(start), float(end), float(spacing), float(origin)
        if not spacing > 0:
            raise ValueError(f"spacing = {spacing!r} must be > 0")
        if not end > start:
            raise ValueError(f"washout end = {end!r} must be > start = {start!r}")
        length = end + (end - start) - origin if length is None else float(length)
        K = int(np.ceil(length / spacing - 1e-9)) + 1
        xi = origin + spacing * np.arange(K)
        inside = jnp.asarray((xi >= start - 1e-9 * spacing) & (xi < end - 1e-9 * spacing), dtype=jnp.result_type(float))
        a0 = jnp.atleast_1d(_float(clearance))
        b0 = a0 if minor is None else jnp.atleast_1d(_float(minor))
        da = jnp.atleast_1d(_float(enlargement))
        db = da if minor_enlargement is None else jnp.atleast_1d(_float(minor_enlargement))
        major = a0[None, :] + inside[:, None] * da[None, :]
        minor_ = b0[None, :] + inside[:, None] * db[None, :]
        ang = None if angle is None else jnp.atleast_1d(_float(angle))[None, :]
        return cls(major, minor_, ang, origin=origin, spacing=spacing, kind=kind)

    # -- queries -----------------------------------------------------------------------------
    @property
    def num_samples(self) -> int:
        return self.major.shape[0]

    @property
    def num_columns(self) -> int:
        """Stabilizer columns (1 when shared by all stabilizers)."""
        return self.major.shape[1]

    @property
    def depths(self):
        """Sample depths ``ξ_k`` ``(K,)``."""
        return self.origin + self.spacing * jnp.arange(self.num_samples, dtype=jnp.result_type(self.spacing))

    def _weights(self, xi):
        """Lower sample index and interpolation weight of the upper sample for depths `xi`."""
        K = self.num_samples
        s = (xi - self.origin) / self.spacing
        if K == 1:
            return jnp.zeros(jnp.shape(s), jnp.int32), jnp.zeros_like(s)
        s = jnp.clip(s, 0.0, K - 1.0)
        k = jnp.clip(jnp.floor(s), 0, K - 2)
        w = s - k  # in [0, 1]; w = 1 only at the last sample
        if self.kind == "step":
            w = jnp.where(w >= 1.0, 1.0, 0.0)
        return k.astype(jnp.int32), w

    def at(self, xi, column=None):
        """Clearance at depth(s) `xi`.

        **Arguments:** `xi` scalar or array ``(...)`` of depths; `column` optional integer
        array broadcastable against `xi` selecting a stabilizer column per depth (default:
        all columns).

        **Returns:** ``(axes, angle)``: with `column` ``None``, ``(..., C, 2)`` semi-axes
        ``(a, b)`` and ``(..., C)`` angles (``C`` = `num_columns`); with `column`, ``(..., 2)``
        and ``(...)``.
        """
        xi = _float(xi)
        k, w = self._weights(xi)
        k1 = jnp.minimum(k + 1, self.num_samples - 1)
        if column is None:
            rows = (k,), (k1,)
            w = w[..., None]
        else:
            col = jnp.asarray(column) if self.num_columns > 1 else jnp.zeros((), jnp.int32)
            col = jnp.broadcast_to(col, jnp.shape(k))
            rows = (k, col), (k1, col)

        # each field gathered on its own: no copy of the whole profile per evaluation
        # (a rollout evaluates it at every stage, inside the stage loop)
        def interp(a):
            lo, up = a[rows[0]], a[rows[1]]
            return lo + w * (up - lo)

        return jnp.stack([interp(self.major), interp(self.minor)], axis=-1), interp(self.angle)


register_validated_pytree(ClearanceProfile, ("major", "minor", "angle", "origin", "spacing"), ("kind",))


def stabilizer_clearances(profile: ClearanceProfile, xi: ArrayLike, positions: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """What each non-ideal stabilizer sees with the bit at depth `xi`.

    **Arguments:** `profile` a `ClearanceProfile` with 1 or ``m`` columns; `xi` the bit
    depth (scalar, may be traced); `positions` ``(m,)`` distances ``s̃_k`` of the
    stabilizers behind the bit (cumulative segment lengths, scaled).

    **Returns:** ``(axes, angle)``, ``(m, 2)`` and ``(m,)``: stabilizer ``k`` gets column
    ``k`` of the profile at depth ``xi − s̃_k`` (the ``axes``/``angle`` arguments of
    `solve_contact_ellipse`; ``axes[:, 0]`` is the radial clearance of a circular hole).
    """
    positions = _float(positions)
    m = positions.shape[0]
    if profile.num_columns not in (1, m):
        raise ValueError(f"profile has {profile.num_columns} stabilizer columns, positions has {m}")
    depth = _float(xi) - positions
    return profile.at(depth, column=jnp.arange(m))
