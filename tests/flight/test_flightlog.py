import errno
import json
import math
import queue
import signal
import struct
import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common as mavlink2

from rossgc_mav.flight.log.flightlog import TOPICS, FlightLog, FlightLogError, read_log, scan_log


def _control(i: int, mode: str = "PD+NN") -> dict:
    u = np.array([0.1, -0.2, 0.3, -0.4]) * i
    return {"u_pd_N": u, "u_nn_N": -u, "thrust_N": 1.5 + u, "motor_cmd": np.full(4, 0.5), "V": 0.1 * i,
            "level": 2.0, "V_over_c": 0.05 * i, "mode": mode}


def _estimate(i: int) -> dict:
    return {"state": np.arange(12.0) + i, "cov_diag": np.full(12, 1e-3), "healthy": i % 2 == 0, "age_s": 0.004}


def _write_sample(path, n: int = 50, **kw) -> None:
    with FlightLog(path, **kw) as log:
        for i in range(n):
            t = 1_000_000_000 + i * 4_000_000
            log.write("/estimate", t, _estimate(i))
            log.write("/reference", t, {"state": np.zeros(12)})
            log.write("/control", t, _control(i))
            log.write("/truth", t, {"state": np.arange(12.0) - i})
        log.write("/event", t, {"text": "landed", "severity": 6})


def test_round_trip_of_every_topic(tmp_path):
    path = tmp_path / "run.mcap"
    _write_sample(path)
    scan = scan_log(path)
    assert scan.complete and scan.bytes_used == path.stat().st_size
    log = scan.messages
    assert {k: len(v) for k, v in log.items()} == {"/estimate": 50, "/reference": 50, "/control": 50,
                                                   "/truth": 50, "/event": 1}
    t, est = log["/estimate"][7]
    assert t == 1_000_000_000 + 7 * 4_000_000
    np.testing.assert_array_equal(est["state"], np.arange(12.0) + 7)
    assert est["healthy"] is False and est["age_s"] == 0.004
    _, ctl = log["/control"][3]
    np.testing.assert_allclose(ctl["thrust_N"], 1.5 + np.array([0.1, -0.2, 0.3, -0.4]) * 3)
    assert ctl["mode"] == "PD+NN"
    assert log["/event"][0][1] == {"text": "landed", "severity": 6}


def test_closed_file_is_a_standard_indexed_mcap_with_json_schema_channels(tmp_path):
    path = tmp_path / "run.mcap"
    _write_sample(path, n=10)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 41
        assert {c.topic: c.message_encoding for c in summary.channels.values()} == dict.fromkeys(
            ["/estimate", "/reference", "/control", "/truth", "/event"], "json")
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema"
            assert json.loads(schema.data) == TOPICS[channel.topic]
        n = sum(1 for _ in reader.iter_messages(topics=["/control"]))
    assert n == 10


def test_messages_conform_to_their_schemas(tmp_path):
    jsonschema = pytest.importorskip("jsonschema")
    path = tmp_path / "run.mcap"
    _write_sample(path, n=5)
    for topic, msgs in read_log(path).items():
        jsonschema.Draft202012Validator.check_schema(TOPICS[topic])
        for _, msg in msgs:
            jsonschema.validate(msg, TOPICS[topic])


def test_nonfinite_floats_are_written_as_null(tmp_path):
    path = tmp_path / "run.mcap"
    est = _estimate(0)
    est["state"][[1, 4]] = [np.nan, -np.inf]
    est["age_s"] = math.inf
    with FlightLog(path) as log:
        log.write("/estimate", 1, est)
    with open(path, "rb") as f:
        (_, _, raw), = make_reader(f).iter_messages()
    strict = json.loads(raw.data, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c} in the log"))
    assert strict["state"][1] is None and strict["state"][4] is None and strict["age_s"] is None
    assert strict["state"][0] == 0.0 and strict["state"][2] == 2.0
    assert "null" in TOPICS["/estimate"]["properties"]["state"]["description"]
    # a report turns them back into NaN
    assert np.isnan(np.array(strict["state"], dtype=float)[[1, 4]]).all()


def test_raw_mavlink_messages_get_a_generic_schema(tmp_path):
    path = tmp_path / "run.mcap"
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).to_dict()
    act = mavlink2.MAVLink_hil_actuator_controls_message(7, [0.25] * 16, 1, 0).to_dict()
    with FlightLog(path) as log:
        log.write("/raw/HEARTBEAT", 5, hb)
        log.write("/raw/HIL_ACTUATOR_CONTROLS", 6, act)
        log.write("/raw/HEARTBEAT", 7, hb)
    log = read_log(path)
    assert log["/raw/HEARTBEAT"] == [(5, hb), (7, hb)]
    assert log["/raw/HIL_ACTUATOR_CONTROLS"] == [(6, act)]
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert len(summary.schemas) == 1  # one generic schema shared by all raw topics


@pytest.mark.parametrize("topic, msg, words", [
    ("/attitude", {"q": [1, 0, 0, 0]}, ["/attitude", "/estimate"]),
    ("/raw/", {}, ["/raw/"]),
    ("/reference", {"state": np.zeros(11)}, ["/reference.state", "12", "11"]),
    ("/reference", {"state": 0.0}, ["/reference.state", "float"]),
    ("/event", {"text": "x"}, ["/event", "severity"]),
    ("/event", {"text": "x", "severity": 1, "extra": 2}, ["/event", "extra"]),
    ("/raw/HEARTBEAT", {"f": object()}, ["/raw/HEARTBEAT", "object"]),
    ("/raw/HEARTBEAT", [1, 2], ["/raw/HEARTBEAT", "dict", "list"]),
])
def test_bad_topic_or_message_raises_a_clear_error(tmp_path, topic, msg, words):
    with FlightLog(tmp_path / "run.mcap") as log:
        with pytest.raises(ValueError) as err:
            log.write(topic, 0, msg)
        for w in words:
            assert w in str(err.value)
        log.write("/event", 1, {"text": "still usable", "severity": 6})
    assert read_log(tmp_path / "run.mcap")["/event"] == [(1, {"text": "still usable", "severity": 6})]


def test_write_after_close_and_negative_time_raise(tmp_path):
    log = FlightLog(tmp_path / "run.mcap")
    with pytest.raises(ValueError, match="t_ns"):
        log.write("/reference", -1, {"state": np.zeros(12)})
    log.close()
    log.close()
    with pytest.raises(ValueError, match="after close"):
        log.write("/reference", 1, {"state": np.zeros(12)})


def test_flushes_every_interval_so_an_open_log_is_readable(tmp_path):
    now = [0.0]
    path = tmp_path / "run.mcap"
    log = FlightLog(path, flush_interval_s=0.5, clock=lambda: now[0])
    for i in range(10):
        log.write("/control", i, _control(i))
        now[0] += 0.01
    assert log.flushed_count == 0 and read_log(path) == {}
    now[0] = 0.5
    log.write("/control", 10, _control(10))
    assert log.flushed_count == 11
    on_disk = scan_log(path)  # read while the writer still has the file open
    assert not on_disk.complete and [t for t, _ in on_disk.messages["/control"]] == list(range(11))
    log.write("/control", 11, _control(11))
    assert log.flushed_count == 11
    log.write("/event", 12, {"text": "failsafe", "severity": 2})  # events go to disk at once
    assert log.flushed_count == 13 and len(read_log(path)["/event"]) == 1
    log.close()
    assert len(read_log(path)["/control"]) == 12


def test_truncation_anywhere_recovers_a_prefix(tmp_path):
    path = tmp_path / "run.mcap"
    _write_sample(path, n=15, chunk_size=400)
    data = path.read_bytes()
    full = [(topic, t) for topic, msgs in read_log(path).items() for t, _ in msgs]
    # every record's first byte, from MCAP's framing (opcode u8, length u64, body), after the magic
    starts, pos = [], 8
    while pos < len(data) - 8:
        starts.append(pos)
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    assert len(starts) > 20  # many chunks, so cuts land in all kinds of records
    cuts = sorted({c for s in starts for c in (s - 1, s, s + 1, s + 9, s + 10) if c >= 8} | set(range(8, len(data), 23))
                  | set(range(len(data) - 20, len(data))))
    cut_path = tmp_path / "cut.mcap"
    previous = 0
    for cut in cuts:
        cut_path.write_bytes(data[:cut])
        scan = scan_log(cut_path)
        got = {topic: [t for t, _ in msgs] for topic, msgs in scan.messages.items()}
        n = sum(map(len, got.values()))
        assert not scan.complete and scan.bytes_used <= cut
        assert n >= previous  # more bytes never lose messages
        for topic, times in got.items():  # and what comes back is each topic's first messages
            assert times == [t for tp, t in full if tp == topic][:len(times)]
        previous = n
    assert previous == len(full)  # everything but the footer's last byte is enough


def test_corruption_before_the_end_is_an_error_not_a_truncation(tmp_path):
    path = tmp_path / "run.mcap"
    _write_sample(path, n=40, chunk_size=600)
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    data = bytearray(path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length - 3] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(FlightLogError, match="run.mcap: corrupt record"):
        read_log(path)


def test_not_mcap_or_missing(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("not a log\n")
    with pytest.raises(FlightLogError, match="notes.mcap: not an MCAP file"):
        read_log(text)
    with pytest.raises(FileNotFoundError):
        read_log(tmp_path / "absent.mcap")


@pytest.mark.integration
def test_sigkill_mid_flight_loses_nothing_that_was_flushed(tmp_path):
    path = tmp_path / "killed.mcap"
    child = textwrap.dedent(f"""
        import numpy as np
        from rossgc_mav.flight.log.flightlog import FlightLog
        log = FlightLog({str(path)!r}, chunk_size=4096, flush_interval_s=0.05)
        reported, i = 0, 0
        while True:
            s = np.full(12, float(i))
            log.write("/estimate", i, {{"state": s, "cov_diag": s, "healthy": True, "age_s": 0.0}})
            log.write("/reference", i, {{"state": s}})
            i += 1
            if log.flushed_count != reported:
                reported = log.flushed_count
                print(reported, flush=True)
    """)
    proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: queue.Queue = queue.Queue()  # the child's stdout lines, then None at its end

    def pump():
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    reports = []
    try:
        while len(reports) < 10:  # ten flushes (~0.5 s of writing), then kill it
            try:
                line = lines.get(timeout=60)
            except queue.Empty:
                pytest.fail("the writer reported no flush for 60 s")
            if line is None:
                pytest.fail(f"the writer died: {proc.stderr.read()}")
            reports.append(int(line))
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    while (line := lines.get(timeout=30)) is not None:  # what it printed before it died
        reports.append(int(line))
    scan = scan_log(path)
    assert not scan.complete
    est, ref = scan.messages["/estimate"], scan.messages["/reference"]
    assert len(est) + len(ref) >= reports[-1]
    assert [t for t, _ in est] == list(range(len(est)))
    assert all(m["state"] == [float(t)] * 12 for t, m in est + ref)


@pytest.mark.integration
def test_disk_full_mid_flight_stops_the_log_without_raising(tmp_path):
    path = tmp_path / "full.mcap"
    limit = 20_000  # bytes the child may write to a file (RLIMIT_FSIZE), like a full card
    child = textwrap.dedent(f"""
        import json, resource, signal
        import numpy as np
        from rossgc_mav.flight.log.flightlog import FlightLog
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # over-limit writes then fail with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))
        log = FlightLog({str(path)!r}, chunk_size=1024, flush_interval_s=1e-9)
        for i in range(3000):
            log.write("/reference", i, {{"state": np.full(12, i * 0.37)}})
        log.write("/event", 3000, {{"text": "still flying", "severity": 6}})
        log.close()
        print(json.dumps({{"flushed": log.flushed_count, "dropped": log.dropped_count,
                          "errno": log.error.errno}}))
    """)
    done = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["errno"] == errno.EFBIG
    assert result["flushed"] > 0 and result["flushed"] + result["dropped"] == 3001
    assert path.stat().st_size <= limit
    scan = scan_log(path)
    assert not scan.complete
    times = [t for t, _ in scan.messages["/reference"]]
    assert len(times) >= result["flushed"] and times == list(range(len(times)))
