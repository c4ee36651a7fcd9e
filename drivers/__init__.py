"""Everything that talks to instruments, and the emulators and simulators that stand in for them.

Drivers (the PC side): `geocom/` (Leica total stations), `sps930.py` (Trimble SPS930 line
stream), `interface_box.py` (the remote-control interface box); all read their ports through
`serial_lines.py` (one reader thread, one raw-log format). Emulators (the instrument side, on a
pty via `emulator_link.py`): `geocom_emulator/`, `sps930_emulator.py`, `interface_box_emulator.py`,
and `lab_emulator.py` (both around one simulated dozer); `prism_paths.py` scripts their prism.
`simulated.py`: in-process simulated instruments over the plant.
"""
