"""Batched nonlinear sweeps: many parameter sets, per-case metrics, bounded memory.

`sweep` runs the simulator over a grid or a list of parameter sets with `jax.vmap`,
a chunk of cases at a time (so memory stays bounded for 10⁵ cases), sharded over all
available JAX devices with `jax.sharding`, and reduces every trajectory on the fly
to a handful of metrics (no trajectory is stored).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from ._actuation import per_step_forces
from ._observers import StabilityMetrics
from ._options import _check_walls, _chunk_size, _n_steps
from ._params import LEAF_NAMES, PER_STABILIZER, Params
from ._rollout import _simulate
from ._step import make_grid
from .contact import check_smoothing
from .kinematics import as_kinematics

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._profile import ClearanceProfile
    from ._typing import ArrayLike, KinematicsLike, RssFrame, RssLike


__all__ = ["sweep", "SweepResult", "STATUS"]

#: Status codes of `SweepResult.status`, by index.
STATUS = ("settled", "decaying", "bounded", "growing", "blew_up")

_LEAVES = LEAF_NAMES
_PER_STAB = PER_STABILIZER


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
      ``2 (t_last − t_first)/(crossings − 1)``. NaN with fewer than 3 crossings,
      and for settled or blown-up cases.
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

    @property
    def stable(self) -> np.ndarray:
        """True where the oscillation settled or decays."""
        return self.status <= 1

    def status_names(self) -> np.ndarray:
        """`status` as strings."""
        return np.asarray(STATUS)[self.status]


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


def _cases_from_grid(params: Params, grid: Mapping[str, Any]):
    m = params.n_nonideal
    if not isinstance(grid, Mapping) or not grid:
        raise ValueError("grid must be a non-empty dict {leaf name: 1-D values}")
    axes = []
    for name, values in grid.items():
        if name not in _LEAVES:
            raise ValueError(f"grid key {name!r} is not a Params leaf; choose from {_LEAVES}")
        if name in _PER_STAB and m == 0:
            raise ValueError(f"grid over {name}, but the BHA has no non-ideal stabilizer")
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
    shape = tuple(v.shape[0] for _, v in axes)
    idx = np.meshgrid(*[np.arange(s) for s in shape], indexing="ij")
    vals = dict(base)
    for (name, v), ix in zip(axes, idx):
        if name in _PER_STAB and v.ndim == 1:
            v = np.repeat(v[:, None], m, axis=1)
        vals[name] = v[ix]
    return vals, shape


def _cases(params, grid):
    if isinstance(params, Params):
        if grid is not None:
            return params.segments, *_cases_from_grid(params, grid)
        return params.segments, *_cases_from_params(params)
    if grid is not None:
        raise ValueError("grid=... needs a single base Params")
    if not isinstance(params, Sequence) or not params or not all(isinstance(p, Params) for p in params):
        raise ValueError("params must be a Params (optionally batched), or a non-empty list of Params")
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
    return segs, vals, (len(params),)


def _flat(vals, shape, m):
    B = int(np.prod(shape, dtype=int))
    out = {}
    for name, v in vals.items():
        if v is None:
            continue
        tail = (m,) if name in _PER_STAB else ()
        out[name] = np.ascontiguousarray(np.broadcast_to(v, shape + tail).reshape((B,) + tail))
    return out, B


# -- the per-chunk computation --------------------------------------------------------------


def _case_params(leaves, grid):
    kw = dict(leaves)
    if len(grid.segments) == 1:
        kw["clearance"] = ()
    return Params(grid.segments, **kw)  # traced under vmap: not validated (done up front)


@functools.partial(jax.jit, static_argnums=(3, 4, 5, 6, 9, 10))
def _chunk(leaves, forces, start, grid, N, dtype, chunk, smoothing, profile, kin, observer):
    """One chunk of cases: `simulate`'s rollout (`_rollout._simulate`) with the
    `StabilityMetrics` observer, vmapped over the cases' leaves."""
    def one(lv):
        return _simulate(_case_params(lv, grid), forces, start, grid, N, dtype, chunk, smoothing, profile, kin,
                         observer)

    return jax.vmap(one)(leaves)


# -- driver -------------------------------------------------------------------------------


class _Progress:
    def __init__(self, total, progress):
        self.total, self.t0 = total, time.perf_counter()
        self.callback = progress if callable(progress) else None
        self.show = progress is True

    def __call__(self, done):
        if self.callback is not None:
            self.callback(done, self.total)
        if self.show:
            el = time.perf_counter() - self.t0
            frac = done / self.total
            eta = el / frac - el if frac > 0 else float("nan")
            bar = "#" * int(30 * frac)
            sys.stderr.write(f"\rsweep {100 * frac:5.1f}% [{bar:<30}] {done}/{self.total} cases, "
                             f"{el:.1f} s elapsed, ~{eta:.1f} s left")
            if done >= self.total:
                sys.stderr.write("\n")
            sys.stderr.flush()


def sweep(
    params: Params | Sequence[Params],
    rss: RssLike,
    length: float,
    steps_per_unit: int = 50,
    *,
    grid: Mapping[str, Any] | None = None,
    window: float | None = None,
    chunk_size: int = 512,
    progress: bool | Callable[[int, int], None] = False,
    devices: Sequence[Any] | None = None,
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
) -> SweepResult:
    """Simulate many parameter sets and reduce each run to stability metrics.

    **Arguments:**

    - `params`: a `Params` whose leaves may share a leading batch shape (the cases),
      a list of unbatched `Params` (same segments), or, with `grid`, the base case.
    - `rss`: the RSS force for every case (`RssSchedule`, constant ``(2,)`` or
      per-step ``(N, 2)``), as for `simulate`.
    - `length`, `steps_per_unit`: as for `simulate` (static).
    - `grid`: optional ``{leaf name: values}``; the cases are the Cartesian product
      over the entries in order (e.g. ``{"eta_pi": e, "clearance": r}`` gives shape
      ``(len(e), len(r))``). Clearance values may be scalars (every stabilizer) or
      rows of ``n - 1``.
    - `window`: metric window ``w`` in units of ℓ1 (default: a quarter of `length`).
      Choose it several oscillation periods long (the benchmark's is ≈ 1.3 ℓ1).
    - `chunk_size`: cases per compiled batch (rounded up to a multiple of the device
      count); memory is O(chunk_size · BHA length · steps_per_unit).
    - `progress`: True prints a progress bar on stderr; a callable gets
      ``(cases_done, total)`` after each chunk.
    - `devices`: JAX devices to shard each chunk over (default: all of
      `jax.devices()`); results do not depend on it.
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
    - `blowup`: bit tilt |ψ| in radians counted as blow-up (default 1).
    - `rate_tol`: |growth rate| below which an oscillation counts as bounded.

    **Returns:** a `SweepResult` of NumPy arrays, computed in the dtype of the `Params`
    leaves as in `simulate` (float32 leaves give a float32 sweep, also with x64 on;
    for a list, the first `Params`'). The input is validated before any
    compilation; parameters are swept as values, so one compiled chunk serves every
    chunk (the last one is padded).
    """
    kin = as_kinematics(kinematics, rss_frame)
    # the cases run in the dtype of the Params' leaves, as `simulate` does
    first = params if isinstance(params, Params) else (params[0] if isinstance(params, Sequence) and params else None)
    dtype = first.dtype if isinstance(first, Params) else jnp.result_type(float)
    segments, vals, shape = _cases(params, grid)
    m = len(segments) - 1
    flat, B = _flat(vals, shape, m)
    # validate every case at once (Params accepts batched concrete leaves)
    every = Params(segments, **{k: flat[k] for k in flat}, **({} if m else {"clearance": ()}))
    _check_walls(every, clearance_profile, contact_smoothing)
    smoothing = check_smoothing(contact_smoothing)
    g = make_grid(segments, steps_per_unit, ncp_sweeps, ncp_polish, gauge="tilt_limit" in flat)
    N = _n_steps(length, g.steps_per_unit)
    ckpt = _chunk_size(checkpoint, N)  # as simulate's; forward-only, so the metrics do not change
    win = length / 4 if window is None else float(window)
    w = int(round(win * g.steps_per_unit))
    if not (math.isfinite(win) and w >= 2 and 2 * w <= N):
        raise ValueError(f"window = {win!r} must span at least 2 steps and at most half the length ({length})")
    for name, v in (("blowup", blowup), ("rate_tol", rate_tol)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    start = kin.prepare(rss, initial_inclination, initial_bit_inclination, initial_azimuth, dtype)
    observer = StabilityMetrics(w, float(blowup))
    forces = per_step_forces(rss, N, g.h, dtype)

    devices = list(jax.devices() if devices is None else devices)
    nd = len(devices)
    chunk = min(int(chunk_size), B)
    chunk = -(-chunk // nd) * nd
    n_chunks = -(-B // chunk)
    pad = n_chunks * chunk - B
    if pad:
        flat = {k: np.concatenate([v, np.repeat(v[-1:], pad, axis=0)]) for k, v in flat.items()}
    if nd > 1:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        mesh = Mesh(np.asarray(devices), ("case",))
        case_sh, rep_sh = NamedSharding(mesh, PartitionSpec("case")), NamedSharding(mesh, PartitionSpec())
        put_cases = lambda x: jax.device_put(x, case_sh)
        forces = jax.device_put(forces, rep_sh)
    else:
        put_cases = lambda x: jax.device_put(x, devices[0])
        forces = jax.device_put(forces, devices[0])

    report = _Progress(B, progress)
    outs = []
    for c in range(n_chunks):
        sl = slice(c * chunk, (c + 1) * chunk)
        leaves = {k: put_cases(jnp.asarray(v[sl], dtype=dtype)) for k, v in flat.items()}
        res = _chunk(leaves, forces, start, g, N, dtype, ckpt, smoothing, clearance_profile, kin, observer)
        outs.append(jax.tree_util.tree_map(np.asarray, res))
        report(min((c + 1) * chunk, B))
    res = {k: np.concatenate([o[k] for o in outs])[:B] for k in outs[0]}

    growth = res["growth_rate"]
    status = np.where(growth > rate_tol, 3, np.where(growth < -rate_tol, 1, 2))
    status = np.where(res["settled"], 0, status)
    status = np.where(res["blew_up"], 4, status).astype(np.int8)
    no_cycle = (status == 0) | (status == 4)
    pitch = np.where(no_cycle, np.nan, res["pitch"])
    radius = np.where(no_cycle, 0.0, np.nan_to_num(res["spiral_radius"], nan=0.0))

    def shaped(x):
        return x.reshape(shape + x.shape[1:])

    cases = {k: shaped(v[:B]) for k, v in flat.items()}
    return SweepResult(
        shape=shape,
        cases=cases,
        curvature=shaped(res["curvature"]),
        final_direction=shaped(res["final_direction"]),
        final_tilt=shaped(res["final_tilt"]),
        growth_rate=shaped(growth),
        amplitude=shaped(res["amplitude"]),
        status=shaped(status),
        contact_fraction=shaped(res["contact_fraction"]),
        max_contact_force=shaped(res["max_contact_force"]),
        ncp_residual_max=shaped(res["ncp_residual_max"]),
        blew_up=shaped(res["blew_up"]),
        blowup_at=shaped(res["blowup_at"]),
        pitch=shaped(pitch),
        curvature_amplitude=shaped(res["curvature_amplitude"]),
        spiral_radius=shaped(radius),
        circularity=shaped(res["circularity"]),
        saturated_fraction=shaped(res["saturated_fraction"]),
        max_gauge_force=shaped(res["max_gauge_force"]),
    )
