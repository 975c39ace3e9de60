"""The files a flight needs, loaded and cross-checked: vehicle, certificate, policy
(:func:`load_setup` -> :class:`FlightSetup`). Every consumer (rossgc serve, rossgc fly, the
composition root rossgc_mav.flight.stack, tools) flies one of these; a file that must not fly
raises :class:`StartupError` naming it."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rossgc_mav.artifacts.certificate import Certificate, CertificateError, load_certificate, peek_document
from rossgc_mav.artifacts.sampled_certificate import SCHEMA2, SampledCertificate, load_sampled_certificate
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
    certificate: Certificate | SampledCertificate | None  # schema 1 or 2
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


def _load_sampled(certificate_path, vehicle, K) -> SampledCertificate | None:
    """A schema-2 (sampled-data) certificate, cross-checked with the flown vehicle file: its timing
    (named field by field, before anything it implies), hash, K and K_i; None for another schema."""
    doc = peek_document(certificate_path)
    if doc is None or doc.get("schema") != SCHEMA2:
        return None  # schema 1, or load_certificate names the problem
    timing = doc.get("timing") if isinstance(doc.get("timing"), dict) else {}
    mine = {"period_s": vehicle.control_period_s, "delay_periods": vehicle.actuation_delay_periods,
            "motor_tau_s": vehicle.motor_time_constant_s}
    fields = {"period_s": "[timing] control_period_s", "delay_periods": "[timing] actuation_delay_periods",
              "motor_tau_s": "[motor_limits] time_constant_s"}
    for k, v in mine.items():  # first, so that the message names the timing, not a shape it implies
        if k in timing and timing[k] != v:
            raise StartupError(f"{certificate_path}: timing.{k} = {timing[k]} but {vehicle.source} "
                               f"{fields[k]} = {v:g}: the certificate covers another loop")
    try:
        cert = load_sampled_certificate(certificate_path)
    except CertificateError as e:
        raise StartupError(str(e)) from None
    if cert.vehicle_sha256 != vehicle.sha256:
        raise StartupError(f"{certificate_path}: vehicle.sha256 {cert.vehicle_sha256[:12]}… does not match "
                           f"{vehicle.source} ({vehicle.sha256[:12]}…): the certificate covers another vehicle file")
    Ki = None if vehicle.integral_gain is None else np.asarray(vehicle.integral_gain, dtype=float)
    if not np.allclose(cert.nominal_gain, K, rtol=1e-9, atol=1e-12) or (cert.integral_gain is None) != (Ki is None) \
            or (Ki is not None and not np.allclose(cert.integral_gain, Ki, rtol=1e-9, atol=1e-12)):
        raise StartupError(f"{certificate_path}: nominal_gain / integral_gain differ from the gains of {vehicle.source}")
    return cert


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
        cert = _load_sampled(certificate_path, vehicle, K)
        try:
            if cert is None:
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
            check_against_certificate(policy, certificate_path, cert.lipschitz_bound,
                                      getattr(cert, "state_scale", None))  # schema 1: always SI
        except PolicyError as e:
            raise StartupError(str(e)) from None
    return FlightSetup(vehicle, QuadModel.from_vehicle(vehicle), K, cert, policy)
