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
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._actuation import per_step_forces
from ._options import _check_inputs, _check_walls, _chunk_size, _n_steps
from ._params import LEAF_NAMES, PER_STABILIZER, Params
from ._step import _model, _step, init_state, make_grid
from .contact import check_smoothing
from .kinematics import Angles, as_kinematics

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


def _case_metrics(leaves, forces, init, grid, N, w, blowup, dtype, smoothing=None, profile=None):
    m = len(grid.segments) - 1
    kw = {k: v for k, v in leaves.items()}
    if m == 0:
        kw["clearance"] = ()
    params = Params(grid.segments, **kw)  # traced under vmap: not validated (done up front)
    state = init_state(params, grid.steps_per_unit, init[0], init[1], ncp_sweeps=grid.ncp_sweeps,
                       ncp_polish=grid.ncp_polish, dtype=dtype, gauge=grid.gauge)
    model = _model(params, grid, dtype, smoothing, profile)
    h = grid.h
    j1, j2 = N - 2 * w, N - w

    def clipped(x):
        return jnp.where(jnp.isfinite(x), jnp.clip(x, -blowup, blowup), blowup)

    def big(x):
        return jnp.where(jnp.isfinite(x), jnp.clip(x, -1e6, 1e6), 0.0)

    def norm(v):
        s = jnp.sum(v * v, axis=-1)
        return jnp.sqrt(jnp.where(s > 0, s, 1.0)) * (s > 0)

    z2 = jnp.zeros(2, dtype)
    zm = jnp.zeros(m, dtype)
    zero = jnp.zeros((), dtype)
    acc0 = dict(
        psi_prev=z2, d1=zero, d2=zero, dref=zero, pmax=jnp.full(2, -jnp.inf, dtype), pmin=jnp.full(2, jnp.inf, dtype),
        s0=zero, st=zero, stt=zero, sy=z2, sty=z2, contact=zm, fmax=zm, ncp=zero, bad=jnp.zeros((), bool),
        jbad=jnp.asarray(N, jnp.int32),
        # limit-cycle metrics: W1 means of κ and ψ, then crossings and extremes in W2
        Theta_prev=z2, x_prev=z2, k1=z2, psi1=z2, kmax=jnp.full(2, -jnp.inf, dtype), kmin=jnp.full(2, jnp.inf, dtype),
        ncross=z2, tfirst=z2, tlast=z2, rmax=zero, rmin=jnp.asarray(jnp.inf, dtype), sat=zero, gmax=zero,
    )

    def body(carry, f):
        st, acc = carry
        j = st.index
        st2, out = _step(params, model, st, f)
        Theta = out.hole_direction
        psi = out.bit_direction - Theta
        bad = ~(jnp.all(jnp.isfinite(Theta)) & jnp.all(jnp.isfinite(psi))) | (jnp.max(jnp.abs(psi)) > blowup)
        Theta, psi = big(Theta), clipped(psi)
        rate = jnp.where(j > 0, norm(psi - acc["psi_prev"]) / h, 0.0)
        in1 = (j >= j1) & (j < j2)
        in2 = j >= j2
        t = (j - j2).astype(dtype) * h
        fc = big(out.contact_force)
        fn = norm(fc) if m else zm
        kappa = jnp.where(j > 0, (Theta - acc["Theta_prev"]) / h, 0.0)
        x = kappa - acc["k1"] / w  # deviation from the W1 mean curvature (W1 complete in W2)
        cross = in2 & (j > j2) & (x * acc["x_prev"] < 0)
        tc = t - h * x / jnp.where(cross, x - acc["x_prev"], 1.0)
        r = norm(psi - acc["psi1"] / w)
        gn = norm(big(out.gauge_force))
        a = dict(
            psi_prev=psi,
            d1=jnp.where(in1, jnp.maximum(acc["d1"], rate), acc["d1"]),
            d2=jnp.where(in2, jnp.maximum(acc["d2"], rate), acc["d2"]),
            dref=jnp.maximum(acc["dref"], rate),
            pmax=jnp.where(in2, jnp.maximum(acc["pmax"], psi), acc["pmax"]),
            pmin=jnp.where(in2, jnp.minimum(acc["pmin"], psi), acc["pmin"]),
            s0=acc["s0"] + in2,
            st=acc["st"] + in2 * t,
            stt=acc["stt"] + in2 * t * t,
            sy=acc["sy"] + in2 * Theta,
            sty=acc["sty"] + in2 * t * Theta,
            contact=acc["contact"] + (fn > 0),
            fmax=jnp.maximum(acc["fmax"], fn),
            ncp=jnp.maximum(acc["ncp"], big(out.ncp_residual)),
            bad=acc["bad"] | bad,
            jbad=jnp.where(bad & ~acc["bad"], j, acc["jbad"]),
            Theta_prev=Theta,
            x_prev=x,
            k1=acc["k1"] + in1 * kappa,
            psi1=acc["psi1"] + in1 * psi,
            kmax=jnp.where(in2, jnp.maximum(acc["kmax"], kappa), acc["kmax"]),
            kmin=jnp.where(in2, jnp.minimum(acc["kmin"], kappa), acc["kmin"]),
            ncross=acc["ncross"] + cross,
            tfirst=jnp.where(cross & (acc["ncross"] == 0), tc, acc["tfirst"]),
            tlast=jnp.where(cross, tc, acc["tlast"]),
            rmax=jnp.where(in2, jnp.maximum(acc["rmax"], r), acc["rmax"]),
            rmin=jnp.where(in2, jnp.minimum(acc["rmin"], r), acc["rmin"]),
            sat=acc["sat"] + in2 * (gn > 0),
            gmax=jnp.maximum(acc["gmax"], gn),
        )
        return (st2, a), None

    (final, acc), _ = jax.lax.scan(body, (state, acc0), forces)
    last = _step(params, model, final, forces[-1])[1]
    Theta_end = big(last.hole_direction)
    psi_end = clipped(last.bit_direction - last.hole_direction)
    bad = acc["bad"] | ~jnp.all(jnp.isfinite(last.hole_direction)) | ~jnp.all(jnp.isfinite(last.bit_direction))
    den = acc["s0"] * acc["stt"] - acc["st"] ** 2
    curvature = (acc["s0"] * acc["sty"] - acc["st"] * acc["sy"]) / jnp.where(den > 0, den, 1.0)
    tiny = jnp.finfo(dtype).tiny
    growth = (jnp.log(acc["d2"] + tiny) - jnp.log(acc["d1"] + tiny)) / (w * h)
    swing = acc["kmax"] - acc["kmin"]
    c = jnp.argmax(swing)  # the plane where κ swings most
    nc = acc["ncross"][c]
    pitch = jnp.where(nc >= 3, 2.0 * (acc["tlast"][c] - acc["tfirst"][c]) / jnp.where(nc >= 3, nc - 1, 1.0), jnp.nan)
    kamp = jnp.max(swing) / 2
    return dict(
        pitch=jnp.where(bad, jnp.nan, pitch),
        curvature_amplitude=jnp.where(bad, 0.0, kamp),
        spiral_radius=jnp.where(bad, 0.0, kamp * (pitch / (2 * jnp.pi)) ** 2),
        circularity=jnp.where(bad | (acc["rmax"] <= 0), 0.0, acc["rmin"] / jnp.where(acc["rmax"] > 0, acc["rmax"], 1.0)),
        saturated_fraction=jnp.where(bad, 0.0, acc["sat"] / w),
        max_gauge_force=jnp.where(bad, 0.0, acc["gmax"]),
        curvature=jnp.where(bad, 0.0, curvature),
        final_direction=Theta_end,
        final_tilt=psi_end,
        growth_rate=growth,
        settled=acc["d2"] <= 1e-6 * acc["dref"],
        amplitude=jnp.where(bad, blowup, jnp.max(acc["pmax"] - acc["pmin"]) / 2),
        contact_fraction=acc["contact"] / N,
        max_contact_force=acc["fmax"],
        ncp_residual_max=acc["ncp"],
        blew_up=bad,
        blowup_at=acc["jbad"].astype(dtype) * h,
    )


@functools.partial(jax.jit, static_argnums=(3, 4, 5, 7))
def _chunk(leaves, forces, init, grid, N, w, blowup, dtype, smoothing=None, profile=None):
    return jax.vmap(lambda lv: _case_metrics(lv, forces, init, grid, N, w, blowup, dtype, smoothing, profile))(leaves)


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
    params,
    rss,
    length: float,
    steps_per_unit: int = 50,
    *,
    grid: Mapping[str, Any] | None = None,
    window: float | None = None,
    chunk_size: int = 512,
    progress: bool | Callable[[int, int], None] = False,
    devices: Sequence[Any] | None = None,
    initial_inclination=0.0,
    initial_bit_inclination=None,
    ncp_sweeps: int = 2,
    ncp_polish: int = 10,
    blowup: float = 1.0,
    rate_tol: float = 1e-2,
    contact_smoothing=None,
    clearance_profile=None,
    checkpoint=None,
    kinematics="angles",
    initial_azimuth=0.0,
    rss_frame: str = "transported",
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
    - `checkpoint`: accepted for `simulate`'s signature and checked, with no effect: a
      sweep runs forward only and returns NumPy metrics (checkpointing only changes what
      reverse mode stores).
    - `kinematics`, `initial_azimuth`, `rss_frame`: only the angle kinematics (the
      default) can be swept today: the metrics (curvature, pitch, spiral radius, tilt
      rates) are reductions of the angle variables. ``kinematics="exact"`` raises.
    - `blowup`: bit tilt |ψ| in radians counted as blow-up (default 1).
    - `rate_tol`: |growth rate| below which an oscillation counts as bounded.

    **Returns:** a `SweepResult` of NumPy arrays. The input is validated before any
    compilation; parameters are swept as values, so one compiled chunk serves every
    chunk (the last one is padded).
    """
    kin = as_kinematics(kinematics, rss_frame)
    if not isinstance(kin, Angles):
        raise ValueError("sweep runs the angle kinematics: its metrics are reductions of the angle variables "
                         "(kinematics='exact' is not available in sweep; run simulate(kinematics='exact') per case)")
    segments, vals, shape = _cases(params, grid)
    m = len(segments) - 1
    flat, B = _flat(vals, shape, m)
    # validate every case at once (Params accepts batched concrete leaves)
    every = Params(segments, **{k: flat[k] for k in flat}, **({} if m else {"clearance": ()}))
    _check_walls(every, clearance_profile, contact_smoothing)
    smoothing = check_smoothing(contact_smoothing)
    g = make_grid(segments, steps_per_unit, ncp_sweeps, ncp_polish, gauge="tilt_limit" in flat)
    N = _n_steps(length, g.steps_per_unit)
    _chunk_size(checkpoint, N)  # validated like simulate's; no effect on a forward-only sweep
    win = length / 4 if window is None else float(window)
    w = int(round(win * g.steps_per_unit))
    if not (math.isfinite(win) and w >= 2 and 2 * w <= N):
        raise ValueError(f"window = {win!r} must span at least 2 steps and at most half the length ({length})")
    for name, v in (("blowup", blowup), ("rate_tol", rate_tol)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    dtype = jnp.result_type(float)
    init = _check_inputs(rss, initial_inclination, initial_bit_inclination, dtype)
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
        res = _chunk(leaves, forces, init, g, N, w, float(blowup), dtype, smoothing, clearance_profile)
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
