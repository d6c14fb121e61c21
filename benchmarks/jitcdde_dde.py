"""Baseline 3: jitcdde (adaptive Bogacki–Shampine DDE solver, right-hand side compiled to C).

jitcdde's delayed terms must be states, but the model's delayed quantity, the hole
direction Θ0, is algebraic (BHA statics). So the DDE is written for
``(θ0, Y)`` with ``Y(ξ) = ∫_0^ξ Θ0`` (``Y' = Θ0``): the chord means are
``⟨Θ⟩_(k) = (Y(ξ − s̃_{k−1}) − Y(ξ − s̃_k))/λ_(k)``, so only ``Y`` is delayed and
the RSS force is needed at the current ξ only. The scenario starts from rest (vertical
hole, zero force until the step), so the integration starts at the RSS step with a
zero past; the jump of ``Y'`` there is handled with ``adjust_diff``; later kinks
(delayed images of the step, contact switches) are left to the step-size control.

Contact: with ``q`` the free offset of the non-ideal stabilizer (linear in the state)
and ``c`` its compliance, the closed form is ``F = −(q/c)·max(0, 1 − R̃*/|q|)`` — a
symengine ``Max``, which jitcdde compiles to C like any other expression (the kink at
``|q| = R̃*`` is left to the step-size control). For ``R̃* = 0`` (ideal contact) the
system is linear, ``F = −q/c``. ηΠ and R̃* are control parameters, so one compiled
module serves a whole sweep.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ._npmodel import Case, Statics

__all__ = ["available", "JitcddeModel"]


def available() -> bool:
    try:
        import jitcdde  # noqa: F401
        import symengine  # noqa: F401
    except ImportError:
        return False
    return True


class JitcddeModel:
    """Compiled DDE of `case` (geometry, Δ, ε, walk, flip, weight, force fixed;
    ηΠ and R̃* are control parameters). `ideal=True` builds the linear R̃* = 0 system."""

    def __init__(self, case: Case, ideal: bool, rtol=1e-6, atol=1e-9):
        import symengine as se
        from jitcdde import jitcdde, t, y

        self.case = case
        self.ideal = ideal
        st = Statics(case.replace(eta_pi=1.0))      # η-free coefficients; η is a symbol below
        if st.m != 1:
            raise ValueError("the jitcdde baseline covers one non-ideal stabilizer")
        self.st = st
        eta, R = se.Symbol("eta_pi"), se.Symbol("clearance")
        self.pars = (eta, R)
        seg = list(case.segments)
        lags = [0.0] + [float(x) for x in np.cumsum(seg)]

        def Y(p, lag):
            return y(2 + p) if lag == 0.0 else y(2 + p, t - lag)

        chords = [[(Y(p, lags[k]) - Y(p, lags[k + 1])) / seg[k] for p in (0, 1)] for k in range(len(seg))]
        theta = [y(0), y(1)]
        g = [[chords[k][p] - theta[p] for p in (0, 1)] for k in range(len(seg))]
        F = [float(v) for v in case.force]
        load = [-case.weight * se.sin(chords[0][0]), 0]
        S = [sum(seg[k] * g[k][p] for k in range(len(seg))) for p in (0, 1)]
        q = [sum(st.lower[0, k] * g[k][p] for k in range(len(seg))) + st.shape[0] * S[p]
             + st.d_rss[0] * F[p] + st.d_q[0] * load[p] for p in (0, 1)]
        c = float(st.C[0, 0])
        if ideal:
            fc = [-q[p] / c for p in (0, 1)]
        else:
            qn = se.sqrt(q[0] ** 2 + q[1] ** 2)
            share = se.Max(0, 1 - R / qn)
            fc = [-q[p] / c * share for p in (0, 1)]
        F0 = [st.F0_S * S[p] + st.F0_rss * F[p] + st.F0_c[0] * fc[p] + st.F0_q * load[p] for p in (0, 1)]
        m0 = [st.m0_S * S[p] + st.m0_rss * F[p] + st.m0_c[0] * fc[p] + st.m0_q * load[p] for p in (0, 1)]
        Rw, Rf = st.Rw, st.Rf
        hole = [theta[p] - (Rw[p, 0] * F0[0] + Rw[p, 1] * F0[1]) / eta for p in (0, 1)]
        rate = [-(Rf[p, 0] * m0[0] + Rf[p, 1] * m0[1]) / (eta * case.epsilon) for p in (0, 1)]
        delays = [x for x in lags if x > 0]
        self.dde = jitcdde(rate + hole, control_pars=list(self.pars), delays=delays,
                           max_delay=max(delays), verbose=False)
        self.rtol, self.atol = rtol, atol
        self.compile_s = None

    def compile(self):
        import contextlib
        import tempfile

        t0 = time.perf_counter()
        # jitcdde builds with setuptools in the working directory: do it in an empty one
        # (the repository root holds a pyproject.toml that setuptools would pick up)
        with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp) if hasattr(contextlib, "chdir") \
                else _chdir(tmp):
            self.dde.compile_C(simplify=False, omp=False, verbose=False)
        self.compile_s = time.perf_counter() - t0
        return self.compile_s

    def solve(self, length: float, eta_pi=None, clearance=None, sample_xi=None, rtol=None, atol=None) -> dict:
        """Θ0 and θ0 at `sample_xi` (default ξ = 0, 0.1, …, length; must include every
        ξ − s̃_k of its points, which the default grid does for integer positions)."""
        case = self.case
        eta = case.eta_pi if eta_pi is None else float(eta_pi)
        R = 0.0 if self.ideal else (case.clearance if clearance is None else float(clearance))
        if self.compile_s is None:
            self.compile()
        d = self.dde
        t0 = float(case.step_at)
        d.purge_past()
        d.constant_past(np.zeros(4), time=t0)
        d.set_parameters(eta, R)
        d.set_integration_parameters(rtol=self.rtol if rtol is None else rtol,
                                     atol=self.atol if atol is None else atol,
                                     first_step=1e-3, max_step=0.1)
        d.adjust_diff()                 # Y' = Θ0 jumps at t0 (the RSS step)
        xs = np.round(np.arange(0.0, length + 1e-9, 0.1), 12) if sample_xi is None else np.asarray(sample_xi, float)
        states = np.zeros((xs.size, 4))
        for i, x in enumerate(xs):
            if x > t0:
                states[i] = d.integrate(x)
        return self._outputs(xs, states, eta, R)

    def _outputs(self, xs, states, eta, R):
        """Θ0 from (θ0, Y) at the samples, with the chords from the sampled Y."""
        from ._npmodel import contact_single

        case = self.case
        st = Statics(case.replace(eta_pi=eta))
        lags = [0.0] + [float(x) for x in np.cumsum(case.segments)]
        index = {round(x, 9): i for i, x in enumerate(xs)}

        def Y_at(x):
            if x <= case.step_at:
                return np.zeros(2)
            return states[index[round(x, 9)], 2:]

        hole = np.zeros((xs.size, 2))
        c = float(st.C[0, 0])
        for i, x in enumerate(xs):
            if x < case.step_at:
                continue
            theta = states[i, :2]
            chords = np.array([(Y_at(x - lags[k]) - Y_at(x - lags[k + 1])) / case.segments[k]
                               for k in range(len(case.segments))])
            g = chords - theta[None, :]
            load = np.array([-case.weight * math.sin(chords[0, 0]), 0.0])
            F = case.force_at(x)
            _, _, q = st(g, F, load, np.zeros((1, 2)))
            fc = contact_single(q[0], c, 0.0, R)
            F0, _, _ = st(g, F, load, fc[None, :])
            hole[i] = st.hole(theta, F0)
        return dict(xi=xs, hole=hole, bit=states[:, :2].copy(), Y=states[:, 2:].copy())


class _chdir:
    """``contextlib.chdir`` for Python < 3.11."""

    def __init__(self, path):
        self.path = path

    def __enter__(self):
        import os

        self.old = os.getcwd()
        os.chdir(self.path)

    def __exit__(self, *exc):
        import os

        os.chdir(self.old)
