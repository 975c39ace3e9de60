"""The GCS reference in the two halves of a control step: the commander runs inside the timed
window on the commands of the previous poll; answering, telemetry and the poll follow the send, so a
command takes effect at the step after it arrived. A real pymavlink peer over loopback UDP."""
import socket
import time
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight.arming import ArmingArbiter
from rossgc_mav.flight.commander import CommanderConfig
from rossgc_mav.flight.messages import Estimate
from rossgc_mav.gcs.face import GcsFace
from rossgc_mav.gcs.reference import CommandedReference


SENT = SimpleNamespace(control=SimpleNamespace(thrust_N=np.zeros(4)))  # the step record's part the face reads


def _estimate(t_s):
    return Estimate(t_s, np.zeros(12), np.full(12, 1e-4), True, 0.0, "")


def _acks(sock):
    out = []
    while True:
        try:
            data = sock.recv(65535)
        except (BlockingIOError, OSError):
            return out
        out += [m for m in mav.MAVLink(None).parse_buffer(data) or [] if m.get_type() == "COMMAND_ACK"]


@pytest.mark.integration
def test_a_command_takes_effect_at_the_step_after_it_arrived():
    link = SimpleNamespace(armed=False)
    face = GcsFace(targets=())
    ref = CommandedReference(face, ArmingArbiter(link), certificate_ok=True,
                             config=CommanderConfig(arm_converged_s=0.0))  # armable at once
    enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.setblocking(False)
        try:
            ref.sample_for(0.000, _estimate(0.000))
            ref.after_send(SENT)  # (the exchange reads only the thrusts sent: the battery)
            gcs.sendto(enc.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                       .pack(enc), face.address)
            time.sleep(0.05)
            ref.sample_for(0.004, _estimate(0.004))  # the command is waiting on the socket: not read in the window
            assert not ref.armed and not link.armed
            ref.after_send(SENT)  # ... read here, after the send
            ref.sample_for(0.008, _estimate(0.008))
            assert ref.armed and link.armed  # the arbiter passed the commander's state on
            time.sleep(0.05)
            assert _acks(gcs) == []  # answered only after the send
            ref.after_send(SENT)
            time.sleep(0.05)
            acks = _acks(gcs)
        finally:
            face.close()
    assert [(a.command, a.result) for a in acks] == [(mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_ACCEPTED)]
