"""Batched nonlinear sweeps: many parameter sets, per-case metrics, bounded memory.

`sweep` runs the simulator over a grid or a list of parameter sets with `jax.vmap`,
a chunk of cases at a time (so memory stays bounded for 10⁵ cases), sharded over all
available JAX devices with `jax.sharding`, and reduces every trajectory on the fly
to a handful of metrics (no trajectory is stored).

The cases come from a grid, a batched `Params` or a list, or `Samples` drawn from
distributions (`bpm_jax._sampling`). With ``store=PATH`` every chunk's inputs and
metrics go to a Parquet store as soon as the chunk is done (`bpm_jax._store`), which
``resume=True`` continues; with ``cluster=`` the chunks run as tasks of a Dask
cluster that write into the same store (`bpm_jax._cluster`). All of them evaluate the
same jitted chunk (`_Runner`), the vmap of `simulate`'s rollout.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from ._actuation import per_step_forces
from ._compile import jit
from ._control import Controller, check_controller
from ._metrics import _PER_STAB_METRICS, _PLANES, METRICS, STATUS, _columns
from ._observers import StabilityMetrics
from ._options import _check_walls, _chunk_size, _n_steps
from ._params import LEAF_NAMES, PER_STABILIZER, Params
from ._rollout import _simulate
from ._step import make_grid
from .contact import check_smoothing
from .kinematics import as_kinematics

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._profile import ClearanceProfile
    from ._sampling import Samples
    from ._typing import ArrayLike, KinematicsLike, RssFrame, RssLike


__all__ = ["sweep", "SweepResult", "STATUS", "METRICS", "load_sweep"]

_LEAVES = LEAF_NAMES
_PER_STAB = PER_STABILIZER
#: A factor on the whole RSS force schedule, per case (gridded or sampled like a leaf).
RSS_SCALE = "rss_scale"
_SWEEPABLE = _LEAVES + (RSS_SCALE,)


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """Per-case metrics of a `sweep`; every array has the sweep's `shape` in front.

    Windows: the last ``2w`` steps are split into W1 (earlier) and W2 (the final
    ``w`` steps, ``w`` = `window` · steps_per_unit).

    - `shape`: the grid's shape (one axis per `grid` entry) or ``(B,)`` for a list.
    - `cases`: the swept Params leaves, name → array of `shape` (clearance:
      ``shape + (n-1,)``).
    - `curvature`: ``(..., 2)`` least-squares slope dΘ0/dξ over W2, per unit ℓ1
      (plane 2 build, plane 3 turn): the steady curvature once transients decayed.
    - `final_direction`, `final_tilt`: ``(..., 2)`` Θ0 and ψ = θ0 − Θ0 at ξ = length.
    - `growth_rate`: envelope growth rate per unit ℓ1 of the oscillation, from the
      largest tilt rate |dψ/dξ| in W2 against W1 (≈ Re s of the dominant root).
    - `amplitude`: half the peak-to-peak bit tilt in W2, max over the planes (rad).
    - `status`: int code into `STATUS`: settled (tilt rate in W2 below 10⁻⁶ of its
      peak), decaying, bounded (|growth_rate| ≤ `rate_tol`), growing, blew_up.
    - `contact_fraction`: ``(..., n-1)`` fraction of the steps with each non-ideal
      stabilizer on the wall.
    - `max_contact_force`: ``(..., n-1)`` largest |F_i| (scaled).
    - `ncp_residual_max`: largest contact KKT residual over the run.
    - `blew_up`: a direction became non-finite or the bit tilt |ψ| exceeded
      `blowup` rad (far outside the small-tilt model). Metrics of such cases are
      computed from clipped values (so no NaN or inf leaks out) and are
      meaningless; `status` says "blew_up".
    - `blowup_at`: ξ where the case blew up (`length` if it did not).

    Limit cycles (bit-tilt saturation, `Params.tilt_limit`), from the hole
    curvature κ = dΘ0/dξ in W2 about its W1 mean:

    - `pitch`: period of the oscillation along the hole, in ℓ1 (times ℓ1 gives
      metres), from the mean crossings of κ in the plane where it swings most:
      ``2 (t_last − t_first)/k`` with t_last the last crossing of t_first's type
      (k, even, half-periods after it, so an offset of the W1 mean from the cycle's
      centre cancels). NaN with fewer than 3 crossings, and for settled or blown-up
      cases.
    - `curvature_amplitude`: half the peak-to-peak κ in W2, max over the planes
      (rad per ℓ1): the dogleg oscillation.
    - `spiral_radius`: lateral amplitude of the hole axis about its mean path,
      ``curvature_amplitude · (pitch/2π)²`` (exact for a helix or a sine; ℓ1 units).
    - `circularity`: ``min |ψ − ψ̄| / max |ψ − ψ̄|`` over W2 (ψ̄ the W1 mean tilt):
      near 1 for a circular spiral, near 0 for planar rippling.
    - `saturated_fraction`: fraction of the W2 steps with the bit gauge loaded
      (|ψ| = ψ*); `max_gauge_force`: largest gauge force |G| over the run.
    """

    shape: tuple[int, ...]
    cases: dict
    curvature: np.ndarray
    final_direction: np.ndarray
    final_tilt: np.ndarray
    growth_rate: np.ndarray
    amplitude: np.ndarray
    status: np.ndarray
    contact_fraction: np.ndarray
    max_contact_force: np.ndarray
    ncp_residual_max: np.ndarray
    blew_up: np.ndarray
    blowup_at: np.ndarray
    pitch: np.ndarray
    curvature_amplitude: np.ndarray
    spiral_radius: np.ndarray
    circularity: np.ndarray
    saturated_fraction: np.ndarray
    max_gauge_force: np.ndarray
    #: the inputs that vary from case to case (grid axes in order, sampled names, or
    #: the leaves that differ between the cases of a list or batch)
    swept: tuple = ()
    #: for a grid: ``((name, values), ...)``, one per axis
    grid_axes: tuple = ()

    @property
    def stable(self) -> np.ndarray:
        """True where the oscillation settled or decays."""
        return self.status <= 1

    def status_names(self) -> np.ndarray:
        """`status` as strings."""
        return np.asarray(STATUS)[self.status]

    def to_dataframe(self):
        """A pandas DataFrame, one row per case (index ``case``, in C order over the
        shape): the swept inputs (per-stabilizer leaves as ``clearance_1``, …), then
        every metric (planes as ``curvature_2``/``curvature_3``, stabilizers as
        ``max_contact_force_1``, …; `status` as a categorical of its names). Needs pandas."""
        import pandas as pd

        n = int(np.prod(self.shape, dtype=int))
        cols: dict[str, Any] = {}
        for name in self.swept:
            cols.update(_flat_columns(name, np.asarray(self.cases[name]), self.shape, n))
        for name in METRICS:
            v = np.asarray(getattr(self, name))
            if name == "status":
                cols[name] = pd.Categorical.from_codes(v.reshape(n).astype(int), categories=list(STATUS))
            else:
                cols.update(_flat_columns(name, v, self.shape, n))
        return pd.DataFrame(cols, index=pd.RangeIndex(n, name="case"))

    def to_xarray(self):
        """An xarray Dataset of the metrics. A grid's dimensions are its axes, with the
        axis values as coordinates (an axis of per-stabilizer rows gets an index and a
        ``NAME_values`` coordinate); other sweeps have one dimension ``case``, with the
        swept inputs as coordinates along it. Planes are the dimension ``plane``
        (2, 3), stabilizers ``stabilizer`` (1 … n - 1); `status` holds the codes of
        `STATUS` (attribute ``names``). Needs xarray."""
        import xarray as xr

        m = self.contact_fraction.shape[-1]
        coords: dict[str, Any] = {"plane": [2, 3], "stabilizer": np.arange(1, m + 1)}
        if self.grid_axes:
            dims = tuple(name for name, _ in self.grid_axes)
            for name, values in self.grid_axes:
                v = np.asarray(values)
                if v.ndim == 1:
                    coords[name] = v
                else:
                    coords[name] = np.arange(v.shape[0])
                    coords[f"{name}_values"] = ((name, "stabilizer"), v)
        else:
            dims = ("case",) if self.shape else ()
            if dims:
                coords["case"] = np.arange(self.shape[0])
            for name in self.swept:
                v = np.asarray(self.cases[name])
                coords[name] = (dims + (("stabilizer",) if v.ndim > len(self.shape) else ()), v)
        data = {}
        for name in METRICS:
            v = np.asarray(getattr(self, name))
            tail = ("plane",) if name in _PLANES else ("stabilizer",) if name in _PER_STAB_METRICS else ()
            data[name] = (dims + tail, v)
        ds = xr.Dataset(data, coords=coords)
        ds["status"].attrs["names"] = list(STATUS)
        return ds


def _flat_columns(name, v, shape, n):
    tail = v.shape[len(shape):]
    flat = v.reshape((n,) + tail)
    if tail == ():
        return {name: flat}
    return {col: flat[:, i] for i, col in enumerate(_columns(name, tail))}


# -- cases ------------------------------------------------------------------------------


def _leaf_values(params: Params, name: str):
    v = getattr(params, name)
    if v is None:
        return None
    if isinstance(v, jax.core.Tracer):
        raise ValueError("sweep is a host-side driver: pass concrete Params (it vmaps and jits itself)")
    return np.asarray(v, dtype=float)


def _cases_from_params(params: Params):
    """Leaves of a Params whose leaves may carry a common leading batch shape."""
    m = params.n_nonideal
    shapes: list[tuple[int, ...]] = []
    vals: dict[str, Any] = {}
    for name in _LEAVES:
        v = _leaf_values(params, name)
        if v is None:  # tilt_limit=None: no saturation; no clearance_minor: circles
            vals[name] = None
            continue
        if name in _PER_STAB:
            if m == 0:
                vals[name] = None
                continue
            batch = v.shape[:-1] if v.ndim >= 1 else ()
            if v.ndim == 0:
                v = np.broadcast_to(v, (m,))
        else:
            batch = v.shape
        vals[name] = v
        shapes.append(batch)
    try:
        shape = np.broadcast_shapes(*shapes)
    except ValueError as e:
        raise ValueError(f"the batch shapes of the Params leaves do not broadcast: {shapes}") from e
    return vals, tuple(shape)


def _cases_from_list(params):
    segs = params[0].segments
    if any(p.segments != segs for p in params):
        raise ValueError("every Params in a sweep must have the same segments (they fix the grid)")
    per = [_cases_from_params(p) for p in params]
    if any(s != () for _, s in per):
        raise ValueError("a list of Params must hold unbatched Params")
    m = params[0].n_nonideal
    vals = {}
    for name in _LEAVES:
        if name in _PER_STAB and m == 0:
            vals[name] = None
        elif name in ("clearance_minor", "clearance_angle"):
            # circles join ellipses as b = a, angle 0
            t = [v[name] for v, _ in per]
            fill = [v["clearance"] if name == "clearance_minor" else np.zeros(m) for v, _ in per]
            vals[name] = None if all(x is None for x in t) else np.stack(
                [np.broadcast_to(f if x is None else x, (m,)) for x, f in zip(t, fill)])
        elif name == "tilt_limit":
            # cases without a tilt limit join those with one as ψ* = ∞ (never saturates)
            t = [v[name] for v, _ in per]
            vals[name] = None if all(x is None for x in t) else np.asarray(
                [np.inf if x is None else x for x in t], dtype=float)
        else:
            vals[name] = np.stack([v[name] for v, _ in per])
    return vals, (len(params),)


def _tail(name, m):
    return (m,) if name in _PER_STAB else ()


def _broadcast_base(base, k, m):
    return {name: np.array(np.broadcast_to(v, (k,) + _tail(name, m)), dtype=float)
            for name, v in base.items() if v is not None}


class _Cases:
    """The cases of a sweep, produced a block at a time (`block`): ``{leaf: (k, …)}``
    for every leaf the cases carry (and ``rss_scale`` when it is swept), float64."""

    shape: tuple[int, ...]
    n: int
    swept: tuple[str, ...]
    grid_axes: tuple = ()

    def block(self, a: int, b: int) -> dict[str, np.ndarray]:
        raise NotImplementedError  # pragma: no cover - interface

    def describe(self) -> dict:
        raise NotImplementedError  # pragma: no cover - interface


class _Explicit(_Cases):
    """A batched Params or a list: every case's leaves given."""

    def __init__(self, vals, shape, m):
        self.shape, self.m = shape, m
        self.n = int(np.prod(shape, dtype=int))
        self.flat = {}
        for name, v in vals.items():
            if v is None:
                continue
            tail = _tail(name, m)
            self.flat[name] = np.ascontiguousarray(np.broadcast_to(v, shape + tail).reshape((self.n,) + tail))
        self.swept = tuple(k for k, v in self.flat.items() if self.n > 1 and not np.all(v == v[:1]))

    def block(self, a, b):
        return {k: v[a:b] for k, v in self.flat.items()}

    def describe(self):
        h = hashlib.sha256()
        for k in sorted(self.flat):
            h.update(k.encode())
            h.update(np.ascontiguousarray(self.flat[k]).tobytes())
        return {"kind": "cases", "shape": list(self.shape), "sha256": h.hexdigest()}


def _check_names(names, m, what):
    for name in names:
        if name not in _SWEEPABLE:
            raise ValueError(f"{what} key {name!r} is not a Params leaf; choose from {_SWEEPABLE}")
        if name in _PER_STAB and m == 0:
            raise ValueError(f"{what} over {name}, but the BHA has no non-ideal stabilizer")


class _Grid(_Cases):
    """The Cartesian product of the grid's axes over a base Params."""

    def __init__(self, params: Params, grid: Mapping[str, Any]):
        m = self.m = params.n_nonideal
        if not isinstance(grid, Mapping) or not grid:
            raise ValueError("grid must be a non-empty dict {leaf name: 1-D values}")
        _check_names(grid, m, "grid")
        axes = []
        for name, values in grid.items():
            v = np.asarray(values, dtype=float)
            if name in _PER_STAB and v.ndim == 2:
                if v.shape[1] != m:
                    raise ValueError(f"grid {name} rows must have n - 1 = {m} values, got shape {v.shape}")
            elif v.ndim != 1:
                raise ValueError(f"grid[{name!r}] must be 1-D ({name}: 1-D or (K, n-1)), got shape {v.shape}")
            if v.shape[0] < 1:
                raise ValueError(f"grid[{name!r}] is empty")
            axes.append((name, v))
        base, bshape = _cases_from_params(params)
        if bshape != ():
            raise ValueError("with grid=..., the base params must be unbatched")
        self.base, self.axes = base, axes
        self.shape = tuple(v.shape[0] for _, v in axes)
        self.n = int(np.prod(self.shape, dtype=int))
        self.swept = tuple(name for name, _ in axes)
        self.grid_axes = tuple((name, v) for name, v in axes)

    def block(self, a, b):
        out = _broadcast_base(self.base, b - a, self.m)
        idx = np.unravel_index(np.arange(a, b), self.shape)
        for (name, v), ix in zip(self.axes, idx):
            if name in _PER_STAB and v.ndim == 1:
                v = np.repeat(v[:, None], self.m, axis=1)
            out[name] = v[ix]
        return out

    def describe(self):
        return {"kind": "grid", "axes": [[name, v.tolist()] for name, v in self.axes],
                "base": {k: None if v is None else np.asarray(v).tolist() for k, v in self.base.items()}}


class _Sampled(_Cases):
    """`Samples` drawn over a base Params."""

    def __init__(self, params: Params, samples):
        from ._sampling import Samples

        if not isinstance(samples, Samples):
            raise ValueError(f"samples must be a bpm_jax.Samples, got {type(samples).__name__}")
        m = self.m = params.n_nonideal
        _check_names(samples.names, m, "samples")
        base, bshape = _cases_from_params(params)
        if bshape != ():
            raise ValueError("with samples=..., the base params must be unbatched")
        self.base, self.samples = base, samples
        self.n = int(samples.n)
        self.shape = (self.n,)
        self.swept = samples.names

    def block(self, a, b):
        out = _broadcast_base(self.base, b - a, self.m)
        for name, v in self.samples.values(a, b).items():
            out[name] = np.repeat(v[:, None], self.m, axis=1) if name in _PER_STAB else v
        return out

    def describe(self):
        return {"kind": "samples", "samples": self.samples.describe(),
                "base": {k: None if v is None else np.asarray(v).tolist() for k, v in self.base.items()}}


def _make_cases(params, grid, samples) -> tuple[tuple, _Cases]:
    if grid is not None and samples is not None:
        raise ValueError("give grid=... or samples=..., not both")
    if isinstance(params, Params):
        if grid is not None:
            return params.segments, _Grid(params, grid)
        if samples is not None:
            return params.segments, _Sampled(params, samples)
        vals, shape = _cases_from_params(params)
        return params.segments, _Explicit(vals, shape, params.n_nonideal)
    if grid is not None or samples is not None:
        raise ValueError("grid=... and samples=... need a single base Params")
    if not isinstance(params, Sequence) or not params or not all(isinstance(p, Params) for p in params):
        raise ValueError("params must be a Params (optionally batched), or a non-empty list of Params")
    vals, shape = _cases_from_list(params)
    return params[0].segments, _Explicit(vals, shape, params[0].n_nonideal)


# -- the per-chunk computation --------------------------------------------------------------


def _case_params(leaves, grid):
    kw = dict(leaves)
    if len(grid.segments) == 1:
        kw["clearance"] = ()
    return Params(grid.segments, **kw)  # traced under vmap: not validated (done up front)


@functools.partial(jit, static_argnums=(3, 4, 5, 6, 9, 10))
def _chunk(leaves, forces, start, grid, N, dtype, chunk, smoothing, profile, kin, observer, controller=None):
    """One chunk of cases: `simulate`'s rollout (`_rollout._simulate`) with the
    `StabilityMetrics` observer, vmapped over the cases' leaves (and, when it is swept,
    the factor ``rss_scale`` on the shared force schedule); `controller` (a traced
    pytree shared by every case, or ``None``) closes each case's loop."""
    def one(lv):
        lv = dict(lv)
        scale = lv.pop(RSS_SCALE, None)
        f = forces if scale is None else forces * scale
        return _simulate(_case_params(lv, grid), f, start, grid, N, dtype, chunk, smoothing, profile, kin,
                         observer, controller)

    return jax.vmap(one)(leaves)


def _finish(res: dict, rate_tol: float) -> dict:
    """The `SweepResult` metrics of a chunk from the observer's raw values (flat)."""
    growth = res["growth_rate"]
    status = np.where(growth > rate_tol, 3, np.where(growth < -rate_tol, 1, 2))
    status = np.where(res["settled"], 0, status)
    status = np.where(res["blew_up"], 4, status).astype(np.int8)
    no_cycle = (status == 0) | (status == 4)
    out = {k: v for k, v in res.items() if k != "settled"}
    out["status"] = status
    out["pitch"] = np.where(no_cycle, np.nan, res["pitch"]).astype(res["pitch"].dtype)
    out["spiral_radius"] = np.where(no_cycle, 0.0, np.nan_to_num(res["spiral_radius"], nan=0.0)).astype(
        res["spiral_radius"].dtype)
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class _Spec:
    """Everything a process needs to evaluate chunks of one sweep (picklable: a Dask
    worker builds its `_Runner` from it)."""

    token: str  # the sweep's fingerprint
    x64: bool  # the client's jax_enable_x64 (workers compute under the same setting)
    segments: tuple
    dtype: str
    rss: Any
    length: float
    steps_per_unit: int
    ncp_sweeps: int
    ncp_polish: int
    gauge: bool
    window: int  # steps
    blowup: float
    rate_tol: float
    contact_smoothing: Any
    clearance_profile: Any
    kinematics: Any
    initial_inclination: Any
    initial_bit_inclination: Any
    initial_azimuth: Any
    checkpoint: Any
    chunk: int
    controller: Any = None  # a Controller shared by every case (its leaves as NumPy arrays or PRNG keys)


class _Runner:
    """The compiled chunk of a `_Spec` on this process's devices: ``runner(leaves)``
    takes a block of ≤ `chunk` cases and returns their metrics (`_finish`'s dict)."""

    def __init__(self, spec: _Spec, devices=None):
        self.spec = spec
        dtype = self.dtype = jnp.dtype(spec.dtype)
        kin = spec.kinematics
        g = self.grid = make_grid(spec.segments, spec.steps_per_unit, spec.ncp_sweeps, spec.ncp_polish,
                                  gauge=spec.gauge)
        N = self.N = _n_steps(spec.length, g.steps_per_unit)
        self.ckpt = _chunk_size(spec.checkpoint, N)  # as simulate's; forward-only, so the metrics do not change
        self.smoothing = check_smoothing(spec.contact_smoothing)
        self.start = kin.prepare(spec.rss, spec.initial_inclination, spec.initial_bit_inclination,
                                 spec.initial_azimuth, dtype)
        self.observer = StabilityMetrics(spec.window, float(spec.blowup))
        forces = per_step_forces(spec.rss, N, g.h, dtype)
        devices = list(jax.devices() if devices is None else devices)
        nd = max(d for d in range(1, len(devices) + 1) if spec.chunk % d == 0)  # shards that split a chunk
        devices = devices[:nd]
        if nd > 1:
            from jax.sharding import Mesh, NamedSharding, PartitionSpec

            mesh = Mesh(np.asarray(devices), ("case",))
            case_sh, rep_sh = NamedSharding(mesh, PartitionSpec("case")), NamedSharding(mesh, PartitionSpec())
            self.put = lambda x: jax.device_put(x, case_sh)
            self.forces = jax.device_put(forces, rep_sh)
        else:
            self.put = lambda x: jax.device_put(x, devices[0])
            self.forces = jax.device_put(forces, devices[0])

    def __call__(self, leaves: dict) -> dict:
        k = len(next(iter(leaves.values())))
        pad = self.spec.chunk - k
        if pad:  # the last chunk: repeat its last case (one compiled shape for every chunk)
            leaves = {n: np.concatenate([v, np.repeat(v[-1:], pad, axis=0)]) for n, v in leaves.items()}
        lv = {n: self.put(jnp.asarray(v, dtype=self.dtype)) for n, v in leaves.items()}
        res = _chunk(lv, self.forces, self.start, self.grid, self.N, self.dtype, self.ckpt, self.smoothing,
                     self.spec.clearance_profile, self.spec.kinematics, self.observer, self.spec.controller)
        res = {n: np.asarray(v)[:k] for n, v in res.items()}
        return _finish(res, self.spec.rate_tol)


_RUNNERS: dict[str, _Runner] = {}


def _worker_runner(spec: _Spec) -> _Runner:
    """The runner of `spec` in this (worker) process, built once per sweep."""
    r = _RUNNERS.get(spec.token)
    if r is None:
        _RUNNERS.clear()  # one sweep at a time per process
        r = _RUNNERS[spec.token] = _Runner(spec)
    return r


def _chunk_columns(a: int, leaves: dict, metrics: dict) -> dict[str, np.ndarray]:
    """The store's columns of one chunk: ``case``, every leaf, every metric (flat)."""
    k = len(next(iter(leaves.values())))
    cols: dict[str, np.ndarray] = {"case": np.arange(a, a + k, dtype=np.int64)}
    for group in (leaves, metrics):
        for name, v in group.items():
            v = np.asarray(v)
            if v.ndim == 1:
                cols[name] = v
            else:
                cols.update({c: v[:, i] for i, c in enumerate(_columns(name, v.shape[1:]))})
    return cols


def _result_from_columns(manifest: dict, cols: dict) -> SweepResult:
    shape = tuple(manifest["shape"])
    n = int(manifest["n_cases"])
    if not np.array_equal(cols["case"], np.arange(n)):
        raise ValueError("the store's case column is not 0 … n - 1 in order")

    def gather(name, tail):
        names = _columns(name, tuple(tail))
        v = np.stack([cols[c] for c in names], axis=-1) if tail else cols[name]
        return v.reshape(shape + tuple(tail))

    cases = {name: gather(name, tail) for name, tail in manifest["layout"]["leaves"].items()}
    metrics = {name: gather(name, tail) for name, tail in manifest["layout"]["metrics"].items()}
    axes = tuple((name, np.asarray(v, dtype=float)) for name, v in manifest["grid_axes"])
    return SweepResult(shape=shape, cases=cases, swept=tuple(manifest["swept"]), grid_axes=axes, **metrics)


# -- driver -------------------------------------------------------------------------------


class _Progress:
    """Progress on stderr (``progress=True``) or to a callback ``(done, total)``: cases
    per second and the estimated finish time, from the cases computed in this call
    (a resumed store's chunks count as done from the start)."""

    def __init__(self, total, progress, done=0):
        self.total, self.t0, self.done0 = total, time.perf_counter(), done
        self.callback = progress if callable(progress) else None
        self.show = progress is True

    def __call__(self, done):
        if self.callback is not None:
            self.callback(done, self.total)
        if self.show:
            el = time.perf_counter() - self.t0
            frac = done / self.total
            rate = (done - self.done0) / el if el > 0 else float("nan")
            left = (self.total - done) / rate if rate > 0 else float("nan")
            finish = time.strftime("%H:%M:%S", time.localtime(time.time() + left)) if math.isfinite(left) else "?"
            bar = "#" * int(30 * frac)
            sys.stderr.write(f"\rsweep {100 * frac:5.1f}% [{bar:<30}] {done}/{self.total} cases, {rate:.3g} cases/s, "
                             f"{el:.1f} s elapsed, ~{left:.1f} s left (done ~{finish})")
            if done >= self.total:
                sys.stderr.write("\n")
            sys.stderr.flush()


def _describe_pytree(x):
    if x is None:
        return None
    leaves, tree = jax.tree_util.tree_flatten(x)
    h = hashlib.sha256(str(tree).encode())
    for leaf in leaves:
        a = np.asarray(leaf)
        h.update(str(a.dtype).encode() + str(a.shape).encode() + np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _is_key(a) -> bool:
    return isinstance(a, jax.Array) and jnp.issubdtype(a.dtype, jax.dtypes.prng_key)


def _key_data(tree):
    """`tree` with its PRNG keys as their raw data (for a fingerprint)."""
    return jax.tree_util.tree_map(lambda a: jax.random.key_data(a) if _is_key(a) else a, tree)


def _host_controller(controller):
    """The controller with NumPy leaves (picklable for any worker's x64 setting); PRNG keys kept."""
    return jax.tree_util.tree_map(lambda a: a if _is_key(a) or not isinstance(a, jax.Array) else np.asarray(a),
                                  controller)


def _code_version() -> dict:
    from . import __version__

    return {"bpm_jax": __version__, "jax": jax.__version__, "numpy": np.__version__}


def sweep(
    params: Params | Sequence[Params],
    rss: RssLike,
    length: float,
    steps_per_unit: int = 50,
    *,
    grid: Mapping[str, Any] | None = None,
    samples: Samples | None = None,
    window: float | None = None,
    chunk_size: int = 512,
    progress: bool | Callable[[int, int], None] = False,
    devices: Sequence[Any] | None = None,
    store: str | os.PathLike | None = None,
    resume: bool = False,
    cluster: Any = None,
    collect: bool = True,
    initial_inclination: ArrayLike = 0.0,
    initial_bit_inclination: ArrayLike | None = None,
    ncp_sweeps: int = 2,
    ncp_polish: int = 10,
    blowup: float = 1.0,
    rate_tol: float = 1e-2,
    contact_smoothing: ArrayLike | None = None,
    clearance_profile: ClearanceProfile | None = None,
    checkpoint: int | bool | None = None,
    kinematics: KinematicsLike = "angles",
    initial_azimuth: ArrayLike = 0.0,
    rss_frame: RssFrame = "transported",
    controller: Controller | None = None,
) -> Any:
    """Simulate many parameter sets and reduce each run to stability metrics.

    **Arguments:**

    - `params`: a `Params` whose leaves may share a leading batch shape (the cases),
      a list of unbatched `Params` (same segments), or, with `grid` or `samples`, the
      base case.
    - `rss`: the RSS force for every case (`RssSchedule`, constant ``(2,)`` or
      per-step ``(N, 2)``), as for `simulate`.
    - `length`, `steps_per_unit`: as for `simulate` (static).
    - `grid`: optional ``{leaf name: values}``; the cases are the Cartesian product
      over the entries in order (e.g. ``{"eta_pi": e, "clearance": r}`` gives shape
      ``(len(e), len(r))``). Clearance values may be scalars (every stabilizer) or
      rows of ``n - 1``. The name ``"rss_scale"`` multiplies the RSS force schedule.
    - `samples`: optional `Samples`: ``n`` cases drawn from distributions over leaves
      (and ``"rss_scale"``); shape ``(n,)``.
    - `window`: metric window ``w`` in units of ℓ1 (default: a quarter of `length`).
      Choose it several oscillation periods long (the benchmark's is ≈ 1.3 ℓ1).
    - `chunk_size`: cases per compiled batch (rounded up to a multiple of the device
      count); memory is O(chunk_size · BHA length · steps_per_unit).
    - `progress`: True prints a progress bar on stderr (cases/s, time left, finish
      time); a callable gets ``(cases_done, total)`` after each chunk.
    - `devices`: JAX devices to shard each chunk over (default: all of
      `jax.devices()`); results do not depend on it. (A cluster's workers use their
      own devices.)
    - `store`: a folder; each chunk's cases (every leaf) and metrics are written
      there as a Parquet file as soon as the chunk is done, atomically, with a
      manifest (`bpm_jax._store`). Memory then holds one chunk at a time.
    - `resume`: continue the sweep in an existing `store`: its complete chunks are
      kept, missing or corrupted ones computed; the result equals an uninterrupted
      run's. A store of a different sweep is refused. Without `resume`, an existing
      store is refused.
    - `cluster`: run the chunks on a Dask distributed cluster (``pip install
      "bpm_jax[cluster]"``): a ``distributed.Client``, or a scheduler address such as
      ``"tcp://10.0.0.5:8786"``. Needs `store` on a file system every worker sees;
      each task evaluates one chunk and writes it; failed chunks are retried
      (`bpm_jax._cluster`).
    - `collect`: with `store`, read the results back into the returned `SweepResult`
      (default); False returns the store's path instead (for sweeps whose metrics do
      not fit in memory: read them with pandas or `load_sweep` later).
    - `initial_inclination`, `initial_bit_inclination`, `ncp_sweeps`, `ncp_polish`:
      as for `simulate`.
    - `contact_smoothing`, `clearance_profile`: the walls, as for `simulate` (the
      same for every case; the profile's values may differ from call to call without
      a recompile). The step and its contact solve are `simulate`'s.
    - `checkpoint`: as for `simulate`; a sweep runs forward only, where checkpointed
      chunks give the same metrics bit for bit (checkpointing changes only what
      reverse mode stores).
    - `kinematics`, `initial_azimuth`, `rss_frame`: as for `simulate`. Every case runs
      `simulate`'s rollout with the `bpm_jax.internal.StabilityMetrics` observer, which
      reduces the fields every trajectory shares: `hole_direction` Θ0 (for the exact
      kinematics, the angle variables of its exact tangent), `bit_tilt` ψ, the
      contact and gauge forces and the residual. The metrics equal the same
      reductions of `simulate`'s trajectory for any of these options.
    - `controller`: ``None`` (open loop) or a controller (`bpm_jax.PIDHold`,
      `bpm_jax.RecedingHorizon`) that closes every case's loop, as for `simulate`:
      the same controller (gains, sensor, model) for every case, the cases' `Params`
      the simulated truth; the metrics are the closed loop's. To sweep gains, vmap
      `simulate` over controllers (its leaves batch like any pytree).
    - `blowup`: bit tilt |ψ| in radians counted as blow-up (default 1).
    - `rate_tol`: |growth rate| below which an oscillation counts as bounded.

    **Returns:** a `SweepResult` of NumPy arrays (the store's path with
    ``collect=False``), computed in the dtype of the `Params` leaves as in `simulate`
    (float32 leaves give a float32 sweep, also with x64 on; for a list, the first
    `Params`'). The input is validated before any compilation; parameters are swept
    as values, so one compiled chunk serves every chunk (the last one is padded).
    """
    kin = as_kinematics(kinematics, rss_frame)
    # the cases run in the dtype of the Params' leaves, as `simulate` does
    first = params if isinstance(params, Params) else (params[0] if isinstance(params, Sequence) and params else None)
    dtype = jnp.dtype(first.dtype if isinstance(first, Params) else jnp.result_type(float))
    segments, cases = _make_cases(params, grid, samples)
    m = len(segments) - 1
    B = cases.n
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    devices = list(jax.devices() if devices is None else devices)
    nd = len(devices)
    chunk = min(int(chunk_size), B)
    chunk = -(-chunk // nd) * nd
    n_chunks = -(-B // chunk)
    # validate every case before compiling (Params accepts batched concrete leaves), a
    # block at a time so that memory stays bounded
    gauge = False
    vb = max(chunk, 1 << 16)
    for a in range(0, B, vb):
        blk = cases.block(a, min(a + vb, B))
        scale = blk.pop(RSS_SCALE, None)
        if scale is not None and not np.all(np.isfinite(scale)):
            raise ValueError("rss_scale values must be finite")
        every = Params(segments, **blk, **({} if m else {"clearance": ()}))
        gauge = gauge or "tilt_limit" in blk
        if a == 0:
            _check_walls(every, clearance_profile, contact_smoothing)
    check_smoothing(contact_smoothing)
    g = make_grid(segments, steps_per_unit, ncp_sweeps, ncp_polish, gauge=gauge)
    N = _n_steps(length, g.steps_per_unit)
    _chunk_size(checkpoint, N)
    win = length / 4 if window is None else float(window)
    w = int(round(win * g.steps_per_unit))
    if not (math.isfinite(win) and w >= 2 and 2 * w <= N):
        raise ValueError(f"window = {win!r} must span at least 2 steps and at most half the length ({length})")
    for name, v in (("blowup", blowup), ("rate_tol", rate_tol)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    kin.prepare(rss, initial_inclination, initial_bit_inclination, initial_azimuth, dtype)  # validates
    if controller is not None:
        check_controller(controller, g.steps_per_unit)
    forces = np.asarray(per_step_forces(rss, N, g.h, dtype))
    if cluster is not None and store is None:
        raise ValueError("a cluster sweep needs store=PATH (a folder every worker can write to)")
    if not isinstance(resume, bool) or not isinstance(collect, bool):
        raise ValueError("resume and collect must be True or False")

    description = dict(
        segments=list(segments), dtype=dtype.name, cases=cases.describe(), forces=_describe_pytree(forces),
        length=float(length), steps_per_unit=int(steps_per_unit), window_steps=w, blowup=float(blowup),
        rate_tol=float(rate_tol), ncp_sweeps=int(ncp_sweeps), ncp_polish=int(ncp_polish), checkpoint=repr(checkpoint),
        contact_smoothing=_describe_pytree(contact_smoothing), clearance_profile=_describe_pytree(clearance_profile),
        kinematics=repr(kin), initial=_describe_pytree((initial_inclination, initial_bit_inclination, initial_azimuth)),
        chunk_size=chunk,
    )
    if controller is not None:  # (absent otherwise: open-loop fingerprints are unchanged)
        description["controller"] = _describe_pytree(_key_data(controller))
    from ._store import fingerprint

    token = fingerprint(description)
    # NumPy leaves: a JAX array unpickled on a worker whose x64 is off would lose its float64
    host = lambda x: jax.tree_util.tree_map(lambda a: np.asarray(a) if isinstance(a, jax.Array) else a, x)
    spec = _Spec(token, bool(jax.config.read("jax_enable_x64")), tuple(segments), dtype.name, host(rss), float(length),
                 int(steps_per_unit), int(ncp_sweeps), int(ncp_polish), gauge, w, float(blowup), float(rate_tol),
                 host(contact_smoothing), host(clearance_profile), kin, host(initial_inclination),
                 host(initial_bit_inclination), host(initial_azimuth), checkpoint, chunk,
                 None if controller is None else _host_controller(controller))
    one = cases.block(0, 1)
    layout = dict(leaves={k: list(v.shape[1:]) for k, v in one.items()},
                  metrics={k: [2] if k in _PLANES else [m] if k in _PER_STAB_METRICS else [] for k in METRICS})
    manifest = dict(format="bpm_jax.sweep/1", fingerprint=token, description=description,
                    code_version=_code_version(), n_cases=B, shape=list(cases.shape), chunk_size=chunk,
                    n_chunks=n_chunks, swept=list(cases.swept), layout=layout,
                    grid_axes=[[name, np.asarray(v).tolist()] for name, v in cases.grid_axes],
                    created=time.strftime("%Y-%m-%dT%H:%M:%S%z"))

    def bounds(c):
        return c * chunk, min((c + 1) * chunk, B)

    if store is None:
        runner = _Runner(spec, devices)
        report = _Progress(B, progress)
        parts = []
        for c in range(n_chunks):
            a, b = bounds(c)
            leaves = cases.block(a, b)
            parts.append(_chunk_columns(a, leaves, runner(leaves)))
            report(b)
        cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        return _result_from_columns(manifest, cols)

    from ._store import Store

    st = Store.open(store, manifest, resume)
    done = st.done()
    todo = [c for c in range(n_chunks) if c not in done]
    report = _Progress(B, progress, done=sum(bounds(c)[1] - bounds(c)[0] for c in done))
    if cluster is None:
        runner = _Runner(spec, devices)
        finished = report.done0
        for c in todo:
            a, b = bounds(c)
            leaves = cases.block(a, b)
            st.write(c, _chunk_columns(a, leaves, runner(leaves)))
            finished += b - a
            report(finished)
    else:
        from ._cluster import run_chunks

        run_chunks(cluster, spec, st, todo, cases, bounds, report, runner=_worker_runner, columns=_chunk_columns)
    if not collect:
        return Path(store)
    return _result_from_columns(st.manifest, st.columns())


def load_sweep(path: str | os.PathLike) -> SweepResult:
    """Read a complete sweep store (`sweep(..., store=PATH)`, ``bpm-jax sweep --out``)
    back into a `SweepResult`, equal to what the sweep returned; the plot functions,
    `SweepResult.to_dataframe`, `SweepResult.to_xarray` and `sweep_summary` read it.
    Raises a ValueError naming the missing chunks if the store is incomplete.
    """
    from ._store import Store

    st = Store.read(path)
    return _result_from_columns(st.manifest, st.columns())
