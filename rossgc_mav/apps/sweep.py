"""``rossgc sweep``: the trade-off study of nominal-gain softness x certified L x flight quality, on Ray.

For every candidate gain (discrete LQI weights on one vehicle file): design the gain at the control
period and certify the loop as it runs (schema 2, :mod:`certify.sampled_pipeline`, checked); for every
training seed: train a PPO policy on that gain (``rossgc train``); for every fraction of the certified L:
scale the policy into it (``rossgc train --scale-only``); for every evaluation seed: fly the 1.4 m step and
the Table 6 S-trajectory on the realistic SITL from the ground (``rossgc fly``'s :func:`fly_scenario`),
PD+NN governed, beside the same gain's PD alone (raw) and its certified nominal loop (governed, no NN).

    rossgc sweep --vehicle vehicles/iris.toml --weights 10,10,3,1,0.1,10,1 10,10,3,10,0.1,10,1 \\
        --L-fractions 0.5 0.98 --train-seeds 0 1 --eval-seeds 0 1 --timesteps 300000 --out runs/sweep

Every task writes its result (certificate, policy, one JSON per flight) under --out before it returns,
and a task whose result is there is not run again: an interrupted sweep resumes where it stopped, and
adding a candidate re-runs only what is new. Ray runs the tasks: a local instance by default (one CPU
each, --num-cpus of them at once), ``--address`` joins a running cluster (then --out must be a path every
node sees). Results: ``results.csv`` (one row per flight), ``summary.md`` (means over the evaluation
seeds, the pair the measurements pick) and ``tradeoff.png``.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rossgc_mav.core.paths import DATA_ROOT, RUNS

__all__ = ["add_arguments", "run", "pick"]

SCENARIOS = ("step", "s-traj")
COLUMNS = ("gain", "weights", "L_cert", "controller", "train_seed", "L_fraction", "L_policy", "eval_seed",
           "scenario", "rms_m", "max_m", "final_m", "settle_s", "path_done_s", "path_pct", "v_ok_pct", "fallbacks",
           "completed")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default=str(DATA_ROOT / "vehicles" / "iris.toml"),
                   help="vehicle TOML the gains are designed for (default %(default)s)")
    p.add_argument("--weights", nargs="+", default=["10,10,3,1,0.1,10,1"],
                   metavar="q_pos,q_ang,q_vel,q_rate,r_T,r_tau,q_int",
                   help="candidate discrete LQI weights, one gain each (default: the shipped Iris gain's)")
    p.add_argument("--region", default="0.12,0.1,1.0,6.0", help="certified region, as rossgc certify --region")
    p.add_argument("--remainder-norm", choices=("si", "z_scale"), default="z_scale")
    p.add_argument("--rate-room", type=float, default=0.9)
    p.add_argument("--certify-iters", type=int, default=6, help="bisection steps of the L search (default %(default)s)")
    p.add_argument("--check-samples", type=int, default=100_000, help="states of the independent check")
    p.add_argument("--L-fractions", nargs="+", type=float, default=[0.5, 0.98],
                   help="scale each policy into this share of its gain's certified L (each in (0, 1))")
    p.add_argument("--train-seeds", nargs="+", type=int, default=[0])
    p.add_argument("--timesteps", type=int, default=300_000, help="PPO steps per training run")
    p.add_argument("--lipschitz-aware", action="store_true",
                   help="train with rossgc train --lipschitz-aware at the largest share of the gain's certified L "
                        "(in the class by construction), then scale it to each share, up as well as down (it uses "
                        "its room); default: trained freely, then scaled down")
    p.add_argument("--n-envs", type=int, default=16, help="batched envs per training run")
    p.add_argument("--eval-seeds", nargs="+", type=int, default=[0])
    p.add_argument("--wind", type=float, default=None, metavar="M_S", help="mean wind [m/s] (default: the profile's)")
    p.add_argument("--mass-scale", type=float, default=1.0,
                   help="the flown plant's mass / the vehicle file's (e.g. 1.1; default %(default)s)")
    p.add_argument("--step-s", type=float, default=20.0, help="longest step flight [s simulated]")
    p.add_argument("--s-traj-s", type=float, default=25.0, help="longest S-trajectory flight [s simulated]")
    p.add_argument("--out", default=None, help="sweep directory (default runs/sweep-<UTC time>); re-use it to resume")
    p.add_argument("--address", default=None, help="Ray cluster to join (default: a local instance)")
    p.add_argument("--num-cpus", type=int, default=None, help="local Ray: CPUs (tasks at once; default all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


@dataclass(frozen=True)
class Plan:
    """What the sweep covers (the parsed options), passed to every task."""

    vehicle: str
    weights: tuple[str, ...]
    region: str
    remainder_norm: str
    rate_room: float
    certify_iters: int
    check_samples: int
    fractions: tuple[float, ...]
    train_seeds: tuple[int, ...]
    timesteps: int
    lipschitz_aware: bool
    n_envs: int
    eval_seeds: tuple[int, ...]
    wind: float | None
    mass_scale: float
    step_s: float
    traj_s: float
    out: str


def _plan(args) -> Plan:
    from certify.lqi import parse_weights

    for w in args.weights:
        if len(parse_weights(w)) != 7:
            raise ValueError(f"--weights {w}: the sweep designs LQI gains, 7 weights (the last q_int)")
    if not all(0 < f < 1 for f in args.L_fractions):
        raise ValueError(f"--L-fractions must each lie in (0, 1), found {args.L_fractions}")
    if not 0.5 <= args.mass_scale <= 2.0:
        raise ValueError(f"--mass-scale must be a mass ratio in [0.5, 2], found {args.mass_scale:g}")
    if args.timesteps <= 0 or args.certify_iters < 1 or args.check_samples < 1:
        raise ValueError("--timesteps, --certify-iters and --check-samples must be positive")
    out = Path(args.out) if args.out else RUNS / time.strftime("sweep-%Y%m%d-%H%M%S", time.gmtime())
    return Plan(str(Path(args.vehicle).resolve()), tuple(args.weights), args.region, args.remainder_norm,
                args.rate_room, args.certify_iters, args.check_samples, tuple(args.L_fractions),
                tuple(args.train_seeds), args.timesteps, args.lipschitz_aware, args.n_envs, tuple(args.eval_seeds),
                args.wind, args.mass_scale, args.step_s, args.s_traj_s, str(out.resolve()))


def _cached(path: Path, make):
    """The JSON at path, or make() written there first (atomically: a killed task leaves nothing)."""
    if path.exists():
        return json.loads(path.read_text())
    doc = make()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(path)
    return doc


# --- the tasks (plain functions; Ray runs them remotely) ----------------------------------------

def gain_id(weights: str) -> str:
    """The name of a candidate gain's files: its weights (so that a resumed sweep with another list of
    candidates finds each one's results, whatever its position)."""
    return "g" + weights.replace(",", "_")


def certify_gain(plan: Plan, i: int) -> dict:
    """Design gain i and certify it; {"gain", "weights", "vehicle", "certificate", "L", "extent_s", ...}
    or {"refused": why}."""
    gid = gain_id(plan.weights[i])
    def make():
        from certify.cli_sampled import checked_certificate, parse_region
        from certify.design import write_codesigned_vehicle
        from certify.lqi import dlqi_gain, parse_weights
        from certify.sampled_pipeline import certify_sampled
        from rossgc_mav.core.model import QuadModel
        from rossgc_mav.core.vehicle import load_vehicle

        base = load_vehicle(plan.vehicle)
        w = parse_weights(plan.weights[i])
        K, Ki = dlqi_gain(QuadModel.from_vehicle(base), w, base.control_period_s)
        d = Path(plan.out) / "gains"
        d.mkdir(parents=True, exist_ok=True)
        src = f"discrete LQI at {base.control_period_s:g} s, weights {list(w)}, rossgc sweep"
        vehicle = write_codesigned_vehicle(Path(plan.vehicle), d / f"{gid}.toml", K, {"source": src}, Ki=Ki)
        region = parse_region(plan.region, vehicle)
        t0 = time.perf_counter()
        out = certify_sampled(vehicle, K, Ki, region, iters=plan.certify_iters, remainder_norm=plan.remainder_norm,
                              rate_room=plan.rate_room)
        row = {"gain": gid, "weights": plan.weights[i], "vehicle": str(d / f"{gid}.toml")}
        if out.refused:
            return {**row, "refused": out.refused}
        cert, rep = checked_certificate(vehicle, K, Ki, out, plan.check_samples)
        cert.save(d / f"{gid}.json")
        if not rep.passed:
            return {**row, "refused": f"the independent check failed: {rep.summary()}"}
        return {**row, "certificate": str(d / f"{gid}.json"), "L": out.L, "extent_s": out.level_info["extent_s"],
                "binding": out.level_info["binding"], "spectral_radius": out.spectral_radius,
                "certify_s": time.perf_counter() - t0}
    return _cached(Path(plan.out) / "gains" / f"{gid}.done.json", make)


def train_policy(plan: Plan, gain: dict, seed: int) -> dict:
    """PPO on gain's vehicle file; {"raw": path, ...} or {"refused": ...} passed on."""
    if "refused" in gain:
        return gain
    tag = f"s{seed}" + ("-lipaware" if plan.lipschitz_aware else "")  # another training, other files

    def make():
        from rossgc_mav.apps import train as train_app

        p = argparse.ArgumentParser()
        train_app.add_arguments(p)
        raw = Path(plan.out) / "policies" / f"{gain['gain']}-{tag}_raw.npz"
        args = p.parse_args(["--vehicle", gain["vehicle"], "--timesteps", str(plan.timesteps), "--seed", str(seed),
                             "--n-envs", str(plan.n_envs), "--entropy-weight", "0", "--normalize-advantage",
                             "--no-progress", "--checkpoint-every", str(10 ** 12), "--out", str(raw),
                             "--run-dir", str(Path(plan.out) / "train" / raw.stem)]
                            + (["--lipschitz-aware", repr(max(plan.fractions) * gain["L"])]
                               if plan.lipschitz_aware else []))
        t0 = time.perf_counter()
        train_app.train(args)
        return {"raw": str(raw), "train_s": time.perf_counter() - t0}
    return {**gain, "train_seed": seed, "tag": tag,
            **_cached(Path(plan.out) / "policies" / f"{gain['gain']}-{tag}.done.json", make)}


def _fly(plan: Plan, gain: dict, policy: str | None, nn: bool, governed: bool, eval_seed: int, name: str) -> list[dict]:
    from rossgc_mav.apps.fly import Scenario, fly_scenario, profile_named
    from rossgc_mav.artifacts.flight_setup import load_setup

    setup = load_setup(gain["vehicle"], gain["certificate"], policy)
    out = Path(plan.out) / "flights" / name
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for kind, dur in (("step", plan.step_s), ("s-traj", plan.traj_s)):
        sc = Scenario(kind.replace("-", "_"), kind, nn, governed, dur)
        m = fly_scenario(sc, setup, out, "random", "sensors", eval_seed, plots=False,
                         profile=profile_named("realistic", plan.wind), mass_scale=plan.mass_scale)
        rows.append({"scenario": kind, "rms_m": m["rms_error_m"], "max_m": m["max_error_m"],
                     "final_m": m["final_error_m"], "settle_s": m["settling_s"], "path_done_s": m["path_done_s"],
                     "path_pct": m["path_pct"], "v_ok_pct": m["certified_pct"], "fallbacks": m["fallbacks"],
                     "completed": m["completed"]})
    return rows


def evaluate_nominal(plan: Plan, gain: dict, eval_seed: int) -> list[dict]:
    """The gain without NN: PD alone (raw references) and the certified nominal loop (governed)."""
    if "refused" in gain:
        return []
    out = []
    for controller, governed in (("PD", False), ("nominal governed", True)):
        name = f"{gain['gain']}-{'nominal' if governed else 'pd'}-e{eval_seed}"
        rows = _cached(Path(plan.out) / "flights" / f"{name}.json",
                       lambda: {"rows": _fly(plan, gain, None, False, governed, eval_seed, name)})["rows"]
        out += [{**_row_head(gain), "controller": controller, "train_seed": "", "L_fraction": 0.0, "L_policy": 0.0,
                 "eval_seed": eval_seed, **r} for r in rows]
    return out


def evaluate_policy(plan: Plan, trained: dict, fraction: float, eval_seed: int) -> list[dict]:
    """trained's policy scaled into fraction x L, flown PD+NN governed."""
    if "refused" in trained:
        return []
    from rossgc_mav.apps.train import scale_policy

    stem = f"{trained['gain']}-{trained['tag']}-f{fraction:g}"
    scaled = Path(plan.out) / "policies" / f"{stem}.npz"
    info = _cached(Path(plan.out) / "policies" / f"{stem}.done.json",
                   lambda: scale_policy(trained["raw"], trained["certificate"], scaled, margin=fraction,
                                        up=plan.lipschitz_aware))
    name = f"{stem}-e{eval_seed}"
    rows = _cached(Path(plan.out) / "flights" / f"{name}.json",
                   lambda: {"rows": _fly(plan, trained, str(scaled), True, True, eval_seed, name)})["rows"]
    controller = "PD+NN governed" + (" (Lipschitz-aware)" if plan.lipschitz_aware else "")
    return [{**_row_head(trained), "controller": controller, "train_seed": trained["train_seed"],
             "L_fraction": fraction, "L_policy": info["L_scaled"], "eval_seed": eval_seed, **r} for r in rows]


def _row_head(gain: dict) -> dict:
    return {"gain": gain["gain"], "weights": gain["weights"], "L_cert": gain["L"]}


# --- the driver ------------------------------------------------------------------------------------

def _submit(plan: Plan, ray):
    """Every task as a Ray future (dependencies passed as futures: Ray runs each once its inputs are done)."""
    rc, rt, rn, rp = (ray.remote(num_cpus=1)(f) for f in (certify_gain, train_policy, evaluate_nominal,
                                                          evaluate_policy))
    gains = [rc.remote(plan, i) for i in range(len(plan.weights))]
    leaves = []
    for g in gains:
        leaves += [rn.remote(plan, g, e) for e in plan.eval_seeds]
        for s in plan.train_seeds:
            t = rt.remote(plan, g, s)
            leaves += [rp.remote(plan, t, f, e) for f in plan.fractions for e in plan.eval_seeds]
    return gains, leaves


def run(args) -> int:
    try:
        plan = _plan(args)
    except ValueError as e:
        print(f"rossgc sweep: {e}", file=sys.stderr)
        return 2
    try:
        import ray
    except ImportError:
        print("rossgc sweep: needs Ray (pip install -e '.[train]')", file=sys.stderr)
        return 2
    out = Path(plan.out)
    clash = _resume_clash(out / "plan.json", plan)
    if clash:
        print(f"rossgc sweep: {out} was made with {clash}: its results would not be this sweep's "
              "(another --out, or the same options)", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    (out / "plan.json").write_text(json.dumps(plan.__dict__, indent=1) + "\n")
    t0 = time.perf_counter()
    ray.init(address=args.address, num_cpus=None if args.address else args.num_cpus, include_dashboard=False,
             log_to_driver=False, runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})
    try:
        gains, leaves = _submit(plan, ray)
        failed: list[str] = []
        rows = _gather(ray, leaves, not args.no_progress, failed)
        certs = []
        for g in gains:
            try:
                certs.append(ray.get(g))
            except Exception as e:
                failed.append(str(e).strip().splitlines()[-1][:300])
    finally:
        ray.shutdown()
    _write_csv(out / "results.csv", rows)
    text = summary(certs, rows)
    (out / "summary.md").write_text(text)
    _plot(out / "tradeoff.png", rows)
    print(text)
    print(f"rossgc sweep: {len(rows)} flights in {out} ({time.perf_counter() - t0:.0f} s)"
          + (f"; {len(failed)} tasks failed (run again to retry them)" if failed else ""))
    return 0 if not failed and all(r["completed"] for r in rows) and not any("refused" in c for c in certs) else 1


# what shapes a cached result: a sweep directory is resumed only with the same values (the candidate and
# seed lists may change: each result is named by its own candidate and seeds)
_SHAPING = {"vehicle": "--vehicle", "region": "--region", "remainder_norm": "--remainder-norm",
            "rate_room": "--rate-room", "certify_iters": "--certify-iters", "check_samples": "--check-samples",
            "timesteps": "--timesteps", "n_envs": "--n-envs", "wind": "--wind", "mass_scale": "--mass-scale",
            "step_s": "--step-s",
            "traj_s": "--s-traj-s"}


def _resume_clash(path: Path, plan: Plan) -> str | None:
    """'--field old value' when the sweep directory's plan.json differs from plan in a shaping field."""
    if not path.exists():
        return None
    old = json.loads(path.read_text())
    for k, option in _SHAPING.items():
        if k in old and old[k] != getattr(plan, k):
            return f"{option} {old[k]} (now {getattr(plan, k)})"
    return None


def _gather(ray, futures, progress: bool, failed: list) -> list[dict]:
    """The rows of every finished trial; the failures' last lines appended to ``failed``."""
    from tqdm import tqdm

    rows, pending = [], list(futures)
    with tqdm(total=len(pending), desc="sweep", unit="eval", disable=not progress, file=sys.stderr) as bar:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                rows += ray.get(done[0])
            except Exception as e:  # one failed trial: the others go on, a re-run retries it (nothing was cached)
                failed.append(str(e).strip().splitlines()[-1][:300])
                print(f"rossgc sweep: a trial failed: {failed[-1]}", file=sys.stderr)
            bar.update(1)
    return sorted(rows, key=lambda r: (r["gain"], r["controller"], str(r["train_seed"]), r["L_fraction"],
                                       r["eval_seed"], r["scenario"]))


def _write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)


def _mean(rows, key) -> float:
    vals = [r[key] for r in rows if r[key] is not None and r[key] != ""]
    return float(np.mean(vals)) if vals else float("nan")


def _groups(rows):
    """{(gain, controller, train seed, fraction, scenario): the rows over the evaluation seeds}"""
    out: dict = {}
    for r in rows:
        out.setdefault((r["gain"], r["controller"], str(r["train_seed"]), r["L_fraction"], r["scenario"]), []).append(r)
    return out


def pick(rows: list[dict], scenario: str = "s-traj") -> tuple | None:
    """The (gain, train seed, fraction) whose governed PD+NN flights of ``scenario`` get furthest along the
    path (mean path %, then the lower mean RMS error: a reference that crawls is easy to track) among
    those with V <= c on at least 99 % of steps (None when none has)."""
    best = None
    for (g, c, s, f, sc), rs in _groups(rows).items():
        if not c.startswith("PD+NN") or sc != scenario or _mean(rs, "v_ok_pct") < 99.0:
            continue
        key = (-round(_mean(rs, "path_pct"), 1), _mean(rs, "rms_m"))
        if best is None or key < best[0]:
            best = (key, g, s, f)
    return None if best is None else best[1:]


def summary(certs: list[dict], rows: list[dict]) -> str:
    lines = ["| gain | weights | certified L | level set (pos m, att rad) | limited by |", "|---|---|---|---|---|"]
    for c in certs:
        if "refused" in c:
            lines.append(f"| {c['gain']} | {c['weights']} | refused | - | {c['refused'][:80]} |")
        else:
            e = c["extent_s"]
            lines.append(f"| {c['gain']} | {c['weights']} | {c['L']:.4g} | ±{min(e[:3]):.3g}, ±{min(e[3:5]):.3g} | "
                         f"{c['binding']} |")
    lines += ["", "| gain | controller | train seed | L fraction | scenario | RMS m | NN vs nominal % | final m | "
                  "path % | "
                  "path done s | V<=c % | flights |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    groups = _groups(rows)
    for (g, c, s, f, sc), rs in groups.items():
        nominal = groups.get((g, "nominal governed", "", 0.0, sc))
        gain_pct = ("-" if not c.startswith("PD+NN") or not nominal else
                    f"{100 * (1 - _mean(rs, 'rms_m') / _mean(nominal, 'rms_m')):+.1f}")  # RMS reduction by the NN
        lines.append(f"| {g} | {c} | {s or '-'} | {f:g} | {sc} | {_mean(rs, 'rms_m'):.3f} | {gain_pct} | "
                     f"{_mean(rs, 'final_m'):.3f} | {_mean(rs, 'path_pct'):.1f} | {_mean(rs, 'path_done_s'):.2f} | "
                     f"{_mean(rs, 'v_ok_pct'):.1f} | {len(rs)} |")
    best = pick(rows)
    lines += ["", "picked (furthest along the S-trajectory, then lowest RMS, among governed PD+NN with V <= c on "
                  ">= 99 % of steps): "
              + ("none qualifies" if best is None else
                 f"gain {best[0]}, train seed {best[1]}, L fraction {best[2]:g}"),
              ""]
    return "\n".join(lines)


def _plot(path: Path, rows: list[dict]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, sc in zip(axes, SCENARIOS):
        for g in sorted({r["gain"] for r in rows}):
            # the nominal loop at 0, then each share of L, each a mean over training and evaluation seeds
            mine = [r for r in rows if r["gain"] == g and r["scenario"] == sc and r["controller"] != "PD"]
            xs = sorted({r["L_fraction"] for r in mine})
            if xs:
                ax.plot(xs, [_mean([r for r in mine if r["L_fraction"] == x], "rms_m") for x in xs], "o-",
                        label=g)
        ax.set(title=sc, xlabel="share of the certified L", ylabel="RMS error [m] (governed)")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
