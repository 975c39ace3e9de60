"""How far a schema-2 certificate's L is from the most any certificate of its form can give the same gain:
the small-gain ceiling 1 / ||(zI - A)^-1 B||_inf of the lifted hover loop (certify.sampled.small_gain_limit),
beside the certified L and the spectral radius with the vehicle's timing; then the same two numbers for
other discrete LQI weights on a vehicle (no SDP: a second or so each).

    python tools/bench_sampled_ceiling.py [--certificates certificates/iris-sampled.json ...]
        [--vehicle vehicles/iris.toml --weights 10,10,3,1,0.1,10,1 10,10,3,10,0.1,10,1 ...]
        [--search 150 --decades 2 --seed 1]

--search N: N random LQI weight vectors, each weight the shipped one times 10^U(-decades, decades), the
largest ceilings among the stable ones: how high any gain of that family lets L go on the loop as it runs.
"""
from __future__ import annotations

import argparse

import numpy as np

from certify.lqi import dlqi_gain, parse_weights
from certify.sampled import Timing, small_gain_limit, spectral_radius, timing_of
from rossgc_mav.artifacts.flight_setup import default_vehicle
from rossgc_mav.artifacts.sampled_certificate import load_sampled_certificate
from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.paths import DATA_ROOT
from rossgc_mav.core.vehicle import load_vehicle

SHIPPED = ("certificates/iris-sampled.json", "certificates/iris-sampled-maxL.json",
           "certificates/jmavsim-quad-sampled.json")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--certificates", nargs="*", default=list(SHIPPED))
    ap.add_argument("--vehicle", default="vehicles/iris.toml", help="vehicle for --weights")
    ap.add_argument("--weights", nargs="*", default=["10,10,3,1,0.1,10,1", "10,10,3,10,0.1,10,1",
                                                       "10,100,3,10,0.1,10,1", "10,10,30,10,0.1,10,1"])
    ap.add_argument("--search", type=int, default=0, metavar="N", help="random weight vectors to try (default: none)")
    ap.add_argument("--decades", type=float, default=2.0, help="--search: spread of each weight, decades either way")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    print("certificate                              L cert   ceiling  L/ceiling  spectral radius")
    for rel in a.certificates:
        cert = load_sampled_certificate(DATA_ROOT / rel)
        m = QuadModel.from_vehicle(load_vehicle(default_vehicle(str(DATA_ROOT / rel))))  # the file it names
        t = Timing(cert.timing["period_s"], cert.timing["delay_periods"], cert.timing["motor_tau_s"])
        ceil, _ = small_gain_limit(m, cert.nominal_gain, cert.integral_gain, t)
        rho = spectral_radius(m, cert.nominal_gain, cert.integral_gain, t)
        print(f"{rel:38s} {cert.lipschitz_bound:8.4f} {ceil:9.4f} {cert.lipschitz_bound / ceil:9.3f}  {rho:.5f}")
    v = load_vehicle(DATA_ROOT / a.vehicle)
    m, t = QuadModel.from_vehicle(v), timing_of(v)
    print(f"\n{a.vehicle}: discrete LQI at {t.period_s:g} s, delay {t.delay_periods}, lag {t.motor_tau_s:g} s")
    print("weights (q_pos,q_ang,q_vel,q_rate,r_T,r_tau,q_int)   ceiling  spectral radius")
    for w in a.weights:
        K, Ki = dlqi_gain(m, parse_weights(w), t.period_s)
        ceil, _ = small_gain_limit(m, K, Ki, t)
        print(f"{w:52s} {ceil:8.4f}  {spectral_radius(m, K, Ki, t):.5f}")
    if a.search:
        _search(m, t, a.search, a.decades, a.seed)
    print("\nceiling: no certificate with one quadratic V and |u_NN| <= L |s| exceeds it for that gain "
          "(bounded-real lemma at the hover centre, before alpha, sector bounds and the remainder)")


def _search(m, t, n: int, decades: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    base = np.log10(parse_weights("10,10,3,1,0.1,10,1"))
    found = []
    for _ in range(n):
        w = 10 ** (base + rng.uniform(-decades, decades, len(base)))
        K, Ki = dlqi_gain(m, tuple(w), t.period_s)
        rho = spectral_radius(m, K, Ki, t)
        if rho < 1.0:
            found.append((small_gain_limit(m, K, Ki, t, n_grid=200)[0], rho, w))
    found.sort(key=lambda f: -f[0])
    print(f"\nrandom search: {n} weight vectors within {decades:g} decades of 10,10,3,1,0.1,10,1, {len(found)} stable; "
          "the largest ceilings:")
    for ceil, rho, w in found[:5]:
        print(f"{','.join(f'{x:.3g}' for x in w):52s} {ceil:8.4f}  {rho:.5f}")


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    main()
