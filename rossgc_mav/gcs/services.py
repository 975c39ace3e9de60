"""Small protocol services clients expect of an autopilot: PING and TIMESYNC replies, and a
MAVLink-FTP server without a file system.
"""
from __future__ import annotations

import struct
import time

from rossgc_mav.gcs.transport import Handler, Peer, Transport

__all__ = ["ProtocolServices"]

# MAVLink FTP: NAK opcode, the open/list operations, and error codes
_FTP_NAK, _FTP_FILE_OPS, _FTP_FILE_NOT_FOUND, _FTP_UNKNOWN_COMMAND = 129, (3, 4, 6, 11, 14, 16), 10, 7
_FTP_PAYLOAD_BYTES = 251


class ProtocolServices:
    """PING, TIMESYNC and FILE_TRANSFER_PROTOCOL on ``link``."""

    def __init__(self, link: Transport):
        self._link = link

    def handlers(self) -> dict[str, Handler]:
        return {"PING": self._on_ping, "TIMESYNC": self._on_timesync, "FILE_TRANSFER_PROTOCOL": self._on_ftp}

    def _on_ping(self, m, peer: Peer, now: float) -> None:
        if m.target_system == 0:  # a request (a reply would name us)
            self._link.send(self._link.encoder.ping_encode(m.time_usec, m.seq, peer.system_id, peer.component_id),
                            peer.addr)

    def _on_timesync(self, m, peer: Peer, now: float) -> None:
        if m.tc1 == 0:  # a request: tc1 = our monotonic time [ns], ts1 echoed
            self._link.send(self._link.encoder.timesync_encode(time.monotonic_ns(), m.ts1), peer.addr)

    def _on_ftp(self, m, peer: Peer, now: float) -> None:
        """No file system: NAK every MAVLink-FTP request, so that clients (MAVProxy fetches
        parameters over FTP first) fall back to the plain protocols at once."""
        seq, session, opcode = struct.unpack_from("<HBB", bytes(m.payload[:4]))
        error = _FTP_FILE_NOT_FOUND if opcode in _FTP_FILE_OPS else _FTP_UNKNOWN_COMMAND
        # header: seq, session, opcode, size 1, req_opcode, burst_complete, padding, offset; then the error
        reply = struct.pack("<HBBBBBBIB", (seq + 1) & 0xFFFF, session, _FTP_NAK, 1, opcode, 0, 0, 0, error)
        self._link.send(self._link.encoder.file_transfer_protocol_encode(
            0, peer.system_id, peer.component_id, reply.ljust(_FTP_PAYLOAD_BYTES, b"\0")), peer.addr)
