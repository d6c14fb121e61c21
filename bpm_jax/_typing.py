"""Type aliases of the public signatures (static documentation; nothing is checked at run time).

Physical inputs accept anything `jax.numpy.asarray` takes (`ArrayLike`: JAX and NumPy
arrays, Python and NumPy scalars), traced values included, so they can be vmapped and
differentiated. Shapes are stated in the docstrings.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from jax.typing import DTypeLike

#: What `jax.numpy.asarray` takes: `jax.typing.ArrayLike` (arrays, scalars) and nested
#: sequences of numbers, tracers included. The functions convert it themselves, so for
#: the type checker it is `Any` (named for the reader; shapes are in the docstrings).
ArrayLike = Annotated[Any, "jax.typing.ArrayLike or a nested sequence of numbers"]

__all__ = ["ArrayLike", "DTypeLike", "RssLike", "KinematicsLike", "RssFrame", "Contact"]

#: An RSS actuation: a schedule (`rss_step`, `rss_piecewise`, `rss_constant`), a constant
#: force ``(2,)`` or per-step forces ``(N, 2)``.
#: (This module imports nothing from bpm_jax, so every module may import it.)
RssLike = Annotated[Any, "RssSchedule | ArrayLike"]
#: A kinematics strategy or its alias.
KinematicsLike = Annotated[Any, 'Literal["angles", "exact"] | bpm_jax.kinematics.Kinematics']
#: The frame of the exact kinematics' RSS forces.
RssFrame = Literal["transported", "high_side"]
#: The contact linearisation of the stability functions.
Contact = Literal["ideal", "free", "steady"]
#: Anything else (documented in the docstring).
Opaque = Any
