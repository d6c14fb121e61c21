"""Linear stability of the borehole model for a fixed contact set.

With the contact set fixed the model is a linear delay equation whose delays are
window means over the BHA segments. Inserting ``Θ0 = v e^{sξ}``, ``θ0 = w e^{sξ}``
(``v, w`` complex 2-vectors, ``s`` per unit ℓ1) gives exactly

``⟨Θ⟩_(k) = φ_k(s) v e^{sξ}``,  ``φ_k(s) = (e^{−s s̃_{k−1}} − e^{−s s̃_k}) / (s λ_(k))``,

so ``g_k = φ_k v − w`` and the bit law yields a 4 × 4 characteristic matrix
``Δ(s)`` (`characteristic_matrix`); its roots are the characteristic exponents.

- ``contact="ideal"``: every non-ideal stabilizer held at the hole centre (R̃* = 0);
- ``contact="free"``: they float (zero force), the BHA acts as if it had only the
  last stabilizer plus the RSS.
- ``contact="steady"``: about the constant-curvature state a constant RSS force
  leads to (`bpm_jax.steady_state`); the contact force perturbation is the contact
  solve's implicit tangent there (radially held, sliding along the curved wall).
  With a tilt limit (`Params.tilt_limit`) whose steady tilt sits on the limit, the
  bit-gauge row is linearised the same way (the tilt held on the circle |ψ| = ψ*,
  free to turn along it); `StabilityResult.active` says which rows are active.

For ``"ideal"`` and ``"free"`` the reference is the straight hole, where the tilt is
zero, so a tilt limit never acts there.

Gravity is linearised about `inclination` (its factor sin⟨Θ⟩_(1) becomes
cos(inclination) times the plane-2 chord perturbation). ``s = 0`` is always a root
(a rigid rotation of the whole hole); it is reported and excluded from stability.

**Onsets.** The onset ηΠ* is the largest ηΠ at which stability is lost as ηΠ
decreases (stable just above it, unstable just below). `critical_eta_pi` finds it
without a starting guess: the spectral abscissa (the largest real part of the
non-zero eigenvalues of the pseudospectral generator, `generator_matrix`) is
evaluated on a log-spaced ηΠ grid in batched rounds of a jitted loop; the largest
interval where it changes sign from + (below) to − (above) is narrowed by two more
batched rounds of the same loop; Newton's method on ``det Δ(iω; ηΠ) = 0`` refines
the crossing; and the result is accepted only if Newton converged, ηΠ* > 0, it lies in the bracket, the
root pair is the rightmost one there (no other non-zero eigenvalue to its right)
and it crosses the right way (``Re dS/dηΠ < 0``). Otherwise ηΠ* is NaN and
`HopfPoint.status` says why. The derivative of ηΠ* is that of the implicit function
(`bpm_jax._implicit.implicit_root`), so ``grad`` and ``jacfwd`` give
d ηΠ*/d(parameters).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._bha import bha_statics, contact_compliance
from ._bit import bit_rate, hole_direction
from ._compile import jit
from ._implicit import implicit_root
from ._options import _check_int
from ._params import LEAF_NAMES, PER_STABILIZER, Params, _values
from ._steady import check_steady_options, steady_state
from ._step import _solve_walls, static_contact
from .kinematics import as_kinematics

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._profile import ClearanceProfile
    from ._typing import ArrayLike, Contact, KinematicsLike, RssLike


__all__ = ["contact_tangent", "characteristic_matrix", "generator_matrix", "linear_boundaries", "stability_boundary",
           "StabilityBoundary", "linear_stability", "critical_eta_pi", "StabilityResult", "HopfPoint",
           "HOPF_STATUS", "onset_curve", "OnsetCurve"]

_CONTACTS = ("ideal", "free", "steady")

#: Meaning of `HopfPoint.status` (an integer index into this tuple).
HOPF_STATUS = (
    "onset",  # a validated onset: ηΠ* > 0, converged, the rightmost pair, losing stability as ηΠ decreases
    "no_onset",  # the spectral abscissa does not lose stability anywhere in eta_pi_range
    "not_converged",  # Newton did not converge from the bracket (or from `guess`)
    "not_rightmost",  # converged to a root that is not the rightmost pair (or outside the bracket)
    "wrong_direction",  # the crossing gains stability as ηΠ decreases
    "nonpositive",  # converged to ηΠ ≤ 0 (not physical)
)


def _check_contact(contact, kinematics="angles", contact_smoothing=None, clearance_profile=None):
    """The contact linearisation, and `simulate`'s options: accepted where the linear
    analysis is the same, refused with the reason where it has none."""
    if contact not in _CONTACTS:
        raise ValueError(f"contact must be one of {_CONTACTS}, got {contact!r}")
    what = "the linear stability analysis"
    check_steady_options(clearance_profile, "angles", what)
    if contact == "steady":  # about steady_state's arc, computed in the lateral model
        check_steady_options(None, kinematics, what + ' with contact="steady"')
    else:  # about a straight hole both kinematics linearise to the same equations
        as_kinematics(kinematics)
    if contact_smoothing is not None:
        raise ValueError(f"{what} linearises the exact (Signorini) contact law; contact_smoothing regularises "
                         "the rollout for gradients and has no linear analysis here: leave it out")




def _steady_linearisation(params: Params, rss_force, inclination=0.0):
    """Contact tangent ``∂F/∂q`` over every contact row at the steady state of the
    constant `rss_force`, and which rows are active (on the wall / saturated).

    The rows are the non-ideal stabilizers, then the bit gauge when `params` has a
    tilt limit (`bpm_jax._step.static_contact`): the offsets ``q`` are those the
    rows would have without any row force (the stabilizer offsets δ and the tilt ψ).
    """
    ss = steady_state(params, rss_force, inclination)
    dt = ss.contact_force.dtype
    gauge = params.has_tilt_limit
    C, walls = static_contact(params, dt, gauge)
    F, off = ss.contact_force, ss.stabilizer_offset
    if gauge:  # the solver's gauge variable is F_g = −G; its "offset" is the tilt ψ
        F = jnp.concatenate([F, -ss.gauge_force[None, :]], axis=0)
        off = jnp.concatenate([off, ss.bit_tilt[None, :]], axis=0)
    q = off - jnp.einsum("ijab,jb->ia", C, F)
    # F already solves the problem for q: with no sweeps the solver returns it (one
    # row: its closed form) and its tangent rule linearises there
    T = jax.jacfwd(lambda q: _solve_walls(q, C, walls, F, 0, 0))(q)
    active = (jnp.sum(F * F, axis=-1) > 0) | walls.pinned()
    return T, active


def contact_tangent(params: Params, rss_force: ArrayLike, inclination: ArrayLike = 0.0) -> jax.Array:
    """Tangent ``∂F/∂q`` of the contact forces at the steady state that the constant
    `rss_force` leads to, from the contact solve's implicit JVP: on the wall it holds
    the stabilizer radially and lets it slide with the wall curvature's tangential
    stiffness; a floating stabilizer has zero tangent.

    Shape ``(mt, 2, mt, 2)``: the ``m = n − 1`` non-ideal stabilizers, then (when
    `params` has a tilt limit) the bit gauge, whose row is the tilt ψ held on the
    circle |ψ| = ψ* when the steady tilt is saturated (zero tangent otherwise).
    """
    dt = params.dtype
    return _steady_linearisation_jit(params, jnp.asarray(rss_force, dt), jnp.asarray(inclination, dt))[0]


def _segment_values(params, segments, contact):
    """The segment lengths to use: the static ones, or a traced/array override of
    the same length (for vmaps and derivatives over λ values)."""
    if segments is None:
        return params.segments
    if contact == "steady":
        raise ValueError('segments= overrides work with contact="ideal" or "free" (the steady state needs static '
                         'segments: rebuild Params instead)')
    seg = jnp.asarray(segments, dtype=jnp.result_type(float))
    if seg.shape != (params.n_stabilizers,):
        raise ValueError(f"segments must have shape ({params.n_stabilizers},), got {seg.shape}")
    v = _values(segments)
    if v is not None and (abs(v[0] - 1.0) > 1e-12 or np.any(v <= 0) or not np.all(np.isfinite(v))):
        raise ValueError(f"segments {v.tolist()} must be finite, > 0, with λ_(1) = 1")
    return seg


def _tangent_for(params, contact, rss, inclination, tangent=None):
    if contact != "steady" or tangent is not None:
        return tangent
    if rss is None:
        raise ValueError('contact="steady" needs rss_force (the constant RSS force of the steady state)')
    return contact_tangent(params, rss, inclination)


def characteristic_matrix(params: Params, s: ArrayLike, contact: Contact = "ideal", inclination: ArrayLike = 0.0,
                          rss_force: ArrayLike | None = None,
                          tangent: ArrayLike | None = None, *, segments: ArrayLike | None = None) -> jax.Array:
    """``Δ(s)`` (4 × 4 complex) acting on ``(v2, v3, w2, w3)``; ``det Δ(s) = 0`` at roots.

    For ``contact="steady"`` give the constant `rss_force` (or a precomputed
    `tangent` from `contact_tangent`). `segments` optionally overrides the values
    of ``params.segments`` (same length, λ_(1) = 1) with an array that may be
    traced, so the linear analysis vmaps and differentiates over λ values
    (ideal and free contact).
    """
    _check_contact(contact)
    segs = _segment_values(params, segments, contact)
    tangent = _tangent_for(params, contact, rss_force, inclination, tangent)
    return _characteristic_jit(params, s, contact, inclination, tangent, None if segments is None else segs)


@functools.partial(jit, static_argnames=("contact",))
def _characteristic_jit(params, s, contact, inclination, tangent, segs):
    law = _law_matrix(params, contact, inclination, tangent, segs)
    return _delta(law, params.segments if segs is None else segs, s)


def _law_matrix(params, contact, inclination, tangent, segments=None, gauge_gain=None, wall_fraction=None):
    """The linearised bit law as one real matrix ``L`` (4, 2n + 2): ``(dθ0/dξ, Θ0) =
    L (chords, w)`` (`_linear_law` is linear, so this is exact and its complex
    extension is the same matrix)."""
    n = params.n_stabilizers
    dt = jnp.result_type(float)

    def f(z):
        rate, direction = _linear_law(params, z[:2 * n].reshape(n, 2), z[2 * n:], contact, inclination, tangent,
                                      segments, gauge_gain, wall_fraction)
        return jnp.concatenate([rate, direction])

    return jax.jacfwd(f)(jnp.zeros(2 * n + 2, dt))


def _delta(law, segments, s):
    """``Δ(s)`` from the law matrix: columns (v2, v3, w2, w3) of
    ``[s w − rate; v − Θ0]`` with chords ``φ_k(s) v``."""
    n = law.shape[1] // 2 - 1
    seg = jnp.asarray(segments, dtype=law.dtype)
    sk = jnp.concatenate([jnp.zeros(1, seg.dtype), jnp.cumsum(seg)])
    s = jnp.asarray(s, dtype=jnp.result_type(law.dtype, complex))
    small = jnp.abs(s) < 1e-12
    s_safe = jnp.where(small, 1.0, s)
    phi = jnp.where(small, 1.0, (jnp.exp(-s_safe * sk[:-1]) - jnp.exp(-s_safe * sk[1:])) / (s_safe * seg))
    Lc = law[:, :2 * n].reshape(4, n, 2)
    Lw = law[:, 2 * n:]
    P = jnp.einsum("k,akb->ab", phi, Lc)  # (4, 2): the response to v
    eye = jnp.eye(2, dtype=s.dtype)
    top = jnp.concatenate([-P[:2], s * eye - Lw[:2]], axis=1)
    bottom = jnp.concatenate([eye - P[2:], -Lw[2:]], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def _linear_law(params, chords, w, contact, inclination, tangent, segments=None, gauge_gain=None, wall_fraction=None,
                rss_force=None, with_rows=False):
    """Linearised bit law for chord-mean perturbations `chords` (n, 2) and bit
    perturbation `w` (2,): returns (dθ0/dξ, Θ0), both linear in the inputs.

    The contact rows respond to the offsets they would have without row forces
    (stabilizer offsets δ, then the tilt ψ for a tilt-limit row): held at the
    centre (``"ideal"``), force-free (``"free"``), or through the steady contact
    `tangent` (``"steady"``, `contact_tangent`).

    `gauge_gain` a (`bpm_jax._limit_cycle`): a saturated gauge whose reaction is the
    constant gain G = aψ, so the cutters' law is ``(ηΠ R(−ϖ) + a) ψ = F0``; ``None``
    (default) is the law without it. `wall_fraction` u (m,) (with ``"ideal"``): each
    non-ideal stabilizer's wall reaction is the constant gain ``F_j = −c_j δ_j``,
    ``c_j = u_j/(1 − u_j)`` (a stabilizer sliding round a circular wall on a rotating
    wave), written ``(1 − u_j) F_j = −u_j δ_j`` so that u = 0 floats and u = 1 holds
    it at the centre (the ideal law).

    `with_rows`: also return the contact rows, ``(δ, F, ψ, F_g)``: the stabilizer offsets and
    wall forces, the tilt and the gauge's row force (F_g = −G).

    `rss_force` (2,): an RSS force perturbation (linear in it too; ``None`` is zero),
    for the closed-loop analysis (`bpm_jax._closed_loop`).
    """
    m = params.n_nonideal
    dt = chords.dtype
    segments = params.segments if segments is None else segments
    zf = jnp.zeros((m, 2), dtype=dt)
    zr = jnp.zeros((2,), dtype=dt)
    g = chords - w[None, :]
    load = jnp.stack([-params.weight * jnp.cos(inclination) * chords[0, 0], 0.0 * chords[0, 0]])
    f_rss = zr if rss_force is None else rss_force
    free = bha_statics(segments, g, f_rss, params.rss_position, load, zf)
    f_gauge = zr
    if contact == "ideal" and m:
        C = jnp.asarray(contact_compliance(segments), dtype=dt)
        if wall_fraction is None:  # held at the centre
            fc = -jnp.linalg.solve(C, free.deflection)
        else:
            u = jnp.asarray(wall_fraction, dt)
            fc = jnp.linalg.solve((1 - u)[:, None] * jnp.eye(m, dtype=dt) + u[:, None] * C, -u[:, None] * free.deflection)
    elif contact == "steady" and tangent.shape[0]:
        q = free.deflection
        if tangent.shape[0] > m:  # the gauge row: the free tilt ψ = θ0 − Θ0
            q = jnp.concatenate([q, (w - hole_direction(w, free.bit_force, params.eta_pi, params.walk))[None]])
        rows = jnp.einsum("iajb,jb->ia", jnp.asarray(tangent, dtype=dt), q)
        fc = rows[:m]
        if tangent.shape[0] > m:
            f_gauge = rows[m]
    else:
        fc = zf
    r = bha_statics(segments, g, f_rss, params.rss_position, load, fc)
    # the bit law of the simulator; the cutters carry F0 + F_g when the gauge is loaded
    rate = bit_rate(r.bit_moment, params.eta_pi, params.epsilon, params.flip)
    if gauge_gain is None:
        direction = hole_direction(w, r.bit_force + f_gauge, params.eta_pi, params.walk)
    else:
        # ψ = (α + βJ)⁻¹ F0 = (α F0 − β J F0)/(α² + β²), ηΠ R(−ϖ) + a = α + βJ
        alpha = params.eta_pi * jnp.cos(params.walk) + gauge_gain
        beta = -params.eta_pi * jnp.sin(params.walk)
        F = r.bit_force
        JF = jnp.stack([-F[1], F[0]])
        direction = w - (alpha * F - beta * JF) / (alpha ** 2 + beta ** 2)
        f_gauge = -gauge_gain * (w - direction)
    if with_rows:
        return rate, direction, (r.deflection, fc, w - direction, f_gauge)
    return rate, direction


def _det(params, s, contact, inclination, tangent=None, segments=None):
    return jnp.linalg.det(characteristic_matrix(params, s, contact, inclination, tangent=tangent, segments=segments))


@functools.partial(jit, static_argnums=(3, 5))
def _newton_roots(params, starts, caps, contact, inclination, iterations, tangent):
    """Newton's method on det Δ(s) from each start, each step at most `caps` long
    (so a refinement cannot jump into a neighbouring root's basin)."""
    f = lambda s: _det(params, s, contact, inclination, tangent)
    df = jax.grad(f, holomorphic=True)

    def one(s, cap):
        def body(_, s):
            step = f(s) / df(s)
            size = jnp.abs(step)
            step = jnp.where(size > cap, step * (cap / jnp.where(size > cap, size, 1.0)), step)
            return jnp.where(jnp.isfinite(step), s - step, s)

        return jax.lax.fori_loop(0, iterations, body, s)

    return jax.vmap(one)(starts, caps)


@functools.partial(jit, static_argnums=(2,))
def _sigma_many(params, s, contact, inclination, tangent):
    """Smallest and largest singular values of Δ at each `s`."""

    def one(z):
        sv = jnp.linalg.svd(characteristic_matrix(params, z, contact, inclination, tangent=tangent),
                            compute_uv=False)
        return sv[-1], sv[0]

    return jax.vmap(one)(s)


def _dde_matrices(law, segments):
    """Point-delay form of the linearised model.

    With ``Y = ∫ Θ0 dξ`` the chord means are point differences
    ``⟨Θ⟩_(k) = (Y(ξ − s̃_{k−1}) − Y(ξ − s̃_k))/λ_(k)``, so ``x = (θ0, Y)`` obeys
    ``x' = Σ_k A_k x(ξ − s̃_k)`` (k = 0..n, s̃_0 = 0). Returns ``A`` (n+1, 4, 4).
    The extra root s = 0 of this form (Y + const) adds to the rigid rotation.
    """
    n = law.shape[1] // 2 - 1
    seg = jnp.asarray(segments, dtype=law.dtype)
    Lc = law[:, :2 * n].reshape(4, n, 2) / seg[None, :, None]
    z = jnp.zeros((4, 1, 2), law.dtype)
    # Y_j enters chord j with +1/λ_j (its leading end) and chord j − 1 with −1/λ_{j−1}
    AY = jnp.concatenate([Lc, z], axis=1) - jnp.concatenate([z, Lc], axis=1)  # (4, n+1, 2)
    A = jnp.zeros((n + 1, 4, 4), law.dtype)
    A = A.at[0, :, :2].set(law[:, 2 * n:])
    return A.at[:, :, 2:].set(jnp.moveaxis(AY, 1, 0))


@functools.cache
def _chebyshev_unit(M: int):
    """Chebyshev points ``t_j = cos(πj/M)`` on [−1, 1], the differentiation matrix
    there and the barycentric weights (numpy, cached per order)."""
    j = np.arange(M + 1)
    t = np.cos(np.pi * j / M)
    c = np.where((j == 0) | (j == M), 2.0, 1.0) * (-1.0) ** j
    X = t[:, None] - t[None, :]
    D = np.outer(c, 1 / c) / (X + np.eye(M + 1))
    D -= np.diag(D.sum(axis=1))
    bw = (-1.0) ** j * np.where((j == 0) | (j == M), 0.5, 1.0)
    return t, D, bw


def _chebyshev(M: int, tau, lags):
    """Nodes on [−τ, 0] (node 0 at 0), differentiation matrix and the Lagrange
    basis evaluated at ``−lag`` for each lag. `tau` and `lags` may be traced (the
    λ values of a `segments` override)."""
    t, D, bw = _chebyshev_unit(M)
    tau = jnp.asarray(tau)
    lags = jnp.asarray(lags)
    dt = jnp.result_type(tau, lags)
    nodes = tau * (jnp.asarray(t, dt) - 1) / 2
    d = -lags[:, None] - nodes[None, :]
    hit = jnp.abs(d) < 1e-13 * jnp.maximum(tau, 1.0)
    q = jnp.asarray(bw, dt) / jnp.where(hit, 1.0, d)
    L = jnp.where(jnp.any(hit, axis=1, keepdims=True), hit.astype(dt), q / jnp.sum(q, axis=1, keepdims=True))
    return nodes, jnp.asarray(D, dt) * (2 / tau), L


def generator_matrix(params: Params, contact: Contact = "ideal", *, inclination: ArrayLike = 0.0, tangent: ArrayLike | None = None,
                     order: int = 64,
                     rss_force: ArrayLike | None = None, segments: ArrayLike | None = None) -> jax.Array:
    """Chebyshev pseudospectral discretisation of the infinitesimal generator.

    The state ``x = (θ0, Y)`` on the history interval [−λ, 0] is represented by its
    values at ``order + 1`` Chebyshev points; the rows of node 0 carry the delay
    equation, the others the derivative (the approach of TRACE-DDE). The
    eigenvalues approximate the rightmost characteristic roots with spectral
    accuracy (a double zero: the rigid rotation and ``Y`` + const). Returns a
    real ``(4 (order + 1))²`` matrix. ``contact="steady"`` needs `tangent` or
    `rss_force`; `segments` overrides the λ values as in `characteristic_matrix`.
    """
    _check_contact(contact)
    segs = _segment_values(params, segments, contact)
    tangent = _tangent_for(params, contact, rss_force, inclination, tangent)
    return _generator_jit(params, contact, inclination, tangent, None if segments is None else segs, int(order))


@functools.partial(jit, static_argnames=("contact", "order"))
def _generator_jit(params, contact, inclination, tangent, segs, order):
    law = _law_matrix(params, contact, inclination, tangent, segs)
    return _generator(law, params.segments if segs is None else segs, order)


def _generator(law, segments, order):
    return _generator_of(_dde_matrices(law, segments), segments, order)


def _generator_of(A, segments, order):
    """The pseudospectral generator of ``x' = Σ_k A_k x(ξ − s̃_k)`` (`_dde_matrices`)."""
    seg = jnp.asarray(segments, A.dtype)
    lags = jnp.concatenate([jnp.zeros(1, A.dtype), jnp.cumsum(seg)])
    _, D, L = _chebyshev(order, lags[-1], lags)
    top = jnp.einsum("kab,kj->ajb", A, L.astype(A.dtype)).reshape(4, -1)
    rest = jnp.kron(D[1:].astype(A.dtype), jnp.eye(4, dtype=A.dtype))
    return jnp.concatenate([top, rest], axis=0)


@functools.partial(jit, static_argnames=("contact", "order"))
def _spectrum(params, contact, inclination, tangent, order):
    return jnp.linalg.eigvals(generator_matrix(params, contact, inclination=inclination, tangent=tangent,
                                               order=order))


class StabilityResult(NamedTuple):
    """Rightmost non-zero characteristic roots (per unit ℓ1), sorted by real part.

    - `roots`, `residuals`: the roots and the smallest singular value of Δ(s) at
      each (all below 1e-10 of Δ's largest singular value: Newton converged);
    - `zero_root_residual`: that at s = 0 (the structural rigid-rotation root);
    - `stable`: True when every reported root has a negative real part;
    - `active`: for ``contact="steady"``, one bool per contact row (the non-ideal
      stabilizers, then the bit gauge when `tilt_limit` is set): on the wall /
      saturated, hence linearised as held there. ``None`` for ideal and free.
    """

    roots: np.ndarray
    residuals: np.ndarray
    zero_root_residual: float
    stable: bool
    active: Any = None


def _default_starts(re=(-6.0, 2.0), im_max=40.0):
    r = np.linspace(re[0], re[1], 9)
    i = np.concatenate([-np.linspace(0.3, im_max, 24), np.linspace(0.3, im_max, 24)])
    return (r[:, None] + 1j * i[None, :]).ravel()


def linear_stability(params: Params, contact: Contact = "ideal", rss: RssLike | None = None, *, n_roots: int = 6,
                     inclination: ArrayLike = 0.0, method: Literal["spectral", "grid"] = "spectral", order: int = 64,
                     region: tuple[float, float] = (-8.0, 60.0), starts: ArrayLike | None = None,
                     iterations: int = 60, kinematics: KinematicsLike = "angles",
                     contact_smoothing: ArrayLike | None = None, clearance_profile: ClearanceProfile | None = None) -> StabilityResult:
    """Rightmost characteristic roots for a fixed contact set (host-side helper).

    ``method="spectral"`` (default): the eigenvalues of the Chebyshev
    discretisation of the infinitesimal generator (`generator_matrix`, `order`
    nodes) inside `region` = (min Re s, max |Im s|) are refined by Newton's method
    on ``det Δ(s)``, so no root in the region is missed. Each Newton step is capped
    at a quarter of the distance to the nearest other eigenvalue (clusters of
    eigenvalues, multiple roots, count as one), and a refinement
    is kept only if it converged (smallest singular value of Δ below 1e-10 of the
    largest) and stayed nearer its own eigenvalue than to any other, so it cannot
    land on a neighbour's root. ``method="grid"``: Newton from a grid of
    starts (Re s ∈ [−6, 2], |Im s| ≤ 40, or `starts`); roots between starts can be
    missed. Distinct, non-zero roots are returned. ``contact="steady"`` linearises
    about the constant-curvature state of the constant RSS force `rss` (2,), with
    the contact tangent from the NCP's JVP (and the bit gauge when the steady tilt
    is saturated).

    `kinematics`, `contact_smoothing`, `clearance_profile`: as for `stability_boundary`.
    """
    _check_contact(contact, kinematics, contact_smoothing, clearance_profile)
    if method not in ("spectral", "grid"):
        raise ValueError(f'method must be "spectral" or "grid", got {method!r}')
    order = _check_int("order", order, 4)
    if contact == "steady" and rss is None:
        raise ValueError('contact="steady" needs rss (the constant RSS force of the steady state)')
    with jax.enable_x64(True):
        tangent = active = None
        incl = jnp.asarray(inclination, float)
        if contact == "steady":
            tangent, active = _steady_linearisation_jit(params, jnp.asarray(rss, dtype=float), incl)
            active = np.asarray(active)
        zero = float(_sigma_many(params, jnp.zeros(1, complex), contact, incl, tangent)[0][0])
        if method == "spectral":
            ev = np.asarray(_spectrum(params, contact, incl, tangent, int(order)))
            re_min, im_max = region
            ev = ev[np.isfinite(ev) & (ev.real > re_min) & (np.abs(ev.imag) < im_max) & (np.abs(ev) > 1e-6)]
            roots, res = _refine_eigenvalues(params, contact, incl, tangent, ev, iterations)
        else:
            starts = np.asarray(_default_starts() if starts is None else starts, dtype=complex)
            roots, res, _ = _converged_roots(params, contact, incl, tangent, starts, iterations)
    keep = np.abs(roots) > 1e-6
    roots, res = roots[keep], res[keep]
    # rightmost first; a conjugate-like pair is ordered by imaginary part (positive first)
    rank = np.lexsort((-roots.imag, -np.round(roots.real, 9)))
    kept: list[complex] = []
    ures = []
    for r, e in zip(roots[rank], res[rank]):
        if not any(abs(r - u) < 1e-7 * max(1.0, abs(r)) for u in kept):
            kept.append(r)
            ures.append(e)
        if len(kept) == n_roots:
            break
    uniq = np.array(kept, dtype=complex)
    return StabilityResult(uniq, np.array(ures), zero, bool(np.all(uniq.real < 0)) if len(uniq) else True, active)


def _converged_roots(params, contact, incl, tangent, starts, iterations, caps=None):
    """Newton from every start (steps capped by `caps`); the converged roots
    (σ_min(Δ) ≤ 1e-10 σ_max(Δ)) and a mask of which starts gave one."""
    if starts.size == 0:
        return np.zeros(0, complex), np.zeros(0), np.zeros(0, bool)
    caps = np.full(starts.size, np.inf) if caps is None else np.asarray(caps, float)
    # a fixed batch size (a power of two), so repeated calls reuse one compile
    size = max(64, 1 << int(np.ceil(np.log2(starts.size))))
    pad = lambda z, fill: jnp.asarray(np.concatenate([z, np.full(size - z.size, fill)]))
    roots = np.asarray(_newton_roots(params, pad(starts, starts[0]), pad(caps, np.inf), contact, incl,
                                     int(iterations), tangent))[:starts.size]
    smin, smax = (np.asarray(x)[:starts.size] for x in _sigma_many(params, jnp.asarray(roots), contact, incl,
                                                                      tangent))
    ok = np.isfinite(roots) & (smin <= 1e-10 * smax)
    return roots[ok], smin[ok], ok


def _refine_eigenvalues(params, contact, incl, tangent, ev, iterations):
    """Newton refinement of the generator's eigenvalues `ev`. Each Newton step is
    capped at a quarter of the distance to the nearest other eigenvalue, and a
    root that ends nearer another eigenvalue than its own is dropped, so no
    refinement lands on a neighbour's root (which would hide its own)."""
    if ev.size == 0:
        return np.zeros(0, complex), np.zeros(0)
    # multiple roots (e.g. the two identical planes of an isotropic BHA) appear as
    # clusters of eigenvalues: one start per cluster
    starts = []
    for e in ev[np.argsort(-ev.real)]:
        if not any(abs(e - c) <= 1e-6 * (1 + abs(e)) for c in starts):
            starts.append(e)
    starts = np.array(starts)
    gap = np.array([np.min(np.abs(np.delete(starts, i) - e), initial=1e3) for i, e in enumerate(starts)])
    roots, res, ok = _converged_roots(params, contact, incl, tangent, starts, iterations, 0.25 * gap)
    near = np.abs(roots - starts[ok]) < 0.5 * gap[ok]
    return roots[near], res[near]


_steady_linearisation_jit = jit(_steady_linearisation)


class HopfPoint(NamedTuple):
    """A Hopf onset: the critical ηΠ* where the rightmost root pair crosses the
    imaginary axis, losing stability as ηΠ decreases.

    - `eta_pi`: ηΠ* (NaN unless `has_onset`);
    - `omega`, `pitch`: the frequency ω (per unit ℓ1) and pitch 2π/ω (units of ℓ1)
      of the neutral oscillation there (NaN unless `has_onset`);
    - `residual`: |det Δ(iω)| at the last Newton iterate (for an isotropic BHA,
      |D₊(iω)| of its forward-whirl block, see `_hopf_residual`);
    - `has_onset`: the result is a validated onset (``status == 0``);
    - `status`: index into `HOPF_STATUS` ("onset", "no_onset", "not_converged",
      "not_rightmost", "wrong_direction", "nonpositive");
    - `bracket`: ``(2,)`` the ηΠ interval of the spectral-abscissa scan that
      brackets the onset after narrowing (NaN for a `guess` start or no onset).
    """

    eta_pi: jax.Array
    omega: jax.Array
    pitch: jax.Array
    residual: jax.Array
    has_onset: Any = None
    status: Any = None
    bracket: Any = None

    def status_name(self):
        """`status` as names (numpy array of str, or a str for a single point)."""
        s = np.asarray(self.status)
        names = np.asarray(HOPF_STATUS)[s]
        return str(names) if names.ndim == 0 else names


def _rightmost(ev):
    """Spectral abscissa (max real part of the non-zero eigenvalues) and |Im| there."""
    re = jnp.where(jnp.abs(ev) > 1e-5, ev.real, -jnp.inf)
    k = jnp.argmax(re)
    return re[k], jnp.abs(ev[k].imag)


def _law_at(params, contact, rss, inclination, segs, eta):
    """The law matrix at ηΠ = `eta` (the steady state recomputed there)."""
    p = params._replace_unchecked(eta_pi=eta)
    tangent = contact_tangent(p, rss, inclination) if contact == "steady" else None
    return _law_matrix(p, contact, inclination, tangent, segs)


def _spectrum_at(params, contact, rss, inclination, segs, order, eta):
    segv = params.segments if segs is None else segs
    return jnp.linalg.eigvals(_generator(_law_at(params, contact, rss, inclination, segs, eta), segv, order))


# the forward-whirl basis e₊ = (1, −i)/√2 of each lateral pair, for (v, w): J e₊ = i e₊,
# so a rotation-equivariant block a I + b J acts on it as a + i b
_E_PLUS = np.array([[1, 0], [-1j, 0], [0, 1], [0, -1j]]) / np.sqrt(2)


def _whirl_coupling(D):
    """max |e₋ᴴ Δ e₊| relative to max |Δ|: zero when the linearised BHA is isotropic
    (no gravity term, no anisotropic contact), where Δ splits into forward- and
    backward-whirl blocks."""
    E = jnp.asarray(_E_PLUS, D.dtype)
    return jnp.max(jnp.abs(E.T @ D @ E)) / jnp.max(jnp.abs(D))


def _abscissa_fn(params, contact, rss, inclination, segs, order):
    """ηΠ ↦ (spectral abscissa, |Im| there), on constants (no derivative flows
    through the scan; the onset's comes from the implicit function)."""
    const = jax.tree_util.tree_map(jax.lax.stop_gradient, (params, rss, inclination, segs))
    return lambda eta: _rightmost(_spectrum_at(const[0], contact, *const[1:], order, eta))


def _hopf_values(theta, contact, x):
    """At ``x = (ηΠ, ω)`` (the steady state recomputed at ηΠ): ``det Δ(iω)`` and the
    determinant of its forward-whirl block ``D₊(iω) = det e₊ᴴ Δ e₊``, each as
    (Re, Im); the whirl coupling of Δ (`_whirl_coupling`); and the law matrix.

    For an isotropic BHA ``det Δ = D₊ D₋`` with the backward whirl
    ``D₋(s) = conj D₊(s̄)``, and without walk or flip D₊ has real coefficients, so
    every crossing is a double root of det Δ (a singular Newton system and an
    ill-posed implicit derivative). There the forward-whirl block is used: each
    crossing pair is a simple root of it, at ω > 0 (forward whirl) or ω < 0
    (backward)."""
    params, rss, inclination, segs = theta
    segv = params.segments if segs is None else segs
    law = _law_at(params, contact, rss, inclination, segs, x[0])
    D = _delta(law, segv, 1j * x[1])
    E = jnp.asarray(_E_PLUS, D.dtype)
    full, plus = jnp.linalg.det(D), jnp.linalg.det(E.conj().T @ D @ E)
    return jnp.stack([full.real, full.imag]), jnp.stack([plus.real, plus.imag]), _whirl_coupling(D), law


def _hopf_residual(contact, theta_iso, x):
    """``F(ηΠ, ω)``: (Re, Im) of ``det Δ(iω; ηΠ)``, or of ``D₊`` where the BHA is
    isotropic (`_hopf_values`); ``theta_iso = ((params, rss, inclination, segs), isotropic)``."""
    theta, isotropic = theta_iso
    full, plus, _, _ = _hopf_values(theta, contact, x)
    return jnp.where(isotropic, plus, full)


def _crossing_index(a, loses):
    """Largest interval ``j`` of the samples `a` (ascending ηΠ) where the abscissa
    changes sign: from + to ≤ 0 (`loses`: stable above, unstable below) or from
    ≤ 0 to + (gains). Returns (found, j)."""
    pos = a > 0
    mask = jnp.where(loses, pos[:-1] & ~pos[1:] & ~jnp.isnan(a[1:]), ~pos[:-1] & pos[1:] & ~jnp.isnan(a[:-1]))
    j = mask.shape[0] - 1 - jnp.argmax(mask[::-1])
    return jnp.any(mask), j


def _bracket_start(br):
    """(ηΠ, ω) from the linear interpolation of the abscissa across the bracket."""
    lo, hi, a_lo, a_hi, w_lo, w_hi = br
    den = a_lo - a_hi
    t = jnp.clip(jnp.where(jnp.isfinite(den) & (den != 0), a_lo / jnp.where(den != 0, den, 1.0), 0.5), 0.0, 1.0)
    return jnp.stack([lo + t * (hi - lo), w_lo + t * (w_hi - w_lo)])


def _solve_crossing(params, contact, rss, inclination, segs, x0, bracket, loses, order, iterations):
    """Newton on ``F(ηΠ, ω) = 0`` from `x0` and from its conjugate ``(ηΠ, −ω)`` (for
    an isotropic BHA a pair is a root of the forward-whirl function at +ω or −ω),
    then the checks that make the root an onset (or, with ``loses=False``, a
    crossing that regains stability); returns a `HopfPoint` for the first start
    that passes them. `bracket` = (lo, hi) of the scan, NaN for none.

    Everything runs on constants, with one trace of the residual: each Newton
    iteration's linearisation also gives the law matrix whose generator spectrum
    makes the checks, and `implicit_root` gives the root its derivative."""
    theta = (params, rss, inclination, segs)
    const = jax.tree_util.tree_map(jax.lax.stop_gradient, theta)
    x0 = jax.lax.stop_gradient(x0)
    segv = params.segments if segs is None else const[3]
    dt = x0.dtype
    tol = 0.1 * jnp.sqrt(jnp.finfo(dt).eps)
    n = params.n_stabilizers

    def values(x):
        full, plus, coupling, law = _hopf_values(const, contact, x)
        return (full, plus), (full, plus, coupling, law)

    def body(k, c):
        x, iso = c[0], c[4]
        (Jf, Jp), (yf, yp, coupling, law) = jax.jacfwd(values, has_aux=True)(x)
        # isotropic (whirl blocks decoupled) or not: decided once, at the start
        iso = jnp.where(k == 0, coupling <= 1e-10, iso)
        J, y = jnp.where(iso, Jp, Jf), jnp.where(iso, yp, yf)
        step = jnp.linalg.solve(J, y)
        ok = jnp.all(jnp.isfinite(step))
        return jnp.where(ok, x - step, x), jnp.where(ok, step, jnp.inf), J, y, iso, law

    def attempt(start):
        # J, F(x) and the law come from the last iteration (at the iterate before the
        # last, tiny, step): one trace of the linearisation serves the loop and the checks
        init = (start, jnp.full((2,), jnp.inf, dt), jnp.eye(2, dtype=dt), jnp.zeros((2,), dt),
                jnp.zeros((), bool), jnp.zeros((4, 2 * n + 2), dt))
        x, step, J, y, iso, law = jax.lax.fori_loop(0, iterations, body, init)
        converged = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.abs(step) <= tol * (1 + jnp.abs(x)))
        eta, om = x[0], jnp.abs(x[1])
        # the generator's spectrum at ηΠ*: the pair must be there, on the axis, with
        # nothing to its right
        law = jnp.where(jnp.all(jnp.isfinite(law)), law, 0.0)
        ev = jnp.linalg.eigvals(_generator(law, segv, order))
        scale = 1 + om
        d_pair = jnp.minimum(jnp.abs(ev - 1j * om), jnp.abs(ev + 1j * om))
        resolved = jnp.min(d_pair) <= 1e4 * jnp.sqrt(jnp.finfo(dt).eps) * scale
        others = jnp.where((d_pair > 1e4 * jnp.sqrt(jnp.finfo(dt).eps) * scale) & (jnp.abs(ev) > 1e-5), ev.real,
                           -jnp.inf)
        rightmost = resolved & (jnp.max(others) <= 1e2 * jnp.sqrt(jnp.finfo(dt).eps) * scale)
        lo, hi = bracket
        inside = (eta >= lo - (hi - lo)) & (eta <= hi + (hi - lo))
        rightmost &= jnp.isnan(lo) | inside
        # the direction of the crossing: ds/dηΠ = −i ∂D/∂ηΠ / (∂D/∂ω)
        dD_eta = J[0, 0] + 1j * J[1, 0]
        dD_om = J[0, 1] + 1j * J[1, 1]
        ds = jnp.real(-1j * dD_eta / dD_om)
        direction = jnp.where(loses, ds < 0, ds > 0)
        status = jnp.where(~converged, 2, jnp.where(eta <= 0, 5, jnp.where(~rightmost, 3,
                                                                           jnp.where(~direction, 4, 0))))
        return x, J, jnp.max(jnp.abs(y)), status, iso

    xs, Js, res, status, isos = jax.vmap(attempt)(jnp.stack([x0, x0 * jnp.asarray([1.0, -1.0], dt)]))
    k = jnp.where(status[0] == 0, 0, jnp.where(status[1] == 0, 1, 0))
    x, J, res, status, iso = xs[k], Js[k], res[k], status[k], isos[k]
    valid = status == 0
    # the implicit function's derivative at the root (the live inputs enter only there)
    x = jnp.where(valid, x, jnp.asarray([1.0, 1.0], dt))
    J = jnp.where(valid, J, jnp.eye(2, dtype=dt))
    x_out = implicit_root(functools.partial(_hopf_residual, contact), x, J, (theta, iso))
    nan = jnp.asarray(jnp.nan, dt)
    eta_out = jnp.where(valid, x_out[0], nan)
    om_out = jnp.where(valid, jnp.abs(x_out[1]), nan)
    br = jnp.where(valid, jnp.stack(bracket), nan)
    return HopfPoint(eta_out, om_out, 2 * jnp.pi / om_out, res, valid, status.astype(jnp.int32), br)


#: abscissa samples per batched round, of the scan and of each narrowing round
_BATCH = 8
#: narrowing rounds of the scan's bracket
_ROUNDS = 2


def _schedule(n):
    """Rounds of `_search`: the scan's ``ceil(n / _BATCH)`` chunks, then `_ROUNDS`
    narrowing rounds; returns (scan chunks, all rounds)."""
    chunks = -(-n // _BATCH)
    return chunks, chunks + _ROUNDS


def _search(params, rss, inclination, segs, eta_range, bracket, loses, guess, start, *, contact, n, order,
            iterations):
    """Every onset and crossing search in one program (one trace of the abscissa, of
    the Hopf residual, of the spectrum check), so `critical_eta_pi` (both paths) and
    `stability_boundary` share one compile.

    Rounds ``r = start, …`` of `_BATCH` abscissa samples each: the scan of `n`
    log-spaced ηΠ in `eta_range` in chunks (its bracket is the largest interval
    where stability is lost, ``found`` whether there is one), then `_ROUNDS`
    narrowing rounds of the bracket (each keeping the largest sub-interval with the
    same kind of sign change, `loses`), then Newton from the bracket.
    ``start = 0``: the whole search; ``start`` = the scan's chunk count (`_schedule`): narrow and
    refine `bracket` (lo, hi, a_lo, a_hi, w_lo, w_hi); ``start`` = all rounds: Newton
    from `guess` (ηΠ, ω) without a bracket. Returns the `HopfPoint` (masked with
    ``found``) and the scan (ηΠ grid, abscissa, |Im|)."""
    absc = _abscissa_fn(params, contact, rss, inclination, segs, order)
    chunks, total = _schedule(n)
    dt = eta_range.dtype
    lo, hi = jax.lax.stop_gradient(eta_range)
    size = chunks * _BATCH
    grid = lo * (hi / lo) ** (jnp.minimum(jnp.arange(size), n - 1).astype(dt) / max(n - 1, 1))
    t = jnp.arange(1, _BATCH + 1, dtype=dt) / (_BATCH + 1)
    bracket = tuple(jax.lax.stop_gradient(bracket))

    def body(r, c):
        a_s, w_s, br, found = c
        scanning = r < chunks
        at = jnp.minimum(r, chunks - 1) * _BATCH
        x = jnp.where(scanning, jax.lax.dynamic_slice(grid, (at,), (_BATCH,)), br[0] * (br[1] / br[0]) ** t)
        a, w = (v.astype(dt) for v in jax.vmap(absc)(x))
        a_s = jnp.where(scanning, jax.lax.dynamic_update_slice(a_s, a, (at,)), a_s)
        w_s = jnp.where(scanning, jax.lax.dynamic_update_slice(w_s, w, (at,)), w_s)
        # narrowing: the largest sub-interval of the bracket with its kind of sign change
        xs = jnp.concatenate([br[0][None], x, br[1][None]])
        As = jnp.concatenate([br[2][None], a, br[3][None]])
        Ws = jnp.concatenate([br[4][None], w, br[5][None]])
        ok, j = _crossing_index(As, loses)
        narrowed = (xs[j], xs[j + 1], As[j], As[j + 1], Ws[j], Ws[j + 1])
        br = tuple(jnp.where(~scanning & ok, v, o) for v, o in zip(narrowed, br))
        # once the scan's last chunk is in: its bracket
        last = r == chunks - 1
        hit, i = _crossing_index(a_s[:n], loses)
        scanned = (grid[i], grid[i + 1], a_s[i], a_s[i + 1], w_s[i], w_s[i + 1])
        br = tuple(jnp.where(last, v, o) for v, o in zip(scanned, br))
        return a_s, w_s, br, jnp.where(last, hit, found)

    init = (jnp.full((size,), jnp.nan, dt), jnp.full((size,), jnp.nan, dt), bracket, jnp.ones((), bool))
    a_s, w_s, br, found = jax.lax.fori_loop(start, total, body, init)
    from_guess = start >= total
    x0 = jnp.where(from_guess, jax.lax.stop_gradient(guess), _bracket_start(br))
    nan = jnp.asarray(jnp.nan, dt)
    h = _solve_crossing(params, contact, rss, inclination, segs, x0,
                        (jnp.where(from_guess, nan, br[0]), jnp.where(from_guess, nan, br[1])), loses, order,
                        iterations)
    h = h._replace(eta_pi=jnp.where(found, h.eta_pi, nan), omega=jnp.where(found, h.omega, nan),
                   pitch=jnp.where(found, h.pitch, nan), has_onset=found & h.has_onset,
                   status=jnp.where(found, h.status, 1).astype(jnp.int32),
                   bracket=jnp.where(found, h.bracket, nan))
    return h, (grid[:n], a_s[:n], w_s[:n])


_search_jit = jit(_search, static_argnames=("contact", "n", "order", "iterations"))


def _run_search(params, rss, inclination, segs, eta_range, *, contact, n, order, iterations, bracket=None,
                loses=True, guess=None):
    """`_search` in one of its three modes: the scan (default), narrowing a scan
    `bracket` (6,), or Newton from `guess` (2,)."""
    dt = eta_range.dtype
    chunks, total = _schedule(n)
    start = total if guess is not None else chunks if bracket is not None else 0
    bracket = jnp.full((6,), jnp.nan, dt) if bracket is None else jnp.asarray(bracket, dt)
    guess = jnp.zeros((2,), dt) if guess is None else jnp.asarray(guess, dt)
    return _search_jit(params, rss, inclination, segs, eta_range, bracket, jnp.asarray(loses), guess,
                       jnp.asarray(start, jnp.int32), contact=contact, n=n, order=order, iterations=iterations)


def _check_range(eta_pi_range):
    v = _values(eta_pi_range)
    if v is None:
        return
    if v.shape != (2,) or not (0 < v[0] < v[1] and np.isfinite(v[1])):
        raise ValueError(f"eta_pi_range must be (low, high) with 0 < low < high, got {eta_pi_range!r}")


def critical_eta_pi(params: Params, contact: Contact = "ideal", rss: RssLike | None = None, *, guess: float | None = None,
                    inclination: ArrayLike = 0.0,
                    iterations: int = 30, segments: ArrayLike | None = None, eta_pi_range: tuple[float, float] = (0.02, 2.0), n: int = 40,
                    order: int = 32, kinematics: KinematicsLike = "angles",
                    contact_smoothing: ArrayLike | None = None, clearance_profile: ClearanceProfile | None = None) -> HopfPoint:
    """The onset ηΠ*: the largest ηΠ at which stability is lost as ηΠ decreases.

    The same definition as `stability_boundary`'s ``onset`` (and the same
    numbers): by default the spectral abscissa is scanned on `n` log-spaced ηΠ in
    `eta_pi_range` (batched, jitted; `order` Chebyshev nodes), the largest
    loss-of-stability interval narrowed, and Newton's method on
    ``det Δ(iω; ηΠ) = 0`` started from it. The root is returned only if it is a
    validated onset (module docstring); otherwise ``eta_pi`` is NaN,
    ``has_onset`` False and ``status`` says why (`HOPF_STATUS`), e.g. "no_onset"
    when the BHA is stable (or unstable) across the whole range.

    `guess` = (ηΠ, ω) skips the scan: Newton from there (a fast continuation path
    when following a curve), with the same checks, so a root with ηΠ ≤ 0, one that
    is not the rightmost pair, or an unconverged iterate is never returned.

    Jittable and vmappable over every traced parameter (ε, Δ, walk, flip, weight,
    clearance, tilt limit, the RSS force of ``contact="steady"``, `inclination`,
    and the λ values through `segments`, an array overriding ``params.segments``
    for ideal and free contact), so a whole ηΠ*(walk) curve is one call (see
    `onset_curve`); differentiable (implicit function). The ηΠ of `params` is
    ignored. Multiply `pitch` by ℓ1 for metres. For ``contact="steady"`` the
    steady state of the constant force `rss` is recomputed at each ηΠ. Compiled
    once per BHA structure and option set: new values do not recompile.

    `kinematics`, `contact_smoothing`, `clearance_profile`: as for `stability_boundary`.
    """
    _check_contact(contact, kinematics, contact_smoothing, clearance_profile)
    if contact == "steady" and rss is None:
        raise ValueError('contact="steady" needs rss (the constant RSS force of the steady state)')
    segs = None if segments is None else _segment_values(params, segments, contact)
    iterations = _check_int("iterations", iterations, 1)
    order = _check_int("order", order, 4)
    # the linear analysis computes in JAX's default float (float64 with x64 enabled,
    # whatever the Params dtype): the onset's Newton tolerance needs the precision
    dt = jnp.result_type(float)
    rss_a = None if rss is None else jnp.asarray(rss, dtype=dt)
    incl = jnp.asarray(inclination, dtype=dt)
    _check_range(eta_pi_range)
    n = _check_int("n", n, 2)
    return _run_search(params, rss_a, incl, segs, jnp.asarray(eta_pi_range, dtype=dt), contact=contact, n=n,
                       order=order, iterations=iterations, guess=guess)[0]


class StabilityBoundary(NamedTuple):
    """Where the rightmost non-zero root crosses the imaginary axis along ηΠ.

    - `onset`: the largest crossing at which stability is lost as ηΠ decreases
      (stable just above it), i.e. the ηΠ* a designer wants to stay above; NaN when
      there is none in the scanned range (``has_onset`` False). It is
      `critical_eta_pi`'s result for the same arguments.
    - `omega`, `pitch`: frequency and pitch 2π/ω (ℓ1) at `onset` (NaN likewise).
    - `crossings`, `crossing_omega`: every crossing in the range, and
      `loses_stability` (True where the system is unstable just below);
      `refined` (True where Newton converged to a validated crossing; elsewhere
      the value is the interpolated abscissa zero of the narrowed bracket).
    - `eta_pi`, `abscissa`: the scan (ηΠ grid and max Re s of the non-zero roots).
    - `status`: `HOPF_STATUS` name of the onset search.
    """

    onset: float
    omega: float
    pitch: float
    has_onset: bool
    crossings: np.ndarray
    crossing_omega: np.ndarray
    loses_stability: np.ndarray
    eta_pi: np.ndarray
    abscissa: np.ndarray
    refined: Any = None
    status: str = "onset"


def stability_boundary(params: Params, contact: Contact = "ideal", rss: RssLike | None = None, *,
                       eta_pi_range: tuple[float, float] = (0.02, 2.0), n: int = 40, inclination: ArrayLike = 0.0,
                       order: int = 32, kinematics: KinematicsLike = "angles",
                       contact_smoothing: ArrayLike | None = None, clearance_profile: ClearanceProfile | None = None) -> StabilityBoundary:
    """Scan the spectral abscissa over ηΠ and locate every Hopf crossing (host side).

    The abscissa (max Re s over the non-zero eigenvalues of `generator_matrix`) is
    evaluated on `n` log-spaced ηΠ in `eta_pi_range`; each sign change is narrowed
    by two batched rounds of the abscissa and refined by Newton, so no branch is
    missed within the resolution of the scan. The onset is exactly
    `critical_eta_pi` (same scan, same refinement). ``contact="steady"``
    recomputes the steady state of the constant `rss` force at every ηΠ (a
    stabilizer may be on the wall at one ηΠ and float at another).

    `kinematics`, `contact_smoothing`, `clearance_profile`: `simulate`'s options, for one
    set of keywords across front ends. Both kinematics linearise to the same equations
    about a straight hole (``"ideal"``, ``"free"``); ``"steady"`` linearises about
    `steady_state`'s arc and, like it, refuses ``"exact"``. Smoothing and profiles raise
    with the reason: the analysis is of the exact contact law with fixed walls.
    """
    _check_contact(contact, kinematics, contact_smoothing, clearance_profile)
    _check_range(eta_pi_range)
    lo, hi = (float(v) for v in eta_pi_range)
    n = _check_int("n", n, 2)
    order = _check_int("order", order, 4)
    if contact == "steady" and rss is None:
        raise ValueError('contact="steady" needs rss (the constant RSS force of the steady state)')
    with jax.enable_x64(True):
        rss_a = None if rss is None else jnp.asarray(rss, dtype=float)
        incl = jnp.asarray(inclination, float)
        hop, (etas, a, w) = _run_search(params, rss_a, incl, None, jnp.asarray([lo, hi]), contact=contact, n=n,
                                        order=order, iterations=30)
        etas, a, w = (np.asarray(x) for x in (etas, a, w))
        pos = a > 0
        onset_i = None
        if bool(hop.has_onset) or int(hop.status) != 1:
            loss = np.where(pos[:-1] & ~pos[1:] & ~np.isnan(a[1:]))[0]
            onset_i = int(loss.max()) if loss.size else None
        crossings, omegas, loses, refined = [], [], [], []
        for i in np.where((pos[:-1] != pos[1:]) & ~np.isnan(a[:-1]) & ~np.isnan(a[1:]))[0]:
            lose = bool(pos[i])
            if i == onset_i:
                h = hop
            else:
                br = np.asarray([etas[i], etas[i + 1], a[i], a[i + 1], w[i], w[i + 1]])
                h = _run_search(params, rss_a, incl, None, jnp.asarray([lo, hi]), contact=contact, n=n, order=order,
                                iterations=30, bracket=br, loses=lose)[0]
            if bool(h.has_onset):
                e_c, om = float(h.eta_pi), float(h.omega)
            else:
                # keep the abscissa's zero (e.g. a real root crossing, which Newton on iω cannot follow)
                t = a[i] / (a[i] - a[i + 1])
                e_c, om = float(etas[i] + t * (etas[i + 1] - etas[i])), float(0.5 * (w[i] + w[i + 1]))
            crossings.append(e_c)
            omegas.append(om)
            loses.append(lose)
            refined.append(bool(h.has_onset))
    onset, om = float(hop.eta_pi), float(hop.omega)
    return StabilityBoundary(onset, om, float(2 * np.pi / om) if om == om and om > 0 else float("nan"),
                             bool(hop.has_onset), np.array(crossings), np.array(omegas), np.array(loses, dtype=bool),
                             etas, a, np.array(refined, dtype=bool), hop.status_name())


def linear_boundaries(params: Params, rss_force: ArrayLike, clearances: ArrayLike, *,
                      eta_pi_range: tuple[float, float] = (0.02, 2.0), n: int = 40, inclination: ArrayLike = 0.0,
                      order: int = 32, kinematics: KinematicsLike = "angles", contact_smoothing: ArrayLike | None = None,
                      clearance_profile: ClearanceProfile | None = None) -> dict:
    """The three linear stability boundaries for an (ηΠ, R̃*) map (host side).

    Returns ``{"ideal": ηΠ*, "free": ηΠ*, "steady": (clearances, ηΠ*(R̃*))}``: the
    onsets of `critical_eta_pi` / `stability_boundary` (NaN where there is none
    in range). The steady boundary linearises about the steady state of the
    constant `rss_force` for each clearance (the same clearance for every
    non-ideal stabilizer), all clearances in one batched call. `kinematics`,
    `contact_smoothing`, `clearance_profile`: as for `stability_boundary`.
    """
    kw = dict(eta_pi_range=eta_pi_range, n=n, inclination=inclination, order=order, kinematics=kinematics,
              contact_smoothing=contact_smoothing, clearance_profile=clearance_profile)
    cl = np.asarray(clearances, dtype=float).ravel()
    steady = onset_curve(params, "clearance", cl, contact="steady", rss=rss_force, **kw).eta_pi if cl.size else cl
    return {
        "ideal": stability_boundary(params, "ideal", **kw).onset,
        "free": stability_boundary(params, "free", **kw).onset,
        "steady": (cl, np.asarray(steady)),
    }


class OnsetCurve(NamedTuple):
    """ηΠ* along one parameter (`onset_curve`).

    - `parameter`: the `Params` field varied; `values`: its values (radians for
      walk and flip, as in `Params`);
    - `eta_pi`, `omega`, `pitch`: the onset at each value (NaN where none);
    - `status`: `HOPF_STATUS` names; `contact`: the linearisation used.
    """

    parameter: str
    values: np.ndarray
    eta_pi: np.ndarray
    omega: np.ndarray
    pitch: np.ndarray
    status: np.ndarray
    contact: str

    @property
    def degrees(self) -> np.ndarray:
        """`values` in degrees (for angles)."""
        return np.degrees(self.values)


#: `Params` fields `onset_curve` can vary (every traced leaf but ηΠ itself).
ONSET_PARAMETERS = ("walk", "flip", "epsilon", "rss_position", "weight", "clearance", "tilt_limit",
                    "clearance_minor", "clearance_angle")


def onset_curve(params: Params, parameter: str, values: ArrayLike, *, contact: Contact = "ideal", rss: RssLike | None = None,
                inclination: ArrayLike = 0.0,
                eta_pi_range: tuple[float, float] = (0.02, 2.0), n: int = 40, order: int = 32, kinematics: KinematicsLike = "angles",
                contact_smoothing: ArrayLike | None = None, clearance_profile: ClearanceProfile | None = None) -> OnsetCurve:
    """ηΠ* against one parameter: `critical_eta_pi` vmapped over `values` in one
    jitted call (host side; values are validated like `Params`).

    The classic picture of directional instability is ``parameter="walk"`` (bit
    walk makes a BHA more prone to spiraling) or ``"flip"``; any traced `Params`
    leaf in `ONSET_PARAMETERS` works (a clearance value is applied to every
    non-ideal stabilizer). Walk and flip values are in radians.

    `kinematics`, `contact_smoothing`, `clearance_profile`: as for `stability_boundary`.
    """
    if parameter not in ONSET_PARAMETERS:
        raise ValueError(f"parameter must be one of {ONSET_PARAMETERS}, got {parameter!r}")
    vals = np.asarray(values, dtype=float).ravel()
    if vals.size == 0:
        raise ValueError("values must not be empty")
    for v in vals:  # the constructor's checks, value by value
        params.replace(**{parameter: float(v)})
    _check_contact(contact, kinematics, contact_smoothing, clearance_profile)
    if contact == "steady" and rss is None:
        raise ValueError('contact="steady" needs rss (the constant RSS force of the steady state)')
    _check_range(eta_pi_range)
    n = _check_int("n", n, 2)
    order = _check_int("order", order, 4)
    with jax.enable_x64(True):
        rss_a = None if rss is None else jnp.asarray(rss, dtype=float)
        # every leaf batched (the varied one with `values`), padded to a power of two
        # (at least 4): one compile serves every parameter and nearby numbers of values;
        # each padded case costs a whole search (about 0.3 s on one core)
        size = max(4, 1 << int(np.ceil(np.log2(vals.size))))
        padded = np.concatenate([vals, np.full(size - vals.size, vals[-1])])
        batch = _batched(params, parameter, jnp.asarray(padded))
        h = _onset_curve_jit(batch, rss_a, jnp.asarray(inclination, float), jnp.asarray(eta_pi_range, float),
                             contact=contact, n=n, order=order)
        h = jax.tree_util.tree_map(lambda x: np.asarray(x)[:vals.size], h)
    return OnsetCurve(parameter, vals, h.eta_pi, h.omega, h.pitch, np.asarray(HOPF_STATUS)[h.status], contact)


def _batched(params: Params, parameter: str, values):
    """`params` with every leaf given a leading batch axis of ``len(values)`` (the
    per-stabilizer ones normalised to ``(B, n − 1)``) and `parameter` set to `values`."""
    B = values.shape[0]
    m = params.n_nonideal
    changes = {}
    for name in LEAF_NAMES:
        v = getattr(params, name)
        if name == parameter:
            v = values
        if v is None:
            continue
        v = jnp.asarray(v, dtype=float)
        shape = (B, m) if name in PER_STABILIZER else (B,)
        if name == parameter and name in PER_STABILIZER:
            v = v[:, None]
        elif name != parameter and name in PER_STABILIZER:
            v = jnp.broadcast_to(v, (m,))[None, :]
        changes[name] = jnp.broadcast_to(v, shape)
    return params._replace_unchecked(**changes)


@functools.partial(jit, static_argnames=("contact", "n", "order"))
def _onset_curve_jit(batch, rss, inclination, eta_range, *, contact, n, order):
    dt = eta_range.dtype

    def one(p):
        return _search(p, rss, inclination, None, eta_range, jnp.full((6,), jnp.nan, dt), jnp.asarray(True),
                       jnp.zeros((2,), dt), jnp.asarray(0, jnp.int32), contact=contact, n=n, order=order,
                       iterations=30)[0]

    return jax.vmap(one)(batch)
