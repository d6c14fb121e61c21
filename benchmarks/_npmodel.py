"""Model D in plain NumPy for the baselines (BHA statics, bit law, one-stabilizer contact).

Written from the model as stated in README.md ("BHA statics", "Bit/rock law", "Contact"),
not from `bpm_jax`'s code; only `contact_compliance` (a static NumPy helper) is shared.
Everything here is ordinary float64 NumPy on small arrays, the way a researcher would first
write it. Lateral quantities are 2-vectors (plane 2, plane 3).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from bpm_jax._bha import contact_compliance

__all__ = ["Case", "rot", "Statics", "contact_single", "BENCHMARK"]


def rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


@dataclasses.dataclass(frozen=True)
class Case:
    """One scenario: parameters (as floats) plus a single RSS step ``force`` from ``step_at``."""

    segments: tuple = (1.0, 1.0)
    rss_position: float = 1.0 / 6.0
    eta_pi: float = 0.2
    epsilon: float = 0.1
    walk: float = 0.0
    flip: float = 0.0
    weight: float = 2.45e-3
    clearance: float = 1e-2
    step_at: float = 1.0
    force: tuple = (2e-2, 0.0)

    def replace(self, **kw) -> Case:
        return dataclasses.replace(self, **kw)

    def params(self, dtype=None):
        """The same case as a `bpm_jax.Params` (leaves cast to `dtype` when given)."""
        import jax.numpy as jnp

        import bpm_jax as bpm

        cast = (lambda v: v) if dtype is None else (lambda v: jnp.asarray(v, dtype=dtype))
        m = len(self.segments) - 1
        return bpm.Params(segments=tuple(self.segments), rss_position=cast(self.rss_position),
                          eta_pi=cast(self.eta_pi), epsilon=cast(self.epsilon), walk=cast(self.walk),
                          flip=cast(self.flip), weight=cast(self.weight),
                          clearance=cast(self.clearance) if m else ())

    def rss(self, dtype=None):
        import jax.numpy as jnp

        import bpm_jax as bpm

        r = bpm.rss_step(self.step_at, self.force)
        if dtype is not None:
            r = bpm.RssSchedule(jnp.asarray(r.breaks, dtype), jnp.asarray(r.forces, dtype))
        return r

    def force_at(self, xi: float) -> np.ndarray:
        return np.asarray(self.force, float) if xi >= self.step_at else np.zeros(2)


#: The benchmark scenario of the issue: λ = (1, 1), Δ = 1/6, ηΠ = 0.2, ε = 0.1,
#: w̃ = 2.45e-3, R̃* = 1e-2, RSS step 2e-2 at ξ = 1 (the stabilizer touches the wall).
BENCHMARK = Case()


class Statics:
    """Affine BHA statics of the Euler–Bernoulli beam bit → last (ideal) stabilizer.

    ``u(s) = g_1 s + S (s³ − 3λs²)/(2λ³) + Σ_j G(s, a_j) f_j + W(s) q``, F0 = u'''(0)/3,
    m0 = u''(0)/3, δ_i = u(s̃_i) − c_i (README, "BHA statics").
    """

    def __init__(self, case: Case):
        self.case = case
        seg = np.asarray(case.segments, float)
        self.seg = seg
        self.n = len(seg)
        self.m = self.n - 1
        s = np.cumsum(seg)
        lam = float(s[-1])
        self.lam = lam
        si = s[:-1]
        D = float(case.rss_position)

        def reac(a):  # share of a unit force at a carried by the pin at λ
            return a**2 * (3 * lam - a) / (2 * lam**3)

        def green(x, a):
            lo, hi = min(x, a), max(x, a)
            return 0.5 * lo**2 * (3 * hi - lo) - reac(a) * 0.5 * x**2 * (3 * lam - x)

        # F0 = S/λ³ + (r(Δ) − 1) F_rss + Σ (r(a_j) − 1) f_j − (5λ/8) q
        self.F0_S = 1 / lam**3
        self.F0_rss = reac(D) - 1
        self.F0_c = reac(si) - 1
        self.F0_q = -5 * lam / 8
        # m0 = −S/λ² + (Δ − λ r(Δ)) F_rss + Σ (a_j − λ r(a_j)) f_j + (λ²/8) q
        self.m0_S = -1 / lam**2
        self.m0_rss = D - lam * reac(D)
        self.m0_c = si - lam * reac(si)
        self.m0_q = lam**2 / 8
        # δ_i = Σ_{k≤i} λ_k g_k + shape_i S + G(s̃_i, Δ) F_rss + W(s̃_i) q + Σ_j C_ij f_j
        self.lower = np.tril(np.ones((self.m, self.n))) * seg[None, :]
        self.shape = (si**3 - 3 * lam * si**2) / (2 * lam**3)
        self.d_rss = np.array([green(x, D) for x in si])
        self.d_q = si**2 * (3 * lam**2 - 5 * lam * si + 2 * si**2) / 16
        self.C = contact_compliance(case.segments) if self.m else np.zeros((0, 0))
        self.Rw = rot(case.walk)
        self.Rf = rot(case.flip)
        self.eta_pi = float(case.eta_pi)
        self.pichi = float(case.eta_pi) * float(case.epsilon)

    def __call__(self, g, rss, q, fc):
        """g (n, 2), rss (2,), uniform load q (2,), contact forces fc (m, 2) →
        (F0, m0, δ (m, 2))."""
        S = self.seg @ g
        F0 = self.F0_S * S + self.F0_rss * rss + self.F0_c @ fc + self.F0_q * q
        m0 = self.m0_S * S + self.m0_rss * rss + self.m0_c @ fc + self.m0_q * q
        delta = (self.lower @ g + self.shape[:, None] * S + self.d_rss[:, None] * rss
                 + self.d_q[:, None] * q + self.C @ fc)
        return F0, m0, delta

    def hole(self, theta, F0):
        """Θ0 = θ0 − R(ϖ) F0 / ηΠ."""
        return theta - self.Rw @ F0 / self.eta_pi

    def bit_rate(self, m0):
        """dθ0/dξ = −R(ς) m0 / (ηΠ ε)."""
        return -self.Rf @ m0 / self.pichi


def contact_single(q, a, b, R):
    """One stabilizer, ``δ = q + (a I + b J) F``: F = 0 if |q| ≤ R, else on the wall.

    On the wall δ = R e, F = −Λ e with |R + cΛ| = |q| (c = a + ib):
    Λ = d / (aR + sqrt(a²R² + |c|² d)), d = |q|² − R², e = q / (R + cΛ) (complex).
    """
    d = q[0] * q[0] + q[1] * q[1] - R * R
    if d <= 0:
        return np.zeros(2)
    lam = d / (a * R + math.sqrt(a * a * R * R + (a * a + b * b) * d))
    w = complex(R + a * lam, b * lam)
    e = complex(q[0], q[1]) / w
    return np.array([-lam * e.real, -lam * e.imag])
