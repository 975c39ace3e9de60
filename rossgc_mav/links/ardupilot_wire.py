"""The wire format of ArduPilot's JSON SITL interface (libraries/SITL/SIM_JSON), both directions:
ArduPilot's servo packet (``struct.pack('<HHI16H', 18458, frame_rate, frame_count, *pwm)``, or the
32-channel form) and the physics side's reply framing ("\\n" + compact JSON + "\\n", the only form
ArduPilot's strict reader takes). Shared by the service's link (links/ardupilot.py) and the built-in
backend (sim/ardupilot_json.py), so the two cannot drift apart."""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass

import numpy as np

__all__ = ["DEFAULT_PORT", "PWM_FULL_US", "PWM_OFF_US", "SERVO_MAGIC", "SERVO_MAGIC_32", "ServoPacket", "encode_reply",
           "pack_servo", "pwm_from_controls", "unpack_servo"]

DEFAULT_PORT = 9002  # ArduPilot sends its servo packets here
PWM_OFF_US, PWM_FULL_US = 1000, 2000  # motor command 0 and 1
SERVO_MAGIC = 18458  # 16 channels
SERVO_MAGIC_32 = 29569  # 32 channels (ArduPilot's SERVO_32_ENABLE)
_SERVO_FORMAT = {SERVO_MAGIC: struct.Struct("<HHI16H"), SERVO_MAGIC_32: struct.Struct("<HHI32H")}


@dataclass(frozen=True)
class ServoPacket:
    """One decoded servo packet."""

    frame_rate_hz: int  # physics step the backend takes per new frame = 1 / frame_rate_hz
    frame_count: int
    pwm_us: tuple[int, ...]  # 16 or 32 channels


def pack_servo(frame_rate_hz: int, frame_count: int, pwm_us) -> bytes:
    """The 40-byte (16 channels) or 72-byte (32 channels) servo packet."""
    pwm = [int(p) for p in pwm_us]
    magic = SERVO_MAGIC if len(pwm) == 16 else SERVO_MAGIC_32
    return _SERVO_FORMAT[magic].pack(magic, frame_rate_hz, frame_count & 0xFFFFFFFF, *pwm)


def unpack_servo(data: bytes) -> ServoPacket:
    """Decode a servo packet; ValueError naming what is wrong."""
    if len(data) < 2:
        raise ValueError(f"servo packet of {len(data)} bytes")
    magic = struct.unpack_from("<H", data)[0]
    fmt = _SERVO_FORMAT.get(magic)
    if fmt is None:
        raise ValueError(f"servo packet magic {magic}, expected {SERVO_MAGIC} or {SERVO_MAGIC_32}")
    if len(data) != fmt.size:
        raise ValueError(f"servo packet of {len(data)} bytes, magic {magic} needs {fmt.size}")
    _, rate, count, *pwm = fmt.unpack(data)
    if rate == 0:
        raise ValueError("servo packet frame_rate 0")
    return ServoPacket(rate, count, tuple(pwm))


def pwm_from_controls(controls) -> list[int]:
    """PWM [us] of normalised commands in [0, 1] (NaN = off): 1000 + 1000 * command."""
    c = np.nan_to_num(np.clip(np.asarray(controls, dtype=float), 0.0, 1.0), nan=0.0)
    return [int(round(PWM_OFF_US + (PWM_FULL_US - PWM_OFF_US) * x)) for x in c]


def encode_reply(obj: dict) -> bytes:
    """ArduPilot's framing: "\\n" + compact JSON + "\\n" (ValueError on NaN / inf)."""
    return ("\n" + json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n").encode("ascii")
