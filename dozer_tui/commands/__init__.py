"""Subcommands of `dozer-tui`. Each module defines `register(subparsers)` that adds its parser with
`set_defaults(func=handler)`, where `handler(args) -> int` is the exit status. Modules here must not
import textual at import time: `--batch` and the instrument commands run without it."""

MODULES = ("batch", "trajectory", "calibration", "instrument", "emulate", "sessions", "bench")
