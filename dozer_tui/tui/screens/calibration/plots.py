"""What the Calibration screen draws: the p(kappa) curves of a calibration, the floor, and the
circle fitted to a drive (as `widgets.plot.Series`)."""

from __future__ import annotations

import math

from core.calibration import Calibration, DriveResult
from core.config import LabConfig
from core.palette import OKABE_ITO, OTHER_SEGMENT_COLOUR

from ...widgets.plot import Series

# per speed (pchip and points, spline): Okabe and Ito's colour-blind safe colours, a dark and a
# light one of a hue, so that no two curves share a colour up to four speeds (the plan's usual
# two); the glyphs differ too (line, dots, crosses), so that the two curves read apart in grey
SPEED_COLOURS = tuple((OKABE_ITO[a], OKABE_ITO[b]) for a, b in (
    ("blue", "sky blue"), ("vermillion", "orange"), ("bluish green", "yellow"))) + (
    (OKABE_ITO["reddish purple"], OTHER_SEGMENT_COLOUR),)


def curve_series(cal: Calibration, samples: int = 120) -> list[Series]:
    """Points, PCHIP and spline of every speed table (values from core.calibration): each curve
    its own colour (SPEED_COLOURS); the PCHIP a line, the spline dots, the points crosses.
    Labels are short and name the speed's unit, so that the legend's entries stay whole on the
    lines above the plot at 80 columns."""
    out = []
    for i, c in enumerate(cal.curves):
        pchip_colour, spline_colour = SPEED_COLOURS[i % len(SPEED_COLOURS)]
        k0, k1 = c.kappa_range
        grid = [k0 + (k1 - k0) * j / (samples - 1) for j in range(samples)]
        v = f"{c.speed_mps * 100:.0f}cm/s"
        out.append(Series(grid, [float(p) for p in c.p_of_kappa(grid)], f"{v} pchip",
                          pchip_colour, "line"))
        spline = [float(p) for p in c.spline_p_of_kappa(grid)]
        out.append(Series(grid[::3], spline[::3], f"{v} spline", spline_colour, "scatter",
                          marker="dot"))
        out.append(Series([float(k) for k in c.kappas], [float(p) for p in c.ps], f"{v} pts",
                          pchip_colour, "marker"))
    return out


def floor_series(lab: LabConfig) -> Series:
    e0, e1 = lab.floor_min_e_m, lab.floor_max_e_m
    n0, n1 = lab.floor_min_n_m, lab.floor_max_n_m
    return Series([e0, e1, e1, e0, e0], [n0, n0, n1, n1, n0], "floor", "white", "line")


def floor_extent(lab: LabConfig, margin_m: float = 0.5) -> tuple[float, ...]:
    """The lab floor plus a margin, (E min, E max, N min, N max) [m]: the drive plot's
    extent, so that the floor, not the data, sets its scale."""
    return (lab.floor_min_e_m - margin_m, lab.floor_max_e_m + margin_m,
            lab.floor_min_n_m - margin_m, lab.floor_max_n_m + margin_m)


def fitted_circle(result: DriveResult, samples: int = 90) -> Series | None:
    if result.centre_e_m is None or result.centre_n_m is None or not result.radius_prism_m:
        return None
    r, ce, cn = result.radius_prism_m, result.centre_e_m, result.centre_n_m
    angles = [2 * math.pi * j / samples for j in range(samples + 1)]
    return Series([ce + r * math.cos(a) for a in angles], [cn + r * math.sin(a) for a in angles],
                  "fitted circle", "green", "line")
