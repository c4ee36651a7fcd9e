"""One run assembly: the run arguments declared once, the configuration resolved once, one
dotted-key helper (core.config.overrides_at / value_at) for every override."""

from __future__ import annotations

import pytest

import core.config
from core.config import Config, build_config, overrides_at, value_at
from core.interfaces import ConfigError
from dozer_tui import options
from dozer_tui.cli import build_parser, main
from dozer_tui.options import RunOptions, config_overrides


def test_dotted_keys_to_a_table_and_back():
    table = overrides_at({"run.laps": 2, "controller.gains_precontrol.kp": 9000.0,
                          "run.seed": 7}, into={"run": {"laps": 1, "speed_mps": 0.2}})
    assert table == {"run": {"laps": 2, "speed_mps": 0.2, "seed": 7},
                     "controller": {"gains_precontrol": {"kp": 9000.0}}}
    cfg = build_config(overrides=table)
    assert value_at(cfg, "run.laps") == 2 and value_at(cfg, "controller.gains_precontrol.kp") == 9000.0
    base = {"run": {"laps": 1}}
    overrides_at({"run.laps": 5}, into=base)
    assert base == {"run": {"laps": 1}}  # `into` is copied, not changed
    with pytest.raises(ConfigError, match="unknown config key 'run.lapz'"):
        value_at(Config(), "run.lapz")
    with pytest.raises(ConfigError, match="is a table"):
        value_at(Config(), "controller.gains_precontrol")


def test_every_run_argument_reaches_its_config_key():
    args = build_parser().parse_args(
        ["--trajectory", "eight", "--alignment", "X", "--laps", "3", "--speed", "0.12",
         "--seed", "9", "--guided-point", "cg", "--controller", "lqr", "--no-precontrol",
         "--no-feedforward", "--no-filter"])
    assert config_overrides(args) == {
        "run": {"trajectory": "eight", "alignment": "X", "laps": 3, "speed_mps": 0.12, "seed": 9},
        "controller": {"guided_point": "cg", "name": "lqr", "precontrol": False,
                       "feedforward": False},
        "filter": {"enabled": False}}
    assert config_overrides(build_parser().parse_args([])) == {}


def test_the_batch_path_resolves_the_config_and_the_guided_point_once(tmp_path, monkeypatch,
                                                                      capsys):
    calls = {"build_config": 0, "guided_point_for": 0}

    def counted(name, fn):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return fn(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(options, "build_config", counted("build_config", core.config.build_config))
    import core.runner.plan as plan

    monkeypatch.setattr(plan, "guided_point_for", counted("guided_point_for", plan.guided_point_for))
    assert main(["--batch", "--laps", "1", "--no-precontrol", "--sessions-dir", str(tmp_path)]) == 0
    assert calls == {"build_config": 1, "guided_point_for": 1}
    assert "True CG path" in capsys.readouterr().out  # the title from the run's own guided point


def test_the_options_keep_their_config_until_a_choice_changes(tmp_path):
    args = build_parser().parse_args(["--laps", "2", "--sessions-dir", str(tmp_path)])
    opts = RunOptions.from_args(args)
    first = opts.config
    assert opts.to_config() is first and opts.laps == 2
    opts.laps = 3  # as the Trajectory screen sets it
    assert opts.to_config().run.laps == 3 and opts.config is not first
    opts.sim_profile = "stress"  # as the Connect screen sets it: the profile is resolved again
    cfg = opts.to_config()
    assert cfg.run.sim_profile == "stress" and cfg.run.laps == 3
    assert cfg.plant == build_config("stress").plant
