"""Failsafe state machine with a fake clock: stale data, divergence, pause and resume, landing and
disarm, ground-station link loss, priorities, event texts, and the hold/descent reference."""
import math

import numpy as np
import pytest

from rossgc_mav.flight import commander as cmd
from rossgc_mav.flight.failsafe.policy import (Action, Failsafe, FailsafeConfig, FailsafeInputs, Phase, failsafe_reference,
                                 STATUSTEXT_CHARS)

DT = 0.01


def inputs(age=0.004, healthy=True, gcs=0.5, armed=True, landed=False):
    return FailsafeInputs(data_age_s=age, estimator_healthy=healthy, gcs_age_s=gcs, armed=armed, landed=landed)


def run(fs, t0, t1, **kw):
    """Update every DT from t0 to t1 (exclusive) with fixed inputs; all decisions."""
    return [fs.update(t, inputs(**kw)) for t in np.arange(t0, t1 - 1e-9, DT)]


def events(decisions):
    return [e.text for d in decisions for e in d.events]


def test_nominal_flight_changes_nothing():
    fs = Failsafe()
    ds = run(fs, 0.0, 20.0)
    assert all(d.phase == Phase.NOMINAL and d.action == Action.NONE and d.allow_nn and d.command is None
               for d in ds)
    assert events(ds) == []


def test_short_data_gap_is_a_pd_only_hold_then_resumes():
    c = FailsafeConfig()
    fs = Failsafe(c)
    run(fs, 0.0, 1.0)
    # data stops at t=1.0: age grows with time
    ds = [fs.update(t, inputs(age=t - 1.0)) for t in np.arange(1.0, 1.3, DT)]
    first = next(d for d in ds if d.phase != Phase.NOMINAL)
    assert first.t_s == pytest.approx(1.0 + c.pd_only_after_s, abs=1.5 * DT)
    assert first.phase == Phase.DEGRADED and first.action == Action.HOLD and not first.allow_nn
    assert isinstance(first.command, cmd.Pause) and "NN off" in first.events[0].text
    assert all(d.command is None for d in ds if d is not first)  # edge-triggered
    back = run(fs, 1.3, 2.5)  # data back at 1.3: resume only after resume_after_s of good data
    resumed = next(d for d in back if d.phase == Phase.NOMINAL)
    assert resumed.t_s == pytest.approx(1.3 + c.resume_after_s, abs=1.5 * DT)
    assert resumed.allow_nn and "resuming" in resumed.events[0].text
    assert isinstance(resumed.command, cmd.Resume)  # the commander flies the paused flight on
    assert fs.counts["degraded"] == 1 and fs.counts["resumes"] == 1 and fs.counts["failsafes"] == 0


def test_long_gap_hovers_then_lands_then_disarms_on_the_ground():
    c = FailsafeConfig(hold_s=2.0, descent_rate_m_s=0.5)
    fs = Failsafe(c)
    run(fs, 0.0, 1.0)
    ds = [fs.update(t, inputs(age=t - 1.0)) for t in np.arange(1.0, 6.0, DT)]
    fail = next(d for d in ds if d.phase == Phase.FAILSAFE_HOLD)
    assert fail.t_s == pytest.approx(1.0 + c.failsafe_after_s, abs=1.5 * DT)
    assert fail.action == Action.HOLD and isinstance(fail.command, cmd.Pause) and "failsafe" in fail.events[0].text
    land = next(d for d in ds if d.phase == Phase.FAILSAFE_LAND)
    assert land.t_s == pytest.approx(fail.t_s + c.hold_s, abs=1.5 * DT)
    assert land.action == Action.LAND and isinstance(land.command, cmd.Land)
    assert land.descend_since_s == pytest.approx(land.t_s)
    # data comes back during the descent: the landing is committed
    cont = run(fs, 6.0, 8.0)
    assert all(d.phase == Phase.FAILSAFE_LAND and d.action == Action.LAND and not d.allow_nn for d in cont)
    ds = run(fs, 8.0, 8.0 + c.disarm_land_s + 0.1, landed=True)  # touchdown: COM_DISARM_LAND, then disarm
    down = next(d for d in ds if d.action == Action.DISARM)
    assert down.t_s == pytest.approx(8.0 + c.disarm_land_s, abs=1.5 * DT)
    assert isinstance(down.command, cmd.Disarm) and down.command.force
    off = fs.update(down.t_s + DT, inputs(armed=False, landed=True))
    assert off.phase == Phase.NOMINAL and off.action == Action.NONE
    assert fs.counts == {"degraded": 1, "failsafes": 1, "resumes": 0, "gcs_losses": 0, "disarms": 1}


def test_data_back_during_the_failsafe_hover_resumes():
    c = FailsafeConfig(hold_s=5.0)
    fs = Failsafe(c)
    [fs.update(t, inputs(age=t)) for t in np.arange(0.0, 1.0, DT)]
    assert fs.phase == Phase.FAILSAFE_HOLD
    back = run(fs, 1.0, 2.0)
    assert back[-1].phase == Phase.NOMINAL and "resuming" in events(back)[0]
    assert sum(isinstance(d.command, cmd.Resume) for d in back) == 1


def test_a_stale_jump_goes_straight_to_failsafe_and_on_the_ground_disarms():
    fs = Failsafe()
    d = fs.update(0.0, inputs(age=math.inf))
    assert d.phase == Phase.FAILSAFE_HOLD and len(d.events) == 1 and "no data ever" in d.events[0].text
    fs = Failsafe()
    d = fs.update(0.0, inputs(age=2.0, landed=True))
    assert d.action == Action.DISARM and isinstance(d.command, cmd.Disarm)


def test_estimator_divergence_with_fresh_data_is_a_failsafe():
    c = FailsafeConfig(divergence_after_s=0.3)
    fs = Failsafe(c)
    run(fs, 0.0, 1.0)
    ds = run(fs, 1.0, 2.0, healthy=False)
    assert ds[0].phase == Phase.DEGRADED and "estimate unhealthy" in ds[0].events[0].text
    fail = next(d for d in ds if d.phase == Phase.FAILSAFE_HOLD)
    assert fail.t_s == pytest.approx(1.0 + c.divergence_after_s, abs=1.5 * DT)
    assert "diverged" in fail.events[0].text


def test_nan_age_counts_as_no_data():
    fs = Failsafe()
    d = fs.update(0.0, inputs(age=math.nan))
    assert d.phase == Phase.FAILSAFE_HOLD


def test_disarmed_vehicle_never_fails_safe():
    fs = Failsafe()
    ds = run(fs, 0.0, 3.0, age=math.inf, healthy=False, gcs=100.0, armed=False)
    assert all(d.action == Action.NONE and d.command is None for d in ds) and events(ds) == []


@pytest.mark.parametrize("act,first,cls", [("rtl", Action.RTL, cmd.ReturnToLaunch), ("land", Action.LAND, cmd.Land),
                                           ("hold", Action.HOLD, cmd.Hold)])
def test_gcs_link_loss_takes_the_stated_action_and_regain_is_announced(act, first, cls):
    c = FailsafeConfig(gcs_timeout_s=5.0, gcs_loss_action=act)
    fs = Failsafe(c)
    ds = [fs.update(t, inputs(gcs=t)) for t in np.arange(0.0, 8.0, DT)]  # GCS silent from t=0
    lost = next(d for d in ds if d.gcs_lost)
    assert lost.t_s == pytest.approx(c.gcs_timeout_s + DT, abs=1.5 * DT)
    assert lost.action == first and isinstance(lost.command, cls) and "GCS link lost" in lost.events[0].text
    assert all(d.action == first for d in ds if d.t_s >= lost.t_s)
    assert lost.allow_nn is False  # the failsafe action flies PD only
    back = fs.update(8.0, inputs(gcs=0.1))
    assert not back.gcs_lost and back.action == Action.NONE and "regained" in back.events[0].text


def test_gcs_hold_then_land_and_no_action_without_a_gcs_or_on_the_ground():
    c = FailsafeConfig(gcs_loss_action="hold_then_land", hold_s=3.0)
    fs = Failsafe(c)
    ds = [fs.update(t, inputs(gcs=t)) for t in np.arange(0.0, 10.0, DT)]
    lost = next(d for d in ds if d.gcs_lost)
    land = next(d for d in ds if d.action == Action.LAND)
    assert lost.action == Action.HOLD and land.t_s == pytest.approx(lost.t_s + c.hold_s, abs=1.5 * DT)
    assert isinstance(land.command, cmd.Land)
    for kw in ({"gcs": None}, {"gcs": 100.0, "landed": True}):  # never heard a GCS / on the ground
        fs = Failsafe(c)
        assert all(d.action == Action.NONE for d in run(fs, 0.0, 1.0, **kw))
    fs = Failsafe(FailsafeConfig(gcs_loss_action="none"))
    assert all(d.action == Action.NONE for d in run(fs, 0.0, 1.0, gcs=100.0))


def test_the_more_severe_chain_commands():
    c = FailsafeConfig(gcs_timeout_s=1.0, gcs_loss_action="rtl", hold_s=1.0)
    fs = Failsafe(c)
    run(fs, 0.0, 1.5, gcs=10.0)  # GCS lost: RTL standing
    d = fs.update(1.5, inputs(age=0.2, gcs=10.0))  # data stale: a hold would be milder than RTL
    assert d.phase == Phase.DEGRADED and d.action == Action.RTL and d.command is None
    ds = [fs.update(t, inputs(age=t - 1.3, gcs=10.0)) for t in np.arange(1.51, 4.0, DT)]
    land = next(d for d in ds if d.phase == Phase.FAILSAFE_LAND)
    assert land.action == Action.LAND and isinstance(land.command, cmd.Land)  # land beats RTL


def test_every_event_fits_a_statustext():
    fs = Failsafe(FailsafeConfig(hold_s=123.456789, descent_rate_m_s=0.123456789, gcs_timeout_s=12.3456789,
                                 gcs_loss_action="hold_then_land"))
    ds = [fs.update(t, inputs(age=t, gcs=t)) for t in np.arange(0.0, 300.0, 0.1)]
    texts = events(ds)
    assert len(texts) >= 4 and all(len(e.encode()) <= STATUSTEXT_CHARS for e in texts)


@pytest.mark.parametrize("bad", [{"pd_only_after_s": -1.0}, {"failsafe_after_s": math.nan},
                                 {"pd_only_after_s": 1.0, "failsafe_after_s": 0.5}, {"descent_rate_m_s": 0.0},
                                 {"gcs_loss_action": "terminate"}])
def test_config_refuses_bad_values_naming_the_field(bad):
    with pytest.raises(ValueError, match="FailsafeConfig"):
        FailsafeConfig(**bad)


def test_failsafe_reference_holds_then_descends_to_the_ground():
    c = FailsafeConfig(hold_s=0.0, descent_rate_m_s=0.5)
    fs = Failsafe(c)
    hold_state = np.array([1.0, 2.0, 3.0, 0.1, 0.1, 0.7, 1, 1, 1, 1, 1, 1.0])
    d0 = fs.update(0.0, inputs(age=9.0))  # hold_s = 0: straight to the descent
    assert d0.phase == Phase.FAILSAFE_LAND
    r0 = failsafe_reference(d0, hold_state, ground_z_m=0.0)
    np.testing.assert_allclose(r0[[0, 1, 2, 5, 8]], [1.0, 2.0, 3.0, 0.7, -0.5])
    assert np.all(r0[[3, 4, 6, 7, 9, 10, 11]] == 0)
    r2 = failsafe_reference(fs.update(2.0, inputs(age=11.0)), hold_state, ground_z_m=0.0)
    assert r2[2] == pytest.approx(2.0)
    r_end = failsafe_reference(fs.update(20.0, inputs(age=29.0)), hold_state, ground_z_m=0.0)
    assert r_end[2] == pytest.approx(-c.land_below_m) and r_end[8] == -0.5  # still a commanded descent
    held = Failsafe().update(0.0, inputs(age=0.2))
    np.testing.assert_allclose(failsafe_reference(held, hold_state, 0.0)[0:3], [1.0, 2.0, 3.0])


@pytest.mark.integration
def test_gcs_link_age_from_the_face_drives_the_link_loss_action():
    """GcsFace.last_heard_s (its clock) gives the failsafe's GCS age; a real pymavlink peer over UDP."""
    import socket
    import time

    from pymavlink.dialects.v20 import common as mav

    from rossgc_mav.gcs.face import GcsFace

    class Clock:
        t = 50.0

        def __call__(self):
            return self.t

    clock = Clock()
    face = GcsFace(targets=(), clock=clock)
    fs = Failsafe(FailsafeConfig(gcs_timeout_s=5.0, gcs_loss_action="rtl"))
    enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)

    def age():
        return None if face.last_heard_s is None else clock() - face.last_heard_s

    try:
        assert face.poll() == () and age() is None  # no GCS yet: no link-loss action
        assert fs.update(clock(), inputs(gcs=age())).action == Action.NONE
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(enc.heartbeat_encode(6, 8, 0, 0, 4).pack(enc), face.address)
            time.sleep(0.05)
            face.poll()
            assert face.last_heard_s == 50.0
            clock.t = 54.0
            assert fs.update(clock(), inputs(gcs=age())).action == Action.NONE
            clock.t = 55.5  # silent for 5.5 s
            d = fs.update(clock(), inputs(gcs=age()))
            assert d.gcs_lost and isinstance(d.command, cmd.ReturnToLaunch)
            s.sendto(enc.heartbeat_encode(6, 8, 0, 0, 4).pack(enc), face.address)
            time.sleep(0.05)
            face.poll()
            d = fs.update(clock(), inputs(gcs=age()))
            assert not d.gcs_lost and "regained" in d.events[0].text
    finally:
        face.close()
