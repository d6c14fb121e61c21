"""Durable sweeps (issue 18): the Parquet store, resume, corruption, conversions, sampling
and summary statistics. Every stored result is compared with the in-memory sweep, an
uninterrupted run, or SciPy's own samplers and intervals; the sweeps are tiny (ξ = 4 at
10 steps per ℓ1, chunks of 2 cases) and share one compiled chunk program."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bpm_jax as bpm
from bpm_jax._sweep import METRICS

pytest.importorskip("pyarrow")

P = bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.2, epsilon=0.1, weight=2.45e-3, clearance=1e-2)
RSS = bpm.rss_step(1.0, (2e-2, 0.0))
GRID = {"eta_pi": [0.15, 0.25, 0.4], "clearance": [0.0, 5e-3]}
KW = dict(window=1.0, chunk_size=2)
L, SPU = 4.0, 10


def _equal(a, b):
    assert a.shape == b.shape
    for f in METRICS:
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype, f
        np.testing.assert_array_equal(x, y, err_msg=f)
    assert set(a.cases) == set(b.cases)
    for k in a.cases:
        np.testing.assert_array_equal(a.cases[k], b.cases[k], err_msg=k)


@pytest.fixture(scope="module")
def ref():
    return bpm.sweep(P, RSS, L, SPU, grid=GRID, **KW)


def test_store_equals_the_in_memory_sweep_and_reads_back(ref, tmp_path):
    path = tmp_path / "s"
    got = bpm.sweep(P, RSS, L, SPU, grid=GRID, store=path, **KW)
    _equal(got, ref)
    _equal(bpm.load_sweep(path), ref)
    assert bpm.sweep(P, RSS, L, SPU, grid=GRID, store=tmp_path / "t", collect=False, **KW) == tmp_path / "t"
    man = json.loads((path / "_manifest.json").read_text())
    assert man["n_chunks"] == 3 and man["swept"] == ["eta_pi", "clearance"] and man["code_version"]["bpm_jax"]
    assert len(list(path.glob("chunk-*.parquet"))) == 3
    # pandas reads the folder directly (the manifest's leading underscore is skipped)
    import pandas as pd

    raw = pd.read_parquet(path).sort_values("case")
    np.testing.assert_array_equal(raw["growth_rate"], ref.growth_rate.ravel())
    np.testing.assert_array_equal(raw["clearance_1"], ref.cases["clearance"][..., 0].ravel())
    df = ref.to_dataframe()
    assert list(df.columns[:2]) == ["eta_pi", "clearance_1"] and len(df) == 6
    np.testing.assert_array_equal(df["curvature_2"], ref.curvature[..., 0].ravel())
    assert list(df["status"]) == list(ref.status_names().ravel())
    ds = bpm.load_sweep(path).to_xarray()
    np.testing.assert_array_equal(ds["eta_pi"], GRID["eta_pi"])
    np.testing.assert_array_equal(ds["growth_rate"].sel(eta_pi=0.25, clearance=5e-3), ref.growth_rate[1, 1])
    np.testing.assert_array_equal(ds["curvature"].sel(plane=3), ref.curvature[..., 1])
    # the plot functions read a stored sweep
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = bpm.plot.stability_map(bpm.load_sweep(path))
    np.testing.assert_array_equal(fig.axes[0].collections[0].get_array().reshape(2, 3), ref.growth_rate.T)
    plt.close(fig)


class _Stop(Exception):
    pass


def _stop_after(n):
    def cb(done, total):
        if done >= n:
            raise _Stop
    return cb


def test_resume_equals_an_uninterrupted_run(ref, tmp_path):
    path = tmp_path / "s"
    with pytest.raises(_Stop):
        bpm.sweep(P, RSS, L, SPU, grid=GRID, store=path, progress=_stop_after(4), **KW)
    assert sorted(p.name[:12] for p in path.glob("chunk-*")) == ["chunk-000000", "chunk-000001"]
    assert not list(path.glob(".tmp-*"))
    with pytest.raises(ValueError, match="incomplete"):
        bpm.load_sweep(path)
    with pytest.raises(ValueError, match="exists already"):
        bpm.sweep(P, RSS, L, SPU, grid=GRID, store=path, **KW)
    with pytest.raises(ValueError, match="different sweep.*cases"):
        bpm.sweep(P, RSS, L, SPU, grid={**GRID, "eta_pi": [0.15, 0.25, 0.41]}, store=path, resume=True, **KW)
    with pytest.raises(ValueError, match="different sweep.*window"):
        bpm.sweep(P, RSS, L, SPU, grid=GRID, store=path, resume=True, window=1.5, chunk_size=2)
    calls = []
    got = bpm.sweep(P, RSS, L, SPU, grid=GRID, store=path, resume=True, progress=lambda d, t: calls.append(d), **KW)
    assert calls == [6]  # only the third chunk was computed
    _equal(got, ref)
    calls.clear()
    _equal(bpm.sweep(P, RSS, L, SPU, grid=GRID, store=path, resume=True, progress=lambda d, t: calls.append(d),
                     **KW), ref)
    assert calls == []  # nothing left to do


def test_corrupted_or_partial_chunks_are_recomputed(ref, tmp_path):
    path = tmp_path / "s"
    bpm.sweep(P, RSS, L, SPU, grid=GRID, store=path, **KW)
    files = sorted(path.glob("chunk-*.parquet"))
    data = bytearray(files[0].read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped bit pattern in the middle of chunk 0
    files[0].write_bytes(bytes(data))
    files[2].write_bytes(files[2].read_bytes()[:-40])  # chunk 2 cut short (a partial write)
    (path / ".tmp-xyz-chunk-000001.parquet").write_bytes(b"PAR1")  # a temp file of a killed run
    with pytest.raises(ValueError, match="chunks \\[0, 2\\]"):
        bpm.load_sweep(path)
    calls = []
    got = bpm.sweep(P, RSS, L, SPU, grid=GRID, store=path, resume=True, progress=lambda d, t: calls.append(d), **KW)
    assert calls == [4, 6]  # chunks 0 and 2 again (chunk 1 was kept)
    assert not list(path.glob(".tmp-*"))  # the killed run's temp file is gone
    _equal(got, ref)
    _equal(bpm.load_sweep(path), ref)
    # a damaged manifest is named, not a JSONDecodeError from deep inside
    (path / "_manifest.json").write_text('{"format": "bpm_jax.sweep/1", "finger')
    with pytest.raises(ValueError, match="not a readable sweep manifest"):
        bpm.load_sweep(path)
    with pytest.raises(ValueError, match="not a readable sweep manifest"):
        bpm.sweep(P, RSS, L, SPU, grid=GRID, store=path, resume=True, **KW)


def test_rss_scale_is_the_force_schedule_times_the_factor(ref):
    s = bpm.Samples(2, {"rss_scale": bpm.Uniform(0.5, 1.5)}, method="random", seed=11)
    got = bpm.sweep(P.replace(eta_pi=0.25), RSS, L, SPU, samples=s, **KW)
    scales = got.cases["rss_scale"]
    assert scales.shape == (2,) and got.swept == ("rss_scale",)
    for i, f in enumerate(scales):
        one = bpm.sweep(P, bpm.rss_step(1.0, (2e-2 * f, 0.0)), L, SPU, grid={"eta_pi": [0.25, 0.25]}, **KW)
        for k in ("final_direction", "curvature", "growth_rate", "max_contact_force"):
            np.testing.assert_allclose(getattr(got, k)[i], getattr(one, k)[0], rtol=1e-12, atol=1e-18, err_msg=k)


def test_float32_sweep_round_trips_through_the_store(tmp_path):
    p32 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), P)
    grid = {"eta_pi": np.asarray([0.2, 0.3], np.float32)}
    mem = bpm.sweep(p32, RSS, L, SPU, grid=grid, **KW)
    got = bpm.sweep(p32, RSS, L, SPU, grid=grid, store=tmp_path / "s", **KW)
    assert got.curvature.dtype == np.float32 and got.pitch.dtype == np.float32
    _equal(got, mem)


# -- sampling --------------------------------------------------------------------------------------


def _dists():
    return {"eta_pi": bpm.Uniform(0.15, 0.5), "walk": bpm.Normal(0.0, 0.05), "epsilon": bpm.LogNormal(-2.3, 0.2),
            "clearance": bpm.Truncated(bpm.Normal(5e-3, 4e-3), 0.0, 1e-2)}


@pytest.mark.parametrize("method", ["random", "lhs", "sobol"])
def test_samples_are_scipys_draws_in_any_chunking(method):
    from scipy import stats
    from scipy.stats import qmc

    n, seed, d = 32, 7, 4
    s = bpm.Samples(n, _dists(), method=method, seed=seed)
    u = {"random": lambda: np.random.default_rng(seed).random((n, d)),
         "lhs": lambda: qmc.LatinHypercube(d, seed=seed).random(n),
         "sobol": lambda: qmc.Sobol(d, seed=seed).random(n)}[method]()
    want = {"eta_pi": stats.uniform(0.15, 0.35).ppf(u[:, 0]), "walk": stats.norm(0.0, 0.05).ppf(u[:, 1]),
            "epsilon": stats.lognorm(0.2, scale=np.exp(-2.3)).ppf(u[:, 2]),
            "clearance": stats.truncnorm(-5e-3 / 4e-3, 5e-3 / 4e-3, loc=5e-3, scale=4e-3).ppf(u[:, 3])}
    whole = s.values(0, n)
    for k in want:
        np.testing.assert_allclose(whole[k], want[k], rtol=1e-9, atol=1e-15, err_msg=k)
    # chunk by chunk, in any order, from a fresh object (another process): the same cases
    for cuts in ([0, 5, 6, 19, 32], [0, 16, 32]):
        fresh = bpm.Samples(n, _dists(), method=method, seed=seed)
        parts = [fresh.values(a, b) for a, b in reversed(list(zip(cuts[:-1], cuts[1:])))][::-1]
        for k in want:
            np.testing.assert_array_equal(np.concatenate([p[k] for p in parts]), whole[k])
    if method != "random":
        # the designs' defining property, independently of SciPy: every column puts exactly
        # one point in each of the n strata [i/n, (i+1)/n) (Latin hypercube; a scrambled
        # Sobol set of n = 2^5 points is a (0, 5, 1)-net in each coordinate)
        strata = np.floor(s.unit(0, n) * n).astype(int)
        for j in range(d):
            np.testing.assert_array_equal(np.sort(strata[:, j]), np.arange(n))
    other = bpm.Samples(n, _dists(), method=method, seed=seed + 1).values(0, n)
    assert not np.allclose(other["eta_pi"], whole["eta_pi"])


def test_sampled_sweep_runs_the_drawn_cases(ref):
    s = bpm.Samples(5, {"eta_pi": bpm.Uniform(0.15, 0.45), "clearance": bpm.Uniform(0.0, 1e-2)}, "sobol", seed=2)
    got = bpm.sweep(P, RSS, L, SPU, samples=s, **KW)
    v = s.values(0, 5)
    assert got.shape == (5,) and got.swept == ("eta_pi", "clearance")
    np.testing.assert_array_equal(got.cases["eta_pi"], v["eta_pi"])
    np.testing.assert_array_equal(got.cases["clearance"][:, 0], v["clearance"])
    listed = bpm.sweep([P.replace(eta_pi=float(e), clearance=float(c)) for e, c in zip(v["eta_pi"], v["clearance"])],
                       RSS, L, SPU, **KW)
    for k in ("growth_rate", "final_direction", "max_contact_force", "status"):
        np.testing.assert_allclose(getattr(got, k), getattr(listed, k), rtol=1e-13, atol=1e-300, err_msg=k)


def _fake(status, growth):
    n = len(status)
    z, z2 = np.zeros(n), np.zeros((n, 2))
    kw = {f.name: z for f in dataclasses.fields(bpm.SweepResult) if f.name not in ("shape", "cases", "swept",
                                                                                      "grid_axes")}
    kw.update(curvature=z2, final_direction=z2, final_tilt=z2, contact_fraction=z[:, None],
              max_contact_force=z[:, None], status=np.asarray(status, np.int8), growth_rate=np.asarray(growth),
              blew_up=np.asarray(status) == 4)
    return bpm.SweepResult(shape=(n,), cases={}, **kw)


def test_summary_intervals_are_scipys_and_cover():
    from scipy import stats

    rng = np.random.default_rng(0)
    status = rng.integers(0, 5, 200)
    s = bpm.sweep_summary(_fake(status, rng.normal(size=200)), quantiles=(0.1, 0.5), confidence=0.9)
    for i, name in enumerate(bpm.STATUS):
        k = int(np.sum(status == i))
        ci = stats.binomtest(k, 200).proportion_ci(confidence_level=0.9, method="exact")
        assert s.status[name][0] == k / 200
        np.testing.assert_allclose(s.status[name][1:], (ci.low, ci.high), rtol=1e-10)
    # metrics leave the blown-up cases out; the estimate is the order statistic x_(⌈nq⌉)
    assert s.counts["growth_rate"] == int(np.sum(status != 4))
    # the order-statistic interval of the median covers the true median ≥ 95% of the time
    hits = 0
    for _ in range(300):
        x = rng.normal(size=41)
        lo, hi = bpm.sweep_summary(_fake(np.ones(41, int), x), quantiles=0.5, metrics=["growth_rate"]).metrics[
            "growth_rate"][0, 1:]
        hits += lo <= 0.0 <= hi
        xs = np.sort(x)
        est = bpm.sweep_summary(_fake(np.ones(41, int), x), quantiles=0.3, metrics=["growth_rate"]).metrics[
            "growth_rate"][0, 0]
        assert est == xs[int(np.ceil(41 * 0.3)) - 1]
    assert 0.93 <= hits / 300 <= 0.995, hits


def test_bad_sampling_and_store_input_is_refused_before_compiling(tmp_path):
    with pytest.raises(ValueError, match="not a Params leaf"):
        bpm.sweep(P, RSS, L, SPU, samples=bpm.Samples(4, {"eta": bpm.Uniform(0, 1)}), **KW)
    with pytest.raises(ValueError, match="low < high"):
        bpm.Uniform(1.0, 0.5)
    with pytest.raises(ValueError, match="std must be > 0"):
        bpm.Normal(0.0, 0.0)
    with pytest.raises(ValueError, match="sigma"):
        bpm.LogNormal(0.0, -1.0)
    with pytest.raises(ValueError, match="zero probability"):
        bpm.Truncated(bpm.Uniform(0.0, 1.0), 2.0, 3.0)
    with pytest.raises(ValueError, match="method"):
        bpm.Samples(4, {"eta_pi": bpm.Uniform(0.1, 0.2)}, method="halton")
    with pytest.raises(ValueError, match="seed"):
        bpm.Samples(4, {"eta_pi": bpm.Uniform(0.1, 0.2)}, seed=-1)
    with pytest.raises(ValueError, match="n must be"):
        bpm.Samples(0, {"eta_pi": bpm.Uniform(0.1, 0.2)})
    with pytest.raises(ValueError, match="eta_pi"):  # a drawn value outside the leaf's range
        bpm.sweep(P, RSS, L, SPU, samples=bpm.Samples(64, {"eta_pi": bpm.Normal(0.0, 1.0)}), **KW)
    with pytest.raises(ValueError, match="not both"):
        bpm.sweep(P, RSS, L, SPU, grid=GRID, samples=bpm.Samples(4, {"eta_pi": bpm.Uniform(0.1, 0.2)}), **KW)
    with pytest.raises(ValueError, match="needs store"):
        bpm.sweep(P, RSS, L, SPU, grid=GRID, cluster="tcp://127.0.0.1:1", **KW)
    with pytest.raises(ValueError, match="rss_scale"):
        bpm.sweep(P, RSS, L, SPU, grid={"rss_scale": [1.0, np.nan]}, **KW)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "a.txt").write_text("x")
    with pytest.raises(ValueError, match="without a _manifest"):
        bpm.sweep(P, RSS, L, SPU, grid=GRID, store=tmp_path / "junk", **KW)
    with pytest.raises(ValueError, match="not a sweep store"):
        bpm.load_sweep(tmp_path / "junk")


_SCENARIO = """
title = "tiny sweep"
[params]
segments = [1.0, 1.0]
rss_position = 0.16666666666666666
eta_pi = 0.2
epsilon = 0.1
weight = 2.45e-3
clearance = 0.01
[rss]
step_at = 1.0
force = [0.02, 0.0]
[run]
length = 4.0
steps_per_unit = 10
[sweep]
eta_pi = [0.15, 0.25, 0.4]
clearance = [0.0, 0.005]
window = 1.0
chunk_size = 2
"""


def test_cli_sweep_writes_a_store_that_resume_completes(ref, tmp_path, capsys):
    from bpm_jax.__main__ import main

    sc = tmp_path / "tiny.toml"
    sc.write_text(_SCENARIO)
    out = tmp_path / "out"
    argv = ["sweep", str(sc), "--out", str(out), "--quiet", "--cpu-devices", "1"]
    assert main(argv) == 0
    store = out / "sweep_store"
    _equal(bpm.load_sweep(store), ref)  # the scenario is the module's sweep
    first = sorted(store.glob("chunk-*.parquet"))
    first[1].unlink()  # a chunk lost (as if the run had been interrupted there)
    assert main(argv + ["--resume"]) == 0
    assert sorted(store.glob("chunk-*.parquet")) == first  # the same bytes again (the checksum is in the name)
    _equal(bpm.load_sweep(store), ref)
    assert main(argv) == 0 and (out / "sweep.csv").exists()  # without --resume: a fresh store
    assert "wrote" in capsys.readouterr().out
