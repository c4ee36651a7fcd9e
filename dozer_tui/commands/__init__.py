"""Subcommands of `dozer-tui` (and `batch`, the `--batch` run). Each subcommand module defines
`register(subparsers)` that adds its parser with `set_defaults(func=handler)`, where
`handler(args) -> int` is the exit status; `cli` imports them all. Modules here must not import
textual at import time: `--batch` and the instrument commands run without it."""
