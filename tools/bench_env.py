"""Environment throughput: steps/s of the single Gymnasium env and of the batched VecEnv
(random actions, auto-reset included). Benchmark script, not a test.

    python tools/bench_env.py [--seconds 3] [--num-envs 256]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from sim.batched_env import BatchedHoverEnv
from sim.env import make_env


def bench_single(seconds: float) -> float:
    env = make_env()
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(1000, 4)).astype(np.float32)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for a in actions:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        n += len(actions)
    return n / (time.perf_counter() - t0)


def bench_batched(seconds: float, num_envs: int) -> float:
    env = BatchedHoverEnv(num_envs)
    env.seed(0)
    env.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, size=(64, num_envs, 4)).astype(np.float32)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for a in actions:
            env.step_async(a)
            env.step_wait()
        n += len(actions) * num_envs
    return n / (time.perf_counter() - t0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--num-envs", type=int, nargs="+", default=[16, 256, 1024])
    a = p.parse_args(argv)
    print(f"single QuadHoverEnv (TimeLimit): {bench_single(a.seconds):,.0f} steps/s")
    for n in a.num_envs:
        print(f"BatchedHoverEnv num_envs={n}: {bench_batched(a.seconds, n):,.0f} steps/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
