"""The state estimator learned from recorded sessions, offline and headless.

Rooms: `recording` (a session folder read back as the filter saw it: its settings, steering
map, measurements and every command, in the order the run gave them to the filter), `replay`
(the filter run again over a recording: filtered track, innovations, NIS, their statistics and,
in simulation, the error against the truth), `noise_fit` (the filter's noise and the model's terms
found by maximum likelihood of the innovations over replays). docs/estimation.md says what they measured.
"""

from .noise_fit import FIT_KEYS, TERMS, NoiseFit, fit_noise, negative_log_likelihood
from .recording import Recording, ReplayError, load_recording
from .replay import ReplayResult, innovation_stats, replay, truth_errors, write_replay

__all__ = [
    "FIT_KEYS", "TERMS", "NoiseFit", "Recording", "ReplayError", "ReplayResult", "fit_noise",
    "innovation_stats", "load_recording", "negative_log_likelihood", "replay", "truth_errors",
    "write_replay",
]
