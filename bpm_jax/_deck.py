"""BHA decks: a bottom-hole assembly as a list of components (TOML), reduced to the model.

A deck lists the components from the bit upward, each with its outer and inner
diameter, length and material, plus the hole and the mud::

    title = "8½-in push-the-bit RSS"
    [units]                    # the units of plain numbers (default SI: m, m, Pa, kg/m³, kg/m³, N)
    length = "ft"              # component lengths and offsets along the BHA
    diameter = "in"            # od, id, blade_od, gauge_od, the hole
    modulus = "psi"            # Young's modulus
    density = "lb/ft³"         # material density
    mud_weight = "ppg"         # mud density
    force = "klbf"             # forces of [drilling] and [tendency]
    [hole]
    diameter = 8.5             # default: the bit's od
    mud_weight = 10.0
    [materials.steel]
    youngs_modulus = 30e6
    density = 490.0
    [[component]]              # first the bit, then upward
    type = "bit"               # bit | rss | stabilizer | collar | mwd | lwd | flex | sub
    name = "PDC bit"
    length = 1.0
    od = 8.5
    id = 2.0
    material = "steel"         # or youngs_modulus and density given here
    [[component]]
    type = "rss"
    length = 12.0
    od = 6.75
    id = 2.0
    pad_offset = 2.0           # rss only: the pads' distance from the component's bottom
    material = "steel"
    [[component]]
    type = "stabilizer"
    length = 5.0
    od = 6.75
    id = 2.81
    blade_od = 8.375           # stabilizer only
    blade_center = 2.5         # optional: from the component's bottom (default: its middle)
    material = "steel"

Any number may instead be a string with its own unit (``od = "171.45 mm"``). Optional
``[drilling]`` (the nominal operating point and the bit/rock law of `from_physical`:
``weight_on_bit``, ``rss_force``, ``rss_toolface_deg``, ``rss_limit``,
``inclination_deg``, ``eta``, ``chi`` or ``epsilon``, ``walk_deg``, ``flip_deg``)
and ``[tendency]`` (the ranges of `tendency`: ``weight_on_bit``, ``rss_force`` and
``gauge``, a stabilizer's blade OD, swept for each non-ideal stabilizer in turn; each a
list or ``{start, stop, num}``).

**The reduction** (`reduce_deck`). The model is a uniform beam from the bit to its
last stabilizer, which is ideal (centred in the hole); the other stabilizers touch
the wall through their radial clearance. So:

- stabilizer positions are the blade centres' distances from the bit face; the last
  stabilizer is the model's ideal one and the components above it are not modelled;
- the RSS pad distance is the RSS component's bottom plus `pad_offset`;
- I = π(OD⁴ − ID⁴)/64 per component (blades ignored), and the uniform EI is the
  length-weighted harmonic mean over the span [0, L] (bit to last stabilizer),
  ``EI = L / Σ l_i/EI_i``: the beam that rotates by the same angle under the same
  uniform bending moment (curvature M/EI added along the span). Other moment
  distributions weight the parts differently, so the reduction is exact only for
  uniform EI; its error is measured by the length-weighted RMS of the compliance
  deviation ``v = √(Σ (l_i/L)(EI/EI_i − 1)²)`` and a `BhaDeckWarning` is issued when
  ``v`` exceeds `ei_tolerance` (0.25 by default), naming the softest and stiffest
  parts;
- the buoyed weight per length is the span's average of
  ``g(ρ_i − ρ_mud)π(OD_i² − ID_i²)/4`` (mud inside and outside: Archimedes on the
  steel only), which keeps the span's total lateral load;
- the clearance of each non-ideal stabilizer is (hole diameter − blade OD)/2, and
  a bit with ``gauge_length`` gets the tilt limit of `from_physical` from its gauge
  clearance (hole diameter − ``gauge_od``)/2 (``gauge_od`` defaults to its od).

A bad deck raises `DeckError` naming the component (its index and name) or the key.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ._units import STANDARD_GRAVITY, ScaledSetup, _unit, convert, from_physical, parse_quantity, to_si

try:  # Python ≥ 3.11
    import tomllib as _toml
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as _toml

__all__ = ["BhaDeck", "Component", "ReducedBha", "DeckError", "BhaDeckWarning", "load_deck", "parse_deck", "reduce_deck",
           "deck_setup", "stabilizer_index"]

COMPONENT_TYPES = ("bit", "rss", "stabilizer", "collar", "mwd", "lwd", "flex", "sub")
_COMMON = ("type", "name", "length", "od", "id", "material", "youngs_modulus", "density")
_EXTRA = {"bit": ("gauge_length", "gauge_od"), "rss": ("pad_offset",), "stabilizer": ("blade_od", "blade_center")}
_UNIT_KEYS = {"length": "length", "diameter": "length", "modulus": "pressure", "density": "density",
              "mud_weight": "density", "force": "force"}
_SI_DEFAULT = {"length": "m", "diameter": "m", "modulus": "Pa", "density": "kg/m³", "mud_weight": "kg/m³",
               "force": "N"}
_DRILLING = ("weight_on_bit", "rss_force", "rss_toolface_deg", "rss_limit", "inclination_deg", "eta", "chi",
             "epsilon", "walk_deg", "flip_deg")
_TENDENCY = ("weight_on_bit", "rss_force", "gauge")
_TOP = ("title", "units", "hole", "materials", "component", "drilling", "tendency")


class DeckError(ValueError):
    """A BHA deck that cannot be used; the message names the component or key."""


class BhaDeckWarning(UserWarning):
    """The deck's reduction to the uniform model is rough (e.g. EI varies a lot)."""


@dataclass(frozen=True)
class Component:
    """One BHA component in SI units (m, Pa, kg/m³), as read from a deck."""

    index: int  # 1-based position in the deck, from the bit
    type: str
    name: str
    length: float
    od: float
    id: float
    youngs_modulus: float
    density: float
    extra: dict = field(default_factory=dict)  # type-specific keys (m)

    @property
    def label(self) -> str:
        """``component 3 ('near-bit stabilizer', stabilizer)``: how messages name it."""
        return f"component {self.index} ({self.name!r}, {self.type})"

    @property
    def area(self) -> float:
        """Steel cross-section π(OD² − ID²)/4 [m²]."""
        return math.pi * (self.od**2 - self.id**2) / 4.0

    @property
    def second_moment(self) -> float:
        """I = π(OD⁴ − ID⁴)/64 [m⁴]."""
        return math.pi * (self.od**4 - self.id**4) / 64.0

    @property
    def flexural_stiffness(self) -> float:
        """EI [N·m²]."""
        return self.youngs_modulus * self.second_moment


@dataclass(frozen=True)
class BhaDeck:
    """A loaded deck: components (SI) from the bit up, the hole and the mud.

    `drilling` and `tendency` hold the optional tables in SI (forces in N, blade ODs
    in m, angles in degrees, ranges as arrays); `units` the deck's `[units]`."""

    title: str
    components: tuple
    hole_diameter: float
    mud_density: float
    drilling: dict = field(default_factory=dict)
    tendency: dict = field(default_factory=dict)
    units: dict = field(default_factory=dict)
    source: str = "<deck>"


class ReducedBha(NamedTuple):
    """What the model needs from a deck (SI units), from `reduce_deck`.

    - `stabilizer_positions`: blade centres' distances from the bit [m]; the last is
      the model's ideal stabilizer. `stabilizer_names`: their names.
    - `rss_pad_distance`: the RSS pads' distance from the bit [m].
    - `flexural_stiffness`: the uniform EI [N·m²] (harmonic mean over the span).
    - `ei_variation`: the RMS compliance deviation v of the reduction (0 for uniform EI).
    - `distributed_weight`: buoyed weight per length [N/m] over the span.
    - `clearance`: radial clearances of the non-ideal stabilizers [m].
    - `hole_diameter` [m]; `gauge_length`, `gauge_clearance` [m] of the bit, or ``None``.
    - `span`: bit to last stabilizer [m]; `notes`: what the reduction left out.
    """

    stabilizer_positions: tuple
    stabilizer_names: tuple
    rss_pad_distance: float
    flexural_stiffness: float
    ei_variation: float
    distributed_weight: float
    clearance: tuple
    hole_diameter: float
    gauge_length: float | None
    gauge_clearance: float | None
    span: float
    notes: tuple

    def physical(self) -> dict:
        """The BHA keywords of `from_physical` (geometry, EI, weight, clearances, gauge)."""
        kw: dict[str, Any] = dict(stabilizer_positions=self.stabilizer_positions,
                                  rss_pad_distance=self.rss_pad_distance,
                                  flexural_stiffness=self.flexural_stiffness,
                                  distributed_weight=self.distributed_weight)
        if len(self.stabilizer_positions) > 1:
            kw["clearance"] = np.asarray(self.clearance)
        if self.gauge_length is not None:
            kw.update(gauge_length=self.gauge_length, gauge_clearance=self.gauge_clearance)
        return kw


# -- reading ----------------------------------------------------------------------------
def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class _Reader:
    """Numbers of a deck in SI: plain numbers in the deck's `[units]`, strings with their own."""

    def __init__(self, units: dict):
        self.units = units

    def value(self, v, kind, where, *, positive=False, nonneg=False):
        dim = _UNIT_KEYS[kind]
        if isinstance(v, str):
            try:
                q = parse_quantity(v)
                si = float(to_si(q.value, q.unit))
                qdim = _unit(q.unit)[1]
            except ValueError as e:
                raise DeckError(f"{where}: {e}") from None
            if qdim != dim:
                raise DeckError(f"{where}: {v!r} is a {qdim}, expected a {dim}")
        elif _is_number(v):
            if not math.isfinite(v):
                raise DeckError(f"{where}: expected a finite number, got {v!r}")
            si = float(convert(float(v), self.units[kind], _SI_DEFAULT[kind]))
        else:
            raise DeckError(f"{where}: expected a number (or a string such as '8.5 in'), got {v!r}")
        if positive and not si > 0:
            raise DeckError(f"{where}: must be > 0, got {v!r}")
        if nonneg and si < 0:
            raise DeckError(f"{where}: must be ≥ 0, got {v!r}")
        return si

    def values(self, v, kind, where, *, positive=False):
        """A list or a ``{start, stop, num}`` range, in SI."""
        if isinstance(v, dict):
            for k in v:
                if k not in ("start", "stop", "num"):
                    raise DeckError(f"{where}.{k}: unknown key; allowed: start, stop, num")
            try:
                a, b, n = v["start"], v["stop"], v["num"]
            except KeyError as e:
                raise DeckError(f"{where}: a range needs start, stop and num (missing {e.args[0]})") from None
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise DeckError(f"{where}.num: expected a positive integer, got {n!r}")
            a = self.value(a, kind, f"{where}.start", positive=positive)
            b = self.value(b, kind, f"{where}.stop", positive=positive)
            return np.linspace(a, b, n)
        if isinstance(v, list) and v:
            return np.asarray([self.value(x, kind, f"{where}[{i}]", positive=positive) for i, x in enumerate(v)])
        raise DeckError(f"{where}: expected a non-empty list or a {{start, stop, num}} range, got {v!r}")


def _table(doc, name, allowed, where):
    t = doc.get(name, {})
    if not isinstance(t, dict):
        raise DeckError(f"{where}{name}: expected a table [{name}]")
    for k in t:
        if k not in allowed:
            raise DeckError(f"{where}[{name}] {k}: unknown key; allowed: {', '.join(allowed)}")
    return t


def load_deck(path: str | os.PathLike) -> BhaDeck:
    """Read and check a BHA deck TOML file (format: the module docstring of `bpm_jax._deck`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DeckError(f"{path}: no such deck file") from None
    return parse_deck(text, source=str(path))


def parse_deck(text: str, source: str = "<deck>") -> BhaDeck:
    """`load_deck` of a deck's text."""
    try:
        doc = _toml.loads(text)
    except _toml.TOMLDecodeError as e:
        raise DeckError(f"{source}: not valid TOML: {e}") from None
    for k in doc:
        if k not in _TOP:
            raise DeckError(f"{k}: unknown top-level key or table; allowed: {', '.join(_TOP)}")
    ut = _table(doc, "units", tuple(_UNIT_KEYS), "")
    units = dict(_SI_DEFAULT)
    for k, u in ut.items():
        try:
            dim = _unit(u)[1]
        except ValueError as e:
            raise DeckError(f"[units] {k}: {e}") from None
        if dim != _UNIT_KEYS[k]:
            raise DeckError(f"[units] {k}: {u!r} is a unit of {dim}, expected one of {_UNIT_KEYS[k]}")
        units[k] = u
    rd = _Reader(units)

    mats_t = doc.get("materials", {})
    if not isinstance(mats_t, dict):
        raise DeckError("materials: expected tables [materials.NAME]")
    materials = {}
    for name, m in mats_t.items():
        if not isinstance(m, dict):
            raise DeckError(f"[materials.{name}]: expected a table with youngs_modulus and density")
        for k in m:
            if k not in ("youngs_modulus", "density"):
                raise DeckError(f"[materials.{name}] {k}: unknown key; allowed: youngs_modulus, density")
        for k in ("youngs_modulus", "density"):
            if k not in m:
                raise DeckError(f"[materials.{name}] {k}: missing")
        materials[name] = (rd.value(m["youngs_modulus"], "modulus", f"[materials.{name}] youngs_modulus",
                                    positive=True),
                           rd.value(m["density"], "density", f"[materials.{name}] density", positive=True))

    comps_t = doc.get("component")
    if not isinstance(comps_t, list) or not comps_t:
        raise DeckError("[[component]]: a deck needs its components, from the bit up, as [[component]] tables")
    comps = []
    for i, c in enumerate(comps_t, start=1):
        if not isinstance(c, dict):
            raise DeckError(f"component {i}: expected a [[component]] table")
        ctype = c.get("type")
        name = str(c.get("name", f"{ctype} {i}"))
        label = f"component {i} ({name!r}, {ctype})"
        if ctype not in COMPONENT_TYPES:
            raise DeckError(f"component {i} ({name!r}): type {ctype!r} is not one of {', '.join(COMPONENT_TYPES)}")
        allowed = _COMMON + _EXTRA.get(ctype, ())
        for k in c:
            if k not in allowed:
                raise DeckError(f"{label}: unknown key {k!r}; a {ctype} takes {', '.join(allowed)}")
        for k in ("length", "od"):
            if k not in c:
                raise DeckError(f"{label}: {k} missing")
        length = rd.value(c["length"], "length", f"{label}: length", positive=True)
        od = rd.value(c["od"], "diameter", f"{label}: od", positive=True)
        idia = rd.value(c.get("id", 0.0), "diameter", f"{label}: id", nonneg=True)
        if not idia < od:
            raise DeckError(f"{label}: id {c.get('id')!r} must be smaller than od {c['od']!r}")
        if "material" in c:
            if "youngs_modulus" in c or "density" in c:
                raise DeckError(f"{label}: give material or youngs_modulus with density, not both")
            if c["material"] not in materials:
                known = ", ".join(materials) or "none defined"
                raise DeckError(f"{label}: material {c['material']!r} is not in [materials] ({known})")
            E, rho = materials[c["material"]]
        else:
            if "youngs_modulus" not in c or "density" not in c:
                raise DeckError(f"{label}: give material = \"NAME\" or both youngs_modulus and density")
            E = rd.value(c["youngs_modulus"], "modulus", f"{label}: youngs_modulus", positive=True)
            rho = rd.value(c["density"], "density", f"{label}: density", positive=True)
        extra = {}
        if ctype == "stabilizer":
            if "blade_od" not in c:
                raise DeckError(f"{label}: blade_od missing (the blades' outer diameter)")
            extra["blade_od"] = rd.value(c["blade_od"], "diameter", f"{label}: blade_od", positive=True)
            if extra["blade_od"] < od:
                raise DeckError(f"{label}: blade_od {c['blade_od']!r} is smaller than the body od {c['od']!r}")
            bc = (rd.value(c["blade_center"], "length", f"{label}: blade_center", nonneg=True)
                  if "blade_center" in c else 0.5 * length)
            if not bc <= length:
                raise DeckError(f"{label}: blade_center {c['blade_center']!r} lies beyond its length {c['length']!r}")
            extra["blade_center"] = bc
        elif ctype == "rss":
            if "pad_offset" not in c:
                raise DeckError(f"{label}: pad_offset missing (the pads' distance from the component's bottom)")
            po = rd.value(c["pad_offset"], "length", f"{label}: pad_offset", nonneg=True)
            if not po <= length:
                raise DeckError(f"{label}: pad_offset {c['pad_offset']!r} lies beyond its length {c['length']!r}")
            extra["pad_offset"] = po
        elif ctype == "bit":
            if "gauge_length" in c:
                extra["gauge_length"] = rd.value(c["gauge_length"], "length", f"{label}: gauge_length", positive=True)
            if "gauge_od" in c:
                if "gauge_length" not in c:
                    raise DeckError(f"{label}: gauge_od needs gauge_length (the tilt limit needs both)")
                extra["gauge_od"] = rd.value(c["gauge_od"], "diameter", f"{label}: gauge_od", positive=True)
        comps.append(Component(i, ctype, name, length, od, idia, E, rho, extra))

    types = [c.type for c in comps]
    if types[0] != "bit":
        raise DeckError(f"{comps[0].label}: the first component must be the bit (components are listed from the bit up)")
    if types.count("bit") != 1:
        raise DeckError(f"{comps[types.index('bit', 1)].label}: a deck has one bit")
    if types.count("rss") != 1:
        what = "no rss component" if "rss" not in types else "more than one rss component"
        raise DeckError(f"[[component]]: a push-the-bit BHA needs exactly one rss component (found {what})")
    if "stabilizer" not in types:
        raise DeckError("[[component]]: the deck has no stabilizer (the model needs at least one)")

    hole = _table(doc, "hole", ("diameter", "mud_weight"), "")
    bit = comps[0]
    hole_d = rd.value(hole["diameter"], "diameter", "[hole] diameter", positive=True) if "diameter" in hole else bit.od
    if hole_d < bit.od * (1 - 1e-12):
        raise DeckError(f"[hole] diameter {hole['diameter']!r} is smaller than the bit's od ({bit.label})")
    if "mud_weight" not in hole:
        raise DeckError("[hole] mud_weight: missing (the mud density, for the buoyed weight)")
    mud = rd.value(hole["mud_weight"], "mud_weight", "[hole] mud_weight", nonneg=True)
    for c in comps:
        if mud >= c.density:
            raise DeckError(f"{c.label}: the mud ({hole['mud_weight']!r}) is as dense as its material: it would float")
        if c.type == "stabilizer" and c.extra["blade_od"] > hole_d * (1 + 1e-12):
            raise DeckError(f"{c.label}: blade_od is larger than the hole diameter")
    gauge = bit.extra.get("gauge_od", bit.od)
    if "gauge_length" in bit.extra and gauge > hole_d * (1 + 1e-12):
        raise DeckError(f"{bit.label}: gauge_od is larger than the hole diameter")

    drilling = {}
    dt = _table(doc, "drilling", _DRILLING, "")
    for k, v in dt.items():
        where = f"[drilling] {k}"
        if k in ("weight_on_bit", "rss_force", "rss_limit"):
            drilling[k] = rd.value(v, "force", where, positive=k != "rss_force", nonneg=k == "rss_force")
        else:
            if not _is_number(v) or not math.isfinite(v):
                raise DeckError(f"{where}: expected a finite number, got {v!r}")
            drilling[k] = float(v)
    tend = {}
    tt = _table(doc, "tendency", _TENDENCY, "")
    for k, v in tt.items():
        kind = "diameter" if k == "gauge" else "force"
        tend[k] = rd.values(v, kind, f"[tendency] {k}", positive=k != "rss_force")
    title = str(doc.get("title", Path(source).stem))
    return BhaDeck(title, tuple(comps), hole_d, mud, drilling, tend, units, source)


# -- the reduction ------------------------------------------------------------------------
def stabilizer_index(deck: BhaDeck, which: int | str) -> int:
    """The 0-based index among the deck's stabilizers (from the bit) of `which`: its
    1-based number (1 is the near-bit stabilizer) or its name. Raises `DeckError`
    listing the stabilizers when there is no such one."""
    names = [c.name for c in deck.components if c.type == "stabilizer"]
    listing = ", ".join(f"{k} {n!r}" for k, n in enumerate(names, start=1))
    if isinstance(which, str):
        if which in names:
            return names.index(which)
        if which.strip().isdigit():
            which = int(which)
        else:
            raise DeckError(f"stabilizer {which!r}: no stabilizer of that name; the deck's stabilizers: {listing}")
    if isinstance(which, bool) or not isinstance(which, (int, np.integer)) or not 1 <= which <= len(names):
        raise DeckError(f"stabilizer {which!r}: expected a number from 1 to {len(names)} or a name; the deck's "
                        f"stabilizers: {listing}")
    return int(which) - 1


def reduce_deck(deck: BhaDeck, *, ei_tolerance: float = 0.25, gauge: float | None = None,
                stabilizer: int | str = 1) -> ReducedBha:
    """What the model needs from a `BhaDeck` (the rules are in the module docstring).

    **Arguments:**

    - `deck`: a `BhaDeck` from `load_deck`.
    - `ei_tolerance`: the RMS compliance deviation v above which a `BhaDeckWarning`
      says the uniform EI is a rough stand-in (0.25: a quarter).
    - `gauge`: optional blade OD [m] for one stabilizer instead of the deck's (the
      tendency report's gauge sweep).
    - `stabilizer`: which stabilizer `gauge` is for: its number from the bit (1, the
      default, is the near-bit stabilizer) or its name (`stabilizer_index`). The last
      stabilizer is the model's ideal one, whose gauge changes nothing: refused.

    **Returns:** a `ReducedBha` in SI units; raises `DeckError` naming the component
    when the pads do not lie between the bit and the first stabilizer.
    """
    comps = deck.components
    bottoms = np.concatenate([[0.0], np.cumsum([c.length for c in comps])])
    stabs = [(k, c) for k, c in enumerate(comps) if c.type == "stabilizer"]
    pos = tuple(float(bottoms[k] + c.extra["blade_center"]) for k, c in stabs)
    names = tuple(c.name for _, c in stabs)
    for (_, a), (_, b), pa, pb in zip(stabs[:-1], stabs[1:], pos[:-1], pos[1:]):
        if not pb > pa:
            raise DeckError(f"{b.label}: its blade centre is not above that of {a.label}")
    k_rss = next(k for k, c in enumerate(comps) if c.type == "rss")
    rss = comps[k_rss]
    pad = float(bottoms[k_rss] + rss.extra["pad_offset"])
    if not 0.0 < pad < pos[0]:
        raise DeckError(f"{rss.label}: its pads at {pad:.4g} m from the bit must lie between the bit and the first "
                        f"stabilizer ({names[0]!r} at {pos[0]:.4g} m)")
    L = pos[-1]
    # the parts of each component within the span [0, L]
    lengths = np.clip(np.minimum(bottoms[1:], L) - bottoms[:-1], 0.0, None)
    inside = lengths > 0
    EI = np.array([c.flexural_stiffness for c in comps])
    ei = float(L / np.sum(lengths[inside] / EI[inside]))
    frac = lengths / L
    dev = np.where(inside, ei / EI - 1.0, 0.0)
    v = float(np.sqrt(np.sum(frac * dev * dev)))
    if v > ei_tolerance:
        soft = int(np.argmax(np.where(inside, dev, -np.inf)))
        stiff = int(np.argmin(np.where(inside, dev, np.inf)))
        warnings.warn(
            f"{deck.title}: EI varies along the span from the bit to the last stabilizer (RMS compliance deviation "
            f"{v:.3g} > {ei_tolerance:g}; softest {comps[soft].label} EI = {EI[soft]:.4g} N·m², stiffest "
            f"{comps[stiff].label} EI = {EI[stiff]:.4g} N·m²); the model uses the uniform EI = {ei:.4g} N·m² "
            "(harmonic mean), which matches the span's rotation under a uniform moment only",
            BhaDeckWarning, stacklevel=2)
    w_each = np.array([STANDARD_GRAVITY * (c.density - deck.mud_density) * c.area for c in comps])
    w = float(np.sum(lengths * w_each) / L)
    hole = deck.hole_diameter
    blade = [c.extra["blade_od"] for _, c in stabs]
    if gauge is not None:
        k = stabilizer_index(deck, stabilizer)
        if k == len(stabs) - 1:
            raise DeckError(f"gauge of {stabs[k][1].label}: it is the model's ideal (last) stabilizer, whose "
                            "clearance is not modelled; vary a stabilizer below it")
        if not (math.isfinite(gauge) and 0 < gauge <= hole * (1 + 1e-12)):
            raise DeckError(f"gauge {gauge!r} m of {stabs[k][1].label}: a blade OD must be > 0 and at most the hole "
                            f"diameter {hole:.6g} m")
        blade[k] = float(gauge)
    clearance = tuple(0.5 * (hole - b) for b in blade[:-1])
    notes = []
    above = [c for c in comps if bottoms[c.index - 1] >= L]
    if len(stabs) > 1 or above:
        notes.append(f"the last stabilizer ({names[-1]!r}) is the model's ideal one: its clearance "
                     f"{0.5 * (hole - blade[-1]):.4g} m is not modelled"
                     + (f", nor the {len(above)} component(s) above it" if above else ""))
    else:
        notes.append(f"the stabilizer ({names[-1]!r}) is the model's ideal one: its clearance is not modelled")
    bit = comps[0]
    glen = bit.extra.get("gauge_length")
    gcl = None if glen is None else 0.5 * (hole - bit.extra.get("gauge_od", bit.od))
    return ReducedBha(pos, names, pad, ei, v, w, clearance, hole, glen, gcl, L, tuple(notes))


def deck_setup(deck: BhaDeck, reduced: ReducedBha | None = None, **changes: Any) -> ScaledSetup:
    """`from_physical` of a deck: its `ReducedBha` with the `[drilling]` table's bit law
    and weight on bit; `changes` (keywords of `from_physical`, SI or `Quantity`)
    override them. Raises `DeckError` when the bit law or WOB is missing."""
    red = reduce_deck(deck) if reduced is None else reduced
    d = deck.drilling
    kw: dict[str, Any] = red.physical()
    for k in ("eta", "chi", "epsilon", "walk_deg", "flip_deg"):
        if k in d:
            kw[k] = d[k]
    if "weight_on_bit" in d:
        kw["weight_on_bit"] = d["weight_on_bit"]
    if "rss_limit" in d:
        kw["rss_limit_kn"] = d["rss_limit"] / 1e3
    kw.update(changes)
    for k in ("weight_on_bit", "eta"):
        if kw.get(k) is None:
            raise DeckError(f"[drilling] {k}: missing (needed for the model's ηΠ)")
    if kw.get("chi") is None and kw.get("epsilon") is None:
        raise DeckError("[drilling]: give chi or epsilon (the bit's angular steering resistance)")
    try:
        return from_physical(**kw)
    except ValueError as e:
        raise DeckError(f"{deck.title}: {e}") from None

