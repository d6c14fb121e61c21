"""The trajectory family: the fields every kinematics' trajectory shares, and the
angle kinematics' `Trajectory` with its assembly from step outputs.

Every trajectory (`Trajectory`, `bpm_jax.ExactTrajectory`) has the fields of
`SHARED_FIELDS` with the same meaning and shapes, ``T = N + 1`` samples first:
`xi`, `hole_direction` and `bit_direction` (``(T, 2)`` inclination in plane 2 and
azimuthal arc in plane 3), `bit_tilt`, `contact_force`, `stabilizer_offset`,
`bit_force`, `bit_moment`, `ideal_force`, `rss_force`, `ncp_residual`,
`gauge_force`; and the methods `_centreline` and `_bit_tangent` that
`bpm_jax.well_path` and `bpm_jax.to_field` call, so no caller branches on the type.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from ._params import _float
from ._step import StepOutput
from ._survey import WellPath, _well_path, direction_to_tangent

__all__ = ["Trajectory", "TrajectoryBase", "SHARED_FIELDS"]

#: The fields (or properties) every kinematics' trajectory has (module docstring).
SHARED_FIELDS = ("xi", "hole_direction", "bit_direction", "bit_tilt", "contact_force", "stabilizer_offset",
                 "bit_force", "bit_moment", "ideal_force", "rss_force", "ncp_residual", "gauge_force")


class TrajectoryBase:
    """Base of the trajectories of every kinematics (module docstring). The
    annotations name the shared fields for the type checker; each subclass (a
    registered dataclass) declares them itself."""

    xi: Any
    hole_direction: Any
    bit_direction: Any
    bit_tilt: Any
    contact_force: Any
    stabilizer_offset: Any
    bit_force: Any
    bit_moment: Any
    ideal_force: Any
    rss_force: Any
    ncp_residual: Any
    gauge_force: Any

    def _check_azimuth0(self, azimuth0_deg):
        raise NotImplementedError  # pragma: no cover - interface

    def _centreline(self, unit, azimuth0_deg, start) -> WellPath:
        """The hole centreline as a `WellPath` (`bpm_jax.well_path`)."""
        raise NotImplementedError  # pragma: no cover - interface

    def _bit_tangent(self, azimuth0):
        """``(T, 3)`` unit bit axes in (north, east, down) (`bpm_jax.to_field`)."""
        raise NotImplementedError  # pragma: no cover - interface

    def _plane2_direction(self, azimuth0_deg):
        """The hole direction (Θ2, Θ3) and the azimuth (degrees) of its plane 2 for
        `bpm_jax.survey`, given the caller's reference azimuth."""
        raise NotImplementedError  # pragma: no cover - interface


def shared_outputs(outs) -> dict:
    """The fields every trajectory takes unchanged from the step outputs."""
    return dict(contact_force=outs.contact_force, stabilizer_offset=outs.stabilizer_offset, bit_force=outs.bit_force,
                bit_moment=outs.bit_moment, ideal_force=outs.ideal_force, ncp_residual=outs.ncp_residual,
                gauge_force=outs.gauge_force)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory(TrajectoryBase):
    """Simulated hole, sampled at the ``T = N + 1`` grid points ``ξ_j = j h``.

    Angles are in radians; plane 2 is inclination, plane 3 the azimuthal arc
    (azimuth change times sin of inclination). Values at a grid point where the
    RSS force changes use the new force (right limits).

    - `xi`: ``(T,)`` scaled borehole length ξ = L/ℓ1.
    - `hole_inclination`, `hole_azimuth_arc`: ``(T,)`` hole direction at the bit Θ0.
    - `bit_inclination`, `bit_azimuth_arc`: ``(T,)`` bit axis direction θ0.
    - `bit_tilt`: ``(T, 2)`` ψ = θ0 − Θ0 (both planes).
    - `contact_force`: ``(T, n-1, 2)`` wall force on each non-ideal stabilizer.
    - `stabilizer_offset`: ``(T, n-1, 2)`` stabilizer offset δ from the hole centre.
    - `chord_inclination`: ``(T, n, 2)`` chord mean directions ⟨Θ⟩_(k).
    - `bit_force`, `bit_moment`, `ideal_force`: ``(T, 2)`` BHA statics outputs.
    - `rss_force`: ``(T, 2)`` applied RSS force.
    - `ncp_residual`: ``(T,)`` largest contact KKT residual of the step (scaled
      length for the stabilizers, radians for the bit gauge).
    - `gauge_force`: ``(T, 2)`` the part of `bit_force` carried by the bit gauge
      (nonzero only while the tilt is saturated, |ψ| = ψ*); the cutters carry
      ``bit_force − gauge_force``. Zero without a tilt limit.
    """

    xi: Any
    hole_inclination: Any
    hole_azimuth_arc: Any
    bit_inclination: Any
    bit_azimuth_arc: Any
    bit_tilt: Any
    contact_force: Any
    stabilizer_offset: Any
    chord_inclination: Any
    bit_force: Any
    bit_moment: Any
    ideal_force: Any
    rss_force: Any
    ncp_residual: Any
    gauge_force: Any = None

    @property
    def hole_direction(self):
        """``(T, 2)`` Θ0 in both planes."""
        return jnp.stack([self.hole_inclination, self.hole_azimuth_arc], axis=-1)

    @property
    def bit_direction(self):
        """``(T, 2)`` θ0 in both planes."""
        return jnp.stack([self.bit_inclination, self.bit_azimuth_arc], axis=-1)

    def _check_azimuth0(self, azimuth0_deg):
        pass  # any reference azimuth: the angle variables are relative to it

    def _centreline(self, unit, azimuth0_deg, start) -> WellPath:
        # the tangent of Θ0 integrated by the trapezoid rule (`bpm_jax.well_path`)
        return _well_path(_float(self.xi), self.hole_direction, self.rss_force, unit, _float(azimuth0_deg), start)

    def _bit_tangent(self, azimuth0):
        return direction_to_tangent(self.bit_direction, azimuth0)

    def _plane2_direction(self, azimuth0_deg):
        return self.hole_direction, azimuth0_deg


def _trajectory(outs: StepOutput, forces, h, N, dtype) -> Trajectory:
    xi = jnp.arange(N + 1, dtype=dtype) * h
    Theta = outs.hole_direction
    theta = outs.bit_direction
    return Trajectory(
        xi=xi,
        hole_inclination=Theta[:, 0],
        hole_azimuth_arc=Theta[:, 1],
        bit_inclination=theta[:, 0],
        bit_azimuth_arc=theta[:, 1],
        bit_tilt=theta - Theta,
        chord_inclination=outs.chords,
        rss_force=forces,
        **shared_outputs(outs),
    )
