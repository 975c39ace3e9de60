"""The scripted flight from the ground on a vehicle that is exactly where the reference says one
step later (no sockets): it waits for a converged estimate, arms, takes off, hovers, flies the path
as offboard setpoints, lands when finished, and the commander disarms after touchdown; a crash cut
ends it as aborted; the failsafe's LAND during the path is a landing, never a HOLD."""
from types import SimpleNamespace

import numpy as np
import pytest

from rossgc_mav.flight import reference as refmod
from rossgc_mav.flight.arming import ArmingArbiter
from rossgc_mav.flight.commander import Land
from rossgc_mav.flight.land_detector import LandDetection
from rossgc_mav.flight.messages import Estimate
from rossgc_mav.flight.scripted import FlightPlan, ScriptedFlight

DT = 0.004


class Rig:
    """A vehicle that follows the reference exactly (state = last reference, z >= 0), the estimate
    healthy from ``healthy_at`` [s], ground contact below 5 cm."""

    def __init__(self, path=None, plan=FlightPlan(2.0, 1.0), healthy_at=1.0):
        self.link = SimpleNamespace(armed=False)
        self.arming = ArmingArbiter(self.link)
        self.flight = ScriptedFlight(self.arming, path, plan, certificate_ok=True)
        self.state, self.healthy_at, self.t = np.zeros(12), healthy_at, 0.0
        self.armed_log: list[tuple[float, bool]] = []

    def step(self):
        t, s = self.t, self.state
        healthy = t >= self.healthy_at
        est = Estimate(t, s.copy(), np.full(12, 1e-4), healthy, 0.0, "" if healthy else "no fix")
        on_ground = s[2] <= 0.05
        self.flight.on_landing(LandDetection(t, on_ground, on_ground, on_ground, False))
        ref = self.flight.sample_for(t, est)
        self.state = ref.state.copy()
        self.state[2] = max(self.state[2], 0.0)
        self.state[6:] = 0.0
        self.armed_log.append((t, self.link.armed))
        self.t += DT
        return ref

    def run_until(self, pred, limit_s: float):
        end = self.t + limit_s
        while not pred():
            assert self.t < end, f"not within {limit_s} s (phase {self.flight.phase}, z {self.state[2]:.2f})"
            self.step()


def test_arms_only_once_converged_then_takes_off_hovers_flies_the_path_lands_and_disarms():
    target = [1.0, 0.5, 2.0]
    rig = Rig(refmod.setpoint(target), healthy_at=1.0)
    f = rig.flight
    rig.run_until(lambda: f.phase == "path", 30.0)
    # disarmed (motors off) until the estimate had been healthy for the commander's 1 s
    assert not any(armed for t, armed in rig.armed_log if t < 2.0 - 1e-9)
    assert f.times["takeoff"] == pytest.approx(2.0, abs=2 * DT)
    assert rig.state[2] == pytest.approx(2.0, abs=0.31)  # the takeoff ends within takeoff_reached_m
    assert f.times["path"] - f.times["hover"] == pytest.approx(1.0, abs=2 * DT)
    rig.run_until(lambda: np.allclose(rig.state[0:3], target, atol=1e-6), 4.0)  # shaped: not a step
    assert f.last.mode == "OFFBOARD"
    rig.run_until(lambda: rig.t > f.times["path"] + 2.0, 3.0)
    assert f.phase == "path"  # it flies the path until told to finish
    f.finish()
    rig.run_until(lambda: f.done, 30.0)
    assert f.phase == "landed" and not rig.link.armed
    assert rig.state[2] == 0.0 and np.allclose(rig.state[0:2], target[0:2], atol=0.05)
    assert [e for _, e in f.events if not e.startswith("scripted")][-1] == "landed, disarmed"


def test_finished_before_arming_it_never_arms():
    rig = Rig(refmod.setpoint([0, 0, 2]))
    rig.flight.finish()
    rig.run_until(lambda: rig.t > 5.0, 6.0)
    assert rig.flight.phase == "preflight" and not any(a for _, a in rig.armed_log)


def test_a_crash_cut_ends_the_flight_as_aborted():
    rig = Rig(refmod.setpoint([0, 0, 2]))
    rig.run_until(lambda: rig.flight.phase == "path", 30.0)
    rig.arming.cut()
    rig.run_until(lambda: rig.flight.done, 1.0)
    assert rig.flight.phase == "aborted" and not rig.link.armed


def test_a_failsafe_land_during_the_path_lands_and_is_not_the_scripted_landing():
    rig = Rig(refmod.setpoint([0, 0, 3]))
    rig.run_until(lambda: rig.flight.phase == "path", 30.0)
    rig.flight.inject(Land())
    rig.step()
    rig.step()
    assert rig.flight.last.mode == "LAND"  # the offboard setpoints that follow do not take it back
    rig.run_until(lambda: rig.flight.done, 30.0)
    assert rig.flight.phase == "aborted" and rig.state[2] == 0.0


def test_the_path_lands_by_itself_at_its_end_when_the_plan_says_so():
    path = refmod.line([0, 0, 2], [0.5, 0, 2], speed_m_s=1.0)
    rig = Rig(path, FlightPlan(2.0, 0.5, land_at_end=True))
    rig.run_until(lambda: rig.flight.done, 40.0)
    assert rig.flight.phase == "landed"
    assert rig.flight.times["landing"] - rig.flight.times["path"] == pytest.approx(0.5, abs=3 * DT)


def test_without_a_takeoff_it_arms_once_converged_and_flies_the_path_from_where_it_is():
    rig = Rig(refmod.setpoint([0.5, 0, 0.0]), FlightPlan(None, 0.0), healthy_at=0.5)
    rig.run_until(lambda: rig.flight.phase == "path", 3.0)
    assert "takeoff" not in rig.flight.times and rig.flight.times["hover"] == pytest.approx(1.5, abs=2 * DT)
    rig.run_until(lambda: abs(rig.state[0] - 0.5) < 1e-6, 3.0)


@pytest.mark.parametrize("bad", [dict(takeoff_alt_m=0.0), dict(takeoff_alt_m=float("nan")), dict(hover_s=-1.0)])
def test_a_flight_plan_out_of_range_is_refused(bad):
    with pytest.raises(ValueError):
        FlightPlan(**bad)
