"""`bpm.simulate` against an independent event-located method-of-steps reference
(tests/mos_reference.py) for BHAs with NON-IDEAL stabilizers.

The reference re-derives model D from the seed thesis, MODEL-NOTES and the
model's documentation, now docs/model.md (scaled units: lengths / ℓ1, forces / (3EI/ℓ1²)): the
beam statics are solved numerically as a piecewise-cubic boundary-value problem
(not the closed-form Green's functions), the Signorini contact of the n − 1
non-ideal stabilizers by Newton on the active set (the set from a primal
projection, checked against the KKT conditions, all sets enumerated if needed),
the bit-tilt saturation in closed form, and the DDE by SciPy's LSODA (stiff-
capable) with the hole integral Y = ∫Θ0 as state (so only states are delayed),
contact/tilt switches located as events and their delayed images as breakpoints.

Sign conventions (both codes): lateral pairs (plane 2 = inclination, plane 3 =
azimuthal arc); F_i is the wall force on the BHA, F_i = −Λ_i δ_i/|δ_i| on the
wall; ψ = θ0 − Θ0; gravity loads plane 2 with −w̃ sin⟨Θ⟩_(1).

Every case is checked to switch in the reference (stabilizers touch AND leave
the wall; the tilt row saturates and releases where the case says so). The
simulator runs at a fixed grid (`kinematics="angles"`); its contact switches
fall between grid points, so errors are set by the switch kinks (docs/numerics.md
"Convergence": first to third order). Tolerances are ~3–5× the errors measured on
2026-12-16 (stated per case); the comparison uses grid points every 0.2.

Budget: four compiled shapes (n = 2 at three grids, n = 3 with a tilt limit,
n = 4), each jitted once as a function of the Params leaves and the per-step
forces, so the cases of a shape reuse one executable.
"""

import functools
import math

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import bpm_jax as bpm  # noqa: E402

try:  # run from the repository root (python -m pytest, PYTHONPATH=.)
    from tests import mos_reference as ref
    from tests.reference_dde import coefficients, reference_ideal_two_stabilizer
except ImportError:  # pytest's rootdir-less import mode puts tests/ itself on sys.path
    import mos_reference as ref
    from reference_dde import coefficients, reference_ideal_two_stabilizer

DELTA = 1.0 / 6.0
EPS = 0.1


# ----------------------------------------------------------------- cases
# name: (segments, tilt shape?, length, spu, values, schedule, initial inclination,
#        expected reference switches, tolerance on hole/bit_tilt, tol on contact force)
CASES = {
    # benchmark BHA; the stabilizer touches (ξ ≈ 1.145) and leaves (ξ ≈ 2.639)
    # measured (spu 200): hole 2.0e-7, bit_tilt 1.6e-7, contact force 3.4e-8
    "n2-touch-leave": dict(
        segments=(1.0, 1.0), tilt=False, length=5.0, spu=200,
        values=dict(eta_pi=0.2, walk=0.0, flip=0.0, weight=0.0, clearance=5e-3),
        breaks=(1.0, 2.5), forces=((0.0, 0.0), (1e-2, 3e-3), (0.0, 0.0)), inc=0.0,
        tol=6e-7, ftol=1.5e-7),
    # walk, flip, gravity at an inclined start, a 3D schedule
    # measured (spu 200): hole 3.6e-7, bit_tilt 1.6e-7, contact force 3.2e-8
    "n2-walk-flip-gravity-3d": dict(
        segments=(1.0, 1.0), tilt=False, length=5.0, spu=200,
        values=dict(eta_pi=0.3, walk=0.2, flip=-0.1, weight=2.45e-3, clearance=3e-3),
        breaks=(0.5, 2.0, 3.5), forces=((0.0, 0.0), (1e-2, 3e-3), (-5e-3, 8e-3), (0.0, 0.0)),
        inc=0.3, tol=1.2e-6, ftol=1.5e-7),
    # three stabilizers, two non-ideal, tilt row present but never active (ψ* = ∞)
    # measured (spu 100): hole 3.0e-6, bit_tilt 2.6e-6, contact force 1.6e-6
    "n3-two-nonideal": dict(
        segments=(1.0, 0.75, 1.25), tilt=True, length=4.0, spu=100,
        values=dict(eta_pi=0.3, walk=0.1, flip=0.0, weight=0.0, clearance=2e-3,
                    tilt_limit=math.inf),
        breaks=(0.5, 2.0), forces=((0.0, 0.0), (1e-2, 3e-3), (-8e-3, 4e-3)), inc=0.0,
        tol=1e-5, ftol=5e-6),
    # the same shape with the bit tilt saturating (and releasing) as well
    # measured (spu 100): hole 6.8e-7, bit_tilt 8.6e-7, contact force 5.9e-7
    "n3-tilt-saturation": dict(
        segments=(1.0, 0.75, 1.25), tilt=True, length=4.0, spu=100,
        values=dict(eta_pi=0.3, walk=0.1, flip=-0.05, weight=2.45e-3, clearance=(2e-3, 3e-3),
                    tilt_limit=0.02),
        breaks=(0.5, 2.0), forces=((0.0, 0.0), (1e-2, 3e-3), (-8e-3, 4e-3)), inc=0.2,
        tol=3e-6, ftol=2e-6),
    # four stabilizers, three non-ideal
    # measured (spu 100): hole 5.1e-6, bit_tilt 4.3e-6, contact force 1.5e-6
    "n4-three-nonideal": dict(
        segments=(1.0, 0.75, 1.0, 1.25), tilt=False, length=4.0, spu=100,
        values=dict(eta_pi=0.3, walk=0.0, flip=0.1, weight=2.45e-3, clearance=2e-3),
        breaks=(0.5, 2.0), forces=((0.0, 0.0), (1e-2, 3e-3), (-8e-3, 4e-3)), inc=0.1,
        tol=1.5e-5, ftol=5e-6),
}
SAMPLE_EVERY = 0.2


def _leaves(case):
    v = case["values"]
    n1 = len(case["segments"]) - 1
    clr = np.broadcast_to(np.asarray(v["clearance"], dtype=float), (n1,))
    return jnp.asarray([DELTA, v["eta_pi"], EPS, v["walk"], v["flip"], v["weight"],
                        *clr, v.get("tilt_limit", 0.0)])


@functools.cache
def _runner(segments, tilt, length, spu):
    """One jitted simulate per shape; the Params leaves and forces are arguments."""
    n1 = len(segments) - 1

    def run(lv, forces, inc):
        p = bpm.Params(segments=segments, rss_position=lv[0], eta_pi=lv[1], epsilon=lv[2],
                       walk=lv[3], flip=lv[4], weight=lv[5], clearance=lv[6:6 + n1],
                       tilt_limit=lv[6 + n1] if tilt else None)
        tr = bpm.simulate(p, forces, length, spu, initial_inclination=inc)
        return tr.xi, tr.hole_direction, tr.bit_tilt, tr.contact_force, tr.ncp_residual

    return jax.jit(run)


def _per_step(case, spu):
    sched = ref.Schedule(case["breaks"], case["forces"])
    N = int(round(case["length"] * spu))
    return np.array([sched((j + 0.5) / spu) for j in range(N)])


def _simulate(case, spu=None):
    spu = case["spu"] if spu is None else spu
    run = _runner(case["segments"], case["tilt"], case["length"], spu)
    out = run(_leaves(case), jnp.asarray(_per_step(case, spu)), jnp.asarray(case["inc"]))
    return [np.asarray(o) for o in out]


@functools.cache
def _reference(name):
    case = CASES[name]
    v = case["values"]
    tl = v.get("tilt_limit")
    bha = ref.BHA(case["segments"], DELTA, v["eta_pi"], EPS, v["walk"], v["flip"], v["weight"],
                  v["clearance"], tilt_limit=None if tl is None or math.isinf(tl) else tl)
    sol = ref.reference(bha, ref.Schedule(case["breaks"], case["forces"]), case["length"],
                        initial_inclination=case["inc"])
    xs = np.arange(0.0, case["length"] + 1e-9, SAMPLE_EVERY)
    return sol, xs, sol.sample(xs)


def _errors(name, spu=None):
    case = CASES[name]
    spu = case["spu"] if spu is None else spu
    sol, xs, r = _reference(name)
    xi, hole, tilt, F, ncp = _simulate(case, spu)
    idx = np.rint(xs * spu).astype(int)
    assert np.allclose(xi[idx], xs, atol=1e-12)
    return dict(hole=np.abs(hole[idx] - r["hole"]).max(), tilt=np.abs(tilt[idx] - r["tilt"]).max(),
                F=np.abs(F[idx] - r["F"]).max(), ncp=float(np.max(ncp)))


# ------------------------------------------------------ reference alone
def test_beam_statics_against_closed_forms_and_balances():
    """Numerical beam vs the seed's corrected closed forms (λ = (1, 1)) and balances (n = 2..4)."""
    m = ref.beam_maps((1.0, 1.0), DELTA)
    c = coefficients(DELTA, 1.0)            # w̃ = 1: gravity load q = −w̃ sin⟨Θ⟩_(1)
    # z = (g1, g2, F_RSS, F_1, q)
    np.testing.assert_allclose(m["delta"][0], [c["q_g1"], c["q_g2"], c["q_F"], c["C11"], -c["q_w"]],
                               rtol=0, atol=1e-14)
    np.testing.assert_allclose(m["F0"], [c["fg"], c["fg"], -c["cbar1"], -c["bbar1"], -c["fw"]],
                               rtol=0, atol=1e-14)
    np.testing.assert_allclose(m["m0"], [-c["mg"], -c["mg"], c["c1m"], c["b1m"], c["mw"]],
                               rtol=0, atol=1e-14)
    assert abs(m["delta"][0, 3] - 7.0 / 32.0) < 1e-15          # propped cantilever
    rng = np.random.default_rng(1)
    for segs in ((1.0, 0.6), (1.0, 0.75, 1.25), (1.0, 1.3, 0.8, 1.1)):
        n = len(segs)
        m = ref.beam_maps(segs, 0.37)
        s = np.cumsum(segs)
        C = m["delta"][:, n + 1:2 * n]
        np.testing.assert_allclose(C, C.T, atol=1e-14)                    # Maxwell–Betti
        assert np.linalg.eigvalsh(C).min() > 0
        for _ in range(3):
            z = rng.normal(size=2 * n + 1)
            F0, m0, Fn = m["F0"] @ z, m["m0"] @ z, m["Fn"] @ z
            Fr, Fc, q = z[n], z[n + 1:2 * n], z[2 * n]
            assert abs(F0 + Fr + Fc.sum() + Fn + q * s[-1]) < 1e-13     # force balance
            # moment balance about the bit (seed 2.5.3 with the sign of m0 = u''(0)/3)
            assert abs(m0 - (0.37 * Fr + s[:-1] @ Fc + s[-1] * Fn + 0.5 * q * s[-1] ** 2)) < 1e-13


def test_contact_solver_kkt_and_projection():
    """Three non-ideal stabilizers, random free offsets: KKT to 1e-12 and the primal projection."""
    m = ref.beam_maps((1.0, 0.75, 1.0, 1.25), DELTA)
    C = m["delta"][:, 5:8]
    R = np.array([2e-3, 1e-3, 3e-3])
    rng = np.random.default_rng(2)
    seen = set()
    for _ in range(30):
        q = rng.normal(size=(3, 2)) * 3e-3
        A, lam, F, d = ref.solve_contact(q, C, R)
        seen.add(A)
        assert np.abs(d - (q + C @ F)).max() < 1e-15
        assert ref.complementarity_residual(F, d, R) < 1e-12 * max(1.0, np.abs(F).max())
        dp = ref._projection(q, C, R)           # SLSQP, independent of the active-set Newton
        assert np.abs(dp - d).max() < 1e-8
    assert len(seen) >= 4                      # several active sets exercised


def test_reference_ideal_limit_matches_closed_form_reference():
    """Clearance 0 (ideal) vs tests/reference_dde.py: measured 7e-12 (2026-12-16)."""
    xs = np.linspace(0.05, 5.0, 40)
    bha = ref.BHA((1.0, 1.0), DELTA, 0.5, EPS, 0.2, -0.1, 2.45e-3, 0.0)
    o = ref.reference(bha, ref.Schedule([1.0], [(0, 0), (2e-2, 1e-2)]), 5.0,
                      initial_inclination=0.3).sample(xs)
    h, b, det = reference_ideal_two_stabilizer(0.5, EPS, 0.2, -0.1, 2.45e-3, DELTA, (2e-2, 1e-2),
                                               1.0, 5.0, xs, initial_inclination=0.3, rtol=1e-12,
                                               atol=1e-14, return_details=True)
    assert np.abs(o["hole"] - h).max() < 5e-11
    assert np.abs(o["bit"] - b).max() < 5e-11
    assert np.abs(o["F"][:, 0] - det["F1"]).max() < 5e-11


def test_reference_self_convergence_and_switches():
    """rtol 1e-11 (default) vs 1e-12 on the touch-and-leave case; switch times agree."""
    sol, xs, r = _reference("n2-touch-leave")
    case = CASES["n2-touch-leave"]
    v = case["values"]
    bha = ref.BHA(case["segments"], DELTA, v["eta_pi"], EPS, clearance=v["clearance"])
    sol2 = ref.reference(bha, ref.Schedule(case["breaks"], case["forces"]), case["length"],
                         rtol=1e-12, atol=1e-14)
    r2 = sol2.sample(xs)
    print("reference rtol 1e-11 vs 1e-12:", np.abs(r["hole"] - r2["hole"]).max())
    assert np.abs(r["hole"] - r2["hole"]).max() < 1e-10
    assert np.abs(r["F"] - r2["F"]).max() < 1e-10
    t1 = [e[0] for e in sol.events]
    t2 = [e[0] for e in sol2.events]
    assert len(t1) == len(t2) and np.abs(np.subtract(t1, t2)).max() < 1e-9


# --------------------------------------------------- simulate vs reference
@pytest.mark.parametrize("name", list(CASES))
def test_simulate_matches_reference(name):
    case = CASES[name]
    sol, xs, r = _reference(name)
    # the case must switch: every non-ideal stabilizer touches and leaves
    kinds = [(e[1], e[2]) for e in sol.events]
    n1 = len(case["segments"]) - 1
    touched = {k[1] for k, mode in kinds if k[0] == "contact" and k[1] not in mode[0]}
    left = {k[1] for k, mode in kinds if k[0] == "contact" and k[1] in mode[0]}
    print(name, "switches:", [(round(e[0], 4), e[1]) for e in sol.events])
    assert touched == set(range(n1)) and left, (touched, left)
    tl = case["values"].get("tilt_limit")
    if tl is not None and not math.isinf(tl):
        tilts = [e for e in sol.events if e[1][0] == "tilt"]
        assert len(tilts) >= 2                              # saturates and releases
        assert np.linalg.norm(r["tilt"], axis=1).max() <= tl * (1 + 1e-12)
    # the reference's own consistency at the samples
    assert r["ncp"].max() < 1e-12
    assert r["mode_ok"].all()
    e = _errors(name)
    print(name, {k: f"{v:.2e}" for k, v in e.items()})
    assert e["ncp"] < 1e-9
    assert e["hole"] < case["tol"] and e["tilt"] < case["tol"], e
    assert e["F"] < case["ftol"], e


def test_self_convergence_of_simulate():
    """Error vs the reference falls as steps_per_unit doubles (n = 2, touch and leave)."""
    errs = []
    for spu in (50, 100, 200):
        e = _errors("n2-touch-leave", spu)
        errs.append(max(e["hole"], e["tilt"]))
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    print("errors", errs, "orders", orders)
    # measured 2026-12-16: 8.4e-6, 3.3e-6, 2.0e-7 (orders 1.35 and 4.0: irregular, as
    # unlocated switches make it; docs/numerics.md)
    assert errs[0] > errs[1] > errs[2]
    assert min(orders) > 1.0
    assert errs[2] < 6e-7
