"""Benchmark of the Lipschitz estimators on the 12-64x5-4 actor shape (and on policies/*.npz).

    python tools/bench_lipschitz.py [--seeds 3] [--repeat 3] [--clarabel]

For each net: LipSDP-Neuron time (median of --repeat), Newton steps and gap, ECLipsE-Fast time and
its excess over LipSDP, the sampled lower bound. Random nets use PyTorch's default Linear init
(U(+-1/sqrt(in)) weights and biases) and SB3's actor init (orthogonal, gain sqrt 2, last layer 0.01).
--clarabel adds the generic route for comparison: the same SDP handed to Clarabel as one dense PSD
cone (svec data assembled with scipy.sparse), on nets small enough for it to finish.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from certify.lipschitz import eclipse_fast, sampled_lower_bound, solve_lipsdp_neuron
from rossgc_mav.core.paths import POLICIES
from rossgc_mav.artifacts.policy import PolicyError, load_policy

ACTOR = (12, 64, 64, 64, 64, 64, 4)


def torch_default(sizes, rng):
    W = [rng.uniform(-1, 1, (o, i)) / np.sqrt(i) for i, o in zip(sizes[:-1], sizes[1:])]
    b = [rng.uniform(-1, 1, o) / np.sqrt(i) for i, o in zip(sizes[:-1], sizes[1:])]
    return W, b


def sb3_orthogonal(sizes, rng):
    W = []
    for k, (i, o) in enumerate(zip(sizes[:-1], sizes[1:])):
        q, r = np.linalg.qr(rng.normal(size=(max(i, o), min(i, o))))
        q = q * np.sign(np.diag(r))
        W.append((q if o >= i else q.T)[:o, :i] * (0.01 if k == len(sizes) - 2 else np.sqrt(2)))
    return W, [np.zeros(o) for o in sizes[1:]]


def _median_time(f, repeat: int):
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return out, statistics.median(times)


def bench_net(name: str, W, b, repeat: int) -> dict:
    r, t_sdp = _median_time(lambda: solve_lipsdp_neuron(W), repeat)
    e, t_ecl = _median_time(lambda: eclipse_fast(W), max(repeat, 20))
    lb = sampled_lower_bound(W, b)
    return dict(net=name, lipsdp=r.lipschitz, t_lipsdp=t_sdp, steps=r.iterations, gap=r.gap, eclipse=e,
                t_eclipse=t_ecl, excess=e / r.lipschitz - 1, lower=lb)


def clarabel_dense(W) -> tuple[float, float]:
    """(L, seconds) of the same LipSDP-Neuron SDP with one PSD cone in Clarabel's scaled svec
    (upper triangle, column-major, off-diagonals times sqrt 2): A x + s = b, s in PSD."""
    import clarabel
    import scipy.sparse as sp
    n0, hidden = W[0].shape[1], [w.shape[0] for w in W[:-1]]
    starts = np.concatenate([[0], np.cumsum([n0] + hidden)])
    N = int(starts[-1])
    idx = lambda i, j: j * (j + 1) // 2 + i  # noqa: E731  (i <= j)
    rows, cols, vals = list(idx(np.arange(n0), np.arange(n0))), [0] * n0, [1.0] * n0
    v = 1
    for k, Wp in enumerate(W[:-1]):
        for r in range(Wp.shape[0]):
            p = starts[k + 1] + r
            c = starts[k] + np.arange(Wp.shape[1])
            rows += [idx(p, p)] + list(idx(c, p))
            cols += [v] * (1 + len(c))
            vals += [2.0] + list(-np.sqrt(2) * Wp[r])
            v += 1
    d = N * (N + 1) // 2
    A = sp.csc_matrix((-np.array(vals), (rows, cols)), shape=(d, v))
    bvec = np.zeros(d)
    G = W[-1].T @ W[-1]
    i, j = np.triu_indices(hidden[-1])
    bvec[idx(starts[-2] + i, starts[-2] + j)] = -G[i, j] * np.where(i == j, 1.0, np.sqrt(2))
    q = np.zeros(v)
    q[0] = 1.0
    s = clarabel.DefaultSettings()
    s.verbose = False
    t = time.perf_counter()
    sol = clarabel.DefaultSolver(sp.csc_matrix((v, v)), q, A, bvec, [clarabel.PSDTriangleConeT(N)], s).solve()
    return float(np.sqrt(sol.x[0])), time.perf_counter() - t


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--clarabel", action="store_true", help="also time the generic dense-cone Clarabel route")
    args = p.parse_args(argv)
    nets = []
    for seed in range(args.seeds):
        for init, make in (("torch", torch_default), ("sb3", sb3_orthogonal)):
            nets.append((f"5x64 {init} seed {seed}", *make(ACTOR, np.random.default_rng(seed))))
    for path in sorted(POLICIES.glob("*.npz")):
        try:
            pol = load_policy(path)
        except PolicyError as e:
            print(f"skipped: {e}")
            continue
        nets.append((f"{path.name} {'-'.join(map(str, pol.layer_sizes))}", list(pol.weights), list(pol.biases)))
    print(f"{'net':36s} {'LipSDP':>10s} {'t_SDP':>7s} {'steps':>5s} {'gap':>8s} {'ECLipsE':>10s} "
          f"{'t_ECL':>8s} {'ECL/SDP-1':>9s} {'lower':>10s}")
    for name, W, b in nets:
        r = bench_net(name, W, b, args.repeat)
        print(f"{name:36s} {r['lipsdp']:10.5g} {r['t_lipsdp']:6.2f}s {r['steps']:5d} {r['gap']:8.1e} "
              f"{r['eclipse']:10.5g} {r['t_eclipse'] * 1e3:6.2f}ms {r['excess']:9.1%} {r['lower']:10.5g}")
    if args.clarabel:
        print("\ngeneric route: one dense PSD cone in Clarabel vs the structured barrier")
        for sizes in ((12, 16, 16, 4), (12, 32, 32, 4), (12, 64, 4)):
            W, _ = torch_default(sizes, np.random.default_rng(0))
            Lc, tc = clarabel_dense(W)
            r, ts = _median_time(lambda: solve_lipsdp_neuron(W), 1)
            print(f"  {'-'.join(map(str, sizes)):14s} Clarabel {Lc:.6g} in {tc:6.2f}s   "
                  f"structured {r.lipschitz:.6g} in {ts:5.2f}s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
