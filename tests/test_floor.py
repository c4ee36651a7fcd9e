"""One lab floor (`[lab]`, core.lab.Floor) for trajectory loading, the calibration plan and the
run's floor guard; its default holds everything the simulator drives."""

from __future__ import annotations

import math

import pytest

from core.calibration.drives import FLOOR_MARGIN_M, PLANNING_GAUGE_FACTOR, plan_calibration
from core.config import build_config
from core.interfaces import ConfigError
from core.lab import EDGE_MARGIN_M, Floor
from core.runner.envelope import Envelope
from core.trajectory import TrajectoryError, builtin_names, load_for_run, load_trajectory
from core.trajectory.frame import LocalFrame
from core.trajectory.landxml import write_landxml
from core.vehicle import curvature_from_p

FLOOR = Floor(-2.0, 4.0, -1.0, 2.0)


def test_floor_geometry():
    assert FLOOR.extent_m == (6.0, 3.0) and FLOOR.centre == (1.0, 0.5)
    assert FLOOR.long_axis_rad == 0.0 and Floor(0.0, 2.0, 0.0, 5.0).long_axis_rad == pytest.approx(math.pi / 2)
    assert FLOOR.contains(-2.0, 2.0) and not FLOOR.contains(-2.0, 2.0, margin_m=0.01)
    assert not FLOOR.contains(4.001, 0.0)
    assert FLOOR.fits((-1.75, -0.75, 3.75, 1.75)) and not FLOOR.fits((-1.76, -0.75, 3.75, 1.75))
    assert FLOOR.misfit((-1.0, 0.0, 1.0, 1.0)) == ""


def test_misfit_says_the_size_against_the_floor_or_where_it_sticks_out():
    big = FLOOR.misfit((0.0, 0.0, 55.0, 2.0))
    assert big.startswith("it is 55.000 x 2.000 m, 10.0 times too large for the lab floor") and "6 x 3 m" in big
    off = FLOOR.misfit((3.0, 0.0, 5.0, 1.0))
    assert off.startswith("it lies at E 3.000 .. 5.000 m") and "off the lab floor" in off
    # a box whose place is not known (a survey's frame) only has to be small enough, either way round
    assert FLOOR.misfit((100.0, 100.0, 102.0, 105.0), anywhere=True) == ""
    assert "times too large for the lab floor" in FLOOR.misfit((0.0, 0.0, 2.0, 6.0), anywhere=True)


def test_the_default_floor_holds_the_builtins_the_station_and_the_calibration():
    cfg = build_config()
    floor = Floor.of(cfg)
    for name in builtin_names():
        assert floor.misfit(load_trajectory(name).bounding_box()) == "", name
        load_for_run(build_config(overrides={"run": {"trajectory": name}}))
    # and the run's guard of each (its extent plus the margin) stays on it: nothing is clipped
    eight = load_trajectory("eight")
    e0, n0, e1, n1 = eight.bounding_box()
    m = cfg.run.floor_margin_m
    assert Envelope(cfg, eight).floor == pytest.approx((e0 - m, e1 + m, n0 - m, n1 + m), abs=0.01)
    assert floor.contains(cfg.total_station.station_e_m, cfg.total_station.station_n_m, EDGE_MARGIN_M)
    for d in plan_calibration(cfg, kappa_range=(-2.5, 2.5)):
        e, n, _ = d.start_pose
        assert floor.contains(e, n, FLOOR_MARGIN_M / 2), d  # the drives stop at half the margin
        if d.full_circle:
            r = abs(1 / curvature_from_p(d.p, cfg.vehicle.track_gauge_m * PLANNING_GAUGE_FACTOR))
            cy = n + r if d.p > 100 else n - r
            assert floor.fits((e - r, cy - r, e + r, cy + r), FLOOR_MARGIN_M / 2), d


def test_the_calibration_plans_on_the_lab_floor():
    small = build_config(overrides={"lab": {"floor_min_e_m": 0.0, "floor_max_e_m": 3.0,
                                            "floor_min_n_m": 0.0, "floor_max_n_m": 3.0}})
    plan = plan_calibration(small)
    assert {d.start_pose[0] for d in plan if d.full_circle} == {1.5}  # the floor's centre
    assert {d.start_pose[0] for d in plan if not d.full_circle} == {FLOOR_MARGIN_M}  # its west edge


def test_the_old_calibration_floor_keys_are_refused_naming_the_new_ones(tmp_path):
    path = tmp_path / "old.toml"
    path.write_text("[calibration]\nfloor_max_n_m = 4.0\n")
    with pytest.raises(ConfigError, match=r"old\.toml\.calibration: 'floor_max_n_m' has moved to "
                                          r"\[lab\] floor_max_n_m"):
        build_config(config_file=path)
    with pytest.raises(ConfigError, match=r"lab\.floor_max_e_m \(0\.5 m\) must be at least 1 m above "
                                          r"lab\.floor_min_e_m \(0 m\)"):
        build_config(overrides={"lab": {"floor_min_e_m": 0.0, "floor_max_e_m": 0.5}})


def test_a_path_off_the_floor_is_refused_at_load_naming_the_ways_to_fit(tmp_path):
    (_, _, th0), specs = load_trajectory("oval").elements()
    path = tmp_path / "far-east.xml"
    write_landxml(path, "oval", (0.0, 0.0, th0), specs, origin=(6.0, 0.0))  # E 5 .. 9.6 m
    cfg = build_config(overrides={"run": {"trajectory": str(path)}})
    with pytest.raises(TrajectoryError) as info:
        load_for_run(cfg)
    msg = str(info.value)
    assert msg.startswith(f"{path}: does not fit on the lab floor: it lies at E 5.001 .. 9.643 m")
    assert "--place" in msg and "[lab] floor_min_e_m" in msg and "--scale" not in msg  # small enough
    # centred on the floor, it is the oval again
    placed = load_for_run(build_config(overrides={"run": {"trajectory": str(path)},
                                                  "trajectory": {"place": "centre"}}))
    assert placed.length_m == pytest.approx(11.0, abs=1e-9)
    e0, n0, e1, n1 = placed.bounding_box()
    assert ((e0 + e1) / 2, (n0 + n1) / 2) == pytest.approx(Floor.of(cfg).centre, abs=1e-6)
    # or a floor as large as the lab's own in [lab]
    load_for_run(build_config(overrides={"run": {"trajectory": str(path)}, "lab": {"floor_max_e_m": 10.0}}))


def test_the_run_guard_is_the_path_extent_on_the_lab_floor():
    oval = load_trajectory("oval")
    wide = build_config(overrides={"run": {"floor_margin_m": 100.0}})
    assert Envelope(wide, oval).floor == Floor.of(wide).bounds  # never beyond the floor's edge
    tight = build_config(overrides={"run": {"floor_margin_m": 0.2}})
    e0, n0, e1, n1 = oval.bounding_box()
    assert Envelope(tight, oval).floor == pytest.approx((e0 - 0.2, e1 + 0.2, n0 - 0.2, n1 + 0.2), abs=0.01)
    # a path in a survey's frame has no known place on the floor: its extent only
    far = Envelope(wide, oval, LocalFrame(500000.0, 5000000.0)).floor
    assert far[0] == pytest.approx(e0 - 100.0, abs=0.01)
    reason = Envelope(wide, oval).on_floor(7.6, 0.5)
    assert "left the floor rectangle E -4.50..7.50, N -2.00..3.00 m" in reason and "[lab] floor" in reason
