"""Control laws as plug-ins: the registry, the example of docs/controllers.md run from a folder
outside the repository with the documented command, the manifest's record of a law's origin and
params, and every kind of bad plug-in ending in one line (exit 2) or in the safe stop (exit 1)."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from core.config import build_config
from core.controllers import BUILT_IN, CONTROLLERS, resolve_law
from core.interfaces import ConfigError, VirtualClock
from core.session import load_session
from core.trajectory import load_trajectory
from dozer_tui.assembly import prepare_run
from dozer_tui.cli import main
from dozer_tui.options import Setup

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs" / "controllers.md"
EXAMPLE = ROOT / "docs" / "examples" / "my_law.py"

GOOD = '''
from core.controllers import ControlOutput, output_for_kappa

class Law:
    name = "test-law"
    term_columns = ("t_fb_1pm",)
    params = {"k_dev_1pm2": 800.0, "k_heading_1pm": 10.0, "laps": 1, "fail_at_s": -1.0}

    def __init__(self, setup):
        self.s = setup
        self.k = setup.params

    def straight_ahead(self, speed_mps, kappa=0.0):
        c = self.s.controller
        return output_for_kappa(kappa, kappa, speed_mps, self.s.p_of_kappa, c.p_min, c.p_max,
                                self.s.max_track_speed_mps, {})

    def step(self, x):
        if 0 <= self.k["fail_at_s"] <= x.t_s:
            return self.fail(x)
        fb = -(self.k["k_dev_1pm2"] * x.lat_dev_m + self.k["k_heading_1pm"] * x.heading_err_rad)
        c = self.s.controller
        return output_for_kappa(x.kappa_ahead_1pm + fb, x.kappa_ahead_1pm, x.speed_mps,
                                self.s.p_of_kappa, c.p_min, c.p_max, self.s.max_track_speed_mps,
                                {"t_fb_1pm": fb})

    def fail(self, x):
        return 1.0 / 0.0
'''


def _example_code() -> str:
    text = DOCS.read_text()
    after = text[text.index("### A complete example"):]
    return re.search(r"```python\n(.*?)```", after, re.S).group(1)


def _example_command() -> str:
    text = DOCS.read_text()
    after = text[text.index("### A complete example"):]
    after = after[after.index("```", after.index("```python") + 3) + 3:]  # past the code block
    return next(line.strip() for line in after.splitlines()
                if line.strip().startswith("dozer-tui --batch"))


def _session(out: str) -> Path:
    return Path(out.strip().splitlines()[-1].removeprefix("session: "))


def test_the_docs_example_is_the_committed_file():
    assert _example_code() == EXAMPLE.read_text()
    assert "my_law.py:MyLaw" in _example_command()


def test_the_documented_command_runs_the_example_outside_the_repository(tmp_path):
    folder = tmp_path / "student"
    folder.mkdir()
    assert not folder.resolve().is_relative_to(ROOT)
    shutil.copy(EXAMPLE, folder / "my_law.py")
    argv = shlex.split(_example_command())
    exe = shutil.which("dozer-tui", path=os.pathsep.join([str(Path(sys.executable).parent),
                                                           os.environ.get("PATH", "")]))
    argv = ([exe] if exe else [sys.executable, "-m", "dozer_tui.cli"]) + argv[1:]
    # this checkout's code, as an installed dozer-tui would give it
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run(argv, cwd=folder, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr
    all_laps = [line for line in out.stdout.splitlines() if line.startswith("All Laps")]
    total_mm = float(all_laps[0].split()[-1])
    assert 0.0 < total_mm < 5.0, out.stdout
    path = _session(out.stdout)
    assert path.is_relative_to(folder / "sessions") and "my-law" in path.name
    session = load_session(path)
    assert session.status == "completed"
    ctl = session.manifest["controller"]
    file = folder / "my_law.py"
    assert ctl["origin"] == {"kind": "file", "file": str(file.resolve()), "class": "MyLaw",
                             "spec": "my_law.py:MyLaw",
                             "sha256": hashlib.sha256(file.read_bytes()).hexdigest()}
    assert ctl["params"] == ctl["gains"] == {"k_dev_1pm2": 800.0, "k_heading_1pm": 10.0}
    fb = session.samples["my_kappa_fb_1pm"]
    assert len(fb) > 100 and (fb != 0).any()


def test_a_config_file_names_the_plugin_and_sets_its_params(tmp_path, capsys):
    law = tmp_path / "law.py"
    law.write_text(GOOD)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[controller]\nname = "{law}:Law"\n[controller.params]\nk_dev_1pm2 = 600\n')
    assert main(["--batch", "--laps", "1", "--config", str(cfg), "--sessions-dir",
                 str(tmp_path / "s")]) == 0
    manifest = load_session(_session(capsys.readouterr().out)).manifest
    assert manifest["controller"]["params"]["k_dev_1pm2"] == 600.0  # an int becomes the float
    assert manifest["controller"]["origin"]["file"] == str(law)
    assert manifest["config"]["controller"]["params"] == {"k_dev_1pm2": 600}


def test_a_module_plugin_and_a_new_built_in_are_one_line(tmp_path, monkeypatch, capsys):
    (tmp_path / "labs_laws.py").write_text(GOOD)
    monkeypatch.syspath_prepend(str(tmp_path))
    law = resolve_law("labs_laws:Law")
    assert law.plugin and law.origin["kind"] == "module" and law.origin["module"] == "labs_laws"
    assert law.term_columns == ("t_fb_1pm",)
    # a new built-in law: its file plus its line in the registry, nothing else
    monkeypatch.setitem(BUILT_IN, "test-law", "labs_laws:Law")
    assert main(["--batch", "--laps", "1", "--controller", "test-law", "--sessions-dir",
                 str(tmp_path / "s")]) == 0
    session = load_session(_session(capsys.readouterr().out))
    assert session.manifest["controller"]["origin"]["kind"] == "built-in"
    assert "t_fb_1pm" in session.samples


def test_every_built_in_law_declares_its_table_and_columns():
    assert CONTROLLERS == tuple(BUILT_IN) and CONTROLLERS[0] == "pid"
    cfg = build_config("nominal")
    for name in CONTROLLERS:
        law = resolve_law(name)
        assert not law.plugin and law.cls.name == name
        table = getattr(law.cls, "table", "")
        assert (table == "") == (name == "pid")
        if table:
            assert law.params(cfg) == getattr(cfg.controller, table)
    assert resolve_law("lqr").term_columns == ("lqr_integral_m_s", "lqr_kappa_act_1pm")


BAD = {
    "missing file": (None, "nowhere/law.py:Law", ["no file", "law.py"]),
    "missing module": (None, "no_such_pkg.laws:Law", ["no module named 'no_such_pkg'"]),
    "missing class": (GOOD, "law.py:Missing", ["has no 'Missing'", "its classes: Law"]),
    "not a class": (GOOD + "\ndef law(setup):\n    return None\n", "law.py:law",
                    ["'law' is a function, not a class"]),
    "missing methods": ("class Law:\n    def __init__(self, setup):\n        pass\n",
                        "law.py:Law", ["no step and no straight_ahead method"]),
    "constructor raises": (GOOD.replace("self.s = setup", "raise ValueError('k must be > 0')"),
                           "law.py:Law", ["could not be built", "ValueError: k must be > 0",
                                          "law.py, line"]),
    "syntax error": ("class Law(:\n", "law.py:Law", ["law.py, line 1"]),
    "raises on import": ("import no_such_module_here\n", "law.py:Law",
                         ["could not be loaded", "no_such_module_here"]),
    "bad term columns": ("class Law:\n    term_columns = 'x'\n    def step(self, x): pass\n"
                         "    def straight_ahead(self, v, k=0.0): pass\n", "law.py:Law",
                         ["term_columns must be a tuple"]),
    "not a law name": (None, "Bogus Law", ["controller.name", "'Bogus Law'", "plug-in"]),
}


@pytest.mark.parametrize("case", BAD)
def test_a_bad_plugin_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys, case):
    source, spec, words = BAD[case]
    if source is not None:
        (tmp_path / "law.py").write_text(source)
    monkeypatch.chdir(tmp_path)  # the spec's file path is relative to the current folder
    code = main(["--batch", "--laps", "1", "--controller", spec, "--sessions-dir",
                 str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and err.startswith("dozer-tui: error: "), err
    assert "Traceback" not in err and "internal error" not in err
    for word in words:
        assert word in err, err
    assert not list((tmp_path / "s").glob("*/manifest.json"))  # refused before any session


@pytest.mark.parametrize("table, words", [
    ("k_devv = 1.0", ["k_devv", "no parameter", "its parameters: fail_at_s, k_dev_1pm2"]),
    ("laps = 1.5", ["controller.params.laps", "whole number"]),
    ("k_dev_1pm2 = { a = 1 }", ["controller.params.k_dev_1pm2", "expected a number"]),
])
def test_bad_params_are_one_line_and_exit_2(tmp_path, capsys, table, words):
    (tmp_path / "law.py").write_text(GOOD)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[controller]\nname = "{tmp_path / "law.py"}:Law"\n[controller.params]\n{table}\n')
    assert main(["--batch", "--laps", "1", "--config", str(cfg), "--sessions-dir",
                 str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    for word in words:
        assert word in err, err


def test_params_of_a_built_in_law_go_in_its_own_table(tmp_path):
    cfg = build_config("nominal", overrides={"controller": {"name": "stanley",
                                                            "params": {"k": 1.0}}})
    with pytest.raises(ConfigError, match=r"\[controller.stanley\]"):
        resolve_law("stanley").params(cfg)


def _run_plugin(tmp_path, source: str, params: dict):
    tmp_path.mkdir(exist_ok=True)
    (tmp_path / "law.py").write_text(source)
    cfg = build_config("nominal", overrides={
        "run": {"laps": 2, "seed": 4},
        "controller": {"name": f"{tmp_path / 'law.py'}:Law", "params": params}})
    setup = Setup(cfg=cfg, trajectory=load_trajectory("oval"), sessions_dir=tmp_path / "s")
    runner, writer, inst = prepare_run(setup, VirtualClock())
    try:
        result = runner.run()
    finally:
        inst.close()
    return result, load_session(writer.path), inst.sink


def test_an_exception_inside_step_ends_in_the_safe_stop(tmp_path):
    result, session, sink = _run_plugin(tmp_path, GOOD, {"fail_at_s": 30.0})
    reason = session.manifest["exit_reason"]
    assert result.status == session.status == "aborted", reason
    assert reason.startswith(f"the control law {tmp_path / 'law.py'}:Law raised in step: "
                             f"ZeroDivisionError: float division by zero (law.py, line ")
    assert reason.endswith("; tracks stopped")
    assert sink.stopped  # the last thing sent to the tracks was the stop
    assert session.samples["t_s"][-1] < 30.0 < session.samples["t_s"][-1] + 0.5
    assert [e["type"] for e in session.events].count("run_end") == 1


def test_a_wrong_output_a_bad_speed_an_exit_or_an_undeclared_term_end_in_the_safe_stop(tmp_path):
    wrong = GOOD.replace("return 1.0 / 0.0", "return (100.0, 0.1, 0.1)")
    result, session, sink = _run_plugin(tmp_path / "a", wrong, {"fail_at_s": 5.0})
    assert result.status == "aborted" and sink.stopped
    assert "step gave tuple, not a ControlOutput" in session.manifest["exit_reason"]
    runaway = GOOD.replace("return 1.0 / 0.0", "return ControlOutput(500.0, 100.0, 400.0, "
                           "float('nan'), 0.3, False)")
    result, session, sink = _run_plugin(tmp_path / "c", runaway, {"fail_at_s": 5.0})
    assert result.status == "aborted" and sink.stopped
    assert "commanded the track speeds (nan, 0.3)" in session.manifest["exit_reason"]
    exits = GOOD.replace("return 1.0 / 0.0", "raise SystemExit(3)")
    result, session, sink = _run_plugin(tmp_path / "d", exits, {"fail_at_s": 5.0})
    assert result.status == "aborted" and sink.stopped
    assert "raised in step: SystemExit: 3" in session.manifest["exit_reason"]
    undeclared = GOOD.replace('{"t_fb_1pm": fb}', '{"t_fb_1pm": fb, "other": 1.0}')
    result, session, _ = _run_plugin(tmp_path / "b", undeclared, {})
    assert result.status == "aborted"
    assert "the term 'other'" in session.manifest["exit_reason"]


def test_the_cli_exit_status_of_a_law_failing_in_the_run_is_1(tmp_path, capsys):
    (tmp_path / "law.py").write_text(GOOD)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[controller]\nname = "{tmp_path / "law.py"}:Law"\n'
                   f'[controller.params]\nfail_at_s = 3.0\n')
    assert main(["--batch", "--laps", "1", "--config", str(cfg), "--sessions-dir",
                 str(tmp_path / "s")]) == 1
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err and "internal error" not in captured.err
    assert "run aborted: the control law" in captured.err and "ZeroDivisionError" in captured.err
    assert json.loads((_session(captured.out) / "manifest.json").read_text())["status"] == "aborted"
