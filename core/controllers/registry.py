"""The one registry of control laws: a built-in law's name -> its `module:Class`, and the loader
that turns `--controller NAME` into a class, the same way for a built-in name, a plug-in
`package.module:Class` and a plug-in `path/to/file.py:Class` (a path relative to the current
folder or absolute). A new built-in law is its file plus its line in BUILT_IN.

Every class is checked against the interface (core.controllers.base.Controller) when it is
loaded; a plug-in that cannot be loaded or built is a ConfigError naming it, and a plug-in's
law runs behind `PluginLaw`, which turns an exception inside it into a ControlLawError the
runner ends in its safe stop. Built-in laws run as they are (no wrapper in their cycle).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import sys
import traceback
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..config import ControllerConfig, _coerce, to_dict
from ..files import reading
from ..interfaces import ConfigError
from .base import ControlLawError, ControlOutput, LawSetup

if TYPE_CHECKING:
    from ..config import Config
    from .base import ControlInput, Controller

# loaded only when used: the laws needing scipy cost nothing to a run of another
BUILT_IN: dict[str, str] = {
    "pid": "core.controllers.pid:LateralController",
    "pure-pursuit": "core.controllers.pure_pursuit:PurePursuit",
    "stanley": "core.controllers.stanley:Stanley",
    "lqr": "core.controllers.lqr:Lqr",
    "preview": "core.controllers.preview:PreviewLqr",
}
CONTROLLERS = tuple(BUILT_IN)

REQUIRED_METHODS = ("step", "straight_ahead")
# what a plug-in may raise and be reported for (a stray exit() too, which would skip the stop)
PLUGIN_ERRORS = (Exception, SystemExit)
_TABLES = {f.name for f in fields(ControllerConfig) if is_dataclass(f.default)}


@dataclass(frozen=True)
class Law:
    """A law's class, where it came from (`origin`, for the manifest) and whether it is a plug-in."""

    cls: type
    origin: dict
    plugin: bool

    @property
    def spec(self) -> str:
        return self.origin["spec"]

    @property
    def name(self) -> str:
        """The law's short name (a plug-in's `name`, else its class's), for folder names."""
        return getattr(self.cls, "name", "") or self.cls.__name__

    @property
    def term_columns(self) -> tuple[str, ...]:
        return tuple(getattr(self.cls, "term_columns", ()))

    def params(self, cfg: Config) -> Any:
        """The law's gains for `LawSetup.params`: its [controller.TABLE] dataclass, or its
        `params` defaults with [controller.params] applied (ConfigError for a key it lacks or
        a value of the wrong type)."""
        table = getattr(self.cls, "table", "")
        given = cfg.controller.params.as_dict()
        if table:
            if given:
                raise ConfigError(f"[controller.params] is for a law without a table of its own; "
                                  f"{self.spec}'s gains are in [controller.{table}]")
            return getattr(cfg.controller, table)
        defaults = dict(getattr(self.cls, "params", {}))
        unknown = sorted(set(given) - set(defaults))
        if unknown:
            known = ", ".join(sorted(defaults)) or "none"
            raise ConfigError(f"[controller.params] {unknown[0]}: the law {self.spec} has no "
                              f"parameter '{unknown[0]}' (its parameters: {known})")
        return {key: _param(given[key], default, f"controller.params.{key}")
                if key in given else default for key, default in defaults.items()}

    def record(self, cfg: Config, law: Controller) -> dict:
        """For the manifest: the origin, the params as configured and the gains as `law` (built
        from cfg) uses them (its params if it has no `gains`)."""
        params = self.params(cfg)
        params = to_dict(params) if is_dataclass(params) else params
        gains = law.gains() if callable(getattr(law, "gains", None)) else None
        return {"origin": self.origin, "params": params,
                "gains": params if gains is None else gains}

    def build(self, setup: LawSetup) -> Controller:
        if not self.plugin:
            return self.cls(setup)
        try:
            law = self.cls(setup)
        except PLUGIN_ERRORS as exc:
            raise ConfigError(f"the control law {self.spec} could not be built: "
                              f"{_what(exc, self.origin)}") from None
        return PluginLaw(law, self.spec, self.origin, setup.max_track_speed_mps)


class PluginLaw:
    """A plug-in law as the runner sees it: an exception inside it, or an output that is not a
    ControlOutput with its declared terms and finite track speeds within the maximum, becomes a
    ControlLawError naming the law."""

    def __init__(self, law: Any, spec: str, origin: dict, max_track_speed_mps: float) -> None:
        self.law = law
        self.max_track_speed_mps = max_track_speed_mps
        self._vmax = max_track_speed_mps * (1.0 + 1e-9)  # the map's own scaling may round up
        self.spec = spec
        self._origin = origin
        self.name = getattr(law, "name", spec)
        self.term_columns = tuple(getattr(law, "term_columns", ()))
        self._columns = set(self.term_columns)

    def step(self, x: ControlInput) -> ControlOutput:
        try:
            out = self.law.step(x)
        except PLUGIN_ERRORS as exc:
            raise ControlLawError(f"the control law {self.spec} raised in step: "
                                  f"{_what(exc, self._origin)}") from exc
        return self._checked(out, "step")

    def straight_ahead(self, speed_mps: float, kappa: float = 0.0) -> ControlOutput:
        try:
            out = self.law.straight_ahead(speed_mps, kappa)
        except PLUGIN_ERRORS as exc:
            raise ControlLawError(f"the control law {self.spec} raised in straight_ahead: "
                                  f"{_what(exc, self._origin)}") from exc
        return self._checked(out, "straight_ahead")

    def gains(self) -> dict | None:
        gains = getattr(self.law, "gains", None)
        if gains is None:
            return None
        try:
            return gains()
        except PLUGIN_ERRORS as exc:
            raise ConfigError(f"the control law {self.spec} raised in gains: "
                              f"{_what(exc, self._origin)}") from None

    def _checked(self, out: Any, method: str) -> ControlOutput:
        if not isinstance(out, ControlOutput):
            raise ControlLawError(f"the control law {self.spec}: {method} gave "
                                  f"{type(out).__name__}, not a ControlOutput")
        speeds = (out.v_left_mps, out.v_right_mps)
        try:
            within = all(abs(v) <= self._vmax for v in speeds)  # NaN is not
        except TypeError:
            within = False
        if not within:
            raise ControlLawError(f"the control law {self.spec}: {method} commanded the track "
                                  f"speeds {speeds!r} m/s, not numbers within the maximum "
                                  f"{self.max_track_speed_mps:g} m/s")
        extra = out.terms.keys() - self._columns if out.terms else ()
        if extra:
            raise ControlLawError(f"the control law {self.spec}: {method} gave the term "
                                  f"'{sorted(extra)[0]}', which its term_columns do not declare")
        return out


def _param(value: Any, default: Any, where: str) -> Any:
    """A [controller.params] value as the type of the law's default (a list stays a list)."""
    if isinstance(default, list):
        default = tuple(default)
    value = _coerce(list(value) if isinstance(value, tuple) else value, default, where)
    return list(value) if isinstance(value, tuple) else value


def _what(exc: BaseException, origin: dict) -> str:
    """`Type: message`, and where in the plug-in's own file it was raised."""
    text = f"{type(exc).__name__}: {exc}"
    file = origin.get("file")
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if f.filename == file]
    if frames:
        text += f" ({Path(file).name}, line {frames[-1].lineno})"
    return text


def resolve_law(spec: str) -> Law:
    """The law `spec` names: a built-in name (CONTROLLERS), `package.module:Class` or
    `path/to/file.py:Class`. ConfigError if it cannot be found, loaded or has not the interface."""
    if spec in BUILT_IN:
        module_name, cls_name = BUILT_IN[spec].split(":")
        cls = getattr(importlib.import_module(module_name), cls_name)
        _check_interface(cls, spec)
        return Law(cls, {"kind": "built-in", "spec": spec, "class": BUILT_IN[spec]}, plugin=False)
    where, sep, cls_name = spec.rpartition(":")
    if not sep or not where or not cls_name:
        raise ConfigError(f"controller.name = {spec!r} is neither a built-in law "
                          f"({', '.join(CONTROLLERS)}) nor a plug-in package.module:Class or "
                          f"path/to/file.py:Class")
    if where.endswith(".py") or "/" in where or "\\" in where:
        module, origin = _load_file(where, spec)
    else:
        module, origin = _load_module(where, spec)
    cls = getattr(module, cls_name, None)
    if cls is None:
        found = sorted(n for n, v in vars(module).items() if inspect.isclass(v)
                       and v.__module__ == module.__name__)
        raise ConfigError(f"the control law {spec}: {origin.get('file') or where} has no "
                          f"'{cls_name}' (its classes: {', '.join(found) or 'none'})")
    if not inspect.isclass(cls):
        raise ConfigError(f"the control law {spec}: '{cls_name}' is a "
                          f"{type(cls).__name__}, not a class")
    _check_interface(cls, spec)
    return Law(cls, {**origin, "spec": spec, "class": cls_name}, plugin=True)


def _load_module(name: str, spec: str):
    try:
        module = importlib.import_module(name)
    except ModuleNotFoundError as exc:
        raise ConfigError(f"the control law {spec}: no module named '{exc.name}'") from None
    except PLUGIN_ERRORS as exc:
        raise ConfigError(f"the control law {spec}: its module could not be imported: "
                          f"{type(exc).__name__}: {exc}") from None
    origin: dict = {"kind": "module", "module": name}
    file = getattr(module, "__file__", None)
    if file:
        origin.update(file=file, sha256=_sha256(Path(file)))
    return module, origin


def _load_file(where: str, spec: str):
    path = Path(where).expanduser()
    path = (path if path.is_absolute() else Path.cwd() / path).resolve()
    if not path.is_file():
        raise ConfigError(f"the control law {spec}: no file {path}")
    digest = _sha256(path)
    origin = {"kind": "file", "file": str(path), "sha256": digest}
    # one module per file and content: a run builds the law more than once, an edit (or the
    # same text in another file) loads afresh
    key = hashlib.sha256(f"{path}\n{digest}".encode()).hexdigest()[:12]
    name = f"dozer_law_{path.stem}_{key}"
    if name in sys.modules:
        return sys.modules[name], origin
    loader_spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(loader_spec)
    sys.modules[name] = module  # a dataclass in the file looks its module up while it is made
    try:
        loader_spec.loader.exec_module(module)
    except PLUGIN_ERRORS as exc:
        del sys.modules[name]
        if isinstance(exc, SyntaxError):
            raise ConfigError(f"the control law {spec}: {path.name}, line {exc.lineno}: "
                              f"{exc.msg}") from None
        raise ConfigError(f"the control law {spec}: {path.name} could not be loaded: "
                          f"{_what(exc, origin)}") from None
    return module, origin


def _sha256(path: Path) -> str:
    with reading(path, "control law file", ConfigError):
        return hashlib.sha256(path.read_bytes()).hexdigest()


def _check_interface(cls: type, spec: str) -> None:
    missing = [m for m in REQUIRED_METHODS if not callable(getattr(cls, m, None))]
    if missing:
        raise ConfigError(f"the control law {spec}: the class {cls.__name__} has no "
                          f"{' and no '.join(missing)} method (see docs/controllers.md)")
    columns = getattr(cls, "term_columns", ())
    if isinstance(columns, str) or not all(isinstance(c, str) and c.isidentifier()
                                           for c in columns):
        raise ConfigError(f"the control law {spec}: term_columns must be a tuple of column "
                          f"names, got {columns!r}")
    table = getattr(cls, "table", "")
    if table and table not in _TABLES:
        raise ConfigError(f"the control law {spec}: table '{table}' is not a [controller] table "
                          f"of core.config; a law's own gains go in its `params` defaults")
    params = getattr(cls, "params", {})
    if not isinstance(params, dict) or not all(isinstance(k, str) for k in params):
        raise ConfigError(f"the control law {spec}: params must be a dict of names to default "
                          f"values, got {params!r}")
