"""Physical (SI / field) units in and out of the scaled model.

Scaling (seed §2.4.3): lengths by ℓ1, the bit-to-first-stabilizer distance; forces by
F* = 3EI/ℓ1²; moments by M* = F*ℓ1. The scaled beam equation u'''' = 3q of the model
follows from EI·(ℓ1 ũ)'''' / ℓ1⁴ = w: ũ'''' = w ℓ1³/EI = 3 (w ℓ1/F*), so the scaled
distributed weight is w̃ = w ℓ1 / F* (a force per length times a length, over a force).

Bit/rock law (seed §2.4.2, 2.4.7–2.4.14): with axial penetration per revolution d1 [m]
and angular penetration φ [rad] per revolution, F_axial = H1 d1, lateral force
H2, H3 times the lateral penetration, moment H4, H5 times the angular penetration.
H1, H2, H3 are forces per length [N/m]; H4, H5 moments per radian [N·m]. The active
weight on bit is W = H1 d1 (total weight on bit minus the bluntness term G1). Then

    η = √(H2² + H3²)/H1          (dimensionless),
    χ = √(H4² + H5²)/(H1 ℓ1²)    (dimensionless: N·m / (N/m · m²)),
    ϖ = atan2(H3, H2),  ς = atan2(H5, H4),
    Π = W/F*,  ηΠ = η W/F*,  ε = χ/η = √(H4² + H5²)/(√(H2² + H3²) ℓ1²)

(ε is independent of W and of H1).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._compile import jit
from ._params import Params, _float, _values
from ._survey import COURSE_LENGTH, _angle_between, tangent_to_angles, well_path

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._trajectory import TrajectoryBase
    from ._typing import ArrayLike


__all__ = ["Scales", "ScaledSetup", "from_physical", "FieldTrajectory", "to_field", "convert", "to_si", "unit_dimension",
           "UNITS", "UnitSystem", "Quantity", "parse_quantity"]

_DEG = 180.0 / math.pi


# -- units: exact conversions, SI and US oilfield ---------------------------------------
#: Exact definitions (NIST SP 811; the international foot and pound of 1959).
FOOT = 0.3048  # m
INCH = 0.0254  # m
POUND = 0.45359237  # kg
STANDARD_GRAVITY = 9.80665  # m/s²
POUND_FORCE = POUND * STANDARD_GRAVITY  # N (= 4.4482216152605 N)
US_GALLON = 231.0 * INCH**3  # m³ (= 3.785411784 L)

# dimension → SI unit of the dimension (what `to_si` returns)
_SI_UNIT = {"length": "m", "force": "N", "moment": "N·m", "stiffness": "N·m²", "force/length": "N/m",
            "curvature": "rad/m", "density": "kg/m³", "pressure": "Pa", "angle": "rad"}
_RAD_PER_DEG = math.pi / 180.0
# canonical unit → (dimension, value of one unit in the dimension's SI unit)
_UNITS: dict[str, tuple[str, float]] = {
    "m": ("length", 1.0), "mm": ("length", 1e-3), "cm": ("length", 1e-2), "km": ("length", 1e3),
    "ft": ("length", FOOT), "in": ("length", INCH),
    "N": ("force", 1.0), "kN": ("force", 1e3), "lbf": ("force", POUND_FORCE), "klbf": ("force", 1e3 * POUND_FORCE),
    "N·m": ("moment", 1.0), "kN·m": ("moment", 1e3), "ft·lbf": ("moment", FOOT * POUND_FORCE),
    "kft·lbf": ("moment", 1e3 * FOOT * POUND_FORCE), "in·lbf": ("moment", INCH * POUND_FORCE),
    "N·m²": ("stiffness", 1.0), "kN·m²": ("stiffness", 1e3), "MN·m²": ("stiffness", 1e6),
    "lbf·in²": ("stiffness", POUND_FORCE * INCH**2), "lbf·ft²": ("stiffness", POUND_FORCE * FOOT**2),
    "N/m": ("force/length", 1.0), "kN/m": ("force/length", 1e3), "lbf/ft": ("force/length", POUND_FORCE / FOOT),
    "lbf/in": ("force/length", POUND_FORCE / INCH),
    "rad/m": ("curvature", 1.0), "°/m": ("curvature", _RAD_PER_DEG), "°/10m": ("curvature", _RAD_PER_DEG / 10.0),
    "°/30m": ("curvature", _RAD_PER_DEG / 30.0), "°/100ft": ("curvature", _RAD_PER_DEG / (100.0 * FOOT)),
    "°/ft": ("curvature", _RAD_PER_DEG / FOOT),
    "kg/m³": ("density", 1.0), "g/cm³": ("density", 1e3), "sg": ("density", 1e3),
    "ppg": ("density", POUND / US_GALLON), "lb/ft³": ("density", POUND / FOOT**3),
    "Pa": ("pressure", 1.0), "kPa": ("pressure", 1e3), "MPa": ("pressure", 1e6), "GPa": ("pressure", 1e9),
    "psi": ("pressure", POUND_FORCE / INCH**2), "ksi": ("pressure", 1e3 * POUND_FORCE / INCH**2),
    "Mpsi": ("pressure", 1e6 * POUND_FORCE / INCH**2),
    "°": ("angle", _RAD_PER_DEG), "rad": ("angle", 1.0),
}
_ALIASES = {"lbf·ft": "ft·lbf", "klbf·ft": "kft·lbf", "lbf·in": "in·lbf", "lb/gal": "ppg", "kn·m": "kN·m",
            "n·m": "N·m", "nm": "N·m", "knm": "kN·m", "ft·klbf": "kft·lbf", "in²·lbf": "lbf·in²",
            "°/100'": "°/100ft", "°/30": "°/30m", "pcf": "lb/ft³", "kg/l": "g/cm³", "sgu": "sg",
            "meter": "m", "metre": "m", "meters": "m", "metres": "m", "feet": "ft", "foot": "ft", "inch": "in",
            "inches": "in", "°/100feet": "°/100ft"}


def _normal(unit: str) -> str:
    """A unit string in the table's spelling (spaces dropped, ``*``/``-``/``.``/``⋅``
    as ``·``, ``^2``/``2`` as ``²``, ``deg`` as ``°``), before the case-blind look-up."""
    u = unit.strip().replace(" ", "")
    u = re.sub(r"(?i)deg(?:rees?|a)?", "°", u)
    u = re.sub(r"(?<=[A-Za-z°²³])[*.\-⋅](?=[A-Za-z])", "·", u)
    u = u.replace("^2", "²").replace("^3", "³")
    u = re.sub(r"(?<=[a-zA-Z])2\b", "²", u)
    u = re.sub(r"(?<=[a-zA-Z])3\b", "³", u)
    u = re.sub(r"(?i)\blbs\b", "lb", u)
    return u


_LOOKUP = {k.lower(): k for k in _UNITS} | {k.lower(): v for k, v in _ALIASES.items()}


def _unit(unit: str) -> tuple[str, str, float]:
    """(canonical name, dimension, SI factor) of `unit`, or `ValueError` naming it."""
    if not isinstance(unit, str):
        raise ValueError(f"a unit must be a string such as 'ft' or 'klbf', got {unit!r}")
    key = _LOOKUP.get(_normal(unit).lower())
    if key is None:
        known = ", ".join(_UNITS)
        raise ValueError(f"unknown unit {unit!r}; known units: {known}")
    return (key, *_UNITS[key])


def unit_dimension(unit: str) -> str:
    """The dimension of `unit` (``"length"``, ``"force"``, ``"moment"``, ``"stiffness"``,
    ``"force/length"``, ``"curvature"``, ``"density"``, ``"pressure"`` or ``"angle"``)."""
    return _unit(unit)[1]


def convert(value: ArrayLike, unit: str, to: str) -> Any:
    """`value` in `unit` expressed in the unit `to` (same dimension).

    A multiplication by an exact factor (1 ft = 0.3048 m, 1 in = 0.0254 m,
    1 lbf = 0.45359237 kg × 9.80665 m/s² = 4.4482216152605 N, 1 US gal = 231 in³),
    so it works on NumPy and JAX arrays and under `jit` and `grad`. Units are
    strings such as ``"m"``, ``"ft"``, ``"in"``, ``"kN"``, ``"klbf"``,
    ``"ft·lbf"`` (also ``"ft-lbf"``, ``"lbf*ft"``), ``"lbf·in²"``, ``"lbf/ft"``,
    ``"°/30m"``, ``"°/100ft"``, ``"°/10m"``, ``"ppg"``, ``"psi"``; spaces, case and
    ``deg`` for ``°`` do not matter. The whole table is `UNITS`.

    Raises `ValueError` for an unknown unit or units of different dimensions.
    """
    a, da, fa = _unit(unit)
    b, db, fb = _unit(to)
    if da != db:
        raise ValueError(f"cannot convert {a} ({da}) to {b} ({db})")
    if a == b:
        return value
    return value * (fa / fb)


def to_si(value: ArrayLike, unit: str) -> Any:
    """`value` in `unit` converted to the SI unit of its dimension (m, N, N·m, N·m², N/m,
    rad/m, kg/m³, Pa, rad)."""
    _, dim, f = _unit(unit)
    return value * f if f != 1.0 else value


#: Every unit `convert` knows: name → (dimension, size in the dimension's SI unit).
UNITS: dict[str, tuple[str, float]] = dict(_UNITS)


class UnitSystem(NamedTuple):
    """Which unit each kind of output is given in (strings that `convert` knows).

    - `length`: depths and positions (MD, TVD, north, east).
    - `diameter`: diameters, clearances and stabilizer offsets.
    - `force`: forces (WOB, RSS force, side forces).
    - `moment`: moments.
    - `dls`: curvatures: build, walk, turn and dogleg severity.
    - `stiffness`: EI; `weight_per_length`: buoyed weight per length;
      `density`: mud and material densities; `pressure`: Young's modulus.

    `UnitSystem.si()` is m, m, kN, kN·m, °/30m, N·m², N/m, kg/m³, Pa;
    `UnitSystem.us()` (US oilfield) is ft, in, klbf, ft·lbf, °/100ft, lbf·in²,
    lbf/ft, ppg, psi. Change single entries with ``_replace`` or
    ``UnitSystem.of("us", dls="°/30m")``.
    """

    length: str = "m"
    diameter: str = "m"
    force: str = "kN"
    moment: str = "kN·m"
    dls: str = "°/30m"
    stiffness: str = "N·m²"
    weight_per_length: str = "N/m"
    density: str = "kg/m³"
    pressure: str = "Pa"

    @classmethod
    def si(cls) -> UnitSystem:
        """SI (the package's default): m, m, kN, kN·m, °/30m, N·m², N/m, kg/m³, Pa."""
        return cls()

    @classmethod
    def us(cls) -> UnitSystem:
        """US oilfield: ft, in, klbf, ft·lbf, °/100ft, lbf·in², lbf/ft, ppg, psi."""
        return cls("ft", "in", "klbf", "ft·lbf", "°/100ft", "lbf·in²", "lbf/ft", "ppg", "psi")

    @classmethod
    def of(cls, units: str | UnitSystem | None = None, **overrides: str) -> UnitSystem:
        """A `UnitSystem` from ``"si"``, ``"us"`` (also ``"field"``, ``"oilfield"``), an
        existing system or ``None`` (SI), with single entries overridden. Every entry
        is checked: an unknown unit or one of the wrong dimension raises `ValueError`
        naming the entry."""
        if units is None:
            base = cls.si()
        elif isinstance(units, UnitSystem):
            base = units
        elif isinstance(units, str) and units.strip().lower() in ("si", "metric"):
            base = cls.si()
        elif isinstance(units, str) and units.strip().lower() in ("us", "field", "oilfield", "us oilfield"):
            base = cls.us()
        else:
            raise ValueError(f"units: expected 'si', 'us' or a UnitSystem, got {units!r}")
        for k in overrides:
            if k not in cls._fields:
                raise ValueError(f"UnitSystem has no entry {k!r}; entries: {', '.join(cls._fields)}")
        out = base._replace(**overrides)
        for name, u in zip(cls._fields, out):
            dim = _unit(u)[1]
            if dim != _SYSTEM_DIMENSION[name]:
                raise ValueError(f"UnitSystem {name} = {u!r} is a unit of {dim}, not of {_SYSTEM_DIMENSION[name]}")
        return out


_SYSTEM_DIMENSION = dict(length="length", diameter="length", force="force", moment="moment", dls="curvature",
                         stiffness="stiffness", weight_per_length="force/length", density="density",
                         pressure="pressure")


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Quantity:
    """A number (or array) with its unit, for any argument of `from_physical`.

    ``Quantity(25.0, "klbf")`` for the weight on bit, ``Quantity((12.0, 30.0), "ft")``
    for stabilizer positions. `from_physical` converts it to the unit that
    argument's name or docstring states and refuses a unit of the wrong dimension.
    A pytree whose leaf is `value` (the unit is static), so it passes `jit`.
    """

    value: Any
    unit: str = field(metadata=dict(static=True))

    def __post_init__(self):
        _unit(self.unit)

    def to(self, unit: str) -> Any:
        """The value in `unit`."""
        v = self.value
        if isinstance(v, (list, tuple)):
            v = np.asarray(v, dtype=float)
        return convert(v, self.unit, unit)


def parse_quantity(text: str) -> Quantity:
    """``"8.5 in"``, ``"25 klbf"``, ``"3.5°/100ft"`` → `Quantity` (number, then unit)."""
    m = re.fullmatch(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.+?)\s*", text)
    if not m:
        raise ValueError(f"{text!r} is not a number followed by a unit (e.g. '8.5 in')")
    return Quantity(float(m.group(1)), m.group(2))


# argument of `from_physical` → the unit its plain numbers are in
_PHYSICAL_UNITS = {
    "segment_lengths": "m", "stabilizer_positions": "m", "rss_pad_distance": "m", "flexural_stiffness": "N·m²",
    "weight_on_bit": "N", "distributed_weight": "N/m", "clearance": "m", "walk_deg": "°", "flip_deg": "°",
    "rss_limit_kn": "kN", "rss_force_kn": "kN", "tilt_limit_deg": "°", "gauge_length": "m", "gauge_clearance": "m",
}


def _from_quantities(kw: dict) -> dict:
    """`from_physical`'s arguments with every `Quantity` converted to the argument's unit."""
    out = {}
    for k, v in kw.items():
        if isinstance(v, Quantity):
            if k not in _PHYSICAL_UNITS:
                raise ValueError(f"{k} takes no Quantity (give its plain numbers as documented)")
            target = _PHYSICAL_UNITS[k]
            try:
                v = v.to(target)
            except ValueError as e:
                raise ValueError(f"{k}: {e}") from None
        out[k] = v
    return out


class Scales(NamedTuple):
    """The scales that map the model's variables to SI units (a pytree).

    - `length`: ℓ1 [m], bit to first stabilizer; ξ = L/ℓ1.
    - `force`: F* = 3EI/ℓ1² [N].

    The moment scale M* = F*ℓ1 [N·m] is `moment`. Methods convert scaled values
    to and from SI/field units (pure `jnp`, usable under `jit` and `grad`).
    """

    length: Any
    force: Any

    @classmethod
    def from_stiffness(cls, length, flexural_stiffness) -> Scales:
        """Scales of a BHA with ℓ1 = `length` [m] and EI = `flexural_stiffness` [N·m²]."""
        ell = _float(length)
        return cls(ell, 3.0 * _float(flexural_stiffness) / (ell * ell))

    @property
    def moment(self):
        """M* = F*ℓ1 [N·m]."""
        return self.force * self.length

    @property
    def flexural_stiffness(self):
        """EI = F*ℓ1²/3 [N·m²]."""
        return self.force * self.length**2 / 3.0

    def length_to_m(self, x):
        """Scaled length (ξ, s̃, δ, R̃*) → metres."""
        return _float(x) * self.length

    def length_from_m(self, metres):
        """Metres → scaled length."""
        return _float(metres) / self.length

    def force_to_kn(self, f):
        """Scaled force → kN."""
        return _float(f) * (self.force / 1e3)

    def force_from_kn(self, kn):
        """kN → scaled force F/F*."""
        return _float(kn) * 1e3 / self.force

    def moment_to_knm(self, m):
        """Scaled moment → kN·m."""
        return _float(m) * (self.moment / 1e3)

    def curvature_to_dls(self, kappa, course_length=COURSE_LENGTH):
        """Scaled curvature κ [rad per ℓ1] → degrees per `course_length` metres (°/30 m).

        κ/ℓ1 rad/m · course_length · 180/π; e.g. κ = 10⁻³ with ℓ1 = 3.66 m gives
        0.4696 °/30 m.
        """
        return _float(kappa) / self.length * (course_length * _DEG)

    def curvature_from_dls(self, dls, course_length=COURSE_LENGTH):
        """Degrees per `course_length` metres (°/30 m) → scaled curvature [rad per ℓ1]."""
        return _float(dls) * self.length / (course_length * _DEG)

    def length_to(self, x, unit="m"):
        """Scaled length → `unit` (``"m"``, ``"ft"``, ``"in"``, …; see `convert`)."""
        return convert(self.length_to_m(x), "m", unit)

    def length_from(self, value, unit="m"):
        """A length in `unit` → scaled length."""
        return self.length_from_m(convert(_float(value), unit, "m"))

    def force_to(self, f, unit="kN"):
        """Scaled force → `unit` (``"N"``, ``"kN"``, ``"lbf"``, ``"klbf"``)."""
        return convert(_float(f) * self.force, "N", unit)

    def force_from(self, value, unit="kN"):
        """A force in `unit` → scaled force F/F*."""
        return convert(_float(value), unit, "N") / self.force

    def moment_to(self, m, unit="kN·m"):
        """Scaled moment → `unit` (``"N·m"``, ``"kN·m"``, ``"ft·lbf"``, …)."""
        return convert(_float(m) * self.moment, "N·m", unit)

    def curvature_to(self, kappa, unit="°/30m"):
        """Scaled curvature κ [rad per ℓ1] → a dogleg rate in `unit` (``"°/30m"``,
        ``"°/100ft"``, ``"°/10m"``, ``"rad/m"``, …): κ/ℓ1 rad/m, converted."""
        return convert(_float(kappa) / self.length, "rad/m", unit)

    def curvature_from(self, value, unit="°/30m"):
        """A dogleg rate in `unit` → scaled curvature [rad per ℓ1]."""
        return convert(_float(value), unit, "rad/m") * self.length


class ScaledSetup(NamedTuple):
    """Result of `from_physical` (a pytree; unpacks as a 4-tuple).

    - `params`: the scaled `Params`.
    - `scales`: the `Scales` (ℓ1, F*) to map results back.
    - `rss_limit`: scaled actuator limit |F_RSS| ≤ limit / F*, or ``None``.
    - `rss_force`: the given RSS force(s) scaled, same shape, or ``None``.
    """

    params: Params
    scales: Scales
    rss_limit: Any
    rss_force: Any


def _check(x, name, unit, *, positive=True, allow_zero=False):
    v = _values(x)
    if v is None:
        return None
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} = {v.tolist()!r} {unit} is not finite")
    if positive:
        ok = v >= 0 if allow_zero else v > 0
        if not np.all(ok):
            rel = "≥ 0" if allow_zero else "> 0"
            raise ValueError(f"{name} = {v.tolist()!r} {unit} must be {rel}")
    return v


def _static_lengths(values, name):
    if values is None:
        return None
    if isinstance(values, jax.core.Tracer) or any(isinstance(v, jax.core.Tracer) for v in np.ravel(np.asarray(values, dtype=object))):
        raise ValueError(f"{name} fix the model's delays and must be concrete numbers, not traced values")
    try:
        out = tuple(float(v) for v in np.ravel(np.asarray(values, dtype=float)))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be a sequence of numbers in metres") from e
    if not out:
        raise ValueError(f"{name} must hold at least one stabilizer")
    return out


def from_physical(
    *,
    segment_lengths: Sequence[float] | None = None,
    stabilizer_positions: Sequence[float] | None = None,
    rss_pad_distance: ArrayLike | None,
    flexural_stiffness: ArrayLike | None,
    weight_on_bit: ArrayLike | None,
    distributed_weight: ArrayLike | None = 0.0,
    clearance: ArrayLike | None = None,
    eta: ArrayLike | None = None,
    chi: ArrayLike | None = None,
    epsilon: ArrayLike | None = None,
    interface: Sequence[ArrayLike] | None = None,
    walk_deg: ArrayLike | None = None,
    flip_deg: ArrayLike | None = None,
    rss_limit_kn: ArrayLike | None = None,
    rss_force_kn: ArrayLike | None = None,
    tilt_limit_deg: ArrayLike | None = None,
    gauge_length: ArrayLike | None = None,
    gauge_clearance: ArrayLike | None = None,
) -> ScaledSetup:
    """Scaled model parameters from a BHA and bit described in SI units.

    Give the geometry either as `segment_lengths` or as `stabilizer_positions`, and
    the bit either as (`eta`, and `chi` or `epsilon`) or as `interface` = H1…H5.

    **Arguments** (all keyword-only):

    - `segment_lengths`: ``(ℓ1, …, ℓn)`` [m]: bit to stabilizer 1, then stabilizer
      to stabilizer; the last stabilizer is the ideal one. Gives λ_(k) = ℓ_k/ℓ1
      (λ_(1) = 1). Must be concrete (they fix the delays, hence static).
    - `stabilizer_positions`: alternatively the stabilizers' distances from the bit
      [m], strictly increasing.
    - `rss_pad_distance`: distance of the RSS pads from the bit [m], strictly
      between the bit and stabilizer 1; Δ = distance/ℓ1.
    - `flexural_stiffness`: EI [N·m²] > 0; F* = 3EI/ℓ1².
    - `weight_on_bit`: active weight on bit W [N] > 0 (total weight on bit minus
      the bluntness term G1); Π = W/F*.
    - `distributed_weight`: buoyed BHA weight per length w [N/m] ≥ 0; w̃ = wℓ1/F*.
    - `clearance`: radial clearance R* = hole radius − stabilizer radius [m] ≥ 0 of
      the non-ideal stabilizers 1…n−1 (scalar or one per stabilizer; required when
      n > 1, omit when n = 1); R̃* = R*/ℓ1.
    - `eta`: lateral steering resistance η > 0 (dimensionless); ηΠ = ηW/F*.
    - `chi`: angular steering resistance χ > 0 (dimensionless, seed (2.4.14)), or
      `epsilon` = χ/η > 0 directly.
    - `interface`: ``(H1, H2, H3, H4, H5)`` of the bit/rock law: H1, H2, H3 [N/m],
      H4, H5 [N·m/rad]; H1, H2, H4 > 0. Gives η, χ (see the module docstring) and
      walk ϖ = atan2(H3, H2), flip ς = atan2(H5, H4), so `walk_deg`/`flip_deg` must
      then be left out.
    - `walk_deg`, `flip_deg`: bit walk and flip angles in degrees, |·| < 90
      (default 0).
    - `rss_limit_kn`: optional actuator limit [kN] > 0 on the magnitude of the
      lateral RSS force; scaled as limit·10³/F*.
    - `rss_force_kn`: optional RSS force(s) [kN], shape ``(2,)`` or ``(N, 2)``
      (plane 2, plane 3), scaled by F*; checked against `rss_limit_kn`.
    - `tilt_limit_deg`: optional bit-tilt saturation ψ* [°] ≥ 0 (`Params.tilt_limit`,
      radians; an angle, so not scaled); or instead
    - `gauge_length`, `gauge_clearance`: the bit's gauge length L_g [m] > 0 and its
      radial gauge clearance c_g [m] ≥ 0 (hole radius minus gauge radius), giving
      ψ* = c_g/L_g (the tilt at which the back of the gauge meets the wall, small
      angles). Default: no saturation (model D).

    **Units.** Plain numbers are in the units stated above (SI; kN and degrees where
    the name says so). Any argument may instead be a `Quantity` in another unit of the
    same dimension, chosen per argument: ``weight_on_bit=Quantity(25.0, "klbf")``,
    ``stabilizer_positions=Quantity((12.0, 30.0), "ft")``,
    ``flexural_stiffness=Quantity(2.5e9, "lbf·in²")``, ``rss_limit_kn=Quantity(3.6,
    "klbf")`` (H1…H5 of `interface` may be Quantities in N/m- and N·m-compatible
    units). A unit of the wrong dimension raises `ValueError` naming the argument.

    **Returns:** a `ScaledSetup` ``(params, scales, rss_limit, rss_force)``.

    Concrete bad values raise `ValueError` naming the argument; traced values
    (under `jit`, `vmap`, `grad`) pass through unchecked, and every `Params` leaf is
    computed with `jnp`, so the map is differentiable. Example, the seed's Table 3.1
    (benchmark): ``segment_lengths=(3.66, 3.66)``, ``rss_pad_distance=0.6``,
    ``flexural_stiffness=7.2e6``, ``distributed_weight=1.08e3`` give F* = 1.612·10³
    kN, w̃ = 2.451·10⁻³, R̃* = 2.73·10⁻⁴…2.73·10⁻³ for R* = 1…10 mm, an actuator limit
    of 16 kN scales to 9.92·10⁻³, and Δ = 0.6/3.66 = 0.1639 — the table prints 1/6
    (0.1667, which would be a 0.61 m pad distance); this function uses the numbers.
    The table's ηΠ ∈ [0.37, 0.837] for W ∈ [20, 45] kN implies η ≈ 30
    (ηΠ = 0.372, 0.837 with η = 30) and, with its ε = 0.1, χ = 3.
    """
    # -- units: a Quantity in any unit of the argument's dimension -----------------------
    q = _from_quantities(dict(
        segment_lengths=segment_lengths, stabilizer_positions=stabilizer_positions, rss_pad_distance=rss_pad_distance,
        flexural_stiffness=flexural_stiffness, weight_on_bit=weight_on_bit, distributed_weight=distributed_weight,
        clearance=clearance, walk_deg=walk_deg, flip_deg=flip_deg, rss_limit_kn=rss_limit_kn,
        rss_force_kn=rss_force_kn, tilt_limit_deg=tilt_limit_deg, gauge_length=gauge_length,
        gauge_clearance=gauge_clearance))
    segment_lengths, stabilizer_positions, rss_pad_distance = (q["segment_lengths"], q["stabilizer_positions"],
                                                               q["rss_pad_distance"])
    flexural_stiffness, weight_on_bit, distributed_weight = (q["flexural_stiffness"], q["weight_on_bit"],
                                                             q["distributed_weight"])
    clearance, walk_deg, flip_deg, rss_limit_kn = q["clearance"], q["walk_deg"], q["flip_deg"], q["rss_limit_kn"]
    rss_force_kn, tilt_limit_deg, gauge_length, gauge_clearance = (q["rss_force_kn"], q["tilt_limit_deg"],
                                                                   q["gauge_length"], q["gauge_clearance"])
    if interface is not None and any(isinstance(h, Quantity) for h in interface):
        interface = tuple(h.to("N/m" if k < 3 else "N·m") if isinstance(h, Quantity) else h
                          for k, h in enumerate(interface))

    # -- geometry (static) -----------------------------------------------------------
    if (segment_lengths is None) == (stabilizer_positions is None):
        raise ValueError("give exactly one of segment_lengths or stabilizer_positions (metres)")
    if segment_lengths is not None:
        segs = _static_lengths(segment_lengths, "segment_lengths")
        for k, s in enumerate(segs, start=1):
            if not (math.isfinite(s) and s > 0):
                raise ValueError(f"segment length ℓ_{k} = {s!r} m must be a finite number > 0")
    else:
        pos = _static_lengths(stabilizer_positions, "stabilizer_positions")
        prev = 0.0
        for k, s in enumerate(pos, start=1):
            if not math.isfinite(s):
                raise ValueError(f"stabilizer {k} position {s!r} m is not finite")
            if not s > prev:
                where = "the bit" if k == 1 else f"stabilizer {k - 1} ({prev!r} m)"
                raise ValueError(
                    f"stabilizer positions must increase away from the bit: stabilizer {k} at "
                    f"{s!r} m is not beyond {where}"
                )
            prev = s
        segs = tuple(b - a for a, b in zip((0.0,) + pos[:-1], pos))
    ell1 = segs[0]
    lam = tuple(s / ell1 for s in segs)
    lam = (1.0,) + lam[1:]
    n = len(segs)

    # -- checks of concrete physical values -----------------------------------------
    d = _check(rss_pad_distance, "rss_pad_distance", "m")
    if d is not None and not np.all(d < ell1):
        raise ValueError(
            f"rss_pad_distance = {d.tolist()!r} m must lie between the bit and stabilizer 1 "
            f"(0 < distance < ℓ1 = {ell1!r} m)"
        )
    _check(flexural_stiffness, "flexural_stiffness EI", "N·m²")
    _check(weight_on_bit, "weight_on_bit W", "N")
    _check(distributed_weight, "distributed_weight w", "N/m", allow_zero=True)
    if n == 1:
        if clearance is not None and np.size(np.asarray(clearance, dtype=object)) != 0:
            raise ValueError("a BHA with one (ideal) stabilizer has no clearance: leave clearance out")
        clearance_m = ()
    else:
        if clearance is None:
            raise ValueError(
                f"clearance (metres) is required for the {n - 1} non-ideal stabilizer(s); "
                "0 makes a stabilizer ideal"
            )
        c = _check(clearance, "clearance R*", "m", allow_zero=True)
        if c is not None and not (c.ndim == 0 or c.shape == (n - 1,)):
            raise ValueError(
                f"clearance must be a scalar or one value per non-ideal stabilizer ({n - 1}), got shape {c.shape}"
            )
        clearance_m = clearance

    # -- bit / rock ------------------------------------------------------------------
    if interface is not None:
        if eta is not None or chi is not None or epsilon is not None:
            raise ValueError("give the bit either as interface=(H1, …, H5) or as eta with chi/epsilon, not both")
        if walk_deg is not None or flip_deg is not None:
            raise ValueError(
                "with interface=(H1, …, H5) the walk (atan2(H3, H2)) and flip (atan2(H5, H4)) follow "
                "from the law: leave walk_deg and flip_deg out"
            )
        if len(interface) != 5:
            raise ValueError(f"interface must be (H1, H2, H3, H4, H5), got {len(interface)} values")
        H1, H2, H3, H4, H5 = (_float(h) for h in interface)
        for name, h, unit in (("H1", H1, "N/m"), ("H2", H2, "N/m"), ("H4", H4, "N·m/rad")):
            _check(h, name, unit)
        for name, h, unit in (("H3", H3, "N/m"), ("H5", H5, "N·m/rad")):
            _check(h, name, unit, positive=False)
        lat = jnp.sqrt(H2 * H2 + H3 * H3)
        ang = jnp.sqrt(H4 * H4 + H5 * H5)
        eta_v = lat / H1
        eps_v = ang / (lat * ell1 * ell1)
        walk = jnp.arctan2(H3, H2)
        flip = jnp.arctan2(H5, H4)
    else:
        if eta is None:
            raise ValueError("give the bit as eta with chi or epsilon, or as interface=(H1, …, H5)")
        if (chi is None) == (epsilon is None):
            raise ValueError("give exactly one of chi (angular steering resistance) or epsilon = chi/eta")
        _check(eta, "eta η", "(dimensionless)")
        eta_v = _float(eta)
        if chi is not None:
            _check(chi, "chi χ", "(dimensionless)")
            eps_v = _float(chi) / eta_v
        else:
            _check(epsilon, "epsilon ε", "(dimensionless)")
            eps_v = _float(epsilon)
        for name, a in (("walk_deg", walk_deg), ("flip_deg", flip_deg)):
            v = _check(0.0 if a is None else a, name, "°", positive=False)
            if v is not None and not np.all(np.abs(v) < 90.0):
                raise ValueError(f"{name} = {v.tolist()!r}° must satisfy |{name}| < 90°")
        walk = jnp.deg2rad(_float(0.0 if walk_deg is None else walk_deg))
        flip = jnp.deg2rad(_float(0.0 if flip_deg is None else flip_deg))

    # -- bit-tilt saturation (an angle: not scaled) --------------------------------------
    tilt = None
    if tilt_limit_deg is not None:
        if gauge_length is not None or gauge_clearance is not None:
            raise ValueError("give tilt_limit_deg or gauge_length with gauge_clearance, not both")
        _check(tilt_limit_deg, "tilt_limit_deg ψ*", "°", allow_zero=True)
        tilt = jnp.deg2rad(_float(tilt_limit_deg))
    elif gauge_length is not None or gauge_clearance is not None:
        if gauge_length is None or gauge_clearance is None:
            raise ValueError("a tilt limit from the gauge needs both gauge_length and gauge_clearance (metres)")
        _check(gauge_length, "gauge_length", "m")
        _check(gauge_clearance, "gauge_clearance", "m", allow_zero=True)
        tilt = _float(gauge_clearance) / _float(gauge_length)

    # -- scaling ---------------------------------------------------------------------
    scales = Scales.from_stiffness(ell1, flexural_stiffness)
    Fs = scales.force
    params = Params(
        segments=lam,
        rss_position=_float(rss_pad_distance) / ell1,
        eta_pi=eta_v * _float(weight_on_bit) / Fs,
        epsilon=eps_v,
        walk=walk,
        flip=flip,
        weight=_float(distributed_weight) * ell1 / Fs,
        clearance=() if n == 1 else _float(clearance_m) / ell1,
        tilt_limit=tilt,
    )

    limit = None
    if rss_limit_kn is not None:
        _check(rss_limit_kn, "rss_limit_kn", "kN")
        limit = scales.force_from_kn(rss_limit_kn)
    force = None
    if rss_force_kn is not None:
        fv = _check(rss_force_kn, "rss_force_kn", "kN", positive=False)
        if fv is not None:
            if fv.ndim not in (1, 2) or fv.shape[-1] != 2:
                raise ValueError(f"rss_force_kn must have shape (2,) or (N, 2) (plane 2, plane 3), got {fv.shape}")
            lv = _values(rss_limit_kn) if rss_limit_kn is not None else None
            if lv is not None:
                mag = np.hypot(fv[..., 0], fv[..., 1])
                if np.any(mag > float(lv) * (1 + 1e-12)):
                    raise ValueError(
                        f"RSS force magnitude {float(mag.max()):.6g} kN exceeds the actuator limit {float(lv):.6g} kN"
                    )
        force = scales.force_from_kn(rss_force_kn)
    return ScaledSetup(params, scales, limit, force)


class FieldTrajectory(NamedTuple):
    """A simulated hole in field units, at the trajectory's grid points.

    - `md`: measured depth [m]; `tvd`, `north`, `east`: centreline [m] (`well_path`).
    - `inclination`, `azimuth`: hole direction at the bit [°] (azimuth in [0, 360);
      it is `azimuth0_deg` where the hole is exactly vertical).
    - `build_rate`, `turn_rate`: d(inclination)/dMD and d(azimuth)/dMD [°/30 m];
      `dls`: dogleg severity, the rate of change of the hole tangent [°/30 m].
    - `bit_inclination`, `bit_azimuth`: bit axis direction [°].
    - `bit_tilt`: ``(T, 2)`` ψ = θ0 − Θ0 [°] (plane 2, plane 3).
    - `contact_force`: ``(T, n−1, 2)`` wall force on the non-ideal stabilizers [kN];
      `stabilizer_offset`: ``(T, n−1, 2)`` [m].
    - `bit_force`, `ideal_force`, `rss_force`: ``(T, 2)`` [kN]; `bit_moment`:
      ``(T, 2)`` [kN·m].
    """

    md: Any
    tvd: Any
    north: Any
    east: Any
    inclination: Any
    azimuth: Any
    build_rate: Any
    turn_rate: Any
    dls: Any
    bit_inclination: Any
    bit_azimuth: Any
    bit_tilt: Any
    contact_force: Any
    stabilizer_offset: Any
    bit_force: Any
    ideal_force: Any
    rss_force: Any
    bit_moment: Any


def _derivative(f, x):
    """df/dx on a grid along axis 0: central inside, one-sided at the ends."""
    if f.shape[0] < 2:
        return jnp.zeros_like(f)
    fwd = (f[1:] - f[:-1]) / (x[1:] - x[:-1])
    if f.shape[0] == 2:
        return jnp.concatenate([fwd, fwd])
    mid = (f[2:] - f[:-2]) / (x[2:] - x[:-2])
    return jnp.concatenate([fwd[:1], mid, fwd[-1:]])


def _turn_rate_of(tangent, md):
    """Dogleg rate |dt/ds| [rad per MD unit] from the angles between neighbours."""
    T = tangent.shape[0]
    if T < 2:
        return jnp.zeros((T,), tangent.dtype)
    one = _angle_between(tangent[:-1], tangent[1:]) / jnp.diff(md)
    if T == 2:
        return jnp.concatenate([one, one])
    mid = _angle_between(tangent[:-2], tangent[2:]) / (md[2:] - md[:-2])
    return jnp.concatenate([one[:1], mid, one[-1:]])


def to_field(traj: TrajectoryBase, scales: Scales, azimuth0_deg: ArrayLike = 0.0,
             course_length: ArrayLike = COURSE_LENGTH, *, units: str | UnitSystem | None = None) -> FieldTrajectory:
    """A `Trajectory` in field units (metres, degrees, °/30 m, kN; or `units`).

    **Arguments:**

    - `traj`: a `Trajectory` from `simulate`, or an `ExactTrajectory`
      (``kinematics="exact"``: its exact path and true azimuths; `azimuth0_deg` must be 0).
    - `scales`: the run's `Scales` (from `from_physical` or `Scales.from_stiffness`).
    - `azimuth0_deg`: azimuth of the model's plane 2 (reference azimuth), degrees.
    - `course_length`: course length of the rates [m] (30 for °/30 m); used when
      `units` is not given.
    - `units`: optional output units, ``"si"``, ``"us"`` or a `UnitSystem`: lengths
      (MD, TVD, N, E) in its `length`, stabilizer offsets in `diameter`, rates in
      `dls`, forces in `force`, moments in `moment` (angles stay degrees). Default:
      the fields as listed in `FieldTrajectory` (m, °/`course_length` m, kN, kN·m).

    **Returns:** a `FieldTrajectory`. Directions use the mapping of
    `direction_to_tangent` (regular at vertical). Rates are finite differences on
    the grid (central, one-sided at the ends); where the RSS force jumps the hole
    direction jumps (a kink), which shows as a one-cell spike in the rates. The turn
    rate uses the unwrapped azimuth and is ill-conditioned in near-vertical hole.
    Jittable and differentiable.
    """
    traj._check_azimuth0(azimuth0_deg)
    if units is None:
        return _to_field(traj, scales, _float(azimuth0_deg), _float(course_length))
    u = UnitSystem.of(units)
    f = _to_field(traj, scales, _float(azimuth0_deg), _float(COURSE_LENGTH))
    length = lambda x: convert(x, "m", u.length)  # noqa: E731
    rate = lambda x: convert(x, "°/30m", u.dls)  # noqa: E731
    force = lambda x: convert(x, "kN", u.force)  # noqa: E731
    return f._replace(md=length(f.md), tvd=length(f.tvd), north=length(f.north), east=length(f.east),
                      build_rate=rate(f.build_rate), turn_rate=rate(f.turn_rate), dls=rate(f.dls),
                      contact_force=force(f.contact_force), stabilizer_offset=convert(f.stabilizer_offset, "m", u.diameter),
                      bit_force=force(f.bit_force), ideal_force=force(f.ideal_force), rss_force=force(f.rss_force),
                      bit_moment=convert(f.bit_moment, "kN·m", u.moment))


@jit
def _to_field(traj, scales, azimuth0_deg, course_length):
    az0 = jnp.deg2rad(azimuth0_deg)
    path = well_path(traj, scales, azimuth0_deg=azimuth0_deg)
    md = path.md
    inc, azi = tangent_to_angles(path.tangent, az0)
    bt = traj._bit_tangent(az0)
    binc, bazi = tangent_to_angles(bt, az0)
    per = course_length * _DEG
    build = _derivative(inc, md) * per
    turn = _derivative(jnp.unwrap(azi), md) * per
    dls = _turn_rate_of(path.tangent, md) * per
    kn = lambda f: scales.force_to_kn(f)  # noqa: E731
    return FieldTrajectory(
        md=md,
        tvd=path.tvd,
        north=path.north,
        east=path.east,
        inclination=inc * _DEG,
        azimuth=azi * _DEG,
        build_rate=build,
        turn_rate=turn,
        dls=dls,
        bit_inclination=binc * _DEG,
        bit_azimuth=bazi * _DEG,
        bit_tilt=_float(traj.bit_tilt) * _DEG,
        contact_force=kn(traj.contact_force),
        stabilizer_offset=scales.length_to_m(traj.stabilizer_offset),
        bit_force=kn(traj.bit_force),
        ideal_force=kn(traj.ideal_force),
        rss_force=kn(traj.rss_force),
        bit_moment=scales.moment_to_knm(traj.bit_moment),
    )
