"""ESDIRK3(2)4L[2]SA of Kennedy & Carpenter (2003): 3rd order, L-stable, stiffly accurate.

The first stage is explicit, the three others share the diagonal ``γ``; the last
stage is the step result and lies at ``c = 1``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["GAMMA", "A", "B", "C"]

GAMMA = 1767732205903.0 / 4055673282236.0
A = np.array(
    [
        [0.0, 0.0, 0.0, 0.0],
        [GAMMA, GAMMA, 0.0, 0.0],
        [2746238789719.0 / 10658868560708.0, -640167445237.0 / 6845629431997.0, GAMMA, 0.0],
        [
            1471266399579.0 / 7840856788654.0,
            -4482444167858.0 / 7529755066697.0,
            11266239266428.0 / 11593286722821.0,
            GAMMA,
        ],
    ]
)
B = A[-1].copy()
C = A.sum(axis=1)
