"""The simulator's ULog writer (pipeline/sim/ulog_writer.py): the files open with pyulog, hold
PX4's topics and fields, and read back through the project's ULog reader to the same flight
table as the CSV path. Two short calm flights: a Typhoon H480 motor stop and a healthy quad."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
from conftest import CALM, QUICK_SIM, merged
from pyulog import ULog

from pipeline.common.errors import ParamError
from pipeline.sim.dataset import simulate_dataset, write_dataset
from pipeline.sim.ulog_writer import (
    ARM_OFFSET_S,
    LOG_START_US,
    NUM_MOTOR_CONTROLS,
    TOPICS,
    labels_frame,
    px4_version_number,
    write_dataset_ulog,
    write_flight_ulog,
)
from pipeline.sources.csv_flights import read_csv_folder
from pipeline.sources.table import SIGNALS, UNKNOWN_LABEL
from pipeline.sources.ulog import UlogConfig, read_ulog, read_ulog_paths

HEXA_MOTOR = 3
ALL_DATA = UlogConfig(airborne_only=False)
AIRBORNE = UlogConfig(airborne_only=True, min_segment_s=0.0)
US = 1_000_000

# (topic, field) -> ULog type; the fields the project's reader uses must be exactly these.
FIELD_TYPES = {
    ("vehicle_angular_velocity", "timestamp"): "uint64_t",
    ("vehicle_angular_velocity", "timestamp_sample"): "uint64_t",
    **{("vehicle_angular_velocity", f"xyz[{i}]"): "float" for i in range(3)},
    **{("vehicle_angular_velocity", f"xyz_derivative[{i}]"): "float" for i in range(3)},
    ("vehicle_rates_setpoint", "timestamp"): "uint64_t",
    **{("vehicle_rates_setpoint", f): "float" for f in ("roll", "pitch", "yaw")},
    **{("vehicle_rates_setpoint", f"thrust_body[{i}]"): "float" for i in range(3)},
    ("vehicle_rates_setpoint", "reset_integral"): "bool",
    ("actuator_motors", "timestamp"): "uint64_t",
    ("actuator_motors", "timestamp_sample"): "uint64_t",
    ("actuator_motors", "reversible_flags"): "uint16_t",
    **{("actuator_motors", f"control[{i}]"): "float" for i in range(NUM_MOTOR_CONTROLS)},
    ("vehicle_status", "timestamp"): "uint64_t",
    ("vehicle_status", "arming_state"): "uint8_t",
    ("vehicle_status", "nav_state"): "uint8_t",
    ("vehicle_land_detected", "timestamp"): "uint64_t",
    **{("vehicle_land_detected", f): "bool" for f in ("landed", "maybe_landed", "ground_contact", "freefall")},
    ("vehicle_command", "timestamp"): "uint64_t",
    **{("vehicle_command", f"param{i}"): "float" for i in (1, 2, 3, 4, 7)},
    **{("vehicle_command", f"param{i}"): "double" for i in (5, 6)},
    ("vehicle_command", "command"): "uint32_t",
    **{("vehicle_command", f): "uint8_t" for f in ("target_system", "target_component", "source_system",
                                                     "source_component", "confirmation")},
    ("vehicle_command", "from_external"): "bool",
}


@pytest.fixture(scope="module")
def flights():
    """{"hexa": Typhoon H480, motor 3 stops; "quad": quad_x, healthy}; calm, about 5.3 s each."""
    params = merged(QUICK_SIM, CALM)
    hexa = simulate_dataset(params, flights=1, fault_motor=HEXA_MOTOR, severity=0.0, progress=False)[0]
    quad = simulate_dataset(params, airframe="quad_x", flights=1, fault_motor=0, progress=False)[0]
    return {"hexa": hexa, "quad": quad}


@pytest.fixture(scope="module")
def logs(flights, tmp_path_factory):
    """Each flight written once as <flight_id>.ulg (own folder: both flights are sim-7-0)."""
    out = {}
    for key, r in flights.items():
        path = tmp_path_factory.mktemp(f"ulg-{key}") / f"{r.spec.flight_id}.ulg"
        write_flight_ulog(r, path)
        out[key] = path
    return out


def _ts_us(r) -> np.ndarray:
    return LOG_START_US + int(ARM_OFFSET_S * US) + np.round(r.t_s * US).astype(np.int64)


@pytest.mark.parametrize("key", ["hexa", "quad"])
def test_pyulog_reads_topics_fields_and_samples(key, flights, logs):
    r = flights[key]
    u = ULog(str(logs[key]))
    assert not u.file_corruption
    assert u.start_timestamp == LOG_START_US
    assert sorted(d.name for d in u.data_list) == sorted(TOPICS)
    assert all(d.multi_id == 0 for d in u.data_list)
    types = {(d.name, f.field_name): f.type_str for d in u.data_list for f in d.field_data}
    for k, t in FIELD_TYPES.items():
        assert types.get(k) == t, k

    n, N = len(r.t_s), r.n_motors
    ts = _ts_us(r)
    av, sp, am = (u.get_dataset(t).data for t in ("vehicle_angular_velocity", "vehicle_rates_setpoint",
                                                  "actuator_motors"))
    for d in (av, sp, am):
        assert len(d["timestamp"]) == n
        np.testing.assert_array_equal(d["timestamp"].astype(np.int64), ts)
    np.testing.assert_array_equal(av["timestamp_sample"], av["timestamp"])
    np.testing.assert_array_equal(np.column_stack([av[f"xyz[{i}]"] for i in range(3)]), r.rates_rad_s)
    np.testing.assert_array_equal(np.column_stack([sp[f] for f in ("roll", "pitch", "yaw")]), r.rates_sp_rad_s)
    control = np.column_stack([am[f"control[{i}]"] for i in range(NUM_MOTOR_CONTROLS)])
    np.testing.assert_array_equal(control[:, :N], r.u.astype(np.float32))
    assert np.isnan(control[:, N:]).all()
    np.testing.assert_allclose(sp["thrust_body[2]"], -r.u.mean(axis=1), rtol=1e-6)
    assert np.all(sp["thrust_body[0]"] == 0) and np.all(sp["reset_integral"] == 0)
    assert np.all(np.diff(ts) == 20_000)  # 50 Hz, the simulator's log rate

    arm_us = LOG_START_US + int(ARM_OFFSET_S * US)
    st = u.get_dataset("vehicle_status").data
    t_st = st["timestamp"].astype(np.int64)
    assert t_st[0] == LOG_START_US and st["arming_state"][0] == 1  # disarmed at the log start
    assert st["arming_state"][t_st == arm_us].tolist() == [2]  # armed at flight t = 0 ...
    assert np.all(st["arming_state"][t_st >= arm_us] == 2)  # ... and from then on
    assert np.diff(t_st).max() <= 500_000 and t_st[-1] > ts[-1] - 500_000  # at least 2 Hz to the end
    assert set(st["nav_state"].tolist()) <= {3, 4, 17}

    ld = u.get_dataset("vehicle_land_detected").data
    t_ld = ld["timestamp"].astype(np.int64)
    assert t_ld[0] == LOG_START_US and arm_us in t_ld
    assert np.all(np.diff(t_ld) <= US)
    # the latest land-detector message at each sample says what the simulator's on_ground says,
    # and landed until the manifest's liftoff_s (where the CSV's airborne rows start)
    latest = np.searchsorted(t_ld, ts, side="right") - 1
    np.testing.assert_array_equal(ld["landed"][latest].astype(bool), r.on_ground | (r.t_s < r.liftoff_s - 1e-9))
    assert ld["landed"][0] == 1 and not r.on_ground[-1]  # starts landed, ends airborne (no crash)
    np.testing.assert_array_equal(ld["maybe_landed"], ld["landed"])
    np.testing.assert_array_equal(ld["ground_contact"], ld["landed"])

    cmd = u.get_dataset("vehicle_command").data
    inject = cmd["command"] == 420
    if r.spec.fault_motor:
        assert inject.sum() == 1
        i = int(np.argmax(inject))
        assert (cmd["param1"][i], cmd["param2"][i], cmd["param3"][i]) == (101, 1, HEXA_MOTOR)
        onset_us = int(cmd["timestamp"][i]) - arm_us
        assert 0 <= onset_us - r.spec.onset_s * US < 1
    else:
        assert not inject.any()
    assert 400 in cmd["command"]  # the arming command, at arming
    assert int(cmd["timestamp"][cmd["command"] == 400][0]) == arm_us

    expected = {"typhoon_h480": (6011, 6, 13), "quad_x": (4001, 4, 2)}[r.airframe]
    p = u.initial_parameters
    assert (p["SYS_AUTOSTART"], p["CA_ROTOR_COUNT"], p["MAV_TYPE"], p["SYS_FAILURE_EN"]) == (*expected, 1)
    info = u.msg_info_dict
    assert info["sys_name"] == "hexfdi-sim" and info["ver_sw"] == "v1.14.0"
    assert u.get_version_info() == (1, 14, 0, 255) and u.get_version_info_str() == "v1.14.0"
    assert info["hexfdi_flight_id"] == r.spec.flight_id and info["hexfdi_fault_motor"] == r.spec.fault_motor


@pytest.mark.parametrize("key", ["hexa", "quad"])
def test_reader_takes_labels_airframe_and_airborne_part_from_the_log(key, flights, logs):
    r = flights[key]
    table, meta, warnings = read_ulog(logs[key], ALL_DATA)
    assert warnings == []
    m = meta.iloc[0]
    assert len(meta) == 1 and m["flight_id"] == r.spec.flight_id
    assert len(table) == len(r.t_s)
    np.testing.assert_allclose(table["t"], r.t_s + ARM_OFFSET_S, atol=1e-9)
    assert m["t_start_s"] == pytest.approx(ARM_OFFSET_S)
    assert m["airframe"] == {"typhoon_h480": "px4_6011", "quad_x": "px4_4001"}[r.airframe]
    assert m["n_motors"] == r.n_motors and m["px4_version"] == "v1.14.0"
    if r.spec.fault_motor:
        assert m["label_source"] == "log" and m["fault_motor"] == HEXA_MOTOR
        assert abs(m["fault_onset_s"] - (r.spec.onset_s + ARM_OFFSET_S)) < 0.02  # one 20 ms step ...
        assert m["fault_onset_s"] == pytest.approx(r.spec.onset_s + ARM_OFFSET_S, abs=1e-6)  # ... in fact 1 us
        np.testing.assert_array_equal(table["label"], r.label)
        assert set(table["label"]) == {0, HEXA_MOTOR}
    else:  # no failure command: the log alone cannot say the flight was healthy
        assert m["label_source"] == "none" and np.isnan(m["fault_motor"])
        assert (table["label"] == UNKNOWN_LABEL).all()

    air, air_meta, warnings = read_ulog(logs[key])  # default: airborne_only=True
    assert warnings == []
    first_air = int(np.argmax(r.t_s >= r.liftoff_s - 1e-9))  # the log says landed until the manifest's liftoff_s
    assert first_air > 10 and r.on_ground[:int(np.argmax(~r.on_ground))].all() and not r.on_ground[first_air:].any()
    assert air["t"].iloc[0] == pytest.approx(r.t_s[first_air] + ARM_OFFSET_S)
    assert len(air) == len(r.t_s) - first_air
    pd.testing.assert_frame_equal(air, table.iloc[first_air:].reset_index(drop=True))
    assert air_meta.iloc[0]["t_start_s"] > ARM_OFFSET_S + 0.2


@pytest.mark.parametrize("key", ["hexa", "quad"])
def test_csv_and_ulog_give_the_same_flight_table(key, flights, logs, tmp_path):
    r = flights[key]
    write_dataset([r], tmp_path / "csv")
    csv = read_csv_folder(tmp_path / "csv")
    assert csv.quarantine == []
    ulog, _, _ = read_ulog(logs[key], AIRBORNE)
    a, b = csv.table, ulog  # both from lift-off: the CSV by the manifest's liftoff_s, the log by its land detector
    assert len(a) == len(b) == int(np.sum(r.t_s >= r.liftoff_s - 1e-9))
    np.testing.assert_allclose(b["t"].to_numpy() - ARM_OFFSET_S, a["t"].to_numpy(), rtol=0, atol=1e-9)
    for c in SIGNALS:  # float32 in both: the CSV's %.9g and the ULog's float round-trip exactly
        assert a[c].dtype == b[c].dtype == np.float32
        np.testing.assert_array_equal(a[c].to_numpy(), b[c].to_numpy(), err_msg=c)
    if r.spec.fault_motor:
        np.testing.assert_array_equal(a["label"].to_numpy(), b["label"].to_numpy())
    else:  # the CSV's label column says healthy; the bare log cannot (see the dataset test)
        assert (a["label"] == 0).all() and (b["label"] == UNKNOWN_LABEL).all()


def test_dataset_manifest_labels_and_folder_ingest(flights, tmp_path):
    hexa = flights["hexa"]
    half = dataclasses.replace(hexa, spec=dataclasses.replace(hexa.spec, flight_id="sim-7-1", severity=0.5))
    quad = dataclasses.replace(flights["quad"], spec=dataclasses.replace(flights["quad"].spec, flight_id="sim-7-2"))
    results = [hexa, half, quad]
    m_ulg = write_dataset_ulog(results, tmp_path / "ulg")
    m_csv = write_dataset(results, tmp_path / "csv")
    assert m_ulg["file"].tolist() == ["sim-7-0.ulg", "sim-7-1.ulg", "sim-7-2.ulg"]
    assert (m_ulg["log_offset_s"] == ARM_OFFSET_S).all()
    pd.testing.assert_frame_equal(m_ulg.drop(columns=["file", "log_offset_s"]), m_csv.drop(columns=["file"]))
    on_disk = pd.read_csv(tmp_path / "ulg" / "manifest.csv")
    assert on_disk["file"].tolist() == m_ulg["file"].tolist()
    assert sorted(p.name for p in (tmp_path / "ulg").iterdir()) == ["labels.csv", "manifest.csv", *m_ulg["file"]]

    with pytest.raises(ParamError, match="already exists"):
        write_dataset_ulog(results, tmp_path / "ulg")
    write_dataset_ulog(results, tmp_path / "ulg", overwrite=True)

    # folder ingest: labels.csv wins, so the healthy flight is 0 and the severity survives
    res = read_ulog_paths([tmp_path / "ulg"], AIRBORNE, progress=False)
    assert res.quarantine == [] and res.warnings == []
    meta = res.meta.set_index("flight_id")
    assert meta["label_source"].tolist() == ["labels.csv"] * 3
    assert meta.loc["sim-7-1", "fault_severity"] == 0.5 and meta.loc["sim-7-2", "fault_motor"] == 0
    csv = read_csv_folder(tmp_path / "csv").table
    for fid in ("sim-7-0", "sim-7-1", "sim-7-2"):
        a, b = csv[csv["flight_id"] == fid], res.table[res.table["flight_id"] == fid]
        np.testing.assert_array_equal(a["label"].to_numpy(), b["label"].to_numpy(), err_msg=fid)
    lab = labels_frame(results)
    assert lab["fault_motor"].tolist() == [HEXA_MOTOR, HEXA_MOTOR, 0]
    assert lab["fault_onset_s"].iloc[0] == hexa.spec.onset_s + ARM_OFFSET_S

    # without labels.csv the log's own injection labels the faulty flights, the healthy one is unknown
    write_dataset_ulog(results, tmp_path / "bare", labels=False)
    assert not (tmp_path / "bare" / "labels.csv").exists()
    bare = read_ulog_paths([tmp_path / "bare"], ALL_DATA, progress=False).meta.set_index("flight_id")
    assert bare["label_source"].tolist() == ["log", "log", "none"]
    assert bare.loc["sim-7-1", "fault_severity"] == 0.0  # PX4's command carries no severity


def test_version_encoding_and_reader_decoding(flights, tmp_path):
    assert px4_version_number("v1.14.0") == 0x010E00FF
    assert px4_version_number("v1.15.0-rc1") == 0x010F00C0
    assert px4_version_number("v1.15.0-beta2") == 0x010F0080
    assert px4_version_number("v1.16.0-alpha1") == 0x01100040
    assert px4_version_number("v1.14.0-12-gabc1234") == 0x010E0000
    assert px4_version_number("main") is None
    r = flights["quad"]
    for tag, shown in (("v1.15.0-rc1", "v1.15.0-rc"), ("custom-build", "custom-build")):
        path = tmp_path / f"{tag}.ulg"
        write_flight_ulog(r, path, px4_version=tag, sys_autostart=4500)
        _, meta, _ = read_ulog(path, ALL_DATA)
        assert meta.iloc[0]["px4_version"] == shown
        assert meta.iloc[0]["airframe"] == "px4_4500"


def test_bad_flights_are_refused(flights, tmp_path):
    r = flights["quad"]
    with pytest.raises(ValueError, match="no samples"):
        write_flight_ulog(dataclasses.replace(r, t_s=r.t_s[:0]), tmp_path / "x.ulg")
    with pytest.raises(ValueError, match="motors"):
        write_flight_ulog(dataclasses.replace(r, n_motors=13), tmp_path / "x.ulg")
    assert not list(tmp_path.iterdir())
