"""GeoCOM ASCII protocol: RPC numbers, the return-code table and its classification, and the
pure codec of requests and replies (both the driver's side and the emulator's).

Frames: request `%R1Q,<rpc>,<trid>:<params>` CR LF, reply `%R1P,<com_return_code>,<trid>:
<return_code>,<values>` CR LF (docs/geocom.md, "Frames"). Units: metres, radians, ms.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

# --------------------------------------------------------------------------------------------------
# RPC numbers and enumerations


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
# Return codes (GRC_*)

GRC_NAMES: dict[int, str] = {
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


def return_code_name(code: int) -> str:
    """`GRC_TMC_ANGLE_OK (1285)`; unknown codes as `return code 30`."""
    name = GRC_NAMES.get(code)
    return f"{name} ({code})" if name else f"return code {code}"


class Result(enum.Enum):
    """What a measurement reply is worth, by its return codes (docs/geocom.md, "Return codes")."""

    VALID = "valid"
    ANGLES_ONLY = "angles_only"
    NO_TARGET = "no_target"
    RETRY = "retry"
    FAIL = "fail"


_VALID_GRCS = frozenset({0, 1283, 1284})
_ANGLES_ONLY_GRCS = frozenset({1285, 1288, 1289})
_NO_TARGET_GRCS = frozenset({1292, 517, 524, 8709, 8710, 8716})
_RETRY_GRCS = frozenset({1293, 13})


def classify(com_return_code: int, return_code: int) -> Result:
    if com_return_code != 0:
        return Result.FAIL
    if return_code in _VALID_GRCS:
        return Result.VALID
    if return_code in _ANGLES_ONLY_GRCS:
        return Result.ANGLES_ONLY
    if return_code in _NO_TARGET_GRCS:
        return Result.NO_TARGET
    if return_code in _RETRY_GRCS:
        return Result.RETRY
    return Result.FAIL


# --------------------------------------------------------------------------------------------------
# Value encoding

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
    """A parsed reply. `values` are the raw strings after the return code; decode them with
    decode_*. com_return_code: the link's (RC_COM), return_code: the RPC's (RC).

    t_rx_s / t_rx_corr_s: driver-clock time the terminator arrived / start-of-reply estimate.
    """

    com_return_code: int
    trid: int
    return_code: int
    values: tuple[str, ...] = ()
    line: str = ""
    t_rx_s: float = math.nan
    t_rx_corr_s: float = math.nan
    synthetic: bool = False

    @property
    def ok(self) -> bool:
        return self.com_return_code == 0 and self.return_code == 0

    @property
    def code(self) -> int:
        """The code that matters: the link's if it failed, else the RPC's."""
        return self.com_return_code if self.com_return_code else self.return_code

    def describe(self) -> str:
        return return_code_name(self.code)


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
    com_code, trid, _crc, code, values = m.groups()
    return Reply(com_return_code=int(com_code), trid=int(trid) if trid is not None else 0,
                 return_code=int(code),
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


def format_reply(com_return_code: int, trid: int | None, return_code: int, values: Iterable = (),
                 precision: int = 15) -> bytes:
    body = "".join("," + format_value(v, precision) for v in values)
    return f"%R1P,{com_return_code},{trid or 0}:{return_code}{body}".encode("ascii") + TERM
