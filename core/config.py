"""Configuration: frozen dataclasses with lab defaults, simulator profiles, and TOML loading.

A TOML file mirrors the dataclass tree: top-level tables `[vehicle]`, `[plant]`,
`[total_station]`, `[controller]`, `[controller.gains_precontrol]`, `[filter]`, `[voltage]`,
`[run]`, `[calibration]`, `[sps930]`. Unknown tables or keys and values of the wrong type are errors that name
the file and the key. Precedence: CLI > config file > simulator profile > defaults.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from .interfaces import ConfigError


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
    (tools/tune_controllers.py, seeds 1-3); the stress profile has its own."""

    q_integral: float = 1.0e5
    q_dev: float = 1.0e6
    q_heading: float = 1.0e3
    q_lag: float = 0.0
    r_kappa: float = 1.0
    horizon_s: float = 2.0


CONTROLLERS = ("pid", "pure-pursuit", "stanley", "lqr", "preview")


@dataclass(frozen=True)
class ControllerConfig:
    name: str = "pid"  # one of CONTROLLERS; `--controller NAME`
    precontrol: bool = True  # False: no feed-forward and the CG guided (`--no-precontrol`)
    feedforward: bool = True  # the curvature feed-forward (`--no-feedforward`)
    guided_point: str = ""  # "cg" or "prism"; "" = as the trajectory declares it
    gains_precontrol: PidGains = PidGains(kp=8000.0, ki=400.0, kd=800.0)
    # without pre-control the CG is guided: no prism offset to damp the loop, so the damping is
    # kd's (tools/tune_controllers.py on seeds 1-3, see docs/precontrol.md)
    gains_feedback_only: PidGains = PidGains(kp=6000.0, ki=8000.0, kd=8000.0)
    derivative_filter_s: float = 0.2  # first-order filter on the derivative term
    integral_limit_m_s: float = 0.01  # anti-windup clamp on the integral of e
    p_min: float = 20.0
    p_max: float = 500.0
    lookahead_s: float = 0.15  # pre-control station s + v * lookahead (latency + actuator)
    effective_gauge_m: float = 0.184  # ideal eq. (9) inverse until a calibration is loaded
    pure_pursuit: PurePursuitGains = PurePursuitGains()
    stanley: StanleyGains = StanleyGains()
    lqr: LqrWeights = LqrWeights()
    preview: LqrWeights = LqrWeights()


@dataclass(frozen=True)
class FilterConfig:
    enabled: bool = True
    sigma_meas_m: float = 0.0015
    sigma_speed_rel: float = 0.03  # process noise on the mean speed, fraction of v
    sigma_omega_base_radps: float = 0.05  # tuned on the simulator: floor and slip variability
    sigma_omega_rel: float = 0.05  # plus this fraction of |omega|
    model_lag_s: float = 0.15  # first-order lag applied to the commanded speeds in the model
    slip_mean: float = 0.02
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
    laps: int = 4
    speed_mps: float = 0.10
    seed: int = 1
    sim_profile: str = "nominal"
    max_measurement_age_s: float = 1.0  # older than this: stop the tracks
    excluded_laps: tuple[int, ...] = (1,)
    poll_period_s: float = 0.005
    command_keepalive_s: float = 0.1  # resend the last command when no position came this long
    max_duration_factor: float = 3.0  # abort if the laps take this many times their nominal time


@dataclass(frozen=True)
class CalibrationConfig:
    speeds_mps: tuple[float, ...] = (0.06, 0.10)
    p_values: tuple[float, ...] = (60, 70, 80, 90, 95, 105, 110, 120, 130, 140)
    repeats: int = 2
    min_heading_change_rad: float = 13.0  # two full circles: averages the slip and speed noise
    min_path_length_m: float = 1.0
    transient_length_m: float = 0.5  # dropped at the start of each drive
    floor_min_e_m: float = -2.0
    floor_max_e_m: float = 5.0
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
        "filter": {"model_lag_s": 0.30, "sigma_meas_m": 0.003, "sigma_omega_base_radps": 0.08},
        "controller": {
            "gains_precontrol": {"kp": 8000.0, "ki": 800.0, "kd": 3200.0},
            "gains_feedback_only": {"kp": 3000.0, "ki": 2400.0, "kd": 8000.0},
            # tools/tune_controllers.py on seeds 1-3 (docs/controllers.md)
            "stanley": {"k_heading_1pm": 30.0, "k_dev_1ps": 4.0},
            "lqr": {"q_integral": 1.0e6, "q_dev": 1.0e7, "q_heading": 300.0},
            "preview": {"q_integral": 1.0e6, "q_dev": 1.0e7, "q_heading": 300.0},
        },
    },
}


def to_dict(obj) -> Any:
    """A config (or part) as plain JSON/TOML-able data."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, tuple):
        return [to_dict(v) for v in obj]
    return obj


def _coerce(value: Any, current: Any, where: str) -> Any:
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
        if key not in names:
            raise ConfigError(f"{where}: unknown key '{key}' (known: {', '.join(sorted(names))})")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            changes[key] = apply_overrides(current, value, f"{where}.{key}")
        else:
            changes[key] = _coerce(value, current, f"{where}.{key}")
    return replace(obj, **changes) if changes else obj


def load_toml(path: str | Path) -> dict:
    file = Path(path)
    try:
        with file.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {file} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {file}: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"config file {file}: {exc.strerror}") from None


def build_config(profile: str | None = None, config_file: str | Path | None = None,
                 overrides: dict | None = None) -> Config:
    """Defaults, then the simulator profile, then the TOML file, then CLI overrides; validated."""
    cfg = Config()
    file_data = load_toml(config_file) if config_file else {}
    if profile is None:
        profile = file_data.get("run", {}).get("sim_profile", cfg.run.sim_profile) if isinstance(
            file_data.get("run"), dict) else cfg.run.sim_profile
    if profile not in SIM_PROFILES:
        raise ConfigError(f"unknown simulator profile '{profile}' (known: {', '.join(SIM_PROFILES)})")
    cfg = apply_overrides(cfg, SIM_PROFILES[profile], f"profile {profile}")
    if file_data:
        cfg = apply_overrides(cfg, file_data, f"{config_file}")
    cfg = apply_overrides(cfg, {"run": {"sim_profile": profile}}, "profile")
    if overrides:
        cfg = apply_overrides(cfg, overrides, "command line")
    validate(cfg)
    return cfg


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
