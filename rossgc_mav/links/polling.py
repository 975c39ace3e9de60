"""Waiting for a socket with an optional busy-poll window.

In lockstep the simulator and the autopilot hand every sensor period to each other. A process
that sleeps in select() between two hand-offs costs the other side a wake-up of the idle CPU
(measured here: ~70-100 us per hand-off on a VM, against ~5 us while polling), so a peer in
*another process* may poll for ``spin_s`` first. Never spin against a peer that is a thread of
the same process: the poller would hold the GIL that the peer needs.
"""
from __future__ import annotations

import os
import select
import time

__all__ = ["default_spin_s", "wait_readable"]


def default_spin_s(lockstep: bool, spin_us: float | None = None) -> float:
    """Busy-poll window [s] for a lockstep peer in another process: spin_us if given, else 2 ms
    where this process may use two or more CPUs (none on one CPU: the peer needs it)."""
    if spin_us is not None:
        return max(0.0, spin_us * 1e-6)
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)  # macOS
    return 2e-3 if lockstep and cpus >= 2 else 0.0


def wait_readable(socks: list, timeout_s: float, spin_s: float = 0.0) -> list:
    """The sockets (or fds) of ``socks`` that are readable, waiting up to timeout_s [s]: polled
    without sleeping for the first min(spin_s, timeout_s), then select(). [] on timeout or when
    a socket was closed under us."""
    try:
        if spin_s > 0.0 and timeout_s > 0.0:
            end = time.perf_counter() + min(spin_s, timeout_s)
            while True:
                ready, _, _ = select.select(socks, [], [], 0.0)
                if ready:
                    return ready
                now = time.perf_counter()
                if now >= end:
                    break
            timeout_s -= min(spin_s, timeout_s)
        ready, _, _ = select.select(socks, [], [], max(0.0, timeout_s))
        return ready
    except (OSError, ValueError):
        return []
