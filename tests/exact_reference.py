"""Independent reference for the exact 3D kinematics (``kinematics="exact"``).

Test helper, written from the documentation only (README "Model", "Exact 3D
kinematics", "Physical units, well path and surveys", "Numerics"; the public
docstrings of ``simulate``, ``simulate_exact``, ``ExactTrajectory``, ``Params``;
the seed thesis and ``shared/MODEL-NOTES.md``), not from the simulator's code.
Those README sections now live in ``docs/`` (model.md, beyond-model-d.md,
units.md, numerics.md).
Only ideal stabilizers: the single-stabilizer BHA ``segments=(1,)`` or any BHA
whose non-ideal stabilizers have zero clearance (held at the hole centre).

Model (continuous in ξ; every vector in (north, east, down)):

* Well path r(ξ), r' = T (unit hole tangent at the bit); straight history
  r(ξ) = ξ t0 for ξ ≤ 0, t0 = (sin I cos φ0, sin I sin φ0, cos I).
* Chords are window means of T. Here they are *not* integrated: they are
  differences of the delayed well path, c_k(ξ) = (r(ξ − s̃_{k−1}) − r(ξ − s̃_k))/λ_(k)
  (a different parametrisation from the simulator's ring buffer of integrals
  of T; the same quantity).
* Lateral plane: normal to u = c_1/|c_1|; lateral quantities are kept as
  3-vectors in that plane, P v = v − (v·u)u (no frame is needed for the
  algebra). A rotation R(α) of a lateral vector is cos α v + sin α u × v
  (plane 2 toward plane 3, e3 = u × e2).
* Statics (README "Model"): per component, the scaled beam u'''' = 3q,
  [u'''] = 3f at a point force, u(0) = 0, u'(0) = g_1, u(λ) = c_n,
  u''(λ) = 0, ideal stabilizers u(s̃_i) = c_i, with
  c_i = Σ_{k=2..i} λ_(k)(g_1 − g_k), g_k = P ĉ_k − P b (``chord="unit"``) or
  P c_k − P b (``chord="mean"``); F0 = u'''(0)/3, m0 = u''(0)/3. Gravity
  q = w̃ P(down) (reduces to the angle formulation's plane-2 sin⟨Θ⟩_(1)).
* Bit law: P T = P b − R(ϖ) F0/ηΠ (so ``bit_tilt`` = P b − P T = R(ϖ)F0/ηΠ),
  T = √(1 − |P T|²) u + P T; the bit axis moves with lateral velocity
  w = −R(ς) m0/(ηΠ ε): P b' = w, i.e. b' = w − (w·b)/(u·b) u (``bit_law="lateral"``;
  it keeps |b| = 1). ``bit_law="sphere"`` uses b' = w − (w·b) b instead (a
  variant, to show the convention matters at second order in the tilt).
* RSS force: ``rss_frame="transported"``: F = F_2 e2 + F_3 u × e2 with e2
  parallel-transported along u (the rotation-minimising frame, integrated here
  as its own ODE e2' = −(e2·u')u, u' = P c_1'/|c_1|,
  c_1' = (T(ξ) − T(ξ − s̃_1))/λ_(1)); initially the high side of t0, or the
  direction φ0 when I = 0. ``"high_side"``: F = F_h h + F_r u × h with
  h = −P(down)/|P(down)| the high side of u.

Integration: method of steps over unit intervals (all delays are integers
here) with SciPy ``solve_ivp`` (Radau by default, stiff-capable), the state
(r, b, e2), delayed positions from the dense output of earlier intervals.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from scipy.integrate import solve_ivp

__all__ = ["beam_matrix", "steady_curvature_angles", "reference_exact"]

DOWN = np.array([0.0, 0.0, 1.0])


def beam_matrix(segments, rss_position):
    """Linear map (g_1..g_n, F_RSS, q) -> (F0, m0) of the ideal-stabilizer BHA.

    Returns an array (2, n + 2): rows F0 and m0 for one lateral component.
    """
    lam_k = np.asarray(segments, dtype=float)
    n = lam_k.size
    s = np.cumsum(lam_k)                       # s̃_1..s̃_n
    lam = s[-1]
    D = float(rss_position)

    def H(x, a, d):                            # (x − a)_+^3 / 2 and derivatives
        z = max(x - a, 0.0)
        return (z**3 / 2, 1.5 * z**2, 3 * z, 3.0 if x > a else 0.0)[d]

    def W(x, d):                               # s²(3λ² − 5λs + 2s²)/16
        c = np.array([0, 0, 3 * lam**2, -5 * lam, 2]) / 16.0
        p = np.polynomial.Polynomial(c).deriv(d)
        return p(x)

    out = np.zeros((2, n + 2))
    for col in range(n + 2):
        g = np.zeros(n)
        F = q = 0.0
        if col < n:
            g[col] = 1.0
        elif col == n:
            F = 1.0
        else:
            q = 1.0
        cen = np.array([sum(lam_k[k] * (g[0] - g[k]) for k in range(1, i + 1)) for i in range(n)])
        # unknowns A, B, f_1..f_{n-1}; u = g1 s + A s² + B s³ + Wq + F H(Δ) + Σ f_j H(s̃_j)
        m = 2 + (n - 1)
        M = np.zeros((m, m))
        rhs = np.zeros(m)
        # u(λ) = c_n
        M[0, 0], M[0, 1] = lam**2, lam**3
        M[0, 2:] = [H(lam, s[j], 0) for j in range(n - 1)]
        rhs[0] = cen[n - 1] - g[0] * lam - W(lam, 0) * q - F * H(lam, D, 0)
        # u''(λ) = 0
        M[1, 0], M[1, 1] = 2.0, 6 * lam
        M[1, 2:] = [H(lam, s[j], 2) for j in range(n - 1)]
        rhs[1] = -W(lam, 2) * q - F * H(lam, D, 2)
        for i in range(n - 1):                 # ideal stabilizer i: u(s̃_i) = c_i
            x = s[i]
            M[2 + i, 0], M[2 + i, 1] = x**2, x**3
            M[2 + i, 2:] = [H(x, s[j], 0) for j in range(n - 1)]
            rhs[2 + i] = cen[i] - g[0] * x - W(x, 0) * q - F * H(x, D, 0)
        sol = np.linalg.solve(M, rhs)
        A, B = sol[0], sol[1]
        out[0, col] = (6 * B + W(0.0, 3) * q) / 3.0     # F0 = u'''(0+)/3 (Δ > 0)
        out[1, col] = (2 * A + W(0.0, 2) * q) / 3.0     # m0 = u''(0)/3
    return out


def steady_curvature_angles(segments, rss_position, eta_pi, epsilon, walk, flip, force):
    """Steady curvature of the linear (angle) model from `beam_matrix`, complex form.

    Θ0 = κξ, θ0 = Θ0 + ψ, ⟨Θ⟩_(k) = Θ0 − κ(s̃_{k−1} + s̃_k)/2 (docs/model.md "Steady curvature").
    """
    M = beam_matrix(segments, rss_position)
    lam_k = np.asarray(segments, float)
    s = np.concatenate([[0.0], np.cumsum(lam_k)])
    n = lam_k.size
    mid = (s[:-1] + s[1:]) / 2
    ew, ef = np.exp(1j * walk), np.exp(1j * flip)
    F = force[0] + 1j * force[1]
    # g_k = −κ mid_k − ψ ; F0 = Σ M0k g_k + M0F F ; m0 likewise
    # εηΠ κ = −e^{iς} m0 ; ηΠ ψ = e^{iϖ} F0
    a = np.zeros((2, 2), complex)
    b = np.zeros(2, complex)
    # unknowns (κ, ψ)
    a[0, 0] = eta_pi * epsilon + ef * (-(M[1, :n] * mid).sum())
    a[0, 1] = ef * (-(M[1, :n]).sum())
    b[0] = -ef * M[1, n] * F
    a[1, 0] = -ew * (-(M[0, :n] * mid).sum())
    a[1, 1] = eta_pi - ew * (-(M[0, :n]).sum())
    b[1] = ew * M[0, n] * F
    kappa, psi = np.linalg.solve(a, b)
    return kappa, psi


def _cross(a, b):                              # np.cross is slow for 3-vectors
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _unit(v):
    return v / math.sqrt(v @ v)


def _lat(v, u):
    return v - (v @ u) * u


def _rot(v, u, ang):
    return math.cos(ang) * v + math.sin(ang) * _cross(u, v)


def reference_exact(
    segments,
    rss_position,
    eta_pi,
    epsilon,
    walk,
    flip,
    weight,
    force,
    step_at,
    length,
    sample_xi,
    initial_inclination=0.0,
    initial_azimuth=0.0,
    rss_frame="transported",
    chord="mean",
    bit_law="lateral",
    method="Radau",
    rtol=1e-12,
    atol=1e-14,
):
    """Exact-kinematics reference at `sample_xi` (right limits).

    RSS force: 0 for ξ < `step_at`, `force` (2,) afterwards, in `rss_frame`.
    `step_at`, the segment lengths and `length` must be integers (method of steps
    over unit intervals). Returns a dict of arrays over the samples: ``position``
    (m, 3), ``tangent`` (m, 3), ``bit_axis`` (m, 3), ``inclination``, ``azimuth``
    (m,), ``tilt`` (m,) = |P b − P T|, ``e2`` (m, 3) the transported frame's plane 2
    (``transported`` only), ``u`` (m, 3) the unit first chord.
    """
    lam_k = np.asarray(segments, dtype=float)
    n = lam_k.size
    s_pos = np.concatenate([[0.0], np.cumsum(lam_k)])      # s̃_0..s̃_n
    assert np.allclose(s_pos, np.round(s_pos)) and float(step_at) == round(step_at)
    M = beam_matrix(segments, rss_position)
    eta_pi, pichi = float(eta_pi), float(eta_pi) * float(epsilon)
    walk, flip, weight = float(walk), float(flip), float(weight)
    fvec = np.asarray(force, dtype=float).reshape(2)
    inc, az = float(initial_inclination), float(initial_azimuth)
    t0 = np.array([math.sin(inc) * math.cos(az), math.sin(inc) * math.sin(az), math.cos(inc)])
    e20 = np.array([math.cos(inc) * math.cos(az), math.cos(inc) * math.sin(az), -math.sin(inc)])
    transported = rss_frame == "transported"
    if rss_frame not in ("transported", "high_side"):
        raise ValueError(rss_frame)

    starts: list[float] = []
    sols: list = []

    def state_at(x):
        if x <= 0.0:
            return np.concatenate([x * t0, t0, e20])
        j = max(0, bisect.bisect_right(starts, x) - 1)
        if j >= len(sols):                     # the right end of the last solved interval
            j = len(sols) - 1
            if x > starts[j] + 1.0 + 1e-9:
                raise RuntimeError("delayed state requested ahead of the solution")
        return sols[j](x)

    def algebra(x, y, F_on, delayed_r):
        """T, b', the lateral tilt and u from the state y at x and delayed positions."""
        r, b, e2 = y[0:3], _unit(y[3:6]), y[6:9]
        rs = [r] + delayed_r                   # r(x − s̃_k), k = 0..n
        chords = [(rs[k] - rs[k + 1]) / lam_k[k] for k in range(n)]
        u = _unit(chords[0])
        pb = _lat(b, u)
        if chord == "unit":
            g = [_lat(_unit(c), u) - pb for c in chords]
        else:
            g = [_lat(c, u) - pb for c in chords]
        g[0] = -pb
        q = weight * _lat(DOWN, u)
        if not F_on:
            Fl = np.zeros(3)
        elif transported:
            e2u = _unit(_lat(e2, u))
            Fl = fvec[0] * e2u + fvec[1] * _cross(u, e2u)
        else:
            h = -_unit(_lat(DOWN, u))
            Fl = fvec[0] * h + fvec[1] * _cross(u, h)
        F0, m0 = M @ np.array(g + [Fl, q])      # (2, 3): the beam per component
        tilt = _rot(F0, u, walk) / eta_pi
        pT = pb - tilt
        T = math.sqrt(1.0 - pT @ pT) * u + pT
        w = -_rot(m0, u, flip) / pichi
        if bit_law == "lateral":
            db = w - (w @ b) / (u @ b) * u
        else:
            db = w - (w @ b) * b
        return T, db, tilt, u, chords[0]

    def delayed_positions(x):
        return [state_at(x - s_pos[k])[0:3] for k in range(1, n + 1)]

    def tangent_at(x):
        """T at an earlier point x (fully known history)."""
        if x <= 0.0:
            return t0
        y = state_at(x)
        return algebra(x, y, x >= step_at, delayed_positions(x))[0]

    def rhs(x, y, F_on):
        T, db, _, u, c1 = algebra(x, y, F_on, delayed_positions(x))
        if transported:
            dc1 = (T - tangent_at(x - s_pos[1])) / lam_k[0]
            du = _lat(dc1, u) / math.sqrt(c1 @ c1)
            de2 = -(y[6:9] @ du) * u
        else:
            de2 = np.zeros(3)
        return np.concatenate([T, db, de2])

    nint = int(round(length))
    assert abs(nint - length) < 1e-12
    y0 = np.concatenate([np.zeros(3), t0, e20])
    for a in range(nint):
        b = a + 1.0
        F_on = a >= step_at
        starts.append(float(a))
        res = solve_ivp(rhs, (float(a), b), y0, method=method, rtol=rtol, atol=atol,
                        dense_output=True, args=(F_on,))
        if not res.success:
            raise RuntimeError(f"solve_ivp failed on [{a}, {b}]: {res.message}")
        sols.append(res.sol)
        y0 = res.y[:, -1].copy()

    xs = np.asarray(sample_xi, dtype=float).reshape(-1)
    out = {k: np.empty((xs.size, 3)) for k in ("position", "tangent", "bit_axis", "e2", "u")}
    out["tilt"] = np.empty(xs.size)
    for i, x in enumerate(xs):
        if x > length + 1e-12 or x < 0:
            raise ValueError(f"sample ξ = {x} outside [0, {length}]")
        j = min(max(0, bisect.bisect_right(starts, x) - 1), len(sols) - 1)
        y = sols[j](x)
        T, _, tilt, u, _ = algebra(x, y, x >= step_at, delayed_positions(x))
        out["position"][i] = y[0:3]
        out["tangent"][i] = T
        out["bit_axis"][i] = _unit(y[3:6])
        out["e2"][i] = _unit(_lat(y[6:9], u))
        out["u"][i] = u
        out["tilt"][i] = np.linalg.norm(tilt)
    Tt = out["tangent"]
    out["inclination"] = np.arccos(np.clip(Tt[:, 2], -1, 1))
    out["azimuth"] = np.mod(np.arctan2(Tt[:, 1], Tt[:, 0]), 2 * np.pi)
    return out
