"""In-process vehicle for GCS-client tests: GcsFace + Commander + the one quadcopter model,
closed with the nominal gain, integrated in a thread in (scaled) real time.

Per step (``rate_hz`` of simulated time): poll the face, run the land detector (on the true state
and what the previous step sent, as the control loop does), update the commander, answer, announce,
publish telemetry of the true state (a perfect estimator), then integrate
    s_dot = f(s, clip(hover + M^-1 K (s - reference)))   (motors off while disarmed or idle on the ground)
with RK4. ``QuadModel.closed_loop`` evaluates f at its argument, i.e. the error state; the
harness needs f at the true state with the error in the feedback, hence f + nominal_thrusts.
The ground is z = 0: below it the vehicle sits level and still.
"""
from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np

from rossgc_mav.flight.commander import Commander, CommanderConfig, CommanderInputs, CommanderOutput
from rossgc_mav.flight.land_detector import LandDetector, LandDetectorConfig, LandInputs
from rossgc_mav.core.frames import wrap_pi
from rossgc_mav.gcs.face import GcsFace
from rossgc_mav.gcs.telemetry import Telemetry
from rossgc_mav.core.model import QuadModel, nominal_gain


def free_udp_port() -> int:
    """A loopback UDP port nobody is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Harness:
    def __init__(self, vehicle, targets, rate_hz: float = 250.0, time_scale: float = 1.0,
                 estimator_healthy: bool = True, certificate_ok: bool = True,
                 config: CommanderConfig | None = None):
        self.model = QuadModel.from_vehicle(vehicle)
        self.K = nominal_gain(vehicle)
        self.u_min, self.u_max = vehicle.min_thrust_N, vehicle.max_thrust_N
        self.face = GcsFace(targets=targets)
        self.commander = Commander(config)
        self.land = LandDetector(LandDetectorConfig(float(self.model.hover_thrust.sum())))
        self._sent = (math.nan, math.nan)  # collective thrust [N] and reference vz [m/s] of the last step
        self.dt, self.time_scale = 1.0 / rate_hz, time_scale
        self.estimator_healthy, self.certificate_ok = estimator_healthy, certificate_ok
        self._s = np.zeros(12)
        self._t = 0.0
        self._out: CommanderOutput | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs-harness", daemon=True)
        self.error: BaseException | None = None
        self.commands: list = []  # every command the face decoded, in order

    # --- test API -----------------------------------------------------------------------------------
    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=5)
        self.face.close()

    def snapshot(self) -> tuple[float, np.ndarray, CommanderOutput | None]:
        """(simulated time [s], true state (12,), last commander output)."""
        with self._lock:
            return self._t, self._s.copy(), self._out

    def wait_for(self, predicate, timeout_s: float, what: str):
        """Poll ``predicate(t, state, out)`` until true; AssertionError naming ``what`` on timeout."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.error is not None:
                raise AssertionError(f"harness loop died: {self.error!r}")
            t, s, out = self.snapshot()
            if out is not None and predicate(t, s, out):
                return t, s, out
            time.sleep(0.02)
        t, s, out = self.snapshot()
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; t={t:.1f} z={s[2]:.2f} "
                             f"mode={out.mode if out else None} armed={out.armed if out else None}")

    # --- loop -----------------------------------------------------------------------------------------
    def _run(self):
        try:
            next_wall = time.monotonic()
            while not self._stop.is_set():
                self._step()
                next_wall += self.dt / self.time_scale
                lag = next_wall - time.monotonic()
                if lag > 0:
                    time.sleep(lag)
                elif lag < -0.2:  # fell far behind (a slow CI box): do not try to catch up
                    next_wall = time.monotonic()
        except BaseException as e:  # surfaced by wait_for
            self.error = e
            raise

    def _step(self):
        cmds = self.face.poll()
        self.commands.extend(cmds)
        s = self._s
        landing = self.land.update(self._t, LandInputs(s, *self._sent, self._out is not None and self._out.armed))
        out = self.commander.update(self._t, CommanderInputs(s, self.estimator_healthy, self.certificate_ok, cmds,
                                                             landing=landing))
        self.face.answer(out.verdicts)
        for text in out.events:
            self.face.announce(text)
        healthy = self.estimator_healthy and (out.armed or out.estimate_converged)
        self.face.publish(Telemetry.from_commander(out, s, healthy, self.certificate_ok))
        motors = out if out.armed and not landing.idle else None
        self._sent = (float(self._thrusts(s, motors).sum()), float(out.reference[8]))
        s_next = self._integrate(s, motors)
        with self._lock:
            self._s, self._t, self._out = s_next, self._t + self.dt, out

    def _thrusts(self, s, out):
        if out is None:
            return np.zeros(4)
        e = s - out.reference
        e[5] = wrap_pi(e[5])
        return np.clip(self.model.nominal_thrusts(e, self.K), self.u_min, self.u_max)

    def _integrate(self, s, out):
        h = self.dt

        def f(x):
            return self.model.f(x, self._thrusts(x, out))
        k1 = f(s)
        k2 = f(s + h / 2 * k1)
        k3 = f(s + h / 2 * k2)
        k4 = f(s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if s[2] <= 0.0:  # on the ground: level, still, yaw kept
            s = np.concatenate([[s[0], s[1], 0.0, 0.0, 0.0, s[5]], np.zeros(6)])
        return s
