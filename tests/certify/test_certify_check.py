import json

import numpy as np
import pytest

from certify.check import check_certificate
from certify.design import weights_gain, write_codesigned_vehicle
from certify.pipeline import certify
from certify.search import SearchConfig
from rossgc_mav.artifacts.certificate import Certificate, load_certificate
from rossgc_mav.apps.cli import main
from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.core.vehicle import load_vehicle


@pytest.fixture(scope="module")
def codesigned(tmp_path_factory, model):
    d = tmp_path_factory.mktemp("cert")
    K = weights_gain(model, (10, 10, 1, 1, 0.1, 0.1))
    v = write_codesigned_vehicle(DEFAULT_VEHICLE, d / "iris-test.toml", K, {"source": "test LQR"})
    return d, v


@pytest.fixture(scope="module")
def cert_path(codesigned):
    d, v = codesigned
    out = certify(v, np.array(v.nominal_gain), SearchConfig(max_solves=1), L0=1.0, n_check_samples=20_000)
    assert out.certificate is not None and out.check.passed, out.check and out.check.summary()
    path = d / "cert.json"
    out.certificate.save(path)
    return path


def test_written_certificate_is_verified_and_reloads(cert_path, codesigned):
    cert = load_certificate(cert_path)
    assert cert.verified and cert.lipschitz_bound == pytest.approx(1.0)
    assert cert.vehicle_sha256 == codesigned[1].sha256
    cert.check_vehicle(codesigned[1], np.array(codesigned[1].nominal_gain))
    assert np.all(cert.box_upper >= np.repeat(codesigned[1].S0_half_width, 3))


def _tampered(cert_path, tmp_path, **changes):
    doc = json.loads(cert_path.read_text())
    for k, f in changes.items():
        doc[k] = f(doc[k])
    p = tmp_path / "tampered.json"
    p.write_text(json.dumps(doc))
    return load_certificate(p)


def test_raising_L_is_refuted(cert_path, tmp_path):
    rep = check_certificate(_tampered(cert_path, tmp_path, lipschitz_bound=lambda L: 20.0), n_samples=20_000,
                            n_bound_samples=500)
    assert not rep.passed
    assert not rep.items["eq9_negative_definite"]["passed"]
    assert not rep.items["vdot_negative_in_level_set"]["passed"] or not rep.items["motors_within_limits"]["passed"]


def test_narrowed_sector_bounds_are_caught(cert_path, tmp_path):
    def shrink(hi):
        hi = np.array(hi)
        return (hi - 0.5 * np.abs(hi)).tolist()
    rep = check_certificate(_tampered(cert_path, tmp_path, sector_upper=shrink), n_samples=10_000, n_bound_samples=500)
    assert not rep.items["sector_bounds_hold"]["passed"] and not rep.passed


def test_level_too_large_fails_box_or_decrease(cert_path, tmp_path):
    rep = check_certificate(_tampered(cert_path, tmp_path, level=lambda c: 1e4 * c), n_samples=10_000,
                            n_bound_samples=200)
    assert not rep.items["level_set_inside_box"]["passed"] and not rep.passed


def test_sampled_bounds_never_verified(codesigned):
    _, v = codesigned
    out = certify(v, np.array(v.nominal_gain), SearchConfig(max_solves=1, bounds_method="sampled"), L0=0.5,
                  n_check_samples=5_000)
    assert out.certificate is not None
    assert not out.certificate.verified and not out.check.items["bounds_method_sound"]["passed"]


def test_cli_check_exit_codes(cert_path, tmp_path, capsys):
    assert main(["check", str(cert_path), "--samples", "10000"]) == 0
    assert "VERDICT: PASS" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema": "rossgc-certificate/1"}')
    assert main(["check", str(bad)]) == 2
    assert "missing field" in capsys.readouterr().err


def test_table2_certificate_claim_is_refuted(cert_path, tmp_path):
    """The paper's setup: Table 2 gains with L = 1.2613 fail the independent check (linear map)."""
    from rossgc_mav.core.model import pd_gain_matrix
    v = load_vehicle(DEFAULT_VEHICLE)
    K = pd_gain_matrix(v.pd_gains)
    cert = load_certificate(cert_path)
    fake = Certificate(**{**cert.__dict__, "nominal_gain": K, "lipschitz_bound": 1.2613})
    rep = check_certificate(fake, n_samples=5_000, n_bound_samples=100)
    assert not rep.items["no_linear_counterexample"]["passed"]
    assert rep.counterexample is not None and np.linalg.norm(rep.counterexample, 2) == pytest.approx(1.2613)


def test_cli_certify_writes_a_verified_certificate(codesigned, tmp_path, capsys):
    d, v = codesigned
    out = tmp_path / "c.json"
    rc = main(["certify", "--vehicle", str(d / "iris-test.toml"), "--fix-L", "--L0", "1.0", "--max-solves", "1",
               "--check-samples", "20000", "--out", str(out)])
    assert rc == 0 and load_certificate(out).verified
    assert "independent check: PASS" in capsys.readouterr().out
    assert main(["certify", "--vehicle", str(tmp_path / "missing.toml"), "--out", str(out)]) == 2
