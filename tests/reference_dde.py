"""Independent reference solver for model D with two *ideal* stabilizers.

Test helper: a second derivation of the borehole propagation DDE, written from
the seed thesis (chapter 2, eqs 2.5.25-2.5.31 and 2.6.1-2.6.22) and the slips
listed in ``shared/MODEL-NOTES.md``, *not* from the simulator's code. It uses
the seed's closed-form coefficients (no beam solve) and SciPy's ``solve_ivp``
with the method of steps.

Geometry: λ = (λ_(1), λ_(2)) = (1, 1), so λ = 2, s̃_1 = 1, s̃_2 = 2, RSS pads at
s̃ = Δ. Stabilizer 1 (nominally non-ideal) is given clearance 0: it is held at
the hole centre and its force F_1 is whatever makes its offset δ_1 vanish.

Lateral quantities are 2-vectors (plane 2 = inclination, plane 3 = azimuthal
arc); plane 3 is treated as a second angle coordinate. With
g_k = ⟨Θ⟩_(k) − θ0 and S = sin(⟨Θ⟩_(1), plane 2):

* δ_1 = q_1 + ζ_3(s̃_1) F_1 = 0 (2.5.30/2.5.31 with n = 2, i = 1), where
  q_1 = λ_(1) g_1 + ζ_1(s̃_1) g_1 + ζ_2(s̃_1) g_2 + ζ_4(s̃_1) F_RSS + ζ_5(s̃_1) (S, 0)
  and the ζ functions are (2.5.27a-d) (ζ_5 contains w̃). Corrected per the
  notes: the ζ_k vector is [⟨Θ⟩_(k) − θ0; (⟨Φ⟩_(k) − φ0) sin⟨Θ⟩_(1)] = g_k
  (print: ⟨Θ⟩_(1) in row 1, sin⟨Θ⟩_(k) in row 2); the borehole-centre term of
  (2.5.30) is empty for i = 1.
* Bit force (2.6.1, second line; c̄_1, b̄_k carry the 1/λ³ the print drops in
  2.6.15/2.6.16):
  F0 = −c̄1' F_RSS − b̄1' F_1 + Σ λ_(k) g_k / λ³ + (5/8 w̃ λ S, 0),
  c̄1' = (2λ³ + Δ³ − 3λΔ²)/(2λ³), b̄1' = (2λ³ + s̃_1³ − 3λ s̃_1²)/(2λ³).
* Bit moment (2.6.2, second line), m0 = (M_{0,3}, −M_{0,2}):
  m0 = Δ(2λ−Δ)(λ−Δ)/(2λ²) F_RSS + s̃_1(2λ−s̃_1)(λ−s̃_1)/(2λ²) F_1
       − Σ λ_(k) g_k / λ² − (w̃ λ² S / 8, 0).
* Outputs / bit law: Θ0 = θ0 − R(ϖ) F0 / ηΠ  (2.6.12/2.6.13 with ā_k, b̄_k,
  c̄_1, c̄_2), dθ0/dξ = −R(ς) m0 / (ηΠ ε)  (2.6.18/2.6.19 with a_k, b_k, c_1,
  c_2 and Πχ = ηΠ ε); R is the counter-clockwise rotation.
* Chords (2.6.20): d⟨Θ⟩_(i)/dξ = (Θ0(ξ − s̃_{i−1}) − Θ0(ξ − s̃_i)) / λ_(i),
  s̃_0 = 0 (Θ0(ξ − 0) is the current algebraic output).

History: straight hole with direction (initial_inclination, 0) for ξ < 0, bit
aligned with it at ξ = 0, chord means equal to that direction (consistent with
the history's window means).
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from scipy.integrate import solve_ivp

__all__ = ["reference_ideal_two_stabilizer", "coefficients"]

_LAM_K = (1.0, 1.0)      # λ_(1), λ_(2)
_S1 = 1.0                # s̃_1
_LAM = sum(_LAM_K)       # λ = 2


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def coefficients(rss_position: float, weight: float) -> dict:
    """Closed-form coefficients of the λ = (1, 1) BHA (seed 2.5.27, 2.6.1, 2.6.2)."""
    lam, s1, D, w = _LAM, _S1, float(rss_position), float(weight)
    l1, l2 = _LAM_K

    def zeta_k(s, lk):                                   # (2.5.27a)
        return s**2 * (s - 3 * lam) * lk / (2 * lam**3)

    def zeta_3(s):                                       # (2.5.27b), k = 1
        return s1**2 / (4 * lam**3) * (s**2 * (3 * lam - s) * (s1 - 3 * lam) + 2 * lam**3 * (3 * s - s1))

    def zeta_4(s):                                       # (2.5.27c), ζ_2n (RSS)
        return D**2 / (4 * lam**3) * (s**2 * (3 * lam - s) * (D - 3 * lam) + 2 * lam**3 * (3 * s - D))

    def zeta_5(s):                                       # (2.5.27d), ζ_2n+1 (weight, contains w̃)
        return w * s**2 * (-3 * lam + 2 * s) * (lam - s) / 16.0

    return dict(
        # δ_1 = q_g1·g1 + q_g2·g2 + q_F·F_RSS + q_w·(S, 0) + C11·F_1
        q_g1=l1 + zeta_k(s1, l1),          # Σ_{k≤1} λ_(k) g_k + ζ_1(s̃_1) g_1
        q_g2=zeta_k(s1, l2),
        q_F=zeta_4(s1),
        q_w=zeta_5(s1),
        C11=zeta_3(s1),
        # F0 = fg·(λ1 g1 + λ2 g2) − cbar1·F_RSS − bbar1·F_1 + (fw·S, 0)
        fg=1.0 / lam**3,
        cbar1=(2 * lam**3 + D**3 - 3 * lam * D**2) / (2 * lam**3),
        bbar1=(2 * lam**3 + s1**3 - 3 * lam * s1**2) / (2 * lam**3),
        fw=5.0 / 8.0 * w * lam,
        # m0 = −mg·(λ1 g1 + λ2 g2) + c1m·F_RSS + b1m·F_1 − (mw·S, 0)
        mg=1.0 / lam**2,
        c1m=D * (2 * lam - D) * (lam - D) / (2 * lam**2),
        b1m=s1 * (2 * lam - s1) * (lam - s1) / (2 * lam**2),
        mw=w * lam**2 / 8.0,
    )


class _Model:
    def __init__(self, eta_pi, epsilon, walk, flip, weight, rss_position):
        self.c = coefficients(rss_position, weight)
        self.eta_pi = float(eta_pi)
        self.pichi = float(eta_pi) * float(epsilon)
        self.Rw = _rot(float(walk))
        self.Rf = _rot(float(flip))

    def statics(self, y, F):
        """y: (6, m) states [θ0, ⟨Θ⟩_(1), ⟨Θ⟩_(2)]; F: (2,) RSS force.

        Returns Θ0 (2, m), dθ0/dξ (2, m), F_1 (2, m)."""
        c = self.c
        th, T1, T2 = y[0:2], y[2:4], y[4:6]
        g1, g2 = T1 - th, T2 - th
        F = np.asarray(F, dtype=float).reshape(2, 1)
        wS = np.zeros_like(th)
        wS[0] = np.sin(T1[0])
        q1 = c["q_g1"] * g1 + c["q_g2"] * g2 + c["q_F"] * F + c["q_w"] * wS
        F1 = -q1 / c["C11"]                      # ideal stabilizer: δ_1 = 0
        lg = _LAM_K[0] * g1 + _LAM_K[1] * g2
        F0 = c["fg"] * lg - c["cbar1"] * F - c["bbar1"] * F1 + c["fw"] * wS
        m0 = -c["mg"] * lg + c["c1m"] * F + c["b1m"] * F1 - c["mw"] * wS
        Theta0 = th - self.Rw @ F0 / self.eta_pi
        dth = -self.Rf @ m0 / self.pichi
        return Theta0, dth, F1


def _breakpoints(step_at, length, lags):
    pts = {0.0, float(length)}
    top = int(math.floor(length)) + 1
    for k in range(0, top + 1):
        pts.add(float(k))
        for lag in lags:
            pts.add(float(step_at) + k * lag)
    pts = sorted(p for p in pts if 0.0 <= p <= length)
    out = [pts[0]]
    for p in pts[1:]:
        if p - out[-1] > 1e-12:
            out.append(p)
    out[-1] = float(length)
    return out


def reference_ideal_two_stabilizer(
    eta_pi,
    epsilon,
    walk,
    flip,
    weight,
    rss_position,
    force_after_step,
    step_at,
    length,
    sample_xi,
    initial_inclination=0.0,
    rtol=1e-11,
    atol=1e-13,
    method="DOP853",
    return_details=False,
):
    """Hole direction Θ0 and bit direction θ0 at `sample_xi` (right limits).

    RSS force: 0 for ξ < `step_at`, `force_after_step` (plane 2, plane 3) from
    then on. Returns ``(Theta0, theta0)``, each of shape ``(len(sample_xi), 2)``;
    with ``return_details=True`` a third item, a dict with the chord means
    ``chords`` (m, 2, 2) and the stabilizer-1 force ``F1`` (m, 2).
    """
    model = _Model(eta_pi, epsilon, walk, flip, weight, rss_position)
    fvec = np.asarray(force_after_step, dtype=float).reshape(2)
    zero = np.zeros(2)
    inc = np.asarray(initial_inclination, dtype=float)
    Theta_init = np.array([float(inc), 0.0]) if inc.ndim == 0 else inc.reshape(2).copy()

    def force_at(x):
        return fvec if x >= step_at else zero

    lags = (_S1, _LAM)                   # Θ0 is needed at ξ − s̃_1 and ξ − s̃_2
    bps = _breakpoints(step_at, length, (1.0,))   # integer shifts cover both lags
    starts = []                           # interval left ends, for lookup
    segs = []                             # (a, b, F, sol)

    def find(x):
        """Index of the stored interval holding x (x ≥ 0)."""
        return max(0, bisect.bisect_right(starts, x) - 1)

    def Theta0_delayed(src, x):
        if src is None:
            return Theta_init
        a, b, F, sol = segs[src]
        return model.statics(sol(x).reshape(6, 1), F)[0][:, 0]

    y0 = np.concatenate([Theta_init, Theta_init, Theta_init])
    for a, b in zip(bps[:-1], bps[1:]):
        mid = 0.5 * (a + b)
        F = force_at(mid)
        src = []
        for lag in lags:
            m = mid - lag
            src.append(None if m < 0.0 else find(m))
        for j, lag in zip(src, lags):     # the delayed window lies in one smooth piece
            if j is not None:
                assert segs[j][0] - 1e-12 <= a - lag and b - lag <= segs[j][1] + 1e-12

        def rhs(x, y, F=F, src=src):
            Th0, dth, _ = model.statics(y.reshape(6, 1), F)
            Th0 = Th0[:, 0]
            d1 = Theta0_delayed(src[0], x - lags[0])
            d2 = Theta0_delayed(src[1], x - lags[1])
            return np.concatenate([dth[:, 0], (Th0 - d1) / _LAM_K[0], (d1 - d2) / _LAM_K[1]])

        res = solve_ivp(rhs, (a, b), y0, method=method, rtol=rtol, atol=atol, dense_output=True)
        if not res.success:
            raise RuntimeError(f"solve_ivp failed on [{a}, {b}]: {res.message}")
        segs.append((a, b, F, res.sol))
        starts.append(a)
        y0 = res.y[:, -1].copy()

    xs = np.asarray(sample_xi, dtype=float).reshape(-1)
    Theta0 = np.empty((xs.size, 2))
    theta0 = np.empty((xs.size, 2))
    chords = np.empty((xs.size, 2, 2))
    F1s = np.empty((xs.size, 2))
    for i, x in enumerate(xs):
        if x < 0.0:
            Theta0[i] = theta0[i] = Theta_init
            chords[i] = Theta_init
            F1s[i] = np.nan
            continue
        if x > length + 1e-12:
            raise ValueError(f"sample ξ = {x} lies beyond length = {length}")
        j = find(x)                       # right limit at a break
        a, b, F, sol = segs[j]
        y = sol(min(max(x, a), b)).reshape(6, 1)
        Th, _, F1 = model.statics(y, F)
        Theta0[i] = Th[:, 0]
        theta0[i] = y[0:2, 0]
        chords[i] = y[2:6, 0].reshape(2, 2)
        F1s[i] = F1[:, 0]
    if return_details:
        return Theta0, theta0, dict(chords=chords, F1=F1s)
    return Theta0, theta0
