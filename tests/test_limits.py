"""Limits raised through the environment (core.limits.env_limit): unset or blank is the default,
a whole number or a positive number is the limit, anything else one message naming the variable
and its value, as each reader's error (the path length, the sweep sizes, the pool's jobs)."""

from __future__ import annotations

import pytest

from core.interfaces import ConfigError
from core.limits import env_limit
from core.trajectory.geometry import MAX_PATH_ENV, MAX_PATH_LENGTH_M, TrajectoryError, max_path_length_m
from dozer_tui.experiments.plan import limit
from dozer_tui.experiments.pool import max_jobs

NAME = "DOZER_TUI_TEST_LIMIT"


@pytest.mark.parametrize("text, cast, value", [
    (None, int, 7), ("", int, 7), ("  ", float, 7), ("12", int, 12), (" 3 ", int, 3),
    ("0.25", float, 0.25), ("1e3", float, 1000.0)])
def test_a_limit_or_the_default(monkeypatch, text, cast, value):
    if text is not None:
        monkeypatch.setenv(NAME, text)
    else:
        monkeypatch.delenv(NAME, raising=False)
    got = env_limit(NAME, 7, cast)
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize("text, cast, expected", [
    ("0", int, "a whole number of at least 1"), ("-2", int, "a whole number of at least 1"),
    ("2.5", int, "a whole number of at least 1"), ("lots", int, "a whole number of at least 1"),
    ("0", float, "a positive number of km"), ("nan", float, "a positive number of km"),
    ("inf", float, "a positive number of km"), ("-1", float, "a positive number of km")])
def test_anything_else_is_one_message_naming_the_variable(monkeypatch, text, cast, expected):
    monkeypatch.setenv(NAME, text)
    with pytest.raises(TrajectoryError) as info:
        env_limit(NAME, 7, cast, TrajectoryError, unit="km" if cast is float else "")
    assert str(info.value) == f"{NAME}={text!r}: expected {expected}"


def test_the_readers_read_through_it(monkeypatch):
    for name in (MAX_PATH_ENV, "DOZER_TUI_MAX_RUNS", "DOZER_TUI_MAX_JOBS"):
        monkeypatch.delenv(name, raising=False)
    assert max_path_length_m() == MAX_PATH_LENGTH_M and limit("runs") == 100_000
    monkeypatch.setenv(MAX_PATH_ENV, "0.5")
    monkeypatch.setenv("DOZER_TUI_MAX_RUNS", "11")
    monkeypatch.setenv("DOZER_TUI_MAX_JOBS", "3")
    assert (max_path_length_m(), limit("runs"), max_jobs()) == (500.0, 11, 3)
    for name, read, error in ((MAX_PATH_ENV, max_path_length_m, TrajectoryError),
                              ("DOZER_TUI_MAX_RUNS", lambda: limit("runs"), ConfigError),
                              ("DOZER_TUI_MAX_JOBS", max_jobs, ConfigError)):
        monkeypatch.setenv(name, "none")
        with pytest.raises(error, match=f"^{name}='none': expected a "):
            read()
