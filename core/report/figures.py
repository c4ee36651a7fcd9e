"""The report's figures as PNG (matplotlib's Agg canvas, imported only when a figure is drawn):
Figure 8 (deviation along the track per lap), Figure 9 (raw against Kalman-filtered prism), the
track coloured by deviation, and the deviation histograms per segment. One column per session."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..analysis import SEGMENT_TYPES
from ..files import atomic_write
from ..palette import segment_colour
from .data import ReportSession, lap_mask, measurement_laps

FIG9_HALF_WINDOW_M = 0.5  # the zoomed stretch: +-0.5 m of track around a curve entry


def _figure(width_in: float, height_in: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # lazy: core stays light
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> Path:
    return atomic_write(path, lambda fh: fig.savefig(fh, format="png"))


def _no_data(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9,
            wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _dev_limit_mm(sessions: list[ReportSession], percentile: float = 100.0) -> float:
    """A symmetric limit [mm] that holds `percentile` % of the counted deviations of every
    session (100: all of them)."""
    top = 1.0
    for rs in sessions:
        dev, laps = rs.column("lat_dev_mm"), rs.column("lap")
        if dev is None or laps is None:
            continue
        keep = rs.counted_rows() & np.isfinite(dev)
        if keep.any():
            top = max(top, float(np.percentile(np.abs(dev[keep]), percentile)))
    return math.ceil(top * 1.1)


def clip_note(ax, count: int, lim_mm: float) -> None:
    """A legend entry (no mark) counting the `count` values beyond +-lim_mm that the axis
    clips, the same on every plot so that a cut outlier is never silent."""
    if count:
        ax.plot([], [], " ", label=f"{count} clipped beyond +-{lim_mm:g} mm")


def _segment_runs(station, dev, segment):
    """Pieces of one lap to draw as lines: split where the segment changes or the station
    jumps back (the lap's wrap)."""
    cut = np.flatnonzero((segment[1:] != segment[:-1]) | (np.diff(station) < 0)) + 1
    for lo, hi in zip(np.r_[0, cut], np.r_[cut, len(station)]):
        if hi > lo:
            yield segment[lo], station[lo:hi], dev[lo:hi]


def figure_8(sessions: list[ReportSession], path: Path) -> Path:
    """Lateral deviation against station, one row per counted lap, coloured by segment type."""
    rows = max(len(rs.counted_laps()) for rs in sessions) or 1
    cols = len(sessions)
    fig = _figure(5.5 * cols, 1.9 * rows + 0.9)
    lim = _dev_limit_mm(sessions, 99.5)  # a single spike would flatten every trace
    for c, rs in enumerate(sessions):
        laps = rs.counted_laps()
        for r in range(rows):
            ax = fig.add_subplot(rows, cols, r * cols + c + 1)
            if r >= len(laps):
                ax.set_axis_off()
                continue
            lap = laps[r]
            m = lap_mask(rs, lap)
            station, dev = rs.column("station_m"), rs.column("lat_dev_mm")
            seg = rs.column("segment")
            if station is None or dev is None or seg is None or not m.any():
                _no_data(ax, f"lap {lap}: no samples")
                continue
            drawn = set()
            for kind, s, d in _segment_runs(station[m], np.clip(dev[m], -lim, lim), seg[m]):
                ax.plot(s, d, "-", lw=0.9, color=segment_colour(kind),
                        label=kind if kind not in drawn else None)
                drawn.add(kind)
            clipped = int(np.count_nonzero(np.abs(dev[m]) > lim))
            clip_note(ax, clipped, lim)
            ax.axhline(0.0, color="0.6", lw=0.6)
            ax.set_ylim(-lim * 1.02, lim * 1.02)
            ax.grid(True, alpha=0.3)
            ax.set_ylabel(f"lap {lap}\ndeviation [mm]", fontsize=8)
            if r == 0:
                ax.set_title(f"{rs.name}\n{rs.label}", fontsize=9)
            if r == 0 or clipped:
                ax.legend(fontsize=7, loc="upper right", ncol=4)
            if r == len(laps) - 1:
                ax.set_xlabel("station [m]")
    fig.suptitle("Figure 8: lateral deviation of the guided point along the track", fontsize=10)
    return _save(fig, path)


def _fig9_window(rs: ReportSession, lap: int) -> tuple[float, float]:
    """Station range of the zoomed stretch: around the first circle entry of the lap (or the
    middle of the lap)."""
    m = lap_mask(rs, lap)
    station, seg = rs.column("station_m")[m], rs.column("segment")[m]
    entry = np.flatnonzero((seg[1:] == "circle") & (seg[:-1] != "circle"))
    centre = float(station[entry[0] + 1]) if entry.size else float(np.median(station))
    return centre - FIG9_HALF_WINDOW_M, centre + FIG9_HALF_WINDOW_M


def _offsets_mm(rs: ReportSession, e, n) -> tuple[np.ndarray, np.ndarray]:
    """(station, offset from the reference line [mm]) of points along the track, in order."""
    st, off = np.full(len(e), np.nan), np.full(len(e), np.nan)
    near = None
    for i, (x, y) in enumerate(zip(e, n)):
        if not (math.isfinite(x) and math.isfinite(y)):
            continue
        p = rs.trajectory.project(float(x), float(y), near)
        near = p.station_m
        st[i], off[i] = p.station_m, p.lat_dev_m * 1000.0
    return st, off


def figure_9(rs: ReportSession, path: Path) -> Path:
    """Raw against Kalman-filtered prism on a zoomed stretch: the map, and the offset from the
    reference line against station."""
    fig = _figure(11.0, 4.6)
    ax_map = fig.add_subplot(1, 2, 1)
    ax_off = fig.add_subplot(1, 2, 2)
    meas = rs.session.measurements
    laps = rs.counted_laps()
    have = ("filt_prism_e_m" in meas and "e_m" in meas
            and np.isfinite(meas["filt_prism_e_m"]).any())
    if not have or not laps or rs.column("station_m") is None:
        why = ("no filtered prism recorded (a run without the Kalman filter, or a session "
               "written before schema 2)" if not have else "no samples")
        _no_data(ax_map, why)
        _no_data(ax_off, why)
        fig.suptitle(f"Figure 9: raw against Kalman-filtered track ({rs.name})", fontsize=10)
        return _save(fig, path)
    lap = laps[0]
    lo, hi = _fig9_window(rs, lap)
    in_lap = measurement_laps(rs) == lap
    e, n = meas["e_m"][in_lap], meas["n_m"][in_lap]
    fe, fn = meas["filt_prism_e_m"][in_lap], meas["filt_prism_n_m"][in_lap]
    if rs.trajectory is not None:
        s_raw, off_raw = _offsets_mm(rs, e, n)
        s_flt, off_flt = _offsets_mm(rs, fe, fn)
        keep = (s_raw >= lo) & (s_raw <= hi)
        ref = rs.trajectory.points(0.01)
        rkeep = (ref["s_m"] >= lo) & (ref["s_m"] <= hi)
        ax_map.plot(ref["e_m"][rkeep], ref["n_m"][rkeep], "-", color="0.6", lw=1.0,
                    label="reference")
        ax_off.plot(s_raw[keep], off_raw[keep], ".", ms=4, color="tab:orange",
                    label="raw (measured prism)")
        ax_off.plot(s_flt[keep], off_flt[keep], "-", lw=1.4, color="tab:blue",
                    label="Kalman-filtered prism")
        ax_off.axhline(0.0, color="0.6", lw=0.8)
        ax_off.set_xlabel("station [m]")
        ax_off.set_ylabel("offset from the reference line [mm] (+ left)")
        ax_off.grid(True, alpha=0.3)
        ax_off.legend(fontsize=8)
        ax_off.set_title(f"lap {lap}, stations {lo:.2f} to {hi:.2f} m", fontsize=9)
    else:
        m = lap_mask(rs, lap)
        t0, t1 = rs.column("t_s")[m][[0, -1]]
        t = meas["t_meas_s"][in_lap]
        mid = (t0 + t1) / 2
        keep = np.abs(t - mid) <= (t1 - t0) / 20
        _no_data(ax_off, "no trajectory.csv in the session: offsets not computed")
    ax_map.plot(e[keep], n[keep], ".", ms=4, color="tab:orange", label="raw (measured prism)")
    ax_map.plot(fe[keep], fn[keep], "-", lw=1.4, color="tab:blue", label="Kalman-filtered prism")
    ax_map.set_aspect("equal", adjustable="datalim")
    ax_map.set_xlabel("Easting [m]")
    ax_map.set_ylabel("Northing [m]")
    ax_map.grid(True, alpha=0.3)
    ax_map.legend(fontsize=8)
    ax_map.set_title("the stretch on the floor", fontsize=9)
    fig.suptitle(f"Figure 9: raw against Kalman-filtered track ({rs.name})", fontsize=10)
    return _save(fig, path)


def track_map(sessions: list[ReportSession], path: Path) -> Path:
    """The measured prism of the counted laps over the reference, coloured by deviation."""
    cols = len(sessions)
    fig = _figure(5.2 * cols + 0.8, 4.8)
    lim = _dev_limit_mm(sessions, 99.0)  # the rare outlier saturates instead of paling the rest
    axes = [fig.add_subplot(1, cols, c + 1) for c in range(cols)]
    points = None
    for ax, rs in zip(axes, sessions):
        if rs.trajectory is not None:
            ref = rs.trajectory.points(0.02)
            ax.plot(ref["e_m"], ref["n_m"], "-", color="0.8", lw=0.8, zorder=0)
        e, n, dev, laps = (rs.column(k) for k in ("meas_e_m", "meas_n_m", "lat_dev_mm", "lap"))
        if e is None or dev is None or laps is None:
            _no_data(ax, "no samples")
            continue
        keep = rs.counted_rows() & np.isfinite(dev)
        points = ax.scatter(e[keep], n[keep], c=dev[keep], s=7, cmap="RdBu_r", vmin=-lim,
                            vmax=lim, linewidths=0)
        saturated = int(np.count_nonzero(np.abs(dev[keep]) > lim))
        if saturated:  # drawn in the end colours of the bar
            clip_note(ax, saturated, lim)
            ax.legend(fontsize=7, loc="best")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("Easting [m]")
        ax.set_ylabel("Northing [m]")
        ax.grid(True, alpha=0.3)
        ax.set_title(f"{rs.name}\n{rs.label}, laps {_laps_text(rs.counted_laps())}", fontsize=9)
    if points is not None:
        fig.colorbar(points, ax=axes, label="lateral deviation [mm] (+ left)", shrink=0.85,
                     extend="both")
    fig.suptitle("The track coloured by lateral deviation", fontsize=10)
    return _save(fig, path)


def _laps_text(laps: list[int]) -> str:
    return ", ".join(str(x) for x in laps) or "none"


def histograms(sessions: list[ReportSession], path: Path) -> Path:
    """Histogram of the counted deviations per segment type (columns), one row per session."""
    rows = len(sessions)
    fig = _figure(10.5, 2.6 * rows + 0.7)
    lim = _dev_limit_mm(sessions, 99.5)  # the bins for the bulk; outliers counted in the legend
    edges = np.linspace(-lim, lim, 41)
    for r, rs in enumerate(sessions):
        dev, laps, seg = rs.column("lat_dev_mm"), rs.column("lap"), rs.column("segment")
        cells = (rs.summary.get("rms_mm") or {}).get("all") or {}
        for c, kind in enumerate(SEGMENT_TYPES):
            ax = fig.add_subplot(rows, len(SEGMENT_TYPES), r * len(SEGMENT_TYPES) + c + 1)
            if dev is None or laps is None or seg is None:
                _no_data(ax, "no samples")
                continue
            keep = rs.counted_rows() & np.isfinite(dev) & (seg == kind)
            ax.hist(dev[keep], bins=edges, color=segment_colour(kind), alpha=0.85)
            rms = cells.get(kind)
            rms_text = f"RMS {rms:.2f} mm" if rms is not None else "RMS -"
            beyond = int(np.sum(np.abs(dev[keep]) > lim))  # outside the bins: left out
            if beyond:
                clip_note(ax, beyond, lim)
                ax.legend(fontsize=7, loc="upper right")
            title = f"{kind}: {rms_text}, n = {int(keep.sum())}"
            if c == 0 and rows > 1:  # which session the row is
                title = f"{rs.name}\n{title}"
            ax.set_title(title, fontsize=9)
            ax.set_xlim(-lim, lim)
            ax.grid(True, alpha=0.3)
            if r == rows - 1:
                ax.set_xlabel("lateral deviation [mm]")
            if c == 0:
                ax.set_ylabel("samples [count]", fontsize=8)
    fig.suptitle(f"Lateral deviation of the {sessions[0].guided_point} per segment type "
                 f"(laps that count)", fontsize=10)
    return _save(fig, path)
