"""rossgc train: network layout, two learning rates, export (folding, pi(0) = 0), scaling into the
certified class, Lipschitz-aware projection. Smoke-sized: a few hundred PPO steps."""
import argparse
import json

import numpy as np
import pytest
import torch
from stable_baselines3.common.logger import Logger

from certify.lipschitz import lipsdp_neuron
from rossgc_mav.artifacts.certificate import file_sha256
from rossgc_mav.apps.cli import main as cli_main
from rossgc_mav.core.model import nominal_gain
from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.artifacts.policy import check_against_certificate, forward, load_policy, local_jacobian, save_policy
from rossgc_mav.core.vehicle import load_vehicle
from sim.batched_env import BatchedHoverEnv
from sim.env import ACTION_SCALE_N
from rossgc_mav.apps import train

VEHICLE = load_vehicle(DEFAULT_VEHICLE)
SMOKE = ["--timesteps", "512", "--n-envs", "4", "--horizon", "256", "--batch-size", "128", "--n-epochs", "2",
         "--no-progress", "--checkpoint-every", "256"]


def parse(argv):
    p = argparse.ArgumentParser()
    train.add_arguments(p)
    return p.parse_args(argv)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    d = tmp_path_factory.mktemp("train")
    rc = cli_main(["train", *SMOKE, "--out", str(d / "raw.npz"), "--run-dir", str(d / "run"), "--seed", "3"])
    assert rc == 0
    return d


def test_model_layout_and_table4_mapping():
    args = parse(["--n-envs", "4"])
    model = train.make_model(BatchedHoverEnv(4, VEHICLE), args, seed=0)
    pol = model.policy
    pi = [m for m in pol.mlp_extractor.policy_net]
    vf = [m for m in pol.mlp_extractor.value_net]
    assert [m.out_features for m in pi if isinstance(m, torch.nn.Linear)] == [64] * 5
    assert sum(isinstance(m, torch.nn.ReLU) for m in pi) == 5
    assert [m.out_features for m in vf if isinstance(m, torch.nn.Linear)] == [256] * 4
    assert sum(isinstance(m, torch.nn.ReLU) for m in vf) == 4
    assert pol.action_net.out_features == 4 and pol.log_std.shape == (4,)  # linear mean + state-independent std
    assert model.n_steps * 4 == 2048 and model.batch_size == 2048
    assert model.gamma == 0.99 and model.gae_lambda == 0.95 and model.clip_range(1.0) == 0.2
    assert model.ent_coef == pytest.approx(0.4 / 4)
    groups = pol.optimizer.param_groups
    assert [g["lr"] for g in groups] == pytest.approx([1e-3, 1e-2])
    critic = {id(q) for q in list(pol.mlp_extractor.value_net.parameters()) + list(pol.value_net.parameters())}
    assert {id(q) for q in groups[1]["params"]} == critic
    assert id(pol.log_std) in {id(q) for q in groups[0]["params"]}
    n_all = sum(1 for _ in pol.parameters())
    assert len(groups[0]["params"]) + len(groups[1]["params"]) == n_all
    model.set_logger(Logger(folder=None, output_formats=[]))
    model._current_progress_remaining = 0.5
    model._update_learning_rate(pol.optimizer)  # SB3's per-update hook keeps the 1:10 ratio
    assert [g["lr"] for g in groups] == pytest.approx([1e-3, 1e-2])


def test_export_folds_scaling_and_zeroes_origin():
    args = parse(["--n-envs", "4"])
    model = train.make_model(BatchedHoverEnv(4, VEHICLE), args, seed=1)
    with torch.no_grad():  # make the net non-trivial (SB3 initialises the mean head near 0)
        for q in model.policy.parameters():
            q.add_(0.05 * torch.randn_like(q))
    W, b = train.export_weights(model.policy, ACTION_SCALE_N)
    assert [w.shape for w in W] == [(64, 12)] + [(64, 64)] * 4 + [(4, 64)]
    s = np.random.default_rng(0).normal(size=(20, 12)) * train.OBS_SCALE
    with torch.no_grad():
        mean = model.policy.get_distribution(torch.as_tensor(s, dtype=torch.float32)).distribution.mean.numpy()
        mean0 = model.policy.get_distribution(torch.zeros(1, 12)).distribution.mean.numpy()
    np.testing.assert_allclose(forward(W, b, s), ACTION_SCALE_N * (mean - mean0), rtol=1e-4, atol=1e-5)
    assert np.abs(forward(W, b, np.zeros(12))).max() < 1e-12


def test_train_smoke_writes_valid_policy(trained):
    pol = load_policy(trained / "raw.npz")
    assert pol.layer_sizes == (12, 64, 64, 64, 64, 64, 4)
    assert pol.scale == 1.0 and pol.certificate_sha256 == ""
    assert pol.extra["vehicle_sha256"] == VEHICLE.sha256 and pol.extra["timesteps"] >= 512
    np.testing.assert_array_equal(pol.extra["nominal_gain"], nominal_gain(VEHICLE))  # the loop it was trained in
    assert pol.lipschitz_lipsdp == pytest.approx(lipsdp_neuron([np.array(w) for w in pol.weights]), rel=1e-6)
    assert pol.lipschitz_inf_product >= pol.lipschitz_lipsdp
    rows = (trained / "run" / "progress.csv").read_text().splitlines()
    assert len(rows) >= 2 and "train/learning_rate" in rows[0]
    assert list((trained / "run" / "checkpoints").glob("ppo_*_steps.zip"))
    summary = json.loads((trained / "run" / "summary.json").read_text())
    assert summary["timesteps"] == pol.extra["timesteps"]


def write_certificate(path, L_star, vehicle_sha=VEHICLE.sha256, K=None):
    box = np.repeat([1.9, 0.25, 1.9, 0.27], 3)
    doc = {"schema": "rossgc-certificate/1", "vehicle": {"sha256": vehicle_sha},
           "state_order": ["x", "y", "z", "phi", "theta", "psi", "vx", "vy", "vz", "p", "q", "r"],
           "nominal_gain": (nominal_gain(VEHICLE) if K is None else K).tolist(),
           "alpha_lower": list(VEHICLE.alpha_lower),
           "alpha_upper": list(VEHICLE.alpha_upper), "box_lower": (-box).tolist(), "box_upper": box.tolist(),
           "lipschitz_bound": L_star, "P": np.eye(12).tolist(), "level": 1.0, "qc_variant": "test",
           "bounds_method": "test", "solver": "none", "lmi_margin": 0.0, "assumptions": "test file",
           "verified": False}
    path.write_text(json.dumps(doc))
    return path


def test_scale_only_meets_certificate(trained, tmp_path):
    raw = load_policy(trained / "raw.npz")
    L_star = 0.5 * raw.lipschitz_lipsdp
    cert = write_certificate(tmp_path / "cert.json", L_star)
    out = tmp_path / "scaled.npz"
    rc = cli_main(["train", "--scale-only", "--policy", str(trained / "raw.npz"), "--certificate", str(cert),
                   "--out", str(out)])
    assert rc == 0
    pol = load_policy(out)
    s = pol.scale
    assert s == pytest.approx(0.98 * L_star / raw.lipschitz_lipsdp)
    for k in range(len(raw.weights) - 1):  # hidden layers untouched
        np.testing.assert_array_equal(pol.weights[k], raw.weights[k])
        np.testing.assert_array_equal(pol.biases[k], raw.biases[k])
    np.testing.assert_allclose(pol.weights[-1], s * raw.weights[-1])
    np.testing.assert_allclose(pol.biases[-1], s * raw.biases[-1])
    assert pol.lipschitz_lipsdp <= L_star
    assert pol.lipschitz_lipsdp == pytest.approx(s * raw.lipschitz_lipsdp, rel=1e-3)
    assert pol.certificate_sha256 == file_sha256(cert)
    check_against_certificate(pol, cert, L_star)
    x = np.random.default_rng(0).normal(size=(5, 12))
    np.testing.assert_allclose(pol(x), s * raw(x), atol=1e-12)  # same action pattern, scaled
    # already inside the class: not scaled up
    loose = write_certificate(tmp_path / "loose.json", 10 * raw.lipschitz_lipsdp)
    info = train.scale_policy(trained / "raw.npz", loose, tmp_path / "same.npz")
    assert info["scale"] == 1.0
    # unless asked to use the room (a Lipschitz-aware policy): then up to 0.98 L* as well
    up = train.scale_policy(trained / "raw.npz", loose, tmp_path / "up.npz", up=True)
    assert up["scale"] == pytest.approx(0.98 * 10) and up["L_scaled"] == pytest.approx(0.98 * up["L_star"], rel=1e-3)
    assert up["L_scaled"] <= up["L_star"]


def test_scale_only_refuses(trained, tmp_path, capsys):
    raw = load_policy(trained / "raw.npz")
    cert = write_certificate(tmp_path / "cert.json", 0.5 * raw.lipschitz_lipsdp)
    other = write_certificate(tmp_path / "other.json", 1.0, K=2.0 * nominal_gain(VEHICLE))
    with pytest.raises(ValueError, match="nominal gain"):
        train.scale_policy(trained / "raw.npz", other, tmp_path / "x.npz")
    assert not (tmp_path / "x.npz").exists()
    # another vehicle file with the same gain (e.g. edited comments): scaled, with a note
    renamed = write_certificate(tmp_path / "renamed.json", 1.0, vehicle_sha="0" * 64)
    train.scale_policy(trained / "raw.npz", renamed, tmp_path / "y.npz")
    assert "same nominal gain" in capsys.readouterr().err
    # A raw file whose stored bound understates the net (still above the local gains the loader
    # probes): the scale computed from it is too weak, the recomputed LipSDP exceeds L*.
    W = [np.array(w) for w in raw.weights]
    b = [np.array(x) for x in raw.biases]
    pts = np.random.default_rng(20240601).normal(size=(16, 12))
    probe = float(np.linalg.norm(local_jacobian(W, b, pts), ord=2, axis=(-2, -1)).max())
    stored = 1.05 * probe  # loadable, but well below the true bound
    assert stored < 0.9 * raw.lipschitz_lipsdp
    bad = save_policy(tmp_path / "understated.npz", W, b, lipschitz_lipsdp=stored,
                      lipschitz_inf_product=raw.lipschitz_inf_product, scale=1.0, certificate_sha256="",
                      vehicle_sha256=VEHICLE.sha256)
    rc = cli_main(["train", "--scale-only", "--policy", str(bad), "--certificate", str(cert),
                   "--out", str(tmp_path / "refused.npz")])
    assert rc == 1
    assert "exceeds L*" in capsys.readouterr().err
    assert not (tmp_path / "refused.npz").exists()
    assert cli_main(["train", "--scale-only", "--policy", str(bad)]) == 2  # --out missing


def test_lipschitz_aware_training_keeps_product_bound(tmp_path):
    L = 1.0
    rc = cli_main(["train", *SMOKE, "--lipschitz-aware", str(L), "--out", str(tmp_path / "la.npz"),
                   "--run-dir", str(tmp_path / "run")])
    assert rc == 0
    pol = load_policy(tmp_path / "la.npz")
    prod = float(np.prod([np.linalg.norm(w, 2) for w in pol.weights]))
    assert prod <= L * (1 + 1e-4)
    assert pol.lipschitz_lipsdp <= L * (1 + 1e-4)
    assert pol.extra["lipschitz_aware"] == L
