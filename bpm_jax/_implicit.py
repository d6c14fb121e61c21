"""One implicit-function rule for the library's Newton solves.

`steady_state` (the constant-curvature state) and the Hopf onset search of
`critical_eta_pi` find a root ``r(θ, x) = 0`` by Newton iterations on constants
(no derivative flows through a loop). `implicit_root` then attaches the root's
tangent ``ẋ = −J⁻¹ ∂r/∂θ · θ̇`` (implicit function theorem, ``J = ∂r/∂x``) without
re-evaluating the residual in the forward program: `residual` is traced only when
the result is differentiated, so an undifferentiated solve compiles one residual
(the loop's) instead of two.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

__all__ = ["implicit_root"]


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def implicit_root(residual, x, jac, theta):
    """The root `x` of ``residual(theta, x) = 0`` (found by the caller on constants),
    with its implicit-function tangent in `theta` (a pytree); `jac` is
    ``∂residual/∂x`` at (or one converged step before) the root, or ``None``: then it
    is formed (`jax.jacfwd`) only when the result is differentiated. `residual` must
    be a pure function of its arguments (no closed-over tracers)."""
    del residual, jac, theta
    return x


@implicit_root.defjvp
def _implicit_root_jvp(residual, primals, tangents):
    x, jac, theta = primals
    dtheta = tangents[2]
    x = jax.lax.stop_gradient(x)
    if jac is None:
        jac = jax.jacfwd(lambda z: residual(jax.lax.stop_gradient(theta), z))(x)
    jac = jax.lax.stop_gradient(jac)
    _, dr = jax.jvp(lambda th: residual(th, x), (theta,), (dtheta,))
    return x, -jnp.linalg.solve(jac, dr)
