"""The service's lifted state (flight/lifted.py) evolves as the certificate's lifted model says, and
the controller's integrator steps as certified and holds while saturated or with the motors off."""
import numpy as np

from certify.sampled import Timing, lift
from rossgc_mav.artifacts.sampled_certificate import load_sampled_certificate
from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.paths import DATA_ROOT
from rossgc_mav.core.vehicle import load_vehicle
from rossgc_mav.flight.controller import Controller
from rossgc_mav.flight.lifted import LiftedState

CERT = DATA_ROOT / "certificates" / "iris-sampled.json"
VEH = DATA_ROOT / "vehicles" / "iris-lqi.toml"


def test_delay_line_and_thrusts_follow_the_lifted_model():
    cert = load_sampled_certificate(CERT)
    v = load_vehicle(VEH)
    m = QuadModel.from_vehicle(v)
    lif = lift(m, cert.nominal_gain, cert.integral_gain, Timing(**cert.timing))
    tracker = LiftedState(cert, m.hover_thrust)
    rng = np.random.default_rng(0)
    z = np.zeros(lif.nz)
    for _ in range(6):
        s = rng.normal(size=12) * 0.01
        iota = rng.normal(size=4) * 0.01
        u_nn = rng.normal(size=4) * 0.01
        z[:12], z[lif.sl("iota")] = s, iota
        np.testing.assert_allclose(tracker.z(s, iota), z, atol=1e-12)
        u = lif.F @ z + u_nn  # the command this step (thrust deviation)
        nxt = lif.A @ z + lif.B @ u_nn
        tracker.sent(m.hover_thrust + u)
        z = nxt  # s and iota of the next step come from the plant and the controller, not from here
        got = tracker.z(z[:12], z[lif.sl("iota")])
        np.testing.assert_allclose(got[12:lif.sl("iota").start], z[12:lif.sl("iota").start], atol=1e-12)


def test_integrator_steps_and_holds():
    v = load_vehicle(VEH)
    m = QuadModel.from_vehicle(v)
    c = Controller(m, np.array(v.nominal_gain), Ki=v.integral_gain)
    s = np.zeros(12)
    s[2] = -0.1  # 10 cm low
    c.step(0.0, s, False)
    np.testing.assert_allclose(c.iota, [0, 0, -0.1 * v.control_period_s, 0])
    c.hold_integrator(True)
    c.step(0.004, s, False)
    np.testing.assert_allclose(c.iota, [0, 0, -0.1 * v.control_period_s, 0])
    c.hold_integrator(False)
    big = np.zeros(12)
    big[2] = -50.0  # saturates every motor: the integrator must not wind up
    out = c.step(0.008, big, False)
    assert out.saturated
    np.testing.assert_allclose(c.iota, [0, 0, -0.1 * v.control_period_s, 0])
    # the integral term pushes thrust up when the vehicle sat low
    c2 = Controller(m, np.array(v.nominal_gain), Ki=v.integral_gain)
    c2.iota = np.array([0, 0, -1.0, 0])
    assert c2.step(0.0, np.zeros(12), False).thrust_N.sum() > m.hover_thrust.sum()
