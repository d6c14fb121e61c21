"""Closed-loop steering: controllers composed into the one rollout (`bpm_jax._rollout`).

A controller closes the loop from a delayed, sampled, optionally noisy measurement
of the hole direction to the RSS force. It is a frozen dataclass registered as a
pytree: its gains are array leaves (they vmap and differentiate), its sensor and
actuator are pytree children, and its static configuration (the sensor offset and
the survey interval) sits in the tree structure. The interface mirrors the
observers (`bpm_jax._observers`):

- `init(ctx)`: the controller state carried through the scan (a pytree);
- `update(state, measurement, ctx)`: at a survey station, from the measured hole
  direction ``(2,)`` (plane 2 inclination, plane 3 azimuthal arc, radians, the
  angle view `Kinematics.directions` gives for either kinematics): the new state
  and the commanded force ``(2,)`` (scaled, units of F*), held until the next
  station.

`ctx` is a `ControlContext`: ``dt``, the (static) length between two stations, the
dtype, and the controller's `Actuator`.

**The loop, per grid step j** (the step from ξ_j = j h), in the rollout:

1. the measurement is the hole direction ``Θ0(ξ_j − d)`` at the sensor offset
   ``d = D h`` behind the bit, ``D`` a whole number of steps ≥ 1 (validated), read
   from a ring buffer of the hole directions of the previous steps (the values the
   trajectory records as ``hole_direction``; ``Θ0`` of the straight initial hole for
   ξ ≤ 0), plus, with a `Sensor.key`, Gaussian noise of standard deviation
   `Sensor.noise` drawn from ``fold_in(key, j)`` (reproducible, and independent of
   how the rollout is chunked);
2. at a station (every `Sensor.survey_interval`, from ξ = 0) the controller updates
   and commands a force; between stations the command is held;
3. the applied force is the open-loop `rss` of that step (a feed-forward, zero for
   plain feedback) plus the command, limited by the `Actuator`: its magnitude to
   ``max_force`` (direction kept) and its change from the previous step's applied
   force to ``max_rate · h`` (a rate per unit length; the tool starts from zero force).

The hole direction at ξ_j depends on the force of step j itself (through the bit
force), which is why the sensor must sit at least one step behind the bit.

The concrete controller is `PIDHold`, an inclination/azimuth hold.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._delay import read_rows, write_row
from ._params import _as_leaf, _values, register_validated_pytree

__all__ = ["Sensor", "Actuator", "Controller", "PIDHold", "ControlContext", "limit_force"]


def _safe_norm(v):
    s = jnp.sum(v * v, axis=-1)
    return jnp.where(s > 0, jnp.sqrt(jnp.where(s > 0, s, 1.0)), 0.0)


def _check_length(name, v, allow_none=False):
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a Python number (static: it fixes a number of steps), got {v!r}")
    v = float(v)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a finite length > 0 (units of ℓ1), got {v!r}")
    return v


def _whole_steps(name, length, steps_per_unit) -> int:
    """`length` in steps, or a ValueError when it is not a whole number of them."""
    n = length * steps_per_unit
    k = int(round(n))
    if abs(n - k) > 1e-9 * max(1.0, n) or k < 1:
        raise ValueError(f"{name} = {length!r} is not a whole number (≥ 1) of steps of h = 1/{steps_per_unit}: "
                         f"it is {n:g} steps")
    return k


def _check_nonneg(name, v):
    x = _values(v)
    if x is not None and (x.ndim > 1 or (x.ndim == 1 and x.shape != (2,)) or not np.all(np.isfinite(x))
                          or np.any(x < 0)):
        raise ValueError(f"{name} must be finite and ≥ 0, a scalar or a (plane 2, plane 3) pair, got {x.tolist()!r}")


@dataclasses.dataclass(frozen=True)
class Sensor:
    """The direction sensor of a controller.

    - `offset`: static distance of the sensor behind the bit, scaled (units of ℓ1),
      a whole number ≥ 1 of steps of the rollout's grid (checked by `simulate`).
    - `survey_interval`: static length between survey stations (a whole number of
      steps; from ξ = 0), or ``None`` (default): a measurement every step.
    - `noise`: standard deviation of the measurement noise (radians), a scalar or
      per plane ``(2,)``; a leaf. Used only with a `key`.
    - `key`: ``None`` (default, no noise) or a JAX PRNG key (a leaf: vmap over keys
      for Monte Carlo). The noise of step j is drawn from ``fold_in(key, j)``.
    """

    offset: float = 0.1
    survey_interval: float | None = None
    noise: Any = 0.0
    key: Any = None

    def __post_init__(self):
        object.__setattr__(self, "offset", _check_length("Sensor offset", self.offset))
        object.__setattr__(self, "survey_interval", _check_length("Sensor survey_interval", self.survey_interval,
                                                                   allow_none=True))
        object.__setattr__(self, "noise", _as_leaf(self.noise))
        _check_nonneg("Sensor noise", self.noise)


register_validated_pytree(Sensor, ("noise", "key"), ("offset", "survey_interval"))


@dataclasses.dataclass(frozen=True)
class Actuator:
    """Limits of the RSS actuator (leaves; ``inf`` is no limit).

    - `max_force`: the largest magnitude |F| of the applied force (scaled, units of
      F*); a larger force is scaled down, its direction kept.
    - `max_rate`: the largest change of the applied force per unit length ℓ1:
      ``|F_j − F_{j−1}| ≤ max_rate · h``.
    """

    max_force: Any = float("inf")
    max_rate: Any = float("inf")

    def __post_init__(self):
        for name in ("max_force", "max_rate"):
            object.__setattr__(self, name, _as_leaf(getattr(self, name)))
            x = _values(getattr(self, name))
            if x is not None and (x.ndim != 0 or not x > 0):
                raise ValueError(f"Actuator {name} must be a scalar > 0 (inf for none), got {x.tolist()!r}")


register_validated_pytree(Actuator, ("max_force", "max_rate"))


class ControlContext(NamedTuple):
    """What a controller may read besides its state (module docstring)."""

    dt: float  # static length between two stations (units of ℓ1)
    dtype: Any
    actuator: Actuator
    steps_per_unit: int = 0  # static grid density of the rollout (h = 1/steps_per_unit)


def _clip_norm(v, limit):
    """`v` scaled to magnitude `limit` where it is longer (direction kept); exactly
    `v` otherwise (also for ``limit = inf``), with finite derivatives at ``v = 0``."""
    n = _safe_norm(v)
    over = n > limit
    # a factor that is exactly 1 where no limit acts (so `v` is returned bit for bit),
    # and no inf · 0 in the branch not taken (finite derivatives for limit = inf)
    return v * jnp.where(over, limit / jnp.where(over, n, 1.0), 1.0)[..., None]


def limit_force(force, previous, actuator: Actuator, h):
    """The force `force` (2,) after the `actuator`'s limits: its change from
    `previous` (the last applied force) at most ``max_rate · h``, then its
    magnitude at most ``max_force``. Exactly `force` where no limit acts."""
    dtype = jnp.result_type(force)
    rate = jnp.asarray(actuator.max_rate, dtype) * jnp.asarray(h, dtype)
    f = previous + _clip_norm(force - previous, rate)
    f = jnp.where(_safe_norm(force - previous) > rate, f, force)
    return _clip_norm(f, jnp.asarray(actuator.max_force, dtype))


class Controller:
    """Base of the controllers (module docstring). A subclass is a frozen dataclass
    with `sensor` and `actuator` fields, registered as a pytree."""

    sensor: Sensor
    actuator: Actuator

    def check(self, steps_per_unit: int) -> None:
        """Python-side checks against the rollout's grid (before anything compiles);
        `check_controller` calls it after the sensor's checks. Default: none."""

    def init(self, ctx: ControlContext) -> Any:
        raise NotImplementedError  # pragma: no cover - interface

    def update(self, state, measurement, ctx: ControlContext):
        raise NotImplementedError  # pragma: no cover - interface


@dataclasses.dataclass(frozen=True)
class PIDHold(Controller):
    """Inclination/azimuth hold: a PID law on the measured hole direction.

    With the error ``e = Θ_measured − target`` at a station and the length ``dt``
    between stations, the command is

    ``F = −(kp e + ki z + kd (e − e_prev)/dt)``,  ``z ← z + dt e``,

    (no derivative at the first station). Positive plane-2 force builds, so
    positive gains are negative feedback. Anti-windup by conditional integration:
    the integral is frozen at a station where the command with the updated
    integral would exceed the actuator's ``max_force``.

    - `target`: ``(2,)`` held direction (plane 2 inclination, plane 3 azimuthal
      arc; radians), a leaf.
    - `kp`, `ki`, `kd`: gains (F* per radian, per radian·ℓ1, radian/ℓ1), scalars or
      per plane ``(2,)``, leaves.
    - `sensor`: the `Sensor` (offset, survey interval, noise).
    - `actuator`: the `Actuator` limits.
    """

    target: Any = (0.0, 0.0)
    kp: Any = 0.0
    ki: Any = 0.0
    kd: Any = 0.0
    sensor: Sensor = dataclasses.field(default_factory=Sensor)
    actuator: Actuator = dataclasses.field(default_factory=Actuator)

    def __post_init__(self):
        object.__setattr__(self, "target", _as_leaf(self.target))
        t = _values(self.target)
        if t is not None and (t.shape != (2,) or not np.all(np.isfinite(t))):
            raise ValueError(f"PIDHold target must be a finite (plane 2, plane 3) pair, got {t.tolist()!r}")
        for name in ("kp", "ki", "kd"):
            object.__setattr__(self, name, _as_leaf(getattr(self, name)))
            x = _values(getattr(self, name))
            if x is not None and (x.ndim > 1 or (x.ndim == 1 and x.shape != (2,)) or not np.all(np.isfinite(x))):
                raise ValueError(f"PIDHold {name} must be a finite scalar or (2,) pair, got {x.tolist()!r}")
        if not isinstance(self.sensor, Sensor):
            raise ValueError(f"sensor must be a bpm_jax.Sensor, got {self.sensor!r}")
        if not isinstance(self.actuator, Actuator):
            raise ValueError(f"actuator must be a bpm_jax.Actuator, got {self.actuator!r}")

    def init(self, ctx):
        z = jnp.zeros((2,), ctx.dtype)
        return dict(integral=z, previous=z, started=jnp.zeros((), bool))

    def _gains(self, dtype):
        return tuple(jnp.broadcast_to(jnp.asarray(g, dtype), (2,)) for g in (self.kp, self.ki, self.kd))

    def update(self, state, measurement, ctx):
        dtype = ctx.dtype
        kp, ki, kd = self._gains(dtype)
        e = measurement - jnp.asarray(self.target, dtype)
        de = jnp.where(state["started"], (e - state["previous"]) / ctx.dt, 0.0)
        z_new = state["integral"] + ctx.dt * e
        u_new = -(kp * e + ki * z_new + kd * de)
        windup = _safe_norm(u_new) > jnp.asarray(ctx.actuator.max_force, dtype)
        z = jnp.where(windup, state["integral"], z_new)
        u = -(kp * e + ki * z + kd * de)
        return dict(integral=z, previous=e, started=jnp.ones((), bool)), u


register_validated_pytree(PIDHold, ("target", "kp", "ki", "kd", "sensor", "actuator"))


# ---------------------------------------------------------------------------
# the loop inside the rollout


def check_controller(controller, steps_per_unit: int):
    """Python-side validation against the grid; returns ``(delay, interval)`` in steps."""
    if not isinstance(controller, Controller):
        raise ValueError(f"controller must be None or a bpm_jax controller (PIDHold, RecedingHorizon), "
                         f"got {controller!r}")
    sensor = controller.sensor
    delay = _whole_steps("Sensor offset", sensor.offset, steps_per_unit)
    interval = 1 if sensor.survey_interval is None else _whole_steps("Sensor survey_interval",
                                                                     sensor.survey_interval, steps_per_unit)
    noise = _values(sensor.noise)
    if sensor.key is None and noise is not None and np.any(noise > 0):
        raise ValueError("Sensor noise > 0 needs a PRNG key (Sensor(key=jax.random.key(0), ...))")
    controller.check(int(steps_per_unit))
    return delay, interval


def _steps(controller, grid):
    sensor = controller.sensor
    delay = int(round(sensor.offset * grid.steps_per_unit))
    interval = 1 if sensor.survey_interval is None else int(round(sensor.survey_interval * grid.steps_per_unit))
    return delay, interval


def _context(controller, grid, dtype):
    _, interval = _steps(controller, grid)
    return ControlContext(interval * grid.h, dtype, controller.actuator, grid.steps_per_unit)


def loop_init(controller, grid, dtype, initial_direction):
    """The loop's carry: controller state, held command, last applied force and the
    ring buffer of hole directions (the straight initial hole's for ξ ≤ 0)."""
    delay, _ = _steps(controller, grid)
    z = jnp.zeros((2,), dtype)
    buffer = jnp.broadcast_to(jnp.asarray(initial_direction, dtype), (delay, 2))
    return dict(state=controller.init(_context(controller, grid, dtype)), command=z, applied=z, buffer=buffer)


def measure(controller, carry, index, dtype):
    """The measurement of step `index`: the buffered direction `delay` steps back, plus noise."""
    delay = carry["buffer"].shape[0]
    m = read_rows(carry["buffer"], index, (delay,))[0]
    sensor = controller.sensor
    if sensor.key is not None:
        noise = jnp.broadcast_to(jnp.asarray(sensor.noise, dtype), (2,))
        m = m + noise * jax.random.normal(jax.random.fold_in(sensor.key, index), (2,), dtype)
    return m


def loop_force(controller, grid, carry, feedforward, index, dtype):
    """The applied force of step `index` and the updated carry (before the step)."""
    ctx = _context(controller, grid, dtype)
    _, interval = _steps(controller, grid)
    m = measure(controller, carry, index, dtype)
    state, u = controller.update(carry["state"], m, ctx)
    if interval > 1:
        station = (index % interval) == 0
        state = jax.tree_util.tree_map(lambda a, b: jnp.where(station, a, b), state, carry["state"])
        u = jnp.where(station, u, carry["command"])
    f = limit_force(jnp.asarray(feedforward, dtype) + u, carry["applied"], controller.actuator, grid.h)
    return f, dict(carry, state=state, command=u, applied=f)


def loop_record(carry, index, direction):
    """Store the hole direction of the step just taken (its grid point `index`)."""
    return dict(carry, buffer=write_row(carry["buffer"], index, direction))
