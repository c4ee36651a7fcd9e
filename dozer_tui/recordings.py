"""Sessions named on the command line as core.estimation Recordings: what `sessions replay` and
`filter fit` share (commands do not import each other). Never imports textual."""

from __future__ import annotations

from pathlib import Path

from core.interfaces import ConfigError, DozerError
from core.session import SessionError, resolve_sessions_dir


def session_path(name: str, sessions_dir: str | None = None) -> Path:
    """A session folder given as a path, or by its name in the sessions folder (as
    `sessions show` finds it)."""
    path = Path(name)
    if path.is_dir():
        return path
    directory = resolve_sessions_dir(sessions_dir)
    if (directory / name).is_dir():
        return directory / name
    raise SessionError(f"no session folder {name} (neither a folder here nor in {directory})")


def load_recordings(args, names: list[str], require_filter: bool):
    """The sessions `names` as Recordings with `args.config` and `args.calibration`; anything
    wrong with them is bad input (ConfigError: one line, exit 2)."""
    from core.estimation import load_recording

    from .options import calibration_of

    try:
        calibration, _ = calibration_of(args.calibration, getattr(args, "sessions_dir", None))
        return [load_recording(session_path(name, getattr(args, "sessions_dir", None)),
                               args.config, calibration, require_filter=require_filter)
                for name in names]
    except ConfigError:
        raise
    except DozerError as exc:  # a folder that is no session, a calibration that cannot be read
        raise ConfigError(str(exc)) from None
