"""Every config value and command-line number has a practical range, checked at load for every
source; a value outside it, or a config file that is not UTF-8 or not TOML, is exit 2 with a
message naming the key (or option), the value and the range."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from core.config import BOUNDS, Config, build_config, check_bounds, config_leaves
from core.interfaces import ConfigError
from dozer_tui.cli import main

ROOT = Path(__file__).resolve().parent.parent


def _all_leaf_keys(cls, prefix="") -> list[str]:
    """Every leaf field of the config dataclass tree, from the classes (not from BOUNDS)."""
    keys = []
    for f in dataclasses.fields(cls):
        kind = f.type if isinstance(f.type, type) else None
        default = (f.default if f.default is not dataclasses.MISSING
                   else f.default_factory() if f.default_factory is not dataclasses.MISSING
                   else None)
        if dataclasses.is_dataclass(default) or (kind and dataclasses.is_dataclass(kind)):
            keys += _all_leaf_keys(type(default) if default is not None else kind,
                                   f"{prefix}{f.name}.")
        else:
            keys.append(f"{prefix}{f.name}")
    return keys


def test_every_config_field_has_a_range():
    keys = _all_leaf_keys(Config)
    missing = [k for k in keys if k not in BOUNDS]
    assert not missing, f"config keys without a range in core.config.BOUNDS: {missing}"
    stale = sorted(set(BOUNDS) - set(keys))
    assert not stale, f"BOUNDS entries for keys that do not exist: {stale}"
    assert [k for k, _ in config_leaves(Config())] == keys


def test_the_defaults_and_profiles_are_within_their_ranges():
    check_bounds(Config(), "defaults")
    for profile in ("nominal", "stress"):
        build_config(profile)


@pytest.mark.parametrize("overrides, words", [
    ({"total_station": {"rate_hz": 1e9}}, ["total_station.rate_hz", "1000000000.0", "[1, 50]"]),
    ({"run": {"max_duration_factor": -1.0}}, ["run.max_duration_factor", "-1.0", "(0, 100]"]),
    ({"run": {"laps": 99999999999999999999999}}, ["run.laps", "99999999999999999999999",
                                                  "[1, 10000]"]),
    ({"run": {"seed": -5}}, ["run.seed", "-5", "[0, "]),
    ({"total_station": {"dropout_prob": 1.5}}, ["total_station.dropout_prob", "[0, 1)"]),
    ({"total_station": {"sigma_radial_m": -0.1}}, ["total_station.sigma_radial_m", "[0, 1]"]),
    ({"total_station": {"lock_loss_duration_s": 0.0}}, ["lock_loss_duration_s", "(0, 600]"]),
    ({"plant": {"step_s": float("nan")}}, ["plant.step_s", "nan"]),
    ({"sps930": {"angle_unit": "rad"}}, ["sps930.angle_unit", "'rad'", "one of deg, gon"]),
    ({"calibration": {"p_values": [60, -1]}}, ["calibration.p_values", "-1"]),
])
def test_out_of_range_values_name_key_value_and_range(overrides, words):
    with pytest.raises(ConfigError) as info:
        build_config("nominal", overrides=overrides)
    message = str(info.value)
    assert message.startswith("command line: ")
    for word in words:
        assert word in message, message


def test_a_config_file_value_is_checked_and_named(tmp_path):
    path = tmp_path / "lab.toml"
    path.write_text("[total_station]\nrate_hz = 1e9\n")
    with pytest.raises(ConfigError, match=rf"{path}: total_station.rate_hz = 1000000000.0 is out"):
        build_config(config_file=path)


def test_speed_within_the_maximum_track_speed():
    with pytest.raises(ConfigError, match="maximum track speed"):
        build_config(overrides={"run": {"speed_mps": 0.3}})
    build_config(overrides={"run": {"speed_mps": 0.25}})


@pytest.mark.parametrize("content, words", [
    (b"[run]\nlaps = 2\n# caf\xe9\n", ["line 3", "not UTF-8"]),
    (b"[run]\nlaps = = 2\n", ["not TOML", "line 2"]),
])
def test_a_config_file_that_is_not_utf8_or_not_toml_is_exit_2(tmp_path, capsys, content, words):
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    assert main(["--batch", "--config", str(path), "--sessions-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "internal" not in err
    for word in words:
        assert word in err, err


@pytest.mark.parametrize("argv, words", [
    (["--batch", "--seed", "-5"], ["run.seed = -5", "out of range"]),
    (["--batch", "--laps", "99999999999999999999999"], ["run.laps", "[1, 10000]"]),
    (["--batch", "--speed-factor", "0"], ["--speed-factor", "(0, 10000]"]),
    (["--batch", "--baud", "0"], ["--baud", "[300, 921600]"]),
    (["emulate", "rc", "--baud", "0"], ["--baud", "0 is out of range", "[300, 921600]"]),
    (["emulate", "sps930", "--rate", "1e9"], ["--rate", "[1, 50]"]),
])
def test_command_line_numbers_out_of_range_are_exit_2(tmp_path, argv, words):
    out = subprocess.run([sys.executable, "-m", "dozer_tui", *argv, "--sessions-dir", str(tmp_path)]
                         if argv[0] == "--batch" else [sys.executable, "-m", "dozer_tui", *argv],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr and "internal" not in out.stderr
    for word in words:
        assert word in out.stderr, out.stderr
    assert not list(tmp_path.glob("*/manifest.json"))  # nothing was started


def test_a_box_that_was_never_reached_is_no_alarm_when_the_run_stops(caplog):
    """`--box /dev/null`: the port cannot be set up, nothing was ever commanded, so the stop
    must not report "tracks could not be stopped"."""
    import logging

    from drivers.interface_box import InterfaceBox

    box = InterfaceBox("/dev/null")
    with pytest.raises(Exception, match="/dev/null"):
        box.send(0.0, 0.1, 0.1)
    with caplog.at_level(logging.INFO, logger="drivers.interface_box"):
        box.stop_tracks(0.0)
    assert "could not be stopped" not in caplog.text
    assert "never commanded" in caplog.text
    box.close()
