"""Exact-direction kinematics: the hole and the bit as unit 3-vectors.

The angle formulation (`bpm_jax._step`) carries directions as (inclination,
azimuthal arc) 2-vectors. That is singular at vertical (the azimuth is undefined)
and its arc variables are only first-order accurate once the hole turns through
large angles. Here the hole is carried in 3D instead, and only the *lateral
algebra* (BHA statics, stabilizer contact, bit law) is linearised, as the beam
theory itself is.

**Kinematics.** Axes are (north, east, down), lengths in ℓ1. The ring buffer
stores partial integrals of the hole tangent ``T`` (unit 3-vectors) at the
integrator's stage fractions; the chord vectors are window means of it,

``c_k(ξ) = (1/λ_(k)) ∫_{ξ−s̃_k}^{ξ−s̃_{k−1}} T``,
``dc_k/dξ = (T(ξ − s̃_{k−1}) − T(ξ − s̃_k))/λ_(k)``,

so ``λ_(k) c_k`` is exactly the chord joining the hole centres at the ends of
segment ``k`` (not unit: ``|c_k| ≤ 1``), the bit position ``R(ξ) = ∫ T`` is the exact
well path, and nothing refers to an azimuth.

**Lateral algebra.** Each step works in the plane normal to an axis ``u``, the
first chord's direction ``ĉ1 = c_1/|c_1|`` extrapolated to mid-step (see below),
with an orthonormal basis ``(e2, e3)`` of it (the *lateral frame*). A 3-vector
``v`` near ``u`` has lateral coordinates ``P v = (v·e2, v·e3)``. The bit axis ``b``, the chords and the
buffer rows are projected, the unchanged lateral model of `bpm_jax._step` (same
`_model` matrices, same `_evaluate`, same L-stable ESDIRK3 with the stiff bit
relaxation implicit at every stage and the contact problem solved with the stage
compliance) advances the lateral state over the step, and the results are lifted
back to unit vectors: ``b = P⁻¹θ = θ2 e2 + θ3 e3 + sqrt(1 − |θ|²) u`` and
``T = P⁻¹Θ0``. The axial part of the hole increments, ``∫ sqrt(1 − |Θ0|²)``, uses the
integrator's own stage weights, so the buffer rows, chords and position are
integrals of the same stage values as the lateral part. Because the projection
is linear, the chord updates inside a step are exact in these coordinates.

Lateral angles here (bit tilt, chord-to-bit angles) are those between nearby
unit vectors, of order the BHA's curvature times its length; the lateral algebra
is linear in them, like the beam theory behind it. The sine-type coordinates
``P v`` differ from angles at third order in them, so for a planar well (where
the angle formulation's inclination is exact) the two formulations agree to that
order, at any inclination.

**Order.** The frame is frozen over a step while ``ĉ1(ξ)`` moves by ``hκ`` (κ the
curvature). Sine coordinates about two axes differ by more than a shift (by
O(hκ·rel²), rel the BHA's angles: the sphere is curved), so the axis is put at
the predicted mid-step ``ĉ1`` (`_chart_axis`), where that first-order term
cancels over the step; with the axis at the step start the position converged
only at first order (error ≈ 6·10⁻⁵·h over 12 ℓ1 in the tests' case). Measured
self-convergence of the position and tangent: third order, as for the angle
formulation.

**Gravity.** The weight acts along the downward vertical ``d``; its lateral
load is ``w̃`` times the projection of ``d`` onto the plane normal to ``ĉ1(ξ)``,
in lateral coordinates ``−w̃ s`` with the *gravity vector*
``s = −P(d − (d·ĉ1) ĉ1)`` (``|s| = sin`` of the chord's inclination; the angle
formulation's ``σ = sin⟨Θ⟩_(1)`` is ``s`` for gravity in plane 2). ``ĉ1(ξ)`` moves
within a step, so ``s`` is predicted and corrected at each stage as in `_step`.
The lateral algebra is isotropic (it commutes with the 90° rotation ``J`` of
every lateral 2-vector; only gravity's direction breaks that), so the response
to ``s`` is ``s2 ρ + s3 Jρ`` with ``ρ`` the angle model's σ-response.

**Lateral frame and the RSS force.** Any global lateral frame is singular
somewhere (hairy ball), so the frame is carried along the hole: each step it is
moved by the minimal rotation that takes the previous step's axis to the new one
(parallel transport along the chord direction; it does not spin about the hole).
It starts as the frame at vertical (plane 2 horizontal toward azimuth φ0,
plane 3 toward φ0 + 90°) transported down the vertical plane to the initial
direction: for a vertical start plane 2 = azimuth φ0 (north for φ0 = 0) and plane
3 = φ0 + 90° (east); for a start inclined toward φ0 plane 2 = high side and
plane 3 = right side, as in the angle formulation. **The RSS force (2,) and all
lateral outputs (forces, moments, offsets, bit tilt) are components in this
frame.** In a planar well (in the vertical plane of φ0) it stays the high-side
frame; otherwise it rotates relative to the high side, and the trajectory
reports the high-side toolface ``τ`` of plane 2 (``e2 = cos τ·high + sin τ·right``),
so high-side/right-side components are ``rotate(v, τ)``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _integrator as rk
from ._bit import rotate
from ._delay import constant_history, read_rows, write_row
from ._options import _check_inputs
from ._params import Params, _values
from ._step import Grid, _as_direction, _kahan_add, _lateral_stages, _Model, _model, make_grid
from ._survey import WellPath, direction_to_tangent, tangent_to_angles, tangent_to_direction
from ._trajectory import TrajectoryBase, shared_outputs
from .contact import CONTACT_NAME, check_smoothing

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._typing import ArrayLike, DTypeLike, RssFrame


__all__ = [
    "ExactState",
    "ExactStepOutput",
    "ExactTrajectory",
    "init_exact_state",
    "exact_step",
    "initial_frame",
    "high_side_toolface",
]

#: Downward vertical in (north, east, down).
_DOWN = (0.0, 0.0, 1.0)


# -- small vector helpers (all safe at zero) ------------------------------------------------
def _safe_sqrt(x):
    """sqrt of max(x, 0) with a finite gradient everywhere (double where)."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def _norm(v):
    return _safe_sqrt(jnp.sum(v * v, axis=-1))


def _unit(v):
    """``v/|v|`` (zero for ``v = 0``, with finite gradients)."""
    n = _norm(v)
    return v / jnp.where(n > 0, n, 1.0)[..., None]


def _lateral(frame, v):
    """Lateral coordinates ``(v·e2, v·e3)`` of 3-vectors ``v[..., 3]``."""
    return jnp.einsum("...i,ai->...a", v, frame[1:])


def _lift(frame, lat):
    """Unit vector with lateral coordinates ``lat`` (|lat| < 1) on the axis' side."""
    axial = _safe_sqrt(1.0 - jnp.sum(lat * lat, axis=-1))
    v = jnp.einsum("...a,ai->...i", lat, frame[1:]) + axial[..., None] * frame[0]
    return _unit(v)


def _transport(frame, axis):
    """Frame moved by the minimal rotation taking ``frame[0]`` to the unit `axis`.

    Rows of a frame: (axis, e2, e3), right-handed with ``e3 = axis × e2``. For
    unit ``a → u`` the rotation maps a vector ``v ⟂ a`` to
    ``v − (u·v)/(1 + a·u) (a + u)``; ``a·u`` is close to 1 between steps. The
    result is re-orthonormalised so rounding does not accumulate.
    """
    a, e2 = frame[0], frame[1]
    e2 = e2 - (jnp.dot(axis, e2) / (1.0 + jnp.dot(a, axis))) * (a + axis)
    e2 = _unit(e2 - jnp.dot(e2, axis) * axis)
    return jnp.stack([axis, e2, jnp.cross(axis, e2)])


def initial_frame(tangent: ArrayLike, azimuth0: ArrayLike) -> jax.Array:
    """Lateral frame (axis, e2, e3) at the unit `tangent`, from the vertical frame.

    At vertical plane 2 points to azimuth `azimuth0` (radians, clockwise from
    north) and plane 3 to `azimuth0` + 90°; the frame is carried to `tangent` by
    the minimal rotation from the vertical (undefined only for a hole pointing
    straight up). For a tangent inclined toward `azimuth0` this is the high-side /
    right-side frame. Returns ``(3, 3)``.
    """
    t = jnp.asarray(tangent)
    down = jnp.asarray(_DOWN, dtype=t.dtype)
    vert = jnp.stack([down, jnp.stack([jnp.cos(azimuth0), jnp.sin(azimuth0), jnp.zeros_like(azimuth0)]),
                      jnp.stack([-jnp.sin(azimuth0), jnp.cos(azimuth0), jnp.zeros_like(azimuth0)])])
    return _transport(vert.astype(t.dtype), t)


def high_side_toolface(frame: ArrayLike) -> jax.Array:
    """High-side toolface ``τ`` (radians) of a frame's plane-2 axis.

    ``e2 = cos τ · high side + sin τ · right side`` of the frame's axis, so a lateral
    vector ``v`` in the frame has (high side, right side) components
    ``rotate(v, τ)``. With ``s`` the lateral coordinates of the downward vertical,
    ``τ = atan2(s3, −s2)``. Undefined at exact vertical (there 0 is returned, with
    zero gradient). Works on ``(..., 3, 3)``.
    """
    down = jnp.asarray(_DOWN, dtype=frame.dtype)
    d = jnp.einsum("...ai,i->...a", frame[..., 1:, :], down)
    y, x = d[..., 1], -d[..., 0]
    pos = x * x + y * y > 0
    return jnp.where(pos, jnp.arctan2(jnp.where(pos, y, 0.0), jnp.where(pos, x, 1.0)), 0.0)


# -- state ------------------------------------------------------------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ExactState:
    """State of the exact-direction stepper at grid point ``ξ = index · h``.

    - `index`: step counter (int32 scalar; keep it unbatched under ``vmap``).
    - `bit_axis`: ``(3,)`` unit bit axis ``b`` (north, east, down).
    - `chords`: ``(n, 3)`` chord vectors ``c_k`` (window means of the tangent).
    - `history`: ring buffer ``(N, 3, 3)`` of partial integrals of the tangent
      (rows at the stage fractions c2, c3, 1), see `bpm_jax._delay`.
    - `frame`: ``(3, 3)`` lateral frame, rows (axis, e2, e3), of the previous step
      (each step transports it to its own axis, see `_chart_axis`).
    - `chord_axis`: ``(3,)`` ``ĉ1`` at the previous grid point.
    - `position`: ``(3,)`` bit (hole) position ``R``, ℓ1 units.
    - `contact_force`: ``(n-1, 2)`` last contact forces (warm start).
    - `compensation`: ``(n + 1, 3)`` Kahan compensation of the chords and position.
    - `grid`: static `Grid`.
    """

    index: Any
    bit_axis: Any
    chords: Any
    history: Any
    frame: Any
    chord_axis: Any
    position: Any
    contact_force: Any
    compensation: Any
    grid: Grid = dataclasses.field(metadata=dict(static=True))


class ExactStepOutput(NamedTuple):
    """Quantities at the grid point where a step starts (force of that step).

    3-vectors are in (north, east, down); lateral 2-vectors in the step's frame.
    """

    hole_tangent: jax.Array  # (3,) T
    bit_axis: jax.Array  # (3,) b
    chords: jax.Array  # (n, 3)
    position: jax.Array  # (3,)
    frame: jax.Array  # (3, 3) rows (u, e2, e3), u ≈ ĉ1 at mid-step
    rss_force: jax.Array  # (2,) the step's RSS force in the frame
    bit_tilt: jax.Array  # (2,) P b − P T
    contact_force: jax.Array  # (n-1, 2)
    stabilizer_offset: jax.Array  # (n-1, 2)
    bit_force: jax.Array  # (2,)
    bit_moment: jax.Array  # (2,)
    ideal_force: jax.Array  # (2,)
    ncp_residual: jax.Array  # ()
    gauge_force: jax.Array  # (2,) part of the bit force carried by the gauge (0 without one)


def _initial_tangent(direction, azimuth0):
    """Unit tangent of a `simulate`-style direction: a scalar inclination toward
    `azimuth0`, or a (plane 2, plane 3) pair read as in `direction_to_tangent`."""
    return direction_to_tangent(direction, azimuth0)


def _make_grid(params: Params, steps_per_unit, ncp_sweeps, ncp_polish) -> Grid:
    """The angle formulation's `Grid` (with the bit-gauge row when `params` has a tilt limit)."""
    return make_grid(params.segments, steps_per_unit, ncp_sweeps, ncp_polish, params.has_tilt_limit)


def init_exact_state(params: Params, steps_per_unit: int, initial_inclination: ArrayLike = 0.0, initial_azimuth: ArrayLike = 0.0,
                     initial_bit_inclination: ArrayLike | None = None, *, ncp_sweeps: int = 2, ncp_polish: int = 10,
                     dtype: DTypeLike | None = None) -> ExactState:
    """State of a straight hole drilled up to ``ξ = 0`` (position 0 there).

    `initial_inclination`: scalar inclination (radians) toward `initial_azimuth`
    (radians, clockwise from north), or a (plane 2, plane 3) pair as in `simulate`
    (read with `direction_to_tangent` and reference azimuth `initial_azimuth`).
    `initial_bit_inclination` (same form; default: along the hole) gives the bit
    axis. The frame starts as `initial_frame` of the hole tangent.
    """
    grid = _make_grid(params, steps_per_unit, ncp_sweeps, ncp_polish)
    dtype = dtype or params.dtype
    az = jnp.asarray(initial_azimuth, dtype=dtype)
    hole = _initial_tangent(_as_direction(initial_inclination, dtype), az)
    bit = hole if initial_bit_inclination is None else _initial_tangent(
        _as_direction(initial_bit_inclination, dtype), az)
    n = params.n_stabilizers
    return ExactState(
        index=jnp.zeros((), dtype=jnp.int32),
        bit_axis=bit,
        chords=jnp.broadcast_to(hole, (n, 3)),
        history=constant_history(grid.buffer_length, rk.C[1:], grid.h, hole),
        frame=initial_frame(hole, az),
        chord_axis=hole,
        position=jnp.zeros((3,), dtype),
        contact_force=jnp.zeros((getattr(grid, "n_contacts", n - 1), 2), dtype=dtype),
        compensation=jnp.zeros((n + 1, 3), dtype=dtype),
        grid=grid,
    )


# -- one step ---------------------------------------------------------------------------------
def _gravity_vector(frame, chord1_lateral, chord1_length):
    """Gravity vector ``s = −P(d − (d·ĉ1) ĉ1)`` for the first chord at lateral
    coordinates `chord1_lateral` (of ``c_1``, length `chord1_length`) in `frame`."""
    down = jnp.asarray(_DOWN, dtype=frame.dtype)
    d_lat = frame[1:] @ down
    d_ax = frame[0] @ down
    u = chord1_lateral / chord1_length
    u_ax = _safe_sqrt(1.0 - jnp.sum(u * u))
    return -(d_lat - (d_ax * u_ax + jnp.dot(d_lat, u)) * u)


def _exact_step(params: Params, model: _Model, state: ExactState, rss, remat: bool = False,
                high_side: bool = False):
    """One step (see the module docstring). With `remat`, reverse mode keeps only the
    step's inputs and the contact solutions, and recomputes the rest. With
    `high_side`, `rss` is (high side, right side) and is turned into the frame."""
    rows = read_rows(state.history, state.index, state.grid.delays)  # (n, 3, 3)
    core = _exact_step_core
    if remat:
        policy = jax.checkpoint_policies.save_only_these_names(CONTACT_NAME)
        core = jax.checkpoint(_exact_step_core, prevent_cse=False, static_argnums=(0, 1), policy=policy)
    xi0 = state.index.astype(state.bit_axis.dtype) * state.grid.h
    bit, chords, frame, axis, pos, F, comp, partial, out = core(
        state.grid, high_side, params, model, state.bit_axis, state.chords, state.frame, state.chord_axis,
        state.position, state.contact_force, state.compensation, rows, rss, xi0)
    new = dataclasses.replace(
        state,
        index=state.index + 1,
        bit_axis=bit,
        chords=chords,
        history=write_row(state.history, state.index, partial),
        frame=frame,
        chord_axis=axis,
        position=pos,
        contact_force=F,
        compensation=comp,
    )
    return new, out


def _chart_axis(axis, previous_axis):
    """Axis of a step's lateral frame: ``ĉ1`` extrapolated to mid-step,
    ``ĉ1(ξ_n + h/2) + O(h²)`` from its values at ``ξ_n`` and ``ξ_{n−1}``.

    A frame frozen over a step sees the moving ``ĉ1(ξ)`` off its axis by
    ``δ(ξ)``. Sine coordinates about different axes differ by more than a shift
    (by O(|δ|·rel²), rel the BHA's angles: the sphere is curved), so a frame
    centred at the step start (δ from 0 to hκ) makes an O(hκ·rel²) consistency
    error, a first-order term in the position. Centred at mid-step (δ from −hκ/2
    to hκ/2) the first-order part cancels over the step.
    """
    return _unit(1.5 * axis - 0.5 * previous_axis)


def _exact_step_core(grid: Grid, high_side: bool, params: Params, model: _Model, bit_axis, chords, frame,
                     previous_axis, position, contact_force, compensation, rows, rss, xi0):
    dtype = bit_axis.dtype
    rss = jnp.asarray(rss, dtype=dtype)
    c1_len = _norm(chords[0])
    axis = _unit(chords[0])
    frame = _transport(frame, _chart_axis(axis, previous_axis))
    if high_side:
        rss = rotate(rss, -high_side_toolface(frame))
    theta = _lateral(frame, bit_axis)
    chords_lat = _lateral(frame, chords)
    rows_lat = _lateral(frame, rows)  # (n, 3, 2)

    def gravity(chord1_lat):
        return _gravity_vector(frame, chord1_lat, c1_len)

    ds, ks, F, res, o = _lateral_stages(grid, params, model, theta, chords_lat, contact_force, rows_lat, rss,
                                        xi0, gravity)
    d_end = ds[-1]

    # -- lift the step back to 3D --------------------------------------------------------
    h = grid.h
    axial_rates = [_safe_sqrt(1.0 - jnp.sum(k[2:] ** 2)) for k in ks]  # T·u at the stages
    stage_partials = []
    for i in (1, 2, 3):
        axial = h * sum(float(rk.A[i, j]) * axial_rates[j] for j in range(i + 1))
        stage_partials.append(ds[i][2:] @ frame[1:] + axial * frame[0])
    partial = jnp.stack(stage_partials)  # (3, 3) at c = c2, c3, 1
    step_integral = partial[-1]
    seg = np.asarray(params.segments)
    whole = rows[:, 2, :]
    lead = jnp.concatenate([step_integral[None, :], whole[:-1]], axis=0)
    increments = jnp.concatenate([(lead - whole) / jnp.asarray(seg[:, None], whole.dtype), step_integral[None, :]],
                                 axis=0)
    sums, comp = _kahan_add(jnp.concatenate([chords, position[None, :]], axis=0), compensation, increments)
    bit_new = _lift(frame, theta + d_end[:2])

    hole_t = _lift(frame, o.hole_direction)
    step_out = ExactStepOutput(hole_t, bit_axis, chords, position, frame, rss, theta - o.hole_direction,
                               o.contact_force, o.stabilizer_offset, o.bit_force, o.bit_moment, o.ideal_force,
                               res, o.gauge_force)
    return bit_new, sums[:-1], frame, axis, sums[-1], F, comp, partial, step_out


def exact_step(state: ExactState, rss_force: ArrayLike, params: Params, *, contact_smoothing: ArrayLike | None = None,
               rss_frame: RssFrame = "transported") -> tuple[ExactState, ExactStepOutput]:
    """Advance one grid step with the RSS force `rss_force` (2,) held over it.

    `rss_force` is in the lateral frame of the step (`rss_frame` ``"transported"``)
    or in (high side, right side) components (``"high_side"``), see
    `simulate_exact`. Pure and jittable; returns ``(new_state, ExactStepOutput)``
    for the grid point the step started from.
    """
    model = _model(params, state.grid, state.bit_axis.dtype, check_smoothing(contact_smoothing))
    return _exact_step(params, model, state, rss_force, high_side=_check_rss_frame(rss_frame))


def _check_rss_frame(rss_frame) -> bool:
    if rss_frame not in ("transported", "high_side"):
        raise ValueError(f"rss_frame must be 'transported' or 'high_side', got {rss_frame!r}")
    return rss_frame == "high_side"


# -- rollout ----------------------------------------------------------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ExactTrajectory(TrajectoryBase):
    """Hole simulated with exact directions, at the ``T = N + 1`` grid points.

    3-vectors are in (north, east, down); angles in radians; lateral 2-vectors are
    components in the transported lateral frame (see `frame`, `toolface`). Values
    at a grid point where the RSS force changes use the new force (right limits).

    - `xi`: ``(T,)`` scaled borehole length (measured depth / ℓ1).
    - `position`: ``(T, 3)`` hole centre at the bit, ℓ1 units, from ``(0, 0, 0)``.
    - `hole_tangent`: ``(T, 3)`` unit hole tangent at the bit ``T``.
    - `bit_axis`: ``(T, 3)`` unit bit axis ``b``.
    - `hole_inclination`, `hole_azimuth`, `bit_inclination`, `bit_azimuth`: ``(T,)``
      angles of those (azimuth in [0, 2π), clockwise from north; the reference
      azimuth where exactly vertical).
    - `bit_tilt`: ``(T, 2)`` lateral ``P b − P T`` (≈ the tilt angle vector).
    - `chords`: ``(T, n, 3)`` chord vectors (window means of the tangent).
    - `contact_force`, `stabilizer_offset`: ``(T, n-1, 2)``.
    - `bit_force`, `bit_moment`, `ideal_force`: ``(T, 2)``.
    - `rss_force`: ``(T, 2)`` the applied RSS force, in the frame (also with
      ``rss_frame="high_side"``; `to_high_side` gives the command back).
    - `frame`: ``(T, 3, 3)`` rows (u, e2, e3): the lateral frame of the step
      starting there (u is ``ĉ1`` extrapolated to mid-step, within ``hκ/2`` of it).
    - `toolface`: ``(T,)`` high-side toolface τ of plane 2 (``e2 = cos τ·high +
      sin τ·right``); 0 where the chord is exactly vertical.
    - `ncp_residual`: ``(T,)`` largest contact KKT residual of the step.
    - `gauge_force`: ``(T, 2)`` part of the bit force carried by the bit gauge
      (zero unless `Params.tilt_limit` is set and saturates).
    - `hole_direction`, `bit_direction`: ``(T, 2)`` the angle formulation's variables
      (Θ2, Θ3) of `hole_tangent` and `bit_axis` (`bpm_jax.tangent_to_direction` with
      the reference azimuth `initial_azimuth`): inclination in the vertical plane of
      φ0 and azimuthal arc, as `Trajectory.hole_direction`; regular at vertical.
      These are the fields every trajectory shares (`bpm_jax._trajectory`), e.g.
      what `sweep`'s metrics reduce.
    """

    xi: Any
    position: Any
    hole_tangent: Any
    bit_axis: Any
    hole_inclination: Any
    hole_azimuth: Any
    bit_inclination: Any
    bit_azimuth: Any
    bit_tilt: Any
    chords: Any
    contact_force: Any
    stabilizer_offset: Any
    bit_force: Any
    bit_moment: Any
    ideal_force: Any
    rss_force: Any
    frame: Any
    toolface: Any
    ncp_residual: Any
    gauge_force: Any
    hole_direction: Any = None
    bit_direction: Any = None

    @property
    def north(self):
        return self.position[..., 0]

    @property
    def east(self):
        return self.position[..., 1]

    @property
    def tvd(self):
        """True vertical depth (down), ℓ1 units."""
        return self.position[..., 2]

    def to_high_side(self, lateral):
        """(high side, right side) components of frame components `lateral` (T, ..., 2)."""
        tau = self.toolface.reshape(self.toolface.shape + (1,) * (jnp.ndim(lateral) - jnp.ndim(self.toolface) - 1))
        return rotate(lateral, tau)

    def well_path(self, unit=1.0) -> WellPath:
        """The path as a `bpm_jax.WellPath` (md, north, east, tvd, tangent), lengths × `unit`."""
        return WellPath(self.xi * unit, self.north * unit, self.east * unit, self.tvd * unit, self.hole_tangent)

    def _check_azimuth0(self, azimuth0_deg):
        az = _values(azimuth0_deg)
        if az is not None and float(az) != 0.0:
            raise ValueError("an exact-kinematics trajectory has true azimuths: set initial_azimuth when "
                             "simulating instead of azimuth0_deg here")

    def _centreline(self, unit, azimuth0_deg, start) -> WellPath:
        # the exact integrated position; its azimuths are true ones already
        self._check_azimuth0(azimuth0_deg)
        wp = ExactTrajectory.well_path(self, unit)
        return wp._replace(north=wp.north + start[0], east=wp.east + start[1], tvd=wp.tvd + start[2])

    def _bit_tangent(self, azimuth0):
        return self.bit_axis

    def _plane2_direction(self, azimuth0_deg):
        # the true azimuths: the angle variables of the tangent about north
        self._check_azimuth0(azimuth0_deg)
        return tangent_to_direction(self.hole_tangent, 0.0), 0.0


def _check_exact_inputs(rss, initial_inclination, initial_bit_inclination, initial_azimuth, dtype):
    """Concrete-value checks (Python side; traced values pass)."""
    init = _check_inputs(rss, initial_inclination, initial_bit_inclination, dtype)
    az = _values(initial_azimuth)
    if az is not None and (az.ndim != 0 or not np.isfinite(az)):
        raise ValueError(f"initial_azimuth must be a finite scalar (radians), got {az.tolist()!r}")
    vals = [_values(v) for v in (initial_inclination, initial_bit_inclination, initial_azimuth)]
    if vals[0] is not None and az is not None:
        with jax.ensure_compile_time_eval():
            t = np.asarray(_initial_tangent(_as_direction(initial_inclination, dtype), float(az)))
        if t[2] < -1.0 + 1e-9:
            raise ValueError(
                "the initial hole points straight up (inclination π): the lateral frame, carried "
                "from the vertical, is undefined there; start just off it")
        if initial_bit_inclination is not None and vals[1] is not None:
            with jax.ensure_compile_time_eval():
                b = np.asarray(_initial_tangent(_as_direction(initial_bit_inclination, dtype), float(az)))
            tilt = math.atan2(float(np.linalg.norm(np.cross(t, b))), float(np.dot(t, b)))
            if tilt >= math.pi / 4:
                raise ValueError(
                    f"the initial bit axis is {tilt:.3g} rad off the hole; the lateral model is "
                    "linear in the bit tilt and needs it small (well below π/4)")
    return init


def assemble_exact(outs: ExactStepOutput, grid: Grid, N: int, dtype, azimuth0) -> ExactTrajectory:
    """The `ExactTrajectory` of the ``N + 1`` step outputs of a rollout."""
    hole_inc, hole_az = tangent_to_angles(outs.hole_tangent, azimuth0)
    bit_inc, bit_az = tangent_to_angles(outs.bit_axis, azimuth0)
    return ExactTrajectory(
        xi=jnp.arange(N + 1, dtype=dtype) * grid.h,
        position=outs.position,
        hole_tangent=outs.hole_tangent,
        bit_axis=outs.bit_axis,
        hole_inclination=hole_inc,
        hole_azimuth=hole_az,
        bit_inclination=bit_inc,
        bit_azimuth=bit_az,
        bit_tilt=outs.bit_tilt,
        chords=outs.chords,
        rss_force=outs.rss_force,
        frame=outs.frame,
        toolface=high_side_toolface(outs.frame),
        hole_direction=tangent_to_direction(outs.hole_tangent, azimuth0),
        bit_direction=tangent_to_direction(outs.bit_axis, azimuth0),
        **shared_outputs(outs),
    )
