"""Drivability at load: each refusal names the station, in the design's own stationing when the
file has one (LandXML staStart), and what to change; and the change it names is enough."""

from __future__ import annotations

import math
import re

import pytest

from core.config import build_config
from core.trajectory import TrajectoryError, load_for_run
from core.trajectory.drivability import MEASURED_POSITIONS, measured_stretch_m, stop_distance_m
from core.trajectory.landxml import write_landxml

STA0 = 2000.0  # the design's station of the alignment's start


def _design(tmp_path, name: str, specs, sta_start_m: float = STA0):
    """An alignment from (0, 0) heading east, stationed from sta_start_m."""
    path = tmp_path / f"{name}.xml"
    write_landxml(path, name, (0.0, 0.0, 0.0), specs, origin=(512345.0, 5212345.0))
    text = re.sub(r'staStart="([^"]*)"', lambda m: f'staStart="{float(m.group(1)) + sta_start_m!r}"',
                  path.read_text())
    path.write_text(text)
    return path


def _load(path, **run):
    return load_for_run(build_config(overrides={"run": {"trajectory": str(path), **run}}))


def _curve(radius_m: float):
    k = 1.0 / radius_m
    return [("straight", 2.0, 0.0, 0.0), ("circle", 1.0 * radius_m, k, k), ("straight", 2.0, 0.0, 0.0)]


def test_a_radius_the_track_speed_limits_names_the_speed_that_steers_it(tmp_path):
    path = _design(tmp_path, "r30", _curve(0.3))
    with pytest.raises(TrajectoryError, match=r"r30\.xml: not drivable at station 2002\.000 m \(2\.000 m along "
                                              r"the path\): radius 0\.3000 m needs p = 173 %.*lower the speed "
                                              r"to at most (0\.\d{3}) m/s \(\[run\] speed_mps, --speed\), or "
                                              r"widen the curve by 1\.33 times: a larger model scale") as exc:
        _load(path, speed_mps=0.2)
    speed = float(re.search(r"at most (0\.\d{3}) m/s", str(exc.value)).group(1))
    assert 0.15 < speed < 0.2
    assert _load(path, speed_mps=speed).closed is False  # the speed it names drives it


def test_a_radius_no_speed_steers_names_the_radius_and_scale_it_needs(tmp_path):
    path = _design(tmp_path, "r10", _curve(0.1))
    with pytest.raises(TrajectoryError, match=r"not drivable at station 2002\.000 m .*radius 0\.1000 m needs "
                                              r"p = 900 %.*no speed steers it: widen the curve by at least "
                                              r"1\.50 times \(radius 0\.150 m\): a larger model scale .*"
                                              r"\(--stations\) or wider p limits"):
        _load(path, speed_mps=0.05)
    wider = _design(tmp_path, "r151", _curve(0.1 * 1.51))  # as wide as it says
    assert _load(wider, speed_mps=0.05).min_radius_m() == pytest.approx(0.151)


def test_a_fast_curvature_change_names_the_speed_the_steering_follows(tmp_path):
    specs = [("straight", 1.0, 0.0, 0.0), ("clothoid", 0.005, 0.0, 5.0), ("circle", 1.0, 5.0, 5.0)]
    path = _design(tmp_path, "kink", specs)
    with pytest.raises(TrajectoryError, match=r"kink\.xml: not drivable at station 2001\.00\d m \(1\.00\d m "
                                              r"along the path\): the curvature changes by 1000\.0 1/m per m.*"
                                              r"lower the speed to at most (0\.\d{3}) m/s .*longer clothoids") as exc:
        _load(path)
    speed = float(re.search(r"at most (0\.\d{3}) m/s", str(exc.value)).group(1))
    assert 0.0 < speed < 0.1
    assert _load(path, speed_mps=speed).length_m == pytest.approx(2.005)


def test_an_open_path_too_short_to_measure_and_stop_is_refused(tmp_path):
    cfg = build_config()
    need = cfg.run.run_in_m + measured_stretch_m(cfg) + stop_distance_m(cfg)
    assert stop_distance_m(cfg) == pytest.approx(0.1 * (1 / 10.0 + 0.2))  # one period, then the lag
    assert measured_stretch_m(cfg) == pytest.approx(MEASURED_POSITIONS * 0.1 / 10.0)
    path = _design(tmp_path, "short", [("straight", 0.8, 0.0, 0.0), ("circle", 0.4, 1.0, 1.0)])
    with pytest.raises(TrajectoryError, match=rf"short\.xml: not drivable: the open path is 1\.200 m long \(it "
                                              rf"ends at station 2001\.200 m \(1\.200 m along the path\)\); it "
                                              rf"needs at least {need:.3f} m: 0\.3 m run-in \(\[run\] run_in_m\), "
                                              rf"1\.000 m measured \(100 positions at 10 Hz and 0\.1 m/s\) and "
                                              rf"0\.030 m to stop .*a longer section \(--stations\), a larger "
                                              rf"model scale .*or a lower speed"):
        _load(path)
    assert _load(path, speed_mps=0.08).length_m == pytest.approx(1.2)  # slower: measured sooner
    longer = _design(tmp_path, "longer", [("straight", 1.0, 0.0, 0.0), ("circle", 0.4, 1.0, 1.0)])
    assert _load(longer).length_m == pytest.approx(1.4)


def test_running_back_over_itself_names_both_stations_and_the_remedy(tmp_path):
    k = 1.0 / 0.5
    specs = [("straight", 4.0, 0, 0), ("circle", math.pi / k, k, k), ("straight", 1.0, 0, 0),
             ("circle", math.pi / 2 / k, k, k), ("circle", math.pi / 2 / k, -k, -k), ("straight", 1.0, 0, 0)]
    path = _design(tmp_path, "back", specs)
    with pytest.raises(TrajectoryError, match=r"back\.xml: not drivable: the path runs back over itself in "
                                              r"reverse at station 20\d\d\.\d{3} m \(\d\.\d{3} m along the path\), "
                                              r"\d+ mm from station 200\d\.\d{3} m .*a section that goes one way "
                                              r"\(--stations\), or the return at least 0\.16 m away"):
        _load(path)


def test_without_stationing_the_path_station_is_named(tmp_path):
    path = _design(tmp_path, "plain", _curve(0.3), sta_start_m=0.0)
    with pytest.raises(TrajectoryError, match=r"plain\.xml: not drivable at station 2\.000 m: radius"):
        _load(path, speed_mps=0.2)
