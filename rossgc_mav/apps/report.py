"""``rossgc report run.mcap [--out DIR]``: PNG plots of a flight log written by
:class:`rossgc_mav.flight.log.flightlog.FlightLog` (complete, or cut off when the service was killed).

Plots (one PNG each; a plot whose topics are not in the log is skipped):
    position, velocity  estimate vs reference vs SITL truth, world NWU [m], [m/s] (paper Fig. 6a-d)
    position_error      reference - position per axis and its norm [m] (Fig. 6e-f)
    trajectory          x (north) over y (west), top view [m] (Fig. 7a)
    lyapunov            V(s)/c with the control mode shaded (PD+NN, PD-only, failsafe, ...)
    motors              motor command [0..1], rotor thrust and its PD and NN parts [N] (Fig. 5)
Time is seconds since the log's first message. Nulls in the log (non-finite values) plot as gaps.
Long logs are thinned to at most about 2 * MAX_POINTS points per line, keeping every bucket's
lowest and highest sample, so spikes (a V(s)/c excursion, a saturated motor) stay visible.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from rossgc_mav.flight.log.flightlog import FlightLogError, scan_log

__all__ = ["MAX_POINTS", "MODE_COLORS", "ReportError", "add_arguments", "envelope", "make_figures",
           "mode_intervals", "run"]

MAX_POINTS = 4000  # buckets per line: a few per pixel column of a 9-inch plot at 100 dpi

MODE_COLORS = {"PD+NN": "tab:green", "PD-only": "tab:orange", "failsafe": "tab:red"}
OTHER_MODE_COLOR = "tab:gray"
_AXES = ("x", "y", "z")
# topic, label, line style (one colour per source in every plot)
_SOURCES = (("/estimate", "estimate", "C0-"), ("/reference", "reference", "k--"), ("/truth", "truth", "C1:"))

Log = dict[str, list[tuple[int, dict]]]


class ReportError(ValueError):
    """The log lacks what a plot needs, or holds a message of the wrong shape."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, help="flight log (.mcap) written by the service")
    parser.add_argument("--out", type=Path, default=None,
                        help="directory for the PNGs (default: <log without .mcap>-report next to the log)")


def run(args: argparse.Namespace) -> int:
    path: Path = args.log
    try:
        scan = scan_log(path)
        figures = make_figures(scan.messages)
    except FileNotFoundError:
        print(f"rossgc report: {path}: no such file", file=sys.stderr)
        return 2
    except (OSError, FlightLogError, ReportError) as e:
        print(f"rossgc report: {e}", file=sys.stderr)
        return 2
    if not scan.complete:
        print(f"rossgc report: {path} was not closed by its writer (service stopped?); plotting the "
              f"{sum(map(len, scan.messages.values()))} messages recovered from the first "
              f"{scan.bytes_used} of {path.stat().st_size} bytes", file=sys.stderr)
    out = args.out if args.out is not None else path.with_name(path.stem + "-report")
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name, fig in figures.items():
            fig.savefig(out / f"{name}.png", dpi=100)
            print(out / f"{name}.png")
    except OSError as e:
        print(f"rossgc report: cannot write the plots to {out}: {e}", file=sys.stderr)
        return 2
    return 0


def make_figures(log: Log) -> dict[str, Figure]:
    """name -> Figure for every plot the log has the topics for. Raises ReportError if none."""
    t0_ns = min((msgs[0][0] for msgs in log.values() if msgs), default=0)
    state = {topic: _series(log, topic, "state", t0_ns) for topic, _, _ in _SOURCES if log.get(topic)}
    figures = {}
    if state:
        figures["position"] = _state_figure(state, slice(0, 3), "position", "m")
        figures["velocity"] = _state_figure(state, slice(6, 9), "velocity", "m/s")
        figures["trajectory"] = _trajectory_figure(state)
    if "/reference" in state and ({"/estimate", "/truth"} & state.keys()):
        figures["position_error"] = _error_figure(state)
    if log.get("/control"):
        figures["lyapunov"] = _lyapunov_figure(log["/control"], t0_ns)
        figures["motors"] = _motors_figure(log, t0_ns)
    if not figures:
        raise ReportError(f"nothing to plot: the log has no /estimate, /reference, /truth or /control "
                          f"messages (topics: {sorted(log)})")
    return figures


def mode_intervals(control: list[tuple[int, dict]], t0_ns: int = 0) -> list[tuple[float, float, str]]:
    """Maximal runs of one control mode as (start_s, end_s, mode), times in s since ``t0_ns``.
    A run lasts from its first sample to the first sample of the next run (so runs tile the
    flight without gaps); the last run ends at the last sample."""
    runs: list[list] = []
    for t_ns, msg in control:
        if "mode" not in msg:
            raise ReportError(f"/control at t={t_ns} ns has no mode field")
        t_s = (t_ns - t0_ns) * 1e-9
        if runs:
            runs[-1][1] = t_s  # a run lasts until the next sample, whatever its mode
        if not runs or runs[-1][2] != msg["mode"]:
            runs.append([t_s, t_s, msg["mode"]])
    return [(start, end, mode) for start, end, mode in runs]


def envelope(t_s: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, y) of a 1-D series thinned to each bucket's lowest and highest sample (in time
    order) when it has more than 2 * max_points samples; NaN samples (gaps) are all kept."""
    k = len(y) // max_points
    if k < 2:
        return t_s, y
    m = (len(y) // k) * k
    nan = np.isnan(y)
    starts = np.arange(0, m, k)
    lo = starts + np.argmin(np.where(nan, np.inf, y)[:m].reshape(-1, k), axis=1)
    hi = starts + np.argmax(np.where(nan, -np.inf, y)[:m].reshape(-1, k), axis=1)
    keep = np.unique(np.concatenate([[0, len(y) - 1], lo, hi, np.flatnonzero(nan), np.arange(m, len(y))]))
    return t_s[keep], y[keep]


# --- data ------------------------------------------------------------------------------------
def _series(log: Log, topic: str, field: str, t0_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """(t_s (n,), values (n, k)) of one numeric field (k = 1 for a scalar); None (a non-finite
    value in the log) becomes NaN."""
    msgs = log[topic]
    try:
        values = np.array([m[field] for _, m in msgs], dtype=float)
    except (KeyError, TypeError, ValueError) as e:
        raise ReportError(f"{topic}.{field}: missing, or not numbers of one shape in every message ({e})") from e
    t_s = (np.array([t for t, _ in msgs], dtype=np.int64) - t0_ns) * 1e-9
    return t_s, values.reshape(len(msgs), -1)


# --- figures ---------------------------------------------------------------------------------
def _state_figure(state: dict, cols: slice, what: str, unit: str) -> Figure:
    fig = Figure(figsize=(9, 7), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for ax, col, axis in zip(axes, range(cols.start, cols.stop), _AXES):
        for topic, label, style in _SOURCES:
            if topic in state:
                t_s, v = state[topic]
                ax.plot(*envelope(t_s, v[:, col]), style, label=label)
        ax.set_ylabel(f"{what} {axis} [{unit}]")
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"{what.capitalize()} (world NWU)")
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("t [s]")
    return fig


def _error_figure(state: dict) -> Figure:
    t_ref, ref = state["/reference"]
    fig = Figure(figsize=(9, 7), layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    for topic, label, style in _SOURCES:
        if topic == "/reference" or topic not in state:
            continue
        t_s, v = state[topic]
        err = np.column_stack([np.interp(t_s, t_ref, ref[:, c]) - v[:, c] for c in range(3)])
        for ax, e in zip(axes, [*err.T, np.linalg.norm(err, axis=1)]):
            ax.plot(*envelope(t_s, e), style, label=f"reference - {label}")
    for ax, name in zip(axes, [f"e{a}" for a in _AXES] + ["|e|"]):
        ax.set_ylabel(f"{name} [m]")
        ax.grid(True, alpha=0.3)
    axes[0].set_title("Position error (reference - position, world NWU)")
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("t [s]")
    return fig


def _trajectory_figure(state: dict) -> Figure:
    fig = Figure(figsize=(7, 7), layout="constrained")
    ax = fig.subplots()
    for topic, label, style in _SOURCES:
        if topic in state:
            _, v = state[topic]
            every = max(1, len(v) // (2 * MAX_POINTS))  # a path, not a time series: plain thinning
            ax.plot(v[::every, 1], v[::every, 0], style, label=label)
    ax.invert_xaxis()  # west to the left of north, as on a map
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="y west [m]", ylabel="x north [m]", title="Trajectory (top view)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    return fig


def _lyapunov_figure(control: list[tuple[int, dict]], t0_ns: int) -> Figure:
    fig = Figure(figsize=(9, 4), layout="constrained")
    ax = fig.subplots()
    seen = set()
    for start_s, end_s, mode in mode_intervals(control, t0_ns):
        ax.axvspan(start_s, end_s, color=MODE_COLORS.get(mode, OTHER_MODE_COLOR), alpha=0.2, lw=0,
                   label=None if mode in seen else mode, gid=f"mode:{mode}")
        seen.add(mode)
    t_s, ratio = _series({"/control": control}, "/control", "V_over_c", t0_ns)
    ax.plot(*envelope(t_s, ratio[:, 0]), "k-", lw=1, label="V(s)/c")
    ax.axhline(1.0, color="tab:red", ls="--", lw=1, label="certified level V = c")
    ax.set(xlabel="t [s]", ylabel="V(s)/c [-]", title="Lyapunov value over the certified level, control mode shaded")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    return fig


def _motors_figure(log: Log, t0_ns: int) -> Figure:
    rows = (("motor_cmd", "motor command [0..1]"), ("thrust_N", "rotor thrust [N]"),
            ("u_pd_N", "PD part u_pd [N]"), ("u_nn_N", "NN part u_nn [N]"))
    fig = Figure(figsize=(9, 9), layout="constrained")
    axes = fig.subplots(len(rows), 1, sharex=True)
    for ax, (field, label) in zip(axes, rows):
        t_s, v = _series(log, "/control", field, t0_ns)
        for i in range(v.shape[1]):
            ax.plot(*envelope(t_s, v[:, i]), lw=1, label=f"motor {i + 1}")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].set_title("Motor commands (vehicle file's motor order)")
    axes[0].legend(loc="best", ncol=4)
    axes[-1].set_xlabel("t [s]")
    return fig
