"""Low-level building blocks of bpm_jax, for users who compose their own rollouts.

Everything here is what `simulate`, `sweep`, `steady_state` and the stability
functions are built from; the names are stable, the signatures follow the
modules they come from.

- **Contact** (`bpm_jax.contact`): `contact_solve(wall, q, C, F0, sweeps, polish)`
  (one solver and one implicit-function JVP for every wall), `contact_residual`,
  and the walls `Circle`, `Ellipse`, `Smoothed`, `Wall`.
- **Kinematics** (`bpm_jax.kinematics`): `Angles`, `Exact`, `Kinematics`,
  `as_kinematics`.
- **Step** (`bpm_jax._step`): `Grid`, `make_grid`, `step_model` (the per-stage affine
  maps and walls of a `Params`), `static_contact` (the static contact problem and
  its wall), `contact_walls` (the wall at a depth), `gauge_radius`.
- **Rollout** (`bpm_jax._rollout`): `rollout(params, rss, start, grid, N, dtype,
  chunk, smoothing, profile, kinematics, observer)`, the one jitted scan;
  `scan_steps` (the scan with optional checkpointed chunks).
- **Observers** (`bpm_jax._observers`): `Observer`, `Context`, `SaveAll`,
  `FinalState`, `StabilityMetrics` (`sweep`'s metrics).
- **Model pieces**: `bha_statics`, `contact_compliance`, `green` (statics),
  `bit_rate`, `hole_direction`, `rotate` (bit/rock law), `read_rows`, `write_row`,
  `constant_history` (the ring buffer), `RK_A`, `RK_B`, `RK_C`, `RK_GAMMA` (the
  integrator's tableau), `per_step_forces`.
"""

from ._actuation import per_step_forces
from ._bha import bha_statics, contact_compliance, green
from ._bit import bit_rate, hole_direction, rotate
from ._delay import constant_history, read_rows, write_row
from ._integrator import GAMMA as RK_GAMMA
from ._integrator import A as RK_A
from ._integrator import B as RK_B
from ._integrator import C as RK_C
from ._observers import Context, FinalState, Observer, SaveAll, StabilityMetrics
from ._rollout import _scan_steps as scan_steps
from ._rollout import _simulate as rollout
from ._step import Grid, gauge_radius, make_grid, static_contact
from ._step import _model as step_model
from ._step import _walls as contact_walls
from .contact import Circle, Ellipse, Smoothed, Wall
from .contact import residual as contact_residual
from .contact import solve as contact_solve
from .kinematics import Angles, Exact, Kinematics, as_kinematics

__all__ = [
    "contact_solve", "contact_residual", "Circle", "Ellipse", "Smoothed", "Wall",
    "Angles", "Exact", "Kinematics", "as_kinematics",
    "Grid", "make_grid", "step_model", "static_contact", "contact_walls", "gauge_radius",
    "rollout", "scan_steps", "Observer", "Context", "SaveAll", "FinalState", "StabilityMetrics",
    "bha_statics", "contact_compliance", "green", "bit_rate", "hole_direction", "rotate",
    "read_rows", "write_row", "constant_history", "RK_A", "RK_B", "RK_C", "RK_GAMMA", "per_step_forces",
]
