"""Limits a lab user may raise through the environment (path length, sweep sizes, pool jobs):
one reader, one message for a value that is no limit."""

from __future__ import annotations

import math
import os
from typing import TypeVar

from .interfaces import ConfigError

Number = TypeVar("Number", int, float)


def env_limit(name: str, default: Number, cast: type[Number], error: type[Exception] = ConfigError,
              unit: str = "") -> Number:
    """The limit in environment variable `name`, read as `cast` (int: a whole number >= 1;
    float: a finite number > 0, in `unit`), or `default` when it is unset or blank; `error`
    naming the variable and its value when it is set to anything else."""
    text = os.environ.get(name, "").strip()
    if not text:
        return default
    try:
        value = cast(text)
    except ValueError:
        value = None
    if value is None or not 0 < value < math.inf:
        expected = "a whole number of at least 1" if cast is int else "a positive number"
        raise error(f"{name}={text!r}: expected {expected}{f' of {unit}' if unit else ''}")
    return value
