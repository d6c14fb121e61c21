"""Survey files beyond CSV: LAS 2.0 (through lasio) and WITSML 2.x Trajectory XML, in and out.

Both carry the survey's **azimuth reference** and **depth datums** (`SurveyReference`):

- azimuths are referenced to true, grid or magnetic north. With the magnetic
  declination D (magnetic north east of true north positive) and the grid
  convergence γ (grid north east of true north positive), true = magnetic + D and
  true = grid + γ (`convert_azimuth`). A `Survey` read from a file has its azimuths
  in the reference asked for (true north by default), so positions computed from
  it are in that frame;
- measured depths are along the hole from the MD datum (the rotary kelly bushing,
  RKB, by default); TVD is below the TVD datum, RKB or mean sea level (MSL), and
  TVD below MSL = TVD below RKB − the RKB's elevation above MSL (`datum_elevation`).

Readers recompute the positions by minimum curvature (as `read_survey_csv` does)
from the file's first station position when it has one. Bad files raise
`ValueError` naming the file, the line and the problem.

**LAS 2.0** (CWLS Log ASCII Standard): the depth curve (mnemonic DEPT, DEPTH or MD) is
the measured depth; inclination INC (or INCL, DEVI), azimuth AZI (or AZIM, HAZI);
optional TVD, NS (north), EW (east), DLS. Units from the curve's unit field (M, F/FT).
The reference is in the ~Parameter section: AZIREF (TRUE, GRID or MAGNETIC), DECL
and GRIDCONV [°], DMF (drilling measured from, the MD datum), TVDREF (RKB or MSL) and
EREF (the elevation of the MD datum above MSL).

**WITSML 2.x Trajectory** (Energistics, namespace
``http://www.energistics.org/energyml/data/witsmlv2``): one ``Trajectory`` with
``AziRef`` (``true north``, ``grid north``, ``magnetic north``), ``MagDeclUsed``,
``GridConUsed``, and ``TrajectoryStation`` elements with ``Md``, ``Incl``, ``Azi``,
``Tvd``, ``DispNs``, ``DispEw`` and ``Dls``, each with a ``uom`` (``m``, ``ft``,
``dega``, ``rad``, ``dega/30m``, …) and, for depths, a ``datum``. The datum's
elevation is not part of the trajectory object (it belongs to the well): pass it.
"""

from __future__ import annotations

import math
import os
import time
import uuid
import xml.parsers.expat
from typing import TYPE_CHECKING, Any, NamedTuple
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from ._survey import Survey, survey_from_stations
from ._units import _unit, convert

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._typing import ArrayLike

__all__ = ["SurveyReference", "convert_azimuth", "read_survey_las", "write_survey_las", "read_survey_witsml",
           "write_survey_witsml"]

_REFS = ("true", "grid", "magnetic")
_DATUMS = ("RKB", "MSL")


class SurveyReference(NamedTuple):
    """How a survey's azimuths and depths are referenced.

    - `azimuth`: ``"true"``, ``"grid"`` or ``"magnetic"`` north.
    - `declination_deg`: magnetic declination D [°], east positive (true = magnetic + D).
    - `grid_convergence_deg`: grid convergence γ [°], grid north east of true north
      positive (true = grid + γ).
    - `md_datum`: what MD is measured from (``"RKB"`` by default).
    - `tvd_datum`: ``"RKB"`` or ``"MSL"``: what TVD is measured below.
    - `datum_elevation`: elevation of the MD datum above MSL [m].
    """

    azimuth: str = "true"
    declination_deg: float = 0.0
    grid_convergence_deg: float = 0.0
    md_datum: str = "RKB"
    tvd_datum: str = "RKB"
    datum_elevation: float = 0.0

    def checked(self) -> SurveyReference:
        """This reference, validated (`ValueError` naming the bad field)."""
        az = self.azimuth.strip().lower().replace(" north", "")
        if az not in _REFS:
            raise ValueError(f"azimuth reference {self.azimuth!r}: expected true, grid or magnetic")
        tvd = self.tvd_datum.strip().upper()
        if tvd not in _DATUMS:
            raise ValueError(f"tvd_datum {self.tvd_datum!r}: expected RKB or MSL")
        for name in ("declination_deg", "grid_convergence_deg", "datum_elevation"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"{name} = {v!r} is not a finite number")
        return self._replace(azimuth=az, tvd_datum=tvd)


def convert_azimuth(azimuth_deg: ArrayLike, source: str, target: str, *, declination_deg: float = 0.0,
                    grid_convergence_deg: float = 0.0) -> np.ndarray:
    """Azimuths [°] referenced to `source` north re-referenced to `target` north, in [0, 360).

    true = magnetic + declination = grid + convergence (both angles east positive).
    """
    s = SurveyReference(source).checked().azimuth
    t = SurveyReference(target).checked().azimuth
    true = np.asarray(azimuth_deg, dtype=float) + {"true": 0.0, "magnetic": declination_deg,
                                                   "grid": grid_convergence_deg}[s]
    out = true - {"true": 0.0, "magnetic": declination_deg, "grid": grid_convergence_deg}[t]
    return np.mod(out, 360.0)


def _tvd_shift(source: SurveyReference, target: SurveyReference) -> float:
    """Add to a TVD below `source`'s datum to get one below `target`'s (same MD datum)."""
    below_rkb = {"RKB": 0.0, "MSL": source.datum_elevation}[source.tvd_datum]
    return below_rkb - {"RKB": 0.0, "MSL": target.datum_elevation}[target.tvd_datum]


def _finish(path, md, inc, azi, lines, ref: SurveyReference, to: SurveyReference, start):
    """Checks naming lines, the azimuth and TVD re-referencing, and minimum curvature."""
    md, inc, azi = (np.asarray(a, dtype=float) for a in (md, inc, azi))
    if md.size == 0:
        raise ValueError(f"{path}: no survey stations found")
    for k in range(md.size):
        for name, v in (("measured depth", md[k]), ("inclination", inc[k]), ("azimuth", azi[k])):
            if not math.isfinite(v):
                raise ValueError(f"{path}, line {lines[k]}: {name} is missing or not a number")
        if not 0.0 <= inc[k] <= 180.0:
            raise ValueError(f"{path}, line {lines[k]}: inclination {float(inc[k])!r}° is outside [0, 180]")
        if k and not md[k] > md[k - 1]:
            raise ValueError(f"{path}, line {lines[k]}: measured depth {float(md[k])!r} m does not increase (previous "
                             f"station {float(md[k - 1])!r} m, line {lines[k - 1]})")
    azi_t = convert_azimuth(azi, ref.azimuth, to.azimuth, declination_deg=ref.declination_deg,
                            grid_convergence_deg=ref.grid_convergence_deg)
    n, e, tvd = start
    return survey_from_stations(md, inc, azi_t, start=(n, e, tvd + _tvd_shift(ref, to)))


def _target(ref: SurveyReference, azimuth: str | None, tvd_datum: str | None, datum_elevation: float | None):
    changes: dict[str, Any] = {k: v for k, v in (("azimuth", azimuth), ("tvd_datum", tvd_datum),
                                                  ("datum_elevation", datum_elevation)) if v is not None}
    return ref._replace(**changes).checked()


def _length_unit(u, where):
    try:
        name, dim, _ = _unit({"F": "ft", "FT": "ft", "FEET": "ft", "M": "m", "METERS": "m", "METRES": "m"}.get(
            u.strip().upper(), u))
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None
    if dim != "length":
        raise ValueError(f"{where}: unit {u!r} is not a length")
    return name


# -- LAS 2.0 ------------------------------------------------------------------------------
_LAS_MD = ("DEPT", "DEPTH", "MD", "DMEA")
_LAS_INC = ("INC", "INCL", "DEVI", "INCLINATION")
_LAS_AZI = ("AZI", "AZIM", "HAZI", "AZIMUTH")


def read_survey_las(path: str | os.PathLike, *, azimuth: str | None = "true", tvd_datum: str | None = None,
                    datum_elevation: float | None = None, start: ArrayLike | None = None
                    ) -> tuple[Survey, SurveyReference]:
    """Read a LAS 2.0 survey (with lasio) and recompute its positions by minimum curvature.

    **Arguments:**

    - `path`: the LAS file (format: module docstring of `bpm_jax._formats`).
    - `azimuth`: the north the returned azimuths refer to (default ``"true"``; ``None``
      keeps the file's).
    - `tvd_datum`, `datum_elevation`: the returned TVD's datum (default the file's) and
      the MD datum's elevation above MSL [m] (default the file's EREF, else 0).
    - `start`: (north, east, TVD) [m] of the first station; default the file's first
      NS, EW, TVD values (TVD re-referenced), else (0, 0, 0).

    **Returns:** ``(survey, reference)``: the `Survey` (metres, degrees, °/30 m) and the
    file's `SurveyReference`.
    """
    try:
        import lasio
    except ModuleNotFoundError:  # pragma: no cover - depends on the environment
        raise ModuleNotFoundError("reading LAS files needs lasio: pip install lasio") from None
    path = os.fspath(path)
    try:
        las = lasio.read(path, ignore_header_errors=False)
    except Exception as e:  # lasio raises its own exception types
        raise ValueError(f"{path}: not a readable LAS file: {e}") from None
    mnems = [c.mnemonic.upper() for c in las.curves]

    def find(alts, what, required=True):
        for j, m in enumerate(mnems):
            if m.split(":")[0] in alts:
                return j
        if required:
            raise ValueError(f"{path}: ~Curve section has no {what} curve (expected one of {', '.join(alts)}; "
                             f"found {', '.join(mnems)})")
        return None

    jm, ji, ja = find(_LAS_MD, "measured depth"), find(_LAS_INC, "inclination"), find(_LAS_AZI, "azimuth")
    if jm != 0:
        raise ValueError(f"{path}: the first curve must be the measured depth, found {mnems[0]}")
    depth_unit = _length_unit(las.curves[jm].unit or "M", f"{path}: curve {mnems[jm]}")
    angle_unit = {}
    for j in (ji, ja):
        u = (las.curves[j].unit or "DEG").strip()
        try:
            ok = _unit(u)[1] == "angle"
        except ValueError:
            ok = False
        if not ok:
            raise ValueError(f"{path}: curve {mnems[j]} unit {u!r} is not an angle")
        angle_unit[j] = u
    par = {p.mnemonic.upper(): p for p in las.params}

    def param(name, default, cast=float):
        if name not in par or par[name].value in ("", None):
            return default
        try:
            return cast(par[name].value)
        except (TypeError, ValueError):
            raise ValueError(f"{path}: ~Parameter {name} = {par[name].value!r} is not valid") from None

    elev_unit = _length_unit(par["EREF"].unit or depth_unit, f"{path}: ~Parameter EREF") if "EREF" in par else "m"
    ref = SurveyReference(
        azimuth=param("AZIREF", "true", str), declination_deg=param("DECL", 0.0),
        grid_convergence_deg=param("GRIDCONV", 0.0), md_datum=param("DMF", "RKB", str),
        tvd_datum=param("TVDREF", "RKB", str),
        datum_elevation=float(convert(param("EREF", 0.0), elev_unit, "m"))).checked()
    data = np.asarray(las.data, dtype=float).reshape(-1, len(mnems))
    # data lines: those after ~A, one station per line (LAS 2.0 unwrapped)
    with open(path, encoding="utf-8", errors="replace") as fh:
        text = fh.read().splitlines()
    a = next(i for i, line in enumerate(text) if line.strip().upper().startswith("~A"))
    lines = [i + 1 for i in range(a + 1, len(text)) if text[i].strip() and not text[i].lstrip().startswith("#")]
    lines += [len(text)] * max(0, data.shape[0] - len(lines))

    jt, jn, je = find(("TVD",), "", False), find(("NS", "N", "NORTH"), "", False), find(("EW", "E", "EAST"), "", False)

    def col(j):  # a depth or displacement curve, in metres
        return None if j is None else np.asarray(convert(data[:, j], depth_unit, "m"))

    to = _target(ref, azimuth, tvd_datum, datum_elevation)
    if start is None:
        have = [col(j) for j in (jn, je, jt)]
        start = tuple(float(c[0]) if c is not None and np.isfinite(c[0]) else 0.0 for c in have)
    start = tuple(float(v) for v in np.asarray(start, dtype=float).reshape(3))
    inc = np.asarray(convert(data[:, ji], angle_unit[ji], "°"))
    azi = np.asarray(convert(data[:, ja], angle_unit[ja], "°"))
    return _finish(path, col(jm), inc, azi, lines, ref, to, start), ref


def write_survey_las(path: str | os.PathLike, survey: Survey, *, reference: SurveyReference | None = None,
                     depth_unit: str = "m", dls_unit: str = "°/30m", well: str = "bpm_jax") -> str:
    """Write a `Survey` as LAS 2.0 (with lasio): DEPT (MD), INC, AZI, TVD, NS, EW, DLS.

    `reference` states the survey's azimuth reference and datums (default: true north,
    RKB, elevation 0); the survey's azimuths and TVD are written as they are (already in
    that reference; convert with `convert_azimuth` first if need be). `depth_unit` is
    ``"m"`` or ``"ft"`` for MD, TVD, NS, EW and EREF; `dls_unit` any curvature unit.
    Returns the path written.
    """
    try:
        import lasio
    except ModuleNotFoundError:  # pragma: no cover - depends on the environment
        raise ModuleNotFoundError("writing LAS files needs lasio: pip install lasio") from None
    ref = (reference or SurveyReference()).checked()
    du = _length_unit(depth_unit, "depth_unit")
    las_unit = {"m": "M", "ft": "F"}.get(du)
    if las_unit is None:
        raise ValueError(f"depth_unit {depth_unit!r}: LAS depths are in m or ft")
    dls_name = _unit(dls_unit)[0]
    if _unit(dls_unit)[1] != "curvature":
        raise ValueError(f"dls_unit {dls_unit!r} is not a curvature unit")
    L = lambda x: np.asarray(convert(np.asarray(x, dtype=float), "m", du))  # noqa: E731
    las = lasio.LASFile()
    las.well["WELL"].value = well
    las.well["NULL"].value = -999.25
    for mnem, unit, value, descr in (
            ("AZIREF", "", ref.azimuth.upper(), "azimuth reference: TRUE, GRID or MAGNETIC north"),
            ("DECL", "DEG", ref.declination_deg, "magnetic declination, east positive (true = magnetic + DECL)"),
            ("GRIDCONV", "DEG", ref.grid_convergence_deg, "grid convergence, east positive (true = grid + GRIDCONV)"),
            ("DMF", "", ref.md_datum, "drilling measured from (MD datum)"),
            ("TVDREF", "", ref.tvd_datum, "TVD datum: RKB or MSL"),
            ("EREF", las_unit, float(L(ref.datum_elevation)), "elevation of the MD datum above MSL")):
        las.params.append(lasio.HeaderItem(mnem, unit=unit, value=value, descr=descr))
    md = np.asarray(survey.md, dtype=float)
    las.append_curve("DEPT", L(md), unit=las_unit, descr="measured depth")
    las.append_curve("INC", np.asarray(survey.inclination, dtype=float), unit="DEG", descr="inclination")
    las.append_curve("AZI", np.asarray(survey.azimuth, dtype=float), unit="DEG", descr=f"azimuth ({ref.azimuth} north)")
    las.append_curve("TVD", L(survey.tvd), unit=las_unit, descr=f"true vertical depth below {ref.tvd_datum}")
    las.append_curve("NS", L(survey.north), unit=las_unit, descr="north displacement")
    las.append_curve("EW", L(survey.east), unit=las_unit, descr="east displacement")
    las.append_curve("DLS", np.asarray(convert(np.asarray(survey.dls, dtype=float), "°/30m", dls_name)),
                     unit=dls_name.replace("°", "DEG").upper(), descr="dogleg severity")
    # LAS 2.0 (~W STEP): the depth increment, or 0 when it is not constant (lasio would
    # write the first increment, which a reader of an irregular survey must not trust)
    steps = np.diff(L(md))
    step = float(steps[0]) if steps.size and np.allclose(steps, steps[0], rtol=1e-12, atol=0.0) else 0.0
    path = os.fspath(path)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        las.write(fh, version=2.0, wrap=False, fmt="%.15g", STEP=step)
    return path


# -- WITSML 2.x -----------------------------------------------------------------------------
WITSML_NS = "http://www.energistics.org/energyml/data/witsmlv2"
EML_NS = "http://www.energistics.org/energyml/data/commonv2"
_AZIREF = {"true": "true north", "grid": "grid north", "magnetic": "magnetic north"}


class _Node:
    __slots__ = ("tag", "attrib", "text", "line", "children")

    def __init__(self, tag, attrib, line):
        self.tag, self.attrib, self.line, self.text, self.children = tag, attrib, line, "", []

    def find(self, tag):
        return next((c for c in self.children if c.tag == tag), None)


def _parse_xml(path):
    """A minimal element tree with line numbers (namespaces dropped from the tags)."""
    parser = xml.parsers.expat.ParserCreate(namespace_separator="}")
    root: list[_Node] = []
    stack: list[_Node] = []

    def start(name, attrs):
        node = _Node(name.rsplit("}", 1)[-1], {k.rsplit("}", 1)[-1]: v for k, v in attrs.items()},
                     parser.CurrentLineNumber)
        (stack[-1].children if stack else root).append(node)
        stack.append(node)

    def end(name):
        stack.pop()

    def chars(data):
        if stack:
            stack[-1].text += data

    parser.StartElementHandler, parser.EndElementHandler, parser.CharacterDataHandler = start, end, chars
    try:
        with open(path, "rb") as fh:
            parser.ParseFile(fh)
    except xml.parsers.expat.ExpatError as e:
        raise ValueError(f"{path}, line {e.lineno}: not well-formed XML ({xml.parsers.expat.ErrorString(e.code)})") from None
    return root[0]


def _measure(node, path, kind):
    """(value in SI-ish: m or ° or °/30m, line) of a measure element with a uom."""
    try:
        v = float(node.text.strip())
    except ValueError:
        raise ValueError(f"{path}, line {node.line}: {node.tag} {node.text.strip()!r} is not a number") from None
    u = node.attrib.get("uom")
    if u is None:
        raise ValueError(f"{path}, line {node.line}: {node.tag} has no uom attribute")
    to = {"length": "m", "angle": "°", "curvature": "°/30m"}[kind]
    try:
        return float(convert(v, u, to))
    except ValueError as e:
        raise ValueError(f"{path}, line {node.line}: {node.tag} uom {u!r}: {e}") from None


def read_survey_witsml(path: str | os.PathLike, *, azimuth: str | None = "true", tvd_datum: str | None = None,
                       datum_elevation: float | None = None, start: ArrayLike | None = None
                       ) -> tuple[Survey, SurveyReference]:
    """Read a WITSML 2.x Trajectory (XML) and recompute its positions by minimum curvature.

    The arguments and result are those of `read_survey_las`. The MD datum is the
    stations' ``Md/@datum`` and the TVD datum ``Tvd/@datum`` (``RKB`` or ``MSL``; a
    datum named otherwise counts as RKB); the elevation is not in the file, so it is
    `datum_elevation` (default 0). Raises `ValueError` naming the line of a bad element.
    """
    path = os.fspath(path)
    root = _parse_xml(path)
    if root.tag != "Trajectory":
        raise ValueError(f"{path}, line {root.line}: root element {root.tag!r} is not a WITSML Trajectory")
    stations = [c for c in root.children if c.tag == "TrajectoryStation"]
    if not stations:
        raise ValueError(f"{path}, line {root.line}: the Trajectory has no TrajectoryStation")
    aziref = root.find("AziRef")
    az = "true" if aziref is None else aziref.text.strip().lower()
    if az.replace(" north", "") not in _REFS:
        raise ValueError(f"{path}, line {aziref.line}: AziRef {aziref.text.strip()!r} is not true, grid or magnetic north")
    decl = root.find("MagDeclUsed")
    conv = root.find("GridConUsed")
    conv = root.find("GridConvUsed") if conv is None else conv  # a spelling some writers use (not the schema's)
    md, inc, azi, lines = [], [], [], []
    first = {}
    md_datum, tvd_datum_f = "RKB", "RKB"
    for k, st in enumerate(stations, start=1):
        vals = {}
        for tag, kind in (("Md", "length"), ("Incl", "angle"), ("Azi", "angle")):
            node = st.find(tag)
            if node is None:
                raise ValueError(f"{path}, line {st.line}: TrajectoryStation {k} has no {tag}")
            vals[tag] = _measure(node, path, kind)
        if k == 1:
            md_datum = st.find("Md").attrib.get("datum", "RKB")
            for tag in ("Tvd", "DispNs", "DispEw"):
                node = st.find(tag)
                if node is not None:
                    first[tag] = _measure(node, path, "length")
                    if tag == "Tvd":
                        tvd_datum_f = node.attrib.get("datum", md_datum).upper()
        md.append(vals["Md"])
        inc.append(vals["Incl"])
        azi.append(vals["Azi"])
        lines.append(st.line)
    ref = SurveyReference(
        azimuth=az, declination_deg=0.0 if decl is None else _measure(decl, path, "angle"),
        grid_convergence_deg=0.0 if conv is None else _measure(conv, path, "angle"), md_datum=md_datum,
        tvd_datum="MSL" if tvd_datum_f == "MSL" else "RKB",
        datum_elevation=0.0 if datum_elevation is None else float(datum_elevation)).checked()
    to = _target(ref, azimuth, tvd_datum, None)
    if start is None:
        start = (first.get("DispNs", 0.0), first.get("DispEw", 0.0), first.get("Tvd", 0.0))
    start = tuple(float(v) for v in np.asarray(start, dtype=float).reshape(3))
    return _finish(path, md, inc, azi, lines, ref, to, start), ref


def write_survey_witsml(path: str | os.PathLike, survey: Survey, *, reference: SurveyReference | None = None,
                        depth_unit: str = "m", dls_unit: str = "°/30m", title: str = "bpm_jax survey",
                        wellbore: str = "bpm_jax wellbore") -> str:
    """Write a `Survey` as a WITSML 2.0 Trajectory (XML, ``schemaVersion="2.0"``).

    `reference`, `depth_unit` (``"m"`` or ``"ft"``) and `dls_unit` as for
    `write_survey_las`. The datum's elevation is written into the citation's
    description only (WITSML keeps it with the well). The elements follow the order of
    the schema's sequences (Citation, GrowingStatus, MdMn, MdMx, MagDeclUsed,
    GridConUsed, AziRef, the stations, Wellbore; per station TypeTrajStation, Md, Tvd,
    Incl, Azi, DispNs, DispEw, Dls). Returns the path written.
    """
    ref = (reference or SurveyReference()).checked()
    du = _length_unit(depth_unit, "depth_unit")
    if du not in ("m", "ft"):
        raise ValueError(f"depth_unit {depth_unit!r}: expected m or ft")
    dls_name = _unit(dls_unit)[0]
    if _unit(dls_unit)[1] != "curvature":
        raise ValueError(f"dls_unit {dls_unit!r} is not a curvature unit")
    dls_uom = dls_name.replace("°", "dega")
    L = lambda x: float(convert(float(x), "m", du))  # noqa: E731
    md = np.asarray(survey.md, dtype=float)
    cols = [np.asarray(getattr(survey, f), dtype=float) for f in ("inclination", "azimuth", "tvd", "north", "east")]
    dls = np.asarray(convert(np.asarray(survey.dls, dtype=float), "°/30m", dls_name))
    md_attr = f'uom="{du}" datum={quoteattr(ref.md_datum)}'
    tvd_attr = f'uom="{du}" datum={quoteattr(ref.tvd_datum)}'
    out = ['<?xml version="1.0" encoding="utf-8"?>',
           f'<Trajectory xmlns="{WITSML_NS}" xmlns:eml="{EML_NS}" uuid="{uuid.uuid4()}" schemaVersion="2.0">',
           "  <eml:Citation>", f"    <eml:Title>{escape(title)}</eml:Title>",
           "    <eml:Originator>bpm_jax</eml:Originator>",
           f"    <eml:Creation>{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}</eml:Creation>",
           "    <eml:Format>bpm_jax</eml:Format>",
           f"    <eml:Description>{escape(ref.md_datum)} at {ref.datum_elevation:.6g} m above MSL</eml:Description>",
           "  </eml:Citation>",
           "  <GrowingStatus>inactive</GrowingStatus>",
           f"  <MdMn {md_attr}>{L(md[0]):.15g}</MdMn>", f"  <MdMx {md_attr}>{L(md[-1]):.15g}</MdMx>",
           f'  <MagDeclUsed uom="dega">{ref.declination_deg:.15g}</MagDeclUsed>',
           f'  <GridConUsed uom="dega">{ref.grid_convergence_deg:.15g}</GridConUsed>',
           f"  <AziRef>{_AZIREF[ref.azimuth]}</AziRef>"]
    # the schema's sequence: TypeTrajStation, Md, Tvd, Incl, Azi, DispNs, DispEw, Dls
    for k in range(md.size):
        inc, azi, tvd, n, e = (c[k] for c in cols)
        out += [f'  <TrajectoryStation uid="stn-{k + 1}">', "    <TypeTrajStation>MD INCL and AZI</TypeTrajStation>",
                f"    <Md {md_attr}>{L(md[k]):.15g}</Md>", f"    <Tvd {tvd_attr}>{L(tvd):.15g}</Tvd>",
                f'    <Incl uom="dega">{inc:.15g}</Incl>', f'    <Azi uom="dega">{azi:.15g}</Azi>',
                f'    <DispNs uom="{du}">{L(n):.15g}</DispNs>', f'    <DispEw uom="{du}">{L(e):.15g}</DispEw>',
                f'    <Dls uom="{dls_uom}">{dls[k]:.15g}</Dls>', "  </TrajectoryStation>"]
    out += ["  <Wellbore>", "    <eml:ContentType>application/x-witsml+xml;version=2.0;type=Wellbore</eml:ContentType>",
            f"    <eml:Title>{escape(wellbore)}</eml:Title>",
            f"    <eml:Uuid>{uuid.uuid5(uuid.NAMESPACE_URL, wellbore)}</eml:Uuid>", "  </Wellbore>", "</Trajectory>"]
    path = os.fspath(path)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write("\n".join(out) + "\n")
    return path
