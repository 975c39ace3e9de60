"""``rossgc lipschitz policies/NAME.npz [--json]``: every Lipschitz estimate of a policy file,
the paper's Table 5 (inf-norm product vs LipSDP) with the tighter and the lower bounds beside it,
all in the policy's own state norm (its ``state_scale``, or the SI 2-norm).

Exit status: 0 fine; 1 the file's stored lipschitz_lipsdp is below what LipSDP-Neuron gives now
(the stored bound is not reproducible) or the policy does not meet --certificate; 2 bad input.
"""
from __future__ import annotations

import json
import sys
import time

from rossgc_mav.artifacts.certificate import CertificateError
from rossgc_mav.artifacts.policy import (PolicyError, check_against_certificate, describe_norm, load_policy,
                                        weights_in_norm)
from rossgc_mav.artifacts.sampled_certificate import load_any_certificate

from .lipschitz import (LipschitzError, eclipse_fast, inf_norm_product, sampled_lower_bound, solve_lipsdp_neuron,
                        spectral_product)

STORED_RTOL = 1e-5  # stored bound may sit this far below a fresh solve (solver tolerance)


def add_arguments(p) -> None:
    p.add_argument("policy", help="policy .npz (see rossgc_mav/policy.py)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--box", type=float, default=10.0,
                   help="half-width of the state box sampled for the lower bound (SI units, default 10)")
    p.add_argument("--samples", type=int, default=4096, help="random states for the lower bound (default 4096)")
    p.add_argument("--certificate", default=None,
                   help="also check the policy against this certificate, schema 1 or 2 (its norm, L and sha256)")


def estimates(policy, box: float = 10.0, samples: int = 4096) -> dict:
    """All estimates of a loaded policy in its state norm: {name: (value, seconds)}. The lower bound
    samples the SI box [-box, box]."""
    W, b = weights_in_norm(policy.weights, policy.state_scale), list(policy.biases)
    if policy.state_scale is not None:
        box = box / policy.state_scale  # the net's input is y = s / state_scale
    out = {}
    for name, f in (("inf_norm_product", lambda: inf_norm_product(W)),
                    ("spectral_product", lambda: spectral_product(W)),
                    ("eclipse_fast", lambda: eclipse_fast(W)),
                    ("lipsdp_neuron", lambda: solve_lipsdp_neuron(W)),
                    ("sampled_lower_bound", lambda: sampled_lower_bound(W, b, n_samples=samples, box=box))):
        t = time.perf_counter()
        v = f()
        out[name] = (v, time.perf_counter() - t)
    return out


def run(args) -> int:
    try:
        policy = load_policy(args.policy)
        L_cert = cert_ok = None
        if args.certificate:
            cert = load_any_certificate(args.certificate)
            L_cert = cert.lipschitz_bound
            try:
                check_against_certificate(policy, args.certificate, L_cert, getattr(cert, "state_scale", None))
                cert_ok = True
            except PolicyError as e:
                cert_ok = str(e)
        est = estimates(policy, box=args.box, samples=args.samples)
    except (PolicyError, CertificateError, LipschitzError) as e:
        print(f"rossgc lipschitz: {e}", file=sys.stderr)
        return 2
    sdp = est["lipsdp_neuron"][0]
    L = sdp.lipschitz
    stored_ok = policy.lipschitz_lipsdp >= L * (1 - STORED_RTOL)
    doc = {
        "policy": args.policy,
        "layers": list(policy.layer_sizes),
        "norm": describe_norm(policy.state_scale),
        "state_scale": None if policy.state_scale is None else policy.state_scale.tolist(),
        **{k: (v.lipschitz if k == "lipsdp_neuron" else v) for k, (v, _) in est.items()},
        "seconds": {k: s for k, (_, s) in est.items()},
        "lipsdp_gap": sdp.gap if sdp.gap < float("inf") else None,  # None: fell back to the start point
        "inf_over_lipsdp": est["inf_norm_product"][0] / L if L > 0 else None,
        "stored_lipschitz_lipsdp": policy.lipschitz_lipsdp,
        "stored_lipschitz_inf_product": policy.lipschitz_inf_product,
        "scale": policy.scale,
        "stored_bound_ok": stored_ok,
        "lower_bound_box": args.box,
    }
    if args.certificate:
        doc.update(certificate=args.certificate, certificate_L=L_cert, certificate_ok=cert_ok is True)
    if args.json:
        print(json.dumps(doc, indent=1))
    else:
        _table(doc, est, cert_ok)
    return 0 if stored_ok and cert_ok in (None, True) else 1


def _table(doc: dict, est: dict, cert_ok) -> None:
    print(f"{doc['policy']}: layers {'-'.join(map(str, doc['layers']))}, scale {doc['scale']:.6g}")
    print(f"  norm: {doc['norm']}")
    rows = [("inf-norm product (l_inf, original ROSS-GC)", "inf_norm_product"),
            ("spectral-norm product", "spectral_product"),
            ("ECLipsE-Fast", "eclipse_fast"),
            ("LipSDP-Neuron", "lipsdp_neuron"),
            (f"sampled lower bound (box +-{doc['lower_bound_box']:g})", "sampled_lower_bound")]
    print(f"  {'estimate':44s} {'L':>12s} {'time':>9s}")
    for label, key in rows:
        print(f"  {label:44s} {doc[key]:12.6g} {est[key][1]:8.3f}s")
    if doc["inf_over_lipsdp"] is not None:
        print(f"  {'inf-norm / LipSDP (paper Table 5: 2920 / 1.2608)':44s} {doc['inf_over_lipsdp']:12.4g}")
    gap = doc["lipsdp_gap"]
    print(f"  LipSDP relative gap to the SDP optimum <= {gap:.1e}" if gap is not None
          else "  LipSDP: barrier did not converge, bound from its (feasible) start point")
    verdict = "ok" if doc["stored_bound_ok"] else "BELOW the LipSDP-Neuron bound: not reproducible"
    print(f"  stored lipschitz_lipsdp {doc['stored_lipschitz_lipsdp']:.6g} ({verdict}), "
          f"stored inf-norm product {doc['stored_lipschitz_inf_product']:.6g}")
    if cert_ok is not None:
        print(f"  certificate {doc['certificate']} (L* = {doc['certificate_L']:.6g}): "
              f"{'policy meets it' if cert_ok is True else cert_ok}")
