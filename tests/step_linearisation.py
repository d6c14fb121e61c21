"""Characteristic roots of the discretised simulator itself (test helper).

Independent of `bpm_jax._stability`: no characteristic matrix, no `_linear_law`.
The one-step map of `bpm.step` is linearised with `jax.jacfwd` over the whole state
(bit direction, chord means and every ring-buffer row) about a base state, in
"canonical" coordinates where the buffer holds the oldest row first (the state at
step index 0 stores step ``j`` at row ``j + L``; after one step the buffer is rolled
by one row to restore that order). Its eigenvalues ``μ`` approximate
``exp(s h)`` for the characteristic exponents ``s`` of the delay equation (to the
integrator's order), so ``s ≈ log(μ)/h``.

The base state is the straight hole (ideal/free contact: zero force, no gravity
load at a vertical start) or the constant-curvature state of a constant RSS force,
built from its curvature κ and tilt ψ (Θ0(ξ) = κξ before the bit, θ0 = ψ). Without
gravity the model is invariant under a common rotation of every direction, so the
map's Jacobian is the same at every step of that relative equilibrium.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import bpm_jax as bpm


def _base_state(params, spu, curvature, tilt, contact_force):
    st = bpm.init_state(params, spu)
    h = 1.0 / spu
    L = st.history.shape[0]
    # the stage fractions c of the stored partial integrals, read off a straight
    # hole of unit direction (its rows are c h)
    c = np.asarray(bpm.init_state(params, spu, 1.0).history[0, :, 0]) / h
    j = np.arange(-L, 0)[:, None]  # steps −L..−1 are stored at rows 0..L−1 when index = 0
    k = np.asarray(curvature, float)
    # ∫_{jh}^{jh + c h} κ ξ dξ = κ (c h · j h + (c h)² / 2)
    hist = (c[None, :] * h * j * h + 0.5 * (c[None, :] * h) ** 2)[:, :, None] * k[None, None, :]
    s = np.concatenate([[0.0], np.cumsum(params.segments)])
    chords = -0.5 * (s[:-1] + s[1:])[:, None] * k[None, :]
    return dataclasses.replace(
        st,
        bit_direction=jnp.asarray(tilt, float),
        chords=jnp.asarray(chords),
        history=jnp.asarray(hist),
        contact_force=jnp.asarray(contact_force, float).reshape(st.contact_force.shape),
    )


def steady_state_at_start(params, steps_per_unit, rss=None):
    """The simulator state at ξ = 0 of the relative equilibrium: the straight hole
    (no force) or the constant-curvature state of the constant force `rss`."""
    shape = bpm.init_state(params, steps_per_unit).contact_force.shape
    if rss is None:
        return _base_state(params, steps_per_unit, np.zeros(2), np.zeros(2), np.zeros(shape))
    ss = bpm.steady_state(params, jnp.asarray(rss, float))
    F = np.asarray(ss.contact_force)
    if params.has_tilt_limit:
        F = np.concatenate([F, -np.asarray(ss.gauge_force)[None, :]], axis=0)
    return _base_state(params, steps_per_unit, ss.curvature, ss.bit_tilt, F)


def step_map_roots(params, steps_per_unit, rss=None, *, n_roots=8):
    """Rightmost exponents ``log(μ)/h`` of the linearised step map (excluding the
    rigid rotation μ = 1), sorted by real part, conjugate pairs both present."""
    f = jnp.zeros(2) if rss is None else jnp.asarray(rss, float)
    st0 = steady_state_at_start(params, steps_per_unit, rss)
    n = params.n_stabilizers
    L = st0.history.shape[0]

    def pack(st):
        return jnp.concatenate([st.bit_direction.ravel(), st.chords.ravel(), st.history.ravel()])

    def unpack(z):
        return dataclasses.replace(st0, bit_direction=z[:2], chords=z[2:2 + 2 * n].reshape(n, 2),
                                   history=z[2 + 2 * n:].reshape(L, 3, 2))

    def one(z):
        new, _ = bpm.step(unpack(z), f, params)
        return pack(dataclasses.replace(new, history=jnp.roll(new.history, -1, axis=0)))

    J = np.asarray(jax.jit(jax.jacfwd(one))(pack(st0)))
    mu = np.linalg.eigvals(J)
    s = np.log(mu.astype(complex)) * steps_per_unit
    s = s[np.abs(mu - 1) > 1e-7]  # the rigid rotation (and Y + const) sit at μ = 1
    s = s[np.argsort(-s.real)]
    return s[:n_roots]
