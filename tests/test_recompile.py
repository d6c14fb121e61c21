"""A second call with new values and the same shapes compiles nothing (issue 16): for
each public entry point, a first call compiles, a second with other physical values
(the same static structure) is counted with `jax.monitoring` (tests/compile_count.py).
A behaviour, not a timing: the first-call latencies are measured in
`benchmarks/latency.py`."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from compile_count import count_compiles

import bpm_jax as bpm

BHA = dict(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.2, epsilon=0.1, weight=2.45e-3, clearance=1e-2)
RSS = bpm.rss_step(1.0, (2e-2, 0.0))
L, SPU = 5.0, 20


def p(e, **kw):
    return bpm.Params(**{**BHA, "eta_pi": e, **kw})


CALLS = {
    "simulate": lambda e: bpm.simulate(p(e), RSS, L, SPU).hole_direction,
    "simulate, tilt_limit": lambda e: bpm.simulate(p(e, tilt_limit=0.02), RSS, L, SPU).hole_direction,
    "simulate, ellipse": lambda e: bpm.simulate(p(e, clearance_minor=5e-3, clearance_angle=0.3), RSS, L,
                                                SPU).hole_direction,
    "simulate, exact": lambda e: bpm.simulate(p(e), RSS, L, SPU, kinematics="exact").hole_direction,
    "simulate, controller": lambda e: bpm.simulate(
        p(e), RSS, L, SPU, controller=bpm.PIDHold(kp=e, sensor=bpm.Sensor(offset=0.5))).hole_direction,
    "grad of simulate": lambda e: jax.grad(lambda x: bpm.simulate(p(x), RSS, L, SPU).hole_direction[-1, 0])(
        jnp.asarray(e)),
    "sweep": lambda e: bpm.sweep(p(e), RSS, L, SPU, grid={"eta_pi": e * np.linspace(0.5, 2.0, 4)}).growth_rate,
    "steady_state": lambda e: bpm.steady_state(p(e), (2e-2, 0.0)).curvature,
    "critical_eta_pi": lambda e: bpm.critical_eta_pi(p(0.2, clearance=0.0, walk=e - 0.2)).eta_pi,
    "stability_boundary, ideal": lambda e: bpm.stability_boundary(p(0.2, clearance=0.0, walk=e - 0.2)).abscissa,
    "stability_boundary, steady": lambda e: bpm.stability_boundary(p(0.2, walk=e - 0.2), "steady",
                                                                   rss=(2e-2, 0.0)).abscissa,
}


@pytest.mark.parametrize("name", list(CALLS))
def test_second_call_with_new_values_does_not_compile(name):
    f = CALLS[name]
    a = jax.block_until_ready(f(0.2))
    with count_compiles() as c:
        b = jax.block_until_ready(f(0.23))
    assert c.compiles == 0, f"{name}: {c.compiles} compiles on the second call ({c.slow})"
    # and the second call computed something else (the new value reached the program)
    assert not np.allclose(np.asarray(a), np.asarray(b), rtol=0, atol=0)


def test_library_programs_take_the_fast_compile_option_only_at_the_top_level(monkeypatch):
    # bpm_jax._compile: the option is chosen once; XLA_FLAGS naming it (as conftest does)
    # leaves the choice to XLA, otherwise a top-level call compiles with it
    from jax._src import core

    from bpm_jax import _compile

    assert _compile.compiler_options() == {}  # conftest's XLA_FLAGS names the option
    monkeypatch.setenv("XLA_FLAGS", "--xla_backend_optimization_level=0")
    _compile.compiler_options.cache_clear()
    try:
        assert _compile.compiler_options() == {_compile.FUSION_OPTION: False}
        f = _compile.jit(lambda x, k: jnp.sin(x) * k, static_argnums=(1,))
        x = jnp.linspace(0.0, 1.0, 5)
        f.lower(x, 3).compile()  # the top-level program is the jit with the option...
        assert f._tuned is not f._plain
        np.testing.assert_array_equal(f(x, 3), jnp.sin(x) * 3)
        # ...and inside the user's jit and grad the plain jit is used (JAX refuses
        # compiler options on nested programs, and under grad even at the top); a
        # top-level vmap or jvp re-binds the jit at the top, so it keeps the option
        np.testing.assert_allclose(jax.jit(lambda y: f(y, 2))(x), 2 * jnp.sin(x))
        np.testing.assert_allclose(jax.grad(lambda y: f(y, 2).sum())(x), 2 * jnp.cos(x))
        np.testing.assert_allclose(jax.vmap(lambda y: f(y, 2))(x), 2 * jnp.sin(x))
        np.testing.assert_allclose(jnp.diag(jax.jacfwd(lambda y: f(y, 2))(x)), 2 * jnp.cos(x))
        np.testing.assert_allclose(jax.vmap(jax.grad(lambda y: f(y, 2)))(x), 2 * jnp.cos(x))
        seen = {}

        def probe(name):
            def g(y):
                seen[name] = _compile._top_level()
                return y
            return g

        y0 = jnp.ones(3)
        probe("eager")(y0)
        jax.vmap(probe("vmap"))(y0)
        jax.jvp(probe("jvp"), (y0,), (y0,))
        jax.jacfwd(probe("jacfwd"))(y0)
        jax.vmap(jax.vmap(probe("vmap of vmap")))(jnp.ones((2, 3)))
        jax.jit(probe("jit"))(y0)
        jax.jit(jax.vmap(probe("jit of vmap")))(y0)
        jax.vmap(lambda y: jax.jit(probe("vmap of jit"))(y))(y0)
        jax.grad(lambda y: probe("grad")(y).sum())(y0)
        jax.vmap(jax.grad(lambda y: probe("vmap of grad")(y).sum()))(jnp.ones((2, 3)))
        jax.vjp(probe("vjp"), y0)
        jax.linearize(probe("linearize"), y0)
        jax.make_jaxpr(probe("make_jaxpr"))(y0)
        jax.lax.map(probe("lax.map"), y0)
        assert seen == {"eager": True, "vmap": True, "jvp": True, "jacfwd": True, "vmap of vmap": True,
                        "jit": False, "jit of vmap": False, "vmap of jit": False, "grad": False,
                        "vmap of grad": False, "vjp": False, "linearize": False, "make_jaxpr": False,
                        "lax.map": False}, seen
        assert isinstance(core.trace_ctx.trace, core.EvalTrace)
        # a library entry point at the top level (now with the option) and inside a jit
        # (without) give the same numbers
        from bpm_jax._rollout import _simulate

        monkeypatch.setattr(_simulate, "_tuned", None)
        a = bpm.simulate(p(0.2), RSS, L, SPU).hole_direction
        b = jax.jit(lambda e: bpm.simulate(p(e), RSS, L, SPU).hole_direction)(0.2)
        assert _simulate._tuned is not _simulate._plain
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
        # a top-level vmap (with the option) and a jitted one (without) agree too
        etas = jnp.array([0.2, 0.25])
        va = jax.vmap(lambda e: bpm.simulate(p(e), RSS, L, SPU).hole_direction)(etas)
        vb = jax.jit(jax.vmap(lambda e: bpm.simulate(p(e), RSS, L, SPU).hole_direction))(etas)
        np.testing.assert_allclose(va[0], a, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(va, vb, rtol=1e-12, atol=1e-15)
    finally:
        _compile.compiler_options.cache_clear()
