"""Opening a serial link: the one place that knows the line settings every instrument here uses.

Any pyserial URL works: a device (/dev/ttyUSB0), a pseudo-terminal, socket://host:port,
spy://PORT?file=log.txt, hwgrep://VID:PID. 8 data bits, no parity, 1 stop bit, no flow control;
modem lines (DTR/RTS) are never touched (on a pty they raise ENOTTY).
"""

from __future__ import annotations

from core.interfaces import InstrumentError


def open_serial(url: str, baud: int, read_timeout_s: float, what: str,
                write_timeout_s: float = 1.0, hint: str = ""):
    """An open pyserial port, or InstrumentError naming `what` and the port (and `hint`)."""
    import serial  # imported here so the codecs need nothing

    try:
        return serial.serial_for_url(url, baudrate=baud, bytesize=8, parity="N", stopbits=1,
                                     timeout=read_timeout_s, write_timeout=write_timeout_s,
                                     xonxoff=False, rtscts=False, dsrdtr=False)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise InstrumentError(f"cannot open {what} port {url}: {exc}{hint}") from None
