"""STATUSTEXT chunking and the engage/disengage rate limit (rossgc_mav.gcs.statustext), on a fake
clock; and the PROTOCOL_VERSION message pymavlink lacks, checked against its XML definition."""
from __future__ import annotations

import struct

import pytest
from pymavlink.dialects.v20 import common as mav
from pymavlink.generator.mavcrc import x25crc

from rossgc_mav.gcs.extra_messages import MAVLink_protocol_version_message
from rossgc_mav.gcs.statustext import MAX_CHUNKS, TransitionLimiter, statustext_chunks


@pytest.mark.parametrize("n,sizes", [(0, [0]), (50, [50]), (51, [50, 1]), (100, [50, 50, 0]),
                                     (120, [50, 50, 20])])
def test_chunks_are_50_bytes_and_the_last_is_shorter(n, sizes):
    text = "".join(chr(ord("a") + i % 26) for i in range(n))
    chunks = statustext_chunks(text)
    assert [len(c) for c in chunks] == sizes and b"".join(chunks).decode() == text


def test_a_very_long_text_is_cut_with_a_mark_and_still_terminates():
    chunks = statustext_chunks("x" * 10_000)
    assert len(chunks) == MAX_CHUNKS and len(chunks[-1]) < 50 and b"".join(chunks).endswith(b"...")


def test_utf8_splits_on_bytes_and_joins_back_whole():
    text = "σ" * 40  # 80 bytes
    chunks = statustext_chunks(text)
    assert [len(c) for c in chunks] == [50, 30] and b"".join(chunks).decode() == text


def engaged(t):
    return f"NN engaged at t={t:.3f} s: V/c=0.1 <= 0.5"


def disengaged(t):
    return f"NN disengaged at t={t:.3f} s: V > c (V/c=1.2); PD only"


def test_flapping_is_announced_at_most_once_per_holdoff_and_the_latest_state_wins():
    lim, sent = TransitionLimiter(5.0), []
    t = 0.0
    for i in range(600):  # a flip every 1 s for 10 min: 600 transitions
        text = engaged(t) if i % 2 == 0 else disengaged(t)
        sent += [(t, x) for x, _ in lim.offer(text, 6, t)]
        t += 0.5
        sent += [(t, x) for x, _ in lim.due(t)]
        t += 0.5
    times = [s for s, _ in sent]
    assert len(sent) <= 600 / 5 + 1 and all(b - a >= 5.0 for a, b in zip(times, times[1:]))
    states = ["dis" if "disengaged" in x else "en" for _, x in sent]
    assert all(a != b for a, b in zip(states, states[1:]))  # each one tells a change
    assert "changes since the last report" in sent[1][1]


def test_a_held_state_is_sent_when_the_holdoff_ends_unless_it_is_already_told():
    lim = TransitionLimiter(5.0)
    assert lim.offer(engaged(0), 6, 0.0) == [(engaged(0), 6)]  # the first at once
    assert lim.offer(disengaged(1), 4, 1.0) == []  # held
    assert lim.due(4.9) == []
    assert lim.due(5.0) == [(disengaged(1), 4)]  # the latest, with its severity
    assert lim.offer(engaged(6), 6, 6.0) == [] and lim.offer(disengaged(7), 4, 7.0) == []
    assert lim.due(10.0) == [] and lim.dropped == 1  # back to what the operator was told: nothing new
    assert lim.offer(engaged(20), 6, 20.0) == [(engaged(20), 6)]  # quiet for long: at once again


def test_other_texts_pass_untouched():
    lim = TransitionLimiter(5.0)
    for t in range(10):
        assert lim.offer("NN off, holding", 4, float(t)) == [("NN off, holding", 4)]
        assert lim.offer("arming denied: estimate unhealthy", 4, float(t)) != []


def test_protocol_version_is_framed_as_its_xml_definition():
    """CRC_EXTRA from the definition (name, then type and name of each field, array lengths), and the
    frame's checksum, recomputed here without pymavlink's message tables."""
    crc = x25crc()
    crc.accumulate_str("PROTOCOL_VERSION ")
    for ftype, name, length in [("uint16_t", "version", 0), ("uint16_t", "min_version", 0),
                                ("uint16_t", "max_version", 0), ("uint8_t", "spec_version_hash", 8),
                                ("uint8_t", "library_version_hash", 8)]:
        crc.accumulate_str(f"{ftype} {name} ")
        if length:
            crc.accumulate([length])
    crc_extra = (crc.crc & 0xFF) ^ (crc.crc >> 8)
    assert crc_extra == MAVLink_protocol_version_message.crc_extra == 217

    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    enc.seq = 42
    frame = MAVLink_protocol_version_message(200, 100, 200, [0] * 8, list(range(1, 9))).pack(enc)
    magic, plen, _, _, seq, sysid, compid = struct.unpack_from("<7B", frame)
    msgid = int.from_bytes(frame[7:10], "little")
    assert (magic, seq, sysid, compid, msgid) == (0xFD, 42, 1, 1, 300)
    payload = frame[10:10 + plen].ljust(22, b"\0")
    assert struct.unpack("<HHH8B8B", payload) == (200, 100, 200, *[0] * 8, *range(1, 9))
    check = x25crc(frame[1:10 + plen])
    check.accumulate([crc_extra])
    assert struct.unpack_from("<H", frame, 10 + plen)[0] == check.crc
