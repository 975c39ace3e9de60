"""rossgc fly, shortened: built-in SITL + service on loopback, all scenarios, table, logs, plots; the
ideal profile (the paper's in-air runs) on stand-in files, the realistic default from the ground on the
shipped ones."""
import json

import pytest

from rossgc_mav.apps import cli
from rossgc_mav.flight.log.flightlog import read_log
from rossgc_mav.flight.monitor import Mode
from rossgc_mav.artifacts.standins import standin_certificate, standin_policy
from rossgc_mav.core.paths import DATA_ROOT


@pytest.fixture(scope="module")
def files(vehicle, tmp_path_factory):
    d = tmp_path_factory.mktemp("fly")
    cert = standin_certificate(vehicle, d / "cert.json")
    return cert, standin_policy(d / "pol.npz", cert, hidden=16)


def test_fly_short_flies_every_scenario_and_writes_logs_and_plots(vehicle, files, tmp_path, capsys):
    cert, pol = files
    rc = cli.main(["fly", "--short", "--profile", "ideal", "--vehicle", vehicle.source, "--certificate", str(cert),
                   "--policy", str(pol), "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0
    rows = [ln.split() for ln in out.splitlines() if ln.startswith(("step ", "s-traj "))]
    assert [(r[0], r[1]) for r in rows] == [("step", "PD"), ("step", "PD+NN"), ("s-traj", "PD"), ("s-traj", "PD+NN")]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert all(r["completed"] and r["steps"] == 751 for r in summary)
    by = {r["scenario"]: r for r in summary}
    # the step starts 1.4 m from the target; in 3 s the vehicle closes part of it
    assert 0.3 < by["step_pd"]["final_error_m"] < 1.35
    assert by["step_pdnn"]["governed"] and by["step_pdnn"]["fallbacks"] == 0
    assert by["step_pdnn"]["mode_end"] == Mode.NN and by["step_pd"]["mode_end"] == Mode.PD_ONLY
    # a setpoint is all path at once; the 18 s trajectory is a sixth done after 3 s at its own pace,
    # and the governed one has moved but not beyond that
    assert by["step_pd"]["path_pct"] == 100.0
    assert by["s-traj_pd"]["path_pct"] == pytest.approx(100 * 3 / 18, abs=0.5)
    assert 0 < by["s-traj_pdnn"]["path_pct"] <= by["s-traj_pd"]["path_pct"] + 1e-9
    log = read_log(tmp_path / "s-traj_pdnn.mcap")
    assert len(log["/truth"]) == len(log["/control"]) == 751
    assert {p.name for p in (tmp_path / "step_pd-report").glob("*.png")} >= {"position.png", "lyapunov.png"}


def test_fly_without_policy_flies_pd_only(vehicle, files, tmp_path, capsys):
    cert, _ = files
    rc = cli.main(["fly", "--short", "--profile", "ideal", "--no-report", "--jobs", "1", "--vehicle", vehicle.source,
                   "--certificate", str(cert), "--policy", str(tmp_path / "missing.npz"), "--out", str(tmp_path)])
    captured = capsys.readouterr()
    assert rc == 0 and "PD only" in captured.err
    assert [r["scenario"] for r in json.loads((tmp_path / "summary.json").read_text())] == ["step_pd", "s-traj_pd"]


def test_fly_scenario_lengths_are_options(vehicle, files, tmp_path, capsys):
    cert, pol = files
    rc = cli.main(["fly", "--profile", "ideal", "--no-report", "--step-s", "1", "--s-traj-s", "2", "--vehicle", vehicle.source,
                   "--certificate", str(cert), "--policy", str(pol), "--out", str(tmp_path)])
    assert rc == 0
    steps = {r["scenario"]: r["steps"] for r in json.loads((tmp_path / "summary.json").read_text())}
    assert steps == {"step_pd": 251, "step_pdnn": 251, "s-traj_pd": 501, "s-traj_pdnn": 501}  # 250 Hz
    with pytest.raises(SystemExit):
        cli.main(["fly", "--s-traj-s", "0"])
    assert "positive number of seconds" in capsys.readouterr().err


def test_fly_refuses_a_certificate_for_another_vehicle(vehicle, tmp_path, capsys):
    cert = standin_certificate(vehicle, tmp_path / "other.json", sha="f" * 64)
    assert cli.main(["fly", "--short", "--vehicle", vehicle.source, "--certificate", str(cert),
                     "--out", str(tmp_path)]) == 2
    assert "another vehicle file" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.mcap"))


def test_fly_realistic_default_arms_takes_off_flies_lands_and_disarms_every_scenario(tmp_path, capsys):
    """The default: the realistic SITL (delay, GPS delay, wind, biases, compliant ground), from the
    ground with the shipped sampled-data certificate, its vehicle and policy."""
    rc = cli.main(["fly", "--short", "--no-report", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0 and "profile realistic" in out and "iris-sampled.json" in out
    rows = [ln.split() for ln in out.splitlines() if ln.startswith(("step ", "s-traj "))]
    assert [(r[0], r[1]) for r in rows] == [("step", "PD"), ("step", "PD+NN"), ("s-traj", "PD"), ("s-traj", "PD+NN")]
    summary = json.loads((tmp_path / "summary.json").read_text())
    for r in summary:
        assert r["profile"] == "realistic" and r["completed"] and r["phase_end"] == "landed", r
        assert r["duration_s"] == pytest.approx(3.0, abs=0.01)  # the columns cover the scenario only
        assert r["touchdown_error_m"] < 0.1
        # PX4's stages: LNDMC_TRIG_TIME 1 s, then COM_DISARM_LAND 2 s, from the detector's first still step
        assert 2.9 < r["disarm_after_touchdown_s"] < 3.3
    by = {r["scenario"]: r for r in summary}
    assert by["step_pd"]["final_error_m"] < 0.7  # the raw step: more than half of it in 3 s
    log = read_log(tmp_path / "step_pd.mcap")
    truth = [m["state"] for _, m in log["/truth"]]
    assert truth[0][2] == pytest.approx(0.0, abs=0.05) and max(s[2] for s in truth) > 1.7  # ground, up, down
    assert truth[-1][2] == pytest.approx(0.0, abs=0.05)
    motors = [m["thrust_N"] for _, m in log["/control"]]
    assert all(sum(m) == 0 for m in motors[:10]) and sum(motors[-1]) == 0  # disarmed: zero at both ends


def test_mass_scale_flies_a_heavier_plant_than_the_file(tmp_path):
    """--mass-scale changes the simulated plant only: lockstep flights are deterministic, so the same
    flight with a 20 % heavier plant must differ, and sag more while the integrator takes the weight."""
    from rossgc_mav.apps.fly import Scenario, fly_scenario
    from rossgc_mav.artifacts.flight_setup import load_setup

    setup = load_setup(DATA_ROOT / "vehicles" / "iris-lqi.toml", DATA_ROOT / "certificates" / "iris-sampled.json", None)
    sc = Scenario("step_pd", "step", False, False, 2.0)
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    same = fly_scenario(sc, setup, tmp_path / "a", "off", "state", 0, plots=False)
    heavy = fly_scenario(sc, setup, tmp_path / "b", "off", "state", 0, plots=False, mass_scale=1.2)
    assert same["completed"] and heavy["completed"]
    assert heavy["rms_error_m"] > same["rms_error_m"]
    with pytest.raises(SystemExit):
        cli.main(["fly", "--mass-scale", "3", "--out", str(tmp_path / "c")])
