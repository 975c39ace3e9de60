import numpy as np
import pytest

from certify.bounds import (channel_sigmas, evaluate_jacobian, evaluate_secant, sample_points, sampled_bounds,
                            sound_bounds, box_from_groups, _point_X, NumpyOps)
from certify.gains import lqr_gain
from certify.interval import Interval, IntervalOps


@pytest.fixture(scope="module")
def K_lqr(model):
    return lqr_gain(model, [10] * 6 + [1] * 6, [0.1] * 4)


def test_interval_functions_enclose_samples():
    rng = np.random.default_rng(0)
    lo = rng.uniform(-3, 3, 500)
    hi = lo + rng.uniform(0, 4, 500)
    x = Interval(lo, hi)
    pts = lo + (hi - lo) * rng.random((200, 1))
    for f_int, f in ((IntervalOps.sin, np.sin), (IntervalOps.cos, np.cos)):
        r = f_int(x)
        assert np.all(f(pts) >= r.lo - 1e-12) and np.all(f(pts) <= r.hi + 1e-12)
    y = Interval(-1.0, 2.0) * Interval(-3.0, 0.5)
    assert (y.lo, y.hi) == (-6.0, 3.0)
    s = IntervalOps.sin(Interval(0.0, np.pi))
    assert s.hi == 1.0 and s.lo == pytest.approx(0.0, abs=1e-15)


def _zeta(model, K, s, u, a):
    A_K, _ = model.closed_loop_linear(K)
    return model.closed_loop(s, K, u, a) - s @ A_K.T


def test_jacobian_matches_finite_differences(model, K_pd, K_lqr):
    rng = np.random.default_rng(1)
    for K in (K_pd, K_lqr):
        s, u, a = rng.uniform(-0.3, 0.3, (20, 12)), rng.uniform(-1, 1, (20, 4)), rng.uniform(-0.05, 0.05, (20, 4))
        J = evaluate_jacobian(model, K, s, u, a)
        h = 1e-6
        for j in range(16):
            d = np.zeros(16)
            d[j] = h
            fd = (_zeta(model, K, s + d[:12], u + d[12:], a) - _zeta(model, K, s - d[:12], u - d[12:], a)) / (2 * h)
            np.testing.assert_allclose(J[:, :, j], fd, atol=2e-6)


def test_structured_secant_reproduces_zeta_exactly(model, K_lqr, vehicle):
    lo, hi = box_from_groups(vehicle.S0_half_width)
    b = sound_bounds(model, K_lqr, lo, hi, 1.0, vehicle.alpha_lower, vehicle.alpha_upper, structured=True, secant=True)
    s, u, a = sample_points(model, K_lqr, lo, hi, 1.0, vehicle.alpha_lower, vehicle.alpha_upper, 4000,
                            np.random.default_rng(2))
    D = evaluate_secant(model, K_lqr, s, u, a, structured=True)
    v = np.c_[s, u]
    recon = np.einsum("nij,nj->ni", D, v)
    sig = channel_sigmas(_point_X(model, K_lqr, s, u, a), NumpyOps)
    for ch in b.channels:
        assert np.all(sig[ch.kind] >= ch.lo) and np.all(sig[ch.kind] <= ch.hi), ch.kind
        recon[:, ch.row] += sig[ch.kind] * (v @ ch.c)
    np.testing.assert_allclose(recon, _zeta(model, K_lqr, s, u, a), atol=1e-10)
    assert np.all(D >= b.lo) and np.all(D <= b.hi)


@pytest.mark.parametrize("structured", [False, True])
def test_sound_bounds_hold_on_1e5_samples(model, K_pd, vehicle, structured):
    lo, hi = box_from_groups(vehicle.S0_half_width)
    b = sound_bounds(model, K_pd, lo, hi, 1.0, vehicle.alpha_lower, vehicle.alpha_upper, structured=structured)
    s, u, a = sample_points(model, K_pd, lo, hi, 1.0, vehicle.alpha_lower, vehicle.alpha_upper, 100_000,
                            np.random.default_rng(3))
    J = evaluate_jacobian(model, K_pd, s, u, a, structured)
    assert np.all(J >= b.lo) and np.all(J <= b.hi)
    # and they are not vacuous: the widest entry is within 2x of what sampling sees
    w_s, w_b = J.max(0) - J.min(0), b.hi - b.lo
    assert np.all(w_b[w_s > 1e-3] < 2.0 * w_s[w_s > 1e-3] + 1e-6)


def test_sampled_bounds_inside_sound_and_labelled_unsound(model, K_pd, vehicle):
    lo, hi = box_from_groups(np.array(vehicle.S0_half_width) * 0.5)
    sb = sound_bounds(model, K_pd, lo, hi, 0.5, vehicle.alpha_lower, vehicle.alpha_upper)
    pb = sampled_bounds(model, K_pd, lo, hi, 0.5, vehicle.alpha_lower, vehicle.alpha_upper, n=5000, refine_iters=5)
    assert not pb.sound and pb.method == "sampled" and sb.sound
    assert np.all(pb.lo >= sb.lo - 1e-12) and np.all(pb.hi <= sb.hi + 1e-12)


def test_secant_bounds_are_tighter_than_jacobian(model, K_lqr, vehicle):
    lo, hi = box_from_groups(vehicle.S0_half_width)
    jac = sound_bounds(model, K_lqr, lo, hi, 1.0, vehicle.alpha_lower, vehicle.alpha_upper, structured=True)
    sec = sound_bounds(model, K_lqr, lo, hi, 1.0, vehicle.alpha_lower, vehicle.alpha_upper, structured=True, secant=True)
    wj, ws = jac.hi - jac.lo, sec.hi - sec.lo
    assert np.all(ws <= wj + 1e-12) and ws.sum() < 0.7 * wj.sum()
