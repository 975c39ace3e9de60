"""The loop as it runs (certify/sampled.py, certify/lqi.py): the lifted model against the nonlinear
model integrated the way the SITL applies commands, the spectral-radius check, the discrete design
and its refusals, and what `rossgc check` reports of it."""
import json
from pathlib import Path

import numpy as np
import pytest

from certify.check import check_certificate
from certify.design import design_gains, read_candidates, weights_gain
from certify.lqi import dlqi_gain, parse_weights
from certify.sampled import Timing, lift, spectral_radius, timing_of, worst_linear_nn
from certify.search import SearchConfig
from rossgc_mav.apps.cli import main
from rossgc_mav.artifacts.certificate import load_certificate
from rossgc_mav.core.model import QuadModel, nominal_gain
from rossgc_mav.core.paths import DATA_ROOT
from rossgc_mav.core.vehicle import load_vehicle

VEH = DATA_ROOT / "vehicles"
AGGRESSIVE = (10, 10, 1, 1, 0.1, 0.1)  # the calibration LQR: 640 1/s rate gain over inertia on the 0.8 kg quad


@pytest.mark.parametrize("kw, field", [({"period_s": 0.0}, "period_s"), ({"delay_periods": -1}, "delay_periods"),
                                        ({"delay_periods": 1.5}, "delay_periods"), ({"motor_tau_s": 0.0}, "motor_tau_s")])
def test_timing_rejects_bad_values_naming_the_field(kw, field):
    args = {"period_s": 0.004, "delay_periods": 2, "motor_tau_s": 0.02, **kw}
    with pytest.raises(ValueError, match=field):
        Timing(**args)


def _rk4_period(model, s, T, v, tau, h, n=40):
    """One period of the nonlinear model with rotor thrust deviations T lagging the held command v."""
    def f(x):
        s_, T_ = x[:12], x[12:]
        return np.r_[model.f(s_, model.hover_thrust + T_), (v - T_) / tau]
    x, dt = np.r_[s, T], h / n
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x[:12], x[12:]


@pytest.mark.parametrize("d, integral", [(0, False), (2, False), (2, True), (3, True)])
def test_lifted_model_is_the_nonlinear_loop_near_hover(model, d, integral):
    """z_{k+1} = A z_k + B u_NN against the nonlinear model, commands delayed d periods as the SITL does."""
    tim = Timing(0.004, d, 0.02)
    K, Ki = dlqi_gain(model, (10, 10, 3, 1, 0.1, 10, 1) if integral else (10, 10, 3, 1, 0.1, 10), tim.period_s)
    lif = lift(model, K, Ki, tim)
    rng = np.random.default_rng(1)
    z = rng.normal(size=lif.nz) * 1e-5
    u_nn = rng.normal(size=4) * 1e-5
    s, T = z[:12], z[12:16]
    queue = [z[lif.sl(f"q{j}")] for j in range(1, d + 1)]  # q_1 = u_{k-1} ... q_d = u_{k-d}
    u_k = lif.F @ z + u_nn
    v = queue[-1] if d else u_k
    s1, T1 = _rk4_period(model, s, T, v, tim.motor_tau_s, tim.period_s)
    expect = np.r_[s1, T1, *([u_k] + queue[:-1] if d else []),
                   *(z[lif.sl("iota")] + tim.period_s * s[[0, 1, 2, 5]] if integral else [])]
    got = lif.A @ z + lif.B @ u_nn
    np.testing.assert_allclose(got, expect, atol=1e-12 + 1e-6 * np.abs(expect).max())


def test_shipped_iris_gain_is_unstable_with_two_periods_of_delay():
    v = load_vehicle(VEH / "iris-codesign.toml")
    m = QuadModel.from_vehicle(v)
    K = nominal_gain(v)
    assert spectral_radius(m, K, None, Timing(0.004, 1, 0.02)) < 1.0
    assert spectral_radius(m, K, None, Timing(0.004, 2, 0.02)) > 1.0
    worst, G = worst_linear_nn(m, K, None, Timing(0.004, 1, 0.02), 1.3, restarts=4)
    assert np.linalg.norm(G, 2) == pytest.approx(1.3)
    assert worst >= spectral_radius(m, K, None, Timing(0.004, 1, 0.02))


def test_parse_weights_names_the_bad_field():
    assert parse_weights("10,10,3,1,0.1,10") == (10, 10, 3, 1, 0.1, 10)
    assert len(parse_weights("10,10,3,1,0.1,10,1")) == 7
    with pytest.raises(ValueError, match="r_tau"):
        parse_weights("10,10,3,1,0.1,x")
    with pytest.raises(ValueError, match="q_vel"):
        parse_weights("10,10,-3,1,0.1,1")
    with pytest.raises(ValueError, match="6 or 7"):
        parse_weights("1,2,3")


def test_candidate_file_errors_name_the_line(tmp_path):
    p = tmp_path / "c.txt"
    p.write_text("# soft\n10,10,3,1,0.1,10\n10,10,3,1,0.1\n")
    with pytest.raises(ValueError, match=r"c\.txt:3"):
        read_candidates(p)
    p.write_text("10,10,3,1,0.1,10  # soft\n")
    assert read_candidates(p) == [(10, 10, 3, 1, 0.1, 10)]


def test_design_refuses_a_gain_the_delay_destabilises():
    v = load_vehicle(VEH / "jmavsim-quad.toml")
    m = QuadModel.from_vehicle(v)
    K = weights_gain(m, AGGRESSIVE)
    assert -K[1, 9] / v.inertia[0] > 600  # the 641 1/s class of gain
    with pytest.raises(ValueError, match="spectral radius 1.3"):
        design_gains(v, SearchConfig(max_solves=1), candidates=[AGGRESSIVE])


def test_cli_design_with_lqr_weights_refuses_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "c.json"
    rc = main(["certify", "--vehicle", str(VEH / "jmavsim-quad.toml"), "--design-gains", "--lqr-weights",
               "100,100,1,1,0.001,0.001", "--gains-out", str(tmp_path / "v.toml"), "--out", str(out)])
    assert rc == 1 and not out.exists() and not (tmp_path / "v.toml").exists()
    assert "unstable with the vehicle's timing" in capsys.readouterr().err
    assert main(["certify", "--lqr-weights", "1,1,1,1,1,1", "--out", str(out)]) == 2  # needs --design-gains


def test_check_reports_the_sampled_counterexample_and_motor_limits_in_closed_form(tmp_path, capsys):
    src = DATA_ROOT / "certificates" / "iris.json"
    rep = check_certificate(load_certificate(src), n_samples=5000, n_bound_samples=300)
    assert rep.passed  # the certificate's own (continuous-time) claim stands
    note = rep.notes["sampled_data_linear"]
    assert note["delay_periods"] == 2 and not note["stable"] and note["spectral_radius_worst_linear_nn"] > 1
    assert rep.sampled_counterexample is not None
    # the audit's forgery: the level inflated 1.4x puts the worst motor above 7 N
    doc = json.loads(src.read_text())
    doc["level"] *= 1.4
    p = tmp_path / "forged.json"
    p.write_text(json.dumps(doc))
    bad = check_certificate(load_certificate(p), n_samples=5000, n_bound_samples=300)
    assert not bad.items["motors_within_limits"]["passed"]
    assert bad.items["motors_within_limits"]["max_thrust_N"] > 7.0
    assert main(["check", str(src), "--samples", "5000"]) == 0
    assert "sampled-data counterexample" in capsys.readouterr().out


def test_jmavsim_vehicle_file_states_its_timing():
    v = load_vehicle(VEH / "jmavsim-quad.toml")
    assert (v.mass_kg, v.max_thrust_N, v.thrust_curve) == (0.8, 4.0, "linear")
    t = timing_of(v)
    assert (t.period_s, t.delay_periods, t.motor_tau_s) == (0.004, 2, 0.005)
    assert Path(v.source).name == "jmavsim-quad.toml"


def test_shipped_jmavsim_certificate_passes_and_its_gain_tolerates_the_delay():
    cert = load_certificate(DATA_ROOT / "certificates" / "jmavsim-quad.json")
    v = load_vehicle(VEH / "jmavsim-quad-codesign.toml")
    cert.check_vehicle(v, nominal_gain(v))
    rep = check_certificate(cert, n_samples=5000, n_bound_samples=300)
    assert rep.passed, rep.summary()
    note = rep.notes["sampled_data_linear"]
    assert (note["delay_periods"], note["motor_tau_s"]) == (2, 0.005) and note["stable"]
