"""Calibration of `fit_params`' standard errors against a Monte-Carlo spread.

Run from the repository root: ``python3 benchmarks/calibration.py [--draws 40]
[--seed 0]``. The configuration is `tests/test_inverse.py`'s
(`test_fit_params_recovers_truth_with_standard_errors`, which runs 8 draws): the
benchmark BHA with ηΠ = 0.5, walk 0.1, one non-ideal stabilizer R̃* = 1e-3 and a
four-piece RSS schedule over ξ = 20 at steps_per_unit 10; the hole direction is
observed every 0.2 ℓ1 with Gaussian noise of 1e-4 rad in both planes, and ηΠ, walk
and the clearance are fitted from (0.4, 0.05, 1.5e-3).

Prints, per fitted parameter, the sample standard deviation of the estimates over
the draws divided by the mean Gauss–Newton standard error (1 for calibrated errors;
with N draws the sample spread itself scatters by about 1/√(2(N − 1)), 11 % at 40),
the root-mean-square z-score, and how many draws fell within 3.5 standard errors.
"""

from __future__ import annotations

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import bpm_jax as bpm  # noqa: E402
from bpm_jax._inverse import DirectionRecord, fit_params  # noqa: E402

NAMES = ("eta_pi", "walk", "clearance")
TRUE = np.array([0.5, 0.1, 1e-3])
SIGMA = 1e-4
L, SPU = 20.0, 10


def main(draws: int, seed: int) -> None:
    truth = bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.5, epsilon=0.1, weight=2.45e-3,
                       clearance=1e-3, walk=0.1)
    rss = bpm.rss_piecewise((1.0, 7.0, 14.0), [(0.0, 0.0), (2e-2, -1e-2), (-1e-2, 2e-2), (0.0, 0.0)])
    clean = bpm.simulate(truth, rss, L, SPU)
    xi = np.asarray(clean.xi)[::2]
    start = truth.replace(eta_pi=0.4, walk=0.05, clearance=1.5e-3)
    rng = np.random.default_rng(seed)
    est, se = [], []
    for _ in range(draws):
        obs = DirectionRecord(xi, np.asarray(clean.hole_inclination)[::2] + SIGMA * rng.normal(size=xi.shape),
                              np.asarray(clean.hole_azimuth_arc)[::2] + SIGMA * rng.normal(size=xi.shape))
        res = fit_params(start, obs, rss, which=NAMES, length=L, steps_per_unit=SPU)
        if not res.converged:
            raise RuntimeError("a fit did not converge")
        est.append([float(res.estimates[n]) for n in NAMES])
        se.append([float(res.standard_errors[n]) for n in NAMES])
    est, se = np.array(est), np.array(se)
    ratio = np.std(est, axis=0, ddof=1) / se.mean(axis=0)
    z = (est - TRUE) / se
    within = np.sum(np.all(np.abs(z) < 3.5, axis=1))
    print(f"{draws} draws (seed {seed}), noise {SIGMA:g} rad")
    print("| parameter | Monte-Carlo std / mean standard error | rms z |")
    print("| --- | --- | --- |")
    for k, n in enumerate(NAMES):
        print(f"| {n} | {ratio[k]:.2f} | {np.sqrt(np.mean(z[:, k] ** 2)):.2f} |")
    print(f"draws with every estimate within 3.5 standard errors: {within}/{draws}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    main(a.draws, a.seed)
