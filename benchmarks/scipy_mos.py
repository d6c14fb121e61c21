"""Baseline 2 (and the tight reference): SciPy ``solve_ivp`` with a method-of-steps history.

A stand-in for the seed thesis's MATLAB ODE45 pipeline. The state is
``y = (θ0, ⟨Θ⟩_(1), …, ⟨Θ⟩_(n))`` (2-vectors); the hole direction Θ0 is algebraic in
``y`` (BHA statics with the closed-form contact of one non-ideal stabilizer) and

``dθ0/dξ = −R(ς) m0/(ηΠε)``,  ``d⟨Θ⟩_(k)/dξ = (Θ0(ξ − s̃_{k−1}) − Θ0(ξ − s̃_k))/λ_(k)``,

with the delayed Θ0 recomputed from the dense output of earlier intervals. Intervals
end at the breakpoints of the RSS step (``step_at + k·s̃_1``, so the history a
delayed argument reads is one smooth piece) and are never longer than the shortest
lag.

With ``events=True`` (the tight reference) contact switches (``|q| = R̃*``, where the
contact force has a kink) are located as ``solve_ivp`` events; each switch restarts
the integration there and adds breakpoints at its delayed images (switch + s̃_k, a
few generations deep), so every kink of the solution falls on an interval end.
"""

from __future__ import annotations

import bisect
import heapq
import math

import numpy as np
from scipy.integrate import solve_ivp

from ._npmodel import Case, Statics, contact_single

__all__ = ["solve_mos"]


class _Rhs:
    def __init__(self, case: Case):
        self.case = case
        self.st = Statics(case)
        if self.st.m > 1:
            raise ValueError("the SciPy baseline covers at most one non-ideal stabilizer")
        self.c = float(self.st.C[0, 0]) if self.st.m else 0.0
        self.R = float(case.clearance) if self.st.m else 0.0
        self.n = self.st.n
        self.lags = np.cumsum(case.segments)

    def free_offset(self, y, rss):
        theta = y[:2]
        chords = y[2:].reshape(self.n, 2)
        g = chords - theta[None, :]
        load = np.array([-self.case.weight * math.sin(chords[0, 0]), 0.0])
        return g, load

    def outputs(self, y, rss):
        """Θ0, dθ0/dξ, contact force and the switch function |q|² − R² at state y."""
        st = self.st
        g, load = self.free_offset(y, rss)
        if st.m:
            _, _, q = st(g, rss, load, np.zeros((1, 2)))
            F1 = contact_single(q[0], self.c, 0.0, self.R)
            sw = q[0, 0] ** 2 + q[0, 1] ** 2 - self.R**2
        else:
            F1, sw = np.zeros(2), 1.0
        F0, m0, _ = st(g, rss, load, F1[None, :])
        return st.hole(y[:2], F0), st.bit_rate(m0), F1, sw


def _rss_breakpoints(case: Case, length: float, lag: float) -> list:
    pts = {0.0, float(length)}
    k = 0
    while case.step_at + k * lag <= length:
        if case.step_at + k * lag >= 0:
            pts.add(float(case.step_at + k * lag))
        k += 1
    return sorted(pts)


def solve_mos(case: Case, length: float, sample_xi=None, *, method="RK45", rtol=1e-10, atol=1e-12,
              events=False, event_depth=4) -> dict:
    """Θ0 and θ0 at `sample_xi` (right limits; default: ξ = 0, 0.1, …, length).

    Returns a dict with ``xi``, ``hole`` (T, 2), ``bit`` (T, 2), ``contact`` (T, 2),
    ``nfev``, ``intervals`` and ``switches`` (located contact switches, events only).
    """
    model = _Rhs(case)
    n = model.n
    lags = model.lags
    lag_min = float(lags[0])
    zero = np.zeros(2)
    starts: list = []
    pieces: list = []      # (a, b, force, OdeSolution)

    def hole_at(x, upper):
        """Delayed Θ0; at the upper end of a delayed window take the left limit (the RSS
        force jumps there), elsewhere the right limit."""
        if x < 0.0 or (upper and x <= 0.0):
            return zero     # straight vertical history
        j = max(0, (bisect.bisect_left(starts, x) if upper else bisect.bisect_right(starts, x)) - 1)
        a, b, F, sol = pieces[j]
        return model.outputs(sol(min(max(x, a), b)), F)[0]

    heap = _rss_breakpoints(case, length, lag_min)
    heapq.heapify(heap)
    y0 = np.zeros(2 + 2 * n)
    a = 0.0
    nfev = 0
    switches = []
    depth = {}            # breakpoint → generation of a switch-born kink (switch = 0)
    direction = 0.0
    while a < length - 1e-12:
        while heap and heap[0] <= a + 1e-12:
            heapq.heappop(heap)
        b = min(heap[0] if heap else length, a + lag_min, length)
        F = case.force_at(0.5 * (a + b))

        def rhs(x, y, F=F, b=b):
            Th0, dth, _, _ = model.outputs(y, F)
            d = [Th0] + [hole_at(x - lag, x >= b - 1e-13) for lag in lags]
            out = np.empty(2 + 2 * n)
            out[:2] = dth
            for k in range(n):
                out[2 + 2 * k: 4 + 2 * k] = (d[k] - d[k + 1]) / case.segments[k]
            return out

        kw = {}
        locate = events and model.R > 0   # an ideal stabilizer (R̃* = 0) never switches
        if locate:
            def switch(x, y, F=F):
                return model.outputs(y, F)[3]
            switch.terminal = True
            switch.direction = direction
            kw["events"] = switch
        res = solve_ivp(rhs, (a, b), y0, method=method, rtol=rtol, atol=atol, dense_output=True, **kw)
        if locate and res.status == 1 and res.t[-1] <= a + 1e-12:
            # a grazing "switch" at the interval start: step over it without locating
            res = solve_ivp(rhs, (a, b), y0, method=method, rtol=rtol, atol=atol, dense_output=True)
        if not res.success:
            raise RuntimeError(f"solve_ivp failed on [{a}, {b}]: {res.message}")
        nfev += res.nfev
        end = float(res.t[-1])
        if locate and res.status == 1:
            # a contact switch: restart here; its delayed images become breakpoints
            ts = end
            switches.append(ts)
            before = ts - 1e-9 if ts - 1e-9 > a else 0.5 * (a + ts)
            direction = float(np.sign(model.outputs(res.sol(before), F)[3]))  # next crossing goes back
            _push_images(heap, depth, ts, lags, length, 1, event_depth)
        elif round(end, 12) in depth:
            _push_images(heap, depth, end, lags, length, depth[round(end, 12)] + 1, event_depth)
        pieces.append((a, end, F, res.sol))
        starts.append(a)
        y0 = res.y[:, -1].copy()
        a = end

    xs = np.round(np.arange(0.0, length + 1e-9, 0.1), 12) if sample_xi is None else np.asarray(sample_xi, float)
    hole = np.empty((xs.size, 2))
    bit = np.empty((xs.size, 2))
    contact = np.empty((xs.size, 2))
    for i, x in enumerate(xs):
        j = max(0, bisect.bisect_right(starts, x) - 1)
        a0, b0, F, sol = pieces[j]
        y = sol(min(max(x, a0), b0))
        Th, _, F1, _ = model.outputs(y, case.force_at(x))
        hole[i], bit[i], contact[i] = Th, y[:2], F1
    return dict(xi=xs, hole=hole, bit=bit, contact=contact, nfev=nfev, intervals=len(pieces),
                switches=switches)


def _push_images(heap, depth, t, lags, length, gen, max_gen):
    """Breakpoints at the delayed images of a kink at ``t`` (generation `gen`)."""
    if gen > max_gen:
        return
    for lag in lags:
        x = t + float(lag)
        if x < length - 1e-12:
            key = round(x, 12)
            if key not in depth:
                depth[key] = gen
                heapq.heappush(heap, x)
