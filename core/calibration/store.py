"""Calibrations on disk: the JSON format (to/from dict), save and load, and the library of named
calibrations in `<sessions_dir>/calibrations/<name>.json`."""

from __future__ import annotations

import json
import math
import re
from dataclasses import MISSING
from pathlib import Path
from typing import Any

from ..files import atomic_write_text, dumps_json, first_non_finite, plain_json, read_bounded, reading, utc_stamp
from ..interfaces import ConfigError
from .model import Calibration, CalibrationError, CurvePoint, DriveResult, MapChoice, SpeedCurve

SCHEMA = "dozer-tui/calibration"
# 2: windowed curvatures with standard errors, the actuator lag and gauge; 3: the steering map
# chosen by cross-validation (`steering_map`; absent in older files: their PCHIP table)
SCHEMA_VERSION = 3


def default_calibration_name(source: str) -> str:
    """The name a new calibration gets unless the operator gives one: source and UTC time, e.g.
    `sim-nominal-20261215T203000Z` (source `sim-nominal`, `geocom`, `sps930`)."""
    return f"{source}-{utc_stamp()}"


def _drive_to_dict(d: DriveResult) -> dict:
    return {name: getattr(d, name) for name in DriveResult.__dataclass_fields__}


def _curve_to_dict(c: SpeedCurve) -> dict:
    return {"speed_mps": c.speed_mps, "extrapolation": c.extrapolation,
            "effective_gauge_m": c.effective_gauge_m(),
            "points": [{"kappa": q.kappa, "p": q.p, "sigma_kappa": q.sigma_kappa,
                        "n_repeats": q.n_repeats, "scatter": q.scatter,
                        "p_values": list(q.p_values), "dead_zone": q.dead_zone}
                       for q in c.points]}


def calibration_to_dict(cal: Calibration) -> dict:
    """Plain JSON data; an infinite sigma or gauge is stored as null (JSON has no inf)."""
    gauge_m, gauge_sigma_m = cal.effective_gauge()
    return plain_json({"schema": SCHEMA, "version": SCHEMA_VERSION, "name": cal.name,
            "created_utc": cal.created_utc, "instrument": cal.instrument, "vehicle": cal.vehicle,
            "actuator_lag_s": cal.actuator_lag_s, "actuator_lag_sigma_s": cal.actuator_lag_sigma_s,
            "effective_gauge_m": gauge_m, "effective_gauge_sigma_m": gauge_sigma_m,
            "steering_map": cal.map_choice.record() if cal.map_choice is not None else None,
            "speeds_mps": list(cal.speeds), "curves": [_curve_to_dict(c) for c in cal.curves],
            "drives": [_drive_to_dict(d) for d in cal.drives], "meta": cal.meta})


def _opt_float(v) -> float | None:
    return None if v is None else float(v)


def _drive_from_dict(d: dict) -> DriveResult:
    optional = {"radius_prism_m", "radius_cg_m", "sigma_r_m", "centre_e_m", "centre_n_m",
                "lag_s", "lag_sigma_s"}
    kw: dict[str, Any] = {}
    for name, f in DriveResult.__dataclass_fields__.items():
        if name not in d:
            if f.default is not MISSING:
                kw[name] = f.default
                continue
            raise KeyError(name)
        v = d[name]
        if name in optional:
            kw[name] = _opt_float(v)
        elif name in ("repeat", "n_points", "outliers", "n_transient", "n_windows"):
            if isinstance(v, bool) or not isinstance(v, int):
                raise TypeError(f"{name} must be a whole number, got {v!r}")
            kw[name] = v
        elif name in ("kind", "notes"):
            if not isinstance(v, str):
                raise TypeError(f"{name} must be a string, got {v!r}")
            kw[name] = v
        else:
            kw[name] = math.inf if v is None else float(v)
    return DriveResult(**kw)


def _curve_from_dict(d: dict) -> SpeedCurve:
    pts = tuple(CurvePoint(kappa=float(q["kappa"]), p=float(q["p"]),
                           sigma_kappa=math.inf if q["sigma_kappa"] is None
                           else float(q["sigma_kappa"]),
                           n_repeats=int(q["n_repeats"]), scatter=float(q["scatter"]),
                           p_values=tuple(float(v) for v in q.get("p_values", ())),
                           dead_zone=bool(q.get("dead_zone", False)))
                for q in d["points"])
    return SpeedCurve(speed_mps=float(d["speed_mps"]), points=pts,
                      extrapolation=str(d.get("extrapolation", "linear")))


def _map_choice_from_dict(d) -> MapChoice | None:
    if d is None:
        return None
    if not isinstance(d, dict):
        raise TypeError("'steering_map' must be an object")
    errors = d.get("cv_error_1pm") or {}
    if not isinstance(errors, dict):
        raise TypeError("'steering_map.cv_error_1pm' must be an object")
    return MapChoice(map=str(d["map"]), cv_error_1pm={str(k): _opt_float(v) for k, v in errors.items()},
                     margin_1pm=_opt_float(d.get("margin_1pm")), nodes=int(d.get("nodes", 0)),
                     method=str(d.get("method", "")), reason=str(d.get("reason", "")))


def calibration_from_dict(data: dict) -> Calibration:
    """Inverse of `calibration_to_dict`; raises KeyError/TypeError/ValueError/CalibrationError.
    Reads version 1 files too (no lag, no windows: their drives' sigmas are the single circle
    fit's) and version 2 (no steering map choice: its runs keep the PCHIP table). The stored
    effective gauge is derived data, recomputed from the tables."""
    if not isinstance(data, dict):
        raise TypeError("the file does not hold a JSON object")
    if data.get("schema") != SCHEMA:
        raise ValueError(f"not a dozer-tui calibration (schema {data.get('schema')!r}, "
                         f"expected {SCHEMA!r})")
    version = data.get("version")
    if not isinstance(version, int) or version > SCHEMA_VERSION or version < 1:
        raise ValueError(f"schema version {version!r} is not supported (this program reads "
                         f"1..{SCHEMA_VERSION})")
    for key, kind in (("instrument", dict), ("vehicle", dict), ("meta", dict), ("curves", list),
                      ("drives", list), ("speeds_mps", list), ("name", str),
                      ("created_utc", str)):
        if key not in data:
            raise KeyError(key)
        if not isinstance(data[key], kind):
            raise TypeError(f"'{key}' must be a {kind.__name__}")
    return Calibration(name=data["name"], created_utc=data["created_utc"],
                       instrument=data["instrument"], vehicle=data["vehicle"],
                       speeds=tuple(float(s) for s in data["speeds_mps"]),
                       drives=tuple(_drive_from_dict(d) for d in data["drives"]),
                       curves=tuple(_curve_from_dict(c) for c in data["curves"]),
                       meta=data["meta"], actuator_lag_s=_opt_float(data.get("actuator_lag_s")),
                       actuator_lag_sigma_s=_opt_float(data.get("actuator_lag_sigma_s")),
                       map_choice=_map_choice_from_dict(data.get("steering_map")))


# the values of a calibration that a run takes into its config, and the config key whose range
# they must keep (a hand-edited file goes through the same bounds as a config file)
_CONFIG_KEYS = {"actuator_lag_s": "filter.model_lag_s", "speeds_mps": "calibration.speeds_mps"}


def _within_config_bounds(cal: Calibration, path: Path) -> Calibration:
    """`cal`, or ConfigError naming the file, the key and the range of a value out of it."""
    from ..config import BOUNDS  # the config's ranges: one table for both

    for key, config_key in _CONFIG_KEYS.items():
        value = getattr(cal, "speeds" if key == "speeds_mps" else key)
        bound = BOUNDS[config_key]
        for item in value if isinstance(value, tuple) else (value,):
            if item is not None and not bound.admits(item):
                raise ConfigError(f"calibration file {path}: {key} = {item!r} is out of range: "
                                  f"it must be in {bound.describe()} (as {config_key}); "
                                  f"re-run the calibration or restore the file")
    return cal


def save_calibration(cal: Calibration, path: str | Path) -> Path:
    """Write the calibration as JSON, replacing the file atomically (never half-written); the
    folder is created if needed. Returns the path."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, dumps_json(calibration_to_dict(cal), indent=2) + "\n")
    except OSError as exc:
        raise CalibrationError(f"cannot write calibration file {path}: "
                               f"{exc.strerror or exc}") from None
    return path


def load_calibration(path: str | Path) -> Calibration:
    """Read a calibration file; any problem is a CalibrationError naming the file."""
    path = Path(path)
    with reading(path, "calibration file", CalibrationError):
        data = read_bounded(path, 16 * 2**20, "a calibration file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CalibrationError(f"calibration file {path}: not UTF-8 text (byte {exc.start}); "
                               f"re-run the calibration or restore the file") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"calibration file {path} is not valid JSON (line {exc.lineno}: "
                               f"{exc.msg}); re-run the calibration or restore the file") from None
    except RecursionError:
        raise CalibrationError(f"calibration file {path}: values nested too deeply") from None
    try:
        cal = _within_config_bounds(calibration_from_dict(data), path)
        bad = first_non_finite(data)  # what the bounds do not cover (JSON has no NaN, Python's json reads it)
        if bad is not None:
            raise CalibrationError(f"{bad} is not a finite number")
        return cal
    except KeyError as exc:
        raise CalibrationError(f"calibration file {path}: missing entry {exc}") from None
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"calibration file {path}: {exc}") from None
    except RecursionError:
        raise CalibrationError(f"calibration file {path}: values nested too deeply") from None
    except CalibrationError as exc:
        raise CalibrationError(f"calibration file {path}: {exc}") from None


_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def library_dir(sessions_dir: str | Path) -> Path:
    return Path(sessions_dir) / "calibrations"


def _check_name(name: str) -> str:
    if not _NAME.match(name) or len(name) > 100:
        raise CalibrationError(f"calibration name {name!r} must start with a letter or digit and "
                               "use only letters, digits, '.', '_' and '-'")
    return name


def save_to_library(cal: Calibration, sessions_dir: str | Path) -> Path:
    """Save as <sessions_dir>/calibrations/<name>.json (replacing one of the same name)."""
    return save_calibration(cal, library_dir(sessions_dir) / f"{_check_name(cal.name)}.json")


def list_library(sessions_dir: str | Path) -> list[str]:
    """Names of the calibrations in the library, sorted."""
    d = library_dir(sessions_dir)
    if not d.is_dir():
        return []
    return sorted(f.stem for f in d.glob("*.json") if f.is_file() and not f.name.startswith("."))


def resolve_calibration(name_or_path: str | Path, sessions_dir: str | Path) -> Path:
    """A path if that file exists, else the library entry of that name (".json" optional)."""
    given = Path(name_or_path)
    if given.is_file():
        return given
    name = str(name_or_path)
    stem = name[:-5] if name.endswith(".json") else name
    if _NAME.match(stem):
        candidate = library_dir(sessions_dir) / f"{stem}.json"
        if candidate.is_file():
            return candidate
    names = list_library(sessions_dir)
    have = f"available: {', '.join(names)}" if names else "the library is empty"
    raise CalibrationError(f"no calibration '{name}': not a file, and not in the library "
                           f"{library_dir(sessions_dir)} ({have})")
