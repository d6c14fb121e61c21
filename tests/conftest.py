import jax

# Tight comparisons need float64; the library itself never flips this flag.
jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_code():
    """Drop JAX's compiled executables after each test module.

    Every XLA:CPU executable keeps memory mappings for its code; a single process
    compiling the whole suite's programs exceeds the kernel's mapping limit
    (vm.max_map_count, 65530 by default) and LLVM then crashes inside a compile.
    Modules share few programs, so clearing costs little.
    """
    yield
    jax.clear_caches()
