"""Reverse-mode gradient of a long rollout: time and memory, plain vs checkpointed.

Run from the repository root: ``python3 benchmarks/gradient_memory.py [--length 1600]
[--steps-per-unit 100]``. The seed's Fig. 3.3.1 steering path (benchmark BHA, one
non-ideal stabilizer, float64) is drilled to ξ = `length`; the loss is the mean
squared deviation of the hole direction from a reference path, and its gradient is
taken with respect to the four schedule forces, ηΠ and the clearance.

Each variant runs in a fresh subprocess so its peak resident memory (``ru_maxrss``)
is its own; the compiled program's temporary buffer size (XLA ``memory_analysis``)
is reported too, and is the cleaner number (the resident set includes the Python
process, JAX and compiled code, ~0.3–0.5 GB). Times are the minimum of `--repeats`
runs after a warm-up (compile) call, with ``block_until_ready``; the gradient/forward
ratio divides by the plain forward loss in the same process. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

VARIANTS = {
    "forward": None,
    "grad, plain scan": None,
    "grad, checkpoint=1 (per-step inputs)": 1,
    "grad, checkpoint=True (chunks ≈ sqrt N)": True,
}


def _child(variant: str, length: float, spu: int, repeats: int) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import bpm_jax as bpm

    p = bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.3, epsilon=0.1, weight=2.45e-3,
                   clearance=1e-3)
    scale = length / 1600.0
    breaks = jnp.array([400.0, 800.0, 1200.0]) * scale
    forces = jnp.array([(2e-3, -3e-3), (1e-3, -1.5e-3), (-1e-3, 1.5e-3), (0.0, 0.0)])
    ref = bpm.simulate(p, bpm.rss_piecewise(breaks, forces * 1.1), length, spu).hole_direction
    ckpt = VARIANTS[variant]

    def loss(x, checkpoint=None):
        F, eta, cl = x
        tr = bpm.simulate(p.replace(eta_pi=eta, clearance=cl), bpm.rss_piecewise(breaks, F), length, spu,
                          checkpoint=checkpoint)
        return jnp.mean((tr.hole_direction - ref) ** 2)

    x = (forces, jnp.asarray(0.3), jnp.asarray(1e-3))

    def timed(fn):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x))
        first = time.perf_counter() - t0
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(x))
            best = min(best, time.perf_counter() - t0)
        return best, first

    fwd = jax.jit(loss)
    t_fwd, c_fwd = timed(fwd)
    out = dict(variant=variant, steps=int(round(length * spu)), forward_s=t_fwd)
    if variant == "forward":
        out.update(temp_bytes=fwd.lower(x).compile().memory_analysis().temp_size_in_bytes, time_s=t_fwd,
                   first_call_s=c_fwd)
    else:
        grad = jax.jit(jax.grad(lambda x: loss(x, ckpt)))
        out["temp_bytes"] = grad.lower(x).compile().memory_analysis().temp_size_in_bytes
        t, c = timed(grad)
        g = grad(x)
        out.update(time_s=t, first_call_s=c, ratio=t / t_fwd,
                   grad_norm=float(sum(jnp.sum(v ** 2) for v in jax.tree_util.tree_leaves(g)) ** 0.5))
    out["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return out


def main(length: float, spu: int, repeats: int) -> None:
    rows = []
    for variant in VARIANTS:
        cmd = [sys.executable, __file__, "--child", variant, "--length", str(length), "--steps-per-unit", str(spu),
               "--repeats", str(repeats)]
        res = subprocess.run(cmd, capture_output=True, text=True, check=True)
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
        print(f"done: {variant}", file=sys.stderr, flush=True)
    import jax

    print(f"# Reverse-mode gradient through ξ = {length:g} at steps_per_unit = {spu} ({rows[0]['steps']} steps)\n")
    print(f"Machine: {platform.platform()}, {os.cpu_count()} CPUs, jax {jax.__version__}, "
          f"backend {jax.default_backend()}, float64; min of {repeats} runs.\n")
    print("| variant | time [s] | × forward | XLA temp [MB] | peak RSS [MB] | first call [s] |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        ratio = f"{r['ratio']:.2f}" if "ratio" in r else "1"
        print(f"| {r['variant']} | {r['time_s']:.3f} | {ratio} | {r['temp_bytes'] / 1e6:.1f} | "
              f"{r['peak_rss_bytes'] / 1e6:.0f} | {r['first_call_s']:.1f} |")
    norms = {r["variant"]: r["grad_norm"] for r in rows if "grad_norm" in r}
    print(f"\ngradient norms (must agree): {norms}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--length", type=float, default=1600.0)
    ap.add_argument("--steps-per-unit", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--child", default=None)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(_child(a.child, a.length, a.steps_per_unit, a.repeats)))
    else:
        main(a.length, a.steps_per_unit, a.repeats)
