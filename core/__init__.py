"""The guidance engine: vehicle model, trajectories, Kalman filter, controller, plant simulator,
runner, calibration and sessions. Never imports drivers, dozer_tui or textual."""
