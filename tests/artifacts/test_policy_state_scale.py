"""The weighted state norm of a policy's bound (``state_scale``): file key, the loader's probe check,
the certificate cross-check, and scaling a raw policy into a schema-2 certificate that has one."""
import dataclasses
import json

import numpy as np
import pytest

from certify.lipschitz import lipsdp_neuron
from rossgc_mav.apps import train
from rossgc_mav.apps.cli import main as cli_main
from rossgc_mav.artifacts.flight_setup import StartupError, load_setup
from rossgc_mav.artifacts.policy import PolicyError, check_against_certificate, load_policy, save_policy
from rossgc_mav.artifacts.sampled_certificate import load_sampled_certificate
from rossgc_mav.core.paths import CERTIFICATES, DATA_ROOT, POLICIES
from test_policy import _any_certificate, _doc, _meta, _net, _save_raw

SCALE = np.r_[[0.2] * 3, [0.1] * 3, [0.3] * 3, [0.5] * 3]  # m, rad, m/s, rad/s per unit of the weighted norm


def _scaled_first_layer(weights, scale):
    """The layers of y -> pi(scale * y), written out here independently of the code under test."""
    W = [np.array(w) for w in weights]
    W[0] = W[0] * scale[None, :]
    return W


def test_state_scale_round_trips(tmp_path):
    W, b = _net()
    p = load_policy(save_policy(tmp_path / "a.npz", W, b, **_meta(), state_scale=SCALE))
    assert isinstance(p.state_scale, np.ndarray) and p.state_scale.dtype == float
    np.testing.assert_array_equal(p.state_scale, SCALE)
    assert load_policy(save_policy(tmp_path / "si.npz", W, b, **_meta())).state_scale is None


@pytest.mark.parametrize("scale,message", [
    (np.ones(11), r"state_scale must have shape \(12,\)"),
    (np.ones((1, 12)), r"state_scale must have shape \(12,\)"),
    (np.r_[0.0, np.ones(11)], "state_scale must have shape .* every entry > 0"),
    (np.r_[-1.0, np.ones(11)], "state_scale must have shape .* every entry > 0"),
    (np.r_[np.nan, np.ones(11)], "state_scale holds NaN or inf"),
])
def test_bad_state_scale_is_refused(tmp_path, scale, message):
    W, b = _net()
    path = _save_raw(tmp_path / "x.npz", _doc(W, b) | {"state_scale": scale})
    with pytest.raises(PolicyError, match=f"x.npz: {message}"):
        load_policy(path)
    with pytest.raises(PolicyError, match=f"y.npz: {message}"):
        save_policy(tmp_path / "y.npz", W, b, **_meta(), state_scale=scale)
    assert not (tmp_path / "y.npz").exists()


def test_probe_check_is_in_the_weighted_norm(tmp_path):
    W, b = _net()
    L_si = lipsdp_neuron(W)
    big = 10.0 * np.ones(12)  # 10 SI units per unit: the weighted bound is ~10x the SI one
    L_big = lipsdp_neuron(_scaled_first_layer(W, big))
    assert L_big > 5 * L_si
    load_policy(_save_raw(tmp_path / "si.npz", _doc(W, b, lipschitz_lipsdp=L_si)))
    with pytest.raises(PolicyError, match="lipschitz_lipsdp = .* is below the local gain"):
        load_policy(_save_raw(tmp_path / "x.npz", _doc(W, b, lipschitz_lipsdp=L_si) | {"state_scale": big}))
    assert load_policy(save_policy(tmp_path / "ok.npz", W, b, **_meta(lipschitz_lipsdp=L_big),
                                   state_scale=big)).lipschitz_lipsdp == L_big


def test_check_against_certificate_compares_norms(tmp_path):
    cert, sha = _any_certificate(tmp_path)
    W, b = _net()
    si = load_policy(save_policy(tmp_path / "si.npz", W, b, **_meta(certificate_sha256=sha)))
    weighted = load_policy(save_policy(tmp_path / "w.npz", W, b, **_meta(certificate_sha256=sha), state_scale=SCALE))
    with pytest.raises(PolicyError, match=r"si.npz: policy bound is in the SI 2-norm, certificate's L is in the "
                                          r"weighted norm \|\|s / state_scale\|\|_2, state_scale = \[0.2"):
        check_against_certificate(si, cert, 50.0, SCALE)
    with pytest.raises(PolicyError, match=r"w.npz: policy bound is in the weighted norm .*, certificate's L is in "
                                          r"the SI 2-norm"):
        check_against_certificate(weighted, sha, 50.0)
    with pytest.raises(PolicyError, match="policy bound is in the weighted norm"):
        check_against_certificate(weighted, cert, 50.0, SCALE * (1 + 1e-6))
    check_against_certificate(si, cert, 50.0, None)
    check_against_certificate(weighted, cert, 50.0, SCALE.copy())
    check_against_certificate(weighted, sha, 50.0, SCALE * (1 + 1e-14))  # rounding in a JSON round trip


@pytest.fixture(scope="module")
def scaled(tmp_path_factory):
    """certificates/iris-sampled.json with SCALE, and policies/iris-lqi_raw.npz scaled into it."""
    d = tmp_path_factory.mktemp("weighted")
    cert = dataclasses.replace(load_sampled_certificate(CERTIFICATES / "iris-sampled.json"), state_scale=SCALE)
    cert.save(d / "c.json")
    info = train.scale_policy(POLICIES / "iris-lqi_raw.npz", d / "c.json", d / "p.npz")
    return d, load_sampled_certificate(d / "c.json"), info


def test_scale_policy_into_a_weighted_certificate(scaled):
    d, cert, info = scaled
    np.testing.assert_array_equal(cert.state_scale, SCALE)
    pol = load_policy(d / "p.npz")
    np.testing.assert_array_equal(pol.state_scale, SCALE)
    assert pol.lipschitz_lipsdp <= cert.lipschitz_bound
    assert pol.lipschitz_lipsdp == pytest.approx(lipsdp_neuron(_scaled_first_layer(pol.weights, SCALE)), rel=1e-6)
    # the scale came from the raw net's bound in the weighted norm, not from its stored SI bound
    raw = load_policy(POLICIES / "iris-lqi_raw.npz")
    assert raw.state_scale is None
    L_raw = lipsdp_neuron(_scaled_first_layer(raw.weights, SCALE))
    assert info["L_raw"] == pytest.approx(L_raw, rel=1e-6) and L_raw < 0.5 * raw.lipschitz_lipsdp
    assert info["scale"] == pytest.approx(min(1.0, 0.98 * cert.lipschitz_bound / L_raw), rel=1e-9)
    check_against_certificate(pol, d / "c.json", cert.lipschitz_bound, cert.state_scale)


def test_flight_setup_checks_the_norm(scaled):
    d, cert, _ = scaled
    vehicle = DATA_ROOT / cert.vehicle["source"]
    setup = load_setup(vehicle, d / "c.json", d / "p.npz")
    np.testing.assert_array_equal(setup.policy.state_scale, SCALE)
    with pytest.raises(StartupError, match="policy bound is in the SI 2-norm, certificate's L is in the weighted"):
        load_setup(vehicle, d / "c.json", POLICIES / "iris-lqi.npz")


def test_cli_lipschitz_reports_the_weighted_norm(scaled, capsys):
    d, cert, _ = scaled
    pol = load_policy(d / "p.npz")
    argv = ["lipschitz", str(d / "p.npz"), "--samples", "256", "--certificate", str(d / "c.json")]
    assert cli_main(argv + ["--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["state_scale"] == SCALE.tolist() and doc["certificate_ok"] is True and doc["stored_bound_ok"] is True
    assert doc["lipsdp_neuron"] == pytest.approx(pol.lipschitz_lipsdp, rel=1e-5)
    assert doc["sampled_lower_bound"] <= doc["lipsdp_neuron"]
    assert cli_main(argv) == 0
    out = capsys.readouterr().out
    assert "norm: weighted norm ||s / state_scale||_2, state_scale = [0.2" in out and "policy meets it" in out
