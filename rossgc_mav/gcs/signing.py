"""Optional MAVLink 2 message signing for the ground-station face (MAVLink signing spec:
SHA-256 over key + frame, 48-bit truncated, 48-bit timestamps in 10 us since 2015-01-01 UTC).

Key file: the 32-byte secret as 64 hex digits or as base64 (44 characters), optionally
surrounded by whitespace; lines starting with '#' are comments. :func:`load_key` raises
:class:`SigningError` naming the file for anything else.

Policy (when signing is enabled): messages that change what the vehicle does
(:data:`MUST_BE_SIGNED`: COMMAND_LONG, COMMAND_INT, SET_POSITION_TARGET_LOCAL_NED,
SET_MODE, PARAM_SET and every MISSION_* message) are accepted only with a valid signature
from a fresh (not replayed) stream; unsigned, badly signed or replayed ones are rejected and
counted. Arming is a COMMAND_LONG / COMMAND_INT, so it needs a signed command. Everything else
(HEARTBEAT, PING, TIMESYNC, parameter and mission reads... ) is read-only and accepted
unsigned, as PX4 does with ``MAV_SIGN_CFG`` = 1.

:class:`SignatureChecker` verifies frames itself (pymavlink only parses them): pymavlink's
own check records a stream's timestamp before checking the signature, so one forged frame
with a far-future timestamp would lock the genuine sender out; here only verified frames
advance a stream. Outgoing frames are signed by pymavlink (:func:`sign_outgoing`).
"""
from __future__ import annotations

import base64
import binascii
import collections
import hashlib
import hmac
import struct
import time
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

__all__ = ["KEY_BYTES", "MUST_BE_SIGNED", "SigningError", "SigningConfig", "SignatureChecker", "load_key",
           "must_be_signed", "signing_timestamp", "sign_outgoing", "Verdict", "REJECTED"]

KEY_BYTES = 32
_EPOCH_2015 = 1420070400  # Unix time of 2015-01-01 00:00:00 UTC
_IFLAG_SIGNED = mav.MAVLINK_IFLAG_SIGNED
_SIGNATURE_LEN = 13  # link id (1) + timestamp (6) + signature (6)
MUST_BE_SIGNED = frozenset(
    {"COMMAND_LONG", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_MODE",
     "PARAM_SET", "SETUP_SIGNING"}
    | {name for name in (m.msgname for m in mav.mavlink_map.values()) if name.startswith("MISSION_")})


class SigningError(ValueError):
    """A key file or signing setting that cannot be used; the message names the file."""


def load_key(path) -> bytes:
    """The 32-byte secret key in ``path`` (64 hex digits or base64)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as e:
        raise SigningError(f"{p}: cannot read the signing key: {e}") from None
    body = "".join(line.strip() for line in text.splitlines() if not line.strip().startswith("#"))
    key = None
    if len(body) == 2 * KEY_BYTES:
        try:
            key = bytes.fromhex(body)
        except ValueError:
            key = None
    if key is None:
        try:
            key = base64.b64decode(body, validate=True)
        except (binascii.Error, ValueError):
            raise SigningError(f"{p}: signing key must be {KEY_BYTES} bytes as {2 * KEY_BYTES} hex digits or "
                               f"base64, found {len(body)} characters of neither") from None
    if len(key) != KEY_BYTES:
        raise SigningError(f"{p}: signing key must be {KEY_BYTES} bytes, found {len(key)}")
    return key


def must_be_signed(msg_type: str, required=MUST_BE_SIGNED) -> bool:
    """True when a message of this type (pymavlink name) needs a valid signature."""
    return msg_type in required


def signing_timestamp(unix_time_s: float) -> int:
    """MAVLink signing timestamp [10 us since 2015-01-01 UTC] for a Unix time [s]."""
    return max(0, int((unix_time_s - _EPOCH_2015) * 100_000))


@dataclass(frozen=True)
class SigningConfig:
    key: bytes  # 32-byte secret (load_key)
    link_id: int = 0  # our outgoing link id (0..255)
    required: frozenset = MUST_BE_SIGNED  # message types that must be signed
    new_stream_window_s: float = 60.0  # a new stream's first timestamp may lag our clock this much (spec: 1 min)

    def __post_init__(self):
        if not isinstance(self.key, (bytes, bytearray)) or len(self.key) != KEY_BYTES:
            raise SigningError(f"signing key must be {KEY_BYTES} bytes")
        if not 0 <= self.link_id <= 255:
            raise SigningError(f"signing link_id must be 0..255, found {self.link_id}")


# judge() results
class Verdict:
    SIGNED = "signed"  # valid signature, fresh timestamp
    UNSIGNED_OK = "unsigned (allowed)"  # unsigned or bad, but of a type that needs no signature
    UNSIGNED = "unsigned"  # rejected: no signature
    BAD_SIGNATURE = "bad signature"  # rejected: wrong key or altered frame
    REPLAYED = "replayed"  # rejected: timestamp not newer than the stream's last (or too old for a new stream)


REJECTED = (Verdict.UNSIGNED, Verdict.BAD_SIGNATURE, Verdict.REPLAYED)  # verdicts that drop a message


class SignatureChecker:
    """Decide per received message whether it may be acted on; counts each outcome by type.

    ``clock`` gives Unix time [s] (the signing epoch is wall time). Not thread-safe."""

    def __init__(self, config: SigningConfig, clock=time.time):
        self.config = config
        self._clock = clock
        self._streams: dict[tuple[int, int, int], int] = {}  # (link, system, component) -> last timestamp
        self.counters = collections.Counter()  # "<verdict>:<TYPE>"

    def judge(self, msg) -> str:
        """One of the Verdict values for a pymavlink message parsed without a key."""
        kind = msg.get_type()
        verdict = self._check(msg)
        if verdict != Verdict.SIGNED and not must_be_signed(kind, self.config.required):
            verdict = Verdict.UNSIGNED_OK
        self.counters[f"{verdict}:{kind}"] += 1
        return verdict

    def accept(self, msg) -> bool:
        return self.judge(msg) not in REJECTED

    @property
    def rejected(self) -> int:
        return sum(n for k, n in self.counters.items() if k.split(":", 1)[0] in REJECTED)

    def _check(self, msg) -> str:
        buf = bytes(getattr(msg, "_msgbuf", b"") or b"")
        hdr = msg.get_header()
        if len(buf) < 10 + _SIGNATURE_LEN or buf[0] != mav.PROTOCOL_MARKER_V2 or not hdr.incompat_flags & _IFLAG_SIGNED:
            return Verdict.UNSIGNED
        link_id = buf[-13]
        tlow, thigh = struct.unpack("<IH", buf[-12:-6])
        stamp = tlow | thigh << 32
        expect = hashlib.sha256(self.config.key + buf[:-6]).digest()[:6]
        if not hmac.compare_digest(expect, buf[-6:]):
            return Verdict.BAD_SIGNATURE
        stream = (link_id, hdr.srcSystem, hdr.srcComponent)
        last = self._streams.get(stream)
        if last is not None:
            if stamp <= last:
                return Verdict.REPLAYED
        elif stamp < signing_timestamp(self._clock() - self.config.new_stream_window_s):
            return Verdict.REPLAYED
        self._streams[stream] = stamp
        return Verdict.SIGNED


def sign_outgoing(encoder: mav.MAVLink, config: SigningConfig, clock=time.time) -> None:
    """Make a pymavlink encoder sign every frame it packs (MAVLink 2 only), timestamps from ``clock``."""
    s = encoder.signing
    s.secret_key = bytes(config.key)
    s.link_id = config.link_id
    s.sign_outgoing = True
    s.timestamp = signing_timestamp(clock())
