"""The Calibration screen, by idea: `screen` (the screen: plan form, run, result, library),
`plan` (the plan form's parsing and text), `plots` (the curves, the floor, a fitted circle),
`library` (the saved calibrations), `dialog` (the operator's reposition dialog). The drives
themselves run in `dozer_tui.services.CalibrationJob`."""

from .dialog import RepositionDialog
from .screen import CalibrationScreen

__all__ = ["CalibrationScreen", "RepositionDialog"]
