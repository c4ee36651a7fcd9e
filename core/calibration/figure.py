"""The calibration figure: p over curvature per speed, as a PNG (matplotlib is imported only
when a figure is drawn, so nothing else pays for it)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..files import atomic_write
from ..vehicle import p_from_curvature
from .model import PCHIP_VARIANT, Calibration


def plot_calibration(cal: Calibration, png_path: str | Path, samples: int = 400) -> Path:
    """PNG of p over curvature: table points with error bars, and per speed the Hermite curve
    (what the controller uses) beside the cubic spline and the polynomial regression (the paper's
    alternatives, shown for their overshoot), and eq. (9) with the geometric gauge (and the
    fitted effective gauge)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # lazy: core stays light
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 6.0), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    colours = ["tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown"]
    k_all = np.concatenate([c.kappas for c in cal.curves])
    k_lo, k_hi = float(k_all.min()), float(k_all.max())
    for n, c in enumerate(cal.curves):
        col = colours[n % len(colours)]
        v_cm = c.speed_mps * 100.0
        grid = np.linspace(*c.kappa_range, samples)
        ax.plot(grid, c.p_of_kappa(grid), "-", color=col, lw=1.8,
                label=f"{v_cm:.0f} cm/s Hermite (PCHIP)")
        ax.plot(grid, c.spline_p_of_kappa(grid), "--", color=col, lw=1.0, alpha=0.8,
                label=f"{v_cm:.0f} cm/s cubic spline (not-a-knot)")
        ax.plot(grid, c.polynomial_p_of_kappa(grid), ":", color=col, lw=1.3, alpha=0.9,
                label=f"{v_cm:.0f} cm/s polynomial regression, degree {c.polynomial_degree()}")
        ax.errorbar(c.kappas, c.ps, xerr=[q.sigma_kappa for q in c.points], fmt="o", ms=4,
                    color=col, capsize=3, label=f"{v_cm:.0f} cm/s table points")
        drives = cal.drives_at(c.speed_mps)
        if drives:
            ax.plot([d.kappa_1pm for d in drives], [d.p for d in drives], "x", ms=4, color=col,
                    alpha=0.5)
    gauge = cal.vehicle.get("track_gauge_m")
    grid = np.linspace(k_lo, k_hi, samples)
    if isinstance(gauge, (int, float)) and gauge > 0:
        ok = np.abs(grid * gauge) < 1.9
        ax.plot(grid[ok], p_from_curvature(grid[ok], gauge), "-", color="black", lw=0.6,
                label=f"eq. (9), geometric gauge {gauge:.3f} m")
    b_eff = cal.curves[-1].effective_gauge_m()
    if math.isfinite(b_eff) and b_eff > 0:
        ok = np.abs(grid * b_eff) < 1.9
        ax.plot(grid[ok], p_from_curvature(grid[ok], b_eff), "-.", color="grey", lw=1.0,
                label=f"eq. (9), fitted gauge {b_eff:.3f} m "
                      f"({cal.curves[-1].speed_mps * 100:.0f} cm/s)")
    ax.axhline(100.0, color="0.85", lw=0.8, zorder=0)
    ax.axvline(0.0, color="0.85", lw=0.8, zorder=0)
    ax.set_xlabel("curvature kappa [1/m] (positive left)")
    ax.set_ylabel("steering parameter p [%]")
    ax.set_title(f"Calibration '{cal.name}' ({cal.created_utc})\n"
                 f"Hermite = {PCHIP_VARIANT}", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    out = Path(png_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(out, lambda fh: fig.savefig(fh, format="png"))
