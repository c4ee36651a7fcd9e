"""What a manifest records about the program that wrote it: the installed dozer-tui version and
the commit of the source tree it runs from."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

_SOURCE_ROOT = Path(__file__).resolve().parents[2]  # core/session/provenance.py -> the repo


def software_version() -> str:
    """The installed dozer-tui version, "0+unknown" when run from a tree that is not installed."""
    try:
        return version("dozer-tui")
    except PackageNotFoundError:
        return "0+unknown"


def git_revision() -> str | None:
    """Commit of the source tree this module runs from, read from .git without running git."""
    git = _SOURCE_ROOT / ".git"
    try:
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref: "):
            return head or None
        ref = head[5:]
        ref_file = git / ref
        if ref_file.exists():
            return ref_file.read_text().strip() or None
        for line in (git / "packed-refs").read_text().splitlines():
            if line.endswith(" " + ref):
                return line.split()[0]
    except OSError:
        pass
    return None
