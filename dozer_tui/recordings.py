"""Sessions named on the command line as core.estimation Recordings: what `sessions replay` and
`filter fit` share (commands do not import each other), their options and their loading. Never
imports textual."""

from __future__ import annotations

import argparse

from core.interfaces import ConfigError, DozerError
from core.session import find_session


def add_sessions_dir_argument(parser: argparse.ArgumentParser) -> None:
    """--sessions-dir for a subcommand. SUPPRESS: no default of its own, so that one given
    before the subcommand (`dozer-tui --sessions-dir DIR sessions list`) is not overwritten;
    unset, the attribute is the main parser's or absent (read it with getattr)."""
    parser.add_argument("--sessions-dir", default=argparse.SUPPRESS, metavar="DIR",
                        help="sessions folder (default: $DOZER_TUI_SESSIONS, else ./sessions)")


def add_recording_arguments(parser: argparse.ArgumentParser, *, config_help: str,
                            calibration_help: str) -> None:
    """--sessions-dir, --config and --calibration, as `load_recordings` reads them; the help
    of the last two says what they change for this command."""
    add_sessions_dir_argument(parser)
    parser.add_argument("--config", metavar="FILE.toml", help=config_help)
    parser.add_argument("--calibration", metavar="NAME|FILE", help=calibration_help)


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
