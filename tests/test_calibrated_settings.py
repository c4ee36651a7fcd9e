"""The settings for calibrated runs (core.config.CALIBRATED): a layer over the profile's own when a
calibration is loaded, under the config file and the command line; every way into a run with a
calibration gets it, every run without one does not; the session records what was used, and the
default law is the one the held-out runs chose."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from core.config import CALIBRATED, SIM_PROFILES, Config, ControllerConfig, build_config, value_at
from core.estimation import load_recording, replay
from core.estimation.replay import reproduction
from dozer_tui.cli import build_parser, main
from dozer_tui.experiments.plan import SweepPlan, parse_param
from dozer_tui.options import RunOptions

GOLDEN_CALIBRATION = (Path(__file__).resolve().parent / "fixtures" / "golden"
                      / "oval-stress-calibrated-s2" / "calibration.json")


def _flat(table: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


@pytest.mark.parametrize("profile", sorted(SIM_PROFILES))
def test_the_layer_applies_only_through_a_calibration_and_under_the_users_settings(profile, tmp_path):
    layer = _flat(CALIBRATED[profile])
    assert layer, f"profile {profile} has no settings for calibrated runs"
    plain = build_config(profile)
    calibrated = build_config(profile, calibrated=True)
    for key, value in layer.items():
        assert value_at(calibrated, key) == pytest.approx(value), key
    # each value is a change: the layer is not the profile's own settings written again
    assert all(value_at(plain, key) != pytest.approx(value) for key, value in layer.items())
    # the config file wins over the layer, and the command line over both
    file = tmp_path / "mine.toml"
    file.write_text("[filter]\nsigma_omega_base_radps = 0.03\n")
    mine = build_config(profile, config_file=file, calibrated=True)
    assert mine.filter.sigma_omega_base_radps == 0.03
    assert mine.filter.sigma_omega_rel == calibrated.filter.sigma_omega_rel  # the rest: the layer's
    cli = build_config(profile, config_file=file, calibrated=True,
                       overrides={"filter": {"sigma_omega_base_radps": 0.04}})
    assert cli.filter.sigma_omega_base_radps == 0.04


def test_the_command_line_run_gets_the_layer_with_a_calibration_only(tmp_path):
    parser = build_parser()
    base = ["--sim-profile", "stress", "--sessions-dir", str(tmp_path)]
    without = RunOptions.from_args(parser.parse_args(base)).to_config()
    assert without == build_config("stress")
    with_file = RunOptions.from_args(parser.parse_args(
        [*base, "--calibration", str(GOLDEN_CALIBRATION)])).to_config()
    assert with_file == build_config("stress", calibrated=True)
    # --calibrate: the laps after the drives go through the new calibration
    calibrate = RunOptions.from_args(parser.parse_args([*base, "--calibrate"])).to_config()
    assert calibrate == build_config("stress", calibrated=True)


def test_a_calibration_chosen_later_on_the_screens_rebuilds_the_settings(tmp_path):
    from core.calibration import load_calibration

    opts = RunOptions.from_args(build_parser().parse_args(
        ["--sim-profile", "stress", "--sessions-dir", str(tmp_path)]))
    assert opts.to_config() == build_config("stress")
    # what the Calibration screen's "use" does
    opts.calibration, opts.calibration_ref = load_calibration(GOLDEN_CALIBRATION), str(GOLDEN_CALIBRATION)
    assert opts.to_config() == build_config("stress", calibrated=True)
    opts.calibration, opts.calibration_ref = None, ""
    assert opts.to_config() == build_config("stress")


def test_a_sweep_through_a_calibration_gets_the_layer():
    param = parse_param("run.speed_mps=0.1")
    plain = SweepPlan((param,), (1,), ("stress",))
    through = SweepPlan((param,), (1,), ("stress",), calibrated=True)
    (cfg_plain,) = plain.combo_configs.values()
    (cfg_cal,) = through.combo_configs.values()
    assert cfg_plain == build_config("stress", overrides={"run": {"speed_mps": 0.1}})
    assert cfg_cal == build_config("stress", overrides={"run": {"speed_mps": 0.1}}, calibrated=True)
    # a resumed sweep folder must not mix runs with and without the layer
    assert through.fingerprint() != plain.fingerprint()


def test_a_calibrated_session_records_the_settings_it_used_and_replays_them_exactly(tmp_path):
    cal = tmp_path / "cal.json"
    shutil.copyfile(GOLDEN_CALIBRATION, cal)
    assert main(["--batch", "--laps", "1", "--seed", "2", "--sim-profile", "stress",
                 "--calibration", str(cal), "--sessions-dir", str(tmp_path)]) == 0
    (session,) = [p for p in tmp_path.iterdir() if (p / "manifest.json").is_file()]
    manifest = json.loads((session / "manifest.json").read_text())
    used = manifest["config"]
    for key, value in _flat(CALIBRATED["stress"]).items():
        node = used
        for part in key.split("."):
            node = node[part]
        assert node == pytest.approx(value), key
    # the replay with the run's own settings (from its manifest) gives its filtered states
    rec = load_recording(session)
    assert rec.exact and rec.own_settings
    assert rec.cfg.filter.omega_bias_corr_s == CALIBRATED["stress"]["filter"]["omega_bias_corr_s"]
    again = reproduction(replay(rec))
    assert again["rows"] > 100 and again["equal"] == again["rows"], again


def test_the_default_law_and_the_session_names():
    assert Config().controller.name == ControllerConfig.name == "preview"
    from dozer_tui.assembly import session_label
    from dozer_tui.options import setup_for

    def label(*args: str) -> str:
        return session_label(setup_for(RunOptions.from_args(build_parser().parse_args(list(args)))))

    assert label() == "oval_sim-nominal_ff_kf_s1"  # the default law is not named
    assert label("--controller", "pid") == "oval_sim-nominal_pid_ff_kf_s1"
