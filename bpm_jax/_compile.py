"""How bpm_jax compiles its own programs: `jit`, a `jax.jit` that picks XLA's
faster-compiling CPU emitters for the programs a user calls directly.

The library's programs are many small fusions in nested loops (the step, its
stages, the contact solve). XLA:CPU's default MLIR fusion emitters spend longer
compiling them than its classic emitters (2.4× the XLA compile seconds of the test
suite), and the compiled programs run no faster (``python -m benchmarks.latency`` measures both side by side). So every
bpm_jax entry point is jitted with `jit`: a call at the top level (not inside a
user's `jax.jit` or `jax.grad`; a top-level `jax.vmap` or `jax.jacfwd` of it is
still a top-level program) compiles with the option
``xla_cpu_use_fusion_emitters=False``, which only XLA:CPU reads. JAX accepts
compiler options on top-level programs only (not under `jax.grad`, even at the
top: its linearisation stages the program), so a call inside the user's own `jit`
or `grad` is the plain `jax.jit` and compiles as the user's program does.

The choice is the user's when they make it: if ``XLA_FLAGS`` names the option
(e.g. ``XLA_FLAGS=--xla_cpu_use_fusion_emitters=true`` keeps XLA's default, and
``=false`` gives the user's own programs the fast compiles too), bpm_jax passes no
option. A jaxlib that does not know the option gets none either (checked once, by
compiling an identity).
"""

from __future__ import annotations

import functools
import os
from typing import Any

import jax
import numpy as np

__all__ = ["jit", "compiler_options", "FUSION_OPTION"]

#: The XLA debug option bpm_jax sets on its top-level programs.
FUSION_OPTION = "xla_cpu_use_fusion_emitters"


@functools.cache
def compiler_options() -> dict[str, Any]:
    """The compiler options of bpm_jax's top-level programs: ``{FUSION_OPTION:
    False}``, or ``{}`` where ``XLA_FLAGS`` sets the option or this jaxlib lacks it.
    Use them for your own top-level jits: ``jax.jit(f, compiler_options=...)``."""
    if FUSION_OPTION in os.environ.get("XLA_FLAGS", ""):
        return {}
    opts = {FUSION_OPTION: False}
    try:
        jax.jit(lambda x: x, compiler_options=opts).lower(np.zeros((), np.float32)).compile()
    except Exception:  # an older or newer XLA without the option: compile as XLA does
        return {}
    return opts


def _top_level() -> bool:
    """Whether the program a jit binds here is compiled as a top-level program (where
    JAX accepts compiler options): outside every transformation, or under `jax.vmap`
    and forward-mode `jax.jvp` / `jax.jacfwd` only, which re-bind the jit on the
    trace below them until the top. Anything that stages a program (`jax.jit`,
    `jax.grad`'s linearisation, `jax.linearize`, `jax.vjp`, `jax.make_jaxpr`) makes
    it nested. JAX has no public test for it; any doubt answers no."""
    try:
        from jax._src import core
        from jax._src.interpreters import ad, batching

        t = core.trace_ctx.trace
        while isinstance(t, (batching.BatchTrace, ad.JVPTrace)):  # (grad's LinearizeTrace is neither)
            t = t.parent_trace
        return isinstance(t, core.EvalTrace)
    except Exception:  # noqa: BLE001 (a JAX without these internals: plain jit)
        return False


class _Jit:
    """`jax.jit(fun, **kwargs)`, compiled with `compiler_options` when called (or
    lowered) at the top level. Attributes (``lower``, ``trace``, ...) are the jitted
    function's."""

    def __init__(self, fun, kwargs):
        functools.update_wrapper(self, fun)
        self._fun = fun
        self._kwargs = kwargs
        self._plain = jax.jit(fun, **kwargs)
        self._tuned: Any = None

    def _pick(self):
        if not _top_level():
            return self._plain
        if self._tuned is None:
            opts = compiler_options()
            self._tuned = jax.jit(self._fun, compiler_options=opts, **self._kwargs) if opts else self._plain
        return self._tuned

    def __call__(self, *args, **kwargs):
        return self._pick()(*args, **kwargs)

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self._pick(), name)


def jit(fun=None, **kwargs):
    """`jax.jit` with the library's compiler options at the top level (module
    docstring); usable as ``@jit``, ``@functools.partial(jit, static_argnums=...)``
    or ``jit(f, ...)``."""
    if fun is None:
        return functools.partial(jit, **kwargs)
    return _Jit(fun, kwargs)
