"""Schema-2 (sampled-data) certificates: the shipped one passes the independent check, and the
forgeries an audit would try are refused; the pipeline end to end on a small search."""
import json

import numpy as np
import pytest

from certify.check_sampled import check_sampled_certificate
from certify.lqi import dlqi_gain
from certify.sampled_pipeline import Region, certificate_from_outcome, certify_sampled
from rossgc_mav.apps.cli import main
from rossgc_mav.artifacts.certificate import CertificateError
from rossgc_mav.artifacts.sampled_certificate import load_sampled_certificate
from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.paths import DATA_ROOT
from rossgc_mav.core.vehicle import load_vehicle

SHIPPED = DATA_ROOT / "certificates" / "iris-sampled.json"
N = 4000


def _forged(tmp_path, edit):
    doc = json.loads(SHIPPED.read_text())
    edit(doc)
    p = tmp_path / "forged.json"
    p.write_text(json.dumps(doc))
    return load_sampled_certificate(p)


@pytest.mark.parametrize("cert_name, vehicle_name, motor_tau_s", [("iris-sampled.json", "iris-lqi.toml", 0.02),
                                                                   ("iris-sampled-maxL.json", "iris-lqi.toml", 0.02),
                                                                   ("jmavsim-quad-sampled.json", "jmavsim-quad-lqi.toml",
                                                                    0.005)])
def test_shipped_sampled_certificate_passes_and_states_its_timing(cert_name, vehicle_name, motor_tau_s, capsys):
    path = DATA_ROOT / "certificates" / cert_name
    cert = load_sampled_certificate(path)
    assert cert.verified and cert.integral_gain is not None
    assert cert.timing == {"period_s": 0.004, "delay_periods": 2, "motor_tau_s": motor_tau_s}
    rep = check_sampled_certificate(cert, n_samples=N, vehicle=load_vehicle(DATA_ROOT / "vehicles" / vehicle_name))
    assert rep.passed, rep.summary()
    assert "zero-order hold" in cert.assumptions and "thrust_deviation" in cert.assumptions
    assert main(["check", str(path), "--samples", str(N)]) == 0  # what `rossgc check` says of the shipped file
    assert "VERDICT: PASS" in capsys.readouterr().out


def test_raising_L_with_the_same_P_is_refused(tmp_path):
    rep = check_sampled_certificate(_forged(tmp_path, lambda d: d.update(lipschitz_bound=1.4)), n_samples=N)
    assert not rep.passed
    assert not rep.items["decrease_negative_definite"]["passed"]


def test_inflated_level_is_refused(tmp_path):
    rep = check_sampled_certificate(_forged(tmp_path, lambda d: d.update(level=d["level"] * 1.4)), n_samples=N)
    assert not rep.items["level_set_in_region"]["passed"]


def test_shrunk_stored_bounds_are_caught(tmp_path):
    def shrink(d):
        hi = np.array(d["sector_upper"])
        hi[hi > 1e-6] -= 3e-3
        d["sector_upper"] = hi.tolist()
    rep = check_sampled_certificate(_forged(tmp_path, shrink), n_samples=N)
    assert not rep.items["stored_bounds_cover_rederived"]["passed"]


def test_timing_that_differs_from_the_vehicle_is_refused(tmp_path):
    rep = check_sampled_certificate(_forged(tmp_path, lambda d: d["vehicle"].update(actuation_delay_periods=3)),
                                    n_samples=N)
    assert not rep.items["timing_matches_vehicle"]["passed"]


@pytest.mark.parametrize("edit, field", [(lambda d: d.pop("timing"), "timing"),
                                         (lambda d: d["timing"].update(delay_periods=1), "P has shape"),
                                         (lambda d: d["timing"].update(motor_tau_s=0), "timing.motor_tau_s"),
                                         (lambda d: d["region"].update(rate_rad_s=-1), "region.rate_rad_s")])
def test_malformed_sampled_certificates_name_the_field(tmp_path, edit, field):
    with pytest.raises(CertificateError, match=field):
        _forged(tmp_path, edit)


def test_cli_check_reads_schema_2(tmp_path, capsys):
    assert main(["check", str(SHIPPED), "--samples", str(N)]) == 0
    out = capsys.readouterr().out
    assert "schema 2" in out and "VERDICT: PASS" in out
    bad = tmp_path / "bad.json"
    doc = json.loads(SHIPPED.read_text())
    doc["lipschitz_bound"] = 1.4
    bad.write_text(json.dumps(doc))
    assert main(["check", str(bad), "--samples", str(N)]) == 1


def test_pipeline_end_to_end_on_a_small_search(vehicle):
    """The whole route on the Iris with a short L search: verified, and the claimed timing is the file's."""
    m = QuadModel.from_vehicle(vehicle)
    K, Ki = dlqi_gain(m, (10, 10, 3, 1, 0.1, 10, 1), vehicle.control_period_s)
    out = certify_sampled(vehicle, K, Ki, Region(0.1, 0.1, 0.5, 2.5), L_min=0.05, L_max=0.1, iters=1)
    assert out.refused is None and out.L >= 0.05 * 0.35
    cert = certificate_from_outcome(vehicle, K, Ki, out)
    rep = check_sampled_certificate(cert, n_samples=N)
    assert rep.passed, rep.summary()
    assert cert.timing["delay_periods"] == vehicle.actuation_delay_periods


def test_pipeline_refuses_a_loop_without_delay(vehicle):
    """d = 0 has no lifted form with u_NN in the delay line (nor a closed-form worst u_NN for the checker)."""
    import dataclasses

    undelayed = dataclasses.replace(vehicle, actuation_delay_periods=0)
    m = QuadModel.from_vehicle(undelayed)
    K, Ki = dlqi_gain(m, (10, 10, 3, 1, 0.1, 10, 1), undelayed.control_period_s)
    out = certify_sampled(undelayed, K, Ki, Region(0.1, 0.1, 0.5, 2.5), L_min=0.05, L_max=0.1, iters=1)
    assert out.refused and "actuation_delay_periods = 0" in out.refused and out.L == 0.0


def test_service_loads_a_sampled_certificate_and_refuses_a_timing_mismatch(tmp_path):
    from rossgc_mav.artifacts.flight_setup import StartupError, load_setup

    veh = DATA_ROOT / "vehicles" / "iris-lqi.toml"
    setup = load_setup(veh, SHIPPED, None)
    assert setup.certificate.timing["delay_periods"] == setup.vehicle.actuation_delay_periods == 2
    doc = json.loads(SHIPPED.read_text())
    doc["timing"]["delay_periods"] = 0  # made for no delay, flown with the file's 2 periods
    p = tmp_path / "nodelay.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(StartupError, match=r"timing.delay_periods = 0 .*actuation_delay_periods = 2"):
        load_setup(veh, p, None)
    with pytest.raises(StartupError, match="another vehicle file"):  # the gains of another file
        load_setup(DATA_ROOT / "vehicles" / "iris.toml", SHIPPED, None)


def test_remainder_norm_in_unit_scales_is_the_si_one_and_unknown_norms_are_refused(vehicle):
    """The z_scale-weighted Groenwall remainder with all scales 1 is the SI one (same eps, same QC),
    and the weighted bound is what a certificate made with it states (its checker re-derives it)."""
    from certify.sampled import lift, timing_of
    from certify.sampled_bounds import centres, deviation_bound, jacobian_bounds, remainder_bound
    from certify.sampled_lmi import build_problem

    m = QuadModel.from_vehicle(vehicle)
    K, Ki = dlqi_gain(m, (10, 10, 3, 1, 0.1, 10, 1), vehicle.control_period_s)
    b = jacobian_bounds(m, 0.1, 0.1, 0.5, 2.5, vehicle.alpha_lower, vehicle.alpha_upper)
    lif = lift(m, K, Ki, timing_of(vehicle), centres(b))
    ones = np.ones(lif.nz)
    si = build_problem(lif, b, 0.1, ones)
    zs = build_problem(lif, b, 0.1, ones, remainder_norm="z_scale")
    assert np.allclose((si.eps_s, si.eps_T), (zs.eps_s, zs.eps_T), rtol=1e-12)
    assert np.allclose(si.rem, zs.rem, rtol=1e-12) and np.allclose(zs.r_weight, 1.0)
    assert remainder_bound(lif, deviation_bound(b)) == remainder_bound(lif, deviation_bound(b), np.ones(16))
    with pytest.raises(ValueError, match="remainder_norm"):
        build_problem(lif, b, 0.1, ones, remainder_norm="linf")
    with pytest.raises(ValueError, match="scale"):
        remainder_bound(lif, deviation_bound(b), -np.ones(16))


def test_a_forged_remainder_norm_is_refused(tmp_path):
    """A certificate cannot name a remainder norm the library does not derive."""
    rep = check_sampled_certificate(_forged(tmp_path, lambda d: d["remainder"].update(norm="none")),
                                    n_samples=N)
    assert not rep.items["decrease_negative_definite"]["passed"]


@pytest.mark.parametrize("cert_name, policy_name", [("iris-sampled.json", "iris-lqi.npz"),
                                                     ("iris-sampled-maxL.json", "iris-lqi-maxL.npz"),
                                                     ("jmavsim-quad-sampled.json", "jmavsim-quad-lqi.npz")])
def test_each_shipped_certificate_flies_with_its_policy(cert_name, policy_name):
    from rossgc_mav.artifacts.flight_setup import load_setup

    cert = load_sampled_certificate(DATA_ROOT / "certificates" / cert_name)
    setup = load_setup(DATA_ROOT / cert.vehicle["source"], DATA_ROOT / "certificates" / cert_name,
                       DATA_ROOT / "policies" / policy_name)
    assert setup.policy.lipschitz_lipsdp <= cert.lipschitz_bound


def test_the_default_iris_certificate_reaches_the_flight_envelope_asked():
    """The Iris level set (schema 2) reaches at least +-0.2 m in position and +-0.1 rad in roll/pitch
    (the issue's ask for flight); extents sqrt(c (P^-1)_jj) of the lifted P."""
    cert = load_sampled_certificate(SHIPPED)
    ext = np.sqrt(cert.level * np.diag(np.linalg.inv(cert.P))[:12])
    assert ext[:3].min() >= 0.2 and ext[3:5].min() >= 0.1, ext
