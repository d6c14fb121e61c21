"""Scenario files (TOML) for the command line: ``bpm-jax run`` and ``bpm-jax sweep``.

A scenario names the BHA and bit in scaled (``[params]``) or physical
(``[physical]``, the keyword arguments of `from_physical`) form, the RSS force
(``[rss]``), the run (``[run]``), the outputs (``[output]``) and, for sweeps, the
grid (``[sweep]``)::

    title = "benchmark step"
    [params]                      # scaled model D parameters (or [physical])
    segments = [1.0, 1.0]
    rss_position = 0.1667
    eta_pi = 0.2
    epsilon = 0.1
    weight = 2.45e-3
    clearance = 0.01              # (major semi-axis with clearance_minor, clearance_angle)
    tilt_limit = 0.002            # optional bit-tilt saturation ψ* [rad] (physical:
                                  # tilt_limit_deg, or gauge_length + gauge_clearance [m])
    [rss]                         # force = [f2, f3] constant, or step_at + force,
    step_at = 1.0                 # or breaks + forces (one more force than breaks);
    force = [0.02, 0.0]           # physical: force_kn / forces_kn, breaks_m, step_at_m
    [run]
    length = 10.0                 # scaled (or length_m)
    steps_per_unit = 50
    initial_inclination_deg = 0.0 # or initial_inclination [rad]
    azimuth_deg = 0.0             # reference azimuth of plane 2 (surveys; the exact
                                  # kinematics' initial_azimuth)
    snap = false                  # round BHA lengths to the grid if they miss it
    float32 = false               # run in float32 (default: float64)
    kinematics = "angles"         # angles | exact (simulate's kinematics)
    rss_frame = "transported"     # exact only: transported | high_side
    contact_smoothing = 1e-4      # optional soft walls, μ in units of F* (physical:
                                  # contact_smoothing_kn)
    ncp_sweeps = 2                # contact solver iterations (simulate's defaults)
    ncp_polish = 10
    initial_bit_inclination_deg = 0.0  # optional (or initial_bit_inclination [rad])
    [profile]                     # optional clearance profile along depth (replaces the
    kind = "washout"              # [params] clearances): washout | samples
    start = 2.0                   # washout zone [start, end) (scaled, or start_m, end_m)
    end = 4.0
    enlargement = 0.004           # added to the major semi-axis (or enlargement_m)
    minor_enlargement = 0.0       # optional (default: enlargement; or _m)
    spacing = 0.25                # grid of the profile (or spacing_m); also length(_m)
    angle_deg = 0.0               # optional major-axis direction, per stabilizer or one
    # kind = "samples": depths (or depths_m), major (or major_m): one row per depth
    # (one value per non-ideal stabilizer), optional minor(_m), angle_deg, and
    # interpolation = "linear" | "step"
    [output]
    dir = "bpm_run"
    survey_interval_m = 30.0      # physical scenarios write a survey
    units = "us"                  # physical scenarios: run's columns and figures in
                                  # si (m, kN, °/30 m; default) or us (ft, klbf, °/100 ft)
    [sweep]                       # bpm-jax sweep: one entry per grid axis
    eta_pi = {start = 0.1, stop = 0.3, num = 16}
    clearance = [0.0, 0.01, 0.02]
    window = 2.5                  # optional, scaled; also length (default [run]'s)
    [stability]                   # bpm-jax stability: onset curves ηΠ*(parameter)
    contact = "ideal"             # ideal | free | steady (steady: about the RSS force)
    walk_deg = {start = -30.0, stop = 30.0, num = 13}   # one curve per key: walk_deg,
    flip_deg = [-20.0, 0.0, 20.0] # flip_deg or a scaled leaf (epsilon, rss_position,
                                  # weight, clearance, tilt_limit, walk, flip)
    force = [0.02, 0.0]           # steady only (or force_kn); default: [rss]'s last force
    eta_pi_range = [0.02, 2.0]    # the ηΠ scan of each onset, and its size n
    n = 40
    [controller]                  # optional closed loop for run and sweep: a PIDHold
    kind = "pid_hold"             # the only kind (RecedingHorizon: from Python only)
    target_inclination_deg = 32.0 # held true inclination and azimuth (default: the
    target_azimuth_deg = 50.0     # start direction); or target = [inc, arc] [rad]
    kp = 0.2                      # gains, scaled (F* per rad, per rad·ℓ1, per rad/ℓ1),
    ki = 0.05                     # ≥ 0, scalar or per plane; physical: kp_kn_per_deg,
    kd = 0.0                      # ki_kn_per_deg_m, kd_kn_m_per_deg
    sensor_offset = 0.5           # required: behind the bit, whole steps (or _m)
    survey_interval = 1.0         # optional station spacing (or _m; default every step)
    noise_deg = 0.05              # optional measurement noise σ (or noise [rad]) with
    seed = 0                      # an integer seed (jax.random.key(seed))
    max_force = 0.05              # optional actuator limits, scaled (or max_force_kn;
    max_rate = 0.1                # default rss_limit_kn), and F* per ℓ1 (or
                                  # max_rate_kn_per_m)

**Controller angles.** The controller measures the hole direction in the model's angle
variables (plane 2 inclination Θ2, plane 3 azimuthal arc Θ3, radians, about the
reference azimuth ``[run] azimuth_deg``), so a target given as a true inclination I and
azimuth A is the direction whose tangent `direction_to_tangent` (the map the survey and
well path use) gives I and A: with ``δ = A − azimuth_deg``, ``Θ2 = atan2(sin I cos δ,
cos I)`` and ``Θ3 = sin I sin δ / √((sin I cos δ)² + cos² I)`` (for small δ, Θ2 ≈ I and
Θ3 ≈ δ sin I, the arc). A held hole then surveys at (I, A) in either kinematics.

**Units.** Plain numbers of physical keys are in the unit the key names (``_m``: m,
``_kn``: kN, ``_deg``: degrees; ``[physical]``: `from_physical`'s SI units). Any of them
may instead be a string ``"VALUE UNIT"`` in any unit of the same dimension that
`convert` knows (``weight_on_bit = "25 klbf"``, ``length_m = "1000 ft"``, a list of such
strings for a list: ``stabilizer_positions = ["12 ft", "24 ft"]``).

**BHA decks.** ``[physical] deck = "bha.toml"`` (relative to the scenario file) takes
the geometry, EI, weight, clearances and gauge from a BHA deck (`bpm_jax._deck`;
none of those keys may then be given), and the bit law, WOB and RSS limit from its
``[drilling]`` table unless ``[physical]`` gives them; ``hole_diameter`` (with a deck
only) replaces the deck's hole.

Every key is checked: a misspelt or misplaced key, a wrong type or a bad value
(an unknown unit, a unit of the wrong dimension, a missing deck file) raises
`ScenarioError` naming it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._params import LEAF_NAMES, PER_STABILIZER

try:  # Python ≥ 3.11
    import tomllib as _toml
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as _toml

__all__ = ["Scenario", "ScenarioError", "load_scenario"]

_PARAMS = ("segments",) + LEAF_NAMES
_PHYSICAL = ("segment_lengths", "stabilizer_positions", "rss_pad_distance", "flexural_stiffness", "weight_on_bit",
             "distributed_weight", "clearance", "eta", "chi", "epsilon", "interface", "walk_deg", "flip_deg",
             "rss_limit_kn", "tilt_limit_deg", "gauge_length", "gauge_clearance", "deck", "hole_diameter")
_RSS = ("force", "step_at", "breaks", "forces", "force_kn", "forces_kn", "breaks_m", "step_at_m")
_RUN = ("length", "length_m", "steps_per_unit", "initial_inclination", "initial_inclination_deg", "azimuth_deg",
        "snap", "float32", "kinematics", "rss_frame", "contact_smoothing", "contact_smoothing_kn", "ncp_sweeps",
        "ncp_polish", "initial_bit_inclination", "initial_bit_inclination_deg")
_PROFILE = ("kind", "start", "start_m", "end", "end_m", "enlargement", "enlargement_m", "minor_enlargement",
            "minor_enlargement_m", "spacing", "spacing_m", "length", "length_m", "angle_deg", "depths", "depths_m",
            "major", "major_m", "minor", "minor_m", "interpolation")
_OUTPUT = ("dir", "survey_interval_m", "units")
_SWEEP_OPTS = ("window", "chunk_size", "length")
_STABILITY_CURVES = ("walk_deg", "flip_deg", "walk", "flip", "epsilon", "rss_position", "weight", "clearance",
                     "tilt_limit")
_STABILITY = ("contact", "force", "force_kn", "eta_pi_range", "n") + _STABILITY_CURVES
_CONTROLLER = ("kind", "target", "target_inclination_deg", "target_azimuth_deg", "kp", "ki", "kd",
               "kp_kn_per_deg", "ki_kn_per_deg_m", "kd_kn_m_per_deg", "sensor_offset", "sensor_offset_m",
               "survey_interval", "survey_interval_m", "noise", "noise_deg", "seed", "max_force", "max_force_kn",
               "max_rate", "max_rate_kn_per_m")
#: ``[controller]`` keys in compound field units (kN/°, kN/(°·m), kN·m/°, kN/m) that the
#: unit machinery has no dimension for: plain numbers only.
_CONTROLLER_FIELD_GAINS = {"kp_kn_per_deg": "kN/°", "ki_kn_per_deg_m": "kN/(°·m)", "kd_kn_m_per_deg": "kN·m/°",
                           "max_rate_kn_per_m": "kN/m"}
_TOP = ("title", "params", "physical", "rss", "run", "output", "sweep", "stability", "profile", "controller")


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the key."""


@dataclass
class Scenario:
    """A loaded scenario: scaled `params`, the `rss` schedule, run settings."""

    title: str
    params: Any
    rss: Any
    length: float
    steps_per_unit: int
    initial_inclination: float
    azimuth_deg: float
    scales: Any = None
    rss_limit: Any = None
    out_dir: str = "bpm_run"
    survey_interval_m: float = 30.0
    sweep_grid: dict = field(default_factory=dict)
    sweep_options: dict = field(default_factory=dict)
    stability: dict = field(default_factory=dict)
    float32: bool = False
    notes: list = field(default_factory=list)
    #: `simulate`'s keywords beyond the start direction, shared by ``run`` and
    #: ``sweep`` (kinematics, rss_frame, contact_smoothing, clearance_profile,
    #: ncp_sweeps, ncp_polish, initial_bit_inclination, initial_azimuth, and the
    #: ``[controller]`` table's `PIDHold` as ``controller``).
    options: dict = field(default_factory=dict)
    #: ``[output] units``: ``"si"`` or ``"us"`` for ``run``'s physical columns and figures
    #: (``None``: SI, the default names).
    output_units: str | None = None

    @property
    def exact(self) -> bool:
        """Whether the scenario runs the exact kinematics."""
        return self.options.get("kinematics", "angles") == "exact"

    @property
    def path_azimuth_deg(self) -> float:
        """The reference azimuth to pass to `well_path`, `survey` and `to_field`: the
        exact kinematics' trajectories have true azimuths already (0 there)."""
        return 0.0 if self.exact else self.azimuth_deg


def _number(v, key, *, positive=False, nonneg=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"{key}: expected a finite number, got {v!r}")
    if positive and not v > 0:
        raise ScenarioError(f"{key}: must be > 0, got {v!r}")
    if nonneg and v < 0:
        raise ScenarioError(f"{key}: must be ≥ 0, got {v!r}")
    return float(v)


def _numbers(v, key):
    arr = np.asarray(v, dtype=object)
    try:
        out = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(f"{key}: expected numbers, got {v!r}") from None
    if arr.dtype == object and any(isinstance(x, bool) for x in arr.ravel()) or not np.all(np.isfinite(out)):
        raise ScenarioError(f"{key}: expected finite numbers, got {v!r}")
    return out


def _table(doc, name, allowed, required=False):
    t = doc.get(name)
    if t is None:
        if required:
            raise ScenarioError(f"[{name}]: missing table")
        return {}
    if not isinstance(t, dict):
        raise ScenarioError(f"{name}: expected a table [{name}], got {type(t).__name__}")
    for k in t:
        if k not in allowed:
            raise ScenarioError(f"[{name}] {k}: unknown key; allowed: {', '.join(allowed)}")
    return t


def _axis(v, key):
    if isinstance(v, dict):
        for k in v:
            if k not in ("start", "stop", "num", "log"):
                raise ScenarioError(f"{key}.{k}: unknown key; allowed: start, stop, num, log")
        try:
            a, b, n = v["start"], v["stop"], v["num"]
        except KeyError as e:
            raise ScenarioError(f"{key}: a range needs start, stop and num (missing {e.args[0]})") from None
        a, b = _number(a, f"{key}.start"), _number(b, f"{key}.stop")
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ScenarioError(f"{key}.num: expected a positive integer, got {n!r}")
        if v.get("log", False):
            if not (a > 0 and b > 0):
                raise ScenarioError(f"{key}: a log range needs start, stop > 0")
            return np.geomspace(a, b, n)
        return np.linspace(a, b, n)
    arr = _numbers(v, key)
    if arr.ndim not in (1, 2) or arr.shape[0] < 1:
        raise ScenarioError(f"{key}: expected a non-empty list or a {{start, stop, num}} range")
    return arr


def load_scenario(path) -> Scenario:
    """Read and validate a scenario TOML file (see the module docstring)."""
    from ._actuation import rss_constant, rss_piecewise, rss_step
    from ._params import Params
    from ._units import from_physical

    path = Path(path)
    try:
        doc = _toml.loads(path.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except _toml.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: not valid TOML: {e}") from None
    for k in doc:
        if k not in _TOP:
            raise ScenarioError(f"{k}: unknown top-level key or table; allowed: {', '.join(_TOP)}")
    title = str(doc.get("title", path.stem))
    _with_units(doc)
    scaled = _table(doc, "params", _PARAMS)
    phys = _table(doc, "physical", _PHYSICAL)
    if bool(scaled) == bool(phys):
        raise ScenarioError("give exactly one of [params] (scaled) or [physical] (SI units)")
    rss_t = _table(doc, "rss", _RSS, required=True)
    run = _table(doc, "run", _RUN, required=True)
    out = _table(doc, "output", _OUTPUT)
    sw = doc.get("sweep", {})
    if not isinstance(sw, dict):
        raise ScenarioError("sweep: expected a table [sweep]")
    notes = []

    spu = run.get("steps_per_unit", 50)
    if isinstance(spu, bool) or not isinstance(spu, int) or spu < 1:
        raise ScenarioError(f"[run] steps_per_unit: expected a positive integer, got {spu!r}")
    snap = run.get("snap", False)
    if not isinstance(snap, bool):
        raise ScenarioError(f"[run] snap: expected true or false, got {snap!r}")

    scales = rss_limit = None
    if scaled:
        if "segments" not in scaled:
            raise ScenarioError("[params] segments: missing (the scaled segment lengths, λ_(1) = 1)")
        kw: dict[str, Any] = {}
        for k, v in scaled.items():
            if k == "segments":
                kw[k] = tuple(_numbers(v, f"[params] {k}").ravel())
            elif k in PER_STABILIZER:
                kw[k] = _numbers(v, f"[params] {k}")
            else:
                kw[k] = _number(v, f"[params] {k}")
        kw.setdefault("clearance", () if len(kw["segments"]) == 1 else 0.0)
        if snap:
            kw["segments"], note = _snap(kw["segments"], spu)
            notes += note
        try:
            params = Params(**kw)
        except ValueError as e:
            raise ScenarioError(f"[params]: {e}") from None
    else:
        kw = {}
        for k, v in phys.items():
            if k in ("deck", "hole_diameter"):
                continue
            if k in ("segment_lengths", "stabilizer_positions", "interface", "clearance"):
                kw[k] = tuple(_numbers(v, f"[physical] {k}").ravel()) if k != "clearance" else _numbers(
                    v, f"[physical] {k}")
            else:
                kw[k] = _number(v, f"[physical] {k}")
        try:
            setup = _deck_setup(phys, kw, path) if "deck" in phys or "hole_diameter" in phys else from_physical(**kw)
        except ScenarioError:
            raise
        except TypeError as e:
            raise ScenarioError(f"[physical]: {e}") from None
        except ValueError as e:
            raise ScenarioError(f"[physical]: {e}") from None
        params, scales, rss_limit = setup.params, setup.scales, setup.rss_limit
        if snap:
            segs, note = _snap(params.segments, spu)
            notes += note
            params = params.replace(segments=segs)

    ell = None if scales is None else float(scales.length)

    def length_of(key_scaled, key_m, table, tname, required=False):
        if key_scaled in table and key_m in table:
            raise ScenarioError(f"[{tname}]: give {key_scaled} or {key_m}, not both")
        if key_m in table:
            if ell is None:
                raise ScenarioError(f"[{tname}] {key_m}: metres need a [physical] scenario (use {key_scaled})")
            return _number(table[key_m], f"[{tname}] {key_m}", positive=True) / ell
        if key_scaled in table:
            return _number(table[key_scaled], f"[{tname}] {key_scaled}", positive=True)
        if required:
            raise ScenarioError(f"[{tname}] {key_scaled}: missing")
        return None

    length = length_of("length", "length_m", run, "run", required=True)
    n = length * spu
    if abs(n - round(n)) > 1e-6 * max(1, n):
        length = round(n) / spu
        notes.append(f"length rounded to {length:g} ℓ1 (a whole number of steps)")

    def force(key_scaled, key_kn, shape_ok):
        if key_scaled in rss_t and key_kn in rss_t:
            raise ScenarioError(f"[rss]: give {key_scaled} or {key_kn}, not both")
        if key_kn in rss_t:
            if scales is None:
                raise ScenarioError(f"[rss] {key_kn}: kN need a [physical] scenario (use {key_scaled})")
            f = _numbers(rss_t[key_kn], f"[rss] {key_kn}") * 1e3 / float(scales.force)
            name = key_kn
        elif key_scaled in rss_t:
            f, name = _numbers(rss_t[key_scaled], f"[rss] {key_scaled}"), key_scaled
        else:
            return None
        if not shape_ok(f.shape):
            raise ScenarioError(f"[rss] {name}: wrong shape {f.shape}")
        if rss_limit is not None and np.any(np.linalg.norm(np.atleast_2d(f), axis=-1) > float(rss_limit) * (1 + 1e-6)):
            raise ScenarioError(f"[rss] {name}: exceeds the actuator limit rss_limit_kn")
        return f

    f1 = force("force", "force_kn", lambda s: s == (2,))
    fs = force("forces", "forces_kn", lambda s: len(s) == 2 and s[1] == 2)
    step_at = length_of("step_at", "step_at_m", rss_t, "rss")
    breaks = None
    if "breaks" in rss_t or "breaks_m" in rss_t:
        if "breaks_m" in rss_t:
            if ell is None:
                raise ScenarioError("[rss] breaks_m: metres need a [physical] scenario (use breaks)")
            breaks = _numbers(rss_t["breaks_m"], "[rss] breaks_m") / ell
        else:
            breaks = _numbers(rss_t["breaks"], "[rss] breaks")
    if fs is not None:
        if breaks is None or f1 is not None or step_at is not None:
            raise ScenarioError("[rss] forces: give forces together with breaks (and no force/step_at)")
        try:
            rss = rss_piecewise(tuple(breaks.ravel()), fs)
        except ValueError as e:
            raise ScenarioError(f"[rss] breaks/forces: {e}") from None
    elif f1 is not None:
        if breaks is not None:
            raise ScenarioError("[rss] breaks: needs forces (one more than breaks)")
        rss = rss_step(step_at, tuple(f1)) if step_at is not None else rss_constant(tuple(f1))
    else:
        raise ScenarioError("[rss]: give force (constant, or with step_at) or breaks + forces")

    if "initial_inclination" in run and "initial_inclination_deg" in run:
        raise ScenarioError("[run]: give initial_inclination or initial_inclination_deg, not both")
    inc = _number(run["initial_inclination"], "[run] initial_inclination") if "initial_inclination" in run else (
        math.radians(_number(run.get("initial_inclination_deg", 0.0), "[run] initial_inclination_deg")))
    azi = _number(run.get("azimuth_deg", 0.0), "[run] azimuth_deg")
    f32 = run.get("float32", False)
    if not isinstance(f32, bool):
        raise ScenarioError(f"[run] float32: expected true or false, got {f32!r}")

    out_dir = out.get("dir", "bpm_run")
    if not isinstance(out_dir, str) or not out_dir:
        raise ScenarioError(f"[output] dir: expected a folder name, got {out_dir!r}")
    interval = _number(out.get("survey_interval_m", 30.0), "[output] survey_interval_m", positive=True)
    out_units = None
    if "units" in out:
        out_units = _choice(out["units"], "[output] units", ("si", "us"))
        if scales is None:
            raise ScenarioError("[output] units: output units need a [physical] scenario (scaled runs have none)")

    grid, opts = {}, {}
    for k, v in sw.items():
        if k in _SWEEP_OPTS:
            opts[k] = v
        elif k in _PARAMS[1:]:
            grid[k] = _axis(v, f"[sweep] {k}")
        else:
            raise ScenarioError(f"[sweep] {k}: unknown key; allowed: {', '.join(_PARAMS[1:] + _SWEEP_OPTS)}")
    if "length" in opts:
        L = _number(opts["length"], "[sweep] length", positive=True)
        opts["length"] = round(L * spu) / spu
    if "window" in opts:
        opts["window"] = _number(opts["window"], "[sweep] window", positive=True)
    if "chunk_size" in opts and (isinstance(opts["chunk_size"], bool) or not isinstance(opts["chunk_size"], int)
                                 or opts["chunk_size"] < 1):
        raise ScenarioError(f"[sweep] chunk_size: expected a positive integer, got {opts['chunk_size']!r}")

    from ._step import make_grid

    try:
        make_grid(params.segments, spu)
    except ValueError as e:
        raise ScenarioError(f"[run] steps_per_unit: {e} (or set snap = true)") from None
    stab = _stability(_table(doc, "stability", _STABILITY), params, rss, scales)
    options = _run_options(run, params, scales, ell, azi, max(length, opts.get("length", length)),
                           _table(doc, "profile", _PROFILE))
    ctrl_t = _table(doc, "controller", _CONTROLLER)
    if "controller" in doc:
        options["controller"] = _controller(ctrl_t, scales, rss_limit, int(spu), inc, azi, snap,
                                            options.get("kinematics", "angles"), notes)
    return Scenario(title, params, rss, float(length), int(spu), float(inc), azi, scales, rss_limit, out_dir,
                    interval, grid, opts, stab, f32, notes, options, out_units)


# -- physical values with units ("25 klbf") and BHA decks --------------------------------
#: The tables whose physical keys may carry units: plain numbers are in the unit the key
#: names (``_m``: m, ``_kn``: kN, ``_deg``: °; ``[physical]``: `from_physical`'s units).
_UNIT_TABLES = ("physical", "rss", "run", "profile", "output", "stability", "controller")
_DECK_GIVES = ("segment_lengths", "stabilizer_positions", "rss_pad_distance", "flexural_stiffness",
               "distributed_weight", "clearance", "gauge_length", "gauge_clearance")


def _key_unit(table, key):
    """The unit of a key's plain numbers, or ``None`` for a scaled or unitless key."""
    from ._units import _PHYSICAL_UNITS

    if table == "physical":
        return "m" if key == "hole_diameter" else _PHYSICAL_UNITS.get(key)
    if table == "controller" and key in _CONTROLLER_FIELD_GAINS:
        return None  # compound units: plain numbers only (`_controller` says so)
    for suffix, unit in (("_m", "m"), ("_kn", "kN"), ("_deg", "°")):
        if key.endswith(suffix):
            return unit
    return None


def _with_units(doc):
    """Replace every ``"VALUE UNIT"`` string (or list of them) of a physical key by its
    number in the key's unit, in place; the errors name the key and the problem."""
    from ._units import parse_quantity, unit_dimension

    def one(v, where, unit):
        if not isinstance(v, str):
            return v
        try:
            q = parse_quantity(v)
            dim = unit_dimension(q.unit)
        except ValueError as e:
            raise ScenarioError(f"{where}: {e}") from None
        want = unit_dimension(unit)
        if dim != want:
            raise ScenarioError(f"{where}: {v!r} is a {dim}, expected a {want} (plain numbers are in {unit})")
        return float(q.to(unit))

    def walk(v, where, unit):
        if isinstance(v, dict):  # a {start, stop, num} range
            return {k: walk(x, f"{where}.{k}", unit) if k in ("start", "stop") else x for k, x in v.items()}
        return [walk(x, where, unit) for x in v] if isinstance(v, list) else one(v, where, unit)

    for tname in _UNIT_TABLES:
        t = doc.get(tname)
        if not isinstance(t, dict):
            continue
        for k, v in t.items():
            where = f"[{tname}] {k}"
            if not (isinstance(v, (str, dict)) or isinstance(v, list) and any(isinstance(x, (str, list)) for x in v)):
                continue
            unit = _key_unit(tname, k)
            if unit is None:
                if k == "deck" and tname == "physical":
                    continue
                if isinstance(v, str) and any(c.isdigit() for c in v) and not v.strip().isalpha():
                    hint = next((f"{k}{s}" for s in ("_m", "_kn") if f"{k}{s}" in _ALLOWED.get(tname, ())), None)
                    if hint is not None:
                        raise ScenarioError(f"{where}: {v!r} has a unit, but {k} is scaled; give {hint} "
                                            "(a [physical] scenario)")
                continue
            t[k] = walk(v, where, unit)


def _deck_setup(phys, kw, path):
    """`from_physical` of a scenario's ``deck`` (a BHA deck file, relative to the scenario)
    with the ``[physical]`` keys (bit law, WOB, limits) overriding its ``[drilling]``."""
    import dataclasses

    from ._deck import DeckError, deck_setup, load_deck, reduce_deck

    if "deck" not in phys:
        raise ScenarioError("[physical] hole_diameter: applies to a deck only (give clearance otherwise)")
    ref = phys["deck"]
    if not isinstance(ref, str) or not ref:
        raise ScenarioError(f"[physical] deck: expected the path of a BHA deck file, got {ref!r}")
    for k in _DECK_GIVES:
        if k in phys:
            raise ScenarioError(f"[physical] {k}: the deck gives the BHA geometry, EI, weight and clearances; "
                                f"remove {k} or the deck")
    file = Path(ref) if Path(ref).is_absolute() else path.parent / ref
    try:
        deck = load_deck(file)
        if "hole_diameter" in phys:
            hole = _number(phys["hole_diameter"], "[physical] hole_diameter", positive=True)
            bit = deck.components[0]
            if hole < bit.od * (1 - 1e-12):
                raise ScenarioError(f"[physical] hole_diameter: {hole:.6g} m is smaller than the bit's od "
                                    f"({bit.od:.6g} m)")
            for c in deck.components:
                if c.type == "stabilizer" and c.extra["blade_od"] > hole * (1 + 1e-12):
                    raise ScenarioError(f"[physical] hole_diameter: {hole:.6g} m is smaller than the blade od of "
                                        f"{c.label}")
            deck = dataclasses.replace(deck, hole_diameter=hole)
        return deck_setup(deck, reduce_deck(deck), **kw)
    except DeckError as e:
        raise ScenarioError(f"[physical] deck: {e}") from None


_ALLOWED = {"physical": _PHYSICAL, "rss": _RSS, "run": _RUN, "profile": _PROFILE, "output": _OUTPUT,
            "stability": _STABILITY, "controller": _CONTROLLER}


def _choice(v, key, allowed):
    if v not in allowed:
        raise ScenarioError(f"{key}: expected one of {', '.join(allowed)}, got {v!r}")
    return v


def _positive_int(v, key):
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ScenarioError(f"{key}: expected a positive integer, got {v!r}")
    return v


def _run_options(run, params, scales, ell, azimuth_deg, length, prof):
    """`simulate`'s keywords from ``[run]`` and ``[profile]``, checked as `simulate`
    checks them (`bpm_jax._options`), each error naming its key."""
    from ._options import _check_walls

    opts: dict[str, Any] = {}
    kin = _choice(run.get("kinematics", "angles"), "[run] kinematics", ("angles", "exact"))
    if kin == "exact":
        opts.update(kinematics="exact", initial_azimuth=math.radians(azimuth_deg),
                    rss_frame=_choice(run.get("rss_frame", "transported"), "[run] rss_frame",
                                      ("transported", "high_side")))
    elif "rss_frame" in run:
        raise ScenarioError("[run] rss_frame: applies to kinematics = \"exact\" only")
    if "contact_smoothing" in run and "contact_smoothing_kn" in run:
        raise ScenarioError("[run]: give contact_smoothing or contact_smoothing_kn, not both")
    if "contact_smoothing_kn" in run:
        if scales is None:
            raise ScenarioError("[run] contact_smoothing_kn: kN need a [physical] scenario (use contact_smoothing)")
        opts["contact_smoothing"] = _number(run["contact_smoothing_kn"], "[run] contact_smoothing_kn",
                                            positive=True) * 1e3 / float(scales.force)
    elif "contact_smoothing" in run:
        opts["contact_smoothing"] = _number(run["contact_smoothing"], "[run] contact_smoothing", positive=True)
    for k in ("ncp_sweeps", "ncp_polish"):
        if k in run:
            opts[k] = _positive_int(run[k], f"[run] {k}")
    if "initial_bit_inclination" in run and "initial_bit_inclination_deg" in run:
        raise ScenarioError("[run]: give initial_bit_inclination or initial_bit_inclination_deg, not both")
    if "initial_bit_inclination" in run:
        opts["initial_bit_inclination"] = _number(run["initial_bit_inclination"], "[run] initial_bit_inclination")
    elif "initial_bit_inclination_deg" in run:
        opts["initial_bit_inclination"] = math.radians(
            _number(run["initial_bit_inclination_deg"], "[run] initial_bit_inclination_deg"))
    if prof:
        opts["clearance_profile"] = _profile(prof, params, ell, length)
    try:
        _check_walls(params, opts.get("clearance_profile"), opts.get("contact_smoothing"))
    except ValueError as e:
        raise ScenarioError(f"[profile]: {e}" if prof else f"[run]: {e}") from None
    return opts


def _profile(t, params, ell, run_length):
    """The ``[profile]`` table as a `ClearanceProfile` (lengths scaled by ℓ1 where given in metres)."""
    from ._profile import ClearanceProfile

    m = params.n_nonideal
    if m == 0:
        raise ScenarioError("[profile]: this BHA has no non-ideal stabilizer (nothing to profile)")

    def length(key, required=False, many=False, **checks):
        """A scaled length (or `many` lengths) from ``key`` or from metres in ``key_m``."""
        km = key + "_m"
        if key in t and km in t:
            raise ScenarioError(f"[profile]: give {key} or {km}, not both")
        if km in t and ell is None:
            raise ScenarioError(f"[profile] {km}: metres need a [physical] scenario (use {key})")
        for k, unit in ((km, ell), (key, 1.0)):
            if k in t:
                v = _numbers(t[k], f"[profile] {k}") if many else _number(t[k], f"[profile] {k}", **checks)
                return v / unit
        if required:
            raise ScenarioError(f"[profile] {key}: missing (or {km})")
        return None

    kind = _choice(t.get("kind", "washout"), "[profile] kind", ("washout", "samples"))
    allowed = {"washout": ("kind", "start", "end", "enlargement", "minor_enlargement", "spacing", "length",
                           "angle_deg", "interpolation"),
               "samples": ("kind", "depths", "major", "minor", "angle_deg", "interpolation")}[kind]
    for k in t:
        base = k[:-2] if k.endswith("_m") else k
        if base not in allowed:
            raise ScenarioError(f"[profile] {k}: not a key of kind = \"{kind}\"; allowed: {', '.join(allowed)}")
    interp = _choice(t.get("interpolation", "step" if kind == "washout" else "linear"), "[profile] interpolation",
                     ("linear", "step"))
    angle = np.radians(_numbers(t["angle_deg"], "[profile] angle_deg")) if "angle_deg" in t else None
    try:
        if kind == "washout":
            if angle is None and params.has_ellipse:
                angle = np.asarray(params.walls()[1])
            a, b = params.walls()[0][:, 0], params.walls()[0][:, 1]
            span = length("length", positive=True)
            start, end = length("start", required=True), length("end", required=True)
            return ClearanceProfile.washout(
                np.asarray(a), start, end, length("enlargement", required=True, nonneg=True),
                spacing=length("spacing", required=True, positive=True),
                length=max(span if span is not None else run_length, end), minor=np.asarray(b),
                minor_enlargement=length("minor_enlargement", nonneg=True), angle=angle, kind=interp)
        depths = length("depths", required=True, many=True)
        major = length("major", required=True, many=True)
        minor = length("minor", many=True)
        if angle is not None and angle.ndim == 1 and depths.ndim == 1 and angle.shape[0] == m and m != len(depths):
            angle = np.broadcast_to(angle, (len(depths), m))
        return ClearanceProfile.from_samples(depths, major, minor, angle, kind=interp)
    except ValueError as e:
        raise ScenarioError(f"[profile]: {e}") from None


def _stability(t, params, rss, scales):
    """The ``[stability]`` table: onset curves (parameter name → values, radians for
    angles), the contact linearisation, its force, the ηΠ scan."""
    contact = t.get("contact", "ideal")
    if contact not in ("ideal", "free", "steady"):
        raise ScenarioError(f"[stability] contact: expected ideal, free or steady, got {contact!r}")
    curves = {}
    for k in _STABILITY_CURVES:
        if k in t:
            v = _axis(t[k], f"[stability] {k}").ravel()
            name = k[:-4] if k.endswith("_deg") else k
            if name in curves:
                raise ScenarioError(f"[stability] {k}: give {name} or {name}_deg, not both")
            vals = np.radians(v) if k.endswith("_deg") else v
            for x in vals:
                try:
                    params.replace(**{name: float(x)})
                except ValueError as e:
                    raise ScenarioError(f"[stability] {k}: {e}") from None
            curves[name] = vals
    if not curves:  # the classic pictures: against bit walk and against flip
        curves = {n: np.radians(np.linspace(-30.0, 30.0, 13)) for n in ("walk", "flip")}
    if "force" in t and "force_kn" in t:
        raise ScenarioError("[stability]: give force or force_kn, not both")
    force = None
    if "force_kn" in t:
        if scales is None:
            raise ScenarioError("[stability] force_kn: kN need a [physical] scenario (use force)")
        force = _numbers(t["force_kn"], "[stability] force_kn") * 1e3 / float(scales.force)
    elif "force" in t:
        force = _numbers(t["force"], "[stability] force")
    if force is not None and force.shape != (2,):
        raise ScenarioError(f"[stability] force: expected [f2, f3], got shape {force.shape}")
    if force is None:  # for the steady contact (also when --contact asks for it)
        force = np.asarray(rss.forces)[-1]  # the schedule's last (final) force
    rng = _numbers(t.get("eta_pi_range", [0.02, 2.0]), "[stability] eta_pi_range")
    if rng.shape != (2,) or not 0 < rng[0] < rng[1]:
        raise ScenarioError(f"[stability] eta_pi_range: expected [low, high] with 0 < low < high, got {rng.tolist()}")
    n = t.get("n", 40)
    if isinstance(n, bool) or not isinstance(n, int) or n < 2:
        raise ScenarioError(f"[stability] n: expected an integer ≥ 2, got {n!r}")
    return dict(curves=curves, contact=contact, force=tuple(float(f) for f in force),
                eta_pi_range=(float(rng[0]), float(rng[1])), n=n)


def target_direction(inclination_deg, azimuth_deg, reference_azimuth_deg):
    """The model direction (Θ2, Θ3) [rad] of the true inclination and azimuth [°] about
    the reference azimuth of plane 2: the inverse of `direction_to_tangent` (module
    docstring, *Controller angles*), in NumPy."""
    inc = math.radians(inclination_deg)
    d = math.radians(azimuth_deg - reference_azimuth_deg)
    a, b, c = math.sin(inc) * math.cos(d), math.sin(inc) * math.sin(d), math.cos(inc)
    return math.atan2(a, c), b / math.hypot(a, c)


def _controller(t, scales, rss_limit, spu, inc, azi, snap, kinematics, notes):
    """The ``[controller]`` table as a `PIDHold` (module docstring), every value checked
    here (and the sensor against the grid by `check_controller`) before anything runs."""
    import jax

    from ._control import Actuator, PIDHold, Sensor, check_controller

    K = "[controller]"
    kind = t.get("kind")
    if kind is None:
        raise ScenarioError(f'{K} kind: missing; give kind = "pid_hold"')
    if kind != "pid_hold":
        raise ScenarioError(f'{K} kind: expected "pid_hold" (the only controller a scenario file describes; '
                            f'RecedingHorizon is available from Python only), got {kind!r}')
    force = None if scales is None else float(scales.force)  # F* [N]
    ell = None if scales is None else float(scales.length)  # ℓ1 [m]
    per_deg = 180.0 / math.pi  # a value per degree is this many per radian

    def physical(key, scaled_key):
        if scales is None:
            raise ScenarioError(f"{K} {key}: field units need a [physical] scenario (use {scaled_key})")
        v = t[key]
        if isinstance(v, str) and key in _CONTROLLER_FIELD_GAINS:
            raise ScenarioError(f"{K} {key}: a plain number in {_CONTROLLER_FIELD_GAINS[key]} (unit strings are "
                                f"not supported for this compound unit), got {v!r}")

    def one_of(*keys):
        given = [k for k in keys if k in t]
        if len(given) > 1:
            raise ScenarioError(f"{K}: give {' or '.join(keys)}, not both")
        return given[0] if given else None

    def pair(key, v, nonneg=True):
        x = _numbers(v, f"{K} {key}")
        if x.shape not in ((), (2,)):
            raise ScenarioError(f"{K} {key}: expected a number or a (plane 2, plane 3) pair, got shape {x.shape}")
        if nonneg and np.any(x < 0):
            raise ScenarioError(f"{K} {key}: must be ≥ 0 (positive gains are negative feedback: a positive "
                                f"plane-2 force builds), got {x.tolist()}")
        return float(x) if x.ndim == 0 else tuple(float(e) for e in x)

    def scaled(x, factor):
        return x * factor if isinstance(x, float) else tuple(e * factor for e in x)

    # the target direction
    if "target" in t:
        if "target_inclination_deg" in t or "target_azimuth_deg" in t:
            raise ScenarioError(f"{K}: give target [rad] or target_inclination_deg/target_azimuth_deg, not both")
        tv = _numbers(t["target"], f"{K} target")
        if tv.shape != (2,):
            raise ScenarioError(f"{K} target: expected [inclination, azimuthal arc] in radians, got shape {tv.shape}")
        target = (float(tv[0]), float(tv[1]))
    else:
        ti = (_number(t["target_inclination_deg"], f"{K} target_inclination_deg") if "target_inclination_deg" in t
              else math.degrees(inc))
        if not 0.0 <= ti <= 180.0:
            raise ScenarioError(f"{K} target_inclination_deg: expected 0 to 180°, got {ti!r}")
        ta = _number(t["target_azimuth_deg"], f"{K} target_azimuth_deg") if "target_azimuth_deg" in t else azi
        target = target_direction(ti, ta, azi)
        if kinematics == "angles" and abs(target[1]) > 0.2:
            notes.append(f"[controller] target: an azimuthal arc of {target[1]:.3g} rad about [run] azimuth_deg; "
                         "the angle kinematics are a small-arc model: set azimuth_deg near the target azimuth or "
                         'kinematics = "exact"')

    # gains: scaled (F* per rad, per rad·ℓ1, per rad/ℓ1) or field units
    gains = {}
    for g, field_key, factor in (("kp", "kp_kn_per_deg", lambda: per_deg * 1e3 / force),
                                 ("ki", "ki_kn_per_deg_m", lambda: per_deg * 1e3 / force * ell),
                                 ("kd", "kd_kn_m_per_deg", lambda: per_deg * 1e3 / force / ell)):
        key = one_of(g, field_key)
        if key == g:
            gains[g] = pair(g, t[g])
        elif key is not None:
            physical(key, g)
            gains[g] = scaled(pair(key, t[key]), factor())
        else:
            gains[g] = 0.0
    if all(np.all(np.asarray(v) == 0) for v in gains.values()):
        notes.append("[controller]: kp = ki = kd = 0, so the loop commands no force (only the actuator limits act)")

    # the sensor: lengths scaled or in metres, a whole number of steps
    def length(key_scaled, key_m, required=False):
        key = one_of(key_scaled, key_m)
        if key is None:
            if required:
                raise ScenarioError(f"{K} {key_scaled}: missing (the sensor's distance behind the bit, a whole "
                                    f"number ≥ 1 of steps of 1/steps_per_unit; or {key_m} in metres)")
            return None, None
        if key == key_m:
            physical(key, key_scaled)
            v = _number(t[key], f"{K} {key}", positive=True) / ell
        else:
            v = _number(t[key], f"{K} {key}", positive=True)
        if snap:
            n = max(1, round(v * spu))
            if abs(v * spu - n) > 1e-9 * max(1.0, v * spu):
                notes.append(f"{K} {key} snapped to the grid: {n} steps ({n / spu:.6g} ℓ1"
                             + (f", {n / spu * ell:.6g} m" if key == key_m else "") + f"; was {v * spu:.6g} steps)")
                v = n / spu
        return v, key

    offset, offset_key = length("sensor_offset", "sensor_offset_m", required=True)
    interval, interval_key = length("survey_interval", "survey_interval_m")
    noise_key = one_of("noise", "noise_deg")
    noise = 0.0
    if noise_key is not None:
        noise = pair(noise_key, t[noise_key])
        if noise_key == "noise_deg":
            noise = scaled(noise, math.pi / 180.0)
    key = None
    if "seed" in t:
        seed = t["seed"]
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ScenarioError(f"{K} seed: expected an integer ≥ 0 (the PRNG key jax.random.key(seed)), "
                                f"got {seed!r}")
        key = jax.random.key(seed)
    elif np.any(np.asarray(noise) > 0):
        raise ScenarioError(f"{K} seed: {noise_key} > 0 needs a seed (an integer: the noise is drawn from "
                            "jax.random.key(seed), so a run is reproducible)")

    # the actuator: scaled, or kN and kN per metre; the scenario's rss_limit_kn by default
    fkey = one_of("max_force", "max_force_kn")
    max_force = float("inf") if rss_limit is None else float(np.asarray(rss_limit))
    if fkey == "max_force":
        max_force = _number(t[fkey], f"{K} {fkey}", positive=True)
    elif fkey is not None:
        physical(fkey, "max_force")
        max_force = _number(t[fkey], f"{K} {fkey}", positive=True) * 1e3 / force
    if fkey is not None and rss_limit is not None and max_force > float(np.asarray(rss_limit)) * (1 + 1e-9):
        raise ScenarioError(f"{K} {fkey}: exceeds the actuator limit [physical] rss_limit_kn "
                            f"({float(np.asarray(rss_limit)) * force / 1e3:.6g} kN)")
    rkey = one_of("max_rate", "max_rate_kn_per_m")
    max_rate = float("inf")
    if rkey == "max_rate":
        max_rate = _number(t[rkey], f"{K} {rkey}", positive=True)
    elif rkey is not None:
        physical(rkey, "max_rate")
        max_rate = _number(t[rkey], f"{K} {rkey}", positive=True) * 1e3 / force * ell

    where = {"Sensor offset": offset_key, "Sensor survey_interval": interval_key, "Sensor noise": noise_key}
    try:
        ctrl = PIDHold(target=target, **gains,
                       sensor=Sensor(offset=offset, survey_interval=interval, noise=noise, key=key),
                       actuator=Actuator(max_force=max_force, max_rate=max_rate))
        check_controller(ctrl, spu)
    except ValueError as e:
        name = next((k for prefix, k in where.items() if str(e).startswith(prefix) and k), None)
        hint = " (or set [run] snap = true to round it to the grid)" if "whole number" in str(e) else ""
        raise ScenarioError(f"{K} {name}: {e}{hint}" if name else f"{K}: {e}") from None
    return ctrl


def _snap(segments, spu):
    segs = tuple(max(1, round(s * spu)) / spu for s in segments)
    segs = (1.0,) + segs[1:]
    notes = [f"BHA lengths snapped to the grid: λ = {tuple(round(s, 6) for s in segs)} (was "
             f"{tuple(round(s, 6) for s in segments)})"] if segs != tuple(segments) else []
    return segs, notes
