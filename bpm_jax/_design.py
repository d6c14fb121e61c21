"""Controller design by gradient and robustness by Monte Carlo (issue 19).

Built on the closed loop of `bpm_jax._control` (a controller composed into the one
rollout, `simulate(..., controller=...)`) and its linear stability
(`bpm_jax._closed_loop`):

- `robust_abscissa`: the loop's spectral abscissa (`closed_loop_abscissa`) on the
  grid of ηΠ × walk values, vmapped, and the robust objective, its maximum (or, with
  ``smooth=t``, the smooth maximum ``t · log Σ exp(a/t)``, which is at most
  ``t · ln n`` above the maximum and has a gradient from every case);
- `tune_gains`: minimises that objective, or any differentiable objective of the
  controller (e.g. a `tracking_error` over simulated runs), with an optax optimizer
  in the gains of a `PIDHold`;
- `tracking_error`: how far one closed-loop run strays from the controller's
  target (a pure function of the leaves: jit, vmap and grad through the rollout);
- `monte_carlo`: `tracking_error` vmapped (one compiled program) over sampled or
  given uncertain `Params` leaves (ηΠ, walk, ...) and independent sensor-noise
  keys, with the spread of the per-case errors.

**The gain bound.** The loop is a neutral delay equation: its abscissa is at least
``ln ρ(C_F K_p)/d`` (`bpm_jax._closed_loop`), which is ≥ 0 for ``ρ(C_F K_p) ≥ 1``.
Minimising the abscissa therefore penalises the bound by itself: where that line is
the rightmost, its gradient ``∂/∂K_p ln ρ(C_F K_p)/d`` pulls the gain back inside.
The gains are the optimizer's variables as they are (no reparametrisation), the
best iterate is returned, and `TuneResult.feedthrough` reports ``max ρ(C_F K_p)``
over the design cases for the returned gains (< 1 is required for stability).

**A margin on the bound, for the sampled loop.** The analysis is the continuous-time
limit. A rollout samples the sensor and holds the force over each step, and its
neutral chain grows faster than ``ln ρ(C_F K_p)/d``: on the benchmark BHA (h = 1/20,
d = 10 steps, ηΠ = 0.2) a loop with ρ = 1.42 grows at 1.20 per ℓ1 in simulation
against the chain's 0.70, and one with ρ = 0.93, which the analysis puts at
−0.15, grows at +0.27 (tests/test_design.py measured both). So `tune_gains` by
default minimises ``max(robust abscissa, ln(ρ/margin)/d)`` with ``margin = 0.5``,
the chain's line as if the feed-through were twice as strong, which keeps the
optimum away from the bound the continuous loop tolerates and the sampled one does
not (``margin=1`` is the plain objective).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._closed_loop import _check_no_kd, _essential_bound, _gains, _loop_law, _prepare, closed_loop_abscissa
from ._compile import jit
from ._control import Controller, PIDHold
from ._options import DEFAULT_STEPS_PER_UNIT, _check_int
from ._params import LEAF_NAMES, Params, _values
from ._rollout import simulate

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._sampling import Samples
    from ._typing import ArrayLike, Contact, RssLike


__all__ = ["RobustAbscissa", "robust_abscissa", "TuneResult", "tune_gains", "TrackingError", "tracking_error",
           "MonteCarloResult", "monte_carlo"]

_GAINS = ("kp", "ki")


def _values_1d(name, v, positive=False):
    """`v` as a 1-D float array, checked where concrete (finite, > 0 if `positive`)."""
    x = _values(v)
    if x is not None:
        if x.ndim > 1 or x.size == 0 or not np.all(np.isfinite(x)) or (positive and np.any(x <= 0)):
            raise ValueError(f"{name} must be a non-empty 1-D array of finite values{' > 0' if positive else ''}, "
                             f"got {x.tolist()!r}")
    return jnp.atleast_1d(jnp.asarray(v, jnp.result_type(float)))


def _check_smooth(smooth):
    if smooth is None:
        return None
    x = _values(smooth)
    if x is not None and (x.ndim != 0 or not math.isfinite(float(x)) or not float(x) > 0):
        raise ValueError(f"smooth must be None (the maximum) or a temperature > 0, got {smooth!r}")
    return smooth


# ---------------------------------------------------------------------------
# the robust objective


class RobustAbscissa(NamedTuple):
    """`robust_abscissa`'s result.

    - `value`: the robust objective, the maximum of `abscissa` (or its smooth
      maximum ``t · log Σ exp(a/t)`` with ``smooth=t``); per unit ℓ1.
    - `abscissa`: ``(n_eta, n_walk)`` the loop's spectral abscissa of each case.
    - `eta_pi`, `walk`: the case grid's values ``(n_eta,)``, ``(n_walk,)``.
    """

    value: jax.Array
    abscissa: jax.Array
    eta_pi: jax.Array
    walk: jax.Array


def robust_abscissa(params: Params, controller: PIDHold, eta_pi: ArrayLike | None = None,
                    walk: ArrayLike | None = None, contact: Contact = "ideal", *, inclination: ArrayLike = 0.0,
                    order: int = 32, smooth: ArrayLike | None = None,
                    rss_force: ArrayLike | None = None) -> RobustAbscissa:
    """The closed loop's spectral abscissa over a grid of uncertain ηΠ and walk
    values, and its (smooth) maximum, the objective of a robust design.

    **Arguments:**

    - `params`, `controller`, `contact`, `inclination`, `order`, `rss_force`: as for
      `closed_loop_abscissa` (a `PIDHold` acting every step, ``kd = 0``). The
      default `order` 32 is that of `closed_loop_critical_eta_pi`'s scan.
    - `eta_pi`, `walk`: 1-D arrays of values (``None``: the value of `params`); the
      cases are every pair (the grid ``eta_pi × walk``), evaluated in one vmap.
    - `smooth`: ``None`` (default): `value` is the maximum over the cases (its
      gradient is the worst case's); a temperature ``t > 0``: the smooth maximum
      ``t · logsumexp(abscissa/t)``, between the maximum and the maximum plus
      ``t · ln(n_cases)``.

    **Returns:** a `RobustAbscissa`. Jittable, vmappable and differentiable in the
    gains, in `params` and in the case values (the derivative of each case's
    abscissa is `closed_loop_abscissa`'s implicit one).
    """
    if not isinstance(params, Params):
        raise ValueError(f"params must be a bpm_jax.Params, got {type(params).__name__}")
    _prepare(params, controller, contact, inclination, rss_force, None, None)  # the same refusals, before the vmap
    _check_no_kd(controller)
    eta = _values_1d("eta_pi", params.eta_pi if eta_pi is None else eta_pi, positive=True)
    wk = _values_1d("walk", params.walk if walk is None else walk)
    _check_smooth(smooth)

    def one(e, w):
        p = params._replace_unchecked(eta_pi=e.astype(jnp.result_type(params.eta_pi, float)),
                                      walk=w.astype(jnp.result_type(params.walk, float)))
        return closed_loop_abscissa(p, controller, contact, inclination=inclination, order=order, rss_force=rss_force)

    a = jax.vmap(jax.vmap(one, (None, 0)), (0, None))(eta, wk)
    if smooth is None:
        value = jnp.max(a)
    else:
        t = jnp.asarray(smooth, a.dtype)
        value = t * jax.nn.logsumexp(a / t)
    return RobustAbscissa(value, a, eta, wk)


def _feedthrough(params, controller, eta, wk, contact, inclination, rss_force):
    """``max ρ(C_F K_p)`` over the case grid (the neutral chain's bound; < 1 needed),
    differentiable in the gains."""

    def one(e, w):
        p = params._replace_unchecked(eta_pi=e, walk=w)
        segs, tangent = _prepare(p, controller, contact, inclination, rss_force, None, None)
        law = _loop_law(p, contact, inclination, tangent, segs)
        d = controller.sensor.offset
        return jnp.exp(d * _essential_bound(law, _gains(controller, law.dtype), d))

    return jnp.max(jax.vmap(jax.vmap(one, (None, 0)), (0, None))(eta, wk))


# ---------------------------------------------------------------------------
# gain design


class TuneResult(NamedTuple):
    """`tune_gains`' result.

    - `controller`: the tuned controller (the best iterate: the lowest objective);
    - `objective`: its objective value; `initial_objective`: the starting gains';
    - `history`: ``(iterations + 1,)`` the objective at every iterate (index 0:
      the start); `gains`: ``{name: (iterations + 1, ...)}`` the tuned gains there;
    - `best_iteration`: the index of the returned iterate in `history`;
    - `converged`: the objective changed by at most ``tol · max(1, |f|)`` over the
      last `patience` iterations (otherwise the budget ran out; the best iterate
      is still returned);
    - `feedthrough`: for the abscissa objective, ``max ρ(C_F K_p)`` over the design
      cases with the returned gains (the loop can only be stable below 1); NaN
      for a callable objective.
    """

    controller: PIDHold
    objective: float
    initial_objective: float
    history: np.ndarray
    gains: dict[str, np.ndarray]
    best_iteration: int
    converged: bool
    feedthrough: float


@functools.lru_cache(maxsize=16)
def _jitted_update(tx):
    return jit(tx.update)


def tune_gains(params: Params, controller: PIDHold,
               objective: Literal["abscissa"] | Callable[[PIDHold], Any] = "abscissa", *,
               eta_pi: ArrayLike | None = None, walk: ArrayLike | None = None, contact: Contact = "ideal",
               inclination: ArrayLike = 0.0, order: int = 32, smooth: ArrayLike | None = None,
               rss_force: ArrayLike | None = None, margin: float = 0.5, gains: tuple[str, ...] = _GAINS,
               bounds: Mapping[str, tuple[float | None, float | None]] | None = None,
               optimizer: optax.GradientTransformation | None = None, learning_rate: float = 0.05,
               steps: int = 60, tol: float = 1e-6, patience: int = 5) -> TuneResult:
    """Tune the gains of a `PIDHold` by gradient descent with optax.

    **Arguments:**

    - `params`: the nominal `Params`.
    - `controller`: the starting `PIDHold` (its sensor, target and actuator are kept).
    - `objective`: ``"abscissa"`` (default): `robust_abscissa`'s `value` over the
      ``eta_pi × walk`` grid (with `contact`, `inclination`, `order`, `smooth`,
      `rss_force`; ``kd = 0`` and no survey interval, as the linear analysis needs).
      With `margin` < 1 the objective is at least ``ln(ρ(C_F K_p)/margin)/d``
      (the worst case's), which keeps ``ρ(C_F K_p)`` near or below `margin`
      (module docstring: the sampled loop of a rollout needs it); ``margin=1``
      is the plain robust abscissa.
      Or a function ``f(controller) -> scalar`` to minimise, differentiable in the
      gains, e.g. a tracking cost over simulated runs
      (``lambda c: tracking_error(params, c, 20.0, 20, initial_inclination=0.51).rms``;
      the rollout is differentiable in the gains, at the price of a reverse pass
      through it per iteration).
    - `gains`: the names of the `PIDHold` leaves tuned (default ``("kp", "ki")``;
      each keeps its shape, a scalar or a per-plane pair); the others stay fixed.
    - `bounds`: ``{gain: (low, high)}`` (either may be ``None``): each iterate is
      projected onto the box (clipped), e.g. ``{"ki": (0.0, None)}`` to keep the
      integral action that removes a steady offset.
    - `optimizer`: an optax `GradientTransformation`; default ``optax.adam`` (``b1 =
      0.5``, ``b2 = 0.9``: short memories, for an objective whose gradient jumps
      where the worst case or the rightmost root changes) with a cosine decay of
      `learning_rate` over `steps`.
    - `steps`: the number of optimizer steps (static budget); `tol`, `patience`:
      the convergence test (`TuneResult.converged`).

    **Returns:** a `TuneResult` (the best iterate, the history of the objective and
    of the gains, and the gain bound's `feedthrough`). The loop runs on the host;
    the objective and its gradient are one jitted program (compiled once per call).
    """
    if not isinstance(params, Params):
        raise ValueError(f"params must be a bpm_jax.Params, got {type(params).__name__}")
    if not isinstance(controller, PIDHold):
        raise ValueError(f"tune_gains tunes a bpm_jax.PIDHold, got {controller!r}")
    gains = tuple(gains)
    if not gains or any(g not in ("kp", "ki", "kd") for g in gains) or len(set(gains)) != len(gains):
        raise ValueError(f"gains must be distinct names among 'kp', 'ki', 'kd', got {gains!r}")
    steps = _check_int("steps", steps, 1)
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not 0 < margin <= 1:
        raise ValueError(f"margin must be a number in (0, 1], got {margin!r}")
    margin = float(margin)
    patience = _check_int("patience", patience, 1)
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a finite number > 0, got {tol!r}")
    if optimizer is None:
        if not (isinstance(learning_rate, (int, float)) and math.isfinite(learning_rate) and learning_rate > 0):
            raise ValueError(f"learning_rate must be a finite number > 0, got {learning_rate!r}")
        # short memories (b1 0.5, b2 0.9): the robust abscissa is a maximum of piecewise smooth
        # functions whose gradient jumps (by ~20x where the neutral chain's bound takes over);
        # the default Adam moments would keep the old direction and scale for many steps
        optimizer = optax.adam(optax.cosine_decay_schedule(float(learning_rate), steps), b1=0.5, b2=0.9)
    elif not isinstance(optimizer, optax.GradientTransformation):
        raise ValueError(f"optimizer must be an optax GradientTransformation, got {optimizer!r}")

    box = {}
    for g, b in (bounds or {}).items():
        if g not in gains or not (isinstance(b, tuple) and len(b) == 2):
            raise ValueError(f"bounds must map tuned gains {gains!r} to (low, high) pairs, got {g!r}: {b!r}")
        lo, hi = (-math.inf if b[0] is None else float(b[0])), (math.inf if b[1] is None else float(b[1]))
        if not lo < hi:
            raise ValueError(f"bounds[{g!r}] needs low < high, got {b!r}")
        box[g] = (lo, hi)

    def project(u):
        return {g: (jnp.clip(v, *box[g]) if g in box else v) for g, v in u.items()}

    dt = jnp.result_type(float)
    if objective == "abscissa":
        _prepare(params, controller, contact, inclination, rss_force, None, None)  # robust_abscissa's refusals
        _check_no_kd(controller)
        _check_smooth(smooth)
        eta = _values_1d("eta_pi", params.eta_pi if eta_pi is None else eta_pi, positive=True)
        wk = _values_1d("walk", params.walk if walk is None else walk)

        d = controller.sensor.offset
        log_margin = math.log(margin)

        def f(c):
            value = robust_abscissa(params, c, eta, wk, contact, inclination=inclination, order=order,
                                    smooth=smooth, rss_force=rss_force).value
            if margin == 1.0:
                return value
            # the neutral chain's line as if ρ(C_F K_p) were ρ/margin (module docstring)
            rho = _feedthrough(params, c, eta, wk, contact, inclination, rss_force)
            return jnp.maximum(value, (jnp.log(rho) - log_margin) / d)
    elif callable(objective):
        f = objective
    else:
        raise ValueError(f"objective must be 'abscissa' or a function of the controller, got {objective!r}")

    def with_gains(u):
        return dataclasses.replace(controller, **u)

    vg = jit(jax.value_and_grad(lambda u: jnp.asarray(f(with_gains(u)), dt)))
    update = _jitted_update(optimizer)
    u = project({g: jnp.asarray(getattr(controller, g), dt) for g in gains})
    state = optimizer.init(u)
    value, grad = vg(u)
    history = [float(value)]
    trail = [jax.tree_util.tree_map(np.asarray, u)]
    converged = False
    for _ in range(steps):
        if not np.isfinite(history[-1]):
            break
        upd, state = update(grad, state, u)
        u = project(optax.apply_updates(u, upd))
        value, grad = vg(u)
        history.append(float(value))
        trail.append(jax.tree_util.tree_map(np.asarray, u))
        if len(history) > patience:
            last = np.asarray(history[-patience - 1:])
            if np.all(np.isfinite(last)) and np.ptp(last) <= tol * max(1.0, abs(last[-1])):
                converged = True
                break
    h = np.asarray(history)
    best = int(np.nanargmin(np.where(np.isfinite(h), h, np.nan))) if np.any(np.isfinite(h)) else 0
    tuned = with_gains({g: jnp.asarray(trail[best][g]) for g in gains})
    feed = (float(_feedthrough(params, tuned, eta, wk, contact, inclination, rss_force)) if objective == "abscissa"
            else float("nan"))
    return TuneResult(tuned, float(h[best]), float(h[0]), h, {g: np.stack([t[g] for t in trail]) for g in gains},
                      best, converged, feed)


# ---------------------------------------------------------------------------
# tracking error of closed-loop runs


class TrackingError(NamedTuple):
    """How far a closed-loop run strays from the target direction, from the
    error ``e(ξ_j) = Θ0(ξ_j) − target`` of the recorded hole direction (plane 2
    inclination, plane 3 azimuthal arc; radians) at every grid point:

    - `rms`: ``sqrt(mean_j |e_j|²)`` over the whole run;
    - `initial`: ``max |e_j|`` over the first `window`; `final`: over the last
      `window` (``final < initial``: the error decays; ``final > initial``: it grows);
    - `final_rms`: ``sqrt(mean |e_j|²)`` over the last `window`.

    NaN or inf where a run diverged.
    """

    rms: Any  # jax.Array from tracking_error, NumPy in a MonteCarloResult
    initial: Any
    final: Any
    final_rms: Any


def _window_steps(window, length, steps_per_unit):
    w = length / 4 if window is None else window
    if isinstance(w, bool) or not isinstance(w, (int, float, np.integer, np.floating)) or not (0 < w <= length):
        raise ValueError(f"window must be a length in (0, length = {length!r}], got {window!r}")
    return max(1, int(round(float(w) * steps_per_unit)))


def _target_of(controller, target):
    if target is not None:
        return target
    t = getattr(controller, "target", None)
    if t is None:
        raise ValueError("this controller has no target: give target=(inclination, azimuthal arc)")
    return t


def tracking_error(params: Params, controller: Controller, length: float,
                   steps_per_unit: int = DEFAULT_STEPS_PER_UNIT, *, rss: RssLike = (0.0, 0.0),
                   target: ArrayLike | None = None, window: float | None = None,
                   initial_inclination: ArrayLike = 0.0, initial_bit_inclination: ArrayLike | None = None,
                   kinematics: Literal["angles", "exact"] = "angles", initial_azimuth: ArrayLike = 0.0,
                   rss_frame: Literal["transported", "high_side"] = "transported") -> TrackingError:
    """The tracking error (`TrackingError`) of one closed-loop run
    ``simulate(params, rss, length, steps_per_unit, controller=controller, ...)``.

    `target` (default: the controller's ``target``) is the held direction ``(2,)``;
    `window` (default ``length / 4``) the stretch at each end over which `initial`
    and `final` are taken. `rss` (default zero) is the feed-forward, and the
    remaining arguments are `simulate`'s. A pure function of the leaves: jittable
    (mark `length`, `steps_per_unit`, `window`, `kinematics`, `rss_frame` static),
    vmappable and differentiable in the gains and parameters.
    """
    tgt = _target_of(controller, target)
    w = _window_steps(window, length, steps_per_unit)
    tr = simulate(params, rss, length, steps_per_unit, controller=controller,
                  initial_inclination=initial_inclination, initial_bit_inclination=initial_bit_inclination,
                  kinematics=kinematics, initial_azimuth=initial_azimuth, rss_frame=rss_frame)
    e = tr.hole_direction - jnp.asarray(tgt, tr.hole_direction.dtype)
    e2 = jnp.sum(e * e, axis=-1)
    return TrackingError(jnp.sqrt(jnp.mean(e2)), jnp.sqrt(jnp.max(e2[:w])), jnp.sqrt(jnp.max(e2[-w:])),
                         jnp.sqrt(jnp.mean(e2[-w:])))


# ---------------------------------------------------------------------------
# Monte Carlo


class MonteCarloResult(NamedTuple):
    """`monte_carlo`'s result.

    - `cases`: ``{name: (n,)}`` the uncertain values of each case;
    - `errors`: the per-case `TrackingError` (each field ``(n,)``, NumPy);
    - `quantiles`: ``{field: {q: value}}`` of each `TrackingError` field over the
      finite cases (``numpy.quantile``, linear interpolation);
    - `diverged`: ``(n,)`` cases with a non-finite error (left out of the quantiles).
    """

    cases: dict[str, np.ndarray]
    errors: TrackingError
    quantiles: dict[str, dict[float, float]]
    diverged: np.ndarray


def _draw(distributions, n, key):
    from ._sampling import LogNormal, Normal, Truncated, Uniform

    if not isinstance(distributions, Mapping) or not distributions:
        raise ValueError("distributions must be a non-empty dict {Params leaf: distribution}")
    for k, d in distributions.items():
        if not isinstance(d, (Uniform, Normal, LogNormal, Truncated)):
            raise ValueError(f"distributions[{k!r}] must be a bpm_jax Uniform, Normal, LogNormal or Truncated, "
                             f"got {d!r}")
    n = _check_int("n", n, 1)
    # the unit points from the JAX key (case k is row k), mapped through each inverse CDF
    u = np.asarray(jax.random.uniform(jax.random.fold_in(key, 0), (n, len(distributions)), jnp.result_type(float)),
                   dtype=float)
    return {k: np.asarray(d.ppf(u[:, i]), dtype=float) for i, (k, d) in enumerate(distributions.items())}


def _check_cases(params, cases):
    out = {}
    n = None
    for k, v in cases.items():
        if k not in LEAF_NAMES:
            raise ValueError(f"cases: {k!r} is not a Params leaf (one of {', '.join(LEAF_NAMES)})")
        if getattr(params, k) is None:
            raise ValueError(f"cases: params.{k} is None (a structural choice): give params a value for it first")
        x = np.asarray(v, dtype=float)
        if x.ndim != 1 or x.size == 0 or not np.all(np.isfinite(x)):
            raise ValueError(f"cases[{k!r}] must be a non-empty 1-D array of finite values")
        if n is not None and x.size != n:
            raise ValueError(f"cases must all have the same length, got {n} and {x.size} ({k!r})")
        n = x.size
        # the extreme values validated like a Params (e.g. ηΠ > 0)
        params.replace(**{k: float(x.min())})
        params.replace(**{k: float(x.max())})
        out[k] = x
    if not out:
        raise ValueError("no uncertain values: give cases={name: values} or distributions={name: distribution}")
    return out, n


@functools.partial(jit, static_argnames=("length", "steps_per_unit", "window", "kinematics", "rss_frame"))
def _mc_run(params, controller, values, keys, rss, target, start, *, length, steps_per_unit, window, kinematics,
            rss_frame):
    def one(vals, key):
        p = params._replace_unchecked(**{k: jnp.broadcast_to(v, jnp.shape(getattr(params, k))).astype(
            jnp.result_type(getattr(params, k))) for k, v in vals.items()})
        c = controller if key is None else dataclasses.replace(
            controller, sensor=dataclasses.replace(controller.sensor, key=key))
        return tracking_error(p, c, length, steps_per_unit, rss=rss, target=target, window=window,
                              initial_inclination=start[0], initial_bit_inclination=start[1],
                              kinematics=kinematics, initial_azimuth=start[2], rss_frame=rss_frame)

    return jax.vmap(one)(values, keys)


def monte_carlo(params: Params, controller: Controller, length: float, steps_per_unit: int = DEFAULT_STEPS_PER_UNIT,
                *, cases: Mapping[str, ArrayLike] | Samples | None = None, distributions: Mapping[str, Any] | None = None,
                n: int | None = None, key: Any = None, rss: RssLike = (0.0, 0.0), target: ArrayLike | None = None,
                window: float | None = None, quantiles: tuple[float, ...] = (0.05, 0.5, 0.95),
                initial_inclination: ArrayLike = 0.0, initial_bit_inclination: ArrayLike | None = None,
                kinematics: Literal["angles", "exact"] = "angles", initial_azimuth: ArrayLike = 0.0,
                rss_frame: Literal["transported", "high_side"] = "transported") -> MonteCarloResult:
    """The spread of a controller's tracking error over uncertain parameters: one
    vmapped `tracking_error` per case (a single compiled program).

    **Arguments:**

    - `params`, `controller`, `length`, `steps_per_unit`, `rss`, `target`, `window`,
      the initial conditions, `kinematics`, `rss_frame`: as for `tracking_error`.
    - The uncertain values, one of:
      - `cases`: ``{Params leaf: (n,) values}`` given (e.g. ``{"eta_pi": ..., "walk":
        ...}``; a per-stabilizer leaf gets the same value at every stabilizer), or a
        `bpm_jax.Samples` (its ``n`` cases);
      - `distributions` (``{Params leaf: Uniform | Normal | LogNormal | Truncated}``,
        the distributions of `bpm_jax.Samples`, which need SciPy), `n` and a JAX
        PRNG `key`: the unit points ``jax.random.uniform(fold_in(key, 0), (n, d))``
        mapped through each distribution's inverse CDF.
    - `key`: with a controller whose `Sensor` has a key (measurement noise), case
      ``k`` gets the sensor key ``split(fold_in(key, 1), n)[k]`` (independent noise
      per case); without `key` every case uses the sensor's own key.
    - `quantiles`: the levels reported in `MonteCarloResult.quantiles`.

    **Returns:** a `MonteCarloResult`. The same key gives the same cases, noise and
    errors; case ``k``'s errors are those of `tracking_error` run alone on it.
    """
    if not isinstance(params, Params):
        raise ValueError(f"params must be a bpm_jax.Params, got {type(params).__name__}")
    if not isinstance(controller, Controller):
        raise ValueError(f"controller must be a bpm_jax controller (e.g. PIDHold), got {controller!r}")
    from ._sampling import Samples

    if (cases is None) == (distributions is None):
        raise ValueError("give exactly one of cases= (values or a Samples) and distributions= (with n and key)")
    if distributions is not None:
        if key is None or n is None:
            raise ValueError("distributions= needs n= (the number of cases) and key= (a JAX PRNG key)")
        drawn = _draw(distributions, n, key)
    elif isinstance(cases, Samples):
        drawn = cases.values(0, int(cases.n))
    elif isinstance(cases, Mapping):
        drawn = dict(cases)
    else:
        raise ValueError(f"cases must be a dict {{Params leaf: values}} or a bpm_jax.Samples, got {cases!r}")
    values, n_cases = _check_cases(params, drawn)
    qs = tuple(float(q) for q in quantiles)
    if not qs or any(not 0 <= q <= 1 for q in qs):
        raise ValueError(f"quantiles must be levels in [0, 1], got {quantiles!r}")
    tgt = _target_of(controller, target)
    _window_steps(window, length, steps_per_unit)
    keys = None
    if key is not None and controller.sensor.key is not None:
        keys = jax.random.split(jax.random.fold_in(key, 1), n_cases)
    dt = params.dtype
    start = (jnp.asarray(initial_inclination, dt),
             None if initial_bit_inclination is None else jnp.asarray(initial_bit_inclination, dt),
             jnp.asarray(initial_azimuth, dt))
    err = _mc_run(params, controller, {k: jnp.asarray(v, dt) for k, v in values.items()}, keys, rss,
                  jnp.asarray(tgt, dt), start, length=length, steps_per_unit=steps_per_unit, window=window,
                  kinematics=kinematics, rss_frame=rss_frame)
    err = TrackingError(*(np.asarray(x) for x in err))
    diverged = ~np.all(np.isfinite(np.stack(err)), axis=0)
    quant = {}
    for name, x in err._asdict().items():
        ok = x[~diverged]
        quant[name] = {q: (float(np.quantile(ok, q)) if ok.size else float("nan")) for q in qs}
    return MonteCarloResult(values, err, quant, diverged)
