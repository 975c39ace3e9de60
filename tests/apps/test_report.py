import json

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from matplotlib.image import imread
from mcap.writer import Writer

from rossgc_mav.apps.cli import main
from rossgc_mav.flight.log.flightlog import FlightLog, read_log
from rossgc_mav.apps.report import MAX_POINTS, MODE_COLORS, ReportError, envelope, make_figures, mode_intervals

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
T0_NS = 5_000_000_000
STEP_NS = 4_000_000  # 250 Hz
PLOTS = {"position", "velocity", "position_error", "trajectory", "lyapunov", "motors"}


def _mode(t_s: float) -> str:
    return "PD+NN" if t_s < 2.0 else "PD-only" if t_s < 3.0 else "failsafe" if t_s < 3.5 else "PD+NN"


def _write_flight(path, seconds: float = 4.0, truth: bool = True) -> None:
    """A step to (1, 0.5, 2) m at 0.5 s, tracked with a 1 s time constant; modes change at 2, 3, 3.5 s."""
    with FlightLog(path) as log:
        for i in range(int(seconds / (STEP_NS * 1e-9))):
            t_ns, t_s = T0_NS + i * STEP_NS, i * STEP_NS * 1e-9
            ref = np.zeros(12)
            if t_s >= 0.5:
                ref[:3] = [1.0, 0.5, 2.0]
            est = ref * (1 - np.exp(-max(t_s - 0.5, 0.0)))
            est[6:9] = ref[:3] * np.exp(-max(t_s - 0.5, 0.0))
            u = 0.3 * np.sin(t_s + np.arange(4))
            log.write("/estimate", t_ns, {"state": est, "cov_diag": np.full(12, 1e-3), "healthy": True,
                                          "age_s": 0.004 if i != 7 else np.inf})
            log.write("/reference", t_ns, {"state": ref})
            if truth:
                log.write("/truth", t_ns, {"state": est + 0.01})
            log.write("/control", t_ns, {"u_pd_N": u, "u_nn_N": 0.1 * u, "thrust_N": 1.6 + 1.1 * u,
                                         "motor_cmd": 0.5 + u, "V": np.exp(-t_s), "level": 2.0,
                                         "V_over_c": np.exp(-t_s) / 2 if i != 100 else np.nan,
                                         "mode": _mode(t_s)})
            if i % 250 == 0:
                log.write("/raw/HEARTBEAT", t_ns, {"mavpackettype": "HEARTBEAT", "type": 2})
        log.write("/event", t_ns, {"text": "done", "severity": 6})


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    path = tmp_path_factory.mktemp("flight") / "run.mcap"
    _write_flight(path)
    return path


def _assert_real_pngs(out, names):
    assert {p.stem for p in out.glob("*.png")} == names
    for name in names:
        data = (out / f"{name}.png").read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 15_000, name
        img = imread(out / f"{name}.png")
        assert img.shape[0] > 300 and img.shape[1] > 600 and img.std() > 0.05, name  # drawn, not blank


def test_report_writes_every_plot(flight, tmp_path, capsys):
    out = tmp_path / "plots"
    assert main(["report", str(flight), "--out", str(out)]) == 0
    _assert_real_pngs(out, PLOTS)
    assert str(out / "lyapunov.png") in capsys.readouterr().out


def test_default_out_dir_is_next_to_the_log(tmp_path):
    log = tmp_path / "flight7.mcap"
    _write_flight(log, seconds=0.5)
    assert main(["report", str(log)]) == 0
    assert {p.stem for p in (tmp_path / "flight7-report").glob("*.png")} == PLOTS


def test_mode_intervals_follow_the_mode_changes(flight):
    control = read_log(flight)["/control"]
    runs = mode_intervals(control, T0_NS)
    assert [m for _, _, m in runs] == ["PD+NN", "PD-only", "failsafe", "PD+NN"]
    np.testing.assert_allclose([(a, b) for a, b, _ in runs],
                               [(0.0, 2.0), (2.0, 3.0), (3.0, 3.5), (3.5, 4.0 - STEP_NS * 1e-9)], atol=1e-9)


def _modes(modes):
    return [(i * 1_000_000_000, {"mode": m}) for i, m in enumerate(modes)]


def test_mode_intervals_of_single_and_alternating_samples():
    assert mode_intervals(_modes(["PD+NN"])) == [(0.0, 0.0, "PD+NN")]
    assert mode_intervals(_modes(["a", "b", "a", "a"])) == [(0.0, 1.0, "a"), (1.0, 2.0, "b"), (2.0, 3.0, "a")]
    assert mode_intervals([]) == []
    with pytest.raises(ReportError, match="no mode"):
        mode_intervals([(0, {"V": 1.0})])


def test_lyapunov_plot_shades_each_mode_run_in_its_colour(flight):
    log = read_log(flight)
    ax = make_figures(log)["lyapunov"].axes[0]
    spans = []
    for patch in ax.patches:  # axvspan: x in data coordinates after the patch's own transform
        xs = patch.get_patch_transform().transform(patch.get_path().vertices)[:, 0]
        spans.append((round(xs.min(), 6), round(xs.max(), 6), patch.get_gid(), patch.get_facecolor()[:3]))
    runs = mode_intervals(log["/control"], T0_NS)
    assert [(a, b, g) for a, b, g, _ in spans] == [(round(a, 6), round(b, 6), f"mode:{m}") for a, b, m in runs]
    np.testing.assert_allclose(np.array([c for *_, c in spans], dtype=float),
                               np.array([to_rgb(MODE_COLORS[m]) for *_, m in runs], dtype=float), atol=1e-9)


def test_plots_without_truth_or_control(tmp_path):
    path = tmp_path / "run.mcap"
    _write_flight(path, seconds=1.0, truth=False)
    log = read_log(path)
    figs = make_figures(log)
    labels = [line.get_label() for line in figs["position"].axes[0].lines]
    assert labels == ["estimate", "reference"]
    del log["/control"]
    assert set(make_figures(log)) == {"position", "velocity", "position_error", "trajectory"}
    with pytest.raises(ReportError, match="nothing to plot"):
        make_figures({"/event": log["/event"]})


def test_nulls_plot_as_gaps(flight):
    ax = make_figures(read_log(flight))["lyapunov"].axes[0]
    (v_line,) = [line for line in ax.lines if line.get_label() == "V(s)/c"]
    y = np.asarray(v_line.get_ydata(), dtype=float)
    assert np.isnan(y[100]) and np.isfinite(np.delete(y, 100)).all()


def test_truncated_log_still_plots_with_a_warning(flight, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    data = flight.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert main(["report", str(cut), "--out", str(tmp_path / "out")]) == 0
    assert "was not closed" in capsys.readouterr().err
    _assert_real_pngs(tmp_path / "out", PLOTS)


def test_missing_or_non_mcap_file_exits_2(tmp_path, capsys):
    assert main(["report", str(tmp_path / "absent.mcap")]) == 2
    assert "absent.mcap: no such file" in capsys.readouterr().err
    text = tmp_path / "notes.mcap"
    text.write_text("hello\n")
    assert main(["report", str(text)]) == 2
    assert "notes.mcap: not an MCAP file" in capsys.readouterr().err
    assert main(["report", str(tmp_path)]) == 2  # a directory
    assert not list(tmp_path.glob("*-report"))


def test_unwritable_out_dir_exits_2(flight, tmp_path, capsys):
    blocker = tmp_path / "plots"
    blocker.write_text("a file where the directory should go\n")
    assert main(["report", str(flight), "--out", str(blocker)]) == 2
    assert "cannot write the plots to" in capsys.readouterr().err


def test_foreign_mcap_with_wrong_fields_exits_2(tmp_path, capsys):
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        channel = w.register_channel("/control", "json", 0)
        for i in range(3):
            w.add_message(channel, i, json.dumps({"mode": "PD+NN"}).encode(), i)
        w.finish()
    assert main(["report", str(path)]) == 2
    assert "/control.V_over_c" in capsys.readouterr().err


def test_envelope_thins_long_series_but_keeps_spikes_gaps_and_ends():
    t = np.arange(100_003) * 0.002
    y = np.sin(t)
    y[51_234], y[77_777] = 9.0, -9.0  # one-sample spikes
    y[3000:3004] = np.nan
    tt, yy = envelope(t, y, max_points=1000)
    assert len(tt) <= 2 * 1000 + 2 * 100 + 4 + 2  # two per bucket, the tail, the NaNs and both ends
    assert np.all(np.diff(tt) > 0) and tt[0] == t[0] and tt[-1] == t[-1]
    assert np.nanmax(yy) == 9.0 and np.nanmin(yy) == -9.0 and np.isnan(yy).sum() == 4
    np.testing.assert_array_equal(yy, y[np.searchsorted(t, tt)])  # real samples, not averages
    short_t, short_y = t[:1999], y[:1999]
    assert envelope(short_t, short_y, max_points=1000)[0] is short_t


def test_a_long_flight_plots_thinned_lines_with_its_excursion(tmp_path):
    n = 20 * MAX_POINTS
    control = [(i * STEP_NS, {"u_pd_N": [0.0] * 4, "u_nn_N": [0.0] * 4, "thrust_N": [1.6] * 4,
                              "motor_cmd": [0.5] * 4, "V_over_c": 1.7 if i == n // 3 else 0.2,
                              "mode": "PD+NN"}) for i in range(n)]
    ax = make_figures({"/control": control})["lyapunov"].axes[0]
    (v_line,) = [line for line in ax.lines if line.get_label() == "V(s)/c"]
    assert len(v_line.get_ydata()) < n / 5 and max(v_line.get_ydata()) == 1.7
