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
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._implicit import implicit_root
from ._options import _check_int
from ._params import Params, _values
from ._stability import _E_PLUS, _delta, _law_matrix, critical_eta_pi

__all__ = ["RotatingWave", "spiral_limit_cycle", "spiral_branch", "WAVE_STATUS"]

#: Meaning of `RotatingWave.status` (an integer index into this tuple).
WAVE_STATUS = (
    "spiral",  # a rotating wave with a ≥ 0 (the gauge pushes back), Newton converged along the branch
    "no_onset",  # critical_eta_pi found no onset to start the branch from
    "above_onset",  # ηΠ ≥ ηΠ*: the straight hole is stable, no saturated spiral is born there
    "not_converged",  # Newton did not converge along the continuation
    "negative_gain",  # converged to a < 0: not a saturated gauge (Λ ≥ 0 is violated)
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
      `WAVE_STATUS`, see `status_name`).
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

    def status_name(self):
        """`status` as names (numpy array of str, or a str for a single wave)."""
        s = np.asarray(self.status)
        names = np.asarray(WAVE_STATUS)[s]
        return str(names) if names.ndim == 0 else names

    def spiral_radius_m(self, scales) -> Any:
        """`spiral_radius` in metres, for the `Scales` of `from_physical`."""
        return self.spiral_radius * scales.length


def _whirl_block(params: Params, x):
    """``e₊ᴴ Δ(iω; a) e₊`` (2 × 2 complex, on the forward-whirl components (V, W) of
    the hole and bit directions) at ``x = (ω, a)``, ω signed (ω < 0: the backward whirl)."""
    # ideal stabilizers (held at the centre), no gravity: the isotropic linear law
    law = _law_matrix(params._replace_unchecked(weight=jnp.zeros_like(params.weight)), "ideal", 0.0, None,
                      gauge_gain=x[1])
    D = _delta(law, params.segments, 1j * x[0])
    E = jnp.asarray(_E_PLUS, D.dtype)
    return E.conj().T @ D @ E


def _wave_residual(params: Params, x):
    d = jnp.linalg.det(_whirl_block(params, x))
    return jnp.stack([d.real, d.imag])


def _amplitudes(params: Params, x, tilt):
    """Hole-direction amplitude for |ψ| = `tilt`: the block's null vector (V, W),
    ψ's component W − V."""
    B = _whirl_block(params, x)
    r0 = jnp.stack([-B[0, 1], B[0, 0]])
    r1 = jnp.stack([B[1, 1], -B[1, 0]])
    use0 = jnp.sum(jnp.abs(B[0]) ** 2) >= jnp.sum(jnp.abs(B[1]) ** 2)
    V, W = jnp.where(use0, r0, r1)
    return tilt * jnp.abs(V) / jnp.abs(W - V)


@functools.partial(jax.jit, static_argnames=("steps", "iterations"))
def _wave(params: Params, eta_star, omega_star, *, steps, iterations):
    dt = jnp.result_type(float)
    const = jax.tree_util.tree_map(jax.lax.stop_gradient, params)
    eta_star = jax.lax.stop_gradient(jnp.asarray(eta_star, dt))
    omega_star = jax.lax.stop_gradient(jnp.asarray(omega_star, dt))
    target = jnp.asarray(const.eta_pi, dt)
    tol = 0.1 * jnp.sqrt(jnp.finfo(dt).eps)

    # the sense: which whirl the Hopf pair (ω*, a = 0) belongs to
    d_fwd = jnp.linalg.det(_whirl_block(const._replace_unchecked(eta_pi=eta_star), jnp.stack([omega_star, 0.0])))
    d_bwd = jnp.linalg.det(_whirl_block(const._replace_unchecked(eta_pi=eta_star), jnp.stack([-omega_star, 0.0])))
    sense = jnp.where(jnp.abs(d_fwd) <= jnp.abs(d_bwd), 1.0, -1.0).astype(dt)

    def newton(p, x):
        def body(_, c):
            x, step, J = c
            J, r = jax.jacfwd(lambda z: (lambda v: (v, v))(_wave_residual(p, z)), has_aux=True)(x)
            step = jnp.linalg.solve(J, r)
            ok = jnp.all(jnp.isfinite(step))
            return jnp.where(ok, x - step, x), jnp.where(ok, step, jnp.inf), J

        init = (x, jnp.full((2,), jnp.inf, dt), jnp.eye(2, dtype=dt))
        x, step, J = jax.lax.fori_loop(0, iterations, body, init)
        return x, jnp.all(jnp.abs(step) <= tol * (1 + jnp.abs(x))), J

    # continuation from the Hopf point to the target ηΠ, each step's Newton started
    # from the previous root
    etas = eta_star + (target - eta_star) * jnp.arange(1, steps + 1, dtype=dt) / steps

    def cont(c, eta):
        x, ok, _ = c
        x, conv, J = newton(const._replace_unchecked(eta_pi=eta), x)
        return (x, ok & conv, J), None

    x0 = jnp.stack([sense * omega_star, jnp.zeros((), dt)])
    (x, ok, J), _ = jax.lax.scan(cont, (x0, jnp.isfinite(eta_star), jnp.eye(2, dtype=dt)), etas)
    residual = jnp.max(jnp.abs(_wave_residual(const, x)))
    ok = ok & jnp.all(jnp.isfinite(x))
    x_safe = jnp.where(ok, x, jnp.stack([sense, 1.0]).astype(dt))
    J_safe = jnp.where(ok, J, jnp.eye(2, dtype=dt))
    x_out = implicit_root(_wave_residual, x_safe, J_safe, params)
    omega = jnp.abs(x_out[0])
    a = x_out[1]
    tilt = jnp.asarray(params.tilt_limit, dt)
    amp = _amplitudes(params, x_out, tilt)
    status = jnp.where(~jnp.isfinite(eta_star), 1, jnp.where(target >= eta_star, 2,
                                                                jnp.where(~ok, 3, jnp.where(a < 0, 4, 0))))
    good = status == 0
    nan = jnp.asarray(jnp.nan, dt)
    pick = lambda v: jnp.where(good, v, nan)
    return RotatingWave(
        eta_pi=target, onset=eta_star, omega=pick(omega), pitch=pick(2 * jnp.pi / omega), sense=pick(sense),
        gauge_gain=pick(a), gauge_force=pick(a * tilt), tilt_amplitude=pick(tilt), direction_amplitude=pick(amp),
        curvature_amplitude=pick(omega * amp), spiral_radius=pick(amp / omega), residual=residual,
        converged=ok, status=status.astype(jnp.int32))


def spiral_limit_cycle(params: Params, *, steps: int = 16, iterations: int = 12,
                       onset: Any = None) -> RotatingWave:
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

    Traced values are not checked: the wave holds the stabilizers at the hole centre and
    leaves gravity out whatever the clearance and weight.

    Jittable and vmappable over every traced parameter (ηΠ, ε, Δ, walk, flip, ψ*);
    differentiable by the implicit function theorem at the root, so d(pitch)/d(walk)
    is one `jax.grad`. Not yet covered: non-ideal stabilizers that float or stay on the
    wall all around the cycle, the stability (Floquet) of the wave, and cycles that are
    not rotating waves (gravity, a steering force, planar rippling): those need the
    shooting method of the limit-cycle roadmap; the function refuses them.
    """
    steps, iterations = _check_wave(params, steps, iterations)
    if onset is None:  # the branch's start only: no derivative flows through the search
        onset = critical_eta_pi(jax.tree_util.tree_map(jax.lax.stop_gradient, params), "ideal")
    hp = onset
    return _wave(params, hp.eta_pi, hp.omega, steps=steps, iterations=iterations)


def spiral_branch(params: Params, fractions: Any = None, *, steps: int = 16, iterations: int = 12) -> RotatingWave:
    """The rotating-wave branch at ηΠ = `fractions` × ηΠ* (default 24 values from 0.3
    to 0.99): one onset search, then `spiral_limit_cycle` vmapped over ηΠ. Returns a
    `RotatingWave` whose fields have one value per fraction (`eta_pi` the ηΠ values),
    e.g. for `bpm_jax.plot.limit_cycle` (amplitude and pitch against ηΠ)."""
    fr = np.linspace(0.3, 0.99, 24) if fractions is None else np.asarray(fractions, dtype=float)
    if fr.ndim != 1 or fr.size == 0 or not np.all(np.isfinite(fr)) or np.any(fr <= 0):
        raise ValueError(f"fractions must be a non-empty 1-D array of positive numbers, got {fr!r}")
    _check_wave(params, steps, iterations)
    hp = critical_eta_pi(jax.tree_util.tree_map(jax.lax.stop_gradient, params), "ideal")
    etas = jnp.asarray(fr, dtype=jnp.result_type(float)) * hp.eta_pi
    return jax.vmap(lambda e: spiral_limit_cycle(params._replace_unchecked(eta_pi=e), steps=steps,
                                                 iterations=iterations, onset=hp))(etas)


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
    if params.n_nonideal:
        c = _values(params.clearance)
        if (c is not None and np.any(c != 0)) or params.has_ellipse:
            raise ValueError("spiral_limit_cycle supports ideal stabilizers only (every clearance 0): with a "
                             "clearance the stabilizers' contact along the cycle is not modelled here yet")
    steps = _check_int("steps", steps, 1)
    iterations = _check_int("iterations", iterations, 1)
    return steps, iterations
