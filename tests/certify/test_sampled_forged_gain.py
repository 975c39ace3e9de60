"""A schema-2 certificate whose gain is the issue's aggressive one (640 1/s rate gain over inertia on the
jMAVSim quad, unstable with its 2 periods of delay) is refused by ``rossgc check``, with the sampled-data
spectral-radius counterexample printed: the checker judges the gain it is given, not the file's label."""
import json

import numpy as np

from certify.design import weights_gain
from certify.sampled import spectral_radius, timing_of
from rossgc_mav.apps.cli import main
from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.paths import DATA_ROOT
from rossgc_mav.core.vehicle import load_vehicle

AGGRESSIVE = (10, 10, 1, 1, 0.1, 0.1)  # the calibration LQR of the issue (tests/certify/test_sampled.py)


def test_a_schema2_certificate_with_the_aggressive_gain_fails_the_check_with_the_counterexample(tmp_path, capsys):
    src = DATA_ROOT / "certificates" / "jmavsim-quad-sampled.json"
    v = load_vehicle(DATA_ROOT / "vehicles" / "jmavsim-quad.toml")
    m = QuadModel.from_vehicle(v)
    K = weights_gain(m, AGGRESSIVE)
    doc = json.loads(src.read_text())
    Ki = np.asarray(doc["integral_gain"])
    assert spectral_radius(m, K, Ki, timing_of(v)) > 1.3  # unstable with the delay, before any NN
    doc["nominal_gain"] = K.tolist()
    forged = tmp_path / "forged.json"
    forged.write_text(json.dumps(doc))
    assert main(["check", str(forged), "--samples", "2000"]) == 1
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if "no_sampled_linear_counterexample" in ln)
    assert "[FAIL]" in line and float(line.split("spectral_radius=")[1].split(",")[0]) > 1.0
    assert "counterexample G" in out
