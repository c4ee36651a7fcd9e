"""Leica GeoCOM (ASCII) codec and a tracking driver for TPS1200 / TS30 total stations.

Implements `shared/protocols/geocom.md` section 7: frames (7.2), exchange rules (7.3), the tracking
sequence and the instrument-to-host time mapping (7.8). The codec is pure functions; the driver
`GeoComTotalStation` implements `core.interfaces.PositionSource` with one I/O thread that is the only
code touching the port. Units on the wire and here: metres, radians, milliseconds (instrument time).
"""

from __future__ import annotations

import enum
import logging
import math
import re
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Iterable, Sequence

from core.interfaces import Identity, InstrumentError, LockState, Measurement

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------------
# RPC numbers (7.4) and enums (2.3)


class RPC(enum.IntEnum):
    COM_NullProc = 0
    COM_SetDoublePrecision = 107
    COM_GetDoublePrecision = 108
    COM_GetSWVersion = 110
    COM_SwitchOnTPS = 111
    CSV_GetInstrumentNo = 5003
    CSV_GetInstrumentName = 5004
    CSV_GetDateTime = 5008
    CSV_GetSWVersion = 5034
    CSV_GetDeviceConfig = 5035
    MOT_ReadLockStatus = 6021
    AUS_SetUserAtrState = 18005
    AUS_GetUserAtrState = 18006
    AUS_SetUserLockState = 18007
    AUS_GetUserLockState = 18008
    AUT_FineAdjust = 9037
    AUT_Search = 9029
    AUT_LockIn = 9013
    AUT_PS_SearchWindow = 9052
    TMC_SetInclineSwitch = 2006
    TMC_GetInclineSwitch = 2007
    TMC_DoMeasure = 2008
    TMC_GetStation = 2009
    TMC_SetStation = 2010
    TMC_GetHeight = 2011
    TMC_SetHeight = 2012
    TMC_SetEdmMode = 2020
    TMC_GetEdmMode = 2021
    TMC_GetPrismCorr = 2023
    TMC_SetPrismCorr = 2024
    TMC_GetCoordinate = 2082
    TMC_GetAngle5 = 2107
    TMC_GetSimpleMea = 2108
    TMC_SetOrientation = 2113
    TMC_GetFullMeas = 2167
    BAP_SetPrismType = 17008
    BAP_GetPrismType = 17009
    BMM_BeepAlarm = 11004


TMC_STOP, TMC_DEF_DIST, TMC_CLEAR = 0, 1, 3
TMC_AUTO_INC = 1
EDM_SINGLE_STANDARD, EDM_CONT_DYNAMIC, EDM_CONT_FAST = 2, 7, 9
MOT_LOCKED_OUT, MOT_LOCKED_IN, MOT_PREDICTION = 0, 1, 2
PRISM_ROUND, PRISM_MINI, PRISM_360, PRISM_360_MINI = 0, 1, 3, 7

# --------------------------------------------------------------------------------------------------
# Return codes (1.6)

RC_NAMES: dict[int, str] = {
    0: "GRC_OK", 1: "GRC_UNDEFINED", 2: "GRC_IVPARAM", 3: "GRC_IVRESULT", 4: "GRC_FATAL",
    5: "GRC_NOT_IMPL", 6: "GRC_TIME_OUT", 7: "GRC_SET_INCOMPL", 8: "GRC_ABORT", 9: "GRC_NOMEMORY",
    10: "GRC_NOTINIT", 12: "GRC_SHUT_DOWN", 13: "GRC_SYSBUSY", 14: "GRC_HWFAILURE",
    15: "GRC_ABORT_APPL", 16: "GRC_LOW_POWER", 17: "GRC_IVVERSION", 18: "GRC_BATT_EMPTY",
    20: "GRC_NO_EVENT", 21: "GRC_OUT_OF_TEMP", 22: "GRC_INSTRUMENT_TILT", 23: "GRC_COM_SETTING",
    24: "GRC_NO_ACTION", 25: "GRC_SLEEP_MODE", 26: "GRC_NOTOK", 27: "GRC_NA", 28: "GRC_OVERFLOW",
    29: "GRC_STOPPED",
    512: "GRC_ATA_NOT_READY", 513: "GRC_ATA_NO_RESULT", 514: "GRC_ATA_SEVERAL_TARGETS",
    515: "GRC_ATA_BIG_SPOT", 516: "GRC_ATA_BACKGROUND", 517: "GRC_ATA_NO_TARGETS",
    518: "GRC_ATA_NOT_ACCURAT", 519: "GRC_ATA_SPOT_ON_EDGE", 522: "GRC_ATA_BLOOMING",
    523: "GRC_ATA_NOT_BUSY", 524: "GRC_ATA_STRANGE_LIGHT", 525: "GRC_ATA_V24_FAIL",
    539: "GRC_ATA_ATR_SYSTEM_ERR",
    769: "GRC_EDM_SYSTEM_ERR", 770: "GRC_EDM_INVALID_COMMAND", 771: "GRC_EDM_BOOM_ERR",
    772: "GRC_EDM_SIGN_LOW_ERR", 774: "GRC_EDM_SIGN_HIGH_ERR", 775: "GRC_EDM_TIMEOUT",
    776: "GRC_EDM_FLUKT_ERR", 786: "GRC_EDM_BUSY", 787: "GRC_EDM_NO_MEASACTIVITY",
    818: "GRC_EDM_DISTRANGE_ERR", 819: "GRC_EDM_SIGNTONOISE_ERR", 823: "GRC_EDM_MULTRG_ERR",
    1283: "GRC_TMC_NO_FULL_CORRECTION", 1284: "GRC_TMC_ACCURACY_GUARANTEE",
    1285: "GRC_TMC_ANGLE_OK", 1288: "GRC_TMC_ANGLE_NOT_FULL_CORR",
    1289: "GRC_TMC_ANGLE_NO_ACC_GUARANTY", 1290: "GRC_TMC_ANGLE_ERROR", 1291: "GRC_TMC_DIST_PPM",
    1292: "GRC_TMC_DIST_ERROR", 1293: "GRC_TMC_BUSY", 1294: "GRC_TMC_SIGNAL_ERROR",
    1792: "GRC_MOT_UNREADY", 1793: "GRC_MOT_BUSY", 1794: "GRC_MOT_NOT_OCONST",
    1795: "GRC_MOT_NOT_CONFIG", 1796: "GRC_MOT_NOT_POSIT", 1797: "GRC_MOT_NOT_SERVICE",
    1798: "GRC_MOT_NOT_BUSY", 1799: "GRC_MOT_NOT_LOCK", 1800: "GRC_MOT_NOT_SPIRAL",
    3072: "GRC_COM_ERO", 3073: "GRC_COM_CANT_ENCODE", 3074: "GRC_COM_CANT_DECODE",
    3075: "GRC_COM_CANT_SEND", 3076: "GRC_COM_CANT_RECV", 3077: "GRC_COM_TIMEDOUT",
    3078: "GRC_COM_WRONG_FORMAT", 3079: "GRC_COM_VER_MISMATCH", 3080: "GRC_COM_CANT_DECODE_REQ",
    3081: "GRC_COM_PROC_UNAVAIL", 3082: "GRC_COM_CANT_ENCODE_REP", 3083: "GRC_COM_SYSTEM_ERR",
    3085: "GRC_COM_FAILED", 3086: "GRC_COM_NO_BINARY", 3087: "GRC_COM_INTR",
    3090: "GRC_COM_REQUIRES_8DBITS", 3093: "GRC_COM_TR_ID_MISMATCH", 3094: "GRC_COM_NOT_GEOCOM",
    3095: "GRC_COM_UNKNOWN_PORT", 3099: "GRC_COM_ERO_END", 3100: "GRC_COM_OVERRUN",
    3101: "GRC_COM_SRVR_RX_CHECKSUM_ERROR", 3102: "GRC_COM_CLNT_RX_CHECKSUM_ERROR",
    3103: "GRC_COM_PORT_NOT_AVAILABLE", 3104: "GRC_COM_PORT_NOT_OPEN", 3105: "GRC_COM_NO_PARTNER",
    3106: "GRC_COM_ERO_NOT_STARTED", 3107: "GRC_COM_CONS_REQ", 3108: "GRC_COM_SRVR_IS_SLEEPING",
    3109: "GRC_COM_SRVR_IS_OFF",
    8704: "GRC_AUT_TIMEOUT", 8705: "GRC_AUT_DETENT_ERROR", 8706: "GRC_AUT_ANGLE_ERROR",
    8707: "GRC_AUT_MOTOR_ERROR", 8708: "GRC_AUT_INCACC", 8709: "GRC_AUT_DEV_ERROR",
    8710: "GRC_AUT_NO_TARGET", 8711: "GRC_AUT_MULTIPLE_TARGETS", 8712: "GRC_AUT_BAD_ENVIRONMENT",
    8713: "GRC_AUT_DETECTOR_ERROR", 8714: "GRC_AUT_NOT_ENABLED", 8715: "GRC_AUT_CALACC",
    8716: "GRC_AUT_ACCURACY", 8717: "GRC_AUT_DIST_STARTED", 8718: "GRC_AUT_SUPPLY_TOO_HIGH",
    8719: "GRC_AUT_SUPPLY_TOO_LOW", 8720: "GRC_AUT_NO_WORKING_AREA", 8721: "GRC_AUT_ARRAY_FULL",
    8722: "GRC_AUT_NO_DATA",
}

GRC_OK, GRC_IVPARAM, GRC_ABORT, GRC_NOT_IMPL, GRC_NA = 0, 2, 8, 5, 27
GRC_TMC_ACCURACY_GUARANTEE, GRC_TMC_ANGLE_OK, GRC_TMC_DIST_ERROR, GRC_TMC_BUSY = 1284, 1285, 1292, 1293
GRC_ATA_NO_TARGETS = 517
GRC_AUT_NO_TARGET, GRC_AUT_NOT_ENABLED = 8710, 8714
GRC_COM_TIMEDOUT, GRC_COM_CANT_DECODE_REQ, GRC_COM_PROC_UNAVAIL = 3077, 3080, 3081


def rc_name(rc: int) -> str:
    """`GRC_TMC_ANGLE_OK (1285)`; unknown codes as `RC 30`."""
    name = RC_NAMES.get(rc)
    return f"{name} ({rc})" if name else f"RC {rc}"


class Result(enum.Enum):
    """Classification of a measurement reply (7.3 rule 4)."""

    VALID = "valid"
    ANGLES_ONLY = "angles_only"
    NO_TARGET = "no_target"
    RETRY = "retry"
    FAIL = "fail"


_VALID_RCS = frozenset({0, 1283, 1284})
_ANGLES_ONLY_RCS = frozenset({1285, 1288, 1289})
_NO_TARGET_RCS = frozenset({1292, 517, 524, 8709, 8710, 8716})
_RETRY_RCS = frozenset({1293, 13})


def classify(rc_com: int, rc: int) -> Result:
    if rc_com != 0:
        return Result.FAIL
    if rc in _VALID_RCS:
        return Result.VALID
    if rc in _ANGLES_ONLY_RCS:
        return Result.ANGLES_ONLY
    if rc in _NO_TARGET_RCS:
        return Result.NO_TARGET
    if rc in _RETRY_RCS:
        return Result.RETRY
    return Result.FAIL


# --------------------------------------------------------------------------------------------------
# Value encoding (1.4, 7.2)

TERM = b"\r\n"


def encode_param(value) -> str:
    """One request parameter: bool 0/1, int decimal, float repr (never fixed decimals), str quoted."""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot send non-finite double {value!r}")
        return repr(value)
    if isinstance(value, str):
        return encode_string(value)
    raise TypeError(f"cannot encode GeoCOM parameter of type {type(value).__name__}")


def encode_string(text: str) -> str:
    out = []
    for ch in text:
        code = ord(ch)
        if code < 0x20 or code > 0x7E or ch in '"\\':
            if code > 0xFF:
                raise ValueError(f"character {ch!r} cannot be sent in a GeoCOM string")
            out.append(f"\\x{code:02x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def build_request(rpc: int, trid: int, params: Sequence = ()) -> bytes:
    """`%R1Q,<rpc>,<trid>:<p0>,<p1>...\\r\\n` as ASCII bytes."""
    body = ",".join(encode_param(p) for p in params)
    return f"%R1Q,{int(rpc)},{int(trid)}:{body}".encode("ascii") + TERM


def split_values(text: str) -> tuple[str, ...]:
    """Split a comma-separated value list, keeping commas inside "..." and '...' intact."""
    if text is None or text == "":
        return ()
    values, cur, quote = [], [], None
    i = 0
    while i < len(text):
        ch = text[i]
        if quote:
            cur.append(ch)
            if ch == "\\" and quote == '"' and i + 1 < len(text):
                cur.append(text[i + 1])
                i += 1
            elif ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
            cur.append(ch)
        elif ch == ",":
            values.append("".join(cur))
            cur = []
        else:
            cur.append(ch)
        i += 1
    values.append("".join(cur))
    return tuple(values)


def decode_long(text: str) -> int:
    t = text.strip()
    if t.lower().startswith(("0x", "-0x")):
        return int(t, 16)
    return int(t)


def decode_double(text: str) -> float:
    return float(text.strip())


def decode_bool(text: str) -> bool:
    t = text.strip()
    if t not in ("0", "1"):
        raise ValueError(f"not a GeoCOM boolean: {text!r}")
    return t == "1"


def decode_byte(text: str) -> int:
    t = text.strip()
    if len(t) != 4 or t[0] != "'" or t[-1] != "'":
        raise ValueError(f"not a GeoCOM byte: {text!r}")
    return int(t[1:3], 16)


_ESCAPE = re.compile(r"\\x([0-9A-Fa-f]{2})")


def decode_string(text: str) -> str:
    t = text.strip()
    if len(t) < 2 or t[0] != '"' or t[-1] != '"':
        raise ValueError(f"not a GeoCOM string: {text!r}")
    return _ESCAPE.sub(lambda m: chr(int(m.group(1), 16)), t[1:-1])


# --------------------------------------------------------------------------------------------------
# Replies (driver side)

REPLY_RE = re.compile(r"^%R1P,(\d+)(?:,(-?\d+))?(?:,(\d+))?:(\d+)(?:,(.*))?$")


@dataclass(frozen=True)
class Reply:
    """A parsed reply. `values` are the raw strings after RC; decode them with decode_*.

    t_rx_s / t_rx_corr_s: driver-clock time the terminator arrived / start-of-reply estimate.
    """

    rc_com: int
    trid: int
    rc: int
    values: tuple[str, ...] = ()
    line: str = ""
    t_rx_s: float = math.nan
    t_rx_corr_s: float = math.nan
    synthetic: bool = False

    @property
    def ok(self) -> bool:
        return self.rc_com == 0 and self.rc == 0

    @property
    def code(self) -> int:
        """The code that matters: RC_COM if the link failed, else RC."""
        return self.rc_com if self.rc_com else self.rc

    def describe(self) -> str:
        return rc_name(self.code)


def parse_reply(line: str | bytes) -> Reply | None:
    """Parse one reply line (terminator optional); None if it is not a GeoCOM reply."""
    if isinstance(line, bytes):
        try:
            line = line.decode("ascii")
        except UnicodeDecodeError:
            return None
    text = line.rstrip("\r\n")
    m = REPLY_RE.match(text)
    if m is None:
        return None
    rc_com, trid, _crc, rc, values = m.groups()
    return Reply(rc_com=int(rc_com), trid=int(trid) if trid is not None else 0, rc=int(rc),
                 values=split_values(values) if values is not None else (), line=text)


# --------------------------------------------------------------------------------------------------
# Requests and replies (emulator side)

REQUEST_RE = re.compile(r"^%R1Q,(\d+)(?:,(\d+))?(?:,(\d+))?:(.*)$")


@dataclass(frozen=True)
class Request:
    rpc: int
    trid: int | None
    params: tuple[str, ...]


def parse_request(line: str | bytes) -> Request | None:
    """Parse a request line; bytes before `%` (e.g. the optional leading LF) are ignored."""
    if isinstance(line, bytes):
        line = line.decode("ascii", errors="replace")
    text = line.rstrip("\r\n")
    start = text.find("%")
    if start < 0:
        return None
    m = REQUEST_RE.match(text[start:])
    if m is None:
        return None
    rpc, trid, _crc, params = m.groups()
    if int(rpc) > 65535:
        return None
    return Request(rpc=int(rpc), trid=int(trid) if trid is not None else None,
                   params=split_values(params))


def format_double(x: float, precision: int = 15) -> str:
    """Instrument-side double: `precision` decimals, trailing zeros stripped, one digit kept."""
    text = f"{x:.{precision}f}"
    if "." not in text:
        return text + ".0"
    text = text.rstrip("0")
    if text.endswith("."):
        text += "0"
    if text in ("-0.0",):
        return "0.0"
    return text


def format_value(value, precision: int = 15) -> str:
    """Emulator-side value encoding; bytes-like single ints are passed as GeoByte."""
    if isinstance(value, GeoByte):
        return f"'{value.value & 0xFF:02x}'"
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return format_double(value, precision)
    if isinstance(value, str):
        return encode_string(value)
    raise TypeError(f"cannot encode reply value of type {type(value).__name__}")


@dataclass(frozen=True)
class GeoByte:
    value: int


def format_reply(rc_com: int, trid: int | None, rc: int, values: Iterable = (),
                 precision: int = 15) -> bytes:
    body = "".join("," + format_value(v, precision) for v in values)
    return f"%R1P,{rc_com},{trid or 0}:{rc}{body}".encode("ascii") + TERM


# --------------------------------------------------------------------------------------------------
# Instrument time -> host clock (7.8)


def wrap_delta_ms(new_ms: int, old_ms: int) -> int:
    """Signed difference of two 32-bit SYSTIME values, robust to the wrap."""
    d = (int(new_ms) - int(old_ms)) & 0xFFFFFFFF
    return d - (1 << 32) if d >= (1 << 31) else d


class InstrumentClockMap:
    """Running linear fit t_host = t_instr + a + b*t_instr on the minimum-delay envelope.

    Feed `add(instr_ms, t_host_s)` with pairs whose instrument time is the reply's own epoch
    (CoordContTime) and whose host time is the start-of-reply estimate; `map(instr_ms)` then maps any
    instrument epoch (CoordTime). Instrument times are unwrapped (signed 32-bit SYSTIME).
    `window` samples are kept; the envelope takes the smallest delay in each of `bins` slices.
    """

    def __init__(self, window: int = 600, bins: int = 12, reply_delay_s: float = 0.0) -> None:
        self.window = window
        self.bins = bins
        self.reply_delay_s = reply_delay_s
        self._ref_raw: int | None = None
        self._ref_unwrapped = 0
        self._samples: deque[tuple[float, float]] = deque(maxlen=window)
        self._a = 0.0
        self._b = 0.0
        self._t_origin_s: float | None = None
        self._n_added = 0

    def unwrap(self, raw_ms: int) -> int:
        """Continuous instrument time in ms (relative to the first value seen, plus that value)."""
        if self._ref_raw is None:
            self._ref_raw = int(raw_ms)
            self._ref_unwrapped = int(raw_ms)
            return self._ref_unwrapped
        return self._ref_unwrapped + wrap_delta_ms(raw_ms, self._ref_raw)

    def _advance_ref(self, raw_ms: int) -> int:
        u = self.unwrap(raw_ms)
        if u >= self._ref_unwrapped:
            self._ref_raw, self._ref_unwrapped = int(raw_ms), u
        return u

    def add(self, instr_ms: int, t_host_s: float) -> None:
        u = self._advance_ref(instr_ms)
        t_i = u / 1000.0
        if self._t_origin_s is None:
            self._t_origin_s = t_i
        t_rel, d = t_i - self._t_origin_s, t_host_s - t_i
        self._samples.append((t_rel, d))
        self._n_added += 1
        if len(self._samples) < 8 or self._n_added % 10 == 0:
            self._fit()
        elif d < self._a + self._b * t_rel:  # a new minimum lowers the envelope at once
            self._a = d - self._b * t_rel

    def _fit(self) -> None:
        s = self._samples
        if not s:
            return
        t_lo, t_hi = s[0][0], s[-1][0]
        span = t_hi - t_lo
        if len(s) < 8 or span < 1.0:
            self._a, self._b = min(d for _, d in s), 0.0
            return
        width = span / self.bins
        mins: dict[int, tuple[float, float]] = {}
        for t, d in s:
            k = min(int((t - t_lo) / width), self.bins - 1)
            if k not in mins or d < mins[k][1]:
                mins[k] = (t, d)
        pts = list(mins.values())
        n = len(pts)
        mt = sum(p[0] for p in pts) / n
        md = sum(p[1] for p in pts) / n
        stt = sum((p[0] - mt) ** 2 for p in pts)
        b = sum((p[0] - mt) * (p[1] - md) for p in pts) / stt if stt > 0 else 0.0
        a = md - b * mt
        # keep the line under every envelope point (a lower envelope, not a mean)
        a += min(p[1] - (a + b * p[0]) for p in pts)
        self._a, self._b = a, b

    @property
    def ready(self) -> bool:
        return bool(self._samples)

    def map(self, instr_ms: int) -> float:
        """Host-clock seconds for an instrument epoch (after at least one `add`)."""
        t_i = self.unwrap(instr_ms) / 1000.0
        rel = t_i - (self._t_origin_s or 0.0)
        return t_i + self._a + self._b * rel - self.reply_delay_s


# --------------------------------------------------------------------------------------------------
# Driver configuration


@dataclass(frozen=True)
class GeoComSetup:
    """Station setup and tracking parameters sent to the instrument (None = leave the instrument's).

    station: (E0, N0, H0, instrument height) in metres; orientation_rad: the Hz the telescope
    currently points at (backsight), radians clockwise from grid north.
    """

    station: tuple[float, float, float, float] | None = None
    orientation_rad: float | None = None
    prism_type: int | None = PRISM_360
    prism_corr_m: float | None = None  # used instead of prism_type when given
    reflector_height_m: float | None = None
    edm_mode: int = EDM_CONT_FAST
    double_precision: int = 6
    search_at_start: bool = False
    search_window_rad: float = 0.2
    search_window_max_rad: float = 1.6
    search_growth: float = 2.0
    fine_adjust_window_rad: float = 0.05
    wait_time_ms: int = 100
    lost_lock_after_s: float = 0.5
    lock_status_every_s: float = 1.0
    lock_wait_s: float = 2.0
    failures_before_search: int = 3
    acquire_timeout_s: float = 30.0
    silent_error_s: float = 3.0
    timeout_scale: float = 1.0
    timeouts_s: dict = field(default_factory=dict)  # {rpc: seconds} overrides, before scaling
    reply_delay_s: float = 0.0  # known angle-epoch -> reply-start delay, subtracted in the mapping


def default_timeout_s(rpc: int, params: Sequence = ()) -> float:
    """Per-RPC timeout of 7.3 rule 3 (unscaled)."""
    if rpc in (RPC.TMC_GetCoordinate, RPC.TMC_GetSimpleMea, RPC.TMC_GetFullMeas):
        wait_ms = params[0] if params else 0
        return float(wait_ms) / 1000.0 + 1.0
    if rpc == RPC.AUT_FineAdjust:
        return 7.0
    if rpc in (RPC.AUT_Search, RPC.AUT_PS_SearchWindow):
        return 30.0
    if rpc == RPC.AUT_LockIn:
        return 3.0
    return 1.0


# --------------------------------------------------------------------------------------------------
# The driver


class _Stopped(Exception):
    pass


class _PortGone(Exception):
    pass


@dataclass
class DriverStats:
    requests: int = 0
    replies: int = 0
    timeouts: int = 0
    late_replies: int = 0
    garbage_lines: int = 0
    coord_replies: int = 0
    coord_valid: int = 0
    duplicates: int = 0
    measurements: int = 0
    lock_losses: int = 0
    recoveries: int = 0
    coord_tx_bytes: int = 0
    coord_rx_bytes: int = 0
    t_track_start_s: float | None = None
    t_last_s: float | None = None

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        span = (self.t_last_s - self.t_track_start_s) if self.t_track_start_s is not None \
            and self.t_last_s is not None else 0.0
        d["tracking_s"] = span
        d["position_rate_hz"] = self.measurements / span if span > 0 else 0.0
        d["poll_rate_hz"] = self.coord_replies / span if span > 0 else 0.0
        d["mean_coord_request_bytes"] = (self.coord_tx_bytes / self.coord_replies
                                         if self.coord_replies else 0.0)
        d["mean_coord_reply_bytes"] = (self.coord_rx_bytes / self.coord_replies
                                       if self.coord_replies else 0.0)
        return d


class GeoComTotalStation:
    """A Leica TPS1200/TS30 tracking a prism over GeoCOM; a `core.interfaces.PositionSource`.

    port: any pyserial URL (`/dev/ttyUSB0`, a pty path, `socket://host:port`, `spy://...`).
    clock: the caller's control clock (seconds); measurement times are mapped onto it.
    raw_log_path: if given, every TX/RX line is appended as `t_s<TAB>TX|RX<TAB>line[<TAB>note]`.
    transport: an already open pyserial-like object (tests); `port` is then only a label.

    Failure policy: lock loss (MOT status 0, or no new CoordTime for `lost_lock_after_s`) and a
    silent instrument show as `lock_state() == LOST` at once; `poll()` raises InstrumentError when
    the port vanished, or when nothing answered for `silent_error_s`.
    """

    kind = "geocom"

    def __init__(self, port: str, baud: int = 19200, setup: GeoComSetup | None = None,
                 raw_log_path: str | None = None, clock: Callable[[], float] = time.monotonic,
                 transport=None, read_timeout_s: float = 0.02) -> None:
        self.port = port
        self.baud = int(baud)
        self.setup = setup or GeoComSetup()
        self.raw_log_path = raw_log_path
        self._clock = clock
        self._transport = transport
        self._read_timeout_s = read_timeout_s
        self._ser = transport  # tests may call exchange() on a given transport without the thread
        self._raw_log = None
        self._rx_buf = bytearray()
        self._trid = 0
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._opened = threading.Event()
        self._start_req = threading.Event()
        self._acquired = threading.Event()
        self._stop_req = threading.Event()
        self._done = threading.Event()
        self._out: deque[Measurement] = deque()
        self._events: deque[tuple[float, str, str]] = deque()
        self._error: InstrumentError | None = None
        self._lock_state = LockState.UNKNOWN
        self._identity: Identity | None = None
        self._clock_map = InstrumentClockMap(reply_delay_s=self.setup.reply_delay_s)
        self._last_coord_time: int | None = None
        self._last_reply_mono = time.monotonic()
        self._last_hz_v: tuple[float, float] | None = None
        self._setup_done = False
        self.stats = DriverStats()
        self.delivery_log: deque[tuple[int, float, float]] = deque(maxlen=20000)
        self.last_rc: int | None = None

    # ---- PositionSource ------------------------------------------------------------------------

    def open(self) -> None:
        """Open the port and identify the instrument (blocks until done). Idempotent."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"geocom-io {self.port}",
                                            daemon=True)
            self._thread.start()
        while not (self._opened.is_set() or self._done.is_set()):
            self._opened.wait(0.05)
        self._raise_if_failed(before_data=True)

    def identity(self) -> dict:
        self.open()
        return self._identity.as_dict()

    def start(self, now_s: float | None = None) -> None:
        """Set up the station, acquire the prism and start the polling loop.

        Blocks until the prism is locked; raises InstrumentError (and releases the port) if that
        does not happen within `setup.acquire_timeout_s`.
        """
        self.open()
        self._start_req.set()
        deadline = time.monotonic() + self.setup.acquire_timeout_s
        while not self._acquired.is_set() and not self._done.is_set():
            if time.monotonic() > deadline:
                rc = f" (last reply {rc_name(self.last_rc)})" if self.last_rc is not None else ""
                self.stop()
                raise InstrumentError(
                    f"total station on {self.port}: no lock on the prism within "
                    f"{self.setup.acquire_timeout_s:g} s{rc}; point the telescope at the prism, check "
                    "it is in ATR range and line of sight, or enable the search")
            self._acquired.wait(0.05)
        self._raise_if_failed(before_data=True)

    def poll(self, now_s: float | None = None) -> list[Measurement]:
        with self._lock:
            out = list(self._out)
            self._out.clear()
        if not out:
            self._raise_if_failed()
        return out

    def lock_state(self) -> str:
        return self._lock_state

    def next_arrival_hint(self, now_s: float) -> float | None:
        return None

    def stop(self) -> None:
        """Lock off, EDM single, clear; close the port. Safe to call twice or after the port died."""
        self._stop_req.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=10.0)
        self._close_port()

    # ---- extras ----------------------------------------------------------------------------------

    def pop_events(self) -> list[tuple[float, str, str]]:
        """(t_s, kind, message) events since the last call: lock_lost, lock_recovered, info."""
        with self._lock:
            ev = list(self._events)
            self._events.clear()
        return ev

    def stats_dict(self) -> dict:
        return self.stats.as_dict()

    @property
    def error(self) -> InstrumentError | None:
        return self._error

    # ---- internals: thread-safe state --------------------------------------------------------------

    def _raise_if_failed(self, before_data: bool = False) -> None:
        if self._error is not None:
            raise self._error
        if before_data and self._done.is_set() and not self._stop_req.is_set():
            raise InstrumentError(f"total station on {self.port}: driver thread ended unexpectedly")

    def _event(self, kind: str, message: str) -> None:
        log.info("%s: %s", self.port, message)
        with self._lock:
            self._events.append((self._clock(), kind, message))
        self._log_raw("EV", message)

    def _set_lock_state(self, state: str) -> None:
        self._lock_state = state

    # ---- internals: port and lines ----------------------------------------------------------------

    def _open_port(self) -> None:
        if self.raw_log_path:
            try:
                self._raw_log = open(self.raw_log_path, "a", buffering=1, encoding="ascii",
                                     errors="backslashreplace")
                self._raw_log.write("# t_s\tdir\tline\tnote\n")
            except OSError as exc:
                raise InstrumentError(f"cannot write raw log {self.raw_log_path}: {exc}") from exc
        if self._transport is not None:
            self._ser = self._transport
        else:
            from .transport import open_serial

            self._ser = open_serial(
                self.port, self.baud, self._read_timeout_s, "total-station", write_timeout_s=2.0,
                hint="; check the device name (--port), that the cable/adapter is plugged in and "
                     "no other program uses it")
        try:
            self._ser.reset_input_buffer()
        except Exception:  # noqa: BLE001 - some URL handlers do not support it
            pass

    def _close_port(self) -> None:
        with self._lock:
            ser, self._ser = self._ser, None
            raw, self._raw_log = self._raw_log, None
        if ser is not None:
            try:
                ser.close()
            except Exception:  # noqa: BLE001 - closing a vanished port may fail; nothing to do
                pass
        if raw is not None:
            try:
                raw.close()
            except OSError:
                pass

    def _log_raw(self, direction: str, line: str, note: str = "") -> None:
        f = self._raw_log
        if f is None:
            return
        try:
            f.write(f"{self._clock():.6f}\t{direction}\t{line}" + (f"\t{note}\n" if note else "\n"))
        except (OSError, ValueError):
            pass

    def _write(self, data: bytes) -> None:
        ser = self._ser
        if ser is None:
            raise _PortGone("port closed")
        try:
            ser.write(data)
        except Exception as exc:  # noqa: BLE001 - SerialException, OSError, ...
            raise _PortGone(str(exc)) from exc
        self._log_raw("TX", data.decode("ascii", errors="backslashreplace").rstrip("\r\n"))

    def _read_line(self, deadline_mono: float) -> tuple[bytes, float] | None:
        """Next complete line (without terminator) and the clock time its LF arrived."""
        while True:
            nl = self._rx_buf.find(b"\n")
            if nl >= 0:
                line = bytes(self._rx_buf[:nl + 1])
                del self._rx_buf[:nl + 1]
                return line, self._t_last_chunk
            if time.monotonic() >= deadline_mono:
                return None
            ser = self._ser
            if ser is None:
                raise _PortGone("port closed")
            try:
                chunk = ser.read(1)
                if chunk:
                    waiting = ser.in_waiting
                    if waiting:
                        chunk += ser.read(waiting)
            except Exception as exc:  # noqa: BLE001 - SerialException, OSError
                raise _PortGone(str(exc)) from exc
            if chunk:
                self._t_last_chunk = self._clock()
                self._rx_buf += chunk
            elif self._stop_req.is_set() and not self._in_shutdown:
                raise _Stopped()

    _t_last_chunk = 0.0
    _in_shutdown = False

    def _next_trid(self) -> int:
        self._trid = self._trid + 1 if self._trid < 32767 else 1
        return self._trid

    def exchange(self, rpc: int, params: Sequence = (), timeout_s: float | None = None) -> Reply:
        """One request/reply (7.3). Only the I/O thread may call this once the driver runs."""
        trid = self._next_trid()
        frame = build_request(rpc, trid, params)
        if timeout_s is None:
            timeout_s = self.setup.timeouts_s.get(int(rpc), default_timeout_s(rpc, params))
            timeout_s *= self.setup.timeout_scale
        self._write(frame)
        self.stats.requests += 1
        deadline = time.monotonic() + timeout_s
        while True:
            got = self._read_line(deadline)
            if got is None:
                self.stats.timeouts += 1
                self._log_raw("--", f"timeout after {timeout_s:.3f} s waiting for TrId {trid}",
                              "timeout")
                return Reply(rc_com=GRC_COM_TIMEDOUT, trid=trid, rc=0, synthetic=True,
                             t_rx_s=self._clock(), t_rx_corr_s=self._clock())
            raw, t_rx = got
            text = raw.decode("ascii", errors="backslashreplace").rstrip("\r\n")
            start = text.rfind("%R1P")
            if start > 0:
                self.stats.garbage_lines += 1
                self._log_raw("RX", text[:start], "discarded: garbage before reply")
                text = text[start:]
                raw = raw[raw.rfind(b"%R1P"):]
            reply = parse_reply(text)
            if reply is None:
                if text:
                    self.stats.garbage_lines += 1
                    self._log_raw("RX", text, "discarded: unparsable")
                continue
            if reply.trid != trid:
                self.stats.late_replies += 1
                self._log_raw("RX", text, f"discarded: TrId {reply.trid} != {trid}")
                continue
            self._log_raw("RX", text)
            self.stats.replies += 1
            self._last_reply_mono = time.monotonic()
            self.last_rc = reply.code
            t_corr = t_rx - 10.0 * len(raw) / self.baud
            if rpc == RPC.TMC_GetCoordinate:
                self.stats.coord_tx_bytes += len(frame)
                self.stats.coord_rx_bytes += len(raw)
            return Reply(reply.rc_com, reply.trid, reply.rc, reply.values, reply.line, t_rx, t_corr)

    # ---- internals: the I/O thread --------------------------------------------------------------

    def _run(self) -> None:
        try:
            self._open_port()
            self._identify()
            self._opened.set()
            while not self._start_req.wait(0.05):
                if self._stop_req.is_set():
                    raise _Stopped()
            self._configure()
            self._track()
        except _Stopped:
            pass
        except _PortGone as exc:
            self._fail(InstrumentError(
                f"total-station port {self.port} vanished ({exc}); check the cable / USB adapter "
                "and the instrument power, then reconnect"))
        except InstrumentError as exc:
            self._fail(exc)
        except Exception as exc:  # noqa: BLE001 - never die silently in the I/O thread
            log.exception("GeoCOM I/O thread failed")
            self._fail(InstrumentError(f"total station on {self.port}: driver error: {exc!r}"))
        finally:
            if self._error is None and self._setup_done:
                self._shutdown()
            self._close_port()
            self._set_lock_state(LockState.LOST if self._error else self._lock_state)
            self._done.set()

    def _fail(self, exc: InstrumentError) -> None:
        self._error = exc
        self._set_lock_state(LockState.LOST)
        self._log_raw("--", str(exc), "fatal")

    def _call(self, rpc: int, params: Sequence = (), what: str | None = None,
              ok_codes: Iterable[int] = (0,)) -> Reply:
        """Exchange and raise InstrumentError unless the code is in ok_codes (setup steps)."""
        r = self.exchange(rpc, params)
        if r.code not in tuple(ok_codes):
            name = what or RPC(rpc).name
            hint = ""
            if r.code == GRC_COM_TIMEDOUT:
                hint = (f"; no reply: check cable, power, baud rate ({self.baud}) and that GeoCOM mode "
                        "is on (CONFIGURE > Interfaces > GeoCOM Mode)")
            elif r.code == GRC_NA:
                hint = "; the GeoCOM robotics licence is missing on the instrument"
            raise InstrumentError(f"total station on {self.port}: {name} failed: {r.describe()}{hint}")
        return r

    def _identify(self) -> None:
        self._write(b"\n")
        r = self.exchange(RPC.COM_NullProc)
        if r.code == GRC_COM_TIMEDOUT:  # the first line may have been eaten by wake-up noise
            r = self.exchange(RPC.COM_NullProc)
        if r.code != 0:
            self._call(RPC.COM_NullProc, what="COM_NullProc (link check)")
        gv = self._call(RPC.COM_GetSWVersion).values
        name = decode_string(self._call(RPC.CSV_GetInstrumentName).values[0])
        serial_no = decode_long(self._call(RPC.CSV_GetInstrumentNo).values[0])
        fw = self._call(RPC.CSV_GetSWVersion).values
        self._call(RPC.COM_SetDoublePrecision, (int(self.setup.double_precision),))
        self._identity = Identity(
            kind=self.kind, name=name, serial=str(serial_no),
            firmware=".".join(str(decode_long(v)) for v in fw), port=self.port,
            extra={"geocom_version": ".".join(str(decode_long(v)) for v in gv), "baud": self.baud})

    def _configure(self) -> None:
        s = self.setup
        self._setup_done = True
        self._call(RPC.TMC_DoMeasure, (TMC_CLEAR, TMC_AUTO_INC), "TMC_DoMeasure(CLEAR)")
        if s.station is not None:
            self._call(RPC.TMC_SetStation, tuple(float(v) for v in s.station))
        if s.orientation_rad is not None:
            self._call(RPC.TMC_SetOrientation, (float(s.orientation_rad),))
        if s.prism_corr_m is not None:
            self._call(RPC.TMC_SetPrismCorr, (float(s.prism_corr_m),))
        elif s.prism_type is not None:
            self._call(RPC.BAP_SetPrismType, (int(s.prism_type),))
        if s.reflector_height_m is not None:
            self._call(RPC.TMC_SetHeight, (float(s.reflector_height_m),))
        self._call(RPC.TMC_SetEdmMode, (int(s.edm_mode),))
        self._call(RPC.AUS_SetUserAtrState, (1,))
        self._call(RPC.AUS_SetUserLockState, (1,))

    def _check_stop(self) -> None:
        if self._stop_req.is_set():
            raise _Stopped()

    def _check_silent(self) -> None:
        silent = time.monotonic() - self._last_reply_mono
        if silent > self.setup.silent_error_s:
            raise InstrumentError(
                f"total station on {self.port} stopped answering ({silent:.1f} s without a reply); "
                "check the cable, the instrument power/battery and that GeoCOM mode is still on")

    def _lock_in(self, first: bool, window_rad: float | None) -> bool:
        """One acquisition attempt: [Search] -> FineAdjust -> LockIn -> DoMeasure -> status 1."""
        s = self.setup
        if window_rad is not None:
            r = self.exchange(RPC.AUT_Search, (float(window_rad), float(window_rad), 0))
            self._check_fatal_rc(r)
            if r.code != 0:
                return False
            self._check_stop()
        w = float(s.fine_adjust_window_rad)
        r = self.exchange(RPC.AUT_FineAdjust, (w, w, 0))
        self._check_fatal_rc(r)
        if r.code != 0:
            return False
        self._check_stop()
        r = self.exchange(RPC.AUT_LockIn)
        if r.code == GRC_AUT_NOT_ENABLED:
            self._call(RPC.AUS_SetUserLockState, (1,))
            r = self.exchange(RPC.AUT_LockIn)
        self._check_fatal_rc(r)
        if r.code != 0:
            return False
        r = self.exchange(RPC.TMC_DoMeasure, (TMC_DEF_DIST, TMC_AUTO_INC))
        if r.code not in (0, GRC_TMC_BUSY):
            return False
        deadline = time.monotonic() + s.lock_wait_s
        while True:
            status = self._read_lock_status()
            if status == MOT_LOCKED_IN:
                return True
            if time.monotonic() > deadline:
                return False
            self._check_stop()

    def _check_fatal_rc(self, r: Reply) -> None:
        if r.code == GRC_NA:
            raise InstrumentError(f"total station on {self.port}: ATR/LOCK not available "
                                  f"({r.describe()}): the GeoCOM robotics licence is missing")
        if r.code == GRC_COM_TIMEDOUT:
            self._check_silent()

    def _read_lock_status(self) -> int | None:
        r = self.exchange(RPC.MOT_ReadLockStatus)
        self._last_status_mono = time.monotonic()
        if r.code == GRC_COM_TIMEDOUT:
            self._check_silent()
        if r.code != 0 or not r.values:
            return None
        try:
            return decode_long(r.values[0])
        except ValueError:
            return None

    _last_status_mono = 0.0

    def _acquire(self, first: bool) -> None:
        """Loop until locked (FineAdjust; after N failures Search with a growing window)."""
        s = self.setup
        failures = 0
        window = s.search_window_rad
        t_lost = time.monotonic()
        while True:
            self._check_stop()
            status = None if first else self._read_lock_status()
            if status == MOT_LOCKED_IN:
                # still (or again) locked: restart the distance measurement and carry on
                self.exchange(RPC.TMC_DoMeasure, (TMC_DEF_DIST, TMC_AUTO_INC))
                ok = True
            else:
                use_search = (first and s.search_at_start and failures == 0) or \
                    failures >= s.failures_before_search
                ok = self._lock_in(first, window if use_search else None)
                if not ok and use_search:
                    window = min(window * s.search_growth, s.search_window_max_rad)
            if ok:
                self._last_new_coord_mono = time.monotonic()
                if first:
                    self._event("info", "prism locked")
                else:
                    self.stats.recoveries += 1
                    self._event("lock_recovered",
                                f"lock recovered after {time.monotonic() - t_lost:.1f} s")
                self._set_lock_state(LockState.LOCKED)
                return
            failures += 1
            self._check_silent()

    _last_new_coord_mono = 0.0

    def _track(self) -> None:
        s = self.setup
        self._acquire(first=True)
        self._acquired.set()
        self.stats.t_track_start_s = self._clock()
        self._last_status_mono = time.monotonic()
        self._last_new_coord_mono = time.monotonic()
        while True:
            self._check_stop()
            r = self.exchange(RPC.TMC_GetCoordinate, (int(s.wait_time_ms), TMC_AUTO_INC))
            now = time.monotonic()
            self.stats.t_last_s = self._clock()
            lost_reason = None
            if r.synthetic:
                self._check_silent()
            else:
                self.stats.coord_replies += 1
                self._handle_coordinate(r)
                res = classify(r.rc_com, r.rc)
                if res in (Result.ANGLES_ONLY, Result.NO_TARGET) or \
                        now - self._last_status_mono >= s.lock_status_every_s:
                    status = self._read_lock_status()
                    if status == MOT_LOCKED_OUT:
                        lost_reason = "lock status 0 (LOCKED_OUT)"
                    elif status == MOT_PREDICTION:
                        self._set_lock_state(LockState.PREDICTION)
                    elif status == MOT_LOCKED_IN and res == Result.VALID:
                        self._set_lock_state(LockState.LOCKED)
            quiet = time.monotonic() - self._last_new_coord_mono
            if lost_reason is None and quiet > s.lost_lock_after_s:
                lost_reason = f"no new distance for {quiet:.2f} s"
            if lost_reason is not None:
                self.stats.lock_losses += 1
                self._set_lock_state(LockState.LOST)
                self._event("lock_lost", f"lock lost: {lost_reason}")
                self.exchange(RPC.BMM_BeepAlarm)
                self._acquire(first=False)

    def _handle_coordinate(self, r: Reply) -> None:
        try:
            e, n, h = (decode_double(v) for v in r.values[0:3])
            coord_time = decode_long(r.values[3])
            cont_time = decode_long(r.values[7])
        except (ValueError, IndexError):
            self.stats.garbage_lines += 1
            self._log_raw("--", r.line, "discarded: bad TMC_GetCoordinate values")
            return
        res = classify(r.rc_com, r.rc)
        if cont_time != 0 and res in (Result.VALID, Result.ANGLES_ONLY):
            self._clock_map.add(cont_time, r.t_rx_corr_s)
        if res != Result.VALID:
            return
        self.stats.coord_valid += 1
        if coord_time == self._last_coord_time:
            self.stats.duplicates += 1
            return
        self._last_coord_time = coord_time
        self._last_new_coord_mono = time.monotonic()
        if self._lock_state != LockState.LOCKED:
            self._set_lock_state(LockState.LOCKED)
        t_meas = self._clock_map.map(coord_time)
        m = Measurement(t_meas_s=t_meas, t_arrival_s=r.t_rx_corr_s, e_m=e, n_m=n, h_m=h,
                        instrument_time_ms=float(self._clock_map.unwrap(coord_time)), rc=r.rc,
                        source=f"geocom:{self.port}")
        self.stats.measurements += 1
        self.delivery_log.append((coord_time, t_meas, r.t_rx_s))
        with self._lock:
            self._out.append(m)

    def _shutdown(self) -> None:
        """7.8 shutdown: lock off -> EDM single standard -> clear. Errors are only logged."""
        self._in_shutdown = True
        scale = min(self.setup.timeout_scale, 1.0)
        try:
            for rpc, params in ((RPC.AUS_SetUserLockState, (0,)),
                                (RPC.TMC_SetEdmMode, (EDM_SINGLE_STANDARD,)),
                                (RPC.TMC_DoMeasure, (TMC_CLEAR, TMC_AUTO_INC))):
                r = self.exchange(rpc, params, timeout_s=1.0 * scale)
                if r.code != 0:
                    log.warning("%s: shutdown %s: %s", self.port, RPC(rpc).name, r.describe())
        except _PortGone:
            pass
        self._set_lock_state(LockState.LOST if self._lock_state != LockState.UNKNOWN
                             else LockState.UNKNOWN)
