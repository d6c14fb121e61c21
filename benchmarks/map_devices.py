"""Stability-map timing of `bpm.sweep` with the CPU split into several JAX devices.

Run by the benchmark runner in a subprocess (XLA reads the device count when JAX
starts): ``XLA_FLAGS=--xla_force_host_platform_device_count=2 python -m
benchmarks.map_devices G L SPU``. Prints one JSON line.
"""

from __future__ import annotations

import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import bpm_jax as bpm  # noqa: E402

from .cases import BENCHMARK  # noqa: E402


def main(argv):
    G, L, spu = int(argv[0]), float(argv[1]), int(argv[2])
    p0, rss = BENCHMARK.params(), BENCHMARK.rss()
    grid = {"eta_pi": np.linspace(0.05, 0.5, G), "clearance": np.linspace(0.0, 2e-2, G)}
    t0 = time.perf_counter()
    bpm.sweep(p0, rss, L, spu, grid=grid)
    first = time.perf_counter() - t0
    ts = []
    for _ in range(2):
        t0 = time.perf_counter()
        bpm.sweep(p0, rss, L, spu, grid=grid)
        ts.append(time.perf_counter() - t0)
    print(json.dumps(dict(devices=len(jax.devices()), seconds=float(np.median(ts)), first=first)))


if __name__ == "__main__":
    main(sys.argv[1:])
