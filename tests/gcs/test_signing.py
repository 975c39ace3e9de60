"""MAVLink 2 signing: key files, the signature checker (fake clock), and the GCS face with signing
on and off against real pymavlink peers (mavutil connections) over loopback UDP."""
import base64
import os
import socket
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight.commander import Commander, CommanderConfig, CommanderInputs
from rossgc_mav.flight.land_detector import LandDetection
from rossgc_mav.gcs.face import GcsFace
from rossgc_mav.gcs.telemetry import Telemetry
from rossgc_mav.gcs.signing import (KEY_BYTES, MUST_BE_SIGNED, SignatureChecker, SigningConfig, SigningError, Verdict,
                                load_key, must_be_signed, sign_outgoing, signing_timestamp)

KEY = bytes(range(KEY_BYTES))
OTHER_KEY = bytes(reversed(range(KEY_BYTES)))


# --- key files -----------------------------------------------------------------------------------
def test_load_key_reads_hex_and_base64_with_comments(tmp_path):
    (tmp_path / "k.hex").write_text(f"# fleet key\n{KEY.hex()}\n")
    (tmp_path / "k.b64").write_text(f"  {base64.b64encode(KEY).decode()}  \n")
    (tmp_path / "k.HEX").write_text(KEY.hex().upper()[:32] + "\n" + KEY.hex().upper()[32:] + "\n")
    assert load_key(tmp_path / "k.hex") == load_key(tmp_path / "k.b64") == load_key(tmp_path / "k.HEX") == KEY


@pytest.mark.parametrize("text,why", [("abcd", "32 bytes"), ("xyz!" * 16, "hex digits or base64"),
                                      (base64.b64encode(b"x" * 16).decode(), "found 16"), ("", "found 0")])
def test_load_key_names_the_file_for_a_bad_key(tmp_path, text, why):
    p = tmp_path / "bad.key"
    p.write_text(text)
    with pytest.raises(SigningError, match=why) as e:
        load_key(p)
    assert str(p) in str(e.value)


def test_load_key_names_a_missing_file(tmp_path):
    with pytest.raises(SigningError, match="missing.key"):
        load_key(tmp_path / "missing.key")


def test_config_refuses_a_short_key():
    with pytest.raises(SigningError):
        SigningConfig(b"short")


def test_policy_covers_commands_setpoints_and_the_mission_protocol():
    for t in ("COMMAND_LONG", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED", "MISSION_COUNT", "MISSION_ITEM_INT",
              "MISSION_CLEAR_ALL", "SET_MODE", "PARAM_SET"):
        assert must_be_signed(t)
    for t in ("HEARTBEAT", "PING", "TIMESYNC", "PARAM_REQUEST_LIST"):
        assert not must_be_signed(t)
    assert "MISSION_ACK" in MUST_BE_SIGNED


# --- the checker -----------------------------------------------------------------------------------
class WallClock:
    def __init__(self, t=1.8e9):
        self.t = t

    def __call__(self):
        return self.t


def _parse(buf: bytes):
    p = mav.MAVLink(None)
    (m,) = p.parse_buffer(buf)
    return m


def _encoder(key, clock, system=255, link_id=3):
    enc = mav.MAVLink(None, srcSystem=system, srcComponent=190)
    if key is not None:
        sign_outgoing(enc, SigningConfig(key, link_id=link_id), clock)
    return enc


def _arm(enc) -> bytes:
    return enc.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc)


def test_checker_accepts_signed_and_rejects_unsigned_wrong_key_replayed_and_altered():
    clock = WallClock()
    chk = SignatureChecker(SigningConfig(KEY), clock)
    good = _arm(_encoder(KEY, clock))
    assert chk.judge(_parse(good)) == Verdict.SIGNED
    assert chk.judge(_parse(good)) == Verdict.REPLAYED  # same timestamp on the same stream
    assert chk.judge(_parse(_arm(_encoder(None, clock)))) == Verdict.UNSIGNED
    assert chk.judge(_parse(_arm(_encoder(OTHER_KEY, clock)))) == Verdict.BAD_SIGNATURE
    altered = bytearray(_arm(_encoder(KEY, clock, link_id=4)))
    altered[-1] ^= 0x01  # flip a bit of the signature itself
    assert chk.judge(_parse(bytes(altered))) == Verdict.BAD_SIGNATURE
    hb = mav.MAVLink(None, srcSystem=255).heartbeat_encode(6, 8, 0, 0, 4)
    assert chk.judge(_parse(hb.pack(mav.MAVLink(None, srcSystem=255)))) == Verdict.UNSIGNED_OK
    assert chk.rejected == 4 and chk.counters["signed:COMMAND_LONG"] == 1


def test_checker_rejects_a_new_stream_older_than_a_minute_and_forgeries_do_not_lock_out():
    clock = WallClock()
    chk = SignatureChecker(SigningConfig(KEY), clock)
    old = _arm(_encoder(KEY, WallClock(clock.t - 120.0), link_id=7))
    assert chk.judge(_parse(old)) == Verdict.REPLAYED
    # a forged frame with a far-future timestamp, wrong key, same stream id as the genuine sender
    forged = _arm(_encoder(OTHER_KEY, WallClock(clock.t + 1e6), link_id=9))
    assert chk.judge(_parse(forged)) == Verdict.BAD_SIGNATURE
    assert chk.judge(_parse(_arm(_encoder(KEY, clock, link_id=9)))) == Verdict.SIGNED


def test_signing_timestamp_is_10us_since_2015():
    assert signing_timestamp(1420070400.0) == 0 and signing_timestamp(1420070401.5) == 150_000


# --- the GCS face, real pymavlink peers ------------------------------------------------------------
def _commander():
    """A commander whose arming checks pass from the first step (these tests are about signing)."""
    return Commander(CommanderConfig(arm_converged_s=0.0))


def _step(face, commander, t):
    cmds = face.poll()
    out = commander.update(t, CommanderInputs(np.zeros(12), True, True, cmds,
                                              landing=LandDetection.on_ground(t)))
    face.answer(out.verdicts)
    face.publish(Telemetry.from_commander(out, np.zeros(12), True, True))
    return cmds, out


def _peer(face, key=None, system=245, allow_unsigned=False):
    os.environ["MAVLINK20"] = "1"  # mavutil picks MAVLink 2 (needed for signing) from this; Px4Link sets it too
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{face.address[1]}", source_system=system,
                                      source_component=190, dialect="common")
    if key is not None:
        # and verify what the face sends back (unsigned replies only when allowed)
        conn.setup_signing(key, sign_outgoing=True,
                           allow_unsigned_callback=(lambda mav_, msg_id: True) if allow_unsigned else None)
    return conn


def _arm_and_wait(face, commander, conn, want_ack: bool, steps=60):
    conn.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    acks, texts = [], []
    for i in range(steps):
        _step(face, commander, 0.01 * i)
        while True:
            try:
                m = conn.recv_match(blocking=False)
            except Exception:  # noqa: BLE001 - a signing peer raises on frames it cannot verify
                continue
            if m is None:
                break
            if m.get_type() == "COMMAND_ACK":
                acks.append(m)
            elif m.get_type() == "STATUSTEXT":
                texts.append(m.text)
        if acks and want_ack:
            break
        time.sleep(0.005)
    return acks, texts


@pytest.fixture
def signed_face():
    face = GcsFace(targets=(), signing=SigningConfig(KEY))
    yield face
    face.close()


@pytest.mark.integration
def test_signed_peer_arms_and_verifies_our_signed_replies(signed_face):
    commander = _commander()
    conn = _peer(signed_face, KEY)
    try:
        acks, _ = _arm_and_wait(signed_face, commander, conn, want_ack=True)
    finally:
        conn.close()
    assert commander._armed and acks and acks[0].result == mav.MAV_RESULT_ACCEPTED
    assert acks[0]._signed  # the peer checked our signature with its key
    assert signed_face.counters["signing_rejected"] == 0


@pytest.mark.parametrize("key,verdict", [(None, "unsigned"), (OTHER_KEY, "bad signature")])
@pytest.mark.integration
def test_unsigned_or_wrong_key_peer_cannot_arm_and_is_counted(signed_face, key, verdict):
    commander = _commander()
    conn = _peer(signed_face, key)
    try:
        conn.mav.heartbeat_send(6, 8, 0, 0, 4)  # read-only traffic is still heard
        acks, texts = _arm_and_wait(signed_face, commander, conn, want_ack=False, steps=30)
        conn.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0)  # force
        for i in range(20):
            _step(signed_face, commander, 1.0 + 0.01 * i)
            time.sleep(0.005)
    finally:
        conn.close()
    assert not commander._armed and not acks
    assert signed_face.counters["signing_rejected"] == 2
    assert signed_face.counters[f"signing_rejected:{verdict}:COMMAND_LONG"] == 2
    assert (245, 190) in signed_face.gcs_heartbeats
    if key is None:  # an unsigned peer can read our (signed) STATUSTEXT: the first rejection is announced
        assert any(f"rejected {verdict} COMMAND_LONG" in t for t in texts)


@pytest.mark.integration
def test_a_replayed_signed_arm_is_refused(signed_face):
    commander = _commander()
    frame = _arm(_encoder(KEY, time.time, system=240))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(frame, signed_face.address)
        time.sleep(0.05)
        cmds, out = _step(signed_face, commander, 0.0)
        assert len(cmds) == 1 and out.armed
        # disarm (signed), then replay the captured arm frame
        enc = _encoder(KEY, time.time, system=240, link_id=5)
        s.sendto(enc.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0).pack(enc),
                 signed_face.address)
        time.sleep(0.05)
        _, out = _step(signed_face, commander, 0.1)
        assert not out.armed
        s.sendto(frame, signed_face.address)
        time.sleep(0.05)
        cmds, out = _step(signed_face, commander, 0.2)
    assert cmds == () and not out.armed
    assert signed_face.counters["signing_rejected:replayed:COMMAND_LONG"] == 1


@pytest.mark.parametrize("key", [None, KEY])
def test_without_signing_any_peer_arms(key):
    face = GcsFace(targets=())
    commander = _commander()
    conn = _peer(face, key, allow_unsigned=True)  # a signing peer reads our unsigned replies
    try:
        acks, _ = _arm_and_wait(face, commander, conn, want_ack=True)
    finally:
        conn.close()
        face.close()
    assert commander._armed and acks[0].result == mav.MAV_RESULT_ACCEPTED
    assert face.counters["signing_rejected"] == 0


@pytest.mark.integration
def test_signing_timestamps_follow_the_wall_clock(signed_face):
    conn = _peer(signed_face, KEY)
    try:
        conn.mav.heartbeat_send(6, 8, 0, 0, 4)
        time.sleep(0.05)
        signed_face.poll()
        signed_face.announce("hello")
        end = time.monotonic() + 1.0
        m = None
        while m is None and time.monotonic() < end:
            m = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.1)
    finally:
        conn.close()
    assert m is not None and m._signed
    stamp = int.from_bytes(bytes(m.get_msgbuf()[-12:-6]), "little")
    assert abs(stamp - signing_timestamp(time.time())) < 5 * 100_000  # within 5 s of now


def test_key_file_round_trip_with_os_urandom(tmp_path):
    key = os.urandom(KEY_BYTES)
    (tmp_path / "fleet.key").write_text(key.hex())
    assert load_key(tmp_path / "fleet.key") == key
