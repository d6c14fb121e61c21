"""Baseline 1: the same fixed-step scheme as `bpm_jax`, as a plain NumPy loop over steps.

This is how a researcher would first write the simulator: build the step-invariant
matrices once, then a Python ``for`` loop over grid steps, each doing the L-stable
ESDIRK3(2)4L[2]SA stages (its own tableau, typed from Kennedy & Carpenter (2003) and
checked here against the order conditions and L-stability, not imported) with the
implicit stages solved exactly (closed-form contact with the stage compliance), the
drilled hole in a ring buffer of per-step partial integrals, and the gravity factor
predicted and corrected once per stage. One non-ideal stabilizer (closed form); the
statics and bit law come from `_npmodel` (written from the model, not from bpm_jax's
code). Float64 only; no Kahan summation (not needed in float64).

Reproduces ``bpm.simulate`` to ~1e-13 in float64 (checked by the benchmark runner and
``tests/test_benchmarks_smoke.py``).
"""

from __future__ import annotations

import math

import numpy as np

from ._npmodel import Case, Statics, contact_single

# ESDIRK3(2)4L[2]SA, Kennedy & Carpenter (2003): explicit first stage, diagonal γ,
# stiffly accurate (b = the last row of A)
GAMMA = 1767732205903 / 4055673282236
RK_A = np.array([
    [0.0, 0.0, 0.0, 0.0],
    [GAMMA, GAMMA, 0.0, 0.0],
    [2746238789719 / 10658868560708, -640167445237 / 6845629431997, GAMMA, 0.0],
    [1471266399579 / 7840856788654, -4482444167858 / 7529755066697, 11266239266428 / 11593286722821, GAMMA],
])
RK_C = RK_A.sum(axis=1)


def _check_tableau(A, c):
    """Third order (b = last row), c4 = 1 and L-stable: R(z) → 0 as z → −∞."""
    b = A[-1]
    conditions = (b.sum() - 1, b @ c - 1 / 2, b @ c**2 - 1 / 3, b @ (A @ c) - 1 / 6, c[-1] - 1)
    assert max(abs(x) for x in conditions) < 1e-12, conditions
    z = -1e8
    R = 1 + z * b @ np.linalg.solve(np.eye(4) - z * A, np.ones(4))
    assert abs(R) < 1e-6, R


_check_tableau(RK_A, RK_C)

__all__ = ["simulate_numpy", "per_step_forces"]


def per_step_forces(case: Case, n_steps: int, h: float) -> np.ndarray:
    """Force held over each step ``[ξ_j, ξ_j + h)``: the step average of the RSS step."""
    a = np.arange(n_steps) * h
    frac = np.clip((a + h - case.step_at) / h, 0.0, 1.0)  # share of the step after the break
    return frac[:, None] * np.asarray(case.force, float)[None, :]


class _Scheme:
    def __init__(self, case: Case, steps_per_unit: int):
        st = Statics(case)
        if st.m != 1:
            raise ValueError("the NumPy baseline covers one non-ideal stabilizer (closed-form contact)")
        self.st = st
        self.case = case
        self.h = 1.0 / steps_per_unit
        self.delays = [int(round(s * steps_per_unit)) for s in np.cumsum(case.segments)]
        pos = np.cumsum(case.segments) * steps_per_unit
        if np.any(np.abs(pos - np.round(pos)) > 1e-9):
            raise ValueError("every stabilizer must sit on a grid point")
        self.size = self.delays[-1]
        self.R = float(case.clearance)
        hg = self.h * GAMMA
        self.hg = hg
        z2 = np.zeros(2)
        zc = np.zeros((st.n, 2))
        zf = np.zeros((1, 2))
        # Affine model x' = A x + B F + a_σ σ + e,  δ = Q x + C F + q_σ σ + q0 (x = (θ0, y)).
        # Everything is affine, so unit vectors give the exact coefficients.
        A = np.zeros((4, 4))
        Q = np.zeros((1, 2, 4))
        for k in range(4):
            x = np.zeros(4)
            x[k] = 1.0
            f, d = self.rates(x, zf, 0.0, zc, zc, z2)
            A[:, k] = f
            Q[:, :, k] = d
        B = np.zeros((4, 1, 2))
        for b in range(2):
            fc = np.zeros((1, 2))
            fc[0, b] = 1.0
            f, _ = self.rates(np.zeros(4), fc, 0.0, zc, zc, z2)
            B[:, 0, b] = f
        self.a_sigma, self.q_sigma = self.rates(np.zeros(4), zf, 1.0, zc, zc, z2)
        self.A, self.B, self.Q = A, B, Q
        self.Minv = np.linalg.inv(np.eye(4) - hg * A)
        self.QMinv = Q[0] @ self.Minv  # (2, 4)
        self.B2 = B[:, 0, :]  # (4, 2)
        c = float(st.C[0, 0])
        C_static = c * np.eye(2)
        C_stage = C_static + hg * self.QMinv @ self.B2
        # blocks of the form a I + b J
        self.cs = (c, 0.0)
        self.cg = (0.5 * (C_stage[0, 0] + C_stage[1, 1]), 0.5 * (C_stage[1, 0] - C_stage[0, 1]))

    def rates(self, x, fc, sigma, chords0, trail, rss):
        """Rates (dθ0/dξ, Θ0) at x = (θ0, y) and the stabilizer offset δ (1, 2)."""
        st = self.st
        theta, y = x[:2], x[2:]
        lead = np.vstack([y[None, :], trail[:-1]])
        chords = chords0 + (lead - trail) / st.seg[:, None]
        g = chords - theta[None, :]
        load = np.array([-self.case.weight * sigma, 0.0])
        F0, m0, delta = st(g, rss, load, fc)
        return np.concatenate([st.bit_rate(m0), st.hole(theta, F0)]), delta

    def offsets(self, chords0, trail, sigma, rss):
        f, d = self.rates(np.zeros(4), np.zeros((1, 2)), 0.0, chords0, trail, rss)
        return f + self.a_sigma * sigma, d[0] + self.q_sigma[0] * sigma

    def observe(self, theta, chords0, rss):
        st = self.st
        zc = np.zeros_like(chords0)
        x1 = np.concatenate([theta, np.zeros(2)])
        sigma1 = math.sin(chords0[0, 0])
        e1, q01 = self.offsets(chords0, zc, sigma1, rss)
        q1 = self.Q[0] @ x1 + q01
        F1 = contact_single(q1, *self.cs, self.R)
        g = chords0 - theta[None, :]
        F0, _, _ = st(g, rss, np.array([-self.case.weight * sigma1, 0.0]), F1[None, :])
        return st.hole(theta, F0), F1, x1, sigma1, e1, q01, q1


def simulate_numpy(case: Case, length: float, steps_per_unit: int = 50) -> dict:
    """Hole direction Θ0, bit direction θ0 and contact force at the ``N + 1`` grid points."""
    sc = _Scheme(case, steps_per_unit)
    h, hg = sc.h, sc.hg
    N = int(round(length * steps_per_unit))
    forces = per_step_forces(case, N, h)
    n = sc.st.n
    seg = sc.st.seg
    theta = np.zeros(2)                      # vertical, straight start
    chords = np.zeros((n, 2))
    buf = np.zeros((sc.size, 3, 2))          # ring buffer: straight vertical hole before ξ = 0
    hole = np.empty((N + 1, 2))
    bit = np.empty((N + 1, 2))
    contact = np.empty((N + 1, 2))
    A, Minv, QMinv, B2 = sc.A, sc.Minv, sc.QMinv, sc.B2
    for j in range(N):
        rss = forces[j]
        rows = np.stack([buf[(j - d) % sc.size] for d in sc.delays])   # (n, 3, 2)
        Theta0, F1, x1, sigma1, e1, q01, q1 = sc.observe(theta, chords, rss)
        hole[j], bit[j], contact[j] = Theta0, theta, F1
        Ax1 = A @ x1
        ks = [e1 + Ax1 + B2 @ F1]
        ds = [np.zeros(4)]
        for i in (1, 2, 3):
            trail = rows[:, i - 1, :]
            w = h * sum(RK_A[i, k] * ks[k] for k in range(i))
            y_pred = RK_C[i] * h * ks[0][2:]
            sigma = math.sin(chords[0, 0] + y_pred[0] - trail[0, 0])
            for _ in range(2):               # gravity factor: predict, then correct once
                e, q0 = sc.offsets(chords, trail, sigma, rss)
                rhs = w + hg * (Ax1 + e)
                qh = q1 - q01 + q0 + QMinv @ rhs
                F = contact_single(qh, *sc.cg, sc.R)
                d = Minv @ (rhs + hg * B2 @ F)
                sigma = math.sin(chords[0, 0] + d[2] - trail[0, 0])
            ks.append(e + Ax1 + A @ d + B2 @ F)
            ds.append(d)
        y_end = ds[3][2:]
        whole = rows[:, 2, :]
        lead = np.vstack([y_end[None, :], whole[:-1]])
        theta = theta + ds[3][:2]
        chords = chords + (lead - whole) / seg[:, None]
        buf[j % sc.size] = np.stack([ds[1][2:], ds[2][2:], y_end])
    Theta0, F1, *_ = sc.observe(theta, chords, forces[-1])
    hole[N], bit[N], contact[N] = Theta0, theta, F1
    return dict(xi=np.arange(N + 1) * h, hole=hole, bit=bit, contact=contact)
