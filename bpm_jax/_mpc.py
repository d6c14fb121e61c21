"""A receding-horizon (MPC-style) controller built on `plan_rss`'s horizon problem.

At every survey station the controller plans the RSS force schedule of the next
`intervals` station intervals (the horizon ``H = K dt``, ``K`` = `intervals`, ``dt``
the length between stations) on a model of its own (`RecedingHorizon.model`, a
`Params` that may differ from the simulated truth), and commands the plan's first
force; at the next station it plans again from the new measurement.

**The horizon problem** is `plan_rss`'s, for the model, a hole of length ``H``
starting straight along the measured direction ``m`` (the bit along the hole), and
``K`` equal intervals:

``min_F  w_p Σ_k |Θ(k dt) − T|² / (2K) + w_f |Θ(H) − T|² + s Σ_k |(F_{k+1} − F_k)/F_s|²``

with ``T`` the `target` direction, ``w_p`` = `profile_weight` (plan_rss's `profile`
of ``T`` at the interval ends, unit weights), ``w_f`` = `final_weight` (its
`final_direction`), ``s`` = `smoothness` and ``F_s`` = `force_scale` (plan_rss's
`smoothness` and `max_force`).

**Its solution map.** For a model with ideal stabilizers (clearance 0), no tilt
limit and no weight, the direction record of the model's rollout is affine in the
forces and in the start direction, so the residuals of that least-squares problem
are ``r(F, m) = r₀ + J_F F + J_m (m − T)`` exactly, and the optimum is the affine
law ``F*(m) = a + B m`` (the pseudo-inverse of ``J_F``). `init` computes ``J_F``,
``J_m`` and ``r₀`` once per rollout from one vmapped rollout of the model over the
horizon (`simulate`, the program `plan_rss` differentiates): the reference run and
one run per unit perturbation of a force or of the start direction, whose
differences are exact columns for an affine model,
and `update` applies the first force of ``F*(m)``, so the controller is a pure
pytree strategy of the one rollout like `PIDHold`: its model's leaves, the target
and the weights are leaves (vmap, grad). With weight the map is the horizon
problem's secant linearisation about the straight hole along ``T`` with no force
(gravity's ``sin Θ`` makes it not quite affine); nothing is solved iteratively, so the
actuator's limits are not part of the plan: they act on the command afterwards.

**Limits.** The model must be affine: a model with a non-ideal stabilizer
(clearance > 0, an elliptic or profiled wall) or a tilt limit is refused; the model
runs the ``"angles"`` kinematics (whatever the truth's kinematics: the measurement is
the angle view both share). The plan starts from a straight hole along the
*measured* direction: there is no state estimator, so the direction changes the bit
made while the sensor lagged behind it (the offset ``d``) and the curvature of the
hole are not part of the prediction (a perfect model reproduces `plan_rss` only at
the first station, where the hole is straight). The horizon problem must have a
unique optimum: with ``s = 0``, ``w_p > 0`` or a single interval with ``w_f > 0``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._actuation import rss_piecewise
from ._control import Actuator, ControlContext, Controller, Sensor, _whole_steps
from ._params import Params, _as_leaf, _values, register_validated_pytree
from ._rollout import simulate

__all__ = ["RecedingHorizon"]


def _nonneg_scalar(name, v):
    x = _values(v)
    if x is not None and (x.ndim != 0 or not math.isfinite(float(x)) or x < 0):
        raise ValueError(f"RecedingHorizon {name} must be a finite scalar ≥ 0, got {x.tolist()!r}")
    return x


@dataclasses.dataclass(frozen=True)
class RecedingHorizon(Controller):
    """Receding-horizon steering: `plan_rss`'s horizon problem on the controller's own
    model, re-solved at every survey station from the measured direction, its first
    force commanded (`bpm_jax._mpc` documents the problem, its solution map and its
    limits).

    - `model`: the controller's `Params` (may differ from the simulated truth); ideal
      stabilizers (clearance 0) and no tilt limit. A leaf-carrying pytree.
    - `target`: ``(2,)`` held direction T (plane 2 inclination, plane 3 azimuthal arc;
      radians), a leaf.
    - `intervals`: static number K ≥ 1 of station intervals in the horizon.
    - `profile_weight`, `final_weight`: weights ≥ 0 of the profile part (T at the K
      interval ends, `plan_rss`'s profile) and the final-direction part (default 1
      and 0), leaves.
    - `smoothness`: weight ≥ 0 of the force-change penalty, and `force_scale` > 0
      (scalar or per plane ``(2,)``) its scale: `plan_rss`'s `smoothness` and
      `max_force`. Leaves.
    - `sensor`, `actuator`: as for `PIDHold` (the interval between stations is the
      plan's interval).
    """

    model: Params
    target: Any = (0.0, 0.0)
    intervals: int = 4
    profile_weight: Any = 1.0
    final_weight: Any = 0.0
    smoothness: Any = 0.0
    force_scale: Any = 1e-2
    sensor: Sensor = dataclasses.field(default_factory=Sensor)
    actuator: Actuator = dataclasses.field(default_factory=Actuator)

    def __post_init__(self):
        if not isinstance(self.model, Params):
            raise ValueError(f"RecedingHorizon model must be a bpm_jax.Params, got {type(self.model).__name__}")
        if self.model.has_tilt_limit:
            raise ValueError("RecedingHorizon needs an affine model: its model has a tilt limit (give "
                             "tilt_limit=None)")
        for name in ("clearance", "clearance_minor"):
            c = getattr(self.model, name, None)
            v = None if c is None else _values(c)
            if v is not None and np.any(v != 0):
                raise ValueError(f"RecedingHorizon needs an affine model: its model's {name} is {v.tolist()!r}; a "
                                 f"stabilizer with clearance switches contact (give clearance=0: ideal stabilizers)")
        if isinstance(self.intervals, bool) or not isinstance(self.intervals, (int, np.integer)) \
                or self.intervals < 1:
            raise ValueError(f"RecedingHorizon intervals must be an integer ≥ 1 (static), got {self.intervals!r}")
        object.__setattr__(self, "intervals", int(self.intervals))
        object.__setattr__(self, "target", _as_leaf(self.target))
        t = _values(self.target)
        if t is not None and (t.shape != (2,) or not np.all(np.isfinite(t))):
            raise ValueError(f"RecedingHorizon target must be a finite (plane 2, plane 3) pair, got {t.tolist()!r}")
        vals = {}
        for name in ("profile_weight", "final_weight", "smoothness"):
            object.__setattr__(self, name, _as_leaf(getattr(self, name)))
            vals[name] = _nonneg_scalar(name, getattr(self, name))
        object.__setattr__(self, "force_scale", _as_leaf(self.force_scale))
        fs = _values(self.force_scale)
        if fs is not None and (fs.shape not in ((), (2,)) or not np.all(np.isfinite(fs)) or np.any(fs <= 0)):
            raise ValueError(f"RecedingHorizon force_scale must be finite and > 0, a scalar or (2,), "
                             f"got {fs.tolist()!r}")
        wp, wf, s = vals["profile_weight"], vals["final_weight"], vals["smoothness"]
        if wp is not None and wf is not None and s is not None:
            if wp == 0 and wf == 0:
                raise ValueError("RecedingHorizon needs a profile_weight or a final_weight > 0 (nothing to steer to)")
            if s == 0 and wp == 0 and self.intervals > 1:
                raise ValueError(f"the horizon problem is underdetermined: a final direction alone cannot fix "
                                 f"{self.intervals} interval forces; give smoothness > 0, profile_weight > 0 or "
                                 f"intervals=1")
        if not isinstance(self.sensor, Sensor):
            raise ValueError(f"sensor must be a bpm_jax.Sensor, got {self.sensor!r}")
        if not isinstance(self.actuator, Actuator):
            raise ValueError(f"actuator must be a bpm_jax.Actuator, got {self.actuator!r}")

    def check(self, steps_per_unit: int) -> None:
        for k, seg in enumerate(self.model.segments):
            _whole_steps(f"the RecedingHorizon model's segment {k + 1}", float(seg), steps_per_unit)

    # -- the horizon problem

    def _residuals(self, forces, start, spu: int, dt: float, dtype):
        """The horizon problem's weighted residuals (module docstring) for the forces
        ``(K, 2)`` from a straight hole along `start` ``(2,)``."""
        K = self.intervals
        n = int(round(dt * spu))  # steps per interval
        H = K * n / spu
        breaks = jnp.arange(1, K, dtype=dtype) * jnp.asarray(n / spu, dtype)
        tr = simulate(self.model, rss_piecewise(breaks, forces), H, spu, initial_inclination=start)
        d = tr.hole_direction
        T = jnp.asarray(self.target, dtype)
        wp = jnp.asarray(self.profile_weight, dtype)
        wf = jnp.asarray(self.final_weight, dtype)
        s = jnp.asarray(self.smoothness, dtype)
        fs = jnp.broadcast_to(jnp.asarray(self.force_scale, dtype), (2,))
        prof = (d[n::n] - T) * jnp.sqrt(wp / (2 * K))
        final = (d[-1] - T) * jnp.sqrt(wf)
        smooth = (forces[1:] - forces[:-1]) / fs * jnp.sqrt(s)
        return jnp.concatenate([prof.reshape(-1), final, smooth.reshape(-1)])

    def solution_map(self, spu: int, dt: float, dtype) -> tuple[jax.Array, jax.Array]:
        """``(a, B)`` with the horizon optimum ``F*(m) = a + B m`` (``(2K,)`` and
        ``(2K, 2)``, the forces ``(K, 2)`` flattened row by row), for a grid of
        `spu` steps per unit and intervals of length `dt` (whole steps)."""
        K = self.intervals
        T = jnp.asarray(self.target, dtype)
        fs = jnp.broadcast_to(jnp.asarray(self.force_scale, dtype), (2,))
        # the affine model's response: one vmapped rollout of the horizon from the
        # reference (no force, straight along T) and from each unit perturbation of a
        # force (by force_scale) and of the start direction (by 0.01 rad); the
        # differences are the columns of J_F and J_m (exact for an affine model, the
        # secant of the linearisation otherwise)
        eps_m = jnp.asarray(0.01, dtype)
        dF = jnp.concatenate([jnp.zeros((1, 2 * K), dtype), jnp.diag(jnp.tile(fs, K)), jnp.zeros((2, 2 * K), dtype)])
        dm = jnp.concatenate([jnp.zeros((1 + 2 * K, 2), dtype), eps_m * jnp.eye(2, dtype=dtype)])
        r = jax.vmap(lambda f, m: self._residuals(f.reshape(K, 2), T + m, spu, dt, dtype))(dF, dm)
        r0 = r[0]
        JF = (r[1:1 + 2 * K] - r0).T / jnp.tile(fs, K)
        Jm = (r[1 + 2 * K:] - r0).T / eps_m
        # the least-squares solution map by a QR of J_F (full column rank: __post_init__)
        Q, R = jnp.linalg.qr(JF)
        solve = lambda b: jax.scipy.linalg.solve_triangular(R, -(Q.T @ b), lower=False)
        B = solve(Jm)
        a = solve(r0) - B @ T
        return a, B

    def plan(self, measurement: Any, steps_per_unit: int, dt: float) -> jax.Array:
        """The horizon plan ``(K, 2)`` from a straight hole along `measurement` ``(2,)``
        (what the controller solves at a station), for the rollout's grid and the
        length `dt` between stations."""
        _whole_steps("dt", float(dt), int(steps_per_unit))
        self.check(int(steps_per_unit))
        m = jnp.asarray(measurement)
        dtype = jnp.result_type(m.dtype, float)
        a, B = self.solution_map(int(steps_per_unit), float(dt), dtype)
        return (a + B @ m.astype(dtype)).reshape(self.intervals, 2)

    # -- the Controller interface

    def init(self, ctx: ControlContext):
        a, B = self.solution_map(ctx.steps_per_unit, ctx.dt, ctx.dtype)
        return dict(offset=a[:2].astype(ctx.dtype), gain=B[:2].astype(ctx.dtype))

    def update(self, state, measurement, ctx: ControlContext):
        return state, state["offset"] + state["gain"] @ measurement


register_validated_pytree(RecedingHorizon, ("model", "target", "profile_weight", "final_weight", "smoothness",
                                            "force_scale", "sensor", "actuator"), ("intervals",))
