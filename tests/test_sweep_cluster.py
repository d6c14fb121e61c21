"""A sweep on a local Dask cluster of 2 worker processes (issue 18) equals the
single-process sweep exactly, also with a worker killed mid-sweep, and a seeded sample
gives the same cases and results whatever the number of processes. One cluster serves
the module; its workers inherit the persistent compilation cache of conftest.py."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

import bpm_jax as bpm
from bpm_jax._sweep import METRICS

distributed = pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

P = bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.2, epsilon=0.1, weight=2.45e-3, clearance=1e-2)
RSS = bpm.rss_step(1.0, (2e-2, 0.0))
KW = dict(window=1.0, chunk_size=2)
L, SPU = 4.0, 10


def _equal(a, b):
    # the same chunk program on the same cases in every process: equal bit for bit (the
    # workers' XLA flags and devices are the client's, checked below; a worker given two
    # CPU devices shards its chunks, a different program that agrees only to rounding)
    assert a.shape == b.shape
    for f in METRICS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    for k in a.cases:
        np.testing.assert_array_equal(a.cases[k], b.cases[k], err_msg=k)


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                       silence_logs=40)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def _environment():
    import jax

    return os.environ.get("XLA_FLAGS", ""), len(jax.devices())


def test_two_workers_equal_the_single_process_sweep(client, tmp_path):
    mine = _environment()
    for worker in client.run(_environment).values():
        assert tuple(worker) == mine  # the same XLA flags and devices
    grid = {"eta_pi": [0.15, 0.25, 0.4], "clearance": [0.0, 5e-3]}
    ref = bpm.sweep(P, RSS, L, SPU, grid=grid, **KW)
    got = bpm.sweep(P, RSS, L, SPU, grid=grid, store=tmp_path / "s", cluster=client, **KW)
    _equal(got, ref)
    # the cluster still has its two worker processes (which of them ran which chunk is
    # the scheduler's choice; the killed-worker test below needs both)
    assert len(client.nthreads()) == 2
    # a seeded sample: the same cases and metrics on 2 processes as on 1
    s = bpm.Samples(7, {"eta_pi": bpm.Uniform(0.15, 0.45), "clearance": bpm.Uniform(0.0, 1e-2)}, "random", seed=5)
    one = bpm.sweep(P, RSS, L, SPU, samples=s, **KW)
    two = bpm.sweep(P, RSS, L, SPU, samples=s, store=tmp_path / "r", cluster=client, **KW)
    _equal(two, one)


def test_a_killed_worker_still_completes_identically(client, tmp_path):
    grid = {"eta_pi": np.linspace(0.15, 0.45, 10), "clearance": np.linspace(0.0, 1e-2, 6)}
    ref = bpm.sweep(P, RSS, L, SPU, grid=grid, **KW)
    pids = list(client.run(os.getpid).values())
    killed = []

    def kill_one(done, total):
        if not killed:
            killed.append(done)
            os.kill(pids[0], signal.SIGKILL)

    got = bpm.sweep(P, RSS, L, SPU, grid=grid, store=tmp_path / "s", cluster=client, progress=kill_one, **KW)
    assert killed and killed[0] < 60  # the worker died with chunks still to do
    _equal(got, ref)
    client.wait_for_workers(2, timeout=120)  # the nanny restarts it
    assert pids[0] not in client.run(os.getpid).values()
