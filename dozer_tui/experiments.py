"""Experiments at scale: a grid of simulated lap sessions (parameters x seeds x profiles) run on
a process pool or a Dask cluster, their results as rows of `results.csv`, an aggregate over the
seeds with 95 % intervals, and plots. `dozer-tui sweep` and `dozer-tui tune` drive it.

Every run is an ordinary session composed by `services.run_simulated`, so a sweep's run gives the
numbers `--batch` gives with the same seed and settings. Headless: imports no textual (the pool's
workers import this module).
"""

from __future__ import annotations

import concurrent.futures
import csv
import dataclasses
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from core.analysis import CELL_KEYS
from core.config import Config, build_config
from core.interfaces import ConfigError
from core.session import SessionWriter, recover_crashed
from core.session.reader import read_manifest

if TYPE_CHECKING:
    from core.calibration import Calibration

# Names that stand for several config keys set to one value. The anticipation distance is the
# prism offset the software assumes (vehicle) and the one the simulated dozer carries (plant).
ALIASES: dict[str, tuple[str, ...]] = {
    "prism_offset_m": ("vehicle.prism_offset_m", "plant.prism_offset_m"),
}
# Set by the sweep itself, never by --param.
RESERVED_KEYS = ("run.seed", "run.sim_profile")
MEASURES = ("rms", "true_rms")  # results.csv: rms_<cell>_mm, true_rms_<cell>_mm
CLIPPED_LIMIT = 0.05  # a run that clips a track speed in more of its cycles clips persistently


# ---- what to run --------------------------------------------------------------------------------

@dataclass(frozen=True)
class SweepParam:
    """One swept quantity: its column name, the config keys (TOML paths) it sets, its values."""

    name: str
    keys: tuple[str, ...]
    values: tuple[Any, ...]


def _default_at(key: str) -> Any:
    """The default value at TOML path `key` (ConfigError naming it if there is no such key)."""
    obj: Any = Config()
    where = []
    for part in key.split("."):
        if not dataclasses.is_dataclass(obj):
            raise ConfigError(f"--param: '{'.'.join(where)}' is a value, not a table, in '{key}'")
        names = [f.name for f in dataclasses.fields(obj)]
        if part not in names:
            table = ".".join(where) or "the top level"
            raise ConfigError(f"--param: unknown config key '{key}' (no '{part}' in {table}; "
                              f"known: {', '.join(names)})")
        obj = getattr(obj, part)
        where.append(part)
    if dataclasses.is_dataclass(obj):
        raise ConfigError(f"--param: '{key}' is a table; give one of its keys")
    return obj


def _parse_value(text: str, proto: Any, key: str) -> Any:
    text = text.strip()
    try:
        if isinstance(proto, bool):
            if text.lower() not in ("true", "false"):
                raise ValueError
            return text.lower() == "true"
        if isinstance(proto, int):
            return int(text)
        if isinstance(proto, float):
            value = float(text)
            if not math.isfinite(value):
                raise ValueError
            return value
        if isinstance(proto, str):
            return text
    except ValueError:
        kind = {bool: "true or false", int: "a whole number", float: "a number"}[type(proto)]
        raise ConfigError(f"--param {key}: '{text}' is not {kind}") from None
    raise ConfigError(f"--param {key}: a value of this kind cannot be swept")


def parse_param(text: str) -> SweepParam:
    """`KEY=V1,V2,...` or `KEY=START:STOP:STEP` (STOP included); KEY a TOML path, several joined
    by commas (`a,b=...`, all set to each value) or an alias (ALIASES). ConfigError if bad."""
    lhs, sep, rhs = text.partition("=")
    if not sep or not lhs.strip() or not rhs.strip():
        raise ConfigError(f"--param '{text}': expected KEY=V1,V2,... or KEY=START:STOP:STEP")
    lhs = lhs.strip()
    keys = ALIASES.get(lhs) or tuple(k.strip() for k in lhs.split(","))
    for key in keys:
        if key in RESERVED_KEYS:
            raise ConfigError(f"--param {key}: set by the sweep; use --seeds / --sim-profile")
    protos = [_default_at(k) for k in keys]
    if len({type(p) for p in protos}) > 1:
        raise ConfigError(f"--param {lhs}: the keys hold values of different kinds")
    proto = protos[0]
    if ":" in rhs:
        parts = rhs.split(":")
        if len(parts) != 3 or isinstance(proto, (bool, str)):
            raise ConfigError(f"--param {lhs}: a range is START:STOP:STEP of numbers, got '{rhs}'")
        start, stop, step = (_parse_value(p, 0.0, lhs) for p in parts)
        if step <= 0 or stop < start:
            raise ConfigError(f"--param {lhs}: range '{rhs}' needs STEP > 0 and STOP >= START")
        n = int(math.floor((stop - start) / step + 1e-9)) + 1
        values = [round(start + i * step, 10) for i in range(n)]
        if isinstance(proto, int):
            if any(v != int(v) for v in values):
                raise ConfigError(f"--param {lhs}: whole numbers only, got range '{rhs}'")
            values = [int(v) for v in values]
    else:
        values = [_parse_value(v, proto, lhs) for v in rhs.split(",") if v.strip()]
    if not values:
        raise ConfigError(f"--param {lhs}: no values")
    if len(set(values)) != len(values):
        raise ConfigError(f"--param {lhs}: a value is given twice")
    name = lhs if lhs in ALIASES or len(keys) == 1 else "+".join(keys)
    return SweepParam(name, tuple(keys), tuple(values))


def parse_seeds(text: str) -> list[int]:
    """`1-20`, `3`, `1,4,7-9` -> the seeds in order, each once. ConfigError if bad."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if not part:
                continue
            lo, dash, hi = part.partition("-")
            first, last = int(lo), int(hi) if dash else int(lo)
            if last < first:
                raise ValueError
            seeds.extend(s for s in range(first, last + 1) if s not in seeds)
    except ValueError:
        raise ConfigError(f"--seeds '{text}': expected e.g. 1-20 or 1,4,7-9") from None
    if not seeds:
        raise ConfigError(f"--seeds '{text}': no seeds")
    return seeds


def parse_profiles(text: str) -> list[str]:
    return [p.strip() for p in text.split(",") if p.strip()]


def _nested(key: str, value: Any) -> dict:
    out: Any = value
    for part in reversed(key.split(".")):
        out = {part: out}
    return out


def _merge(into: dict, more: dict) -> dict:
    for k, v in more.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            _merge(into[k], v)
        else:
            into[k] = v
    return into


def cell_text(value: Any) -> str:
    """A parameter value as results.csv holds it (and as runs are keyed on)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: the parameter values (by SweepParam.name), seed and profile."""

    values: tuple[tuple[str, Any], ...]
    seed: int
    profile: str

    def key(self) -> tuple[str, ...]:
        return (*(cell_text(v) for _, v in self.values), str(self.seed), self.profile)


@dataclass(frozen=True)
class SweepPlan:
    """A sweep: base settings, the swept parameters (their product), seeds and profiles."""

    params: tuple[SweepParam, ...]
    seeds: tuple[int, ...]
    profiles: tuple[str, ...] = ("nominal",)
    config_file: str | None = None
    base: dict = dataclasses.field(default_factory=dict)  # overrides, e.g. {"run": {"laps": 2}}

    def specs(self) -> list[RunSpec]:
        grids = itertools.product(*(p.values for p in self.params))
        combos = [tuple(zip((p.name for p in self.params), vals)) for vals in grids]
        return [RunSpec(values, seed, profile) for profile in self.profiles for values in combos
                for seed in self.seeds]

    def overrides(self, values: Iterable[tuple[str, Any]]) -> dict:
        by_name = {p.name: p for p in self.params}
        out = json.loads(json.dumps(self.base))
        for name, value in values:
            for key in by_name[name].keys:
                _merge(out, _nested(key, value))
        return out

    def configs(self) -> dict[RunSpec, Config]:
        """The config of every run, each combination built (and validated) once: ConfigError
        naming the parameter values and the key before any run starts."""
        out: dict[RunSpec, Config] = {}
        built: dict[tuple, Config] = {}
        for spec in self.specs():
            combo = (spec.values, spec.profile)
            if combo not in built:
                try:
                    built[combo] = build_config(profile=spec.profile, config_file=self.config_file,
                                                overrides=self.overrides(spec.values))
                except ConfigError as exc:
                    where = ", ".join(f"{n}={cell_text(v)}" for n, v in spec.values)
                    raise ConfigError(f"{where or 'the base settings'} (profile {spec.profile}): "
                                      f"{exc}") from None
            cfg = built[combo]
            out[spec] = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, seed=spec.seed))
        return out

    def fingerprint(self) -> dict:
        """What must match for a sweep folder to be resumed: the base settings and the file."""
        digest = None
        if self.config_file:
            digest = hashlib.sha256(Path(self.config_file).read_bytes()).hexdigest()[:16]
        return {"base": self.base, "config_file": self.config_file, "config_sha256": digest,
                "params": [p.name for p in self.params],
                "keys": {p.name: list(p.keys) for p in self.params}}


# ---- the command line of sweep and tune -------------------------------------------------------

def add_sweep_arguments(parser) -> None:
    """The run settings and the pool options `sweep` and `tune` share (each adds its own
    `--controller`: optional in sweep, required in tune)."""
    parser.add_argument("--trajectory", default="oval", metavar="NAME|FILE",
                        help="oval (default), eight, kidney, or a point file")
    parser.add_argument("--laps", type=int, help="laps per run (default 4)")
    parser.add_argument("--speed", type=float, metavar="M_PER_S", help="mean speed (default 0.10)")
    parser.add_argument("--config", metavar="FILE.toml", help="base configuration file")
    parser.add_argument("--calibration", metavar="NAME|PATH",
                        help="every run through this saved steering calibration (its map, lag "
                             "and gauge), as a lab's runs are; default none")
    parser.add_argument("--jobs", type=int, help="local worker processes (default: all cores)")
    parser.add_argument("--scheduler", metavar="tcp://HOST:8786",
                        help="send the runs to this Dask scheduler instead (needs the cluster "
                             "extra: pip install 'dozer-tui[cluster]')")


def calibration_of(args) -> tuple[Calibration | None, str]:
    """The calibration `--calibration` names (a file, or a library entry of the sessions
    folder) and its path; (None, "") without one. CalibrationError names what is wrong."""
    if not getattr(args, "calibration", None):
        return None, ""
    from core.calibration import load_calibration, resolve_calibration
    from core.session import resolve_sessions_dir

    given = Path(args.calibration)  # a file needs no sessions folder (which resolving creates)
    path = given if given.is_file() else resolve_calibration(given, resolve_sessions_dir())
    return load_calibration(path), str(path)


def base_overrides(args) -> dict:
    run: dict = {"trajectory": args.trajectory}
    if args.laps is not None:
        run["laps"] = args.laps
    if args.speed is not None:
        run["speed_mps"] = args.speed
    out: dict = {"run": run}
    if getattr(args, "controller", None):
        out["controller"] = {"name": args.controller}
    return out


# ---- one run (in a worker) ----------------------------------------------------------------------

class TallyWriter(SessionWriter):
    """A SessionWriter that also counts the cycles with a clipped track speed; the counts go into
    the manifest (`cycles_clipped`, `cycles_seen`), with or without per-cycle files."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.cycles_seen = 0
        self.cycles_clipped = 0

    def sample(self, row: dict) -> None:
        self.cycles_seen += 1
        self.cycles_clipped += 1 if row.get("clipped") else 0
        super().sample(row)

    def close(self, status: str, reason: str, summary: dict | None = None):
        if not self.closed:
            self.update_manifest(cycles_seen=self.cycles_seen, cycles_clipped=self.cycles_clipped)
        return super().close(status, reason, summary)


@dataclass(frozen=True)
class RunJob:
    """What a worker needs for one run. sessions_dir None: a temporary folder (tune)."""

    cfg: Config
    sessions_dir: str | None
    summary_only: bool = False
    label: str = ""
    calibration: Calibration | None = None  # the steering calibration the run goes through


def _cells(table: dict | None) -> dict:
    try:
        return dict(table["all"] or {})
    except (KeyError, TypeError):
        return {}


def run_job(job: RunJob) -> dict:
    """Run one session; the figures of a results row (status, reason, RMS cells, clipped
    fraction, wall time, session path) and, for the bench, the run's CPU time, the worker's
    peak memory and pid."""
    from .services import run_simulated  # the filterpy import: in the worker, once

    t0 = time.perf_counter()
    cpu0 = time.process_time()
    with tempfile.TemporaryDirectory(prefix="dozer-run-") as tmp:
        result, summary, path = run_simulated(
            job.cfg, Path(job.sessions_dir or tmp), calibration=job.calibration, label=job.label,
            writer_class=TallyWriter, per_cycle_files=not job.summary_only, recover=False)
        manifest = read_manifest(path)
    seen = int(manifest.get("cycles_seen") or 0)
    row = {"status": result.status, "reason": result.reason,
           "clipped_fraction": (int(manifest.get("cycles_clipped") or 0) / seen) if seen else 0.0,
           "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0,
           "session": str(path) if job.sessions_dir else "",
           "peak_rss_mb": _peak_rss_mb(), "worker_pid": os.getpid()}
    for measure, table in (("rms", summary.get("rms_mm")), ("true_rms", summary.get("true_rms_mm"))):
        cells = _cells(table)
        for cell in CELL_KEYS:
            row[f"{measure}_{cell}_mm"] = cells.get(cell)
    return row


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


# ---- where runs run -----------------------------------------------------------------------------

def _worker_init() -> None:
    # Ctrl-C reaches the whole process group: the parent stops the sweep, the workers finish
    # the run they are in
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalPool:
    """A process pool over `jobs` cores (all by default); workers start by forkserver (spawn
    where there is none) so they import what a run needs and nothing of the parent's UI."""

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = jobs or os.cpu_count() or 1
        method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
        self._ex = concurrent.futures.ProcessPoolExecutor(
            self.jobs, mp_context=multiprocessing.get_context(method), initializer=_worker_init)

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


def open_pool(jobs: int | None = None, scheduler: str | None = None):
    """A LocalPool, or a DaskPool when `scheduler` is given."""
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {jobs}")
    return DaskPool(scheduler) if scheduler else LocalPool(jobs)


# ---- progress -----------------------------------------------------------------------------------

class ProgressBar:
    """A bar with the count, the failures and the ETA on stderr: redrawn in place on a terminal,
    a line per tenth otherwise (logs of cluster jobs)."""

    def __init__(self, total: int, label: str, stream=None, width: int = 30) -> None:
        self.total, self.label, self.width = total, label, width
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.done = self.failed = 0
        self._t0 = time.monotonic()
        self._tenth = -1

    def update(self, failed: bool = False) -> None:
        self.done += 1
        self.failed += int(failed)
        self.draw()

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        elapsed = time.monotonic() - self._t0
        eta = elapsed / self.done * (self.total - self.done) if self.done else float("nan")
        bar = "#" * int(frac * self.width)
        fails = f", {self.failed} failed" if self.failed else ""
        return (f"{self.label} [{bar:<{self.width}}] {self.done}/{self.total} runs{fails}, "
                f"{elapsed:.0f} s, ETA {_duration(eta)}")

    def draw(self) -> None:
        if self.tty:
            self.stream.write("\r" + self.line() + ("\n" if self.done >= self.total else ""))
        else:
            tenth = int(10 * self.done / self.total) if self.total else 10
            if tenth == self._tenth and self.done < self.total:
                return
            self._tenth = tenth
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def finish(self) -> None:
        if self.tty and self.done < self.total:
            self.stream.write("\n")
            self.stream.flush()


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


# ---- the results file ---------------------------------------------------------------------------

RESULT_FIGURES = [f"{m}_{c}_mm" for m in MEASURES for c in CELL_KEYS]


def result_columns(plan: SweepPlan) -> list[str]:
    return [*(p.name for p in plan.params), "seed", "profile", "status", "reason",
            *RESULT_FIGURES, "clipped_fraction", "wall_s", "session"]


class ResultsFile:
    """`results.csv`: one row per finished run, appended and fsynced as each run ends, so an
    interrupted sweep keeps every finished row and the next one skips them."""

    def __init__(self, path: Path, columns: list[str], n_params: int) -> None:
        self.path, self.columns, self.n_key = path, columns, n_params + 2
        self.done: set[tuple[str, ...]] = set()
        if path.exists() and path.stat().st_size:
            with path.open(newline="", encoding="utf-8") as fh:
                reader = csv.reader(fh)
                header = next(reader, [])
                if header != columns:
                    raise ConfigError(f"{path} holds a sweep with other columns "
                                      f"({', '.join(header[:n_params + 2])}): use another --out")
                for cells in reader:
                    if len(cells) == len(columns):  # a torn last line (power cut) is redone
                        self.done.add(tuple(cells[:self.n_key]))
            self._truncate_partial()
            self.fh = path.open("a", newline="", encoding="utf-8")
        else:
            self.fh = path.open("w", newline="", encoding="utf-8")
            csv.writer(self.fh, lineterminator="\n").writerow(columns)
            self._sync()
        self._csv = csv.writer(self.fh, lineterminator="\n")

    def _truncate_partial(self) -> None:
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            with self.path.open("r+b") as fh:
                fh.truncate(data.rfind(b"\n") + 1)

    def append(self, row: dict) -> None:
        self._csv.writerow(["" if row.get(c) is None else cell_text(row[c]) for c in self.columns])
        self._sync()

    def _sync(self) -> None:
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.fh.close()


def read_results(path: Path) -> list[dict]:
    """results.csv rows as dicts of strings."""
    with Path(path).open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


# ---- a sweep ------------------------------------------------------------------------------------

@dataclass
class SweepOutcome:
    total: int
    skipped: int
    ran: int
    failed: int  # runs that did not complete (stopped early) or raised
    errors: list[str]
    interrupted: bool
    rows: list[dict]  # every row of results.csv, as strings


def run_sweep(plan: SweepPlan, out_dir: Path, pool, *, summary_only: bool = False,
              progress: ProgressBar | None = None, label: str = "sweep",
              calibration: Calibration | None = None, calibration_ref: str = "") -> SweepOutcome:
    """Run the runs of `plan` not yet in `out_dir/results.csv` on `pool`; returns the outcome.
    `calibration`: every run goes through it; `calibration_ref` (its file) joins the settings a
    resumed sweep must match.
    ConfigError (before any run) for bad keys or values, or a folder holding another sweep.
    KeyboardInterrupt ends it cleanly: finished rows are kept, `interrupted` is set."""
    configs = plan.configs()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fp_path = out_dir / "sweep.json"
    fingerprint = plan.fingerprint()
    if calibration is not None:
        fingerprint["calibration"] = calibration_ref
    if fp_path.exists():
        old = json.loads(fp_path.read_text())
        if old != json.loads(json.dumps(fingerprint)):
            raise ConfigError(f"{out_dir} holds a sweep with other settings ({fp_path}): give the "
                              f"same options to resume it, or another --out")
    else:
        fp_path.write_text(json.dumps(fingerprint, indent=2) + "\n")
    sessions = out_dir / "sessions"
    sessions.mkdir(exist_ok=True)
    recover_crashed(sessions)
    results = ResultsFile(out_dir / "results.csv", result_columns(plan), len(plan.params))
    todo = [s for s in configs if s.key() not in results.done]
    skipped = len(configs) - len(todo)
    jobs = [RunJob(configs[s], str(sessions), summary_only,
                   f"{label}_{s.profile}_s{s.seed}_" + "_".join(cell_text(v) for _, v in s.values),
                   calibration)
            for s in todo]
    bar = progress or ProgressBar(len(todo), label)
    bar.total = len(todo)
    failed, errors, interrupted = 0, [], False
    try:
        for i, outcome in pool.map_completed(run_job, jobs):
            spec = todo[i]
            if isinstance(outcome, Exception):
                failed += 1
                errors.append(f"{', '.join(spec.key())}: {type(outcome).__name__}: {outcome}")
                bar.update(failed=True)
                continue
            row = {**dict(spec.values), "seed": spec.seed, "profile": spec.profile, **outcome}
            results.append(row)
            failed += outcome["status"] != "completed"
            bar.update(failed=outcome["status"] != "completed")
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.finish()
        results.close()
    return SweepOutcome(len(configs), skipped, bar.done, failed, errors, interrupted,
                        read_results(out_dir / "results.csv"))


# ---- aggregate over seeds -----------------------------------------------------------------------

def _float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return float("nan")


def aggregate(rows: list[dict], param_names: Sequence[str],
              figures: Sequence[str] = tuple(RESULT_FIGURES)) -> list[dict]:
    """Per parameter combination and profile, over the seeds of the completed runs: n, failed,
    and per figure mean, sd (n - 1) and the 95 % interval (t distribution) lo / hi."""
    import numpy as np
    from scipy import stats

    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((*(row[n] for n in param_names), row["profile"]), []).append(row)
    out = []
    for key, members in groups.items():
        ok = [r for r in members if r["status"] == "completed"]
        agg: dict[str, Any] = dict(zip((*param_names, "profile"), key))
        agg.update(n=len(ok), failed=len(members) - len(ok))
        for fig in figures:
            v = np.array([_float(r[fig]) for r in ok])
            v = v[np.isfinite(v)]
            mean = float(v.mean()) if v.size else float("nan")
            sd = float(v.std(ddof=1)) if v.size > 1 else float("nan")
            half = float(stats.t.ppf(0.975, v.size - 1) * sd / math.sqrt(v.size)) \
                if v.size > 1 else float("nan")
            base = fig.removesuffix("_mm")
            agg[f"{base}_mean_mm"], agg[f"{base}_sd_mm"] = mean, sd
            agg[f"{base}_ci95_lo_mm"], agg[f"{base}_ci95_hi_mm"] = mean - half, mean + half
        out.append(agg)
    return out


def write_aggregate(path: Path, table: list[dict]) -> None:
    if not table:
        return
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(table[0]), lineterminator="\n")
        writer.writeheader()
        for row in table:
            writer.writerow({k: (f"{v:.4f}" if isinstance(v, float) and math.isfinite(v)
                                 else "" if isinstance(v, float) else v) for k, v in row.items()})


def format_aggregate(table: list[dict], param_names: Sequence[str]) -> str:
    """The aggregate as a text table: mean and 95 % interval of the total RMS, measured and true."""
    head = [*param_names, "profile", "n", "fail", "measured total [mm]", "true total [mm]"]

    def cell(row: dict, base: str) -> str:
        m, lo, hi = (row[f"{base}_{s}_mm"] for s in ("mean", "ci95_lo", "ci95_hi"))
        if not math.isfinite(m):
            return "-"
        return f"{m:.2f} [{lo:.2f}, {hi:.2f}]" if math.isfinite(lo) else f"{m:.2f}"

    lines = [[*(str(r[n]) for n in param_names), r["profile"], str(r["n"]), str(r["failed"]),
              cell(r, "rms_total"), cell(r, "true_rms_total")] for r in table]
    widths = [max(len(h), *(len(line[i]) for line in lines)) if lines else len(h)
              for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:>{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), *(fmt.format(*line) for line in lines)])


def plot_sweep(table: list[dict], params: Sequence[SweepParam], out_dir: Path) -> list[Path]:
    """For each swept parameter with several values: a PNG of the RMS (measured solid, true
    dashed, mean with its 95 % band) against it, one panel per segment type, one line per
    profile and combination of the other parameters. Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    names = [p.name for p in params]
    for p in params:
        if len(p.values) < 2:
            continue
        others = [n for n in names if n != p.name]
        lines: dict[tuple, list[dict]] = {}
        for row in table:
            lines.setdefault((row["profile"], *(row[n] for n in others)), []).append(row)
        fig, axes = plt.subplots(1, len(CELL_KEYS), figsize=(4 * len(CELL_KEYS), 3.6),
                                 sharex=True, squeeze=False)
        for ax, cell in zip(axes[0], CELL_KEYS):
            for li, (key, rows) in enumerate(sorted(lines.items())):
                rows = sorted(rows, key=lambda r: _float(r[p.name]))
                x = [_float(r[p.name]) for r in rows]
                color = f"C{li % 10}"
                text = key[0] + "".join(f", {n}={v}" for n, v in zip(others, key[1:]))
                for measure, style in (("rms", "-"), ("true_rms", "--")):
                    base = f"{measure}_{cell}"
                    mean = [r[f"{base}_mean_mm"] for r in rows]
                    ax.plot(x, mean, style, color=color, marker="o", markersize=3,
                            label=f"{text} ({'measured' if measure == 'rms' else 'true'})")
                    ax.fill_between(x, [r[f"{base}_ci95_lo_mm"] for r in rows],
                                    [r[f"{base}_ci95_hi_mm"] for r in rows], color=color,
                                    alpha=0.15, linewidth=0)
            ax.set_title(cell)
            ax.set_xlabel(p.name)
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel("RMS lateral deviation [mm]")
        axes[0][-1].legend(fontsize=7)
        fig.tight_layout()
        path = Path(out_dir) / f"rms_vs_{p.name.replace('+', '_')}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


# ---- tuning -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Tunable:
    """A config key the tuner may change, by its TOML path, within [low, high] (> 0: the search
    runs on log-values, so a gain's scale does not matter)."""

    key: str
    low: float
    high: float


def _lqr_weights(table: str) -> tuple[Tunable, ...]:
    # the LQR's gains depend only on the ratios of its weights: r_kappa stays 1 and the state
    # weights move, each over a few decades around both profiles' defaults; q_lag (0 by
    # default, a log-search cannot start there) stays as configured
    return (Tunable(f"controller.{table}.q_integral", 1.0e2, 1.0e9),
            Tunable(f"controller.{table}.q_dev", 1.0e3, 1.0e10),
            Tunable(f"controller.{table}.q_heading", 1.0, 1.0e6))


# Per controller name (core.config.CONTROLLERS), the keys `tune` searches: those of its
# `[controller.NAME]` table (pid: [controller.gains_precontrol]), within bounds that hold both
# profiles' defaults and stay inside core.config.BOUNDS. Another controller plugs in with its row.
TUNABLES: dict[str, tuple[Tunable, ...]] = {
    "pid": (Tunable("controller.gains_precontrol.kp", 500.0, 80000.0),
            Tunable("controller.gains_precontrol.ki", 5.0, 20000.0),
            Tunable("controller.gains_precontrol.kd", 20.0, 40000.0)),
    "pure-pursuit": (Tunable("controller.pure_pursuit.lookahead_m", 0.005, 0.5),),
    "stanley": (Tunable("controller.stanley.k_heading_1pm", 0.5, 500.0),
                Tunable("controller.stanley.k_dev_1ps", 0.2, 200.0)),
    "lqr": _lqr_weights("lqr"),
    "preview": (*_lqr_weights("preview"), Tunable("controller.preview.horizon_s", 0.2, 5.0)),
}
FAILURE_PENALTY_MM = 1000.0  # a run that stops early or clips persistently scores this


def score_row(row: dict, objective: str = "measured") -> float:
    """One run's score [mm]: its total RMS (measured or true), or the penalty if it failed."""
    value = row.get("true_rms_total_mm" if objective == "true" else "rms_total_mm")
    if (row.get("status") != "completed" or row.get("clipped_fraction", 0.0) > CLIPPED_LIMIT
            or value is None or not math.isfinite(value)):
        return FAILURE_PENALTY_MM
    return float(value)


@dataclass
class TuneResult:
    controller: str
    keys: tuple[str, ...]
    start: tuple[float, ...]
    best: tuple[float, ...]
    train_mm: float
    test_mm: float
    train_failures: int
    test_failures: int
    evaluations: int
    start_train_mm: float


class GainsObjective:
    """Mean score over the seeds of the config `base` with `keys` set to the values, the runs on
    `pool`; evaluations are remembered (Nelder-Mead revisits points)."""

    def __init__(self, base: Config, keys: Sequence[str], seeds: Sequence[int], pool,
                 objective: str = "measured", on_evaluation: Callable[[], None] | None = None,
                 calibration: Calibration | None = None):
        self.base, self.keys, self.seeds, self.pool = base, tuple(keys), tuple(seeds), pool
        self.calibration = calibration
        self.objective = objective
        self.on_evaluation = on_evaluation or (lambda: None)
        self.cache: dict[tuple[float, ...], tuple[float, int]] = {}

    def config(self, values: Sequence[float], seed: int | None = None) -> Config:
        from core.config import apply_overrides, validate

        data: dict = {}
        for key, value in zip(self.keys, values):
            _merge(data, _nested(key, float(value)))
        if seed is not None:
            data["run"] = {"seed": int(seed)}
        cfg = apply_overrides(self.base, data, "tune")
        validate(cfg)
        return cfg

    def evaluate(self, values: Sequence[float], seeds: Sequence[int] | None = None
                 ) -> tuple[float, int]:
        """(mean score [mm], failed runs) of `values` on `seeds` (the training seeds if None)."""
        values = tuple(round(float(v), 6) for v in values)
        seeds = tuple(seeds if seeds is not None else self.seeds)
        memo = (values, seeds)
        if memo in self.cache:
            return self.cache[memo]
        jobs = [RunJob(self.config(values, s), None, True, calibration=self.calibration)
                for s in seeds]
        scores, failed = [], 0
        for _, row in self.pool.map_completed(run_job, jobs):
            if isinstance(row, Exception):
                raise row
            score = score_row(row, self.objective)
            failed += score == FAILURE_PENALTY_MM
            scores.append(score)
        out = (sum(scores) / len(scores), failed)
        self.cache[memo] = out
        self.on_evaluation()
        return out


def tune_gains(base: Config, controller: str, train_seeds: Sequence[int],
               test_seeds: Sequence[int], pool, budget: int = 60, objective: str = "measured",
               on_evaluation: Callable[[], None] | None = None,
               calibration: Calibration | None = None) -> TuneResult:
    """Nelder-Mead on the log-gains of `controller`'s TUNABLES from the config's own values,
    at most `budget` evaluations (each one run per training seed, through `calibration` if
    given); the best on the held-out seeds too."""
    import numpy as np
    from scipy.optimize import minimize

    if controller not in TUNABLES:
        raise ConfigError(f"--controller {controller}: no tunable keys known (known: "
                          f"{', '.join(TUNABLES)})")
    if budget < 2:
        raise ConfigError(f"--budget must be at least 2 evaluations, got {budget}")
    # the runs drive the controller being tuned, whatever the base configuration names
    base = dataclasses.replace(base, controller=dataclasses.replace(base.controller,
                                                                    name=controller))
    tunables = TUNABLES[controller]
    keys = tuple(t.key for t in tunables)
    start = tuple(float(_value_at(base, k)) for k in keys)
    low = np.log([t.low for t in tunables])
    high = np.log([t.high for t in tunables])
    x0 = np.clip(np.log(np.maximum(start, 1e-9)), low, high)
    fn = GainsObjective(base, keys, train_seeds, pool, objective, on_evaluation, calibration)
    # a simplex of 0.5 in log (x1.65) around the start: the gains' scale is unknown within
    # a factor of a few, and a smaller one stalls on the runs' seed-to-seed noise
    simplex = np.vstack([x0] + [np.clip(x0 + 0.5 * np.eye(len(x0))[i], low, high)
                                for i in range(len(x0))])

    def f(x):
        return fn.evaluate(np.exp(x))[0]

    res = minimize(f, x0, method="Nelder-Mead", bounds=list(zip(low, high)),
                   options={"maxfev": budget, "initial_simplex": simplex, "xatol": 0.01,
                            "fatol": 0.005})
    best = tuple(round(float(v), 6) for v in np.exp(res.x))
    start_train = fn.evaluate(start)[0]
    if start_train < fn.evaluate(best)[0]:  # never worse than where it began
        best = tuple(round(v, 6) for v in start)
    train_mm, train_failed = fn.evaluate(best)
    test_mm, test_failed = fn.evaluate(best, test_seeds)
    return TuneResult(controller, keys, start, best, train_mm, test_mm, train_failed,
                      test_failed, len(fn.cache), start_train)


def _value_at(cfg: Config, key: str) -> Any:
    obj: Any = cfg
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def tuned_toml(result: TuneResult, header: Sequence[str] = ()) -> str:
    """A TOML snippet with the controller's name and the tuned keys, usable with --config."""
    tables: dict[str, list[str]] = {"controller": [f"name = {json.dumps(result.controller)}"]}
    for key, value in zip(result.keys, result.best):
        table, _, name = key.rpartition(".")
        tables.setdefault(table, []).append(f"{name} = {value!r}")
    lines = [f"# {h}" for h in header]
    for table, entries in tables.items():
        lines += [f"[{table}]", *entries, ""]
    return "\n".join(lines)
