"""The benchmark sections of `dozer-tui bench`, headless: `sections` (the list and the one place
that runs them), `common` (seeds, probe, percentiles), `realtime`, `accuracy` (rms, calibration,
controllers), `instruments` (geocom, hil), `resources` (memory, pointfile, report), `designs` (landxml), `sweep`, and
`loop` (lateness without a UI). The `tui` section measures the app and lives with it
(`dozer_tui.tui.bench`); `sections` reaches it through one function-level import.
"""
