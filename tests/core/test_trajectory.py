"""Minimum-snap trajectory: waypoints on time, smooth joints, rest at the ends, optimal."""
import dataclasses

import numpy as np
import pytest

from scipy.linalg import null_space

from rossgc_mav.core.trajectory import TABLE6_TIMES_S, TABLE6_WAYPOINTS_M, Trajectory, _basis, _constraints, min_snap

EPS = 1e-6


@pytest.fixture(scope="module")
def traj() -> Trajectory:
    return min_snap(TABLE6_WAYPOINTS_M, TABLE6_TIMES_S)


def test_table6_values():
    assert TABLE6_WAYPOINTS_M.tolist() == [[0, 0, 0], [3, 3, 0], [6, 0, 0], [9, -3, 0], [12, 0, 0]]
    assert TABLE6_TIMES_S.tolist() == [0, 5, 9, 13, 18]


def test_passes_through_waypoints_on_time(traj):
    assert traj.duration_s == pytest.approx(18.0)
    for w, t in zip(TABLE6_WAYPOINTS_M, TABLE6_TIMES_S):
        np.testing.assert_allclose(traj.sample(t)[0], w, atol=1e-8)
        np.testing.assert_allclose(traj.derivative(t, 0), w, atol=1e-8)


def test_continuous_at_joints(traj):
    for j, t in enumerate(TABLE6_TIMES_S[1:-1]):
        tau = t - TABLE6_TIMES_S[j]
        for d in range(0, 7):  # 1..3 are constrained; 4..6 follow from optimality
            left = traj.coeffs[j] @ _basis(tau, d)  # left segment at its end
            right = traj.derivative(t, d)  # right segment at its start
            np.testing.assert_allclose(left, right, atol=1e-6 * max(1.0, np.abs(right).max()),
                                       err_msg=f"t={t} d={d}")
        _, v_minus, a_minus = traj.sample(t - EPS)
        _, v_plus, a_plus = traj.sample(t + EPS)
        np.testing.assert_allclose(v_minus, v_plus, atol=1e-4)
        np.testing.assert_allclose(a_minus, a_plus, atol=1e-4)


def test_rest_at_ends_and_clamped(traj):
    for t in (0.0, 18.0):
        for d in (1, 2, 3):
            np.testing.assert_allclose(traj.derivative(t, d), 0.0, atol=1e-9)
    p, v, a = traj.sample(-3.0)
    np.testing.assert_allclose(p, TABLE6_WAYPOINTS_M[0], atol=1e-9)
    assert not v.any() and not a.any()
    p, v, a = traj.sample(40.0)
    np.testing.assert_allclose(p, TABLE6_WAYPOINTS_M[-1], atol=1e-9)
    assert not v.any() and not a.any()
    # moving in between: the S goes up in y first
    _, v, _ = traj.sample(2.5)
    assert v[0] > 0 and v[1] > 0


def test_velocity_is_derivative_of_position(traj):
    for t in (1.3, 6.1, 11.7, 16.2):
        h = 1e-5
        fd = (traj.sample(t + h)[0] - traj.sample(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(traj.sample(t)[1], fd, rtol=1e-5, atol=1e-6)
        fd2 = (traj.sample(t + h)[1] - traj.sample(t - h)[1]) / (2 * h)
        np.testing.assert_allclose(traj.sample(t)[2], fd2, rtol=1e-4, atol=1e-5)


def test_minimises_snap(traj):
    """Every feasible perturbation (null space of the constraints) raises the snap cost."""
    A, _ = _constraints(np.diff(TABLE6_TIMES_S))
    N = null_space(A)
    assert N.shape[1] == 3 * (len(TABLE6_TIMES_S) - 2)  # 8n unknowns - (5n + 3) constraints
    base = traj.snap_cost()
    rng = np.random.default_rng(0)
    for _ in range(10):
        c = traj.coeffs.copy()
        axis = rng.integers(0, 3)
        delta = (N @ rng.normal(size=N.shape[1])).reshape(len(c), 8)
        c[:, axis, :] += 1e-3 * delta / np.abs(delta).max()
        worse = dataclasses.replace(traj, coeffs=c)
        for w, t in zip(TABLE6_WAYPOINTS_M, TABLE6_TIMES_S):
            np.testing.assert_allclose(worse.derivative(t, 0), w, atol=1e-6)
        assert worse.snap_cost() > base


def test_two_waypoints_and_bad_input():
    tr = min_snap(np.array([[0, 0, 0], [1, 2, 3]]), np.array([0.0, 2.0]))
    np.testing.assert_allclose(tr.sample(1.0)[0], [0.5, 1.0, 1.5], atol=1e-9)  # symmetric rest-to-rest
    with pytest.raises(ValueError, match="strictly increasing"):
        min_snap(TABLE6_WAYPOINTS_M, np.array([0, 5, 5, 13, 18.0]))
    with pytest.raises(ValueError, match="shape"):
        min_snap(TABLE6_WAYPOINTS_M[:, :2], TABLE6_TIMES_S)
    with pytest.raises(ValueError, match="times_s must have shape"):
        min_snap(TABLE6_WAYPOINTS_M, TABLE6_TIMES_S[:3])


def test_vectorised_positions_match_the_scalar_derivative(traj):
    t = np.concatenate([[-1.0, 0.0, 5.0, 18.0, 30.0], np.random.default_rng(0).uniform(0, 18, 200)])
    np.testing.assert_allclose(traj.positions(t), [traj.derivative(x, 0) for x in t], rtol=0, atol=1e-12)
