"""Hardware-in-the-loop: the real GeoCOM and interface-box drivers over pseudo-terminals against
the emulated lab (one simulated dozer behind both emulators), in real time."""

import json
import time

import numpy as np
import pytest

from core.config import build_config
from core.interfaces import RealClock
from core.plant import Plant
from core.session import load_session
from core.trajectory import load_trajectory
from dozer_tui.assembly import prepare_run
from dozer_tui.latency import epoch_to_command_s
from dozer_tui.options import Setup
from drivers.lab_emulator import EmulatedLab


@pytest.fixture
def lab():
    cfg = build_config("nominal", overrides={"run": {"laps": 4, "seed": 3}})
    traj = load_trajectory("oval")
    e, n, heading = traj.start_pose()
    lab = EmulatedLab(cfg, Plant.start_pose_for_prism(e, n, heading, cfg.plant.prism_offset_m),
                      baud=115200)
    yield cfg, traj, lab
    lab.close()


def test_hil_session_through_the_real_drivers(lab, tmp_path):
    cfg, traj, lab = lab
    setup = Setup(cfg=cfg, trajectory=traj, sessions_dir=tmp_path,
                  total_station=f"geocom:{lab.geocom_port}", box_port=lab.box_port, baud=115200)
    runner, writer, inst = prepare_run(setup, RealClock())
    runner.start_thread()
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and runner.snapshot().station_m < 0.6:
            time.sleep(0.1)
        runner.request_stop("test: enough driving")
        assert runner.wait(20)
    finally:
        inst.close()
    session = load_session(writer.path)
    m = session.manifest
    assert m["status"] == "stopped" and m["exit_reason"] == "test: enough driving"
    assert m["mode"] == "hardware"
    assert m["instruments"]["total_station"]["name"] == "TCRP1201 R300"
    assert m["instruments"]["interface_box"]["kind"] == "rc_box"
    for log in ("total_station_raw.log", "rc_box_raw.log"):
        text = (writer.path / log).read_text()
        assert len(text.splitlines()) > 20, log
    assert "%R1Q,2082," in (writer.path / "total_station_raw.log").read_text()
    s = session.samples
    assert len(s["t_s"]) > 30
    assert s["station_m"].max() > 0.6  # it drove along the oval
    dev = s["lat_dev_mm"][s["station_m"] > 0.2]
    assert np.sqrt(np.mean(dev ** 2)) < 5.0  # and stayed on it
    # the tracks were stopped at the end: the box sits at standstill and the dozer stands
    assert lab.box.at_standstill
    time.sleep(1.0)  # the actuator lag lets it coast about v * tau = 15 mm
    p1 = lab.plant.pose_at(lab.clock())
    time.sleep(0.3)
    p2 = lab.plant.pose_at(lab.clock())
    assert abs(p2[0] - p1[0]) + abs(p2[1] - p1[1]) < 1e-4
    assert json.loads((writer.path / "summary.json").read_text())["rms_mm"] is not None
    # every cycle's SET frame follows its measurement epoch, by at least the position's age
    lat = np.array(epoch_to_command_s(writer.path))
    age = s["meas_age_s"][np.isfinite(s["meas_age_s"])]
    assert len(lat) >= len(age) - 1 and len(lat) > 30
    assert np.all(lat[:len(age)] >= age[:len(lat)] - 1e-6) and np.median(lat) < 0.5


def test_box_watchdog_stops_the_dozer_when_the_pc_goes_silent(lab, tmp_path):
    from drivers.interface_box import InterfaceBox

    cfg, _, lab = lab
    box = InterfaceBox(lab.box_port, voltage=cfg.voltage, ack_timeout_s=0.5, watchdog_ms=200)
    box.send(0.0, 0.1, 0.1)
    assert not lab.box.at_standstill
    time.sleep(0.2)
    lab.plant.advance_to(lab.clock())
    moving = lab.plant.track_speeds()
    assert min(moving) > 0.05
    deadline = time.monotonic() + 3  # the PC sends nothing more: the watchdog must trip
    while time.monotonic() < deadline and not lab.box.at_standstill:
        time.sleep(0.02)
    assert lab.box.at_standstill and lab.box.watchdog_trips >= 1
    time.sleep(1.0)
    lab.plant.advance_to(lab.clock())
    assert max(lab.plant.track_speeds()) < 0.005
    box.close()
