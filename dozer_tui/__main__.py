"""`python -m dozer_tui`: the same entry point as the `dozer-tui` command."""

import sys

from .cli import main

sys.exit(main())
