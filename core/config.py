"""Configuration: frozen dataclasses with lab defaults, simulator profiles, and TOML loading.

A TOML file mirrors the dataclass tree: top-level tables `[vehicle]`, `[plant]`,
`[total_station]`, `[controller]`, `[controller.gains_precontrol]`, `[filter]`, `[voltage]`,
`[run]`, `[trajectory]`, `[lab]`, `[calibration]`, `[sps930]`. Unknown tables or keys and values
of the wrong type are errors that name the file and the key. Precedence: CLI > config file >
the profile's settings for calibrated runs (when a calibration is loaded) > simulator profile >
defaults.
`overrides_at` and `value_at` are the one way between a dotted key (`run.laps`) and the tree.

Longer than 600 lines: the dataclasses and BOUNDS, the range of every key, belong together.
"""

from __future__ import annotations

import copy
import dataclasses
import re
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from .files import read_bounded, reading
from .interfaces import ConfigError
from .lab import MIN_SIDE_M


@dataclass(frozen=True)
class VehicleConfig:
    """The model dozer as the software knows it (not the simulator's hidden truth)."""

    track_gauge_m: float = 0.16  # geometric, track centre lines
    prism_offset_m: float = 0.07  # prism ahead of the CG (paper, section 5)
    max_track_speed_mps: float = 0.25


@dataclass(frozen=True)
class PlantConfig:
    """The simulator's true dozer (noise, lag, slip, skid); the software never reads it."""

    track_gauge_m: float = 0.16
    prism_offset_m: float = 0.07
    gauge_expansion: float = 1.15  # chi: omega = dv / (chi B)
    icr_shift_m: float = 0.01  # lateral skid v_y = -x_ICR omega
    slip_mean: float = 0.02  # i0
    slip_turning_gain: float = 0.10  # a: i_outer/inner = i0 +- a sigma
    actuator_lag_s: float = 0.15
    speed_noise_rel: float = 0.01  # OU, multiplicative per track
    speed_noise_corr_s: float = 1.0
    quantisation_mps: float = 0.0005
    dead_band_mps: float = 0.003
    max_track_speed_mps: float = 0.25
    step_s: float = 0.005
    track_fault: str = "none"  # fault injection: "none", "left-stuck", "right-stuck" or "runaway"
    track_fault_at_s: float = 0.0  # simulated time the track fault starts


@dataclass(frozen=True)
class TotalStationConfig:
    """Simulated total station: where it stands and how it measures."""

    station_e_m: float = -3.0  # on the oval's long axis, 2 m beyond its west end
    station_n_m: float = 0.7638
    station_h_m: float = 0.0
    rate_hz: float = 10.0
    latency_s: float = 0.10
    latency_jitter_s: float = 0.01
    sigma_radial_m: float = 0.0015
    sigma_tangential_m: float = 0.0005
    outlier_prob: float = 0.002
    outlier_size_m: float = 0.02
    dropout_prob: float = 0.01
    lock_loss_per_min: float = 0.0  # optional lock-loss episodes (Poisson rate)
    lock_loss_duration_s: float = 2.0
    lock_lost_at_s: float = -1.0  # fault injection: the prism is lost for good from then; < 0 never
    frozen_at_s: float = -1.0  # fault injection: from then the station repeats one position; < 0 never
    frozen_duration_s: float = 0.0  # how long the positions stay frozen; 0 = for good


@dataclass(frozen=True)
class Sps930Config:
    """How the Trimble controller streams its GDM records (the label numbers and the time label
    are not yet checked against a real controller). The station is the [total_station] one."""

    record_format: str = "xyz"  # "xyz" (labels 37/38/39) or "havasd" (7/8/9)
    angle_unit: str = "deg"  # "deg" or "gon", the controller's display unit
    orientation_rad: float = 0.0  # grid azimuth of HA = 0 (HAVASD)
    instrument_height_m: float = 0.0
    reflector_height_m: float = 0.0
    time_label: int = 0  # GDM label carrying the instrument time; 0 = none
    time_format: str = "hms"  # "hms" (hh.mmssss) or "seconds" of day
    latency_s: float = 0.05  # measurement epoch -> arrival at the PC
    lost_after_s: float = 0.5
    baud: int = 38400


@dataclass(frozen=True)
class PidGains:
    """PID gains in p-units per metre of lateral deviation (and per m*s, per m/s)."""

    kp: float
    ki: float
    kd: float


@dataclass(frozen=True)
class PurePursuitGains:
    """`pure-pursuit`: the guided point steers along the arc to the path `lookahead_m` ahead."""

    lookahead_m: float = 0.03


@dataclass(frozen=True)
class StanleyGains:
    """`stanley`: curvature = feed-forward - k_heading_1pm * (heading error + atan(k_dev_1ps e / v))."""

    k_heading_1pm: float = 10.0
    k_dev_1ps: float = 8.0


@dataclass(frozen=True)
class LqrWeights:
    """`lqr` and `preview`: state weights on (integral of the deviation [m s], deviation [m],
    heading error [rad], lag state [1/m]) and the input weight on the curvature command [1/m].
    `horizon_s` is the preview horizon (`preview` only). Defaults tuned on the nominal profile
    (tools/tune_controllers.py, seeds 1-3); the stress profile has its own. Tuned together with
    the filter for calibrated runs: CALIBRATED."""

    q_integral: float = 1.0e5
    q_dev: float = 1.0e6
    q_heading: float = 1.0e3
    q_lag: float = 0.0
    r_kappa: float = 1.0
    horizon_s: float = 2.0


class LawParams(tuple):
    """`[controller.params]`: the gains of a law that has no table of its own here (a plug-in),
    as sorted (key, value) pairs, so the frozen Config stays hashable. Which keys and types are
    right is the law's to say (its `params` defaults, core.controllers.registry)."""

    @classmethod
    def of(cls, data: Any, where: str) -> LawParams:
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a table, got {data!r}")
        pairs = []
        for key, value in data.items():
            items = value if isinstance(value, list) else [value]
            if not all(isinstance(v, (bool, int, float, str)) for v in items):
                raise ConfigError(f"{where}.{key}: expected a number, true or false, text or a "
                                  f"list of them, got {value!r}")
            pairs.append((key, tuple(value) if isinstance(value, list) else value))
        return cls(sorted(pairs))

    def as_dict(self) -> dict:
        return {key: list(value) if isinstance(value, tuple) else value for key, value in self}


@dataclass(frozen=True)
class ControllerConfig:
    # a built-in law (core.controllers.CONTROLLERS) or a plug-in `package.module:Class` or
    # `path/to/file.py:Class`; `--controller NAME`
    # `preview`: the lowest held-out RMS in both profiles (with `lqr`, which it ties), with and
    # without a calibration (docs/controllers.md); `pid` is the paper's law
    name: str = "preview"
    precontrol: bool = True  # False: no feed-forward and the CG guided (`--no-precontrol`)
    feedforward: bool = True  # the curvature feed-forward (`--no-feedforward`)
    guided_point: str = ""  # "cg" or "prism"; "" = as the trajectory declares it
    # `dozer-tui tune --controller pid` through a simulator calibration, training seeds 1-3,
    # true RMS (docs/controllers.md); were 8000 / 400 / 800
    gains_precontrol: PidGains = PidGains(kp=8260.0, ki=466.0, kd=2230.0)
    # without pre-control the CG is guided: no prism offset to damp the loop, so the damping is
    # kd's (tools/tune_controllers.py on seeds 1-3, see docs/precontrol.md)
    gains_feedback_only: PidGains = PidGains(kp=6000.0, ki=8000.0, kd=8000.0)
    derivative_filter_s: float = 0.2  # first-order filter on the derivative term
    integral_limit_m_s: float = 0.01  # anti-windup clamp on the integral of e
    p_min: float = 20.0
    p_max: float = 500.0
    lookahead_s: float = 0.15  # pre-control station s + v * lookahead (latency + actuator)
    # the ideal eq. (9) map's gauge until a calibration is loaded (then its fitted effective
    # gauge); 0 = the geometric [vehicle] track_gauge_m. Never the plant's hidden expansion.
    effective_gauge_m: float = 0.0
    pure_pursuit: PurePursuitGains = PurePursuitGains()
    stanley: StanleyGains = StanleyGains()
    lqr: LqrWeights = LqrWeights()
    preview: LqrWeights = LqrWeights()
    params: LawParams = LawParams()  # [controller.params]: a plug-in law's gains


@dataclass(frozen=True)
class FilterConfig:
    enabled: bool = True
    # the total station's noise: sigma_meas_m along the line of sight (its distance), sigma_cross_m
    # across it (its angles at the working range), from the instrument's specification or a static
    # test (a still prism's scatter); sigma_cross_m 0: sigma_meas_m in every direction
    sigma_meas_m: float = 0.0015
    sigma_cross_m: float = 0.0005
    sigma_speed_rel: float = 0.03  # process noise on the mean speed, fraction of v
    # the turn rate's process noise: a floor plus a fraction of |omega|, tuned on the simulator
    # (floor and slip variability). Lower values, tuned with the laws' gains, track better through
    # a calibration but much worse through the ideal map without one: CALIBRATED holds them
    # (docs/controllers.md)
    sigma_omega_base_radps: float = 0.05
    sigma_omega_rel: float = 0.05
    # first-order lag of the commanded speeds in the model (and the LQR forms'). Without a
    # calibration this documented default, a hobby drive's typical response, not the plant's;
    # a loaded calibration replaces it with the lag identified from its drives' starts
    model_lag_s: float = 0.2
    # mean track slip in the motion model (its speed is the lagged mean times 1 - slip_mean):
    # none assumed, the dozer's own is unknown to the software; `filter fit` finds it from lap
    # or calibration sessions (the simulator's: -0.7 % / -2.1 % true RMS, docs/estimation.md)
    slip_mean: float = 0.0
    # the skid: the instantaneous centre of rotation this far ahead of the CG, v_y = -x_ICR omega
    # (the plant's icr_shift_m); 0: none (docs/estimation.md: what it bought)
    icr_shift_m: float = 0.0
    # a coloured turn-rate disturbance (the tracks' correlated speed noise, a map's error): a
    # fourth state b, omega = kappa v + b, an Ornstein-Uhlenbeck process of correlation time
    # omega_bias_corr_s and stationary standard deviation sigma_omega_bias_radps; either 0: none
    omega_bias_corr_s: float = 0.0
    sigma_omega_bias_radps: float = 0.0
    gate_chi2: float = 13.8  # 99.9 % for 2 dof
    max_consecutive_rejects: int = 3
    init_sigma_pos_m: float = 0.005
    init_sigma_heading_rad: float = 0.05


@dataclass(frozen=True)
class VoltageMap:
    """Linear two-point map from track speed to remote-control voltage (paper, section 4)."""

    speed_a_mps: float = 0.06
    volt_a_v: float = 0.86
    speed_b_mps: float = 0.10
    volt_b_v: float = 1.075

    def volts(self, v_mps: float) -> float:
        slope = (self.volt_b_v - self.volt_a_v) / (self.speed_b_mps - self.speed_a_mps)
        return self.volt_a_v + slope * (v_mps - self.speed_a_mps)

    def speed(self, u_v: float) -> float:
        slope = (self.volt_b_v - self.volt_a_v) / (self.speed_b_mps - self.speed_a_mps)
        return self.speed_a_mps + (u_v - self.volt_a_v) / slope


@dataclass(frozen=True)
class VoltageConfig:
    left: VoltageMap = VoltageMap()
    right: VoltageMap = VoltageMap()


@dataclass(frozen=True)
class RunConfig:
    trajectory: str = "oval"
    alignment: str = ""  # the alignment of a LandXML trajectory file holding several
    max_fit_residual_m: float = 0.005  # a point file's point may lie this far from its fitted alignment
    # a design whose end meets its start this closely (position, heading) is a closed loop, closed
    # exactly by the smallest change of its elements (core.trajectory.closure): files round to 0.1 mm
    closure_tol_m: float = 0.001
    closure_tol_rad: float = 0.001
    laps: int = 4
    speed_mps: float = 0.10
    seed: int = 1
    sim_profile: str = "nominal"
    max_measurement_age_s: float = 1.0  # older than this: stop the tracks
    excluded_laps: tuple[int, ...] = (1,)
    # an open path has one pass: instead of its lap 1, its first run_in_m [m] are left out of the
    # tables (the start's settling: simulated, the deviation is at its running level within
    # 0.3 m of the start, nominal and stress profiles, seeds 1-5)
    run_in_m: float = 0.3
    poll_period_s: float = 0.005
    command_keepalive_s: float = 0.1  # resend the last command when no position came this long
    max_duration_factor: float = 3.0  # abort if the laps take this many times their nominal time
    max_lateral_deviation_m: float = 0.05  # safety stop beyond this |deviation| of the guided point
    max_heading_error_rad: float = 0.8  # safety stop beyond this heading error against the path
    floor_margin_m: float = 0.5  # safety stop outside the path's bounding box grown by this margin


@dataclass(frozen=True)
class CalibrationConfig:
    speeds_mps: tuple[float, ...] = (0.06, 0.10)
    p_values: tuple[int, ...] = (60, 70, 80, 90, 95, 105, 110, 120, 130, 140)
    repeats: int = 2
    min_heading_change_rad: float = 13.0  # two full circles: averages the slip and speed noise
    min_path_length_m: float = 1.0
    transient_length_m: float = 0.5  # dropped at the start of each drive
    windows: int = 12  # consecutive windows per drive: its drift-tolerant curvature and its SE
    target_sigma_rel: float = 0.01  # standard error of a table point, fraction of its curvature
    stop_at_target: bool = True  # end each drive once its share of that target is reached
    planning_noise_rel: float = 0.03  # track-speed noise the full circles' length is planned for
    max_drive_s: float = 3600.0  # no planned drive is longer
    # the steering map of a calibrated run: "auto" = the calibration's cross-validated choice
    # (docs/calibration.md), "pchip" = its table, "eq9" = eq. (9) with its fitted gauge
    map: str = "auto"


@dataclass(frozen=True)
class TrajectoryConfig:
    """From road to model (core.trajectory.transform): a section of the design by its own
    stationing, the model scale and the placement on the lab floor. All empty / 1:1: the path
    as the file has it."""

    stations: str = ""  # "FROM:TO" [m] of the design's stationing (LandXML staStart); "" = all
    scale: str = "1:1"  # "1:N": lengths and radii / N, curvature x N
    place: str = ""  # "" (centred when a section or scale is given), "centre", or "E,N,ROT_DEG"


@dataclass(frozen=True)
class LabConfig:
    """The lab floor (core.lab.Floor), in the local frame: the calibration plan, trajectory
    loading and the run's floor guard keep to it. The default is the simulator's: it holds the
    built-ins (the eight reaches E -3.63 m), the calibration circles and the station at E -3 m."""

    floor_min_e_m: float = -4.5
    floor_max_e_m: float = 7.5
    floor_min_n_m: float = -2.0
    floor_max_n_m: float = 3.0


@dataclass(frozen=True)
class Config:
    vehicle: VehicleConfig = VehicleConfig()
    plant: PlantConfig = PlantConfig()
    total_station: TotalStationConfig = TotalStationConfig()
    controller: ControllerConfig = ControllerConfig()
    filter: FilterConfig = FilterConfig()
    voltage: VoltageConfig = VoltageConfig()
    run: RunConfig = RunConfig()
    trajectory: TrajectoryConfig = TrajectoryConfig()
    lab: LabConfig = LabConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    sps930: Sps930Config = Sps930Config()

    def gains(self) -> PidGains:
        c = self.controller
        return c.gains_precontrol if c.precontrol else c.gains_feedback_only


# Simulator profiles: overrides on top of the defaults ("stress": noisier, laggier, more slip).
SIM_PROFILES: dict[str, dict[str, dict[str, Any]]] = {
    "nominal": {},
    "stress": {
        "plant": {
            "speed_noise_rel": 0.03,
            "actuator_lag_s": 0.30,
            "quantisation_mps": 0.002,
            "dead_band_mps": 0.005,
            "slip_mean": 0.03,
            "slip_turning_gain": 0.20,
            "gauge_expansion": 1.3,
            "icr_shift_m": 0.03,
            "max_track_speed_mps": 0.15,
        },
        "total_station": {
            "sigma_radial_m": 0.003,
            "sigma_tangential_m": 0.001,
        },
        # for calibrated runs the filter's model terms and stiffer laws track better: CALIBRATED
        "filter": {"sigma_meas_m": 0.003, "sigma_cross_m": 0.001, "sigma_omega_base_radps": 0.08},
        "controller": {
            "gains_precontrol": {"kp": 9160.0, "ki": 743.0, "kd": 5580.0},  # tuned the same way
            "gains_feedback_only": {"kp": 3000.0, "ki": 2400.0, "kd": 8000.0},
            # tools/tune_controllers.py on seeds 1-3 (docs/controllers.md)
            "stanley": {"k_heading_1pm": 30.0, "k_dev_1ps": 4.0},
            # retuned through a fitted calibration (docs/controllers.md, --calibrated)
            "lqr": {"q_integral": 1.0e5, "q_dev": 1.0e6, "q_heading": 300.0},
            "preview": {"q_integral": 1.0e5, "q_dev": 1.0e6, "q_heading": 300.0},
        },
    },
}


# Settings for runs through a loaded calibration, per profile: a layer over the profile's own
# (under the config file and the command line). A calibrated map is right to about 1 % in
# curvature, so the filter can trust its motion model (a low turn-rate process noise) and the
# law can be stiffer; through the ideal map without a calibration (the plant's gauge, lag and
# slip unknown) the same settings track much worse (docs/controllers.md, "The default law, and
# the settings for calibrated runs").
# Found by `dozer-tui tune` / tools/tune_controllers.py through a seed-99 simulator calibration on
# the training seeds 1-3; held out on 11-13, 21, 22.
CALIBRATED: dict[str, dict[str, dict[str, Any]]] = {
    "nominal": {
        # what `filter fit` finds in three calibrated lap sessions (seeds 1-3), rounded
        "filter": {"sigma_speed_rel": 0.006, "sigma_omega_base_radps": 0.007,
                   "sigma_omega_rel": 0.0, "slip_mean": 0.022},
        "controller": {"lqr": {"q_integral": 4.0e6, "q_dev": 1.0e8},
                       "preview": {"q_integral": 4.0e6, "q_dev": 1.0e8},
                       "pure_pursuit": {"lookahead_m": 0.015}},
    },
    "stress": {
        # the model's terms: the mean slip `filter fit` finds, a short-correlated turn-rate
        # disturbance (the tracks' speed noise through the expanded gauge)
        "filter": {"sigma_omega_base_radps": 0.0106, "sigma_omega_rel": 0.0, "slip_mean": 0.036,
                   "omega_bias_corr_s": 0.1, "sigma_omega_bias_radps": 0.08},
        "controller": {
            "gains_precontrol": {"kp": 15500.0, "ki": 850.0, "kd": 13100.0},
            "lqr": {"q_integral": 1.0e6, "q_dev": 2.0e7, "q_heading": 1.0e3},
            "preview": {"q_integral": 1.0e6, "q_dev": 2.0e7, "q_heading": 1.0e3},
            "pure_pursuit": {"lookahead_m": 0.01},
        },
    },
}


# ---- practical ranges of every value -------------------------------------------------------------

@dataclass(frozen=True)
class Bound:
    """The practical range of one config value: numbers within [lo, hi] (an end excluded when
    its `*_open` is set), or one of `choices` for a string, or a string matching `pattern`
    (described by `what`); neither: free text. A list value has each item checked and at most
    `max_items` items."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] | None = None
    max_items: int = 1000
    pattern: str | None = None
    what: str = ""
    whole: bool = False  # whole numbers only (the describe says so)

    def describe(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(self.choices)
        if self.pattern is not None:
            return self.what
        def num(x: float) -> str:
            return str(x) if isinstance(x, int) else f"{x:g}"

        return (("whole numbers in " if self.whole else "")
                + f"{'(' if self.lo_open else '['}{num(self.lo)}, {num(self.hi)}"
                f"{')' if self.hi_open else ']'}")

    def admits(self, value: Any) -> bool:
        if isinstance(value, str):
            if self.pattern is not None:
                return re.fullmatch(self.pattern, value) is not None
            return self.choices is None or value in self.choices
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return True  # the type check is _coerce's
        if self.lo is None or self.hi is None:
            return True
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below and (not self.whole or value == int(value))  # NaN fails both


def _in(lo: float, hi: float) -> Bound:
    return Bound(lo, hi)


def _above(lo: float, hi: float) -> Bound:
    """(lo, hi]: strictly above lo (positive durations, factors, sigmas that divide)."""
    return Bound(lo, hi, lo_open=True)


TEXT = Bound()  # free text: a path or a name checked where it is used
FLAG = Bound()  # a bool: true or false is its whole range
METRES_ON_THE_FLOOR = _in(-1000.0, 1000.0)
TRACK_SPEED_MPS = _above(0.0, 2.0)

# Keyed "section.key" (nested tables "section.table.key"), beside the dataclasses above. A test
# walks every field of every config dataclass and fails if one has no entry here.
BOUNDS: dict[str, Bound] = {
    "vehicle.track_gauge_m": _above(0.0, 2.0),
    "vehicle.prism_offset_m": _in(-1.0, 1.0),
    "vehicle.max_track_speed_mps": TRACK_SPEED_MPS,
    "plant.track_gauge_m": _above(0.0, 2.0),
    "plant.prism_offset_m": _in(-1.0, 1.0),
    "plant.gauge_expansion": _above(0.0, 5.0),
    "plant.icr_shift_m": _in(-0.5, 0.5),
    "plant.slip_mean": _in(-0.5, 0.5),
    "plant.slip_turning_gain": _in(0.0, 2.0),
    "plant.actuator_lag_s": _in(0.0, 5.0),
    "plant.speed_noise_rel": _in(0.0, 1.0),
    "plant.speed_noise_corr_s": _above(0.0, 3600.0),
    "plant.quantisation_mps": _in(0.0, 0.1),
    "plant.dead_band_mps": _in(0.0, 0.1),
    "plant.max_track_speed_mps": TRACK_SPEED_MPS,
    "plant.step_s": _in(0.0005, 0.1),  # the plant's integration step: memory and time per second
    "total_station.station_e_m": METRES_ON_THE_FLOOR,
    "total_station.station_n_m": METRES_ON_THE_FLOOR,
    "total_station.station_h_m": _in(-100.0, 100.0),
    "total_station.rate_hz": _in(1.0, 50.0),
    "total_station.latency_s": _in(0.0, 2.0),
    "total_station.latency_jitter_s": _in(0.0, 1.0),
    "total_station.sigma_radial_m": _in(0.0, 1.0),
    "total_station.sigma_tangential_m": _in(0.0, 1.0),
    "total_station.outlier_prob": Bound(0.0, 1.0, hi_open=True),
    "total_station.outlier_size_m": _in(0.0, 10.0),
    "total_station.dropout_prob": Bound(0.0, 1.0, hi_open=True),
    "total_station.lock_loss_per_min": _in(0.0, 60.0),
    "total_station.lock_loss_duration_s": _above(0.0, 600.0),
    "sps930.record_format": Bound(choices=("xyz", "havasd")),
    "sps930.angle_unit": Bound(choices=("deg", "gon")),
    "sps930.orientation_rad": _in(-7.0, 7.0),
    "sps930.instrument_height_m": _in(-10.0, 10.0),
    "sps930.reflector_height_m": _in(-10.0, 10.0),
    "sps930.time_label": _in(0, 999),
    "sps930.time_format": Bound(choices=("hms", "seconds")),
    "sps930.latency_s": _in(0.0, 2.0),
    "sps930.lost_after_s": _above(0.0, 60.0),
    "sps930.baud": _in(300, 921600),
    "controller.precontrol": FLAG,
    # the name's shape only: core.controllers.registry knows the built-in laws and loads plug-ins
    "controller.name": Bound(pattern=r"[a-z][a-z0-9-]*|.+:[A-Za-z_][A-Za-z0-9_]*",
                             what="a built-in law's name (pid, lqr, ...) or a plug-in "
                                  "package.module:Class or path/to/file.py:Class"),
    "controller.params": Bound(),  # checked against the law's own defaults when it is built
    "controller.feedforward": FLAG,
    "controller.guided_point": Bound(choices=("", "cg", "prism")),
    "controller.pure_pursuit.lookahead_m": _above(0.0, 2.0),
    "controller.stanley.k_heading_1pm": _above(0.0, 1e4),
    "controller.stanley.k_dev_1ps": _above(0.0, 1e4),
    **{f"controller.{table}.{k}": _in(0.0, 1e12)
       for table in ("lqr", "preview")
       for k in ("q_integral", "q_dev", "q_heading", "q_lag")},
    **{f"controller.{table}.r_kappa": _above(0.0, 1e12) for table in ("lqr", "preview")},
    **{f"controller.{table}.horizon_s": _in(0.0, 10.0) for table in ("lqr", "preview")},
    **{f"controller.{gains}.{k}": _in(0.0, 1e6)
       for gains in ("gains_precontrol", "gains_feedback_only") for k in ("kp", "ki", "kd")},
    "controller.derivative_filter_s": _in(0.0, 10.0),
    "controller.integral_limit_m_s": _in(0.0, 10.0),
    "controller.p_min": Bound(0.0, 100.0, hi_open=True),
    "controller.p_max": Bound(100.0, 10000.0, lo_open=True),
    "controller.lookahead_s": _in(0.0, 5.0),
    "controller.effective_gauge_m": _in(0.0, 2.0),  # 0: the geometric gauge
    "filter.enabled": FLAG,
    "filter.sigma_meas_m": _above(0.0, 1.0),
    "filter.sigma_cross_m": _in(0.0, 1.0),
    "filter.sigma_speed_rel": _in(0.0, 1.0),
    "filter.sigma_omega_base_radps": _in(0.0, 10.0),
    "filter.sigma_omega_rel": _in(0.0, 10.0),
    "filter.model_lag_s": _in(0.0, 5.0),
    "filter.slip_mean": _in(-0.5, 0.5),
    "filter.icr_shift_m": _in(-0.2, 0.2),
    "filter.omega_bias_corr_s": _in(0.0, 100.0),
    "filter.sigma_omega_bias_radps": _in(0.0, 1.0),
    "filter.gate_chi2": _above(0.0, 1000.0),
    "filter.max_consecutive_rejects": _in(0, 1000),
    "filter.init_sigma_pos_m": _above(0.0, 10.0),
    "filter.init_sigma_heading_rad": _above(0.0, 7.0),
    **{f"voltage.{side}.{k}": bound for side in ("left", "right") for k, bound in (
        ("speed_a_mps", _in(0.0, 2.0)), ("volt_a_v", _in(-30.0, 30.0)),
        ("speed_b_mps", _in(0.0, 2.0)), ("volt_b_v", _in(-30.0, 30.0)))},
    "run.trajectory": TEXT,
    "run.alignment": TEXT,
    "run.max_fit_residual_m": _above(0.0, 1.0),
    "run.closure_tol_m": _in(0.0, 0.1),  # 0: only an exact closure closes
    "run.closure_tol_rad": _in(0.0, 0.1),
    "run.laps": _in(1, 10000),
    "run.speed_mps": TRACK_SPEED_MPS,  # and at most vehicle.max_track_speed_mps (validate)
    "run.seed": _in(0, 2**63 - 1),
    "run.sim_profile": TEXT,  # checked against SIM_PROFILES with the list of known ones
    "run.max_measurement_age_s": _above(0.0, 60.0),
    "run.excluded_laps": _in(0, 10000),
    "run.run_in_m": _in(0.0, 5.0),
    "run.poll_period_s": _in(0.001, 1.0),
    "run.command_keepalive_s": _above(0.0, 10.0),
    "run.max_duration_factor": _above(0.0, 100.0),
    "run.max_lateral_deviation_m": _above(0.0, 10.0),
    "run.max_heading_error_rad": _above(0.0, 10.0),
    "run.floor_margin_m": _in(0.0, 100.0),
    "plant.track_fault": Bound(choices=("none", "left-stuck", "right-stuck", "runaway")),
    "plant.track_fault_at_s": _in(0.0, 1e6),
    # fault injection times: < 0 means never, so the range starts below zero
    "total_station.lock_lost_at_s": _in(-1.0, 1e6),
    "total_station.frozen_at_s": _in(-1.0, 1e6),
    "total_station.frozen_duration_s": _in(0.0, 1e6),
    "calibration.speeds_mps": TRACK_SPEED_MPS,
    "calibration.p_values": Bound(0, 10000, lo_open=True, whole=True),
    "calibration.repeats": _in(1, 100),
    "calibration.min_heading_change_rad": _above(0.0, 100.0),
    "calibration.min_path_length_m": _above(0.0, 1000.0),
    "calibration.transient_length_m": _in(0.0, 100.0),
    "calibration.windows": _in(4, 1000),
    "calibration.target_sigma_rel": _above(0.0, 1.0),
    "calibration.stop_at_target": FLAG,
    "calibration.planning_noise_rel": _in(0.0, 1.0),
    "calibration.max_drive_s": _above(0.0, 86400.0),
    "calibration.map": Bound(choices=("auto", "pchip", "eq9")),  # calibration.maps.MAP_SETTINGS
    **{f"lab.floor_{side}_{axis}_m": METRES_ON_THE_FLOOR for side in ("min", "max") for axis in "en"},
    "trajectory.stations": Bound(pattern=r"|\s*[-+]?[0-9.]+(e[-+]?[0-9]+)?\s*:\s*[-+]?[0-9.]+(e[-+]?[0-9]+)?\s*",
                                 what="empty (the whole design) or FROM:TO, two stations in metres"),
    "trajectory.scale": Bound(pattern=r"\s*1\s*:\s*[0-9.]+(e[-+]?[0-9]+)?\s*",
                              what="1:N, the model's scale (1:1, 1:14)"),
    "trajectory.place": Bound(pattern=r"|centre|center|\s*[-+]?[0-9.]+\s*,\s*[-+]?[0-9.]+\s*,\s*[-+]?[0-9.]+\s*",
                              what="empty, centre, or E,N,ROT_DEG (metres, metres, degrees)"),
}

# Keys that moved, with where they are now: a config that still sets one is refused naming it.
MOVED_KEYS = {f"calibration.floor_{side}_{axis}_m": f"[lab] floor_{side}_{axis}_m"
              for side in ("min", "max") for axis in "en"}


def config_leaves(obj, prefix: str = ""):
    """(key, value) of every leaf field of a config dataclass tree, keys as in BOUNDS."""
    for f in fields(obj):
        value = getattr(obj, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            yield from config_leaves(value, key + ".")
        else:
            yield key, value


def check_bounds(cfg: Config, where: str) -> None:
    """ConfigError naming where, the key, the value and its range for the first value of `cfg`
    outside its BOUNDS entry."""
    for key, value in config_leaves(cfg):
        bound = BOUNDS.get(key)
        if bound is None:
            raise ConfigError(f"{key} has no range in core.config.BOUNDS (a program error)")
        items = value if isinstance(value, tuple) else (value,)
        if isinstance(value, tuple) and len(value) > bound.max_items:
            raise ConfigError(f"{where}: {key} has {len(value)} items, at most "
                              f"{bound.max_items} are allowed")
        for item in items:
            if bound.admits(item):
                continue
            shown = f"{key} = {item!r}" if not isinstance(value, tuple) else \
                f"{key} item {item!r}"
            if bound.choices is not None or bound.pattern is not None:
                raise ConfigError(f"{where}: {shown} must be {bound.describe()}")
            raise ConfigError(f"{where}: {shown} is out of range: it must be in "
                              f"{bound.describe()}")


def to_dict(obj) -> Any:
    """A config (or part) as plain JSON/TOML-able data."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, LawParams):
        return obj.as_dict()
    if isinstance(obj, tuple):
        return [to_dict(v) for v in obj]
    return obj


def _coerce(value: Any, current: Any, where: str) -> Any:
    if isinstance(current, LawParams):
        return LawParams.of(value, where)
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if isinstance(current, int) and not isinstance(current, bool):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected a whole number, got {value!r}")
        return value
    if isinstance(current, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if isinstance(current, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(current, tuple):
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        proto = current[0] if current else 0.0
        return tuple(_coerce(v, proto, f"{where}[{i}]") for i, v in enumerate(value))
    raise ConfigError(f"{where}: cannot set a value of this kind")


def apply_overrides(obj, data: dict, where: str):
    """A copy of dataclass `obj` with the nested dict `data` applied; errors name `where.key`."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {data!r}")
    names = {f.name for f in fields(obj)}
    changes = {}
    for key, value in data.items():
        moved = MOVED_KEYS.get(f"{where.rsplit(' ', 1)[-1].rsplit('.', 1)[-1]}.{key}")
        if key not in names and moved:
            raise ConfigError(f"{where}: '{key}' has moved to {moved}: one lab floor now serves "
                              f"the calibration, the trajectories and the run's floor guard")
        if key not in names:
            raise ConfigError(f"{where}: unknown key '{key}' (known: {', '.join(sorted(names))})")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            changes[key] = apply_overrides(current, value, f"{where}.{key}")
        else:
            changes[key] = _coerce(value, current, f"{where}.{key}")
    return replace(obj, **changes) if changes else obj


def overrides_at(values: dict[str, Any], into: dict | None = None) -> dict:
    """Dotted keys (TOML paths such as `run.laps`) and their values as the nested table that
    `apply_overrides` and `build_config` take, merged into a copy of `into` if given (a key set
    here wins). The one way from a key path to a table: command-line options, sweep parameters
    and tuned gains all go through it."""
    out = copy.deepcopy(into) if into else {}
    for key, value in values.items():
        table = out
        *parents, leaf = key.split(".")
        for part in parents:
            table = table.setdefault(part, {})
        table[leaf] = value
    return out


def value_at(obj, key: str) -> Any:
    """The value at the dotted key `key` of a config dataclass tree (`Config()`, a built one):
    ConfigError naming the key if there is no such key or it names a table."""
    where: list[str] = []
    for part in key.split("."):
        if not dataclasses.is_dataclass(obj):
            raise ConfigError(f"'{'.'.join(where)}' is a value, not a table, in '{key}'")
        names = [f.name for f in fields(obj)]
        if part not in names:
            table = ".".join(where) or "the top level"
            raise ConfigError(f"unknown config key '{key}' (no '{part}' in {table}; "
                              f"known: {', '.join(names)})")
        obj = getattr(obj, part)
        where.append(part)
    if dataclasses.is_dataclass(obj):
        raise ConfigError(f"'{key}' is a table; give one of its keys")
    return obj


MAX_CONFIG_BYTES = 1 << 20  # a config file is a page of settings, not data


def load_toml(path: str | Path) -> dict:
    """The TOML file as a dict; ConfigError naming the file (and the line) if it cannot be read,
    is not UTF-8 or is not TOML."""
    file = Path(path)
    with reading(file, "config file", ConfigError):
        data = read_bounded(file, MAX_CONFIG_BYTES, "a config file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise ConfigError(f"config file {file}, line {line}: not UTF-8 text (byte "
                          f"0x{data[exc.start]:02x})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {file}: not TOML: {exc}") from None
    except RecursionError:  # tomllib recurses once per level of nested arrays and tables
        raise ConfigError(f"config file {file}: values nested too deeply; is it a config file?") \
            from None


def build_config(profile: str | None = None, config_file: str | Path | None = None,
                 overrides: dict | None = None, calibrated: bool = False) -> Config:
    """Defaults, then the simulator profile, then (`calibrated`: the run goes through a loaded
    calibration) the profile's CALIBRATED settings, then the TOML file, then CLI overrides;
    validated."""
    cfg = Config()
    check_bounds(cfg, "defaults")
    file_data = load_toml(config_file) if config_file else {}
    if profile is None:
        profile = file_data.get("run", {}).get("sim_profile", cfg.run.sim_profile) if isinstance(
            file_data.get("run"), dict) else cfg.run.sim_profile
    if profile not in SIM_PROFILES:
        raise ConfigError(f"unknown simulator profile '{profile}' (known: {', '.join(SIM_PROFILES)})")
    cfg = apply_overrides(cfg, SIM_PROFILES[profile], f"profile {profile}")
    check_bounds(cfg, f"profile {profile}")
    if calibrated:
        cfg = apply_overrides(cfg, CALIBRATED[profile], f"profile {profile}, calibrated")
        check_bounds(cfg, f"profile {profile}, calibrated")
    if file_data:
        cfg = apply_overrides(cfg, file_data, f"{config_file}")
        check_bounds(cfg, f"{config_file}")
    cfg = apply_overrides(cfg, {"run": {"sim_profile": profile}}, "profile")
    if overrides:
        cfg = apply_overrides(cfg, overrides, "command line")
        check_bounds(cfg, "command line")
    cfg = resolve_gauge(cfg)
    validate(cfg)
    return cfg


def resolve_gauge(cfg: Config) -> Config:
    """`controller.effective_gauge_m` = 0 means the geometric gauge: set it from [vehicle]."""
    if cfg.controller.effective_gauge_m != 0.0:
        return cfg
    return replace(cfg, controller=replace(cfg.controller,
                                           effective_gauge_m=cfg.vehicle.track_gauge_m))


def validate(cfg: Config) -> None:
    def positive(where: str, value: float) -> None:
        if not value > 0:
            raise ConfigError(f"{where} must be positive, got {value}")

    positive("vehicle.track_gauge_m", cfg.vehicle.track_gauge_m)
    positive("vehicle.max_track_speed_mps", cfg.vehicle.max_track_speed_mps)
    positive("plant.track_gauge_m", cfg.plant.track_gauge_m)
    positive("plant.gauge_expansion", cfg.plant.gauge_expansion)
    positive("plant.step_s", cfg.plant.step_s)
    positive("plant.speed_noise_corr_s", cfg.plant.speed_noise_corr_s)
    positive("total_station.rate_hz", cfg.total_station.rate_hz)
    positive("filter.sigma_meas_m", cfg.filter.sigma_meas_m)
    positive("controller.effective_gauge_m", cfg.controller.effective_gauge_m)
    positive("run.max_measurement_age_s", cfg.run.max_measurement_age_s)
    positive("run.poll_period_s", cfg.run.poll_period_s)
    positive("run.command_keepalive_s", cfg.run.command_keepalive_s)
    if cfg.run.laps < 1:
        raise ConfigError(f"run.laps must be at least 1, got {cfg.run.laps}")
    lab = cfg.lab
    for axis, lo, hi in (("e", lab.floor_min_e_m, lab.floor_max_e_m), ("n", lab.floor_min_n_m, lab.floor_max_n_m)):
        if not hi - lo >= MIN_SIDE_M:
            raise ConfigError(f"lab.floor_max_{axis}_m ({hi:g} m) must be at least {MIN_SIDE_M:g} m "
                              f"above lab.floor_min_{axis}_m ({lo:g} m): the floor holds no drive")
    period = 1.0 / cfg.total_station.rate_hz
    if period >= cfg.run.max_measurement_age_s:  # every gap between positions would stop the run
        raise ConfigError(f"total_station.rate_hz {cfg.total_station.rate_hz:g} Hz gives a position "
                          f"every {period:g} s, not within run.max_measurement_age_s "
                          f"{cfg.run.max_measurement_age_s:g} s: raise rate_hz above "
                          f"{1.0 / cfg.run.max_measurement_age_s:g} Hz or max_measurement_age_s "
                          f"above {period:g} s")
    if not 0 < cfg.run.speed_mps <= cfg.vehicle.max_track_speed_mps:
        raise ConfigError(f"run.speed_mps {cfg.run.speed_mps} m/s must be above 0 and at most the "
                          f"maximum track speed {cfg.vehicle.max_track_speed_mps} m/s")
    if not cfg.controller.p_min < 100.0 < cfg.controller.p_max:
        raise ConfigError("controller.p_min must be below 100 and controller.p_max above 100")
    if cfg.total_station.latency_s < 0 or cfg.total_station.latency_jitter_s < 0:
        raise ConfigError("total_station.latency_s and latency_jitter_s must not be negative")
    for name in ("outlier_prob", "dropout_prob"):
        v = getattr(cfg.total_station, name)
        if not 0 <= v < 1:
            raise ConfigError(f"total_station.{name} must be in [0, 1), got {v}")
    for side in ("left", "right"):
        m = getattr(cfg.voltage, side)
        if m.speed_a_mps == m.speed_b_mps:
            raise ConfigError(f"voltage.{side}: the two calibration speeds must differ")
        if m.volt_a_v == m.volt_b_v:  # no speed could be told from a voltage
            raise ConfigError(f"voltage.{side}: the two calibration voltages must differ "
                              f"(volt_a_v = volt_b_v = {m.volt_a_v} V)")
