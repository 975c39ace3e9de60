"""Flight logs in MCAP: JSON messages on JSON-schema channels, which Foxglove plots as they are.

Topics and their fields are fixed here (:data:`TOPICS`); ``/raw/<MAVLINK_MSG_NAME>`` carries a
raw MAVLink message's fields under a generic object schema. Times are integer nanoseconds on the
service's clock (one clock for all topics). States are 12 floats in the paper order and frame
(:data:`rossgc_mav.core.vehicle.STATE_ORDER`: world NWU z up, body FLU, SI units). JSON has no NaN or
infinity, so a non-finite float is written as ``null`` (and read back as ``None``).

Data safety: the MCAP writer puts its index and summary at the end of the file, on close. So that
a log survives the service being killed (SIGKILL, a crash), :class:`FlightLog` ends the chunk and
flushes the file at least every ``flush_interval_s`` while messages come in, and on every
``/event``; :func:`scan_log` reads a file without footer or summary and recovers every whole chunk
up to the point where it was cut off. Flushing hands the bytes to the OS, which keeps them when the
process dies; there is no fsync, so a power cut can still lose what the OS had not yet written.
"""
from __future__ import annotations

import contextlib
import json
import math
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.reader import breakup_chunk
from mcap.records import Channel, Chunk, Footer, Message
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from rossgc_mav.core.vehicle import N_INPUT, N_STATE, STATE_ORDER

__all__ = ["TOPICS", "RAW_PREFIX", "FlightLog", "FlightLogError", "LogScan", "read_log", "scan_log"]

RAW_PREFIX = "/raw/"
MCAP_MAGIC = b"\x89MCAP0\r\n"
NULL_NOTE = "Non-finite values (NaN, inf) are written as null."
_STATE_DOC = (f"{N_STATE} floats in the paper order {' '.join(STATE_ORDER)}: position [m] world NWU "
              "(x north, y west, z up), ZYX Euler angles [rad] body FLU, velocity [m/s] world NWU, "
              "body rates [rad/s] FLU.")


def _numbers(n: int, doc: str) -> dict:
    # Items are declared "number", not ["number", "null"]: viewers that build plot paths from the
    # schema expect one type per field; the null convention is stated in the description.
    return {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n,
            "description": f"{doc} {NULL_NOTE}"}


def _number(doc: str) -> dict:
    return {"type": "number", "description": f"{doc} {NULL_NOTE}"}


def _object(title: str, doc: str, props: dict) -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "description": doc,
            "type": "object", "properties": props, "required": list(props), "additionalProperties": False}


_MOTORS = f"{N_INPUT} values, one per motor in the vehicle file's motor order"

# topic: JSON schema of its messages
TOPICS: dict[str, dict] = {
    "/estimate": _object("rossgc.Estimate", "State estimate the controller used.", {
        "state": _numbers(N_STATE, _STATE_DOC),
        "cov_diag": _numbers(N_STATE, "Diagonal of the estimate's covariance, same order, squared units "
                                      "of the state (m^2, rad^2, (m/s)^2, (rad/s)^2)."),
        "healthy": {"type": "boolean", "description": "Estimator passes its health checks."},
        "age_s": _number("Age of the newest measurement in the estimate [s]."),
    }),
    "/reference": _object("rossgc.Reference", "Reference state the controller tracks.", {
        "state": _numbers(N_STATE, _STATE_DOC),
    }),
    "/control": _object("rossgc.Control", "One control step: s = estimate - reference, u = hover + u_pd + u_nn.", {
        "u_pd_N": _numbers(N_INPUT, f"Nominal (PD) thrust correction [N], {_MOTORS}."),
        "u_nn_N": _numbers(N_INPUT, f"Neural-network thrust correction [N], {_MOTORS}."),
        "thrust_N": _numbers(N_INPUT, f"Commanded rotor thrust [N] after limits, {_MOTORS}."),
        "motor_cmd": _numbers(N_INPUT, f"Normalised motor command sent [0..1], {_MOTORS}."),
        "V": _number("Lyapunov value V(s) = s^T P s of the certificate [-]."),
        "level": _number("Level c of the certificate's invariant set {V <= c} [-]."),
        "V_over_c": _number("V(s) / c [-]; the certificate holds while this stays <= 1."),
        "mode": {"type": "string", "description": 'Control mode: "PD+NN" (certified neural controller), '
                                                  '"PD-only" (NN switched off), "failsafe", or another '
                                                  "mode name of the service."},
    }),
    "/truth": _object("rossgc.Truth", "True state of the simulated vehicle (SITL only).", {
        "state": _numbers(N_STATE, _STATE_DOC),
    }),
    "/event": _object("rossgc.Event", "Something that happened (mode change, failsafe, link loss...).", {
        "text": {"type": "string", "description": "Human-readable event text."},
        "severity": {"type": "integer", "description": "MAVLink MAV_SEVERITY: 0 emergency ... 7 debug."},
    }),
}
RAW_SCHEMA = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": "rossgc.RawMavlink",
              "description": "Fields of one raw MAVLink message as pymavlink decodes them (to_dict), MAVLink "
                             f"units and frames (NED/FRD). {NULL_NOTE}",
              "type": "object", "additionalProperties": True}

# topic: ({field names}, ((array field, length), ...)) for the cheap per-write check
_FIELDS = {topic: (frozenset(s["properties"]),
                   tuple((k, p["minItems"]) for k, p in s["properties"].items() if p["type"] == "array"))
           for topic, s in TOPICS.items()}


class FlightLogError(ValueError):
    """A log file is not MCAP, is corrupt before its end, or holds a message this module can't decode."""


class FlightLog:
    """Writer of one flight log; ``write`` is cheap enough for every control step.

    Bad input (unknown topic, wrong fields) raises ValueError. I/O errors after the start (disk
    full, card pulled) never propagate from write/flush/close, so logging cannot take the flight
    controller down: the log stops, ``error`` holds the exception and ``dropped_count`` counts the
    messages that may be lost; the file keeps every chunk flushed before (:func:`scan_log`).

    Parameters
    ----------
    path : file to create (overwritten).
    chunk_size : bytes of messages after which a chunk is ended (small, so a kill loses little).
    flush_interval_s : the longest time [s] between two flushes to the OS while messages are written.
    clock : monotonic clock [s] for the flush interval.
    """

    def __init__(self, path: str | Path, *, chunk_size: int = 64 * 1024, flush_interval_s: float = 0.5,
                 clock: Callable[[], float] = time.monotonic):
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        self.path = Path(path)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        try:  # header on disk now: even a log killed at once is a readable (empty) MCAP
            self._writer.start(library="rossgc-mav flightlog")
            self._writer.flush()
        except OSError:
            with contextlib.suppress(OSError):
                self._file.close()
            raise
        self._channels: dict[str, int] = {}
        self._raw_schema_id = 0
        self._clock = clock
        self._flush_interval_s = float(flush_interval_s)
        self._next_flush_s = clock() + self._flush_interval_s
        self._written = 0
        self.flushed_count = 0  # messages handed to the OS: they survive a kill of this process
        self.dropped_count = 0  # messages written after the last good flush when an I/O error hit
        self.error: OSError | None = None  # the I/O error that stopped the log

    def write(self, topic: str, t_ns: int, msg: dict) -> None:
        """Log ``msg`` on ``topic`` at ``t_ns`` [ns]. Raises ValueError for an unknown topic or a
        message that does not have exactly the topic's fields (with arrays of the right length)."""
        if self._file.closed:
            raise ValueError(f"{self.path}: write after close")
        if not isinstance(msg, dict):
            raise ValueError(f"{topic}: a message is a dict of fields, got {type(msg).__name__}")
        fields = _FIELDS.get(topic)
        if fields is not None:
            _check_fields(topic, msg, *fields)
        elif not (topic.startswith(RAW_PREFIX) and len(topic) > len(RAW_PREFIX)):
            raise ValueError(f"unknown flight-log topic {topic!r}: use one of {sorted(TOPICS)} "
                             f"or {RAW_PREFIX}<MAVLINK_MSG_NAME>")
        if t_ns < 0:
            raise ValueError(f"{topic}: t_ns must be >= 0, got {t_ns}")
        data = _encode(topic, msg)
        self._written += 1
        if self.error is not None:
            self.dropped_count += 1
            return
        try:
            channel = self._channels.get(topic) or self._register(topic)
            self._writer.add_message(channel, int(t_ns), data, int(t_ns))
            if topic == "/event" or self._clock() >= self._next_flush_s:
                self.flush()
        except OSError as e:
            self._fail(e)

    def flush(self) -> None:
        """End the chunk in progress and hand everything written so far to the OS."""
        if self.error is not None or self._file.closed:
            return
        try:
            self._writer.flush()
        except OSError as e:
            self._fail(e)
            return
        self.flushed_count = self._written
        self._next_flush_s = self._clock() + self._flush_interval_s

    def close(self) -> None:
        """Write the summary and footer (a complete, indexed MCAP) and close the file. Idempotent."""
        if self._file.closed:
            return
        if self.error is None:
            try:
                self._writer.finish()
                self._file.close()
                self.flushed_count = self._written
                return
            except OSError as e:
                self._fail(e)
        with contextlib.suppress(OSError):  # closes the file even when its last flush fails
            self._file.close()

    def __enter__(self) -> "FlightLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _fail(self, e: OSError) -> None:
        self.error = e
        self.dropped_count = self._written - self.flushed_count

    def _register(self, topic: str) -> int:
        if topic in TOPICS:
            schema_id = self._writer.register_schema(TOPICS[topic]["title"], SchemaEncoding.JSONSchema,
                                                     json.dumps(TOPICS[topic]).encode())
        else:  # a /raw/ topic (write() checked)
            if not self._raw_schema_id:
                self._raw_schema_id = self._writer.register_schema(RAW_SCHEMA["title"], SchemaEncoding.JSONSchema,
                                                                   json.dumps(RAW_SCHEMA).encode())
            schema_id = self._raw_schema_id
        self._channels[topic] = self._writer.register_channel(topic, MessageEncoding.JSON, schema_id)
        return self._channels[topic]


@dataclass(frozen=True)
class LogScan:
    """What :func:`scan_log` found in a log file."""

    messages: dict[str, list[tuple[int, dict]]]  # topic -> [(t_ns, msg)] in file order
    complete: bool  # the footer was read: the writer closed the file
    bytes_used: int  # bytes up to the end of the last record read whole (== file size if complete)


def read_log(path: str | Path) -> dict[str, list[tuple[int, dict]]]:
    """topic -> [(t_ns, msg)] of a complete or truncated log; see :func:`scan_log`."""
    return scan_log(path).messages


def scan_log(path: str | Path) -> LogScan:
    """Read a log written by :class:`FlightLog`, complete or cut off anywhere (writer killed).

    Records are read in order without the summary; reading stops cleanly where the file ends
    inside a record, keeping every whole chunk before it. Raises FileNotFoundError for a missing
    file and :class:`FlightLogError` for a file that is not MCAP, is corrupt before its end, or
    holds a message that is not valid JSON."""
    path = Path(path)
    size = path.stat().st_size
    channels: dict[int, Channel] = {}
    messages: dict[str, list[tuple[int, dict]]] = {}
    complete, used = False, len(MCAP_MAGIC)
    with open(path, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise FlightLogError(f"{path}: not an MCAP file (no MCAP magic at the start)")
        records = StreamReader(f, skip_magic=True, emit_chunks=True).records
        while True:
            try:
                record = next(records)
                inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
            except (McapError, struct.error, ValueError, zstandard.ZstdError) as e:
                if f.tell() < size:
                    raise FlightLogError(f"{path}: corrupt record after byte {used}: {e}") from e
                break  # the file ends inside or just before this record: the writer was stopped
            used = f.tell()
            for r in inner:
                if isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Message):
                    topic, msg = _decode(path, channels, r)
                    messages.setdefault(topic, []).append((r.log_time, msg))
            if isinstance(record, Footer):
                complete = f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
                used = f.tell()
                break
    return LogScan(messages, complete, used)


# --- helpers ---------------------------------------------------------------------------------
def _check_fields(topic: str, msg: dict, names: frozenset, arrays: tuple) -> None:
    if msg.keys() != names:
        missing, extra = sorted(names - msg.keys()), sorted(msg.keys() - names)
        raise ValueError(f"{topic}: message fields do not match the schema (missing {missing}, unknown {extra})")
    for name, n in arrays:
        got = len(msg[name]) if hasattr(msg[name], "__len__") else type(msg[name]).__name__
        if got != n:
            raise ValueError(f"{topic}.{name}: expected {n} values, got {got}")


def _plain(o):
    """json ``default``: numpy arrays and scalars as Python values."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"object of type {type(o).__name__} is not JSON serialisable")


def _finite_or_null(o):
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite_or_null(v) for k, v in o.items()}
    if isinstance(o, (np.ndarray, np.generic)):
        return _finite_or_null(o.tolist())
    if isinstance(o, (list, tuple)):
        return [_finite_or_null(v) for v in o]
    return o


def _encode(topic: str, msg: dict) -> bytes:
    try:
        try:
            return json.dumps(msg, allow_nan=False, default=_plain, separators=(",", ":")).encode()
        except ValueError:  # a NaN/inf somewhere; the slow path only runs then
            return json.dumps(_finite_or_null(msg), allow_nan=False, default=_plain, separators=(",", ":")).encode()
    except TypeError as e:
        raise ValueError(f"{topic}: {e}") from e


def _decode(path: Path, channels: dict[int, Channel], r: Message) -> tuple[str, dict]:
    channel = channels.get(r.channel_id)
    if channel is None:
        raise FlightLogError(f"{path}: message at t={r.log_time} ns on channel {r.channel_id}, which was never declared")
    if channel.message_encoding != MessageEncoding.JSON:
        raise FlightLogError(f"{path}: channel {channel.topic} has message encoding "
                             f"{channel.message_encoding!r}; flight logs are JSON")
    try:
        return channel.topic, json.loads(r.data)
    except ValueError as e:
        raise FlightLogError(f"{path}: {channel.topic} at t={r.log_time} ns is not valid JSON: {e}") from e
