"""Sessions named on the command line as core.estimation Recordings: what `sessions replay` and
`filter fit` share (commands do not import each other). Never imports textual."""

from __future__ import annotations

from core.interfaces import ConfigError, DozerError
from core.session import find_session


def load_recordings(args, names: list[str], require_filter: bool):
    """The sessions `names` as Recordings with `args.config` and `args.calibration`; anything
    wrong with them is bad input (ConfigError: one line, exit 2)."""
    from core.estimation import load_recording

    from .options import calibration_of

    try:
        calibration, _ = calibration_of(args.calibration, getattr(args, "sessions_dir", None))
        return [load_recording(find_session(name, getattr(args, "sessions_dir", None)),
                               args.config, calibration, require_filter=require_filter)
                for name in names]
    except ConfigError:
        raise
    except DozerError as exc:  # a folder that is no session, a calibration that cannot be read
        raise ConfigError(str(exc)) from None
