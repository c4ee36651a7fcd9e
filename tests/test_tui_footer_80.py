"""The footer at 80 columns (issue 20): on every screen the app's keys (the screens F2-F7, help,
the message log, E-STOP, Quit) are whole in the group docked at the right edge, Quit last, and
every key the screen shows lies whole before that group; none is cut or covered."""

from __future__ import annotations

import functools

import pytest
from waits import wait_until_ui

from dozer_tui.options import RunOptions
from dozer_tui.tui.app import DozerApp

wait_until = functools.partial(wait_until_ui, timeout=10.0)

SCREENS = (("f2", "ConnectScreen"), ("f3", "CalibrationScreen"), ("f4", "TrajectoryScreen"),
           ("f5", "LiveScreen"), ("f6", "SummaryScreen"), ("f7", "SessionsScreen"))
APP_KEYS = ("f2", "f1", "f8", "ctrl+e", "q")  # in this order at the right edge


@pytest.mark.parametrize("key,name", SCREENS, ids=[name for _, name in SCREENS])
async def test_every_footer_key_is_whole_at_80_columns(tmp_path, key, name):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press(key)
        await wait_until(pilot, lambda: type(app.screen).__name__ == name)
        await wait_until(pilot, lambda: any(fk.key == "q" and fk.region.width
                                            for fk in app.screen.query("FooterKey")))
        group = app.screen.query_one("KeysFooter .pinned")
        keys = list(app.screen.query("FooterKey"))
        pinned = [fk for fk in keys if fk.parent is group]
        own = [fk for fk in keys if fk.parent is not group]
        assert [fk.key for fk in pinned] == list(APP_KEYS), name
        assert group.region.right == 80
        for fk in keys:  # whole: drawn as wide as its text, inside the terminal
            assert fk.region.width == fk.outer_size.width > 0 and fk.region.right <= 80, fk.key
        text_from = group.content_region.x  # the group's padding column is not for a key
        for fk in own:
            assert fk.region.right <= text_from - 1, (name, fk.key, fk.description)  # and a gap
        assert own, name  # the screen's own keys are still there
