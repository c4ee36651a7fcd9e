"""Where runs run: a local process pool or a Dask cluster, both with `map_completed`, and the
warm-up that starts every worker before a timing.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import multiprocessing
import os
import re
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from core.config import Config
from core.interfaces import ConfigError
from core.limits import env_limit

from .run import RunJob, run_job


def _die_with_parent() -> None:
    """Linux: the kernel kills this process when its parent (the forkserver, or the sweep
    itself under spawn) dies, so a sweep killed by SIGKILL takes its workers with it."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG


def _watch_sweep(sweep_pid: int) -> None:
    """Leave as soon as the sweep process `sweep_pid` is gone (kill -9 included): checked twice
    a second by a daemon thread, so no orphan finishes queued runs nobody records."""
    def watch() -> None:
        while True:
            time.sleep(0.5)
            try:
                os.kill(sweep_pid, 0)
            except ProcessLookupError:
                os._exit(1)
            except PermissionError:
                pass
            if os.getppid() == 1:
                os._exit(1)

    threading.Thread(target=watch, name="sweep-watch", daemon=True).start()


def _worker_init(sweep_pid: int) -> None:
    # Ctrl-C reaches the whole process group: the parent stops the sweep, the workers finish
    # the run they are in
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    _watch_sweep(sweep_pid)


class LocalPool:
    """A process pool over `jobs` cores (all by default); workers start by forkserver (spawn
    where there is none) so they import what a run needs and nothing of the parent's UI."""

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = jobs or os.cpu_count() or 1
        method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
        context = multiprocessing.get_context(method)
        if method == "forkserver":
            # a worker forks with what a run needs already imported, so it is at once watching
            # the sweep (_worker_init) rather than importing for seconds first
            context.set_forkserver_preload(["dozer_tui.experiments.pool", "dozer_tui.assembly"])
        self._ex = concurrent.futures.ProcessPoolExecutor(
            self.jobs, mp_context=context, initializer=_worker_init,
            initargs=(os.getpid(),))

    def describe(self) -> str:
        return f"{self.jobs} local worker{'s' if self.jobs != 1 else ''}"

    def map_completed(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, Any]]:
        """(index, result or the exception it raised) as each item completes. On Ctrl-C the
        items not started are cancelled and the ones running finish first."""
        futures = {self._ex.submit(fn, item): i for i, item in enumerate(items)}
        try:
            for fut in concurrent.futures.as_completed(futures):
                yield futures[fut], _outcome(fut)
        finally:
            for fut in futures:
                fut.cancel()

    def close(self) -> None:
        self._ex.shutdown(wait=True, cancel_futures=True)


class DaskPool:
    """Runs sent to a Dask distributed scheduler (`tcp://HOST:8786`), or to a `Client`'s
    cluster. The project must be installed on every worker."""

    def __init__(self, address: Any) -> None:
        try:
            from distributed import Client
        except ImportError:
            raise ConfigError("--scheduler needs the cluster extra: pip install "
                              "'dozer-tui[cluster]'") from None
        if isinstance(address, str):
            check_scheduler(address)
        try:
            self._client = Client(address, set_as_default=False, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--scheduler {address}: cannot connect ({exc})") from None
        self.address = address

    @property
    def jobs(self) -> int:
        return max(1, sum(self._client.nthreads().values()))

    def describe(self) -> str:
        return f"the Dask scheduler at {self._client.scheduler.address} ({self.jobs} threads)"

    def map_completed(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, Any]]:
        from distributed import as_completed

        futures = [self._client.submit(fn, item, pure=False) for item in items]
        index = {fut.key: i for i, fut in enumerate(futures)}
        try:
            with self._client.as_current():  # as_completed finds its client there
                for fut in as_completed(futures):
                    yield index[fut.key], _outcome(fut)
        finally:
            self._client.cancel([f for f in futures if not f.done()])

    def close(self) -> None:
        self._client.close()


def _warm_up(item: tuple[RunJob, str, int]) -> int:
    """One worker's warm-up (job, rendezvous folder, workers): a run (the imports and
    first-call costs), then a wait until all workers have checked in under the folder, so that
    no worker takes two (at most 2 minutes). Its pid."""
    job, rendezvous, workers = item
    run_job(job)
    Path(rendezvous, str(os.getpid())).touch()
    deadline = time.monotonic() + 120.0
    while len(os.listdir(rendezvous)) < workers and time.monotonic() < deadline:
        time.sleep(0.01)
    return os.getpid()


def warm_workers(pool: LocalPool, cfg: Config) -> set[int]:
    """Start every worker of `pool` and have each drive one summary-only run of `cfg` (for
    timings that should count runs, not start-up). Returns the workers' pids."""
    with tempfile.TemporaryDirectory(prefix="dozer-warm-") as rendezvous:
        items = [(RunJob(cfg, None, True), rendezvous, pool.jobs)] * pool.jobs
        outcomes = [pid for _, pid in pool.map_completed(_warm_up, items)]
    for outcome in outcomes:
        if isinstance(outcome, Exception):
            raise outcome
    return set(outcomes)


def _outcome(fut) -> Any:
    try:
        return fut.result()
    except Exception as exc:  # noqa: BLE001 - the caller reports it with the run it belongs to
        return exc


JOBS_PER_CORE = 4  # --jobs at most this many times the cores (DOZER_TUI_MAX_JOBS raises it)


def max_jobs() -> int:
    return env_limit("DOZER_TUI_MAX_JOBS", JOBS_PER_CORE * (os.cpu_count() or 1), int)


SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")
_ADDRESS = re.compile(r"(?P<scheme>[a-z]+)://(?P<host>\[[0-9a-fA-F:.]+\]|[A-Za-z0-9._-]+)"
                      r":(?P<port>[0-9]{1,5})/?")


def check_scheduler(address: str) -> None:
    """ConfigError unless `address` is SCHEME://HOST:PORT (SCHEMES, port 1-65535)."""
    m = _ADDRESS.fullmatch(address.strip())
    if m is None or m["scheme"] not in SCHEMES or not 1 <= int(m["port"]) <= 65535:
        raise ConfigError(f"--scheduler {address!r}: expected tcp://HOST:PORT (e.g. "
                          f"tcp://10.0.0.5:8786; schemes {', '.join(SCHEMES)}, port 1-65535)")


def check_pool_arguments(jobs: int | None = None, scheduler: str | None = None) -> None:
    """ConfigError for a --jobs out of [1, max_jobs()] or a malformed --scheduler, at once."""
    if jobs is not None and not 1 <= jobs <= max_jobs():
        raise ConfigError(f"--jobs must be from 1 to {max_jobs()} ({JOBS_PER_CORE} x the cores; "
                          f"set DOZER_TUI_MAX_JOBS to raise it), got {jobs}")
    if isinstance(scheduler, str):
        check_scheduler(scheduler)


def open_pool(jobs: int | None = None, scheduler: str | None = None):
    """A LocalPool, or a DaskPool when `scheduler` is given."""
    check_pool_arguments(jobs, scheduler)
    return DaskPool(scheduler) if scheduler else LocalPool(jobs)


def add_pool_arguments(parser) -> None:
    """Where the runs of `sweep` and `tune` go: local workers or a Dask scheduler."""
    parser.add_argument("--jobs", type=int, help="local worker processes (default: all cores)")
    parser.add_argument("--scheduler", metavar="tcp://HOST:8786",
                        help="send the runs to this Dask scheduler instead (needs the cluster "
                             "extra: pip install 'dozer-tui[cluster]')")
