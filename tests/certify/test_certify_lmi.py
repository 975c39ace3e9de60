import numpy as np
import pytest

from certify.bounds import box_from_groups, sound_bounds
from certify.check import linear_counterexample
from certify.gains import lqr_gain
from certify.lmi import assemble, assembled_matrix, solve_lmi
from certify.search import SearchConfig, level_set, search
from certify.variants import QC_VARIANTS


def _solve(model, K, vehicle, frac, L, variant, nn_qc="l2"):
    lo, hi = box_from_groups(np.array(vehicle.S0_half_width) * frac)
    b = sound_bounds(model, K, lo, hi, L, vehicle.alpha_lower, vehicle.alpha_upper,
                     structured=variant == "structured", secant=True)
    return solve_lmi(assemble(model, K, b, L, vehicle.alpha_lower, vehicle.alpha_upper, variant, nn_qc))


def test_table2_gains_are_refuted_by_a_linear_map(model, K_pd, vehicle):
    # the paper's L* = 1.2613 (and even 0.01) admits a destabilising linear u_NN = G s
    for L in (1.2613, 0.01):
        val, G, _ = linear_counterexample(model, K_pd, L, vehicle.alpha_lower, vehicle.alpha_upper, restarts=6)
        assert val > 0 and np.linalg.norm(G, 2) == pytest.approx(L)
        A, B = model.closed_loop_linear(K_pd)
        assert np.linalg.eigvals(A + B @ G).real.max() > 0


def test_table2_per_entry_alpha_widening_loses_what_structure_keeps(model, K_pd, vehicle):
    assert not _solve(model, K_pd, vehicle, 0.01, 1e-3, "tight").feasible
    assert _solve(model, K_pd, vehicle, 0.01, 1e-3, "structured").feasible


def test_lqr_gain_certifies_useful_L_on_S0_only_with_structure(model, vehicle):
    K = lqr_gain(model, [10] * 6 + [1] * 6, [0.1] * 4)
    r = _solve(model, K, vehicle, 1.0, 1.26, "structured")
    assert r.feasible and r.t < 0 and r.margin > 0
    assert not _solve(model, K, vehicle, 1.0, 1.26, "tight").feasible


def test_numpy_recheck_rejects_a_wrong_answer(model, vehicle):
    K = lqr_gain(model, [10] * 6 + [1] * 6, [0.1] * 4)
    r = _solve(model, K, vehicle, 1.0, 1.0, "structured")
    M = assembled_matrix(r.problem, r.P, r.lam, r.mu, r.gamma)
    assert np.linalg.eigvalsh(M).max() == pytest.approx(r.max_eig) and r.max_eig < 0
    bad = assembled_matrix(r.problem, r.P, 0 * r.lam, r.mu, r.gamma)  # drop the sector multipliers
    assert np.linalg.eigvalsh(bad).max() > 0


def test_search_grows_from_S0_and_level_set_respects_limits(model, vehicle):
    K = lqr_gain(model, [10] * 6 + [1] * 6, [0.1] * 4)
    cfg = SearchConfig(max_solves=4, step0=0.25)
    res = search(model, K, 1.0, vehicle.S0_half_width, vehicle.alpha_lower, vehicle.alpha_upper, cfg)
    assert res.feasible and res.L >= 1.0 and np.all(res.half_widths >= np.array(vehicle.S0_half_width))
    assert len(res.history) == 4
    h = np.repeat(res.half_widths, 3)
    c, info = level_set(model, K, res.result.P, h, res.L)
    # sample the boundary of the level set: inside the box, motors inside limits for |u_NN| <= L |s|
    rng = np.random.default_rng(0)
    x = rng.normal(size=(20000, 12))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    S = np.sqrt(c) * x @ np.linalg.cholesky(np.linalg.inv(res.result.P)).T
    assert np.all(np.abs(S) <= h * (1 + 1e-9))
    t = model.hover_thrust + S @ (model.M_inv @ K).T
    r = res.L * np.linalg.norm(S, axis=1, keepdims=True)
    assert np.max(t + r) <= vehicle.max_thrust_N + 1e-6
    assert np.min(t - r) >= vehicle.min_thrust_N - 1e-6


@pytest.mark.parametrize("name", list(QC_VARIANTS))
def test_each_variant_needs_what_its_registry_entry_says(model, K_pd, vehicle, name):
    qc = QC_VARIANTS[name]
    lo, hi = box_from_groups(np.array(vehicle.S0_half_width) * 0.1)
    b = sound_bounds(model, K_pd, lo, hi, 0.1, vehicle.alpha_lower, vehicle.alpha_upper, structured=qc.structured,
                     splits=2)
    prob = assemble(model, K_pd, b, 0.1, vehicle.alpha_lower, vehicle.alpha_upper, name)
    assert (len(prob.lifted) > 0) == ("lam" in qc.multipliers)
    assert (len(prob.alpha_rows) > 0) == ("mu" in qc.multipliers)
    other = sound_bounds(model, K_pd, lo, hi, 0.1, vehicle.alpha_lower, vehicle.alpha_upper,
                         structured=not qc.structured, splits=2)
    with pytest.raises(ValueError, match="sector bounds"):
        assemble(model, K_pd, other, 0.1, vehicle.alpha_lower, vehicle.alpha_upper, name)
    with pytest.raises(ValueError, match="must be one of"):
        assemble(model, K_pd, b, 0.1, vehicle.alpha_lower, vehicle.alpha_upper, name, "no-such-qc")
