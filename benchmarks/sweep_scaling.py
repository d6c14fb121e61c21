"""Throughput of a sweep on 1 and 2 local Dask workers, and peak memory against the
number of cases (issue 18).

    python -m benchmarks.sweep_scaling                      # 10^5 cases (the issue's size)
    python -m benchmarks.sweep_scaling --cases 4000         # a quick run

Cases: a Sobol sample over (ηΠ, clearance) of the benchmark BHA, ξ = `--length` at
`--spu` steps per ℓ1, in chunks of `--chunk`, streamed to a Parquet store
(``collect=False``). Throughput: the same sweep on a `LocalCluster` of 1 and of 2
worker processes (one thread, one JAX device each), after a warm-up sweep that
compiles the chunk on every worker; the ratio is 2-worker over 1-worker cases/s.
Memory: the peak resident set (``ru_maxrss``) of a fresh single-process sweep of
``cases/10`` and of ``cases`` cases; flat means the two are close. Prints one JSON
object (and writes it to `--out` if given).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _setup():
    import jax

    jax.config.update("jax_enable_x64", True)
    import bpm_jax as bpm

    from .cases import BENCHMARK

    return bpm, BENCHMARK.params(), BENCHMARK.rss()


def _samples(bpm, n):
    return bpm.Samples(n, {"eta_pi": bpm.Uniform(0.1, 0.4), "clearance": bpm.Uniform(0.0, 2e-2)}, "sobol", seed=0)


def _memory_child(n, length, spu, chunk):
    import resource

    bpm, p, rss = _setup()
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        bpm.sweep(p, rss, length, spu, samples=_samples(bpm, n), window=length / 4, chunk_size=chunk,
                  store=Path(d) / "s", collect=False)
        sec = time.perf_counter() - t0
    print(json.dumps(dict(cases=n, seconds=sec, peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, default=100_000)
    ap.add_argument("--length", type=float, default=8.0)
    ap.add_argument("--spu", type=int, default=25)
    ap.add_argument("--chunk", type=int, default=1024)
    ap.add_argument("--out", default=None)
    ap.add_argument("--memory-child", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.memory_child is not None:
        return _memory_child(a.memory_child, a.length, a.spu, a.chunk)

    memory = []
    for n in (max(a.chunk, a.cases // 10), a.cases):
        out = subprocess.run([sys.executable, "-m", "benchmarks.sweep_scaling", "--memory-child", str(n),
                              "--length", str(a.length), "--spu", str(a.spu), "--chunk", str(a.chunk)],
                             capture_output=True, text=True, check=True)
        memory.append(json.loads(out.stdout.strip().splitlines()[-1]))

    import distributed

    bpm, p, rss = _setup()
    kw = dict(window=a.length / 4, chunk_size=a.chunk)
    rates = {}
    for workers in (1, 2):
        with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                      dashboard_address=None, silence_logs=40) as cluster, \
                distributed.Client(cluster) as client, tempfile.TemporaryDirectory() as d:
            # warm-up: every worker compiles the chunk program once
            bpm.sweep(p, rss, a.length, a.spu, samples=_samples(bpm, 2 * workers * a.chunk), store=Path(d) / "w",
                      cluster=client, **kw)
            t0 = time.perf_counter()
            bpm.sweep(p, rss, a.length, a.spu, samples=_samples(bpm, a.cases), store=Path(d) / "s", cluster=client,
                      collect=False, **kw)
            rates[workers] = a.cases / (time.perf_counter() - t0)
    res = dict(cases=a.cases, length=a.length, steps_per_unit=a.spu, chunk=a.chunk,
               cases_per_s_1_worker=rates[1], cases_per_s_2_workers=rates[2], ratio=rates[2] / rates[1],
               memory=memory, memory_ratio=memory[1]["peak_rss_mb"] / memory[0]["peak_rss_mb"],
               command="python -m benchmarks.sweep_scaling " + " ".join(argv if argv is not None else sys.argv[1:]))
    text = json.dumps(res, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
