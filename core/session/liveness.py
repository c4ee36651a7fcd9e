"""Who writes a session and whether it still runs: the writing process's identity (pid, host,
boot, start time) as the manifest records it, and the check that tells a live writer from a dead
one."""

from __future__ import annotations

import os
import socket
from pathlib import Path


def _boot_id() -> str | None:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return None


def process_start_ticks(pid: int) -> int | None:
    """Start time of a process in clock ticks since boot (Linux), to tell a reused pid apart."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    try:
        return int(stat[stat.rindex(")") + 2:].split()[19])  # field 22, after "pid (comm)"
    except (ValueError, IndexError):
        return None


def process_identity() -> dict:
    """This process, as the manifest records it: pid, host, boot id and start ticks."""
    return {"pid": os.getpid(), "host": socket.gethostname(), "boot_id": _boot_id(),
            "start_ticks": process_start_ticks(os.getpid())}


def writer_alive(manifest: dict) -> bool | None:
    """Is the process that wrote this manifest still running? None: cannot tell (another host)."""
    proc = manifest.get("process") or {}
    pid = proc.get("pid", manifest.get("pid"))
    host = proc.get("host", manifest.get("host"))
    if host and host != socket.gethostname():
        return None
    if not isinstance(pid, int) or pid <= 0:
        return False
    boot = proc.get("boot_id")
    if boot and _boot_id() and boot != _boot_id():
        return False  # written before a reboot
    if pid == os.getpid():
        ticks = proc.get("start_ticks")
        return ticks is None or ticks == process_start_ticks(pid)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # exists, belongs to someone else
    except OSError:
        return False
    ticks = proc.get("start_ticks")
    now_ticks = process_start_ticks(pid)
    if ticks is not None and now_ticks is not None and ticks != now_ticks:
        return False  # the pid was reused by another process
    if _is_zombie(pid):
        return False
    return True


def _is_zombie(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat[stat.rindex(")") + 2] in "ZX"
    except (OSError, ValueError, IndexError):
        return False

