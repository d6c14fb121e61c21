"""Linear stability of the closed steering loop (`bpm_jax._control`).

A `PIDHold` controller acting every step on the hole direction measured at the
sensor offset ``d`` behind the bit is, in the continuous-time limit (h → 0), the
feedback

``F(ξ) = −K_p e(ξ − d) − K_i z(ξ) − K_d e'(ξ − d)``,  ``z' = e(ξ − d)``,

with ``e`` the hole-direction perturbation Θ0 (the target is the reference, so it
drops out of the perturbation equations) and diagonal gain matrices. The RSS
force enters the linearised bit law of the open loop (`bpm_jax._stability`) through
the BHA statics exactly as the chords and the bit direction do (`_linear_law`'s
`rss_force`), so with the law ``(dθ0/dξ, Θ0) = L_c ⟨Θ⟩ + L_w θ0 + L_F F`` and
``Θ0 = v e^{sξ}``, ``θ0 = w e^{sξ}``, ``z = ζ e^{sξ}`` the loop's characteristic
matrix is the open loop's ``Δ(s)`` (`characteristic_matrix`) bordered by the
feedback and the integrator:

``[Δ(s) + L_F G(s) v-columns,  L_F K_i;  −e^{−sd} I,  s I]``,
``G(s) = (K_p + s K_d) e^{−sd}``,

a 6 × 6 matrix on ``(v, w, ζ)`` whose roots are the loop's characteristic
exponents. The spectral abscissa comes from the Chebyshev pseudospectral
discretisation of the loop's generator (`closed_loop_generator`; the open loop's
`generator_matrix` with the state ``(θ0, Y, z)``, ``Y = ∫Θ0``, on the history
interval [−max(s̃_n, d), 0], the delayed measurement ``Y'(ξ − d)`` the derivative
of the interpolant there).

**A neutral loop.** The hole direction responds to the RSS force without lag (the
force changes the bit force, hence the bit's direction of propagation, at once):
``Θ0 = … + C_F F`` with the direct feed-through ``C_F = ∂Θ0/∂F`` (for the
benchmark BHA with ηΠ = 0.5, 1.89 I). Proportional feedback on the delayed
direction therefore makes ``Θ0(ξ) + C_F K_p Θ0(ξ − d)`` the loop's difference
part: a neutral delay equation, with a chain of roots whose real parts tend to
``ln ρ(C_F K_p)/d`` (`ρ` the spectral radius). The loop can only be stable with
``ρ(C_F K_p) < 1`` however well the rest is tuned (a gain limit set by the sensor
offset's delay and the bit's steering response), and the abscissa reported is the
larger of the rightmost root the generator resolves and that bound. Derivative
action on the delayed direction is worse: ``s e^{−sd}`` terms give roots of
arbitrarily large real part in the continuous-time limit, so the abscissa, the
roots and the onset refuse ``kd ≠ 0`` (the sampled controller of a rollout
is another matter; `closed_loop_matrix` takes any kd).

Limits of the analysis: the controller acts every step (no survey sampling; a
controller with a `survey_interval` is refused), without noise, and inside the
actuator's limits (they do not enter a linear analysis). The rigid rotation
root s = 0 of the open loop is moved by the controller; the generator keeps the
structural zero of ``Y + const``, which the abscissa excludes (|s| ≤ 1e-5), as the
open loop's does.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._compile import jit
from ._control import PIDHold
from ._implicit import implicit_root
from ._options import _check_int
from ._params import Params, _values
from ._stability import (
    _chebyshev,
    _check_contact,
    _check_range,
    _crossing_index,
    _dde_matrices,
    _delta,
    _linear_law,
    _segment_values,
    _tangent_for,
)

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._typing import ArrayLike, Contact


__all__ = ["closed_loop_matrix", "closed_loop_generator", "closed_loop_abscissa", "closed_loop_roots",
           "closed_loop_critical_eta_pi", "ClosedLoopOnset"]


def _check_controller(controller):
    if not isinstance(controller, PIDHold):
        raise ValueError(f"the closed-loop analysis needs a linear bpm_jax.PIDHold controller, got {controller!r}")
    if controller.sensor.survey_interval is not None:
        raise ValueError("the closed-loop analysis models a controller acting every step (the continuous-time "
                         "limit); this one samples at survey_interval = "
                         f"{controller.sensor.survey_interval!r}: give a PIDHold with survey_interval=None")


def _check_no_kd(controller):
    kd = _values(controller.kd)
    if kd is not None and np.any(kd != 0):
        raise ValueError("kd ≠ 0: with derivative action on the delayed hole direction, which responds to the force "
                         "without lag, the continuous-time loop has roots of arbitrarily large real part (module "
                         "docstring); the abscissa and onset need kd = 0 (closed_loop_matrix takes any kd)")


def _gains(controller, dt):
    return tuple(jnp.diag(jnp.broadcast_to(jnp.asarray(g, dt), (2,))) for g in
                 (controller.kp, controller.ki, controller.kd))


def _loop_law(params, contact, inclination, tangent, segments=None):
    """The open loop's law matrix with the RSS columns: ``L`` (4, 2n + 4) on
    (chords, w, F) (`bpm_jax._stability._law_matrix` plus `_linear_law`'s force)."""
    n = params.n_stabilizers
    dt = jnp.result_type(float)

    def f(z):
        rate, direction = _linear_law(params, z[:2 * n].reshape(n, 2), z[2 * n:2 * n + 2], contact, inclination,
                                      tangent, segments, rss_force=z[2 * n + 2:])
        return jnp.concatenate([rate, direction])

    return jax.jacfwd(f)(jnp.zeros(2 * n + 4, dt))


def _closed_delta(law, segments, gains, d, s):
    """The loop's characteristic matrix (6, 6) on (v, w, ζ) (module docstring)."""
    n2 = law.shape[1] - 2
    open_law, LF = law[:, :n2], law[:, n2:]
    D = _delta(open_law, segments, s)
    s = jnp.asarray(s, D.dtype)
    Kp, Ki, Kd = (k.astype(D.dtype) for k in gains)
    lag = jnp.exp(-s * d)
    G = (Kp + s * Kd) * lag
    LFc = LF.astype(D.dtype)
    v_cols = D[:, :2] + LFc @ G
    top = jnp.concatenate([v_cols, D[:, 2:], LFc @ Ki], axis=1)
    eye = jnp.eye(2, dtype=D.dtype)
    bottom = jnp.concatenate([-lag * eye, jnp.zeros((2, 2), D.dtype), s * eye], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def _closed_generator(law, segments, gains, d, order):
    """The pseudospectral generator (6 (order + 1))² of the loop (module docstring)."""
    n2 = law.shape[1] - 2
    A = _dde_matrices(law[:, :n2], segments)  # (n+1, 4, 4) on x = (θ0, Y)
    B = law[:, n2:]  # (4, 2): the force's rates
    dt = A.dtype
    seg = jnp.asarray(segments, dt)
    lags = jnp.concatenate([jnp.zeros(1, dt), jnp.cumsum(seg)])
    d = jnp.asarray(d, dt)
    tau = jnp.maximum(lags[-1], d)
    _, Dm, L = _chebyshev(order, tau, jnp.concatenate([lags, d[None]]))
    Ls, Ld = L[:-1], L[-1]
    M1 = order + 1
    Kp, Ki, Kd = (k.astype(dt) for k in gains)
    LdD = Ld @ Dm  # the delayed Y' (measurement) from the nodes of Y
    LdDD = LdD @ Dm
    top = jnp.zeros((6, M1, 6), dt)
    top = top.at[:4, :, :4].set(jnp.einsum("kab,kj->ajb", A, Ls))
    # F = −Kp Y'(−d) − Kd Y''(−d) − Ki z(0)
    fY = -(jnp.einsum("j,ab->jab", LdD, Kp) + jnp.einsum("j,ab->jab", LdDD, Kd))  # (M1, 2, 2)
    top = top.at[:4, :, 2:4].add(jnp.einsum("af,jfb->ajb", B, fY))
    top = top.at[:4, 0, 4:].add(-B @ Ki)
    top = top.at[4:, :, 2:4].set(jnp.einsum("j,ab->ajb", LdD, jnp.eye(2, dtype=dt)))
    rest = jnp.kron(Dm[1:], jnp.eye(6, dtype=dt))
    return jnp.concatenate([top.reshape(6, -1), rest], axis=0)


def _prepare(params, controller, contact, inclination, rss_force, tangent, segments):
    if not isinstance(params, Params):
        raise ValueError(f"params must be a bpm_jax.Params, got {type(params).__name__}")
    _check_contact(contact)
    _check_controller(controller)
    segs = None if segments is None else _segment_values(params, segments, contact)
    tangent = _tangent_for(params, contact, rss_force, inclination, tangent)
    return segs, tangent


def closed_loop_matrix(params: Params, controller: PIDHold, s: ArrayLike, contact: Contact = "ideal",
                       inclination: ArrayLike = 0.0, rss_force: ArrayLike | None = None,
                       tangent: ArrayLike | None = None, *, segments: ArrayLike | None = None) -> jax.Array:
    """The closed loop's characteristic matrix ``Δ_cl(s)`` (6 × 6 complex) on
    ``(v2, v3, w2, w3, ζ2, ζ3)``: ``det Δ_cl(s) = 0`` at its roots (module
    docstring). `controller` is a `PIDHold` acting every step (its sensor offset
    is the delay d; its target, noise and actuator do not enter); the other
    arguments as for `characteristic_matrix`. Differentiable in the gains and
    every parameter."""
    segs, tangent = _prepare(params, controller, contact, inclination, rss_force, tangent, segments)
    return _matrix_jit(params, controller, s, contact, inclination, tangent, segs)


@functools.partial(jit, static_argnames=("contact",))
def _matrix_jit(params, controller, s, contact, inclination, tangent, segs):
    dt = jnp.result_type(float)
    law = _loop_law(params, contact, inclination, tangent, segs)
    segv = params.segments if segs is None else segs
    return _closed_delta(law, segv, _gains(controller, dt), controller.sensor.offset, s)


def closed_loop_generator(params: Params, controller: PIDHold, contact: Contact = "ideal", *,
                          inclination: ArrayLike = 0.0, tangent: ArrayLike | None = None, order: int = 48,
                          rss_force: ArrayLike | None = None, segments: ArrayLike | None = None) -> jax.Array:
    """The loop's generator: the open loop's `generator_matrix` with the integrator
    state and the delayed feedback, a real ``(6 (order + 1))²`` matrix whose
    eigenvalues approximate the rightmost roots of `closed_loop_matrix`."""
    segs, tangent = _prepare(params, controller, contact, inclination, rss_force, tangent, segments)
    _check_no_kd(controller)
    return _generator_jit(params, controller, contact, inclination, tangent, segs, _check_int("order", order, 4))


@functools.partial(jit, static_argnames=("contact", "order"))
def _generator_jit(params, controller, contact, inclination, tangent, segs, order):
    dt = jnp.result_type(float)
    law = _loop_law(params, contact, inclination, tangent, segs)
    segv = params.segments if segs is None else segs
    return _closed_generator(law, segv, _gains(controller, dt), controller.sensor.offset, order)


def closed_loop_abscissa(params: Params, controller: PIDHold, contact: Contact = "ideal", *,
                         inclination: ArrayLike = 0.0, order: int = 48, rss_force: ArrayLike | None = None,
                         segments: ArrayLike | None = None) -> jax.Array:
    """The loop's spectral abscissa: the largest real part of the non-zero
    eigenvalues of `closed_loop_generator` (negative: the loop is linearly
    stable; per unit ℓ1). Jittable, vmappable and differentiable in the gains
    and parameters (the derivative of a simple rightmost eigenvalue), e.g. for
    tuning a controller by gradient."""
    segs, tangent = _prepare(params, controller, contact, inclination, rss_force, None, segments)
    _check_no_kd(controller)
    return _abscissa_jit(params, controller, contact, inclination, tangent, segs, _check_int("order", order, 4))[0]


@functools.partial(jit, static_argnames=("contact", "order"))
def _abscissa_jit(params, controller, contact, inclination, tangent, segs, order):
    dt = jnp.result_type(float)
    law = _loop_law(params, contact, inclination, tangent, segs)
    segv = params.segments if segs is None else segs
    return _loop_abscissa(law, segv, _gains(controller, dt), controller.sensor.offset, order)


def _essential_bound(law, gains, d):
    """``ln ρ(C_F K_p)/d``: the vertical line the loop's neutral chain of roots
    approaches (``−inf`` for ``K_p = 0``), `C_F` the direct feed-through ∂Θ0/∂F."""
    C = law[2:, -2:]
    mu = jnp.linalg.eigvals(C @ gains[0].astype(C.dtype))
    r2 = mu.real ** 2 + mu.imag ** 2
    rho2 = jnp.max(r2)
    tiny = jnp.finfo(C.dtype).tiny
    return jnp.where(rho2 > tiny, 0.5 * jnp.log(jnp.where(rho2 > tiny, rho2, 1.0)) / d, -jnp.inf)


# the forward-whirl basis e₊ = (1, −i)/√2 of each lateral pair of (v, w, ζ)
_E6 = np.kron(np.eye(3), np.array([[1.0], [-1j]]) / np.sqrt(2))


def _loop_abscissa(law, segments, gains, d, order, iterations=12):
    """The loop's spectral abscissa and |Im| there: the generator's rightmost
    non-zero eigenvalue refined by Newton's method on ``det Δ_cl`` (on constants),
    with the root's implicit-function derivative (the eigenvalue derivative of the
    non-normal generator is inaccurate, ~10⁻³ relative), and at least the neutral
    chain's `_essential_bound`."""
    ev = jnp.linalg.eigvals(_closed_generator(law, segments, gains, d, order))
    re = jnp.where(jnp.abs(ev) > 1e-5, ev.real, -jnp.inf)
    s0 = jax.lax.stop_gradient(ev[jnp.argmax(re)])
    s0 = s0.real + 1j * jnp.abs(s0.imag)
    theta = (law, segments, gains)
    const = jax.tree_util.tree_map(jax.lax.stop_gradient, theta)
    E = jnp.asarray(_E6, jnp.result_type(law.dtype, complex))
    # an isotropic loop (no gravity term, equal gains in both planes) has every root
    # double in det Δ_cl (a singular Newton system): there the forward-whirl block is
    # used, whose roots are simple (as `bpm_jax._stability._hopf_values` does)
    Dc = _closed_delta(law, segments, gains, d, s0)
    iso = jnp.max(jnp.abs(E.T @ Dc @ E)) <= 1e-10 * jnp.max(jnp.abs(Dc))

    def residual(th, x):
        E = jnp.asarray(_E6, jnp.result_type(th[0].dtype, complex))  # no closed-over array
        Dx = _closed_delta(th[0], th[1], th[2], d, x[0] + 1j * x[1])
        det = jnp.where(th[3] > 0.5, jnp.linalg.det(E.conj().T @ Dx @ E), jnp.linalg.det(Dx))
        return jnp.stack([det.real, det.imag])

    iso = iso.astype(law.dtype)  # a float leaf: implicit_root's inputs carry tangents
    theta = theta + (iso,)
    const = const + (iso,)

    def solve(x0):
        def newton(_, c):
            x, _ = c
            J = jax.jacfwd(lambda x: residual(const, x))(x)
            step = jnp.linalg.solve(J, residual(const, x))
            ok = jnp.all(jnp.isfinite(step))
            return jnp.where(ok, x - step, x), J

        x, J = jax.lax.fori_loop(0, iterations, newton, (x0, jnp.eye(2, dtype=x0.dtype)))
        good = (jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(J))
                & (jnp.abs((x[0] - x0[0]) + 1j * (x[1] - x0[1])) < 0.1 * (1 + jnp.abs(s0))))
        return x, J, good

    # the pair's forward-whirl root is at +ω or −ω: Newton from both, keeping the one
    # that stays nearest its start. With walk the forward and backward whirls differ,
    # and from the start that is not a root of the forward block Newton converges to
    # a neighbouring root of that block (another pair, ~0.2 away on the benchmark),
    # which a loose tolerance alone accepted
    x0 = jnp.stack([s0.real, s0.imag])
    starts = jnp.stack([x0, x0 * jnp.asarray([1.0, -1.0], x0.dtype)])
    xs, Js, goods = jax.vmap(solve)(starts)
    k = jnp.argmin(jnp.where(goods, jnp.sum((xs - starts) ** 2, axis=1), jnp.inf))
    x, J, good = xs[k], Js[k], goods[k]
    x = jnp.where(good, x, x0)
    J = jnp.where(good, J, jnp.eye(2, dtype=x0.dtype))
    x = jnp.where(good, implicit_root(residual, x, J, theta), x)
    bound = _essential_bound(law, gains, d)
    return jnp.maximum(x[0], bound), jnp.where(x[0] >= bound, jnp.abs(x[1]), jnp.nan)


def closed_loop_roots(params: Params, controller: PIDHold, contact: Contact = "ideal", *, n_roots: int = 6,
                      inclination: ArrayLike = 0.0, order: int = 48, iterations: int = 30,
                      rss_force: ArrayLike | None = None) -> np.ndarray:
    """The loop's rightmost non-zero characteristic roots (host-side helper): the
    generator's eigenvalues refined by Newton's method on ``det Δ_cl(s)``, kept
    when converged (smallest singular value of Δ_cl below 1e-9 of the largest),
    distinct, sorted by real part (rightmost first)."""
    segs, tangent = _prepare(params, controller, contact, inclination, rss_force, None, None)
    _check_no_kd(controller)
    with jax.enable_x64(True):
        ev = np.asarray(jnp.linalg.eigvals(_generator_jit(params, controller, contact, inclination, tangent, segs,
                                                          _check_int("order", order, 4))))
        ev = ev[np.isfinite(ev) & (np.abs(ev) > 1e-5)]
        ev = ev[np.argsort(-ev.real)][: 4 * n_roots]
        roots, ok = _newton(params, controller, jnp.asarray(ev), contact, inclination, tangent, segs,
                            _check_int("iterations", iterations, 1))
    roots, ok = np.asarray(roots), np.asarray(ok)
    roots = roots[ok & (np.abs(roots) > 1e-6)]
    roots = roots[np.lexsort((-roots.imag, -np.round(roots.real, 9)))]
    kept: list[complex] = []
    for r in roots:
        if not any(abs(r - u) < 1e-7 * max(1.0, abs(r)) for u in kept):
            kept.append(r)
    return np.array(kept[:n_roots], dtype=complex)


@functools.partial(jit, static_argnames=("contact", "iterations"))
def _newton(params, controller, starts, contact, inclination, tangent, segs, iterations):
    f = lambda s: jnp.linalg.det(_matrix_jit(params, controller, s, contact, inclination, tangent, segs))
    df = jax.grad(f, holomorphic=True)
    d2f = jax.grad(df, holomorphic=True)

    def update(_, s):
        # Schröder's step (Newton on f/f'), quadratic at roots of any multiplicity: with
        # walk and flip zero both planes have the same roots, so every root of det Δ_cl is
        # double, where plain Newton converges only linearly and whether 30 steps reach
        # the acceptance test depended on rounding (a real root was lost that way)
        v, d1, d2 = f(s), df(s), d2f(s)
        den = d1 * d1 - v * d2
        ok = jnp.isfinite(den) & (den != 0)
        return jnp.where(ok, s - v * d1 / jnp.where(ok, den, 1.0), s)

    def one(s0):
        s = jax.lax.fori_loop(0, iterations, update, s0)
        sv = jnp.linalg.svd(_matrix_jit(params, controller, s, contact, inclination, tangent, segs),
                            compute_uv=False)
        return s, jnp.isfinite(s) & (sv[-1] <= 1e-9 * sv[0]) & (jnp.abs(s - s0) < 0.5 * (1 + jnp.abs(s0)))

    return jax.vmap(one)(starts)


class ClosedLoopOnset(NamedTuple):
    """The closed loop's onset: the largest ηΠ* at which the loop loses stability
    as ηΠ decreases (NaN without one in the range).

    - `eta_pi`: ηΠ*; `omega`: |Im| of the rightmost root there (0 for a real
      crossing), per unit ℓ1;
    - `has_onset`: whether the scan found a sign change of the abscissa;
    - `grid`, `abscissa`: the scan's ηΠ values and the loop's spectral abscissa at
      each.
    """

    eta_pi: jax.Array
    omega: jax.Array
    has_onset: jax.Array
    grid: jax.Array
    abscissa: jax.Array


def closed_loop_critical_eta_pi(params: Params, controller: PIDHold, contact: Contact = "ideal", *,
                                inclination: ArrayLike = 0.0, eta_pi_range: tuple[float, float] = (0.02, 2.0),
                                n: int = 24, order: int = 32, bisections: int = 40) -> ClosedLoopOnset:
    """The loop's onset ηΠ* (`ClosedLoopOnset`), the closed-loop counterpart of
    `critical_eta_pi` (``"ideal"`` or ``"free"`` contact): the loop's spectral
    abscissa (`closed_loop_abscissa`) on `n` log-spaced ηΠ in `eta_pi_range`, the
    largest interval where it changes sign from + (below) to − (above), then
    `bisections` bisection steps on the abscissa there. Jittable and vmappable
    (over the gains, e.g.); the derivative of ηΠ* is the implicit function's of
    ``abscissa(ηΠ*) = 0``. The ηΠ of `params` is ignored."""
    if contact == "steady":
        raise ValueError('closed_loop_critical_eta_pi supports contact="ideal" or "free"')
    segs, _ = _prepare(params, controller, contact, inclination, None, None, None)
    _check_no_kd(controller)
    _check_range(eta_pi_range)
    dt = jnp.result_type(float)
    return _onset_jit(params, controller, jnp.asarray(inclination, dt), jnp.asarray(eta_pi_range, dt),
                      contact=contact, n=_check_int("n", n, 2), order=_check_int("order", order, 4),
                      bisections=_check_int("bisections", bisections, 1))


def _abscissa_at(theta, contact, order, eta):
    params, controller, inclination = theta
    p = params._replace_unchecked(eta_pi=eta)
    law = _loop_law(p, contact, inclination, None)
    return _loop_abscissa(law, params.segments, _gains(controller, law.dtype), controller.sensor.offset, order)


@functools.partial(jit, static_argnames=("contact", "n", "order", "bisections"))
def _onset_jit(params, controller, inclination, eta_range, *, contact, n, order, bisections):
    theta = (params, controller, inclination)
    const = jax.tree_util.tree_map(jax.lax.stop_gradient, theta)
    absc = lambda eta: _abscissa_at(const, contact, order, eta)
    lo, hi = eta_range[0], eta_range[1]
    grid = lo * (hi / lo) ** (jnp.arange(n, dtype=eta_range.dtype) / (n - 1))
    a, _ = jax.vmap(absc)(grid)
    found, j = _crossing_index(a, True)

    def bisect(_, br):
        a_lo, b_hi = br
        mid = jnp.sqrt(a_lo * b_hi)
        unstable = absc(mid)[0] > 0
        return jnp.where(unstable, mid, a_lo), jnp.where(unstable, b_hi, mid)

    e_lo, e_hi = jax.lax.fori_loop(0, bisections, bisect, (grid[j], grid[j + 1]))
    eta = jnp.sqrt(e_lo * e_hi)
    _, omega = absc(eta)
    # ηΠ*'s derivative: the implicit function of abscissa(θ, ηΠ) = 0
    res = lambda th, x: _abscissa_at(th, contact, order, x[0])[0][None]
    jac = jax.jacfwd(lambda x: res(const, x))(eta[None])
    x = implicit_root(res, eta[None], jac, theta)[0]
    nan = jnp.asarray(jnp.nan, eta.dtype)
    return ClosedLoopOnset(jnp.where(found, x, nan), jnp.where(found, omega, nan), found, grid, a)

