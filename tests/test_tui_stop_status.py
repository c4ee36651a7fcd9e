"""The operator's normal stop (`x` on the Live screen) is recorded as "stopped", not as an
emergency stop."""

from __future__ import annotations

from test_tui_run import _start_slow_run, screen_name, wait_for_summary
from waits import wait_until_ui as wait_until

from core.session import load_session
from dozer_tui.options import RunOptions
from dozer_tui.tui.app import DozerApp


async def test_x_on_the_live_screen_is_a_stop_not_an_abort(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await _start_slow_run(app, pilot)
        await pilot.press("x")
        await wait_until(pilot, lambda: app.runner.wait(0))
        await wait_for_summary(app, pilot)
        assert screen_name(app) == "SummaryScreen"
    session = load_session(app.run_ctx.session_path)
    assert session.status == "stopped"
    assert session.manifest["exit_reason"] == "stopped by the operator"
    assert app.run_ctx.inst.sink.stopped
