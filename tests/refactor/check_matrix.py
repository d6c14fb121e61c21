"""The refactored core reproduces the pre-refactor code paths (issue 14's matrix).

`reference/*.npz` was written by `matrix.py` at the commit before the one-core
refactor (cbcf695). Kinematics × walls (± gauge, smoothed, profile) × front ends
(simulate, grad, checkpointed grad, vmap, sweep, steady state, contact tangent)
and the solver entry points must agree to 1e-12 (the order of some operations
changed). Deleted with `matrix.py` once the refactor is done.

Not part of the default suite (it recompiles every combination, ~25 min on two
cores); run it explicitly while refactoring the core:
``python -m pytest -n 2 tests/refactor/check_matrix.py``.
"""

import os

import jax
import numpy as np
import pytest

from . import matrix

jax.config.update("jax_enable_x64", True)

@pytest.fixture(autouse=True)
def _release_per_case():
    # every case compiles ~20 programs: release them after each (see conftest.py)
    yield
    jax.clear_caches()


NAMES = [n for n in matrix.CASE_NAMES if os.path.exists(os.path.join(matrix.REFERENCE, n + ".npz"))]


@pytest.mark.parametrize("name", NAMES)
def test_matches_pre_refactor(name):
    ref = np.load(os.path.join(matrix.REFERENCE, name + ".npz"))
    new = matrix.compute([name])
    assert set(ref.files) <= set(new), set(ref.files) - set(new)
    for key in ref.files:
        a, b = np.asarray(new[key]), ref[key]
        assert a.shape == b.shape, key
        scale = max(1.0, float(np.max(np.abs(b)))) if b.size else 1.0
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale, err_msg=key)
