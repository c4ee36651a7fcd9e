"""Test-wide setup: one BLAS thread per process, as the program itself sets (dozer_tui/__init__.py);
the tests import core before dozer_tui, so it is set here too, before numpy loads."""

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

# the stop records of sessions whose folder refused them go to a folder of the test run's own,
# never the user's ~/.local/state
if not os.environ.get("DOZER_TUI_STATE"):
    import tempfile

    os.environ["DOZER_TUI_STATE"] = tempfile.mkdtemp(prefix="dozer-tui-state-")
