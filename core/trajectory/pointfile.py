"""Point files: the reader (the separator and decimal mark, columns, labels, errors naming the
file, line and column, size limits checked while streaming) and the loader: our export columns
become a `NodeGeometry` trajectory as they are; plain E N points are fitted with lines, clothoids
and arcs (`fitting`), or, when they are too few for that (a handful of vertices written by hand),
joined by a cubic spline.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from ..files import open_bounded, reading
from ..numeric import wrap_pi
from .alignment import AlignmentError, Design
from .closure import DEFAULT_TOLERANCE, Closure, ClosureTolerance, repeated_point
from .design import from_design
from .fitting import MIN_POINTS, fit_alignment
from .geometry import GL_T, GL_W, SEGMENT_TYPES, TrajectoryError, max_path_length_m, path_length_limit_text
from .nodes import NodeGeometry
from .path import Trajectory
from .shapes import builtin_names

DEFAULT_MAX_RESIDUAL_M = 0.005  # a fitted point may lie this far from the alignment (survey noise)
MAX_POINT_LINES = 200_000  # points per file: more are refused while reading (memory, fit time)
MAX_FILE_BYTES = 128 * 2**20  # a million points of projected coordinates take about 40 MiB

# Labels derived for point files without a `segment` column.
_KAPPA_STRAIGHT_1PM = 0.02  # |kappa| below this (R > 50 m) counts as straight
_DKAPPA_CIRCLE_1PM2 = 0.2  # |dkappa/ds| below this counts as constant curvature

_COLUMN_NAMES = {
    "s": ("s_m", "s", "station", "station_m", "sta"),
    "e": ("e_m", "e", "east", "easting", "east_m", "easting_m", "x", "x_m", "rechtswert", "ost"),
    "n": ("n_m", "n", "north", "northing", "north_m", "northing_m", "y", "y_m", "hochwert", "nord"),
    "heading": ("heading_rad", "heading", "theta", "theta_rad"),
    "kappa": ("curvature_1pm", "curvature", "kappa", "kappa_1pm"),
    "segment": ("segment", "seg", "label", "kind"),
}
_LABEL_ALIASES = {"straight": "straight", "line": "straight", "clothoid": "clothoid", "spiral": "clothoid",
                  "circle": "circle", "arc": "circle"}
_UNITS = re.compile(r"\s*(\[[^\]]*\]|\([^)]*\))")  # "E [m]", "Northing (m)" in a header
# How a file separates its values, from its first line: semicolons or tabs (a comma inside a value
# is then a decimal comma, as a spreadsheet in a German locale writes it), else commas and
# whitespace (decimal points).
_SPLIT = re.compile(r"[,\s]+")
# A comment line stating how many points follow (our export writes it below the header): a file
# with fewer (cut at a line end) or more rows is refused instead of read as another path.
POINT_COUNT_COMMENT = "# point_count: {}"
_POINT_COUNT = re.compile(r"#\s*point_count\s*:\s*(\S*)\s*$")
_SEPARATED = {";": re.compile(r"\s*;\s*"), "\t": re.compile(r" *\t *")}


def _dialect(line: str) -> re.Pattern | None:
    """The separator of a file whose first line is `line`: a pattern for `;` or tab (values may
    have decimal commas), None for commas and whitespace."""
    for sep, pattern in _SEPARATED.items():
        if sep in line:
            return pattern
    return None


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _open_text(path: Path):
    """The file opened for reading text; TrajectoryError naming it if that fails."""
    with reading(path, "trajectory file", TrajectoryError,
                 missing=f" (built-ins: {', '.join(builtin_names())})"):
        size = path.stat().st_size
        # a byte-order mark (Excel's "CSV UTF-8") is dropped
        fh = open_bounded(path, MAX_FILE_BYTES, "a point file", text=True, max_line_bytes=2**16,
                          encoding="utf-8-sig")
    if size > MAX_FILE_BYTES:
        fh.close()
        raise TrajectoryError(f"{path}: {size / 2**20:.0f} MiB is more than a point file may hold "
                              f"(limit {MAX_FILE_BYTES // 2**20} MiB)")
    return fh


def _tokens(line: str, sep: re.Pattern | None = None) -> list[str]:
    """The values of a line (stripped, comment removed), quotes around a value dropped: split at
    commas and whitespace, or at `sep` (`;` or tab; decimal commas become points, and an empty
    value between two separators is a column)."""
    if sep is not None:
        toks = sep.split(line)
        if '"' in line or "'" in line:
            toks = [t.strip().strip('"').strip("'") for t in toks]
        return [t.replace(",", ".") for t in toks]
    toks = _SPLIT.split(line)
    if toks[0] and toks[-1] and '"' not in line and "'" not in line:
        return toks  # the common case, without a pass over the tokens
    return [t.strip().strip('"').strip("'") for t in toks if t.strip()]


def _read_point_file(path: Path) -> dict:
    """Parse a point file into columns, streaming: at most MAX_POINT_LINES points and
    MAX_FILE_BYTES; raises TrajectoryError naming the file and line.

    Each line's numbers are read in one go (about 2 us a line); only a line that fails is
    parsed again value by value (`_parse_row`) for the message naming what is wrong."""
    cols: dict[str, int] | None = None
    sep: re.Pattern | None = None
    numeric: list[tuple[str, int]] = []  # (key, column) of the numeric columns
    seg: int | None = None  # the column of the segment labels
    rows: list[list[float]] = []
    labels: list[str] = []
    lines: list[int] = []
    width = 0  # values a row must have: the header's (else the first row's); fewer is a cut row
    ended = True  # the last row's line had its line end
    declared: tuple[int, int] | None = None  # (points, line) of a point_count comment
    isfinite = math.isfinite
    with _open_text(path) as fh, reading(path, "trajectory file", TrajectoryError):
        try:
            for lineno, raw in enumerate(fh, start=1):
                ended = raw.endswith("\n")
                if "#" in raw:
                    raw, comment = raw.split("#", 1)
                    if declared is None and not raw.strip():
                        declared = _declared_count(path, lineno, "#" + comment)
                line = raw.strip()
                if not line:
                    continue
                if cols is None:
                    sep = _dialect(line)
                toks = _tokens(line, sep)
                if cols is None:
                    if not any(_is_number(t) for t in toks):
                        header = _tokens(_UNITS.sub("", line), sep)
                        cols = _header_columns(path, lineno, header)
                        width = len(header)
                        numeric = [(key, c) for key, c in cols.items() if key != "segment"]
                        seg = cols.get("segment")
                        continue
                    cols = {"e": 0, "n": 1}
                    numeric = list(cols.items())
                    width = len(toks)
                if len(lines) >= MAX_POINT_LINES:
                    raise TrajectoryError(f"{path}:{lineno}: more than {MAX_POINT_LINES} points "
                                          f"(the limit of a point file)")
                try:
                    row = [float(toks[c]) for _, c in numeric]
                    label = None if seg is None else _LABEL_ALIASES.get(toks[seg].lower())
                    ok = all(map(isfinite, row)) and (seg is None or label is not None)
                except (ValueError, IndexError):
                    ok = False
                if not ok:
                    values: dict[str, list] = {key: [] for key in cols}
                    _parse_row(path, lineno, line, toks, cols, values)  # raises naming the value
                    row = [values[key][0] for key, _ in numeric]
                    label = values["segment"][0] if seg is not None else None
                if len(toks) < width:  # the columns read are there, a later one is not
                    raise TrajectoryError(f"{path}:{lineno}: {len(toks)} of the {width} values "
                                          f"of a row: was the file cut mid-record? {line!r}")
                rows.append(row)
                if seg is not None:
                    labels.append(label)
                lines.append(lineno)
                last_row = (lineno, line)
        except UnicodeDecodeError as exc:
            raise TrajectoryError(f"{path}: not a text file ({exc.reason} at byte {exc.start})") from None

    if lines and not ended and last_row[0] == lineno:
        raise TrajectoryError(f"{path}:{lineno}: the last line has no line end: was the file cut "
                              f"mid-record? {last_row[1]!r} (end it with a line break if it is "
                              f"whole)")
    if declared is not None and declared[0] != len(lines):
        raise TrajectoryError(f"{path}:{declared[1]}: declares {declared[0]} points, the file has "
                              f"{len(lines)}: was it cut (or edited)? Fix the point_count line "
                              f"or remove it")
    if len(lines) < 3:
        raise TrajectoryError(f"{path}: {len(lines)} point(s); a trajectory needs at least 3")
    table = np.array(rows, dtype=float)
    out: dict = {key: table[:, i].copy() for i, (key, _) in enumerate(numeric)}
    if "segment" in cols:
        out["segment"] = labels
    out["lines"] = lines
    e, n = out["e"], out["n"]
    same = np.flatnonzero((e[1:] == e[:-1]) & (n[1:] == n[:-1]))
    if len(same):
        i = int(same[0])
        raise TrajectoryError(f"{path}:{lines[i + 1]}: point ({e[i + 1]}, {n[i + 1]}) repeats line {lines[i]}")
    if "s" in out:
        back = np.flatnonzero(np.diff(out["s"]) <= 0.0)
        if len(back):
            i = int(back[0])
            raise TrajectoryError(f"{path}:{lines[i + 1]}: station {out['s'][i + 1]} m is not greater than "
                                  f"{out['s'][i]} m on line {lines[i]}")
    _check_length(path, out)
    return out


def _declared_count(path: Path, lineno: int, comment: str) -> tuple[int, int] | None:
    """(points, line) of a point_count comment line, None for another comment."""
    m = _POINT_COUNT.match(comment.strip())
    if m is None:
        return None
    try:
        count = int(m.group(1))
    except ValueError:
        count = -1
    if count < 0:
        raise TrajectoryError(f"{path}:{lineno}: point_count {m.group(1)!r} is not a whole number "
                              f"of points")
    return count, lineno


def _check_length(path: Path, cols: dict) -> None:
    """Refuse a path longer than max_path_length_m (by its stations, else its chords), naming the
    line where it passes the limit, before it is fitted or sampled."""
    with np.errstate(over="ignore", invalid="ignore"):  # 1e308 apart is just too long
        if "s" in cols:
            along = cols["s"] - cols["s"][0]
        else:
            along = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(cols["e"]), np.diff(cols["n"])))])
        over = np.flatnonzero(~(along <= max_path_length_m()))
    if len(over):
        i = int(over[0])
        raise TrajectoryError(f"{path}:{cols['lines'][i]}: by this point the path is longer than "
                              f"{path_length_limit_text()}; {float(along[-1]) / 1e3:.6g} km in all")


def _parse_row(path: Path, lineno: int, line: str, toks: list[str], cols: dict[str, int],
               values: dict[str, list]) -> None:
    """Append one line's values to the columns; TrajectoryError naming the line if one is bad."""
    need = max(cols.values()) + 1
    if len(toks) < need:
        what = "E N" if need == 2 else f"{need} columns"
        raise TrajectoryError(f"{path}:{lineno}: expected {what}, found {len(toks)} value(s): {line!r}")
    for key, c in cols.items():
        tok = toks[c]
        where = f"{path}:{lineno}: column {c + 1} ({key})"
        if key == "segment":
            label = _LABEL_ALIASES.get(tok.lower())
            if label is None:
                raise TrajectoryError(f"{where}: unknown segment {tok!r} (expected {', '.join(SEGMENT_TYPES)})")
            values[key].append(label)
            continue
        try:
            v = float(tok)
        except ValueError:
            raise TrajectoryError(f"{where}: {tok!r} is not a number{_hint(tok)}") from None
        if not math.isfinite(v):
            raise TrajectoryError(f"{where}: non-finite value {tok!r}")
        values[key].append(v)


def _hint(tok: str) -> str:
    """Why a value that looks like a number in another notation is not read as one."""
    if "," in tok or tok.count(".") > 1:
        return " (decimal commas need ';' or tab between the values; no thousands separators)"
    return ""


def _header_columns(path: Path, lineno: int, toks: list[str]) -> dict[str, int]:
    """The columns a header line (its units removed) names, in any case."""
    cols: dict[str, int] = {}
    for i, tok in enumerate(toks):
        name = tok.strip().lower().replace(" ", "_")
        for key, names in _COLUMN_NAMES.items():
            if name in names:
                if key in cols:
                    raise TrajectoryError(f"{path}:{lineno}: header names the {key} column twice")
                cols[key] = i
    for key in ("e", "n"):
        if key not in cols:
            raise TrajectoryError(f"{path}:{lineno}: header {' '.join(toks)!r} has no {key.upper()} column "
                                  f"(expected one of {', '.join(_COLUMN_NAMES[key])})")
    return cols


def _classify(s: np.ndarray, k: np.ndarray, closed: bool) -> list[str]:
    """straight / circle / clothoid from the curvature at the points."""
    if closed:
        ks = np.concatenate([k[-1:], k, k[:1]])
        ss = np.concatenate([s[-1:] - s[-1] - (s[1] - s[0]), s, s[-1:] + (s[1] - s[0])])
        dk = np.gradient(ks, ss)[1:-1]
    else:
        dk = np.gradient(k, s)
    labels = np.where(np.abs(k) < _KAPPA_STRAIGHT_1PM, "straight",
                      np.where(np.abs(dk) < _DKAPPA_CIRCLE_1PM2, "circle", "clothoid"))
    return [str(v) for v in labels]


def load_point_file(path: Path, max_residual_m: float = DEFAULT_MAX_RESIDUAL_M,
                    closure_tol: ClosureTolerance = DEFAULT_TOLERANCE) -> Trajectory:
    """The trajectory of a point file (see `load_trajectory` for the format).

    With s_m, heading_rad and curvature_1pm columns (our export) the values are taken as given at
    the points; otherwise the points are fitted with lines, clothoids and arcs (`fit_alignment`),
    the farthest point at most max_residual_m [m] from them. A last point within closure_tol of
    the first is the first repeated: dropped (recorded as the trajectory's `closure` unless it
    repeats it exactly)."""
    cols = _read_point_file(path)
    closed, repeats, closure = _closure(cols, closure_tol)
    last_s = float(cols["s"][-1]) if "s" in cols else None
    if repeats:
        cols = {key: v[:-1] for key, v in cols.items()}
        if len(cols["e"]) < 3:
            raise TrajectoryError(f"{path}: {len(cols['e'])} distinct point(s); a trajectory needs at least 3")
    if not all(key in cols for key in ("s", "heading", "kappa")):
        if len(cols["e"]) < MIN_POINTS:
            return _splined(path, cols, closed, closure)
        return _fitted(path, cols, max_residual_m, closed, closure)
    e, n = cols["e"], cols["n"]
    s = cols["s"] - cols["s"][0]
    th = np.unwrap(cols["heading"])
    k = cols["kappa"]
    if repeats:
        length = last_s - float(cols["s"][0])
    elif closed:
        chord = math.hypot(e[-1] - e[0], n[-1] - n[0])
        km = 0.5 * (k[-1] + k[0])
        x = km * chord / 2.0
        length = float(s[-1] + (chord if abs(x) < 1e-12 else 2.0 * math.asin(min(1.0, x)) / km))
    else:
        length = float(s[-1])
    labels = cols.get("segment") or _classify(s, k, closed)
    geo = NodeGeometry(s, e, n, th, k, labels, closed, length)
    return Trajectory(path.stem, geo, closed=closed, source=str(path), closure=closure)


def _closure(cols: dict, tol: ClosureTolerance) -> tuple[bool, bool, Closure | None]:
    """(closed, the last point repeats the first, the record of a repeat that is not exact): the
    path closes when its last point lies within 1.5 median spacings of the first; the last point
    repeats the first when it is the same point, or within tol of it (`repeated_point`, and, with
    a heading column, in heading)."""
    e, n = cols["e"], cols["n"]
    spacing = float(np.median(np.hypot(np.diff(e), np.diff(n))))
    gap = math.hypot(e[-1] - e[0], n[-1] - n[0])
    closed = gap <= 1.5 * spacing
    if gap <= 1e-6 * spacing:
        return closed, True, None
    gap_rad = None if "heading" not in cols else float(wrap_pi(cols["heading"][-1] - cols["heading"][0]))
    if not repeated_point(gap, spacing, tol) or (gap_rad is not None and abs(gap_rad) > tol.rad):
        return closed, False, None
    return True, True, Closure(gap, gap_rad, "repeated point", tol, line=cols["lines"][-1])


def _fitted(path: Path, cols: dict, max_residual_m: float, closed: bool, closure: Closure | None
            ) -> Trajectory:
    """The alignment fitted to the file's E N points (their last point no repeat of the first);
    refused naming the line that does not fit."""
    lines = cols["lines"]
    try:
        fit = fit_alignment(cols["e"], cols["n"], closed=closed, max_residual_m=max_residual_m)
    except AlignmentError as exc:
        where = f"{path}:{lines[exc.worst_index]}" if exc.worst_index is not None else str(path)
        raise TrajectoryError(f"{where}: cannot be fitted with lines, clothoids and arcs: {exc}") from None
    design = Design(fit, how="fitted to the file's points", worst_line=lines[fit.worst_index])
    return from_design(path.stem, design, source=str(path), start_e_n=(cols["e"][0], cols["n"][0]),
                       closure=closure)


def _splined(path: Path, cols: dict, closed: bool, closure: Closure | None) -> Trajectory:
    """A few vertices (fewer than an element fit needs; the last no repeat of the first) joined by
    a cubic spline, periodic when the path closes; its curvature is the spline's, its labels
    derived from it."""
    e, n = np.asarray(cols["e"], dtype=float), np.asarray(cols["n"], dtype=float)
    s, th, k, length = _spline_nodes(e, n, closed)
    labels = cols.get("segment") or _classify(s, k, closed)
    geo = NodeGeometry(s, e, n, th, k, labels, closed, length)
    return Trajectory(path.stem, geo, closed=closed, source=str(path), closure=closure)


def _spline_nodes(e: np.ndarray, n: np.ndarray, closed: bool):
    """Station, heading and curvature at the points from a cubic spline through them (periodic when
    closed), parametrised by chord length; stations are the spline's arc lengths."""
    if closed:
        e, n = np.append(e, e[0]), np.append(n, n[0])
    u = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(e), np.diff(n)))])
    bc = "periodic" if closed else "not-a-knot"
    cx = CubicSpline(u, e, bc_type=bc)
    cy = CubicSpline(u, n, bc_type=bc)
    du = np.diff(u)  # arc length of each interval by Gauss-Legendre on |r'(u)|
    q = u[:-1, None] + du[:, None] * GL_T
    seg = du * (np.hypot(cx(q, 1), cy(q, 1)) @ GL_W)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    xd, yd, xdd, ydd = cx(u, 1), cy(u, 1), cx(u, 2), cy(u, 2)
    th = np.unwrap(np.arctan2(yd, xd))
    k = (xd * ydd - yd * xdd) / np.power(xd * xd + yd * yd, 1.5)
    if closed:
        return s[:-1], th[:-1], k[:-1], float(s[-1])
    return s, th, k, float(s[-1])
