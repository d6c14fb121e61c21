import os
import shutil
import tempfile

# One persistent compilation cache for the whole run, created fresh (cold) by the
# first process: test modules (whose in-memory executables are dropped after each
# module, below), pytest-xdist workers, CLI subprocesses and notebook kernels inherit
# the variables and reuse what another process has compiled. Set before JAX is
# imported, which reads them as its defaults.
_OWN_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ
if _OWN_CACHE:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="bpm-jax-test-cache-")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.05")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
# LAPACK calls here are tiny (≤ 260²): BLAS threads only contend with the other worker
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# The suite's time is mostly XLA:CPU compiles of programs that then run for
# milliseconds: LLVM's optimisation level 0 compiles them in about 25 % less CPU time
# (tests/test_simulate.py: 143 s → 107 s) and runs them a little slower. Tests only;
# benchmarks and users keep XLA's default. Inherited by subprocesses and kernels.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()
# XLA:CPU's classic emitters compile this code's programs 2–3× faster than its MLIR fusion
# emitters (`bpm_jax._compile`, which sets the same option on the library's own top-level
# programs); here the tests' own jits, grads, kernels and subprocesses get it too.
if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ["XLA_FLAGS"] + " --xla_cpu_use_fusion_emitters=false").strip()

import jax  # noqa: E402

# Tight comparisons need float64; the library itself never flips this flag.
jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_code():
    """Drop JAX's compiled executables after each test module.

    Every XLA:CPU executable keeps memory mappings for its code; a single process
    compiling the whole suite's programs exceeds the kernel's mapping limit
    (vm.max_map_count, 65530 by default) and LLVM then crashes inside a compile.
    Modules share few programs, and the persistent cache above brings back those
    they do share without compiling them again.
    """
    yield
    jax.clear_caches()


# Opt-in profile of where the suite's time goes: BPM_TEST_COMPILE_REPORT=DIR writes, per
# process, each test's number of XLA compiles and seconds spent tracing/lowering and
# compiling (JSON lines), e.g. to find the tests that dominate the wall time.
_REPORT = os.environ.get("BPM_TEST_COMPILE_REPORT")
if _REPORT:
    import json
    import time

    from compile_count import count_compiles

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_call(item):
        t0 = time.perf_counter()
        with count_compiles() as counts:
            yield
        row = dict(test=item.nodeid, wall=time.perf_counter() - t0, **counts.report())
        os.makedirs(_REPORT, exist_ok=True)
        with open(os.path.join(_REPORT, f"compiles-{os.getpid()}.jsonl"), "a") as f:
            f.write(json.dumps(row) + "\n")


def pytest_sessionfinish(session, exitstatus):
    # the controller (not an xdist worker) removes the cache it created
    if _OWN_CACHE and not hasattr(session.config, "workerinput"):
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
