import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

from rossgc_mav.flight import reference as ref
from rossgc_mav.flight.controller import deviation
from rossgc_mav.core.model import nominal_gain
from rossgc_mav.core.trajectory import TABLE6_TIMES_S, TABLE6_WAYPOINTS_M, min_snap


@pytest.fixture(scope="module")
def lyap(model, vehicle):
    A_K, _ = model.closed_loop_linear(nominal_gain(vehicle))
    P = solve_continuous_lyapunov(A_K.T, -np.eye(12))
    step = np.zeros(12)
    step[0] = 1.4
    return P, 0.1 * float(step @ P @ step)  # a level the 1.4 m step leaves by far


def test_setpoint_is_constant():
    r = ref.setpoint([1.4, 0, -0.5], yaw_rad=0.3)
    for t in (0.0, 1.0, 50.0):
        smp = r.sample(t, None)
        np.testing.assert_allclose(smp.state, [1.4, 0, -0.5, 0, 0, 0.3] + [0] * 6)
        assert smp.done


def test_trajectory_targets_the_next_sample_and_ends_at_the_last_waypoint():
    traj = min_snap(TABLE6_WAYPOINTS_M, TABLE6_TIMES_S)
    dt = 0.004
    r = ref.table6(lookahead_s=dt)
    t0 = 100.0  # the reference clock starts at the first sample, whatever the sim time
    for k in (0, 1, 250, 1000):
        smp = r.sample(t0 + k * dt)
        np.testing.assert_allclose(smp.state[:3], traj.sample(k * dt + dt)[0], atol=1e-9)
        assert not smp.done
    end = r.sample(t0 + 30.0)
    assert end.done
    np.testing.assert_allclose(end.state[:3], TABLE6_WAYPOINTS_M[-1], atol=1e-9)


def test_table6_at_an_altitude_is_the_same_path_moved_up():
    low, high = ref.table6(lookahead_s=0.004), ref.table6(lookahead_s=0.004, altitude_m=2.0)
    for t in (0.0, 3.0, 9.0, 30.0):
        a, b = low.sample(t), high.sample(t)
        np.testing.assert_allclose(b.state[:3], a.state[:3] + [0, 0, 2.0], atol=1e-12)
        assert a.done == b.done


def test_serve_builds_the_trajectory_at_its_altitude_and_refuses_one_for_a_setpoint():
    from rossgc_mav.apps.serve import StartupError, build_reference

    r = build_reference(None, "table6", None, None, trajectory_altitude_m=1.5)
    np.testing.assert_allclose(r.sample(0.0).state[:3], [0, 0, 1.5], atol=1e-6)
    with pytest.raises(StartupError, match="carries its own height"):
        build_reference("1,0,2,0", None, None, None, trajectory_altitude_m=1.5)


def test_governor_stops_before_the_first_exit_of_the_bound(lyap):
    """A path that leaves the bound and comes back inside: the governor stops before the first exit
    (within its resolution), never beyond it, whatever lies further on."""
    P, c = lyap
    gov = ref.Governor(P, c, fraction=0.5)
    out_and_back = lambda lam: np.array([0.5 * np.sin(np.pi * lam), 0.0, 0.0])  # noqa: E731
    path = ref.PathReference(out_and_back, lam_end=1.0, rate=1.0, governor=gov)
    est = np.zeros(12)
    lams = np.linspace(0.0, 1.0, 100001)
    V = np.array([gov.V(est, path.state_at(x)) for x in lams[::10]])
    assert V.max() > gov.bound and V[-1] <= gov.bound  # out, and back inside at the end
    first_exit = lams[::10][np.argmax(V > gov.bound)]
    got = gov.advance(0.0, 1.0, path, est)
    assert got < first_exit and first_exit - got <= 1.0 / 1024 + 1e-3
    assert gov.V(est, path.state_at(got)) <= gov.bound
    # the vectorised positions (none given here: position_at per point) agree with state_at
    np.testing.assert_allclose(path.positions_at(np.array([0.0, 0.25, 2.0])),
                               [path.state_at(x)[:3] for x in (0.0, 0.25, 1.0)], atol=1e-15)


def test_governor_holds_the_reference_for_a_stuck_vehicle(lyap):
    P, c = lyap
    gov = ref.Governor(P, c, fraction=0.5)
    r = ref.line([0, 0, 0], [1.4, 0, 0], speed_m_s=1.0, governor=gov)
    est = np.zeros(12)
    for k in range(2000):
        smp = r.sample(k * 0.004, est)
    s = deviation(est, smp.state)
    assert 0 < smp.lam < 1.4 and not smp.done
    assert s @ P @ s == pytest.approx(0.5 * c, rel=1e-2)


def test_governor_moves_at_full_speed_for_a_vehicle_on_the_reference(lyap):
    P, c = lyap
    r = ref.line([0, 0, 0], [1.4, 0, 0], speed_m_s=1.0, governor=ref.Governor(P, c))
    est = np.zeros(12)
    for k in range(1, 101):
        smp = r.sample(k * 0.01, est)
        est = smp.state.copy()
    assert smp.lam == pytest.approx(0.99)


def test_governed_step_keeps_the_closed_loop_inside_the_level_set(model, vehicle, lyap):
    P, c = lyap
    K = nominal_gain(vehicle)
    r = ref.line([0, 0, 0], [1.4, 0, 0], speed_m_s=2.0, governor=ref.Governor(P, c, fraction=0.5))
    x, dt, Vmax = np.zeros(12), 0.004, 0.0
    for k in range(int(80 / dt)):
        smp = r.sample(k * dt, x)
        s = deviation(x, smp.state)
        Vmax = max(Vmax, s @ P @ s)
        x = x + dt * model.closed_loop(s, K)  # deviation dynamics of the hover-point loop
    assert Vmax <= 0.5 * c * 1.02  # ungoverned the step starts at 10 c
    assert smp.done and abs(x[0] - 1.4) < 0.1


def test_governor_on_a_lifted_P_reads_the_rest_of_the_state_from_its_binding(lyap):
    """Schema 2: V = z^T P z with z = [s; rest]. A rest coupled to the position makes the same
    step leave the bound sooner; the reference moves only s (the rest is read, never moved); without
    a binding the governor refuses to guess."""
    P12, c = lyap
    n = 16
    P = np.zeros((n, n))
    P[:12, :12] = P12
    P[12:, 12:] = np.eye(4) * 10 * P12[0, 0]
    P[0, 12] = P[12, 0] = 0.3 * P12[0, 0]
    assert np.all(np.linalg.eigvalsh(P) > 0)
    est = np.zeros(12)
    plain = ref.Governor(P12, c, fraction=0.5).advance(0.0, 1.4, ref.line([0, 0, 0], [1.4, 0, 0], 1.0), est)
    lifted = ref.Governor(P, c, fraction=0.5)
    path = ref.line([0, 0, 0], [1.4, 0, 0], 1.0, governor=lifted)
    with pytest.raises(RuntimeError, match="bind_rest"):
        lifted.advance(0.0, 1.4, path, est)
    rest = np.zeros(4)
    lifted.bind_rest(lambda: rest)
    assert lifted.lifted and lifted.advance(0.0, 1.4, path, est) == pytest.approx(plain, abs=1.4 / 1024)
    rest[0] = -0.05  # s_x = -lam along the step: V grows by 10 P00 0.05^2 + 2 * 0.3 * 0.05 * lam * P00
    got = lifted.advance(0.0, 1.4, path, est)
    assert got < plain - 0.01
    z = np.r_[deviation(est, path.state_at(got)), rest]
    assert z @ P @ z <= lifted.bound * (1 + 1e-12) and lifted.V(est, path.state_at(got)) == pytest.approx(z @ P @ z)


def test_bad_inputs_rejected():
    with pytest.raises(ValueError, match="3 finite"):
        ref.setpoint([1, 2])
    with pytest.raises(ValueError, match="P must"):
        ref.Governor(np.eye(3), 1.0)


def test_line_without_start_begins_at_the_first_estimate():
    r = ref.line(None, [1.0, 0, 0], speed_m_s=0.5)
    assert r.sample(0.0, None).state[0] == 1.0  # nothing known yet: hold the target
    here = np.r_[0.2, 0.4, 0.0, np.zeros(9)]
    np.testing.assert_allclose(r.sample(1.0, here).state[:3], [0.2, 0.4, 0.0])
    smp = r.sample(2.0, here)
    assert smp.lam == pytest.approx(0.5)
    assert np.linalg.norm(smp.state[:3] - here[:3]) == pytest.approx(0.5)
