"""`dozer-tui`: the TUI by default, `--batch` for headless runs, and subcommands.

Errors a user can act on (DozerError) become one line on stderr and exit status 2 (bad input) or 1
(the run failed); tracebacks are never shown for them.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from core.interfaces import ConfigError, DozerError

from .commands import MODULES


def build_parser() -> argparse.ArgumentParser:
    from .commands import batch

    parser = argparse.ArgumentParser(
        prog="dozer-tui",
        description="Lateral control of a tracked model dozer: TUI, batch runs, instruments, sessions.")
    parser.add_argument("--version", action="version", version=f"dozer-tui {software_version()}")
    batch.add_run_arguments(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in MODULES:
        if name == "batch":
            continue
        try:
            module = importlib.import_module(f"dozer_tui.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"dozer_tui.commands.{name}":
                continue  # not built yet
            raise
        module.register(sub)
    return parser


def software_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("dozer-tui")
    except PackageNotFoundError:
        return "0+unknown"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if getattr(args, "func", None) is not None:
            return int(args.func(args) or 0)
        from .commands import batch

        if args.batch:
            return batch.run_batch(args)
        return batch.run_tui(args)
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


if __name__ == "__main__":
    sys.exit(main())
