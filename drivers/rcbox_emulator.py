"""Old module path of drivers.interface_box_emulator, kept as a re-export until the importers move."""

from .interface_box_emulator import InterfaceBoxEmulator, RcBoxEmulator, serve_on_pty  # noqa: F401
