"""The composition root and the seams around it, without sockets: build_stack's wiring, the
estimator and reference registries, the arming arbiter and the failsafe's GCS clock."""
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from rossgc_mav.artifacts.flight_setup import FlightSetup
from rossgc_mav.core.model import nominal_gain
from rossgc_mav.flight import reference as refmod
from rossgc_mav.flight.arming import ArmingArbiter
from rossgc_mav.flight.estimation.estimators import ESTIMATORS, InsEkf, StateKf
from rossgc_mav.flight.failsafe.policy import Action, FailsafeConfig
from rossgc_mav.flight.failsafe.supervisor import FailsafeSupervisor
from rossgc_mav.flight.messages import Estimate
from rossgc_mav.flight.stack import build_stack


@pytest.fixture
def setup(vehicle, model):
    return FlightSetup(vehicle, model, nominal_gain(vehicle), None, None)


def test_a_stack_without_a_link_is_the_loop_alone(setup):
    ref = refmod.setpoint([0, 0, 1])
    stack = build_stack(setup, None, ref, source="state")
    assert stack.service is None and stack.arming is None and stack.commanded is None
    assert stack.loop.reference is ref and isinstance(stack.estimator, StateKf)
    assert stack.loop.failsafe is None and not stack.loop.controller.has_policy
    rec = stack.loop.step(1.0)  # nothing measured: unhealthy, PD only, still a finite command
    assert not rec.estimate.healthy and np.all(np.isfinite(rec.control.controls))


def test_build_stack_refuses_an_ambiguous_or_linkless_request(setup):
    ref = refmod.setpoint([0, 0, 0])
    with pytest.raises(ValueError, match="exactly one"):
        build_stack(setup, None)
    with pytest.raises(ValueError, match="exactly one"):
        build_stack(setup, SimpleNamespace(armed=False), ref, gcs=lambda arming: ref)
    with pytest.raises(ValueError, match="need a simulator link"):
        build_stack(setup, None, ref, failsafe=FailsafeConfig())


def test_the_stack_wires_one_arming_arbiter_to_the_service_and_the_failsafe(setup):
    link = SimpleNamespace(armed=False)
    stack = build_stack(setup, link, refmod.setpoint([0, 0, 0]), failsafe=FailsafeConfig())
    assert isinstance(stack.estimator, InsEkf)
    assert stack.service.arming is stack.arming is stack.loop.failsafe.arming
    stack.arming.request(True)
    assert link.armed is True and stack.arming.armed


def test_a_policy_needs_a_certificate(setup):
    with pytest.raises(ValueError, match="certificate"):
        build_stack(replace(setup, policy=lambda s: np.zeros(4)), None, refmod.setpoint([0, 0, 0]))


def test_the_registries_name_what_the_factories_build():
    assert set(ESTIMATORS) == {"sensors", "state"}
    assert set(refmod.PATHS) <= set(refmod.REFERENCES)
    spec = refmod.ReferenceSpec(target_m=(1.0, 2.0, 3.0), yaw_rad=0.5)
    np.testing.assert_allclose(refmod.make_reference("setpoint", spec).sample(0.0).state[[0, 1, 2, 5]],
                               [1.0, 2.0, 3.0, 0.5])
    assert refmod.make_reference("table6", spec).lam_end > 0
    with pytest.raises(ValueError, match="'setpoint'"):
        refmod.make_reference("circle", spec)


def test_serve_offers_the_registries_as_its_choices():
    import argparse

    from rossgc_mav.apps import serve

    p = argparse.ArgumentParser()
    serve.add_arguments(p)
    choices = {a.dest: a.choices for a in p._actions}
    assert tuple(choices["source"]) == tuple(ESTIMATORS) and tuple(choices["trajectory"]) == refmod.PATHS


def test_the_failsafe_measures_the_gcs_link_age_on_its_own_clock():
    """No private of the GCS face: the age is the supervisor's clock minus the commander's last_heard_s."""
    now = [100.0]
    commanded = SimpleNamespace(last_heard_s=None, armed=True, landed=False, injected=[])
    commanded.inject = commanded.injected.append
    fs = FailsafeSupervisor(ArmingArbiter(SimpleNamespace(armed=True)), commanded=commanded,
                            config=FailsafeConfig(gcs_timeout_s=5.0, gcs_loss_action="land"), clock=lambda: now[0])
    est = Estimate(0.0, np.zeros(12), np.zeros(12), True, 0.0, "")
    said = []
    assert fs.step(0.0, est, lambda t, text, sev: said.append(text)).decision.action == Action.NONE
    commanded.last_heard_s = 100.0
    now[0] = 104.0
    assert fs.step(0.004, est, lambda t, text, sev: said.append(text)).decision.action == Action.NONE
    now[0] = 105.5  # silent for 5.5 s on the supervisor's clock
    d = fs.step(0.008, est, lambda t, text, sev: said.append(text)).decision
    assert d.gcs_lost and commanded.injected and said
