"""The streamed record: run.mcap (read back with the mcap library), timeseries.csv.gz, and the
summary from the record's chunks, against what the whole trace in memory gives."""

from __future__ import annotations

import gzip
import json
import signal
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import jsonschema
import msgspec
import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from platoon.agent.can_io import MODE_NAMES
from platoon.sim.backends.inproc import run_inproc
from platoon.sim.backends.process import run_process
from platoon.sim.outputs.artifacts import TIMESERIES, read_timeseries, timeseries_csv, trace_series
from platoon.sim.outputs.metrics import summarize, trace_metrics
from platoon.sim.outputs.result import RunResult
from platoon.sim.outputs.run_mcap import (
    BSM_SCHEMA_NAME,
    CHUNK_S,
    EVENTS_TOPIC,
    MESSAGE_ENCODING,
    PMM_SCHEMA_NAME,
    RECORDING,
    RUN_TOPIC,
    SCHEMA_ENCODING,
    SCHEMAS,
    STATE_SCHEMA_NAME,
    bsm_topic,
    read_recording,
    read_settings,
    state_topic,
    vehicle_of,
)
from platoon.sim.outputs.step_record import PLOT_COLUMNS, PLOT_SAMPLES, RecordOptions, _Envelope
from tests.conftest import sim_config

BIN = Path(sys.executable).parent
N = 4
DURATION_S = 25.0  # two whole chunks of 10 s and a part of one
# Vehicle 2's agent dies at 12 s: events (the fault, the kit's time-out, vehicle 3 leaving
# CACC), a car its driver brakes to a stop (closing speeds, so time-to-collision values), and a
# vehicle whose BSMs stop.
KILL = "kill-agent:2@12"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, RunResult]:
    out = tmp_path_factory.mktemp("run")
    cfg = sim_config(vehicles=N, duration_s=DURATION_S, backend="inproc", faults=[KILL])
    return out, run_inproc(cfg, record=RecordOptions(folder=out, keep_trace=True))


def by_topic(path: Path) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = defaultdict(list)
    for m in read_recording(path):
        out[m.topic].append(m)
    return out


def test_every_vehicle_has_a_state_per_time_series_row(
    recorded: tuple[Path, RunResult],
) -> None:
    """Read with mcap's own indexed reader (the file is complete: it has its summary)."""
    out, r = recorded
    ts = read_timeseries(out / TIMESERIES)
    with open(out / RECORDING, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        counts: Counter[str] = Counter()
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == MESSAGE_ENCODING
            assert schema is not None and schema.encoding == SCHEMA_ENCODING
            assert message.log_time == message.publish_time
            counts[channel.topic] += 1
    rows = ts["x_m"].shape[0]
    assert r.trace is not None and rows == r.trace.t_s.size == round(DURATION_S / 0.01) + 1
    for i in range(N):
        assert counts[state_topic(i)] == rows, i
        assert counts[bsm_topic(i)] > 0, i
    assert counts[RUN_TOPIC] == 1
    # A chunk per CHUNK_S of simulated time (the last one part of one).
    assert len(summary.chunk_indexes) == int(np.ceil(rows * 0.01 / CHUNK_S))


def test_schemas_are_json_schema_2020_12_and_every_message_follows_its_own(
    recorded: tuple[Path, RunResult],
) -> None:
    out, _ = recorded
    with open(out / RECORDING, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name: json.loads(s.data) for s in summary.schemas.values()}
    assert schemas == SCHEMAS
    validators = {}
    for name, schema in schemas.items():
        assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
        jsonschema.Draft202012Validator.check_schema(schema)
        validators[name] = jsonschema.Draft202012Validator(schema)
    seen: Counter[str] = Counter()
    for j, m in enumerate(read_recording(out / RECORDING)):
        if m.schema == STATE_SCHEMA_NAME and j % 7:
            continue  # (a sample of the states: jsonschema takes ~0.3 ms a message)
        errors = list(validators[m.schema].iter_errors(m.data))
        assert not errors, (m.topic, m.data, errors[0].message)
        seen[m.schema] += 1
    assert set(seen) == set(SCHEMAS) - {PMM_SCHEMA_NAME}  # (no protocol in this run: tests/system)
    # ... and the schemas do reject what is not a state (they are not vacuous).
    state = validators[STATE_SCHEMA_NAME]
    good = next(read_recording(out / RECORDING, [state_topic(1)])).data
    assert state.is_valid(good)
    assert not state.is_valid({**good, "v_mps": "fast"})
    assert not state.is_valid({k: v for k, v in good.items() if k != "gap_m"})
    assert not state.is_valid({**good, "extra": 1})


def test_states_are_the_trace(recorded: tuple[Path, RunResult]) -> None:
    """Every state message carries the trace's values at its step (rounded to 1e-6), at
    log time k dt in ns, and the quantities derived from them by the spacing law."""
    out, r = recorded
    tr = r.trace
    assert tr is not None
    up = r.config.control.upper
    msgs = by_topic(out / RECORDING)
    rows = tr.t_s.size
    for i in range(N):
        states = msgs[state_topic(i)]
        assert [m.log_time_ns for m in states] == [k * 10_000_000 for k in range(rows)]
        d = {key: np.array([np.nan if m.data[key] is None else m.data[key] for m in states])
             for key in ("x_m", "v_mps", "a_mps2", "a_des_mps2", "gap_m", "throttle",
                         "brake_mps2", "spacing_error_m", "desired_gap_m", "ttc_s",
                         "time_headway_s")}  # fmt: skip
        for key, col in (
            ("x_m", tr.x_m), ("v_mps", tr.v_mps), ("a_mps2", tr.a_mps2),
            ("a_des_mps2", tr.a_des_mps2), ("throttle", tr.throttle),
            ("brake_mps2", tr.brake_mps2), ("gap_m", tr.gap_m),
        ):  # fmt: skip
            np.testing.assert_allclose(d[key], col[:, i], rtol=0, atol=5e-7, err_msg=key)
        assert [m.data["mode"] for m in states] == [MODE_NAMES[c] for c in tr.mode[:, i]]
        assert all(m.data["vehicle"] == m.data["index"] == i for m in states)
        if i == 0:
            for key in ("gap_m", "desired_gap_m", "spacing_error_m", "ttc_s", "time_headway_s"):
                assert np.all(np.isnan(d[key])), key
            continue
        v, gap = tr.v_mps[:, i], tr.gap_m[:, i]
        desired = up.standstill_m + up.headway_s * v
        np.testing.assert_allclose(d["desired_gap_m"], desired, atol=5e-7)
        np.testing.assert_allclose(d["spacing_error_m"], gap - desired, atol=1e-6)
        slow = v < 2.0
        assert np.all(np.isnan(d["time_headway_s"][slow]))
        np.testing.assert_allclose(
            d["time_headway_s"][~slow], (gap[~slow] - up.standstill_m) / v[~slow], atol=5e-7
        )
        closing = v - tr.v_mps[:, i - 1]
        c = closing > 1e-6
        assert np.all(np.isnan(d["ttc_s"][~c]))
        np.testing.assert_allclose(d["ttc_s"][c], gap[c] / closing[c], rtol=1e-6, atol=5e-7)
    assert np.any(tr.v_mps[:, 3] - tr.v_mps[:, 2] > 1e-6)  # the run does close in


def test_run_events_and_bsms(recorded: tuple[Path, RunResult]) -> None:
    out, r = recorded
    s = summarize(r)
    settings = read_settings(out / RECORDING)
    assert (settings.vehicles, settings.backend, settings.headway_s) == (N, "inproc", 0.6)
    assert settings.scenario == s.scenario and settings.controller == s.controller
    msgs = by_topic(out / RECORDING)
    assert msgs[RUN_TOPIC][0].log_time_ns == 0
    events = [m.data for m in msgs[EVENTS_TOPIC]]
    assert events == msgspec.to_builtins(s.events) and any(e["kind"] == "fault" for e in events)
    assert [m.log_time_ns for m in msgs[EVENTS_TOPIC]] == [round(e.t_s * 1e9) for e in s.events]
    for i in range(N):
        bsms = msgs[bsm_topic(i)]
        t = np.array([m.data["t_s"] for m in bsms])
        assert all(m.data["vehicle"] == i and m.schema == BSM_SCHEMA_NAME for m in bsms)
        assert np.all(np.diff(t) > 0)
        # 10 Hz from t = 0 on; vehicle 2's stop when its agent is killed at 12 s.
        last = 11.9 if i == 2 else DURATION_S
        np.testing.assert_allclose(t, np.arange(round(last / 0.1) + 1) * 0.1, atol=1e-9)
        assert [m.data["msg_count"] for m in bsms] == [k % 128 for k in range(t.size)]
        assert any(m.data["certificate"] for m in bsms)
        assert any(not m.data["certificate"] for m in bsms)


def test_streamed_summary_equals_the_whole_trace_metrics(
    recorded: tuple[Path, RunResult],
) -> None:
    """The summary's motion keys from the chunks' accumulators equal the definitions computed
    on the whole trace (maxima and minima exactly; sums up to their rounding)."""
    _, r = recorded
    assert r.trace is not None
    up = r.config.control.upper
    whole = msgspec.to_builtins(trace_metrics(r.trace, up.headway_s, up.standstill_m, 0.01))
    streamed = msgspec.to_builtins(r.stats.metrics())
    assert streamed.keys() == whole.keys()
    exact = {
        "sim_s", "min_gap_m", "min_ttc_s", "string_stable", "index", "max_abs_spacing_error_m",
        "max_abs_accel_mps2", "amplification_peak_spacing_error",
    }  # fmt: skip
    for key in whole:
        if key == "followers":
            for fw, fs in zip(whole[key], streamed[key], strict=True):
                assert fw.keys() == fs.keys()
                for k in fw:
                    if k in exact:
                        assert fs[k] == fw[k], k
                    else:
                        assert fs[k] == pytest.approx(fw[k], rel=1e-12), k
        elif key in exact:
            assert streamed[key] == whole[key], key
        else:
            assert streamed[key] == pytest.approx(whole[key], rel=1e-12), key
    assert whole["min_ttc_s"] is not None and whole["followers"][2]["rms_time_gap_error_s"]
    s = summarize(r)
    assert msgspec.to_builtins(s.followers) == streamed["followers"] and s.sim_s == DURATION_S


def test_streamed_time_series_is_the_whole_one(recorded: tuple[Path, RunResult]) -> None:
    """timeseries.csv.gz, written a chunk at a time, has the same text as the whole trace
    written at once."""
    out, r = recorded
    assert r.trace is not None
    up = r.config.control.upper
    whole = timeseries_csv(trace_series(r.trace, up.headway_s, up.standstill_m))
    with gzip.open(out / TIMESERIES, "rb") as fh:
        assert fh.read() == whole


def _plotted(steps: int, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Columns like the plotted ones: random walks, spikes, the leader's NaNs and a stretch of
    NaN time headways (a stop)."""
    rng = np.random.default_rng(seed)
    out = {"t_s": np.arange(steps) * 0.01}
    for c in PLOT_COLUMNS:
        v = np.cumsum(rng.normal(size=(steps, n)), axis=0)
        v[rng.integers(0, steps, 50), rng.integers(0, n, 50)] += 1e3  # one-step spikes
        out[c] = v
    out["spacing_error_m"][:, 0] = np.nan
    out["time_headway_s"][:, 0] = np.nan
    out["time_headway_s"][steps // 3 : steps // 3 + 5000, 1:] = np.nan
    return out


def _fed(full: dict[str, np.ndarray], n: int, sizes: list[int]) -> dict[str, np.ndarray]:
    env = _Envelope(n)
    k0, j = 0, 0
    steps = full["t_s"].size
    while k0 < steps:
        size = sizes[j % len(sizes)]
        env.add({c: v[k0 : k0 + size] for c, v in full.items()}, k0)
        k0 += size
        j += 1
    return env.series()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # nanmin of a span without values
def test_the_figure_copy_is_every_value_s_envelope_and_bounded() -> None:
    """The figure's copy holds, for each of a fixed number of spans of steps that tile the run,
    exactly the lowest and the highest value of each column in it, in the order they came
    (so no spike is lost), NaN only for a span without any value; as many rows for a run four
    times as long, and the same whatever the chunks were."""
    n = 8
    full = _plotted(120_000, n)
    got = _fed(full, n, [1000])
    assert got["t_s"].size == PLOT_SAMPLES // n  # 2048 spans, two rows each
    assert _fed(_plotted(480_000, n, seed=1), n, [1000])["t_s"].size == got["t_s"].size
    again = _fed(full, n, [777, 1, 3001, 250])
    for c in got:
        np.testing.assert_array_equal(again[c], got[c])
    t0, t1 = got["t_s"][0::2], got["t_s"][1::2]
    first = np.rint(t0 / 0.01).astype(int)
    last = np.rint(t1 / 0.01).astype(int)
    assert first[0] == 0 and last[-1] == 119_999
    np.testing.assert_array_equal(first[1:], last[:-1] + 1)  # the spans tile the run
    for c in PLOT_COLUMNS:
        for g in range(0, first.size, 97):
            span = full[c][first[g] : last[g] + 1]
            pair = got[c][2 * g : 2 * g + 2]
            lo, hi = np.nanmin(span, axis=0), np.nanmax(span, axis=0)
            np.testing.assert_array_equal(np.nanmin(pair, axis=0), lo)
            np.testing.assert_array_equal(np.nanmax(pair, axis=0), hi)
            j_lo = np.argmin(np.where(np.isnan(span), np.inf, span), axis=0)
            j_hi = np.argmax(np.where(np.isnan(span), -np.inf, span), axis=0)
            ok = ~np.isnan(lo)
            np.testing.assert_array_equal(pair[0][ok], np.where(j_lo <= j_hi, lo, hi)[ok])
        np.testing.assert_array_equal(np.nanmax(got[c], axis=0), np.nanmax(full[c], axis=0))
    assert np.isnan(got["spacing_error_m"][:, 0]).all()
    assert np.isnan(got["time_headway_s"][:, 1]).any()  # the stop's spans stay empty


def test_a_short_run_s_figure_copy_is_its_record() -> None:
    """Up to as many steps as the figure has spans, the copy is the record itself."""
    n = 8
    full = _plotted(PLOT_SAMPLES // (2 * n), n)
    got = _fed(full, n, [333])
    for c in full:
        np.testing.assert_array_equal(got[c], full[c])


def test_process_backend_records_the_same(tmp_path: Path) -> None:
    """The process backend's world hears the BSMs over Zenoh like any listener: in lockstep
    its recording has the in-process run's states and BSMs, message for message."""
    cfg = sim_config(vehicles=3, duration_s=3.0, latency_ms=20.0)
    run_process(cfg, workdir=tmp_path / "agents", record=RecordOptions(tmp_path / "p", False))
    inproc = msgspec.structs.replace(cfg, backend="inproc")
    run_inproc(inproc, record=RecordOptions(tmp_path / "i", False))
    p, i = by_topic(tmp_path / "p" / RECORDING), by_topic(tmp_path / "i" / RECORDING)
    assert p.keys() == i.keys()
    for topic in p:
        if topic == RUN_TOPIC:
            assert p[topic][0].data["backend"] == "process"
            continue
        got, want = (sorted((m.log_time_ns, json.dumps(same(m.data))) for m in run[topic])
                     for run in (p, i))  # fmt: skip
        assert got == want, topic
    assert len(p[bsm_topic(2)]) == 31 and vehicle_of(bsm_topic(2)) == 2


def same(data: dict[str, Any]) -> dict[str, Any]:
    """What two runs of one configuration share: a BSM's size on the air is not (each run has
    its own keys, whose certificate's DER may differ by a byte or two)."""
    return {k: v for k, v in data.items() if k != "bytes"}


def test_a_recording_cut_anywhere_reads_up_to_its_last_whole_chunk(
    recorded: tuple[Path, RunResult], tmp_path: Path
) -> None:
    """However a file is cut short (where a SIGKILL would leave it), the reader gives the
    messages of the chunks before the cut, never an error; mcap's own stream reader, asked for
    the footer, runs out."""
    out, _ = recorded
    data = (out / RECORDING).read_bytes()
    with open(out / RECORDING, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    ends = sorted(c.chunk_start_offset + c.chunk_length for c in summary.chunk_indexes)
    rows_per_chunk = round(CHUNK_S / 0.01)
    rng = np.random.default_rng(12)
    cuts = [*rng.integers(9, len(data), size=25), ends[0] - 1, ends[0], ends[1] + 50]
    cut = tmp_path / "cut.mcap"
    for at in cuts:
        cut.write_bytes(data[:at])
        whole_chunks = sum(1 for e in ends if e <= at)
        n0 = sum(1 for m in read_recording(cut, [state_topic(0)]))
        assert n0 == min(whole_chunks * rows_per_chunk, 2501), at
    cut.write_bytes(data[: ends[1]])
    with open(cut, "rb") as fh, pytest.raises(EndOfFile):
        for _ in StreamReader(fh).records:
            pass


def test_sigkill_mid_run_leaves_a_recording_that_reads(tmp_path: Path) -> None:
    """A day-long run with --out is not refused (memory does not grow with it); killed with
    SIGKILL after a few chunks, its run.mcap and timeseries.csv.gz read back whole chunks."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [str(BIN / "platoon-sim"), "--backend", "inproc", "--vehicles", "2", "--duration",
         "86400", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    mcap = out / RECORDING
    deadline = time.monotonic() + 60.0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if mcap.exists() and mcap.stat().st_size > 150_000:  # a few chunks of 2 vehicles
                break
            time.sleep(0.1)
        assert proc.poll() is None, proc.communicate()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    counts: Counter[str] = Counter(m.topic for m in read_recording(mcap))
    rows_per_chunk = round(CHUNK_S / 0.01)
    assert counts[state_topic(0)] >= 2 * rows_per_chunk
    assert counts[state_topic(0)] == counts[state_topic(1)]
    assert counts[state_topic(0)] % rows_per_chunk == 0
    assert counts[RUN_TOPIC] == 1 and counts[bsm_topic(1)] > 0
    ts = read_timeseries(out / TIMESERIES)
    assert ts["x_m"].shape[0] % rows_per_chunk == 0 and ts["x_m"].shape[0] >= 2 * rows_per_chunk


def test_a_record_the_disk_cannot_hold_is_refused(tmp_path: Path) -> None:
    p = subprocess.run(
        [str(BIN / "platoon-sim"), "--duration", "1e12", "--out", str(tmp_path / "r")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 2 and p.stdout == ""
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "disk" in lines[0] and "Traceback" not in p.stderr, p.stderr


@pytest.mark.realtime
def test_a_real_time_run_records_its_bsms_on_simulated_time(tmp_path: Path) -> None:
    """Real-time agents stamp their BSMs with the wall clock: the recording verifies them
    against it and files them at simulated time (the wall clock since tick 0)."""
    cfg = sim_config(vehicles=2, duration_s=2.0)
    record = RecordOptions(tmp_path / "r", keep_trace=False)
    run_process(cfg, realtime=True, workdir=tmp_path / "agents", record=record)
    msgs = by_topic(tmp_path / "r" / RECORDING)
    for i in range(2):
        t = np.array([m.log_time_ns for m in msgs[bsm_topic(i)]]) * 1e-9
        assert t.size >= 15, i  # 10 Hz for 2 s (a loaded machine's agent may miss one)
        assert 0.0 <= t[0] < 0.5 and 1.5 < t[-1] < 2.5, (i, t[0], t[-1])
        assert np.median(np.diff(t)) == pytest.approx(0.1, abs=0.02)
        assert [m.data["t_s"] for m in msgs[bsm_topic(i)]] == pytest.approx(t.tolist())
    # The world's state of each car at every step, both ends, as in lockstep: 2 s / 10 ms + 1.
    assert len(msgs[state_topic(1)]) == round(cfg.duration_s / cfg.control.dt_s) + 1 == 201
