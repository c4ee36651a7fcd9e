"""`dozer-tui`: the TUI by default, `--batch` for headless runs, and subcommands.

The run arguments are parsed once into `options.RunOptions`, which goes to the batch command or
to the app. Errors a user can act on (DozerError) become one line on stderr and exit status 2
(bad input) or 1 (the run failed); tracebacks are never shown for them. `--log-level` chooses
which records of the project's loggers are shown: on stderr in --batch and the subcommands, on
the status line in the TUI (core/session/log.py).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys

from core.interfaces import ConfigError, DozerError
from core.session import software_version
from core.session.log import LEVELS, logging_shown, parse_level

from .commands import batch, bench, calibration, emulate, instrument, replay, sessions, sweep, trajectory, tune
from .commands import filter as filter_fit
from .options import RunOptions, add_run_arguments

SUBCOMMANDS = (trajectory, calibration, instrument, emulate, sessions, replay, bench, sweep, tune,
               filter_fit)  # replay: an action of `sessions`, after it


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dozer-tui",
        description="Lateral control of a tracked model dozer: TUI, batch runs, instruments, sessions.")
    parser.add_argument("--version", action="version", version=f"dozer-tui {software_version()}")
    parser.add_argument("--log-level", default="warning", metavar="LEVEL",
                        help=f"{', '.join(LEVELS)} (default warning): the drivers' and the "
                             "engine's records shown on stderr (--batch, commands) or on the TUI's "
                             "status line; sessions keep warnings and errors in events.jsonl")
    add_run_arguments(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    shown = contextlib.ExitStack()
    try:
        level = parse_level(args.log_level)
        headless = args.batch or getattr(args, "func", None) is not None
        shown.enter_context(logging_shown(level, to_stderr=headless))
        if getattr(args, "func", None) is not None:
            return int(args.func(args) or 0)
        options = RunOptions.from_args(args)
        if args.batch:
            return batch.run_batch(options)
        from .tui.app import run_app  # textual: never loaded for --batch and the subcommands

        return run_app(options, log_level=level)
    except ConfigError as exc:
        print(f"dozer-tui: error: {exc}", file=sys.stderr)
        return 2
    except DozerError as exc:
        print(f"dozer-tui: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("dozer-tui: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: one line for the user, the traceback on request
        if os.environ.get("DOZER_TUI_DEBUG"):
            raise
        print(f"dozer-tui: internal error: {type(exc).__name__}: {exc} "
              "(set DOZER_TUI_DEBUG=1 to see the traceback, and please report it)", file=sys.stderr)
        return 1
    finally:
        shown.close()


if __name__ == "__main__":
    sys.exit(main())
