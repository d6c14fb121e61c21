"""Periodic orbits by shooting on the simulator itself (issue 21).

The rotating waves of `bpm_jax._limit_cycle` are the cycles of one special case
(ideal stabilizers, no gravity, no RSS force). Any other cycle (planar rippling,
walk = 0, a steering force, gravity, stabilizers in and out of contact) is found
here as a fixed point of the rollout's own period map, so it is the cycle of the
discretised model that `simulate` integrates.

**State.** What the one rollout (`bpm_jax._rollout`) carries for the angle
kinematics: the bit direction θ0 and the ring buffer of the drilled hole over the
delay window (`bpm_jax._delay`: per grid step the partial integrals of Θ0 at the
integrator's stage fractions). As a vector ``x`` of ``2 + 6 L`` numbers (``L`` the
buffer's rows, the deepest stabilizer's position in steps): θ0, then the rows from
the oldest step to the newest, divided by ``h`` (so every entry is an angle in
radians). The chord means are the window means of those rows (as `init_state`
has them), the contact warm start and the Kahan compensation start at zero.

**Period map at a non-grid period.** The rollout's grid is fixed (the delays are
whole numbers of steps, so the step cannot be stretched to make ``T/h`` an
integer without moving the stabilizers). ``P(x, T)`` runs a static number ``M`` of
steps from ``x`` and returns the state at time ``T`` as the 4-point Lagrange
interpolation in time of the grid states around ``T`` (accumulated inside the
scan by an observer, `Observer.see_state`, so memory stays O(state)). The system
is autonomous (constant RSS force, no depth profile), so ``x = P(x, T)`` is a
periodic orbit of the discretised model up to the interpolation's O(h⁴), below the
integrator's O(h³). ``M`` is fixed from the period guess (``T/h`` plus a margin);
a Newton iterate beyond it is flagged non-converged.

**Symmetries.** Turning every direction by the same constant is a symmetry of the
model (in plane 3 always; in plane 2 as well without gravity). A steady RSS force
makes the hole curve, so the state comes back after a period shifted along these
directions: the orbit is periodic up to a drift ``c`` (the change of direction per
period, ``κ T``). The Newton system is therefore ``P(x, T) − x − S c = 0`` with
``S`` the symmetry generators, a phase condition ``v·(x − x_k) = 0`` (``v`` the
flow at the iterate) and ``Sᵀ(x − x_k) = 0``, with `jax.jacfwd` through the rollout
and a dense least-squares solve of the bordered system.

**Floquet multipliers** are the eigenvalues of the monodromy ``∂P/∂x`` at the
orbit. ``1 + k`` of them are trivial (the time shift and the ``k`` symmetries;
``k = 2`` without gravity, 1 with). The monodromy leaves the span of the
symmetry generators invariant (with multiplier 1 exactly), so the multipliers are
those of the map it induces on the rest; of these the one closest to 1 is the
time shift's, whose distance from 1 is reported (a check of the discretisation:
O(h⁴) on a smooth cycle, but a cycle along which a contact switches on and off
is only piecewise smooth on the grid, see `contact_smoothing`). In an
isotropic case (no gravity, no RSS force, round walls) a cycle that is not a
rotating wave comes in a family turned about the axis: one more multiplier is 1,
and the least-squares Newton step picks the nearest member.

**Continuation** (`periodic_branch`): pseudo-arclength in any scalar ``p`` that
builds the parameters through a function ``params(p)``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _integrator as rk
from ._compile import jit
from ._observers import Observer, SaveAll
from ._options import DEFAULT_STEPS_PER_UNIT
from ._params import Params, _values
from ._rollout import _simulate
from ._step import State, make_grid
from ._trajectory import Trajectory
from .contact import check_smoothing
from .kinematics import Angles

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._limit_cycle import RotatingWave
    from ._typing import ArrayLike

__all__ = ["PeriodicOrbit", "PeriodicBranch", "periodic_orbit", "periodic_branch", "orbit_trajectory",
           "period_map", "settled_state", "wave_state"]

_ANGLES = Angles()
_SAVE_ALL = SaveAll()


class PeriodicOrbit(NamedTuple):
    """A periodic orbit of the discretised rollout (module docstring).

    - `state`: ``(2 + 6L,)`` the orbit's state vector at its phase (θ0, then the
      ring buffer's rows oldest first, over ``h``);
    - `period`: T (ℓ1 units); `drift`: ``(k,)`` the turn of the directions per
      period in each symmetric plane of `planes` (rad; the hole's mean curvature
      times T);
    - `residual`: max |P(x, T) − x − S c| (rad); `converged`: below the tolerance,
      with the period inside the static step count and an amplitude above 100 times
      the tolerance (an equilibrium, a steady turn, is a fixed point for every T);
    - `direction_amplitude`, `tilt_amplitude`: half the peak-to-peak swing over one
      period of the hole direction Θ0 (drift removed) and of the tilt ψ, the larger
      plane (`sweep`'s ``amplitude`` is the tilt's), sampled every ``h/16`` along the
      orbit (`_amplitudes`: a contact's kink may hold an extreme); for a rotating wave
      the radius of the hole-direction circle and ψ*;
    - `multipliers`: the ``n − k − 1`` non-trivial Floquet multipliers (complex,
      largest modulus first): the monodromy's on the complement of the symmetry
      directions, less the time shift's (the one closest to 1); `max_multiplier`:
      the largest modulus; `trivial_distance`: |μ − 1| of the time shift's, a check
      of the discretisation (the symmetries' are 1 exactly);
      `stable`: ``max_multiplier < 1``;
    - `rss`: the constant RSS force; `steps_per_unit`, `steps` (the rollout's static
      step count ``M``) and `planes` (the symmetric planes): static.
    """

    state: Any
    period: Any
    drift: Any
    residual: Any
    converged: Any
    direction_amplitude: Any
    tilt_amplitude: Any
    multipliers: Any
    max_multiplier: Any
    trivial_distance: Any
    stable: Any
    rss: Any
    steps_per_unit: int
    steps: int
    planes: tuple[int, ...]


class PeriodicBranch(NamedTuple):
    """A continued branch of periodic orbits (`periodic_branch`): per point (NumPy
    arrays) the parameter `p`, `period`, `direction_amplitude`, `tilt_amplitude`,
    `max_multiplier`, `stable`, `residual` and `converged`; `orbits` the
    `PeriodicOrbit` of each point."""

    p: Any
    period: Any
    direction_amplitude: Any
    tilt_amplitude: Any
    max_multiplier: Any
    stable: Any
    residual: Any
    converged: Any
    orbits: list


@dataclasses.dataclass(frozen=True)
class _Shoot(Observer):
    """The state at time ``T = s h``: the 4-point Lagrange interpolation of the grid
    states around it, accumulated as the rollout sees them (carry ``(s, x)``); per
    step it stores the angle view ``(Θ0, ψ)`` (for the orbit's amplitudes)."""

    def see_state(self, carry, state, ctx):
        s, acc = carry
        j = state.index
        j0 = jnp.floor(s).astype(j.dtype) - 1  # the stencil j0 .. j0 + 3 brackets s
        k = j - j0
        u = s - j0.astype(s.dtype)
        w = jnp.zeros((), s.dtype)
        for m in range(4):  # the Lagrange basis function of node m at u
            lm = jnp.ones((), s.dtype)
            for q in range(4):
                if q != m:
                    lm = lm * (u - q) / (m - q)
            w = w + jnp.where(k == m, lm, 0.0)
        return s, acc + w * _vector(state)

    def update(self, carry, output, index, ctx):
        return carry, ctx.kinematics.directions(output, ctx.start)

    def finalize(self, carry, saved, last, forces, ctx):
        return carry[1], saved


_SHOOT = _Shoot()


def _vector(state: State):
    """The state vector of a rollout state (module docstring)."""
    L = state.history.shape[0]
    rows = jnp.roll(state.history, -(state.index % L), axis=0)
    return jnp.concatenate([state.bit_direction, rows.reshape(-1) / state.grid.h])


def _state(x, grid, dtype) -> State:
    """The rollout state of a state vector at index 0 (the chords its window means)."""
    L = grid.buffer_length
    rows = x[2:].reshape(L, 3, 2) * grid.h
    whole = rows[:, 2, :]
    d = (0,) + grid.delays
    n = len(grid.segments)
    chords = jnp.stack([jnp.sum(whole[L - d[k + 1]: L - d[k]], axis=0) / grid.segments[k] for k in range(n)])
    return State(index=jnp.zeros((), jnp.int32), bit_direction=x[:2], chords=chords.astype(dtype), history=rows,
                 contact_force=jnp.zeros((grid.n_contacts, 2), dtype), compensation=jnp.zeros((n + 1, 2), dtype),
                 grid=grid)


def _generators(grid, planes, dtype):
    """``S`` ``(n, k)``, orthonormal columns: a constant turn of every direction in
    each symmetric plane (θ0 and every row's mean direction)."""
    L = grid.buffer_length
    fr = np.asarray(rk.C[1:])  # the rows' stage fractions (a row over h is c · Θ)
    cols = []
    for pl in planes:
        e = np.zeros(2)
        e[pl] = 1.0
        col = np.concatenate([e, np.tile((fr[:, None] * e[None, :]).reshape(-1), L)])
        cols.append(col / np.linalg.norm(col))
    return jnp.asarray(np.stack(cols, axis=1), dtype)


def _turn(grid) -> float:
    """The length of the generator of a unit turn (its normalisation)."""
    return float(np.sqrt(1.0 + grid.buffer_length * np.sum(np.asarray(rk.C[1:]) ** 2)))


def _map(params, rss, x, T, grid, M, smoothing):
    """``P(x, T)`` and the per-step ``(Θ0, ψ)``: the one rollout from ``x``."""
    dtype = x.dtype
    start = (jnp.zeros((), dtype), None)
    carry = (T / grid.h, jnp.zeros_like(x))
    return _simulate(params, rss, start, grid, M, dtype, None, smoothing, None, _ANGLES, _SHOOT, None,
                     (_state(x, grid, dtype), carry))


def _check(params: Params, rss, steps_per_unit, planes, smoothing):
    if not isinstance(params, Params):
        raise ValueError(f"params must be a bpm_jax.Params, got {type(params).__name__}")
    grid = make_grid(params.segments, steps_per_unit, 2, 10, params.has_tilt_limit)
    v = _values(rss)
    if v is not None and not np.all(np.isfinite(v)):
        raise ValueError("rss force is not finite")
    r = jnp.asarray(rss, dtype=params.dtype)
    if r.shape != (2,):
        raise ValueError(f"rss must be one constant force (2,) (the period map needs an autonomous system), "
                         f"got shape {r.shape}")
    w = _values(params.weight)
    if planes is None:
        if w is None:
            raise ValueError("params.weight is traced: pass planes= explicitly ((0, 1) without gravity, (1,) with)")
        planes = (0, 1) if np.all(w == 0) else (1,)
    planes = tuple(int(p) for p in planes)
    if not planes or any(p not in (0, 1) for p in planes) or len(set(planes)) != len(planes):
        raise ValueError(f"planes must be (0, 1), (0,) or (1,), got {planes!r}")
    if 0 in planes and w is not None and not np.all(w == 0):
        raise ValueError("with gravity (weight > 0) turning plane 2 is no symmetry: use planes=(1,)")
    return grid, r, planes, check_smoothing(smoothing)


def _const(base, p):
    return base


@dataclasses.dataclass(frozen=True)
class _Calls:
    """``params_fn(p)`` as ``(base, p) -> Params`` (static, hashable)."""

    fn: Any

    def __call__(self, base, p):
        return self.fn(p)


@functools.partial(jit, static_argnums=(0, 6, 7, 8, 9))
def _solve(fn, base, rss, z, tangent, smoothing, grid, M, planes, iterations):
    """Newton on ``[P(x, T; p) − x − S c, v·dx, Sᵀdx, tangent·(z − z_pred)] = 0`` for
    ``z = (x, T, p)`` from ``z_pred = z`` (`iterations` steps; a last evaluation at
    the result), then the branch tangent and the multipliers (the amplitudes:
    `_amplitudes`)."""
    dtype = z.dtype
    S = _generators(grid, planes, dtype)
    k = len(planes)
    n = z.shape[0] - 2
    z_pred = z

    def F(z):
        out = _map(fn(base, z[n + 1]), rss, z[:n], z[n], grid, M, smoothing)
        return out[0], out

    def bordered(J):
        return jnp.block([[J[:, :n] - jnp.eye(n, dtype=dtype), J[:, n:], -S],
                          [J[None, :, n], jnp.zeros((1, 2 + k), dtype)],
                          [S.T, jnp.zeros((k, 2 + k), dtype)],
                          [tangent[None, :], jnp.zeros((1, k), dtype)]])

    def it(carry, i):
        z, c, _ = carry
        J, (Px, _) = jax.jacfwd(F, has_aux=True)(z)
        r = Px - z[:n] - S @ c
        b = jnp.concatenate([-r, jnp.zeros((1 + k,), dtype), -(tangent @ (z - z_pred))[None]])
        dz = jnp.linalg.lstsq(bordered(J), b)[0]
        go = i < iterations  # the last pass only evaluates
        z = jnp.where(go, z + dz[:n + 2], z)
        c = jnp.where(go, c + dz[n + 2:], c)
        return (z, c, J), jnp.max(jnp.abs(r))

    J0 = jnp.zeros((n, n + 2), dtype)
    (z, c, J), hist = jax.lax.scan(it, (z, jnp.zeros((k,), dtype), J0), jnp.arange(iterations + 1))
    new_tangent = jnp.linalg.lstsq(bordered(J), jnp.zeros((n + 2 + k,), dtype).at[-1].set(1.0))[0][:n + 2]
    new_tangent = new_tangent / jnp.linalg.norm(new_tangent)
    # the monodromy leaves span(S) invariant (exactly: turning every direction is a
    # symmetry of every step): in an orthonormal basis [S, C] it is block upper
    # triangular with an identity block, and the rest are the multipliers of Cᵀ J C;
    # of those, the one closest to 1 is the time shift's
    Jx = J[:, :n]
    C = jnp.linalg.qr(S, mode="complete")[0][:, k:]
    mu = jnp.linalg.eigvals(C.T @ Jx @ C)
    shift = jnp.argmin(jnp.abs(mu - 1.0))
    tdist = jnp.abs(mu[shift] - 1.0)
    mu = jnp.where(jnp.arange(mu.shape[0]) == shift, 0.0, mu)
    mu = mu[jnp.argsort(-jnp.abs(mu))][:-1]
    mmax = jnp.abs(mu[0])
    drift = c / _turn(grid)
    return z, new_tangent, hist[-1], drift, mu, mmax, tdist


# sub-step phases at which the orbit is sampled for its amplitudes (`_amplitudes`)
_PHASES = 16


@functools.partial(jit, static_argnums=(6, 7, 8))
def _amplitudes(params, rss, x, T, drift, smoothing, grid, M, planes):
    """`direction_amplitude` and `tilt_amplitude` of the orbit ``(x, T)``: the swings
    (`_swing`) of Θ0 (the drift removed) and ψ sampled over one period every
    ``h/R`` (``R = _PHASES``), not only at the grid points of one run.

    One run samples the cycle only at the grid points, and a parabola through three
    samples refines a smooth extremum but not one at a kink, where a contact switches
    (the gauge stops the tilt: an extreme of ψ where it touches): there one run's
    samples miss the extreme by up to the slope times ``h`` (0.5 % of ψ at 25 steps
    per ℓ1 in tests/test_periodic.py). Here the orbit's state at the sub-step times
    ``τ_r = h (1 + r/R)`` (the period map's own interpolation in time, of the state,
    which is smoother than ψ) starts ``R`` runs of ``M`` steps (vmapped, forward only);
    interleaved, their samples lie every ``h/R`` on the cycle, so a kink's extreme is
    missed by at most the slope times ``h/R``."""
    R = _PHASES
    h = grid.h
    dtype = x.dtype
    taus = h * (1.0 + jnp.arange(R, dtype=dtype) / R)

    def run(xs, t):  # the R states at the times t (R,) and the samples of the runs from xs
        Px, (Th, ps) = jax.vmap(lambda xr, tr: _map(params, rss, xr, tr, grid, M, smoothing))(xs, t)
        return Px, (Th, ps)

    # one traced rollout for both passes: the states at τ_r, then the runs from them
    _, (Th, ps) = jax.lax.scan(run, jnp.broadcast_to(x, (R,) + x.shape),
                               jnp.stack([taus, jnp.full((R,), T, dtype)]))

    def dense(y):  # (R, M, 2) at the times τ_r + j h -> (M R, 2) at h (1 + k/R)
        return jnp.swapaxes(y, 0, 1).reshape(M * R, 2)

    xi = h * (1.0 + jnp.arange(M * R, dtype=dtype) / R)
    trend = jnp.zeros((2,), dtype).at[jnp.asarray(planes)].set(drift)
    Theta = dense(Th[1]) - xi[:, None] / T * trend[None, :]
    K = jnp.floor(T * R / h).astype(jnp.int32)
    return _swing(Theta, K), _swing(dense(ps[1]), K)


def _swing(y, K):
    """Half the peak-to-peak of the samples ``y[1..K]`` (one period), the larger
    plane, each extremum refined by the parabola through its neighbours."""
    idx = jnp.arange(y.shape[0])
    inside = (idx >= 1) & (idx <= K)

    def peak(v):  # the maximum of v over the period
        i = jnp.argmax(jnp.where(inside, v, -jnp.inf))
        a, b, c = v[i - 1], v[i], v[i + 1]
        den = a - 2 * b + c
        return b - jnp.where(den < 0, (c - a) ** 2 / (8 * jnp.where(den < 0, den, -1.0)), 0.0)

    return jnp.max(jax.vmap(lambda v: (peak(v) + peak(-v)) / 2, in_axes=1)(y))


def _orbit(out, params, rss, grid, M, planes, tol, smoothing) -> tuple[PeriodicOrbit, Any]:
    """The `PeriodicOrbit` of a `_solve` result for `params` (those at its ``p``)."""
    z, tangent, r, drift, mu, mmax, tdist = out
    n = z.shape[0] - 2
    T = z[n]
    damp, tamp = _amplitudes(params, rss, z[:n], T, drift, smoothing, grid, M, planes)
    # an equilibrium (a steady turn) is a fixed point of P for every T: not a cycle
    cycle = jnp.maximum(damp, tamp) > 100 * tol
    ok = (r <= tol) & (T > 0) & (T / grid.h + 3 <= M) & jnp.all(jnp.isfinite(z)) & cycle
    return PeriodicOrbit(z[:n], T, drift, r, ok, damp, tamp, mu, mmax, tdist, mmax < 1, rss, grid.steps_per_unit,
                         M, planes), tangent


def _tol(tol, dtype):
    if tol is None:
        return 1e-10 if jnp.dtype(dtype) == jnp.float64 else 1e-4
    return tol


def _check_iterations(iterations):
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
        raise ValueError(f"iterations must be a positive integer, got {iterations!r}")
    return int(iterations)


def period_map(params: Params, state: ArrayLike, period: ArrayLike, *, rss: ArrayLike = (0.0, 0.0),
               steps_per_unit: int = DEFAULT_STEPS_PER_UNIT, steps: int | None = None,
               contact_smoothing: ArrayLike | None = None) -> jax.Array:
    """``P(x, T)``: the state vector `state` run through the one rollout for the time
    `period` (ℓ1 units, not necessarily a whole number of steps: the grid states are
    interpolated in time, module docstring). `steps` (static): the rollout's step
    count (default ``1.1 T/h + 4``); `rss`: a constant force (2,). Differentiable in
    every argument (`jax.jacfwd` in `state` is the monodromy)."""
    grid, r, _, sm = _check(params, rss, steps_per_unit, (1,), contact_smoothing)
    M = _steps(period, grid.h) if steps is None else int(steps)
    dtype = params.dtype
    return _jit_map(params, r, jnp.asarray(state, dtype), jnp.asarray(period, dtype), grid, M, sm)[0]


_jit_map = jit(_map, static_argnums=(4, 5))


def _steps(period, h) -> int:
    v = _values(period)
    if v is None:
        raise ValueError("period is traced: pass steps= (the rollout's static step count)")
    return int(np.ceil(1.1 * float(v) / h)) + 4


def settled_state(params: Params, length: float, *, rss: ArrayLike = (0.0, 0.0),
                  steps_per_unit: int = DEFAULT_STEPS_PER_UNIT, initial_tilt: ArrayLike = (1e-3, 0.0),
                  contact_smoothing: ArrayLike | None = None) -> jax.Array:
    """The state vector after `length` ℓ1 of the rollout from a straight hole along
    the axis with the bit tilted by `initial_tilt` (rad, (2,)): a start for
    `periodic_orbit` on the cycle that run settles on."""
    grid, r, _, sm = _check(params, rss, steps_per_unit, (1,), contact_smoothing)
    dtype = params.dtype
    x0 = jnp.zeros((2 + 6 * grid.buffer_length,), dtype).at[:2].set(jnp.asarray(initial_tilt, dtype))
    M = int(round(length / grid.h)) + 4
    return _jit_map(params, r, x0, jnp.asarray(M - 4, dtype) * grid.h, grid, M, sm)[0]


def wave_state(params: Params, wave: RotatingWave, *, steps_per_unit: int = DEFAULT_STEPS_PER_UNIT) -> jax.Array:
    """The state vector of a rotating wave (one `RotatingWave` of `spiral_limit_cycle`
    or `rotating_waves`) at phase 0, on the grid of `steps_per_unit`: the exact
    spiral's hole direction ``Θ0(ξ) = A (cos ωξ, sin ωξ)`` over the delay window (each
    row its partial integrals at the stage fractions, in closed form) and the bit
    direction Θ0(0) + ψ(0). A start for `periodic_orbit` on that wave (stable or not;
    a simulation reaches only the attractors): the shooting then finds the
    discretised model's own cycle, an independent check of the wave."""
    grid, _, _, _ = _check(params, (0.0, 0.0), steps_per_unit, (0, 1), None)
    if not isinstance(getattr(wave, "tilt_ratio", None), (jax.Array, np.ndarray, complex)):
        raise ValueError("wave must be one RotatingWave of spiral_limit_cycle or rotating_waves")
    dtype = params.dtype
    L, h = grid.buffer_length, grid.h
    om = jnp.asarray(wave.omega * wave.sense, dtype)
    amp = jnp.asarray(wave.direction_amplitude, dtype)
    if jnp.ndim(om) != 0:
        raise ValueError(f"wave must be a single wave (scalar fields), got omega of shape {jnp.shape(om)}")
    start = -(L - jnp.arange(L, dtype=dtype)) * h  # each row's step start, oldest first
    c = jnp.asarray(np.asarray(rk.C[1:]), dtype)
    # ∫ from ξ_k to ξ_k + c h of e^{iωξ}: the rows of (cos ωξ, sin ωξ) = Re((1, −i) e^{iωξ})
    integral = (jnp.exp(1j * om * (start[:, None] + c[None, :] * h)) - jnp.exp(1j * om * start[:, None])) / (1j * om)
    rows = amp * jnp.stack([integral.real, integral.imag], axis=-1)  # (L, 3, 2)
    bit = amp * (1 + jnp.asarray(wave.tilt_ratio))
    return jnp.concatenate([jnp.stack([bit.real, bit.imag]).astype(dtype), (rows / h).reshape(-1).astype(dtype)])


def periodic_orbit(params: Params, period: float, *, state: ArrayLike | None = None, rss: ArrayLike = (0.0, 0.0),
                   steps_per_unit: int = DEFAULT_STEPS_PER_UNIT, settle: float = 100.0,
                   initial_tilt: ArrayLike = (1e-3, 0.0), iterations: int = 6, tol: float | None = None,
                   planes: tuple[int, ...] | None = None, contact_smoothing: ArrayLike | None = None,
                   steps: int | None = None) -> PeriodicOrbit:
    """A periodic orbit of the rollout by Newton shooting (module docstring).

    **Arguments:**

    - `params`: `Params` (fixed clearances; the angle kinematics).
    - `period`: the period guess T (ℓ1 units), e.g. a rotating wave's pitch or
      2π/ω of `critical_eta_pi`.
    - `state`: the start guess (a state vector, e.g. another orbit's `state`);
      ``None``: `settled_state` after `settle` ℓ1 from a bit tilted by
      `initial_tilt` (the cycle that run is attracted to).
    - `rss`: a constant RSS force (2,).
    - `steps_per_unit`: the rollout's grid (static); `steps`: its static step count
      (default ``1.1 T/h + 4``, which the period may not outgrow).
    - `iterations`: Newton steps (static; each one Jacobian through the rollout);
      `tol`: the residual accepted as converged (rad; default 1e-10 in float64,
      1e-4 in float32).
    - `planes`: the planes in which turning every direction is a symmetry (static):
      ``(0, 1)`` without gravity, ``(1,)`` with (the default picks by `weight`).
    - `contact_smoothing`: as in `simulate` (a smooth period map where contacts
      switch on and off along the cycle).

    **Returns:** a `PeriodicOrbit`; `converged` says whether Newton met `tol`.
    """
    grid, r, planes, sm = _check(params, rss, steps_per_unit, planes, contact_smoothing)
    iterations = _check_iterations(iterations)
    pv = _values(period)
    if pv is None or not (np.ndim(pv) == 0 and np.isfinite(pv) and pv > 0):
        raise ValueError(f"period must be a concrete positive number, got {period!r}")
    dtype = params.dtype
    M = _steps(pv, grid.h) if steps is None else int(steps)
    if float(pv) / grid.h + 3 > M:
        raise ValueError(f"steps = {M} is too few for the period {float(pv)} (needs T/h + 3)")
    if state is None:
        x = settled_state(params, float(settle), rss=r, steps_per_unit=grid.steps_per_unit,
                          initial_tilt=initial_tilt, contact_smoothing=sm)
    else:
        x = jnp.asarray(state, dtype)
        if x.shape != (2 + 6 * grid.buffer_length,):
            raise ValueError(f"state must have shape ({2 + 6 * grid.buffer_length},), got {x.shape}")
    n = x.shape[0]
    z = jnp.concatenate([x, jnp.asarray([pv, 0.0], dtype)])
    pin = jnp.zeros((n + 2,), dtype).at[n + 1].set(1.0)  # the arclength row pins p
    out = _solve(_const, params, r, z, pin, sm, grid, M, planes, iterations)
    return _orbit(out, params, r, grid, M, planes, _tol(tol, dtype), sm)[0]


def orbit_trajectory(params: Params, orbit: PeriodicOrbit, length: float, *,
                     perturbation: ArrayLike | None = None,
                     contact_smoothing: ArrayLike | None = None) -> Trajectory:
    """The `Trajectory` (``simulate``'s) of the one rollout from the orbit's state
    (plus `perturbation`, a state vector) for `length` ℓ1 on the orbit's grid, with
    ξ = 0 at the orbit's phase."""
    grid, r, _, sm = _check(params, orbit.rss, orbit.steps_per_unit, orbit.planes, contact_smoothing)
    dtype = params.dtype
    x = jnp.asarray(orbit.state, dtype)
    if perturbation is not None:
        x = x + jnp.asarray(perturbation, dtype)
    N = int(round(length / grid.h))
    if N < 1:
        raise ValueError(f"length = {length!r} is shorter than one step")
    return _simulate(params, r, (jnp.zeros((), dtype), None), grid, N, dtype, None, sm, None, _ANGLES, _SAVE_ALL,
                     None, (_state(x, grid, dtype), None))


def periodic_branch(params_fn: Callable[[Any], Params], p0: float, orbit: PeriodicOrbit, *, ds: float,
                    n_points: int = 10, direction: float = 1.0, iterations: int = 4,
                    tol: float | None = None, contact_smoothing: ArrayLike | None = None) -> PeriodicBranch:
    """Pseudo-arclength continuation of a periodic orbit in a scalar parameter `p`.

    `params_fn(p)` builds the `Params` (under jit: `p` is traced; keep one function
    object across calls so its program is reused); `orbit` is a periodic orbit of
    ``params_fn(p0)`` (a `periodic_orbit`, corrected here at `p0` first); `ds` the
    arclength step in the variables ``(x, T, p)`` (the state's entries are angles,
    so mostly a step in T and p); `direction` the sign of the first step in `p`.
    Each point: a tangent predictor, `iterations` Newton steps with the arclength
    condition, and the monodromy's multipliers and amplitudes as in `PeriodicOrbit`.
    Returns the `PeriodicBranch` of the corrected start and `n_points` more.
    """
    if not callable(params_fn):
        raise ValueError("params_fn must be a function p -> Params")
    iterations = _check_iterations(iterations)
    dtype = jnp.dtype(orbit.state.dtype)
    base = params_fn(jnp.asarray(p0, dtype))
    grid, r, planes, sm = _check(base, orbit.rss, orbit.steps_per_unit, orbit.planes, contact_smoothing)
    tol = _tol(tol, dtype)
    fn, M = _Calls(params_fn), orbit.steps
    n = orbit.state.shape[0]
    z = jnp.concatenate([jnp.asarray(orbit.state, dtype), jnp.asarray([orbit.period, p0], dtype)])
    pin = jnp.zeros((n + 2,), dtype).at[n + 1].set(1.0)
    out = _solve(fn, base, r, z, pin, sm, grid, M, planes, iterations)
    o, tangent = _orbit(out, params_fn(out[0][n + 1]), r, grid, M, planes, tol, sm)
    tangent = tangent * jnp.sign(direction) * jnp.sign(tangent[n + 1])
    orbits, ps, z = [o], [float(out[0][n + 1])], out[0]
    for _ in range(int(n_points)):
        out = _solve(fn, base, r, z + ds * tangent, tangent, sm, grid, M, planes, iterations)
        o, t_new = _orbit(out, params_fn(out[0][n + 1]), r, grid, M, planes, tol, sm)
        t_new = jnp.where(t_new @ tangent < 0, -t_new, t_new)
        orbits.append(o)
        ps.append(float(out[0][n + 1]))
        z, tangent = out[0], t_new
    return PeriodicBranch(
        p=np.asarray(ps),
        period=np.asarray([float(o.period) for o in orbits]),
        direction_amplitude=np.asarray([float(o.direction_amplitude) for o in orbits]),
        tilt_amplitude=np.asarray([float(o.tilt_amplitude) for o in orbits]),
        max_multiplier=np.asarray([float(o.max_multiplier) for o in orbits]),
        stable=np.asarray([bool(o.stable) for o in orbits]),
        residual=np.asarray([float(o.residual) for o in orbits]),
        converged=np.asarray([bool(o.converged) for o in orbits]),
        orbits=orbits,
    )
