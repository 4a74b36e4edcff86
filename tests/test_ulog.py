"""The PX4 ULog reader (pipeline/sources/ulog.py) on the real logs in tests/data/ulog and on
damaged or edited copies of them made here.

Expected numbers below were read off the logs with pyulog 1.3.0 directly (not with the reader):
``ULog(path).get_dataset(topic).data["timestamp"]`` minus ``start_timestamp``, first and last
samples of the rate and setpoint topics, the times where ``vehicle_land_detected.landed``
changes, and the gaps (``np.diff`` of the timestamps) longer than 0.2 s. Grid steps are 0.02 s
from the log start: the first step is the first multiple of 0.02 s at or after the first
airborne sample, the last is the last multiple of 0.02 s before ``landed`` goes back to 1.
"""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from pyulog import ULog

from pipeline.common.errors import InputFileError, ParamError
from pipeline.sources.table import SIGNALS, TABLE_COLUMNS, TABLE_DTYPES, UNKNOWN_LABEL
from pipeline.sources.ulog import (
    TOPICS,
    Injection,
    UlogConfig,
    flights_from_ulog,
    injection_from_commands,
    read_ulog,
    read_ulog_paths,
    resample_zoh,
)

DATA = Path(__file__).parent / "data" / "ulog"
QUAD = DATA / "px4-ulog-rs_quadrotor_local.ulg"
OLD = DATA / "px4-ulog-rs_esc_status_log.ulg"  # PX4 v1.9: no vehicle_angular_velocity
EVENTS = DATA / "pyulog_sample_px4_events.ulg"
TAGGED = DATA / "pyulog_sample_logging_tagged_and_default_params.ulg"
APPENDED = DATA / "pyulog_sample_appended_multiple.ulg"

# flight_id -> (first t, last t, rows, duration_s), airborne only, default config. Airborne: the
# land detector's landed, ground_contact and maybe_landed all 0.
EXPECTED = {
    # landed 1 -> 0 at 5.196023 s with ground_contact until 5.672635 s, again 6.274932..6.598876 s
    # (the 5.68..6.26 s piece, 0.58 s, is below min_segment_s and dropped), from 90.047037 s on;
    # rates 0.068..92.530 s and setpoints 0.066..92.528 s at 50 Hz: steps 6.60 .. 90.04.
    "px4-ulog-rs_quadrotor_local": (6.60, 90.04, 4173, 83.44),
    # landed 0 from 16.740 s with ground_contact until 16.852 s and again from 27.444 s (landed at
    # 28.132 s); rates from 0.008 s, setpoints from 0.212 s: 16.86 .. 27.44.
    "pyulog_sample_px4_events": (16.86, 27.44, 530, 10.58),
    # v1.9 log: vehicle_attitude rates from 4.389 s, setpoints from 4.458 s, landed 0 from 3.987 s,
    # ground_contact from 42.233 s. Both topics stop for 0.256 s (attitude, after 5.384275 s) and
    # 0.291 s (setpoints, after 5.384843 s) -> steps valid up to 5.584 s, again from the setpoint at
    # 5.675977 s: two segments.
    "px4-ulog-rs_esc_status_log-seg1": (4.46, 5.58, 57, 1.12),
    "px4-ulog-rs_esc_status_log-seg2": (5.68, 42.22, 1828, 36.54),
    # the Typhoon H480 (PX4 v1.8, a hexa) flown hard: the log starts in flight (landed 0 from the
    # start); vehicle_attitude and setpoints at 31.5 Hz, both present from 0.36 s; ground_contact
    # from 45.48 s (maybe_landed 45.76 s, landed 46.10 s)
    "zlite-PX4_flight_review_3DRFlight_2": (0.36, 45.46, 2256, 45.10),
}
HEXA = "zlite-PX4_flight_review_3DRFlight_2"
# The two logs that never leave the ground: the tagged-logging sample (SITL, never armed,
# landed == 1 in all 11 land-detector samples) and the appended-data sample (disarmed, one
# land-detector sample, landed == 1).
NO_AIRBORNE = {TAGGED.name, APPENDED.name}
# With airborne_only=False the whole overlap of the two topics: tagged setpoints 1.096..10.756 s
# -> 1.10 .. 10.74 s; appended setpoints 0.163..9.772 s (attitude likewise) -> 0.18 .. 9.76 s.
WHOLE_LOG = {"pyulog_sample_logging_tagged_and_default_params": (1.10, 10.74, 483),
             "pyulog_sample_appended_multiple": (0.18, 9.76, 480),
             "px4-ulog-rs_quadrotor_local": (0.08, 92.52, 4623)}


@pytest.fixture(scope="module")
def real() -> object:
    """All real logs, read once (segments of 1 s or more kept: the esc_status log's short first
    segment is one of the cases below)."""
    return read_ulog_paths([DATA], UlogConfig(min_segment_s=1.0))


@pytest.fixture(scope="module")
def events_ulog_bytes() -> bytes:
    return EVENTS.read_bytes()


def _ulog(path: Path) -> ULog:
    return ULog(str(path), TOPICS)


def _edit(ulog: ULog, topic: str, fn) -> None:
    """Replace a dataset's arrays by fn(dict of writable copies)."""
    d = ulog.get_dataset(topic, 0)
    d.data = fn({k: np.array(v) for k, v in d.data.items()})


def _injection(data: dict, i: int, motor: float, when_us: int, kind: float = 1.0) -> dict:
    data["command"][i] = 420
    data["param1"][i] = 101
    data["param2"][i] = kind
    data["param3"][i] = motor
    data["timestamp"][i] = when_us
    order = np.argsort(data["timestamp"].astype(np.int64), kind="stable")
    return {k: v[order] for k, v in data.items()}


# ---------------------------------------------------------------------------------------------
# the real logs


def test_real_logs_ingested_or_quarantined(real):
    got = {Path(q["file"]).name: q["reason"] for q in real.quarantine}
    assert set(got) == NO_AIRBORNE
    assert all(r.startswith("no airborne part") for r in got.values())
    assert sorted(real.meta["flight_id"]) == sorted(EXPECTED)
    assert list(real.table.columns) == TABLE_COLUMNS
    assert {c: str(real.table[c].dtype) for c in TABLE_COLUMNS} == {c: str(pd.Series(dtype=d).dtype)
                                                                   for c, d in TABLE_DTYPES.items()}
    for fid, (t0, t1, rows, dur) in EXPECTED.items():
        rows_f = real.table[real.table["flight_id"] == fid]
        t = rows_f["t"].to_numpy()
        m = real.meta.set_index("flight_id").loc[fid]
        assert len(rows_f) == rows, fid
        assert t[0] == pytest.approx(t0, abs=1e-9) and t[-1] == pytest.approx(t1, abs=1e-9), fid
        assert np.allclose(np.diff(t), 0.02, atol=1e-9), fid  # uniform 50 Hz
        assert np.allclose(t * 50, np.round(t * 50), atol=1e-6), fid  # on the grid counted from the log start
        assert m["duration_s"] == pytest.approx(dur, abs=1e-9)
        assert m["t_start_s"] == pytest.approx(t0) and m["t_end_s"] == pytest.approx(t1)
        assert np.isfinite(rows_f[SIGNALS].to_numpy()).all()
        assert (rows_f["label"] == UNKNOWN_LABEL).all() and m["label_source"] == "none"  # no labels, no injection
        assert m["source"] == "ulog" and m["split"] == "" and m["n_motors"] == (6 if fid == HEXA else 4)
    # the split of the v1.9 log is reported, not silent
    assert any("flight split between t=5.58 s and t=5.68 s: data gap" in w["warning"] for w in real.warnings)


def test_real_metadata(real):
    meta = real.meta.set_index("flight_id")
    quad = meta.loc["px4-ulog-rs_quadrotor_local"]
    assert (quad["airframe"], quad["sys_autostart"], quad["mav_type"]) == ("px4_4001", 4001, 2)
    assert quad["px4_version"] == "v1.16.1-rc"  # ver_sw_release 0x011001C0
    assert quad["rates_topic"] == "vehicle_angular_velocity"
    assert quad["log_duration_s"] == pytest.approx(92.53, abs=0.02)  # SOURCES.md: 92.5 s
    old = meta.loc["px4-ulog-rs_esc_status_log-seg2"]
    assert old["rates_topic"] == "vehicle_attitude"  # the v1.9 fallback
    assert old["px4_version"] == "v1.9.0-beta" and old["airframe"] == "px4_4006"
    assert old["n_motors"] == 4  # no CA_ROTOR_COUNT in v1.9: from MAV_TYPE 2 (quadrotor)
    assert old["log_duration_s"] == pytest.approx(43.966373)
    ev = meta.loc["pyulog_sample_px4_events"]
    assert ev["airframe"] == "px4_10017" and ev["px4_version"] == "v1.15.0-dev"
    hexa = meta.loc[HEXA]   # SOURCES.md: SYS_AUTOSTART 6021 (Typhoon H480), PX4 v1.8.0, 47.2 s
    assert (hexa["airframe"], hexa["sys_autostart"], hexa["px4_version"]) == ("px4_6021", 6021, "v1.8.0")
    assert hexa["rates_topic"] == "vehicle_attitude" and hexa["log_duration_s"] == pytest.approx(47.2, abs=0.05)


def test_zero_order_hold_against_pyulog():
    """Each grid value is the latest sample at or before the grid time, read with pyulog here."""
    table, _, _ = read_ulog(QUAD, UlogConfig())
    u = ULog(str(QUAD), ["vehicle_angular_velocity", "vehicle_rates_setpoint"])
    start = np.int64(u.start_timestamp)
    grid = start + np.round(table["t"].to_numpy() * 1e6).astype(np.int64)
    for topic, fields, cols in [("vehicle_angular_velocity", ["xyz[0]", "xyz[1]", "xyz[2]"], SIGNALS[:3]),
                                ("vehicle_rates_setpoint", ["roll", "pitch", "yaw"], SIGNALS[3:])]:
        d = u.get_dataset(topic).data
        ts = d["timestamp"].astype(np.int64)
        i = np.searchsorted(ts, grid, side="right") - 1
        for f, c in zip(fields, cols):
            np.testing.assert_array_equal(table[c].to_numpy(), d[f][i].astype(np.float32))


def test_whole_log_without_airborne_filter():
    res = read_ulog_paths([QUAD, TAGGED, APPENDED], UlogConfig(airborne_only=False))
    assert res.quarantine == []
    for fid, (t0, t1, rows) in WHOLE_LOG.items():
        t = res.table.loc[res.table["flight_id"] == fid, "t"].to_numpy()
        assert (t[0], t[-1], len(t)) == (pytest.approx(t0), pytest.approx(t1), rows)
    assert res.meta.set_index("flight_id").loc["pyulog_sample_appended_multiple", "rates_topic"] == "vehicle_attitude"


def test_removed_span_splits_a_real_log():
    """Rates 40.0..41.0 s removed from a real log before resampling: two segments, reported."""
    u = _ulog(QUAD)
    start = np.int64(u.start_timestamp)

    def drop(d):
        rel = d["timestamp"].astype(np.int64) - start
        keep = (rel < 40_000_000) | (rel > 41_000_000)
        return {k: v[keep] for k, v in d.items()}

    _edit(u, "vehicle_angular_velocity", drop)
    rel = u.get_dataset("vehicle_angular_velocity").data["timestamp"].astype(np.int64) - start
    last_before, first_after = rel[rel < 40_000_000][-1], rel[rel > 41_000_000][0]
    table, meta, warns = flights_from_ulog(u, QUAD, UlogConfig())
    stem = QUAD.stem
    assert list(meta["flight_id"]) == [f"{stem}-seg1", f"{stem}-seg2"]
    seg1, seg2 = (table[table["flight_id"] == f]["t"].to_numpy() for f in meta["flight_id"])
    # seg1 holds the last sample for up to max_gap_s = 0.2 s; seg2 starts at the next sample
    assert seg1[0] == pytest.approx(6.60)
    assert seg1[-1] == pytest.approx(np.floor((last_before + 200_000) / 20_000) * 0.02)
    assert seg2[0] == pytest.approx(np.ceil(first_after / 20_000) * 0.02) and seg2[-1] == pytest.approx(90.04)
    assert any("flight split" in w["warning"] and "data gap" in w["warning"] for w in warns)
    # a longer max_gap_s bridges the hole
    _, meta2, _ = flights_from_ulog(u, QUAD, UlogConfig(max_gap_s=1.5))
    assert list(meta2["flight_id"]) == [stem]


def test_short_segment_dropped_with_warning():
    table, meta, warns = read_ulog(OLD, UlogConfig(min_segment_s=2.0))
    assert list(meta["flight_id"]) == ["px4-ulog-rs_esc_status_log"]  # seg1 (1.12 s) dropped: one left, plain stem
    assert table["t"].iloc[0] == pytest.approx(5.68)
    assert any("shorter than min_segment_s=2.0" in w["warning"] and "dropped" in w["warning"] for w in warns)
    with pytest.raises(InputFileError, match="no segment of at least"):
        read_ulog(OLD, UlogConfig(min_segment_s=100.0))


def test_no_land_detector_falls_back_to_arming_state():
    u = _ulog(EVENTS)
    u._data_list = [d for d in u.data_list if d.name != "vehicle_land_detected"]
    table, _, _ = flights_from_ulog(u, EVENTS, UlogConfig())
    # vehicle_status: armed (2) at 14.936 s, disarmed at 30.140 s -> steps 14.94 .. 30.12
    assert table["t"].iloc[0] == pytest.approx(14.94) and table["t"].iloc[-1] == pytest.approx(30.12)
    u._data_list = [d for d in u.data_list if d.name != "vehicle_status"]
    table, _, warns = flights_from_ulog(u, EVENTS, UlogConfig())
    assert table["t"].iloc[0] == pytest.approx(0.22)  # every step of the overlap (setpoints from 0.212 s)
    assert any("cannot tell the airborne part" in w["warning"] for w in warns)


def test_missing_topics_name_the_topic():
    for topic, msg in [("vehicle_rates_setpoint", "vehicle_rates_setpoint missing"),
                       ("vehicle_angular_velocity", "vehicle_angular_velocity missing")]:
        u = _ulog(QUAD)  # new log: vehicle_attitude has no rollspeed, so no fallback either
        u._data_list = [d for d in u.data_list if d.name != topic]
        with pytest.raises(InputFileError, match=msg):
            flights_from_ulog(u, QUAD)


# ---------------------------------------------------------------------------------------------
# damaged files


def _framing(raw: bytes) -> list[tuple[int, int, int]]:
    """(offset, size, type) of every message, walking the ULog framing."""
    out, pos = [], 16
    while pos + 3 <= len(raw):
        size, typ = struct.unpack_from("<HB", raw, pos)
        out.append((pos, size, typ))
        pos += 3 + size
    return out


def test_damaged_files_never_raise(tmp_path, events_ulog_bytes):
    raw = events_ulog_bytes
    msgs = _framing(raw)
    first_data = next(m[0] for m in msgs if m[2] == ord("A"))  # end of the definitions section
    cases: dict[str, bytes] = {
        "empty": b"",
        "text": b"timestamp,roll\n1,0.1\n",
        "tiny": raw[:5],
        "header_only": raw[:16],
        "definitions_only": raw[:first_data],
        "cut_defs": raw[:first_data // 2],
        "cut_30pc": raw[:int(len(raw) * 0.3) + 1],
        "cut_70pc": raw[:int(len(raw) * 0.7) + 1],
        "cut_last_byte": raw[:-1],
    }
    b = bytearray(raw)
    for i in range(20, 2000):  # flag bits and formats scrambled
        b[i] ^= 0x55
    cases["flipped_head"] = bytes(b)
    b = bytearray(raw)
    data_msgs = [m for m in msgs if m[2] == ord("D")]
    for m in data_msgs[len(data_msgs) // 3::len(data_msgs) // 7]:  # message types zeroed in the data section
        b[m[0] + 2] = 0
    cases["flipped_types"] = bytes(b)
    rng = np.random.default_rng(7)
    for n in (30, 3000):
        b = bytearray(raw)
        for i in rng.integers(0, len(b), n):
            b[i] ^= 0xFF
        cases[f"random_{n}"] = bytes(b)
    for name, data in cases.items():
        (tmp_path / f"{name}.ulg").write_bytes(data)
    shutil.copy(EVENTS, tmp_path / "good.ulg")

    res = read_ulog_paths([tmp_path], UlogConfig())  # must not raise
    reasons = {Path(q["file"]).stem: q["reason"] for q in res.quarantine}
    warned = {}
    for w in res.warnings:
        warned.setdefault(Path(w["file"]).stem, []).append(w["warning"])
    ingested = set(res.meta["file"].map(lambda f: Path(f).stem))
    assert set(cases) | {"good"} == set(reasons) | ingested and not set(reasons) & ingested
    assert "good" in ingested and "good" not in warned
    assert reasons["empty"] == "empty file"
    assert reasons["text"].startswith("not a ULog file")
    assert reasons["tiny"].startswith("not a readable ULog")
    assert reasons["header_only"].startswith("no data messages")
    assert reasons["definitions_only"].startswith("no data messages")
    assert reasons["cut_defs"].startswith("no data messages") and ("truncated" in reasons["cut_defs"]
                                                                  or "corruption" in reasons["cut_defs"])
    assert reasons["cut_30pc"].startswith("no airborne part") and "truncated" in reasons["cut_30pc"]  # cut at 9 s
    assert reasons["flipped_head"].startswith("not a readable ULog")
    for name in ("cut_70pc", "cut_last_byte"):  # usable: ingested, truncation reported
        assert name in ingested and any("truncated" in w for w in warned[name])
    assert "flipped_types" in ingested and any("file_corruption=True" in w for w in warned["flipped_types"])
    for name in ingested - {"good"}:  # nothing damaged is ingested without a warning, except payload-only flips
        assert name in warned or name.startswith("random_")
    for name in [n for n in cases if n.startswith("random_")]:
        assert name in reasons or name in ingested
    t = res.table.loc[res.table["flight_id"] == "cut_70pc", "t"]
    assert t.iloc[0] == pytest.approx(16.86) and t.iloc[-1] < 27.44
    assert (res.table.groupby("flight_id")["t"].diff().dropna().round(9) == 0.02).all()


def test_read_ulog_raises_input_file_error(tmp_path):
    p = tmp_path / "notes.ulg"
    p.write_text("hello")
    with pytest.raises(InputFileError) as exc:
        read_ulog(p)
    assert exc.value.path == str(p) and "not a ULog" in exc.value.reason
    with pytest.raises(InputFileError, match="cannot read file"):
        read_ulog(tmp_path / "missing.ulg")
    with pytest.raises(InputFileError, match="no airborne part"):
        read_ulog(TAGGED)


def test_paths_missing_duplicates_and_empty_folders(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "empty").mkdir()
    shutil.copy(EVENTS, tmp_path / "a" / "x.ulg")
    shutil.copy(EVENTS, tmp_path / "b" / "x.ulg")
    res = read_ulog_paths([tmp_path / "a", tmp_path / "a" / "x.ulg", tmp_path / "b", tmp_path / "nope.ulg",
                           tmp_path / "empty"], UlogConfig())
    assert list(res.meta["flight_id"]) == ["x"]  # the same file twice is read once
    reasons = {q["file"]: q["reason"] for q in res.quarantine}
    assert reasons[str(tmp_path / "b" / "x.ulg")].startswith("flight id x already taken")
    assert reasons[str(tmp_path / "nope.ulg")] == "no such file or folder"
    assert any(w["file"] == str(tmp_path / "empty") for w in res.warnings)
    empty = read_ulog_paths([], UlogConfig())
    assert list(empty.table.columns) == TABLE_COLUMNS and len(empty.meta) == 0


# ---------------------------------------------------------------------------------------------
# resampling


def test_resample_zoh_exact_values():
    t = np.array([0, 10, 30], dtype=np.uint64)  # uint64 like pyulog: no wrap inside
    v = np.array([[1.0, -1.0], [2.0, -2.0], [3.0, -3.0]])
    grid = np.array([-5, 0, 5, 10, 29, 30, 45, 100])
    out, ok = resample_zoh(t, v, grid, max_gap_us=20)
    np.testing.assert_array_equal(ok, [False, True, True, True, True, True, True, False])
    np.testing.assert_array_equal(out[:, 0], [np.nan, 1, 1, 2, 2, 3, 3, np.nan])
    np.testing.assert_array_equal(out[:, 1], [np.nan, -1, -1, -2, -2, -3, -3, np.nan])
    out, ok = resample_zoh(t, v[:, 0], grid)  # no age limit, 1-D values
    np.testing.assert_array_equal(out, [np.nan, 1, 1, 2, 2, 3, 3, 3])
    out, _ = resample_zoh([0, 5, 5], [1.0, 2.0, 3.0], [5, 6])  # same timestamp: the last sample wins
    np.testing.assert_array_equal(out, [3.0, 3.0])
    with pytest.raises(ValueError, match="non-decreasing"):
        resample_zoh([5, 0], [1.0, 2.0], [6])


def test_resample_zoh_gap_longer_than_max_gap_splits():
    step = 20_000
    t = np.r_[np.arange(0, 1_000_000, step), np.arange(1_500_000, 2_000_000, step)]  # 0.5 s hole after 0.98 s
    grid = np.arange(0, 2_000_000, step)
    out, ok = resample_zoh(t, t / 1e6, grid, max_gap_us=200_000)
    bad = grid[~ok]
    assert bad.min() == 1_200_000 and bad.max() == 1_480_000  # held 0.2 s, then invalid until the next sample
    assert np.all(out[ok] <= grid[ok] / 1e6) and np.all(grid[ok] / 1e6 - out[ok] <= 0.2 + 1e-12)


# ---------------------------------------------------------------------------------------------
# labels


def test_injection_parser_pure():
    start = 10_000_000
    cmd = {"timestamp": np.array([9_000_000, 12_000_000, 15_500_000, 16_000_000], dtype=np.uint64),
           "command": np.array([176, 420, 420, 420], dtype=np.uint32),
           "param1": np.array([1, 101, 101, 101], dtype=np.float32),
           "param2": np.array([0, 1, 1, 3], dtype=np.float32),
           "param3": np.array([0, 3, 2, 1], dtype=np.float32)}
    inj, notes = injection_from_commands(cmd, start)
    assert inj == Injection(motor=3, onset_s=2.0, severity=0.0)  # param3 = 3 is motor 3 (1-based)
    assert any("second failure injection" in n for n in notes) and any("not a motor stop" in n for n in notes)
    assert injection_from_commands({k: v[:1] for k, v in cmd.items()}, start) == (None, [])
    assert injection_from_commands(None, start) == (None, [])
    # param3 = 0 stops all motors: no single-motor label
    inj, notes = injection_from_commands({**cmd, "param3": np.array([0, 0, 0, 0], dtype=np.float32)}, start)
    assert inj is None and any("all motors" in n for n in notes)
    # restored by an "ok" (param2 = 0) command
    ok = {k: np.r_[v[1:2], v[1:2]] for k, v in cmd.items()}
    ok["param2"][1], ok["timestamp"][1] = 0, 14_000_000
    assert injection_from_commands(ok, start)[0] == Injection(3, 2.0, 0.0, restored_s=4.0)


def test_injection_before_log_start_does_not_wrap():
    start = 1_710_773_350_346_000  # the events log's start_timestamp
    cmd = {"timestamp": np.array([start - 5_000_000], dtype=np.uint64), "command": np.array([420], dtype=np.uint16),
           "param1": np.array([101.0]), "param2": np.array([1.0]), "param3": np.array([4.0])}
    inj, notes = injection_from_commands(cmd, np.uint64(start))
    assert inj.onset_s == pytest.approx(-5.0) and any("before the log start" in n for n in notes)
    # the real quadrotor log holds vehicle_command timestamps up to 104 s before its start
    u = ULog(str(QUAD), ["vehicle_command"])
    d = u.get_dataset("vehicle_command").data
    rel = (d["timestamp"].astype(np.int64) - np.int64(u.start_timestamp)) / 1e6
    assert rel.min() == pytest.approx(-104.279, abs=1e-3)


def _events_with_injection(motor: int, when_s: float) -> ULog:
    u = _ulog(EVENTS)
    start = int(u.start_timestamp)
    _edit(u, "vehicle_command", lambda d: _injection(d, 4, motor, start + int(when_s * 1e6)))
    return u


def test_label_from_injection_in_log():
    u = _events_with_injection(2, 20.0)
    table, meta, warns = flights_from_ulog(u, EVENTS)
    assert meta["label_source"].iloc[0] == "log" and meta["fault_motor"].iloc[0] == 2
    assert meta["fault_onset_s"].iloc[0] == pytest.approx(20.0) and meta["fault_severity"].iloc[0] == 0.0
    lab = table["label"].to_numpy()
    t = table["t"].to_numpy()
    assert (lab[t < 20.0 - 1e-9] == 0).all() and (lab[t >= 20.0 - 1e-9] == 2).all()
    assert t[lab == 2][0] == pytest.approx(20.0)
    # an injection queued before the log start: every row faulty, no wrap-around
    table, meta, warns = flights_from_ulog(_events_with_injection(2, -3.0), EVENTS)
    assert meta["fault_onset_s"].iloc[0] == pytest.approx(-3.0) and (table["label"] == 2).all()
    # beyond the motor count: reported and ignored
    table, meta, warns = flights_from_ulog(_events_with_injection(6, 20.0), EVENTS)
    assert meta["label_source"].iloc[0] == "none" and (table["label"] == UNKNOWN_LABEL).all()
    assert any("has 4 motors: ignored" in w["warning"] for w in warns)


def test_injection_file_round_trip_with_labels_csv(tmp_path):
    """A real log re-written with an injection command (motor 2 at 20 s) and a labels.csv."""
    u = _events_with_injection(2, 20.0)
    u.write_ulog(str(tmp_path / "inj.ulg"))
    shutil.copy(EVENTS, tmp_path / "plain.ulg")
    shutil.copy(EVENTS, tmp_path / "big.ulg")
    (tmp_path / "labels.csv").write_text("file,fault_motor,fault_onset_s,fault_severity\n"
                                         "inj.ulg,3,21.0,0.5\nplain.ulg,1,18.0,\nbig.ulg,5,20.0,0\ngone.ulg,0,,\n")
    res = read_ulog_paths([tmp_path], UlogConfig())
    meta = res.meta.set_index("flight_id")
    # labels.csv wins over the log's own command, and the disagreement is reported
    assert (meta.loc["inj", "fault_motor"], meta.loc["inj", "label_source"]) == (3, "labels.csv")
    assert meta.loc["inj", "fault_onset_s"] == 21.0 and meta.loc["inj", "fault_severity"] == 0.5
    assert any(w["file"].endswith("inj.ulg") and "labels.csv wins" in w["warning"] and "motor 2" in w["warning"]
               for w in res.warnings)
    inj = res.table[res.table["flight_id"] == "inj"]
    assert set(inj.loc[inj["t"] < 21.0 - 1e-9, "label"]) == {0}
    assert set(inj.loc[inj["t"] >= 21.0 - 1e-9, "label"]) == {3}
    assert (meta.loc["plain", "fault_motor"], meta.loc["plain", "fault_onset_s"]) == (1, 18.0)
    assert np.isnan(meta.loc["plain", "fault_severity"])
    # motor 5 on a quadrotor: quarantined
    reasons = {Path(q["file"]).name: q["reason"] for q in res.quarantine}
    assert "big.ulg" in reasons and "motor 5" in reasons["big.ulg"] and "4 motors" in reasons["big.ulg"]
    assert any("gone.ulg matches no log" in w["warning"] for w in res.warnings)
    # without labels.csv the log's command gives the label
    no_labels = pd.DataFrame(columns=["file", "fault_motor"])
    inj_only = read_ulog_paths([tmp_path / "inj.ulg"], UlogConfig(), labels=no_labels)
    assert inj_only.meta["label_source"].iloc[0] == "log" and inj_only.meta["fault_motor"].iloc[0] == 2


def test_segment_before_onset_is_healthy():
    _, meta, _ = read_ulog(OLD, UlogConfig(min_segment_s=1.0), {"file": OLD.name, "fault_motor": 2, "fault_onset_s": 20.0})
    meta = meta.set_index("flight_id")
    seg1, seg2 = meta.loc["px4-ulog-rs_esc_status_log-seg1"], meta.loc["px4-ulog-rs_esc_status_log-seg2"]
    assert seg1["fault_motor"] == 0 and np.isnan(seg1["fault_onset_s"])  # ends at 5.58 s, before the onset
    assert seg2["fault_motor"] == 2 and seg2["fault_onset_s"] == 20.0
    table, meta, _ = read_ulog(OLD, UlogConfig(min_segment_s=1.0), {"file": OLD.name, "fault_motor": 0})
    assert (table["label"] == 0).all() and (meta["label_source"] == "labels.csv").all()
    table, _, warns = read_ulog(OLD, UlogConfig(min_segment_s=1.0), {"file": OLD.name, "fault_motor": 1, "fault_onset_s": np.nan})
    assert (table["label"] == UNKNOWN_LABEL).all() and any("without fault_onset_s" in w["warning"] for w in warns)


def test_failure_injection_disabled_is_ignored():
    u = _events_with_injection(2, 20.0)
    u._initial_parameters["SYS_FAILURE_EN"] = 0
    table, meta, warns = flights_from_ulog(u, EVENTS)
    assert meta["label_source"].iloc[0] == "none" and any("SYS_FAILURE_EN" in w["warning"] for w in warns)


# ---------------------------------------------------------------------------------------------
# configuration


def test_config_from_params():
    assert UlogConfig.from_params(None) == UlogConfig()
    cfg = UlogConfig.from_params({"sample_rate_hz": 100, "max_gap_s": 0.5, "airborne_only": False, "min_segment_s": 0})
    assert (cfg.step_us, cfg.max_gap_us, cfg.airborne_only, cfg.min_segment_s) == (10_000, 500_000, False, 0.0)
    for block, name in [({"max_gap": 1}, "ingest.ulog.max_gap"), ({"max_gap_s": "x"}, "ingest.ulog.max_gap_s"),
                        ({"max_gap_s": -1}, "ingest.ulog.max_gap_s"),
                        ({"airborne_only": 1}, "ingest.ulog.airborne_only"),
                        ({"sample_rate_hz": True}, "ingest.ulog.sample_rate_hz"),
                        ({"sample_rate_hz": 30}, "ingest.ulog.sample_rate_hz"),
                        ({"min_segment_s": float("nan")}, "ingest.ulog.min_segment_s")]:
        with pytest.raises(ParamError) as exc:
            UlogConfig.from_params(block)
        assert exc.value.name == name, block
    with pytest.raises(ParamError):
        UlogConfig.from_params(["not", "a", "mapping"])


def test_other_grid_rate():
    table, _, _ = read_ulog(EVENTS, UlogConfig(sample_rate_hz=100))
    t = table["t"].to_numpy()
    assert t[0] == pytest.approx(16.86) and t[-1] == pytest.approx(27.44) and np.allclose(np.diff(t), 0.01)


def test_bogus_timestamps_do_not_blow_up_the_grid():
    """A corrupt sample time (far future, or zero) stays an isolated sample: sorted, reported, no huge grid."""
    u = _ulog(EVENTS)

    def spoil(d):
        d["timestamp"][100] = np.uint64(2**62)
        d["timestamp"][200] = 0
        return d

    _edit(u, "vehicle_angular_velocity", spoil)
    table, meta, warns = flights_from_ulog(u, EVENTS)
    assert any("out of order" in w["warning"] for w in warns)
    assert len(table) <= 530
    assert table["t"].iloc[0] == pytest.approx(16.86) and table["t"].iloc[-1] == pytest.approx(27.44)


def test_onset_after_the_flight_is_reported():
    table, meta, warns = read_ulog(EVENTS, UlogConfig(), {"file": EVENTS.name, "fault_motor": 1, "fault_onset_s": 30.0})
    assert (table["label"] == 0).all() and (meta["fault_motor"] == 0).all()
    assert any("after the last kept step" in w["warning"] for w in warns)


def test_cli_ingest_reports_quarantine_and_exit_codes(tmp_path, capsys):
    """`hexfdi ingest`: one line per quarantined file; non-zero only when nothing was ingested."""
    import pandas as pd

    from pipeline.cli import main

    good = DATA / "pyulog_sample_px4_events.ulg"
    junk = tmp_path / "junk.ulg"
    junk.write_text("not a log\n")
    out = tmp_path / "out" / "flights.parquet"
    assert main(["ingest", "--out", str(out), str(good), str(junk)]) == 0
    err = capsys.readouterr().err
    assert f"quarantined {junk}" in err
    table = pd.read_parquet(out)
    assert table["flight_id"].unique().tolist() == ["pyulog_sample_px4_events"]
    assert (tmp_path / "out" / "flights_meta.parquet").exists()
    assert main(["ingest", "--out", str(tmp_path / "none.parquet"), str(junk)]) == 1
    assert not (tmp_path / "none.parquet").exists()
