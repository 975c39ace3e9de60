"""The experiments module (scenarios, metrics, the model loop) on known runs, and
tools/evaluate_policy.py run as a script: outputs and refusals."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rossgc_mav.apps import experiments as ex
from rossgc_mav.artifacts.certificate import load_certificate
from rossgc_mav.core.model import nominal_gain
from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.artifacts.policy import forward, save_policy, zero_output_at_origin
from rossgc_mav.core.trajectory import TABLE6_TIMES_S, TABLE6_WAYPOINTS_M
from rossgc_mav.core.vehicle import load_vehicle
from sim.env import HoverTask

REPO = Path(__file__).resolve().parents[2]
VEHICLE = load_vehicle(DEFAULT_VEHICLE)
TASK = HoverTask.from_vehicle(VEHICLE)


def random_policy(path, seed=0, gain=0.3):
    rng = np.random.default_rng(seed)
    sizes = [12, 16, 16, 4]
    W = [gain * rng.normal(size=(o, i)) / np.sqrt(i) for i, o in zip(sizes[:-1], sizes[1:])]
    b = [0.1 * rng.normal(size=o) for o in sizes[1:]]
    b = zero_output_at_origin(W, b)
    L = float(np.prod([np.linalg.norm(w, 2) for w in W]))  # valid (loose) l2 bound
    save_policy(path, W, b, lipschitz_lipsdp=L, lipschitz_inf_product=L, scale=1.0, certificate_sha256="")
    return W, b


def write_certificate(path, level=1.0):
    box = np.repeat([1.9, 0.25, 1.9, 0.27], 3)
    doc = {"schema": "rossgc-certificate/1", "vehicle": {"sha256": VEHICLE.sha256},
           "state_order": ["x", "y", "z", "phi", "theta", "psi", "vx", "vy", "vz", "p", "q", "r"],
           "nominal_gain": nominal_gain(VEHICLE).tolist(), "alpha_lower": list(VEHICLE.alpha_lower),
           "alpha_upper": list(VEHICLE.alpha_upper), "box_lower": (-box).tolist(), "box_upper": box.tolist(),
           "lipschitz_bound": 1.0, "P": np.eye(12).tolist(), "level": level, "qc_variant": "test",
           "bounds_method": "test", "solver": "none", "lmi_margin": 0.0, "assumptions": "test file",
           "verified": False}
    path.write_text(json.dumps(doc))
    return load_certificate(path)


def evaluate_policy(*args):
    """tools/evaluate_policy.py as a script from the repository root: the finished process."""
    return subprocess.run([sys.executable, "tools/evaluate_policy.py", *map(str, args)], cwd=REPO,
                          capture_output=True, text=True, timeout=300)


def test_settling_time_uses_the_2_percent_band():
    t = np.arange(5) * 0.5
    band = ex.SETTLING_BAND * ex.STEP_SIZE_M
    assert ex.SETTLING_BAND == 0.02 and ex.STEP_SIZE_M == pytest.approx(1.4)
    assert ex.settling_time_s(t, np.array([1.4, 0.05, 0.99 * band, 0.5 * band, 0.0]), ex.STEP_SIZE_M) == 1.0
    assert ex.settling_time_s(t, np.full(5, 0.99 * band), ex.STEP_SIZE_M) == 0.0
    assert math.isnan(ex.settling_time_s(t, np.array([0.0, 0.0, 0.0, 0.0, 1.01 * band]), ex.STEP_SIZE_M))


def test_position_error_and_rms():
    pos = np.array([[0.0, 0.0, 0.0], [1.4, 3.0, 4.0]])
    np.testing.assert_allclose(ex.position_error_m(pos, ex.STEP_TARGET_M), [1.4, 5.0])
    assert ex.rms(np.array([3.0, -4.0])) == pytest.approx(math.sqrt(12.5))


def test_s_trajectory_passes_the_table6_waypoints_at_scaled_times():
    for scale in (1.0, 0.2):
        traj = ex.s_trajectory(scale)
        assert traj.duration_s == pytest.approx(18.0 * scale)
        for w, t in zip(TABLE6_WAYPOINTS_M, TABLE6_TIMES_S * scale):
            np.testing.assert_allclose(traj.sample(t)[0], w, atol=1e-9)


def test_simulate_applies_policy_and_pd():
    calls = []

    def ctrl(s):
        calls.append(s.copy())
        return np.full(4, 0.1)

    run = ex.simulate_model(TASK, ctrl, lambda t: np.array([1.0, 0, 0]), lambda t: np.array([1.0, 0, 0]), 0.5, seed=3)
    assert len(run.t_s) == 50 and len(calls) == 50
    np.testing.assert_allclose(calls[0][0:3], [-1.0, 0, 0])  # s = state - target at the start
    np.testing.assert_allclose(run.u_nn_N, 0.1)
    # replay the first step by hand: same Euler step, same alpha stream
    alpha = TASK.sample_alpha(np.random.default_rng(3), 1)[0]
    target = np.zeros(12)
    target[0] = 1.0
    np.testing.assert_allclose(run.state[0], TASK.euler_step(np.zeros(12), target, np.full(4, 0.1), alpha))
    np.testing.assert_allclose(run.u_nominal_N[0], TASK.model.nominal_thrusts(-target, TASK.K))


def test_metrics_on_a_constructed_run():
    t = np.arange(1, 101) * 0.1
    err = np.where(t < 4.05, 1.0, 0.01)  # error inside the 2 % band of a 1 m step from t = 4.1 s on
    state = np.zeros((100, 12))
    state[:, 0] = 1.0 - err
    ref = np.tile([1.0, 0.0, 0.0], (100, 1))
    target = np.zeros((100, 12))
    target[:, 0] = 1.0
    u0 = np.tile(TASK.model.hover_thrust, (100, 1))
    unn = np.zeros((100, 4))
    unn[:, 0] = 2.0
    run = ex.ModelRun(t, state, ref, target, u0, unn)
    m = ex.model_metrics(TASK, run, None, step_size_m=1.0)
    assert m.settling_s == pytest.approx(4.1)
    assert m.max_error_m == pytest.approx(1.0)
    assert m.rms_error_m == pytest.approx(math.sqrt((40 * 1.0 + 60 * 1e-4) / 100))
    assert m.effort_N == pytest.approx(2.0)
    assert math.isnan(m.inside_level_set)
    never = ex.ModelRun(t, np.zeros((100, 12)), ref, target, u0, unn)
    assert math.isnan(ex.model_metrics(TASK, never, None, 1.0).settling_s)
    assert math.isnan(ex.model_metrics(TASK, run, None, None).settling_s)  # trajectory: no settling time


def test_level_set_fraction(tmp_path):
    cert = write_certificate(tmp_path / "c.json", level=0.25)  # V = |s|^2 <= 0.25: |s| <= 0.5
    t = np.arange(1, 5) * 0.1
    state = np.zeros((4, 12))
    state[:, 0] = [0.0, 0.4, 0.6, 2.0]
    run = ex.ModelRun(t, state, np.zeros((4, 3)), np.zeros((4, 12)), np.zeros((4, 4)), np.zeros((4, 4)))
    assert ex.model_metrics(TASK, run, cert, None).inside_level_set == pytest.approx(0.5)


def test_cli_small_random_policy(tmp_path):
    W, b = random_policy(tmp_path / "rand.npz")
    write_certificate(tmp_path / "cert.json", level=4.0)
    out = tmp_path / "eval"
    proc = evaluate_policy("--policy", f"rand={tmp_path / 'rand.npz'}", "--certificate", tmp_path / "cert.json",
                           "--out", out, "--step-duration", "3", "--traj-time-scale", "0.2", "--traj-tail", "0.5",
                           "--hover-set", "2", "--hover-duration", "1", "--dt", "0.02")
    assert proc.returncode == 0, proc.stderr
    table = (out / "table.md").read_text()
    assert "| step | nominal |" in table and "| step | nominal+rand |" in table and "hover-set (n=2, mean)" in table
    doc = json.loads((out / "metrics.json").read_text())
    rows = {(r["scenario"], r["controller"]): r for r in doc["rows"]}
    assert len(rows) == 6
    for r in doc["rows"]:
        assert 0.0 <= r["inside_level_set"] <= 1.0
        assert r["max_error_m"] >= r["rms_error_m"] > 0
    # the random NN changes the flight (it is really in the loop)
    assert rows[("step", "nominal")]["rms_error_m"] != rows[("step", "nominal+rand")]["rms_error_m"]
    for f in ("step_response.png", "step_inputs_nominal+rand.png", "s_trajectory.png"):
        assert (out / f).stat().st_size > 10_000
    assert "nominal+rand" in proc.stdout and "settling 2% [s]" in table
    # policy output used in the loop is the file's net
    s = np.linspace(-0.1, 0.1, 12)
    np.testing.assert_allclose(forward(W, b, np.zeros(12)), 0.0, atol=1e-12)
    assert np.abs(forward(W, b, s)).max() > 0


def test_bad_arguments(tmp_path):
    proc = evaluate_policy("--policy", "no-equals-sign", "--no-plots")
    assert proc.returncode == 2 and "NAME=PATH" in proc.stderr
    write_certificate(tmp_path / "cert.json")  # certifies the Table 2 gain of iris.toml
    text = DEFAULT_VEHICLE.read_text().replace("Kz = 0.1", "Kz = 0.2")
    assert text != DEFAULT_VEHICLE.read_text()
    (tmp_path / "other.toml").write_text(text)
    proc = evaluate_policy("--vehicle", tmp_path / "other.toml", "--certificate", tmp_path / "cert.json",
                           "--no-plots", "--out", tmp_path / "o")
    assert proc.returncode == 2 and "another nominal gain" in proc.stderr
