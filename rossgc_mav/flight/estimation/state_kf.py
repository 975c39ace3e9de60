"""The state filter of the service (source "state"): a linear KF on full or partial state messages
(HIL_STATE_QUATERNION / ODOMETRY: all 12; ATTITUDE or LOCAL_POSITION_NED: 6) with a
constant-velocity / constant-rate model, in the paper order and frame.

A message stamped before the filter time is moved forward by its lag (constant velocity); after a
clock reset the filter starts over.

Checked against GPS: a simulator's state message can be wrong where its sensors are right (jMAVSim's
HIL_STATE_QUATERNION carries its local NED z in ``alt``, while HIL_GPS gives AMSL). Every message's
position and velocity are compared with the newest GPS fix (measured ``gps_delay_s`` before its
stamp, carried to the message time by its velocity): normalised squared difference against
chi-square 99.9 %, with the variances of both plus what acceleration (``accel_std_m_s2``) and a GPS
time error of up to 0.25 s beyond the delay can explain. A message that disagrees is not fused
(``counters.rejected``); ``limits.max_rejections`` of them in a row make the estimate unhealthy,
with the component and the difference as the reason. Once a barometer reading (HIL_SENSOR) or a fix
has arrived, GPS is taken as coming (a PX4-protocol simulator sends both), and the estimate stays
unhealthy until a message has agreed with a fix; a peer with neither (ArduPilot JSON) is not checked.

``healthy`` (common.HealthLimits): checked (as above), state message age <= 0.2 s, position std
<= 1 m, velocity std <= 0.5 m/s, attitude std <= 0.1 rad.
"""
from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter

from rossgc_mav.core.frames import wrap_pi
from rossgc_mav.core.vehicle import N_STATE
from rossgc_mav.flight.estimation.common import CHI2_999, MAX_GAP_S, Counters, HealthLimits
from rossgc_mav.flight.messages import Estimate, GpsMeasurement, ImuMeasurement, StateMeasurement

__all__ = ["StateKf"]

_GPS_TIME_SLACK_S = 0.25  # GPS time error the check tolerates beyond the configured delay [s]
_GPS_VEL_STD_M_S = 0.1  # GPS velocity std (HIL_GPS carries none) [m/s]
_CHECKED = ("x", "y", "z", "vx", "vy", "vz")  # state components compared with GPS (index 0-2, 6-8)


class StateKf:
    """Linear KF on state messages: constant velocity / constant body rate, 12 states.

    Parameters
    ----------
    limits : health limits (``max_rejections``: messages in a row that disagree with GPS).
    accel_std_m_s2, ang_accel_std_rad_s2 : process noise [m/s^2, rad/s^2] (white acceleration).
    gps_delay_s : how long before its time stamp a GPS fix was measured [s].
    """

    def __init__(self, *, limits: HealthLimits = HealthLimits(), accel_std_m_s2: float = 2.0,
                 ang_accel_std_rad_s2: float = 5.0, gps_delay_s: float = 0.0):
        self.limits = limits
        self.q_acc, self.q_ang = accel_std_m_s2, ang_accel_std_rad_s2
        self.gps_delay_s = float(gps_delay_s)
        kf = KalmanFilter(dim_x=N_STATE, dim_z=N_STATE)
        kf.P = np.eye(N_STATE) * 100.0
        self.kf = kf
        self.t_s: float | None = None
        self._t_meas: float | None = None
        self.counters = Counters()
        self._A = np.zeros((N_STATE, N_STATE))
        self._A[0:3, 6:9] = np.eye(3)
        self._A[3:6, 9:12] = np.eye(3)  # small-angle: euler rates ~ body rates
        self._gps: GpsMeasurement | None = None  # newest fix
        self._gps_expected = False  # a barometer or a fix was seen: the messages are checked against GPS
        self._checked = False  # a message has agreed with a fix since the (re)start
        self._disagreement = ""  # why the last message checked disagreed

    def on_imu(self, m: ImuMeasurement) -> None:
        """IMU samples are not fused; a barometer in them says GPS will come (module docstring)."""
        self.counters.imu += 1
        if m.baro_alt_m is not None:
            self._gps_expected = True

    def on_gps(self, m: GpsMeasurement) -> None:
        """The fix the next state messages are checked against."""
        self.counters.gps += 1
        self._gps, self._gps_expected = m, True

    def set_landed(self, landed: bool) -> None:
        """Nothing to add on the ground: the state messages carry the velocity."""

    def on_state(self, m: StateMeasurement) -> None:
        self.counters.state += 1
        idx = np.asarray(m.index, dtype=int)
        if self.t_s is not None and m.t_s < self.t_s - MAX_GAP_S:  # the clock was reset: start over
            self.t_s, self._t_meas, self._gps, self._checked = None, None, None, False
            self.kf.P = np.eye(N_STATE) * 100.0
            self.counters.restarts += 1
            self.counters.consecutive_rejections = 0
        if not self._agrees_with_gps(m, idx):
            return
        if self.t_s is None:
            x = np.zeros(N_STATE)
            x[idx] = m.values
            self.kf.x = x[:, None]
            self.t_s = m.t_s
        elif m.t_s > self.t_s:
            self._predict(m.t_s)
        x = self.kf.x[:, 0]
        lag = self.t_s - m.t_s
        z = np.asarray(m.values, dtype=float) + lag * (self._A @ x)[idx]  # move a late message forward
        ang = (idx >= 3) & (idx <= 5)
        z[ang] = x[idx[ang]] + wrap_pi(z[ang] - x[idx[ang]])
        H = np.eye(N_STATE)[idx]
        self.kf.update(z[:, None], R=np.diag(np.asarray(m.std, dtype=float) ** 2), H=H)
        self.kf.x[3:6, 0] = wrap_pi(self.kf.x[3:6, 0])
        self._t_meas = m.t_s if self._t_meas is None else max(self._t_meas, m.t_s)

    def _agrees_with_gps(self, m: StateMeasurement, idx: np.ndarray) -> bool:
        """Check the message's position and velocity against the newest fix (module docstring);
        True when they agree or there is nothing to check against (no fix within gps_age_s of it,
        no position or velocity in it)."""
        g = self._gps
        sel = np.flatnonzero((idx < 3) | ((idx >= 6) & (idx < 9)))
        if g is None or sel.size == 0:
            return True
        dt = m.t_s - (g.t_s - self.gps_delay_s)
        if abs(dt) > self.limits.gps_age_s:
            return True
        comp = np.where(idx[sel] < 3, idx[sel], idx[sel] - 3)  # 0-5: x y z vx vy vz
        h, v = g.pos_std_m
        gps = np.concatenate([g.pos_m + g.vel_m_s * dt, g.vel_m_s])
        tau = abs(dt) + _GPS_TIME_SLACK_S
        speed = float(np.linalg.norm(g.vel_m_s))
        slack_pos = (speed * _GPS_TIME_SLACK_S + 0.5 * self.q_acc * tau * tau) ** 2
        var = np.array([h * h, h * h, v * v] + [_GPS_VEL_STD_M_S ** 2] * 3)[comp] + np.where(
            comp < 3, slack_pos, (self.q_acc * tau) ** 2) + np.asarray(m.std, dtype=float)[sel] ** 2
        diff = np.asarray(m.values, dtype=float)[sel] - gps[comp]
        if float(np.sum(diff * diff / var)) <= CHI2_999[sel.size]:
            self.counters.consecutive_rejections = 0
            self._checked = True
            return True
        worst = int(np.argmax(diff * diff / var))
        unit = "m" if comp[worst] < 3 else "m/s"
        self._disagreement = f"state {_CHECKED[comp[worst]]} {diff[worst]:+.2f} {unit} from GPS"
        self.counters.rejected += 1
        self.counters.consecutive_rejections += 1
        return False

    def _predict(self, t_s: float) -> None:
        dt = t_s - self.t_s
        F = np.eye(N_STATE) + self._A * dt
        Q = np.zeros(N_STATE)
        Q[0:3] = (0.5 * self.q_acc * dt * dt) ** 2
        Q[6:9] = (self.q_acc * dt) ** 2
        Q[3:6] = (0.5 * self.q_ang * dt * dt) ** 2
        Q[9:12] = (self.q_ang * dt) ** 2
        self.kf.predict(F=F, Q=np.diag(Q))
        self.t_s = t_s

    def estimate(self, t_s: float) -> Estimate:
        if self.t_s is None:
            return Estimate(float(t_s), np.full(N_STATE, np.nan), np.full(N_STATE, np.inf), False, math.inf,
                            self._gps_reason() or "no state message yet")
        if t_s > self.t_s:
            self._predict(t_s)
        d = np.diag(self.kf.P).copy()
        age = t_s - self._t_meas
        reason = self._gps_reason() or self._filter_reason(age, d)
        return Estimate(float(t_s), self.kf.x[:, 0].copy(), d, reason == "", age, reason)

    def _gps_reason(self) -> str:
        """Why the messages do not pass the GPS check ("" when they do, or there is none)."""
        rejected = self.counters.consecutive_rejections
        if rejected >= self.limits.max_rejections:
            return f"{self._disagreement} ({rejected} messages in a row)"
        if self._gps_expected and not self._checked:
            return "state messages not checked against GPS yet"
        return ""

    def _filter_reason(self, age: float, diag: np.ndarray) -> str:
        """Why the filter is unhealthy on its own ("" when it is not); age [s] of the newest message,
        diag (12,) = diagonal of P."""
        lim = self.limits
        if age > lim.state_age_s:
            return f"state message {age:.3f} s old"
        if diag[0:3].max() > lim.pos_std_m ** 2:
            return f"position std {math.sqrt(diag[0:3].max()):.2f} m"
        if diag[6:9].max() > lim.vel_std_m_s ** 2:
            return f"velocity std {math.sqrt(diag[6:9].max()):.2f} m/s"
        if diag[3:6].max() > lim.att_std_rad ** 2:
            return f"attitude std {math.sqrt(diag[3:6].max()):.3f} rad"
        return ""
