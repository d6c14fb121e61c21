"""float32 parameters run in float32, also with x64 enabled (the suite enables it).

The rollout's dtype is `Params.dtype`, the promotion of the leaves. Static NumPy
constants (segment lengths, the integrator's tableau, the BHA's compliance) and the
walls must follow it: one float64 constant would promote the carry of the scan (a
scan dtype error) or silently compute a float32 problem in float64.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend import core as jcore

import bpm_jax as bpm

F32 = jnp.float32
BASE = dict(segments=(1.0, 0.8), eta_pi=0.25, epsilon=0.1, walk=0.1, flip=0.05, weight=0.01, clearance=1e-3)


def _as32(p):
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, F32), p)


def _float64_values(closed):
    """Every float64 value an operation of a jaxpr (or of its sub-jaxprs) computes
    (weakly typed scalars, Python numbers, adopt the other operand's dtype)."""
    found = []

    def is64(aval):
        return getattr(aval, "dtype", None) == jnp.float64 and not getattr(aval, "weak_type", False)

    def walk(j):
        for e in j.eqns:
            found.extend((str(e.primitive), v.aval) for v in e.outvars if is64(v.aval))
            for p in e.params.values():
                for sub in p if isinstance(p, (list, tuple)) else [p]:
                    if isinstance(sub, jcore.ClosedJaxpr):
                        walk(sub.jaxpr)
                    elif isinstance(sub, jcore.Jaxpr):
                        walk(sub)

    walk(closed.jaxpr)
    return found


def _profile():
    return bpm.ClearanceProfile.washout(1e-3, 0.2, 0.6, 1e-3, spacing=0.1, kind="linear")


CASES = {
    "angles": (dict(), dict()),
    "gauge": (dict(tilt_limit=0.02), dict()),
    "ellipse": (dict(clearance_minor=5e-4, clearance_angle=0.3), dict()),
    "smoothed": (dict(), dict(contact_smoothing=1e-4)),
    "profile": (dict(), dict(clearance_profile=_profile(), contact_smoothing=1e-4)),
    "checkpoint": (dict(), dict(checkpoint=True)),
    "exact": (dict(tilt_limit=0.02), dict(kinematics="exact", rss_frame="high_side", initial_inclination=0.5)),
    "exact-profile": (dict(), dict(kinematics="exact", clearance_profile=_profile())),
}


@pytest.mark.parametrize("case", list(CASES))
def test_float32_rollout_has_no_float64_value(case):
    """Traced only (no compile): the forward rollout, and for the gauge and the exact
    kinematics its reverse-mode gradient."""
    extra, opts = CASES[case]
    p32 = _as32(bpm.Params(**{**BASE, **extra}))
    assert p32.dtype == F32
    rss = jnp.asarray([0.01, 0.0], F32)
    fwd = jax.make_jaxpr(lambda q: bpm.simulate(q, rss, 1.0, 20, **opts).hole_direction)(p32)
    assert _float64_values(fwd) == []
    if case not in ("gauge", "exact"):  # the tangent rules of the solver and both kinematics
        return
    loss = lambda e: jnp.sum(bpm.simulate(p32.replace(eta_pi=e), rss, 1.0, 20, **opts).bit_tilt ** 2)
    bwd = jax.make_jaxpr(jax.grad(loss))(jnp.asarray(0.25, F32))
    assert _float64_values(bwd) == []


@pytest.mark.parametrize("kinematics", ["angles", "exact"])
def test_float32_trajectory_agrees_with_float64(kinematics):
    """With contact, the gauge, walk, flip and gravity. The Kahan-compensated sums keep
    the float32 run within a few float32 roundings of the float64 one (measured 5e-8
    over 150 steps with angles of order 0.1)."""
    p = bpm.Params(**{**BASE, "tilt_limit": 0.02})
    rss = bpm.rss_step(at=0.5, force=(0.05, 0.01))
    t64 = bpm.simulate(p, rss, 3.0, kinematics=kinematics)
    t32 = bpm.simulate(_as32(p), rss, 3.0, kinematics=kinematics)
    for name in ("hole_direction", "bit_tilt", "contact_force", "gauge_force"):
        a, b = np.asarray(getattr(t64, name)), np.asarray(getattr(t32, name))
        assert b.dtype == np.float32, name
        assert np.max(np.abs(a - b)) < 1e-6, name
    assert np.max(np.abs(np.asarray(t64.contact_force))) > 1e-2  # contact does happen
    assert np.max(np.abs(np.asarray(t64.gauge_force))) > 0  # and the gauge saturates


def test_sweep_runs_in_the_params_dtype():
    base = _as32(bpm.Params(**BASE))
    res = bpm.sweep(base, (0.01, 0.0), 2.0, grid={"eta_pi": np.asarray([0.2, 0.3], np.float32)})
    assert res.curvature.dtype == np.float32 and res.final_tilt.dtype == np.float32
    p64 = bpm.Params(**{**BASE, "eta_pi": 0.3})
    ref = bpm.simulate(p64, (0.01, 0.0), 2.0)
    np.testing.assert_allclose(res.final_tilt[1], np.asarray(ref.bit_tilt[-1]), atol=1e-6)


def test_mixed_leaves_promote():
    p = bpm.Params(**{**BASE, "eta_pi": jnp.asarray(0.25, F32)})  # the Python floats are float64 leaves
    assert p.dtype == jnp.float64


def test_onsets_of_float32_params_are_computed_in_float64():
    # the linear analysis needs float64 (its Newton tolerance): float32 Params, with
    # x64 enabled, give the float64 onsets, on the scan and the guess paths alike
    kw = dict(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.2, epsilon=0.1, weight=0.0, clearance=1e-3, walk=0.2)
    p64 = bpm.Params(**kw)
    p32 = _as32(p64)
    assert p32.dtype == jnp.float32
    ref = bpm.critical_eta_pi(p64)
    for h in (bpm.critical_eta_pi(p32), bpm.critical_eta_pi(p32, guess=(float(ref.eta_pi) * 1.01, float(ref.omega)))):
        assert h.eta_pi.dtype == jnp.float64 and h.status_name() == "onset"
        # the float32 rounding of the inputs (ε, the RSS position) moves the onset by ~1e-8
        assert float(h.eta_pi) == pytest.approx(float(ref.eta_pi), rel=1e-6)
