"""Random and quasi-random cases for `sweep`, and summary statistics of a sweep.

`Samples` draws ``n`` cases from distributions over `Params` leaves (and
``rss_scale``, the factor on the RSS force schedule), as points of the unit cube
mapped through each distribution's inverse CDF (SciPy's ``ppf``):

- ``method="random"``: independent draws, ``numpy.random.default_rng(seed).random((n, d))``;
- ``method="lhs"``: ``scipy.stats.qmc.LatinHypercube(d, seed=seed).random(n)``;
- ``method="sobol"``: ``scipy.stats.qmc.Sobol(d, seed=seed).random(n)`` (scrambled).

Case ``k`` is row ``k`` of that matrix whatever the chunk size, the number of
processes or the worker that runs it: the random and Sobol rows of a chunk are
generated directly (`PCG64.advance`, `Sobol.fast_forward`); the Latin hypercube, a
permutation over all ``n`` cases, is drawn once (``n · d`` numbers on the host).

`sweep_summary` reduces a `SweepResult` to the probability of each status and the
quantiles of each metric, each with a confidence interval.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from ._metrics import METRICS, STATUS, _columns

__all__ = ["Uniform", "Normal", "LogNormal", "Truncated", "Samples", "SweepSummary", "sweep_summary"]

_METHODS = ("random", "lhs", "sobol")


def _scipy_stats():
    try:
        from scipy import stats
    except ImportError as e:  # pragma: no cover - scipy ships with the sweeps/test extras
        raise ImportError('sampling needs SciPy: pip install "bpm_jax[sweeps]"') from e
    return stats


def _finite(name, v):
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    return float(v)


class _Distribution:
    """A one-dimensional distribution: `ppf` maps uniform points to values."""

    def ppf(self, u: np.ndarray) -> np.ndarray:
        raise NotImplementedError  # pragma: no cover - interface

    def cdf(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError  # pragma: no cover - interface

    def describe(self) -> dict:
        return {"kind": type(self).__name__, **dataclasses.asdict(self)}  # type: ignore[call-overload]


@dataclasses.dataclass(frozen=True)
class Uniform(_Distribution):
    """Uniform on ``[low, high]`` (``low < high``)."""

    low: float
    high: float

    def __post_init__(self):
        lo, hi = _finite("Uniform low", self.low), _finite("Uniform high", self.high)
        if not lo < hi:
            raise ValueError(f"Uniform needs low < high, got low = {lo}, high = {hi}")

    def ppf(self, u):
        return _scipy_stats().uniform.ppf(u, loc=self.low, scale=self.high - self.low)

    def cdf(self, x):
        return _scipy_stats().uniform.cdf(x, loc=self.low, scale=self.high - self.low)


@dataclasses.dataclass(frozen=True)
class Normal(_Distribution):
    """Normal with mean `mean` and standard deviation `std` > 0."""

    mean: float
    std: float

    def __post_init__(self):
        _finite("Normal mean", self.mean)
        if not _finite("Normal std", self.std) > 0:
            raise ValueError(f"Normal std must be > 0, got {self.std!r}")

    def ppf(self, u):
        return _scipy_stats().norm.ppf(u, loc=self.mean, scale=self.std)

    def cdf(self, x):
        return _scipy_stats().norm.cdf(x, loc=self.mean, scale=self.std)


@dataclasses.dataclass(frozen=True)
class LogNormal(_Distribution):
    """Log-normal: ``log x`` is normal with mean `mu` and standard deviation `sigma` > 0
    (the median is ``exp(mu)``); for positive leaves such as ηΠ or a clearance."""

    mu: float
    sigma: float

    def __post_init__(self):
        _finite("LogNormal mu", self.mu)
        if not _finite("LogNormal sigma", self.sigma) > 0:
            raise ValueError(f"LogNormal sigma must be > 0, got {self.sigma!r}")

    def ppf(self, u):
        return _scipy_stats().lognorm.ppf(u, self.sigma, scale=math.exp(self.mu))

    def cdf(self, x):
        return _scipy_stats().lognorm.cdf(x, self.sigma, scale=math.exp(self.mu))


@dataclasses.dataclass(frozen=True)
class Truncated(_Distribution):
    """`base` (a `Normal`, `LogNormal` or `Uniform`) conditioned on ``low ≤ x ≤ high``
    (either bound may be ±inf; the interval must carry probability)."""

    base: Any
    low: float = -math.inf
    high: float = math.inf

    def __post_init__(self):
        if not isinstance(self.base, (Uniform, Normal, LogNormal)):
            raise ValueError(f"Truncated base must be a Uniform, Normal or LogNormal, got {self.base!r}")
        lo, hi = float(self.low), float(self.high)
        if math.isnan(lo) or math.isnan(hi) or not lo < hi:
            raise ValueError(f"Truncated needs low < high, got low = {self.low!r}, high = {self.high!r}")
        a, b = self._bounds()
        if not b > a:
            raise ValueError(f"Truncated: [{lo}, {hi}] has zero probability under {self.base!r}")

    def _bounds(self):
        return float(self.base.cdf(np.asarray(float(self.low)))), float(self.base.cdf(np.asarray(float(self.high))))

    def ppf(self, u):
        a, b = self._bounds()
        return np.clip(self.base.ppf(a + np.asarray(u) * (b - a)), self.low, self.high)

    def cdf(self, x):
        a, b = self._bounds()
        return np.clip((self.base.cdf(x) - a) / (b - a), 0.0, 1.0)

    def describe(self):
        return {"kind": "Truncated", "base": self.base.describe(), "low": float(self.low), "high": float(self.high)}


@dataclasses.dataclass(frozen=True, eq=False)
class Samples:
    """`n` cases drawn for `sweep(..., samples=...)`.

    **Arguments:**

    - `n`: number of cases (an integer ≥ 1; a power of 2 for ``"sobol"`` keeps its
      balance properties).
    - `distributions`: ``{name: distribution}``, a `Uniform`, `Normal`, `LogNormal` or
      `Truncated` per `Params` leaf (a per-stabilizer leaf such as ``clearance`` gets
      the same value at every stabilizer) or ``"rss_scale"`` (a factor on the whole
      RSS force schedule). The other leaves keep the base `Params`' values.
    - `method`: ``"random"`` (independent draws), ``"lhs"`` (Latin hypercube) or
      ``"sobol"`` (scrambled Sobol), through `numpy.random` and `scipy.stats.qmc`.
    - `seed`: an integer ≥ 0; the same seed gives the same cases whatever the chunk
      size or the number of processes.

    Column ``i`` of the unit points belongs to the ``i``-th entry of `distributions`.
    """

    n: int
    distributions: Mapping[str, Any]
    method: str = "random"
    seed: int = 0

    def __post_init__(self):
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n < 1:
            raise ValueError(f"Samples n must be an integer ≥ 1, got {self.n!r}")
        if not isinstance(self.distributions, Mapping) or not self.distributions:
            raise ValueError("Samples distributions must be a non-empty dict {name: distribution}")
        for k, d in self.distributions.items():
            if not isinstance(d, (Uniform, Normal, LogNormal, Truncated)):
                raise ValueError(f"Samples distributions[{k!r}] must be a Uniform, Normal, LogNormal or Truncated, "
                                 f"got {d!r}")
        if self.method not in _METHODS:
            raise ValueError(f"Samples method must be one of {_METHODS}, got {self.method!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"Samples seed must be an integer ≥ 0, got {self.seed!r}")
        object.__setattr__(self, "distributions", dict(self.distributions))
        object.__setattr__(self, "_lhs", None)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.distributions)

    def unit(self, a: int, b: int) -> np.ndarray:
        """Rows ``a`` to ``b`` (excluded) of the ``(n, d)`` unit points."""
        d = len(self.distributions)
        if self.method == "random":
            bitgen = np.random.PCG64(int(self.seed))
            bitgen.advance(a * d)  # one 64-bit draw per double: row a starts after a·d draws
            return np.random.Generator(bitgen).random((b - a, d))
        from scipy.stats import qmc

        if self.method == "sobol":
            s = qmc.Sobol(d, seed=int(self.seed))
            if a:
                s.fast_forward(a)
            with warnings.catch_warnings():  # balance is a property of the whole set, not of a chunk
                warnings.simplefilter("ignore", UserWarning)
                return s.random(b - a)
        if self._lhs is None:  # type: ignore[attr-defined]
            object.__setattr__(self, "_lhs", qmc.LatinHypercube(d, seed=int(self.seed)).random(int(self.n)))
        return self._lhs[a:b]  # type: ignore[attr-defined]

    def values(self, a: int, b: int) -> dict[str, np.ndarray]:
        """The sampled values of cases ``a`` to ``b``: ``{name: (b - a,)}``."""
        u = self.unit(a, b)
        return {k: np.asarray(dist.ppf(u[:, i]), dtype=float) for i, (k, dist) in enumerate(self.distributions.items())}

    def describe(self) -> dict:
        return {"n": int(self.n), "method": self.method, "seed": int(self.seed),
                "distributions": {k: d.describe() for k, d in self.distributions.items()}}

    def __getstate__(self):
        return {"n": self.n, "distributions": self.distributions, "method": self.method, "seed": self.seed}

    def __setstate__(self, state):
        for k, v in state.items():
            object.__setattr__(self, k, v)
        object.__setattr__(self, "_lhs", None)


# -- summary statistics ---------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SweepSummary:
    """Summary statistics of a sweep (`sweep_summary`).

    - `n`: number of cases.
    - `confidence`: the level of every interval (e.g. 0.95).
    - `status`: ``{status name: (probability, low, high)}``, the fraction of cases
      with that status and its Clopper–Pearson (exact binomial) interval.
    - `quantiles`: the quantile levels.
    - `metrics`: ``{column: (len(quantiles), 3)}``, per level the sample quantile
      (``numpy.quantile``, ``method="inverted_cdf"``) and the distribution-free interval
      from order statistics (``[x_(l), x_(u)]`` with binomial ranks; NaN where the
      sample is too small for the level). Metrics are over the cases that did not
      blow up, NaN values (a pitch without a cycle) left out; vector metrics per
      column (``curvature_2``, ``max_contact_force_1``, ...).
    - `counts`: ``{column: values used}``.
    """

    n: int
    confidence: float
    status: dict
    quantiles: tuple
    metrics: dict
    counts: dict

    def text(self) -> str:
        """A plain-text table."""
        pct = f"{100 * self.confidence:g}%"
        lines = [f"{self.n} cases; {pct} intervals", "status: probability [interval]"]
        for k, (p, lo, hi) in self.status.items():
            lines.append(f"  {k:<10} {p:.4f} [{lo:.4f}, {hi:.4f}]")
        lines.append("metric: " + ", ".join(f"q{q:g}" for q in self.quantiles) + " (estimate [interval])")
        for k, arr in self.metrics.items():
            cells = ", ".join(f"{e:.4g} [{lo:.4g}, {hi:.4g}]" for e, lo, hi in arr)
            lines.append(f"  {k}: {cells}")
        return "\n".join(lines)


def _clopper_pearson(k: int, n: int, confidence: float):
    beta = _scipy_stats().beta
    a = 1 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def _quantile_interval(x_sorted: np.ndarray, q: float, confidence: float):
    """Order-statistic interval of the q-quantile: ranks l, u (1-based) with
    P(l ≤ B < u) ≥ confidence for B ~ Binomial(n, q)."""
    binom = _scipy_stats().binom
    n = len(x_sorted)
    a = 1 - confidence
    lo_rank = int(binom.ppf(a / 2, n, q))  # P(B < l) ≤ a/2 for l = lo_rank (B ≤ lo_rank - 1)
    hi_rank = int(binom.ppf(1 - a / 2, n, q)) + 1
    lo = x_sorted[lo_rank - 1] if lo_rank >= 1 else np.nan
    hi = x_sorted[hi_rank - 1] if hi_rank <= n else np.nan
    return float(lo), float(hi)


def sweep_summary(result: Any, quantiles: Any = (0.05, 0.5, 0.95), confidence: float = 0.95,
                  metrics: Any = None) -> SweepSummary:
    """The probability of each status and the quantiles of each metric of a sweep, each
    with a confidence interval (`SweepSummary`).

    **Arguments:**

    - `result`: a `SweepResult` (e.g. of ``sweep(..., samples=...)``, or `load_sweep`'s).
    - `quantiles`: levels in (0, 1).
    - `confidence`: level of the intervals, in (0, 1).
    - `metrics`: metric names to summarise (default: every per-case metric).
    """
    qs = tuple(float(q) for q in np.atleast_1d(quantiles))
    if not qs or not all(0 < q < 1 for q in qs):
        raise ValueError(f"quantiles must lie in (0, 1), got {quantiles!r}")
    if not (isinstance(confidence, (int, float)) and 0 < confidence < 1):
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    names = METRICS if metrics is None else tuple(metrics)
    for k in names:
        if k not in METRICS:
            raise ValueError(f"unknown metric {k!r}; choose from {METRICS}")
    status = np.asarray(result.status).ravel()
    n = status.size
    st = {}
    for i, name in enumerate(STATUS):
        k = int(np.sum(status == i))
        st[name] = (k / n, *_clopper_pearson(k, n, confidence))
    ok = ~np.asarray(result.blew_up).ravel()
    out, counts = {}, {}
    for k in names:
        if k in ("status", "blew_up"):
            continue
        arr = np.asarray(getattr(result, k))
        flat = arr.reshape(n, -1).astype(float)
        for j, col in enumerate(_columns(k, arr.shape[len(result.shape):])):
            x = np.sort(flat[ok, j][np.isfinite(flat[ok, j])])
            counts[col] = x.size
            rows = []
            for q in qs:
                if x.size == 0:
                    rows.append((np.nan, np.nan, np.nan))
                    continue
                est = float(np.quantile(x, q, method="inverted_cdf"))
                rows.append((est, *_quantile_interval(x, q, confidence)))
            out[col] = np.asarray(rows)
    return SweepSummary(n=n, confidence=float(confidence), status=st, quantiles=qs, metrics=out, counts=counts)
