"""A GeoCOM total-station emulator (TCRP1201 / TS30) for tests, rehearsals and `emulate geocom`.

model.py: profiles, configuration, fault switches and the instrument physics (lock model, EDM).
server.py: `GeoComEmulator`, the model served over GeoCOM on a pty, fds or a socket.
The names below are re-exported so that `from drivers.geocom_emulator import serve_on_pty` works.
"""

from ..prism_paths import circle_path, hold_until_locked, line_path, scripted_path, static_point
from .model import PRISM_CONSTANTS_M, PROFILES, EmulatorConfig, Faults, GeoComProfile, InstrumentModel
from .server import GeoComEmulator, serve_on_fds, serve_on_pty, serve_on_socket

__all__ = [
    "circle_path", "hold_until_locked", "line_path", "scripted_path", "static_point",
    "PRISM_CONSTANTS_M", "PROFILES", "EmulatorConfig", "Faults", "GeoComProfile",
    "InstrumentModel", "GeoComEmulator", "serve_on_fds", "serve_on_pty", "serve_on_socket",
]
