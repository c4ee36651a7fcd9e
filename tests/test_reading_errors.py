"""A file that cannot be read is said in one wording by every reader (core.files.reading): the
kind of file and its path, then "does not exist", "is a folder, not a file" or "cannot read ...:
the reason"; each the reader's own error type, so the CLI makes it one line and exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.calibration import CalibrationError, load_calibration
from core.config import load_toml
from core.controllers.registry import _sha256
from core.interfaces import ConfigError
from core.session import SessionError
from core.session.reader import read_events, read_json
from core.trajectory import TrajectoryError
from core.trajectory.landxml import LandXMLError, read_landxml
from core.trajectory.pointfile import load_point_file
from dozer_tui.experiments.plan import file_digest

READERS = {  # name: (read(path), the kind the message names, the error it raises)
    "config": (load_toml, "config file", ConfigError),
    "point file": (load_point_file, "trajectory file", TrajectoryError),
    "LandXML": (read_landxml, "LandXML file", LandXMLError),
    "calibration": (load_calibration, "calibration file", CalibrationError),
    "session JSON": (read_json, "session file", SessionError),
    "control law": (_sha256, "control law file", ConfigError),
    "sweep digest": (file_digest, "file", ConfigError),
}


@pytest.mark.parametrize("name", READERS)
def test_missing_a_folder_or_unreadable_is_said_the_same_way(name, tmp_path):
    read, kind, error = READERS[name]
    missing = tmp_path / "absent.txt"
    with pytest.raises(error) as info:
        read(missing)
    assert str(info.value).startswith(f"{kind} {missing} does not exist"), info.value
    with pytest.raises(error) as info:
        read(tmp_path)
    assert str(info.value) == f"{kind} {tmp_path} is a folder, not a file"
    inside_a_file = tmp_path / "plain.txt"
    inside_a_file.write_text("x\n")
    with pytest.raises(error) as info:  # a path through a file: ENOTDIR, an OSError of its own
        read(inside_a_file / "x")
    assert str(info.value) == f"cannot read {kind} {inside_a_file / 'x'}: Not a directory"


def test_a_missing_point_file_names_the_built_ins(tmp_path):
    with pytest.raises(TrajectoryError, match=r"does not exist \(built-ins: oval, "):
        load_point_file(tmp_path / "absent.csv")


def test_a_session_file_read_after_it_was_found_says_why_it_is_not(tmp_path):
    folder = tmp_path / "events.jsonl"
    folder.mkdir()  # exists, so read: then refused as a folder, in the same words
    with pytest.raises(SessionError, match=r"session file .*events.jsonl is a folder, not a file"):
        read_events(folder)


def test_the_cli_says_a_missing_config_file_in_one_line(tmp_path, capsys):
    from dozer_tui.cli import main

    absent = tmp_path / "absent.toml"
    assert main(["--batch", "--config", str(absent), "--sessions-dir", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"dozer-tui: error: config file {absent} does not exist\n"


def test_one_place_words_them():
    """A second translation of IsADirectoryError would be a second wording: there is one."""
    root = Path(__file__).resolve().parent.parent
    places = sorted(path.relative_to(root).as_posix() for folder in ("core", "drivers", "dozer_tui")
                    for path in (root / folder).rglob("*.py")
                    if "except IsADirectoryError" in path.read_text(encoding="utf-8"))
    assert places == ["core/files.py"]
