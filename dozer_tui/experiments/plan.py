"""What a sweep runs: the swept parameters (`KEY=V1,V2,...`, `KEY=START:STOP:STEP`), the seeds and
profiles, and the plan that turns them into one validated config per run.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.config import Config, build_config, overrides_at, value_at
from core.files import reading
from core.interfaces import ConfigError
from core.limits import env_limit

# Names that stand for several config keys set to one value. The anticipation distance is the
# prism offset the software assumes (vehicle) and the one the simulated dozer carries (plant).
ALIASES: dict[str, tuple[str, ...]] = {
    "prism_offset_m": ("vehicle.prism_offset_m", "plant.prism_offset_m"),
}


# Set by the sweep itself, never by --param.
RESERVED_KEYS = ("run.seed", "run.sim_profile")


# The sizes a sweep may take, each checked before anything is built, each raised by its
# environment variable (docs/cluster.md).
LIMITS = {"runs": ("DOZER_TUI_MAX_RUNS", 100_000),
          "values": ("DOZER_TUI_MAX_VALUES", 10_000),
          "seeds": ("DOZER_TUI_MAX_SEEDS", 100_000)}


def limit(what: str) -> int:
    """The bound on `what` (runs in a grid, values per parameter, seeds): its environment
    variable if set to a whole number >= 1, else the default."""
    env, default = LIMITS[what]
    return env_limit(env, default, int)


def _over_limit(what: str, count: int, where: str) -> ConfigError:
    env, _ = LIMITS[what]
    return ConfigError(f"{where}: {count} {what}, more than the limit of {limit(what)} "
                       f"(set {env} to raise it)")


@dataclass(frozen=True)
class SweepParam:
    """One swept quantity: its column name, the config keys (TOML paths) it sets, its values."""

    name: str
    keys: tuple[str, ...]
    values: tuple[Any, ...]


def _default_at(key: str) -> Any:
    """The default value at TOML path `key` (ConfigError naming it if there is no such key)."""
    try:
        return value_at(Config(), key)
    except ConfigError as exc:
        raise ConfigError(f"--param: {exc}") from None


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
        n = int(math.floor((stop - start) / step + 1e-9)) + 1 if (stop - start) / step < 1e15 \
            else 10 ** 15  # counted before any value is built
        if n > limit("values"):
            raise _over_limit("values", n, f"--param {lhs}={rhs}")
        values = [round(start + i * step, 10) for i in range(n)]
        if isinstance(proto, int):
            if any(v != int(v) for v in values):
                raise ConfigError(f"--param {lhs}: whole numbers only, got range '{rhs}'")
            values = [int(v) for v in values]
    else:
        texts = [v for v in rhs.split(",") if v.strip()]
        if len(texts) > limit("values"):
            raise _over_limit("values", len(texts), f"--param {lhs}")
        values = [_parse_value(v, proto, lhs) for v in texts]
    if not values:
        raise ConfigError(f"--param {lhs}: no values")
    if len(set(values)) != len(values):
        raise ConfigError(f"--param {lhs}: a value is given twice")
    name = lhs if lhs in ALIASES or len(keys) == 1 else "+".join(keys)
    return SweepParam(name, tuple(keys), tuple(values))


def parse_seeds(text: str) -> list[int]:
    """`1-20`, `3`, `1,4,7-9` -> the seeds in order, each once (at most limit("seeds"), counted
    before any is listed; linear time). ConfigError if bad."""
    ranges: list[tuple[int, int]] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if not part:
                continue
            lo, dash, hi = part.partition("-")
            first, last = int(lo), int(hi) if dash else int(lo)
            if last < first or first < 0:
                raise ValueError
            ranges.append((first, last))
    except ValueError:
        raise ConfigError(f"--seeds '{text}': expected e.g. 1-20 or 1,4,7-9 "
                          "(whole numbers from 0)") from None
    count = sum(last - first + 1 for first, last in ranges)
    if count > limit("seeds"):
        raise _over_limit("seeds", count, f"--seeds {text}")
    seen: set[int] = set()
    seeds: list[int] = []
    for first, last in ranges:
        for s in range(first, last + 1):
            if s not in seen:
                seen.add(s)
                seeds.append(s)
    if not seeds:
        raise ConfigError(f"--seeds '{text}': no seeds")
    return seeds


def parse_profiles(text: str) -> list[str]:
    return [p.strip() for p in text.split(",") if p.strip()]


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
    calibrated: bool = False  # the runs go through a calibration: its settings layer applies

    def count(self) -> int:
        """The number of runs (counted, nothing built)."""
        return math.prod(len(p.values) for p in self.params) * len(self.seeds) * len(self.profiles)

    def check_size(self) -> None:
        """ConfigError if the grid has more runs than limit("runs")."""
        if self.count() > limit("runs"):
            raise _over_limit("runs", self.count(), "sweep: the grid")

    def _combos(self) -> Iterator[tuple[tuple[str, Any], ...]]:
        for vals in itertools.product(*(p.values for p in self.params)):
            yield tuple(zip((p.name for p in self.params), vals))

    def specs(self) -> Iterator[RunSpec]:
        """Every run, in order, one at a time."""
        for profile in self.profiles:
            for values in self._combos():
                for seed in self.seeds:
                    yield RunSpec(values, seed, profile)

    def overrides(self, values: Iterable[tuple[str, Any]]) -> dict:
        by_name = {p.name: p for p in self.params}
        return overrides_at({key: value for name, value in values for key in by_name[name].keys},
                            into=self.base)

    @functools.cached_property
    def combo_configs(self) -> dict[tuple, Config]:
        """The config of each parameter combination and profile, (values, profile) -> Config,
        each built and validated once (the first call; the grid's size checked first):
        ConfigError naming the parameter values and the key before any run starts."""
        self.check_size()
        built: dict[tuple, Config] = {}
        for profile in self.profiles:
            for values in self._combos():
                try:
                    built[values, profile] = build_config(
                        profile=profile, config_file=self.config_file,
                        overrides=self.overrides(values), calibrated=self.calibrated)
                except ConfigError as exc:
                    where = ", ".join(f"{n}={cell_text(v)}" for n, v in values)
                    raise ConfigError(f"{where or 'the base settings'} (profile {profile}): "
                                      f"{exc}") from None
        return built

    def config(self, spec: RunSpec) -> Config:
        """The config of one run: its combination's, with its seed."""
        cfg = self.combo_configs[spec.values, spec.profile]
        return dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, seed=spec.seed))

    def fingerprint(self) -> dict:
        """What defines the runs, and must match for a sweep folder to be resumed: the base
        settings (every run option), the parameters with their keys and values, the seeds and
        profiles, and the content digests (sha256) of the config file and of every trajectory
        file the runs read."""
        trajectories = sorted({cfg.run.trajectory for cfg in self.combo_configs.values()})
        return {"base": self.base, "config_file": self.config_file,
                **({"calibrated": True} if self.calibrated else {}),
                "config_sha256": file_digest(self.config_file),
                "params": [p.name for p in self.params],
                "keys": {p.name: list(p.keys) for p in self.params},
                "values": {p.name: [cell_text(v) for v in p.values] for p in self.params},
                "seeds": list(self.seeds), "profiles": list(self.profiles),
                "trajectory_sha256": {t: file_digest(t) for t in trajectories
                                      if Path(t).is_file()}}


def file_digest(path: str | None) -> str | None:
    """The sha256 of a file's content (hex), None without one."""
    if not path:
        return None
    digest = hashlib.sha256()
    with reading(path, "file", ConfigError), open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
