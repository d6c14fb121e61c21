"""GPU mode of the benchmarks (issue 16): the batched and sweep cases on one accelerator.

    python3 -m benchmarks --gpu [--quick] [--out DIR] [--cases 10000,100000,1000000] [--platform auto]
    python3 -m benchmarks.gpu ...                                    (the same)

writes ``results_gpu.md`` and ``results_gpu.json`` into ``--out`` (default: this folder).

For each dtype (float32, then float64, each in its own child process: JAX's x64 switch
is process-wide) and each number of cases B, on one device:

- **batched**: ``jax.jit(jax.vmap(simulate))`` over B cases of (ηΠ, R̃*) (the
  benchmark BHA, ξ = 20 at spu = 50, 1000 steps; `FinalState` observer, so memory is
  the B rollout states, not B trajectories): compile seconds, then the best of 3 runs
  as case-steps per second;
- **sweep**: `bpm.sweep` of the same B cases (its chunked, vmapped rollout with the
  stability metrics), ``devices=[device]``: the first call (compile included) and a
  second one with new values.

Checks, printed and stored (a failed check makes the exit status 1): the batched final
directions equal the sweep's to rounding, and three cases equal a float64 `simulate`
on the CPU (to 1e-9 in float64, 1e-4 relative in float32).

`--platform auto` (default) takes the first CUDA/ROCm device and falls back to the CPU
with a note (CI has no GPU: the smoke test runs this mode at `--quick` sizes there);
`gpu` insists on one; `cpu` runs on the CPU. The device's name (`device_kind`) goes into
the results.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
DEFAULT_CASES = (10_000, 100_000, 1_000_000)
CPU_CASES = (1_000, 10_000)  # the CPU fallback's default sizes (a CPU is ~100× slower per case)
QUICK_CASES = (64, 256)


def parse(argv=None):
    ap = argparse.ArgumentParser(prog="python3 -m benchmarks --gpu", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes (the smoke test)")
    ap.add_argument("--out", default=str(HERE), help="folder for results_gpu.md and .json (default: benchmarks/)")
    ap.add_argument("--cases", default=None, help="comma-separated numbers of cases (default: 1e4,1e5,1e6 on a GPU)")
    ap.add_argument("--platform", default="auto", choices=("auto", "gpu", "cpu"))
    ap.add_argument("--dtypes", default="float32,float64", help="comma-separated dtypes to run (default: both)")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)  # float32 | float64: one dtype, JSON out
    return ap.parse_args(argv)


def _device(platform: str):
    import jax

    if platform in ("auto", "gpu"):
        for name in ("cuda", "rocm", "gpu"):
            try:
                devs = jax.devices(name)
            except RuntimeError:
                continue
            if devs:
                return devs[0], None
        if platform == "gpu":
            raise SystemExit("benchmarks --gpu --platform gpu: JAX sees no GPU")
        return jax.devices("cpu")[0], "no GPU visible to JAX: ran on the CPU"
    return jax.devices("cpu")[0], None


def child(dtype_name: str, cases: list[int], quick: bool, platform: str) -> dict:
    import jax

    if dtype_name == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import bpm_jax as bpm

    from ._npmodel import BENCHMARK
    from .cases import sweep_fn, sweep_grid

    dtype = jnp.float32 if dtype_name == "float32" else jnp.float64
    device, note = _device(platform)
    L, spu = (2.0, 50) if quick else (20.0, 50)
    n = int(round(L * spu))
    p0, rss = BENCHMARK.params(dtype), BENCHMARK.rss(dtype)

    batched = jax.jit(sweep_fn(L, spu, observer=bpm.FinalState()))  # the CPU batched case's, at one state
    rows, checks = [], []
    for B in cases:
        eta, clr = sweep_grid(B, dtype)
        eta, clr = jax.device_put(eta, device), jax.device_put(clr, device)
        t0 = time.perf_counter()
        compiled = batched.lower(eta, clr).compile()
        t_compile = time.perf_counter() - t0
        best, out = float("inf"), None
        for k in range(3):
            e_k = eta * (1.0 + 1e-3 * k)
            t0 = time.perf_counter()
            out = jax.block_until_ready(compiled(e_k, clr))
            best = min(best, time.perf_counter() - t0)
        rows.append(dict(case="batched", cases=B, steps=n, compile_s=t_compile, seconds=best,
                         throughput=B * n / best, unit="case-steps/s"))
        final = np.asarray(out)  # the last run's, at ηΠ (1 + 2e-3)

        # the same cases as a batched Params (the last batched run's ηΠ)
        kw = dict(window=L / 4, chunk_size=min(B, 65536), devices=[device])
        t0 = time.perf_counter()
        res = bpm.sweep(p0.replace(eta_pi=eta * (1.0 + 2e-3), clearance=clr[:, None]), rss, L, spu, **kw)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        bpm.sweep(p0.replace(eta_pi=eta * (1.0 + 1e-3), clearance=clr[:, None]), rss, L, spu, **kw)
        second = time.perf_counter() - t0
        rows.append(dict(case="sweep", cases=B, steps=n, first_s=first, seconds=second,
                         throughput=B * n / second, unit="case-steps/s"))
        scale = float(np.max(np.abs(final)))
        diff = float(np.max(np.abs(np.asarray(res.final_direction) - final)))
        tol = (1e-5 if dtype_name == "float32" else 1e-12) * scale
        checks.append(dict(name=f"batched = sweep final directions ({B} cases)", value=diff, tol=tol,
                           passed=bool(diff <= tol)))
    # three cases against a float64 simulate on the CPU
    with jax.default_device(jax.devices("cpu")[0]), jax.enable_x64(True):
        idx = np.linspace(0, cases[-1] - 1, 3).astype(int)
        e_all, r_all = (np.asarray(x, np.float64) for x in sweep_grid(cases[-1], jnp.float64))
        ref = np.stack([np.asarray(bpm.simulate(BENCHMARK.params().replace(eta_pi=float(e_all[i] * (1.0 + 2e-3)),
                                                                           clearance=float(r_all[i])),
                                                rss, L, spu, observer=bpm.FinalState()).hole_direction)
                        for i in idx])
    got = final[idx].astype(np.float64)
    rel = float(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))
    tol = 1e-4 if dtype_name == "float32" else 1e-9
    checks.append(dict(name="three cases = float64 simulate on the CPU (relative)", value=rel, tol=tol,
                       passed=bool(rel <= tol)))
    return dict(dtype=dtype_name, device=str(device), device_kind=getattr(device, "device_kind", "?"),
                platform=device.platform, note=note, rows=rows, checks=checks)


def main(argv=None) -> int:
    args = parse(argv)
    if args.cases:
        cases = [int(float(c)) for c in args.cases.split(",")]
    elif args.quick:
        cases = list(QUICK_CASES)
    else:
        cases = None  # chosen by the child from its device
    if args.child:
        if cases is None:
            device, _ = _device(args.platform)
            cases = list(DEFAULT_CASES if device.platform != "cpu" else CPU_CASES)
        print(json.dumps(child(args.child, cases, args.quick, args.platform)))
        return 0
    results, failed = [], False
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    dtypes = [d.strip() for d in args.dtypes.split(",") if d.strip()]
    bad = sorted(set(dtypes) - {"float32", "float64"})
    if bad or not dtypes:
        raise SystemExit(f"--dtypes takes float32 and/or float64, got {args.dtypes!r}")
    for dt in dtypes:
        cmd = [sys.executable, "-m", "benchmarks.gpu", "--child", dt, "--platform", args.platform]
        if args.quick:
            cmd.append("--quick")
        if args.cases:
            cmd += ["--cases", args.cases]
        print("== " + " ".join(cmd[1:]), flush=True)
        proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            print(proc.stdout[-3000:], proc.stderr[-3000:], file=sys.stderr)
            results.append(dict(dtype=dt, error=(proc.stderr.strip().splitlines() or ["failed"])[-1]))
            failed = True
            continue
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        failed |= not all(c["passed"] for c in r["checks"])
        results.append(r)
    import jax

    meta = dict(date=datetime.datetime.now().isoformat(timespec="seconds"), jax=jax.__version__,
                command="python3 -m benchmarks --gpu" + "".join(f" {a}" for a in (sys.argv[1:] if argv is None
                                                                               else argv) if a != "--gpu"))
    md = render(meta, results)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results_gpu.md").write_text(md)
    (out / "results_gpu.json").write_text(json.dumps(dict(meta=meta, results=results), indent=1) + "\n")
    print(md)
    return 1 if failed else 0


def render(meta: dict, results: list[dict]) -> str:
    lines = ["# GPU mode: batched rollouts and sweeps on one device (issue 16)", "",
             f"`{meta['command']}`, {meta['date']}, JAX {meta['jax']}. The benchmark BHA (one non-ideal "
             "stabilizer), spu = 50; each dtype in its own process. Throughput is case-steps per second "
             "(best of 3 for the batched rollout; the sweep's second call).", ""]
    for r in results:
        if "error" in r:
            lines += [f"## {r['dtype']}: error", "", f"`{r['error']}`", ""]
            continue
        lines += [f"## {r['dtype']} on {r['device_kind']} ({r['platform']})", ""]
        if r.get("note"):
            lines += [f"Note: {r['note']}.", ""]
        lines += ["| case | cases | steps | compile / first call [s] | run [s] | case-steps/s |",
                  "|---|---|---|---|---|---|"]
        for row in r["rows"]:
            c = row.get("compile_s", row.get("first_s"))
            lines.append(f"| {row['case']} | {row['cases']} | {row['steps']} | {c:.2f} | {row['seconds']:.3f} | "
                         f"{row['throughput']:.3g} |")
        lines += ["", "| check | value | tolerance | passed |", "|---|---|---|---|"]
        for c in r["checks"]:
            lines.append(f"| {c['name']} | {c['value']:.2e} | {c['tol']:.1e} | {'yes' if c['passed'] else 'NO'} |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
