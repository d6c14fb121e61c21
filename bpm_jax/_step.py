"""One grid step of the borehole propagation model (model D).

**Within a step** the unknowns are ``x = (θ0, y)``: the bit direction and the
integral ``y = ∫_{ξ_n}^{ξ} Θ0`` of the hole direction since the step start. For a
fixed contact force and gravity factor the model is affine in ``x``:

``x' = A x + B F_c + a_σ σ + e(ξ)``,  ``δ = Q x + C F_c + q_σ σ + q0(ξ)``,

where ``e`` and ``q0`` carry the delayed hole shape (exact chord means from the
ring buffer) and the RSS force, ``σ = sin⟨Θ⟩_(1)`` the gravity factor, and
``F_c`` solves the contact problem for ``δ``. The bit-orientation relaxation (rate
≈ 1/(ηΠε)) is stiff, so every stage of the L-stable ESDIRK3 method is solved
implicitly and exactly: eliminating ``x`` leaves a contact problem with the
compliance ``C + hγ Q (I − hγA)⁻¹ B`` (the bit then acts as a spring at the
bit), solved by the same NCP solver. Gravity enters through ``σ``, predicted and
corrected once per stage (its coupling is weak, ∝ h w̃/ηΠ). The stages and their
gravity passes are one loop (`lax.scan`), so the solver is compiled once per step.

**Bit-tilt saturation** (``Params.tilt_limit = ψ*``, beyond the seed's model D).
Model D lets the tilt ψ = θ0 − Θ0 = R(ϖ) F0/ηΠ grow with the bit force without
bound. A real bit has a gauge, a short cylindrical section of length L_g just
behind the cutting face whose radius is slightly smaller (by the gauge clearance
c_g) than the hole the cutters open. With the face centred in the hole, tilting the
bit by ψ moves the back of the gauge by about L_g|ψ| toward −ψ, so the gauge
touches the wall once |ψ| reaches ψ* ≈ c_g/L_g (small angles; e.g. 1.5 mm over
10 cm gives 0.015 rad). Beyond that the wall pushes on the gauge instead of letting
the cutters steer further. As a law:

``ψ = R(ϖ) (F0 − G)/ηΠ``,  ``|ψ| ≤ ψ*``,  ``G = Λ ψ/|ψ|``,  ``Λ ≥ 0``,
``Λ (ψ* − |ψ|) = 0``,

with F0 the total lateral force of the rock on the bit (fixed by the BHA statics,
which the gauge does not change: its lever arm L_g ≪ ℓ1 is neglected, as the model
treats the bit as a point) and G the part the gauge carries; the cutters carry
F0 − G. This has exactly the form of a stabilizer contact, with the tilt as the
"offset", ψ* as the "clearance", the solver variable ``F_g = −G`` and the
compliance ``R(ϖ)/ηΠ`` (a block ``a + bJ`` with ``a = cos ϖ/ηΠ > 0``). It is
therefore an extra row of the same contact problem: ψ depends on the wall forces
(through F0) while δ does not depend on ``F_g`` (block lower-triangular static
compliance; in the implicit stages a weak coupling back through the drilled hole
appears), and the same solver, residual and `custom_jvp` tangent handle both. Bounding
the tilt is what lets the self-excited oscillations below ηΠ* settle on limit
cycles (rippling or spiraling) instead of growing without bound, as in the earlier
planar and 3D ideal-stabilizer models that the seed (its §4.2) recommends carrying
over; with ``tilt_limit=None`` the row is absent and the step is model D's.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _integrator as rk
from ._bha import bha_statics, contact_compliance
from ._bit import bit_rate, hole_direction
from ._delay import constant_history, read_rows, write_row
from ._params import Params, _values
from ._profile import stabilizer_clearances
from .contact import CONTACT_NAME, Circle, Ellipse, Wall, check_smoothing, isotropic_compliance
from .contact import residual as contact_residual
from .contact import solve as contact_solve

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._typing import ArrayLike, DTypeLike


__all__ = ["State", "StepOutput", "Grid", "init_state", "step", "make_grid"]


@dataclasses.dataclass(frozen=True)
class Grid:
    """Static discretisation: step ``h = 1/steps_per_unit`` and delays in steps."""

    segments: tuple[float, ...]
    steps_per_unit: int
    ncp_sweeps: int = 2
    ncp_polish: int = 10
    gauge: bool = False  # model the bit-tilt saturation (an extra contact row)

    @property
    def n_contacts(self) -> int:
        """Rows of the contact problem: the ``n − 1`` non-ideal stabilizers, then the
        bit gauge when `gauge` is set."""
        return len(self.segments) - 1 + int(self.gauge)

    @property
    def h(self) -> float:
        return 1.0 / self.steps_per_unit

    @property
    def delays(self) -> tuple[int, ...]:
        """Stabilizer positions ``s̃_k`` in steps, k = 1..n."""
        return tuple(int(round(s * self.steps_per_unit)) for s in np.cumsum(self.segments))

    @property
    def buffer_length(self) -> int:
        return self.delays[-1]


def make_grid(segments, steps_per_unit, ncp_sweeps=2, ncp_polish=10, gauge=False) -> Grid:
    """Validated `Grid`: every stabilizer position must be a whole number of steps."""
    if isinstance(steps_per_unit, bool) or not isinstance(steps_per_unit, (int, np.integer)):
        if isinstance(steps_per_unit, float) and steps_per_unit.is_integer():
            steps_per_unit = int(steps_per_unit)
        else:
            raise ValueError(f"steps_per_unit must be a positive integer, got {steps_per_unit!r}")
    steps_per_unit = int(steps_per_unit)
    if steps_per_unit < 1:
        raise ValueError(f"steps_per_unit must be ≥ 1, got {steps_per_unit}")
    pos = np.cumsum(np.asarray(segments, dtype=float))
    bad = [(k + 1, p) for k, p in enumerate(pos) if abs(p * steps_per_unit - round(p * steps_per_unit)) > 1e-9]
    if bad:
        good = [q for q in range(1, 2001) if all(abs(p * q - round(p * q)) <= 1e-9 for p in pos)]
        hint = (
            f"steps_per_unit values that work include {good[:6]}"
            if good
            else "no steps_per_unit up to 2000 works: round the segment lengths"
        )
        k, p = bad[0]
        raise ValueError(
            f"stabilizer {k} at s̃ = {float(p):g} is not a whole number of steps for "
            f"steps_per_unit = {steps_per_unit} (h = 1/{steps_per_unit}); {hint}"
        )
    if int(round(pos[0] * steps_per_unit)) < 1:
        raise ValueError("steps_per_unit too small: the first stabilizer must be at least one step behind the bit")
    for name, v in (("ncp_sweeps", ncp_sweeps), ("ncp_polish", ncp_polish)):
        if not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
    return Grid(tuple(float(s) for s in segments), steps_per_unit, int(ncp_sweeps), int(ncp_polish), bool(gauge))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """Simulator state at grid point ``ξ = index · h``.

    - `index`: step counter (int32 scalar; keep it unbatched under ``vmap``).
    - `bit_direction`: ``(2,)`` θ0 (plane 2 inclination, plane 3 azimuthal arc).
    - `chords`: ``(n, 2)`` chord mean directions ⟨Θ⟩_(k).
    - `history`: ring buffer of the drilled hole, see `bpm_jax._delay`.
    - `contact_force`: ``(n-1, 2)`` last contact forces (warm start of the NCP);
      one more row, the bit gauge's, when ``grid.gauge``.
    - `compensation`: ``(n + 1, 2)`` Kahan compensation of the running sums
      (``bit_direction`` then ``chords``): each step adds a small increment to an
      angle of order 1, so plain float32 sums would lose about 1% of the curvature
      over 10⁵ steps.
    - `grid`: static `Grid`.
    """

    index: Any
    bit_direction: Any
    chords: Any
    history: Any
    contact_force: Any
    compensation: Any
    grid: Grid = dataclasses.field(metadata=dict(static=True))


class StepOutput(NamedTuple):
    """Quantities at the grid point where a step starts (force of that step)."""

    hole_direction: jax.Array  # (2,) Θ0
    bit_direction: jax.Array  # (2,) θ0
    chords: jax.Array  # (n, 2)
    contact_force: jax.Array  # (n-1, 2)
    stabilizer_offset: jax.Array  # (n-1, 2) δ
    bit_force: jax.Array  # (2,)
    bit_moment: jax.Array  # (2,)
    ideal_force: jax.Array  # (2,)
    ncp_residual: jax.Array  # () max over every contact solve of the step
    gauge_force: jax.Array  # (2,) part of bit_force carried by the bit gauge (zero without saturation)


def _as_direction(v, dtype):
    vals = _values(v)
    if vals is not None and not np.all(np.isfinite(vals)):
        raise ValueError(f"initial direction {vals.tolist()!r} is not finite")
    v = jnp.asarray(v, dtype=dtype)
    if v.ndim == 0:
        v = jnp.stack([v, jnp.zeros_like(v)])
    if v.shape != (2,):
        raise ValueError(f"a direction must be a scalar inclination or a (2,) vector, got shape {v.shape}")
    return v


def init_state(params: Params, steps_per_unit: int, initial_inclination: ArrayLike = 0.0, initial_bit_inclination: ArrayLike | None = None,
               *, ncp_sweeps: int = 2, ncp_polish: int = 10, dtype: DTypeLike | None = None, gauge: bool | None = None) -> State:
    """State of a straight hole of direction `initial_inclination` drilled up to ``ξ = 0``.

    `initial_inclination` is the hole direction for ξ ≤ 0 (scalar plane-2
    inclination in radians, or a (plane 2, plane 3) pair); the bit starts aligned
    with it unless `initial_bit_inclination` is given. The chord means equal the
    window means of that history, as consistency requires. `gauge` (static) turns
    the bit-tilt saturation on; default `Params.has_tilt_limit`.
    """
    if gauge is None:
        gauge = params.has_tilt_limit
    grid = make_grid(params.segments, steps_per_unit, ncp_sweeps, ncp_polish, gauge)
    dtype = dtype or params.dtype
    hole = _as_direction(initial_inclination, dtype)
    bit = hole if initial_bit_inclination is None else _as_direction(initial_bit_inclination, dtype)
    n = params.n_stabilizers
    history = constant_history(grid.buffer_length, rk.C[1:], grid.h, hole)
    return State(
        index=jnp.zeros((), dtype=jnp.int32),
        bit_direction=bit,
        chords=jnp.broadcast_to(hole, (n, 2)),
        history=history,
        contact_force=jnp.zeros((grid.n_contacts, 2), dtype=dtype),
        compensation=jnp.zeros((n + 1, 2), dtype=dtype),
        grid=grid,
    )


class _Model(NamedTuple):
    """Step-invariant coefficients (depend on the parameters only)."""

    A: jax.Array  # (4, 4)
    B: jax.Array  # (4, m, 2)
    a_sigma: jax.Array  # (4,)
    Q: jax.Array  # (m, 2, 4)
    q_sigma: jax.Array  # (m, 2)
    Minv: jax.Array  # (4, 4)  (I − hγA)⁻¹
    QMinv: jax.Array  # (m, 2, 4)
    C_static: jax.Array  # (m, m, 2, 2)
    C_stage: jax.Array  # (m, m, 2, 2)
    wall: Any  # the contact rows' `Wall` for fixed clearances (gauge row and smoothing included)
    gauge: jax.Array  # () the gauge disc radius (`gauge_radius`), appended to profile walls
    smoothing: Any = None  # None (exact contact) or the soft-wall force scale μ
    profile: Any = None  # a ClearanceProfile (walls along depth), or None


def _evaluate(params: Params, x, fc, gravity, chords0, lead_trail, rss):
    """Rates, statics and contact offsets for ``x = (θ0, y)`` at one stage.

    `lead_trail` is ``(n, 2)``: the partial integrals at each chord's trailing end.
    `gravity` is the lateral gravity direction ``s`` (2,) (load −w̃ s; the angle
    formulation's is ``(sin⟨Θ⟩_(1), 0)``).
    `fc` holds the stabilizer wall forces, then (when it has one more row) the bit
    gauge's reaction ``F_g``. Returns ``(rates, statics, Θ0, chords, offsets)`` with
    `offsets` the stabilizer offsets δ followed by the bit tilt ψ when the gauge is
    modelled.
    """
    seg = np.asarray(params.segments)
    m = len(seg) - 1
    theta = x[:2]
    y = x[2:]
    lead = jnp.concatenate([y[None, :], lead_trail[:-1]], axis=0)
    chords = chords0 + (lead - lead_trail) / jnp.asarray(seg[:, None], chords0.dtype)
    g = chords - theta[None, :]
    load = -params.weight * gravity
    resp = bha_statics(params.segments, g, rss, params.rss_position, load, fc[:m])
    dtheta = bit_rate(resp.bit_moment, params.eta_pi, params.epsilon, params.flip)
    offsets = resp.deflection
    if fc.shape[0] > m:
        # the cutters carry F0 + F_g; the gauge the rest (tilt_force)
        Theta0 = hole_direction(theta, resp.bit_force + fc[m], params.eta_pi, params.walk)
        offsets = jnp.concatenate([offsets, (theta - Theta0)[None, :]], axis=0)
    else:
        Theta0 = hole_direction(theta, resp.bit_force, params.eta_pi, params.walk)
    return jnp.concatenate([dtheta, Theta0]), resp, Theta0, chords, offsets


def gauge_radius(tilt_limit, dtype=None):
    """The disc radius the solver uses for the bit gauge: ψ*, with ``∞`` (no
    saturation) replaced by 10⁶ rad, which a tilt never reaches (a rollout counts
    |ψ| > 1 rad as blown up), so the gauge row stays exactly force-free."""
    t = jnp.asarray(tilt_limit, dtype=dtype)
    return jnp.where(jnp.isinf(t), jnp.asarray(1e6, t.dtype), t)


def _model(params: Params, grid: Grid, dtype, smoothing=None, profile=None) -> _Model:
    n = params.n_stabilizers
    mt = grid.n_contacts
    zc = jnp.zeros((n, 2), dtype)
    zr = jnp.zeros((2,), dtype)

    # The model is affine in (x, F_c, σ) with gravity along plane 2, s = (σ, 0)
    # (plane 3's follows by isotropy): its maps are one Jacobian at zero, taken in
    # one forward-mode pass (one traced copy of the model, not one per block).
    def rates_and_offsets(v):
        x, fc, s = v[:4], v[4:-1].reshape(mt, 2), v[-1]
        out = _evaluate(params, x, fc, jnp.stack([s, 0.0 * s]), zc, zc, zr)
        return out[0], out[4]

    J_rates, J_offsets = jax.jacfwd(rates_and_offsets)(jnp.zeros((4 + 2 * mt + 1,), dtype))
    A, B, a_sigma = J_rates[:, :4], J_rates[:, 4:-1].reshape(4, mt, 2), J_rates[:, -1]
    Q, q_sigma = J_offsets[..., :4], J_offsets[..., -1]
    hg = grid.h * rk.GAMMA
    Minv = jnp.linalg.inv(jnp.eye(4, dtype=dtype) - hg * A)
    QMinv = jnp.einsum("iak,kl->ial", Q, Minv)
    C_static, wall = static_contact(params, dtype, grid.gauge)
    C_stage = C_static + hg * jnp.einsum("ial,ljb->ijab", QMinv, B)
    if smoothing is not None:
        smoothing = jnp.asarray(smoothing, dtype=dtype)
        wall = wall.smoothed(smoothing)
    gauge = gauge_radius(params.tilt_limit, dtype) if grid.gauge else jnp.zeros((), dtype)
    if profile is not None:  # evaluated in the rollout's dtype
        profile = jax.tree_util.tree_map(
            lambda v: v.astype(dtype) if jnp.issubdtype(jnp.result_type(v), jnp.floating) else v, profile)
    return _Model(A, B, a_sigma, Q, q_sigma, Minv, QMinv, C_static, C_stage, wall, gauge, smoothing, profile)


def static_contact(params: Params, dtype, gauge: bool) -> tuple[jax.Array, Wall]:
    """The static contact problem of the rows (non-ideal stabilizers, then the bit
    gauge when `gauge`): compliance blocks ``(mt, mt, 2, 2)`` with ``(i, j, a, b) =
    ∂offset_ia/∂F_jb`` and the rows' `Wall` (the gauge row a circle of radius ψ*).

    Without the gauge the compliance is the isotropic beam compliance. With it the
    tilt couples to the wall forces (through F0) but not back: a block
    lower-triangular compliance whose gauge block is R(ϖ)/ηΠ.
    """
    wall = param_walls(params, dtype)
    if gauge:
        n = params.n_stabilizers
        z4, zc, zr = jnp.zeros((4,), dtype), jnp.zeros((n, 2), dtype), jnp.zeros((2,), dtype)
        defl = lambda fc: _evaluate(params, z4, fc, zr, zc, zc, zr)[4]
        C_static = jax.jacfwd(defl)(jnp.zeros((params.n_nonideal + 1, 2), dtype)).transpose(0, 2, 1, 3)
        wall = wall.append(gauge_radius(params.tilt_limit, dtype))
    else:
        C_static = isotropic_compliance(jnp.asarray(contact_compliance(params.segments), dtype=dtype))
    return C_static, wall


def _walls(grid: Grid, model: _Model, xi) -> Wall:
    """The contact rows' wall with the bit at depth `xi`: the fixed one, or the
    clearance profile's ellipses at each stabilizer's own depth ξ − s̃_k (then the
    gauge row and the smoothing)."""
    if model.profile is None:
        return model.wall
    dtype = model.gauge.dtype
    pos = np.cumsum(grid.segments)[:-1]
    axes, angle = stabilizer_clearances(model.profile, xi, jnp.asarray(pos, dtype))
    wall = Ellipse(axes.astype(dtype), angle.astype(dtype))
    if grid.gauge:
        wall = wall.append(model.gauge)
    return wall.smoothed(model.smoothing)


def param_walls(params: Params, dtype) -> Wall:
    """The non-ideal stabilizers' walls of fixed clearances (no gauge row): circles,
    or ellipses when `params` has `clearance_minor`."""
    if params.has_ellipse:
        axes, angle = params.walls()
        return Ellipse(axes.astype(dtype), angle.astype(dtype))
    return Circle(params.clearances().astype(dtype))


def _solve_walls(q, C, wall: Wall, F, sweeps, polish):
    """The contact solve of the rows (`bpm_jax.contact.solve`); `C` blocks or scalar."""
    Cb = isotropic_compliance(C) if C.ndim == 2 else C
    F0 = jnp.zeros_like(q) if F is None else F
    return contact_solve(wall, q, Cb, F0, sweeps, polish)


def _residual_walls(q, C, wall: Wall, F):
    Cb = isotropic_compliance(C) if C.ndim == 2 else C
    return jnp.max(contact_residual(wall, q, Cb, F), initial=0.0)


def _kahan_add(total, comp, inc):
    """Compensated ``total + inc``; returns the new total and compensation."""
    y = inc - comp
    t = total + y
    return t, (t - total) - y


def _step(params: Params, model: _Model, state: State, rss, remat: bool = False):
    """One step. With `remat`, reverse mode stores only the step's few inputs (the
    buffer rows it reads, not the buffer) and recomputes the rest of the step when
    transposing: far fewer saved residuals, the same results."""
    rows = read_rows(state.history, state.index, state.grid.delays)  # (n, 3, 2)
    core = _step_core
    if remat:
        # keep the contact solutions (a few numbers) rather than re-running the solver
        policy = jax.checkpoint_policies.save_only_these_names(CONTACT_NAME)
        core = jax.checkpoint(_step_core, prevent_cse=False, static_argnums=(0,), policy=policy)
    xi0 = state.index.astype(state.bit_direction.dtype) * state.grid.h
    bit, chords, F, comp, partial, out = core(state.grid, params, model, state.bit_direction, state.chords,
                                              state.contact_force, state.compensation, rows, rss, xi0)
    new = dataclasses.replace(
        state,
        index=state.index + 1,
        bit_direction=bit,
        chords=chords,
        history=write_row(state.history, state.index, partial),
        contact_force=F,
        compensation=comp,
    )
    return new, out


def _rot90(v):
    """``J v`` for lateral 2-vectors (rotation by +90°)."""
    return jnp.stack([-v[..., 1], v[..., 0]], axis=-1)


def _gravity_response(model: _Model, s):
    """Rates (4,) and contact offsets (m, 2) of the lateral gravity direction ``s``
    (2,) (load −w̃ s). `_model` has the response to ``s = (σ, 0)``; by isotropy the
    plane-3 part is the same response turned by 90°."""
    a = model.a_sigma.reshape(2, 2)
    rates = s[0] * a + s[1] * _rot90(a)
    return rates.reshape(4), s[0] * model.q_sigma + s[1] * _rot90(model.q_sigma)


def _angle_gravity(chord1):
    """Lateral gravity direction in the angle formulation: ``(sin⟨Θ⟩_(1),2, 0)``
    (plane 2 is the high side)."""
    return jnp.stack([jnp.sin(chord1[0]), jnp.zeros_like(chord1[0])])


def _lateral_stages(grid: Grid, params: Params, model: _Model, theta, chords0, contact_force, rows, rss, xi0,
                    gravity):
    """The ESDIRK3 stages of one step in lateral coordinates, shared by the angle
    formulation (`_step_core`) and the exact kinematics (`bpm_jax._exact`).

    `theta` (2,) bit direction, `chords0` (n, 2) chord means and `rows` (n, 3, 2)
    the delayed partial integrals, all in the step's lateral frame; `gravity` maps
    chord 1's lateral direction to the lateral gravity direction ``s`` (load −w̃ s),
    predicted by an Euler step of y in each stage and corrected once. Returns the
    stage increments ``d = x − x1`` and rates, the last contact force, the largest
    KKT residual and the `StepOutput` of the grid point.
    """
    h = grid.h
    hg = h * rk.GAMMA
    dtype = theta.dtype
    rss = jnp.asarray(rss, dtype=dtype)
    seg = np.asarray(params.segments)
    zero_c = jnp.zeros_like(chords0)
    zf = jnp.zeros_like(contact_force)
    zx = jnp.zeros((4,), dtype)
    z2 = jnp.zeros((2,), dtype)

    def offsets(trail, g):
        e, _, _, _, off = _evaluate(params, zx, zf, z2, chords0, trail, rss)
        ge, gq = _gravity_response(model, g)
        return e + ge, off + gq

    def mv(Mx, v):
        return jnp.einsum("kl,l->k", Mx, v)

    def force_rates(fc):
        return jnp.einsum("kjb,jb->k", model.B, fc)

    # The four stages, and each stage's two gravity passes, are one loop (not
    # unrolled): the contact solver appears once in the compiled step instead of seven
    # times, which was most of its compile time. Stages are solved for the increments
    # d = x − x1 (small numbers, so float32 keeps their digits), f(x1 + d) = e + A x1 +
    # A d + B F. Stage 1 is explicit: the same stage with γ = 0 (d = 0, the static
    # compliance); its second gravity pass repeats the first from the converged force.
    x1 = jnp.concatenate([theta, z2])
    Ax1 = mv(model.A, x1)
    Qx1 = jnp.einsum("iak,k->ia", model.Q, x1)
    a_rk = jnp.asarray(rk.A, dtype)
    c_rk = jnp.asarray(rk.C, dtype)
    seg0 = jnp.asarray(seg[0], dtype)
    eye4 = jnp.eye(4, dtype=dtype)

    def stage(carry, xs):
        K, F, res = carry
        i, trail, a_i, c_i, walls = xs
        walls = model.wall if walls is None else walls
        explicit = i == 0
        C = jnp.where(explicit, model.C_static, model.C_stage)
        Minv = jnp.where(explicit, eye4, model.Minv)
        QMinv = jnp.where(explicit, model.Q, model.QMinv)
        hg_i = jnp.where(explicit, 0.0, hg).astype(dtype)
        w = h * (a_i @ K)  # rows j ≥ i of K are still zero
        # predict the gravity direction with an Euler step of y, then correct once
        y_pred = c_i * h * K[0, 2:]
        g = gravity(chords0[0] + (y_pred - trail[0]) / seg0)

        def gravity_pass(carry, _):
            F, g = carry
            e, q0 = offsets(trail, g)
            rhs = w + hg_i * (Ax1 + e)
            qh = Qx1 + q0 + jnp.einsum("iak,k->ia", QMinv, rhs)
            F = _solve_walls(qh, C, walls, F, grid.ncp_sweeps, grid.ncp_polish)
            d = mv(Minv, rhs + hg_i * force_rates(F))
            g_new = gravity(chords0[0] + (d[2:] - trail[0]) / seg0)
            return (F, g_new), (g, e, qh, d)

        # the pass's results leave as outputs (the last one is kept), not as carries:
        # a scan's JVP re-linearizes its body until the carries' tangent pattern is
        # fixed, and carries that start as zeros would cost a second pass
        (F, _), passes = jax.lax.scan(gravity_pass, (F, g), None, length=2)
        g, e, qh, d = (v[-1] for v in passes)
        res = jnp.maximum(res, _residual_walls(qh, C, walls, F))
        K = K.at[i].set(e + Ax1 + mv(model.A, d) + force_rates(F))
        return (K, F, res), (d, F, g)

    trails = jnp.concatenate([zero_c[None], jnp.moveaxis(rows, 1, 0)], axis=0)  # (4, n, 2)
    # the walls at the four stage depths, evaluated before the loop (a profile is looked
    # up once per stage, outside it)
    walls = jax.vmap(lambda xi: _walls(grid, model, xi))(xi0 + c_rk * h) if model.profile is not None else None
    xs = (jnp.arange(4), trails, a_rk, c_rk, walls)
    init = (jnp.zeros((4, 4), dtype), contact_force, jnp.zeros((), dtype))
    (K, F, res), (D, Fs, gs) = jax.lax.scan(stage, init, xs)
    F1, g1 = Fs[0], gs[0]
    # full statics at the grid point, for the outputs only (dropped by XLA when unused)
    _, resp1, Theta0, _, _ = _evaluate(params, x1, F1, g1, chords0, zero_c, rss)
    m = params.n_nonideal
    gauge = -F1[m] if grid.gauge else z2
    out = StepOutput(Theta0, theta, chords0, F1[:m], resp1.deflection, resp1.bit_force,
                     resp1.bit_moment, resp1.ideal_force, res, gauge)
    ds = [D[0], D[1], D[2], D[3]]
    ks = [K[0], K[1], K[2], K[3]]
    return ds, ks, F, res, out._replace(ncp_residual=res)


def _step_core(grid: Grid, params: Params, model: _Model, bit_direction, chords0, contact_force,
               compensation, rows, rss, xi0):
    ds, _, F, _, out = _lateral_stages(grid, params, model, bit_direction, chords0, contact_force, rows, rss,
                                       xi0, _angle_gravity)
    d_end = ds[-1]  # stiffly accurate: the last stage is the step result
    y_end = d_end[2:]
    partial = jnp.stack([ds[1][2:], ds[2][2:], y_end])  # (3, 2) at c = c2, c3, 1
    seg = np.asarray(params.segments)
    whole = rows[:, 2, :]
    lead = jnp.concatenate([y_end[None, :], whole[:-1]], axis=0)
    increments = jnp.concatenate([d_end[None, :2], (lead - whole) / jnp.asarray(seg[:, None], whole.dtype)], axis=0)
    sums, comp = _kahan_add(jnp.concatenate([bit_direction[None, :], chords0], axis=0),
                            compensation, increments)
    return sums[0], sums[1:], F, comp, partial, out


def step(state: State, rss_force: ArrayLike, params: Params, *, contact_smoothing: ArrayLike | None = None) -> tuple[State, StepOutput]:
    """Advance one grid step ``h`` with the RSS force `rss_force` (2,) held over it.

    Pure and jittable. Returns ``(new_state, output)`` with `StepOutput` describing
    the grid point the step started from. `contact_smoothing`: ``None`` (exact
    contact) or the soft-wall force scale μ > 0 (see `simulate`).
    """
    model = _model(params, state.grid, state.bit_direction.dtype, check_smoothing(contact_smoothing))
    return _step(params, model, state, rss_force)


def observe(state: State, rss_force: ArrayLike, params: Params, model: _Model | None = None, *,
            contact_smoothing: ArrayLike | None = None) -> StepOutput:
    """Outputs at the state's grid point under `rss_force` (no step taken)."""
    if model is None:
        model = _model(params, state.grid, state.bit_direction.dtype, check_smoothing(contact_smoothing))
    return _step(params, model, state, rss_force)[1]
