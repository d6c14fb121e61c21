"""Unilateral (Signorini) contact of the contact rows with their walls.

One solver (`solve`, `residual`; `bpm_jax.contact._solver` documents the loop and
the implicit-function JVP) and the walls it composes with (`Circle`, `Ellipse`,
`Smoothed`; `bpm_jax.contact._walls` documents the laws). A new kind of wall is a
new `Wall` subclass, not a new solver.

The functional entry points `solve_contact`, `solve_contact_ellipse`,
`contact_residual`, `ellipse_contact_residual` and `project_ellipse` build a wall
and call `solve`.
"""

from ._api import (
    as_blocks,
    check_ellipse_axes,
    check_smoothing,
    contact_residual,
    ellipse_contact_residual,
    project_ellipse,
    solve_contact,
    solve_contact_ellipse,
)
from ._linalg import isotropic_compliance
from ._solver import CONTACT_NAME, residual, solve
from ._walls import (
    Circle,
    Ellipse,
    Smoothed,
    Wall,
    ellipse_single_contact,
    ellipse_support,
    single_contact,
    smooth_single_contact,
)

__all__ = [
    "Wall", "Circle", "Ellipse", "Smoothed", "solve", "residual", "CONTACT_NAME",
    "solve_contact", "contact_residual", "solve_contact_ellipse", "ellipse_contact_residual",
    "project_ellipse", "single_contact", "smooth_single_contact", "ellipse_single_contact", "ellipse_support",
    "isotropic_compliance", "check_smoothing", "check_ellipse_axes", "as_blocks",
]
