"""A fault-injecting UDP proxy for loopback links (e.g. between the service and the SITL):
packet loss, duplicates, reordering, delay with jitter, stalls (nothing passes for 0.2-2 s) and
a "drop message type X" filter (HIL_GPS for 5 s = a GPS dropout), from a seeded RNG, with
counters of everything it injected.

    service (client) --> [listen port] FaultProxy [own port] --> simulator (server, upstream)
                     <--                                      <--

The client is whoever last sent to the listen port; replies from upstream go back to it.
Faults are set per direction: ``to_server`` (client -> upstream) and ``to_client``.

    python -m sim.fault_proxy --upstream 127.0.0.1:14560 --listen 14561 --loss 0.1 \\
        --duplicate 0.02 --reorder 0.02 --delay-ms 2 --jitter-ms 3 --stall-rate 0.05 \\
        --drop-type HIL_GPS:10:5 --seed 1 --duration 60 [--direction both|to-server|to-client]

Loopback addresses only. Every loop is bounded (datagrams per wake-up, queue length) and the
proxy stops by itself after ``max_duration_s`` (the CLI's --duration).
"""
from __future__ import annotations

import argparse
import collections
import heapq
import json
import math
import random
import select
import socket
import sys
import threading
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mav

__all__ = ["FaultConfig", "FaultProxy", "TypeDrop", "split_frames", "DIRECTIONS", "main"]

DIRECTIONS = ("to_server", "to_client")
MAX_LOSS = 0.3
STALL_RANGE_S = (0.2, 2.0)
_MAX_READS = 256  # datagrams per socket per wake-up
_MAX_QUEUED = 10000  # delayed datagrams in flight (beyond: dropped, counted "overflow")
_REORDER_HOLD_S = 0.05  # a held-back datagram goes out by itself after this long


@dataclass(frozen=True)
class TypeDrop:
    """Drop every MAVLink message of ``msg_id`` from start_s for duration_s [s, proxy clock since start]."""

    msg_id: int
    start_s: float
    duration_s: float

    @classmethod
    def parse(cls, text: str) -> "TypeDrop":
        """``NAME_OR_ID:START_S:DURATION_S``, e.g. ``HIL_GPS:10:5``."""
        try:
            name, start, dur = text.split(":")
            msg_id = int(name) if name.isdigit() else getattr(mav, f"MAVLINK_MSG_ID_{name.upper()}")
            return cls(msg_id, float(start), float(dur))
        except (ValueError, AttributeError):
            raise ValueError(f"--drop-type: expected NAME:START_S:DURATION_S (e.g. HIL_GPS:10:5), found {text!r}") \
                from None


@dataclass(frozen=True)
class FaultConfig:
    """Faults of one direction. Probabilities are per datagram."""

    loss: float = 0.0  # dropped [0, MAX_LOSS]
    duplicate: float = 0.0  # sent twice
    reorder: float = 0.0  # held back and sent after the next datagram
    delay_s: float = 0.0  # added latency [s]
    jitter_s: float = 0.0  # + uniform [0, jitter_s] [s]
    stall_rate_hz: float = 0.0  # stalls start as a Poisson process of this rate [1/s]
    stall_s: tuple[float, float] = STALL_RANGE_S  # stall duration, uniform in this range [s]
    type_drops: tuple[TypeDrop, ...] = ()

    def __post_init__(self):
        if not 0.0 <= self.loss <= MAX_LOSS:
            raise ValueError(f"FaultConfig.loss must lie in [0, {MAX_LOSS}], found {self.loss}")
        for name in ("duplicate", "reorder"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"FaultConfig.{name} must lie in [0, 1], found {getattr(self, name)}")
        for name in ("delay_s", "jitter_s", "stall_rate_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"FaultConfig.{name} must be a finite number >= 0, found {v}")
        lo, hi = self.stall_s
        if not 0 < lo <= hi <= 60:
            raise ValueError(f"FaultConfig.stall_s must be 0 < low <= high <= 60 s, found {self.stall_s}")


def split_frames(data: bytes) -> list[tuple[int, bytes]] | None:
    """(message id, frame bytes) of each MAVLink v1/v2 frame in a datagram, by the header
    lengths (no CRC check); None when the datagram is not a clean run of frames."""
    out, i, n = [], 0, len(data)
    while i < n:
        if data[i] == 0xFD and i + 10 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        elif data[i] == 0xFE and i + 6 <= n:
            size, msg_id = 8 + data[i + 1], data[i + 5]
        else:
            return None
        if i + size > n:
            return None
        out.append((msg_id, data[i:i + size]))
        i += size
    return out


@dataclass
class _Direction:
    config: FaultConfig
    rng: random.Random
    counters: collections.Counter = field(default_factory=collections.Counter)
    stall_until: float = -math.inf
    next_stall: float = math.inf
    held: tuple[bytes, float, int] | None = None  # (datagram, held since, copies)
    manual_drops: list[tuple[int, float]] = field(default_factory=list)  # (msg_id, until)


def _loopback(addr: tuple[str, int], what: str) -> tuple[str, int]:
    host, port = addr
    if not str(host).startswith("127."):
        raise ValueError(f"{what}: loopback addresses only (127.x.x.x), found {host}")
    return str(host), int(port)


class FaultProxy:
    """The proxy. ``start()`` runs it in a thread (or call ``run()``), ``stop()`` ends it;
    ``stats()`` gives the counters per direction. Faults can be changed while it runs
    (``set_faults``, ``stall``, ``drop_type``)."""

    def __init__(self, upstream: tuple[str, int], listen: tuple[str, int] = ("127.0.0.1", 0), *,
                 to_server: FaultConfig = FaultConfig(), to_client: FaultConfig = FaultConfig(), seed: int = 0,
                 clock=time.monotonic, max_duration_s: float = 3600.0):
        self.upstream = _loopback(upstream, "upstream")
        self._client_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._client_sock.bind(_loopback(listen, "listen"))
        self._server_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._server_sock.bind(("127.0.0.1", 0))
        for s in (self._client_sock, self._server_sock):
            s.setblocking(False)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.address = self._client_sock.getsockname()
        self.client: tuple[str, int] | None = None
        self._clock = clock
        self.max_duration_s = max_duration_s
        rngs = [random.Random(s) for s in random.Random(seed).sample(range(1 << 30), 2)]
        self._dir = {"to_server": _Direction(to_server, rngs[0]), "to_client": _Direction(to_client, rngs[1])}
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._seq = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0: float | None = None
        self.error: BaseException | None = None

    # --- control --------------------------------------------------------------------------------
    def start(self) -> "FaultProxy":
        self._stop.clear()
        self._thread = threading.Thread(target=self._run_logged, name="fault-proxy", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
            self._thread = None

    def close(self) -> None:
        self.stop()
        self._client_sock.close()
        self._server_sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def set_faults(self, direction: str, config: FaultConfig) -> None:
        """Replace one direction's faults (the stall schedule restarts)."""
        with self._lock:
            d = self._dir[direction]
            d.config = config
            d.next_stall = self._next_stall(d, self._clock())

    def clear(self, direction: str) -> None:
        """No faults in one direction from now: default config, no stall, no dropped types."""
        self.set_faults(direction, FaultConfig())
        with self._lock:
            d = self._dir[direction]
            d.stall_until, d.manual_drops = -math.inf, []

    def stall(self, direction: str, duration_s: float) -> None:
        """Stall one direction from now for duration_s [s]."""
        with self._lock:
            d = self._dir[direction]
            d.stall_until = max(d.stall_until, self._clock() + duration_s)
            d.counters["stalls"] += 1
            d.counters["stall_ms"] += round(1000 * duration_s)

    def drop_type(self, direction: str, msg_id: int, duration_s: float) -> None:
        """Drop message ``msg_id`` in one direction from now for duration_s [s]."""
        with self._lock:
            self._dir[direction].manual_drops.append((msg_id, self._clock() + duration_s))

    def stats(self) -> dict[str, dict[str, int]]:
        """Counters per direction: in, out (datagrams sent on), lost, duplicated, reordered,
        delayed, stalled (dropped inside a stall), stalls, stall_ms, filtered:<msg id> (messages),
        filtered_datagrams, overflow."""
        with self._lock:
            return {k: dict(d.counters) for k, d in self._dir.items()}

    # --- loop -------------------------------------------------------------------------------------
    def _run_logged(self) -> None:
        try:
            self.run()
        except BaseException as e:  # kept for the owner of the thread
            self.error = e

    def run(self, duration_s: float | None = None) -> None:
        """Forward until stop(), duration_s or max_duration_s [s] have passed."""
        now = self._clock()
        self._t0 = now
        end = now + min(self.max_duration_s, math.inf if duration_s is None else duration_s)
        with self._lock:
            for d in self._dir.values():
                d.next_stall = self._next_stall(d, now)
        while not self._stop.is_set() and now < end:
            wait = 0.01
            if self._queue:
                wait = min(wait, max(0.0, self._queue[0][0] - now))
            try:
                ready, _, _ = select.select([self._client_sock, self._server_sock], [], [], wait)
            except (OSError, ValueError):  # closed under us
                return
            now = self._clock()
            with self._lock:
                for sock, direction in ((self._client_sock, "to_server"), (self._server_sock, "to_client")):
                    if sock in ready:
                        self._read(sock, direction)
                self._release_held(now)
                self._flush(now)

    def _read(self, sock, direction: str) -> None:
        for _ in range(_MAX_READS):
            try:
                data, src = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP unreachable from a vanished peer
                self._dir[direction].counters["socket_error"] += 1
                continue
            if direction == "to_server":
                self.client = src
            elif src != self.upstream:
                self._dir[direction].counters["foreign"] += 1
                continue
            self._inject(direction, data, self._clock())  # its own arrival time: the delay counts from it

    def _inject(self, direction: str, data: bytes, now: float) -> None:
        d = self._dir[direction]
        c, rng, n = d.config, d.rng, d.counters
        n["in"] += 1
        if now >= d.next_stall:
            d.stall_until = now + rng.uniform(*c.stall_s)
            n["stalls"] += 1
            n["stall_ms"] += round(1000 * (d.stall_until - now))
            d.next_stall = d.stall_until + rng.expovariate(c.stall_rate_hz) if c.stall_rate_hz > 0 else math.inf
        if now < d.stall_until:
            n["stalled"] += 1
            return
        data = self._filter(d, data, now)
        if data is None:
            return
        if rng.random() < c.loss:
            n["lost"] += 1
            return
        copies = 2 if rng.random() < c.duplicate else 1
        n["duplicated"] += copies - 1
        if d.held is None and rng.random() < c.reorder:
            d.held = (data, now, copies)
            return
        for _ in range(copies):
            self._enqueue(direction, data, now)
        if d.held is not None:  # the held one goes out after this later datagram
            n["reordered"] += 1
            self._release(direction, d, now)

    def _filter(self, d: _Direction, data: bytes, now: float) -> bytes | None:
        since = now - (self._t0 if self._t0 is not None else now)
        d.manual_drops = [(m, until) for m, until in d.manual_drops if now < until]
        ids = {t.msg_id for t in d.config.type_drops if t.start_s <= since < t.start_s + t.duration_s}
        ids |= {m for m, _ in d.manual_drops}
        if not ids:
            return data
        frames = split_frames(data)
        if frames is None:
            return data  # not clean MAVLink: not ours to judge
        kept = [f for msg_id, f in frames if msg_id not in ids]
        for msg_id, _ in frames:
            if msg_id in ids:
                d.counters[f"filtered:{msg_id}"] += 1
        if len(kept) == len(frames):
            return data
        if not kept:
            d.counters["filtered_datagrams"] += 1
            return None
        return b"".join(kept)

    def _enqueue(self, direction: str, data: bytes, now: float) -> None:
        c = self._dir[direction].config
        delay = c.delay_s + (self._dir[direction].rng.uniform(0.0, c.jitter_s) if c.jitter_s > 0 else 0.0)
        if delay > 0:
            self._dir[direction].counters["delayed"] += 1
        if len(self._queue) >= _MAX_QUEUED:
            self._dir[direction].counters["overflow"] += 1
            return
        self._seq += 1
        heapq.heappush(self._queue, (now + delay, self._seq, direction, data))

    def _release_held(self, now: float) -> None:
        for direction, d in self._dir.items():
            if d.held is not None and now - d.held[1] >= _REORDER_HOLD_S:
                d.counters["held_released"] += 1
                self._release(direction, d, now)

    def _release(self, direction: str, d: _Direction, now: float) -> None:
        data, _, copies = d.held
        d.held = None
        for _ in range(copies):
            self._enqueue(direction, data, now)

    def _flush(self, now: float) -> None:
        while self._queue and self._queue[0][0] <= now:
            _, _, direction, data = heapq.heappop(self._queue)
            if direction == "to_server":
                sock, dest = self._server_sock, self.upstream
            else:
                sock, dest = self._client_sock, self.client
            if dest is None:
                self._dir[direction].counters["no_client"] += 1
                continue
            try:
                sock.sendto(data, dest)
                self._dir[direction].counters["out"] += 1
            except OSError:
                self._dir[direction].counters["send_error"] += 1

    @staticmethod
    def _next_stall(d: _Direction, now: float) -> float:
        r = d.config.stall_rate_hz
        return now + d.rng.expovariate(r) if r > 0 else math.inf


# --- CLI ------------------------------------------------------------------------------------------
def _addr(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return (host or "127.0.0.1", int(port))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.fault_proxy", description=__doc__.split("\n\n")[0])
    p.add_argument("--upstream", required=True, help="HOST:PORT of the server (e.g. the SITL, 127.0.0.1:14560)")
    p.add_argument("--listen", default="127.0.0.1:0", help="[HOST:]PORT the client sends to (default: a free port)")
    p.add_argument("--direction", choices=("both", "to-server", "to-client"), default="both")
    p.add_argument("--loss", type=float, default=0.0, help=f"drop probability, 0..{MAX_LOSS}")
    p.add_argument("--duplicate", type=float, default=0.0)
    p.add_argument("--reorder", type=float, default=0.0)
    p.add_argument("--delay-ms", type=float, default=0.0)
    p.add_argument("--jitter-ms", type=float, default=0.0)
    p.add_argument("--stall-rate", type=float, default=0.0, help="stalls per second (each 0.2-2 s)")
    p.add_argument("--drop-type", action="append", default=[], metavar="NAME:START_S:DURATION_S")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=60.0, help="stop after this many seconds (default 60)")
    args = p.parse_args(argv)
    try:
        cfg = FaultConfig(loss=args.loss, duplicate=args.duplicate, reorder=args.reorder, delay_s=args.delay_ms / 1e3,
                          jitter_s=args.jitter_ms / 1e3, stall_rate_hz=args.stall_rate,
                          type_drops=tuple(TypeDrop.parse(t) for t in args.drop_type))
        listen = _addr(args.listen) if ":" in args.listen else ("127.0.0.1", int(args.listen))
        sides = {"both": DIRECTIONS, "to-server": ("to_server",), "to-client": ("to_client",)}[args.direction]
        proxy = FaultProxy(_addr(args.upstream), listen, seed=args.seed, max_duration_s=args.duration,
                           **{d: (cfg if d in sides else FaultConfig()) for d in DIRECTIONS})
    except (ValueError, OSError) as e:
        print(f"fault_proxy: {e}", file=sys.stderr)
        return 2
    print(f"fault_proxy: listening on {proxy.address[0]}:{proxy.address[1]} -> {proxy.upstream[0]}:{proxy.upstream[1]}"
          f" for {args.duration:g} s", file=sys.stderr)
    try:
        proxy.run()
    except KeyboardInterrupt:
        pass
    finally:
        proxy.close()
    print(json.dumps(proxy.stats(), indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
