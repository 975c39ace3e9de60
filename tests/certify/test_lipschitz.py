import cvxpy as cp
import numpy as np
import pytest

from certify.lipschitz import (_eclipse_fast, eclipse_fast, inf_norm_product, lipsdp_neuron, sampled_lower_bound,
                               solve_lipsdp_neuron, spectral_product)
from rossgc_mav.artifacts.policy import local_jacobian


def _net(sizes, seed):
    """PyTorch-default-like init: U(-1/sqrt(in), 1/sqrt(in)) for weights and biases."""
    rng = np.random.default_rng(seed)
    W = [rng.uniform(-1, 1, (o, i)) / np.sqrt(i) for i, o in zip(sizes[:-1], sizes[1:])]
    b = [rng.uniform(-1, 1, o) / np.sqrt(i) for i, o in zip(sizes[:-1], sizes[1:])]
    return W, b


def _lmi(weights, rho, lams):
    """The LipSDP-Neuron matrix (PSD form), assembled densely block by block."""
    sizes = [weights[0].shape[1]] + [W.shape[0] for W in weights[:-1]]
    starts = np.concatenate([[0], np.cumsum(sizes)])
    F = np.zeros((starts[-1], starts[-1]))
    F[:sizes[0], :sizes[0]] = rho * np.eye(sizes[0])
    for k in range(1, len(sizes)):
        T = np.diag(lams[k - 1])
        blk, prev = slice(starts[k], starts[k + 1]), slice(starts[k - 1], starts[k])
        F[blk, blk] = 2 * T
        F[blk, prev] = -T @ weights[k - 1]
        F[prev, blk] = F[blk, prev].T
    last = slice(starts[-2], starts[-1])
    F[last, last] -= weights[-1].T @ weights[-1]
    return F


def _lipsdp_cvxpy(weights):
    """Textbook LipSDP-Neuron in cvxpy (independent reference for small nets)."""
    sizes = [weights[0].shape[1]] + [W.shape[0] for W in weights[:-1]]
    rho = cp.Variable()
    lams = [cp.Variable(n, nonneg=True) for n in sizes[1:]]
    B = [[np.zeros((a, c)) for c in sizes] for a in sizes]
    B[0][0] = rho * np.eye(sizes[0])
    for k in range(1, len(sizes)):
        T = cp.diag(lams[k - 1])
        B[k][k] = 2 * T - (weights[-1].T @ weights[-1] if k == len(sizes) - 1 else 0)
        B[k][k - 1] = -T @ weights[k - 1]
        B[k - 1][k] = -weights[k - 1].T @ T
    F = cp.bmat(B)
    cp.Problem(cp.Minimize(rho), [0.5 * (F + F.T) >> 0]).solve(solver="CLARABEL")
    return float(np.sqrt(rho.value))


def test_single_linear_layer_is_exact():
    rng = np.random.default_rng(0)
    W = rng.normal(size=(4, 12))
    b = rng.normal(size=4)
    norm2 = np.linalg.svd(W, compute_uv=False)[0]
    assert spectral_product([W]) == pytest.approx(norm2, rel=1e-12)
    assert eclipse_fast([W]) == pytest.approx(norm2, rel=1e-12)
    assert norm2 <= lipsdp_neuron([W]) <= norm2 * (1 + 1e-6)
    assert sampled_lower_bound([W], [b]) == pytest.approx(norm2, rel=1e-12)
    assert inf_norm_product([W]) == pytest.approx(np.abs(W).sum(axis=1).max(), rel=1e-12)
    assert inf_norm_product([W, np.ones((1, 4))]) == pytest.approx(4 * np.abs(W).sum(axis=1).max(), rel=1e-12)


@pytest.mark.parametrize("sizes", [(12, 10, 10, 4), (12, 16, 16, 16, 4), (3, 20, 2)])
def test_matches_textbook_sdp(sizes):
    W, _ = _net(sizes, seed=len(sizes))
    r = solve_lipsdp_neuron(W)
    ref = _lipsdp_cvxpy(W)
    assert r.lipschitz == pytest.approx(ref, rel=2e-5)
    assert r.lipschitz >= ref * (1 - 1e-6)  # never below the optimum (up to the reference's own accuracy)
    assert 0 <= r.gap < 1e-5


@pytest.mark.parametrize("seed,sizes", [(0, (12, 32, 4)), (1, (12, 32, 32, 4)), (2, (12, 24, 24, 24, 4)),
                                        (3, (12, 16, 16, 16, 16, 16, 4)), (4, (5, 40, 40, 3))])
def test_ordering_on_random_nets(seed, sizes):
    W, b = _net(sizes, seed)
    lower = sampled_lower_bound(W, b, n_samples=2048)
    sdp, ecl, spec = lipsdp_neuron(W), eclipse_fast(W), spectral_product(W)
    assert 0 < lower <= sdp <= spec
    assert sdp <= ecl * (1 + 1e-6)  # ECLipsE-Fast is one feasible point of the same LMI
    assert sdp < spec  # the SDP is strictly tighter than the naive product on these nets


@pytest.mark.parametrize("seed", range(4))
def test_brute_force_on_2d_nets(seed):
    sizes = (2, 8, 8, 1) if seed % 2 else (2, 8, 8, 2)
    W, b = _net(sizes, seed)
    g = np.linspace(-30, 30, 501)
    S = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    brute = np.linalg.norm(local_jacobian(W, b, S), ord=2, axis=(-2, -1)).max()
    brute = max(brute, sampled_lower_bound(W, b, box=30.0))
    sdp = lipsdp_neuron(W)
    assert brute <= sdp <= 2.5 * brute  # measured 1.1-1.9 on these nets


def test_multipliers_verify_at_original_scale():
    W, _ = _net((12, 16, 16, 4), seed=7)
    c = (30.0, 0.05, 4.0)
    Ws = [ci * Wi for ci, Wi in zip(c, W)]
    r0, r = solve_lipsdp_neuron(W), solve_lipsdp_neuron(Ws)
    assert r.lipschitz == pytest.approx(np.prod(c) * r0.lipschitz, rel=1e-6)  # positive homogeneity
    F = _lmi(Ws, r.rho, r.multipliers)
    assert np.linalg.eigvalsh(F)[0] >= -1e-9 * np.abs(F).max()
    assert r.lipschitz == pytest.approx(np.sqrt(r.rho), rel=1e-12)
    assert np.linalg.eigvalsh(_lmi(Ws, r.rho * 0.99, r.multipliers))[0] < 0  # nearly tight


def test_dead_neurons_do_not_change_the_bound():
    W, _ = _net((12, 16, 16, 4), seed=8)
    Wd = [w.copy() for w in W]
    Wd[0][3] = 0.0  # neuron 3 of layer 1 gets no input
    Wd[1][:, 5] = 0.0  # neuron 5 of layer 1 feeds nothing
    Wd[2][:, 9] = 0.0  # neuron 9 of layer 2 feeds nothing
    keep1, keep2 = [i for i in range(16) if i not in (3, 5)], [i for i in range(16) if i != 9]
    Wp = [Wd[0][keep1], Wd[1][keep2][:, keep1], Wd[2][:, keep2]]
    r = solve_lipsdp_neuron(Wd)
    assert r.lipschitz == pytest.approx(lipsdp_neuron(Wp), rel=1e-6)
    assert r.multipliers[0][3] == 0 and r.multipliers[1][9] == 0
    assert lipsdp_neuron([W[0], np.zeros((16, 16)), W[2]]) == 0.0


def test_eclipse_fast_point_is_feasible_and_tight():
    W, _ = _net((12, 20, 20, 20, 4), seed=9)
    rho, ls = _eclipse_fast(W)
    lams = [np.full(w.shape[0], rho * li / 2) for w, li in zip(W[:-1], ls)]
    F = _lmi(W, rho * (1 + 1e-9), lams)
    assert np.linalg.eigvalsh(F)[0] >= -1e-10 * np.abs(F).max()
    assert np.linalg.eigvalsh(_lmi(W, rho * (1 - 1e-3), lams))[0] < 0
    assert eclipse_fast(W) == pytest.approx(np.sqrt(rho))


def test_lower_bound_is_attained_difference_quotient():
    W, b = _net((12, 32, 32, 4), seed=10)
    with pytest.raises(ValueError, match="biases have shapes"):
        sampled_lower_bound(W, b[:2])
    lb = sampled_lower_bound(W, b, n_samples=512, rng=3)
    assert lb == sampled_lower_bound(W, b, n_samples=512, rng=3)  # seeded: reproducible
    assert lb >= sampled_lower_bound(W, b, n_samples=512, rng=3, ascent_steps=0)


@pytest.mark.parametrize("weights,message", [
    ([np.ones((4, 3)), np.ones((2, 5))], "weights\\[1\\] has 5 inputs"),
    ([np.ones(3)], "must be 2-D"),
    ([np.full((2, 2), np.nan)], "NaN"),
    ([], "at least one layer"),
])
def test_bad_weights(weights, message):
    for f in (lipsdp_neuron, eclipse_fast, spectral_product, inf_norm_product):
        with pytest.raises(ValueError, match=message):
            f(weights)


# --- rossgc lipschitz ------------------------------------------------------------------------------------

def _policy_file(tmp_path, stored=None, sizes=(12, 24, 24, 4), **meta):
    from rossgc_mav.artifacts.policy import save_policy, zero_output_at_origin
    W, b = _net(sizes, seed=11)
    b = zero_output_at_origin(W, b)
    L = lipsdp_neuron(W) if stored is None else stored
    return save_policy(tmp_path / "p.npz", W, b, lipschitz_lipsdp=L, lipschitz_inf_product=inf_norm_product(W),
                       scale=0.5, **({"certificate_sha256": ""} | meta)), W, b


def test_cli_table_and_json(tmp_path, capsys):
    import json

    from rossgc_mav.apps.cli import main
    path, W, _ = _policy_file(tmp_path)
    assert main(["lipschitz", str(path)]) == 0
    out = capsys.readouterr().out
    for label in ("inf-norm product", "spectral-norm product", "ECLipsE-Fast", "LipSDP-Neuron",
                  "sampled lower bound", "inf-norm / LipSDP", "stored lipschitz_lipsdp"):
        assert label in out
    assert main(["lipschitz", str(path), "--json", "--samples", "256"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["layers"] == [12, 24, 24, 4] and doc["scale"] == 0.5 and doc["stored_bound_ok"] is True
    assert doc["inf_norm_product"] == pytest.approx(inf_norm_product(W))
    assert doc["lipsdp_neuron"] == pytest.approx(lipsdp_neuron(W), rel=1e-6)
    assert doc["inf_over_lipsdp"] == pytest.approx(doc["inf_norm_product"] / doc["lipsdp_neuron"])
    assert doc["sampled_lower_bound"] <= doc["lipsdp_neuron"] <= doc["eclipse_fast"]


def test_cli_flags_a_stored_bound_below_lipsdp(tmp_path, capsys):
    from rossgc_mav.apps.cli import main
    W, b = _net((12, 24, 24, 4), seed=11)
    low = 0.9 * lipsdp_neuron(W)  # still above every local gain, so the file loads
    path, _, _ = _policy_file(tmp_path, stored=low)
    assert main(["lipschitz", str(path)]) == 1
    assert "BELOW the LipSDP-Neuron bound" in capsys.readouterr().out


def _certificate(path, L):
    from rossgc_mav.artifacts.certificate import Certificate
    Certificate(vehicle={"sha256": "0" * 64}, nominal_gain=np.zeros((4, 12)), alpha_lower=-0.05 * np.ones(4),
                alpha_upper=0.05 * np.ones(4), box_lower=-np.ones(12), box_upper=np.ones(12), lipschitz_bound=L,
                P=np.eye(12), level=0.5, qc_variant="test", bounds_method="test", solver="test", lmi_margin=0.0,
                assumptions="test", verified=True).save(path)
    return path


def test_cli_certificate_check(tmp_path, capsys):
    from rossgc_mav.artifacts.certificate import file_sha256
    from rossgc_mav.apps.cli import main
    W, _ = _net((12, 24, 24, 4), seed=11)
    L = lipsdp_neuron(W)
    for L_cert, rc, text in ((1.1 * L, 0, "policy meets it"), (0.9 * L, 1, "exceeds the certified bound")):
        cert = _certificate(tmp_path / f"c{rc}.json", L_cert)
        path, _, _ = _policy_file(tmp_path, certificate_sha256=file_sha256(cert))
        assert main(["lipschitz", str(path), "--certificate", str(cert)]) == rc
        assert text in capsys.readouterr().out
    assert main(["lipschitz", str(path), "--certificate", str(tmp_path / "none.json")]) == 2
    assert "none.json" in capsys.readouterr().err


def test_cli_bad_file_exit_2(tmp_path, capsys):
    from rossgc_mav.apps.cli import main
    (tmp_path / "bad.npz").write_bytes(b"junk")
    assert main(["lipschitz", str(tmp_path / "bad.npz")]) == 2
    assert "bad.npz: not a valid policy" in capsys.readouterr().err
