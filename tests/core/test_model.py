import numpy as np
import pytest

from rossgc_mav.core import frames


def _fd(fun, x, eps=1e-6):
    f0 = fun(x)
    J = np.zeros((f0.size, x.size))
    for j in range(x.size):
        d = np.zeros_like(x)
        d[j] = eps
        J[:, j] = (fun(x + d) - fun(x - d)) / (2 * eps)
    return J


def test_allocation_matches_eq5(model, vehicle):
    c = vehicle.arm_length_m / np.sqrt(2)
    b = vehicle.kd_over_kt_m
    expected = np.array([[1, 1, 1, 1], [-c, -c, c, c], [-c, c, c, -c], [b, -b, b, -b]])
    np.testing.assert_allclose(model.M, expected, atol=1e-12)
    np.testing.assert_allclose(model.M @ model.M_inv, np.eye(4), atol=1e-12)


def test_hover_is_equilibrium_for_zero_alpha(model, K_pd):
    np.testing.assert_allclose(model.closed_loop(np.zeros(12), K_pd, alpha=np.zeros(4)), 0, atol=1e-12)


def test_thrust_deviation_alpha_keeps_equilibrium_total_does_not(model, K_pd):
    a = np.array([0.05, -0.05, 0.05, -0.05])
    np.testing.assert_allclose(model.closed_loop(np.zeros(12), K_pd, alpha=a), 0, atol=1e-12)
    sdot = model.f(np.zeros(12), model.hover_thrust, a, alpha_model="total")
    assert sdot[8] == pytest.approx(0.05 * model.vehicle.gravity_m_s2)


def test_linearisation_matches_finite_differences(model, K_pd):
    A_K, B0 = model.closed_loop_linear(K_pd)
    z = np.zeros(12)
    np.testing.assert_allclose(_fd(lambda s: model.closed_loop(s, K_pd), z), A_K, atol=1e-6)
    np.testing.assert_allclose(_fd(lambda u: model.closed_loop(z, K_pd, u_nn=u), np.zeros(4)), B0, atol=1e-6)


def test_table2_gains_stabilise_linearisation(model, K_pd):
    A_K, _ = model.closed_loop_linear(K_pd)
    assert np.linalg.eigvals(A_K).real.max() < 0


def test_batched_dynamics_match_single(model, K_pd):
    rng = np.random.default_rng(0)
    S = rng.uniform(-0.3, 0.3, (50, 12))
    U = rng.uniform(-1, 1, (50, 4))
    A = rng.uniform(-0.05, 0.05, (50, 4))
    batch = model.closed_loop(S, K_pd, U, A)
    for i in (0, 17, 49):
        np.testing.assert_allclose(batch[i], model.closed_loop(S[i], K_pd, U[i], A[i]))


def test_frames_roundtrip_and_quaternion():
    rng = np.random.default_rng(1)
    s = rng.normal(size=12)
    np.testing.assert_allclose(frames.state_from_ned(*frames.state_to_ned(s)), s)
    e = np.array([0.3, -0.2, 1.1])
    np.testing.assert_allclose(frames.euler_from_quat(frames.quat_from_euler(*e)), e, atol=1e-12)
    # paper +z (up) is NED down = -z; paper yaw +psi (towards west) is NED yaw -psi
    pos, eul, _, _ = frames.state_to_ned(np.r_[1, 2, 3, 0.1, 0.2, 0.3, np.zeros(6)])
    np.testing.assert_allclose(pos, [1, -2, -3])
    np.testing.assert_allclose(eul, [0.1, -0.2, -0.3])


def test_eq10_kernel_matches_the_matrix_form_of_the_rigid_body(model, vehicle):
    """The compiled eq. (10) against an independent matrix write-up: m a = R e_z T - m g e_z - D v,
    euler_dot = W(phi, theta) omega, I omega_dot = tau - omega x I omega; batches broadcast."""
    from rossgc_mav.core.frames import quat_from_euler

    rng = np.random.default_rng(3)
    S = rng.uniform(-1, 1, (40, 12)) * [5, 5, 5, 1.0, 1.0, 3.0, 3, 3, 3, 4, 4, 4]
    Wr = rng.uniform([0, -1, -1, -0.2], [30, 1, 1, 0.2], (40, 4))
    I = np.diag(vehicle.inertia_kg_m2)
    m, g, D = vehicle.mass_kg, vehicle.gravity_m_s2, np.diag(vehicle.drag_N_s_m)
    got = model.f_wrench(S, Wr)
    for s, w, f in zip(S, Wr, got):
        phi, th, psi = s[3:6]
        qw, qx, qy, qz = quat_from_euler(float(phi), float(th), float(psi))
        R = np.array([[1 - 2 * (qy ** 2 + qz ** 2), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
                      [2 * (qx * qy + qw * qz), 1 - 2 * (qx ** 2 + qz ** 2), 2 * (qy * qz - qw * qx)],
                      [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx ** 2 + qy ** 2)]])
        Wm = np.array([[1, np.sin(phi) * np.tan(th), np.cos(phi) * np.tan(th)],
                       [0, np.cos(phi), -np.sin(phi)],
                       [0, np.sin(phi) / np.cos(th), np.cos(phi) / np.cos(th)]])
        om = s[9:12]
        want = np.concatenate([s[6:9], Wm @ om, (R @ [0, 0, w[0]] - [0, 0, m * g] - D @ s[6:9]) / m,
                               np.linalg.solve(I, w[1:4] - np.cross(om, I @ om))])
        np.testing.assert_allclose(f, want, rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(model.f_wrench(S, Wr[0]), model.f_wrench(S, np.tile(Wr[0], (40, 1))))
    np.testing.assert_array_equal(model.f_wrench(S[3], Wr[3]), got[3])
    assert model.f_wrench(S.reshape(4, 10, 12), Wr.reshape(4, 10, 4)).shape == (4, 10, 12)
