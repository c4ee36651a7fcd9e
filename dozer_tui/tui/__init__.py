"""The Textual app: `app.py` (the app, its keys, the run's life cycle and the one safe stop),
`screens/`, `widgets/`, `messages.py` (what crosses threads), `quiet.py` (garbage collection in
the quiet time after a cycle), `bench.py` (the bench's `tui` section, which measures the app).

Only `dozer_tui.cli` (to start the app) and the bench (through `tui.bench.bench_tui`) reach in
here; nothing headless imports this package (tests/test_import_hygiene.py).
"""
