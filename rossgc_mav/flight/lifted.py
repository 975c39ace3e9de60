"""The lifted state a schema-2 (sampled-data) certificate's V is a function of, rebuilt from what
the service itself sent: z = [s; T - T_hover; u_(k-1) .. u_(k-d); iota] (see
rossgc_mav/artifacts/sampled_certificate.py). The rotor thrusts T are not measured: they follow
the certificate's own model of the loop (the command held from d periods after its state, a
first-order lag of the certificate's time constant), exact when the plant is the certified one.
Pure numpy; time comes in as control steps.
"""
from __future__ import annotations

import collections
import math

import numpy as np

from rossgc_mav.artifacts.sampled_certificate import SampledCertificate

__all__ = ["LiftedState"]


class LiftedState:
    """Delay line and predicted rotor thrusts of the loop as the certificate models it."""

    def __init__(self, certificate: SampledCertificate, hover_thrust_N: np.ndarray):
        t = certificate.timing
        self.d = int(t["delay_periods"])
        self._keep = math.exp(-float(t["period_s"]) / float(t["motor_tau_s"]))
        self._hover = np.asarray(hover_thrust_N, dtype=float)
        self._with_iota = certificate.integral_gain is not None
        self.T = np.zeros(len(self._hover))  # predicted rotor thrust deviation [N]
        self._queue = collections.deque([np.zeros(len(self._hover))] * self.d)  # u_(k-1) first

    def z(self, s: np.ndarray, iota: np.ndarray) -> np.ndarray:
        """The lifted state at this step, for the deviation s (12,) and the integrator iota (4,)."""
        parts = [np.asarray(s, dtype=float), self.T, *self._queue]
        if self._with_iota:
            parts.append(np.asarray(iota, dtype=float))
        return np.concatenate(parts)

    def rest(self, iota: np.ndarray) -> np.ndarray:
        """The lifted state after s: [T - T_hover; u_(k-1) .. u_(k-d); iota] (what a reference cannot move)."""
        return self.z(np.zeros(0), iota)

    def sent(self, thrust_N: np.ndarray) -> None:
        """This step's command (rotor thrusts [N], as sent) enters the delay line; the thrusts move
        one period towards the command held now (the one sent d periods ago)."""
        u = np.asarray(thrust_N, dtype=float) - self._hover
        held = self._queue[-1] if self.d else u
        self.T = held + (self.T - held) * self._keep
        if self.d:
            self._queue.pop()
            self._queue.appendleft(u)
