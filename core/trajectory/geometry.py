"""The interface both geometry backends implement (`Geometry`), and what they share: the segment
kinds, the error type, the Gauss-Legendre nodes and the curvature treated as zero.

Frame and signs: x = Easting, y = Northing, heading counter-clockwise from +x and continuous
along the path (not wrapped, so the oval runs from 0 to 2 pi); curvature is positive to the LEFT
of the direction of travel. Stations s are arc lengths in metres from the start point.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..interfaces import ConfigError
from ..limits import env_limit

SEGMENT_TYPES = ("straight", "clothoid", "circle")
KAPPA_ZERO_1PM = 1e-12  # a curvature below this is a straight line (no division by it)
# The longest path by default: its 5 mm projection samples and the checks along it take about
# 75 MiB a km, so a longer one is refused before it is sampled (a real road is a few km);
# the environment variable raises it.
MAX_PATH_LENGTH_M = 10_000.0
MAX_PATH_ENV = "DOZER_TUI_MAX_PATH_KM"

# 24-point Gauss-Legendre nodes and weights on [0, 1] (clothoid coordinates, spline arc lengths).
_t, _w = np.polynomial.legendre.leggauss(24)
GL_T = (_t + 1.0) / 2.0
GL_W = _w / 2.0
del _t, _w


class TrajectoryError(ConfigError):
    """A trajectory name, point file or value is wrong; the message names the file, line or value.

    A ConfigError (hence a DozerError): bad input, so the CLI exits with status 2."""


def max_path_length_m() -> float:
    """The longest path [m]: MAX_PATH_ENV [km] when set to a positive number, else
    MAX_PATH_LENGTH_M."""
    km = env_limit(MAX_PATH_ENV, MAX_PATH_LENGTH_M / 1e3, float, TrajectoryError, unit="km")
    return km * 1e3


def path_length_limit_text() -> str:
    """The limit as a phrase for a message, with the way to raise it."""
    return (f"the {max_path_length_m() / 1e3:g} km a trajectory may have "
            f"(set {MAX_PATH_ENV} to raise it)")


def check_path_length(length_m: float, where: str) -> None:
    """TrajectoryError naming `where` (a file, a file and line) when a path of length_m [m] is
    longer than max_path_length_m() or not finite."""
    if not length_m <= max_path_length_m():
        raise TrajectoryError(f"{where}: a path of {length_m / 1e3:.6g} km is longer than "
                              f"{path_length_limit_text()}")


class Geometry(Protocol):
    """A smooth plane curve in its station s, 0 <= s <= length. `Trajectory` wraps or clamps s
    before it asks; arrays are 1-D float arrays of stations."""

    length: float  # [m]
    end_pose: tuple[float, float, float, float]  # x, y, heading, curvature at s = length

    def eval(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """x, y, heading, curvature at the stations [m, m, rad, 1/m]."""

    def dkappa(self, s: np.ndarray) -> np.ndarray:
        """d curvature / ds at the stations [1/m^2]."""

    def labels(self, s: np.ndarray) -> np.ndarray:
        """The segment kind (one of SEGMENT_TYPES, as str objects) at the stations."""

    def kappa_label(self, s: float) -> tuple[float, str]:
        """Curvature [1/m] and segment kind at one station: the control loop's scalar call."""

    def segment_table(self) -> list[dict]:
        """One row per segment: kind, start_m, length_m, kappa_start, kappa_end."""

    def max_abs_kappa(self) -> float:
        """The largest |curvature| [1/m] anywhere on the curve."""

    def translated(self, de_m: float, dn_m: float) -> Geometry:
        """The same curve moved by (de_m, dn_m) [m] (a run's local frame)."""
