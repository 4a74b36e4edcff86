"""Write simulated flights as PX4 ULog files (``.ulg``, ULog file format version 1).

The binary format is written here with :mod:`struct` and numpy (no pyulog needed to write):
file header, flag bits ``B``, info ``I``, initial parameters ``P``, formats ``F``, then
add-logged ``A`` and data ``D`` messages in time order.
https://docs.px4.io/main/en/dev_log/ulog_file_format.html

Clock (all timestamps uint64 microseconds, one clock as on PX4): the log starts
:data:`LOG_START_US` after "boot" and the vehicle arms (t = 0 of the
:class:`~pipeline.sim.simulator.FlightResult`) :data:`ARM_OFFSET_S` after the log start, a whole
number of 20 ms steps, so the reader's 50 Hz grid falls exactly on the simulator's samples::

    timestamp = LOG_START_US + ARM_OFFSET_US + round(t_s * 1e6)
    (seconds since the log start, what the ULog reader calls t) = t_s + ARM_OFFSET_S

Topics (PX4 v1.14 uORB layouts): ``vehicle_angular_velocity`` (xyz, rad/s FRD) and
``vehicle_rates_setpoint`` (roll, pitch, yaw, rad/s) at every sample (50 Hz),
``actuator_motors`` (control, 0..1), ``vehicle_status`` (arming_state, nav_state),
``vehicle_land_detected`` and ``vehicle_command`` (arming; for a faulty flight the failure
injection ``failure motor off -i N``, command 420, at the onset). A dataset
(:func:`write_dataset_ulog`) is ``<flight_id>.ulg`` per flight, ``manifest.csv`` and by default
``labels.csv``.

Every field, when each topic is written, the parameters and info keys, and why a partial fault is
written as a motor "off": docs/simulator.md#px4-ulog-output.
"""

from __future__ import annotations

import math
import os
import re
import struct
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd

from pipeline.sim.dataset import MANIFEST, refuse_overwrite, write_manifest
from pipeline.sim.simulator import FlightResult
from pipeline.sources.csv_flights import LABELS

ULOG_MAGIC = b"ULog\x01\x12\x35"
ULOG_VERSION = 1
LOG_START_US = 20_000_000  # the log starts 20 s after boot (file-header timestamp)
ARM_OFFSET_S = 1.0  # arming (flight t = 0) this long after the log start; whole 20 ms steps
ARM_OFFSET_US = int(round(ARM_OFFSET_S * 1e6))
STATUS_PERIOD_S = 0.5  # vehicle_status heartbeat (2 Hz)
LAND_PERIOD_S = 1.0  # vehicle_land_detected heartbeat (PX4's LandDetector: 1 Hz + on change)
NUM_MOTOR_CONTROLS = 12  # actuator_motors.control[12]

SYS_AUTOSTART = {"typhoon_h480": 6011, "quad_x": 4001}  # PX4 airframe ids (SITL Typhoon H480, generic quad x)
MAV_TYPE_BY_MOTORS = {4: 2, 6: 13, 8: 14, 12: 29}  # MAV_TYPE quadrotor, hexarotor, octorotor, dodecarotor

VEHICLE_CMD_COMPONENT_ARM_DISARM = 400
VEHICLE_CMD_INJECT_FAILURE = 420
FAILURE_UNIT_SYSTEM_MOTOR = 101
FAILURE_TYPE_OFF = 1
ARMING_STATE_DISARMED = 1
ARMING_STATE_ARMED = 2
NAV_AUTO_MISSION, NAV_AUTO_LOITER, NAV_AUTO_TAKEOFF = 3, 4, 17
VEHICLE_TYPE_ROTARY_WING = 1
ARM_REASON_COMMAND_EXTERNAL = 4

# ULog message types
_FLAG_BITS, _INFO, _PARAM, _FORMAT, _ADD_LOGGED, _DATA = (ord(c) for c in "BIPFAD")

# ULog type name -> numpy type
_NP = {"uint64_t": "<u8", "int64_t": "<i8", "uint32_t": "<u4", "int32_t": "<i4", "uint16_t": "<u2",
       "int16_t": "<i2", "uint8_t": "u1", "int8_t": "i1", "bool": "?", "float": "<f4", "double": "<f8"}

# Topics: (ULog type, field name, array length or 0) in the .msg order of PX4 v1.14.
TOPIC_FIELDS: dict[str, list[tuple[str, str, int]]] = {
    "vehicle_angular_velocity": [("uint64_t", "timestamp", 0), ("uint64_t", "timestamp_sample", 0),
                                 ("float", "xyz", 3), ("float", "xyz_derivative", 3)],
    "vehicle_rates_setpoint": [("uint64_t", "timestamp", 0), ("float", "roll", 0), ("float", "pitch", 0),
                               ("float", "yaw", 0), ("float", "thrust_body", 3), ("bool", "reset_integral", 0)],
    "actuator_motors": [("uint64_t", "timestamp", 0), ("uint64_t", "timestamp_sample", 0),
                        ("uint16_t", "reversible_flags", 0), ("float", "control", NUM_MOTOR_CONTROLS)],
    "vehicle_status": [("uint64_t", "timestamp", 0), ("uint64_t", "armed_time", 0), ("uint64_t", "takeoff_time", 0),
                       ("uint8_t", "arming_state", 0), ("uint8_t", "latest_arming_reason", 0),
                       ("uint8_t", "latest_disarming_reason", 0), ("uint64_t", "nav_state_timestamp", 0),
                       ("uint8_t", "nav_state_user_intention", 0), ("uint8_t", "nav_state", 0),
                       ("uint16_t", "failure_detector_status", 0), ("uint8_t", "hil_state", 0),
                       ("uint8_t", "vehicle_type", 0), ("bool", "failsafe", 0), ("uint8_t", "system_type", 0),
                       ("uint8_t", "system_id", 0), ("uint8_t", "component_id", 0),
                       ("bool", "pre_flight_checks_pass", 0)],
    "vehicle_land_detected": [("uint64_t", "timestamp", 0), ("bool", "freefall", 0), ("bool", "ground_contact", 0),
                              ("bool", "maybe_landed", 0), ("bool", "landed", 0)],
    "vehicle_command": [("uint64_t", "timestamp", 0), ("float", "param1", 0), ("float", "param2", 0),
                        ("float", "param3", 0), ("float", "param4", 0), ("double", "param5", 0),
                        ("double", "param6", 0), ("float", "param7", 0), ("uint32_t", "command", 0),
                        ("uint8_t", "target_system", 0), ("uint8_t", "target_component", 0),
                        ("uint8_t", "source_system", 0), ("uint8_t", "source_component", 0),
                        ("uint8_t", "confirmation", 0), ("bool", "from_external", 0)],
}
TOPICS = list(TOPIC_FIELDS)


def _layout(fields: list[tuple[str, str, int]]) -> list[tuple[str, str, int]]:
    """PX4's uORB generator orders fields by the size of their base type, largest first (stable)."""
    return sorted(fields, key=lambda f: -np.dtype(_NP[f[0]]).itemsize)


def _format_text(topic: str) -> str:
    fields = _layout(TOPIC_FIELDS[topic])
    return topic + ":" + "".join(f"{t}[{n}] {name};" if n else f"{t} {name};" for t, name, n in fields)


def _data_dtype(topic: str) -> np.dtype:
    """Packed dtype of one whole 'D' message: header (size, type), msg_id, then the fields."""
    cols = [("_size", "<u2"), ("_type", "u1"), ("_msg_id", "<u2")]
    cols += [(name, _NP[t], (n,)) if n else (name, _NP[t]) for t, name, n in _layout(TOPIC_FIELDS[topic])]
    return np.dtype(cols)  # numpy structured dtypes are packed unless align=True


def _msg(msg_type: int, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"ULog message of {len(payload)} bytes is longer than 65535")
    return struct.pack("<HB", len(payload), msg_type) + payload


def _key_value(ulog_type: str, key: str, value) -> bytes:
    """Payload of an info or parameter message: uint8 key length, "type key", value bytes."""
    if ulog_type == "char[]":
        raw = str(value).encode("utf-8")
        type_key = f"char[{len(raw)}] {key}".encode("ascii")
    else:
        raw = struct.pack("<" + np.dtype(_NP[ulog_type]).char, value)
        type_key = f"{ulog_type} {key}".encode("ascii")
    return struct.pack("<B", len(type_key)) + type_key + raw


def px4_version_number(tag: str) -> int | None:
    """``ver_sw_release`` as PX4 encodes a version tag: 0xAABBCCTT (major, minor, patch, type with
    255 release, >= 192 rc, >= 128 beta, >= 64 alpha, 0 dev). ``"v1.14.0"`` -> 0x010E00FF;
    ``"v1.15.0-rc1"`` -> 0x010F00C0; a ``git describe`` tag (``v1.14.0-12-gabc1234``) is dev.
    None when the tag is not ``[v]X.Y.Z[...]``."""
    m = re.fullmatch(r"v?(\d+)\.(\d+)\.(\d+)(.*)", str(tag).strip())
    if not m or any(int(x) > 255 for x in m.groups()[:3]):
        return None
    suffix = m.group(4).lower()
    if not suffix:
        kind = 255
    elif re.search(r"-\d+-g[0-9a-f]+$", suffix) or "dev" in suffix:
        kind = 0
    elif "rc" in suffix:
        kind = 192
    elif "beta" in suffix:
        kind = 128
    elif "alpha" in suffix:
        kind = 64
    else:
        kind = 0
    major, minor, patch = (int(x) for x in m.groups()[:3])
    return (major << 24) | (minor << 16) | (patch << 8) | kind


def flight_timestamps_us(result: FlightResult) -> np.ndarray:
    """uint64 timestamps (us on the log's clock) of the flight's samples."""
    return (LOG_START_US + ARM_OFFSET_US + np.round(np.asarray(result.t_s, dtype=np.float64) * 1e6)).astype(np.uint64)


def onset_timestamp_us(onset_s: float) -> int:
    """The failure command's timestamp for an onset ``onset_s`` seconds after arming: rounded up
    to a whole microsecond (less 1 ns of float noise), so a step at or after the onset stays so."""
    return LOG_START_US + ARM_OFFSET_US + int(math.ceil(float(onset_s) * 1e6 - 1e-3))


def _nav_state(result: FlightResult, t_s: np.ndarray) -> np.ndarray:
    cruise = NAV_AUTO_LOITER if result.spec.mission == "hover" else NAV_AUTO_MISSION
    return np.where(t_s < 0, NAV_AUTO_LOITER,
                    np.where(t_s < result.spec.mission_start_s - 1e-9, NAV_AUTO_TAKEOFF, cruise)).astype(np.uint8)


def _records(topic: str, n: int, msg_id: int) -> np.ndarray:
    dt = _data_dtype(topic)
    rec = np.zeros(n, dtype=dt)
    rec["_size"] = dt.itemsize - 3
    rec["_type"] = _DATA
    rec["_msg_id"] = msg_id
    return rec


def _topic_data(result: FlightResult, ids: dict[str, int]) -> list[tuple[str, np.ndarray]]:
    """Every topic's data messages as packed records (each holds its own 'D' header)."""
    N = int(result.n_motors)
    ts = flight_timestamps_us(result)
    rates = np.asarray(result.rates_rad_s, dtype=np.float32)
    sps = np.asarray(result.rates_sp_rad_s, dtype=np.float32)
    u = np.asarray(result.u, dtype=np.float32)
    on_ground = _landed_mask(result)
    return [("vehicle_angular_velocity", _angular_velocity_records(result, ts, rates, ids["vehicle_angular_velocity"])),
            ("vehicle_rates_setpoint", _rates_setpoint_records(ts, sps, u, ids["vehicle_rates_setpoint"])),
            ("actuator_motors", _actuator_motors_records(ts, u, N, ids["actuator_motors"])),
            ("vehicle_status", _vehicle_status_records(result, ts, on_ground, N, ids["vehicle_status"])),
            ("vehicle_land_detected", _land_detected_records(ts, on_ground, ids["vehicle_land_detected"])),
            ("vehicle_command", _vehicle_command_records(result, ids["vehicle_command"]))]


def _landed_mask(result: FlightResult) -> np.ndarray:
    """(n,) bool per sample: on the ground (the simulator's contact, or before lift-off)."""
    on_ground = np.asarray(result.on_ground, dtype=bool)
    # landed until the manifest's liftoff_s (the CSV's airborne rows start there too), then contact
    lift = result.liftoff_s if np.isfinite(result.liftoff_s) else np.inf
    return on_ground | (np.asarray(result.t_s) < lift - 1e-9)


def _angular_velocity_records(result: FlightResult, ts: np.ndarray, rates: np.ndarray, msg_id: int) -> np.ndarray:
    """vehicle_angular_velocity at every sample: ``xyz`` the logged rates (n, 3) rad/s float32,
    ``xyz_derivative`` their finite difference (rad/s^2; 0 at the first sample)."""
    n = len(result.t_s)
    av = _records("vehicle_angular_velocity", n, msg_id)
    av["timestamp"] = av["timestamp_sample"] = ts
    av["xyz"] = rates
    if n > 1:
        dt_s = np.diff(np.asarray(result.t_s, dtype=np.float64))[:, None]
        av["xyz_derivative"][1:] = (np.diff(rates.astype(np.float64), axis=0) / dt_s).astype(np.float32)
    return av


def _rates_setpoint_records(ts: np.ndarray, sps: np.ndarray, u: np.ndarray, msg_id: int) -> np.ndarray:
    """vehicle_rates_setpoint at every sample: roll, pitch, yaw from ``sps`` (n, 3) rad/s and the
    collective thrust, the mean of the motor commands ``u`` (n, N), in ``thrust_body[2]``."""
    rs = _records("vehicle_rates_setpoint", len(ts), msg_id)
    rs["timestamp"] = ts
    rs["roll"], rs["pitch"], rs["yaw"] = sps[:, 0], sps[:, 1], sps[:, 2]
    rs["thrust_body"][:, 2] = -u.mean(axis=1)  # collective thrust, up is -z (NED)
    return rs


def _actuator_motors_records(ts: np.ndarray, u: np.ndarray, N: int, msg_id: int) -> np.ndarray:
    """actuator_motors at every sample: ``control`` the N motor commands ``u`` (n, N), 0..1, the
    unused of the 12 slots NaN."""
    n = len(ts)
    am = _records("actuator_motors", n, msg_id)
    am["timestamp"] = am["timestamp_sample"] = ts
    control = np.full((n, NUM_MOTOR_CONTROLS), np.nan, dtype=np.float32)
    control[:, :N] = u
    am["control"] = control
    return am


def _vehicle_status_records(result: FlightResult, ts: np.ndarray, on_ground: np.ndarray, N: int,
                            msg_id: int) -> np.ndarray:
    """vehicle_status messages: arming state, nav state (and since when) and take-off time, at the
    heartbeats (every STATUS_PERIOD_S from the log start) and the events between them."""
    t_end_us = int(ts[-1])
    arm_us = LOG_START_US + ARM_OFFSET_US
    # vehicle_status: log start (disarmed), arming, 2 Hz, nav-state changes, take-off (as PX4's
    # commander sets takeoff_time: when the land detector first reports not landed)
    up = np.nonzero(~on_ground)[0]
    liftoff_us = int(ts[up[0]]) if len(up) else None
    beats = np.arange(LOG_START_US, t_end_us + 1, int(round(STATUS_PERIOD_S * 1e6)), dtype=np.int64)
    nav_changes = [arm_us + int(math.ceil(result.spec.mission_start_s * 1e6 - 1e-3))]
    times = np.unique(np.concatenate([beats, [arm_us], [t for t in nav_changes if t <= t_end_us],
                                      [liftoff_us] if liftoff_us is not None else []]).astype(np.int64))
    t_rel = (times - arm_us) / 1e6
    nav = _nav_state(result, t_rel)
    nav_since = np.empty(len(times), dtype=np.uint64)
    for i in range(len(times)):
        nav_since[i] = times[i] if i == 0 or nav[i] != nav[i - 1] else nav_since[i - 1]
    vs = _records("vehicle_status", len(times), msg_id)
    armed = times >= arm_us
    vs["timestamp"] = times.astype(np.uint64)
    vs["armed_time"] = np.where(armed, arm_us, 0)
    if liftoff_us is not None:
        vs["takeoff_time"] = np.where(times >= liftoff_us, liftoff_us, 0)
    vs["arming_state"] = np.where(armed, ARMING_STATE_ARMED, ARMING_STATE_DISARMED)
    vs["latest_arming_reason"] = np.where(armed, ARM_REASON_COMMAND_EXTERNAL, 0)
    vs["nav_state_timestamp"] = nav_since
    vs["nav_state"] = vs["nav_state_user_intention"] = nav
    vs["vehicle_type"] = VEHICLE_TYPE_ROTARY_WING
    vs["system_type"] = MAV_TYPE_BY_MOTORS.get(N, 0)
    vs["system_id"] = vs["component_id"] = 1
    vs["pre_flight_checks_pass"] = True
    return vs


def _land_detected_records(ts: np.ndarray, on_ground: np.ndarray, msg_id: int) -> np.ndarray:
    """vehicle_land_detected messages: ground contact / landed from ``on_ground`` (n,) at the
    heartbeats (every LAND_PERIOD_S from the log start) and at every change."""
    t_end_us = int(ts[-1])
    # vehicle_land_detected: log start, 1 Hz, and every change of on_ground
    change = np.nonzero(np.diff(on_ground.astype(np.int8)) != 0)[0] + 1
    beats = np.arange(LOG_START_US, t_end_us + 1, int(round(LAND_PERIOD_S * 1e6)), dtype=np.int64)
    times = np.unique(np.concatenate([beats, ts[change].astype(np.int64)]))
    # state of the latest sample at or before each message (before arming: the first sample's)
    idx = np.clip(np.searchsorted(ts.astype(np.int64), times, side="right") - 1, 0, None)
    ld = _records("vehicle_land_detected", len(times), msg_id)
    ld["timestamp"] = times.astype(np.uint64)
    ld["ground_contact"] = ld["maybe_landed"] = ld["landed"] = on_ground[idx]
    return ld


def _vehicle_command_records(result: FlightResult, msg_id: int) -> np.ndarray:
    """vehicle_command messages: the arming at t = 0 and, for a faulty flight, the failure
    injection (motor off) at the onset."""
    arm_us = LOG_START_US + ARM_OFFSET_US
    # vehicle_command: arming from a GCS, then the failure injection (faulty flights only)
    s = result.spec
    cmds = [(arm_us, VEHICLE_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0, 0.0), True)]
    if s.fault_motor > 0:
        cmds.append((onset_timestamp_us(s.onset_s), VEHICLE_CMD_INJECT_FAILURE,
                     (FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_OFF, float(s.fault_motor)), False))
    vc = _records("vehicle_command", len(cmds), msg_id)
    vc["timestamp"] = [c[0] for c in cmds]
    vc["command"] = [c[1] for c in cmds]
    for j, name in enumerate(("param1", "param2", "param3")):
        vc[name] = [c[2][j] for c in cmds]
    vc["target_system"] = vc["target_component"] = 1
    vc["source_system"] = [255 if c[3] else 1 for c in cmds]  # a GCS (255/190) or PX4 itself (shell)
    vc["source_component"] = [190 if c[3] else 1 for c in cmds]
    vc["from_external"] = [c[3] for c in cmds]
    return vc


def _info(result: FlightResult, px4_version: str) -> list[tuple[str, str, object]]:
    s = result.spec
    items: list[tuple[str, str, object]] = [("char[]", "sys_name", "hexfdi-sim"), ("char[]", "ver_hw", "HEXFDI_SIM"),
                                            ("char[]", "ver_sw", px4_version)]
    rel = px4_version_number(px4_version)
    if rel is not None:
        items.append(("uint32_t", "ver_sw_release", rel))
    faulty = s.fault_motor > 0
    items += [("int32_t", "time_ref_utc", 0),
              ("char[]", "hexfdi_flight_id", s.flight_id), ("char[]", "hexfdi_airframe", result.airframe),
              ("char[]", "hexfdi_mission", s.mission), ("int32_t", "hexfdi_seed", int(s.seed)),
              ("int32_t", "hexfdi_fault_motor", int(s.fault_motor)),
              ("float", "hexfdi_fault_severity", float(s.severity) if faulty else float("nan")),
              ("double", "hexfdi_fault_onset_s", float(s.onset_s) + ARM_OFFSET_S if faulty else float("nan")),
              ("float", "hexfdi_arm_offset_s", ARM_OFFSET_S)]
    return items


def write_flight_ulog(result: FlightResult, path: str | os.PathLike, *, px4_version: str = "v1.14.0",
                      sys_autostart: int | None = None) -> None:
    """Write one simulated flight as a PX4 ULog file (layout: module docstring).

    px4_version: the PX4 version tag the log claims (``ver_sw``, and ``ver_sw_release`` when it
    parses as vX.Y.Z[-suffix]); sys_autostart: the SYS_AUTOSTART parameter (None: 6011 for
    typhoon_h480, 4001 for quad_x, 0 otherwise). The file appears complete or not at all (written
    to a temporary name beside it, then renamed); an existing file is replaced.
    """
    n, N = len(result.t_s), int(result.n_motors)
    if n == 0:
        raise ValueError(f"flight {result.spec.flight_id}: no samples to write")
    if not 1 <= N <= NUM_MOTOR_CONTROLS:
        raise ValueError(f"flight {result.spec.flight_id}: {N} motors; actuator_motors holds 1..{NUM_MOTOR_CONTROLS}")
    if np.any(np.diff(np.asarray(result.t_s)) <= 0):
        raise ValueError(f"flight {result.spec.flight_id}: sample times must increase")
    if sys_autostart is None:
        sys_autostart = SYS_AUTOSTART.get(result.airframe, 0)

    parts = [ULOG_MAGIC, struct.pack("<BQ", ULOG_VERSION, LOG_START_US),
             _msg(_FLAG_BITS, bytes(16) + struct.pack("<3Q", 0, 0, 0))]
    parts += [_msg(_INFO, _key_value(t, k, v)) for t, k, v in _info(result, px4_version)]
    params = [("SYS_AUTOSTART", int(sys_autostart)), ("CA_ROTOR_COUNT", N),
              ("MAV_TYPE", MAV_TYPE_BY_MOTORS.get(N, 0)), ("SYS_FAILURE_EN", 1)]
    parts += [_msg(_PARAM, _key_value("int32_t", k, v)) for k, v in params]
    parts += [_msg(_FORMAT, _format_text(topic).encode("ascii")) for topic in TOPICS]
    ids = {topic: i for i, topic in enumerate(TOPICS)}
    parts += [_msg(_ADD_LOGGED, struct.pack("<BH", 0, ids[topic]) + topic.encode("ascii")) for topic in TOPICS]

    # data: every message in time order (ties in topic order), as the logger writes them
    chunks, keys = [], []
    for topic, rec in _topic_data(result, ids):
        raw, size = rec.tobytes(), rec.dtype.itemsize
        chunks.extend(raw[i * size:(i + 1) * size] for i in range(len(rec)))
        keys.append(np.stack([rec["timestamp"].astype(np.int64), np.full(len(rec), ids[topic])], axis=1))
    key = np.concatenate(keys)
    order = np.lexsort((key[:, 1], key[:, 0]))
    parts += [chunks[i] for i in order]

    p = Path(path)
    tmp = p.with_name(p.name + ".part")
    try:
        tmp.write_bytes(b"".join(parts))
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()


def labels_frame(results: Sequence[FlightResult]) -> pd.DataFrame:
    """The labels.csv rows (DESIGN.md) of flights written by :func:`write_dataset_ulog`:
    ``file, fault_motor (0 healthy), fault_onset_s (s since the log start), fault_severity``."""
    rows = []
    for r in results:
        s = r.spec
        faulty = s.fault_motor > 0
        rows.append({"file": f"{s.flight_id}.ulg", "fault_motor": int(s.fault_motor),
                     "fault_onset_s": s.onset_s + ARM_OFFSET_S if faulty else float("nan"),
                     "fault_severity": s.severity if faulty else float("nan")})
    return pd.DataFrame(rows, columns=["file", "fault_motor", "fault_onset_s", "fault_severity"])


def write_dataset_ulog(results: Sequence[FlightResult], out_dir: str | os.PathLike, overwrite: bool = False, *,
                       labels: bool = True, px4_version: str = "v1.14.0") -> pd.DataFrame:
    """Write each flight as ``<flight_id>.ulg`` plus ``manifest.csv``; returns the manifest.

    The manifest is the CSV dataset's (:func:`pipeline.sim.dataset.write_dataset`): one
    :meth:`FlightResult.manifest_row` per flight, ``file`` naming its .ulg, times in seconds
    since arming as there, plus ``log_offset_s`` (= :data:`ARM_OFFSET_S`): the ULog reader's t and
    fault onset are manifest times + log_offset_s.

    labels: also write ``labels.csv`` (:func:`labels_frame`). Without it the ULog reader labels a
    healthy flight unknown (-1: a log without a failure command proves nothing) and reports
    fault_severity 0 for every injection; with it healthy flights are 0 and severities exact.
    Refuses to overwrite an existing manifest, labels.csv or flight file unless ``overwrite``.
    """
    out = Path(out_dir)
    names = [f"{r.spec.flight_id}.ulg" for r in results]
    refuse_overwrite(out, [MANIFEST] + ([LABELS] if labels else []) + names, overwrite)
    rows = []
    for r, fname in zip(results, names):
        write_flight_ulog(r, out / fname, px4_version=px4_version)
        rows.append({**r.manifest_row(), "file": fname, "log_offset_s": ARM_OFFSET_S})
    manifest = write_manifest(rows, out)
    if labels:  # full float precision: the onset must land on the same 20 ms step as the simulator's
        labels_frame(results).to_csv(out / LABELS, index=False, lineterminator="\n")
    return manifest
