"""L in a weighted state norm ||s / state_scale||_2 (schema 2): unit scales are the SI problem, the
ceiling and the linear counterexample search measure G in that norm, the pipeline states the norm and
its certificate passes the checker, and a certificate cannot claim a larger class by editing the scale."""
import json

import numpy as np
import pytest

from certify.check_sampled import check_sampled_certificate
from certify.lqi import dlqi_gain
from certify.sampled import lift, small_gain_limit, state_scale_from_groups, timing_of, worst_linear_nn
from certify.sampled_bounds import centres, jacobian_bounds
from certify.sampled_lmi import build_problem
from certify.sampled_pipeline import Region, certificate_from_outcome, certify_sampled
from rossgc_mav.apps.cli import main
from rossgc_mav.artifacts.sampled_certificate import load_sampled_certificate
from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.paths import DATA_ROOT

SHIPPED = DATA_ROOT / "certificates" / "iris-sampled.json"
TYPICAL = state_scale_from_groups(0.2, 0.1, 0.3, 0.5)  # m, rad, m/s, rad/s
N = 4000


@pytest.fixture(scope="module")
def lqi(vehicle):
    m = QuadModel.from_vehicle(vehicle)
    K, Ki = dlqi_gain(m, (10, 10, 3, 1, 0.1, 10, 1), vehicle.control_period_s)
    return m, K, Ki, timing_of(vehicle)


def test_unit_scales_are_the_si_problem(vehicle, lqi):
    m, K, Ki, t = lqi
    b = jacobian_bounds(m, 0.1, 0.1, 0.5, 2.5, vehicle.alpha_lower, vehicle.alpha_upper)
    lif = lift(m, K, Ki, t, centres(b))
    zs = np.ones(lif.nz)
    si, unit = build_problem(lif, b, 0.3, zs), build_problem(lif, b, 0.3, zs, state_scale=np.ones(12))
    assert np.array_equal(si.qc_quadratics()[1], unit.qc_quadratics()[1])
    weighted = build_problem(lif, b, 0.3, zs, state_scale=TYPICAL).qc_quadratics()[1]
    assert np.allclose(np.diag(weighted)[:12], 0.3 ** 2 / TYPICAL ** 2)  # the NN constraint L^2 |s / scale|^2
    assert small_gain_limit(m, K, Ki, t, state_scale=np.ones(12)) == small_gain_limit(m, K, Ki, t)


def test_the_ceiling_and_the_counterexample_search_measure_G_in_the_weighted_norm(lqi):
    m, K, Ki, t = lqi
    ceiling, _ = small_gain_limit(m, K, Ki, t)
    # every scale c: |s / c| = |s| / c, so the gain from u_NN to s / c is 1/c of the SI one
    assert small_gain_limit(m, K, Ki, t, state_scale=np.full(12, 0.25))[0] == pytest.approx(0.25 * ceiling, rel=1e-9)
    rho, G = worst_linear_nn(m, K, Ki, t, 0.2, restarts=2, iters=20, state_scale=TYPICAL)
    assert np.linalg.norm(G * TYPICAL, 2) == pytest.approx(0.2, rel=1e-9)  # ||G diag(scale)|| = L
    assert rho == pytest.approx(float(np.abs(np.linalg.eigvals(
        lift(m, K, Ki, t).A + lift(m, K, Ki, t).B @ G @ np.eye(12, lift(m, K, Ki, t).nz))).max()), rel=1e-12)


def test_pipeline_in_a_weighted_norm_states_it_and_passes_the_check(vehicle, lqi, tmp_path):
    m, K, Ki, _ = lqi
    out = certify_sampled(vehicle, K, Ki, Region(0.1, 0.1, 0.5, 2.5), L_min=0.02, L_max=0.04, iters=1,
                          state_scale=TYPICAL)
    assert out.refused is None
    cert = certificate_from_outcome(vehicle, K, Ki, out)
    cert.save(tmp_path / "w.json")
    back = load_sampled_certificate(tmp_path / "w.json")
    assert np.array_equal(back.state_scale, TYPICAL)
    assert "state_scale 0.2 m, 0.1 rad, 0.3 m/s, 0.5 rad/s" in back.extra["norm"] and "state_scale" in back.assumptions
    rep = check_sampled_certificate(back, n_samples=N)
    assert rep.passed, rep.summary()


def _with_scale(tmp_path, scale):
    doc = json.loads(SHIPPED.read_text())
    doc["state_scale"] = scale.tolist()
    p = tmp_path / "scaled.json"
    p.write_text(json.dumps(doc))
    return load_sampled_certificate(p)


def test_a_scale_that_claims_a_larger_class_is_refused_and_a_smaller_one_holds(tmp_path):
    """Scales 0.1 (SI P and multipliers, |u_NN| <= L |s| / 0.1: ten times the NN class) must fail the
    re-assembled decrease; scales 10 (a tenth of the class) is a weaker claim the same P still proves."""
    rep = check_sampled_certificate(_with_scale(tmp_path, np.full(12, 0.1)), n_samples=N)
    assert not rep.items["decrease_negative_definite"]["passed"]
    rep = check_sampled_certificate(_with_scale(tmp_path, np.full(12, 10.0)), n_samples=N)
    assert rep.passed, rep.summary()


@pytest.mark.parametrize("bad, field", [("0.2,0.1,0.3", "4 comma-separated"), ("0.2,0,0.3,0.5", "ang_rad"),
                                        ("0.2,0.1,x,0.5", "vel_m_s")])
def test_cli_refuses_a_malformed_state_norm(bad, field, tmp_path, capsys):
    rc = main(["certify", "--sampled", "--vehicle", str(DATA_ROOT / "vehicles" / "iris-lqi.toml"), "--state-norm", bad,
               "--out", str(tmp_path / "c.json")])
    assert rc == 2 and field in capsys.readouterr().err and not (tmp_path / "c.json").exists()


def test_a_bad_state_scale_in_a_file_names_the_field(tmp_path):
    from rossgc_mav.artifacts.certificate import CertificateError

    with pytest.raises(CertificateError, match="state_scale must be > 0"):
        _with_scale(tmp_path, -np.ones(12))
    with pytest.raises(CertificateError, match=r"state_scale has shape \(4,\)"):
        _with_scale(tmp_path, np.ones(4))


def test_group_scales_must_be_positive():
    with pytest.raises(ValueError, match="state norm scales"):
        state_scale_from_groups(0.2, -0.1, 0.3, 0.5)
    assert np.array_equal(TYPICAL[[0, 3, 6, 9]], [0.2, 0.1, 0.3, 0.5]) and np.array_equal(TYPICAL[2::3], TYPICAL[::3])
