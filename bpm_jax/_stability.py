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

Gravity is linearised about `inclination` (its factor sin⟨Θ⟩_(1) becomes
cos(inclination) times the plane-2 chord perturbation). ``s = 0`` is always a root
(a rigid rotation of the whole hole); it is reported and excluded from stability.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._bha import bha_statics, contact_compliance
from ._bit import bit_rate, hole_direction
from ._params import Params, _values

__all__ = ["contact_tangent", "characteristic_matrix", "generator_matrix", "linear_boundaries", "stability_boundary", "StabilityBoundary", "linear_stability", "critical_eta_pi", "StabilityResult", "HopfPoint"]

_CONTACTS = ("ideal", "free", "steady")


def _check_contact(contact):
    if contact not in _CONTACTS:
        raise ValueError(f"contact must be one of {_CONTACTS}, got {contact!r}")


def contact_tangent(params: Params, rss_force, inclination=0.0):
    """Tangent ``∂F/∂q`` (shape (m, 2, m, 2)) of the contact forces at the steady state
    that the constant `rss_force` leads to, from the contact solve's implicit JVP: on
    the wall it holds the stabilizer radially and lets it slide with the wall
    curvature's tangential stiffness; a floating stabilizer has zero tangent."""
    from ._steady import steady_state
    from ._step import _solve_walls, param_walls

    ss = steady_state(params, rss_force, inclination)
    C = jnp.asarray(contact_compliance(params.segments))
    walls = param_walls(params, C.dtype)  # (an ellipse: its local curvature replaces 1/R̃*)
    q_ss = ss.stabilizer_offset - jnp.einsum("ij,jp->ip", C, ss.contact_force)
    return jax.jacfwd(lambda q: _solve_walls(q, C, walls, ss.contact_force, 2, 10))(q_ss)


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


def characteristic_matrix(params: Params, s, contact: str = "ideal", inclination=0.0, rss_force=None,
                          tangent=None, *, segments=None):
    """``Δ(s)`` (4 × 4 complex) acting on ``(v2, v3, w2, w3)``; ``det Δ(s) = 0`` at roots.

    For ``contact="steady"`` give the constant `rss_force` (or a precomputed
    `tangent` from `contact_tangent`). `segments` optionally overrides the values
    of ``params.segments`` (same length, λ_(1) = 1) with an array that may be
    traced, so the linear analysis vmaps and differentiates over λ values
    (ideal and free contact).
    """
    _check_contact(contact)
    segs = _segment_values(params, segments, contact)
    if contact == "steady" and tangent is None:
        if rss_force is None:
            raise ValueError('contact="steady" needs rss_force (the constant RSS force of the steady state)')
        tangent = contact_tangent(params, rss_force, inclination)
    seg = jnp.asarray(segs)
    sk = jnp.concatenate([jnp.zeros(1, seg.dtype), jnp.cumsum(seg)])
    s = jnp.asarray(s, dtype=complex)
    small = jnp.abs(s) < 1e-12
    s_safe = jnp.where(small, 1.0, s)
    phi = jnp.where(small, 1.0, (jnp.exp(-s_safe * sk[:-1]) - jnp.exp(-s_safe * sk[1:])) / (s_safe * seg))
    cols = []
    for j in range(4):
        u = jnp.zeros(4, dtype=complex).at[j].set(1.0)
        v, w = u[:2], u[2:]
        rate, direction = _linear_law(params, phi[:, None] * v[None, :], w, contact, inclination, tangent, segs)
        cols.append(jnp.concatenate([s * w - rate, v - direction]))
    return jnp.stack(cols, axis=1)


def _linear_law(params, chords, w, contact, inclination, tangent, segments=None):
    """Linearised bit law for chord-mean perturbations `chords` (n, 2) and bit
    perturbation `w` (2,): returns (dθ0/dξ, Θ0), both linear in the inputs."""
    m = params.n_nonideal
    dt = chords.dtype
    segments = params.segments if segments is None else segments
    C = jnp.asarray(contact_compliance(segments), dtype=dt)
    zf = jnp.zeros((m, 2), dtype=dt)
    zr = jnp.zeros((2,), dtype=dt)
    g = chords - w[None, :]
    load = jnp.stack([-params.weight * jnp.cos(inclination) * chords[0, 0], 0.0 * chords[0, 0]])
    free = bha_statics(segments, g, zr, params.rss_position, load, zf)
    if contact == "ideal" and m:
        fc = -jnp.linalg.solve(C, free.deflection)
    elif contact == "steady" and m:
        fc = jnp.einsum("iajb,jb->ia", jnp.asarray(tangent, dtype=dt), free.deflection)
    else:
        fc = zf
    r = bha_statics(segments, g, zr, params.rss_position, load, fc)
    # the bit law of the simulator
    rate = bit_rate(r.bit_moment, params.eta_pi, params.epsilon, params.flip)
    return rate, hole_direction(w, r.bit_force, params.eta_pi, params.walk)


def _det(params, s, contact, inclination, tangent=None, segments=None):
    return jnp.linalg.det(characteristic_matrix(params, s, contact, inclination, tangent=tangent, segments=segments))


def _newton_roots(params, starts, contact, inclination, iterations, tangent):
    f = lambda s: _det(params, s, contact, inclination, tangent)
    df = jax.grad(f, holomorphic=True)

    def one(s):
        def body(_, s):
            step = f(s) / df(s)
            return jnp.where(jnp.isfinite(step), s - step, s)

        return jax.lax.fori_loop(0, iterations, body, s)

    return jax.vmap(one)(starts)


def _sigma_min(params, s, contact, inclination, tangent=None):
    return jnp.linalg.svd(characteristic_matrix(params, s, contact, inclination, tangent=tangent),
                          compute_uv=False)[-1]


def _dde_matrices(params, contact, inclination, tangent):
    """Point-delay form of the linearised model.

    With ``Y = ∫ Θ0 dξ`` the chord means are point differences
    ``⟨Θ⟩_(k) = (Y(ξ − s̃_{k−1}) − Y(ξ − s̃_k))/λ_(k)``, so ``x = (θ0, Y)`` obeys
    ``x' = Σ_k A_k x(ξ − s̃_k)`` (k = 0..n, s̃_0 = 0). Returns ``A`` (n+1, 4, 4).
    The extra root s = 0 of this form (Y + const) adds to the rigid rotation.
    """
    n = params.n_stabilizers
    seg = jnp.asarray(params.segments)
    dt = jnp.result_type(float)

    def rhs(theta0, Y):
        chords = (Y[:-1] - Y[1:]) / seg[:, None]
        rate, Theta = _linear_law(params, chords, theta0, contact, inclination, tangent)
        return jnp.concatenate([rate, Theta])

    z2, zY = jnp.zeros(2, dt), jnp.zeros((n + 1, 2), dt)
    Jt = jax.jacfwd(rhs, 0)(z2, zY)  # (4, 2)
    JY = jax.jacfwd(rhs, 1)(z2, zY)  # (4, n+1, 2)
    A = jnp.zeros((n + 1, 4, 4), dt)
    A = A.at[0, :, :2].set(Jt)
    return A.at[:, :, 2:].set(jnp.moveaxis(JY, 1, 0))


def _chebyshev(M: int, tau: float, lags):
    """Nodes on [−τ, 0] (node 0 at 0), differentiation matrix and the Lagrange
    basis evaluated at ``−lag`` for each lag (numpy)."""
    j = np.arange(M + 1)
    t = np.cos(np.pi * j / M)
    c = np.where((j == 0) | (j == M), 2.0, 1.0) * (-1.0) ** j
    X = t[:, None] - t[None, :]
    D = np.outer(c, 1 / c) / (X + np.eye(M + 1))
    D -= np.diag(D.sum(axis=1))
    nodes = tau * (t - 1) / 2
    D *= 2 / tau
    bw = (-1.0) ** j * np.where((j == 0) | (j == M), 0.5, 1.0)
    L = np.zeros((len(lags), M + 1))
    for k, lag in enumerate(lags):
        d = -lag - nodes
        hit = np.abs(d) < 1e-13 * max(tau, 1.0)
        if hit.any():
            L[k, np.argmax(hit)] = 1.0
        else:
            q = bw / d
            L[k] = q / q.sum()
    return nodes, D, L


def generator_matrix(params: Params, contact: str = "ideal", *, inclination=0.0, tangent=None, order: int = 64):
    """Chebyshev pseudospectral discretisation of the infinitesimal generator.

    The state ``x = (θ0, Y)`` on the history interval [−λ, 0] is represented by its
    values at ``order + 1`` Chebyshev points; the rows of node 0 carry the delay
    equation, the others the derivative (the approach of TRACE-DDE). The
    eigenvalues approximate the rightmost characteristic roots with spectral
    accuracy (a double zero: the rigid rotation and ``Y`` + const). Returns a
    real ``(4 (order + 1))²`` matrix.
    """
    A = _dde_matrices(params, contact, inclination, tangent)
    lags = np.concatenate([[0.0], np.cumsum(params.segments)])
    _, D, L = _chebyshev(order, float(lags[-1]), lags)
    top = jnp.einsum("kab,kj->ajb", A, jnp.asarray(L, A.dtype)).reshape(4, -1)
    rest = jnp.kron(jnp.asarray(D[1:], A.dtype), jnp.eye(4, dtype=A.dtype))
    return jnp.concatenate([top, rest], axis=0)


@jax.jit
def _eigvals(G):
    return jnp.linalg.eigvals(G)


_generator_jit = jax.jit(generator_matrix, static_argnames=("contact", "order"))


def _spectral_starts(params, contact, inclination, tangent, order, region):
    G = _generator_jit(params, contact, inclination=inclination, tangent=tangent, order=order)
    ev = np.asarray(_eigvals(G))
    re_min, im_max = region
    keep = np.isfinite(ev) & (ev.real > re_min) & (np.abs(ev.imag) < im_max)
    ev = ev[keep]
    # a fixed number of starts, so the Newton refinement compiles once per order
    return np.concatenate([ev, np.full(G.shape[0] - ev.size, ev[0] if ev.size else 0.0)])


@functools.partial(jax.jit, static_argnums=(2,))
def _sigma_many(params, s, contact, inclination, tangent):
    return jax.vmap(lambda z: _sigma_min(params, z, contact, inclination, tangent))(s)


class StabilityResult(NamedTuple):
    """Rightmost non-zero characteristic roots (per unit ℓ1), sorted by real part.

    `residuals` are the smallest singular values of Δ(s) at each root;
    `zero_root_residual` that at s = 0 (the structural rigid-rotation root);
    `stable` is True when every reported root has a negative real part.
    """

    roots: np.ndarray
    residuals: np.ndarray
    zero_root_residual: float
    stable: bool


def _default_starts(re=(-6.0, 2.0), im_max=40.0):
    r = np.linspace(re[0], re[1], 9)
    i = np.concatenate([-np.linspace(0.3, im_max, 24), np.linspace(0.3, im_max, 24)])
    return (r[:, None] + 1j * i[None, :]).ravel()


def linear_stability(params: Params, contact: str = "ideal", rss=None, *, n_roots: int = 6, inclination=0.0,
                     method: str = "spectral", order: int = 64, region=(-8.0, 60.0), starts=None,
                     iterations: int = 60) -> StabilityResult:
    """Rightmost characteristic roots for a fixed contact set (host-side helper).

    ``method="spectral"`` (default): the eigenvalues of the Chebyshev
    discretisation of the infinitesimal generator (`generator_matrix`, `order`
    nodes) inside `region` = (min Re s, max |Im s|) are refined by Newton's method
    on ``det Δ(s)``, so no root in the region is missed. ``method="grid"``: Newton
    from a grid of starts (Re s ∈ [−6, 2], |Im s| ≤ 40, or `starts`). Converged,
    distinct, non-zero roots are returned with the smallest singular value of Δ at
    each. ``contact="steady"`` linearises about the constant-curvature state of
    the constant RSS force `rss` (2,), with the contact tangent from the NCP's JVP.
    """
    _check_contact(contact)
    if method not in ("spectral", "grid"):
        raise ValueError(f'method must be "spectral" or "grid", got {method!r}')
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 4:
        raise ValueError(f"order must be an integer ≥ 4, got {order!r}")
    with jax.enable_x64(True):
        tangent = None
        if contact == "steady":
            if rss is None:
                raise ValueError('contact="steady" needs rss (the constant RSS force of the steady state)')
            tangent = contact_tangent(params, jnp.asarray(rss, dtype=float), inclination)
        if method == "spectral":
            starts = _spectral_starts(params, contact, inclination, tangent, int(order), region)
        elif starts is None:
            starts = _default_starts()
        starts = np.asarray(starts, dtype=complex)
        if starts.size == 0:
            zero = float(_sigma_many(params, jnp.zeros(1, complex), contact, inclination, tangent)[0])
            return StabilityResult(np.zeros(0, complex), np.zeros(0), zero, True)
        roots = np.asarray(jax.jit(_newton_roots, static_argnums=(2, 4))(params, jnp.asarray(starts), contact,
                                                                        inclination, iterations, tangent))
        res = np.asarray(_sigma_many(params, jnp.asarray(roots), contact, inclination, tangent))
        zero = float(_sigma_many(params, jnp.zeros(1, complex), contact, inclination, tangent)[0])
    keep = np.isfinite(roots) & (res < 1e-8) & (np.abs(roots) > 1e-6)
    roots, res = roots[keep], res[keep]
    # rightmost first; a conjugate-like pair is ordered by imaginary part (positive first)
    order = np.lexsort((-roots.imag, -np.round(roots.real, 9)))
    uniq, ures = [], []
    for r, e in zip(roots[order], res[order]):
        if not any(abs(r - u) < 1e-7 * max(1.0, abs(r)) for u in uniq):
            uniq.append(r)
            ures.append(e)
        if len(uniq) == n_roots:
            break
    uniq = np.array(uniq)
    return StabilityResult(uniq, np.array(ures), zero, bool(np.all(uniq.real < 0)) if len(uniq) else True)


class HopfPoint(NamedTuple):
    """Critical ηΠ where a root pair crosses the imaginary axis, its frequency ω (per
    unit ℓ1), the pitch 2π/ω (units of ℓ1) and the residual |det Δ(iω)|."""

    eta_pi: jax.Array
    omega: jax.Array
    pitch: jax.Array
    residual: jax.Array


def critical_eta_pi(params: Params, contact: str = "ideal", rss=None, *, guess=(0.15, 4.7), inclination=0.0,
                    iterations: int = 30, segments=None) -> HopfPoint:
    """Hopf point: solve ``det Δ(iω; ηΠ) = 0`` for real ``(ηΠ, ω)`` by Newton's method.

    Jittable and vmappable over the other parameters (ε, Δ, walk, flip, weight,
    and the λ values through `segments`, an array overriding ``params.segments``
    for ideal and free contact). `guess` = (ηΠ, ω) starts the iteration (the
    benchmark's crossing by default); continue from a neighbour when sweeping. The
    ηΠ of `params` is ignored. Multiply `pitch` by ℓ1 for metres. For
    ``contact="steady"`` the steady state of the constant force `rss` is recomputed
    at each ηΠ.
    """
    _check_contact(contact)
    if contact == "steady" and rss is None:
        raise ValueError('contact="steady" needs rss (the constant RSS force of the steady state)')
    segs = None if segments is None else _segment_values(params, segments, contact)

    def F(x):
        p = params._replace_unchecked(eta_pi=x[0])
        tangent = contact_tangent(p, rss, inclination) if contact == "steady" else None
        d = _det(p, 1j * x[1], contact, inclination, tangent, segs)
        return jnp.stack([d.real, d.imag])

    def body(_, x):
        step = jnp.linalg.solve(jax.jacfwd(F)(x), F(x))
        return jnp.where(jnp.all(jnp.isfinite(step)), x - step, x)

    x = jax.lax.fori_loop(0, iterations, body, jnp.asarray(guess, dtype=jnp.result_type(float)))
    r = jnp.max(jnp.abs(F(x)))
    return HopfPoint(x[0], jnp.abs(x[1]), 2 * jnp.pi / jnp.abs(x[1]), r)


@functools.partial(jax.jit, static_argnames=("contact", "order"))
def _abscissa_batch(params, etas, contact, rss, inclination, order):
    def one(e):
        p = params._replace_unchecked(eta_pi=e)
        tangent = contact_tangent(p, rss, inclination) if contact == "steady" else None
        ev = jnp.linalg.eigvals(generator_matrix(p, contact, inclination=inclination, tangent=tangent, order=order))
        nonzero = jnp.abs(ev) > 1e-5
        re = jnp.where(nonzero, ev.real, -jnp.inf)
        k = jnp.argmax(re)
        return re[k], jnp.abs(ev[k].imag)

    return jax.vmap(one)(etas)


class StabilityBoundary(NamedTuple):
    """Where the rightmost non-zero root crosses the imaginary axis along ηΠ.

    - `onset`: the largest crossing at which stability is lost as ηΠ decreases
      (stable just above it), i.e. the ηΠ* a designer wants to stay above; NaN when
      there is none in the scanned range (``has_onset`` False).
    - `omega`, `pitch`: frequency and pitch 2π/ω (ℓ1) at `onset` (NaN likewise).
    - `crossings`, `crossing_omega`: every refined crossing in the range, and
      `loses_stability` (True where the system is unstable just below).
    - `eta_pi`, `abscissa`: the scan (ηΠ grid and max Re s of the non-zero roots).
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


def stability_boundary(params: Params, contact: str = "ideal", rss=None, *, eta_pi_range=(0.02, 2.0), n: int = 40,
                       inclination=0.0, order: int = 32) -> StabilityBoundary:
    """Scan the spectral abscissa over ηΠ and locate the Hopf crossings (host side).

    The abscissa (max Re s over the non-zero eigenvalues of `generator_matrix`) is
    evaluated on `n` log-spaced ηΠ in `eta_pi_range`; each sign change is refined
    by `critical_eta_pi` started there, so no branch is missed within the range
    (unlike `critical_eta_pi` alone, which follows the branch nearest its guess).
    ``contact="steady"`` recomputes the steady state of the constant `rss` force
    at every ηΠ (a stabilizer may be on the wall at one ηΠ and float at another).
    """
    _check_contact(contact)
    lo, hi = (float(v) for v in eta_pi_range)
    if not (0 < lo < hi and np.isfinite(hi)):
        raise ValueError(f"eta_pi_range must be 0 < low < high, got {eta_pi_range!r}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise ValueError(f"n must be an integer ≥ 2, got {n!r}")
    if contact == "steady" and rss is None:
        raise ValueError('contact="steady" needs rss (the constant RSS force of the steady state)')
    with jax.enable_x64(True):
        etas = np.geomspace(lo, hi, int(n))
        rss_a = None if rss is None else jnp.asarray(rss, dtype=float)
        a, w = (np.asarray(x) for x in _abscissa_batch(params, jnp.asarray(etas), contact, rss_a,
                                                         jnp.asarray(inclination, float), int(order)))
        crossings, omegas, loses = [], [], []
        for i in np.where(np.sign(a[:-1]) != np.sign(a[1:]))[0]:
            # the crossing from the linear interpolation of the abscissa, then Newton
            t = a[i] / (a[i] - a[i + 1])
            guess = (etas[i] + t * (etas[i + 1] - etas[i]), 0.5 * (w[i] + w[i + 1]))
            h = _critical_jit(params, contact, rss_a, jnp.asarray(guess), jnp.asarray(inclination, float))
            e_c, om, res = float(h.eta_pi), float(h.omega), float(h.residual)
            if not (np.isfinite(e_c) and etas[i] * 0.8 <= e_c <= etas[i + 1] * 1.25 and res < 1e-8):
                # Newton left the bracket (e.g. a real root crossing): keep the interpolated point
                e_c, om = float(guess[0]), float(guess[1])
            crossings.append(e_c)
            omegas.append(om)
            loses.append(bool(a[i] > 0 > a[i + 1]))
    crossings, omegas, loses = np.array(crossings), np.array(omegas), np.array(loses, dtype=bool)
    if loses.any():
        k = int(np.argmax(np.where(loses, crossings, -np.inf)))
        onset, om = crossings[k], omegas[k]
    else:
        onset, om = np.nan, np.nan
    return StabilityBoundary(float(onset), float(om), float(2 * np.pi / om) if om == om and om > 0 else float("nan"),
                             bool(loses.any()), crossings, omegas, loses, etas, a)


@functools.partial(jax.jit, static_argnums=(1,))
def _critical_jit(params, contact, rss, guess, inclination):
    return critical_eta_pi(params, contact, rss, guess=guess, inclination=inclination)


def linear_boundaries(params: Params, rss_force, clearances, *, eta_pi_range=(0.02, 2.0), n: int = 40,
                      inclination=0.0, order: int = 32) -> dict:
    """The three linear stability boundaries for an (ηΠ, R̃*) map (host side).

    Returns ``{"ideal": ηΠ*, "free": ηΠ*, "steady": (clearances, ηΠ*(R̃*))}``: the
    onsets of `stability_boundary` (NaN where there is none in range). The steady
    boundary linearises about the steady state of the constant `rss_force` for
    each clearance (the same clearance for every non-ideal stabilizer).
    Ready for `bpm_jax.plot.stability_map(..., boundaries=...)`.
    """
    kw = dict(eta_pi_range=eta_pi_range, n=n, inclination=inclination, order=order)
    cl = np.asarray(clearances, dtype=float).ravel()
    steady = [stability_boundary(params.replace(clearance=float(c)), "steady", rss_force, **kw).onset for c in cl]
    return {
        "ideal": stability_boundary(params, "ideal", **kw).onset,
        "free": stability_boundary(params, "free", **kw).onset,
        "steady": (cl, np.asarray(steady)),
    }
