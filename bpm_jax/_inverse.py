"""Inverse problems through the differentiable rollout: RSS force planning and calibration.

Both are optimisations over a few numbers with `simulate` in the loop. The loss and
its gradient are jit-compiled once per problem structure (BHA, grid, length, number
of unknowns and stations; cached across calls) and driven by optax: by default the
L-BFGS direction of `optax.scale_by_lbfgs` with a host-side backtracking line search
(so nothing but the loss and gradient is compiled), or any optax transformation such
as ``optax.adam(1e-2)``. `plan_rss` differentiates in reverse mode; `fit_params`,
with few unknowns and a Jacobian needed anyway, in forward mode.

- `plan_rss`: the unknown is a piecewise-constant RSS force schedule (one (2,) force
  per interval) within actuator limits, reparametrised so every iterate is feasible
  (``F = F_max tanh(u)`` per component, or ``F = F_max tanh(|u|) u/|u|`` for a limit
  on the force magnitude). Targets (`SteeringTarget`): a desired inclination/azimuth
  arc profile along ξ, a desired final direction, a desired 3D end point, or a
  weighted sum; optionally a penalty on force changes between intervals.
- `fit_params`: the unknowns are chosen `Params` leaves, fitted to an observed
  direction record (`DirectionRecord`) under a known schedule; positive leaves are fitted in
  log space, angles through ``(π/2) tanh``, Δ through a logistic map. Standard errors
  come from the Gauss–Newton approximation ``σ² (JᵀJ)⁻¹`` at the estimate.

**Where the gradient is one-sided.** The exact contact law switches between a free
and a wall branch; the rollout is continuous and piecewise smooth in its inputs,
with kinks where some contact solve sits exactly at a switch (zero force, zero gap)
and the solver returns the free branch's derivative. A kink moves whenever a switch
crosses a grid stage, so an objective over a path with many switches is smooth
only piecewise on a fine scale. Quasi-Newton methods usually cope; where they
stall, pass ``contact_smoothing=μ`` (a soft wall, see `simulate`), optionally
decreasing μ over restarts.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._actuation import RssSchedule, rss_piecewise
from ._compile import jit
from ._control import Controller, check_controller
from ._options import DEFAULT_STEPS_PER_UNIT, _check_walls, _n_steps
from ._params import Params, _values
from ._rollout import simulate
from ._survey import well_path
from .contact import check_smoothing
from .kinematics import Kinematics, as_kinematics

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._profile import ClearanceProfile
    from ._typing import ArrayLike, RssLike


__all__ = ["DirectionRecord", "SteeringTarget", "PlanResult", "FitResult", "plan_rss", "fit_params"]


# -- data -------------------------------------------------------------------------------
def _array(name, v, ndim=None, shape=None):
    vals = _values(v)
    if vals is None:
        raise ValueError(f"{name} must be a concrete array (not traced)")
    if ndim is not None and vals.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-dimensional, got shape {vals.shape}")
    if shape is not None and vals.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {vals.shape}")
    if not np.all(np.isfinite(vals)):
        raise ValueError(f"{name} contains a non-finite value")
    return vals


@dataclasses.dataclass(frozen=True)
class DirectionRecord:
    """A hole-direction record along ξ in model units: observed, or a desired profile.

    **Arguments:**

    - `xi`: ``(K,)`` scaled borehole lengths ξ = L/ℓ1 of the stations, in ``[0, length]``.
    - `inclination`: ``(K,)`` plane-2 hole direction Θ0 (inclination, radians).
    - `azimuth_arc`: ``(K,)`` plane-3 hole direction (azimuthal arc, radians), or
      ``None`` if only inclination is recorded.
    - `weights`: ``None`` (all 1), ``(K,)`` per station, or ``(K, 2)`` per station and
      plane; non-negative, not all zero (e.g. ``1/σ²`` for known noise levels).

    Model values at the stations are interpolated linearly between grid points. A
    field survey (`bpm.Survey`: metres and degrees) converts with `from_survey`.
    """

    xi: Any
    inclination: Any
    azimuth_arc: Any = None
    weights: Any = None

    def __post_init__(self):
        xi = _array("DirectionRecord.xi", self.xi, ndim=1)
        K = xi.shape[0]
        if K < 1:
            raise ValueError("a DirectionRecord needs at least one station")
        inc = _array("DirectionRecord.inclination", self.inclination, shape=(K,))
        az = None if self.azimuth_arc is None else _array("DirectionRecord.azimuth_arc", self.azimuth_arc, shape=(K,))
        w = np.ones((K,)) if self.weights is None else _array("DirectionRecord.weights", self.weights)
        if w.shape not in ((K,), (K, 2)):
            raise ValueError(f"DirectionRecord.weights must have shape ({K},) or ({K}, 2), got {w.shape}")
        if np.any(w < 0) or not np.any(w > 0):
            raise ValueError("DirectionRecord.weights must be ≥ 0 and not all zero")
        for name, v in (("xi", xi), ("inclination", inc), ("azimuth_arc", az), ("weights", w)):
            object.__setattr__(self, name, v)

    @property
    def direction(self) -> np.ndarray:
        """``(K, 2)`` recorded direction (plane 3 zero where not recorded)."""
        az = np.zeros_like(self.inclination) if self.azimuth_arc is None else self.azimuth_arc
        return np.stack([self.inclination, az], axis=-1)

    @property
    def plane_weights(self) -> np.ndarray:
        """``(K, 2)`` weight per station and plane (plane 3 zero if not recorded)."""
        w = self.weights if self.weights.ndim == 2 else np.stack([self.weights, self.weights], axis=-1)
        if self.azimuth_arc is None:
            w = w * np.array([1.0, 0.0])
        return w

    @classmethod
    def from_survey(cls, survey, scales, azimuth0_deg: float = 0.0, weights=None):
        """Stations of a field survey (`bpm.Survey` or `read_survey_csv`: MD in m,
        inclination and azimuth in degrees) in model units: ξ = MD/ℓ1 measured from
        the first station, and (Θ2, Θ3) by inverting the regular tangent mapping
        (`tangent_to_direction`) about the reference azimuth `azimuth0_deg` (plane 2)."""
        from ._survey import angles_to_tangent, tangent_to_direction

        md = np.asarray(survey.md, dtype=float)
        t = angles_to_tangent(np.radians(np.asarray(survey.inclination, dtype=float)),
                              np.radians(np.asarray(survey.azimuth, dtype=float)))
        d = np.asarray(tangent_to_direction(t, np.radians(azimuth0_deg)))
        return cls((md - md[0]) / float(scales.length), d[:, 0], d[:, 1], weights)

    @classmethod
    def from_trajectory(cls, trajectory, every: int = 1, weights=None, azimuth: bool = True):
        """Stations at every `every`-th grid point of a simulated trajectory (any
        kinematics: its shared `hole_direction`)."""
        sl = slice(None, None, int(every))
        d = np.asarray(trajectory.hole_direction)[sl]
        return cls(np.asarray(trajectory.xi)[sl], d[:, 0], d[:, 1] if azimuth else None, weights)


@dataclasses.dataclass(frozen=True)
class SteeringTarget:
    """What `plan_rss` should achieve; the loss is the weighted sum of the given parts.

    **Arguments:**

    - `profile`: a `DirectionRecord` of desired directions along ξ; contributes the weighted
      mean squared direction error ``Σ w |Θ0(ξ_k) − Θ*_k|² / Σ w`` (rad²).
    - `final_direction`: ``(2,)`` desired hole direction Θ0 at the end of the hole;
      contributes ``final_weight · |Θ0(L) − Θ*|²`` (rad²).
    - `end_point`: ``(3,)`` desired end point (north, east, TVD) in units of ℓ1, in
      the frame of `bpm.well_path` (origin at ξ = 0, plane 2 at azimuth
      `azimuth0_deg`); contributes ``end_point_weight · |P(L) − P*|² / L²`` (the miss
      over the hole length: an angle-like number).
    - `final_weight`, `end_point_weight`: non-negative weights of those parts.
    - `azimuth0_deg`: azimuth of plane 2 for the end point, degrees (default north).
    """

    profile: DirectionRecord | None = None
    final_direction: Any = None
    end_point: Any = None
    final_weight: float = 1.0
    end_point_weight: float = 1.0
    azimuth0_deg: float = 0.0

    def __post_init__(self):
        if self.profile is not None and not isinstance(self.profile, DirectionRecord):
            raise ValueError(f"profile must be a DirectionRecord, got {type(self.profile).__name__}")
        if self.final_direction is not None:
            object.__setattr__(self, "final_direction", _array("final_direction", self.final_direction, shape=(2,)))
        if self.end_point is not None:
            object.__setattr__(self, "end_point", _array("end_point", self.end_point, shape=(3,)))
        if isinstance(self.azimuth0_deg, bool) or not isinstance(self.azimuth0_deg, (int, float, np.floating,
                                                                                     np.integer)) \
                or not math.isfinite(self.azimuth0_deg):
            raise ValueError(f"azimuth0_deg must be a finite number, got {self.azimuth0_deg!r}")
        for name in ("final_weight", "end_point_weight"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not (
                math.isfinite(v) and v >= 0
            ):
                raise ValueError(f"{name} must be a finite number ≥ 0, got {v!r}")
        if self.profile is None and self.final_direction is None and self.end_point is None:
            raise ValueError("a SteeringTarget needs a profile, a final_direction or an end_point")


def _at_stations(trajectory, xi):
    # the field every kinematics' trajectory shares (`bpm_jax._trajectory.SHARED_FIELDS`)
    d = trajectory.hole_direction
    return jnp.stack([jnp.interp(xi, trajectory.xi, d[:, 0]), jnp.interp(xi, trajectory.xi, d[:, 1])], axis=-1)


def _check_stations(survey: DirectionRecord, length: float, what: str):
    if np.any(survey.xi < -1e-12) or np.any(survey.xi > length * (1 + 1e-12) + 1e-12):
        raise ValueError(f"{what} stations must lie in [0, length = {length:g}], got ξ in "
                         f"[{survey.xi.min():g}, {survey.xi.max():g}]")


# -- optimisation driver ------------------------------------------------------------------
def _check_optimizer(optimizer):
    if optimizer in ("lbfgs", "adam") or isinstance(optimizer, optax.GradientTransformation):
        return optimizer
    raise ValueError(f"optimizer must be 'lbfgs', 'adam' or an optax GradientTransformation, got {optimizer!r}")


@functools.lru_cache(maxsize=8)
def _lbfgs_direction(memory_size):
    tx = optax.scale_by_lbfgs(memory_size=memory_size)
    return tx, jit(tx.update)


def _minimise(vg, u0, data, optimizer, max_steps, tol):
    """Minimise ``vg(u, data) → ((value, aux), grad)`` (jitted) from `u0`.

    ``"lbfgs"``: optax's L-BFGS direction (`optax.scale_by_lbfgs`) with a host-side
    backtracking (Armijo) line search, so only `vg` is compiled. Other optimizers are
    plain optax loops. Stops when the relative decrease is ≤ `tol` twice in a row, the
    value fell below ``tol²`` (values are normalised to 1 at the start), or no step
    decreases it any more. Returns ``(u, history, converged)``.
    """
    u = u0
    (f, _), g = vg(u, data)
    f = float(f)
    history = [f]
    calm = 0
    converged = False
    if optimizer == "lbfgs":
        tx, update = _lbfgs_direction(10)
        state = tx.init(u)
        for _ in range(int(max_steps)):
            if not np.isfinite(f) or f <= tol * tol or float(jnp.max(jnp.abs(g))) == 0.0:
                converged = np.isfinite(f)
                break
            d, new_state = update(g, state, u)
            slope = -float(jnp.vdot(g, d))
            if not slope < 0:  # not a descent direction: restart from the gradient
                state = tx.init(u)
                d, new_state = update(g, state, u)
                slope = -float(jnp.vdot(g, d))
            t = min(1.0, 2.0 / max(float(jnp.max(jnp.abs(d))), 1e-300))  # |Δu| ≤ 2 per step
            for _ in range(40):
                u_try = u - t * d
                (f_try, _), g_try = vg(u_try, data)
                f_try = float(f_try)
                if np.isfinite(f_try) and f_try <= f + 1e-4 * t * slope:
                    break
                t *= 0.3
            else:
                converged = calm >= 1
                break
            state = new_state
            calm = calm + 1 if f - f_try <= tol * f else 0
            u, f, g = u_try, f_try, g_try
            history.append(f)
            if calm >= 2:
                converged = True
                break
    else:
        tx = optax.adam(5e-2) if optimizer == "adam" else optimizer
        update = jit(tx.update)
        state = tx.init(u)
        for _ in range(int(max_steps)):
            updates, state = update(g, state, u)
            u = optax.apply_updates(u, updates)
            (f_new, _), g = vg(u, data)
            f_new = float(f_new)
            history.append(f_new)
            if not np.isfinite(f_new):
                break
            calm = calm + 1 if abs(f - f_new) <= tol * f else 0
            f = f_new
            if calm >= 2 or f <= tol * tol:
                converged = True
                break
    return u, np.asarray(history), converged


def _check_common(max_steps, tol):
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a finite number > 0, got {tol!r}")


# -- RSS planning ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PlanResult:
    """Outcome of `plan_rss`.

    - `schedule`: the planned `RssSchedule` (one force per interval).
    - `trajectory`: the `Trajectory` simulated with it.
    - `loss`: final target loss (without the smoothness penalty); `objective`: with it.
    - `loss_history`: objective at the start and after each step.
    - `at_limit`: ``(K,)`` bool, intervals whose force is within 0.1% of the actuator
      limit (any component for a box limit, the magnitude for a norm limit): the
      target asks for more than the actuator can give there.
    - `converged`: the optimiser met its tolerance within `max_steps`.
    - `iterations`: number of optimiser steps taken.
    """

    schedule: RssSchedule
    trajectory: Any  # a Trajectory, or an ExactTrajectory for kinematics="exact"
    loss: float
    objective: float
    loss_history: np.ndarray
    at_limit: np.ndarray
    converged: bool
    iterations: int


def _forces_from_u(u, fmax, limit):
    if limit == "box":
        return fmax * jnp.tanh(u)
    r2 = jnp.sum(u * u, axis=-1, keepdims=True)
    pos = r2 > 0
    r = jnp.sqrt(jnp.where(pos, r2, 1.0))
    return fmax * u * jnp.where(pos, jnp.tanh(r) / r, 1.0)


def _u_from_forces(F, fmax, limit):
    if limit == "box":
        return np.arctanh(np.clip(F / fmax, -0.999, 0.999))
    r = np.linalg.norm(F, axis=-1, keepdims=True) / fmax
    ru = np.arctanh(np.clip(r, 0.0, 0.999))
    return np.where(r > 0, F / fmax * ru / np.where(r > 0, r, 1.0), 0.0)


def _target_loss(traj, length, data):
    total = 0.0
    if "profile_xi" in data:
        err = _at_stations(traj, data["profile_xi"]) - data["profile_dir"]
        w = data["profile_w"]
        total = total + jnp.sum(w * err * err) / jnp.sum(w)
    if "final_dir" in data:
        err = traj.hole_direction[-1] - data["final_dir"]
        total = total + data["final_w"] * jnp.sum(err * err)
    if "end_point" in data:
        wp = well_path(traj, azimuth0_deg=data["az0"])
        err = jnp.stack([wp.north[-1], wp.east[-1], wp.tvd[-1]]) - data["end_point"]
        total = total + data["end_w"] * jnp.sum(err * err) / length**2
    return total


def _sim_options(data, sim_key):
    """`simulate`'s keywords inside the planner's and the fitter's objectives: the
    static ones from the cache key (`_sim_key`), the array ones (start directions,
    azimuth, μ, the clearance profile) from `data`, so new values reuse the compiled
    objective."""
    checkpoint, smooth_on, sweeps, polish, kin = sim_key
    return dict(initial_inclination=data["init"], initial_bit_inclination=data["bit_init"], ncp_sweeps=sweeps,
                ncp_polish=polish, checkpoint=checkpoint, contact_smoothing=data["mu"] if smooth_on else None,
                clearance_profile=data["clearance_profile"], kinematics=kin, initial_azimuth=data["azimuth"],
                controller=data.get("controller"))


def _sim_key(checkpoint, contact_smoothing, ncp_sweeps, ncp_polish, kin):
    return (checkpoint, contact_smoothing is not None, int(ncp_sweeps), int(ncp_polish), kin)


def _optional_array(x, dtype):
    return None if x is None else jnp.asarray(x, dtype)


def _check_sim_options(params, initial_inclination, initial_bit_inclination, contact_smoothing, clearance_profile,
                       kinematics="angles", rss_frame="transported", initial_azimuth=0.0, controller=None,
                       steps_per_unit=DEFAULT_STEPS_PER_UNIT):
    """The same checks `simulate` makes, before anything compiles; returns the kinematics."""
    kin = as_kinematics(kinematics, rss_frame)
    if controller is not None:
        check_controller(controller, int(steps_per_unit))
    kin.prepare(jnp.zeros(2), initial_inclination, initial_bit_inclination, initial_azimuth, jnp.result_type(float))
    _check_walls(params, clearance_profile, contact_smoothing)
    check_smoothing(contact_smoothing)
    return kin


@functools.lru_cache(maxsize=32)
def _planner(segments, length, spu, limit, sim_key):

    def loss(u, data):
        F = _forces_from_u(u, data["fmax"], limit)
        traj = simulate(data["params"], rss_piecewise(data["breaks"], F), length, spu,
                        **_sim_options(data, sim_key))
        target = _target_loss(traj, length, data)
        dF = (F[1:] - F[:-1]) / data["fmax"]
        objective = target + data["smooth"] * jnp.sum(dF * dF)
        return objective / data["scale"], (target, objective)

    return jit(jax.value_and_grad(loss, has_aux=True))


def plan_rss(
    params: Params,
    target: SteeringTarget,
    length: float,
    steps_per_unit: int = DEFAULT_STEPS_PER_UNIT,
    *,
    intervals: int | None = None,
    breaks: ArrayLike | None = None,
    max_force: ArrayLike = 1e-2,
    limit: str = "box",
    smoothness: float = 0.0,
    initial_forces: ArrayLike | None = None,
    initial_inclination: ArrayLike = 0.0,
    optimizer: str | optax.GradientTransformation = "lbfgs",
    max_steps: int = 200,
    tol: float = 1e-10,
    checkpoint: int | bool | None = None,
    contact_smoothing: ArrayLike | None = None,
    ncp_sweeps: int = 2,
    ncp_polish: int = 10,
    initial_bit_inclination: ArrayLike | None = None,
    clearance_profile: ClearanceProfile | None = None,
    kinematics: Literal["angles", "exact"] | Kinematics = "angles",
    initial_azimuth: ArrayLike | None = None,
    rss_frame: Literal["transported", "high_side"] = "transported",
    controller: Controller | None = None,
) -> PlanResult:
    """Plan a piecewise-constant RSS force schedule that steers the hole to `target`.

    **Arguments:**

    - `params`: the BHA (`Params`, concrete).
    - `target`: a `SteeringTarget` (profile, final direction and/or end point).
    - `length`, `steps_per_unit`: the hole to drill and the grid, as in `simulate`.
    - `intervals` or `breaks` (exactly one): ``K`` equal intervals over ``[0,
      length]``, or the ``K − 1`` strictly increasing interior breaks (ξ) between
      intervals (breaks on grid points are exact; others are averaged over a step).
    - `max_force`: actuator limit in units of F* (> 0): a scalar, or ``(2,)`` per
      plane for a box limit.
    - `limit`: ``"box"`` (``|F_j| ≤ max_force_j`` per plane) or ``"norm"``
      (``|F| ≤ max_force``). Enforced by reparametrisation, so every iterate is feasible.
    - `smoothness`: weight ≥ 0 of the penalty ``Σ_k |F_{k+1} − F_k|² / max_force²``.
    - `initial_forces`: ``(K, 2)`` starting schedule (clipped to 99.9% of the limit);
      default zero.
    - `initial_inclination`: start direction, as in `simulate`.
    - `optimizer`: ``"lbfgs"`` (default: optax's L-BFGS direction, backtracking line search),
      ``"adam"`` (``optax.adam(5e-2)``), or any optax `GradientTransformation`
      (applied to the unconstrained variables ``u``, ``F = F_max tanh(u)``).
    - `max_steps`, `tol`: at most `max_steps` iterations; converged when the relative
      objective change is ≤ `tol` twice in a row or the objective fell by a factor `tol²`.
    - `checkpoint`, `contact_smoothing`, `ncp_sweeps`, `ncp_polish`,
      `initial_bit_inclination`, `clearance_profile`, `kinematics`, `rss_frame`:
      passed to `simulate` (`contact_smoothing` may help where contact switches
      stall the search). The targets are stated in the angle variables (Θ2, Θ3) that
      every trajectory shares (`hole_direction`; for ``kinematics="exact"`` those of
      its exact tangent) and, for the end point, in the frame of `bpm.well_path`.
    - `initial_azimuth`: the exact kinematics' reference azimuth φ0 (radians), as in
      `simulate`; default (``None``): the target's `azimuth0_deg`, which must agree
      with it where both are given (they name the same plane 2).
    - `controller`: ``None`` (default: the schedule is the applied force) or a
      controller closing the loop, as in `simulate`: the schedule is then the loop's
      feed-forward, planned through the closed loop (the trajectory's `rss_force` is
      the applied force; `max_force` and `at_limit` bound the feed-forward only, the
      controller's `Actuator` the applied force).

    **Returns:** a `PlanResult` (schedule, trajectory, losses, limit flags, convergence).

    Raises `ValueError` for a bad target, limit, break or shape before any compilation.
    """
    if not isinstance(params, Params):
        raise ValueError(f"params must be a bpm_jax.Params, got {type(params).__name__}")
    if not isinstance(target, SteeringTarget):
        raise ValueError(f"target must be a SteeringTarget, got {type(target).__name__}")
    _check_common(max_steps, tol)
    _check_optimizer(optimizer)
    _n_steps(length, steps_per_unit)
    length = float(length)
    if limit not in ("box", "norm"):
        raise ValueError(f"limit must be 'box' or 'norm', got {limit!r}")
    fmax = _array("max_force", max_force)
    if fmax.shape not in ((), (2,)) or (limit == "norm" and fmax.shape != ()):
        raise ValueError(f"max_force must be a scalar{' or (2,)' if limit == 'box' else ''}, got shape {fmax.shape}")
    if np.any(fmax <= 0):
        raise ValueError(f"max_force must be > 0, got {fmax.tolist()}")
    if (intervals is None) == (breaks is None):
        raise ValueError("give exactly one of intervals (a count) or breaks (interior ξ values)")
    if intervals is not None:
        if isinstance(intervals, bool) or not isinstance(intervals, (int, np.integer)) or intervals < 1:
            raise ValueError(f"intervals must be a positive integer, got {intervals!r}")
        b = np.linspace(0.0, length, int(intervals) + 1)[1:-1]
    else:
        b = _array("breaks", breaks, ndim=1)
        if np.any(np.diff(b) <= 0) or (b.size and (b[0] <= 0 or b[-1] >= length)):
            raise ValueError(f"breaks must be strictly increasing inside (0, length = {length:g}), got {b.tolist()}")
    K = b.size + 1
    if not (isinstance(smoothness, (int, float)) and not isinstance(smoothness, bool)
            and math.isfinite(smoothness) and smoothness >= 0):
        raise ValueError(f"smoothness must be a finite number ≥ 0, got {smoothness!r}")
    F0 = np.zeros((K, 2)) if initial_forces is None else _array("initial_forces", initial_forces, shape=(K, 2))
    az_target = math.radians(float(target.azimuth0_deg))
    if initial_azimuth is None:
        initial_azimuth = az_target
    elif not math.isclose(float(initial_azimuth), az_target, abs_tol=1e-12) and float(target.azimuth0_deg) != 0.0:
        raise ValueError(f"initial_azimuth = {float(initial_azimuth)!r} rad and the target's azimuth0_deg = "
                         f"{float(target.azimuth0_deg)!r} name plane 2 differently; give one of them")
    kin = _check_sim_options(params, initial_inclination, initial_bit_inclination, contact_smoothing,
                             clearance_profile, kinematics, rss_frame, initial_azimuth, controller, steps_per_unit)
    fmax_b = np.broadcast_to(fmax, (2,)).copy() if limit == "box" else fmax

    dtype = jnp.result_type(float)
    data: dict[str, Any] = dict(params=params, breaks=jnp.asarray(b, dtype), fmax=jnp.asarray(fmax_b, dtype),
                                init=jnp.asarray(initial_inclination, dtype), smooth=jnp.asarray(smoothness, dtype),
                                mu=jnp.asarray(1.0 if contact_smoothing is None else contact_smoothing, dtype),
                                bit_init=_optional_array(initial_bit_inclination, dtype), clearance_profile=clearance_profile,
                                azimuth=jnp.asarray(initial_azimuth, dtype), controller=controller)
    if target.profile is not None:
        _check_stations(target.profile, length, "profile")
        data.update(profile_xi=jnp.asarray(target.profile.xi, dtype),
                    profile_dir=jnp.asarray(target.profile.direction, dtype),
                    profile_w=jnp.asarray(target.profile.plane_weights, dtype))
    if target.final_direction is not None:
        data.update(final_dir=jnp.asarray(target.final_direction, dtype), final_w=jnp.asarray(target.final_weight, dtype))
    if target.end_point is not None:
        data.update(end_point=jnp.asarray(target.end_point, dtype), end_w=jnp.asarray(target.end_point_weight, dtype),
                    az0=jnp.asarray(target.azimuth0_deg, dtype))

    sim_key = _sim_key(checkpoint, contact_smoothing, ncp_sweeps, ncp_polish, kin)
    vg = _planner(params.segments, length, int(steps_per_unit), limit, sim_key)
    u0 = jnp.asarray(_u_from_forces(F0, fmax_b, limit), dtype)
    data["scale"] = jnp.asarray(1.0, dtype)
    value0 = float(vg(u0, data)[0][1][1])
    data["scale"] = jnp.asarray(value0 if value0 > 0 else 1.0, dtype)
    u, history, converged = _minimise(vg, u0, data, optimizer, max_steps, tol)
    target_loss, objective = (float(v) for v in vg(u, data)[0][1])
    F = np.asarray(_forces_from_u(u, data["fmax"], limit))
    if limit == "box":
        at = np.any(np.abs(F) >= 0.999 * fmax_b, axis=-1)
    else:
        at = np.linalg.norm(F, axis=-1) >= 0.999 * float(fmax)
    schedule = rss_piecewise(jnp.asarray(b, dtype), jnp.asarray(F, dtype))
    # a plain forward run (compiled once per configuration, shared with the user's own calls)
    traj = simulate(params, schedule, length, steps_per_unit, initial_inclination=initial_inclination,
                    initial_bit_inclination=initial_bit_inclination, ncp_sweeps=ncp_sweeps, ncp_polish=ncp_polish,
                    contact_smoothing=contact_smoothing, clearance_profile=clearance_profile, kinematics=kin,
                    initial_azimuth=initial_azimuth, controller=controller)
    return PlanResult(schedule, traj, target_loss, objective, history * float(data["scale"]), at, converged,
                      len(history) - 1)


# -- calibration -------------------------------------------------------------------------------
_FITTABLE = ("eta_pi", "epsilon", "walk", "flip", "weight", "clearance", "rss_position")
_HALF_PI = 0.5 * math.pi


def _to_u(name, v):
    if name in ("eta_pi", "epsilon", "weight", "clearance"):
        return np.log(v)
    if name in ("walk", "flip"):
        return np.arctanh(v / _HALF_PI)
    return np.log(v / (1.0 - v))  # rss_position in (0, 1)


def _from_u(name, u):
    if name in ("eta_pi", "epsilon", "weight", "clearance"):
        return jnp.exp(u)
    if name in ("walk", "flip"):
        return _HALF_PI * jnp.tanh(u)
    return jax.nn.sigmoid(u)


@dataclasses.dataclass(frozen=True)
class FitResult:
    """Outcome of `fit_params`.

    - `params`: `Params` with the fitted leaves.
    - `estimates`, `standard_errors`: dicts leaf name → value (scalar, or ``(n−1,)``
      for a per-stabilizer clearance), in natural units.
    - `names`: labels of the flattened parameter vector (``"clearance[0]"`` …);
      `covariance`: its Gauss–Newton covariance ``σ² (JᵀJ)⁻¹``.
    - `residual_std`: σ, the weighted residual standard deviation
      ``sqrt(Σ w r² / (n_obs − p))`` (equal to the noise level for unit weights).
    - `trajectory`: the simulation at the estimate; `loss_history`; `converged`;
      `iterations`.
    """

    params: Params
    estimates: dict
    standard_errors: dict
    names: tuple
    covariance: np.ndarray
    residual_std: float
    trajectory: Any  # a Trajectory, or an ExactTrajectory for kinematics="exact"
    loss_history: np.ndarray
    converged: bool
    iterations: int


@functools.lru_cache(maxsize=32)
def _fitter(segments, length, spu, which, shapes, sim_key):
    sizes = [int(np.prod(s)) for s in shapes]

    def build(theta, p):
        # theta: flat natural-unit values of the fitted leaves
        changes, i = {}, 0
        for name, shape, size in zip(which, shapes, sizes):
            changes[name] = theta[i:i + size].reshape(shape)
            i += size
        return dataclasses.replace(p, **changes)

    def residuals(theta, data):
        traj = simulate(build(theta, data["params"]), data["rss"], length, spu,
                        **_sim_options(data, sim_key))
        err = _at_stations(traj, data["xi"]) - data["obs"]
        return (jnp.sqrt(data["w"]) * err).reshape(-1)

    def natural(u):
        out, i = [], 0
        for name, size in zip(which, sizes):
            out.append(_from_u(name, u[i:i + size]))
            i += size
        return jnp.concatenate(out)

    def jac_res(u, data):
        r = residuals(natural(u), data)
        return r, r

    # p ≪ n_obs: forward mode gives the Jacobian (for Gauss–Newton) and the gradient
    # 2 Jᵀr from one compiled function
    jr = jit(jax.jacfwd(jac_res, has_aux=True))

    def vg(u, data):
        J, r = jr(u, data)
        value = jnp.sum(r * r)
        return (value / data["scale"], value), 2.0 * (J.T @ r) / data["scale"]

    return vg, jr, jit(natural), build


def fit_params(
    params: Params,
    observed: DirectionRecord,
    rss: RssLike,
    which: str | Sequence[str] = ("eta_pi",),
    *,
    length: float | None = None,
    steps_per_unit: int = DEFAULT_STEPS_PER_UNIT,
    initial_inclination: ArrayLike = 0.0,
    optimizer: str | optax.GradientTransformation = "lbfgs",
    max_steps: int = 200,
    tol: float = 1e-12,
    checkpoint: int | bool | None = None,
    contact_smoothing: ArrayLike | None = None,
    ncp_sweeps: int = 2,
    ncp_polish: int = 10,
    initial_bit_inclination: ArrayLike | None = None,
    clearance_profile: ClearanceProfile | None = None,
    kinematics: Literal["angles", "exact"] | Kinematics = "angles",
    initial_azimuth: ArrayLike = 0.0,
    rss_frame: Literal["transported", "high_side"] = "transported",
    controller: Controller | None = None,
) -> FitResult:
    """Fit chosen `Params` leaves to an observed direction record under a known schedule.

    Minimises ``Σ_k w_k |Θ0(ξ_k; θ) − Θ_obs,k|²`` over the leaves named in `which`
    (the others stay as in `params`, which also gives the starting point).
    ηΠ, ε, weight and clearance are fitted in log space (they stay positive; their
    start must be > 0), walk and flip as ``(π/2) tanh(u)``, Δ through a logistic map.
    The residual Jacobian comes from forward mode (one tangent per fitted number),
    and serves both the optimiser's gradient ``2Jᵀr`` and the standard errors.

    **Arguments:**

    - `params`: starting `Params` (concrete).
    - `observed`: a `DirectionRecord` (stations ξ_k, inclination, optional azimuth arc,
      weights).
    - `rss`: the known RSS actuation (anything `simulate` accepts).
    - `which`: names of the leaves to fit, from ``eta_pi, epsilon, walk, flip, weight,
      clearance, rss_position``.
    - `length`: hole length to simulate; default: the last station rounded up to the grid.
    - `steps_per_unit`, `initial_inclination`, `initial_bit_inclination`, `checkpoint`,
      `contact_smoothing`, `clearance_profile`, `ncp_sweeps`, `ncp_polish`,
      `kinematics`, `initial_azimuth`, `rss_frame`: as in `simulate`. The record is
      compared with the trajectory's `hole_direction`, the angle variables every
      kinematics shares (for ``"exact"``, those of the exact tangent about
      `initial_azimuth`).
    - `optimizer`, `max_steps`, `tol`: as in `plan_rss`.
    - `controller`: ``None`` (default: `rss` is the applied force) or the controller
      that steered the observed hole, as in `simulate` (`rss` is then its
      feed-forward): the leaves are fitted through the closed loop, the controller
      (its gains, and a `RecedingHorizon`'s own model) held fixed.

    **Returns:** a `FitResult`: estimates, Gauss–Newton standard errors
    ``sqrt(diag σ² (JᵀJ)⁻¹)`` with J the Jacobian of the weighted residuals in natural
    units at the estimate and ``σ² = Σ w r² / (n_obs − p)``; they are local (linearised)
    and assume independent errors of variance ``σ²/w``.
    """
    if not isinstance(params, Params):
        raise ValueError(f"params must be a bpm_jax.Params, got {type(params).__name__}")
    if not isinstance(observed, DirectionRecord):
        raise ValueError(f"observed must be a DirectionRecord, got {type(observed).__name__}")
    _check_common(max_steps, tol)
    _check_optimizer(optimizer)
    if isinstance(which, str):
        which = (which,)
    which = tuple(which)
    if not which or len(set(which)) != len(which):
        raise ValueError(f"which must name distinct Params leaves, got {which!r}")
    for name in which:
        if name not in _FITTABLE:
            raise ValueError(f"cannot fit {name!r}: choose from {', '.join(_FITTABLE)}")
        if name == "clearance" and params.n_nonideal == 0:
            raise ValueError("this BHA has no non-ideal stabilizer: there is no clearance to fit")
    if length is None:
        length = math.ceil(float(observed.xi.max()) * steps_per_unit - 1e-9) / steps_per_unit
    _n_steps(length, steps_per_unit)
    length = float(length)
    _check_stations(observed, length, "observed")
    kin = _check_sim_options(params, initial_inclination, initial_bit_inclination, contact_smoothing,
                             clearance_profile, kinematics, rss_frame, initial_azimuth, controller, steps_per_unit)

    dtype = jnp.result_type(float)
    start, shapes, names = [], [], []
    for name in which:
        v = _values(getattr(params, name))
        if v is None:
            raise ValueError(f"params.{name} must be concrete to start a fit")
        if name in ("eta_pi", "epsilon", "weight", "clearance") and np.any(v <= 0):
            raise ValueError(f"{name} is fitted in log space: its starting value must be > 0, got {v.tolist()}")
        shapes.append(tuple(v.shape))
        start.append(v.reshape(-1))
        names += [name] if v.ndim == 0 else [f"{name}[{i}]" for i in range(v.size)]
    theta0 = np.concatenate(start)
    w = observed.plane_weights
    n_obs = int(np.sum(w > 0))
    if n_obs <= theta0.size:
        raise ValueError(f"{n_obs} weighted observations cannot determine {theta0.size} parameters")

    data = dict(params=params, rss=rss, init=jnp.asarray(initial_inclination, dtype),
                xi=jnp.asarray(observed.xi, dtype), obs=jnp.asarray(observed.direction, dtype),
                w=jnp.asarray(w, dtype), mu=jnp.asarray(1.0 if contact_smoothing is None else contact_smoothing, dtype),
                bit_init=_optional_array(initial_bit_inclination, dtype), clearance_profile=clearance_profile,
                azimuth=jnp.asarray(initial_azimuth, dtype), controller=controller)
    sim_key = _sim_key(checkpoint, contact_smoothing, ncp_sweeps, ncp_polish, kin)
    vg, jr, natural, build = _fitter(params.segments, length, int(steps_per_unit), which, tuple(shapes), sim_key)
    u0 = jnp.asarray(np.concatenate([_to_u(n, s) for n, s in zip(which, start)]), dtype)
    data["scale"] = jnp.asarray(1.0, dtype)
    value0 = float(vg(u0, data)[0][1])
    data["scale"] = jnp.asarray(value0 if value0 > 0 else 1.0, dtype)
    u, history, converged = _minimise(vg, u0, data, optimizer, max_steps, tol)

    theta, dtheta = jax.jvp(natural, (u,), (jnp.ones_like(u),))  # elementwise map: its derivative
    J_u, r = jr(u, data)
    J = np.asarray(J_u) / np.asarray(dtheta)[None, :]  # Jacobian in natural units
    rss_value = float(jnp.sum(r * r))  # Σ w r² at the estimate
    p = theta.size
    sigma2 = rss_value / (n_obs - p)
    cov = sigma2 * np.linalg.pinv(J.T @ J)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    fitted = build(theta, params)
    estimates, errors, i = {}, {}, 0
    theta_np = np.asarray(theta)
    for name, shape in zip(which, shapes):
        size = int(np.prod(shape))
        estimates[name] = theta_np[i:i + size].reshape(shape)
        errors[name] = se[i:i + size].reshape(shape)
        i += size
    traj = simulate(fitted, rss, length, steps_per_unit, initial_inclination=initial_inclination,
                    initial_bit_inclination=initial_bit_inclination, ncp_sweeps=ncp_sweeps, ncp_polish=ncp_polish,
                    contact_smoothing=contact_smoothing, clearance_profile=clearance_profile, kinematics=kin,
                    initial_azimuth=initial_azimuth, controller=controller)
    return FitResult(fitted, estimates, errors, tuple(names), cov, math.sqrt(sigma2), traj,
                     history * float(data["scale"]), converged, len(history) - 1)
