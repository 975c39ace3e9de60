"""MAVLink messages we send that pymavlink's generated ``common`` dialect lacks.

PROTOCOL_VERSION (id 300, minimal.xml) is what QGroundControl asks for on every connect
(MAV_CMD_REQUEST_PROTOCOL_VERSION, or REQUEST_MESSAGE 300); pymavlink 2.4.50 does not generate it
(the message is marked work-in-progress in the XML). The class below is written as mavgen writes
one, from the XML definition: uint16 version, min_version, max_version; uint8[8] spec_version_hash,
library_version_hash; CRC_EXTRA 217 (the MAVLink C headers' MAVLINK_MSG_ID_PROTOCOL_VERSION_CRC).
It packs with any pymavlink encoder (sequence number, signing); it is not added to pymavlink's
parser tables.
"""
from __future__ import annotations

import struct
from collections.abc import Sequence

from pymavlink.dialects.v20 import common as mav

__all__ = ["MAVLINK_MSG_ID_PROTOCOL_VERSION", "MAVLink_protocol_version_message", "EXTRA_MESSAGES"]

MAVLINK_MSG_ID_PROTOCOL_VERSION = 300


class MAVLink_protocol_version_message(mav.MAVLink_message):
    """Version and capability of the MAVLink protocol: current, minimum and maximum version
    (100 x major + minor), and the first 8 bytes of the git hashes of the spec and the library."""

    id = MAVLINK_MSG_ID_PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    ordered_fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    fieldtypes = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: dict[str, str] = {}
    fieldenums_by_name: dict[str, str] = {}
    fieldunits_by_name: dict[str, str] = {}
    native_format = bytearray(b"<HHHBB")
    orders = [0, 1, 2, 3, 4]
    lengths = [1, 1, 1, 8, 8]
    array_lengths = [0, 0, 0, 8, 8]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(self, version: int, min_version: int, max_version: int, spec_version_hash: Sequence[int],
                 library_version_hash: Sequence[int]):
        mav.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = self.instance_field
        self._instance_offset = self.instance_offset
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = list(spec_version_hash)
        self.library_version_hash = list(library_version_hash)

    def pack(self, encoder: mav.MAVLink, force_mavlink1: bool = False) -> bytes:
        return self._pack(encoder, self.crc_extra, self.unpacker.pack(
            self.version, self.min_version, self.max_version, *self.spec_version_hash[:8],
            *self.library_version_hash[:8]), force_mavlink1=force_mavlink1)


# id -> message class, for what streams.MESSAGE_NAMES resolves beyond pymavlink's table
EXTRA_MESSAGES = {MAVLINK_MSG_ID_PROTOCOL_VERSION: MAVLink_protocol_version_message}
