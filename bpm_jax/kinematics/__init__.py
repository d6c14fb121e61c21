"""How directions are represented: the kinematics strategies of the one rollout.

The lateral model (statics, contact, bit law, delays of the chords) is shared; a
kinematics says how the bit and hole directions are carried from step to step
and what a trajectory records:

- `Angles` (``kinematics="angles"``, the default): the seed's (inclination,
  azimuthal arc) angle variables (`bpm_jax._step`).
- `Exact` (``kinematics="exact"``): hole tangent and bit axis as unit 3-vectors in
  a transported lateral frame (`bpm_jax._exact`): no singularity at vertical, the
  position integrated exactly.

Each is a frozen, hashable dataclass (static under `jax.jit`) with the same four
methods, which `bpm_jax._rollout` composes into its one `lax.scan`:

- `prepare(rss, initial_inclination, initial_bit_inclination, initial_azimuth,
  dtype)`: Python-side validation of the start, returning the (traceable) start;
- `init(params, grid, start, dtype)`: the state of a straight hole up to ξ = 0;
- `step(params, model, state, force, remat)`: one step, ``(state, output)``;
- `assemble(outputs, forces, grid, N, dtype, start)`: the trajectory of the ``N + 1``
  outputs (`forces` the ``N + 1`` applied forces);
- `directions(output, start)`: the angle view ``(Θ0, ψ)`` of one step output, the
  hole direction (inclination in plane 2, azimuthal arc in plane 3, as
  `Trajectory.hole_direction`) and the bit tilt, which kinematics-independent
  observers (`sweep`'s metrics) reduce;
- `output_shapes(params, grid, dtype)`: the shapes of one step output
  (`jax.ShapeDtypeStruct` leaves), which the rollout needs before it traces the step
  (the base class traces the step for them with `jax.eval_shape`).

A new representation is a new subclass, not a new rollout.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from .._exact import ExactStepOutput, _check_exact_inputs, _exact_step, assemble_exact, init_exact_state
from .._options import _check_inputs
from .._step import StepOutput, _step, init_state
from .._survey import tangent_to_direction
from .._trajectory import _trajectory

__all__ = ["Kinematics", "Angles", "Exact", "as_kinematics", "KINEMATICS"]

#: The string aliases of the kinematics objects.
KINEMATICS = ("angles", "exact")


class Kinematics:
    """Base of the kinematics strategies (module docstring)."""

    name = "abstract"

    def prepare(self, rss, initial_inclination, initial_bit_inclination, initial_azimuth, dtype):
        raise NotImplementedError  # pragma: no cover - interface

    def init(self, params, grid, start, dtype):
        raise NotImplementedError  # pragma: no cover - interface

    def step(self, params, model, state, force, remat: bool):
        raise NotImplementedError  # pragma: no cover - interface

    def assemble(self, outs, forces, grid, N: int, dtype, start) -> Any:
        raise NotImplementedError  # pragma: no cover - interface

    def directions(self, out, start):
        raise NotImplementedError  # pragma: no cover - interface

    def output_shapes(self, params, grid, dtype) -> Any:
        """``None``: the rollout takes the shapes from `jax.eval_shape` of `step` (a
        second trace of the step; the concrete classes say them directly)."""
        return None


def _shapes(cls, dtype, **shapes):
    """`cls` (an output NamedTuple) of `jax.ShapeDtypeStruct` leaves of `dtype`, each
    ``(2,)`` (a lateral vector) unless `shapes` says otherwise."""
    return cls(**{f: jax.ShapeDtypeStruct(shapes.get(f, (2,)), dtype) for f in cls._fields})


@dataclasses.dataclass(frozen=True)
class Angles(Kinematics):
    """The seed's angle variables: plane 2 inclination, plane 3 azimuthal arc. The
    start is ``(initial_inclination, initial_bit_inclination)``; `initial_azimuth`
    does not apply (the azimuth is relative)."""

    name = "angles"

    def prepare(self, rss, initial_inclination, initial_bit_inclination, initial_azimuth, dtype):
        return _check_inputs(rss, initial_inclination, initial_bit_inclination, dtype)

    def init(self, params, grid, start, dtype):
        return init_state(params, grid.steps_per_unit, start[0], start[1], ncp_sweeps=grid.ncp_sweeps,
                          ncp_polish=grid.ncp_polish, dtype=dtype, gauge=grid.gauge)

    def step(self, params, model, state, force, remat: bool):
        return _step(params, model, state, force, remat)

    def assemble(self, outs, forces, grid, N: int, dtype, start):
        return _trajectory(outs, forces, grid.h, N, dtype)

    def directions(self, out, start):
        return out.hole_direction, out.bit_direction - out.hole_direction

    def output_shapes(self, params, grid, dtype):
        n, m = params.n_stabilizers, params.n_nonideal
        return _shapes(StepOutput, dtype, chords=(n, 2), contact_force=(m, 2), stabilizer_offset=(m, 2),
                       ncp_residual=())


@dataclasses.dataclass(frozen=True)
class Exact(Kinematics):
    """Exact 3D kinematics (`bpm_jax.simulate_exact` documents the frame). `rss_frame`:
    ``"transported"`` (forces in the transported lateral frame) or ``"high_side"``
    (forces as (high side, right side) of the current chord). The start is
    ``(initial_inclination, initial_bit_inclination, initial_azimuth)``."""

    rss_frame: str = "transported"  # "transported" or "high_side"
    name = "exact"

    def __post_init__(self):
        if self.rss_frame not in ("transported", "high_side"):
            raise ValueError(f"rss_frame must be 'transported' or 'high_side', got {self.rss_frame!r}")

    def prepare(self, rss, initial_inclination, initial_bit_inclination, initial_azimuth, dtype):
        init = _check_exact_inputs(rss, initial_inclination, initial_bit_inclination, initial_azimuth, dtype)
        return (init[0], init[1], initial_azimuth)

    def init(self, params, grid, start, dtype):
        return init_exact_state(params, grid.steps_per_unit, start[0], start[2], start[1],
                                ncp_sweeps=grid.ncp_sweeps, ncp_polish=grid.ncp_polish, dtype=dtype)

    def step(self, params, model, state, force, remat: bool):
        return _exact_step(params, model, state, force, remat, self.rss_frame == "high_side")

    def assemble(self, outs, forces, grid, N: int, dtype, start):
        return assemble_exact(outs, grid, N, dtype, jnp.asarray(start[2], dtype))

    def directions(self, out, start):
        # the angle formulation's variables of the exact tangent (`tangent_to_direction`),
        # and the tilt P b − P T in the transported frame
        return tangent_to_direction(out.hole_tangent, jnp.asarray(start[2], out.hole_tangent.dtype)), out.bit_tilt

    def output_shapes(self, params, grid, dtype):
        n, m = params.n_stabilizers, params.n_nonideal
        return _shapes(ExactStepOutput, dtype, hole_tangent=(3,), bit_axis=(3,), chords=(n, 3),
                       position=(3,), frame=(3, 3), contact_force=(m, 2), stabilizer_offset=(m, 2), ncp_residual=())


def as_kinematics(kinematics, rss_frame: str = "transported") -> Kinematics:
    """The kinematics object for a `Kinematics` or its alias ``"angles"`` / ``"exact"``
    (with `rss_frame`, which applies to the exact kinematics only)."""
    if isinstance(kinematics, Kinematics):
        return kinematics
    if kinematics == "angles":
        if rss_frame != "transported":
            Exact(rss_frame)  # validates the value
        return Angles()
    if kinematics == "exact":
        return Exact(rss_frame)
    raise ValueError(f'kinematics must be "angles", "exact" or a bpm_jax.kinematics.Kinematics, got {kinematics!r}')
