"""Nominal-only vs nominal + NN in the model (paper §V; the nominal law is the vehicle's K: the
Table 2 PD law for vehicles/iris.toml, the co-designed LQR gain for iris-codesign.toml):
(a) step from the origin to [1.4, 0, 0] m,
(b) the Table 6 S-trajectory (minimum-snap reference, the next sample's position as the
target, §V-B), (c) a fixed set of hover references drawn like the training resets (for
comparing policies on one evaluation set). Same explicit-Euler integration as the training env
(sim.env.HoverTask.euler_step), alpha drawn uniformly in the vehicle's box at every step; every
controller sees the same alpha sequence.

    python tools/evaluate_policy.py --vehicle vehicles/iris-codesign.toml --policy raw=policies/iris_raw.npz \\
        --policy scaled=policies/iris.npz --certificate certificates/iris.json --out runs/eval

Writes table.md, metrics.json and PNG plots (paper Fig. 5-7 style) into --out.
Metrics per run (rossgc_mav.apps.experiments, shared with ``rossgc fly``): settling time (last
entry into the 2 % band of the step size, kept to the end; step scenarios only), RMS and max
position error ||p_ref(t) - p|| [m], control effort RMS ||u - u_hover|| [N], fraction of steps
with V(s) = s^T P s <= level of the certificate (s = state - target), and the return of the
§IV-C reward.
"""
from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Callable

import numpy as np

from rossgc_mav.apps.experiments import (SETTLING_BAND, STEP_SIZE_M, STEP_TARGET_M, model_metrics, s_trajectory,
                                         simulate_model)
from rossgc_mav.artifacts.certificate import Certificate, load_certificate
from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.artifacts.policy import load_policy
from rossgc_mav.core.trajectory import TABLE6_WAYPOINTS_M
from rossgc_mav.core.vehicle import load_vehicle
from sim.env import DT_S, HoverTask

__all__ = ["evaluate", "main"]

Controller = Callable[[np.ndarray], np.ndarray]  # s (12,) -> u_NN (4,) [N]


def scenarios(step_duration_s: float, traj_tail_s: float, traj_time_scale: float, hover_set: int,
              hover_duration_s: float, task: HoverTask, seed: int):
    """(name, target_fn, ref_fn, duration, step_size or None) for the evaluation set."""
    step = np.array(STEP_TARGET_M)
    out = [("step", lambda t: step, lambda t: step, step_duration_s, STEP_SIZE_M)]
    traj = s_trajectory(traj_time_scale)
    dt = task.dt_s
    out.append(("s-trajectory", lambda t: traj.sample(t + dt)[0], lambda t: traj.sample(t)[0],
                traj.duration_s + traj_tail_s, None))
    refs = task.sample_reference(np.random.default_rng(seed + 1), hover_set)
    for i, r in enumerate(refs):
        p = r[0:3].copy()
        out.append((f"hover-{i}", lambda t, p=p: p, lambda t, p=p: p, hover_duration_s, float(np.linalg.norm(p))))
    return out


def evaluate(task: HoverTask, controllers: dict[str, Controller | None], certificate: Certificate | None, *,
             step_duration_s: float = 20.0, traj_tail_s: float = 4.0, traj_time_scale: float = 1.0,
             hover_set: int = 20, hover_duration_s: float = 10.0, seed: int = 0):
    """{scenario: {controller: (ModelRun, ModelMetrics)}} for every scenario and controller."""
    res: dict[str, dict] = {}
    for name, target_fn, ref_fn, dur, size in scenarios(step_duration_s, traj_tail_s, traj_time_scale, hover_set,
                                                        hover_duration_s, task, seed):
        res[name] = {}
        for cname, ctrl in controllers.items():
            run = simulate_model(task, ctrl, target_fn, ref_fn, dur, seed)
            res[name][cname] = (run, model_metrics(task, run, certificate, size))
    return res


def summary_rows(res) -> list[dict]:
    """One row per (scenario, controller); the hover set is averaged into one row per controller."""
    rows = []
    for scen in ("step", "s-trajectory"):
        for cname, (_, m) in res.get(scen, {}).items():
            rows.append(dict(scenario=scen, controller=cname, **asdict(m)))
    hover = [k for k in res if k.startswith("hover-")]
    if hover:
        for cname in res[hover[0]]:
            ms = [asdict(res[h][cname][1]) for h in hover]
            avg = {k: float(np.nanmean([m[k] for m in ms])) if not all(math.isnan(m[k]) for m in ms) else math.nan
                   for k in ms[0]}
            avg["settled"] = sum(not math.isnan(m["settling_s"]) for m in ms)
            rows.append(dict(scenario=f"hover-set (n={len(hover)}, mean)", controller=cname, **avg))
    return rows


def markdown_table(rows: list[dict]) -> str:
    def f(x, nd=3):
        return "—" if isinstance(x, float) and math.isnan(x) else f"{x:.{nd}f}"

    lines = [f"| scenario | controller | settling {SETTLING_BAND:.0%} [s] | RMS err [m] | max err [m] | effort RMS [N] | "
             "inside V<=c | return |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        settle = f(r["settling_s"], 2) + (f" ({r['settled']} settled)" if "settled" in r else "")
        lines.append(f"| {r['scenario']} | {r['controller']} | {settle} | {f(r['rms_error_m'])} | "
                     f"{f(r['max_error_m'])} | {f(r['effort_N'])} | {f(r['inside_level_set'])} | "
                     f"{f(r['reward_return'], 1)} |")
    return "\n".join(lines)


def plot(res, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    names = list(res["step"])
    lbl = ("x", "y", "z")
    # Fig. 6: step response, one column per controller
    fig, ax = plt.subplots(3, len(names), figsize=(5 * len(names), 9), squeeze=False, sharex=True)
    for j, c in enumerate(names):
        run = res["step"][c][0]
        for i in range(3):
            ax[0, j].plot(run.t_s, run.state[:, i], label=lbl[i])
            ax[1, j].plot(run.t_s, run.state[:, 6 + i], label=f"v{lbl[i]}")
            ax[2, j].plot(run.t_s, run.ref_pos_m[:, i] - run.state[:, i], label=f"e{lbl[i]}")
        ax[0, j].set_title(f"{c}: position [m]")
        ax[1, j].set_title("velocity [m/s]")
        ax[2, j].set_title("position error [m]")
        ax[2, j].set_xlabel("t [s]")
    files.append(_save(fig, out / "step_response.png", legends=ax.ravel()))
    # Fig. 5: control inputs of each PD+NN controller in the step
    for c in names[1:]:
        run = res["step"][c][0]
        fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
        for a, u, title in zip(ax, (run.u_nominal_N, run.u_nn_N, run.u_nominal_N + run.u_nn_N),
                               ("nominal u0 [N]", "NN u_NN [N]", "u = u0 + u_NN [N]")):
            a.plot(run.t_s, u)
            a.set_title(f"{c}: {title}")
            a.grid(True)
        ax[-1].set_xlabel("t [s]")
        files.append(_save(fig, out / f"step_inputs_{c}.png"))
    # Fig. 7: S-trajectory
    fig, ax = plt.subplots(4, len(names), figsize=(5 * len(names), 12), squeeze=False)
    for j, c in enumerate(names):
        run = res["s-trajectory"][c][0]
        ax[0, j].plot(run.ref_pos_m[:, 0], run.ref_pos_m[:, 1], "r", label="reference")
        ax[0, j].plot(run.state[:, 0], run.state[:, 1], "k", label="flown")
        ax[0, j].plot(TABLE6_WAYPOINTS_M[:, 0], TABLE6_WAYPOINTS_M[:, 1], "ro")
        ax[0, j].set_title(f"{c}: trajectory (x, y) [m]")
        ax[0, j].set_aspect("equal", adjustable="datalim")
        for i in range(3):
            ax[1, j].plot(run.t_s, run.state[:, i], label=lbl[i])
            ax[1, j].plot(run.t_s, run.ref_pos_m[:, i], "--", color=f"C{i}", lw=0.8)
            ax[2, j].plot(run.t_s, run.state[:, 6 + i], label=f"v{lbl[i]}")
            ax[3, j].plot(run.t_s, run.ref_pos_m[:, i] - run.state[:, i], label=f"e{lbl[i]}")
        for a, title in zip(ax[1:, j], ("position [m]", "velocity [m/s]", "position error [m]")):
            a.set_title(title)
            a.set_xlabel("t [s]")
    files.append(_save(fig, out / "s_trajectory.png", legends=ax.ravel()))
    return files


def _save(fig, path: Path, legends=()) -> Path:
    """Grid and a small legend on each of ``legends``, then tight layout, PNG at 90 dpi, closed."""
    import matplotlib.pyplot as plt  # already loaded (Agg) by plot()

    for a in legends:
        a.grid(True)
        a.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _parse_policy(spec: str) -> tuple[str, Path]:
    name, sep, path = spec.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"--policy expects NAME=PATH, found {spec!r}")
    return name, Path(path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicle", default=str(DEFAULT_VEHICLE))
    p.add_argument("--policy", type=_parse_policy, action="append", default=[], metavar="NAME=PATH",
                   help="nominal+NN controller to evaluate (repeatable); nominal-only is always included")
    p.add_argument("--certificate", default=None, help="certificate JSON for the level-set fraction")
    p.add_argument("--out", default="runs/eval", help="output directory (default %(default)s)")
    p.add_argument("--dt", type=float, default=DT_S, help="Euler step [s] (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="alpha sequence and hover-set seed")
    p.add_argument("--step-duration", type=float, default=20.0, help="[s]")
    p.add_argument("--traj-tail", type=float, default=4.0, help="[s] flown after the S-trajectory ends")
    p.add_argument("--traj-time-scale", type=float, default=1.0, help="multiply Table 6 times (tests: < 1)")
    p.add_argument("--hover-set", type=int, default=20, help="number of random hover references")
    p.add_argument("--hover-duration", type=float, default=10.0, help="[s]")
    p.add_argument("--no-plots", action="store_true")
    a = p.parse_args(argv)
    vehicle = load_vehicle(a.vehicle)
    task = HoverTask.from_vehicle(vehicle, dt_s=a.dt)
    cert = load_certificate(a.certificate) if a.certificate else None
    if cert is not None and not np.allclose(cert.nominal_gain, task.K, rtol=1e-9, atol=1e-12):
        p.error(f"{a.certificate} certifies another nominal gain than {a.vehicle}'s: its level set says "
                "nothing about this loop")
    controllers: dict[str, Controller | None] = {"nominal": None}
    for name, path in a.policy:
        controllers[f"nominal+{name}"] = load_policy(path)
    res = evaluate(task, controllers, cert, step_duration_s=a.step_duration, traj_tail_s=a.traj_tail,
                   traj_time_scale=a.traj_time_scale, hover_set=a.hover_set, hover_duration_s=a.hover_duration,
                   seed=a.seed)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = summary_rows(res)
    table = markdown_table(rows)
    (out / "table.md").write_text(table + "\n")
    clean = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()} for r in rows]
    (out / "metrics.json").write_text(json.dumps(
        dict(rows=clean, dt_s=a.dt, seed=a.seed, certificate=a.certificate,
             policies={n: str(p) for n, p in a.policy}), indent=1) + "\n")
    if not a.no_plots:
        plot(res, out)
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
