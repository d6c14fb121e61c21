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
