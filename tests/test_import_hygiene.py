"""core/ and drivers/ load without textual; --batch never imports it; the bare package names
resolve to this project's folders."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEADLESS = ["core.config", "core.vehicle", "core.trajectory", "core.kalman", "core.controller",
            "core.plant", "core.runner", "core.session", "core.analysis", "core.calibration",
            "core.calibration_run", "core.circlefit", "drivers.simulated", "drivers.geocom",
            "drivers.geocom_emulator", "drivers.rcbox", "drivers.rcbox_emulator", "drivers.sps930",
            "dozer_tui.cli", "dozer_tui.compose", "dozer_tui.commands.batch"]


@pytest.mark.parametrize("module", HEADLESS)
def test_headless_module_does_not_import_textual(module):
    code = (f"import sys, importlib; importlib.import_module({module!r}); "
            "bad = [m for m in ('textual', 'rich', 'textual_plotext') if m in sys.modules]; "
            "print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""


def test_core_does_not_import_drivers_or_tui():
    code = ("import sys, core.runner, core.calibration_run, core.session; "
            "print([m for m in sys.modules if m.startswith(('drivers', 'dozer_tui'))])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert out.stdout.strip() == "[]"


def test_batch_run_never_loads_textual(tmp_path):
    code = ("import sys; from dozer_tui.cli import main; "
            f"rc = main(['--batch', '--laps', '1', '--sessions-dir', {str(tmp_path)!r}]); "
            "print('TEXTUAL' if 'textual' in sys.modules else 'clean', rc)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert out.stdout.strip().splitlines()[-1] == "clean 0", out.stderr


def test_package_names_resolve_to_this_project():
    import core
    import dozer_tui
    import drivers

    for pkg in (core, drivers, dozer_tui):
        assert Path(pkg.__file__).resolve().parent.parent == ROOT
