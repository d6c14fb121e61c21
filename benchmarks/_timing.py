"""Timing helpers: AOT compile timed separately, warm-up, medians, ``block_until_ready``."""

from __future__ import annotations

import statistics
import time

import jax


def time_jax(fn, *args, min_total=1.0, min_repeats=5, max_repeats=200):
    """Time a JAX function: trace + lower + compile (AOT, reported separately), one
    warm-up call, then repeats until `min_total` seconds and `min_repeats` calls.

    Returns ``dict(seconds=median, min, repeats, compile_s, value)``; every call is
    followed by ``jax.block_until_ready`` before the clock stops.
    """
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    value = jax.block_until_ready(compiled(*args))          # warm-up
    times = []
    total = 0.0
    while len(times) < min_repeats or (total < min_total and len(times) < max_repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        dt = time.perf_counter() - t0
        times.append(dt)
        total += dt
    return dict(seconds=statistics.median(times), min=min(times), repeats=len(times), compile_s=compile_s,
                value=value)


def time_py(fn, *args, min_total=1.0, min_repeats=3, max_repeats=50, warmup=True):
    """Time a plain Python function (NumPy/SciPy/jitcdde baselines): optional warm-up
    call, then the median of repeats (at least `min_repeats`, more while under
    `min_total` seconds). A call longer than `min_total` is repeated `min_repeats` times
    only if the caller allows it (pass ``min_repeats=1`` for very long runs)."""
    value = fn(*args) if warmup else None
    times = []
    total = 0.0
    while len(times) < min_repeats or (total < min_total and len(times) < max_repeats):
        t0 = time.perf_counter()
        value = fn(*args)
        dt = time.perf_counter() - t0
        times.append(dt)
        total += dt
    return dict(seconds=statistics.median(times), min=min(times), repeats=len(times), value=value)
