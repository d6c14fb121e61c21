"""One sweep's chunks as tasks of a Dask distributed cluster (``sweep(..., cluster=...)``).

Each task evaluates one chunk with the jitted chunk program (`bpm_jax._sweep._Runner`,
built once per worker process and sweep) and writes it into the sweep's store, a
folder that every worker and the client see; it returns only the chunk index, so the
client never holds metrics. The client submits a bounded window of tasks (memory stays
bounded in the number of cases) and checks the store at the end:

- a task that raises is retried by Dask (``retries``);
- a task whose worker dies (killed, out of memory) is rescheduled by the scheduler on
  another worker (``distributed.scheduler.allowed-failures``);
- a chunk still missing or invalid in the store after all tasks is submitted again,
  for up to `rounds` rounds.

The results equal the single-process sweep's to the last bits when the workers have
the client's devices: every chunk is computed by the same program on the same cases,
whichever worker runs it (a worker with more devices shards its chunks, a different
program that agrees to rounding). Dask needs ``pip install
"bpm_jax[cluster]"``; the local sweep needs nothing of it.
"""

from __future__ import annotations

from itertools import islice
from typing import Any

import jax

__all__ = ["run_chunks"]


def _distributed():
    try:
        import distributed
    except ImportError as e:
        raise ImportError('sweep(cluster=...) needs Dask distributed: pip install "bpm_jax[cluster]"') from e
    return distributed


def _task(spec, path: str, manifest: dict, c: int, a: int, leaves: dict, runner, columns) -> int:
    """On a worker: evaluate chunk `c` (first case `a`) with the sweep's `runner(spec)`
    and write its `columns` to the store (both passed in by `bpm_jax._sweep`, which
    this module does not import)."""
    from ._store import Store

    with jax.enable_x64(spec.x64):  # the client's setting, whatever the worker's default
        metrics = runner(spec)(leaves)
    Store(path, manifest).write(c, columns(a, leaves, metrics))
    return c


def run_chunks(cluster: Any, spec, store, todo, cases, bounds, report, *, runner, columns, retries: int = 2,
               rounds: int = 3) -> None:
    """Run the chunks `todo` of a sweep on `cluster` (a ``distributed.Client``, a
    ``LocalCluster`` or a scheduler address) into `store`; `report(done)` after each."""
    distributed = _distributed()
    own = not isinstance(cluster, distributed.Client)
    client = distributed.Client(cluster) if own else cluster
    try:
        slots = max(1, sum(client.nthreads().values()))
        window = 2 * slots + 2
        finished = report.done0
        pending = list(todo)
        errors: list[str] = []
        for r in range(rounds):
            queue = iter(pending)
            ac = distributed.as_completed()

            def submit(c):
                a, b = bounds(c)
                ac.add(client.submit(_task, spec, str(store.path), store.manifest, c, a, cases.block(a, b), runner,
                                     columns, key=f"bpm-sweep-{spec.token[:12]}-{c}-{r}", pure=False, retries=retries))

            for c in islice(queue, window):
                submit(c)
            for fut in ac:
                try:
                    c = fut.result()
                except Exception as e:  # retried below if its chunk is still missing
                    errors.append(f"{fut.key}: {type(e).__name__}: {e}")
                else:
                    a, b = bounds(c)
                    finished += b - a
                    report(finished)
                nxt = next(queue, None)
                if nxt is not None:
                    submit(nxt)
            done = store.done()
            pending = [c for c in todo if c not in done]
            if not pending:
                return
        raise RuntimeError(f"sweep: chunks {pending[:10]} still missing after {rounds} rounds on the cluster; "
                           f"errors: {errors[-3:]}")
    finally:
        if own:
            client.close()
