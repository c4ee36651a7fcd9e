"""`dozer-tui sweep` / `tune` and their engine (dozer_tui.experiments): parameter grammar, refusal
of bad keys before any run, a sweep's run equal to `--batch`, resume, summary-only sessions, the
aggregate's interval, the Dask path equal to the local pool, and a tuned snippet usable with
--config. Runs are 2-lap oval sessions on the simulator (about a second each)."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from scipy import stats

from core.config import build_config
from core.interfaces import ConfigError
from dozer_tui.cli import main
from dozer_tui.experiments.aggregate import aggregate
from dozer_tui.experiments.plan import SweepPlan, parse_param, parse_seeds
from dozer_tui.experiments.pool import LocalPool
from dozer_tui.experiments.results import read_results
from dozer_tui.experiments.sweep import run_sweep
from dozer_tui.experiments.tune import FAILURE_PENALTY_MM, score_row, tune_gains, tuned_toml

FIGURES = ("rms_straight_mm", "rms_clothoid_mm", "rms_circle_mm", "rms_total_mm",
           "true_rms_total_mm")


def rows_by_key(rows):
    return {(r["prism_offset_m"], r["seed"], r["profile"]): r for r in rows}


# ---- grammar ------------------------------------------------------------------------------------

def test_param_range_list_alias_and_joined_keys():
    p = parse_param("vehicle.prism_offset_m=0:0.15:0.01")
    assert p.keys == ("vehicle.prism_offset_m",) and len(p.values) == 16
    assert p.values[7] == 0.07 and p.values[-1] == 0.15
    alias = parse_param("prism_offset_m=0.05,0.07")
    assert alias.keys == ("vehicle.prism_offset_m", "plant.prism_offset_m")
    assert alias.values == (0.05, 0.07)
    joined = parse_param("vehicle.prism_offset_m,plant.prism_offset_m=0.1")
    assert joined.keys == alias.keys and joined.name == "vehicle.prism_offset_m+plant.prism_offset_m"
    assert parse_param("run.laps=2:4:1").values == (2, 3, 4)
    assert parse_param("filter.enabled=true,false").values == (True, False)
    assert parse_seeds("1-3,7,2") == [1, 2, 3, 7]


@pytest.mark.parametrize("text, words", [
    ("vehicle.prism_ofset_m=1", ["vehicle.prism_ofset_m", "prism_offset_m"]),
    ("vehicle=1", ["vehicle", "table"]),
    ("vehicle.prism_offset_m=abc", ["vehicle.prism_offset_m", "abc"]),
    ("run.laps=1.5", ["run.laps", "1.5"]),
    ("run.seed=1,2", ["run.seed", "--seeds"]),
    ("vehicle.prism_offset_m=0.2:0.1:0.01", ["STOP >= START"]),
    ("vehicle.prism_offset_m", ["KEY=V1"]),
])
def test_bad_params_are_named(text, words):
    with pytest.raises(ConfigError) as err:
        parse_param(text)
    assert all(w in str(err.value) for w in words), str(err.value)


def test_cli_refuses_bad_key_and_value_before_any_run(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["sweep", "--param", "vehicle.nope_m=1", "--out", str(out), "--jobs", "1"]) == 2
    assert "vehicle.nope_m" in capsys.readouterr().err
    # a value core.config's validation refuses, in the second of two combinations
    assert main(["sweep", "--param", "vehicle.track_gauge_m=0.16,0", "--out", str(out),
                 "--jobs", "1"]) == 2
    err = capsys.readouterr().err
    assert "vehicle.track_gauge_m=0" in err and "out of range" in err
    assert main(["sweep", "--param", "run.laps=2", "--sim-profile", "nominal,calm",
                 "--out", str(out)]) == 2
    assert "calm" in capsys.readouterr().err
    assert not out.exists()


# ---- sweeps -------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def pool():
    p = LocalPool(2)
    yield p
    p.close()


def plan(values="0.05,0.09", seeds=(3,), profiles=("nominal",)):
    return SweepPlan((parse_param(f"prism_offset_m={values}"),), tuple(seeds), tuple(profiles),
                     None, {"run": {"laps": 2}})


def _batch_summary(capsys, *args) -> dict:
    """summary.json of one `dozer-tui --batch ARGS` run (the session path is its last line)."""
    capsys.readouterr()
    assert main(["--batch", *args]) == 0
    session = capsys.readouterr().out.strip().splitlines()[-1].removeprefix("session: ")
    return json.loads((Path(session) / "summary.json").read_text())


def _assert_row_is_batch(row, summary) -> None:
    """A results row holds the batch run's measured and true RMS, to the bit, per segment type."""
    for cell in ("straight", "clothoid", "circle", "total"):
        assert float(row[f"rms_{cell}_mm"]) == summary["rms_mm"]["all"][cell]
        assert float(row[f"true_rms_{cell}_mm"]) == summary["true_rms_mm"]["all"][cell]


def test_a_sweep_run_gives_the_batch_numbers(tmp_path, pool, capsys):
    outcome = run_sweep(plan("0.06"), tmp_path / "sweep", pool)
    assert outcome.ran == 1 and outcome.failed == 0
    row = outcome.rows[0]
    cfg_file = tmp_path / "offset.toml"
    cfg_file.write_text("[vehicle]\nprism_offset_m = 0.06\n[plant]\nprism_offset_m = 0.06\n")
    _assert_row_is_batch(row, _batch_summary(capsys, "--config", str(cfg_file), "--seed", "3",
                                             "--laps", "2", "--sessions-dir", str(tmp_path / "batch")))
    # the sweep's own session is a normal one, with its per-cycle files
    assert {"samples.csv", "measurements.csv", "events.jsonl", "trajectory.csv"} <= {
        p.name for p in Path(row["session"]).iterdir()}


def test_resume_skips_finished_runs_and_redoes_a_missing_one(tmp_path, pool):
    out = tmp_path / "sweep"
    first = run_sweep(plan(seeds=(1, 2)), out, pool)
    assert (first.total, first.ran, first.skipped) == (4, 4, 0)
    again = run_sweep(plan(seeds=(1, 2)), out, pool)
    assert (again.ran, again.skipped) == (0, 4) and len(again.rows) == 4
    lines = (out / "results.csv").read_text().splitlines(keepends=True)
    dropped = lines[-1].split(",")[:3]
    # the last row lost, and a torn line as a power cut leaves it
    (out / "results.csv").write_text("".join(lines[:-1]) + lines[-1][:20])
    third = run_sweep(plan(seeds=(1, 2)), out, pool)
    assert (third.ran, third.skipped) == (1, 3)
    rows = read_results(out / "results.csv")
    assert len(rows) == 4 and [rows[-1][k] for k in ("prism_offset_m", "seed", "profile")] == dropped
    assert rows_by_key(rows) == rows_by_key(first.rows) | {
        k: v for k, v in rows_by_key(rows).items() if k == tuple(dropped)}
    for key, row in rows_by_key(rows).items():
        assert all(row[f] == rows_by_key(first.rows)[key][f] for f in FIGURES)
    with pytest.raises(ConfigError, match="other settings"):
        run_sweep(SweepPlan(plan().params, (1,), ("nominal",), None, {"run": {"laps": 3}}),
                  out, pool)


def test_summary_only_keeps_manifest_and_summary_with_the_same_numbers(tmp_path, pool):
    full = run_sweep(plan(), tmp_path / "full", pool)
    lean = run_sweep(plan(), tmp_path / "lean", pool, summary_only=True)
    for key, row in rows_by_key(lean.rows).items():
        assert all(row[f] == rows_by_key(full.rows)[key][f] for f in FIGURES)
        files = {p.name for p in Path(row["session"]).iterdir()}
        assert files == {"manifest.json", "summary.json"}
        manifest = json.loads((Path(row["session"]) / "manifest.json").read_text())
        assert manifest["status"] == "completed" and manifest["cycles_seen"] > 0


def test_sweep_command_writes_results_aggregate_and_plot(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["sweep", "--param", "prism_offset_m=0.05:0.07:0.02", "--seeds", "1-2",
                 "--laps", "2", "--summary-only", "--jobs", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr()
    assert "prism_offset_m" in printed.out and "4/4 runs" in printed.err
    header = next(csv.reader((out / "results.csv").open()))
    assert header[:5] == ["prism_offset_m", "seed", "profile", "status", "reason"]
    agg = list(csv.DictReader((out / "aggregate.csv").open()))
    assert [(a["prism_offset_m"], a["n"]) for a in agg] == [("0.05", "2"), ("0.07", "2")]
    png = out / "rms_vs_prism_offset_m.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_aggregate_mean_sd_and_t_interval():
    rows = [{"p": "1", "profile": "nominal", "status": "completed", "rms_total_mm": v}
            for v in ("1.0", "2.0", "4.0")]
    rows.append({"p": "1", "profile": "nominal", "status": "aborted", "rms_total_mm": "99"})
    (agg,) = aggregate(rows, ["p"], ["rms_total_mm"])
    sd = math.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 2)
    half = stats.t.ppf(0.975, 2) * sd / math.sqrt(3)
    assert (agg["n"], agg["failed"]) == (3, 1)
    assert agg["rms_total_mean_mm"] == pytest.approx(7 / 3)
    assert agg["rms_total_sd_mm"] == pytest.approx(sd)
    assert agg["rms_total_ci95_hi_mm"] == pytest.approx(7 / 3 + half)


def test_dask_cluster_gives_the_local_results(tmp_path, pool):
    distributed = pytest.importorskip("distributed")
    from dozer_tui.experiments.pool import DaskPool

    local = run_sweep(plan(), tmp_path / "local", pool, summary_only=True)
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        dask = DaskPool(cluster.scheduler_address)
        try:
            remote = run_sweep(plan(), tmp_path / "dask", dask, summary_only=True)
        finally:
            dask.close()
    assert remote.ran == 2 and remote.failed == 0
    for key, row in rows_by_key(remote.rows).items():
        assert all(row[f] == rows_by_key(local.rows)[key][f] for f in FIGURES)


# ---- tune ---------------------------------------------------------------------------------------

def test_score_counts_early_stops_and_persistent_clipping_as_failures():
    ok = {"status": "completed", "rms_total_mm": 2.5, "true_rms_total_mm": 1.5,
          "clipped_fraction": 0.0}
    assert score_row(ok) == 2.5 and score_row(ok, "true") == 1.5
    assert score_row({**ok, "status": "aborted"}) == FAILURE_PENALTY_MM
    assert score_row({**ok, "clipped_fraction": 0.5}) == FAILURE_PENALTY_MM


def test_tune_reports_training_and_held_out_and_writes_a_usable_snippet(tmp_path, pool):
    base = build_config(overrides={"run": {"laps": 2}})
    seen = []
    result = tune_gains(base, "pid", [1], [2], pool, budget=4, on_evaluation=lambda: seen.append(1))
    assert result.train_mm <= result.start_train_mm  # never worse than the start
    assert 0 < result.test_mm < FAILURE_PENALTY_MM and len(seen) == result.evaluations
    snippet = tmp_path / "tuned.toml"
    snippet.write_text(tuned_toml(result, ["a header"]))
    cfg = build_config(config_file=snippet)
    g = cfg.controller.gains_precontrol
    assert (g.kp, g.ki, g.kd) == result.best
    with pytest.raises(ConfigError, match="known: pid"):
        tune_gains(base, "mpc", [1], [2], pool)


def test_every_controller_has_tunables_inside_the_config_bounds():
    from core.config import BOUNDS, value_at
    from core.controllers import CONTROLLERS
    from dozer_tui.experiments.tune import TUNABLES

    assert set(TUNABLES) == set(CONTROLLERS)
    defaults = [build_config(profile) for profile in ("nominal", "stress")]
    for name, tunables in TUNABLES.items():
        table = "gains_precontrol" if name == "pid" else name.replace("-", "_")
        for t in tunables:
            assert t.key.startswith(f"controller.{table}."), t.key
            assert 0 < t.low < t.high and BOUNDS[t.key].admits(t.low) and BOUNDS[t.key].admits(t.high)
            for cfg in defaults:  # the search can start from either profile's value
                assert t.low <= value_at(cfg, t.key) <= t.high, (t.key, cfg.plant)


class _ScoringPool:
    """Stands in for a pool: scores each run from its config, without simulating (a bowl in the
    log of the tuned values, lowest at twice the defaults), and records what each run drove."""

    def __init__(self, keys, optimum):
        self.keys, self.optimum, self.controllers = keys, optimum, []

    def map_completed(self, fn, jobs):
        from core.config import value_at

        for i, job in enumerate(jobs):
            self.controllers.append(job.cfg.controller.name)
            bowl = sum(math.log(value_at(job.cfg, k) / o) ** 2
                       for k, o in zip(self.keys, self.optimum))
            yield i, {"status": "completed", "rms_total_mm": 1.0 + bowl, "clipped_fraction": 0.0}


@pytest.mark.parametrize("controller", ["pure-pursuit", "stanley", "lqr", "preview"])
def test_tune_moves_every_controllers_gains_and_runs_that_controller(controller, tmp_path):
    from core.config import value_at
    from dozer_tui.experiments.tune import TUNABLES

    base = build_config()  # names pid: the tuner must drive `controller` all the same
    keys = [t.key for t in TUNABLES[controller]]
    pool = _ScoringPool(keys, [2.0 * value_at(base, k) for k in keys])
    result = tune_gains(base, controller, [1, 2], [3], pool, budget=40)
    assert set(pool.controllers) == {controller}
    assert result.train_mm < result.start_train_mm - 0.1
    snippet = tmp_path / "tuned.toml"
    snippet.write_text(tuned_toml(result))
    cfg = build_config(config_file=snippet)
    assert cfg.controller.name == controller
    assert tuple(value_at(cfg, k) for k in keys) == result.best


def test_the_joint_space_holds_the_filters_process_noise_and_searches_a_zero_linearly():
    from core.config import BOUNDS, value_at
    from dozer_tui.experiments.tune import FILTER_TUNABLES, TUNABLES, search_space

    space = search_space("lqr")
    assert [t.key for t in space] == [t.key for t in TUNABLES["lqr"] + FILTER_TUNABLES]
    assert search_space("lqr", with_filter=False) == TUNABLES["lqr"]
    defaults = [build_config(profile) for profile in ("nominal", "stress")]
    for t in FILTER_TUNABLES:
        assert BOUNDS[t.key].admits(t.low) and BOUNDS[t.key].admits(t.high)
        assert all(t.low <= value_at(cfg, t.key) <= t.high for cfg in defaults)
    rel = {t.key: t for t in FILTER_TUNABLES}["filter.sigma_omega_rel"]
    assert rel.linear and rel.from_search(rel.to_search(0.0)) == 0.0  # 0 is reachable
    # any filter.* / controller.* key; a preset's bounds where it has them, else BOUNDS'
    (lag,) = search_space("pid", ["filter.model_lag_s"])
    assert (lag.low, lag.high, lag.linear) == (0.0, 5.0, True)
    (q,) = search_space("lqr", ["controller.lqr.q_dev"])
    assert q == {t.key: t for t in TUNABLES["lqr"]}["controller.lqr.q_dev"]
    for bad, why in ((["run.speed_mps"], "only filter"), (["filter.no_such"], "unknown config key"),
                     (["filter.enabled"], "not a number"),
                     (["filter.sigma_meas_m", "filter.sigma_meas_m"], "twice")):
        with pytest.raises(ConfigError, match=why):
            search_space("lqr", bad)


def test_joint_tune_moves_gains_and_filter_together_and_reaches_a_zero_noise(tmp_path):
    """A bowl whose optimum has sigma_omega_rel at 0 (a log search never gets there) and a
    gain at twice its default: both are found, and the snippet's [filter] table carries the
    filter's values to --config."""
    from core.config import value_at
    from dozer_tui.experiments.tune import search_space

    base = build_config()
    space = search_space("lqr", ["controller.lqr.q_dev", "filter.sigma_omega_rel"])

    class Pool:
        def map_completed(self, fn, jobs):
            for i, job in enumerate(jobs):
                q = value_at(job.cfg, "controller.lqr.q_dev")
                rel = value_at(job.cfg, "filter.sigma_omega_rel")
                bowl = math.log(q / 2.0e6) ** 2 + (rel / 0.05) ** 2
                yield i, {"status": "completed", "true_rms_total_mm": 1.0 + bowl,
                          "clipped_fraction": 0.0}

    result = tune_gains(base, "lqr", [1], [2], Pool(), budget=60, objective="true",
                        tunables=space)
    q, rel = result.best
    assert abs(math.log(q / 2.0e6)) < 0.1 and rel < 0.005
    assert result.train_mm < result.start_train_mm - 0.5
    snippet = tmp_path / "tuned.toml"
    snippet.write_text(tuned_toml(result))
    cfg = build_config(config_file=snippet)
    assert (cfg.controller.lqr.q_dev, cfg.filter.sigma_omega_rel) == result.best


def test_the_measured_objective_weighs_the_innovations_likelihood():
    """Two points with the same measured RMS: the one whose innovations are less likely scores
    the weight times the NLL difference more; weight 0 (or the true objective) ignores it."""
    from dozer_tui.experiments.tune import GainsObjective, run_with_likelihood

    class Pool:
        def __init__(self):
            self.fns = []

        def map_completed(self, fn, jobs):
            self.fns.append(fn)
            for i, job in enumerate(jobs):
                nll = -10.0 + 20.0 * job.cfg.filter.sigma_omega_rel  # worse with more noise
                yield i, {"status": "completed", "rms_total_mm": 1.2, "true_rms_total_mm": 0.5,
                          "clipped_fraction": 0.0, "nll_per_update": nll}

    base, keys = build_config(), ["filter.sigma_omega_rel"]
    pool = Pool()
    fn = GainsObjective(base, keys, [1, 2], pool, "measured", likelihood_weight=0.1)
    assert fn.evaluate([0.05]) == (1.2, 0)  # the first evaluation is the reference
    assert fn.evaluate([0.10])[0] == pytest.approx(1.2 + 0.1 * 20.0 * 0.05)
    assert pool.fns == [run_with_likelihood, run_with_likelihood]
    for objective, weight, expected in (("measured", 0.0, 1.2), ("true", 0.1, 0.5)):
        fn = GainsObjective(base, keys, [1], Pool(), objective, likelihood_weight=weight)
        fn.evaluate([0.05])
        assert fn.evaluate([0.10])[0] == expected


def test_a_run_with_likelihood_replays_its_own_innovations():
    from dozer_tui.experiments.run import RunJob
    from dozer_tui.experiments.tune import run_with_likelihood

    rows = [run_with_likelihood(RunJob(build_config(overrides={
        "run": {"laps": 2, "seed": 1}, "filter": {"sigma_omega_base_radps": w}}), None, True))
        for w in (0.05, 2.0)]
    assert all(r["status"] == "completed" and r["session"] == "" for r in rows)
    # per update, a 2-D Gaussian at mm scale: about 2 log(1 mm) = -13.8 nats plus the NIS term
    assert -16.0 < rows[0]["nll_per_update"] < -8.0
    assert rows[1]["nll_per_update"] > rows[0]["nll_per_update"]  # a far too loose model


def test_tune_refuses_unknown_keys_in_one_line(tmp_path, capsys):
    assert main(["tune", "--controller", "lqr", "--keys", "filter.no_such", "--budget", "2",
                 "--out", str(tmp_path / "t.toml")]) == 2
    err = capsys.readouterr().err
    assert "filter.no_such" in err and "Traceback" not in err and not (tmp_path / "t.toml").exists()


def test_a_sweep_with_a_controller_gives_the_batch_numbers(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", "--controller", "lqr", "--param", "prism_offset_m=0.07", "--seeds", "3",
                 "--laps", "2", "--jobs", "1", "--summary-only", "--no-plots",
                 "--out", str(out)]) == 0
    (row,) = read_results(out / "results.csv")
    manifest = json.loads((Path(row["session"]) / "manifest.json").read_text())
    assert manifest["config"]["controller"]["name"] == "lqr"
    _assert_row_is_batch(row, _batch_summary(capsys, "--controller", "lqr", "--seed", "3",
                                             "--laps", "2", "--sessions-dir", str(tmp_path / "batch")))


def test_the_engine_and_its_commands_import_no_textual():
    code = ("import sys, dozer_tui.experiments.sweep, dozer_tui.experiments.tune, "
            "dozer_tui.experiments.aggregate, dozer_tui.commands.sweep, "
            "dozer_tui.commands.tune; print('textual' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_ctrl_c_stops_cleanly_and_the_same_command_goes_on(tmp_path):
    import signal

    from tests.waits import wait_until

    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "dozer_tui", "sweep", "--param", "prism_offset_m=0.05,0.07,0.09",
           "--laps", "2", "--jobs", "1", "--summary-only", "--no-plots", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        results = out / "results.csv"
        assert wait_until(lambda: results.exists() and len(results.read_text().splitlines()) >= 2,
                          timeout_s=120, step_s=0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "the same command goes on" in err
    kept = read_results(results)
    assert 1 <= len(kept) < 3
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert f"{len(kept)} already in results.csv" in again.stderr
    assert len(read_results(results)) == 3


def _small_calibration(tmp_path) -> Path:
    """A hand-made steering table at 0.10 m/s (steeper than the ideal map), saved as a file."""
    from core.calibration import Calibration, CurvePoint, SpeedCurve, save_calibration

    curve = SpeedCurve(0.1, tuple(CurvePoint(k, p, 0.01, 2, 0.0) for k, p in
                                  ((-2.0, 40.0), (-1.0, 68.0), (0.0, 100.0), (1.0, 135.0),
                                   (2.0, 175.0))))
    cal = Calibration("steep", "2026-01-01T00:00:00Z", {}, {"track_gauge_m": 0.16,
                                                          "prism_offset_m": 0.07},
                      (0.1,), (), (curve,))
    return save_calibration(cal, tmp_path / "steep.json")


def test_sweep_and_tune_run_through_a_calibration_as_batch_does(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("DOZER_TUI_SESSIONS", str(tmp_path / "library"))  # where names are looked up
    cal = _small_calibration(tmp_path)
    rows = {}
    for name, extra in (("through", ["--calibration", str(cal)]), ("without", [])):
        out = tmp_path / name
        assert main(["sweep", "--param", "prism_offset_m=0.07", "--seeds", "3", "--laps", "2",
                     "--jobs", "1", "--summary-only", "--no-plots", "--out", str(out), *extra]) == 0
        (rows[name],) = read_results(out / "results.csv")
    assert json.loads((tmp_path / "through" / "sweep.json").read_text())["calibration"] == str(cal)
    _assert_row_is_batch(rows["through"], _batch_summary(
        capsys, "--calibration", str(cal), "--seed", "3", "--laps", "2",
        "--sessions-dir", str(tmp_path / "batch")))
    assert rows["through"]["true_rms_total_mm"] != rows["without"]["true_rms_total_mm"]
    # a name that is neither a file nor in the library: refused before any run, named, with
    # the exit code of bad input (2), as batch gives it
    assert main(["tune", "--controller", "stanley", "--calibration", "no-such-cal", "--budget", "2",
                 "--train-seeds", "1", "--test-seeds", "2", "--out", str(tmp_path / "t.toml")]) == 2
    assert "no-such-cal" in capsys.readouterr().err and not (tmp_path / "t.toml").exists()


def test_sweep_and_tune_take_the_run_arguments_of_batch(tmp_path, capsys):
    """One set of run arguments: a sweep given --batch's (a LandXML file's second alignment,
    no filter, the CG guided, another speed, a calibration by its name in the library of
    --sessions-dir) drives the run --batch drives with them, to the bit."""
    from test_trajectory_design import two_alignments

    from core.calibration import load_calibration, save_to_library

    library = tmp_path / "lib"
    save_to_library(load_calibration(_small_calibration(tmp_path)), library)
    run_args = ["--trajectory", str(two_alignments(tmp_path)), "--alignment", "B", "--no-filter",
                "--guided-point", "cg", "--speed", "0.1", "--laps", "2",
                "--calibration", "steep", "--sessions-dir", str(library)]
    out = tmp_path / "sweep"
    assert main(["sweep", "--param", "prism_offset_m=0.07", "--seeds", "3", "--jobs", "1",
                 "--summary-only", "--no-plots", "--out", str(out), *run_args]) == 0
    (row,) = read_results(out / "results.csv")
    manifest = json.loads((Path(row["session"]) / "manifest.json").read_text())
    assert manifest["trajectory"]["name"] == "B" and manifest["filter"] is False
    assert manifest["controller"]["guided_point"] == "cg"
    _assert_row_is_batch(row, _batch_summary(capsys, *run_args, "--seed", "3"))
    # tune parses the same arguments (here refused on its own rule, after parsing them)
    assert main(["tune", "--controller", "pid", "--no-precontrol", *run_args,
                 "--out", str(tmp_path / "t.toml")]) == 2
    assert "pre-control is off" in capsys.readouterr().err
