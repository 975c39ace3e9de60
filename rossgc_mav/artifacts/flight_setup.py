"""The files a flight needs, loaded and cross-checked: vehicle, certificate, policy
(:func:`load_setup` -> :class:`FlightSetup`). Every consumer (rossgc serve, rossgc fly, the
composition root rossgc_mav.flight.stack, tools) flies one of these; a file that must not fly
raises :class:`StartupError` naming it."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rossgc_mav.artifacts.certificate import Certificate, CertificateError, load_certificate
from rossgc_mav.artifacts.policy import Policy, PolicyError, check_against_certificate, load_policy
from rossgc_mav.core import paths
from rossgc_mav.core.model import QuadModel, nominal_gain
from rossgc_mav.core.vehicle import Vehicle, VehicleError, load_vehicle

__all__ = ["FlightSetup", "StartupError", "default_vehicle", "load_setup"]


class StartupError(Exception):
    """The service must not fly with these files; the message says why."""


@dataclass(frozen=True)
class FlightSetup:
    """A vehicle with the nominal gain, certificate and policy that passed the cross-checks."""

    vehicle: Vehicle
    model: QuadModel
    K: np.ndarray  # (4, 12) nominal gain
    certificate: Certificate | None
    policy: Policy | None


def default_vehicle(cert_path: str) -> str:
    """The vehicle file a certificate names (its vehicle.source), when that file exists."""
    try:
        src = json.loads(Path(cert_path).read_text()).get("vehicle", {}).get("source")
    except (OSError, ValueError, AttributeError):
        src = None
    for cand in (src, None if src is None else paths.DATA_ROOT / src):
        if cand and Path(cand).is_file():
            return str(cand)
    return str(paths.DEFAULT_VEHICLE)


def load_setup(vehicle_path, certificate_path, policy_path) -> FlightSetup:
    """Load and cross-check vehicle, certificate and policy; StartupError when any check fails.
    certificate_path may be None only without a policy (PD only, no monitor)."""
    try:
        vehicle = load_vehicle(vehicle_path)
    except VehicleError as e:
        raise StartupError(str(e)) from None
    K = nominal_gain(vehicle)
    cert = None
    if certificate_path is not None:
        try:
            cert = load_certificate(certificate_path)
            cert.check_vehicle(vehicle, K)
        except CertificateError as e:
            raise StartupError(str(e)) from None
        if not cert.verified:
            raise StartupError(f"{certificate_path}: verified is false: the certificate did not pass its check")
    policy = None
    if policy_path is not None:
        if cert is None:
            raise StartupError(f"{policy_path}: a policy needs a certificate (--certificate)")
        try:
            policy = load_policy(policy_path)
            check_against_certificate(policy, certificate_path, cert.lipschitz_bound)
        except PolicyError as e:
            raise StartupError(str(e)) from None
    return FlightSetup(vehicle, QuadModel.from_vehicle(vehicle), K, cert, policy)
