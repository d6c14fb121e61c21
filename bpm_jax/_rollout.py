"""Rollout of the stepper with `jax.lax.scan`."""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any, Literal

import jax
import jax.numpy as jnp

from ._actuation import per_step_forces
from ._compile import jit
from ._control import Controller, check_controller, loop_force, loop_init, loop_record
from ._exact import ExactTrajectory
from ._observers import Context, Observer, SaveAll, StabilityMetrics
from ._options import DEFAULT_STEPS_PER_UNIT, _check_walls, _chunk_size, _n_steps
from ._params import Params
from ._step import _as_direction, _model, make_grid
from ._trajectory import Trajectory
from .contact import check_smoothing
from .kinematics import Angles, Exact, Kinematics, as_kinematics

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._profile import ClearanceProfile
    from ._typing import ArrayLike, RssFrame, RssLike


__all__ = ["Trajectory", "simulate", "simulate_exact", "DEFAULT_STEPS_PER_UNIT"]



def simulate(
    params: Params,
    rss: RssLike,
    length: float,
    steps_per_unit: int = DEFAULT_STEPS_PER_UNIT,
    *,
    initial_inclination: ArrayLike = 0.0,
    initial_bit_inclination: ArrayLike | None = None,
    ncp_sweeps: int = 2,
    ncp_polish: int = 10,
    checkpoint: int | bool | None = None,
    contact_smoothing: ArrayLike | None = None,
    clearance_profile: ClearanceProfile | None = None,
    kinematics: Literal["angles", "exact"] | Kinematics = "angles",
    initial_azimuth: ArrayLike = 0.0,
    rss_frame: Literal["transported", "high_side"] = "transported",
    observer: Observer | None = None,
    controller: Controller | None = None,
) -> Any:  # Trajectory, or ExactTrajectory for kinematics="exact"; what `observer` returns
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
      grad). Its ellipses are `bpm_jax.contact.Ellipse` walls of the one contact
      solver, and combine with `contact_smoothing`.
    - `kinematics`: static. ``"angles"`` (default): the seed's (inclination,
      azimuthal arc) angle variables. ``"exact"``: hole tangent and bit axis as unit
      3-vectors (`bpm_jax.simulate_exact`, which documents the transported lateral
      frame the forces are given in): no singularity at vertical, no drift through
      large turns, and an `ExactTrajectory` with the exact `position`.
      `initial_azimuth` (radians from north, the frame's plane 2 at vertical) and
      `rss_frame` (``"transported"`` or ``"high_side"``) apply to it only. The strings
      are aliases of the strategy objects `bpm_jax.kinematics.Angles()` and
      `bpm_jax.kinematics.Exact(rss_frame)`, which may be passed instead; every
      kinematics runs through the same rollout (`bpm_jax.internal.rollout`).
    - `observer`: static; what the rollout records. ``None`` (default) or
      `bpm_jax.SaveAll()`: the trajectory. `bpm_jax.FinalState()`: only the last sample
      of the trajectory, at ξ = `length` (the same type, fields without the sample
      axis; memory O(1) in the length, e.g. for gradients of an end state).
      `bpm_jax.StabilityMetrics(window, blowup)`: `sweep`'s metrics of this one run
      (`bpm_jax._observers` documents the interface for your own).
    - `controller`: ``None`` (default: open loop, the forces of `rss`) or a
      controller (`bpm_jax.PIDHold`) that closes the loop: at each survey station
      it reads the hole direction at its sensor offset behind the bit (a whole
      number of steps, from a ring buffer of the drilled hole's directions, noisy
      with a PRNG key) and commands a force, added to `rss` (then a feed-forward)
      and limited by its `Actuator`; `bpm_jax._control` documents the loop. Its
      gains are leaves (vmap, grad); the trajectory's ``rss_force`` is the applied
      force. Works with both kinematics and every wall (with ``"exact"`` the force
      is in that kinematics' `rss_frame`, so use ``"high_side"`` away from vertical).

    **Returns:** a `Trajectory` (an `ExactTrajectory` for the exact kinematics) with
    ``N + 1`` samples, or what `observer` returns. Works under `jax.jit`
    (mark `length`, `steps_per_unit` static) and `jax.vmap` over any `Params`
    leaf and over the forces.
    """
    kin = as_kinematics(kinematics, rss_frame)
    if not isinstance(params, Params):
        raise ValueError(f"params must be a bpm_jax.Params, got {type(params).__name__}")
    grid = make_grid(params.segments, steps_per_unit, ncp_sweeps, ncp_polish, params.has_tilt_limit)
    N = _n_steps(length, grid.steps_per_unit)
    dtype = params.dtype
    start = kin.prepare(rss, initial_inclination, initial_bit_inclination, initial_azimuth, dtype)
    chunk = _chunk_size(checkpoint, N)
    _check_walls(params, clearance_profile, contact_smoothing)
    obs = _check_observer(observer, N)
    if controller is not None:
        check_controller(controller, grid.steps_per_unit)
        return _simulate(params, rss, start, grid, N, dtype, chunk, check_smoothing(contact_smoothing),
                         clearance_profile, kin, obs, controller)
    return _simulate(params, rss, start, grid, N, dtype, chunk, check_smoothing(contact_smoothing), clearance_profile,
                     kin, obs)


def _check_observer(observer, N: int) -> Observer:
    if observer is None:
        return _SAVE_ALL
    if not isinstance(observer, Observer):
        raise ValueError(f"observer must be None or a bpm_jax observer (SaveAll, FinalState, StabilityMetrics), "
                         f"got {observer!r}")
    if isinstance(observer, StabilityMetrics) and not (isinstance(observer.window, int) and 2 <= observer.window
                                                       and 2 * observer.window <= N):
        raise ValueError(f"StabilityMetrics window = {observer.window!r} steps must be an integer from 2 to half "
                         f"the run ({N} steps)")
    return observer


def simulate_exact(
    params: Params,
    rss: RssLike,
    length: float,
    steps_per_unit: int = DEFAULT_STEPS_PER_UNIT,
    *,
    initial_inclination: ArrayLike = 0.0,
    initial_azimuth: ArrayLike = 0.0,
    initial_bit_inclination: ArrayLike | None = None,
    ncp_sweeps: int = 2,
    ncp_polish: int = 10,
    checkpoint: int | bool | None = None,
    contact_smoothing: ArrayLike | None = None,
    rss_frame: RssFrame = "transported",
    clearance_profile: ClearanceProfile | None = None,
) -> ExactTrajectory:
    """Simulate the hole from ξ = 0 to `length` with exact (3-vector) directions.

    Same model and arguments as `simulate` (see it for `rss`, `length`,
    `steps_per_unit`, `ncp_sweeps`, `ncp_polish`, `checkpoint`,
    `contact_smoothing`, `clearance_profile`), with the kinematics of this module: no azimuth, no
    singularity at vertical, and the well path integrated exactly.

    **Arguments** (differences from `simulate`):

    - `rss`: forces as in `simulate`; each ``(2,)`` force is in the **transported
      lateral frame** (module docstring): for a vertical start plane 2 points to
      `initial_azimuth` and plane 3 90° clockwise from it; for an inclined start
      they are high side and right side. Use `ExactTrajectory.toolface` to convert.
    - `rss_frame`: static. ``"transported"`` (default): as just said; smooth
      everywhere, vertical included. ``"high_side"``: each force is (high side,
      right side) of the current chord direction, i.e. a gravity-toolface command
      (``(f, 0)`` builds, ``(0, f)`` turns right at any azimuth). The high side is
      undefined at vertical (the frame's plane 2 is used there) and turns quickly
      near it, so use it for holes inclined by more than a few degrees.
      `ExactTrajectory.rss_force` is always the applied force in the frame.
    - `initial_inclination`: hole direction for ξ ≤ 0, a scalar inclination
      (radians) toward `initial_azimuth`, or a (plane 2, plane 3) pair as in
      `simulate` (mapped with `direction_to_tangent`). Default: vertical.
    - `initial_azimuth`: reference azimuth φ0 (radians, clockwise from north) of
      plane 2. May be traced (e.g. vmapped).
    - `initial_bit_inclination`: bit axis at ξ = 0, same form (default: along the
      hole); must be within π/4 of the hole.

    **Returns:** an `ExactTrajectory` with ``N + 1`` samples, including the
    position. Works under `jax.jit` (mark `length`, `steps_per_unit` static),
    `jax.vmap` over `Params` leaves, forces and the initial angles, and `jax.grad`.
    """
    return simulate(params, rss, length, steps_per_unit, initial_inclination=initial_inclination,
                    initial_bit_inclination=initial_bit_inclination, ncp_sweeps=ncp_sweeps, ncp_polish=ncp_polish,
                    checkpoint=checkpoint, contact_smoothing=contact_smoothing, clearance_profile=clearance_profile,
                    kinematics=Exact(rss_frame), initial_azimuth=initial_azimuth)


def _depend_on(carry, inputs):
    """`carry`, unchanged in value, with each floating leaf made to depend on every
    floating leaf of `inputs` through a select that always picks the carry.

    A scan's JVP (and its batching rule) repeats the body until the carries' pattern
    of nonzero tangents (batched axes) is fixed: an initial state that does not depend
    on the differentiated (vmapped) inputs starts with zero tangents (unbatched), gets
    them after one step, and costs a second linearization of the whole step, nested
    loops included. With the dependence in place the first pattern is the fixed one.
    The select's other branch has a zero tangent and cotangent, and XLA folds it away.
    """
    leaves = [x for x in jax.tree_util.tree_leaves(inputs) if jnp.issubdtype(jnp.result_type(x), jnp.floating)]
    if not leaves:
        return carry
    keep = jnp.ones((), bool)
    anchors = {}

    def anchor(dtype):  # computed in the carry's own dtype: no float64 value in a float32 rollout
        if dtype not in anchors:
            anchors[dtype] = sum(jnp.sum(jnp.asarray(x).astype(dtype)) for x in leaves)
        return anchors[dtype]

    def tie(x):
        dt = jnp.result_type(x)
        if not jnp.issubdtype(dt, jnp.floating):
            return x  # the step index stays an unbatched integer
        return jnp.where(keep, x, anchor(dt))

    return jax.tree_util.tree_map(tie, carry)


def _scan_steps(body, state, xs, chunk):
    """``lax.scan(body, state, xs)``, optionally as checkpointed chunks of `chunk` steps
    (`xs` a pytree of per-step inputs with a leading step axis)."""
    if chunk is None or chunk == 1:  # (chunk 1: the body itself is checkpointed per step)
        return jax.lax.scan(body, state, xs)
    tree = jax.tree_util.tree_map
    N = jax.tree_util.tree_leaves(xs)[0].shape[0]
    # prevent_cse=False: the scan already keeps the recomputation from being merged away
    run = jax.checkpoint(lambda st, fs: jax.lax.scan(body, st, fs), prevent_cse=False)
    k = N // chunk
    pieces = []
    if k:
        state, outs = jax.lax.scan(run, state, tree(lambda a: a[: k * chunk].reshape((k, chunk) + a.shape[1:]), xs))
        pieces.append(tree(lambda a: a.reshape((k * chunk,) + a.shape[2:]), outs))
    if N > k * chunk:
        state, outs = run(state, tree(lambda a: a[k * chunk:], xs))
        pieces.append(outs)
    if len(pieces) == 1:
        return state, pieces[0]
    return state, tree(lambda a, b: jnp.concatenate([a, b], axis=0), *pieces)


_ANGLES = Angles()


_SAVE_ALL = SaveAll()


@functools.partial(jit, static_argnums=(3, 4, 5, 6, 9, 10))
def _simulate(params, rss, start, grid, N, dtype, chunk=None, smoothing=None, profile=None, kin: Kinematics = _ANGLES,
              observer: Observer = _SAVE_ALL, controller: Controller | None = None, initial=None):
    """The one rollout: `kin`'s state and step scanned over the per-step forces, the
    walls and contact solve of `_model` inside every step, and `observer` recording
    (the trajectory by default, `bpm_jax._observers`). A `controller` (a traced
    pytree; ``None`` is open loop) sets each step's force from the delayed hole
    directions (`bpm_jax._control`). `initial` (traced, open loop only): ``None``
    (the straight hole of `start`) or ``(state, observer_carry)``, a kinematics state
    to start from and the observer's accumulator to start with (``None``: its
    `init`), e.g. the shooting of `bpm_jax._periodic`."""
    remat = chunk is not None  # a checkpointed rollout stores only each step's inputs
    forces = per_step_forces(rss, N, grid.h, dtype)
    ctx = Context(grid, N, dtype, kin, start)
    model = _model(params, grid, dtype, smoothing, profile)
    closed = controller is not None
    # the loop's carry (`bpm_jax._control`): empty in open loop, so that program is unchanged
    loop = loop_init(controller, grid, dtype, _as_direction(start[0], dtype)) if closed else ()
    deps = (params, rss, start, _floating_leaves(controller)) if closed else (params, rss, start)
    state0, acc0 = (None, None) if initial is None else initial
    if state0 is None:
        state0 = kin.init(params, grid, start, dtype)
    if acc0 is None:
        acc0 = observer.init(ctx)
    # The scan runs N + 1 grid points: the last one's output describes ξ = length and its
    # step is discarded, so the compiled program holds one copy of the step (an extra
    # step after the scan would compile a second one). The latest output rides in the
    # carry (a few numbers) for the observers that store nothing per step.
    shapes = kin.output_shapes(params, grid, dtype)
    if shapes is None:
        shapes = jax.eval_shape(lambda: kin.step(params, model, state0, forces[0], False)[1])
    out0 = jax.tree_util.tree_map(jnp.zeros_like, shapes)
    carry = _depend_on((state0, acc0, loop, out0), deps + (() if initial is None else (initial,)))

    def force(lp, f_ff, index):
        return loop_force(controller, grid, lp, f_ff, index, dtype) if closed else (f_ff, lp)

    def body(c, xs):
        st, acc, lp, _ = c
        f_ff, inside = xs
        acc2 = observer.see_state(acc, st, ctx)
        f, lp = force(lp, f_ff, st.index)
        st2, out = kin.step(params, model, st, f, remat)
        if closed:
            lp = loop_record(lp, st.index, kin.directions(out, start)[0])
        acc2, saved = observer.update(acc2, out, st.index, ctx)
        # the end point (index N) is only an output: the accumulators see the N steps
        acc2 = jax.tree_util.tree_map(lambda a, b: jnp.where(inside, a, b), acc2, acc)
        return (st2, acc2, lp, out), (saved, f if closed else None)

    inputs = jnp.concatenate([forces, forces[-1:]], axis=0)
    inside = jnp.arange(N + 1) < N
    (_, acc, _, last), (saved, applied) = _scan_steps(body, carry, (inputs, inside), chunk)
    saved = jax.tree_util.tree_map(lambda a: a[:N], saved)
    f_all = applied if closed else inputs
    return observer.finalize(acc, saved, last, f_all, ctx)


def _floating_leaves(tree):
    return [x for x in jax.tree_util.tree_leaves(tree)
            if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating)]
