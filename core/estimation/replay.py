"""The Kalman filter run again over a recorded session (`replay`), its innovations' statistics
(`innovation_stats`), its error against the simulator's truth (`truth_errors`) and the files
(`write_replay`).

With the run's own settings the replay gives the filter the same calls with the same numbers in
the same order as the run did (core.estimation.recording), so its states are the run's to the
last bit; a test checks it.

NIS: the innovation nu = z - h(x) of a position against the filter's prediction at its epoch,
normalised by its covariance S = H P H' + R: d2 = nu' S^-1 nu, chi-square with 2 degrees of
freedom (mean 2) when the filter's noise is right.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..files import atomic_write_text, dumps_json
from ..kalman import DozerFilter
from ..session.schema import format_value
from .recording import COMMAND

if TYPE_CHECKING:
    from ..config import FilterConfig
    from .recording import Recording

WARMUP_UPDATES = 10  # the first updates after the start (its assumed uncertainty) are left out
# the 95 % band of a chi-square with 2 degrees of freedom: cdf(x) = 1 - exp(-x / 2)
NIS_BAND = (-2.0 * math.log(0.975), -2.0 * math.log(0.025))


@dataclass
class ReplayResult:
    """Per position (arrays in measurements.csv order, local frame): the innovation `nu_e`,
    `nu_n` [m], its covariance `s_ee`, `s_en`, `s_nn` [m^2], `nis`, `accepted` (1/0; the first
    position started the filter: NaN innovation), the filtered prism `filt_e`, `filt_n` at the
    epoch after fusing. Per samples.csv row: the CG pose predicted to the cycle time `pred_e`,
    `pred_n`, `pred_heading`. `gate`: the filter's chi-square gate."""

    recording: Recording
    nu_e: np.ndarray
    nu_n: np.ndarray
    s_ee: np.ndarray
    s_en: np.ndarray
    s_nn: np.ndarray
    nis: np.ndarray
    accepted: np.ndarray
    filt_e: np.ndarray
    filt_n: np.ndarray
    pred_e: np.ndarray
    pred_n: np.ndarray
    pred_heading: np.ndarray
    gate: float
    forced: int

    def scored(self) -> np.ndarray:
        """Indices of the innovations the statistics and the likelihood use: every update after
        the first WARMUP_UPDATES of each segment (a lap session has one, a calibration session
        one per drive)."""
        idx = np.flatnonzero(np.isfinite(self.nis))
        seg = self.recording.segment
        if seg is None or not idx.size or seg[idx[0]] == seg[idx[-1]]:
            return idx[WARMUP_UPDATES:]
        s = seg[idx]
        first = np.flatnonzero(np.concatenate([[True], s[1:] != s[:-1]]))
        rank = np.arange(idx.size) - np.repeat(first, np.diff(np.append(first, idx.size)))
        return idx[rank >= WARMUP_UPDATES]

    def los_components(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """The innovations `idx` and their predicted variances along the line of sight from the
        station (`los`) and across it (`cross`)."""
        rec = self.recording
        e = np.array([rec.measurements[i].e_m for i in idx]) - rec.station_en_m[0]
        n = np.array([rec.measurements[i].n_m for i in idx]) - rec.station_en_m[1]
        dist = np.hypot(e, n)
        ue, un = e / dist, n / dist
        nu_e, nu_n = self.nu_e[idx], self.nu_n[idx]
        see, sen, snn = self.s_ee[idx], self.s_en[idx], self.s_nn[idx]
        return {"los": nu_e * ue + nu_n * un, "cross": -nu_e * un + nu_n * ue,
                "var_los": see * ue * ue + 2 * sen * ue * un + snn * un * un,
                "var_cross": see * un * un - 2 * sen * ue * un + snn * ue * ue}


def replay(rec: Recording, filter_cfg: FilterConfig | None = None, track: bool = True
           ) -> ReplayResult:
    """Run the filter over `rec` (with `filter_cfg` instead of the recording's, if given).
    `track`: also the filtered prism at each epoch and the prediction at each cycle (a fit
    needs only the innovations)."""
    cfg = rec.cfg
    fcfg = filter_cfg if filter_cfg is not None else cfg.filter
    # as Runner.__init__ builds it
    flt = DozerFilter(fcfg, cfg.vehicle.prism_offset_m, rec.kappa_of_p, rec.station_en_m)
    meas = rec.measurements
    segment = rec.segment if rec.segment is not None else np.zeros(len(meas), dtype=int)
    current = 0 if len(meas) else -1  # the segment the filter is in
    last_command = None
    forced = 0
    n_meas, n_rows = len(meas), len(rec.samples["t_s"])
    inno = np.full((n_meas, 6), np.nan)
    accepted = np.zeros(n_meas, dtype=int)
    filt = np.full((n_meas, 2), np.nan)
    pred = np.full((n_rows, 3), np.nan)
    heading = rec.segment_heading_rad[0] if rec.segment_heading_rad else rec.start_heading_rad
    for op in rec.ops:
        if op[0] == COMMAND:
            flt.command(op[1], op[2], op[3])
            last_command = op
            continue
        _, t_s, i0, i1, k = op
        for i in range(i0, i1):
            m = meas[i]
            if segment[i] < 0:
                continue
            if segment[i] != current:  # a calibration drive: the filter starts afresh
                forced += flt.forced
                flt = DozerFilter(fcfg, cfg.vehicle.prism_offset_m, rec.kappa_of_p,
                                  rec.station_en_m)
                if last_command is not None:
                    flt.command(*last_command[1:])
                current = segment[i]
                heading = rec.segment_heading_rad[current]
            if not flt.initialised:
                flt.initialise(m, heading)
                accepted[i] = 1
            else:
                accepted[i] = flt.update(m)
                inno[i] = flt.innovation
            if track:
                filt[i] = flt.prism_of(flt.predict_to(m.t_meas_s))
        if k >= 0 and track:
            pred[k] = flt.predict_to(t_s)
    return ReplayResult(rec, inno[:, 0], inno[:, 1], inno[:, 2], inno[:, 3], inno[:, 4],
                        inno[:, 5], accepted, filt[:, 0], filt[:, 1], pred[:, 0], pred[:, 1],
                        pred[:, 2], float(fcfg.gate_chi2), forced + flt.forced)


def innovation_stats(results: list[ReplayResult]) -> dict:
    """The innovations' statistics over one or more replays (the scored updates): mean NIS of
    the accepted ones (2 expected), the fraction outside the 95 % band NIS_BAND (5 % expected;
    rejected ones count as outside), the RMS along and across the line of sight against the
    filter's predicted RMS there."""
    nis, acc, los, cross, var_los, var_cross = [], [], [], [], [], []
    for r in results:
        idx = r.scored()
        comp = r.los_components(idx)
        nis.append(r.nis[idx])
        acc.append(r.accepted[idx].astype(bool))
        los.append(comp["los"])
        cross.append(comp["cross"])
        var_los.append(comp["var_los"])
        var_cross.append(comp["var_cross"])
    nis_all, acc_all = np.concatenate(nis), np.concatenate(acc)
    if not nis_all.size:
        return {"updates": 0}
    lo, hi = NIS_BAND
    los_a, cross_a = np.concatenate(los)[acc_all], np.concatenate(cross)[acc_all]

    return {
        "updates": int(nis_all.size), "rejected": int((~acc_all).sum()),
        "mean_nis": float(np.mean(nis_all[acc_all])) if acc_all.any() else math.nan,
        "expected_nis": 2.0,
        "outside_95": float(np.mean((nis_all < lo) | (nis_all > hi))),
        "rms_los_mm": _rms_mm(los_a), "rms_cross_mm": _rms_mm(cross_a),
        "predicted_los_mm": 1000.0 * math.sqrt(float(np.mean(np.concatenate(var_los)[acc_all]))),
        "predicted_cross_mm": 1000.0 * math.sqrt(float(np.mean(
            np.concatenate(var_cross)[acc_all]))),
    }


def truth_errors(result: ReplayResult) -> dict | None:
    """In simulation, the estimate against the truth (samples.csv `true_e_m`, `true_n_m`: the
    true prism at the epoch of the cycle's newest position), over the laps the summary counts:
    `epoch`: the filtered prism at that epoch after fusing it; `command`: the prism of the pose
    predicted to the cycle time (what the control law acted on) against the true prism there,
    interpolated between the epochs (a cubic in time: under 1e-5 mm on these paths). Each as RMS
    across and along the path (its direction at the cycle's station) [mm]. None without truth."""
    rec = result.recording
    s = rec.samples
    if "true_e_m" not in s or not np.isfinite(s["true_e_m"]).any():
        return None
    from scipy.interpolate import CubicSpline

    fe, fn = rec.frame.e_m, rec.frame.n_m
    te, tn = s["true_e_m"] - fe, s["true_n_m"] - fn
    newest = np.array([op[3] - 1 for op in rec.ops if op[0] != COMMAND and op[4] >= 0])
    t_epoch = np.array([rec.measurements[i].t_meas_s for i in newest])
    heading = np.asarray(rec.trajectory.pose_at(s["station_m"])[2])
    lap = s["lap"]
    counted = ~np.isin(lap, rec.excluded_laps) & (lap > 0) & np.isfinite(te)
    ok = counted & np.isfinite(result.filt_e[newest])
    # the truth as a function of time: strictly increasing epochs only
    keep = np.concatenate([[True], np.diff(t_epoch) > 0]) & np.isfinite(te)
    if keep.sum() < 4:
        return None
    spline_e, spline_n = CubicSpline(t_epoch[keep], te[keep]), CubicSpline(t_epoch[keep], tn[keep])
    t_s = s["t_s"]
    inside = (t_s >= t_epoch[keep][0]) & (t_s <= t_epoch[keep][-1])
    d = rec.cfg.vehicle.prism_offset_m
    pe = result.pred_e + d * np.cos(result.pred_heading)
    pn = result.pred_n + d * np.sin(result.pred_heading)
    out = {"compared": "prism", "rows": int(ok.sum())}
    for name, ee, en, mask in (
            ("epoch", result.filt_e[newest] - te, result.filt_n[newest] - tn, ok),
            ("command", pe - spline_e(t_s), pn - spline_n(t_s), ok & inside)):
        c, sn = np.cos(heading[mask]), np.sin(heading[mask])
        across = -ee[mask] * sn + en[mask] * c
        along = ee[mask] * c + en[mask] * sn
        out[name] = {"rms_across_mm": _rms_mm(across), "rms_along_mm": _rms_mm(along),
                     "rows": int(mask.sum())}
    return out


def _rms_mm(x: np.ndarray) -> float:
    return 1000.0 * float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def reproduction(result: ReplayResult) -> dict:
    """How far the replay's prediction at the cycle times is from the run's (`pred_cg_*` of
    samples.csv): rows compared, rows equal to the last bit, the largest difference [m, rad]."""
    s = result.recording.samples
    if "pred_cg_e_m" not in s:
        return {"rows": 0, "equal": 0, "max_pos_m": math.nan, "max_heading_rad": math.nan}
    fr = result.recording.frame
    pe, pn = _to_file(result.pred_e, fr.e_m, fr.identity), _to_file(result.pred_n, fr.n_m,
                                                                    fr.identity)
    rec_e, rec_n, rec_h = s["pred_cg_e_m"], s["pred_cg_n_m"], s["pred_heading_rad"]
    ok = np.isfinite(rec_e)
    equal = (pe == rec_e) & (pn == rec_n) & (result.pred_heading == rec_h)
    dpos = np.hypot(pe - rec_e, pn - rec_n)[ok]
    return {"rows": int(ok.sum()), "equal": int(equal[ok].sum()),
            "max_pos_m": float(dpos.max()) if dpos.size else math.nan,
            "max_heading_rad": float(np.abs(result.pred_heading - rec_h)[ok].max())
            if ok.any() else math.nan}


def _to_file(x: np.ndarray, origin: float, identity: bool) -> np.ndarray:
    return x if identity else x + origin


INNOVATION_COLUMNS = ("t_meas_s", "e_m", "n_m", "filt_prism_e_m", "filt_prism_n_m", "nu_e_m",
                      "nu_n_m", "nu_los_m", "nu_cross_m", "s_ee_m2", "s_en_m2", "s_nn_m2", "nis",
                      "gate_accepted")
TRACK_COLUMNS = ("t_s", "pred_cg_e_m", "pred_cg_n_m", "pred_heading_rad", "pred_prism_e_m",
                 "pred_prism_n_m")


def write_replay(result: ReplayResult, out_dir: str | Path, summary: dict) -> list[Path]:
    """innovations.csv (per position), track.csv (per cycle) and summary.json in `out_dir`
    (created), each replaced atomically; coordinates in the file's frame. Returns the paths."""
    rec = result.recording
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fr = rec.frame
    n_meas = len(rec.measurements)
    los = np.full(n_meas, np.nan)
    cross = np.full(n_meas, np.nan)
    idx = np.flatnonzero(np.isfinite(result.nis))
    comp = result.los_components(idx)
    los[idx], cross[idx] = comp["los"], comp["cross"]
    inno_cols = [
        np.array([m.t_meas_s for m in rec.measurements]), rec.measured["e_m"],
        rec.measured["n_m"], _to_file(result.filt_e, fr.e_m, fr.identity),
        _to_file(result.filt_n, fr.n_m, fr.identity), result.nu_e, result.nu_n, los, cross,
        result.s_ee, result.s_en, result.s_nn, result.nis, result.accepted]
    d = rec.cfg.vehicle.prism_offset_m
    track_cols = [
        rec.samples["t_s"], _to_file(result.pred_e, fr.e_m, fr.identity),
        _to_file(result.pred_n, fr.n_m, fr.identity), result.pred_heading,
        _to_file(result.pred_e + d * np.cos(result.pred_heading), fr.e_m, fr.identity),
        _to_file(result.pred_n + d * np.sin(result.pred_heading), fr.n_m, fr.identity)]
    return [atomic_write_text(out / "innovations.csv", _csv(INNOVATION_COLUMNS, inno_cols)),
            atomic_write_text(out / "track.csv", _csv(TRACK_COLUMNS, track_cols)),
            atomic_write_text(out / "summary.json", dumps_json(summary, indent=2) + "\n")]


def _csv(header: tuple[str, ...], columns: list[np.ndarray]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    lists = [np.asarray(c).tolist() for c in columns]
    for row in zip(*lists, strict=True):
        w.writerow([format_value(v) for v in row])
    return buf.getvalue()
