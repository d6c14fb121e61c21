"""Smoke test of the benchmark runner (issue 6): it runs, writes its files, and its NumPy
baseline is the same scheme as bpm_jax. No timing assertions."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def _has_jitcdde():
    try:
        import jitcdde  # noqa: F401
    except ImportError:
        return False
    return True


def test_quick_run_writes_results(tmp_path):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    cmd = [sys.executable, "-m", "benchmarks", "--quick", "--no-float32", "--only", "equality,single",
           "--out", str(tmp_path)]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    md = (tmp_path / "results.md").read_text()
    res = json.loads((tmp_path / "results.json").read_text())
    assert "| case | method |" in md and "Machine:" in md and "python3 -m benchmarks" in md
    assert res["quick"] and res["machine"]["x64"]
    methods = {r["method"] for r in res["rows"]}
    assert {"bpm_jax", "NumPy loop", "SciPy RK45 (MoS)"} <= methods
    assert ("jitcdde" in methods) == _has_jitcdde()
    for r in res["rows"]:
        assert r["seconds"] is None or r["seconds"] > 0
    checks = {c["name"]: c for c in res["checks"]}
    assert checks and all(c["passed"] for c in checks.values()), checks
    numpy_eq = [c for name, c in checks.items() if name.startswith("NumPy loop vs bpm.simulate")]
    assert len(numpy_eq) == 3 and all(c["value"] < 1e-10 for c in numpy_eq)
    assert {t["name"].split(" (")[0] for t in res["targets"]} >= {"single trajectory ≥ 3e5 steps/s"}


def test_numpy_loop_is_the_same_scheme():
    """The NumPy loop reproduces bpm.simulate (float64) on the benchmark, through the
    stabilizer's first contact, and with walk, flip and another Δ."""
    sys.path.insert(0, str(REPO))
    import bpm_jax as bpm
    from benchmarks._npmodel import BENCHMARK
    from benchmarks.numpy_loop import simulate_numpy

    for case in (BENCHMARK, BENCHMARK.replace(walk=0.2, flip=-0.1, rss_position=0.3, force=(1.5e-2, -8e-3))):
        tr = bpm.simulate(case.params(), case.rss(), 3.0, 50)
        ref = simulate_numpy(case, 3.0, 50)
        assert np.max(np.abs(np.asarray(tr.contact_force)[:, 0])) > 0  # the wall is reached
        np.testing.assert_allclose(np.asarray(tr.hole_direction), ref["hole"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(tr.bit_direction), ref["bit"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(tr.contact_force)[:, 0], ref["contact"], rtol=0, atol=1e-12)


def test_latency_benchmark_runs_and_counts_second_call_compiles(tmp_path):
    # the latency runner's machinery on its cheapest row: a fresh child, the compile
    # counter, the JSON and Markdown files
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    cmd = [sys.executable, "-m", "benchmarks.latency", "--only", "yardstick", "--out", str(tmp_path)]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = json.loads((tmp_path / "results_latency.json").read_text())["rows"]
    (toy,) = rows
    assert toy["first_compiles"] >= 1 and toy["second_compiles"] == 0  # one jitted function, reused
    assert "| yardstick: jitted toy scan |" in (tmp_path / "results_latency.md").read_text()


def test_gpu_mode_runs_on_the_cpu_and_checks_itself(tmp_path):
    # CI has no GPU: --platform auto falls back to the CPU with a note; the batched
    # rollout equals the sweep and three cases equal a float64 CPU simulate. One dtype
    # (float32, the child without x64) keeps the test short; --dtypes picks them
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    cmd = [sys.executable, "-m", "benchmarks", "--gpu", "--quick", "--cases", "16", "--dtypes", "float32",
           "--out", str(tmp_path)]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    res = json.loads((tmp_path / "results_gpu.json").read_text())
    assert [r["dtype"] for r in res["results"]] == ["float32"]
    for r in res["results"]:
        assert r["platform"] != "cpu" or "no GPU" in r["note"]
        assert {row["case"] for row in r["rows"]} == {"batched", "sweep"}
        assert all(row["cases"] == 16 and row["throughput"] > 0 for row in r["rows"])
        assert len(r["checks"]) == 2 and all(c["passed"] for c in r["checks"]), r["checks"]
    md = (tmp_path / "results_gpu.md").read_text()
    assert "## float32 on " in md and "python3 -m benchmarks --gpu" in md
