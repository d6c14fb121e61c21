"""First-call latency of the public functions (issue 16), each in a fresh process.

    python3 -m benchmarks.latency [--out benchmarks] [--only NAME ...]

writes ``results_latency.md`` and ``results_latency.json`` into ``--out``.

Every case runs in its own interpreter (one at a time, never two at once): the import
of bpm_jax is timed separately and excluded, then the first call (trace + compile +
run) and a second call with new parameter values and the same shapes are timed, and
the XLA compiles of the second call are counted (`jax.monitoring`): a second call that
compiles is a bug, whatever it costs. Both wall and process CPU seconds are recorded
(CPU time is less sensitive to other load on the machine; XLA compiles on several
threads, so it can exceed the wall time). A yardstick row, the first call of a small
jitted scan, measures the machine in the same run: compare latencies only within one
run, as ratios to it. The JAX persistent compilation cache is disabled in every child
(a cold cache, as the targets demand), except in the last row, `simulate` in a process
whose opt-in cache another process has filled.

Each case runs twice: as the library compiles it (XLA:CPU's classic emitters for its
top-level programs, `bpm_jax._compile`) and with ``XLA_FLAGS`` setting
``xla_cpu_use_fusion_emitters=true`` (XLA's default emitters, what the library compiled
with before). A last table times the compiled rollout itself under both emitters,
interleaved in one process (best of 6 runs of 100 ℓ1), to show that the faster compile
costs nothing at run time.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

PRELUDE = """
import json, os, sys, time
t0 = time.perf_counter()
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import bpm_jax as bpm
t_import = time.perf_counter() - t0
compiles = [0]
jax.monitoring.register_event_duration_secs_listener(
    lambda name, d, **k: compiles.__setitem__(0, compiles[0] + (name == "/jax/core/compile/backend_compile_duration")))
# the yardstick: one jitted function, so its second call reuses the program
toy = jax.jit(lambda x: jax.lax.scan(lambda c, _: (jnp.sin(c) * x + 1.0, c), x, None, length=1000)[1])
BHA = dict(segments=(1.0, 1.0), eta_pi=0.2, epsilon=0.1, weight=2.45e-3, clearance=1e-2)
RSS = bpm.rss_step(1.0, (2e-2, 0.0))

def timed(fn):
    c0, w0, p0 = compiles[0], time.perf_counter(), time.process_time()
    jax.block_until_ready(fn())
    return time.perf_counter() - w0, time.process_time() - p0, compiles[0] - c0
"""

# name -> (first call, second call): expressions over `e` (a new value each call)
CASES = {
    "yardstick: jitted toy scan": "toy(e)",
    "simulate": "bpm.simulate(bpm.Params(**{**BHA, 'eta_pi': e}), RSS, 20.0).xi",
    "simulate, tilt_limit": "bpm.simulate(bpm.Params(**{**BHA, 'eta_pi': e, 'tilt_limit': 0.02}), RSS, 20.0).xi",
    "simulate, ellipse": ("bpm.simulate(bpm.Params(**{**BHA, 'eta_pi': e, 'clearance_minor': 5e-3, "
                          "'clearance_angle': 0.3}), RSS, 20.0).xi"),
    "simulate, exact kinematics": "bpm.simulate(bpm.Params(**{**BHA, 'eta_pi': e}), RSS, 20.0, kinematics='exact').xi",
    "vmap of simulate, 16 cases": ("jax.vmap(lambda x: bpm.simulate(bpm.Params(**{**BHA, 'eta_pi': x}), RSS, 20.0)"
                                   ".hole_inclination)(e * jnp.linspace(0.5, 2.0, 16))"),
    "grad of simulate": ("jax.grad(lambda x: bpm.simulate(bpm.Params(**{**BHA, 'eta_pi': x}), RSS, 20.0)"
                         ".hole_inclination[-1])(e)"),
    "sweep, 16 cases": ("bpm.sweep(bpm.Params(**BHA), RSS, 20.0, grid={'eta_pi': e * jnp.linspace(0.5, 2.0, 16)})"
                        ".growth_rate"),
    "steady_state": "bpm.steady_state(bpm.Params(**{**BHA, 'eta_pi': e}), (2e-2, 0.0)).curvature",
    "critical_eta_pi, ideal": "bpm.critical_eta_pi(bpm.Params(**{**BHA, 'clearance': 0.0, 'walk': e - 0.2})).eta_pi",
    "stability_boundary, ideal": ("bpm.stability_boundary(bpm.Params(**{**BHA, 'clearance': 0.0, 'walk': e - 0.2}))"
                                  ".abscissa"),
    "stability_boundary, steady": ("bpm.stability_boundary(bpm.Params(**{**BHA, 'walk': e - 0.2}), 'steady', "
                                   "rss=(2e-2, 0.0)).abscissa"),
    "simulate, PI controller": ("bpm.simulate(bpm.Params(**{**BHA, 'eta_pi': e}), RSS, 20.0, "
                                "controller=bpm.PIDHold(kp=e, sensor=bpm.Sensor(offset=0.5))).xi"),
    "spiral_limit_cycle": ("bpm.spiral_limit_cycle(bpm.Params(segments=(1.0, 1.0), eta_pi=0.5 * e / 0.2 * 0.3, "
                           "epsilon=0.1, walk=0.2, flip=0.1, clearance=0.0, tilt_limit=0.02)).pitch"),
}
# issue 16's targets: 3 s, and 4 s for the options beyond model D
TARGET_S = {"simulate, tilt_limit": 4.0, "simulate, ellipse": 4.0, "simulate, exact kinematics": 4.0,
            "simulate, PI controller": 4.0, "spiral_limit_cycle": 4.0}
DEFAULT_TARGET_S = 3.0

CHILD = PRELUDE + textwrap.dedent("""
    e = 0.2
    first = timed(lambda: {expr})
    e = 0.23
    second = timed(lambda: {expr})
    print(json.dumps(dict(import_s=t_import, first=first, second=second)))
""")


# the opt-in persistent cache (docs/benchmarks): `simulate`'s first call in a process
# whose cache folder another process has filled (run once to fill it, then measured)
WARM = "simulate, warm persistent cache"
#: name of the last table (the compiled rollout's run time under both emitters) for ``--only``
RUNTIME_NAME = "rollout run time"


#: XLA_FLAGS of the comparison runs: XLA's default (MLIR) fusion emitters
DEFAULT_EMITTERS = "--xla_cpu_use_fusion_emitters=true"

RUNTIME = """
import json, time
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import bpm_jax as bpm
from bpm_jax import _rollout
from bpm_jax._compile import FUSION_OPTION
one = _rollout._simulate
jits = {k: jax.jit(one._fun, compiler_options=o, **one._kwargs)
        for k, o in (("classic", {FUSION_OPTION: False}), ("default", {FUSION_OPTION: True}))}
BHA = dict(rss_position=1 / 6, eta_pi=0.2, epsilon=0.1, weight=2.45e-3)
cases = {"model D, one non-ideal stabilizer": bpm.Params(segments=(1.0, 1.0), clearance=1e-2, **BHA),
         "two non-ideal stabilizers": bpm.Params(segments=(1.0, 1.0, 1.0), clearance=(1e-2, 1e-2), **BHA),
         "tilt_limit": bpm.Params(segments=(1.0, 1.0), clearance=1e-2, tilt_limit=0.02, **BHA)}
rss = bpm.rss_step(1.0, (2e-2, 0.0))
rows = []
for name, p in cases.items():
    best, outs = {}, {}
    for k in jits:
        _rollout._simulate = jits[k]
        bpm.simulate(p, rss, 100.0, 50)
    for _ in range(6):
        for k in jits:
            _rollout._simulate = jits[k]
            t = time.perf_counter()
            outs[k] = np.asarray(jax.block_until_ready(bpm.simulate(p, rss, 100.0, 50).hole_direction))
            best[k] = min(best.get(k, 1e9), time.perf_counter() - t)
    rows.append(dict(name=name, classic_s=best["classic"], default_s=best["default"],
                     max_difference=float(np.max(np.abs(outs["classic"] - outs["default"])))))
print(json.dumps(rows))
"""


def run_runtime() -> list[dict]:
    env = dict(os.environ, JAX_ENABLE_COMPILATION_CACHE="false")
    proc = subprocess.run([sys.executable, "-c", RUNTIME], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        return [dict(name="run time", error=(proc.stderr.strip().splitlines() or ["failed"])[-1])]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def runtime_table(rows: list[dict]) -> str:
    lines = ["| rollout (ξ = 100, spu 50) | classic emitters [s] | XLA's default emitters [s] | ratio | "
             "max difference |", "|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['name']} | error: {r['error']} | | | |")
            continue
        lines.append(f"| {r['name']} | {r['classic_s']:.4f} | {r['default_s']:.4f} | "
                     f"{r['classic_s'] / r['default_s']:.2f} | {r['max_difference']:.1e} |")
    return "\n".join(lines)


def run_case(name: str, expr: str, cache_dir: str | None = None, xla_flags: str | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_PERSISTENT_CACHE")}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    if xla_flags is not None:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + xla_flags).strip()
    if cache_dir is None:
        env["JAX_ENABLE_COMPILATION_CACHE"] = "false"
    else:
        env.update(JAX_ENABLE_COMPILATION_CACHE="true", JAX_COMPILATION_CACHE_DIR=cache_dir,
                   JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    proc = subprocess.run([sys.executable, "-c", CHILD.format(expr=expr)], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        errs = [ln for ln in proc.stderr.splitlines() if "Error" in ln and not ln.startswith(" ")]
        return dict(name=name, error=errs[-1] if errs else "failed")
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    (w1, c1, n1), (w2, c2, n2) = r["first"], r["second"]
    target = None if name.startswith("yardstick") else TARGET_S.get(name, DEFAULT_TARGET_S)
    return dict(name=name, import_s=r["import_s"], first_wall_s=w1, first_cpu_s=c1, first_compiles=n1,
                second_wall_s=w2, second_cpu_s=c2, second_compiles=n2, target_s=target)


def table(rows: list[dict]) -> str:
    lines = ["| call | first call, wall [s] | first call, CPU [s] | compiles | second call [s] | "
             "recompiles on the second call | target [s] | first call with XLA's default emitters, wall [s] |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['name']} | error: {r['error']} | | | | | | |")
            continue
        tgt = "" if r["target_s"] is None else f"{r['target_s']:.0f}"
        d = r.get("default_emitters")
        dflt = "" if d is None else (f"error: {d['error']}" if "error" in d else f"{d['first_wall_s']:.2f}")
        lines.append(f"| {r['name']} | {r['first_wall_s']:.2f} | {r['first_cpu_s']:.2f} | {r['first_compiles']} | "
                     f"{r['second_wall_s']:.3f} | {r['second_compiles']} | {tgt} | {dflt} |")
    return "\n".join(lines)


def _load() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m benchmarks.latency", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent),
                    help="folder for results_latency.md and .json (default: benchmarks/)")
    ap.add_argument("--only", nargs="*", default=None,
                    help=f"case names (substrings) to run; {RUNTIME_NAME!r} selects the run-time table")
    args = ap.parse_args(argv)
    names = [n for n in CASES if args.only is None or any(s in n for s in args.only)]
    load_start = _load()
    rows = []
    for name in names:
        rows.append(run_case(name, CASES[name]))
        rows[-1]["default_emitters"] = run_case(name, CASES[name], xla_flags=DEFAULT_EMITTERS)
        print(json.dumps(rows[-1]), flush=True)
    if args.only is None or any(s in WARM for s in args.only):
        with tempfile.TemporaryDirectory() as cache:
            run_case(WARM, CASES["simulate"], cache)  # fills the cache
            rows.append(run_case(WARM, CASES["simulate"], cache))
            rows[-1]["target_s"] = None
        print(json.dumps(rows[-1]), flush=True)
    runtime = run_runtime() if args.only is None or any(s in RUNTIME_NAME for s in args.only) else []
    print(json.dumps(runtime), flush=True)
    import jax

    meta = dict(date=datetime.date.today().isoformat(), cpu=_cpu(), cores=os.cpu_count(), python=platform.python_version(),
                jax=jax.__version__, xla_flags=os.environ.get("XLA_FLAGS", ""), load_average_start=load_start,
                load_average_end=_load(), command="python3 -m benchmarks.latency")
    md = "\n".join([
        "# First-call latency (issue 16)", "",
        f"`{meta['command']}` on {meta['cpu']} ({meta['cores']} cores), {meta['date']}, JAX {meta['jax']}, "
        f"float64, a cold cache; load average {load_start} at the start and {meta['load_average_end']} at the end. "
        "Each call in a fresh process, the import excluded; the second call uses new parameter values and the "
        "same shapes. Compare rows of one run only (the yardstick is the machine's first call of a tiny jitted "
        "scan). The last column is the same first call with "
        f"`XLA_FLAGS={DEFAULT_EMITTERS}` (XLA's default fusion emitters), run right after it.", "", table(rows), ""]
        + (["Run time of the compiled rollout under both emitters, interleaved in one process (best of 6; the "
            "ratio is classic / default):", "", runtime_table(runtime), ""] if runtime else []))
    print(md)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results_latency.md").write_text(md)
    (out / "results_latency.json").write_text(json.dumps(dict(meta=meta, rows=rows, runtime=runtime), indent=1) + "\n")
    return 0


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


if __name__ == "__main__":
    raise SystemExit(main())
