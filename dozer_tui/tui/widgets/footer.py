"""The footer of every screen: the screen's own keys first, the app's keys always visible.

Textual's footer lists the keys left to right and cuts what does not fit; with a screen's seven
keys a 60-column footer lost `q Quit`, and at 80 columns `F2-F7` and `f8 Log`. This one keeps the
pinned keys (PINNED_ACTIONS: the screens, help, the message log, E-STOP and Quit, in that order,
Quit at the right edge) in a group docked at the right edge, so that only the screen's keys can be
cut; below COMPACT_BELOW_COLUMNS it drops the keys' padding. The pinned group takes 46 columns:
at 80 columns every screen's shown keys fit in the 34 left (a key a screen's buttons already name
is not shown); help (F1) lists every key, shown or not.
"""

from __future__ import annotations

import asyncio

from textual.app import ComposeResult
from textual.containers import HorizontalGroup
from textual.widgets import Footer
from textual.widgets._footer import FooterKey

# the app's actions (binding.action without a namespace or arguments), in their order at the right
PINNED_ACTIONS = ("goto", "help", "message_log", "estop", "quit")
QUIT_ANYWHERE = "ctrl+q"  # the app's priority binding of quit: no widget takes it as text
COMPACT_BELOW_COLUMNS = 100  # narrower: keys without padding, so that more of them fit


class KeysFooter(Footer):
    DEFAULT_CSS = """
    KeysFooter .pinned { dock: right; width: auto; height: 1; padding-left: 1;
                         background: $footer-background; }
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._recomposing = asyncio.Lock()

    async def recompose(self) -> None:
        """One recompose at a time: two bindings changes in one refresh each schedule one, and
        interleaved (both removing, then both mounting) they left two sets of keys."""
        async with self._recomposing:
            await super().recompose()

    def on_resize(self, event) -> None:
        self.compact = event.size.width < COMPACT_BELOW_COLUMNS

    def compose(self) -> ComposeResult:
        pinned = []
        for widget in super().compose():
            action = getattr(widget, "action", None)  # a FooterKey's
            if action is not None and pinned_action(action) in PINNED_ACTIONS:
                pinned.append(widget)
            else:
                yield widget
        if not any(pinned_action(w.action) == "quit" for w in pinned):
            found = self.screen.active_bindings.get(QUIT_ANYWHERE)
            if found is not None:
                _node, binding, enabled, _tooltip = found
                pinned.append(FooterKey(binding.key, self.app.get_key_display(binding),
                                        binding.description, binding.action,
                                        disabled=not enabled).data_bind(compact=Footer.compact))
        if pinned:
            pinned.sort(key=lambda w: PINNED_ACTIONS.index(pinned_action(w.action)))
            with HorizontalGroup(classes="pinned"):
                yield from pinned


def pinned_action(action: str) -> str:
    """An action's name without its namespace and arguments: "app.goto('live')" -> "goto"."""
    return action.rsplit(".", 1)[-1].split("(", 1)[0]
