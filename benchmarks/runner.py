"""Command line of the benchmark suite: ``python3 -m benchmarks [--quick] [--out DIR] ...``.

Writes ``results.md`` (tables, machine, command), ``results.json`` and
``work_precision.png`` into ``--out`` (default: this folder). Float64 is the default;
unless ``--no-float32`` is given, the bpm_jax cases are repeated in float32 in a child
process (JAX's x64 switch is process-wide) and merged as float32 rows. ``--float32``
runs only the float32 bpm_jax cases (x64 off, no baselines).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent


def parse(argv=None):
    ap = argparse.ArgumentParser(prog="python3 -m benchmarks", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="tiny sizes (seconds; the smoke test runs this)")
    ap.add_argument("--out", default=str(HERE), help="output folder (default: benchmarks/)")
    ap.add_argument("--only", default="", help="comma-separated cases (default: all): "
                    "equality,work_precision,single,two_nonideal,extensions,batched,jitcdde_sweep,gradient,compile,buffer,"
                    "stability_map,critical_eta_pi")
    ap.add_argument("--float32", action="store_true", help="run the bpm_jax cases in float32 only (x64 off)")
    ap.add_argument("--no-float32", action="store_true", help="skip the float32 rows of a float64 run")
    ap.add_argument("--long-ref", default=None, help=argparse.SUPPRESS)  # float64 long-run samples for --float32
    ap.add_argument("--gpu", action="store_true", help="the GPU mode instead (benchmarks/gpu.py: batched and sweep "
                    "cases on one accelerator, float32 and float64; its own options, see python3 -m benchmarks.gpu -h)")
    return ap.parse_args(argv)


def machine(float32):
    import jax
    import numpy
    import scipy

    try:
        import jitcdde

        jv = getattr(jitcdde, "__version__", None) or _dist_version("jitcdde")
    except ImportError:
        jv = None
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = f"{int(line.split()[1]) / 2**20:.1f} GiB"
    except OSError:
        pass
    return dict(
        platform=platform.platform(), cpu=cpu, cores=os.cpu_count(),
        affinity=len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        memory=mem, python=platform.python_version(), jax=jax.__version__,
        jaxlib=_dist_version("jaxlib"), numpy=numpy.__version__, scipy=scipy.__version__, jitcdde=jv,
        backend=jax.default_backend(), devices=[str(d) for d in jax.devices()], x64=not float32,
        xla_flags=os.environ.get("XLA_FLAGS", ""), load_average_start=_load(),
    )


def _dist_version(name):
    try:
        from importlib.metadata import version

        return version(name)
    except Exception:  # noqa: BLE001
        return None


def _load():
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--gpu" in argv:
        from . import gpu

        return gpu.main([a for a in argv if a != "--gpu"])
    args = parse(argv)
    import jax

    if not args.float32:
        jax.config.update("jax_enable_x64", True)
    from . import cases as C

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = [s for s in only if s not in C.CASES]
    if unknown:
        raise SystemExit(f"unknown case(s) {unknown}; choose from {list(C.ORDER)}")
    selected = [n for n in C.ORDER if (not only or n in only)]
    if args.float32:
        selected = [n for n in selected if n in C.FLOAT32_CASES]
    ctx = C.Context(quick=args.quick, float32=args.float32, out=out)
    if args.long_ref:
        import numpy as np

        with np.load(args.long_ref) as z:
            for key in z.files:
                ctx.long_refs[(C.BENCHMARK, float(key.split("_", 1)[1]))] = z[key]
    info = machine(args.float32)
    t_start = time.perf_counter()
    for name in selected:
        print(f"== {name} ({ctx.dname}{', quick' if args.quick else ''})", flush=True)
        t0 = time.perf_counter()
        C.CASES[name](ctx)
        print(f"   {name}: {time.perf_counter() - t0:.1f} s", flush=True)
    f32 = None
    if not args.float32 and not args.no_float32:
        sub = [n for n in selected if n in C.FLOAT32_CASES]
        if sub:
            f32 = run_float32_child(sub, args.quick, ctx.long_refs)
            if f32 is None:
                ctx.notes.append("the float32 child run failed; no float32 rows (see stderr)")
            else:
                ctx.rows.extend(f32["rows"])
                ctx.notes.extend(f32.get("notes", []))
                for label, data in f32.get("work_precision", {}).items():
                    for k, v in data.items():
                        ctx.wp.setdefault(label, {})[k] = v
    info["load_average_end"] = _load()
    info["wall_s"] = round(time.perf_counter() - t_start, 1)
    cmd = "python3 -m benchmarks" + "".join(" " + shlex.quote(a) for a in argv)
    result = dict(command=cmd, date=datetime.datetime.now().isoformat(timespec="seconds"), machine=info,
                  quick=args.quick, dtype=ctx.dname, rows=ctx.rows, targets=ctx.targets, checks=ctx.checks,
                  notes=ctx.notes, work_precision=ctx.wp, stability_map=getattr(ctx, "stability", None))
    (out / "results.json").write_text(json.dumps(result, indent=1, default=_json_default))
    if ctx.wp:
        C.plot_work_precision(ctx.wp, out / "work_precision.png", f"ξ = {ctx.wp_length:g}")
    md = render_md(result, has_png=bool(ctx.wp))
    (out / "results.md").write_text(md)
    print(md)
    failed = [c for c in ctx.checks if not c["passed"]]
    return 1 if failed else 0


def run_float32_child(cases, quick, long_refs):
    """The float32 rows: this runner again with x64 off (a process-wide switch)."""
    import numpy as np

    from .cases import BENCHMARK

    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "benchmarks", "--float32", "--out", tmp, "--only", ",".join(cases)]
        if quick:
            cmd.append("--quick")
        refs = {f"L_{L:g}": v for (c, L), v in long_refs.items() if c == BENCHMARK}
        if refs:
            np.savez(Path(tmp) / "long_ref.npz", **refs)
            cmd += ["--long-ref", str(Path(tmp) / "long_ref.npz")]
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
        print("== float32 rows: " + " ".join(cmd[1:]), flush=True)
        proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            print(proc.stdout[-3000:], proc.stderr[-3000:], file=sys.stderr)
            return None
        print("\n".join(line for line in proc.stdout.splitlines() if line.startswith("  ")), flush=True)
        return json.loads((Path(tmp) / "results.json").read_text())


def _json_default(x):
    import numpy as np

    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _g(x, spec=".3g"):
    return "" if x is None else format(x, spec)


def _time(x):
    if x is None:
        return ""
    if x < 1e-3:
        return f"{x * 1e6:.0f} µs"
    if x < 1:
        return f"{x * 1e3:.1f} ms"
    return f"{x:.2f} s"


def render_md(res, has_png=True):
    m = res["machine"]
    lines = [
        "# bpm_jax benchmarks",
        "",
        f"Command: `{res['command']}` (from the repository root){' — QUICK run: tiny sizes, not for quoting' if res['quick'] else ''}",
        "",
        f"Date: {res['date']}; wall time {m.get('wall_s')} s.",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores ({m.get('affinity')} usable), {m.get('memory')}; "
        f"{m['platform']}; Python {m['python']}, jax {m['jax']} (jaxlib {m['jaxlib']}, backend {m['backend']}), "
        f"NumPy {m['numpy']}, SciPy {m['scipy']}, jitcdde {m['jitcdde']}; load average "
        f"{m.get('load_average_start')} at start, {m.get('load_average_end')} at end.",
        "",
        "Scenario: the issue's benchmark BHA, λ = (1, 1), Δ = 1/6, ηΠ = 0.2, ε = 0.1, w̃ = 2.45e-3, one "
        "non-ideal stabilizer with R̃* = 1e-2 (\"ideal\": R̃* = 0), RSS step 2e-2 at ξ = 1, vertical start; "
        "bpm_jax at steps_per_unit = 50 unless stated. Times are medians of repeats after a warm-up call "
        "(`block_until_ready` before the clock stops); compile = trace + lower + XLA compile, timed "
        "separately (AOT). Errors: max |Θ0 − Θ0_ref| in rad over samples every 0.2 ℓ1, against SciPy DOP853 "
        "(rtol 1e-12, contact switches located as events), unless the note says otherwise. "
        "'ratio' = time of the row / time of bpm_jax for the same work in the same run.",
        "",
    ]
    if res["targets"]:
        lines += ["## Targets", "", "| target | measured | goal | result |", "| --- | --- | --- | --- |"]
        for t in res["targets"]:
            verdict = ("**pass**" if t["passed"] else "**miss**") + (f" (×{t['factor']:.2f})" if t["factor"] else "")
            lines.append(f"| {t['name']} | {_g(t['measured'])} {t['unit']} | {t['kind']} {t['goal']:g} | {verdict} |")
        lines += ["", "Factor: measured/goal for ≥ goals, goal/measured for ≤ goals (> 1 passes).", ""]
    lines += ["## Results", "", "| case | method | setting | dtype | time | compile | error | throughput | ratio | note |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in res["rows"]:
        lines.append(
            f"| {r['case']} | {r['method']} | {r['setting']} | {r['dtype']} | {_time(r['seconds'])} | "
            f"{_g(r['compile_s'], '.2f') + ' s' if r['compile_s'] is not None else ''} | {_g(r['error'], '.2e')} | "
            f"{_g(r['throughput'])} {r['unit'] if r['throughput'] is not None else ''} | "
            f"{_g(r['ratio'], '.3g') + '×' if r['ratio'] is not None else ''} | {r['note']} |")
    if res["checks"]:
        lines += ["", "## Equality checks", "", "| check | value | tolerance | result |", "| --- | --- | --- | --- |"]
        for c in res["checks"]:
            lines.append(f"| {c['name']} | {c['value']:.2e} | {c['tol']:g} | {'ok' if c['passed'] else '**FAIL**'} |")
    if has_png:
        lines += ["", "## Work-precision", "", "![work-precision diagram](work_precision.png)", ""]
    if res["notes"]:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in res["notes"]]
    return "\n".join(lines) + "\n"
