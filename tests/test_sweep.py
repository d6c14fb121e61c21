import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import bpm_jax as bpm

STEP = bpm.rss_step(1.0, (2e-2, 0.0))


def bench(eta_pi=0.2, **kw):
    base = dict(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=eta_pi, epsilon=0.1, weight=0.0, clearance=0.0)
    base.update(kw)
    return bpm.Params(**base)


def _assert_reductions(r, i, tr, L, spu, w):
    """sweep's metrics of case `i` against the same reductions of simulate's trajectory `tr`
    (the fields every kinematics' trajectory shares)."""
    Theta = np.asarray(tr.hole_direction)
    psi = np.asarray(tr.bit_tilt)
    F = np.linalg.norm(np.asarray(tr.contact_force)[:, 0], axis=-1)
    N, nw = int(L * spu), int(w * spu)
    np.testing.assert_allclose(r.final_direction[i], Theta[-1], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(r.final_tilt[i], psi[-1], rtol=1e-12, atol=1e-15)
    assert r.contact_fraction[i, 0] == pytest.approx(np.mean(F[:N] > 0))
    assert r.max_contact_force[i, 0] == pytest.approx(F[:N].max(), rel=1e-12)
    assert r.ncp_residual_max[i] == pytest.approx(np.asarray(tr.ncp_residual)[:N].max(), abs=1e-15)
    x = np.asarray(tr.xi)[N - nw:N]
    for pl in range(2):
        slope = np.polyfit(x, Theta[N - nw:N, pl], 1)[0]
        assert r.curvature[i, pl] == pytest.approx(slope, rel=1e-7, abs=1e-12)
    seg = psi[N - nw:N]
    assert r.amplitude[i] == pytest.approx(np.max((seg.max(0) - seg.min(0)) / 2), rel=1e-12)
    rate = np.linalg.norm(np.diff(psi[:N], axis=0), axis=-1) * spu  # rate at step j uses j-1, j
    d1, d2 = rate[N - 2 * nw - 1:N - nw - 1].max(), rate[N - nw - 1:N - 1].max()
    assert r.growth_rate[i] == pytest.approx(np.log(d2 / d1) / w, rel=1e-9)


def test_metrics_equal_reductions_of_the_simulated_trajectory():
    # the on-the-fly reductions against the same quantities computed from simulate()
    cases = [bench(0.2, clearance=1e-2, weight=2.45e-3), bench(0.35, clearance=3e-3, walk=0.1),
             bench(0.5, clearance=0.05)]
    L, spu, w = 12.0, 50, 3.0
    r = bpm.sweep(cases, STEP, L, spu, window=w)
    assert r.shape == (3,)
    for i, p in enumerate(cases):
        _assert_reductions(r, i, bpm.simulate(p, STEP, L, spu), L, spu, w)
    assert not r.blew_up.any()


def test_exact_kinematics_sweep_equals_reductions_of_simulate():
    # sweep runs simulate's rollout with a metrics observer, so the exact kinematics,
    # an inclined start, a 3D force, walls and checkpointed chunks all come along
    p = bench(0.3, clearance=4e-3, walk=0.1, flip=0.05, weight=2.45e-3)
    prof = bpm.ClearanceProfile.washout(np.array([0.004]), 2.0, 4.0, 0.003, spacing=0.25, length=8.0)
    rss = bpm.rss_step(1.0, (0.02, 0.008))
    L, spu, w = 8.0, 25, 2.0
    kw = dict(kinematics="exact", initial_inclination=0.6, initial_azimuth=0.4, clearance_profile=prof,
              contact_smoothing=1e-4)
    etas = [0.25, 0.4]
    r = bpm.sweep(p, rss, L, spu, grid={"eta_pi": etas}, window=w, checkpoint=True, **kw)
    for i, e in enumerate(etas):
        tr = bpm.simulate(p.replace(eta_pi=e), rss, L, spu, **kw)
        assert isinstance(tr, bpm.ExactTrajectory)
        _assert_reductions(r, i, tr, L, spu, w)
        # the exact trajectory's shared direction fields are the angle variables of its tangent
        np.testing.assert_allclose(np.asarray(tr.hole_direction),
                                   np.asarray(bpm.tangent_to_direction(tr.hole_tangent, 0.4)), rtol=0, atol=1e-15)
    assert np.all(r.max_contact_force > 0)
    # the exact and angle kinematics agree to ~1e-3 here (the arc variables' large-turn error)
    ra = bpm.sweep(p, rss, L, spu, grid={"eta_pi": etas}, window=w, initial_inclination=0.6,
                   clearance_profile=prof, contact_smoothing=1e-4)
    np.testing.assert_allclose(r.final_direction, ra.final_direction, atol=2e-3)


@pytest.mark.parametrize("eta_pi", [0.16, 0.25])
def test_growth_rate_matches_rightmost_root(eta_pi):
    # ideal stabilizer, no gravity: the model is linear, the envelope rate is Re s
    r = bpm.sweep(bench(eta_pi), STEP, 40.0, 50, window=10.0)
    s0 = bpm.linear_stability(bench(eta_pi)).roots[0]
    assert r.shape == () and r.growth_rate.shape == () and r.curvature.shape == (2,)
    assert float(r.growth_rate) == pytest.approx(s0.real, rel=0.05, abs=3e-3)
    assert r.status_names() == "decaying" and r.stable


def test_grid_status_across_the_hopf_point_and_steady_curvature():
    e = np.array([0.135, 0.2, 0.4])
    r = bpm.sweep(bench(), STEP, 40.0, 25, grid={"eta_pi": e, "clearance": [0.0, 1e-2]}, window=8.0)
    assert r.shape == (3, 2) and r.cases["eta_pi"].shape == (3, 2) and r.cases["clearance"].shape == (3, 2, 1)
    np.testing.assert_array_equal(r.cases["eta_pi"][:, 1], e)
    names = r.status_names()
    assert names[0, 0] == "growing" and names[2, 0] in ("decaying", "settled")
    assert r.growth_rate[0, 0] > 0 > r.growth_rate[1, 0]
    # once settled, the curvature is the steady state's (ideal and non-ideal)
    for j, c in enumerate([0.0, 1e-2]):
        ss = bpm.steady_state(bench(0.4, clearance=c), np.array([2e-2, 0.0]))
        np.testing.assert_allclose(r.curvature[2, j], np.asarray(ss.curvature), rtol=1e-6, atol=1e-10)


def test_blow_up_is_flagged_without_nan():
    r = bpm.sweep([bench(0.03), bench(0.5)], STEP, 60.0, 25, window=10.0)
    assert r.blew_up.tolist() == [True, False]
    assert r.status_names()[0] == "blew_up" and r.stable[1]
    assert 1.0 < r.blowup_at[0] < 60.0 and r.blowup_at[1] == 60.0
    for f in ("curvature", "final_direction", "final_tilt", "growth_rate", "amplitude", "max_contact_force",
              "ncp_residual_max", "contact_fraction", "blowup_at"):
        assert np.all(np.isfinite(getattr(r, f))), f


def test_chunking_padding_and_input_forms_agree():
    e = np.linspace(0.15, 0.5, 5)
    c = np.array([0.0, 4e-3, 1e-2])
    ref = bpm.sweep(bench(), STEP, 8.0, 25, grid={"eta_pi": e, "clearance": c}, chunk_size=64)
    calls = []
    small = bpm.sweep(bench(), STEP, 8.0, 25, grid={"eta_pi": e, "clearance": c}, chunk_size=4,
                      progress=lambda d, t: calls.append((d, t)))
    assert calls == [(4, 15), (8, 15), (12, 15), (15, 15)]
    E, Cl = np.meshgrid(e, c, indexing="ij")
    batched = bpm.sweep(bench(eta_pi=E.ravel(), clearance=Cl.reshape(-1, 1)), STEP, 8.0, 25, chunk_size=7)
    listed = bpm.sweep([bench(float(a), clearance=float(b)) for a, b in zip(E.ravel(), Cl.ravel())], STEP, 8.0, 25)
    for f in ("curvature", "growth_rate", "final_direction", "contact_fraction", "max_contact_force", "status"):
        a = getattr(ref, f)
        np.testing.assert_array_equal(getattr(small, f), a)
        np.testing.assert_allclose(getattr(batched, f).reshape(a.shape), a, rtol=1e-13, atol=1e-300)
        np.testing.assert_allclose(getattr(listed, f).reshape(a.shape), a, rtol=1e-13, atol=1e-300)


def test_bad_input_is_rejected_before_compiling():
    with pytest.raises(ValueError, match="not a Params leaf"):
        bpm.sweep(bench(), STEP, 8.0, 25, grid={"eta": [0.1]})
    with pytest.raises(ValueError, match="eta_pi"):
        bpm.sweep(bench(), STEP, 8.0, 25, grid={"eta_pi": [0.2, -0.1]})
    with pytest.raises(ValueError, match="window"):
        bpm.sweep(bench(), STEP, 8.0, 25, window=5.0)
    with pytest.raises(ValueError, match="same segments"):
        bpm.sweep([bench(), bpm.Params(segments=(1.0,), clearance=())], STEP, 8.0, 25)
    with pytest.raises(ValueError, match="chunk_size"):
        bpm.sweep(bench(), STEP, 8.0, 25, chunk_size=0)
    with pytest.raises(ValueError, match="no non-ideal"):
        bpm.sweep(bpm.Params(segments=(1.0,), clearance=()), STEP, 8.0, 25, grid={"clearance": [0.1]})


_SHARDED = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    import bpm_jax as bpm
    p = bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.2, epsilon=0.1, weight=2.45e-3, clearance=0.0)
    grid = {"eta_pi": np.linspace(0.12, 0.5, 5), "clearance": [0.0, 5e-3, 1e-2]}
    rss = bpm.rss_step(1.0, (2e-2, 0.0))
    out = {}
    for name, devs in (("all", jax.devices()), ("one", jax.devices()[:1])):
        r = bpm.sweep(p, rss, 8.0, 25, grid=grid, chunk_size=4, devices=devs)
        out[name] = {f: getattr(r, f).tolist() for f in ("curvature", "growth_rate", "contact_fraction", "status")}
    out["n_devices"] = len(jax.devices())
    print(json.dumps(out))
    """
)


def test_sharded_sweep_equals_single_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-c", _SHARDED], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["n_devices"] == 2
    for f in ("curvature", "growth_rate", "contact_fraction", "status"):
        # per-shard code is compiled for a smaller batch: equal up to rounding
        np.testing.assert_allclose(out["all"][f], out["one"][f], rtol=1e-9, atol=1e-14)


def test_sweep_takes_simulates_wall_options():
    # smoothing and a clearance profile go through the same step as simulate()
    p = bpm.Params(segments=(1.0, 1.0, 1.0), eta_pi=0.3, walk=0.1, flip=0.05, weight=0.01, clearance=(0.01, 0.008))
    rss = bpm.rss_step(1.0, (0.02, 0.006))
    prof = bpm.ClearanceProfile.washout(np.array([0.006, 0.005]), 2.0, 3.0, 0.004, spacing=0.25, length=8.0,
                                        minor_enlargement=0.002, angle=0.3)
    etas = [0.25, 0.4]
    for kw in (dict(contact_smoothing=1e-3), dict(clearance_profile=prof),
               dict(clearance_profile=prof, contact_smoothing=1e-3)):
        r = bpm.sweep(p, rss, 6.0, 20, grid={"eta_pi": etas}, window=1.0, **kw)
        for i, e in enumerate(etas):
            tr = bpm.simulate(p.replace(eta_pi=e), rss, 6.0, 20, **kw)
            N = 120
            F = np.linalg.norm(np.asarray(tr.contact_force), axis=-1)
            np.testing.assert_allclose(r.final_direction[i], np.asarray(tr.hole_direction)[-1], rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(r.max_contact_force[i], F[:N].max(axis=0), rtol=1e-12)
            assert r.ncp_residual_max[i] == pytest.approx(np.asarray(tr.ncp_residual)[:N].max(), abs=1e-15)
        assert np.all(r.max_contact_force > 0)


def test_sweep_checks_simulates_options_like_simulate():
    p = bench(0.3, clearance=1e-3)
    with pytest.raises(ValueError, match="kinematics"):
        bpm.sweep(p, STEP, 4.0, 25, grid={"eta_pi": [0.2, 0.3]}, kinematics="euler")
    with pytest.raises(ValueError, match="checkpoint"):
        bpm.sweep(p, STEP, 4.0, 25, grid={"eta_pi": [0.2, 0.3]}, checkpoint=-2)
    with pytest.raises(ValueError, match="rss_frame"):
        bpm.sweep(p, STEP, 4.0, 25, grid={"eta_pi": [0.2, 0.3]}, rss_frame="toolface")


def test_observers_of_the_one_rollout():
    # FinalState is the trajectory's last sample; StabilityMetrics in simulate is sweep's case
    p = bench(0.35, clearance=3e-3, walk=0.1)
    L, spu, w = 6.0, 25, 2.0
    tr = bpm.simulate(p, STEP, L, spu)
    last = bpm.simulate(p, STEP, L, spu, observer=bpm.FinalState())
    # (two programs of the same operations, which XLA may fuse differently: equal to rounding)
    np.testing.assert_allclose(np.asarray(last.hole_direction), np.asarray(tr.hole_direction)[-1], rtol=1e-14,
                               atol=1e-17)
    np.testing.assert_allclose(np.asarray(last.contact_force), np.asarray(tr.contact_force)[-1], rtol=1e-14,
                               atol=1e-17)
    m = bpm.simulate(p, STEP, L, spu, observer=bpm.StabilityMetrics(int(w * spu)))
    r = bpm.sweep([p], STEP, L, spu, window=w)
    for k in ("curvature", "growth_rate", "amplitude", "final_tilt", "max_contact_force", "ncp_residual_max"):
        # (one case unbatched against a vmapped chunk: the same operations, fused differently)
        np.testing.assert_allclose(np.asarray(m[k]), getattr(r, k)[0], rtol=1e-12, atol=1e-16, err_msg=k)
    with pytest.raises(ValueError, match="observer"):
        bpm.simulate(p, STEP, L, spu, observer="final")
    with pytest.raises(ValueError, match="window"):
        bpm.simulate(p, STEP, L, spu, observer=bpm.StabilityMetrics(1000))
