"""Sessions on disk: a folder per run, written by one writer thread, readable without this program.

    <sessions>/<UTC yyyymmddTHHMMSSZ>_<label>[_n]/
      manifest.json      replaced atomically; status running | completed | stopped | aborted |
                         crashed
      samples.csv        one row per control tick (columns and units in the manifest)
      measurements.csv   raw total-station positions: epoch, arrival time, instrument time
      events.jsonl       one JSON object per line: {"t_s", "t_utc", "type", ...}
      summary.json       per-segment RMS (core.analysis.summary_from_columns layout)
      ...                copies written with write_file (trajectory.csv, calibration.json, ...)

Rooms: `schema` (file names, columns, units, CSV cells), `writer` (SessionWriter), `reader`
(load_session, recompute_summary), `recovery` (closing crashed sessions), `catalog` (the sessions
folder: listing, export), `liveness` (is the writing process alive), `provenance` (software
version and source revision in the manifest), `log` (the project's log records into an open
session, the status line and stderr). The names below are re-exported from them.
"""

from .catalog import ENV_SESSIONS_DIR, export_session, find_session, list_sessions, resolve_sessions_dir, session_info
from .provenance import software_version
from .reader import (
                      Session,
                      current_names,
                      describe_left_out,
                      guided_point_name,
                      load_session,
                      manifest_excluded_laps,
                      manifest_run_in_m,
                      mixed_points_note,
                      read_csv_columns,
                      read_events,
                      read_manifest,
                      recompute_summary,
                      session_summary,
)
from .recovery import recover_crashed, recover_session
from .schema import (
                      EVENTS,
                      FINAL_STATUSES,
                      MANIFEST,
                      MEASUREMENT_COLUMN_INFO,
                      MEASUREMENT_COLUMNS,
                      MEASUREMENTS,
                      SAMPLE_COLUMN_INFO,
                      SAMPLE_COLUMNS,
                      SAMPLES,
                      SCHEMA_VERSION,
                      STATUSES,
                      SUMMARY,
                      TEXT_COLUMNS,
                      SessionError,
                      column_unit,
                      describe_columns,
                      format_value,
)
from .writer import SessionWriter

__all__ = [
    "ENV_SESSIONS_DIR", "EVENTS", "FINAL_STATUSES", "MANIFEST", "MEASUREMENTS",
    "MEASUREMENT_COLUMNS", "MEASUREMENT_COLUMN_INFO", "SAMPLES", "SAMPLE_COLUMNS",
    "SAMPLE_COLUMN_INFO", "SCHEMA_VERSION", "STATUSES", "SUMMARY", "TEXT_COLUMNS", "Session",
    "SessionError", "SessionWriter", "column_unit", "current_names", "describe_columns", "export_session",
    "find_session",
    "format_value", "list_sessions", "load_session", "manifest_excluded_laps", "read_csv_columns",
    "describe_left_out", "guided_point_name", "manifest_run_in_m", "mixed_points_note",
    "session_summary",
    "read_events", "read_manifest", "recompute_summary", "recover_crashed", "recover_session",
    "resolve_sessions_dir", "session_info", "software_version",
]
