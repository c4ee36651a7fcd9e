"""Fields checked as they are typed: a value is held against its range in core.config.BOUNDS on
every key, the field is marked (Textual's `-invalid`) and the screen says the range. A value that
fails never reaches the options, and the app keeps every failing field (`DozerApp.field_errors`)
so that a run cannot start with it and no other screen blames the options for it.

One path: the ranges are BOUNDS' (the command line and the config file check the same)."""

from __future__ import annotations

import math
from collections.abc import Callable

from textual.validation import ValidationResult, Validator
from textual.widgets import Input, Static

from core.config import BOUNDS
from core.interfaces import ConfigError


def range_text(key: str, scale: float = 1.0, unit: str = "") -> str:
    """BOUNDS[key]'s range in the field's unit (the value typed times `scale` is the SI one)."""
    bound = BOUNDS[key]

    def num(x: float) -> str:
        if isinstance(x, int) and scale == 1.0:
            return str(x)
        x = x / scale
        return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"

    text = (f"{'(' if bound.lo_open else '['}{num(bound.lo)}, {num(bound.hi)}"
            f"{')' if bound.hi_open else ']'}")
    return f"{text} {unit}".rstrip()


class InBounds(Validator):
    """The text as one number of `key`'s range; `parse`: int or float; `scale`: typed -> SI."""

    def __init__(self, key: str, what: str, parse: Callable[[str], float] = int,
                 scale: float = 1.0, unit: str = "") -> None:
        super().__init__()
        self.key, self.what, self.parse, self.scale, self.unit = key, what, parse, scale, unit

    def validate(self, value: str) -> ValidationResult:
        text = value.strip()
        kind = "a whole number" if self.parse is int else "a number"
        span = range_text(self.key, self.scale, self.unit)
        if not text:
            return self.failure(f"{self.what}: empty; type {kind} in {span}")
        try:
            number = self.parse(text)
        except ValueError:
            return self.failure(f"{self.what}: '{text}' is not {kind}; type one in {span}")
        if isinstance(number, float) and not math.isfinite(number):
            return self.failure(f"{self.what}: '{text}' is not {kind}; type one in {span}")
        if not BOUNDS[self.key].admits(number * self.scale if self.scale != 1.0 else number):
            return self.failure(f"{self.what} {text} is out of range {span}")
        return self.success()


class AtMost(Validator):
    """A number at most `limit()` (a limit of the configuration, e.g. the vehicle's top speed)."""

    def __init__(self, limit: Callable[[], float], what: str, unit: str = "") -> None:
        super().__init__()
        self.limit, self.what, self.unit = limit, what, unit

    def validate(self, value: str) -> ValidationResult:
        try:
            number = float(value)
        except ValueError:
            return self.success()  # InBounds says what is wrong with it
        limit = self.limit()
        if number > limit:
            return self.failure(f"{self.what} {value.strip()} is above the most, "
                                f"{limit:g} {self.unit}".rstrip())
        return self.success()


class ParsedBy(Validator):
    """Text that `parse` accepts (a parser raising ConfigError with the message to show), e.g.
    the transform's FROM:TO, 1:N and E,N,ROT_DEG; `what` names the field."""

    def __init__(self, parse: Callable[[str], object], what: str) -> None:
        super().__init__()
        self.parse, self.what = parse, what

    def validate(self, value: str) -> ValidationResult:
        try:
            self.parse(value)
        except ConfigError as exc:
            return self.failure(f"{self.what}: {exc}")
        return self.success()


def bounded_input(value: str, key: str, what: str, *, parse=int, scale: float = 1.0,
                  unit: str = "", valid_empty: bool = False, also=(), **kwargs) -> Input:
    """An Input checked against BOUNDS[key] on every change (empty fails unless `valid_empty`:
    an emptied field keeps nothing silently)."""
    kind = "integer" if parse is int else "number"
    return Input(value, type=kind, validators=[InBounds(key, what, parse, scale, unit), *also],
                 valid_empty=valid_empty, tooltip=f"{what}: {range_text(key, scale, unit)}",
                 **kwargs)


class FieldErrors:
    """A Screen mixin: the screen's failing fields, shown in its `#field-error` Static and kept
    in the app's `field_errors` (keyed "Screen: field id") for the run's start to refuse."""

    FIELDS_OF = "screen"  # the name the app's messages give this screen ("Connect (F2)")

    def field_checked(self, event: Input.Changed) -> bool:
        """Mark the field of `event`; True when its value may be used."""
        result = event.validation_result
        key = f"{self.FIELDS_OF}: {event.input.id}"
        errors = self.app.field_errors
        ok = result is None or result.is_valid
        if ok:
            errors.pop(key, None)
        else:
            errors[key] = result.failure_descriptions[0]
        self.show_field_errors()
        return ok

    def field_errors_here(self) -> list[str]:
        prefix = f"{self.FIELDS_OF}: "
        return [text for key, text in self.app.field_errors.items() if key.startswith(prefix)]

    def show_field_errors(self) -> None:
        mine = self.field_errors_here()
        box = self.query_one("#field-error", Static)
        box.update("\n".join(mine))
        box.display = bool(mine)

    def refuse_with_field_errors(self, doing: str) -> bool:
        """True (and a message) when a field of this screen fails: `doing` waits for it."""
        mine = self.field_errors_here()
        if mine:
            self.app.notify(f"{mine[0]}: fix it before {doing}", severity="warning")
        return bool(mine)
