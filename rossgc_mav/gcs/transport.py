"""The GCS face's MAVLink link: one UDP socket, the peers heard on it, MAVLink 2 framing and
signing, and an explicit table from message type to the service handler that answers it.

Incoming: each datagram is parsed on its own; with signing, frames of signing.MUST_BE_SIGNED types
that are not validly signed and fresh are dropped (counted, the first of each kind announced);
our own echo, HEARTBEATs (recorded in ``gcs_heartbeats``) and messages addressed to another
system or component stop here; the rest go to the handler registered for their type.
Outgoing: replies go to one address, streams and STATUSTEXT to every target and peer, signed when
signing is on. Each destination address is its own link for the MAVLink sequence number: every frame
sent to it carries the next number, 0 to 255 and round again, so that a ground station that counts the
gaps (link loss) counts only real losses. Long STATUSTEXT goes as MAVLink 2 chunks (statustext.py).
Nothing here raises on bad input or a failed send: it is counted in ``counters``.
"""
from __future__ import annotations

import collections
import logging
import socket
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

from rossgc_mav.gcs.signing import REJECTED, SignatureChecker, SigningConfig, sign_outgoing, signing_timestamp
from rossgc_mav.gcs.statustext import statustext_chunks

__all__ = ["Peer", "Handler", "Transport"]

log = logging.getLogger(__name__)

_MAX_PEERS = 8
_MAX_DATAGRAMS_PER_POLL = 256
_MAX_LINKS = 64  # destinations whose sequence numbers are kept (the least recently sent to is forgotten)


@dataclass(frozen=True)
class Peer:
    """Who sent a message: where to answer, and its MAVLink system and component ids."""
    addr: tuple[str, int]
    system_id: int
    component_id: int


# a service's answer to one message: (message, its sender, the poll's clock time [s])
Handler = Callable[[mav.MAVLink_message, Peer, float], None]


class Transport:
    """UDP MAVLink 2 endpoint that dispatches by message type. Not thread-safe.

    Parameters
    ----------
    bind, port : local address to bind (port 0: any free port).
    targets : (host, port) addresses that get every broadcast, heard from or not.
    system_id, component_id : ours, in every frame we send; messages aimed elsewhere are dropped.
    signing : sign what we send and check what changes the vehicle; None: neither.
    """

    def __init__(self, bind: str, port: int, targets, system_id: int, component_id: int,
                 signing: SigningConfig | None):
        self.system_id, self.component_id = system_id, component_id
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((bind, port))
        self._sock.setblocking(False)
        self.address = self._sock.getsockname()
        self._targets = [tuple(t) for t in targets]
        self._peers: dict[tuple, None] = {}  # insertion-ordered set of addresses that wrote to us
        self.encoder = mav.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._checker = None if signing is None else SignatureChecker(signing)
        if signing is not None:
            sign_outgoing(self.encoder, signing)
        self._handlers: dict[str, Handler] = {}
        self._seq: dict[tuple, int] = {}  # destination address -> sequence number of its next frame
        self._statustext_id = 0  # id of the last chunked STATUSTEXT (1 to 65535)
        # rx, malformed, not_for_us, own_echo, ignored:<type>, socket_error, send_error,
        # signing_rejected[:<verdict>:<type>], and the services' own: what peers sent and what was dropped
        self.counters = collections.Counter()
        self.gcs_heartbeats: set[tuple[int, int]] = set()  # (system, component) of peers heard
        # clock time [s] of the last message a peer sent us (past the signature check; not our own
        # echo), None before the first
        self.last_heard_s: float | None = None

    @property
    def peers(self) -> tuple:
        """Addresses that have sent us something (at most 8, the first ones)."""
        return tuple(self._peers)

    def register(self, handlers: Mapping[str, Handler]) -> None:
        """Route each message type (``"COMMAND_LONG"``...) to its handler; a type has one handler."""
        taken = self._handlers.keys() & handlers.keys()
        if taken:
            raise ValueError(f"message types already handled: {sorted(taken)}")
        self._handlers.update(handlers)

    # --- receiving --------------------------------------------------------------------------------
    def receive(self, now: float) -> None:
        """Read what is waiting (at most 256 datagrams: a flood must not stall the control loop) and
        hand each message to its handler; ``now`` is the poll's clock time [s]."""
        for _ in range(_MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # e.g. ICMP port unreachable surfacing on Linux
                self.counters["socket_error"] += 1
                log.debug("recv error %s", e)
                continue
            self._note_peer(addr)
            for m in self._parse(addr, data):
                if self._checker is not None and not self._signature_ok(m, addr):
                    continue
                try:
                    self._dispatch(m, Peer(addr, m.get_srcSystem(), m.get_srcComponent()), now)
                except Exception as e:  # a bad field must not stop the service
                    self.counters["malformed"] += 1
                    log.warning("dropped %s from %s: %s", m.get_type(), addr, e)

    def _note_peer(self, addr) -> None:
        if addr not in self._peers and len(self._peers) < _MAX_PEERS:
            self._peers[addr] = None
            log.info("GCS/API peer %s:%d", *addr)

    def _parse(self, addr, data: bytes) -> list:
        """Messages of one datagram. A datagram carries whole packets, so each gets a fresh
        parser: a corrupt or truncated one cannot swallow the next datagram's packets."""
        p = mav.MAVLink(None)
        p.robust_parsing = True
        try:
            msgs = p.parse_buffer(data) or []
        except Exception as e:  # pymavlink raises on some corrupt input even when robust
            self.counters["malformed"] += 1
            log.debug("unparsable datagram from %s: %s", addr, e)
            return []
        if p.buf_len() > 0:
            self.counters["malformed"] += 1  # a truncated packet at the end
        good = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.counters["malformed"] += 1
            else:
                self.counters["rx"] += 1
                good.append(m)
        return good

    def _signature_ok(self, m, addr) -> bool:
        verdict = self._checker.judge(m)
        if verdict not in REJECTED:
            return True
        key = f"signing_rejected:{verdict}:{m.get_type()}"
        self.counters["signing_rejected"] += 1
        self.counters[key] += 1
        if self.counters[key] == 1:  # the first of each kind: log and tell the operator
            log.warning("rejected %s %s from %s:%d", verdict, m.get_type(), *addr)
            self.announce(f"rejected {verdict} {m.get_type()}", mav.MAV_SEVERITY_WARNING)
        return False

    def _for_us(self, m) -> bool:
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        return ts in (0, self.system_id) and tc in (0, self.component_id)

    def _dispatch(self, m, peer: Peer, now: float) -> None:
        t = m.get_type()
        if (peer.system_id, peer.component_id) == (self.system_id, self.component_id):
            self.counters["own_echo"] += 1  # our own stream looped back (e.g. a forwarding GCS)
            return
        self.last_heard_s = now
        if t == "HEARTBEAT":
            self.gcs_heartbeats.add((peer.system_id, peer.component_id))
            return
        if not self._for_us(m):
            self.counters["not_for_us"] += 1
            return
        handler = self._handlers.get(t)
        if handler is None:
            self.counters[f"ignored:{t}"] += 1
            return
        handler(m, peer, now)

    # --- sending ----------------------------------------------------------------------------------
    def send(self, msg, addr) -> None:
        """Send ``msg`` (built with ``encoder``) to one address."""
        addr = tuple(addr)
        try:
            self._sock.sendto(self._pack(msg, addr), addr)
        except OSError as e:
            self.counters["send_error"] += 1
            log.debug("send to %s failed: %s", addr, e)

    def broadcast(self, msg) -> None:
        """Send ``msg`` to every target and every peer, once each (packed for each: its own sequence
        number, and signature)."""
        for addr in dict.fromkeys([*self._targets, *self._peers]):
            try:
                self._sock.sendto(self._pack(msg, addr), addr)
            except OSError:
                self.counters["send_error"] += 1

    def announce(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        """STATUSTEXT to everyone: one message, or MAVLink 2 chunks when longer than 50 bytes."""
        chunks = statustext_chunks(text)
        if len(chunks) == 1:
            self.broadcast(self.encoder.statustext_encode(severity, chunks[0]))
            return
        self._statustext_id = self._statustext_id % 0xFFFF + 1
        for seq, chunk in enumerate(chunks):
            self.broadcast(self.encoder.statustext_encode(severity, chunk, self._statustext_id, seq))

    def close(self) -> None:
        self._sock.close()

    def _pack(self, msg, addr: tuple) -> bytes:
        """``msg`` framed for ``addr``: that link's next sequence number (and a fresh signature)."""
        seq = self._seq.pop(addr, 0)  # re-inserted last: the dict's order is least recently sent first
        self._seq[addr] = (seq + 1) & 0xFF
        if len(self._seq) > _MAX_LINKS:
            del self._seq[next(iter(self._seq))]
        self.encoder.seq = seq
        if self._checker is not None:  # signing timestamps follow wall time, not just our frame count
            s = self.encoder.signing
            s.timestamp = max(s.timestamp, signing_timestamp(time.time()))
        return msg.pack(self.encoder)
