"""The fault-injecting UDP proxy over real loopback sockets: injected statistics against the
configuration and against what a receiver actually sees, stalls, the message-type filter,
both directions, and refusals."""
import json
import math
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mav

from sim.fault_proxy import FaultConfig, FaultProxy, TypeDrop, main, split_frames


class Receiver:
    """A bound socket that records (seq, receive time) of every datagram in a thread."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.settimeout(0.05)
        self.addr = self.sock.getsockname()
        self.got: list[tuple[bytes, float]] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            self.got.append((data, time.monotonic()))

    def close(self):
        self._stop.set()
        self._t.join()
        self.sock.close()


def _send_numbered(proxy, n, burst=100, pause_s=0.003):
    """n datagrams numbered 0..n-1 from one client socket, in bursts; the send times."""
    sent = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i in range(n):
            sent.append(time.monotonic())
            s.sendto(struct.pack("<I", i) + b"x" * 28, proxy.address)
            if i % burst == burst - 1:
                time.sleep(pause_s)
    return sent


def _settle(proxy, rx, direction="to_server", timeout_s=10.0):
    """Wait until the receiver has everything the proxy sent (and nothing is held back)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        st = proxy.stats()[direction]
        if len(rx.got) >= st.get("out", 0) and not proxy._queue and all(d.held is None for d in proxy._dir.values()):
            time.sleep(0.05)
            if len(rx.got) == proxy.stats()[direction].get("out", 0):
                return proxy.stats()[direction]
        time.sleep(0.02)
    raise AssertionError(f"proxy never settled: {proxy.stats()}, received {len(rx.got)}")


def _within(count, n, p, sigmas=5.0):
    return abs(count - n * p) <= sigmas * math.sqrt(n * p * (1 - p)) + 1


def test_loss_duplicates_delay_statistics_match_the_configuration_and_the_receiver():
    n, cfg = 4000, FaultConfig(loss=0.1, duplicate=0.05, delay_s=0.002, jitter_s=0.002)
    rx = Receiver()
    proxy = FaultProxy(rx.addr, to_server=cfg, seed=7).start()
    try:
        sent = _send_numbered(proxy, n)
        st = _settle(proxy, rx)
    finally:
        proxy.close()
        rx.close()
    assert st["in"] == n
    assert _within(st["lost"], n, cfg.loss)
    assert _within(st["duplicated"], n - st["lost"], cfg.duplicate)
    assert st["out"] == n - st["lost"] + st["duplicated"] == len(rx.got)
    seqs = [struct.unpack_from("<I", d)[0] for d, _ in rx.got]
    assert len(set(seqs)) == n - st["lost"]  # the proxy's own count of what it dropped is the truth
    assert len(seqs) - len(set(seqs)) == st["duplicated"]
    assert st["delayed"] == st["out"]
    first_rx = {}
    for (d, t) in rx.got:
        first_rx.setdefault(struct.unpack_from("<I", d)[0], t)
    assert min(first_rx[i] - sent[i] for i in first_rx) >= cfg.delay_s - 1e-4  # never earlier than the delay


def test_reordering_swaps_a_held_datagram_behind_the_next_one():
    n, cfg = 3000, FaultConfig(reorder=0.05)
    rx = Receiver()
    proxy = FaultProxy(rx.addr, to_server=cfg, seed=3).start()
    try:
        _send_numbered(proxy, n)
        st = _settle(proxy, rx)
    finally:
        proxy.close()
        rx.close()
    seqs = [struct.unpack_from("<I", d)[0] for d, _ in rx.got]
    assert sorted(seqs) == list(range(n))  # nothing lost, nothing doubled
    late, top = 0, -1
    for s in seqs:
        late += s < top
        top = max(top, s)
    assert _within(st["reordered"], n, cfg.reorder) and st["reordered"] > 0
    assert late == st["reordered"]


def test_stalls_drop_everything_for_0_2_to_2_s_each():
    cfg = FaultConfig(stall_rate_hz=3.0, stall_s=(0.2, 0.4))
    rx = Receiver()
    proxy = FaultProxy(rx.addr, to_server=cfg, seed=5).start()  # first stall after 0.14 s
    try:
        sent = _send_numbered(proxy, 3000, burst=10, pause_s=0.004)  # about 1.2 s of traffic
        st = _settle(proxy, rx)
    finally:
        proxy.close()
        rx.close()
    assert st["stalls"] >= 1 and st["stalled"] > 0
    assert 200 * st["stalls"] <= st["stall_ms"] <= 400 * st["stalls"]
    assert st["in"] - st["stalled"] == st["out"] == len(rx.got)
    seqs = sorted(struct.unpack_from("<I", d)[0] for d, _ in rx.got)
    gaps = [b - a - 1 for a, b in zip(seqs, seqs[1:]) if b - a > 1]
    assert sum(gaps) + (seqs[0]) + (len(sent) - 1 - seqs[-1]) == st["stalled"]
    assert gaps and max(gaps) >= 20  # a stall is a run of drops, not scattered loss


def test_manual_stall():
    rx = Receiver()
    proxy = FaultProxy(rx.addr).start()
    try:
        proxy.stall("to_server", 30.0)
        _send_numbered(proxy, 50)
        time.sleep(0.1)
        st = proxy.stats()["to_server"]
    finally:
        proxy.close()
        rx.close()
    assert st["stalled"] == 50 and not rx.got and st["stalls"] == 1


def test_clear_ends_a_stall_and_the_faults():
    rx = Receiver()
    proxy = FaultProxy(rx.addr, to_server=FaultConfig(loss=0.3)).start()
    try:
        proxy.stall("to_server", 30.0)
        proxy.drop_type("to_server", 0, 30.0)
        proxy.clear("to_server")
        _send_numbered(proxy, 200)
        st = _settle(proxy, rx)
    finally:
        proxy.close()
        rx.close()
    assert st["out"] == 200 == len(rx.got) and not st.get("lost") and not st.get("stalled")


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _frames():
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=51)
    hb = enc.heartbeat_encode(2, 0, 0, 0, 4).pack(enc)
    gps = enc.hil_gps_encode(1000, 3, 473977420, 85455940, 488000, 30, 40, 0, 0, 0, 0, 0, 10, 0, 0).pack(enc)
    return hb, gps


def _types(datagrams):
    p = mav.MAVLink(None)
    return [m.get_type() for d in datagrams for m in p.parse_buffer(d) or []]


def test_type_filter_drops_gps_for_its_window_and_keeps_other_frames():
    hb, gps = _frames()
    assert [i for i, _ in split_frames(hb + gps)] == [0, mav.MAVLINK_MSG_ID_HIL_GPS]
    clock = FakeClock()
    rx = Receiver()
    drop = TypeDrop.parse("HIL_GPS:1:5")  # from 1 s to 6 s after the start
    proxy = FaultProxy(rx.addr, to_server=FaultConfig(type_drops=(drop,)), clock=clock).start()
    try:
        def burst():
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for d in (hb, gps, hb + gps):
                    s.sendto(d, proxy.address)
            time.sleep(0.2)
            got = [d for d, _ in rx.got]
            rx.got.clear()
            return _types(got)

        before = burst()
        clock.t = 3.0
        during = burst()
        clock.t = 7.0
        after = burst()
        # a manual dropout from now for 1 s
        proxy.drop_type("to_server", mav.MAVLINK_MSG_ID_HIL_GPS, 1.0)
        manual = burst()
        st = proxy.stats()["to_server"]
    finally:
        proxy.close()
        rx.close()
    assert before.count("HIL_GPS") == 2 and after.count("HIL_GPS") == 2
    assert during == ["HEARTBEAT", "HEARTBEAT"] and manual == ["HEARTBEAT", "HEARTBEAT"]
    assert st[f"filtered:{mav.MAVLINK_MSG_ID_HIL_GPS}"] == 4 and st["filtered_datagrams"] == 2


def test_both_directions_replies_reach_the_last_client():
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(1.0)
    proxy = FaultProxy(server.getsockname(), to_client=FaultConfig(duplicate=1.0)).start()
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
            client.settimeout(1.0)
            client.sendto(b"ping", proxy.address)
            data, via = server.recvfrom(100)
            server.sendto(b"pong", via)
            replies = [client.recvfrom(100)[0] for _ in range(2)]
        st = proxy.stats()
    finally:
        proxy.close()
        server.close()
    assert data == b"ping" and replies == [b"pong", b"pong"]
    assert st["to_client"]["duplicated"] == 1 and st["to_server"]["out"] == 1


@pytest.mark.parametrize("kw,why", [({"loss": 0.5}, "loss"), ({"stall_s": (0.0, 1.0)}, "stall_s"),
                                    ({"delay_s": math.inf}, "delay_s"), ({"reorder": -0.1}, "reorder")])
def test_config_refuses_bad_values(kw, why):
    with pytest.raises(ValueError, match=why):
        FaultConfig(**kw)


def test_loopback_only_and_bad_drop_spec():
    with pytest.raises(ValueError, match="loopback"):
        FaultProxy(("10.0.0.1", 14560))
    with pytest.raises(ValueError, match="NAME:START_S:DURATION_S"):
        TypeDrop.parse("NO_SUCH_MESSAGE:1:2")


def test_cli_runs_for_its_duration_and_prints_counters(capsys):
    rc = main(["--upstream", "127.0.0.1:9", "--loss", "0.2", "--duration", "0.2", "--seed", "1"])
    out = capsys.readouterr()
    assert rc == 0 and set(json.loads(out.out)) == {"to_server", "to_client"} and "listening on" in out.err
    assert main(["--upstream", "127.0.0.1:9", "--loss", "0.9", "--duration", "0.1"]) == 2


def test_soak_flies_a_short_lockstep_run_through_the_proxy():
    """tools/soak.py, run as a script, on the service's public factories (the 10-minute run is for the report)."""
    repo = Path(__file__).resolve().parents[2]
    proc = subprocess.run([sys.executable, "tools/soak.py", "--minutes", "0.05"], cwd=repo, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = json.loads(proc.stdout)
    assert out["crashes"] == 0 and out["minutes_simulated"] >= 0.05 - 1e-6
    assert out["max_position_error_m"] < 0.5
