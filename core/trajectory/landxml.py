"""LandXML 1.2 horizontal alignments (<Line>, <Spiral> clothoids, <Curve>): read one into a start pose
plus element specs in SI units, and write one back with full float precision.

Conventions of the format, as the LandXML 1.2 schema states them:
- Points (<Start>, <End>, <Center>, <PI>) are "northing easting" text: N first.
- Units come from <Units><Metric .../> or <Imperial .../>: linearUnit "meter" (also millimeter,
  centimeter, kilometer), "USSurveyFoot" = 1200/3937 m exactly, "foot" (international) = 0.3048 m;
  directionUnit (default radians) "radians", "decimal degrees", "grads" or "decimal dd.mm.ss".
- Horizontal directions (dir, dirStart, dirEnd) are measured counter-clockwise from north per the
  schema's Units annotation; software in the field also writes azimuths (clockwise from north) or
  angles counter-clockwise from east. So headings are derived from the coordinates, which are
  unambiguous (Start->End of a line, Start->PI of a spiral, the radius at a curve's Start), and a
  declared direction is only a cross-check: it must match one of those three readings.
- rot="ccw" turns left (curvature > 0 here), "cw" right; radiusStart/radiusEnd "INF" is a straight
  end of a spiral.

Parsing streams the file through the standard library's expat (the parser under
xml.etree.ElementTree), for the line number of each element, and builds nodes only for what an
alignment is read from: surfaces, profiles, parcels and the rest are skipped with their subtrees,
so reading is linear in the file and holds little more than the alignments. `defusedxml` is not a
dependency, so any DOCTYPE or ENTITY declaration stops the parse (no entity expansion, no
external entities). Every number must be finite (INF only as a spiral's straight end), and the
elements are bounded (count, length, turns, the alignment's length) before any is evaluated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from xml.parsers import expat

import numpy as np

from ..files import atomic_write_text, open_bounded, reading
from ..interfaces import ConfigError
from ..numeric import wrap_pi
from .alignment import Alignment
from .closure import DEFAULT_TOLERANCE, ClosureTolerance
from .geometry import max_path_length_m, path_length_limit_text

US_SURVEY_FOOT_M = 1200.0 / 3937.0
INTERNATIONAL_FOOT_M = 0.3048
LINEAR_UNITS_M = {"meter": 1.0, "millimeter": 1e-3, "centimeter": 1e-2, "kilometer": 1e3,
                  "USSurveyFoot": US_SURVEY_FOOT_M, "foot": INTERNATIONAL_FOOT_M}
DIRECTION_CONVENTIONS = ("ccw-from-north", "cw-from-north", "ccw-from-east")
NAMESPACE = "http://www.landxml.org/schema/LandXML-1.2"

_POS_TOL_M = 2e-3  # element end points must meet the chain this closely (files round coordinates)
_DIR_TOL_RAD = 2e-3  # a declared direction must match the coordinates this closely
MAX_FILE_BYTES = 64 * 2**20  # a design of a 1.3 million-point surface; read in _CHUNK_BYTES pieces
MAX_ALIGNMENTS = 1000  # in one file
MAX_ELEMENTS = 10_000  # Line, Spiral and Curve elements of the alignments read (a road has hundreds)
MAX_ELEMENT_TURNS = 100  # full turns of one element (a lab's circle makes one)
_CHUNK_BYTES = 2**18
_POINT_TAGS = ("Start", "End", "Center", "PI")
_MAX_POINT_TEXT = 1024  # characters of a point's "northing easting [elevation]"


class LandXMLError(ConfigError):
    """A LandXML file is unreadable or describes something else; the message names file and line."""


@dataclass(frozen=True)
class LandXMLAlignment:
    """One alignment of a LandXML file in SI units.

    alignment: start pose and specs in the local frame of `alignment.origin_e_m / origin_n_m`
    (the first element's start point). sta_start_m: station of the start [m].
    linear_unit, metres_per_unit, direction_unit: as the file declared them.
    direction_convention: which reading of the declared directions matched the coordinates
    (one of DIRECTION_CONVENTIONS), or None when the file declares none."""

    name: str
    alignment: Alignment
    sta_start_m: float = 0.0
    linear_unit: str = "meter"
    metres_per_unit: float = 1.0
    direction_unit: str = "radians"
    direction_convention: str | None = None

    @property
    def start(self) -> tuple[float, float, float]:
        return self.alignment.start

    @property
    def specs(self):
        return self.alignment.specs

    @property
    def origin(self) -> tuple[float, float]:
        return self.alignment.origin_e_m, self.alignment.origin_n_m


# --------------------------------------------------------------------------------------------------
# A small tree with line numbers, of the elements read


@dataclass
class _Node:
    tag: str
    attrib: dict
    line: int
    children: list = field(default_factory=list)
    text: str = ""

    def find(self, tag: str):
        return next((c for c in self.children if c.tag == tag), None)

    def findall(self, tag: str):
        return [c for c in self.children if c.tag == tag]


class _TreeBuilder:
    """The expat handlers that build the `_Node`s of what the reader uses, and nothing else.

    Kept: the root, its <Units> (the first unit element) and <Alignments>, each <Alignment>
    (its attributes), the first <CoordGeom> of the alignment wanted (all of them when none is
    named), every element in it and the first <Start>, <End>, <Center> and <PI> of each, whose
    text is kept up to _MAX_POINT_TEXT characters. Any other element (surfaces, profiles,
    parcels, CgPoints, ...) is skipped with its subtree: no node, no text, only a depth count,
    so a file costs time linear in its size and memory in what is kept."""

    def __init__(self, parser, path: Path, wanted: str | None) -> None:
        self.parser, self.path, self.wanted = parser, path, wanted
        self.root: _Node | None = None
        self.stack: list[_Node] = []
        self.skip_depth = 0
        self.nodes = 0  # built: a work bound the tests check
        self.alignments = 0
        self.elements = 0
        self._text: list[str] | None = None  # the chunks of the point being read
        self._text_len = 0
        parser.buffer_text = True  # text in few large chunks, not one a line
        self._keep_handlers()

    def _keep_handlers(self) -> None:
        self.parser.StartElementHandler = self.start
        self.parser.EndElementHandler = self.end
        self.parser.CharacterDataHandler = self.text

    def _skip(self) -> None:
        """Skip the element just started with its subtree: only depth is counted."""
        self.skip_depth = 1
        self.parser.StartElementHandler = self.skip_start
        self.parser.EndElementHandler = self.skip_end
        self.parser.CharacterDataHandler = None

    def skip_start(self, _tag, _attrib) -> None:
        self.skip_depth += 1

    def skip_end(self, _tag) -> None:
        self.skip_depth -= 1
        if not self.skip_depth:
            self._keep_handlers()

    def fail(self, why: str):
        raise LandXMLError(f"{self.path}:{self.parser.CurrentLineNumber}: {why}")

    def _keeps(self, parent: _Node, tag: str) -> bool:
        """Whether a child `tag` of `parent` is read (limits checked before it is built)."""
        if parent.tag == "LandXML":
            return tag in ("Units", "Alignments")
        if parent.tag == "Units":
            return not parent.children
        if parent.tag == "Alignments":
            if tag != "Alignment":
                return False
            self.alignments += 1
            if self.alignments > MAX_ALIGNMENTS:
                self.fail(f"more than {MAX_ALIGNMENTS} alignments in one file (the limit of "
                          f"this reader)")
            return True
        if parent.tag == "Alignment":
            if tag != "CoordGeom" or parent.find("CoordGeom") is not None:
                return False
            return self.wanted is None or parent.attrib.get("name", "") == self.wanted
        if parent.tag == "CoordGeom":
            self.elements += 1
            if self.elements > MAX_ELEMENTS:
                self.fail(f"more than {MAX_ELEMENTS} geometry elements in the alignments read "
                          f"(the limit of an alignment)")
            return True
        if parent.tag in _POINT_TAGS:
            return False
        return tag in _POINT_TAGS and parent.find(tag) is None  # in an element: its points

    def start(self, tag, attrib) -> None:
        tag = tag.rsplit(":", 1)[-1]  # the local name
        if self.root is None:
            if tag != "LandXML":
                self.fail(f"the root element is <{tag}>, not <LandXML>")
            node = self.root = _Node(tag, attrib, self.parser.CurrentLineNumber)
        else:
            parent = self.stack[-1]
            if not self._keeps(parent, tag):
                self._skip()
                return
            node = _Node(tag, attrib, self.parser.CurrentLineNumber)
            parent.children.append(node)
            if tag in _POINT_TAGS:
                self._text, self._text_len = [], 0
        self.nodes += 1
        self.stack.append(node)

    def end(self, _tag) -> None:
        node = self.stack.pop()
        if self._text is not None:
            node.text = "".join(self._text)
            self._text = None

    def text(self, chunk: str) -> None:
        if self._text is None:
            return  # text between kept elements: none is read
        self._text_len += len(chunk)
        if self._text_len > _MAX_POINT_TEXT:
            node = self.stack[-1]
            raise LandXMLError(f"{self.path}:{node.line}: <{node.tag}> holds more than "
                               f"{_MAX_POINT_TEXT} characters: a point is 'northing easting "
                               f"[elevation]'")
        self._text.append(chunk)


def _parse(path: Path, wanted: str | None = None) -> _TreeBuilder:
    """The file read in chunks through expat into a `_TreeBuilder` (its `root` is the tree);
    `wanted`: the one alignment whose elements are read (None: every alignment's)."""
    parser = expat.ParserCreate()
    tree = _TreeBuilder(parser, path, wanted)

    def refuse(what: str):
        def handler(*_args):
            raise LandXMLError(f"{path}:{parser.CurrentLineNumber}: {what} declaration is not "
                               f"accepted (entity expansion); LandXML needs none")
        return handler

    # the first declaration stops the parse: no entity is ever defined, so none is expanded
    parser.StartDoctypeDeclHandler = refuse("a DOCTYPE")
    parser.EntityDeclHandler = refuse("an ENTITY")
    parser.ExternalEntityRefHandler = refuse("an external entity")
    try:
        with reading(path, "LandXML file", LandXMLError), \
                open_bounded(path, MAX_FILE_BYTES, "a LandXML file") as fh:
            while chunk := fh.read(_CHUNK_BYTES):
                parser.Parse(chunk, False)
            parser.Parse(b"", True)
    except expat.ExpatError as exc:
        raise LandXMLError(f"{path}:{exc.lineno}: not well-formed XML ({expat.ErrorString(exc.code)})") from None
    return tree  # expat refuses a file without an element: the root is there


# --------------------------------------------------------------------------------------------------
# Reading


def _angle_factory(unit: str, path: Path, line: int):
    if unit == "radians":
        return float
    if unit == "decimal degrees":
        return lambda v: math.radians(float(v))
    if unit == "grads":
        return lambda v: float(v) * math.pi / 200.0
    if unit == "decimal dd.mm.ss":
        def dms(v: str) -> float:
            x = abs(float(v))
            d = math.floor(x)
            mm = math.floor(round((x - d) * 100.0, 9))
            ss = (x - d) * 10000.0 - mm * 100.0
            return math.copysign(math.radians(d + mm / 60.0 + ss / 3600.0), float(v))
        return dms
    raise LandXMLError(f"{path}:{line}: unknown direction unit {unit!r}")


class _Reader:
    def __init__(self, path: Path, scale: float, to_rad) -> None:
        self.path, self.scale, self.to_rad = path, scale, to_rad

    def fail(self, node: _Node, why: str):
        raise LandXMLError(f"{self.path}:{node.line}: <{node.tag}> {why}")

    def number(self, node: _Node, key: str, required: bool = True, length: bool = True,
               inf_ok: bool = False):
        """The attribute `key` as a finite float (scaled to metres when a length); "INF" only
        with `inf_ok` (a spiral's radius at its straight end)."""
        raw = node.attrib.get(key)
        if raw is None:
            if required:
                self.fail(node, f"has no {key}")
            return None
        if inf_ok and raw.strip().upper() == "INF":
            return math.inf
        try:
            v = float(raw)
        except ValueError:
            self.fail(node, f"{key}={raw!r} is not a number")
        if not math.isfinite(v):
            self.fail(node, f"{key}={raw!r} is not a finite number")
        v = v * self.scale if length else v
        if not math.isfinite(v):  # 1e308 feet
            self.fail(node, f"{key}={raw!r} is not a finite number of metres")
        return v

    def point(self, node: _Node, tag: str, required: bool = True):
        """(E, N) [m] of a child point; the text is "northing easting [elevation]"."""
        child = node.find(tag)
        if child is None:
            if required:
                self.fail(node, f"has no <{tag}>")
            return None
        toks = child.text.split()
        try:
            n, e = float(toks[0]), float(toks[1])
        except (IndexError, ValueError):
            self.fail(child, f"should hold 'northing easting', found {child.text.strip()!r}")
        e, n = e * self.scale, n * self.scale
        if not (math.isfinite(e) and math.isfinite(n)):
            self.fail(child, f"holds a coordinate that is not a finite number: {child.text.strip()!r}")
        return e, n

    def rot(self, node: _Node) -> float:
        r = node.attrib.get("rot")
        if r not in ("cw", "ccw"):
            self.fail(node, f"needs rot='cw' or 'ccw', found {r!r}")
        return 1.0 if r == "ccw" else -1.0

    def direction(self, node: _Node, key: str):
        raw = node.attrib.get(key)
        if raw is None:
            return None
        try:
            d = self.to_rad(raw)
        except ValueError:
            self.fail(node, f"{key}={raw!r} is not a direction")
        if not math.isfinite(d):
            self.fail(node, f"{key}={raw!r} is not a finite direction")
        return d


def _heading_from_direction(d: float, convention: str) -> float:
    if convention == "ccw-from-north":
        return d + math.pi / 2.0
    if convention == "cw-from-north":
        return math.pi / 2.0 - d
    return d


def _element(rd: _Reader, node: _Node):
    """(kind, length, k0, k1, start (E, N), heading from coordinates or None, declared dirStart,
    end (E, N))."""
    if node.tag == "Line":
        a, b = rd.point(node, "Start"), rd.point(node, "End")
        chord = math.hypot(b[0] - a[0], b[1] - a[1])
        length = rd.number(node, "length", required=False)
        length = chord if length is None else length
        if length <= 0.0 or chord <= 0.0:
            rd.fail(node, "has zero length")
        return ("straight", length, 0.0, 0.0, a, math.atan2(b[1] - a[1], b[0] - a[0]),
                rd.direction(node, "dir"), b)
    if node.tag == "Curve":
        sign = rd.rot(node)
        radius = rd.number(node, "radius", required=False)
        if radius is None:
            rd.fail(node, "has no radius")
        if not (0.0 < radius < math.inf):
            rd.fail(node, f"radius {radius} m is not a positive finite number")
        a, c, b = rd.point(node, "Start"), rd.point(node, "Center"), rd.point(node, "End")
        ra = (a[0] - c[0], a[1] - c[1])
        if abs(math.hypot(*ra) - radius) > _POS_TOL_M:
            rd.fail(node, f"Start is {math.hypot(*ra):.4f} m from Center, radius is {radius:.4f} m")
        heading = math.atan2(sign * ra[0], -sign * ra[1])  # radius turned 90 deg towards travel
        length = rd.number(node, "length", required=False)
        if length is None:
            rb = (b[0] - c[0], b[1] - c[1])
            sweep = sign * (math.atan2(rb[1], rb[0]) - math.atan2(ra[1], ra[0]))
            length = radius * (sweep % (2.0 * math.pi))
        if length <= 0.0:
            rd.fail(node, "has zero length")
        k = sign / radius
        return ("circle", length, k, k, a, heading, rd.direction(node, "dirStart"), b)
    if node.tag == "Spiral":
        spi = node.attrib.get("spiType", "clothoid")
        if spi != "clothoid":
            rd.fail(node, f"spiType {spi!r} is not supported (only clothoid)")
        sign = rd.rot(node)
        length = rd.number(node, "length")
        r0 = rd.number(node, "radiusStart", inf_ok=True)
        r1 = rd.number(node, "radiusEnd", inf_ok=True)
        if length <= 0.0 or r0 <= 0.0 or r1 <= 0.0:
            rd.fail(node, "needs a positive length and radii")
        k0 = 0.0 if math.isinf(r0) else sign / r0
        k1 = 0.0 if math.isinf(r1) else sign / r1
        if k0 == k1:
            rd.fail(node, "has equal start and end radius: that is a Line or a Curve")
        a, b = rd.point(node, "Start"), rd.point(node, "End")
        pi = rd.point(node, "PI", required=False)
        heading = None if pi is None else math.atan2(pi[1] - a[1], pi[0] - a[0])
        return ("clothoid", length, k0, k1, a, heading, rd.direction(node, "dirStart"), b)
    rd.fail(node, "is not supported in a horizontal alignment (Line, Spiral, Curve only)")


def _elements(rd: _Reader, geom: _Node) -> list:
    """(node, `_element`) of each element of a <CoordGeom>, each bounded in length and turns and
    their sum in length (max_path_length_m), before anything is evaluated along them."""
    out, total, limit = [], 0.0, max_path_length_m()
    for child in geom.children:
        el = _element(rd, child)
        length, k0, k1 = el[1], el[2], el[3]
        turns = max(abs(k0), abs(k1)) * length / (2.0 * math.pi)
        if turns > MAX_ELEMENT_TURNS:
            rd.fail(child, f"turns {turns:.3g} times (length {length:.6g} m, radius down to "
                           f"{1.0 / max(abs(k0), abs(k1)):.6g} m): more than the "
                           f"{MAX_ELEMENT_TURNS} turns an element may make")
        total += length
        if total > limit:
            rd.fail(child, f"of {length:.6g} m makes the alignment {total / 1e3:.6g} km long, more "
                           f"than {path_length_limit_text()}")
        out.append((child, el))
    return out


def read_landxml(path, alignment: str | None = None,
                 closure_tol: ClosureTolerance = DEFAULT_TOLERANCE) -> LandXMLAlignment:
    """The horizontal alignment `alignment` (by name; may be omitted when the file holds one);
    closed when its end meets its start within closure_tol (`Alignment.closed_within`)."""
    path = Path(path)
    root = _parse(path, alignment).root
    unit_name, scale, dir_unit = "meter", 1.0, "radians"
    units = root.find("Units")
    if units is not None and units.children:
        u = units.children[0]
        unit_name = u.attrib.get("linearUnit", "meter")
        if unit_name not in LINEAR_UNITS_M:
            raise LandXMLError(f"{path}:{u.line}: unknown linearUnit {unit_name!r} "
                               f"(known: {', '.join(LINEAR_UNITS_M)})")
        scale = LINEAR_UNITS_M[unit_name]
        dir_unit = u.attrib.get("directionUnit", "radians")
        to_rad = _angle_factory(dir_unit, path, u.line)
    else:
        to_rad = float
    rd = _Reader(path, scale, to_rad)

    found = [a for group in root.findall("Alignments") for a in group.findall("Alignment")]
    names = [a.attrib.get("name", "") for a in found]
    if not found:
        raise LandXMLError(f"{path}: no <Alignments><Alignment> in the file")
    if alignment is None:
        if len(found) > 1:
            raise LandXMLError(f"{path}: {len(found)} alignments ({', '.join(repr(n) for n in names)}); "
                               f"choose one by name")
        node = found[0]
    else:
        matches = [a for a, n in zip(found, names) if n == alignment]
        if not matches:
            raise LandXMLError(f"{path}: no alignment named {alignment!r} (found {', '.join(repr(n) for n in names)})")
        node = matches[0]
    name = node.attrib.get("name", "")
    geom = node.find("CoordGeom")
    if geom is None or not geom.children:
        rd.fail(node, "has no <CoordGeom> elements")
    sta0 = rd.number(node, "staStart", required=False) or 0.0

    elements = _elements(rd, geom)
    candidates = list(DIRECTION_CONVENTIONS)  # the readings of the declared directions still possible
    for child, (_kind, _length, _k0, _k1, _a, heading, declared, _) in elements:
        if declared is None or heading is None:
            continue
        ok = [c for c in candidates
              if abs(wrap_pi(_heading_from_direction(declared, c) - heading)) <= _DIR_TOL_RAD]
        if not ok:
            raw = child.attrib.get("dir", child.attrib.get("dirStart"))
            rd.fail(child, f"direction {raw!r} ({dir_unit}) does not match its coordinates under the "
                           f"conventions the elements before allow ({', '.join(candidates)})")
        candidates = ok
    declares = any(el[6] is not None for _, el in elements)
    convention = candidates[0] if declares else None

    first, (kind, length, k0, k1, a0, h0, declared0, _) = elements[0]
    if declared0 is not None and convention is not None:
        h0 = _heading_from_direction(declared0, convention)  # the coordinates agreed; more digits
    if h0 is None:
        rd.fail(first, "gives no start direction (no PI, no dirStart)")
    origin = a0
    specs = tuple((kind, length, k0, k1) for _, (kind, length, k0, k1, *_r) in elements)
    result = Alignment((0.0, 0.0, h0), specs, closed=False, origin_e_m=origin[0], origin_n_m=origin[1])

    # Every element's start and end where the chain puts them, and tangent to it.
    starts = result.element_starts_m()
    x, y, th, _ = result.evaluate(starts)
    s_total = 0.0
    for i, (child, (_kind, length, _k0, _k1, a, heading, _d, b)) in enumerate(elements):
        for label, p, j in (("Start", a, i), ("End", b, i + 1)):
            off = math.hypot(p[0] - origin[0] - x[j], p[1] - origin[1] - y[j])
            if off > _POS_TOL_M:
                rd.fail(child, f"{label} is {off * 1e3:.1f} mm from where the elements before put it "
                               f"(point order is 'northing easting'; rot, radius and length must agree)")
        if heading is not None and abs(wrap_pi(heading - th[i])) > _DIR_TOL_RAD:
            rd.fail(child, f"is not tangent to the element before ({math.degrees(wrap_pi(heading - th[i])):.3f} deg)")
        sta = rd.number(child, "staStart", required=False)
        if sta is not None and abs(sta - (sta0 + s_total)) > _POS_TOL_M:
            rd.fail(child, f"staStart {sta:.4f} m disagrees with the lengths before ({sta0 + s_total:.4f} m)")
        s_total += length
    result = result.closed_within(closure_tol)  # a loop to the file's precision is a loop
    return LandXMLAlignment(name, result, sta0, unit_name, scale, dir_unit, convention)


# --------------------------------------------------------------------------------------------------
# Writing


def _num(v: float) -> str:
    return repr(float(v) + 0.0)


def _pt(tag: str, e: float, n: float) -> str:
    return f"<{tag}>{_num(n)} {_num(e)}</{tag}>"  # northing first


def _split_reverse(specs):
    """A clothoid through zero curvature as two LandXML spirals (one rot each)."""
    out = []
    for kind, length, k0, k1 in specs:
        if kind == "clothoid" and k0 * k1 < 0.0:
            u = length * k0 / (k0 - k1)
            out += [(kind, u, k0, 0.0), (kind, length - u, 0.0, k1)]
        else:
            out.append((kind, length, k0, k1))
    return out


def write_landxml(path, name: str, start, specs, origin=(0.0, 0.0)) -> None:
    """One alignment in metres and radians (directions counter-clockwise from north, as the
    schema says), every number written with repr so a read gives back the same doubles.

    start: (x, y, heading) [m, m, rad] relative to origin (E, N) [m]; specs: (kind, length_m,
    k0_1pm, k1_1pm) with kind straight / clothoid / circle."""
    specs = _split_reverse(specs)
    oe, on = float(origin[0]), float(origin[1])
    a = Alignment(tuple(start), tuple(specs))
    starts = a.element_starts_m()
    x, y, th, _ = a.evaluate(starts)
    e, n = oe + x, on + y
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<LandXML xmlns="{NAMESPACE}" version="1.2">',
             '  <Units><Metric linearUnit="meter" areaUnit="squareMeter" volumeUnit="cubicMeter" '
             'temperatureUnit="celsius" pressureUnit="HPA" angularUnit="radians" directionUnit="radians"/></Units>',
             '  <Alignments>',
             f'    <Alignment name="{_escape(name)}" length="{_num(a.length_m)}" staStart="0.0">',
             '      <CoordGeom>']
    for i, (kind, length, k0, k1) in enumerate(specs):
        s0 = _pt("Start", e[i], n[i])
        s1 = _pt("End", e[i + 1], n[i + 1])
        d0, d1 = _num(th[i] - math.pi / 2.0), _num(th[i + 1] - math.pi / 2.0)
        common = f'length="{_num(length)}" staStart="{_num(starts[i])}"'
        if kind == "straight":
            lines.append(f'        <Line dir="{d0}" {common}>{s0}{s1}</Line>')
        elif kind == "circle":
            r = 1.0 / abs(k0)
            ce = e[i] - math.sin(th[i]) / k0
            cn = n[i] + math.cos(th[i]) / k0
            rot = "ccw" if k0 > 0.0 else "cw"
            lines.append(f'        <Curve rot="{rot}" radius="{_num(r)}" dirStart="{d0}" dirEnd="{d1}" {common}>'
                         f'{s0}{_pt("Center", ce, cn)}{s1}</Curve>')
        elif kind == "clothoid":
            rs = "INF" if k0 == 0.0 else _num(1.0 / abs(k0))
            re_ = "INF" if k1 == 0.0 else _num(1.0 / abs(k1))
            rot = "ccw" if (k0 + k1) > 0.0 else "cw"
            pi = _tangent_intersection(e[i], n[i], th[i], e[i + 1], n[i + 1], th[i + 1])
            ptag = "" if pi is None else _pt("PI", *pi)
            lines.append(f'        <Spiral rot="{rot}" spiType="clothoid" radiusStart="{rs}" radiusEnd="{re_}" '
                         f'dirStart="{d0}" dirEnd="{d1}" {common}>{s0}{ptag}{s1}</Spiral>')
        else:
            raise LandXMLError(f"cannot write element kind {kind!r}")
    lines += ['      </CoordGeom>', '    </Alignment>', '  </Alignments>', '</LandXML>', '']
    try:
        atomic_write_text(path, "\n".join(lines))
    except OSError as exc:
        raise LandXMLError(f"cannot write {path}: {exc.strerror}") from None


def _tangent_intersection(e0, n0, h0, e1, n1, h1):
    """Where the start and end tangents meet (None when they are parallel)."""
    d0 = np.array([math.cos(h0), math.sin(h0)])
    d1 = np.array([math.cos(h1), math.sin(h1)])
    det = d0[0] * (-d1[1]) - d0[1] * (-d1[0])
    if abs(det) < 1e-9:
        return None
    t = ((e1 - e0) * (-d1[1]) - (n1 - n0) * (-d1[0])) / det
    return e0 + t * d0[0], n0 + t * d0[1]


def _escape(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace('"', "&quot;")
