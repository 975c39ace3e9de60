"""Certification timings on this machine: one LMI solve, the sound bounds, the whole search.

    python tools/bench_certify.py [--vehicle vehicles/iris-codesign.toml] [--repeat 3]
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


if __name__ == "__main__":
    main()
