"""Throughput of the simulator (single trajectory, batched sweep, reverse-mode gradient).

Run from the repo root: ``python3 benchmarks/run.py [--quick]``. Writes
``benchmarks/results.md`` and ``benchmarks/results.json``. Each timing is the minimum
of several repeats after a warm-up (compile) call, with ``block_until_ready``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

import bpm_jax as bpm  # noqa: E402

HERE = Path(__file__).resolve().parent


def timeit(fn, *args, repeats=3):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best, compile_s


def params(eta_pi=0.3, clearance=1e-3):
    return bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=eta_pi, epsilon=0.1,
                      weight=2.45e-3, clearance=clearance)


def main(quick=False):
    spu = 50
    rss = bpm.rss_step(1.0, (2e-2, 1e-2))
    rows = []
    L = 200.0 if quick else 1600.0
    f = jax.jit(lambda e: bpm.simulate(params(e), rss, L, spu).hole_direction)
    t, c = timeit(f, 0.3)
    n = int(L * spu)
    rows.append(dict(case=f"single trajectory, ξ = {L:g}, {n} steps", seconds=t, compile_s=c,
                     throughput=n / t, unit="steps/s"))
    p3 = bpm.Params(segments=(1.0, 1.0, 1.0), rss_position=0.25, eta_pi=0.3, epsilon=0.1, weight=2.45e-3,
                    clearance=1e-3)
    L3 = 20.0 if quick else 100.0
    f3 = jax.jit(lambda e: bpm.simulate(p3.replace(eta_pi=e), rss, L3, spu).hole_direction)
    t, c = timeit(f3, 0.3)
    rows.append(dict(case=f"single trajectory, two non-ideal stabilizers (iterative NCP), {int(L3 * spu)} steps",
                     seconds=t, compile_s=c, throughput=L3 * spu / t, unit="steps/s"))
    Lb = 10.0 if quick else 20.0
    for B in ((1, 16, 256) if quick else (1, 16, 256, 4096)):
        es = jnp.linspace(0.2, 0.8, B)
        g = jax.jit(jax.vmap(lambda e: bpm.simulate(params(e), rss, Lb, spu).hole_direction[-1]))
        t, c = timeit(g, es)
        rows.append(dict(case=f"batched sweep, {B} cases × {int(Lb * spu)} steps", seconds=t, compile_s=c,
                         throughput=B * Lb * spu / t, unit="case-steps/s"))
    Lg = 10.0
    fwd = jax.jit(lambda e: jnp.sum(bpm.simulate(params(e), rss, Lg, spu).hole_inclination ** 2))
    grd = jax.jit(jax.grad(lambda e: jnp.sum(bpm.simulate(params(e), rss, Lg, spu).hole_inclination ** 2)))
    tf, _ = timeit(fwd, 0.3)
    tg, cg = timeit(grd, 0.3)
    rows.append(dict(case=f"reverse-mode gradient / forward, ξ = {Lg:g}", seconds=tg, compile_s=cg,
                     throughput=tg / tf, unit="× forward"))
    machine = dict(platform=platform.platform(), processor=platform.processor(), cpus=os.cpu_count(),
                   jax=jax.__version__, backend=jax.default_backend(), x64=True)
    lines = ["| case | time [s] | compile [s] | result |", "| --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['seconds']:.4f} | {r['compile_s']:.1f} | {r['throughput']:.3g} {r['unit']} |")
    md = (f"# bpm_jax benchmark\n\nCommand: `python3 benchmarks/run.py{' --quick' if quick else ''}`\n\n"
          f"Machine: {machine}\n\nBenchmark BHA λ = (1, 1), one non-ideal stabilizer, float64, "
          f"steps_per_unit = {spu}.\n\n" + "\n".join(lines) + "\n")
    (HERE / "results.md").write_text(md)
    (HERE / "results.json").write_text(json.dumps(dict(machine=machine, rows=rows), indent=2))
    print(md)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    main(ap.parse_args().quick)
