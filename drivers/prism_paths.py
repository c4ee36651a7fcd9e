"""Scripted prism paths for the emulators: callables `prism_at(t_s) -> (e, n, h)` in grid metres.

`circle_path`, `line_path` and `static_point` are pure functions of time; `hold_until_locked`
keeps a path at its start until a total-station emulator first locks on.
"""

from __future__ import annotations

import math
from collections.abc import Callable

PrismPath = Callable[[float], tuple]


def circle_path(center_e_m: float = 6.0, center_n_m: float = 0.0, radius_m: float = 2.0,
                speed_mps: float = 0.3, h_m: float = 0.0) -> PrismPath:
    """Counter-clockwise circle at `speed_mps`, starting east of the centre at t = 0."""
    w = speed_mps / radius_m

    def prism_at(t_s: float) -> tuple[float, float, float]:
        a = w * t_s
        return (center_e_m + radius_m * math.cos(a), center_n_m + radius_m * math.sin(a), h_m)

    return prism_at


def line_path(start_en_m: tuple[float, float] = (5.0, -2.0), end_en_m: tuple[float, float] = (5.0, 2.0),
              speed_mps: float = 0.3, h_m: float = 0.0) -> PrismPath:
    """Back and forth between two points at `speed_mps` (triangle wave)."""
    (e0, n0), (e1, n1) = start_en_m, end_en_m
    length = math.hypot(e1 - e0, n1 - n0)
    period = 2.0 * length / speed_mps

    def prism_at(t_s: float) -> tuple[float, float, float]:
        u = (t_s % period) / period * 2.0
        f = u if u <= 1.0 else 2.0 - u
        return (e0 + f * (e1 - e0), n0 + f * (n1 - n0), h_m)

    return prism_at


def static_point(e_m: float = 6.0, n_m: float = 0.0, h_m: float = 0.0) -> PrismPath:
    return lambda t_s: (e_m, n_m, h_m)



def scripted_path(name: str) -> PrismPath:
    """`circle` or `line` with their default geometry (the emulators' command-line choice)."""
    if name == "circle":
        return circle_path()
    if name == "line":
        return line_path()
    raise ValueError(f"unknown path {name!r}; use circle or line")


def hold_until_locked(emu, path: PrismPath) -> PrismPath:
    """The scripted prism stands at its start until `emu.status` first reads 1 (locked), as the
    dozer does in the lab while the operator acquires it; then it moves along `path` from t = 0."""
    started: list[float] = []

    def prism_at(t_s: float) -> tuple:
        if not started and emu.status == 1:
            started.append(t_s)
        return path(t_s - started[0] if started else 0.0)

    return prism_at
