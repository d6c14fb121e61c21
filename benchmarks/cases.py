"""Benchmark cases. Each takes the run `Context` and appends rows, targets and checks.

All cases use the issue's benchmark scenario (`_npmodel.BENCHMARK`): λ = (1, 1),
Δ = 1/6, ηΠ = 0.2, ε = 0.1, w̃ = 2.45e-3, one non-ideal stabilizer with R̃* = 1e-2,
RSS step 2e-2 (plane 2) at ξ = 1, vertical straight start; "ideal" is the same with
R̃* = 0. bpm_jax runs at steps_per_unit = 50 (its default) unless a row says otherwise.
"""

from __future__ import annotations

import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import bpm_jax as bpm

from . import jitcdde_dde
from ._npmodel import BENCHMARK, Case
from ._timing import time_jax, time_py
from .numpy_loop import simulate_numpy
from .scipy_mos import solve_mos

SPU = 50            # bpm_jax's default grid, the one the targets are stated for
SAMPLE = 0.2        # errors are max |ΔΘ0| over samples every 0.2 ℓ1 (all grids hit them)
IDEAL = BENCHMARK.replace(clearance=0.0)

CASES = {}


def case(name):
    def deco(fn):
        CASES[name] = fn
        return fn
    return deco


def samples(length):
    return np.round(np.arange(0.0, length + 1e-9, SAMPLE), 12)


def max_err(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))))


class Context:
    """Run configuration plus everything the cases produce."""

    def __init__(self, quick=False, float32=False, out=None):
        self.quick = quick
        self.float32 = float32
        self.dtype = jnp.float32 if float32 else jnp.float64
        self.dname = "float32" if float32 else "float64"
        self.out = out
        self.rows, self.targets, self.checks, self.notes = [], [], [], []
        self.wp = {}
        self._refs = {}
        self._errs = {}
        self._jit = {}
        self.long_refs = {}
        self.min_total = 0.2 if quick else 1.0
        self.wp_length = 4.0 if quick else 10.0

    # -- rows ----------------------------------------------------------------------------
    def row(self, case, method, setting="", seconds=None, compile_s=None, error=None, throughput=None,
            unit="", ratio=None, repeats=None, note="", dtype=None):
        r = dict(case=case, method=method, setting=setting, dtype=dtype or (self.dname if method.startswith("bpm")
                                                                             else "float64"),
                 seconds=seconds, compile_s=compile_s, error=error, throughput=throughput, unit=unit,
                 ratio=ratio, repeats=repeats, note=note)
        self.rows.append(r)
        print(_fmt_row(r), flush=True)
        return r

    def target(self, name, measured, goal, unit, kind=">=", note=""):
        """`kind` ">=": pass if measured ≥ goal, "<=": pass if measured ≤ goal."""
        if measured is None or not np.isfinite(measured):
            factor, ok = None, False
        elif kind == ">=":
            factor, ok = measured / goal, measured >= goal
        else:
            factor, ok = goal / measured, measured <= goal
        t = dict(name=name, measured=measured, goal=goal, unit=unit, kind=kind, passed=bool(ok), factor=factor,
                 note=note, quick=self.quick)
        self.targets.append(t)
        print(f"  target {name}: {measured:.3g} {unit} (goal {kind} {goal:g}) "
              f"{'PASS' if ok else 'MISS'} ×{factor:.2f}" if factor else f"  target {name}: n/a", flush=True)
        return t

    def check(self, name, value, tol, note=""):
        ok = value is not None and value <= tol
        self.checks.append(dict(name=name, value=value, tol=tol, passed=bool(ok), note=note))
        print(f"  check {name}: {value:.3g} (≤ {tol:g}) {'OK' if ok else 'FAIL'}", flush=True)

    # -- shared, memoized results --------------------------------------------------------
    def reference(self, c: Case, length):
        """Tight reference: SciPy DOP853, rtol 1e-12, contact switches located."""
        key = (c, float(length))
        if key not in self._refs:
            t0 = time.perf_counter()
            self._refs[key] = solve_mos(c, length, samples(length), method="DOP853", rtol=1e-12, atol=1e-14,
                                        events=True)
            self._refs[key]["seconds"] = time.perf_counter() - t0
        return self._refs[key]

    def long_reference(self, c: Case, length):
        """Float64 bpm_jax at spu = 400 (samples), for runs too long for SciPy. A float32
        run gets it from its float64 parent (file named by ``--long-ref``)."""
        key = (c, float(length))
        if key in self.long_refs:
            return self.long_refs[key]
        if self.float32:
            return None
        self.long_refs[key] = self.bpm_timed(c, length, 400)["hole"]
        return self.long_refs[key]

    def bpm_fn(self, c: Case, length, spu):
        """Jitted ``eta → hole_direction`` of the scenario (ηΠ traced so nothing folds)."""
        key = (c, float(length), int(spu))
        if key not in self._jit:
            p0, rss = c.params(), c.rss()

            def f(eta):
                return bpm.simulate(p0.replace(eta_pi=eta), rss, length, spu).hole_direction

            self._jit[key] = f
        return self._jit[key]

    def bpm_timed(self, c: Case, length, spu):
        key = ("bpm", c, float(length), int(spu))
        if key not in self._errs:
            f = self.bpm_fn(c, length, spu)
            t = time_jax(f, jnp.asarray(c.eta_pi, self.dtype), min_total=self.min_total)
            H = np.asarray(t.pop("value"), dtype=float)
            t["hole"] = H[np.round(samples(length) * spu).astype(int)]
            self._errs[key] = t
        return self._errs[key]

    def scipy_run(self, c: Case, length, rtol, method="RK45"):
        key = ("scipy", c, float(length), rtol, method)
        if key not in self._errs:
            t = time_py(lambda: solve_mos(c, length, samples(length), method=method, rtol=rtol, atol=rtol * 1e-2),
                        min_total=self.min_total, min_repeats=1 if length > 50 else 3, warmup=False)
            t["hole"] = t.pop("value")["hole"]
            self._errs[key] = t
        return self._errs[key]

    def jitcdde_model(self, c: Case, ideal: bool):
        key = ("jitcdde-model", c, ideal)
        if key not in self._jit:
            m = jitcdde_dde.JitcddeModel(c, ideal=ideal)
            m.compile()
            self._jit[key] = m
        return self._jit[key]

    def jitcdde_run(self, c: Case, length, rtol):
        ideal = c.clearance == 0
        key = ("jitcdde", c, float(length), rtol)
        if key not in self._errs:
            m = self.jitcdde_model(c, ideal)
            t = time_py(lambda: m.solve(length, sample_xi=samples(length), rtol=rtol, atol=rtol * 1e-2),
                        min_total=self.min_total, min_repeats=1 if length > 50 else 3)
            t["hole"] = t.pop("value")["hole"]
            self._errs[key] = t
        return self._errs[key]

    def matched(self, method, c: Case):
        """Loosest tolerance of `method` whose error on the ξ = wp_length scenario is at
        most bpm_jax's at steps_per_unit = 50 (equal accuracy). Returns (rtol, error)."""
        key = ("matched", method, c)
        if key in self._errs:
            return self._errs[key]
        L = self.wp_length
        ref = self.reference(c, L)["hole"]
        goal = max_err(self.bpm_timed(c, L, SPU)["hole"], ref)
        best = None
        for rtol in TOLERANCES:
            run = self.scipy_run(c, L, rtol) if method == "scipy" else self.jitcdde_run(c, L, rtol)
            e = max_err(run["hole"], ref)
            best = (rtol, e)
            if e <= goal:
                break
        self._errs[key] = best
        return best


TOLERANCES = (1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6, 3e-7, 1e-7, 3e-8, 1e-8, 1e-9, 1e-10)


def _fmt(x, spec=".3g"):
    return "" if x is None else format(x, spec)


def _fmt_row(r):
    return (f"  {r['case']} | {r['method']} {r['setting']} [{r['dtype']}] | t={_fmt(r['seconds'])} s "
            f"compile={_fmt(r['compile_s'])} | err={_fmt(r['error'])} | {_fmt(r['throughput'])} {r['unit']} "
            f"| ratio={_fmt(r['ratio'])}")


def _bpm_err_row(ctx, c, L, spu, case_name, ref_hole=None):
    t = ctx.bpm_timed(c, L, spu)
    err = None if ref_hole is None else max_err(t["hole"], ref_hole)
    n = int(round(L * spu))
    return ctx.row(case_name, "bpm_jax", f"spu={spu}", seconds=t["seconds"], compile_s=t["compile_s"], error=err,
                   throughput=n / t["seconds"], unit="steps/s", repeats=t["repeats"]), t


# ---------------------------------------------------------------------------------------
@case("equality")
def equality(ctx: Context):
    """The NumPy loop is the same scheme (≈ 1e-13 vs bpm), the reference agrees with itself,
    and jitcdde at tight tolerance solves the same model."""
    if ctx.float32:
        return
    L = 4.0 if ctx.quick else 40.0
    c = BENCHMARK
    tr = bpm.simulate(c.params(), c.rss(), L, SPU)
    r = simulate_numpy(c, L, SPU)
    ctx.check(f"NumPy loop vs bpm.simulate, Θ0, ξ = {L:g}, spu = {SPU}",
              max_err(tr.hole_direction, r["hole"]), 1e-10)
    ctx.check(f"NumPy loop vs bpm.simulate, θ0, ξ = {L:g}", max_err(tr.bit_direction, r["bit"]), 1e-10)
    ctx.check(f"NumPy loop vs bpm.simulate, contact force, ξ = {L:g}",
              max_err(np.asarray(tr.contact_force)[:, 0], r["contact"]), 1e-10)
    Lr = 3.0 if ctx.quick else 10.0
    ref = ctx.reference(c, Lr)
    tighter = solve_mos(c, Lr, samples(Lr), method="DOP853", rtol=1e-13, atol=1e-15, events=True)
    ctx.check(f"reference (DOP853 1e-12, switches located) vs 1e-13, ξ = {Lr:g}",
              max_err(ref["hole"], tighter["hole"]), 1e-9)
    trr = bpm.simulate(c.params(), c.rss(), Lr, 400)
    ctx.check(f"bpm spu=400 vs reference, ξ = {Lr:g} (un-located switch: ~1e-8)",
              max_err(np.asarray(trr.hole_direction)[np.round(samples(Lr) * 400).astype(int)], ref["hole"]), 1e-6)
    if jitcdde_dde.available():
        for cc, label in ((c, "non-ideal"), (IDEAL, "ideal")):
            m = ctx.jitcdde_model(cc, cc.clearance == 0)
            out = m.solve(Lr, sample_xi=samples(Lr), rtol=1e-9, atol=1e-11)
            ctx.check(f"jitcdde rtol=1e-9 vs reference, {label}, ξ = {Lr:g}",
                      max_err(out["hole"], ctx.reference(cc, Lr)["hole"]), 1e-6)


# ---------------------------------------------------------------------------------------
@case("work_precision")
def work_precision(ctx: Context):
    """Error vs time at ξ = 10 for every method, non-ideal and ideal contact; a PNG."""
    L = ctx.wp_length
    spus = (25, 50) if ctx.quick else (25, 50, 100, 200, 400)
    tols = (1e-4, 1e-6) if ctx.quick else (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
    np_spus = (25,) if ctx.quick else (25, 50, 100)
    name = f"work-precision ξ = {L:g}"
    for c, label in ((BENCHMARK, "non-ideal"), (IDEAL, "ideal")):
        ref = ctx.reference(c, L)["hole"]
        data = ctx.wp.setdefault(label, {})
        for spu in spus:
            t = ctx.bpm_timed(c, L, spu)
            e = max_err(t["hole"], ref)
            data.setdefault(f"bpm_jax ({ctx.dname})", []).append((t["seconds"], e, f"spu={spu}"))
            ctx.row(f"{name}, {label}", "bpm_jax", f"spu={spu}", seconds=t["seconds"], compile_s=t["compile_s"],
                    error=e, throughput=L * spu / t["seconds"], unit="steps/s", repeats=t["repeats"])
        if ctx.float32:
            continue
        for spu in np_spus:
            t = time_py(lambda: simulate_numpy(c, L, spu), min_total=ctx.min_total, warmup=False)
            H = t["value"]["hole"][np.round(samples(L) * spu).astype(int)]
            e = max_err(H, ref)
            data.setdefault("NumPy loop (same scheme)", []).append((t["seconds"], e, f"spu={spu}"))
            ctx.row(f"{name}, {label}", "NumPy loop", f"spu={spu}", seconds=t["seconds"], error=e,
                    throughput=L * spu / t["seconds"], unit="steps/s", repeats=t["repeats"],
                    ratio=t["seconds"] / ctx.bpm_timed(c, L, spu)["seconds"])
        for rtol in tols:
            t = ctx.scipy_run(c, L, rtol)
            e = max_err(t["hole"], ref)
            data.setdefault("SciPy RK45 + method of steps", []).append((t["seconds"], e, f"rtol={rtol:g}"))
            ctx.row(f"{name}, {label}", "SciPy RK45 (MoS)", f"rtol={rtol:g}", seconds=t["seconds"], error=e,
                    repeats=t["repeats"])
        if jitcdde_dde.available():
            for rtol in tols[:-1]:
                t = ctx.jitcdde_run(c, L, rtol)
                e = max_err(t["hole"], ref)
                data.setdefault("jitcdde", []).append((t["seconds"], e, f"rtol={rtol:g}"))
                ctx.row(f"{name}, {label}", "jitcdde", f"rtol={rtol:g}", seconds=t["seconds"], error=e,
                        repeats=t["repeats"])


def plot_work_precision(wp, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [k for k in ("non-ideal", "ideal") if k in wp]
    fig, axes = plt.subplots(1, len(labels), figsize=(6 * len(labels), 4.5), squeeze=False)
    markers = dict(zip(["bpm_jax (float64)", "bpm_jax (float32)", "NumPy loop (same scheme)",
                        "SciPy RK45 + method of steps", "jitcdde"], "osD^v"))
    for ax, label in zip(axes[0], labels):
        for method, pts in sorted(wp[label].items()):
            pts = sorted(pts)
            ax.loglog([p[0] for p in pts], [max(p[1], 1e-16) for p in pts], marker=markers.get(method, "x"),
                      label=method)
            for p in pts:
                ax.annotate(p[2], (p[0], max(p[1], 1e-16)), fontsize=6, alpha=0.6)
        ax.set_xlabel("wall time per trajectory [s] (after compile)")
        ax.set_ylabel("max |Θ0 − Θ0_ref| [rad]")
        ax.set_title(f"{title}: {label} contact")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------------------
@case("single")
def single(ctx: Context):
    """One trajectory, ξ = 10 and ξ = 1600: bpm_jax vs the three baselines.

    ξ ≤ 10: errors against the SciPy reference. ξ = 1600 (a tight SciPy solve would
    take many minutes): errors relative to max |Θ0|, against float64 bpm_jax at
    spu = 400; jitcdde is run at the ξ = 10 equal-accuracy tolerance and again at the
    loosest tolerance that matches bpm_jax's error over the long run.
    """
    lengths = (4.0,) if ctx.quick else (10.0, 1600.0)
    c = BENCHMARK
    for L in lengths:
        name = f"single trajectory ξ = {L:g}"
        n = int(round(L * SPU))
        if L <= 10:
            ref = ctx.reference(c, L)["hole"]
            scale, err_note = 1.0, "vs reference"
        else:
            ref = ctx.long_reference(c, L)
            scale = None if ref is None else float(np.max(np.abs(ref)))
            err_note = "relative to max |Θ0|, vs float64 bpm spu=400"

        def err(h):
            return None if ref is None else max_err(h, ref) / scale

        rb, tb = _bpm_err_row(ctx, c, L, SPU, name, None)
        rb["error"], rb["note"] = err(tb["hole"]), err_note
        if ctx.float32:
            continue
        tn = time_py(lambda: simulate_numpy(c, L, SPU), min_total=ctx.min_total,
                     min_repeats=1 if L > 100 else 3, warmup=False)
        Hn = tn["value"]["hole"][np.round(samples(L) * SPU).astype(int)]
        rn = ctx.row(name, "NumPy loop", f"spu={SPU}", seconds=tn["seconds"], error=err(Hn),
                     throughput=n / tn["seconds"], unit="steps/s", ratio=tn["seconds"] / tb["seconds"],
                     repeats=tn["repeats"], note=err_note)
        rtol, _ = ctx.matched("scipy", c)
        for tol, tag in ((rtol, "equal accuracy at ξ = 10"), (1e-10, "tight")):
            ts = ctx.scipy_run(c, L, tol)
            ctx.row(name, "SciPy RK45 (MoS)", f"rtol={tol:g} ({tag})", seconds=ts["seconds"], error=err(ts["hole"]),
                    ratio=ts["seconds"] / tb["seconds"], repeats=ts["repeats"], note=err_note)
            if ctx.quick or L > 100:
                break   # a tight RK45 run over ξ = 1600 would take tens of minutes
        if jitcdde_dde.available():
            jtol, _ = ctx.matched("jitcdde", c)
            tols = [jtol]
            if L > 100 and ref is not None:   # recalibrate over the long run
                goal = rb["error"]
                for tol in [t for t in TOLERANCES if t < jtol]:
                    if max_err(ctx.jitcdde_run(c, L, tols[-1])["hole"], ref) / scale <= goal:
                        break
                    tols.append(tol)
            for k, tol in enumerate(tols if len(tols) == 1 else (tols[0], tols[-1])):
                tj = ctx.jitcdde_run(c, L, tol)
                tag = "equal accuracy at ξ = 10" if k == 0 else f"equal accuracy at ξ = {L:g}"
                ctx.row(name, "jitcdde", f"rtol={tol:g} ({tag})", seconds=tj["seconds"], error=err(tj["hole"]),
                        ratio=tj["seconds"] / tb["seconds"], repeats=tj["repeats"],
                        note=err_note + f"; compile {ctx.jitcdde_model(c, False).compile_s:.2f} s")
        if L == lengths[-1] or L == 10:
            ctx.target(f"single trajectory ≥ 3e5 steps/s (ξ = {L:g})", n / tb["seconds"], 3e5, "steps/s")
            ctx.target(f"≥ 30× faster than the NumPy loop per trajectory (ξ = {L:g})", rn["ratio"], 30, "×")


# ---------------------------------------------------------------------------------------
@case("two_nonideal")
def two_nonideal(ctx: Context):
    """λ = (1, 1, 1), two non-ideal stabilizers: the iterative contact solve (no baseline
    here: the baselines implement the closed-form one-stabilizer contact)."""
    L = 4.0 if ctx.quick else 100.0
    c = BENCHMARK.replace(segments=(1.0, 1.0, 1.0), rss_position=0.25)
    p0, rss = c.params(), c.rss()
    n = int(round(L * SPU))

    def f(e):
        tr = bpm.simulate(p0.replace(eta_pi=e), rss, L, SPU)
        return tr.hole_direction, jnp.max(tr.ncp_residual)

    t = time_jax(f, jnp.asarray(c.eta_pi, ctx.dtype), min_total=ctx.min_total)
    res = float(t["value"][1])
    ctx.row(f"single trajectory ξ = {L:g}, two non-ideal stabilizers", "bpm_jax", f"spu={SPU}, λ = (1, 1, 1)",
            seconds=t["seconds"], compile_s=t["compile_s"], throughput=n / t["seconds"], unit="steps/s",
            repeats=t["repeats"], note=f"max NCP residual {res:.1e}")


# ---------------------------------------------------------------------------------------
@case("extensions")
def extensions(ctx: Context):
    """Cost of the options beyond model D, side by side with model D on the same run
    (the benchmark BHA, ξ = 100): bit-tilt saturation (one more contact row),
    elliptical clearance, a clearance profile along depth, exact 3D kinematics, and the
    two-non-ideal BHA for scale. Ratio = time / model D's time."""
    L = 4.0 if ctx.quick else 100.0
    p0, rss = BENCHMARK.params(), BENCHMARK.rss()
    R = float(BENCHMARK.clearance)
    n = int(round(L * SPU))
    prof = bpm.ClearanceProfile.washout(R, 0.5 * L, 0.75 * L, 0.5 * R, spacing=0.1, length=L)
    variants = [
        ("model D (tilt_limit=None)", lambda e: bpm.simulate(p0.replace(eta_pi=e), rss, L, SPU)),
        ("tilt_limit = 0.05 rad", lambda e: bpm.simulate(p0.replace(eta_pi=e, tilt_limit=0.05), rss, L, SPU)),
        ("ellipse b = a/2", lambda e: bpm.simulate(p0.replace(eta_pi=e, clearance_minor=0.5 * R), rss, L, SPU)),
        ("washout profile", lambda e: bpm.simulate(p0.replace(eta_pi=e), rss, L, SPU, clearance_profile=prof)),
        ('kinematics="exact"', lambda e: bpm.simulate(p0.replace(eta_pi=e), rss, L, SPU, kinematics="exact")),
    ]
    base = None
    for name, sim in variants:
        def f(e, sim=sim):
            tr = sim(e)
            return tr.hole_inclination, jnp.max(tr.ncp_residual)

        t = time_jax(f, jnp.asarray(BENCHMARK.eta_pi, ctx.dtype), min_total=ctx.min_total)
        base = base or t["seconds"]
        ctx.row(f"options beyond model D, ξ = {L:g}", name, f"spu={SPU}", seconds=t["seconds"],
                compile_s=t["compile_s"], throughput=n / t["seconds"], unit="steps/s", repeats=t["repeats"],
                ratio=t["seconds"] / base, note=f"max NCP residual {float(t['value'][1]):.1e}")


# ---------------------------------------------------------------------------------------
def sweep_grid(B, dtype):
    """B cases: ηΠ ∈ [0.2, 0.8] and R̃* ∈ [5e-3, 2e-2], a deterministic 2D spread."""
    i = np.arange(B)
    u = (i + 0.5) / B
    v = np.mod(i * 0.6180339887498949 + 0.5, 1.0)
    return jnp.asarray(0.2 + 0.6 * u, dtype), jnp.asarray(5e-3 + 1.5e-2 * v, dtype)


def sweep_fn(length, spu, c=BENCHMARK, ideal=False, observer=None):
    """vmap over (ηΠ, R̃*) of the hole directions (with `observer`, e.g. `FinalState`,
    what it records of them)."""
    p0, rss = c.params(), c.rss()

    def one(eta, clr):
        p = p0.replace(eta_pi=eta, clearance=0.0 * clr if ideal else clr)
        return bpm.simulate(p, rss, length, spu, observer=observer).hole_direction

    return jax.vmap(one)


@case("batched")
def batched(ctx: Context):
    """vmap over (ηΠ, R̃*): 1, 16, 256, 4096 cases; the final hole direction of each."""
    L = 2.0 if ctx.quick else 20.0
    Bs = (1, 16) if ctx.quick else (1, 16, 256, 4096)
    n = int(round(L * SPU))
    for B in Bs:
        eta, clr = sweep_grid(B, ctx.dtype)
        f = sweep_fn(L, SPU)
        t = time_jax(lambda e, r: f(e, r)[:, -1], eta, clr, min_total=ctx.min_total,
                     min_repeats=3 if B >= 4096 else 5)
        ctx.row(f"batched sweep {B} cases × {n} steps", "bpm_jax vmap", f"spu={SPU}", seconds=t["seconds"],
                compile_s=t["compile_s"], throughput=B * n / t["seconds"], unit="case-steps/s",
                repeats=t["repeats"])
        if B == Bs[-1]:
            best = B * n / t["seconds"]
            if B > 512 or ctx.quick:
                # the same cases in chunks (lax.map over vmapped chunks): smaller working set
                chunk = 8 if ctx.quick else 512
                tc = time_jax(lambda e, r: jax.lax.map(lambda er: f(er[0][None], er[1][None])[0, -1], (e, r),
                                                       batch_size=chunk), eta, clr,
                              min_total=ctx.min_total, min_repeats=3)
                ctx.row(f"batched sweep {B} cases × {n} steps", "bpm_jax lax.map(vmap)", f"spu={SPU}, chunks of {chunk}",
                        seconds=tc["seconds"], compile_s=tc["compile_s"], throughput=B * n / tc["seconds"],
                        unit="case-steps/s", repeats=tc["repeats"], ratio=tc["seconds"] / t["seconds"],
                        note="ratio: time / plain vmap")
                best = max(best, B * n / tc["seconds"])
            if not ctx.float32:
                ctx.target(f"batched ≥ 3e6 case-steps/s ({B} cases, best of vmap / chunked)", best, 3e6,
                           "case-steps/s")


# ---------------------------------------------------------------------------------------
@case("jitcdde_sweep")
def jitcdde_sweep(ctx: Context):
    """256-case sweep: jitcdde (one compiled module, a loop over cases) vs bpm_jax vmap."""
    if ctx.float32 or not jitcdde_dde.available():
        if not ctx.float32:
            ctx.notes.append("jitcdde not installed: jitcdde rows skipped (pip install '.[bench]').")
        return
    B = 4 if ctx.quick else 256
    L = 2.0 if ctx.quick else 20.0
    n = int(round(L * SPU))
    eta, clr = sweep_grid(B, ctx.dtype)
    eta_np, clr_np = np.asarray(eta, float), np.asarray(clr, float)
    for c, ideal, label in ((BENCHMARK, False, "non-ideal"), (IDEAL, True, "ideal (linear)")):
        name = f"{B}-case sweep ξ = {L:g}, {label}"
        f = sweep_fn(L, SPU, ideal=ideal)
        tb = time_jax(lambda e, r: f(e, r)[:, -1], eta, clr, min_total=ctx.min_total)
        ctx.row(name, "bpm_jax vmap", f"spu={SPU}", seconds=tb["seconds"], compile_s=tb["compile_s"],
                throughput=B * n / tb["seconds"], unit="case-steps/s", repeats=tb["repeats"],
                error=max_err(ctx.bpm_timed(c, ctx.wp_length, SPU)["hole"], ctx.reference(c, ctx.wp_length)["hole"]),
                note=f"error: benchmark case, ξ = {ctx.wp_length:g}")
        rtol, err = ctx.matched("jitcdde", c)
        m = ctx.jitcdde_model(c, ideal)
        xs = samples(L)

        def run():
            out = np.empty((B, 2))
            for k in range(B):
                out[k] = m.solve(L, eta_pi=eta_np[k], clearance=clr_np[k], sample_xi=xs, rtol=rtol,
                                 atol=rtol * 1e-2)["hole"][-1]
            return out

        tj = time_py(run, min_total=0.0, min_repeats=1, warmup=False)
        ratio = tj["seconds"] / tb["seconds"]
        ctx.row(name, "jitcdde loop", f"rtol={rtol:g} (equal accuracy)", seconds=tj["seconds"],
                compile_s=m.compile_s, throughput=B * n / tj["seconds"], unit="case-steps/s (bpm-equivalent)",
                error=err, ratio=ratio, repeats=1, note=f"error: benchmark case, ξ = {ctx.wp_length:g}")
        fb = np.asarray(tb["value"], float)
        ctx.check(f"{name}: jitcdde vs bpm final Θ0 (max over cases)", max_err(fb, tj["value"]),
                  1e-2 if ctx.quick else 1e-3, note="both at the equal-accuracy setting")
        if not ideal:
            ctx.target(f"≥ 10× faster than jitcdde, {B}-case sweep, equal accuracy", ratio, 10, "×")


# ---------------------------------------------------------------------------------------
@case("gradient")
def gradient(ctx: Context):
    """Reverse-mode gradient of J = h Σ |Θ0|² w.r.t. (ηΠ, R̃*) vs the forward rollout."""
    L = 4.0 if ctx.quick else 10.0
    c = BENCHMARK
    p0, rss = c.params(), c.rss()

    def J(x):
        tr = bpm.simulate(p0.replace(eta_pi=x[0], clearance=x[1]), rss, L, SPU)
        return jnp.sum(tr.hole_direction ** 2) / SPU

    x = jnp.asarray([c.eta_pi, c.clearance], ctx.dtype)
    tf = time_jax(J, x, min_total=ctx.min_total)
    tg = time_jax(jax.grad(J), x, min_total=ctx.min_total)
    tj = time_jax(lambda x: jax.jvp(J, (x,), (jnp.ones_like(x),)), x, min_total=ctx.min_total)
    n = int(round(L * SPU))
    name = f"gradient ξ = {L:g} ({n} steps)"
    ctx.row(name, "bpm_jax forward J", f"spu={SPU}", seconds=tf["seconds"], compile_s=tf["compile_s"],
            throughput=n / tf["seconds"], unit="steps/s", repeats=tf["repeats"])
    ctx.row(name, "bpm_jax grad (reverse)", "d/d(ηΠ, R̃*)", seconds=tg["seconds"], compile_s=tg["compile_s"],
            throughput=tg["seconds"] / tf["seconds"], unit="× forward", repeats=tg["repeats"])
    ctx.row(name, "bpm_jax jvp (forward mode)", "one direction", seconds=tj["seconds"], compile_s=tj["compile_s"],
            throughput=tj["seconds"] / tf["seconds"], unit="× forward", repeats=tj["repeats"])
    import inspect

    if "checkpoint" in inspect.signature(bpm.simulate).parameters:
        def Jc(x):
            tr = bpm.simulate(p0.replace(eta_pi=x[0], clearance=x[1]), rss, L, SPU, checkpoint=True)
            return jnp.sum(tr.hole_direction ** 2) / SPU

        tc = time_jax(jax.grad(Jc), x, min_total=ctx.min_total)
        ctx.row(name, "bpm_jax grad (reverse), checkpoint=True", "d/d(ηΠ, R̃*)", seconds=tc["seconds"],
                compile_s=tc["compile_s"], throughput=tc["seconds"] / tf["seconds"], unit="× forward",
                repeats=tc["repeats"])
    if not ctx.float32:
        g = np.asarray(tg["value"], float)
        h = np.array([1e-6, 1e-8])
        fd = [(float(J(x.at[k].add(h[k]))) - float(J(x.at[k].add(-h[k])))) / (2 * h[k]) for k in range(2)]
        ctx.check("reverse gradient vs central differences (relative)",
                  float(np.max(np.abs(g - fd) / np.maximum(np.abs(fd), 1e-30))), 1e-4)
        ctx.target("reverse-mode gradient ≤ 5× forward", tg["seconds"] / tf["seconds"], 5, "× forward", "<=")


# ---------------------------------------------------------------------------------------
@case("compile")
def compile_time(ctx: Context):
    """Compile (trace + lower + XLA) of the main entry points, fresh jit each."""
    c = BENCHMARK
    L = 4.0 if ctx.quick else 1600.0
    p0, rss = c.params(), c.rss()
    c3 = c.replace(segments=(1.0, 1.0, 1.0, 1.0), walk=0.1, flip=0.05, force=(2e-2, 1e-2))
    p3, rss3 = c3.params().replace(clearance=(1e-2, 1e-2, 5e-3)), c3.rss()
    L3 = 4.0 if ctx.quick else 20.0
    x = jnp.asarray(c.eta_pi, ctx.dtype)
    out = {}
    for label, fn, args in (
        (f"simulate ξ = {L:g}", lambda e: bpm.simulate(p0.replace(eta_pi=e), rss, L, SPU).hole_direction, (x,)),
        ("vmap simulate (B = 16, ξ = 20)", lambda e, r: sweep_fn(20.0, SPU)(e, r)[:, -1], sweep_grid(16, ctx.dtype)),
        ("grad simulate ξ = 10", jax.grad(lambda e: jnp.sum(
            bpm.simulate(p0.replace(eta_pi=e), rss, 10.0, SPU).hole_inclination ** 2)), (x,)),
        # three non-ideal stabilizers, walk and flip: the contact solver's block systems
        (f"simulate ξ = {L3:g}, 3 non-ideal", lambda e: bpm.simulate(p3.replace(eta_pi=e), rss3, L3, SPU).hole_direction,
         (x,)),
        ("grad simulate ξ = 10, 3 non-ideal", jax.grad(lambda e: jnp.sum(
            bpm.simulate(p3.replace(eta_pi=e), rss3, 10.0, SPU).hole_inclination ** 2)), (x,)),
    ):
        t0 = time.perf_counter()
        jax.jit(fn).lower(*args).compile()
        out[label] = time.perf_counter() - t0
        ctx.row("compile time", "bpm_jax", label, compile_s=out[label], seconds=None)
    if not ctx.float32:
        # the target is for the benchmark BHA (the 3-stabilizer rows are reported only)
        base = {k: v for k, v in out.items() if "3 non-ideal" not in k}
        worst = max(base, key=base.get)
        ctx.target(f"compile < 10 s (worst: {worst})", base[worst], 10, "s", "<=")
        # the linear-stability entry points (float64, their default with x64 enabled),
        # for the seed BHA with its stabilizer on the wall under a constant force
        p1 = p0.replace(clearance=1e-3)
        force = jnp.asarray([2e-2, 5e-3])
        eps = jnp.asarray(p0.epsilon)
        for label, fn, args in (
            ("steady_state", lambda f: bpm.steady_state(p1, f).curvature, (force,)),
            ("critical_eta_pi ideal", lambda e: bpm.critical_eta_pi(p1.replace(epsilon=e)).eta_pi, (eps,)),
            ("critical_eta_pi steady", lambda e: bpm.critical_eta_pi(p1.replace(epsilon=e), "steady", force).eta_pi,
             (eps,)),
        ):
            t0 = time.perf_counter()
            jax.jit(fn).lower(*args).compile()
            ctx.row("compile time", "bpm_jax", label, compile_s=time.perf_counter() - t0, seconds=None)


# ---------------------------------------------------------------------------------------
@case("buffer")
def buffer(ctx: Context):
    """Per-step cost vs ring-buffer length (λ_(2) grows at fixed spu): must be flat."""
    lam2s = (1.0, 7.0) if ctx.quick else (1.0, 3.0, 7.0, 15.0, 31.0, 63.0)
    n_single = 2000 if ctx.quick else 20000
    n_batch, B = (200, 16) if ctx.quick else (2000, 256)
    base, last = {}, {}
    for lam2 in lam2s:
        c = BENCHMARK.replace(segments=(1.0, lam2))
        size = int(round((1 + lam2) * SPU))
        p0, rss = c.params(), c.rss()
        for label, n, Bn in (("single", n_single, 1), (f"vmap {B}", n_batch, B)):
            L = n / SPU
            if Bn == 1:
                t = time_jax(lambda e: bpm.simulate(p0.replace(eta_pi=e), rss, L, SPU).hole_direction[-1],
                             jnp.asarray(c.eta_pi, ctx.dtype), min_total=ctx.min_total)
            else:
                eta, clr = sweep_grid(Bn, ctx.dtype)
                f = sweep_fn(L, SPU, c)
                t = time_jax(lambda e, r: f(e, r)[:, -1], eta, clr, min_total=ctx.min_total)
            per = t["seconds"] / (n * Bn) * 1e6
            base.setdefault(label, per)
            ctx.row(f"ring buffer {size} rows", f"bpm_jax {label}", f"λ = (1, {lam2:g}), {n} steps",
                    seconds=t["seconds"], compile_s=t["compile_s"], throughput=per, unit="µs per case-step",
                    ratio=per / base[label], repeats=t["repeats"], note="ratio: cost per step / shortest buffer")
            last[label] = (size, per / base[label])
    if not ctx.float32:
        for label, (size, r) in last.items():
            ctx.target(f"per-step cost flat in buffer length ({label}, {size} vs {int(round(2 * SPU))} rows, "
                       "within 25%)", r, 1.25, "× shortest", "<=")


# ---------------------------------------------------------------------------------------
@case("stability_map")
def stability_map(ctx: Context):
    """64×64 (ηΠ, R̃*) map over ξ ∈ [0, 50] at spu = 100: plain jax.vmap over the
    flattened grid (growth of the bit-tilt swing), and `bpm.sweep` when it exists."""
    G = 8 if ctx.quick else 64
    L = 5.0 if ctx.quick else 50.0
    spu = 100
    c = BENCHMARK
    p0, rss = c.params(), c.rss()
    etas = jnp.linspace(0.05, 0.5, G, dtype=ctx.dtype)
    clrs = jnp.linspace(0.0, 2e-2, G, dtype=ctx.dtype)
    E, R = jnp.meshgrid(etas, clrs, indexing="ij")
    E, R = E.ravel(), R.ravel()
    T = int(round(L * spu)) + 1
    w0, w1, w2 = T // 2, (3 * T) // 4, T   # compare the tilt's swing on [L/2, 3L/4] and [3L/4, L]
    name = f"stability map {G}×{G} (ηΠ ∈ [0.05, 0.5], R̃* ∈ [0, 0.02]), ξ ∈ [0, {L:g}]"

    def indicator(psi):
        a = jnp.max(psi[w0:w1]) - jnp.min(psi[w0:w1])
        b = jnp.max(psi[w1:w2]) - jnp.min(psi[w1:w2])
        return jnp.log(b / jnp.maximum(a, 1e-30))

    def run(E, R):
        def one(e, r):
            tr = bpm.simulate(p0.replace(eta_pi=e, clearance=r), rss, L, spu)
            return indicator(tr.bit_inclination - tr.hole_inclination)
        return jax.vmap(one)(E, R)

    t = time_jax(run, E, R, min_total=0.0, min_repeats=1 if not ctx.quick else 3)
    grow = np.asarray(t["value"], float).reshape(G, G)
    ctx.row(name, "bpm_jax jax.vmap", f"spu={spu}, flattened grid", seconds=t["seconds"], compile_s=t["compile_s"],
            throughput=G * G * (T - 1) / t["seconds"], unit="case-steps/s", repeats=t["repeats"],
            note=f"{np.mean(grow > 0):.0%} of the grid with a growing tilt swing")
    ctx.stability = dict(eta=np.asarray(etas).tolist(), clearance=np.asarray(clrs).tolist(), growth=grow.tolist())
    best = t["seconds"]
    if hasattr(bpm, "sweep"):
        try:
            def drive():
                return bpm.sweep(p0, rss, L, spu, grid={"eta_pi": np.asarray(etas), "clearance": np.asarray(clrs)})

            t0 = time.perf_counter()
            res = drive()                                   # first call: compile + run
            first = time.perf_counter() - t0
            ts = time_py(drive, min_total=0.0, min_repeats=1 if not ctx.quick else 3, warmup=False)
            growing = float(np.mean(np.asarray(res.growth_rate) > 0))
            ctx.row(name, "bpm.sweep", f"spu={spu}, grid=(eta_pi, clearance)", seconds=ts["seconds"],
                    compile_s=max(first - ts["seconds"], 0.0), throughput=G * G * (T - 1) / ts["seconds"],
                    unit="case-steps/s", repeats=ts["repeats"],
                    note=f"{growing:.0%} with growth_rate > 0; compile ≈ first call − median")
            best = min(best, ts["seconds"])
        except Exception as exc:  # noqa: BLE001 - an API still in flux must not break the run
            ctx.notes.append(f"bpm.sweep(params, rss, length, spu, grid=...) failed: {exc!r}")
    if not ctx.float32:
        # the same sweep with the CPU split into one JAX device per core (sharded chunks)
        import os
        import subprocess
        import sys

        ncpu = os.cpu_count() or 1
        if ncpu > 1:
            env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={ncpu}", JAX_PLATFORMS="cpu")
            root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
            env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
            proc = subprocess.run([sys.executable, "-m", "benchmarks.map_devices", str(G), str(L), str(spu)],
                                  env=env, capture_output=True, text=True, cwd=root)
            if proc.returncode == 0:
                out = json.loads(proc.stdout.strip().splitlines()[-1])
                ctx.row(name, f"bpm.sweep, {out['devices']} host devices", f"spu={spu}, sharded chunks",
                        seconds=out["seconds"], compile_s=max(out["first"] - out["seconds"], 0.0),
                        throughput=G * G * (T - 1) / out["seconds"], unit="case-steps/s", repeats=2,
                        note="XLA_FLAGS=--xla_force_host_platform_device_count (bpm-jax sweep sets it)")
                best = min(best, out["seconds"])
            else:
                ctx.notes.append(f"multi-device map failed: {proc.stderr[-500:]}")
    if not ctx.float32 and not ctx.quick:
        ctx.target("stability map 64×64, ξ ∈ [0, 50], spu = 100 < 10 s (best path)", best, 10, "s", "<=")


# ---------------------------------------------------------------------------------------
@case("critical_eta_pi")
def critical_eta_pi(ctx: Context):
    """Onset ηΠ* for B values of ε (vmap of bpm.critical_eta_pi, ideal contact): the
    default path (abscissa scan over ηΠ, narrowing, Newton, validation) and the
    continuation path from a guess (Newton and validation only)."""
    B = 8 if ctx.quick else 64
    p0 = BENCHMARK.params()
    eps = jnp.linspace(0.05, 0.3, B, dtype=ctx.dtype)
    guess = jnp.asarray([0.15, 4.7], dtype=ctx.dtype)
    paths = (("scan (default)", lambda e: bpm.critical_eta_pi(p0.replace(epsilon=e), "ideal")),
             ("guess=(0.15, 4.7)", lambda e: bpm.critical_eta_pi(p0.replace(epsilon=e), "ideal", guess=guess)))
    per = {}
    for name, fn in paths:
        def run(eps, fn=fn):
            h = jax.vmap(fn)(eps)
            return h.eta_pi, h.has_onset

        t = time_jax(run, eps, min_total=ctx.min_total, min_repeats=3)
        eta, ok = (np.asarray(v) for v in t["value"])
        per[name] = t["seconds"] / B * 1e3
        ctx.row(f"critical_eta_pi, {B} values of ε", f"bpm_jax vmap, {name}", "contact='ideal'",
                seconds=t["seconds"], compile_s=t["compile_s"], throughput=per[name], unit="ms per case",
                repeats=t["repeats"], note=f"{float(np.mean(ok)):.0%} validated onsets")
    if not ctx.float32:
        ctx.target("critical_eta_pi < 50 ms per case (batched, default scan path)", per["scan (default)"], 50,
                   "ms/case", "<=")


ORDER = ("equality", "work_precision", "single", "two_nonideal", "extensions", "batched", "jitcdde_sweep", "gradient", "compile", "buffer",
         "stability_map", "critical_eta_pi")
FLOAT32_CASES = ("work_precision", "single", "two_nonideal", "batched", "gradient")
