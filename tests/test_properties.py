"""Property tests (hypothesis) of invariances the physics guarantees.

Each property is an exact statement about model D and its extensions, checked on
random parameters through one compiled rollout (the draws change values, never
shapes, so nothing recompiles):

- **rotation** about the hole axis: the angle formulation without gravity is
  isotropic (the BHA statics act alike on both planes, walk and flip are rotations,
  which commute with any other, and circular walls and the gauge disc are round),
  so rotating the forces and the initial directions by α rotates every output by α;
- **homogeneity**: with circular walls the contact law is positively homogeneous,
  so scaling the forces, the initial directions, the clearances and the tilt limit
  ψ* by λ > 0 scales every output by λ (without gravity). In particular the limit
  cycles of the saturated bit scale with ψ*;
- **superposition**: with ideal stabilizers (zero clearance) and no saturation the
  model is linear, so responses add;
- **shift** along the hole: a straight vertical hole is a rest state (also with
  gravity), so delaying the force schedule by k steps delays the whole response;
- **dtype**: float32 parameters run in float32 (also with x64 on) and stay within
  stated bounds of float64 (`tests/test_dtype.py` has the dtype plumbing).

Draws are derandomised: CI runs the same examples every time.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import bpm_jax as bpm

LENGTH, SPU = 2.4, 25
N = int(LENGTH * SPU)
SEGMENTS = (1.0, 0.8)
FIELDS = ("hole_direction", "bit_tilt", "contact_force", "gauge_force")
PROP = settings(max_examples=12, deadline=None, derandomize=True, database=None)


@functools.partial(jax.jit, static_argnames=("dtype",))
def _run(leaves, forces, incl, dtype=jnp.float64):
    leaves = {k: jnp.asarray(v, dtype) for k, v in leaves.items()}
    p = bpm.Params(SEGMENTS, **leaves)
    tr = bpm.simulate(p, forces.astype(dtype), LENGTH, SPU, initial_inclination=incl.astype(dtype))
    return {k: getattr(tr, k) for k in FIELDS}


def run(leaves, forces, incl, dtype=jnp.float64):
    return jax.tree_util.tree_map(np.asarray, _run(leaves, jnp.asarray(forces), jnp.asarray(incl), dtype=dtype))


def rot(v, a):
    c, s = np.cos(a), np.sin(a)
    v = np.asarray(v)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


unit = st.floats(-1.0, 1.0)


@st.composite
def cases(draw, gravity=False):
    """A non-ideal two-stabilizer BHA with the gauge, a force schedule (a step at a
    random depth, then a second value) and an initial direction."""
    leaves = dict(
        rss_position=draw(st.floats(0.1, 0.9)),
        eta_pi=draw(st.floats(0.15, 1.5)),
        epsilon=draw(st.floats(0.03, 0.3)),
        walk=draw(st.floats(-0.4, 0.4)),
        flip=draw(st.floats(-0.4, 0.4)),
        weight=draw(st.floats(0.0, 0.02)) if gravity else 0.0,
        clearance=draw(st.floats(0.0, 3e-3)),
        tilt_limit=draw(st.sampled_from([2e-3, 5e-3, 1e3])),  # 1e3: never saturates
    )
    k1, k2 = sorted(draw(st.lists(st.integers(0, N - 1), min_size=2, max_size=2)))
    f1 = 0.05 * np.array([draw(unit), draw(unit)])
    f2 = 0.05 * np.array([draw(unit), draw(unit)])
    forces = np.zeros((N, 2))
    forces[k1:] = f1
    forces[k2:] = f2
    incl = 0.01 * np.array([draw(unit), draw(unit)])
    return leaves, forces, incl


def _close(a, b, scale, rtol):
    for k in FIELDS:
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=rtol * max(scale[k], 1e-12), err_msg=k)


def _scale(out):
    return {k: float(np.max(np.abs(v))) for k, v in out.items()}


@PROP
@given(cases(), st.floats(-np.pi, np.pi))
def test_rotation_about_the_hole_axis(case, alpha):
    leaves, forces, incl = case
    base = run(leaves, forces, incl)
    turned = run(leaves, rot(forces, alpha), rot(incl, alpha))
    _close(turned, {k: rot(v, alpha) for k, v in base.items()}, _scale(base), 1e-9)


@PROP
@given(cases(), st.floats(0.1, 10.0))
def test_homogeneity_forces_clearances_and_tilt_limit(case, lam):
    leaves, forces, incl = case
    base = run(leaves, forces, incl)
    scaled = dict(leaves, clearance=lam * leaves["clearance"], tilt_limit=lam * leaves["tilt_limit"])
    out = run(scaled, lam * forces, lam * incl)
    _close(out, {k: lam * v for k, v in base.items()}, {k: lam * s for k, s in _scale(base).items()}, 1e-9)


@PROP
@given(cases(), cases(), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0))
def test_superposition_with_ideal_stabilizers(case1, case2, a, b):
    leaves, f1, i1 = case1
    _, f2, i2 = case2
    linear = dict(leaves, clearance=0.0, tilt_limit=1e3)  # ideal stabilizers, no saturation
    r1, r2 = run(linear, f1, i1), run(linear, f2, i2)
    both = run(linear, a * f1 + b * f2, a * i1 + b * i2)
    expect = {k: a * r1[k] + b * r2[k] for k in FIELDS}
    scale = {k: abs(a) * s1 + abs(b) * s2 for (k, s1), s2 in zip(_scale(r1).items(), _scale(r2).values())}
    _close(both, expect, scale, 1e-9)


@PROP
@given(cases(gravity=True), st.integers(1, 20))
def test_shift_of_the_schedule_along_the_hole(case, k):
    leaves, forces, _ = case
    vertical = np.zeros(2)  # a straight vertical hole is at rest, gravity included
    base = run(leaves, forces, vertical)
    late = np.concatenate([np.zeros((k, 2)), forces[:-k]])
    out = run(leaves, late, vertical)
    scale = _scale(base)
    for name in FIELDS:  # the last sample holds the last step's force: left out
        np.testing.assert_allclose(out[name][k:-1], base[name][:-k - 1], rtol=0, atol=1e-12 * max(scale[name], 1e-12),
                                   err_msg=name)
        assert np.all(out[name][:k] == 0.0), name


@PROP
@given(cases(gravity=True))
def test_float32_within_bounds_of_float64(case):
    """Above the onset (ηΠ ≥ 0.3) perturbations decay, so float32 roundings stay of
    the order of float32's ε times the angles (here ≤ 0.1 rad)."""
    leaves, forces, incl = case
    leaves = dict(leaves, eta_pi=max(leaves["eta_pi"], 0.3))
    r64 = run(leaves, forces, incl)
    r32 = run(leaves, forces.astype(np.float32), incl.astype(np.float32), dtype=jnp.float32)
    for k in FIELDS:
        assert r32[k].dtype == np.float32
        np.testing.assert_allclose(r32[k], r64[k], rtol=0, atol=1e-5 * max(_scale(r64)[k], 1e-3), err_msg=k)
