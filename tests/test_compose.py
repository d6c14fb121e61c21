"""Every option composes: kinematics × walls through every front end of the one rollout.

The rollout composes a kinematics (angles, exact), walls (circles with the bit gauge,
ellipses, a clearance profile, smoothed walls) and an observer. The front ends must
agree with `simulate`, the reference they are built on: `sweep`'s metrics equal
reductions of the trajectory, a `FinalState` run equals its last sample, and a
checkpointed gradient equals the plain one. Compiles dominate the cost, so this file
holds the combinations no other test runs.
(The refactor that made the core one rollout was checked against the pre-refactor code
paths to 1e-12 for this matrix; these checks keep the front ends from forking again.)
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bpm_jax as bpm
from bpm_jax._trajectory import SHARED_FIELDS

# a two-stabilizer BHA: every wall type, the gauge row and the smoothing, at a few
# seconds' compile per front end (three stabilizers take ~5x longer to compile)
BASE = dict(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.3, epsilon=0.1, walk=0.1, flip=0.05, weight=0.01)
RSS = bpm.rss_step(1.0, (0.02, 0.006))
L, SPU, W = 4.0, 20, 1.0


def _profile():
    return bpm.ClearanceProfile.washout(np.array([0.006]), 2.0, 3.0, 0.006, spacing=0.25, length=8.0,
                                        minor_enlargement=0.002, angle=0.3)


WALLS = {
    "circle+gauge": (dict(clearance=0.006, tilt_limit=0.015), {}),
    "ellipse": (dict(clearance=0.008, clearance_minor=0.004, clearance_angle=0.4), {}),
    "profile+smooth": (dict(clearance=0.006), dict(clearance_profile=_profile(), contact_smoothing=0.01)),
}


@pytest.mark.parametrize("kin,wall", [("exact", "ellipse")])
def test_front_ends_agree(kin, wall):
    # (the other combinations: test_sweep.py runs sweep with smoothing and a profile for
    # both kinematics, test_saturation.py with the gauge, test_exact.py vmap and grad)
    pw, kw = WALLS[wall]
    kw = dict(kw, kinematics=kin, initial_inclination=0.2)
    p = bpm.Params(**BASE, **pw)
    etas = [0.2, 0.45]
    N = int(L * SPU)
    trs = [bpm.simulate(p.replace(eta_pi=e), RSS, L, SPU, **kw) for e in etas]
    assert max(float(np.max(np.abs(np.asarray(t.contact_force)))) for t in trs) > 0  # contact happens
    # sweep: the StabilityMetrics observer on the same rollout, vmapped
    r = bpm.sweep(p, RSS, L, SPU, grid={"eta_pi": etas}, window=W, **kw)
    for i, tr in enumerate(trs):
        assert all(hasattr(tr, f) for f in SHARED_FIELDS)  # one trajectory family
        Theta, psi = np.asarray(tr.hole_direction), np.asarray(tr.bit_tilt)
        np.testing.assert_allclose(r.final_direction[i], Theta[-1], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(r.final_tilt[i], psi[-1], rtol=1e-12, atol=1e-15)
        F = np.linalg.norm(np.asarray(tr.contact_force), axis=-1)[:N]
        np.testing.assert_allclose(r.max_contact_force[i], F.max(axis=0), rtol=1e-12)
        assert r.ncp_residual_max[i] == pytest.approx(float(np.asarray(tr.ncp_residual)[:N].max()), abs=1e-15)
        seg = psi[N - int(W * SPU):N]
        assert r.amplitude[i] == pytest.approx(np.max((seg.max(0) - seg.min(0)) / 2), rel=1e-12)


@pytest.mark.parametrize("kin,wall", [("exact", "ellipse")])
def test_checkpointed_gradient_equals_plain(kin, wall):
    # FinalState: the last sample of simulate's trajectory, recorded without the others
    pw, kw = WALLS[wall]
    p = bpm.Params(**BASE, **pw)

    def loss(eta, f, ck):
        t = bpm.simulate(p.replace(eta_pi=eta), bpm.rss_step(1.0, f), L, SPU, kinematics=kin, checkpoint=ck,
                         observer=bpm.FinalState(), **kw)
        return t.bit_tilt @ t.bit_tilt * 10 + jnp.sum(t.contact_force ** 2)

    args = (jnp.asarray(0.3), jnp.array([0.02, 0.006]))
    end = bpm.simulate(p, RSS, L, SPU, kinematics=kin, observer=bpm.FinalState(), **kw)
    tr = bpm.simulate(p, RSS, L, SPU, kinematics=kin, **kw)
    assert type(end) is type(tr) and float(end.xi) == pytest.approx(L)
    for field in SHARED_FIELDS[1:]:
        np.testing.assert_allclose(np.asarray(getattr(end, field)), np.asarray(getattr(tr, field))[-1], rtol=1e-12,
                                   atol=1e-16, err_msg=field)
    g0 = jax.grad(loss, argnums=(0, 1))(*args, None)
    g1 = jax.grad(loss, argnums=(0, 1))(*args, 7)
    for a, b in zip(g0, g1):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-10, atol=1e-16)
    assert np.all(np.isfinite(np.asarray(g0[1]))) and float(jnp.abs(g0[0])) > 0


def test_kinematics_state_their_step_output_shapes():
    # the rollout's carry takes them from Kinematics.output_shapes instead of tracing the
    # step a second time: they must be the step's, for every kinematics and contact layout
    from bpm_jax._step import _model, make_grid
    from bpm_jax.kinematics import Angles, Exact

    dt = jnp.float64
    cases = (bpm.Params(segments=(1.0, 1.0), clearance=1e-2),
             bpm.Params(segments=(1.0, 1.0, 1.0), clearance=(1e-2, 5e-3), tilt_limit=0.02),
             bpm.Params(segments=(1.0, 1.0), clearance=0.0))
    for p in cases:
        grid = make_grid(p.segments, 10, gauge=p.has_tilt_limit)
        model = _model(p, grid, dt)
        for kin in (Angles(), Exact("high_side")):
            start = kin.prepare(jnp.zeros(2), 0.1, None, 0.3, dt)
            state = kin.init(p, grid, start, dt)
            ref = jax.eval_shape(lambda: kin.step(p, model, state, jnp.zeros(2, dt), False)[1])
            got = kin.output_shapes(p, grid, dt)
            assert type(got) is type(ref)
            for name, a, b in zip(ref._fields, got, ref):
                assert (a.shape, a.dtype) == (b.shape, b.dtype), (kin, name)
