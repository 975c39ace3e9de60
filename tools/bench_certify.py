"""Certification timings on this machine: one LMI solve, the sound bounds, the whole search (schema 1),
and the sampled-data certificate of a new vehicle file end to end (schema 2: design + search + check).

    python tools/bench_certify.py [--vehicle vehicles/iris-codesign.toml] [--repeat 3]
        [--sampled-vehicle vehicles/iris.toml] [--lqr-weights 10,10,3,1,0.1,10,1] [--region 0.12,0.1,1.0,6.0]
        [--remainder-norm z_scale] [--rate-room 0.9] [--check-samples 100000] [--no-sampled]
    (the sampled defaults: the shipped iris-sampled.json's region with its gain designed anew; jMAVSim's quad: --sampled-vehicle
    vehicles/jmavsim-quad.toml --lqr-weights 10,10,3,1,0.1,30,1 --region 0.1,0.1,1.0,3.5 --rate-room 0.5)
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from certify.bounds import box_from_groups, sound_bounds
from certify.lmi import assemble, solve_lmi
from certify.search import SearchConfig, search
from certify.variants import QC_VARIANTS
from rossgc_mav.core.model import QuadModel, nominal_gain
from rossgc_mav.core.paths import VEHICLES
from rossgc_mav.core.vehicle import load_vehicle


def _best(f, repeat):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t0)
    return min(ts), np.median(ts), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default=str(VEHICLES / "iris-codesign.toml"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--L", type=float, default=1.3)
    ap.add_argument("--sampled-vehicle", default=str(VEHICLES / "iris.toml"))
    ap.add_argument("--lqr-weights", default="10,10,3,1,0.1,10,1")
    ap.add_argument("--region", default="0.12,0.1,1.0,6.0")
    ap.add_argument("--remainder-norm", default="z_scale", choices=("si", "z_scale"))
    ap.add_argument("--rate-room", type=float, default=0.9)
    ap.add_argument("--check-samples", type=int, default=100_000, help="as rossgc certify checks")
    ap.add_argument("--no-sampled", action="store_true")
    args = ap.parse_args()
    v = load_vehicle(args.vehicle)
    m = QuadModel.from_vehicle(v)
    K = nominal_gain(v)
    lo, hi = box_from_groups(v.S0_half_width)
    print(f"vehicle {args.vehicle}, L = {args.L}, box S0")
    print("| what | best | median | size / result |")
    print("|---|---|---|---|")
    for structured, secant, splits in ((False, False, 4), (True, True, 4), (True, True, 6)):
        b_min, b_med, b = _best(lambda: sound_bounds(m, K, lo, hi, args.L, v.alpha_lower, v.alpha_upper,
                                                     structured=structured, splits=splits, secant=secant), args.repeat)
        print(f"| sound bounds (structured={structured}, secant={secant}, {splits}^6 sub-boxes) | "
              f"{b_min:.3f} s | {b_med:.3f} s | {int(np.sum(b.hi > b.lo))} uncertain entries |")
    for variant, nn_qc in (("structured", "l2"), ("tight", "l2"), ("structured", "per-entry")):
        b = sound_bounds(m, K, lo, hi, args.L, v.alpha_lower, v.alpha_upper,
                         structured=QC_VARIANTS[variant].structured, splits=4, secant=True)
        prob = assemble(m, K, b, args.L, v.alpha_lower, v.alpha_upper, variant, nn_qc)
        s_min, s_med, r = _best(lambda: solve_lmi(prob), args.repeat)
        print(f"| one LMI solve ({variant}/{nn_qc}, dim {prob.dim}) | {s_min:.2f} s | {s_med:.2f} s | "
              f"{'feasible' if r.feasible else 'infeasible'} |")
    cfg = SearchConfig(max_solves=20)
    t0 = time.perf_counter()
    res = search(m, K, v.L0, v.S0_half_width, v.alpha_lower, v.alpha_upper, cfg)
    dt = time.perf_counter() - t0
    print(f"| whole search (structured/l2, sound, {len(res.history)} solves) | {dt:.1f} s | - | "
          f"L* = {res.L:.3g}, S* = {np.round(res.half_widths, 3).tolist()} |")
    if not args.no_sampled:
        _bench_sampled(args)


def _bench_sampled(args) -> None:
    from certify.check_sampled import check_sampled_certificate
    from certify.cli_sampled import parse_region
    from certify.lqi import dlqi_gain, parse_weights
    from certify.sampled_pipeline import certificate_from_outcome, certify_sampled

    v = load_vehicle(args.sampled_vehicle)
    t0 = time.perf_counter()
    K, Ki = dlqi_gain(QuadModel.from_vehicle(v), parse_weights(args.lqr_weights), v.control_period_s)
    out = certify_sampled(v, K, Ki, parse_region(args.region, v), remainder_norm=args.remainder_norm,
                          rate_room=args.rate_room)
    t1 = time.perf_counter()
    if out.refused:
        print(f"| sampled-data certificate ({args.sampled_vehicle}) | {t1 - t0:.1f} s | - | refused: {out.refused} |")
        return
    rep = check_sampled_certificate(certificate_from_outcome(v, K, Ki, out), n_samples=args.check_samples)
    t2 = time.perf_counter()
    ext = out.level_info["extent_s"]
    print(f"| sampled-data certificate, design + search ({args.sampled_vehicle}, {len(out.history)} solves) | "
          f"{t1 - t0:.1f} s | - | L = {out.L:.3g}, level set ±{min(ext[:3]):.3g} m, ±{min(ext[3:5]):.3g} rad |")
    print(f"| its independent check ({args.check_samples:.0e} samples + ascent, 30-digit Cholesky) | {t2 - t1:.1f} s | - | "
          f"{'PASS' if rep.passed else 'FAIL'} |")


if __name__ == "__main__":
    main()
