"""From road to model (issue 22): a real road alignment (852 m in US survey feet, a 792 m radius
between clothoids and lines, staStart not 0, projected coordinates) is refused as a whole with its
size against the lab floor; a 60 m section of it at 1:14, placed on the default floor, loads, is
drivable and runs to completion; the manifest records the transform; trajectory.csv and report.md
give design stations and coordinates."""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core.config import build_config
from core.lab import Floor
from core.trajectory import TrajectoryError, load_for_run, load_trajectory
from core.trajectory.landxml import write_landxml
from core.trajectory.transform import RoadTransform, Settings, parse_place, parse_scale, parse_stations, to_model
from dozer_tui.cli import main

CLI = [sys.executable, "-m", "dozer_tui"]
FT = 1200.0 / 3937.0  # one US survey foot [m]
R_M = 792.0
STA0_M = 1000.0 * FT * 3.0  # staStart 3000 ft
# line 200 m, clothoid 100 m into R 792 m (left), the arc 252 m, clothoid 100 m out, line 200 m
SPECS = (("straight", 200.0, 0.0, 0.0), ("clothoid", 100.0, 0.0, 1.0 / R_M),
         ("circle", 252.0, 1.0 / R_M, 1.0 / R_M), ("clothoid", 100.0, 1.0 / R_M, 0.0),
         ("straight", 200.0, 0.0, 0.0))
ORIGIN = (487_123.25, 5_432_876.5)  # E, N [m] of the road's start
HEADING = math.radians(35.0)
SECTION = f"{STA0_M + 270.0}:{STA0_M + 330.0}"  # 60 m: the end of the clothoid into the arc


def road_file(tmp_path: Path) -> Path:
    """The road as a design package writes it: US survey feet, "northing easting", staStart
    3000 ft, 6 decimals (written in metres by our writer, then converted)."""
    metres = tmp_path / "road-m.xml"
    write_landxml(metres, "Main St", (0.0, 0.0, HEADING), SPECS, origin=ORIGIN)
    text = metres.read_text()
    text = re.sub(r"<Units>.*?</Units>", '<Units><Imperial linearUnit="USSurveyFoot" '
                  'angularUnit="radians" directionUnit="radians"/></Units>', text, flags=re.S)

    def feet(m: re.Match) -> str:
        value = float(m.group(2))
        if m.group(1) == "staStart":
            value += STA0_M
        return f'{m.group(1)}="{value / FT:.6f}"'

    text = re.sub(r'\b(length|radius|radiusStart|radiusEnd|staStart)="([-0-9.e+]+)"', feet, text)
    text = re.sub(r"(<(?:Start|End|Center|PI)>)([-0-9.e+]+) ([-0-9.e+]+)(<)",
                  lambda m: f"{m.group(1)}{float(m.group(2)) / FT:.6f} {float(m.group(3)) / FT:.6f}"
                            f"{m.group(4)}", text)
    path = tmp_path / "main-st.xml"
    path.write_text(text)
    return path


def _cfg(path: Path, **trajectory) -> object:
    return build_config(overrides={"run": {"trajectory": str(path)}, "trajectory": trajectory})


def test_the_road_reads_as_designed(tmp_path):
    road = load_trajectory(str(road_file(tmp_path)))
    assert road.length_m == pytest.approx(852.0, abs=1e-4)
    assert road.design.sta_start_m == pytest.approx(STA0_M, abs=1e-6)
    assert road.min_radius_m() == pytest.approx(R_M, rel=1e-6)
    assert [k for k, *_ in road.elements()[1]] == [s[0] for s in SPECS]


def test_the_whole_road_is_refused_with_its_size_against_the_floor(tmp_path):
    with pytest.raises(TrajectoryError) as info:
        load_for_run(_cfg(road_file(tmp_path)))
    msg = str(info.value)
    assert "main-st.xml: does not fit on the lab floor: it is " in msg, msg
    size = re.search(r"it is ([0-9.]+) x ([0-9.]+) m, ([0-9.]+) times too large for the lab floor", msg)
    assert size is not None, msg
    assert max(float(size.group(1)), float(size.group(2))) > 600.0 and float(size.group(3)) > 50.0
    assert "lab floor E -4.5 .. 7.5 m, N -2 .. 3 m (12 x 5 m)" in msg
    # and the ways to make it fit, each named as the option and key a lab would use
    for way in ("--scale 1:", "--stations FROM:TO", f"runs from station {STA0_M:.3f} to {STA0_M + 852:.3f} m",
                "--place", "[lab] floor_min_e_m"):
        assert way in msg, (way, msg)
    # the same at the command line: one line, exit 2, no traceback
    out = subprocess.run([*CLI, "--batch", "--trajectory", str(tmp_path / "main-st.xml"), "--laps", "1",
                          "--sessions-dir", str(tmp_path / "s")], capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stderr
    assert "does not fit on the lab floor" in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "s").exists() or not any((tmp_path / "s").iterdir())


def test_a_section_at_model_scale_lies_on_the_floor_and_maps_back_to_the_road(tmp_path):
    path = road_file(tmp_path)
    road = load_trajectory(str(path))
    traj = load_for_run(_cfg(path, stations=SECTION, scale="1:14"))  # drivable, on the floor
    assert not traj.closed
    assert traj.length_m == pytest.approx(60.0 / 14.0, abs=1e-9)
    assert traj.min_radius_m() == pytest.approx(R_M / 14.0, rel=1e-9)  # curvature x 14
    assert [r["kind"] for r in traj.segment_table()] == ["clothoid", "circle"]  # cut at the stations
    assert traj.segment_table()[0]["length_m"] == pytest.approx(30.0 / 14.0, abs=1e-9)
    floor = Floor.of(build_config())
    assert floor.fits(traj.bounding_box())
    e0, n0, e1, n1 = traj.bounding_box()
    # default placement: centred on the floor, along its long side (E)
    assert ((e0 + e1) / 2, (n0 + n1) / 2) == pytest.approx(floor.centre, abs=1e-6)
    assert e1 - e0 > 4.0 and n1 - n0 < 0.2
    t = traj.design.transform
    assert (t.from_station_m, t.to_station_m, t.scale) == pytest.approx((STA0_M + 270, STA0_M + 330, 14.0))
    # every floor point maps back onto the road, at the design station N s further on
    s = np.linspace(0.0, traj.length_m, 41)
    e, n, th = traj.pose_at(s)
    de, dn = t.to_design(e, n)
    re_, rn, rth = road.pose_at(t.design_station(s) - STA0_M)
    assert np.max(np.hypot(de - re_, dn - rn)) < 1e-6
    assert np.allclose(np.mod(th - t.rotation_rad - rth + np.pi, 2 * np.pi) - np.pi, 0.0, atol=1e-9)
    fe, fn = t.to_floor(de, dn)
    assert np.max(np.hypot(fe - e, fn - n)) < 1e-9
    back = RoadTransform.from_record(json.loads(json.dumps(t.record())))  # as the manifest keeps it
    assert back.to_design(1.0, 0.5) == pytest.approx(t.to_design(1.0, 0.5), abs=1e-9)


def test_an_explicit_place_puts_the_centre_there_turned_as_asked(tmp_path):
    road = load_trajectory(str(road_file(tmp_path)))
    floor = Floor.of(build_config())
    placed = to_model(road, Settings(parse_stations(SECTION), 14.0, (1.0, 0.5, 90.0)), floor)
    e0, n0, e1, n1 = placed.bounding_box()
    assert ((e0 + e1) / 2, (n0 + n1) / 2) == pytest.approx((1.0, 0.5), abs=1e-6)
    start_heading = road.pose_at(270.0)[2]
    assert placed.start_pose()[2] == pytest.approx(start_heading + math.pi / 2, abs=1e-12)
    # at 1:10 the 6 m section fits along the floor's long side, not across it (north)
    north = 90.0 - math.degrees(start_heading)
    with pytest.raises(TrajectoryError, match=r"main-st\.xml: does not fit on the lab floor: it lies at .* off "
                                              r"the lab floor E -4\.5 \.\. 7\.5 m, N -2 \.\. 3 m"):
        load_for_run(_cfg(road_file(tmp_path), stations=SECTION, scale="1:10", place=f"1,0.5,{north:.3f}"))
    assert load_for_run(_cfg(road_file(tmp_path), stations=SECTION, scale="1:10")).length_m == \
        pytest.approx(6.0, abs=1e-9)


def test_no_choice_leaves_the_path_as_it_is():
    oval = load_trajectory("oval")
    assert to_model(oval, Settings(), Floor.of(build_config())) is oval
    assert load_for_run(build_config()).digest() == oval.digest()
    assert oval.design is None  # no transform recorded for a built-in driven as it is


@pytest.mark.parametrize(("parse", "text", "match"), [
    (parse_stations, "1000-1060", "expected FROM:TO"),
    (parse_stations, "1060:1000", "must end after it starts"),
    (parse_scale, "14", "expected 1:N"),
    (parse_scale, "1:0.5", r"N must be in \[1, 1e6\]"),
    (parse_place, "1,2", "expected centre or E,N,ROT_DEG"),
])
def test_bad_choices_say_the_form(parse, text, match):
    with pytest.raises(TrajectoryError, match=match):
        parse(text)


def test_stations_off_the_design_name_its_range(tmp_path):
    with pytest.raises(TrajectoryError, match=rf"stations 0\.000 \.\. 60\.000 m are not all on the design, "
                                              rf"which runs from station {STA0_M:.3f} to {STA0_M + 852:.3f} m"):
        load_for_run(_cfg(road_file(tmp_path), stations="0:60", scale="1:14"))
    out = subprocess.run([*CLI, "--batch", "--scale", "14"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "--scale: scale '14': expected 1:N" in out.stderr, out.stderr


def test_the_section_runs_to_completion_and_the_session_maps_back_to_the_road(tmp_path):
    path = road_file(tmp_path)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(["--batch", "--trajectory", str(path), "--stations", SECTION, "--scale", "1:14",
                       "--sessions-dir", str(tmp_path / "s"), "--seed", "2"])
    assert status == 0, err.getvalue()
    text = out.getvalue()
    session = Path([ln for ln in text.splitlines() if ln.startswith("session: ")][-1].removeprefix("session: "))
    summary = json.loads((session / "summary.json").read_text())
    rms = summary["rms_mm"]["all"]["total"]
    assert isinstance(rms, float) and 0.0 < rms < 20.0, summary  # a numeric RMS
    manifest = json.loads((session / "manifest.json").read_text())
    assert manifest["status"] == "completed", manifest.get("exit_reason")
    rec = manifest["trajectory"]["transform"]
    assert rec["scale"] == "1:14" and rec["from_station_m"] == pytest.approx(STA0_M + 270.0)
    assert rec["to_station_m"] == pytest.approx(STA0_M + 330.0)
    assert {"rotation_deg", "design_pivot_e_m", "design_pivot_n_m", "floor_pivot_e_m", "floor_pivot_n_m"} <= set(rec)
    assert manifest["config"]["trajectory"] == {"stations": SECTION, "scale": "1:14", "place": ""}
    # trajectory.csv: the floor's columns, then the design station and coordinates of each point
    lines = [ln for ln in (session / "trajectory.csv").read_text().splitlines() if not ln.startswith("#")]
    assert lines[0] == "s_m,e_m,n_m,heading_rad,curvature_1pm,segment,design_s_m,design_e_m,design_n_m"
    first, last = lines[1].split(","), lines[-1].split(",")
    assert float(first[6]) == pytest.approx(STA0_M + 270.0, abs=1e-6)
    assert float(last[6]) == pytest.approx(STA0_M + 330.0, abs=1e-6)
    road = load_trajectory(str(path))
    re_, rn, _ = road.pose_at(270.0)
    assert (float(first[7]), float(first[8])) == pytest.approx((re_, rn), abs=1e-5)
    assert load_trajectory(str(session / "trajectory.csv")).length_m == pytest.approx(60.0 / 14.0, abs=1e-6)
    # report.md: the segments with their design stations
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert main(["sessions", "report", str(session)]) == 0
    md = (session / "report" / "report.md").read_text()
    assert "## Trajectory: design stations" in md
    assert f"design stations {STA0_M + 270:.3f} .. {STA0_M + 330:.3f} m at 1:14" in md
    rows = [ln for ln in md.splitlines() if ln.startswith("| clothoid |") or ln.startswith("| circle |")]
    assert rows == [f"| clothoid | 0.000 .. 2.143 | {STA0_M + 270:.3f} .. {STA0_M + 300:.3f} | {re_:.3f} | {rn:.3f} |",
                    rows[1]], rows
    assert rows[1].startswith(f"| circle | 2.143 .. 4.286 | {STA0_M + 300:.3f} .. {STA0_M + 330:.3f} |"), rows


def test_trajectory_show_gives_the_transform_and_design_stations(tmp_path, capsys):
    path = road_file(tmp_path)
    assert main(["trajectory", "show", str(path)]) == 0
    whole = capsys.readouterr().out
    assert "lab floor     does not fit: it is " in whole and "drivable      no" in whole
    assert main(["trajectory", "show", str(path), "--stations", SECTION, "--scale", "1:14"]) == 0
    out = capsys.readouterr().out
    assert "lab floor     fits" in out and "drivable      yes" in out
    assert f"from design   design stations {STA0_M + 270:.3f} .. {STA0_M + 330:.3f} m at 1:14" in out
    assert re.search(rf"clothoid\s+0\.0000\s+2\.1429\s+{STA0_M + 270:.3f}", out), out



async def test_the_trajectory_screen_brings_the_road_onto_the_floor(tmp_path):
    import functools

    from textual.widgets import Input
    from tuihelp import on_trajectory_screen
    from waits import wait_until_ui

    from dozer_tui.options import RunOptions, setup_for

    wait_until = functools.partial(wait_until_ui, timeout=10.0)
    options = RunOptions(sessions_dir=tmp_path, trajectory=str(road_file(tmp_path)))
    async with on_trajectory_screen(options) as (app, pilot, text):
        assert "does not fit the floor: it is " in text() and "times too large" in text(), text()
        scale = app.screen.query_one("#scale", Input)
        scale.value = "14"  # refused as typed, never kept
        await wait_until(pilot, lambda: "expected 1:N" in str(app.screen.query_one("#field-error").render()))
        assert options.scale == "1:1" and "Trajectory (F4): scale" in app.field_errors
        scale.value = "1:14"
        app.screen.query_one("#stations", Input).value = SECTION
        app.screen.query_one("#stations").focus()
        await pilot.press("enter")
        await wait_until(pilot, lambda: "design sta" in text())
        assert (options.stations, options.scale, options.place) == (SECTION, "1:14", "")
        assert not app.field_errors
        assert f"design sta {STA0_M + 270:.3f}..{STA0_M + 330:.3f} m, 1:14" in text(), text()
        assert "on the lab floor 12 x 5 m" in text()
        assert options.trajectory_obj.length_m == pytest.approx(60.0 / 14.0, abs=1e-9)
        # the run drives what the screen shows
        assert setup_for(options).trajectory.digest() == options.trajectory_obj.digest()
