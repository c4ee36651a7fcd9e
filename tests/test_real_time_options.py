"""--speed-factor paces the simulator only: with real instruments it is refused (exit 2, the
message says why), as the run goes in real time there."""

from __future__ import annotations

import pytest

from dozer_tui.cli import main


@pytest.mark.parametrize("extra", [["--batch"], []])  # batch, and the TUI before it starts
def test_a_speed_factor_with_real_instruments_is_refused(tmp_path, capsys, extra):
    code = main([*extra, "--total-station", "geocom:/dev/no-such-tty", "--box", "/dev/no-such-box",
                 "--speed-factor", "5", "--sessions-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "--speed-factor 5 paces the simulator only" in err and "real time" in err
    assert "Traceback" not in err and not list(tmp_path.iterdir())  # no session was started


def test_a_speed_factor_with_the_simulator_is_taken(tmp_path, capsys):
    code = main(["--batch", "--trajectory", str(_short_open_path(tmp_path)), "--speed-factor",
                 "1000", "--sessions-dir", str(tmp_path / "s")])
    assert code == 0, capsys.readouterr().err


def _short_open_path(tmp_path):
    points = tmp_path / "short.txt"
    # the shortest open path a run takes: run-in, a measured stretch and the stop (1.33 m)
    points.write_text("0 0\n0.75 0\n1.5 0\n")
    return points
