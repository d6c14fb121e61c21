"""Spiral limit cycles as rotating waves (bit-tilt saturation, `Params.tilt_limit`).

Take ideal stabilizers, no gravity and no RSS force. The linearised model is then
isotropic (it commutes with rotations about the hole axis), and below the onset ηΠ*
the bit tilt grows until it saturates, |ψ| = ψ*. On a circular spiral it stays
saturated all along the cycle, so the gauge reaction ``G = Λ ψ/|ψ| = a ψ`` (``a =
Λ/ψ*`` ≥ 0) is a constant extra gain of the cutters' law: from ``ψ = R(ϖ)(F0 −
G)/ηΠ``,

``(ηΠ R(−ϖ) + a) ψ = F0``,  i.e. ``(ηΠ e^{−iϖ} + a) ψ = F0`` in complex notation,

while the bit's orientation law (its moment) is unchanged (the gauge's lever arm is
neglected, as in the rollout). The model with this law is linear again, and a
rotating wave ``∝ e₊ e^{iωξ}`` solves it exactly when the forward-whirl
characteristic function vanishes, ``D₊(iω; a) = 0`` (`bpm_jax._stability`): two real
equations for the two unknowns (ω, a). At ``a = 0`` it is the Hopf point of
`critical_eta_pi`; the branch is followed by continuation from ηΠ* down to the ηΠ of
the parameters, then its root gets the implicit-function derivative
(`bpm_jax._implicit.implicit_root`), so ``grad`` of the pitch with respect to any
traced parameter is exact.

The amplitude is fixed by |ψ| = ψ*: the wave's null vector gives the hole-direction
amplitude per unit tilt, hence the curvature (dogleg) amplitude and the radius of the
spiral about its axis.

Non-ideal stabilizers (a circular clearance R̃*): on a rotating wave each one either
slides round its wall (|δ| = R̃*, a wall force of constant magnitude: another constant
gain, F = −c δ, c ≥ 0) or floats (|δ| < R̃*, F = 0). With u = c/(1 + c) ∈ [0, 1) the
unknowns are (ω, amplitude, a, u), and the equations the characteristic function and,
per contact row, ``min(gain, 1 − amplitude/limit) = 0``, solved by semismooth Newton
(`_wave_residual`). The branch is the ideal stabilizers' wave (clearances 0, u = 1)
continued in the clearances from 0 to the parameters'.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._bha import bha_statics
from ._bit import hole_direction
from ._compile import jit
from ._implicit import implicit_root
from ._options import _check_int
from ._params import Params, _values
from ._stability import (
    _E_PLUS,
    _dde_matrices,
    _delta,
    _generator_of,
    _law_matrix,
    _linear_law,
    _segment_values,
    critical_eta_pi,
)
from ._step import _solve_walls, gauge_radius, param_walls
from .contact._linalg import safe_norm

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._typing import ArrayLike

__all__ = ["RotatingWave", "spiral_limit_cycle", "spiral_branch", "rotating_waves", "WAVE_STATUS"]

#: Meaning of `RotatingWave.status` (an integer index into this tuple).
WAVE_STATUS = (
    "spiral",  # a rotating wave with a ≥ 0 (the gauge pushes back), Newton converged along the branch
    "no_onset",  # critical_eta_pi found no onset to start the branch from
    "above_onset",  # ηΠ ≥ ηΠ*: the straight hole is stable, no saturated spiral is born there
    "not_converged",  # Newton did not converge along the continuation
    "negative_gain",  # converged to a < 0 or to a wall that pulls (u ≥ 1): Λ ≥ 0 is violated, not a wave
    "empty",  # an unused slot of `rotating_waves` (fewer waves than max_waves in the range)
)


class RotatingWave(NamedTuple):
    """A saturated spiral ``ψ(ξ) = ψ* e₊ e^{iωξ}`` (forward whirl for ω > 0).

    - `eta_pi`: the ηΠ of the parameters; `onset`: ηΠ* where the branch is born;
    - `omega`: angular frequency per unit ℓ1 (> 0); `pitch`: 2π/ω (ℓ1 units);
    - `sense`: +1 when the tilt turns from plane 2 towards plane 3 as the hole is
      drilled (forward whirl of the (2, 3) frame), −1 for the opposite sense;
    - `gauge_gain`: a = Λ/ψ*; `gauge_force`: Λ = a ψ*, the magnitude of the gauge's
      reaction (units of F*);
    - `tilt_amplitude`: |ψ| = ψ*; `direction_amplitude`: radius of the hole-direction
      circle |Θ0 − axis| (rad); `curvature_amplitude`: ω times it, the dogleg
      (|dΘ0/dξ|, rad per ℓ1); `spiral_radius`: the hole's radius about the spiral's
      axis, direction amplitude / ω (ℓ1; `spiral_radius_m` multiplies by ℓ1).
      These are the quantities `sweep` measures on a settled run (its `pitch`,
      `curvature_amplitude`, `spiral_radius`, `amplitude`, `max_gauge_force`);
    - `residual`: |D₊(iω; a)| at the root; `converged`, `status` (index into
      `WAVE_STATUS`, see `status_name`);
    - `rightmost`: the rightmost non-trivial characteristic root of the wave's
      linearisation in the co-rotating frame (complex, per ℓ1; see
      `bpm_jax._limit_cycle._wave_spectrum`); `stable`: its real part is negative, so
      the spiral attracts nearby holes; `multiplier`: ``|exp(rightmost · pitch)|``, the
      largest non-trivial Floquet multiplier's modulus (per turn of the spiral);
      `trivial_residual`: how far the five structural roots (0, ±iω twice) of the
      discretisation are from their exact values (a check of its resolution);
    - `stabilizer_offset`, `wall_force`: ``(n − 1,)`` per non-ideal stabilizer, the
      offset |δ| (R̃* on the wall, less when floating, 0 for an ideal one) and the wall
      force's magnitude (units of F*); `on_wall`: it carries a force (slides on its
      wall, or is ideal);
    - `tilt_ratio`: the complex ratio of the tilt's phasor to the hole direction's
      (ψ = Re(tilt_ratio · A e^{iωξ}) per component pair), e.g. for `wave_state`.
    """

    eta_pi: jax.Array
    onset: jax.Array
    omega: jax.Array
    pitch: jax.Array
    sense: jax.Array
    gauge_gain: jax.Array
    gauge_force: jax.Array
    tilt_amplitude: jax.Array
    direction_amplitude: jax.Array
    curvature_amplitude: jax.Array
    spiral_radius: jax.Array
    residual: jax.Array
    converged: Any
    status: Any
    rightmost: Any = None
    stable: Any = None
    multiplier: Any = None
    trivial_residual: Any = None
    stabilizer_offset: Any = None
    wall_force: Any = None
    on_wall: Any = None
    tilt_ratio: Any = None

    def status_name(self):
        """`status` as names (numpy array of str, or a str for a single wave)."""
        s = np.asarray(self.status)
        names = np.asarray(WAVE_STATUS)[s]
        return str(names) if names.ndim == 0 else names

    def spiral_radius_m(self, scales) -> Any:
        """`spiral_radius` in metres, for the `Scales` of `from_physical`."""
        return self.spiral_radius * scales.length


def _iso(params: Params) -> Params:
    """The parameters the wave's linear law uses: no gravity."""
    return params._replace_unchecked(weight=jnp.zeros_like(params.weight))


# The wave's unknowns x = (ω, Â, a, u_1..u_m): the signed angular frequency, the
# hole-direction amplitude in units of `_amplitude_unit`, the gauge gain a = Λ/ψ* and
# each non-ideal stabilizer's wall fraction u_j (`_linear_law`'s `wall_fraction`:
# 0 floats, 1 is held at the centre, in between it slides round its wall with the
# reaction −u/(1 − u) δ).


def _held(params: Params) -> Params:
    """`params` with every stabilizer held at the centre (clearances 0): the ideal wave."""
    return params._replace_unchecked(clearance=jnp.zeros_like(params.clearances())) if params.n_nonideal else params


def _amplitude_unit(params: Params):
    """The scale of Â: the tilt limit (every wave here has one)."""
    return jnp.asarray(params.tilt_limit, jnp.result_type(float))


def _law_and_rows(th, x):
    """The wave's linear law as one real matrix (`_law_matrix`'s (4, 2n + 2) rows,
    then the contact rows δ, F, ψ, F_g: (4m + 4) more), from one trace of the law."""
    params, seg = th
    n = params.n_stabilizers
    dt = jnp.result_type(float)

    def f(z):
        rate, direction, rows = _linear_law(_iso(params), z[:2 * n].reshape(n, 2), z[2 * n:], "ideal", 0.0, None,
                                            seg, gauge_gain=x[2], wall_fraction=x[3:], with_rows=True)
        return jnp.concatenate([rate, direction] + [r.ravel() for r in rows])

    return jax.jacfwd(f)(jnp.zeros(2 * n + 2, dt))


def _law_of(th, x):
    return _law_and_rows(th, x)[:4]


def _block_of(law, segments, omega):
    """``e₊ᴴ Δ(iω) e₊`` of a law matrix (2 × 2 complex), ω signed."""
    D = _delta(law, segments, 1j * omega)
    E = jnp.asarray(_E_PLUS, D.dtype)
    return E.conj().T @ D @ E


def _whirl_block(th, x, M=None):
    """``e₊ᴴ Δ(iω; a, u) e₊`` (2 × 2 complex, on the forward-whirl components (V, W) of
    the hole and bit directions), ω = x[0] signed (ω < 0: the backward whirl); `M`:
    `_law_and_rows` at x, if already formed.

    ``th = (params, segments)``: the parameters and the segment lengths (a traced
    array for derivatives and vmaps over λ values, `Params.segments` is static)."""
    M = _law_and_rows(th, x) if M is None else M
    return _block_of(M[:4], th[1], x[0])


def _null_vector(B):
    """(V, W) with ``B (V, W) = 0`` for a singular 2 × 2 `B`, from its larger row."""
    r0 = jnp.stack([-B[0, 1], B[0, 0]])
    r1 = jnp.stack([B[1, 1], -B[1, 0]])
    use0 = jnp.sum(jnp.abs(B[0]) ** 2) >= jnp.sum(jnp.abs(B[1]) ** 2)
    return jnp.where(use0, r0, r1)


def _amp(z):
    """Amplitude |Re(z e^{iωξ})| of a forward-whirl row z = c (1, −i): |c| (the complex
    2-norm over √2, with a finite derivative at 0)."""
    return safe_norm(jnp.concatenate([z.real, z.imag], axis=-1)) / np.sqrt(2)


def _wave_rows(th, x, B=None, M=None):
    """The wave's contact rows per unit forward-whirl hole direction V = 1, as complex
    2-vectors (times ``e^{iωξ}``, real part): stabilizer offsets δ (m, 2), wall forces
    F (m, 2), tilt ψ (2,) and gauge row force F_g (2,); and the hole direction (2,)."""
    params, seg = th
    M = _law_and_rows(th, x) if M is None else M
    B = _whirl_block(th, x, M) if B is None else B
    V, W = _null_vector(B)
    dt = jnp.result_type(float)
    sk = jnp.concatenate([jnp.zeros(1, dt), jnp.cumsum(seg)])
    s = 1j * x[0]
    phi = (jnp.exp(-s * sk[:-1]) - jnp.exp(-s * sk[1:])) / (s * seg)  # chord means of e^{sξ}
    e = jnp.asarray(_E_PLUS[:2, 0] * np.sqrt(2), complex)  # (1, −i): |Re(e e^{iωξ})| = 1
    z = jnp.concatenate([(phi[:, None] * e[None, :]).ravel(), (W / V) * e])
    # the rows are linear in (chords, w) with real coefficients: the real matrix
    # applied to the complex input is the map's complex extension
    r = M[4:] @ z
    m = params.n_nonideal
    return r[:2 * m].reshape(m, 2), r[2 * m:4 * m].reshape(m, 2), r[4 * m:4 * m + 2], r[4 * m + 2:], e


def _slack_and_gain(th, x, rows):
    """Per contact row (the gauge, then the non-ideal stabilizers): the gain (a/|ηΠ|,
    u_j), the slack ``1 − amplitude/limit``, and whether the row has a limit
    (clearance 0 holds the stabilizer: u = 1); `rows` are `_wave_rows`'."""
    params = th[0]
    dt = jnp.result_type(float)
    delta, _, psi, _, _ = rows
    amp = x[1] * _amplitude_unit(params)  # the hole direction's amplitude |Θ0 − axis|
    limit_g = jnp.asarray(params.tilt_limit, dt)
    R = params.clearances().astype(dt)
    has = R > 0
    slack_g = 1 - amp * _amp(psi) / limit_g
    slack_s = 1 - amp * _amp(delta) / jnp.where(has, R, 1.0)
    gain_g = x[2] / jnp.maximum(jnp.abs(params.eta_pi), 1e-300)
    return (jnp.concatenate([gain_g[None], x[3:]]), jnp.concatenate([slack_g[None], slack_s]),
            jnp.concatenate([jnp.ones(1, bool), has]))


def _wave_residual(th, x):
    """det Δ₊(iω; a, u) = 0 (two real equations), and per contact row the
    complementarity of its gain and slack, ``min(gain, slack) = 0`` (at a tie the
    slack: the row is taken to touch), or ``u = 1`` for a row without clearance."""
    M = _law_and_rows(th, x)
    B = _whirl_block(th, x, M)
    return _residual_of(th, x, B, _wave_rows(th, x, B, M))


def _residual_of(th, x, B, rows):
    """`_wave_residual` from the block and the rows already computed at x."""
    d = jnp.linalg.det(B)
    gain, slack, has = _slack_and_gain(th, x, rows)
    ncp = jnp.where(gain < slack, gain, slack)
    # the gauge is held saturated (a of either sign, checked after) while every
    # stabilizer is held at the centre: the ideal branch of `_wave`'s first stage
    ncp = ncp.at[0].set(jnp.where(jnp.any(has[1:]), ncp[0], slack[0]))
    rows = jnp.where(has, ncp, x[2:] - 1)
    return jnp.concatenate([jnp.stack([d.real, d.imag]), rows])


def _rotation(angle):
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)


def _wave_state(th, x, rows):
    """The wave's contact rows at ξ = 0 in the lab frame, real (mt, 2): their offsets
    (δ, then ψ) and row forces (F, then F_g), at the wave's amplitude (`rows`:
    `_wave_rows`' at x)."""
    delta, F, psi, Fg, _ = rows
    amp = x[1] * _amplitude_unit(th[0])
    off = jnp.concatenate([delta, psi[None]], axis=0)
    force = jnp.concatenate([F, Fg[None]], axis=0)
    return (amp * off).real, (amp * force).real


def _row_compliance(th):
    """The contact rows' compliance blocks ``(mt, mt, 2, 2)``, ``∂offset_ia/∂F_jb`` (the
    non-ideal stabilizers, then the gauge: `bpm_jax._step.static_contact`'s, here for
    the segment lengths of `th`): the beam's for the stabilizers, and the tilt
    ψ = R(ϖ)(F0 + F_g)/ηΠ, which the wall forces move through F0."""
    params, seg = th
    n, m = params.n_stabilizers, params.n_nonideal
    dt = jnp.result_type(float)
    z = jnp.zeros((2,), dt)

    def offsets(F):
        r = bha_statics(seg, jnp.zeros((n, 2), dt), z, params.rss_position, z, F[:m])
        psi = -hole_direction(z, r.bit_force + F[m], params.eta_pi, params.walk)
        return jnp.concatenate([r.deflection, psi[None]], axis=0)

    return jax.jacfwd(offsets)(jnp.zeros((m + 1, 2), dt)).transpose(0, 2, 1, 3)


def _corotating_generator(th, x, order, rows):
    """The pseudospectral generator of the wave's linearisation in the co-rotating frame.

    Write each lateral pair of the lab-frame perturbation as ``R(ωξ) y(ξ)``. The
    isotropic part of the linear model commutes with rotations, so in ``y`` it keeps
    constant coefficients, with each delayed value rotated back, ``A_k → A_k R(−ω s̃_k)``,
    and the derivative shifted by ``ωJ``. The contact rows' state is constant in this
    frame, so they linearise to the contact solve's own tangent at the wave's state
    at ξ = 0 (`contact="steady"`'s law with that tangent): a row on its wall (or the
    saturated gauge, |ψ| = ψ*) is held radially and slides with the tangential
    stiffness Λ/R; a floating row has no force.
    """
    params, seg = th
    dt = jnp.result_type(float)
    omega = x[0]
    off, F = _wave_state(th, x, rows)
    C = _row_compliance(th)
    walls = param_walls(params, dt).append(gauge_radius(params.tilt_limit, dt))
    q = off - jnp.einsum("ijab,jb->ia", C, F)
    T = jax.jacfwd(lambda q: _solve_walls(q, C, walls, F, 0, 0))(q)
    law = _law_matrix(_iso(params), "steady", 0.0, T, seg)
    A = _dde_matrices(law, seg)
    lags = jnp.concatenate([jnp.zeros(1, dt), jnp.cumsum(seg)])
    eye = jnp.eye(2, dtype=dt)
    back = jax.vmap(lambda t: jnp.kron(eye, _rotation(-omega * t)))(lags)
    A = jnp.einsum("kab,kbc->kac", A, back)
    J = jnp.array([[0.0, -1.0], [1.0, 0.0]], dt)
    A = A.at[0].add(-omega * jnp.kron(eye, J))
    return _generator_of(A, seg, order)


def _wave_spectrum(th, x, order, rows):
    """Rightmost non-trivial root of the co-rotating linearisation, and the largest
    distance of the structural roots from their exact values.

    Five roots are structural: 0 (the wave's phase: a rotation of the spiral about its
    axis is the same spiral drilled later) and ±iω twice (a rigid rotation of the whole
    hole and the integral's constant, the lab frame's double root s = 0 seen from the
    rotating frame). They are removed by nearest match before taking the rightmost."""
    omega = x[0]
    ev = jnp.linalg.eigvals(_corotating_generator(th, x, order, rows))
    taken = jnp.zeros(ev.shape, bool)
    worst = jnp.zeros((), ev.real.dtype)
    for target in (0.0, 1.0, 1.0, -1.0, -1.0):
        d = jnp.where(taken, jnp.inf, jnp.abs(ev - 1j * target * omega))
        k = jnp.argmin(d)
        taken = taken.at[k].set(True)
        worst = jnp.maximum(worst, d[k])
    re = jnp.where(taken, -jnp.inf, ev.real)
    return ev[jnp.argmax(re)], worst


def _saturated_residual(th, y):
    """The wave residual of ideal stabilizers (u = 1) and a saturated gauge on the
    unknowns ``y = (ω, a)`` alone: det Δ₊(iω; a) = 0 (the amplitude follows from
    |ψ| = ψ*, `_saturated`). The first continuation's system, smaller to trace and
    compile than `_wave_residual`'s, whose root it is."""
    d = jnp.linalg.det(_whirl_block(th, _unknowns(th[0], y[0], 1.0, y[1], 1.0)))
    return jnp.stack([d.real, d.imag])


def _saturated(th, y):
    """The full unknowns x of the saturated wave ``y = (ω, a)``: Â from |ψ| = ψ*."""
    x = _unknowns(th[0], y[0], 1.0, y[1], 1.0)
    return x.at[1].set(1 / _amp(_wave_rows(th, x)[2]))


def _newton(th, x, iterations, tol, residual=None):
    """Newton's method on the wave residual (default `_wave_residual`, semismooth on the
    contact rows' complementarity) from `x`, on constants: the root, whether it
    converged, and the Jacobian there."""
    residual = _wave_residual if residual is None else residual
    dt = x.dtype
    k = x.shape[0]

    def body(_, c):
        x, step, J = c
        J, r = jax.jacfwd(lambda z: (lambda v: (v, v))(residual(th, z)), has_aux=True)(x)
        step = jnp.linalg.solve(J, r)
        ok = jnp.all(jnp.isfinite(step))
        return jnp.where(ok, x - step, x), jnp.where(ok, step, jnp.inf), J

    init = (x, jnp.full((k,), jnp.inf, dt), jnp.eye(k, dtype=dt))
    x, step, J = jax.lax.fori_loop(0, iterations, body, init)
    return x, jnp.all(jnp.abs(step) <= tol * (1 + jnp.abs(x))) & jnp.all(jnp.isfinite(x)), J


def _tol(dt):
    return 0.1 * jnp.sqrt(jnp.finfo(dt).eps)


def _unknowns(params: Params, omega, amplitude, gain, fraction):
    m = params.n_nonideal
    dt = jnp.result_type(float)
    u = jnp.broadcast_to(jnp.asarray(fraction, dt), (m,))
    return jnp.concatenate([jnp.stack([jnp.asarray(omega, dt), jnp.asarray(amplitude, dt),
                                       jnp.asarray(gain, dt)]), u])


def _finish(th, x, ok, J, onset, status, order) -> RotatingWave:
    """The `RotatingWave` of a converged root x (NaN where `status` is not "spiral"):
    the implicit-function derivative (in both the parameters and the segment lengths of
    ``th``), the amplitudes, the co-rotating stability."""
    params = th[0]
    dt = x.dtype
    k = x.shape[0]
    const = jax.tree_util.tree_map(jax.lax.stop_gradient, th)
    x_safe = jnp.where(ok, x, _unknowns(params, 1.0, 1.0, 1.0, 0.5))
    J_safe = None if J is None else jnp.where(ok, J, jnp.eye(k, dtype=dt))
    x_out = implicit_root(_wave_residual, x_safe, J_safe, th)
    M = _law_and_rows(th, x_out)
    B = _whirl_block(th, x_out, M)
    rows = _wave_rows(th, x_out, B, M)
    const_rows = jax.tree_util.tree_map(jax.lax.stop_gradient, rows)
    residual = jnp.max(jnp.abs(_residual_of(const, x_safe, jax.lax.stop_gradient(B), const_rows)))
    sense = jnp.sign(x_safe[0])
    omega = jnp.abs(x_out[0])
    a = x_out[2]
    delta, F, psi, _, _ = rows
    amp = x_out[1] * _amplitude_unit(params)
    tilt = amp * _amp(psi)
    root, trivial = _wave_spectrum(const, x_safe, order, const_rows)
    good = status == 0
    nan = jnp.asarray(jnp.nan, dt)
    pick = lambda v: jnp.where(good, v, nan)
    return RotatingWave(
        eta_pi=jnp.asarray(params.eta_pi, dt), onset=onset, omega=pick(omega), pitch=pick(2 * jnp.pi / omega),
        sense=pick(sense), gauge_gain=pick(a), gauge_force=pick(a * tilt), tilt_amplitude=pick(tilt),
        direction_amplitude=pick(amp), curvature_amplitude=pick(omega * amp), spiral_radius=pick(amp / omega),
        residual=jnp.where(ok, residual, jnp.inf), converged=ok, status=status.astype(jnp.int32),
        rightmost=jnp.where(good, root, jnp.asarray(jnp.nan, root.dtype)), stable=good & (root.real < 0),
        multiplier=pick(jnp.exp(root.real * 2 * jnp.pi / jnp.abs(x_safe[0]))), trivial_residual=pick(trivial),
        stabilizer_offset=pick(amp * _amp(delta)), wall_force=pick(amp * _amp(F)),
        on_wall=good & (x_safe[3:] > 0), tilt_ratio=jnp.where(good, psi[0], jnp.asarray(jnp.nan, psi.dtype)))


def _continue(th_of, x, ok, ts, iterations, tol, residual=None):
    """Natural continuation: Newton at ``th_of(t)`` for each t of `ts`, each started
    from the previous root."""
    k = x.shape[0]

    def cont(c, t):
        x, ok, _ = c
        x, conv, J = _newton(th_of(t), x, iterations, tol, residual)
        return (x, ok & conv, J), None

    (x, ok, J), _ = jax.lax.scan(cont, (x, ok, jnp.eye(k, dtype=x.dtype)), ts)
    return x, ok, J


@functools.partial(jit, static_argnames=("steps", "iterations", "order", "clearance_steps"))
def _wave(params: Params, seg, eta_star, omega_star, *, steps, iterations, order, clearance_steps):
    dt = jnp.result_type(float)
    m = params.n_nonideal
    const = jax.tree_util.tree_map(jax.lax.stop_gradient, params)
    cseg = jax.lax.stop_gradient(seg)
    eta_star = jax.lax.stop_gradient(jnp.asarray(eta_star, dt))
    omega_star = jax.lax.stop_gradient(jnp.asarray(omega_star, dt))
    target = jnp.asarray(const.eta_pi, dt)
    tol = _tol(dt)
    R = const.clearances().astype(dt)
    ideal = _held(const)

    # the sense: which whirl the Hopf pair (ω*, a = 0) belongs to
    at_onset = (ideal._replace_unchecked(eta_pi=eta_star), cseg)
    law = _law_of(at_onset, _unknowns(ideal, omega_star, 1.0, 0.0, 1.0))
    d_fwd = jnp.linalg.det(_block_of(law, cseg, omega_star))
    d_bwd = jnp.linalg.det(_block_of(law, cseg, -omega_star))
    sense = jnp.where(jnp.abs(d_fwd) <= jnp.abs(d_bwd), 1.0, -1.0).astype(dt)
    y0 = jnp.stack([sense * omega_star, jnp.zeros((), dt)])

    # 1. the ideal stabilizers' wave, from the Hopf point down to the target ηΠ (on
    # (ω, a): the gauge saturated, the stabilizers held)
    etas = eta_star + (target - eta_star) * jnp.arange(1, steps + 1, dtype=dt) / steps
    y, ok, _ = _continue(lambda e: (ideal._replace_unchecked(eta_pi=e), cseg), y0, jnp.isfinite(eta_star), etas,
                         iterations, tol, _saturated_residual)
    x = _saturated((ideal, cseg), y)
    negative = x[2] < 0
    # 2. the clearances opened from 0 to theirs: each stabilizer either slides round
    # its wall (started from the ideal wave's force, |δ| = R = (1 − u)/u |F|) or floats
    if clearance_steps:
        _, F, _, _, _ = _wave_rows((ideal, cseg), x)
        force = x[1] * _amplitude_unit(const) * _amp(F)
        r1 = R / clearance_steps
        u1 = jnp.where(force > 0, force / (force + jnp.where(force > 0, r1, 1.0)), 0.0)
        x = jnp.concatenate([x[:3], jnp.where(R > 0, u1, 1.0)])
        taus = jnp.arange(1, clearance_steps + 1, dtype=dt) / clearance_steps
        x, ok, J = _continue(lambda t: (const._replace_unchecked(clearance=t * R), cseg), x, ok & ~negative,
                             taus, iterations, tol)
    else:  # the full system's Jacobian is formed only if the wave is differentiated
        J = None
    # a wall that pulls (u > 1: c = u/(1 − u) < 0) is not a contact either
    pulls = jnp.any((R > 0) & (x[3:] >= 1)) if m else False
    status = jnp.where(~jnp.isfinite(eta_star), 1, jnp.where(target >= eta_star, 2, jnp.where(
        negative, 4, jnp.where(~ok, 3, jnp.where(pulls | (x[2] < 0), 4, 0)))))
    return _finish((params, seg), x, ok, J, eta_star, status, order)


@functools.partial(jit, static_argnames=("n", "max_waves", "iterations", "order"))
def _waves(params: Params, seg, lo, hi, *, n, max_waves, iterations, order):
    """Every rotating wave with lo ≤ |ω| ≤ hi (both senses), at most `max_waves`.

    For fixed ω the gauge enters D₊(iω; a) only through the tilt law's factor κ =
    ηΠ e^{−iϖ} + a (ψ = F0/κ on the forward whirl), and D₊ is affine in 1/κ (the
    2 × 2 block's hole-direction row is, its rate row does not involve κ). Two
    evaluations, at a = 0 and a = 1, give it, and the gain that zeroes it,
    ``a(ω) = −B/A − ηΠ e^{−iϖ}``, in closed form. A wave is a real gain: the roots of
    Im a(ω), bracketed on a grid of `n` frequencies per sense and refined by Newton's
    method on (ω, a) (which also removes the grid's spurious sign changes at the poles
    of a(ω))."""
    dt = jnp.result_type(float)
    const = jax.tree_util.tree_map(jax.lax.stop_gradient, params)
    cseg = jax.lax.stop_gradient(seg)
    lo = jax.lax.stop_gradient(jnp.asarray(lo, dt))
    hi = jax.lax.stop_gradient(jnp.asarray(hi, dt))
    iso = _iso(const)
    law0 = _law_matrix(iso, "ideal", 0.0, None, cseg, gauge_gain=jnp.zeros((), dt))
    law1 = _law_matrix(iso, "ideal", 0.0, None, cseg, gauge_gain=jnp.ones((), dt))
    k0 = const.eta_pi * jnp.exp(-1j * const.walk)
    half = lo + (hi - lo) * jnp.arange(n, dtype=dt) / (n - 1)
    grid = jnp.stack([-half, half])  # (2, n): backward then forward whirl, |ω| increasing

    def gain(om):
        d0 = jnp.linalg.det(_block_of(law0, cseg, om))
        d1 = jnp.linalg.det(_block_of(law1, cseg, om))
        B = (d0 - d1) / (1 / k0 - 1 / (k0 + 1))
        A = d0 - B / k0
        return -B / A - k0

    a = jax.vmap(jax.vmap(gain))(grid)
    im = a.imag
    t = im[:, :-1] / (im[:, :-1] - im[:, 1:])
    crossing = (jnp.sign(im[:, :-1]) != jnp.sign(im[:, 1:])) & jnp.isfinite(t)
    om0 = grid[:, :-1] + t * (grid[:, 1:] - grid[:, :-1])
    a0 = a.real[:, :-1] + t * (a.real[:, 1:] - a.real[:, :-1])
    # physical side (Λ ≥ 0) up to the grid's interpolation error; bounded (not a pole)
    scale = jnp.abs(const.eta_pi)
    keep = crossing & (a0 > -1e-3 * scale) & (jnp.abs(a0) < 1e3 * (1 + scale))
    order_key = jnp.where(keep, om0, jnp.inf).ravel()
    idx = jnp.argsort(order_key)[:max_waves]
    used = jnp.isfinite(order_key[idx])
    ideal = _held(const)

    starts = jax.vmap(lambda om, a: _saturated((ideal, cseg), jnp.stack([om, a])))(om0.ravel()[idx], a0.ravel()[idx])
    tol = _tol(dt)
    x, conv, J = jax.vmap(lambda x0: _newton((ideal, cseg), x0, iterations, tol))(starts)
    # a pole's false bracket, or two brackets refining to one wave: keep the first
    same = jnp.abs(x[:, None, 0] - x[None, :, 0]) <= 1e-6 * (1 + jnp.abs(x[:, None, 0]))
    earlier = jnp.tril(same & (used & conv)[None, :], k=-1)
    dup = jnp.any(earlier, axis=1)
    inside = (jnp.abs(x[:, 0]) >= lo * (1 - 1e-9)) & (jnp.abs(x[:, 0]) <= hi * (1 + 1e-9))
    ok = used & conv & ~dup & inside
    status = jnp.where(~used | (used & conv & (dup | ~inside)), 5, jnp.where(~conv, 3, jnp.where(x[:, 2] < 0, 4, 0)))
    nan = jnp.full((), jnp.nan, dt)
    return jax.vmap(lambda xk, okk, Jk, sk: _finish((_held(params), seg), xk, okk, Jk, nan, sk, order))(x, ok, J, status)


def spiral_limit_cycle(params: Params, *, steps: int = 16, iterations: int = 12,
                       onset: Any = None, order: int = 48, segments: ArrayLike | None = None) -> RotatingWave:
    """The saturated spiral born at the Hopf onset, followed down to ``params.eta_pi``.

    For ideal stabilizers (every non-ideal clearance 0), no gravity (``weight`` 0)
    and no RSS force, with a tilt limit ψ* (`Params.tilt_limit`): the rotating wave
    of the module docstring, solved for (ω, a) by Newton's method on the
    forward-whirl characteristic function, continued in `steps` equal steps of ηΠ
    from the onset ηΠ* (`iterations` Newton iterations each). Returns a
    `RotatingWave` (pitch, gauge gain and force, tilt, hole-direction and curvature
    amplitudes, spiral radius, sense); its ``status`` is "above_onset" (and its
    values NaN) when ηΠ ≥ ηΠ*, "negative_gain" if the branch left the physical side
    (a < 0).

    `onset`: a `HopfPoint` of `critical_eta_pi` (``contact="ideal"``) for these
    parameters, to skip its search (e.g. inside a vmap over ηΠ only); by default it
    is computed.

    The wave's stability comes from the roots of its linearisation in the co-rotating
    frame (a linear delay equation with constant coefficients there), discretised
    like `generator_matrix` with `order` Chebyshev intervals: `rightmost`, `stable`,
    `multiplier`. They carry no derivative.

    Non-ideal stabilizers (circular clearances R̃* > 0): the ideal stabilizers' wave at
    the parameters' ηΠ is continued in the clearances, opened from 0 in `steps` equal
    steps (module docstring); on the result each stabilizer slides on its wall or
    floats (`on_wall`, `stabilizer_offset`, `wall_force`). Beyond the fold where the
    gauge lets go (a → 0) no saturated spiral exists and the continuation reports
    "not_converged"; a wall that would have to pull is "negative_gain". `onset` is
    the ideal stabilizers' Hopf point (with floating stabilizers the straight hole
    of these BHAs is stable: the spiral coexists with it).

    `segments`: the segment lengths λ as an array of `Params.segments`' shape (traced
    or not; λ_(1) = 1), instead of the static `Params.segments`: for ``jax.grad`` or
    ``jax.vmap`` over λ values (as `critical_eta_pi`'s `segments`).

    Traced values are not checked: the wave leaves gravity out whatever the weight (a
    traced clearance is continued like a concrete non-zero one).

    Jittable and vmappable over every traced parameter (ηΠ, ε, Δ, walk, flip, ψ*, the
    clearances); differentiable by the implicit function theorem at the root, so
    d(pitch)/d(walk) is one `jax.grad`. Not covered: elliptical walls, gravity, a
    steering force, planar rippling (no rotating wave: use `periodic_orbit`); the
    function refuses them. `rotating_waves` lists every wave at the parameters' ηΠ
    (ideal stabilizers), not only the branch born at the onset.
    """
    steps, iterations = _check_wave(params, steps, iterations)
    order = _check_int("order", order, 8)
    seg = _segments(params, segments)
    if onset is None:  # the branch's start only: no derivative flows through the search
        onset = critical_eta_pi(jax.tree_util.tree_map(jax.lax.stop_gradient, params), "ideal",
                                segments=None if segments is None else jax.lax.stop_gradient(seg))
    hp = onset
    return _wave(params, seg, hp.eta_pi, hp.omega, steps=steps, iterations=iterations, order=order,
                 clearance_steps=_clearance_steps(params, steps))


def spiral_branch(params: Params, fractions: Any = None, *, steps: int = 16, iterations: int = 12,
                  order: int = 48, segments: ArrayLike | None = None) -> RotatingWave:
    """The rotating-wave branch at ηΠ = `fractions` × ηΠ* (default 24 values from 0.3
    to 0.99): one onset search, then `spiral_limit_cycle` vmapped over ηΠ. Returns a
    `RotatingWave` whose fields have one value per fraction (`eta_pi` the ηΠ values),
    e.g. for `bpm_jax.plot.limit_cycle` (amplitude and pitch against ηΠ)."""
    fr = np.linspace(0.3, 0.99, 24) if fractions is None else np.asarray(fractions, dtype=float)
    if fr.ndim != 1 or fr.size == 0 or not np.all(np.isfinite(fr)) or np.any(fr <= 0):
        raise ValueError(f"fractions must be a non-empty 1-D array of positive numbers, got {fr!r}")
    _check_wave(params, steps, iterations)
    order = _check_int("order", order, 8)
    seg = _segments(params, segments)
    hp = critical_eta_pi(jax.tree_util.tree_map(jax.lax.stop_gradient, params), "ideal",
                         segments=None if segments is None else jax.lax.stop_gradient(seg))
    etas = jnp.asarray(fr, dtype=jnp.result_type(float)) * hp.eta_pi
    return jax.vmap(lambda e: spiral_limit_cycle(params._replace_unchecked(eta_pi=e), steps=steps,
                                                 iterations=iterations, onset=hp, order=order,
                                                 segments=None if segments is None else seg))(etas)


def rotating_waves(params: Params, omega_range: tuple[float, float] = (0.2, 40.0), *, n: int = 800,
                   max_waves: int = 8, iterations: int = 12, order: int = 48,
                   segments: ArrayLike | None = None) -> RotatingWave:
    """Every saturated spiral at ``params.eta_pi`` whose frequency |ω| lies in
    `omega_range` (per ℓ1), in both rotation senses: several coexist, and
    `spiral_limit_cycle` follows only the one born at the onset.

    Same assumptions as `spiral_limit_cycle` (no gravity, no RSS force, a tilt limit),
    and ideal stabilizers: it refuses a non-zero clearance (a traced one is taken as
    0). For each ω the gauge gain that makes the forward-whirl
    characteristic function vanish has a closed form (`bpm_jax._limit_cycle._waves`);
    the waves are where it is real and ≥ 0, bracketed on `n` frequencies per sense and
    refined by Newton's method. Returns a `RotatingWave` with a leading axis of
    `max_waves` slots, sorted by signed ω (``ω · sense``, backward whirl first); unused
    slots have status "empty" and NaN values; a wave whose refined gain came out
    negative is reported as "negative_gain". Each wave has its co-rotating stability
    (`stable`, `rightmost`), so the attractors are the stable ones. `onset` is NaN
    (no continuation). Jittable and vmappable; the waves' values carry the implicit
    derivative like `spiral_limit_cycle`'s.
    """
    _check_wave(params, iterations, iterations)
    if _clearance_steps(params, 1):
        raise ValueError("rotating_waves lists the waves of ideal stabilizers (every clearance 0): with a clearance "
                         "each stabilizer may slide on its wall or float, and the waves are followed from the ideal "
                         "one by spiral_limit_cycle instead")
    n = _check_int("n", n, 8)
    max_waves = _check_int("max_waves", max_waves, 1)
    iterations = _check_int("iterations", iterations, 1)
    order = _check_int("order", order, 8)
    lo, hi = (float(v) for v in omega_range)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"omega_range must be (lo, hi) with 0 < lo < hi, finite, got {omega_range!r}")
    return _waves(params, _segments(params, segments), lo, hi, n=n, max_waves=max_waves, iterations=iterations,
                  order=order)


def _segments(params: Params, segments):
    """The segment lengths the wave uses: `params`' (a constant), or a traced/array
    override of the same shape (for derivatives and vmaps over λ values), checked
    like the stability functions' `segments`."""
    if segments is None:
        return jnp.asarray(params.segments, jnp.result_type(float))
    return _segment_values(params, segments, "ideal")


def _clearance_steps(params: Params, steps):
    """Steps of the clearance continuation: none when every clearance is a concrete 0
    (ideal stabilizers), else `steps`."""
    if not params.n_nonideal:
        return 0
    c = _values(params.clearance)
    return 0 if c is not None and np.all(c == 0) else steps


def _check_wave(params: Params, steps, iterations):
    """What the rotating wave assumes, refused with the reason where it fails
    (concrete values only: traced ones pass)."""
    if not isinstance(params, Params):
        raise ValueError(f"params must be a bpm_jax.Params, got {type(params).__name__}")
    if not params.has_tilt_limit:
        raise ValueError("spiral_limit_cycle needs a tilt limit (Params(tilt_limit=ψ*)): without the bit-gauge "
                         "saturation model D has no bounded spiral below the onset")
    tl = _values(params.tilt_limit)
    if tl is not None and not (np.all(np.isfinite(tl)) and np.all(tl > 0)):
        raise ValueError(f"spiral_limit_cycle needs a finite tilt limit ψ* > 0, got {tl.tolist()!r}")
    w = _values(params.weight)
    if w is not None and np.any(w != 0):
        raise ValueError("spiral_limit_cycle needs weight = 0: gravity breaks the rotation symmetry a rotating "
                         "wave needs (its cycles are not rotating waves)")
    if params.n_nonideal and params.has_ellipse:
        raise ValueError("spiral_limit_cycle needs circular clearances: an elliptical wall breaks the rotation "
                         "symmetry a rotating wave needs (use periodic_orbit)")
    steps = _check_int("steps", steps, 1)
    iterations = _check_int("iterations", iterations, 1)
    return steps, iterations
