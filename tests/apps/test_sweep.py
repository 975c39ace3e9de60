"""``rossgc sweep`` end to end on Ray with a small budget (one gain, a 2048-step PPO run, one share of L,
2 s scenarios): every stage runs for real (certify + check, train, scale, lockstep SITL flights from the
ground), the results table has a row per flight, and a second run resumes: only what was removed is redone."""
import csv

import numpy as np
import pytest

from rossgc_mav.apps.cli import main
from rossgc_mav.artifacts.policy import load_policy
from rossgc_mav.artifacts.sampled_certificate import load_sampled_certificate
from rossgc_mav.core.paths import DATA_ROOT

pytest.importorskip("ray")
G = "g10_10_3_1_0.1_10_1"  # the candidate's files are named by its weights


def _args(out):
    return ["sweep", "--vehicle", str(DATA_ROOT / "vehicles" / "iris.toml"), "--weights", "10,10,3,1,0.1,10,1",
            "--certify-iters", "1", "--check-samples", "2000", "--L-fractions", "0.5", "--train-seeds", "0",
            "--timesteps", "2048", "--n-envs", "2", "--eval-seeds", "0", "--step-s", "2", "--s-traj-s", "2", "--mass-scale", "1.1",
            "--out", str(out), "--num-cpus", "2", "--no-progress"]


def _rows(out):
    with (out / "results.csv").open() as f:
        return list(csv.DictReader(f))


def test_sweep_runs_every_stage_and_resumes(tmp_path):
    out = tmp_path / "sweep"
    assert main(_args(out)) == 0
    rows = _rows(out)
    assert sorted((r["controller"], r["scenario"]) for r in rows) == sorted(
        (c, s) for c in ("PD", "nominal governed", "PD+NN governed") for s in ("step", "s-traj"))
    assert all(r["completed"] == "True" and np.isfinite(float(r["rms_m"])) for r in rows)
    cert = load_sampled_certificate(out / "gains" / f"{G}.json")
    assert cert.verified and float(rows[0]["L_cert"]) == pytest.approx(cert.lipschitz_bound)
    policy = load_policy(out / "policies" / f"{G}-s0-f0.5.npz")
    assert policy.lipschitz_lipsdp <= 0.5 * cert.lipschitz_bound * (1 + 1e-9)
    nn = [r for r in rows if r["controller"] == "PD+NN governed"]
    assert all(float(r["L_policy"]) == pytest.approx(policy.lipschitz_lipsdp) for r in nn)
    assert (out / "summary.md").read_text().count(f"| {G} |") == 1 + 6 and (out / "tradeoff.png").stat().st_size > 0

    kept = {p: p.stat().st_mtime_ns for p in out.rglob("*.done.json")}
    assert len(kept) == 3  # the certificate, the training run, the scaling
    redo = out / "flights" / f"{G}-s0-f0.5-e0.json"
    redo.unlink()
    assert main(_args(out)) == 0
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.done.json")} == kept  # nothing upstream re-run
    again = {(r["controller"], r["scenario"]): r["rms_m"] for r in _rows(out)}
    # the re-flown trial: lockstep and seeded, so the same numbers
    assert all(again[(r["controller"], r["scenario"])] == r["rms_m"] for r in rows)
    # a resume with an option that shapes the cached results is refused, naming it; nothing is changed
    other = _args(out)
    other[other.index("--step-s") + 1] = "3"
    assert main(other) == 2
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.done.json")} == kept


def test_sweep_refuses_bad_options(tmp_path, capsys):
    base = _args(tmp_path / "s")
    bad = base[:base.index("--L-fractions") + 1] + ["1.5"] + base[base.index("--L-fractions") + 2:]
    assert main(bad) == 2 and "--L-fractions" in capsys.readouterr().err
    six = base[:base.index("--weights") + 1] + ["10,10,3,1,0.1,10"] + base[base.index("--weights") + 2:]
    assert main(six) == 2 and "7 weights" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
