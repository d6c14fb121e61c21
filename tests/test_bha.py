import numpy as np
import pytest
from beam_reference import beam_solve

import bpm_jax as bpm


def _random_case(rng, n):
    seg = (1.0,) + tuple(rng.uniform(0.4, 2.5, size=n - 1))
    g = rng.normal(size=(n, 2)) * 1e-2
    f_rss = rng.normal(size=2) * 1e-2
    delta = rng.uniform(0.05, 0.95)
    q = np.array([rng.normal() * 3e-3, rng.normal() * 1e-3])
    fc = rng.normal(size=(n - 1, 2)) * 1e-2
    return seg, g, f_rss, delta, q, fc


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_statics_match_generic_beam_solve(n):
    rng = np.random.default_rng(n)
    for _ in range(10):
        seg, g, f_rss, delta, q, fc = _random_case(rng, n)
        ours = bpm.bha_statics(seg, g, f_rss, delta, q, fc)
        ref = beam_solve(seg, g, f_rss, delta, q, fc)
        for name in ("bit_force", "bit_moment", "ideal_force", "deflection"):
            np.testing.assert_allclose(np.asarray(getattr(ours, name)), ref[name], rtol=0, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_global_force_and_moment_balance(n):
    # seed (2.5.2)/(2.5.3): ΣF = 0; moment about the bit gives
    # M_{0,3} = Δ F_RSS,2 + Σ s_k F_k,2 + (λ²/2) q_2 (and likewise for plane 3 with m0_3 = −M_{0,2}).
    rng = np.random.default_rng(10 + n)
    seg, g, f_rss, delta, q, fc = _random_case(rng, n)
    r = bpm.bha_statics(seg, g, f_rss, delta, q, fc)
    s = np.cumsum(seg)
    lam = s[-1]
    total = np.asarray(r.bit_force) + f_rss + fc.sum(axis=0) + np.asarray(r.ideal_force) + lam * q
    np.testing.assert_allclose(total, 0.0, atol=1e-14)
    moment = delta * f_rss + (s[:-1, None] * fc).sum(axis=0) + lam * np.asarray(r.ideal_force) + lam**2 / 2 * q
    np.testing.assert_allclose(np.asarray(r.bit_moment), moment, atol=1e-14)


@pytest.mark.parametrize("segments", [(1.0, 1.0), (1.0, 1.0, 1.0), (1.0, 0.7, 1.9, 1.2), (1.0, 0.3, 0.3, 1.0)])
def test_compliance_symmetric_positive_definite(segments):
    C = bpm.contact_compliance(segments)
    np.testing.assert_allclose(C, C.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(C) > 0)
    # column j is the response to a unit force at stabilizer j
    m = len(segments) - 1
    n = len(segments)
    for j in range(m):
        fc = np.zeros((m, 2))
        fc[j, 0] = 1.0
        ref = beam_solve(segments, np.zeros((n, 2)), np.zeros(2), 0.5, np.zeros(2), fc)
        np.testing.assert_allclose(C[:, j], ref["deflection"][:, 0], atol=1e-13)


def test_propped_cantilever_hand_value():
    # unit load at mid-span of a propped cantilever (EI = 1, L = 2): δ = a³b²(3L + b)/(12 L³) = 7/96;
    # scaled units have EI = 1/3, so C = 7/32.
    assert bpm.contact_compliance((1.0, 1.0))[0, 0] == pytest.approx(7.0 / 32.0, abs=1e-15)


def test_corrected_seed_coefficients():
    # MODEL-NOTES slip 1: Θ0 gets c̄_1 F_RSS with c̄_1 = (2λ³ + Δ³ − 3λΔ²)/(2ηΠλ³), i.e. the
    # bit force has coefficient −(2λ³ + Δ³ − 3λΔ²)/(2λ³); (2.6.8): bit moment coefficient
    # Δ(2λ − Δ)(λ − Δ)/(2λ²); (2.6.6)/(2.6.14): chord terms λ_k/λ² and λ_k/λ³.
    seg = (1.0, 1.0)
    lam, d = 2.0, 1.0 / 6.0
    r = bpm.bha_statics(seg, np.zeros((2, 2)), np.array([1.0, 0.0]), d, np.zeros(2), np.zeros((1, 2)))
    assert float(r.bit_force[0]) == pytest.approx(-(2 * lam**3 + d**3 - 3 * lam * d**2) / (2 * lam**3), abs=1e-15)
    assert float(r.bit_moment[0]) == pytest.approx(d * (2 * lam - d) * (lam - d) / (2 * lam**2), abs=1e-15)
    g = np.array([[0.0, 0.0], [1.0, 0.0]])
    r = bpm.bha_statics(seg, g, np.zeros(2), d, np.zeros(2), np.zeros((1, 2)))
    assert float(r.bit_force[0]) == pytest.approx(1.0 / lam**3, abs=1e-15)
    assert float(r.bit_moment[0]) == pytest.approx(-1.0 / lam**2, abs=1e-15)
    # gravity (2.6.1)/(2.6.2): F0 gets +5/8 w̃λ sin, M_{0,3} gets −1/8 w̃λ² sin
    r = bpm.bha_statics(seg, np.zeros((2, 2)), np.zeros(2), d, np.array([-1.0, 0.0]), np.zeros((1, 2)))
    assert float(r.bit_force[0]) == pytest.approx(5.0 / 8.0 * lam, abs=1e-15)
    assert float(r.bit_moment[0]) == pytest.approx(-lam**2 / 8.0, abs=1e-15)


def test_green_function_reciprocity():
    s = np.linspace(0.01, 2.99, 17)
    G = np.asarray(bpm.green(s[:, None], s[None, :], 3.0))
    np.testing.assert_allclose(G, G.T, atol=1e-15)
