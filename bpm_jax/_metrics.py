"""The names of `sweep`'s per-case metrics and status codes, and their flat column
names (shared by the sweep, its store and its summaries without an import cycle)."""

from __future__ import annotations

__all__ = ["STATUS", "METRICS", "_columns"]

#: Status codes of `SweepResult.status`, by index.
STATUS = ("settled", "decaying", "bounded", "growing", "blew_up")

#: The per-case metrics of a `SweepResult`, in the order of its fields.
METRICS = ("curvature", "final_direction", "final_tilt", "growth_rate", "amplitude", "status", "contact_fraction",
           "max_contact_force", "ncp_residual_max", "blew_up", "blowup_at", "pitch", "curvature_amplitude",
           "spiral_radius", "circularity", "saturated_fraction", "max_gauge_force")
_PLANES = ("curvature", "final_direction", "final_tilt")  # (…, 2): planes 2 and 3
_PER_STAB_METRICS = ("contact_fraction", "max_contact_force")  # (…, n - 1)


def _columns(name: str, tail: tuple) -> list[str]:
    """Flat column names of a per-case value with trailing shape `tail`."""
    if tail == ():
        return [name]
    (k,) = tail
    if name in _PLANES:
        return [f"{name}_2", f"{name}_3"]
    return [f"{name}_{i + 1}" for i in range(k)]
