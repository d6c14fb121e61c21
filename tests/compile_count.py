"""Count JAX traces and XLA compiles (test helper): "no recompilation" is checked as a
behaviour, never as a timing."""

from __future__ import annotations

import contextlib

import jax.monitoring

_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/backend_compile_duration")
_counters: list[dict] = []


def _listener(name, duration, **kwargs):
    for c in _counters:
        if name in c:
            c[name] += 1


jax.monitoring.register_event_duration_secs_listener(_listener)


class Counts(dict):
    @property
    def traces(self) -> int:
        return self[_EVENTS[0]]

    @property
    def compiles(self) -> int:
        return self[_EVENTS[1]]


@contextlib.contextmanager
def count_compiles():
    """``with count_compiles() as c: ...`` then ``c.traces``, ``c.compiles``."""
    c = Counts({e: 0 for e in _EVENTS})
    _counters.append(c)
    try:
        yield c
    finally:
        _counters.remove(c)
