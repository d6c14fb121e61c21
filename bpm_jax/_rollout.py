"""Rollout of the stepper with `jax.lax.scan`."""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._actuation import RssSchedule, per_step_forces
from ._contact import check_smoothing
from ._params import Params, _values
from ._step import StepOutput, _as_direction, _model, _step, init_state, make_grid

__all__ = ["Trajectory", "simulate", "DEFAULT_STEPS_PER_UNIT"]

#: Default grid: 50 steps per unit length ℓ1 (h = 0.02).
DEFAULT_STEPS_PER_UNIT = 50


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Simulated hole, sampled at the ``T = N + 1`` grid points ``ξ_j = j h``.

    Angles are in radians; plane 2 is inclination, plane 3 the azimuthal arc
    (azimuth change times sin of inclination). Values at a grid point where the
    RSS force changes use the new force (right limits).

    - `xi`: ``(T,)`` scaled borehole length ξ = L/ℓ1.
    - `hole_inclination`, `hole_azimuth_arc`: ``(T,)`` hole direction at the bit Θ0.
    - `bit_inclination`, `bit_azimuth_arc`: ``(T,)`` bit axis direction θ0.
    - `bit_tilt`: ``(T, 2)`` ψ = θ0 − Θ0 (both planes).
    - `contact_force`: ``(T, n-1, 2)`` wall force on each non-ideal stabilizer.
    - `stabilizer_offset`: ``(T, n-1, 2)`` stabilizer offset δ from the hole centre.
    - `chord_inclination`: ``(T, n, 2)`` chord mean directions ⟨Θ⟩_(k).
    - `bit_force`, `bit_moment`, `ideal_force`: ``(T, 2)`` BHA statics outputs.
    - `rss_force`: ``(T, 2)`` applied RSS force.
    - `ncp_residual`: ``(T,)`` largest contact KKT residual of the step (scaled
      length for the stabilizers, radians for the bit gauge).
    - `gauge_force`: ``(T, 2)`` the part of `bit_force` carried by the bit gauge
      (nonzero only while the tilt is saturated, |ψ| = ψ*); the cutters carry
      ``bit_force − gauge_force``. Zero without a tilt limit.
    """

    xi: Any
    hole_inclination: Any
    hole_azimuth_arc: Any
    bit_inclination: Any
    bit_azimuth_arc: Any
    bit_tilt: Any
    contact_force: Any
    stabilizer_offset: Any
    chord_inclination: Any
    bit_force: Any
    bit_moment: Any
    ideal_force: Any
    rss_force: Any
    ncp_residual: Any
    gauge_force: Any = None

    @property
    def hole_direction(self):
        """``(T, 2)`` Θ0 in both planes."""
        return jnp.stack([self.hole_inclination, self.hole_azimuth_arc], axis=-1)

    @property
    def bit_direction(self):
        """``(T, 2)`` θ0 in both planes."""
        return jnp.stack([self.bit_inclination, self.bit_azimuth_arc], axis=-1)


def _n_steps(length, steps_per_unit) -> int:
    if isinstance(length, jax.core.Tracer):
        raise ValueError("length must be a static Python number (it fixes the number of steps)")
    length = float(length)
    if not (math.isfinite(length) and length > 0):
        raise ValueError(f"length must be a finite number > 0, got {length!r}")
    n = length * steps_per_unit
    N = int(round(n))
    if abs(n - N) > 1e-6 * max(1.0, n) or N < 1:
        raise ValueError(
            f"length = {length!r} is not a whole number of steps of h = 1/{steps_per_unit}"
        )
    return N


def _check_inputs(rss, initial_inclination, initial_bit_inclination, dtype):
    """Concrete-value checks of the forces and initial directions (before tracing);
    returns the ``init`` pair."""
    if not isinstance(rss, RssSchedule):
        v = _values(rss)
        if v is not None and not np.all(np.isfinite(v)):
            raise ValueError("rss forces contain a non-finite value")
    for v in (initial_inclination, initial_bit_inclination):
        if v is not None:
            _as_direction(v, dtype)  # validates concrete values (finite, scalar or (2,))
    return (initial_inclination, initial_bit_inclination)


def simulate(
    params: Params,
    rss,
    length: float,
    steps_per_unit: int = DEFAULT_STEPS_PER_UNIT,
    *,
    initial_inclination=0.0,
    initial_bit_inclination=None,
    ncp_sweeps: int = 2,
    ncp_polish: int = 10,
    checkpoint: int | bool | None = None,
    contact_smoothing=None,
    clearance_profile=None,
    kinematics: str = "angles",
    initial_azimuth=0.0,
    rss_frame: str = "transported",
) -> Trajectory:
    """Simulate the hole drilled from ξ = 0 to ξ = `length`.

    **Arguments:**

    - `params`: scaled `Params`.
    - `rss`: an `RssSchedule` (`rss_step`, `rss_piecewise`, `rss_constant`), a
      constant force ``(2,)``, or per-step forces ``(N, 2)`` with ``N = length ·
      steps_per_unit`` (force ``j`` held on ``[ξ_j, ξ_{j+1})``).
    - `length`: static scaled hole length to drill.
    - `steps_per_unit`: static grid density; every stabilizer position must be a
      whole number of steps. Default 50 (h = 0.02): stable for every ηΠ·ε ≥ 10⁻³
      (the scheme is L-stable in the stiff bit relaxation) and third-order accurate
      on smooth stretches.
    - `initial_inclination`: hole direction for ξ ≤ 0 (straight hole), radians,
      scalar (plane 2) or (plane 2, plane 3). Default: vertical.
    - `initial_bit_inclination`: bit direction at ξ = 0 (default: along the hole).
    - `ncp_sweeps`, `ncp_polish`: static contact-solver iteration counts (used for
      two or more non-ideal stabilizers; one is solved in closed form). The defaults
      reach residuals ≤ 1e-10 for usual spacings; stabilizers closer than ~0.5 ℓ1
      may need ``ncp_polish`` 12–16. Check `Trajectory.ncp_residual`.
    - `checkpoint`: static; ``None`` (default) rolls out with one `lax.scan`. An
      integer ``c`` splits the rollout into chunks of ``c`` steps (a nested scan,
      the inner chunk under `jax.checkpoint`): reverse mode then stores the state
      only at chunk boundaries and recomputes each chunk once, so its memory is
      O(N/c + c) steps instead of O(N), for about one extra forward pass; within a
      chunk each step stores only its inputs (~30 numbers) and is recomputed when
      transposed. ``1`` keeps only that per-step part (one scan, no extra forward
      pass; memory O(N) but ~6× less than plain, and usually the fastest gradient).
      ``True`` picks ``c ≈ sqrt(N)``, a divisor of N where one is near (a remainder
      chunk compiles a second copy of the step). The forward results are the same,
      bit for bit.
    - `contact_smoothing`: ``None`` (default: exact Signorini contact) or a force
      scale μ > 0 (units of F*; may be traced) of the soft wall
      ``δ_i = −R_i F_i/(|F_i| + μ)``, which makes the rollout smooth in every input
      (exact gradients are one-sided where a contact switches). It tends to the
      exact law as μ → 0; ``ncp_residual`` then measures the smoothed law.
    - `clearance_profile`: ``None`` (default: the clearances of `params`) or a
      `ClearanceProfile`: semi-axes and orientation of each non-ideal stabilizer's
      clearance as functions of borehole depth (e.g. `ClearanceProfile.washout`).
      Stabilizer ``k`` sees the profile at its own depth ``ξ − s̃_k`` (evaluated at
      every integrator stage), so a change at depth ξ_w reaches it only once the
      bit has drilled to ξ_w + s̃_k. Replaces `params.clearance`,
      `clearance_minor` and `clearance_angle`; its values may be traced (vmap,
      grad). Elliptical walls and profiles use the contact solver of
      `bpm_jax._ellipse` (no `contact_smoothing`).
    - `kinematics`: static. ``"angles"`` (default): the seed's (inclination,
      azimuthal arc) angle variables. ``"exact"``: hole tangent and bit axis as unit
      3-vectors (`bpm_jax.simulate_exact`, which documents the transported lateral
      frame the forces are given in): no singularity at vertical, no drift through
      large turns, and an `ExactTrajectory` with the exact `position`.
      `initial_azimuth` (radians from north, the frame's plane 2 at vertical) and
      `rss_frame` (``"transported"`` or ``"high_side"``) apply to it only.

    **Returns:** a `Trajectory` with ``N + 1`` samples. Works under `jax.jit`
    (mark `length`, `steps_per_unit` static) and `jax.vmap` over any `Params`
    leaf and over the forces.
    """
    if kinematics == "exact":
        from ._exact import simulate_exact

        return simulate_exact(params, rss, length, steps_per_unit, initial_inclination=initial_inclination,
                              initial_azimuth=initial_azimuth, initial_bit_inclination=initial_bit_inclination,
                              ncp_sweeps=ncp_sweeps, ncp_polish=ncp_polish, checkpoint=checkpoint,
                              contact_smoothing=contact_smoothing, rss_frame=rss_frame,
                              clearance_profile=clearance_profile)
    if kinematics != "angles":
        raise ValueError(f'kinematics must be "angles" or "exact", got {kinematics!r}')
    if not isinstance(params, Params):
        raise ValueError(f"params must be a bpm_jax.Params, got {type(params).__name__}")
    grid = make_grid(params.segments, steps_per_unit, ncp_sweeps, ncp_polish, params.has_tilt_limit)
    N = _n_steps(length, grid.steps_per_unit)
    dtype = jnp.result_type(params.eta_pi, params.rss_position, float)
    init = _check_inputs(rss, initial_inclination, initial_bit_inclination, dtype)
    chunk = _chunk_size(checkpoint, N)
    _check_walls(params, clearance_profile, contact_smoothing)
    return _simulate(params, rss, init, grid, N, dtype, chunk, check_smoothing(contact_smoothing), clearance_profile)


def _check_walls(params, profile, smoothing):
    """Clearance-profile and elliptical-wall options that cannot work together."""
    if profile is not None:
        from ._profile import ClearanceProfile

        if not isinstance(profile, ClearanceProfile):
            raise ValueError(f"clearance_profile must be a bpm_jax.ClearanceProfile, got {type(profile).__name__}")
        m = params.n_nonideal
        if m == 0:
            raise ValueError("clearance_profile given, but the BHA has no non-ideal stabilizer")
        if profile.num_columns not in (1, m):
            raise ValueError(f"clearance_profile has {profile.num_columns} stabilizer columns; "
                             f"the BHA has n - 1 = {m} non-ideal stabilizers (give 1 or {m})")
    if smoothing is not None and (profile is not None or params.has_ellipse):
        raise ValueError("contact_smoothing is available for circular clearances only "
                         "(not with clearance_minor or clearance_profile)")


def _chunk_size(checkpoint, N: int) -> int | None:
    if checkpoint is None or checkpoint is False:
        return None
    if checkpoint is True:
        # a divisor of N near sqrt(N) avoids a remainder chunk (a second copy of the body)
        r = math.sqrt(N)
        divisors = [d for d in range(max(1, int(r / 2)), int(2 * r) + 1) if N % d == 0]
        return min(divisors, key=lambda d: abs(math.log(d / r))) if divisors else max(1, int(round(r)))
    if isinstance(checkpoint, (int, np.integer)) and checkpoint >= 1:
        return int(checkpoint)
    raise ValueError(f"checkpoint must be None, True or a number of steps ≥ 1 per chunk, got {checkpoint!r}")


def _scan_steps(body, state, forces, chunk):
    """``lax.scan(body, state, forces)``, optionally as checkpointed chunks of `chunk` steps."""
    if chunk is None or chunk == 1:  # (chunk 1: the body itself is checkpointed per step)
        return jax.lax.scan(body, state, forces)
    N = forces.shape[0]
    # prevent_cse=False: the scan already keeps the recomputation from being merged away
    run = jax.checkpoint(lambda st, fs: jax.lax.scan(body, st, fs), prevent_cse=False)
    k = N // chunk
    pieces = []
    if k:
        state, outs = jax.lax.scan(run, state, forces[: k * chunk].reshape((k, chunk) + forces.shape[1:]))
        pieces.append(jax.tree_util.tree_map(lambda a: a.reshape((k * chunk,) + a.shape[2:]), outs))
    if N > k * chunk:
        state, outs = run(state, forces[k * chunk:])
        pieces.append(outs)
    if len(pieces) == 1:
        return state, pieces[0]
    return state, jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b], axis=0), *pieces)


@functools.partial(jax.jit, static_argnums=(3, 4, 5, 6))
def _simulate(params, rss, init, grid, N, dtype, chunk=None, smoothing=None, profile=None):
    remat = chunk is not None  # a checkpointed rollout stores only each step's inputs
    forces = per_step_forces(rss, N, grid.h, dtype)
    state = init_state(params, grid.steps_per_unit, init[0], init[1],
                       ncp_sweeps=grid.ncp_sweeps, ncp_polish=grid.ncp_polish, dtype=dtype, gauge=grid.gauge)
    model = _model(params, grid, dtype, smoothing, profile)

    def body(st, f):
        return _step(params, model, st, f, remat)

    final, outs = _scan_steps(body, state, forces, chunk)
    last = _step(params, model, final, forces[-1])[1]
    outs = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b[None]], axis=0), outs, last)
    f_all = jnp.concatenate([forces, forces[-1:]], axis=0)
    return _trajectory(outs, f_all, grid.h, N, dtype)


def _trajectory(outs: StepOutput, forces, h, N, dtype) -> Trajectory:
    xi = jnp.arange(N + 1, dtype=dtype) * h
    Theta = outs.hole_direction
    theta = outs.bit_direction
    return Trajectory(
        xi=xi,
        hole_inclination=Theta[:, 0],
        hole_azimuth_arc=Theta[:, 1],
        bit_inclination=theta[:, 0],
        bit_azimuth_arc=theta[:, 1],
        bit_tilt=theta - Theta,
        contact_force=outs.contact_force,
        stabilizer_offset=outs.stabilizer_offset,
        chord_inclination=outs.chords,
        bit_force=outs.bit_force,
        bit_moment=outs.bit_moment,
        ideal_force=outs.ideal_force,
        rss_force=forces,
        ncp_residual=outs.ncp_residual,
        gauge_force=outs.gauge_force,
    )
