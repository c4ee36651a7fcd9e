"""Connect: the simulator (profile, seed, speed factor) or real instruments (ports, baud), and a
connection check (`instruments.check_connection`, in a thread worker): identity, lock state, rate.

A port that went away (an adapter pulled, a run aborted because its port vanished: a port this
program had open) is waited for: the check is tried again with backoff (drivers.reconnect), and
the result box shows the state ("port /dev/ttyUSB0 gone; retrying in 2 s (attempt 3 of 8)")
until the port is back and the check has run, or the attempts are used up. A name that was
never there is reported at once. Leaving the screen or testing again ends the waiting.
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass

from serial.tools.list_ports import comports
from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.message import Message
from textual.screen import Screen
from textual.widgets import Button, Input, Label, RadioButton, RadioSet, Select, Static

from core.interfaces import InstrumentError
from dozer_tui.instruments import check_connection
from dozer_tui.options import SPEED_FACTORS, RunOptions
from drivers.reconnect import Backoff, ReconnectCancelled, gone_ports, retry_with_backoff

from ..messages import ConnectionTested
from ..widgets.fields import FieldErrors, bounded_input
from ..widgets.footer import KeysFooter
from ..widgets.panels import StatusBar

OTHER_PORT = "__other__"


@dataclass
class ReconnectState(Message):
    """A port is missing and the check waits for it: what the result box shows meanwhile."""

    text: str
    cancel: threading.Event  # the check's: a state of a check given up on is not shown


def list_serial_ports() -> list[tuple[str, str]]:
    """(label, device) for the serial ports pyserial sees; ptys are not listed (type them)."""
    try:
        ports = sorted(comports(), key=lambda port: port.device)
    except Exception:
        return []
    out = []
    for port in ports:
        desc = port.description if port.description and port.description != "n/a" else ""
        out.append((f"{port.device}  {desc}".strip(), port.device))
    return out


class ConnectScreen(FieldErrors, Screen):
    LISTEN_S = 2.0  # how long the test collects positions to measure the rate
    BACKOFF = Backoff()  # waiting for a missing port: 8 tries, 0.5 s doubling to 8 s apart
    FIELDS_OF = "Connect (F2)"

    BINDINGS = [Binding("t", "test", "Test"), Binding("n", "next", "Next: trajectory")]

    DEFAULT_CSS = """
    ConnectScreen #form { height: 1fr; }
    ConnectScreen .row { height: auto; }
    ConnectScreen .row Label { width: 16; padding: 0 1 0 0; }
    ConnectScreen Input { width: 30; }
    ConnectScreen Select { width: 40; }
    ConnectScreen RadioSet { width: auto; }
    ConnectScreen #result { height: auto; min-height: 3; padding: 0 1; border: round $primary; }
    ConnectScreen #buttons { height: auto; margin: 1 0; }
    ConnectScreen #field-error { height: auto; color: $error; margin: 1 0 0 0; }
    ConnectScreen Button { margin: 0 2 0 0; }
    ConnectScreen #sim-box, ConnectScreen #real-box { height: auto; margin: 1 0 0 0; }
    """

    def compose(self) -> ComposeResult:
        ch = self.app.options
        ports = list_serial_ports()
        port_opts = ports + [("other (type below)", OTHER_PORT)]
        known = {d for _, d in ports}
        with VerticalScroll(id="form", can_focus=False):
            yield Static("[b]Connect[/b]: where positions come from and where commands go",
                         markup=True)
            with Horizontal(classes="row"):
                yield Label("Source")
                with RadioSet(id="source", compact=True):
                    yield RadioButton("Simulator", value=ch.source == "sim", id="src-sim")
                    yield RadioButton("Total station GeoCOM (Leica)", value=ch.source == "geocom",
                                      id="src-geocom")
                    yield RadioButton("SPS930 stream (Trimble)", value=ch.source == "sps930",
                                      id="src-sps930")
            with Vertical(id="sim-box"):
                with Horizontal(classes="row"):
                    yield Label("Profile")
                    yield Select([("nominal", "nominal"), ("stress", "stress")],
                                 value=ch.sim_profile, allow_blank=False, id="profile",
                                 compact=True)
                with Horizontal(classes="row"):
                    yield Label("Seed")
                    yield bounded_input(str(ch.seed), "run.seed", "seed", id="seed",
                                        compact=True)
                with Horizontal(classes="row"):
                    yield Label("Speed factor")
                    factors = sorted(set(SPEED_FACTORS) | {ch.speed_factor})
                    yield Select([(f"{f:g}x" + ("  (fast PC only)" if f > 20 else ""), f)
                                  for f in factors], value=ch.speed_factor,
                                 allow_blank=False, id="factor", compact=True)
            with Vertical(id="real-box"):
                with Horizontal(classes="row"):
                    yield Label("Station port")
                    yield Select(port_opts, value=ch.ts_port if ch.ts_port in known else OTHER_PORT,
                                 allow_blank=False, id="ts-port", compact=True)
                with Horizontal(classes="row"):
                    yield Label("  or path/URL")
                    yield Input(ch.ts_port if ch.ts_port not in known else "",
                                placeholder="/dev/ttyUSB0, socket://h:p", id="ts-url", compact=True)
                with Horizontal(classes="row"):
                    yield Label("Baud")
                    yield bounded_input(str(ch.baud or ""), "sps930.baud", "baud",
                                        valid_empty=True, placeholder="19200", id="baud",
                                        compact=True)
                with Horizontal(classes="row"):
                    yield Label("Box port")
                    yield Select(port_opts, value=ch.box_port if ch.box_port in known else OTHER_PORT,
                                 allow_blank=False, id="box-port", compact=True)
                with Horizontal(classes="row"):
                    yield Label("  or path/URL")
                    yield Input(ch.box_port if ch.box_port not in known else "",
                                placeholder="/dev/ttyACM0", id="box-url", compact=True)
            yield Static("", id="field-error")
            with Horizontal(id="buttons"):
                yield Button("Test connection (t)", id="test", variant="primary", compact=True)
                yield Button("Next: trajectory (n)", id="next", compact=True)
            yield Static("", id="result")
        yield StatusBar(id="status-bar")
        yield KeysFooter()

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._cancel = threading.Event()  # ends the current check's waiting for a port

    def wait_retry(self, delay_s: float, cancel: threading.Event) -> bool:
        """The backoff's wait between two tries; True when the waiting was ended (tests replace
        it with one that takes no time)."""
        return cancel.wait(delay_s)

    def on_mount(self) -> None:
        self.query_one("#source", RadioSet).focus()
        self._show_source()
        self._show_result()
        self.show_field_errors()

    def _show_source(self) -> None:
        sim = self.app.options.simulated
        self.query_one("#sim-box").display = sim
        self.query_one("#real-box").display = not sim

    def _show_result(self, lines: list[str] | None = None) -> None:
        ch = self.app.options
        text = "\n".join(lines) if lines else ("simulator: nothing to test; press n" if ch.simulated
                                               else "press t to test the instruments")
        self.query_one("#result", Static).update(text)

    @on(RadioSet.Changed, "#source")
    def _source(self, event: RadioSet.Changed) -> None:
        self.app.options.source = (event.pressed.id or "src-sim").removeprefix("src-")
        self._show_source()
        self._show_result()
        note = self.app.options.real_time_note()
        if note:  # the factor's field is hidden with the simulator's: say what becomes of it
            self.app.notify(note, severity="warning")
        else:  # every change of source is said, so that no note of another source stays
            ch = self.app.options
            self.app.notify(f"source: simulator, speed factor {ch.speed_factor:g}x"
                            if ch.simulated else f"source: {ch.source}, real time")

    @on(Select.Changed)
    def _select(self, event: Select.Changed) -> None:
        ch = self.app.options
        if event.select.id == "profile":
            ch.sim_profile = str(event.value)
        elif event.select.id == "factor":
            ch.speed_factor = float(event.value)
        elif event.select.id in ("ts-port", "box-port"):
            self._ports()

    @on(Input.Changed)
    def _input(self, event: Input.Changed) -> None:
        ch = self.app.options
        if event.input.id == "seed":
            if self.field_checked(event):  # a failing value is marked, never kept
                ch.seed = int(event.value)
        elif event.input.id == "baud":
            if self.field_checked(event):
                ch.baud = int(event.value) if event.value.strip() else None
        else:
            self._ports()

    def _ports(self) -> None:
        ch = self.app.options
        for sel, url, attr in (("#ts-port", "#ts-url", "ts_port"),
                               ("#box-port", "#box-url", "box_port")):
            value = self.query_one(sel, Select).value
            typed = self.query_one(url, Input).value.strip()
            setattr(ch, attr, typed if (value == OTHER_PORT or typed) else str(value))

    @on(Button.Pressed, "#test")
    def action_test(self) -> None:
        ch = self.app.options
        errors = self.field_errors_here()
        if errors:
            self._show_result(["NOT READY", *errors])
            return
        if ch.simulated:
            self._show_result([f"simulator ready: profile {ch.sim_profile}, seed {ch.seed}, "
                               f"speed factor {ch.speed_factor:g}x"])
            return
        self._show_result([f"testing {ch.source} on {ch.ts_port or '?'} and the box on "
                           f"{ch.box_port or '?'} ..."])
        self._cancel.set()  # a check still waiting for a port gives way to this one
        self._cancel = threading.Event()
        self._check(dataclasses.replace(ch), self._cancel)  # a copy: the form may change

    def on_screen_suspend(self) -> None:
        """Leaving the screen ends the waiting (a run may open these ports next) and any check
        under way: its result would not be shown."""
        if not self._cancel.is_set():
            self._cancel.set()
            self._show_result(["the test ended when the screen was left; press t to test again"])

    @work(thread=True, exclusive=True, group="connect-test", exit_on_error=False)
    def _check(self, options: RunOptions, cancel: threading.Event) -> None:
        ports = [p for p in (options.ts_port, options.box_port) if p]

        def attempt() -> tuple[bool, list[str]]:
            ok, lines = check_connection(options, self.LISTEN_S)
            gone = [] if ok else gone_ports(ports)
            if gone:  # a port went away during the check: wait for it again
                raise InstrumentError(f"port {gone[0]} gone")
            return ok, lines

        try:
            gone = gone_ports(ports)
            if gone:
                raise InstrumentError(f"port {gone[0]} gone")
            result = attempt()
        except InstrumentError as exc:
            try:
                result = retry_with_backoff(
                    attempt, ports=ports, backoff=self.BACKOFF,
                    wait=lambda delay_s: self.wait_retry(delay_s, cancel),
                    report=lambda text: self.post_message(ReconnectState(text, cancel)),
                    problem=str(exc))
            except ReconnectCancelled:
                return
            except InstrumentError as gave_up:
                result = (False, [str(gave_up)])
        except Exception as exc:  # a driver bug must not take the app down
            result = (False, [f"test failed: {exc}"])
        if not cancel.is_set():
            self.post_message(ConnectionTested(*result))

    def on_reconnect_state(self, message: ReconnectState) -> None:
        if message.cancel is self._cancel and not self._cancel.is_set():
            self._show_result(["WAITING FOR THE PORT", message.text,
                               "the test runs when it is back; t tests again now"])

    def on_connection_tested(self, message: ConnectionTested) -> None:
        self._show_result(["OK" if message.ok else "NOT OK", *message.lines])

    @on(Button.Pressed, "#next")
    def action_next(self) -> None:
        if not self.refuse_with_field_errors("going on"):
            self.app.goto("trajectory")
