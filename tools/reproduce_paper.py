"""Reproduce the paper's certification setup (Tables 1-3, Table 2 PD gains, L0 = 1, S0 of §IV-B)
through every QC variant and bounds method, and check the paper's claimed L* = 1.2613.

    python tools/reproduce_paper.py [--max-solves 14] [--fast]

Prints a table: variant, NN QC, bounds method, L*, S* half-widths, level c, check verdict; then
the paper's claim with the independent linear-counterexample verdict (the G that refutes it).
"""
from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from certify.check import linear_counterexample
from certify.design import max_L_on_box
from certify.pipeline import certify
from certify.search import SearchConfig, feasibility
from certify.variants import NN_QCS, QC_VARIANTS
from rossgc_mav.core.model import QuadModel, pd_gain_matrix
from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.core.vehicle import load_vehicle

PAPER_L = 1.2613
PAPER_S = (1.892, 0.252, 1.892, 0.266)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default=str(DEFAULT_VEHICLE))
    ap.add_argument("--max-solves", type=int, default=14)
    ap.add_argument("--fast", action="store_true", help="only the l2 NN QC and sound bounds")
    args = ap.parse_args()
    v = load_vehicle(args.vehicle)
    model = QuadModel.from_vehicle(v)
    K = pd_gain_matrix(v.pd_gains)
    A_K, _ = model.closed_loop_linear(K)
    print(f"vehicle {args.vehicle}, Table 2 PD gains; max Re eig(A_K) = {np.linalg.eigvals(A_K).real.max():.4f}")
    nn_qcs = ("l2",) if args.fast else NN_QCS
    methods = ("sound",) if args.fast else ("sound", "sampled")
    rows = []
    for variant, nn_qc, method in itertools.product(QC_VARIANTS, nn_qcs, methods):
        # 'paper' is eq. (9) as written: Jacobian (not secant) bounds
        cfg = SearchConfig(qc_variant=variant, nn_qc=nn_qc, bounds_method=method, secant=variant != "paper",
                           max_solves=args.max_solves, min_L=1e-3)
        t0 = time.perf_counter()
        out = certify(v, K, cfg, n_check_samples=20_000)
        dt = time.perf_counter() - t0
        if out.certificate is None:
            L_last, S_last = out.search.history[-1][0], out.search.history[-1][1]
            rows.append((variant, nn_qc, method, "infeasible",
                         f"none down to L={L_last:.2g}, S={S_last[0] / v.S0_half_width[0]:.2g} S0", "-", "-", dt))
        else:
            c = out.certificate
            rows.append((variant, nn_qc, method, f"{c.lipschitz_bound:.4g}",
                         "[" + ", ".join(f"{x:.3g}" for x in out.search.half_widths) + "]", f"{c.level:.3g}",
                         "PASS" if out.check.passed else "FAIL", dt))
        print(" | ".join(str(x) if not isinstance(x, float) else f"{x:.0f} s" for x in rows[-1]), flush=True)
    print("\n| variant | NN QC | bounds | L* | S* half-widths (pos, ang, vel, rate) | c | check | time |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(str(x) if not isinstance(x, float) else f"{x:.0f} s" for x in r) + " |")
    # the paper's claim
    val, G, a = linear_counterexample(model, K, PAPER_L, v.alpha_lower, v.alpha_upper)
    print(f"\nPaper's claim L* = {PAPER_L}, S* = {PAPER_S}: linear counterexample search -> "
          f"max Re eig(A(alpha) + B(alpha) G) = {val:.4f} with ||G||_2 = {np.linalg.norm(G, 2):.4f} "
          f"-> {'REFUTED' if val >= 0 else 'not refuted'}")
    val01, G01, _ = linear_counterexample(model, K, 0.01, v.alpha_lower, v.alpha_upper)
    print(f"even L = 0.01: max Re eig = {val01:.5f} (||G||_2 = {np.linalg.norm(G01, 2):.4f}) -> "
          f"{'REFUTED' if val01 >= 0 else 'not refuted'}")
    print("counterexample G for L* = 1.2613 (u_NN = G s, rows = motors, columns = state order):")
    print(np.array2string(G, precision=3, suppress_small=True, max_line_width=160))
    for variant in QC_VARIANTS:
        cfg = SearchConfig(qc_variant=variant, nn_qc="l2", secant=variant != "paper")
        res, _ = feasibility(model, K, PAPER_L, PAPER_S, v.alpha_lower, v.alpha_upper, cfg)
        print(f"LMI at the paper's (L*, S*), variant {variant}/l2: {'feasible' if res.feasible else 'infeasible'} "
              f"(t = {res.t:.3g})")
    A, B = model.closed_loop_linear(K)
    hinf = max(np.linalg.norm(np.linalg.solve(1j * w * np.eye(12) - A, B), 2) for w in np.r_[0, np.logspace(-3, 3, 400)])
    print(f"small-gain limit of the linearised Table 2 loop (no alpha, no box): 1/||(sI - A_K)^-1 B0||_inf = {1 / hinf:.4g}")
    for frac in (1.0, 0.01):
        cfg = SearchConfig(qc_variant="structured", nn_qc="l2")
        L = max_L_on_box(model, K, np.array(v.S0_half_width) * frac, v.alpha_lower, v.alpha_upper, cfg,
                         L_hi=0.01, L_lo=1e-5, iters=8)
        print(f"largest L certified (structured/l2, sound) on {frac:g} x S0 with Table 2 gains: {L:.3g}")


if __name__ == "__main__":
    main()
