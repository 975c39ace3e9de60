"""``rossgc certify``: search (L*, S*), write the certificate, run the independent check."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rossgc_mav.core.model import nominal_gain
from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.core.vehicle import VehicleError, load_vehicle

from .pipeline import certify
from .search import SearchConfig
from .variants import NN_QCS, QC_VARIANTS, help_text


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default=str(DEFAULT_VEHICLE), help="vehicle TOML (default: %(default)s)")
    p.add_argument("--variant", choices=tuple(QC_VARIANTS), default="structured",
                   help=f"sector QC of eq. (9): {help_text(QC_VARIANTS)}")
    p.add_argument("--nn-qc", choices=tuple(NN_QCS), default="l2", help=f"QC of the NN term: {help_text(NN_QCS)}")
    p.add_argument("--bounds", choices=("sound", "sampled"), default="sound", help="sector-bound method")
    p.add_argument("--jacobian", action="store_true",
                   help="bound the Jacobian itself (the paper) instead of the tighter secant matrix")
    p.add_argument("--L0", type=float, help="initial Lipschitz bound (default: the vehicle file's)")
    p.add_argument("--S0-scale", type=float, default=1.0, help="start from this multiple of the vehicle's S0")
    p.add_argument("--max-solves", type=int, default=40, help="LMI solve budget of the search")
    p.add_argument("--fix-L", action="store_true", help="keep L = L0 and grow only the box (a larger invariant set)")
    p.add_argument("--check-samples", type=int, default=100_000, help="states sampled by the check")
    p.add_argument("--design-gains", action="store_true",
                   help="co-design the nominal gain (LQR weights) to maximise the certified L; writes a vehicle file")
    p.add_argument("--lqr-weights", metavar="q_pos,q_ang,q_vel,q_rate,r_T,r_tau",
                   help="--design-gains with these weights only: discrete LQR at the vehicle's control period")
    p.add_argument("--candidates", metavar="FILE",
                   help="--design-gains over these weights: one 'q_pos,q_ang,q_vel,q_rate,r_T,r_tau' line each "
                        "(# comments), discrete LQR at the vehicle's control period")
    p.add_argument("--sampled", action="store_true",
                   help="certify the loop as it runs (schema 2: the vehicle's control period, actuation delay and "
                        "motor lag); with --lqr-weights (7th weight q_int: integral action) the gain is designed "
                        "at the control period and written to --gains-out (default vehicles/<name>-lqi.toml)")
    p.add_argument("--region", metavar="angle,yaw,rate,thrust_dev",
                   help="--sampled: where the sector bounds hold [rad, rad, rad/s, N of total thrust deviation] "
                        "(default 0.1,0.1,0.5 and 17 %% of m g)")
    p.add_argument("--remainder-norm", choices=("si", "z_scale"), default="si",
                   help="--sampled: norm of the Groenwall remainder bound: the SI 2-norm, or the 2-norm in the "
                        "SDP's z_scale units (does not mix m, rad and N; both sound) (default: %(default)s)")
    p.add_argument("--rate-room", type=float, metavar="FRACTION",
                   help="--sampled: shape the level set inside this share of the region's rate bound and keep "
                        "the rotor and command torques small enough for one period's drift to fit the rest "
                        "(default: the set inside 90 %% of the angle and rate bounds, torques not shaped)")
    p.add_argument("--state-norm", metavar="pos,ang,vel,rate",
                   help="--sampled: measure L in the weighted state norm ||s / scale||_2 with these scales [m, rad, "
                        "m/s, rad/s] (e.g. 0.2,0.1,0.3,0.5: L in N per typical deviation, the same whatever units a "
                        "policy's input uses) instead of the SI 2-norm (default)")
    p.add_argument("--gains-out", help="vehicle TOML written by --design-gains (default: vehicles/<name>-codesign.toml)")
    p.add_argument("--out", required=True, help="certificate JSON to write")


def run(args: argparse.Namespace) -> int:
    try:
        vehicle = load_vehicle(args.vehicle)
    except VehicleError as e:
        print(f"rossgc certify: {e}", file=sys.stderr)
        return 2
    if args.sampled:
        from .cli_sampled import run_sampled

        if args.design_gains or args.candidates:
            print("rossgc certify: --sampled designs with --lqr-weights only", file=sys.stderr)
            return 2
        return run_sampled(args, vehicle)
    if args.region:
        print("rossgc certify: --region needs --sampled", file=sys.stderr)
        return 2
    cfg = SearchConfig(qc_variant=args.variant, nn_qc=args.nn_qc, bounds_method=args.bounds,
                       secant=not args.jacobian, max_solves=args.max_solves, grow_L=not args.fix_L)
    if (args.lqr_weights or args.candidates) and not args.design_gains:
        print("rossgc certify: --lqr-weights / --candidates need --design-gains", file=sys.stderr)
        return 2
    if args.design_gains:
        from .design import CANDIDATES, design_gains, read_candidates, write_codesigned_vehicle
        from .lqi import parse_weights

        try:
            if args.lqr_weights:
                cands, discrete = [parse_weights(args.lqr_weights)], True
            elif args.candidates:
                cands, discrete = read_candidates(Path(args.candidates)), True
            else:
                cands, discrete = list(CANDIDATES), False
        except (OSError, ValueError) as e:
            print(f"rossgc certify: {e}", file=sys.stderr)
            return 2
        if any(len(w) == 7 for w in cands):
            print("rossgc certify: a 7th weight (q_int, integral action) needs the sampled-data certificate: "
                  "use --sampled", file=sys.stderr)
            return 2
        try:
            K, info = design_gains(vehicle, cfg, candidates=cands, discrete=discrete, progress=tqdm.write)
        except ValueError as e:  # every candidate refused by the sampled-data check
            print(f"rossgc certify: {e}", file=sys.stderr)
            return 1
        out_toml = Path(args.gains_out or Path(args.vehicle).with_name(f"{vehicle.name}-codesign.toml"))
        vehicle = write_codesigned_vehicle(Path(args.vehicle), out_toml, K, info)
        print(f"co-designed gain written to {out_toml} ({info['source']})")
    K = nominal_gain(vehicle)
    S0 = [h * args.S0_scale for h in vehicle.S0_half_width]
    with tqdm(total=cfg.max_solves, desc="certify", unit="LMI", file=sys.stderr) as bar:
        def progress(msg: str) -> None:
            if msg.startswith("L="):
                bar.update(1)
                bar.set_postfix_str(msg)
            else:
                tqdm.write(msg, file=sys.stderr)
        out = certify(vehicle, K, cfg, L0=args.L0, S0=S0, n_check_samples=args.check_samples, progress=progress)
    if out.certificate is None:
        print(f"rossgc certify: no feasible (L, S) found from L0={args.L0 or vehicle.L0}, S0={S0} "
              f"in {len(out.search.history)} solves; nothing written", file=sys.stderr)
        return 1
    cert = out.certificate
    cert.save(args.out)
    ext = np.sqrt(cert.level * np.diag(np.linalg.inv(cert.P)))  # what the invariant set reaches, per state
    print(f"L* = {cert.lipschitz_bound:.4g}; the level set reaches ±{ext[:3].min():.3g} m position, "
          f"±{ext[3:5].min():.3g} rad roll/pitch, ±{ext[5]:.3g} rad yaw, ±{ext[6:9].min():.3g} m/s, "
          f"±{ext[9:].min():.3g} rad/s (limited by {cert.extra['level_info']['binding']}); the box S* it lies in: "
          f"half-widths (pos, ang, vel, rate) = {[round(float(x), 4) for x in out.search.half_widths]}")
    print(f"independent check: {'PASS' if out.check.passed else 'FAIL'}\n{out.check.summary()}")
    print(f"wrote {args.out} (verified: {str(cert.verified).lower()})")
    return 0 if cert.verified else 1
