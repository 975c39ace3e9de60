"""``rossgc certify --sampled``: the schema-2 certificate of the loop as it runs (certify/sampled*.py),
with the gain designed at the control period (--lqr-weights, 7th weight: integral action) or taken
from the vehicle file, then the independent check (certify/check_sampled.py)."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from rossgc_mav.core.model import QuadModel, nominal_gain
from rossgc_mav.core.vehicle import Vehicle

from .check_sampled import check_sampled_certificate
from .lqi import dlqi_gain, parse_numbers, parse_weights
from .sampled import state_scale_from_groups
from .sampled_pipeline import Region, certificate_from_outcome, certify_sampled, norm_text

__all__ = ["checked_certificate", "run_sampled", "parse_region", "parse_state_norm"]


def parse_region(text: str | None, vehicle: Vehicle) -> Region:
    """'angle,yaw,rate,thrust_dev' [rad, rad, rad/s, N]; default 0.1, 0.1, 0.5 and 17 % of m g."""
    if text is None:
        return Region(0.1, 0.1, 0.5, 0.17 * vehicle.mass_kg * vehicle.gravity_m_s2)
    vals = parse_numbers(text, ("angle_rad", "yaw_rad", "rate_rad_s", "thrust_dev_N"), "--region", (4,))
    if max(vals[:2]) >= 1.5:
        raise ValueError(f"--region: the angles must stay below 1.5 rad, found {vals[:2]}")
    return Region(*vals)


def parse_state_norm(text: str | None) -> np.ndarray | None:
    """'pos,ang,vel,rate' [m, rad, m/s, rad/s] -> (12,) state_scale; None: the SI 2-norm."""
    if text is None:
        return None
    return state_scale_from_groups(*parse_numbers(text, ("pos_m", "ang_rad", "vel_m_s", "rate_rad_s"),
                                                  "--state-norm", (4,)))


def _options(args: argparse.Namespace) -> str:
    """The certify options besides the weights that shape the certificate, as typed (for the source line)."""
    out = ""
    if args.region:
        out += f" --region {args.region}"
    if getattr(args, "remainder_norm", "si") != "si":
        out += f" --remainder-norm {args.remainder_norm}"
    if getattr(args, "rate_room", None) is not None:
        out += f" --rate-room {args.rate_room:g}"
    if getattr(args, "state_norm", None):
        out += f" --state-norm {args.state_norm}"
    return out


def checked_certificate(vehicle: Vehicle, K, Ki, out, n_samples: int, progress=None):
    """(certificate, check report) of a successful certify_sampled outcome: the independent check run on it,
    its verdict and items written into the certificate (verified true only when it passes)."""
    cert = certificate_from_outcome(vehicle, K, Ki, out)
    rep = check_sampled_certificate(cert, n_samples=n_samples, progress=progress)
    return type(cert)(**{**cert.__dict__, "verified": rep.passed, "extra": {**cert.extra, "check": rep.items}}), rep


def run_sampled(args: argparse.Namespace, vehicle: Vehicle) -> int:
    from .design import write_codesigned_vehicle

    t0 = time.perf_counter()
    try:
        region = parse_region(args.region, vehicle)
        weights = parse_weights(args.lqr_weights) if args.lqr_weights else None
        rate_room = getattr(args, "rate_room", None)
        state_scale = parse_state_norm(getattr(args, "state_norm", None))
        if rate_room is not None and not 0.0 < rate_room < 1.0:
            raise ValueError(f"--rate-room must be in (0, 1), found {rate_room:g}")
    except ValueError as e:
        print(f"rossgc certify: {e}", file=sys.stderr)
        return 2
    model = QuadModel.from_vehicle(vehicle)
    if weights is not None:
        K, Ki = dlqi_gain(model, weights, vehicle.control_period_s)
        src = (f"discrete LQ{'I' if Ki is not None else 'R'} at {vehicle.control_period_s:g} s, weights "
               f"(q_pos, q_ang, q_vel, q_rate, r_T, r_tau{', q_int' if Ki is not None else ''}) = {list(weights)}, "
               "rossgc certify --sampled" + _options(args))
        out_toml = Path(args.gains_out or Path(args.vehicle).with_name(f"{vehicle.name}-lqi.toml"))
    else:
        K = nominal_gain(vehicle)
        Ki = None if vehicle.integral_gain is None else np.array(vehicle.integral_gain)
    out = certify_sampled(vehicle, K, Ki, region, progress=lambda m: print(m, file=sys.stderr),
                          remainder_norm=getattr(args, "remainder_norm", "si"), rate_room=rate_room,
                          state_scale=state_scale)
    if out.refused:
        print(f"rossgc certify: {out.refused}; nothing written", file=sys.stderr)
        return 1
    if weights is not None:  # the certificate covers the file the gain is written to
        vehicle = write_codesigned_vehicle(Path(args.vehicle), out_toml, K, {"source": src}, Ki=Ki)
        print(f"gain written to {out_toml} ({src})")
    cert, rep = checked_certificate(vehicle, K, Ki, out, args.check_samples,
                                    progress=lambda m: print(m, file=sys.stderr))
    cert.save(args.out)
    ext = out.level_info["extent_s"]
    print(f"L = {out.L:.4g} (decrease LMI feasible up to {out.L_margin:.4g}; norm: {norm_text(state_scale)}); "
          "level set reaches "
          f"±{min(ext[:3]):.3g} m position, ±{min(ext[3:5]):.3g} rad roll/pitch, ±{ext[5]:.3g} rad yaw, "
          f"±{min(ext[6:9]):.3g} m/s, ±{min(ext[9:12]):.3g} rad/s (limited by {out.level_info['binding']}); "
          f"timing {vehicle.control_period_s:g} s, {vehicle.actuation_delay_periods} periods delay, "
          f"{vehicle.motor_time_constant_s:g} s lag; {time.perf_counter() - t0:.0f} s")
    print(f"independent check: {'PASS' if rep.passed else 'FAIL'}\n{rep.summary()}")
    print(f"wrote {args.out} (verified: {str(rep.passed).lower()})")
    return 0 if rep.passed else 1
