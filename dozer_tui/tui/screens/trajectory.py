"""Trajectory: a built-in shape, a point file or a LandXML alignment, loaded as the command line
loads it (`load_trajectory` with the alignment name and the configured fit residual limit); its
preview coloured by segment type, length, minimum radius, start pose, the elements and the fit's
residuals (as `trajectory show`) and the segment table; the road-to-model choices (a section by
the design's stations, the scale, the placement on the lab floor: `core.trajectory.transform`),
applied as a run applies them, with the fit on the floor; and the run settings (laps, speed,
pre-control, filter)."""

from __future__ import annotations

import math

from rich.text import Text
from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.screen import Screen
from textual.widgets import Button, Checkbox, DataTable, Input, Label, Select, Static

from core.lab import Floor
from core.palette import SEGMENT_COLOURS
from core.trajectory import builtin_names, load_trajectory
from core.trajectory.closure import closure_tolerance
from core.trajectory.transform import floor_misfit, for_run, parse_place, parse_scale, parse_stations, transform_of

from ..widgets.fields import AtMost, FieldErrors, ParsedBy, bounded_input
from ..widgets.footer import KeysFooter
from ..widgets.panels import StateCheckbox, StatusBar
from ..widgets.plot import PlotView, Series

FILE = "__file__"


def segment_series(points: dict) -> list[Series]:
    """One scatter series per segment type from Trajectory.points() columns, labelled with its
    type: the plot's legend is drawn from the series, in the colours they are drawn in."""
    seg = [str(s) for s in points["segment"]]
    out = []
    for kind, colour in SEGMENT_COLOURS.items():
        idx = [i for i, s in enumerate(seg) if s == kind]
        if idx:
            out.append(Series([float(points["e_m"][i]) for i in idx],
                              [float(points["n_m"][i]) for i in idx], kind, colour, "scatter"))
    return out


def design_lines(traj) -> list[str]:
    """What `trajectory show` says of the elements: their count and origin, the conversion of
    the file's units, the fit's residuals with the line of the worst point, how a loop was
    closed within the closure tolerance; [] for a built-in."""
    closure = [] if traj.closure is None else [traj.closure.short()]
    design = traj.design
    if design is None:
        return closure
    a = design.alignment
    lines = [f"{len(a.specs)} elements, {design.how}"]
    if design.units:
        lines.append(f"units: {design.units}")
    if a.rms_m is not None:
        lines.append(f"fit RMS {a.rms_m * 1e3:.2f}, max {a.max_m * 1e3:.2f} mm (line {design.worst_line})")
    t = transform_of(traj)
    if t is not None:
        lines += [f"design sta {t.from_station_m:.3f}..{t.to_station_m:.3f} m, 1:{t.scale:g}",
                  f"turned {math.degrees(t.rotation_rad):+.2f} deg, centre E {t.floor_pivot[0]:.2f} "
                  f"N {t.floor_pivot[1]:.2f} m"]
    return lines + closure


# the road-to-model fields: (id = the RunOptions field, label, placeholder, parser)
TRANSFORM_FIELDS = (("stations", "Stations", "FROM:TO (all)", parse_stations),
                    ("scale", "Scale", "1:N", parse_scale),
                    ("place", "Place", "centre | E,N,ROT_DEG", parse_place))


def _floor_line(traj, floor: Floor) -> str:
    """Whether the path fits on the lab floor, as the run's load checks it."""
    why = floor_misfit(traj, floor)
    if not why:
        return f"on the lab floor {floor.extent_m[0]:g} x {floor.extent_m[1]:g} m"
    return f"does not fit the floor: {why}; see Stations, Scale, Place"


class TrajectoryScreen(FieldErrors, Screen):
    BINDINGS = [Binding("l", "file_field", "File"), Binding("n", "next", "Next: live"),
                Binding("escape", "leave_field", "Leave field", show=False)]

    # the fields a run must not change under it (locked while a run is active)
    SETTINGS = ("#shape", "#path", "#alignment", "#stations", "#scale", "#place", "#load", "#laps",
                "#speed", "#precontrol", "#filter")
    locked = False
    load_failed = False  # the info box shows a load's error (cleared by a load that works)
    FIELDS_OF = "Trajectory (F4)"

    DEFAULT_CSS = """
    TrajectoryScreen #left { width: 34; }
    TrajectoryScreen .row { height: auto; }
    TrajectoryScreen .row Label { width: 12; padding: 0 1 0 0; }
    TrajectoryScreen Input { width: 24; }
    TrajectoryScreen Select { width: 24; }
    TrajectoryScreen #info { height: auto; padding: 0 1; }
    TrajectoryScreen #segments { height: 8; }
    TrajectoryScreen #preview { min-height: 7; }
    TrajectoryScreen Button { margin: 1 0 0 0; }
    TrajectoryScreen #locked { height: auto; color: $warning; display: none; }
    TrajectoryScreen #field-error { height: auto; color: $error; }
    TrajectoryScreen #locked.-shown { display: block; }
    """

    def compose(self) -> ComposeResult:
        ch = self.app.options
        names = list(builtin_names())
        opts = [(n, n) for n in names] + [("point file ...", FILE)]
        is_builtin = ch.trajectory in names
        with Horizontal():
            with VerticalScroll(id="left", can_focus=False):
                yield Static("[b]Trajectory[/b] and run settings", markup=True)
                with Horizontal(classes="row"):
                    yield Label("Shape")
                    yield Select(opts, value=ch.trajectory if is_builtin else FILE,
                                 allow_blank=False, id="shape", compact=True)
                with Horizontal(classes="row"):
                    yield Label("File")
                    yield Input("" if is_builtin else ch.trajectory, placeholder="points.csv",
                                id="path", compact=True)
                with Horizontal(classes="row"):
                    yield Label("Alignment")
                    yield Input(ch.alignment, placeholder="of a LandXML file", id="alignment",
                                compact=True)
                for name, label, hint, parse in TRANSFORM_FIELDS:
                    with Horizontal(classes="row"):
                        yield Label(label)
                        yield Input(getattr(ch, name), placeholder=hint, id=name, compact=True,
                                    validators=[ParsedBy(parse, label.lower())])
                yield Button("Load file (enter)", id="load", compact=True)
                with Horizontal(classes="row"):
                    yield Label("Laps")
                    yield bounded_input(str(ch.laps), "run.laps", "laps", id="laps",
                                        compact=True)
                with Horizontal(classes="row"):
                    yield Label("Speed m/s")
                    yield bounded_input(f"{ch.speed_mps:g}", "run.speed_mps", "speed",
                                        parse=float, unit="m/s", id="speed", compact=True,
                                        also=[AtMost(self._top_speed_mps, "speed", "m/s")])
                yield Static("", id="field-error")
                yield Static("", id="locked")
                # compact: Textual's focus border on a one-row checkbox hid its label and state
                yield StateCheckbox("Pre-control (feed-forward)", ch.precontrol,
                                    id="precontrol", compact=True)
                yield StateCheckbox("Kalman filter", ch.filter, id="filter", compact=True)
                yield Button("Next: live (n)", id="next", variant="primary", compact=True)
            with Vertical():
                yield PlotView(ascii=ch.ascii, title="preview (E, N) [m]", equal_aspect=True,
                               id="preview")
                yield Static("", id="info")
                yield DataTable(id="segments", cursor_type="row", zebra_stripes=True)
        yield StatusBar(id="status-bar")
        yield KeysFooter()

    def _top_speed_mps(self) -> float:
        """The vehicle's top track speed (a run's speed may not exceed it)."""
        try:
            return self.app.options.to_config().vehicle.max_track_speed_mps
        except Exception:
            return float("inf")  # a bad configuration is said where it is loaded

    def on_mount(self) -> None:
        self.show_field_errors()
        table = self.query_one("#segments", DataTable)
        # short headers, so that all six columns fit beside the settings at 80 columns: where
        # the segment starts [m], its length [m], its curvature at start and end [1/m]
        table.add_columns("#", "kind", "at m", "len m", "kappa0", "kappa1")
        self._load(self.app.options.trajectory)
        self._sync_lock()
        self.set_interval(0.5, self._sync_lock)

    def on_screen_resume(self) -> None:
        self._sync_lock()
        if self.load_failed and not self.locked:
            # what failed may have been fixed elsewhere (a choice on Connect): no stale red text
            self._load(self.app.options.trajectory)

    def _sync_lock(self) -> None:
        """Settings are read when a run starts: while one is active they cannot be changed."""
        locked = self.app.run_active or self.app._starting.is_set()
        if locked == self.locked:
            return
        self.locked = locked
        for sel in self.SETTINGS:
            self.query_one(sel).disabled = locked
        note = self.query_one("#locked", Static)
        note.update("locked: a run is active (F5, x stops it)" if locked else "")
        note.set_class(locked, "-shown")

    def _load(self, name_or_path: str, alignment: str | None = None, typed: bool = False) -> None:
        """Load a built-in or file as a run would; `alignment`: of a LandXML file (None: the
        chosen one), ignored for other files; `typed`: the path and alignment fields hold what
        the operator typed, which a failed load leaves there to be corrected (a LandXML file of
        two alignments needs the name added, not the path typed again)."""
        info = self.query_one("#info", Static)
        if not name_or_path:
            info.update("choose a shape or press l, type a point-file path and enter")
            return
        ch = self.app.options
        is_xml = name_or_path.strip().lower().endswith(".xml")
        alignment = (ch.alignment if alignment is None else alignment.strip()) if is_xml else ""
        try:
            cfg = ch.to_config()
            traj = for_run(load_trajectory(name_or_path, alignment, cfg.run.max_fit_residual_m,
                                           closure_tolerance(cfg)), cfg)
        except Exception as exc:
            # the active shape stays: the fields show it again, the error says what failed
            if not typed:
                self._show_active()
            self.load_failed = True
            info.update(Text(f"cannot load {name_or_path}: {exc}\n"
                             f"still active: {self.app.options.trajectory}", style="red"))
            return
        ch.trajectory, ch.alignment = name_or_path, alignment
        ch.trajectory_obj = traj
        self.load_failed = False
        pts = traj.points(0.05)
        self.query_one("#preview", PlotView).set_series(
            segment_series(pts), title="preview (E, N) [m]")
        e0, n0, h0 = traj.start_pose()
        bb = traj.bounding_box()
        # short lines, each whole in the 44 columns beside the settings at 80x24
        lines = [f"{traj.name}: {'closed' if traj.closed else 'open'}, length {traj.length_m:.2f} m",
                 f"min radius {traj.min_radius_m():.2f} m, box {bb[2] - bb[0]:.2f} x {bb[3] - bb[1]:.2f} m",
                 f"start E {e0:.2f} N {n0:.2f} m, {math.degrees(h0):.1f} deg",
                 *design_lines(traj), _floor_line(traj, Floor.of(cfg)),
                 "kappa0/1: curvature at start/end [1/m]"]
        info.update("\n".join(lines))
        table = self.query_one("#segments", DataTable)
        table.clear()
        for i, row in enumerate(traj.segment_table(), start=1):
            table.add_row(str(i), str(row.get("kind", "")), f"{row.get('start_m', 0):.2f}",
                          f"{row.get('length_m', 0):.2f}", f"{row.get('kappa_start', 0):.3f}",
                          f"{row.get('kappa_end', 0):.3f}")

    def _show_active(self) -> None:
        """The shape, file and alignment fields set back to the active trajectory."""
        active = self.app.options.trajectory
        builtin = active in builtin_names()
        shape = self.query_one("#shape", Select)
        with shape.prevent(Select.Changed):
            shape.value = active if builtin else FILE
        self.query_one("#path", Input).value = "" if builtin else active
        self.query_one("#alignment", Input).value = self.app.options.alignment

    @on(Select.Changed, "#shape")
    def _shape(self, event: Select.Changed) -> None:
        if self.locked:
            self._show_active()  # the field keeps showing what the run drives
            return
        if event.value != FILE:
            self._load(str(event.value))
        else:
            self.action_file_field()

    @on(Input.Submitted, "#stations")
    @on(Input.Submitted, "#scale")
    @on(Input.Submitted, "#place")
    def _transform_submitted(self, event: Input.Submitted) -> None:
        """Enter in a road-to-model field: the active trajectory again, with the new choices."""
        if not self.locked and not self.field_errors_here():
            self._load(self.app.options.trajectory)

    @on(Input.Submitted, "#path")
    @on(Input.Submitted, "#alignment")
    @on(Button.Pressed, "#load")
    def action_load(self) -> None:
        if self.locked:
            self.notify("a run is active: the trajectory cannot change now", severity="warning")
            return
        path = self.query_one("#path", Input).value.strip()
        shape = self.query_one("#shape", Select)
        with shape.prevent(Select.Changed):
            shape.value = FILE
        self._load(path, self.query_one("#alignment", Input).value, typed=True)

    def action_file_field(self) -> None:
        """`l`: to the point-file field; enter loads the file typed there."""
        if self.locked:
            self.notify("a run is active: the trajectory cannot change now", severity="warning")
            return
        self.query_one("#path", Input).focus()

    def action_leave_field(self) -> None:
        """Escape: out of a text field, so that the screen's keys work again."""
        if isinstance(self.focused, Input):
            self.query_one("#shape", Select).focus()

    @on(Input.Changed)
    def _settings(self, event: Input.Changed) -> None:
        if self.locked:
            return
        transform = event.input.id in ("stations", "scale", "place")
        if event.input.id not in ("laps", "speed") and not transform or not self.field_checked(event):
            return  # a failing value is marked and said, never kept nor replaced
        ch = self.app.options
        if transform:
            setattr(ch, event.input.id, event.value.strip())
            # the loaded path was brought to the floor with the old choices: a run loads it
            # again (enter here shows it)
            ch.trajectory_obj = None
        elif event.input.id == "laps":
            ch.laps = int(event.value)
        else:
            ch.speed_mps = float(event.value)

    @on(Checkbox.Changed)
    def _switch(self, event: Checkbox.Changed) -> None:
        if self.locked:
            return
        setattr(self.app.options, event.checkbox.id, event.value)

    @on(Button.Pressed, "#next")
    def action_next(self) -> None:
        if not self.refuse_with_field_errors("going on"):
            self.app.goto("live")
