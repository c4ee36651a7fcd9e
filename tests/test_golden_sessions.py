"""Behaviour is unchanged: the golden scenarios end as recorded, with the rows, RMS and calibration
of their fixtures within physical tolerances (tests/golden.py says which and why; regenerate with
`python -m tests.golden` only when behaviour changes on purpose, and say why in that commit).

The tolerances hold on any machine: the BLAS kernel (OPENBLAS_CORETYPE), its thread count and the
CPU move the last digits only (measured: 1e-15 m in a position, 3e-10 in p). The calibrated
scenario's laps run through its committed calibration file, so that the closed loop does not turn
a last-bit difference of the fit into a quantisation step of the tracks; a `--calibrate` run pins
that calibration within its standard errors. The tests at the end show that the comparison
reports a real change (a gain 0.1 % off, the prism 0.1 mm further ahead, a node moved by two
standard errors) and names what changed. Byte identity is checked only between two runs on one
machine (tests/test_lockstep.py, the TUI-against-batch tests).
"""

import copy
import json

import pytest

from tests.golden import (
    FILES,
    SCENARIOS,
    compare_calibration,
    compare_csv,
    compare_rms,
    compare_session,
    golden_calibration,
    record,
    record_calibration,
    report,
    run_batch,
)


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_session_matches_golden(name, tmp_path):
    differences = compare_session(name, record(name, tmp_path))
    assert not differences, report(name, differences)


@pytest.mark.parametrize("name", sorted(n for n, s in SCENARIOS.items() if s.calibrate))
def test_calibration_matches_golden(name, tmp_path):
    session = record_calibration(name, tmp_path)
    manifest = json.loads((session / "manifest.json").read_text())
    assert manifest["status"] == "completed", manifest["exit_reason"]
    fitted = json.loads((session / "calibration.json").read_text())
    differences = compare_calibration(golden_calibration(name), fitted)
    assert not differences, report(f"{name} calibration", differences)
    # on one machine, laps through the saved file are the --calibrate run's laps, to the byte:
    # the file keeps the fit exactly, so the golden's laps stand for the --calibrate path
    again = run_batch([*SCENARIOS[name].args, "--calibration", str(session / "calibration.json")],
                      tmp_path / "through-the-file")
    for file in FILES:
        assert (again / file).read_bytes() == (session / file).read_bytes(), file


# ---- the comparison catches a change of behaviour, and forgives rounding ---------------------

GAIN_UP = """[controller.preview]  # the default law's q_dev 0.1 % up (1e6)
q_dev = 1.001e6
"""
PRISM_AHEAD = "[vehicle]\nprism_offset_m = 0.0701  # 0.1 mm further ahead than 0.07\n"


@pytest.mark.parametrize(("change", "fields"), [
    (GAIN_UP, ("p_fb", "v_left_mps", "u_left_v")),
    (PRISM_AHEAD, ("pred_cg_e_m", "pred_heading_rad", "p")),
], ids=["gain-0.1%", "prism-0.1mm"])
def test_a_slightly_different_run_is_reported_naming_the_field(change, fields, tmp_path):
    config = tmp_path / "change.toml"
    config.write_text(change)
    session = record("oval-nominal-s3", tmp_path / "sessions", ["--config", str(config)])
    differences = compare_session("oval-nominal-s3", session)
    assert differences, "a changed run passed as golden"
    for field in fields:
        assert any(f", {field}: golden " in d for d in differences), (field, differences)


def test_csv_comparison_applies_the_column_units_tolerance():
    header = b"t_s,lap,segment,meas_e_m,lat_dev_mm,p\n"
    golden = header + b"0.1,1,straight,1.0000000,2.0000,100.0000\n"

    def now(row: bytes) -> list[str]:
        return compare_csv(golden, header + row, "samples.csv")

    assert now(b"0.1000001,1,straight,1.0000009,2.0009,100.0009\n") == []  # within 1 us, um, 1e-3
    assert "meas_e_m" in "".join(now(b"0.1,1,straight,1.0000011,2.0,100.0\n"))  # 1.1 um
    assert "lat_dev_mm" in "".join(now(b"0.1,1,straight,1.0,2.0011,100.0\n"))
    assert "p:" in "".join(now(b"0.1,1,straight,1.0,2.0,100.0011\n"))
    assert "t_s" in "".join(now(b"0.1000011,1,straight,1.0,2.0,100.0\n"))
    assert "segment" in "".join(now(b"0.1,1,circle,1.0,2.0,100.0\n"))
    assert "lap" in "".join(now(b"0.1,2,straight,1.0,2.0,100.0\n"))  # unit 1: exactly
    assert "meas_e_m" in "".join(now(b"0.1,1,straight,,2.0,100.0\n"))  # a value went missing
    assert "rows" in "".join(compare_csv(golden, golden + b"0.2,1,straight,1,2,100\n"))
    assert "header" in "".join(compare_csv(golden, golden.replace(b"p\n", b"p_ff\n")))


def test_rms_comparison_allows_a_hundredth_of_a_millimetre():
    header = b"lap,segment,lat_dev_mm\n"
    golden = header + b"1,straight,3.0\n1,circle,-4.0\n"
    assert compare_rms(golden, header + b"1,straight,3.009\n1,circle,-4.0\n") == []
    assert "lap 1 straight" in "".join(compare_rms(golden, header + b"1,straight,3.02\n"
                                                            b"1,circle,-4.0\n"))


def test_calibration_comparison_allows_a_node_its_standard_error():
    golden = golden_calibration("oval-stress-calibrated-s2")
    assert compare_calibration(golden, copy.deepcopy(golden)) == []

    node = golden["curves"][0]["points"][2]
    moved = copy.deepcopy(golden)
    moved["curves"][0]["points"][2]["kappa"] += 0.5 * node["sigma_kappa"]
    assert compare_calibration(golden, moved) == []
    moved["curves"][0]["points"][2]["kappa"] += 1.5 * node["sigma_kappa"]
    differences = compare_calibration(golden, moved)
    assert [d for d in differences if f"node p={node['p']} kappa" in d], differences

    lag = copy.deepcopy(golden)
    lag["actuator_lag_s"] += 2 * golden["actuator_lag_sigma_s"]
    assert "actuator_lag_s" in "".join(compare_calibration(golden, lag))
    renodded = copy.deepcopy(golden)
    renodded["curves"][1]["points"][0]["p"] += 5.0
    assert "p" in "".join(compare_calibration(golden, renodded))
    fewer = copy.deepcopy(golden)
    fewer["drives"].pop()
    assert "drives" in "".join(compare_calibration(golden, fewer))


def test_every_golden_column_is_compared_by_its_unit_or_declared_exact():
    """A number compared as text fails on another BLAS kernel (its last digits differ): each
    column of the goldens has a tolerance, or a unit that says it is whole ("1") or text ("-").
    A law's new term without a unit suffix fails here, not on another machine."""
    import lzma

    from core.session.schema import column_unit
    from tests.golden import FILES, FIXTURES, column_tolerance

    for folder in sorted(p for p in FIXTURES.iterdir() if p.is_dir()):
        for file in FILES:
            with lzma.open(folder / f"{file}.xz") as fh:
                header = fh.readline().decode().strip().split(",")
            loose = [c for c in header if column_tolerance(c) is None and column_unit(c) not in ("1", "-")]
            assert not loose, f"{folder.name}/{file}: no tolerance for {loose}"
    assert column_unit("lqr_kappa_act_1pm") == "1/m" and column_unit("lqr_integral_m_s") == "m s"
