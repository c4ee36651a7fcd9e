"""The whole lab on pseudo-terminals: a GeoCOM total station and the interface box around ONE
simulated dozer, on one real-time clock (hardware-in-the-loop rehearsal).

The box emulator turns the voltages it receives back into track speeds and commands the plant;
the total-station emulator measures the plant's prism from its own axis position. The program
under test sees two serial ports and cannot tell them from the lab's instruments.
"""

from __future__ import annotations

import time
from dataclasses import replace

from core.config import Config
from core.plant import Plant

from .geocom_emulator import EmulatorConfig
from .geocom_emulator import serve_on_pty as serve_geocom
from .interface_box_emulator import serve_on_pty as serve_box


class EmulatedLab:
    """`geocom` / `geocom_port`: the total-station emulator and its pty; `box` / `box_port`: the
    interface-box emulator and its pty; `plant`: the dozer both of them see; `clock`: seconds."""

    def __init__(self, cfg: Config, start_pose: tuple[float, float, float], *,
                 profile: str = "tcrp1201", baud: int = 115200, watchdog_ms: int = 300,
                 seed: int | None = None, instrument_model: str = "profile") -> None:
        """instrument_model "profile": the total station measures as the simulator profile's
        [total_station] says (rate, radial and tangential noise, no angle-distance desync), so a
        rehearsal is comparable with a pure-simulator run; "leica": the instrument profile's
        own figures (EDM 3 mm + 1.5 ppm at 0.15 s, 1", 30 ms angle-distance desync)."""
        self.cfg = cfg
        self._t_base = time.monotonic()
        self.clock = lambda: time.monotonic() - self._t_base
        self.plant = Plant(cfg.plant, start_pose, seed=cfg.run.seed if seed is None else seed,
                           t0_s=self.clock())
        ts = cfg.total_station
        self._geocom_t0 = self.clock()
        emu_cfg = replace(EmulatorConfig(), axis_enh=(ts.station_e_m, ts.station_n_m, ts.station_h_m))
        if instrument_model == "profile":
            reach_m = self._typical_distance_m(start_pose)
            emu_cfg = replace(emu_cfg, t_edm_s=1.0 / ts.rate_hz, sigma_d_a_m=ts.sigma_radial_m,
                              sigma_d_b_ppm=0.0, sigma_ang_rad=ts.sigma_tangential_m / reach_m,
                              tau_ad_s=0.0)
        elif instrument_model != "leica":
            raise ValueError(f"instrument model must be 'profile' or 'leica', got {instrument_model!r}")
        self.geocom, self.geocom_port = serve_geocom(
            profile, baud, prism_at=self._prism_at, config=emu_cfg, clock=self.clock)
        self.box, self.box_port = serve_box(cfg.voltage, apply=self._apply,
                                            watchdog_ms=watchdog_ms, clock=self.clock)
        self.baud = baud

    def _typical_distance_m(self, start_pose) -> float:
        """Station to start distance, at least 2 m: turns the tangential noise into an angle."""
        ts = self.cfg.total_station
        return max(2.0, ((start_pose[0] - ts.station_e_m) ** 2
                         + (start_pose[1] - ts.station_n_m) ** 2) ** 0.5 + 2.0)

    def _prism_at(self, t_emu_s: float) -> tuple[float, float, float]:
        """The GeoCOM emulator's time counts from its own start; the plant's from the lab's."""
        e, n = self.plant.prism_at(self.geocom.clock_time(t_emu_s) if hasattr(self, "geocom")
                                   else t_emu_s + self._geocom_t0)
        return e, n, 0.0

    def _apply(self, t_s: float, v_left_mps: float, v_right_mps: float) -> None:
        self.plant.command(t_s, v_left_mps, v_right_mps)

    def close(self) -> None:
        for part in (getattr(self, "geocom", None), getattr(self, "box", None)):
            if part is not None:
                try:
                    part.close()
                except Exception:
                    pass
