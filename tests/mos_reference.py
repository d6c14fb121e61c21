"""Independent method-of-steps reference for model D with NON-IDEAL stabilizers.

Test helper, written from the specification only (seed thesis, model D, chapters
2–3; ``shared/MODEL-NOTES.md``; README "Model", "Bit-tilt saturation",
"Numerics", sections that now live in ``docs/``: model.md, beyond-model-d.md,
numerics.md), not from the simulator's code. It shares no code with ``bpm_jax``
nor with ``tests/reference_dde.py`` (whose conventions it follows).

Scaled units (seed §2.4.3): lengths / ℓ1, forces / F* (F* = 3EI/ℓ1²), moments /
(F* ℓ1). Segments λ_(1) = 1, λ_(2..n) arbitrary, s̃_i = Σ_{k≤i} λ_(k),
λ = s̃_n; RSS pads at s̃ = Δ ∈ (0, 1); stabilizers 1..n−1 non-ideal (radial
clearance R̃*_i, circular hole), stabilizer n ideal.

Lateral 2-vectors
-----------------
Every lateral quantity is a pair (plane 2 = inclination, plane 3 = azimuthal
arc). Walk ϖ and flip ς act as the rotation R(α) = [[cos α, −sin α],
[sin α, cos α]]. Statics and contact are isotropic; only gravity (plane 2,
factor sin⟨Θ⟩_(1)) breaks the symmetry.

Beam statics (derived here, solved numerically)
-----------------------------------------------
Per plane, the scaled Euler–Bernoulli beam on s ∈ [0, λ] obeys u'''' = 3q
(q the distributed load; gravity gives q = −w̃ sin⟨Θ⟩_(1) in plane 2 and 0 in
plane 3) with a jump [u'''] = 3f at each point force f acting on the BHA (the
RSS force at Δ, the wall force F_i at s̃_i). u is the offset in the frame of
the first chord, with the sign of the seed's angles (g_k = ⟨Θ⟩_(k) − θ0):

* bit at the hole centre, oriented by the bit: u(0) = 0, u'(0) = g_1;
* last (ideal) stabilizer at the hole centre, no moment there:
  u(λ) = c_n, u''(λ) = 0;
* hole centre at stabilizer i in that frame: c_i = Σ_{k=2..i} λ_(k) (g_1 − g_k)
  (MODEL-NOTES item 3), offset δ_i = u(s̃_i) − c_i;
* bit force (rock on BHA) F0 = u'''(0⁺)/3, bit moment m0 = u''(0)/3
  = (M_{0,3}, −M_{0,2}); ideal-stabilizer force F_n = −u'''(λ⁻)/3, so that
  F0 + F_RSS + Σ F_i + F_n + qλ = 0.

Instead of the seed's closed-form Green's functions, u is a cubic per interval
between the points {0, Δ, s̃_1, …, s̃_n} plus the particular q s⁴/8; the 4m
coefficients are solved from the 4m conditions above (continuity of u, u', u''
and the shear jump at interior points) for unit inputs. That gives affine maps
(identical in both planes) from (g_1..g_n, F_RSS, F_1..F_{n−1}, q) to
(δ_i, F0, m0, F_n); the contact compliance C_ij = ∂δ_i/∂F_j is symmetric
positive definite.

Contact (Signorini, circular clearance)
---------------------------------------
δ = q_δ + C F (q_δ the free offsets). Each non-ideal stabilizer floats
(|δ_i| < R̃*_i, F_i = 0) or touches (|δ_i| = R̃*_i, F_i = −Λ_i δ_i/|δ_i|,
Λ_i ≥ 0: the wall pushes the BHA back toward the centre). For an active set A
write F_i = −(Λ_i/R̃*_i) δ_i (i ∈ A): then (I + C_AA diag(Λ/R̃*)) δ_A = q_A, and
the |A| scalar equations |δ_i| = R̃*_i are solved for the signed Λ_A by Newton
(analytic Jacobian; scipy.optimize.root as fallback). The state of contact is
found by enumerating all 2^(n−1) active sets and keeping the one that satisfies
Λ ≥ 0 and |δ_j| ≤ R̃*_j (the problem is a projection in the C⁻¹ metric, so the
solution is unique). Between switches the active set is held fixed and the
signed Λ (resp. |δ_j| − R̃*_j) continue smoothly; their zero crossings are the
events that end an integration piece.

Bit/rock law and tilt saturation
--------------------------------
ψ = θ0 − Θ0 = R(ϖ) F0 / ηΠ,  dθ0/dξ = −R(ς) m0 / (ηΠ ε)   (Πχ = ε ηΠ).
With a tilt limit ψ* (README "Bit-tilt saturation"): ψ = R(ϖ)(F0 − G)/ηΠ,
|ψ| ≤ ψ*, G = Λ_g ψ/|ψ|, Λ_g ≥ 0, Λ_g(ψ* − |ψ|) = 0, F0 fixed by the statics.
In complex notation with a = ηΠ ψ*: saturated iff |F0| ≥ a; then
(a e^{−iϖ} + Λ_g) ψ/ψ* = F0, Λ_g = −a cos ϖ + sqrt(|F0|² − a² sin² ϖ). The
moment (and so dθ0/dξ) is unaffected (the gauge lever arm is neglected). The
switch |F0| = a is an event too.

Delay (chords) and history
--------------------------
d⟨Θ⟩_(i)/dξ = (Θ0(ξ − s̃_{i−1}) − Θ0(ξ − s̃_i))/λ_(i), s̃_0 = 0 (Θ0(ξ) is the
current algebraic output). History: straight hole Θ0 = Θ_init for ξ < 0, bit
along it and chord means equal to it at ξ = 0 (the window means of the
history).

Numerics
--------
Method of steps with SciPy's steppers (LSODA by default, stiff-capable: the
bit relaxation, rate ~1/(ηΠ ε), is stiff; Radau and DOP853 selectable), rtol
1e-11, atol 1e-13, driven step by step (`_integrate`) so that switch functions
are read and root-found (brentq) on the same dense polynomial. The state is
(θ0, Y) with Y = ∫_0^ξ Θ0, so the chord means are window means of Y,
⟨Θ⟩_(k) = (Y(ξ − s̃_{k−1}) − Y(ξ − s̃_k))/λ_(k), and only the state Y is delayed
(dense-output history, no statics re-solved on old pieces). Pieces end at
breakpoints: the schedule's force steps and ξ = 0 (Θ0 jumps there), contact
and tilt switches located as terminal events (Θ0 kinks there), and their
delayed images x + s̃_k, recursively up to 3 orders of smoothness. At a
switch the branch flips (the switched Λ continues from 0); at a force step
the contact is solved in full. Values are right limits at breakpoints.

Checked (tests/test_mos_reference.py): closed forms of the seed (λ = (1, 1)),
force and moment balance, KKT and the primal projection, the ideal limit
against tests/reference_dde.py (7e-12), rtol 1e-11 against 1e-12; LSODA at
rtol 1e-12 agreed with Radau at rtol 1e-12 to 5e-13 on a touch-and-leave
case (DOP853's dense output only to 7e-10).
"""

from __future__ import annotations

import bisect
import itertools
import math

import numpy as np
from scipy.integrate import DOP853, LSODA, OdeSolution, Radau
from scipy.optimize import brentq, root

__all__ = ["beam_maps", "BHA", "Schedule", "solve_contact", "complementarity_residual", "reference"]


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


# --------------------------------------------------------------------------- beam
def beam_maps(segments, rss_position):
    """Affine per-plane beam maps, by solving the piecewise-cubic beam numerically.

    Inputs z = (g_1..g_n, F_RSS, F_1..F_{n−1}, q) (length 2n + 1). Returns a
    dict of matrices with rows over z:
    ``delta`` (n−1, 2n+1), ``F0`` (2n+1,), ``m0`` (2n+1,), ``Fn`` (2n+1,).
    """
    lam_k = np.asarray(segments, dtype=float)
    n = lam_k.size
    s = np.cumsum(lam_k)
    lam = s[-1]
    D = float(rss_position)
    pts = np.array([0.0, D, *s])                    # interval ends
    m = pts.size - 1                                # intervals
    nz = 2 * n + 1
    iF = n                                          # index of F_RSS in z
    iq = 2 * n                                      # index of q in z
    # point force index (in z) at interior point j = 1..m−1
    force_at = [iF] + [n + 1 + i for i in range(n - 1)]

    def basis(x, x0, d):
        """Row of d-th derivative of [1, t, t², t³] at t = x − x0."""
        t = x - x0
        row = np.zeros(4)
        for r in range(d, 4):
            row[r] = math.factorial(r) / math.factorial(r - d) * t ** (r - d)
        return row

    def part(x, d):                                  # d-th derivative of s⁴/8 (per unit q)
        return [x**4 / 8, x**3 / 2, 1.5 * x**2, 3 * x, 3.0][d]

    A = np.zeros((4 * m, 4 * m))
    B = np.zeros((4 * m, nz))                        # rhs rows: linear in z
    r = 0
    # u(0) = 0, u'(0) = g_1
    A[r, 0:4] = basis(0.0, pts[0], 0)
    B[r, iq] -= part(0.0, 0)
    A[r + 1, 0:4] = basis(0.0, pts[0], 1)
    B[r + 1, 0] = 1.0
    B[r + 1, iq] -= part(0.0, 1)
    r += 2
    for j in range(1, m):
        x = pts[j]
        for d in range(3):                           # continuity of u, u', u''
            A[r, 4 * (j - 1):4 * j] = basis(x, pts[j - 1], d)
            A[r, 4 * j:4 * j + 4] = -basis(x, pts[j], d)
            r += 1
        # u_j''' − u_{j−1}''' = 3 f_j
        A[r, 4 * j:4 * j + 4] = basis(x, pts[j], 3)
        A[r, 4 * (j - 1):4 * j] = -basis(x, pts[j - 1], 3)
        B[r, force_at[j - 1]] = 3.0
        r += 1
    # u(λ) = c_n = Σ_{k=2..n} λ_(k)(g_1 − g_k), u''(λ) = 0
    cn = np.zeros(nz)
    for k in range(1, n):
        cn[0] += lam_k[k]
        cn[k] -= lam_k[k]
    A[r, 4 * (m - 1):] = basis(lam, pts[m - 1], 0)
    B[r] = cn
    B[r, iq] -= part(lam, 0)
    A[r + 1, 4 * (m - 1):] = basis(lam, pts[m - 1], 2)
    B[r + 1, iq] -= part(lam, 2)
    r += 2
    assert r == 4 * m
    coef = np.linalg.solve(A, B)                     # (4m, nz)

    def evaluate(x, d, interval):
        row = basis(x, pts[interval], d) @ coef[4 * interval:4 * interval + 4]
        row = row.copy()
        row[iq] += part(x, d)
        return row

    delta = np.zeros((n - 1, nz))
    for i in range(n - 1):
        x = s[i]
        interval = i + 1                             # [s̃_{i-1} or Δ, s̃_i] ends at s̃_i
        ci = np.zeros(nz)
        for k in range(1, i + 1):
            ci[0] += lam_k[k]
            ci[k] -= lam_k[k]
        delta[i] = evaluate(x, 0, interval) - ci
    F0 = evaluate(0.0, 3, 0) / 3.0
    m0 = evaluate(0.0, 2, 0) / 3.0
    Fn = -evaluate(lam, 3, m - 1) / 3.0
    return dict(delta=delta, F0=F0, m0=m0, Fn=Fn, n=n, s=s, lam=lam, rss_position=D)


# ------------------------------------------------------------------------ contact
def _solve_active(q, C, R, A, lam0=None, tol=1e-15):
    """Signed Λ_A with |δ_i| = R_i (i ∈ A), δ_A = (I + C_AA diag(Λ/R))⁻¹ q_A.

    q: (n−1, 2) free offsets; returns (Λ_A, F (n−1, 2), δ (n−1, 2)) or None.
    Newton on h_i = (|δ_i|² − R_i²)/(2R_i) with
    ∂h_i/∂Λ_j = −(M⁻¹C_AA)_ij (δ_i·δ_j)/(R_i R_j), halving the step until |h| falls."""
    A = list(A)
    k = len(A)
    if k == 0:
        return np.zeros(0), np.zeros_like(q), q.copy()
    CA = C[np.ix_(A, A)]
    qA = q[A]
    RA = R[A]
    eye = np.eye(k)
    if lam0 is None:
        lam = np.maximum((np.sqrt(np.einsum("ij,ij->i", qA, qA)) - RA) / np.diag(CA), 0.0)
    else:
        lam = np.array(lam0, dtype=float)

    def fh(lam):
        Minv = np.linalg.inv(eye + CA * (lam / RA)[None, :])
        dA = Minv @ qA
        h = (np.einsum("ij,ij->i", dA, dA) - RA**2) / (2 * RA)
        return np.abs(h).max(), h, dA, Minv

    ok = False
    try:
        hn, h, dA, Minv = fh(lam)
        for _ in range(60):
            if hn < tol:
                ok = True
                break
            J = -(Minv @ CA) * (dA @ dA.T) / np.outer(RA, RA)
            step = np.linalg.solve(J, -h)
            t = 1.0
            while True:
                cand = fh(lam + t * step)
                if np.isfinite(cand[0]) and (cand[0] < hn or t < 1e-8):
                    break
                t *= 0.5
            lam = lam + t * step
            hn, h, dA, Minv = cand
            if t < 1e-8:
                break
    except np.linalg.LinAlgError:
        ok = False
    if not ok:
        sol = root(lambda L: fh(L)[1], lam, method="hybr", options=dict(xtol=1e-15))
        try:
            hn, h, dA, Minv = fh(sol.x)
        except np.linalg.LinAlgError:
            return None
        if not np.isfinite(hn) or hn > 1e-13:
            return None
        lam = sol.x
    F = np.zeros_like(q)
    F[A] = -(lam / RA)[:, None] * dA
    delta = q + C @ F
    delta[A] = dA
    return lam, F, delta


def _kkt_violation(lam, delta, R, A):
    inact = [j for j in range(len(R)) if j not in A]
    return max([0.0] + [-x for x in lam] +
               [float(np.linalg.norm(delta[j]) - R[j]) for j in inact])


def _projection(q, C, R):
    """Primal: δ = argmin Σ_planes ½(δ − q)ᵀ C⁻¹ (δ − q) s.t. |δ_i| ≤ R_i (SLSQP, scaled)."""
    from scipy.optimize import minimize
    nn = q.shape[0]
    s = float(R.max())
    Ci = np.linalg.inv(C)
    qs = q / s
    Rs = R / s

    def f(u):
        d = u.reshape(nn, 2) - qs
        return 0.5 * float(np.einsum("ij,ik,kj->", d, Ci, d))

    def gf(u):
        return (Ci @ (u.reshape(nn, 2) - qs)).ravel()

    cons = dict(type="ineq", fun=lambda u: Rs**2 - np.einsum("ij,ij->i", u.reshape(nn, 2), u.reshape(nn, 2)),
                jac=lambda u: -2 * np.kron(np.eye(nn), np.ones((1, 2))) * u[None, :])
    nq = np.linalg.norm(qs, axis=1)
    u0 = (qs * np.minimum(1.0, Rs / np.maximum(nq, 1e-300))[:, None]).ravel()
    res = minimize(f, u0, jac=gf, constraints=[cons], method="SLSQP",
                   options=dict(ftol=1e-15, maxiter=500))
    return res.x.reshape(nn, 2) * s


def solve_contact(q, C, R):
    """Full contact solve: (active tuple, Λ_A, F, δ).

    The primal projection (SLSQP) names the active set and the start; Newton on
    that set polishes it to round-off and the KKT conditions are checked. If that
    fails, every active set is tried (the KKT point is unique)."""
    nn = q.shape[0]
    R = np.asarray(R, dtype=float)
    if nn == 0:
        return (), np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2))
    if np.all(R == 0.0):                             # ideal: δ = 0
        F = -np.linalg.solve(C, q)
        return tuple(range(nn)), None, F, np.zeros_like(q)
    nq = np.linalg.norm(q, axis=1)
    if np.all(nq <= R):                              # all float
        return (), np.zeros(0), np.zeros_like(q), q.copy()
    cands = []
    d = _projection(q, C, R)
    Fp = np.linalg.solve(C, d - q)
    A = tuple(i for i in range(nn) if np.linalg.norm(d[i]) > R[i] * (1 - 1e-7))
    cands.append((A, np.linalg.norm(Fp[list(A)], axis=1) if A else None))
    cands += [(A2, None) for k in range(nn + 1) for A2 in itertools.combinations(range(nn), k)]
    best = None
    for A, lam0 in cands:
        res = _solve_active(q, C, R, A, lam0)
        if res is None:
            continue
        lam, F, delta = res
        viol = _kkt_violation(lam, delta, R, A)
        if best is None or viol < best[0]:
            best = (viol, A, lam, F, delta)
        if viol <= 1e-14:
            return A, lam, F, delta
    viol, A, lam, F, delta = best
    if viol > 1e-11:
        raise RuntimeError(f"no consistent contact active set (best violation {viol:.3e})")
    return A, lam, F, delta


def complementarity_residual(F, delta, R):
    """Max over stabilizers of the Signorini residual of (F, δ) for circular walls."""
    res = 0.0
    for Fi, di, Ri in zip(F, delta, R):
        nF, nd = np.linalg.norm(Fi), np.linalg.norm(di)
        res = max(res, max(nd - Ri, 0.0))            # feasibility
        res = max(res, min(nF, abs(Ri - nd)))        # complementarity
        if nF > 0:                                   # F anti-parallel to δ
            res = max(res, np.linalg.norm(Fi / nF + di / max(nd, 1e-300)) * min(nF, 1.0))
    return res


# --------------------------------------------------------------------------- BHA
class BHA:
    """Statics + contact + bit law of one BHA (scaled model D, optional tilt limit)."""

    def __init__(self, segments, rss_position, eta_pi, epsilon, walk=0.0, flip=0.0,
                 weight=0.0, clearance=0.0, tilt_limit=None):
        self.maps = beam_maps(segments, rss_position)
        n = self.maps["n"]
        self.n = n
        self.lam_k = np.asarray(segments, dtype=float)
        self.s = self.maps["s"]
        self.eta_pi = float(eta_pi)
        self.pichi = float(eta_pi) * float(epsilon)
        self.walk = float(walk)
        self.Rw = _rot(walk)
        self.Rf = _rot(flip)
        self.weight = float(weight)
        self.R = np.broadcast_to(np.asarray(clearance, dtype=float), (n - 1,)).copy()
        self.tilt_limit = None if tilt_limit is None else float(tilt_limit)
        mp = self.maps
        self.C = mp["delta"][:, n + 1:2 * n]         # ∂δ/∂F_contact
        self._warm = {}
        self._acache = {}
        self._ideal = bool(n > 1 and np.all(self.R == 0.0))
        if self._ideal:
            self._Cinv = np.linalg.inv(self.C)
        self._cw, self._sw = math.cos(self.walk), math.sin(self.walk)
        rows = np.vstack([mp["delta"], mp["F0"], mp["m0"], mp["Fn"]])   # (n + 2, 2n + 1)
        self._Mg = rows[:, :n]
        self._mF = rows[:, n]
        self._mq = rows[:, 2 * n]
        self._mC = rows[n - 1:, n + 1:2 * n]

    # statics --------------------------------------------------------------
    def _contact_fixed(self, qd, A, key=None):
        """Contact with the active set A held fixed: (Λ_A, F, δ)."""
        if self._ideal:
            return None, -(self._Cinv @ qd), np.zeros_like(qd)
        k = len(A)
        if k == 0:
            return np.zeros(0), np.zeros_like(qd), qd
        if k == 1:                                   # closed form
            i = A[0]
            r = math.hypot(qd[i, 0], qd[i, 1])
            Ri = self.R[i]
            lam = (r - Ri) / self.C[i, i]
            di = qd[i] * (Ri / r)
            Fi = -(lam / Ri) * di
            delta = qd + np.outer(self.C[:, i], Fi)
            delta[i] = di
            Fc = np.zeros_like(qd)
            Fc[i] = Fi
            return np.array([lam]), Fc, delta
        # Newton warm-started from the last solve of the same branch and context
        # (`key`): the signed-Λ equations can have spurious roots far away, so the
        # branch is followed continuously from where it was entered.
        lam0 = self._warm.get((key, A))
        res = None
        if lam0 is not None:                         # fast plain Newton from a warm start
            res = self._newton_warm(qd, A, lam0)
        if res is None:
            res = _solve_active(qd, self.C, self.R, A, lam0)
        if res is None:
            raise RuntimeError(f"active-set solve failed for A = {A}")
        self._warm[(key, A)] = res[0]
        return res

    def _newton_warm(self, qd, A, lam):
        """Plain Newton for the signed Λ_A of a held branch (None if it stalls)."""
        cache = self._acache.get(A)
        if cache is None:
            idx = list(A)
            CA = self.C[np.ix_(idx, idx)]
            RA = self.R[idx]
            cache = self._acache[A] = (idx, CA, RA, np.eye(len(idx)), np.outer(RA, RA), RA**2)
        idx, CA, RA, eye, RR, R2 = cache
        qA = qd[idx]
        lam = np.array(lam, dtype=float)
        for _ in range(8):
            Minv = np.linalg.inv(eye + CA * (lam / RA))
            dA = Minv @ qA
            h = ((dA * dA).sum(axis=1) - R2) / (2 * RA)
            if np.abs(h).max() < 1e-15:
                F = np.zeros_like(qd)
                F[idx] = -(lam / RA)[:, None] * dA
                delta = qd + self.C @ F
                delta[idx] = dA
                return lam, F, delta
            J = -(Minv @ CA) * (dA @ dA.T) / RR
            lam = lam - np.linalg.solve(J, h)
        return None

    def _tilt(self, F0, sat):
        """Bit tilt ψ, gauge force G, switch function |F0| − ηΠψ*, branch."""
        if self.tilt_limit is None:
            return self.Rw @ F0 / self.eta_pi, np.zeros(2), None, False
        a = self.eta_pi * self.tilt_limit
        sg = math.hypot(F0[0], F0[1]) - a
        if sat is None:
            sat = sg > 0.0
        if not sat:
            return self.Rw @ F0 / self.eta_pi, np.zeros(2), sg, False
        lg = -a * self._cw + math.sqrt(max(F0 @ F0 - (a * self._sw) ** 2, 0.0))
        e = complex(F0[0], F0[1]) / (a * complex(self._cw, -self._sw) + lg)
        psi = self.tilt_limit * np.array([e.real, e.imag])
        return psi, lg * psi / self.tilt_limit, sg, True

    def evaluate(self, y, F_rss, mode=None, full=False, key=None):
        """Statics at state y = (θ0, ⟨Θ⟩_(1..n)) for the RSS force F_rss.

        mode = (active tuple, tilt saturated) holds the contact/tilt branch
        fixed (smooth continuation past switches, used inside a piece); None
        solves the contact in full (enumeration) and picks the tilt branch.
        Returns a dict: Theta0, dtheta, F (n−1, 2), delta, lam (signed Λ_A), sg
        (|F0| − ηΠψ*), mode; with full=True also F0, m0, Fn, psi, G, qfree."""
        n = self.n
        th = y[0:2]
        g = y[2:].reshape(n, 2) - th
        qg = -self.weight * math.sin(y[2])
        base = self._Mg @ g + np.outer(self._mF, F_rss)
        base[:, 0] += self._mq * qg
        qd = base[:n - 1]
        if mode is None:
            A, lam, Fc, delta = solve_contact(qd, self.C, self.R)
            sat = None
        else:
            A, sat = mode
            lam, Fc, delta = self._contact_fixed(qd, A, key)
        out = base[n - 1:] + self._mC @ Fc           # rows F0, m0, Fn
        F0, m0 = out[0], out[1]
        psi, G, sg, sat = self._tilt(F0, sat)
        res = dict(Theta0=th - psi, dtheta=-(self.Rf @ m0) / self.pichi, F=Fc, delta=delta,
                   lam=lam, sg=sg, mode=(tuple(A), bool(sat)))
        if full:
            res.update(F0=F0, m0=m0, Fn=out[2], psi=psi, G=G, qfree=qd.copy())
        return res

    def event_functions(self, mode, F_rss_fn, key=None):
        """Switch functions for leaving `mode`: (values(x, y) -> array, directions, kinds).

        A floating stabilizer i: |δ_i| − R̃*_i (crossing upward); a touching one:
        its signed Λ_i (crossing downward); the tilt row: |F0| − ηΠψ* (upward
        when free, downward when saturated). One statics evaluation gives all."""
        A, sat = mode
        dirs, kinds, rows = [], [], []
        if not self._ideal:
            for i in range(self.n - 1):
                if i in A:
                    rows.append(("lam", A.index(i)))
                    dirs.append(-1.0)
                else:
                    rows.append(("gap", i))
                    dirs.append(1.0)
                kinds.append(("contact", i))
        if self.tilt_limit is not None:
            rows.append(("tilt", None))
            dirs.append(-1.0 if sat else 1.0)
            kinds.append(("tilt", None))

        def values(x, y):
            ev = self.evaluate(y, F_rss_fn(x), mode, key=key)
            out = np.empty(len(rows))
            for r, (what, i) in enumerate(rows):
                if what == "lam":
                    out[r] = ev["lam"][i]
                elif what == "gap":
                    out[r] = math.hypot(ev["delta"][i, 0], ev["delta"][i, 1]) - self.R[i]
                else:
                    out[r] = ev["sg"]
            return out
        return values, np.array(dirs), kinds


def _flip(mode, kind):
    A, sat = mode
    what, i = kind
    if what == "tilt":
        return (A, not sat)
    A = tuple(sorted(set(A) ^ {i}))
    return (A, sat)


# ------------------------------------------------------------------- the solve
_METHODS = {"LSODA": LSODA, "Radau": Radau, "DOP853": DOP853}


def _integrate(rhs, x0, x1, y0, method, rtol, atol, events, max_step):
    """One piece with SciPy's stepper; events located on each step's dense output.

    Sign changes are read from the same dense polynomial brentq then uses, so
    round-off at a step end cannot fake a crossing. Returns (OdeSolution, end,
    end state, event kind or None)."""
    solver = _METHODS[method](rhs, x0, y0, x1, rtol=rtol, atol=atol, max_step=max_step)
    ts, ints = [x0], []
    g_prev = None
    while solver.status == "running":
        msg = solver.step()
        if solver.status == "failed":
            raise RuntimeError(f"{method} failed on [{x0}, {x1}] at {solver.t}: {msg}")
        d = solver.dense_output()
        ta, tb = solver.t_old, solver.t
        ts.append(tb)
        ints.append(d)
        hits = []
        if events is not None:
            g, dirs, kinds = events
            ga = g(ta, d(ta)) if g_prev is None else g_prev
            gb = g(tb, d(tb))
            g_prev = gb
            cross = np.where(dirs > 0, (ga < 0.0) & (gb >= 0.0), (ga > 0.0) & (gb <= 0.0))
            for r in np.flatnonzero(cross):
                fa = g(ta, d(ta))[r]                 # on this step's polynomial
                if (fa < 0.0) == (gb[r] < 0.0) and fa != 0.0:
                    continue                         # round-off, not a crossing
                te = brentq(lambda t: g(t, d(t))[r], ta, tb, xtol=1e-15,
                            rtol=4 * np.finfo(float).eps, maxiter=200)
                hits.append((te, kinds[r]))
        if hits:
            te, kind = min(hits)
            if te <= ts[-2]:
                ts.pop()
                ints.pop()
                if not ints:
                    ts.append(te)
                    ints.append(d)
            ts[-1] = te
            return OdeSolution(ts, ints), te, d(te), kind
    return OdeSolution(ts, ints), x1, solver.y.copy(), None


class _Dense:
    """Fast scalar evaluation of a Radau OdeSolution (same polynomials as SciPy's)."""

    def __init__(self, sol):
        self.sol = sol
        ip = sol.interpolants
        self.fast = all(hasattr(d, "Q") and hasattr(d, "y_old") for d in ip) and sol.ascending
        if self.fast:
            self.ts = list(sol.ts[1:-1])
            self.data = [(d.t_old, d.h, d.Q, d.y_old) for d in ip]

    def __call__(self, t):
        if not self.fast:
            return self.sol(t)
        t_old, h, Q, y_old = self.data[bisect.bisect_right(self.ts, t)]
        x = (t - t_old) / h
        p = np.cumprod(np.full(Q.shape[1], x))
        return Q @ p + y_old


class Schedule:
    """Piecewise-constant RSS force: forces[0] before breaks[0], forces[k] on [breaks[k−1], breaks[k])."""

    def __init__(self, breaks, forces):
        self.breaks = [float(b) for b in breaks]
        self.forces = [np.asarray(f, dtype=float).reshape(2) for f in forces]
        assert len(self.forces) == len(self.breaks) + 1

    def __call__(self, x):
        return self.forces[bisect.bisect_right(self.breaks, x)]


def reference(bha: BHA, schedule: Schedule, length, initial_inclination=0.0,
              rtol=1e-11, atol=1e-13, method="LSODA", max_step=np.inf, max_pieces=20000,
              max_level=3):
    """Integrate the model from ξ = 0 to `length`. Returns a `Solution`."""
    n = bha.n
    lags = list(bha.s)                                 # Θ0 needed at ξ − s̃_k
    inc = np.asarray(initial_inclination, dtype=float)
    Theta_init = np.array([float(inc), 0.0]) if inc.ndim == 0 else inc.reshape(2).copy()
    L = float(length)
    tiny = 1e-12

    # Breakpoints with a smoothness level: a force step (or the history's end at
    # ξ = 0) makes Θ0 jump (level 0), a contact/tilt switch makes it kink (level
    # 1); each delayed image x + s̃_k is one order smoother. Images are kept up to
    # level `max_level` (the integrator's local error handles the rest).
    bps = {}

    def add_images(x, level):
        stack = [(x, level)]
        while stack:
            v, lev = stack.pop()
            if lev + 1 > max_level:
                continue
            for lag in lags:
                w = v + lag
                if w < L - tiny:
                    old = [b for b in bps if abs(w - b) < tiny]
                    if old and bps[old[0]] <= lev + 1:
                        continue
                    if old:
                        del bps[old[0]]
                    bps[w] = lev + 1
                    stack.append((w, lev + 1))

    for b in schedule.breaks:
        if 0.0 < b < L:
            bps[b] = 0
    for b in sorted(bps) + [0.0]:
        add_images(b, 0)

    # State z = (θ0, Y), Y(ξ) = ∫_0^ξ Θ0: the chord means are window means of the
    # drilled hole, ⟨Θ⟩_(k)(ξ) = (Y(ξ − s̃_{k−1}) − Y(ξ − s̃_k))/λ_(k), with the
    # straight history Y(x) = x Θ_init for x < 0 (so they start at Θ_init). Only
    # Y is delayed, and it is a state: its dense output serves the history
    # directly, with no statics or contact solve on old pieces.
    pieces = []          # (a, b, F, mode, dense, Λ at start)
    starts = []

    def find(x):
        return max(0, bisect.bisect_right(starts, x) - 1)

    def Y_at(x, src=None, hist=False):
        if x < 0.0 or hist:
            return x * Theta_init
        p = pieces[find(x) if src is None else src]
        return p[4](min(max(x, p[0]), p[1]))[2:4]

    def chords_state(xx, z, srcs):
        """(θ0, ⟨Θ⟩_(1..n)) from the state z at ξ = xx and the delayed Y."""
        y = np.empty(2 + 2 * n)
        y[0:2] = z[0:2]
        prev = z[2:4]
        for k in range(n):
            cur = Y_at(xx - lags[k], srcs[k], srcs[k] == "hist")
            y[2 + 2 * k:4 + 2 * k] = (prev - cur) / bha.lam_k[k]
            prev = cur
        return y

    def enter(mode, lam):
        """Start the branch `mode` of the next piece from the signed Λ `lam`."""
        bha._warm[(("piece", len(pieces)), mode[0])] = lam

    z = np.concatenate([Theta_init, np.zeros(2)])
    x = 0.0
    events_log = []
    ev0 = bha.evaluate(chords_state(0.0, z, [None] * n), schedule(x))
    mode = ev0["mode"]
    enter(mode, ev0["lam"])
    while x < L - tiny:
        if len(pieces) > max_pieces:
            raise RuntimeError("too many pieces")
        nxt = min([b for b in bps if b > x + tiny] + [L])
        F = schedule(0.5 * (x + nxt))
        mid = 0.5 * (x + nxt)
        srcs = []
        for lag in lags:
            if mid - lag < 0.0:
                srcs.append("hist")                    # window still in the history
                continue
            j = find(mid - lag)
            a_, b_ = pieces[j][0], pieces[j][1]
            # the delayed window lies in one stored piece unless a boundary beyond
            # max_level was dropped: then look the piece up at each call
            srcs.append(j if a_ - 1e-9 <= x - lag and nxt - lag <= b_ + 1e-9 else None)
        key = ("piece", len(pieces))
        lam0 = bha._warm.get((key, mode[0]))

        def state(xx, zz, srcs=srcs):
            return chords_state(xx, zz, srcs)

        def rhs(xx, zz, F=F, mode=mode, key=key, state=state):
            ev = bha.evaluate(state(xx, zz), F, mode, key=key)
            return np.concatenate([ev["dtheta"], ev["Theta0"]])

        evs = None
        if not bha._ideal or bha.tilt_limit is not None:
            gv, dirs, kinds = bha.event_functions(mode, lambda xx, F=F: F, key)

            def gz(xx, zz, gv=gv, dirs=dirs, state=state, x0=x):
                # at a restart the switched row sits at zero: round-off there must
                # not read as a new crossing
                if xx - x0 < 1e-10:
                    return -dirs
                return gv(xx, state(xx, zz))
            evs = (gz, dirs, kinds)
        sol, xe, ze, kind = _integrate(rhs, x, nxt, z, method, rtol, atol, evs, max_step)
        if kind is not None and x + 1e-13 < xe < nxt - 1e-13:
            lam_e = bha.evaluate(state(xe, ze), F, mode, key=key)["lam"]
            pieces.append((x, xe, F, mode, _Dense(sol), lam0))
            starts.append(x)
            z = ze
            add_images(xe, 1)
            events_log.append((xe, kind, mode))
            new = _flip(mode, kind)
            if kind[0] == "contact":                # continue Λ: the switched one from 0
                old = dict(zip(mode[0], lam_e if lam_e is not None else []))
                lam_e = np.array([old.get(i, 0.0) for i in new[0]])
            enter(new, lam_e)
            mode = new
            x = xe
        else:
            pieces.append((x, nxt, F, mode, _Dense(sol), lam0))
            starts.append(x)
            z = ze
            x = nxt
            if x < L - tiny:                           # full solve (the force may jump)
                srcs_x = ["hist" if x - lag < 0 else find(x - lag) for lag in lags]
                ev0 = bha.evaluate(chords_state(x, z, srcs_x), schedule(x))
                mode = ev0["mode"]
                enter(mode, ev0["lam"])
    return Solution(bha, pieces, starts, Theta_init, L, events_log, chords_state, find, lags)


class Solution:
    def __init__(self, bha, pieces, starts, Theta_init, length, events, chords_state, find, lags):
        self._chords = chords_state
        self._find = find
        self._lags = lags
        self.bha = bha
        self.pieces = pieces
        self.starts = starts
        self.Theta_init = Theta_init
        self.length = length
        self.events = events              # (ξ, ("contact", i) | ("tilt", None), mode before)

    def sample(self, xs):
        """Right-limit values at xs: dict of arrays (hole, bit, tilt, F, delta, ncp, mode...)."""
        xs = np.asarray(xs, dtype=float).reshape(-1)
        n = self.bha.n
        out = dict(hole=np.empty((xs.size, 2)), bit=np.empty((xs.size, 2)),
                   tilt=np.empty((xs.size, 2)), F=np.empty((xs.size, n - 1, 2)),
                   delta=np.empty((xs.size, n - 1, 2)), G=np.empty((xs.size, 2)),
                   ncp=np.empty(xs.size), mode_ok=np.zeros(xs.size, bool),
                   sg=np.full(xs.size, np.nan))
        for m, x in enumerate(xs):
            j = max(0, bisect.bisect_right(self.starts, x) - 1)
            a, b, F, mode, sol, lam0 = self.pieces[j]
            if x > self.length + 1e-12:
                raise ValueError("sample beyond length")
            zz = sol(min(max(x, a), b))
            y = self._chords(x, zz, ["hist" if x - lag < 0 else self._find(x - lag)
                                     for lag in self._lags])
            # the full enumeration solve at the sample (independent of the branch
            # the integration followed), and whether it confirms that branch
            ev = self.bha.evaluate(y, F, None, full=True)
            if ev["mode"][1] != mode[1] and self.bha.tilt_limit is not None:
                ev = self.bha.evaluate(y, F, (ev["mode"][0], mode[1]), full=True)
            out["mode_ok"][m] = ev["mode"] == mode
            out["hole"][m] = ev["Theta0"]
            out["bit"][m] = y[0:2]
            out["tilt"][m] = ev["psi"]
            out["F"][m] = ev["F"]
            out["delta"][m] = ev["delta"]
            out["G"][m] = ev["G"]
            out["ncp"][m] = complementarity_residual(ev["F"], ev["delta"], self.bha.R)
            if ev["sg"] is not None:
                out["sg"][m] = ev["sg"]
        return out
