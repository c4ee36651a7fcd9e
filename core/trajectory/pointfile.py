"""Point files: the reader (columns, labels, errors naming the file and line) and the loader
that turns the points into a `NodeGeometry` trajectory (from a cubic spline when the file gives
only positions).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from .geometry import GL_T, GL_W, SEGMENT_TYPES, TrajectoryError
from .nodes import NodeGeometry
from .path import Trajectory
from .shapes import builtin_names

# Labels derived for point files without a `segment` column.
_KAPPA_STRAIGHT_1PM = 0.02  # |kappa| below this (R > 50 m) counts as straight
_DKAPPA_CIRCLE_1PM2 = 0.2  # |dkappa/ds| below this counts as constant curvature

_COLUMN_NAMES = {
    "s": ("s_m", "s", "station", "station_m"),
    "e": ("e_m", "e", "east", "easting", "x", "x_m"),
    "n": ("n_m", "n", "north", "northing", "y", "y_m"),
    "heading": ("heading_rad", "heading", "theta", "theta_rad"),
    "kappa": ("curvature_1pm", "curvature", "kappa", "kappa_1pm"),
    "segment": ("segment", "seg", "label", "kind"),
}
_LABEL_ALIASES = {"straight": "straight", "line": "straight", "clothoid": "clothoid", "spiral": "clothoid",
                  "circle": "circle", "arc": "circle"}
_SPLIT = re.compile(r"[,\s;]+")


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _read_point_file(path: Path) -> dict:
    """Parse a point file into columns; raises TrajectoryError naming the file and line."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TrajectoryError(f"trajectory file {path} not found "
                              f"(built-ins: {', '.join(builtin_names())})") from None
    except IsADirectoryError:
        raise TrajectoryError(f"trajectory file {path} is a directory") from None
    except UnicodeDecodeError as exc:
        raise TrajectoryError(f"{path}: not a text file ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise TrajectoryError(f"cannot read trajectory file {path}: {exc.strerror}") from None

    cols: dict[str, int] | None = None
    rows: list[tuple[int, dict]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        toks = [t.strip().strip('"').strip("'") for t in _SPLIT.split(line) if t.strip()]
        if cols is None and not rows and not any(_is_number(t) for t in toks):
            cols = _header_columns(path, lineno, toks)
            continue
        if cols is None:
            cols = {"e": 0, "n": 1}
        need = max(cols.values()) + 1
        if len(toks) < need:
            what = "E N" if need == 2 else f"{need} columns"
            raise TrajectoryError(f"{path}:{lineno}: expected {what}, found {len(toks)} value(s): {line!r}")
        row = {}
        for key, c in cols.items():
            tok = toks[c]
            if key == "segment":
                label = _LABEL_ALIASES.get(tok.lower())
                if label is None:
                    raise TrajectoryError(f"{path}:{lineno}: unknown segment {tok!r} "
                                          f"(expected {', '.join(SEGMENT_TYPES)})")
                row[key] = label
                continue
            try:
                v = float(tok)
            except ValueError:
                raise TrajectoryError(f"{path}:{lineno}: {tok!r} is not a number ({key} column)") from None
            if not math.isfinite(v):
                raise TrajectoryError(f"{path}:{lineno}: non-finite value {tok!r} ({key} column)")
            row[key] = v
        rows.append((lineno, row))

    if len(rows) < 3:
        raise TrajectoryError(f"{path}: {len(rows)} point(s); a trajectory needs at least 3")
    for (l0, r0), (l1, r1) in zip(rows, rows[1:]):
        if r0["e"] == r1["e"] and r0["n"] == r1["n"]:
            raise TrajectoryError(f"{path}:{l1}: point ({r1['e']}, {r1['n']}) repeats line {l0}")
        if "s" in r1 and r1["s"] <= r0["s"]:
            raise TrajectoryError(f"{path}:{l1}: station {r1['s']} m is not greater than {r0['s']} m on line {l0}")
    keys = rows[0][1].keys()
    out = {key: [r[key] for _, r in rows] for key in keys}
    out["lines"] = [lineno for lineno, _ in rows]
    return out


def _header_columns(path: Path, lineno: int, toks: list[str]) -> dict[str, int]:
    cols: dict[str, int] = {}
    for i, tok in enumerate(toks):
        for key, names in _COLUMN_NAMES.items():
            if tok.lower() in names:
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


def load_point_file(path: Path) -> Trajectory:
    """The trajectory through the points of a file (see `load_trajectory` for the format)."""
    cols = _read_point_file(path)
    e = np.array(cols["e"])
    n = np.array(cols["n"])
    step = np.hypot(np.diff(e), np.diff(n))
    spacing = float(np.median(step))
    gap = math.hypot(e[-1] - e[0], n[-1] - n[0])
    closed = gap <= 1.5 * spacing
    explicit_close = gap <= 1e-6 * spacing
    full = all(key in cols for key in ("s", "heading", "kappa"))
    labels = cols.get("segment")
    if explicit_close:  # the last point repeats the first
        last_s = cols["s"][-1] if full else None
        cols = {key: v[:-1] for key, v in cols.items()}
        e, n = e[:-1], n[:-1]
        labels = cols.get("segment")
        if len(e) < 3:
            raise TrajectoryError(f"{path}: {len(e)} distinct point(s); a trajectory needs at least 3")

    if full:
        s = np.array(cols["s"]) - cols["s"][0]
        th = np.unwrap(np.array(cols["heading"]))
        k = np.array(cols["kappa"])
        if explicit_close:
            length = last_s - cols["s"][0]
        elif closed:
            chord = math.hypot(e[-1] - e[0], n[-1] - n[0])
            km = 0.5 * (k[-1] + k[0])
            x = km * chord / 2.0
            length = float(s[-1] + (chord if abs(x) < 1e-12 else 2.0 * math.asin(min(1.0, x)) / km))
        else:
            length = float(s[-1])
    else:
        s, th, k, length = _spline_nodes(e, n, closed)
    if labels is None:
        labels = _classify(s, k, closed)
    geo = NodeGeometry(s, e, n, th, k, labels, closed, length)
    return Trajectory(path.stem, geo, closed=closed, source=str(path))


def _spline_nodes(e: np.ndarray, n: np.ndarray, closed: bool):
    """Station, heading and curvature at the points from a cubic spline through them (periodic when
    closed), parametrised by chord length; stations are the spline's arc lengths."""
    if closed:
        e, n = np.append(e, e[0]), np.append(n, n[0])
    u = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(e), np.diff(n)))])
    bc = "periodic" if closed else "not-a-knot"
    cx = CubicSpline(u, e, bc_type=bc)
    cy = CubicSpline(u, n, bc_type=bc)
    # Arc length of each interval by Gauss-Legendre on |r'(u)|.
    du = np.diff(u)
    q = u[:-1, None] + du[:, None] * GL_T
    seg = du * (np.hypot(cx(q, 1), cy(q, 1)) @ GL_W)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    xd, yd, xdd, ydd = cx(u, 1), cy(u, 1), cx(u, 2), cy(u, 2)
    th = np.unwrap(np.arctan2(yd, xd))
    k = (xd * ydd - yd * xdd) / np.power(xd * xd + yd * yd, 1.5)
    if closed:
        return s[:-1], th[:-1], k[:-1], float(s[-1])
    return s, th, k, float(s[-1])
