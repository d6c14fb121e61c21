"""Simulator vs an independent method-of-steps reference (tests/reference_dde.py).

Two-stabilizer BHA λ = (1, 1) with the non-ideal stabilizer made ideal
(clearance 0), RSS force stepped on at ξ = 1, initial inclination 0.3 rad.
The reference uses the seed's closed-form coefficients (corrected per
MODEL-NOTES) and SciPy's DOP853 with breaks at every discontinuity; the
simulator uses a Green's-function beam and a 3rd-order stepper on a fixed grid.
"""

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import bpm_jax as bpm  # noqa: E402

try:  # run from the repository root (python -m pytest, PYTHONPATH=.)
    from tests.reference_dde import _LAM, _LAM_K, _S1, coefficients, reference_ideal_two_stabilizer
except ImportError:  # pytest's rootdir-less import mode puts tests/ itself on sys.path
    from reference_dde import _LAM, _LAM_K, _S1, coefficients, reference_ideal_two_stabilizer

DELTA = 1.0 / 6.0
EPS = 0.1
FORCE = (2e-2, 1e-2)
STEP_AT = 1.0
LENGTH = 10.0
SPU = 400
INC0 = 0.3

# (ηΠ, walk, flip, w̃, tolerance on Θ0/θ0/F_1 at steps_per_unit = 400).
# Observed max abs differences (every 10th grid point, ξ > 0; run with -s to print
# them): 4.1e-8 / 3.6e-8 for the two ηΠ = 0.5 cases, 9.5e-7 for ηΠ = 0.2 (3rd-order
# convergence verified separately: the error falls ~7.6x per halving of h). The
# docs/validation.md quotes these tolerances.
CASES = [
    pytest.param(0.5, 0.0, 0.0, 0.0, 1e-7, id="etapi0.5-planes-identical"),
    pytest.param(0.5, 0.2, -0.1, 2.45e-3, 1e-7, id="etapi0.5-walk-flip-weight"),
    pytest.param(0.2, 0.2, -0.1, 2.45e-3, 2e-6, id="etapi0.2-walk-flip-weight"),
]


def test_closed_forms_match_force_and_moment_balance():
    """2.6.1/2.6.2 closed forms (corrected b̄, c̄) equal the balances 2.5.2/2.5.3 with F_n of 2.5.25."""
    rng = np.random.default_rng(0)
    lam, s1 = _LAM, _S1
    for D, w in ((DELTA, 0.0), (0.37, 2.45e-3)):
        c = coefficients(D, w)
        for _ in range(5):
            g1, g2, Fr, F1 = (rng.normal(size=2) for _ in range(4))
            S = np.array([np.sin(rng.uniform(0.1, 1.5)), 0.0])
            lg = _LAM_K[0] * g1 + _LAM_K[1] * g2
            Fn = (-lg / lam**3 + np.array([3 / 8 * w * lam * S[0], 0.0])
                  + (D**2 * (D - 3 * lam) * Fr + s1**2 * (s1 - 3 * lam) * F1) / (2 * lam**3))
            F0_bal = -Fr - F1 - Fn + w * lam * S
            m0_bal = D * Fr + s1 * F1 + lam * Fn - 0.5 * w * lam**2 * S
            F0 = c["fg"] * lg - c["cbar1"] * Fr - c["bbar1"] * F1 + c["fw"] * S
            m0 = -c["mg"] * lg + c["c1m"] * Fr + c["b1m"] * F1 - c["mw"] * S
            np.testing.assert_allclose(F0, F0_bal, rtol=0, atol=1e-13)
            np.testing.assert_allclose(m0, m0_bal, rtol=0, atol=1e-13)
    # Textbook propped cantilever (clamped at the bit, pinned at s = 2, unit
    # load at s = 1): deflection a³b²(3L + a)/(12 EI L³) = 7/96 / EI, i.e.
    # 7/32 in the seed's scaling (F* = 3EI/ℓ²).
    assert abs(coefficients(DELTA, 0.0)["C11"] - 7.0 / 32.0) < 1e-15


def test_reference_self_convergence():
    xs = np.linspace(0.05, LENGTH, 200)
    args = (0.5, EPS, 0.2, -0.1, 2.45e-3, DELTA, FORCE, STEP_AT, LENGTH, xs)
    a = reference_ideal_two_stabilizer(*args, initial_inclination=INC0)
    b = reference_ideal_two_stabilizer(*args, initial_inclination=INC0, rtol=1e-12, atol=1e-14)
    assert np.abs(a[0] - b[0]).max() < 1e-8
    assert np.abs(a[1] - b[1]).max() < 1e-8


@pytest.mark.parametrize("eta_pi, walk, flip, weight, tol", CASES)
def test_simulator_matches_reference(eta_pi, walk, flip, weight, tol):
    params = bpm.Params(
        segments=(1.0, 1.0), rss_position=DELTA, eta_pi=eta_pi, epsilon=EPS,
        walk=walk, flip=flip, weight=weight, clearance=0.0,
    )
    traj = bpm.simulate(
        params, bpm.rss_step(at=STEP_AT, force=FORCE), length=LENGTH,
        steps_per_unit=SPU, initial_inclination=INC0,
    )
    xi = np.asarray(traj.xi)
    idx = np.arange(10, xi.size, 10)          # every 10th grid point, away from ξ = 0
    hole = np.asarray(traj.hole_direction)[idx]
    bit = np.asarray(traj.bit_direction)[idx]
    f1 = np.asarray(traj.contact_force)[idx, 0]
    ref_hole, ref_bit, det = reference_ideal_two_stabilizer(
        eta_pi, EPS, walk, flip, weight, DELTA, FORCE, STEP_AT, LENGTH, xi[idx],
        initial_inclination=INC0, rtol=1e-12, atol=1e-14, return_details=True,
    )
    d_hole = np.abs(hole - ref_hole).max(axis=0)
    d_bit = np.abs(bit - ref_bit).max(axis=0)
    d_f1 = np.abs(f1 - det["F1"]).max(axis=0)
    msg = (f"max |Δ| per plane (2, 3): hole {d_hole}, bit {d_bit}, "
           f"stabilizer-1 force {d_f1} (tol {tol})")
    print(msg)
    # The response must be non-trivial in both planes for the comparison to mean anything.
    assert np.ptp(ref_hole, axis=0).min() > 5e-2
    assert d_hole.max() < tol, msg
    assert d_bit.max() < tol, msg
    assert d_f1.max() < tol, msg
    # Clearance 0: the simulator holds stabilizer 1 at the hole centre.
    assert np.abs(np.asarray(traj.stabilizer_offset)[idx]).max() < 1e-10
