"""Hole direction to 3D well path, the minimum-curvature method and survey files.

Positions are (north, east, true vertical depth) with TVD positive down; angles of
surveys are inclination from vertical and azimuth clockwise from north.

**How the model's direction maps to 3D.** The model carries the hole direction as a
lateral 2-vector Θ = (Θ2, Θ3): plane 2 is the inclination, plane 3 the azimuthal arc
(the azimuth change from a reference azimuth φ0, times the sine of the inclination;
seed §2.4.1, ψ3 ≈ sin Θ (φ − Φ)). The exact reading, φ = φ0 + Θ3 / sin Θ2, is singular
at vertical, where the model is perfectly regular (both planes are alike there). We
use instead

    t = normalize([sin Θ2 cos φ0 − Θ3 sin φ0,  sin Θ2 sin φ0 + Θ3 cos φ0,  cos Θ2])

in (north, east, down): (sin Θ2, Θ3) is the horizontal projection of the direction in
the frame turned by φ0. It agrees with the exact reading to first order in Θ3
(inclination Θ2 + O(Θ3²), azimuth φ0 + atan2(Θ3, sin Θ2) ≈ φ0 + Θ3/sin Θ2), is smooth
everywhere, and is isotropic at vertical. Like the model itself it is meant for
azimuth changes that stay small (well below a radian) relative to φ0.
"""

from __future__ import annotations

import functools
import math
import os
import re
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._compile import jit
from ._params import _float, _values

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._trajectory import TrajectoryBase
    from ._typing import ArrayLike
    from ._units import Scales


__all__ = [
    "direction_to_tangent",
    "angles_to_tangent",
    "tangent_to_angles",
    "ratio_factor",
    "WellPath",
    "well_path",
    "MinimumCurvature",
    "minimum_curvature",
    "Survey",
    "survey_from_stations",
    "survey",
    "write_survey_csv",
    "read_survey_csv",
]

#: Standard course length of a dogleg severity, in metres (°/30 m).
COURSE_LENGTH = 30.0

_RF_SERIES_BELOW = 0.05  # half-dogleg below which the ratio factor uses its series


def _safe_norm(v, axis=-1):
    # double-where: exact zero (and a zero gradient) at v = 0 instead of NaN
    r = jnp.sum(v * v, axis=axis)
    pos = r > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, r, 1.0)), 0.0)


def _angle_between(a, b):
    """Angle between (not necessarily unit) vectors along the last axis, in [0, π].

    atan2(|a×b|, a·b) is accurate at small and large angles alike (acos of a
    near-one dot product loses half the digits) and differentiable at zero.
    """
    return jnp.arctan2(_safe_norm(jnp.cross(a, b)), jnp.sum(a * b, axis=-1))


# -- directions ---------------------------------------------------------------------
def direction_to_tangent(direction: ArrayLike, azimuth0: ArrayLike = 0.0) -> jax.Array:
    """Unit hole tangent from the model's lateral hole direction.

    **Arguments:**

    - `direction`: ``(..., 2)`` model direction (Θ2, Θ3) in radians: inclination
      and azimuthal arc (e.g. `Trajectory.hole_direction`).
    - `azimuth0`: reference azimuth φ0 in radians (the azimuth of plane 2).

    **Returns:** ``(..., 3)`` unit tangent in (north, east, down), from the mapping in
    the module docstring (regular at vertical).
    """
    d = _float(direction)
    th2, th3 = d[..., 0], d[..., 1]
    s = jnp.sin(th2)
    c0, s0 = jnp.cos(azimuth0), jnp.sin(azimuth0)
    v = jnp.stack([s * c0 - th3 * s0, s * s0 + th3 * c0, jnp.cos(th2)], axis=-1)
    # |v|² = 1 + Θ3² ≥ 1: never zero
    return v / jnp.sqrt(jnp.sum(v * v, axis=-1, keepdims=True))


def tangent_to_direction(tangent: ArrayLike, azimuth0: ArrayLike = 0.0) -> jax.Array:
    """Inverse of `direction_to_tangent`: the model direction (Θ2, Θ3) of a tangent.

    With the tangent rotated into the frame of plane 2 (azimuth `azimuth0`):
    ``a ∝ sinΘ2``, ``b ∝ Θ3``, ``c ∝ cosΘ2`` with a common factor ``1/√(1 + Θ3²)``,
    so ``Θ2 = atan2(a, c)`` and ``Θ3 = b / √(a² + c²)``. Returns ``(..., 2)``.
    """
    t = _float(tangent)
    t = t / _safe_norm(t)[..., None]
    c0, s0 = jnp.cos(azimuth0), jnp.sin(azimuth0)
    a = t[..., 0] * c0 + t[..., 1] * s0
    b = -t[..., 0] * s0 + t[..., 1] * c0
    c = t[..., 2]
    return jnp.stack([jnp.arctan2(a, c), b / jnp.sqrt(a * a + c * c)], axis=-1)


def angles_to_tangent(inclination: ArrayLike, azimuth: ArrayLike) -> jax.Array:
    """Unit tangent ``(..., 3)`` in (north, east, down) from inclination and azimuth (radians)."""
    i, a = _float(inclination), _float(azimuth)
    si = jnp.sin(i)
    return jnp.stack([si * jnp.cos(a), si * jnp.sin(a), jnp.cos(i)], axis=-1)


def tangent_to_angles(tangent: ArrayLike, azimuth0: ArrayLike = 0.0) -> tuple[jax.Array, jax.Array]:
    """Inclination and azimuth (radians) of a tangent in (north, east, down).

    **Arguments:**

    - `tangent`: ``(..., 3)`` direction (need not be unit).
    - `azimuth0`: azimuth reported where the hole is exactly vertical (there it is
      undefined), radians.

    **Returns:** ``(inclination, azimuth)``, inclination in [0, π], azimuth in
    [0, 2π). Finite gradients everywhere, including at vertical.
    """
    t = _float(tangent)
    n, e, d = t[..., 0], t[..., 1], t[..., 2]
    h = _safe_norm(t[..., :2])
    inc = jnp.arctan2(h, d)
    vert = h > 0
    azi = jnp.arctan2(jnp.where(vert, e, 0.0), jnp.where(vert, n, 1.0))
    azi = jnp.where(vert, azi, azimuth0)
    return inc, jnp.mod(azi, 2 * jnp.pi)


# -- minimum curvature ----------------------------------------------------------------
def ratio_factor(dogleg: ArrayLike) -> jax.Array:
    """Minimum-curvature ratio factor RF = tan(β/2)/(β/2) of a dogleg β (radians).

    Below β/2 = 0.05 a five-term series in (β/2)² is used (truncation < 1e-15), with
    the double-where guard, so RF(0) = 1 exactly and its gradient (0 at β = 0) is
    finite and correct.
    """
    x = 0.5 * _float(dogleg)
    small = jnp.abs(x) < _RF_SERIES_BELOW
    xs = jnp.where(small, 1.0, x)
    direct = jnp.tan(xs) / xs
    x2 = x * x
    series = 1.0 + x2 * (1.0 / 3 + x2 * (2.0 / 15 + x2 * (17.0 / 315 + x2 * (62.0 / 2835))))
    return jnp.where(small, series, direct)


class MinimumCurvature(NamedTuple):
    """Positions by the minimum-curvature method, one value per station.

    - `north`, `east`, `tvd`: positions, in the unit of the measured depth.
    - `dogleg`: dogleg of the course ending at each station (0 at the first), in the
      angle unit of the input.
    - `dls`: dogleg severity of that course, angle unit per `course_length`.
    """

    north: Any
    east: Any
    tvd: Any
    dogleg: Any
    dls: Any


def _check_stations(md, inc=None, degrees=True):
    m = _values(md)
    if m is not None:
        if m.ndim != 1 or m.size < 1:
            raise ValueError(f"measured depths must be a 1-D array with at least one station, got shape {m.shape}")
        if not np.all(np.isfinite(m)):
            raise ValueError("measured depths contain a non-finite value")
        bad = np.nonzero(np.diff(m) <= 0)[0]
        if bad.size:
            k = int(bad[0])
            raise ValueError(
                f"measured depth must increase strictly: station {k + 1} has MD {m[k + 1]!r} "
                f"after {m[k]!r} at station {k}"
            )
    if inc is not None:
        v = _values(inc)
        if v is not None:
            top = 180.0 if degrees else math.pi
            if not np.all(np.isfinite(v)) or np.any(v < 0) or np.any(v > top):
                raise ValueError(f"inclination must lie in [0, {top:g}] ({'degrees' if degrees else 'radians'})")


def minimum_curvature(md: ArrayLike, inclination: ArrayLike, azimuth: ArrayLike, *, degrees: bool = True,
                      start: ArrayLike = (0.0, 0.0, 0.0),
                      course_length: ArrayLike = COURSE_LENGTH) -> MinimumCurvature:
    """Well positions from survey stations by the minimum-curvature method.

    Between stations the hole is taken as the circular arc that matches both
    tangents: Δr = ΔMD/2 · RF(β) · (t1 + t2), with β the dogleg (the angle between the
    tangents, from atan2 of cross and dot products) and RF the `ratio_factor`.
    Exact for any circular arc; pure `jnp`, so `jit`, `vmap` and `grad` work
    (also at zero dogleg).

    **Arguments:**

    - `md`: ``(S,)`` measured depths, strictly increasing.
    - `inclination`, `azimuth`: ``(S,)`` survey angles.
    - `degrees`: angles in degrees (default) or radians.
    - `start`: (north, east, TVD) of the first station.
    - `course_length`: MD over which the dogleg severity is expressed (30 for °/30 m).

    **Returns:** a `MinimumCurvature` (north, east, tvd, dogleg, dls).
    """
    _check_stations(md, inclination, degrees)
    return _minimum_curvature(_float(md), _float(inclination), _float(azimuth),
                              _float(start), _float(course_length), bool(degrees))


@functools.partial(jit, static_argnums=(5,))
def _minimum_curvature(md, inclination, azimuth, start, course_length, degrees):
    conv = (jnp.pi / 180.0) if degrees else 1.0
    t = angles_to_tangent(inclination * conv, azimuth * conv)
    beta = _angle_between(t[:-1], t[1:])
    dmd = jnp.diff(md)
    step = (0.5 * dmd * ratio_factor(beta))[:, None] * (t[:-1] + t[1:])
    r0 = jnp.asarray(start, dtype=step.dtype)
    pos = jnp.concatenate([r0[None], r0 + jnp.cumsum(step, axis=0)], axis=0)
    zero = jnp.zeros((1,), dtype=beta.dtype)
    dog = jnp.concatenate([zero, beta / conv])
    dls = jnp.concatenate([zero, beta / conv * course_length / dmd])
    return MinimumCurvature(pos[:, 0], pos[:, 1], pos[:, 2], dog, dls)


# -- the simulated path ---------------------------------------------------------------
class WellPath(NamedTuple):
    """3D centreline of a simulated hole at the trajectory's grid points.

    - `md`: ``(T,)`` measured depth (ℓ1 units, or metres when scales were given).
    - `north`, `east`, `tvd`: ``(T,)`` position, same unit.
    - `tangent`: ``(T, 3)`` unit hole tangent (north, east, down).
    """

    md: Any
    north: Any
    east: Any
    tvd: Any
    tangent: Any


def _left_limits(direction, rss_force):
    """Hole direction just before each grid point (index 1..T-1).

    Θ0 jumps where the RSS force jumps (the bit tilt follows the force at once);
    the trajectory stores right limits. Where the force changed at node j and was
    constant on [ξ_{j-2}, ξ_j), the left limit is extrapolated linearly from
    j-2, j-1; if the force changed at j-1 as well, Θ(j-1) is used.
    """
    d = direction
    if rss_force is None:
        return d[1:]
    f = jnp.asarray(rss_force)
    jump = jnp.any(f[1:] != f[:-1], axis=-1)  # (T-1,): jump at node j = 1..T-1
    prev = d[:-1]  # Θ(j-1)
    prev2 = jnp.concatenate([d[:1], d[:-2]], axis=0)  # Θ(j-2) (Θ(0) for j = 1)
    smooth_before = jnp.concatenate([jnp.zeros((1,), bool), ~jump[:-1]])  # no jump at j-1, j ≥ 2
    extrap = jnp.where(smooth_before[:, None], 2 * prev - prev2, prev)
    return jnp.where(jump[:, None], extrap, d[1:])


def well_path(traj: TrajectoryBase, scales: Scales | None = None, *, azimuth0_deg: ArrayLike = 0.0,
              start: ArrayLike = (0.0, 0.0, 0.0)) -> WellPath:
    """Hole centreline (north, east, TVD) of a simulated `Trajectory`.

    Integrates the unit tangent (`direction_to_tangent` of the hole direction Θ0)
    along ξ with the trapezoid rule on the trajectory's grid (second order). At grid
    points where the RSS force jumps, Θ0 jumps too (a kink in the hole); the
    trajectory holds right limits there, so the interval before the jump uses a
    left limit extrapolated from the two preceding points.

    **Arguments:**

    - `traj`: a `Trajectory` from `simulate`, or an `ExactTrajectory`
      (``kinematics="exact"``), whose exact integrated position is returned.
    - `scales`: optional `Scales`; with it lengths are in metres, else in ℓ1.
    - `azimuth0_deg`: azimuth of plane 2 (the model's reference azimuth), degrees.
    - `start`: (north, east, TVD) of the hole at ξ = 0, in the output unit.

    **Returns:** a `WellPath`. Jittable and differentiable.
    """
    unit = 1.0 if scales is None else scales.length
    # each kinematics' trajectory knows its centreline (an exact one carries its exact path)
    return traj._centreline(_float(unit), azimuth0_deg, _float(start))


@jit
def _well_path(xi, d, rss_force, unit, azimuth0_deg, start):
    az0 = jnp.deg2rad(azimuth0_deg)
    t = direction_to_tangent(d, az0)
    t_left = direction_to_tangent(_left_limits(d, rss_force), az0)
    md = xi * unit
    step = 0.5 * jnp.diff(md)[:, None] * (t[:-1] + t_left)
    r0 = jnp.asarray(start, dtype=step.dtype)
    pos = jnp.concatenate([r0[None], r0 + jnp.cumsum(step, axis=0)], axis=0)
    return WellPath(md, pos[:, 0], pos[:, 1], pos[:, 2], t)


# -- surveys --------------------------------------------------------------------------
class Survey(NamedTuple):
    """A directional survey: one row per station, field units.

    - `md`: measured depth [m]; `inclination`, `azimuth` [°] (azimuth in [0, 360)).
    - `tvd`, `north`, `east`: position [m] by minimum curvature.
    - `dls`: dogleg severity of the course ending at the station [°/30 m] (0 at the
      first station).
    """

    md: Any
    inclination: Any
    azimuth: Any
    tvd: Any
    north: Any
    east: Any
    dls: Any


def survey_from_stations(md: ArrayLike, inclination: ArrayLike, azimuth: ArrayLike, *, start: ArrayLike = (0.0, 0.0, 0.0)) -> Survey:
    """A `Survey` from MD [m], inclination [°] and azimuth [°] of its stations.

    Positions follow from `minimum_curvature` starting at `start` = (north, east,
    TVD) [m] at the first station.
    """
    _check_stations(md, inclination)
    return _survey_from_stations(_float(md), _float(inclination), _float(azimuth), _float(start))


@jit
def _survey_from_stations(md, inclination, azimuth, start):
    mc = _minimum_curvature(md, inclination, azimuth, start, COURSE_LENGTH, True)
    return Survey(md, inclination, jnp.mod(azimuth, 360.0), mc.tvd, mc.north, mc.east, mc.dls)


def survey(traj: TrajectoryBase, scales: Scales, interval: ArrayLike = COURSE_LENGTH, *, azimuth0_deg: ArrayLike = 0.0,
           stations: ArrayLike | None = None) -> Survey:
    """Survey of a simulated hole: stations every `interval` metres of MD.

    The hole direction Θ0 is interpolated linearly (in ξ) to each station's MD and
    turned into inclination and azimuth with the mapping of `direction_to_tangent`;
    positions are by `minimum_curvature` from the origin at MD 0.

    **Arguments:**

    - `traj`: a `Trajectory`, or an `ExactTrajectory` (true azimuths already:
      `azimuth0_deg` must be 0).
    - `scales`: the `Scales` of the run (ℓ1 in metres).
    - `interval`: survey interval [m]; stations at 0, interval, 2·interval, … and
      the hole's final MD (if not already a station).
    - `azimuth0_deg`: azimuth of plane 2, degrees.
    - `stations`: optional explicit station MDs [m] (strictly increasing, within the
      hole); overrides `interval`. Needed under `jit`, where the hole length is not
      known while tracing.

    **Returns:** a `Survey`.
    """
    ell = scales.length
    if stations is None:
        xi_end = _values(traj.xi)
        ell_v = _values(ell)
        iv = _values(interval)
        if xi_end is None or ell_v is None or iv is None:
            raise ValueError("under jit the station count is not known: pass stations=... explicitly")
        step = float(iv)
        if not (math.isfinite(step) and step > 0):
            raise ValueError(f"survey interval must be a finite number > 0 (metres), got {step!r}")
        md_end = float(xi_end[-1]) * float(ell_v)
        k = int(math.floor(md_end / step * (1 + 1e-12)))
        st = [j * step for j in range(k + 1)]
        if md_end - st[-1] > 1e-9 * max(1.0, md_end):
            st.append(md_end)
        stations = np.asarray(st)
    else:
        _check_stations(stations)
        m = _values(stations)
        xi_end, ell_v = _values(traj.xi), _values(ell)
        if m is not None and xi_end is not None and ell_v is not None:
            top = float(xi_end[-1]) * float(ell_v)
            if m[0] < -1e-9 or m[-1] > top * (1 + 1e-12):
                raise ValueError(f"stations must lie within the simulated hole, MD 0 to {top:g} m")
    md = _float(stations)
    direction, az0 = traj._plane2_direction(azimuth0_deg)
    md = md.astype(jnp.promote_types(md.dtype, direction.dtype))
    return _survey(md, _float(traj.xi), direction, _float(ell), _float(az0))


@jit
def _survey(md, xi, d, ell, azimuth0_deg):
    xi_s = md / ell
    d_s = jnp.stack([jnp.interp(xi_s, xi, d[:, 0]), jnp.interp(xi_s, xi, d[:, 1])], axis=-1)
    az0 = jnp.deg2rad(azimuth0_deg)
    inc, azi = tangent_to_angles(direction_to_tangent(d_s, az0), az0)
    start = jnp.zeros((3,), md.dtype)
    return _survey_from_stations(md, jnp.rad2deg(inc), jnp.rad2deg(azi), start)


_COLUMNS = ("MD_m", "INC_deg", "AZI_deg", "TVD_m", "N_m", "E_m", "DLS_deg_per_30m")
_COLUMNS_US = ("MD_ft", "INC_deg", "AZI_deg", "TVD_ft", "N_ft", "E_ft", "DLS_deg_per_100ft")
_FIELDS = ("md", "inclination", "azimuth", "tvd", "north", "east", "dls")
_FT = 0.3048  # m, exactly


def write_survey_csv(path: str | os.PathLike, survey: Survey, *, units: str = "si") -> str:
    """Write a `Survey` as CSV.

    `units`: ``"si"`` (default; header ``MD_m,INC_deg,AZI_deg,TVD_m,N_m,E_m,DLS_deg_per_30m``)
    or ``"us"`` (``MD_ft,INC_deg,AZI_deg,TVD_ft,N_ft,E_ft,DLS_deg_per_100ft``; 1 ft =
    0.3048 m exactly). `read_survey_csv` reads either back by its header. Values are
    written with 12 significant digits. Returns the path written.
    """
    if units not in ("si", "us"):
        raise ValueError(f"units must be 'si' or 'us', got {units!r}")
    cols = [np.asarray(getattr(survey, f), dtype=float).reshape(-1) for f in _FIELDS]
    n = cols[0].size
    if any(c.size != n for c in cols):
        raise ValueError("survey columns have different lengths")
    header = _COLUMNS
    if units == "us":
        header = _COLUMNS_US
        # lengths in ft; a dogleg per 30 m is (100 ft / 30 m) times that per 100 ft
        cols = [c / _FT if f in ("md", "tvd", "north", "east") else c * (100 * _FT / 30.0) if f == "dls" else c
                for f, c in zip(_FIELDS, cols)]
    path = os.fspath(path)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(",".join(header) + "\n")
        for row in zip(*cols):
            fh.write(",".join(f"{v:.12g}" for v in row) + "\n")
    return path


def _split(line):
    if "," in line:
        return [s.strip() for s in line.split(",")]
    if ";" in line:
        return [s.strip() for s in line.split(";")]
    return line.split()


def _header_index(names, lineno, path):
    """Column indices of MD, inclination, azimuth (and TVD, N, E if present)."""
    keys = {
        "md": ("md", "measured_depth", "measureddepth", "depth", "dmea"),
        "inc": ("inc", "incl", "inclination"),
        "azi": ("azi", "az", "azim", "azimuth"),
        "tvd": ("tvd",),
        "n": ("n", "north", "ns"),
        "e": ("e", "east", "ew"),
    }
    idx = {}
    for j, raw in enumerate(names):
        # drop units in brackets ("INC (deg)", "AZI[deg]"); try the whole name
        # ("Measured Depth") and its first word ("MD_m", "TVD m")
        name = re.sub(r"[\(\[].*?[\)\]]", " ", raw.lower())
        words = [w for w in re.split(r"[\s_\-/]+", name) if w]
        if not words:
            continue
        for base in ("".join(words), words[0]):
            hit = [k for k, alts in keys.items() if base in alts and k not in idx]
            if hit:
                idx[hit[0]] = j
                break
    missing = [k.upper() for k in ("md", "inc", "azi") if k not in idx]
    if missing:
        raise ValueError(
            f"{path}, line {lineno}: header {names!r} lacks column(s) {', '.join(missing)} "
            "(expected MD, INC, AZI, optionally TVD, N, E, DLS)"
        )
    return idx


def _length_factors(names, idx, lineno, path):
    """Metres per unit of the MD, TVD, N and E columns, from their headers: ``ft`` (as
    in ``MD_ft``, ``MD (ft)``, ``TVD[feet]``) is 0.3048, ``m`` or no unit 1; another
    length unit is refused."""
    out = {}
    for k in ("md", "tvd", "n", "e"):
        if k not in idx:
            continue
        raw = names[idx[k]].lower()
        tokens = [w for w in re.split(r"[\s_\-/\(\)\[\]]+", raw) if w][1:]
        if any(t in ("ft", "feet", "foot", "usft") for t in tokens):
            out[k] = _FT
        elif any(t in ("in", "km", "cm", "mm", "yd", "mi") for t in tokens):
            raise ValueError(f"{path}, line {lineno}: column {names[idx[k]]!r}: depths in m or ft only")
        else:
            out[k] = 1.0
    return out


def read_survey_csv(path: str | os.PathLike, *, start: ArrayLike | None = None) -> Survey:
    """Read a survey file and recompute its positions by minimum curvature.

    Accepts the CSV of `write_survey_csv` and plain MD / inclination / azimuth files
    (3 columns, comma-, semicolon- or whitespace-separated, with or without a header
    line; blank lines and lines starting with ``#`` are skipped). Headers are matched
    by name (MD, INC, AZI, TVD, N, E; angle unit suffixes like ``(deg)`` are
    ignored); depth columns whose header names feet (``MD_ft``, ``TVD (ft)``, as
    `write_survey_csv` writes them with ``units="us"``) are converted to metres, the
    others are metres. Without a header, 3 columns mean MD, INC, AZI and 7 columns
    the order of SI `write_survey_csv`. Angles in degrees. The `Survey` returned is
    SI.

    **Arguments:**

    - `path`: file to read.
    - `start`: (north, east, TVD) [m] of the first station. Default: the file's
      first TVD, N, E values when it has those columns, else the origin.

    **Returns:** a `Survey` (positions and DLS recomputed; the file's own TVD, N, E
    after the first row and its DLS are not used).

    Raises `ValueError` naming the line for malformed rows, out-of-range
    inclinations and measured depths that do not increase.
    """
    path = os.fspath(path)
    with open(path, encoding="utf-8") as fh:
        lines = fh.read().splitlines()
    idx: dict[str, int] | None = None
    factors: dict[str, float] = {}  # metres per unit of each length column (header)
    ncols = None
    rows = []  # (lineno, values)
    for lineno, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = _split(line)
        if ncols is None:
            try:
                [float(s) for s in fields]
                numeric = True
            except ValueError:
                numeric = False
            ncols = len(fields)
            if not numeric:
                idx = _header_index(fields, lineno, path)
                factors = _length_factors(fields, idx, lineno, path)
                continue
            if ncols == 3:
                idx = {"md": 0, "inc": 1, "azi": 2}
            elif ncols == 7:
                idx = {"md": 0, "inc": 1, "azi": 2, "tvd": 3, "n": 4, "e": 5}
            else:
                raise ValueError(
                    f"{path}, line {lineno}: {ncols} columns without a header; expected 3 "
                    "(MD, INC, AZI) or 7 (MD, INC, AZI, TVD, N, E, DLS)"
                )
        if len(fields) != ncols:
            raise ValueError(f"{path}, line {lineno}: expected {ncols} values, found {len(fields)}: {raw!r}")
        vals = []
        for j, s in enumerate(fields):
            try:
                v = float(s)
            except ValueError:
                raise ValueError(f"{path}, line {lineno}: column {j + 1} value {s!r} is not a number") from None
            if not math.isfinite(v):
                raise ValueError(f"{path}, line {lineno}: column {j + 1} value {s!r} is not finite")
            vals.append(v)
        rows.append((lineno, vals))
    if not rows or idx is None:
        raise ValueError(f"{path}: no survey stations found")
    md = np.array([r[1][idx["md"]] for r in rows]) * factors.get("md", 1.0)
    inc = np.array([r[1][idx["inc"]] for r in rows])
    azi = np.array([r[1][idx["azi"]] for r in rows])
    for k in range(1, len(rows)):
        if not md[k] > md[k - 1]:
            raise ValueError(
                f"{path}, line {rows[k][0]}: measured depth {float(md[k])!r} does not increase "
                f"(previous station {float(md[k - 1])!r}, line {rows[k - 1][0]})"
            )
    for k, (lineno, _) in enumerate(rows):
        if not 0.0 <= inc[k] <= 180.0:
            raise ValueError(f"{path}, line {lineno}: inclination {float(inc[k])!r}° is outside [0, 180]")
    if start is None:
        if all(k in idx for k in ("tvd", "n", "e")):
            first = rows[0][1]
            start = tuple(first[idx[k]] * factors.get(k, 1.0) for k in ("n", "e", "tvd"))
        else:
            start = (0.0, 0.0, 0.0)
    return survey_from_stations(md, inc, azi, start=start)
