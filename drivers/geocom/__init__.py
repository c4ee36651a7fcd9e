"""Leica GeoCOM total stations (TPS1200, TS30): the protocol, the clock map, the tracking driver.

protocol.py: RPC numbers, the return-code table, the request/reply codec (pure functions).
clock_map.py: instrument SYSTIME (ms, 32-bit, wrapping) -> the host's monotonic clock (s).
driver.py: `GeoComTotalStation`, a `core.interfaces.PositionSource`, and its `GeoComSetup`.
The names below are re-exported so that `from drivers.geocom import GeoComTotalStation` works.
"""

from .clock_map import InstrumentClockMap, wrap_delta_ms
from .driver import DriverStats, GeoComSetup, GeoComTotalStation, default_timeout_s
from .protocol import (
    EDM_CONT_DYNAMIC,
    EDM_CONT_FAST,
    EDM_SINGLE_STANDARD,
    GRC_ABORT,
    GRC_ATA_NO_TARGETS,
    GRC_AUT_NO_TARGET,
    GRC_AUT_NOT_ENABLED,
    GRC_COM_CANT_DECODE_REQ,
    GRC_COM_PROC_UNAVAIL,
    GRC_COM_TIMEDOUT,
    GRC_IVPARAM,
    GRC_NA,
    GRC_NAMES,
    GRC_NOT_IMPL,
    GRC_OK,
    GRC_TMC_ACCURACY_GUARANTEE,
    GRC_TMC_ANGLE_OK,
    GRC_TMC_BUSY,
    GRC_TMC_DIST_ERROR,
    MOT_LOCKED_IN,
    MOT_LOCKED_OUT,
    MOT_PREDICTION,
    PRISM_360,
    PRISM_360_MINI,
    PRISM_MINI,
    PRISM_ROUND,
    RPC,
    TERM,
    TMC_AUTO_INC,
    TMC_CLEAR,
    TMC_DEF_DIST,
    TMC_STOP,
    GeoByte,
    Reply,
    Request,
    Result,
    build_request,
    classify,
    decode_bool,
    decode_byte,
    decode_double,
    decode_long,
    decode_string,
    encode_param,
    encode_string,
    format_double,
    format_reply,
    format_value,
    parse_reply,
    parse_request,
    return_code_name,
    split_values,
)

__all__ = [
    "InstrumentClockMap", "wrap_delta_ms", "DriverStats", "GeoComSetup", "GeoComTotalStation",
    "default_timeout_s", "EDM_CONT_DYNAMIC", "EDM_CONT_FAST", "EDM_SINGLE_STANDARD", "GRC_ABORT",
    "GRC_ATA_NO_TARGETS", "GRC_AUT_NO_TARGET", "GRC_AUT_NOT_ENABLED", "GRC_COM_CANT_DECODE_REQ",
    "GRC_COM_PROC_UNAVAIL", "GRC_COM_TIMEDOUT", "GRC_IVPARAM", "GRC_NA", "GRC_NAMES",
    "GRC_NOT_IMPL", "GRC_OK", "GRC_TMC_ACCURACY_GUARANTEE", "GRC_TMC_ANGLE_OK", "GRC_TMC_BUSY",
    "GRC_TMC_DIST_ERROR", "MOT_LOCKED_IN", "MOT_LOCKED_OUT", "MOT_PREDICTION", "PRISM_360",
    "PRISM_360_MINI", "PRISM_MINI", "PRISM_ROUND", "RPC", "TERM", "TMC_AUTO_INC", "TMC_CLEAR",
    "TMC_DEF_DIST", "TMC_STOP", "GeoByte", "Reply", "Request", "Result", "build_request",
    "classify", "decode_bool", "decode_byte", "decode_double", "decode_long", "decode_string",
    "encode_param", "encode_string", "format_double", "format_reply", "format_value",
    "parse_reply", "parse_request", "return_code_name", "split_values",
]
