"""Count JAX traces and XLA compiles (test helper): "no recompilation" is checked as a
behaviour, never as a timing. The seconds are recorded too, for the suite's opt-in
compile report (tests/conftest.py), not for assertions."""

from __future__ import annotations

import contextlib

import jax.monitoring

_TRACE = "/jax/core/compile/jaxpr_trace_duration"
_LOWER = "/jax/core/compile/jaxpr_to_mlir_module_duration"
_COMPILE = "/jax/core/compile/backend_compile_duration"
_EVENTS = (_TRACE, _LOWER, _COMPILE)
_counters: list[Counts] = []


def _listener(name, duration, **kwargs):
    for c in _counters:
        if name in c:
            c[name] += 1
            c.seconds[name] += duration
            if name == _COMPILE and duration >= 0.5:  # the programs that cost something
                c.slow.append((kwargs.get("fun_name", "?"), round(duration, 2)))


jax.monitoring.register_event_duration_secs_listener(_listener)


class Counts(dict):
    """Events seen (by name), and `seconds` spent in each."""

    def __init__(self):
        super().__init__({e: 0 for e in _EVENTS})
        self.seconds = {e: 0.0 for e in _EVENTS}
        self.slow: list[tuple[str, float]] = []

    @property
    def traces(self) -> int:
        return self[_TRACE]

    @property
    def compiles(self) -> int:
        return self[_COMPILE]

    def report(self) -> dict:
        """Compiles and seconds spent tracing, lowering and compiling, and the
        compiles of at least 0.5 s as (program name, seconds)."""
        return dict(compiles=self.compiles, trace_s=self.seconds[_TRACE], lower_s=self.seconds[_LOWER],
                    compile_s=self.seconds[_COMPILE], slow=self.slow)


@contextlib.contextmanager
def count_compiles():
    """``with count_compiles() as c: ...`` then ``c.traces``, ``c.compiles``."""
    c = Counts()
    _counters.append(c)
    try:
        yield c
    finally:
        _counters.remove(c)
