"""Old module path of drivers.interface_box (the interface box's codec and driver), kept as a
re-export until the importers in dozer_tui move to the new name."""

from .interface_box import *  # noqa: F401,F403
from .interface_box import InterfaceBox, RcBox  # noqa: F401
