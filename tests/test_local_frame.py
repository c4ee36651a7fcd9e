"""Projected coordinates without float loss: a run computes relative to the trajectory's local
origin (the simulator stands where it would on the floor), the session files stay in the file's
frame, real instruments' positions (in the file's frame) go in and out exactly."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from core.config import build_config
from core.interfaces import Measurement
from core.report.data import read_report_session
from core.session import load_session
from core.session.reader import recompute_summary
from core.trajectory import load_trajectory
from core.trajectory.frame import LocalFrame
from core.trajectory.landxml import write_landxml
from tests.simrun import run_to_end

ORIGIN = (500000.0, 5000000.0)


def _oval(tmp_path, origin):
    """The built-in oval as an exact LandXML design, rotated by 0.7 rad, starting at `origin`."""
    (_, _, th0), specs = load_trajectory("oval").elements()
    path = tmp_path / f"oval-{origin[0]:.0f}.xml"
    write_landxml(path, "oval", (0.0, 0.0, th0 + 0.7), specs, origin=origin)
    return path


def _run(tmp_path, trajectory, name, wrap_source=None, **filter_settings):
    cfg = build_config(overrides={"run": {"trajectory": str(trajectory), "laps": 1,
                                          "excluded_laps": [], "seed": 3},
                                  # the oval turned by 0.7 rad reaches N 3.2 m: a deeper floor
                                  "lab": {"floor_max_n_m": 4.0},
                                  "filter": filter_settings})
    result, summary, path = run_to_end(cfg, tmp_path / name, wrap_source=wrap_source)
    assert result.status == "completed", result.reason
    return summary, load_session(path)


def _rms(summary):
    return summary["rms_mm"]["all"]["total"], summary["true_rms_mm"]["all"]["total"]


def test_builtins_and_floor_paths_keep_the_origin_at_zero(tmp_path):
    oval = load_trajectory("oval")
    assert oval.local_origin == (0.0, 0.0) and oval.to_local() is oval
    far = load_trajectory(str(_oval(tmp_path, (512345.4, 5212345.6))))
    assert far.local_origin == (512345.0, 5212346.0)  # the start, to whole metres
    local = far.to_local()
    assert local.local_origin == (0.0, 0.0)
    assert local.start_pose()[:2] == pytest.approx((0.4, -0.4), abs=1e-9)
    assert local.length_m == far.length_m


def test_projected_oval_tracks_as_the_oval_at_the_origin(tmp_path):
    here, s_here = _run(tmp_path, _oval(tmp_path, (0.0, 0.0)), "here")
    there, s_there = _run(tmp_path, _oval(tmp_path, ORIGIN), "there")
    for got, want in zip(_rms(there), _rms(here)):
        assert abs(got - want) <= 0.02 * want, (_rms(there), _rms(here))
    m = s_there.manifest
    assert (m["local_origin_e_m"], m["local_origin_n_m"]) == ORIGIN
    assert (s_here.manifest["local_origin_e_m"], s_here.manifest["local_origin_n_m"]) == (0.0, 0.0)
    # the files are in the file's frame: near 5e5 / 5e6, the same path as at the origin
    for cols, e_key, n_key in ((s_there.samples, "meas_e_m", "meas_n_m"),
                               (s_there.samples, "true_e_m", "true_n_m"),
                               (s_there.samples, "pred_cg_e_m", "pred_cg_n_m"),
                               (s_there.measurements, "e_m", "n_m"),
                               (s_there.measurements, "filt_prism_e_m", "filt_prism_n_m")):
        assert np.all(np.abs(cols[e_key] - ORIGIN[0]) < 10.0), e_key
        assert np.all(np.abs(cols[n_key] - ORIGIN[1]) < 10.0), n_key
    n = min(len(s_here.samples["meas_e_m"]), len(s_there.samples["meas_e_m"]))
    assert np.allclose(s_there.samples["meas_e_m"][:n] - ORIGIN[0], s_here.samples["meas_e_m"][:n],
                       atol=1e-6)
    traj_csv = np.loadtxt(s_there.path / "trajectory.csv", delimiter=",", skiprows=1, usecols=(1, 2))
    assert np.all(np.abs(traj_csv - ORIGIN) < 10.0)
    # read back: the summary recomputed, positions re-projected on trajectory.csv (both in the
    # file's frame) give the runner's deviations
    assert _rms(recompute_summary(s_there.path)) == pytest.approx(_rms(there), rel=1e-12)
    rs = read_report_session(s_there.path)
    e, nn, dev = (s_there.samples[k][::50] for k in ("meas_e_m", "meas_n_m", "lat_dev_mm"))
    off = [rs.trajectory.project(float(x), float(y)).lat_dev_m * 1000.0 for x, y in zip(e, nn)]
    assert np.allclose(off, dev, atol=1e-3)


@dataclass
class _FileFrameSource:
    """The simulator reporting in the file's frame, as a real total station does."""

    inner: object
    origin: tuple[float, float]

    def poll(self, now_s: float) -> list[Measurement]:
        return [Measurement(**{**m.__dict__, "e_m": m.e_m + self.origin[0], "n_m": m.n_m + self.origin[1]})
                for m in self.inner.poll(now_s)]

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_instruments_in_the_files_frame_go_in_and_out_exactly(tmp_path):
    """A source reporting in the file's frame runs as the simulator in the local frame, and
    measurements.csv holds its numbers bit for bit. (The relabelled simulator's station stands at
    the configured position plus the origin, which its configuration cannot say, so both runs
    take the measurement noise as the same in every direction: the filter's station is not
    used; `test_the_filter_sees_a_real_stations_position_in_the_local_frame` checks it.)"""
    frame = LocalFrame(*ORIGIN)
    for x in (ORIGIN[0] + 1.23456789012345, ORIGIN[0] - 3.000000000001):
        assert frame.e_m + (x - frame.e_m) == x  # exact both ways
    trajectory = _oval(tmp_path, ORIGIN)
    local, s_local = _run(tmp_path, trajectory, "local", sigma_cross_m=0.0)
    sent: list[float] = []

    def file_frame_source(simulated):
        source = _FileFrameSource(simulated, ORIGIN)
        poll = source.poll
        source.poll = lambda now_s: [sent.append(m.e_m) or m for m in poll(now_s)]
        return source

    summary, s_file = _run(tmp_path, trajectory, "file", file_frame_source, sigma_cross_m=0.0)
    assert summary["rms_mm"]["all"]["total"] == pytest.approx(local["rms_mm"]["all"]["total"], rel=1e-6)
    written = s_file.measurements["e_m"]
    assert len(written) == len(sent) and all(a == b for a, b in zip(written, sent))
    assert summary["true_rms_mm"] is None  # no truth from a "real" instrument


def test_the_filter_sees_a_real_stations_position_in_the_local_frame(tmp_path):
    """A real station's configured position is in its own frame, the file's (it is set on the
    instrument): the filter, in the local frame, gets it moved there, as the positions are. The
    simulator stands in the local frame already."""
    from core.runner import Runner

    far = load_trajectory(str(_oval(tmp_path, ORIGIN)))
    cfg = build_config(overrides={"total_station": {"station_e_m": 90.0, "station_n_m": -20.0}})
    for local, expected in ((False, (90.0 - ORIGIN[0], -20.0 - ORIGIN[1])), (True, (90.0, -20.0))):
        runner = Runner(cfg, far, source=None, sink=None, clock=None, instruments_local=local)
        assert runner.filter._station == expected


def test_a_floor_stop_names_the_files_coordinates(tmp_path):
    from core.runner import Envelope

    far = load_trajectory(str(_oval(tmp_path, ORIGIN)))
    env = Envelope(build_config(), far.to_local(), LocalFrame(*far.local_origin))
    reason = env.check(0.0, None, 100.0, 0.0)
    assert "(500100.000, 5000000.000) m left the floor" in reason, reason
    assert "E 4999" in reason and "N 4999" in reason, reason
