"""The certificate monitor: engage the NN only inside the certified invariant set.

Theorem 1 of the paper holds on {V(s) = s^T P s <= c}: there the loop with u_NN is certified.
The monitor decides, each control step, from V of the current deviation and the estimator's
health flag:

    NN engaged  -> PD only   when V > c (left the certified set), V is not finite, or the
                             estimate is unhealthy (V of a bad estimate certifies nothing);
    PD only     -> NN engaged when V <= reengage_fraction * c and the estimate is healthy
                             (hysteresis: no chattering on the boundary).

Without a policy the monitor stays in PD_ONLY. Every transition is an event (text + MAVLink
severity) for the log and STATUSTEXT. Pure: time comes in as an argument.
"""
from __future__ import annotations

import math
from rossgc_mav.flight.messages import MonitorDecision

__all__ = ["Mode", "Monitor", "REENGAGE_FRACTION", "SEVERITY_WARNING", "SEVERITY_INFO"]

REENGAGE_FRACTION = 0.8  # re-engage the NN below 0.8 c
SEVERITY_WARNING = 4  # MAV_SEVERITY_WARNING
SEVERITY_INFO = 6  # MAV_SEVERITY_INFO


class Mode:
    """Monitor modes (strings, so they log as they read)."""

    NN = "PD+NN"  # certified NN engaged
    FALLBACK = "PD-only"  # NN available but switched off
    PD_ONLY = "PD (no policy)"  # no policy loaded


class Monitor:
    """Hysteresis switch between PD+NN and PD-only on V(s) against the certificate level c."""

    def __init__(self, level: float, nn_available: bool, reengage_fraction: float = REENGAGE_FRACTION):
        if not (level > 0 and math.isfinite(level)):
            raise ValueError(f"certificate level c must be a finite number > 0, found {level}")
        if not 0 < reengage_fraction <= 1:
            raise ValueError(f"reengage_fraction must lie in (0, 1], found {reengage_fraction}")
        self.level = float(level)
        self.reengage_fraction = float(reengage_fraction)
        self.nn_available = bool(nn_available)
        # start disengaged: the first step must show V <= fraction * c with a healthy estimate
        self.mode = Mode.FALLBACK if nn_available else Mode.PD_ONLY
        self.fallbacks = 0  # NN -> PD transitions
        self.engagements = 0  # PD -> NN transitions

    def update(self, t_s: float, V: float, healthy: bool) -> MonitorDecision:
        """Decision for the step at t_s [s] with V = V(s) and the estimator's health flag."""
        V = float(V)
        r = V / self.level
        event, sev = None, SEVERITY_INFO
        if self.mode == Mode.NN:
            reason = None
            if not healthy:
                reason = "estimate unhealthy"
            elif not math.isfinite(V):
                reason = "V not finite"
            elif V > self.level:
                reason = "outside the certified set"
            if reason:
                self.mode = Mode.FALLBACK
                self.fallbacks += 1
                event, sev = f"NN disengaged at t={t_s:.3f} s: {reason} (V/c={r:.3g}); PD only", SEVERITY_WARNING
        elif self.mode == Mode.FALLBACK:
            if healthy and math.isfinite(V) and V <= self.reengage_fraction * self.level:
                self.mode = Mode.NN
                self.engagements += 1
                event = f"NN engaged at t={t_s:.3f} s: V/c={r:.3g} <= {self.reengage_fraction:g}"
        return MonitorDecision(t_s=float(t_s), use_nn=self.mode == Mode.NN, mode=self.mode, V=V, level=self.level,
                               V_over_c=r, event=event, severity=sev)
