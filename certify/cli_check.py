"""``rossgc check CERT.json``: the independent check (certify/check.py)."""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from rossgc_mav.artifacts.certificate import CertificateError, load_certificate, peek_document
from rossgc_mav.core.vehicle import VehicleError, load_vehicle

from rossgc_mav.artifacts.sampled_certificate import SCHEMA2, load_sampled_certificate

from .check import check_certificate


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("certificate", help="certificate JSON")
    p.add_argument("--vehicle", help="also require that the certificate was made from this vehicle TOML")
    p.add_argument("--samples", type=int, default=100_000, help="states sampled in the level set (default 1e5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    if (peek_document(args.certificate) or {}).get("schema") == SCHEMA2:
        return _run_sampled(args)
    try:
        cert = load_certificate(args.certificate)
        if args.vehicle:
            v = load_vehicle(args.vehicle)
            if v.sha256 != cert.vehicle_sha256:
                raise CertificateError(f"{args.certificate}: vehicle.sha256 does not match {args.vehicle}")
        for k in ("sector_lower", "sector_upper", "multipliers", "nn_qc"):
            if k not in cert.extra:
                raise CertificateError(f"{args.certificate}: missing field {k} (needed to re-assemble eq. 9)")
    except (CertificateError, VehicleError) as e:
        print(f"rossgc check: {e}", file=sys.stderr)
        return 2
    rep = check_certificate(cert, n_samples=args.samples, seed=args.seed)
    if args.json:
        out = {"passed": rep.passed, "items": rep.items, "notes": rep.notes,
               "counterexample_G": None if rep.counterexample is None else np.asarray(rep.counterexample).tolist()}
        print(json.dumps(out, indent=1))
    else:
        print(f"{args.certificate}: L = {cert.lipschitz_bound:.4g}, level c = {cert.level:.4g}, "
              f"variant {cert.qc_variant}/{cert.extra.get('nn_qc')}, bounds {cert.bounds_method}")
        print(rep.summary())
        if rep.counterexample is not None:
            print("counterexample G (u_NN = G s) with ||G||_2 =",
                  f"{np.linalg.norm(rep.counterexample, 2):.4g}:\n{np.array2string(rep.counterexample, precision=4)}")
        sd = rep.notes.get("sampled_data_linear", {})
        if rep.sampled_counterexample is not None:
            print(f"sampled-data counterexample (not covered by this certificate): with a {sd['period_s']:g} s "
                  f"period, {sd['delay_periods']} periods of delay and a {sd['motor_tau_s']:g} s motor lag, "
                  f"u_NN = G s with ||G||_2 = {np.linalg.norm(rep.sampled_counterexample, 2):.4g} gives spectral "
                  f"radius {sd['spectral_radius_worst_linear_nn']:.5f} >= 1 (no NN: "
                  f"{sd['spectral_radius_nominal']:.5f}):\n{np.array2string(rep.sampled_counterexample, precision=4)}")
        print("VERDICT:", "PASS" if rep.passed else "FAIL")
    return 0 if rep.passed else 1


def _run_sampled(args: argparse.Namespace) -> int:
    from .check_sampled import check_sampled_certificate

    try:
        cert = load_sampled_certificate(args.certificate)
        v = load_vehicle(args.vehicle) if args.vehicle else None
        for k in ("multipliers", "z_scale"):
            if k not in cert.extra:
                raise CertificateError(f"{args.certificate}: missing field {k} (needed to re-assemble the decrease)")
        rep = check_sampled_certificate(cert, n_samples=max(args.samples, 1000), seed=args.seed, vehicle=v)
    except (CertificateError, VehicleError, ValueError) as e:
        print(f"rossgc check: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"passed": rep.passed, "items": rep.items}, indent=1))
    else:
        t = cert.timing
        print(f"{args.certificate} (schema 2, sampled data): L = {cert.lipschitz_bound:.4g}, level c = {cert.level:.4g}, "
              f"period {t['period_s']:g} s, delay {t['delay_periods']} periods, motor lag {t['motor_tau_s']:g} s, "
              f"integrators {'on' if cert.integral_gain is not None else 'off'}")
        print(rep.summary())
        if rep.counterexample is not None:
            print(f"sampled-data counterexample G (u_NN = G s), ||G||_2 = {np.linalg.norm(rep.counterexample, 2):.4g}:\n"
                  f"{np.array2string(rep.counterexample, precision=4)}")
        print("VERDICT:", "PASS" if rep.passed else "FAIL")
    return 0 if rep.passed else 1
