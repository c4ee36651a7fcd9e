"""`dozer-tui bench` and its helpers (the figures themselves are printed, never asserted)."""

import pytest

from core.session import SessionWriter
from dozer_tui import cli
from dozer_tui.latency import epoch_to_command_s


def test_epoch_to_command_pairs_each_cycle_with_its_set_frame(tmp_path):
    w = SessionWriter(tmp_path, "lat", {})
    for t_s, age in ((1.0, 0.030), (1.1, 0.045), (1.2, float("nan"))):
        w.sample({"t_s": t_s, "lap": 1, "segment": "straight", "meas_age_s": age})
    w.close("aborted", "test")
    (w.path / "rc_box_raw.log").write_text(
        "# t_s\tdir\tline\tnote\n"
        "1.002000\tTX\t$SET,1,1.075,1.075*00\n"
        "1.004000\tRX\t$ACK,1,1.075,1.075,0*00\n"
        "1.050000\tTX\t$WDG,2,300*00\n"
        "1.103000\tTX\t$SET,3,1.070,1.080*00\n", encoding="ascii")
    lat = epoch_to_command_s(w.path)
    assert lat == pytest.approx([0.032, 0.048])  # the NaN-aged cycle has no epoch


def test_unknown_bench_section_is_a_clear_error(capsys):
    assert cli.main(["bench", "--only", "realtime,warp"]) == 2
    err = capsys.readouterr().err
    assert "warp" in err and "Traceback" not in err


def test_child_peak_rss_is_the_childs_own(tmp_path):
    from dozer_tui.benchmarks.resources import child_peak_rss

    ballast = bytearray(400 * 2 ** 20)  # this process's memory must not count
    row = child_peak_rss(["sessions", "list", "--sessions-dir", str(tmp_path)])
    del ballast
    assert row["exit_code"] == 0, row
    assert 5.0 < row["peak_rss_mib"] < 400.0 and row["within_limit"] in (True, False)
