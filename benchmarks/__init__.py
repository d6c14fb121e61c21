"""Benchmarks of bpm_jax against the tools a user would pick instead (issue 6).

Run ``python3 -m benchmarks`` from the repository root (``--quick`` for tiny sizes).
Baselines: `numpy_loop` (the same fixed-step scheme as a plain NumPy loop),
`scipy_mos` (SciPy ``solve_ivp`` RK45 with a method-of-steps history; DOP853 with
located contact switches is the tight reference) and `jitcdde_dde` (jitcdde, optional:
``pip install '.[bench]'``).
"""
