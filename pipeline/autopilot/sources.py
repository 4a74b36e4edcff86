"""Where a simulated autopilot's topics come from: hexfdi's simulator, a PX4 ULog, a MAVLink tlog.

Each function returns a :class:`~pipeline.autopilot.telemetry.Telemetry` (topics in us since
boot); :func:`telemetry_from_source` picks one from a source string (``sim``, ``ulog:FILE``,
``tlog:FILE``).

- ``sim``: one flight of :func:`pipeline.sim.simulator.simulate_flights`, logged at the rate
  loop's rate (``timing.log_hz = rate_loop_hz``, 250 Hz by default) with no domain topic-rate hold
  and no in-flight log start: the simulator's rows are the flight controller's topics here, and the
  MAVLink streams pick from them. Armed from the start; boot time = flight time (s since arming),
  so ``time_boot_ms`` starts near 0. Landed = the simulator's ``on_ground``. The flight is computed
  before it is served: an accepted LAND changes nothing in it (no closed loop).
- ``ulog:FILE``: ``vehicle_angular_velocity`` (or the v1.9-era ``vehicle_attitude.rollspeed ..``)
  and ``vehicle_rates_setpoint`` at their logged timestamps (already us since boot), armed from
  ``vehicle_status.arming_state == 2``, landed from ``vehicle_land_detected.landed`` (the only land
  detector flag PX4's EXTENDED_SYS_STATE stream reads, ``streams/EXTENDED_SYS_STATE.hpp``), the
  attitude from ``vehicle_attitude.q``. The topic loading is :mod:`pipeline.sources.ulog`'s.
- ``tlog:FILE``: a MAVLink telemetry log (pymavlink's format: 8-byte big-endian us timestamp, then
  the message). Rates from ATTITUDE, setpoints from ATTITUDE_TARGET (else ArduPilot's PID_TUNING
  ``desired``, one sample per yaw-axis message), armed from HEARTBEAT's SAFETY_ARMED flag, landed
  from EXTENDED_SYS_STATE (else HEARTBEAT system_status STANDBY); every topic at its recorded time,
  put on the boot clock of the first ATTITUDE's ``time_boot_ms``.

``start_s`` / ``end_s`` cut a replay: seconds since the log start (ULog ``start_timestamp``, the
tlog's first message), the same clock as ``hexfdi ingest``'s ``t``; a sim flight's seconds since
arming.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from pipeline.autopilot.telemetry import MAV_TYPE_BY_MOTORS, MAV_TYPE_HEXAROTOR, Telemetry, Topic, Truth
from pipeline.common.errors import HexfdiError, InputFileError

US = 1_000_000


def _cut(start_us: int, end_us: int, start_s: float | None, end_s: float | None, origin_us: int) -> tuple[int, int]:
    """The served span (us since boot) from optional bounds in s since ``origin_us``."""
    a = start_us if start_s is None else max(start_us, origin_us + int(round(start_s * US)))
    b = end_us if end_s is None else min(end_us, origin_us + int(round(end_s * US)))
    if b <= a:
        raise HexfdiError(f"--start/--end leave nothing to serve ({start_s} .. {end_s} s)")
    return a, b


# ------------------------------------------------------------------------------------------ sim


@dataclass(frozen=True)
class SimFlight:
    """The flight ``sim`` flies: ``mission`` (pipeline.sim.config.MISSIONS), ``seed``,
    ``fault_motor`` (0 healthy, 1..N), ``onset_s`` (s since arming; None: drawn from
    ``simulate.mission.onset_s``), ``severity`` (remaining thrust fraction, 0 = stop),
    ``duration_s`` (the flight's planned end, s since arming; None: onset + ``post_fault_s``, or as
    the simulator plans a healthy flight), ``airframe`` (None: ``simulate.airframe``).
    ``simulate`` / ``airframes``: the params.yaml blocks (None: the project's params.yaml)."""

    mission: str = "hover"
    seed: int = 1
    fault_motor: int = 1
    onset_s: float | None = None
    severity: float = 0.0
    duration_s: float | None = None
    airframe: str | None = None
    simulate: Mapping[str, Any] | None = None
    airframes: Mapping[str, Any] | None = None


def _stream_sim_block(block: Mapping[str, Any]) -> dict:
    """The simulate block with the log at the rate loop's rate, no topic-rate hold, the log from
    arming: the flight controller's topics rather than a 50 Hz flight table."""
    b = copy.deepcopy(dict(block))
    timing = dict(b.get("timing") or {})
    timing["log_hz"] = float(timing.get("rate_loop_hz", 250.0))
    b["timing"] = timing
    b["domain"] = {**dict(b.get("domain") or {}), "topic_rate_hz": [0.0, 0.0]}
    b["mission"] = {**dict(b.get("mission") or {}), "log_start_fraction": 0.0}
    return b


def sim_telemetry(flight: SimFlight = SimFlight(), start_s: float | None = None,
                  end_s: float | None = None) -> Telemetry:
    """Fly ``flight`` with hexfdi's simulator (batch, before serving) and return its topics."""
    from pipeline.common.params import block, load_params
    from pipeline.sim.airframes import airframe_from_params
    from pipeline.sim.config import sim_config_from_params
    from pipeline.sim.flyability import flyable_specs
    from pipeline.sim.scenario import draw_spec
    from pipeline.sim.simulator import simulate_flights

    need = flight.simulate is None or flight.airframes is None
    params = load_params(required=False) if need else {}
    sim_block = flight.simulate if flight.simulate is not None else (block(params, "simulate") if params else {})
    airframes = flight.airframes if flight.airframes is not None else params.get("airframes")
    cfg = sim_config_from_params(_stream_sim_block(sim_block))
    name = flight.airframe or sim_block.get("airframe", "typhoon_h480")
    af = airframe_from_params(name, airframes)
    healthy = flight.fault_motor == 0
    spec = draw_spec(int(flight.seed), 0, int(flight.fault_motor), af.n_motors, cfg,
                     severity=None if healthy else float(flight.severity), mission=flight.mission)
    if flight.onset_s is not None:
        if flight.onset_s <= cfg.mission.arm_idle_s:
            raise HexfdiError(f"--onset-s {flight.onset_s} must come after arming and idle "
                              f"({cfg.mission.arm_idle_s} s)")
        spec = dataclasses.replace(spec, onset_s=float(flight.onset_s),
                                   end_s=float(flight.onset_s) + spec.end_s - spec.onset_s)
    if flight.duration_s is not None:
        if flight.duration_s <= 0:
            raise HexfdiError(f"--duration-s must be > 0, got {flight.duration_s}")
        spec = dataclasses.replace(spec, end_s=float(flight.duration_s))
    spec = flyable_specs([spec], af, cfg)[0]
    r = simulate_flights([spec], af, cfg, progress=False)[0]
    t_us = np.round(r.t_s * US).astype(np.int64)
    start, end = _cut(int(t_us[0]), int(t_us[-1]), start_s, end_s, 0)
    fault = spec.fault_motor > 0 and spec.onset_s <= r.t_s[-1]
    truth = Truth(int(spec.fault_motor) if fault else 0, float(spec.onset_s) if fault else None,
                  int(round(spec.onset_s * 1000)) if fault else None, float(spec.severity) if fault else None)
    return Telemetry(
        rates=Topic(t_us, r.rates_rad_s), setpoints=Topic(t_us, r.rates_sp_rad_s),
        armed=Topic(t_us[:1], np.ones((1, 1))), landed=Topic(t_us, r.on_ground.astype(float)),
        attitude=Topic(t_us, r.euler_rad), start_us=start, end_us=end,
        mav_type=MAV_TYPE_BY_MOTORS.get(af.n_motors, MAV_TYPE_HEXAROTOR),
        source={"kind": "sim", "airframe": af.name, "mission": spec.mission, "seed": spec.seed,
                "fault_motor": spec.fault_motor, "onset_s": round(spec.onset_s, 6),
                "severity": spec.severity, "planned_end_s": round(spec.end_s, 6), "end_reason": r.end_reason,
                "liftoff_s": round(r.liftoff_s, 6) if math.isfinite(r.liftoff_s) else None,
                "topic_rate_hz": cfg.timing.log_hz},
        truth=truth, extra={"flight": r})


# ----------------------------------------------------------------------------------------- ulog


def ulog_telemetry(path: str | Path, start_s: float | None = None, end_s: float | None = None) -> Telemetry:
    """A PX4 ULog's rate and setpoint topics, arming and landed state (see the module docstring)."""
    from pipeline.sim import quaternion as Q
    from pipeline.sources import ulog as U

    p = Path(path)
    ulog, damage = U._load(p)
    notes: list[str] = list(damage)

    def fail(reason: str):
        raise InputFileError(p, "; ".join([reason, *damage]))

    rates_topic, tr, vr, ts, vs = U._signals(ulog, fail, notes)
    origin = int(ulog.start_timestamp)
    status = U._dataset(ulog, U.STATUS_TOPIC)
    if status is not None and "arming_state" in status:
        t, v = U._sorted_topic(status, ["arming_state"], U.STATUS_TOPIC, notes)
        armed = Topic(t, (v[:, 0] == U.ARMING_STATE_ARMED).astype(float))
    else:
        armed = Topic(tr[:1], np.ones((1, 1)))
        notes.append(f"no {U.STATUS_TOPIC}.arming_state: served as armed throughout")
    land = U._dataset(ulog, U.LAND_TOPIC)
    if land is not None and "landed" in land:
        t, v = U._sorted_topic(land, ["landed"], U.LAND_TOPIC, notes)
        landed = Topic(t, (v[:, 0] != 0).astype(float))
    else:
        landed = Topic(tr[:1], np.zeros((1, 1)))
        notes.append(f"no {U.LAND_TOPIC}.landed: served as in the air throughout")
    att = U._dataset(ulog, U.OLD_RATES_TOPIC)
    attitude = None
    if att is not None and all(f"q[{i}]" in att for i in range(4)):
        t, q = U._sorted_topic(att, [f"q[{i}]" for i in range(4)], U.OLD_RATES_TOPIC, notes)
        attitude = Topic(t, Q.to_euler(q))
    _, mav_type, n_motors, airframe = U._airframe(ulog.initial_parameters)
    if mav_type is None:
        mav_type = MAV_TYPE_BY_MOTORS.get(int(n_motors), MAV_TYPE_HEXAROTOR) if np.isfinite(n_motors) \
            else MAV_TYPE_HEXAROTOR
    start, end = _cut(int(min(tr[0], ts[0])), int(max(tr[-1], ts[-1])), start_s, end_s, origin)
    rates, sps = Topic(tr, vr), Topic(ts, vs)
    return Telemetry(
        rates=rates, setpoints=sps, armed=armed, landed=landed, attitude=attitude, start_us=start, end_us=end,
        mav_type=int(mav_type),
        source={"kind": "ulog", "file": str(p), "rates_topic": rates_topic, "airframe": airframe,
                "log_start_us": origin, "rates_hz": round(float(rates.rate_hz()), 3),
                "setpoints_hz": round(float(sps.rate_hz()), 3), "notes": notes},
        origin_us=origin)


# ----------------------------------------------------------------------------------------- tlog


MAV_STATE_STANDBY = 3
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_LANDED_STATE_ON_GROUND = 1
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8


TLOG_STAMP_BYTES = 8
MAVLINK_V1_MAGIC, MAVLINK_V2_MAGIC = 0xFE, 0xFD
MAVLINK_SIGNATURE_BYTES = 13


def tlog_damage(raw: bytes) -> list[str]:
    """What is wrong with a tlog's framing (8-byte timestamp, then a MAVLink 1 or 2 frame, again
    and again): empty list for a whole file. Raises :class:`ValueError` when the first record is
    not a timestamped MAVLink frame (not a tlog at all); otherwise notes where the framing breaks
    (bytes pymavlink's robust parser skips) and a last frame cut short (a truncated log)."""
    if len(raw) <= TLOG_STAMP_BYTES or raw[TLOG_STAMP_BYTES] not in (MAVLINK_V1_MAGIC, MAVLINK_V2_MAGIC):
        head = raw[:TLOG_STAMP_BYTES + 4]
        raise ValueError(f"not a MAVLink tlog (no MAVLink frame after the first 8-byte timestamp; "
                         f"{len(raw)} bytes, starts with {head!r})")
    notes, at = [], 0
    while at < len(raw):
        frame = at + TLOG_STAMP_BYTES
        if frame >= len(raw):
            notes.append(f"the file ends inside a record at byte {at} of {len(raw)} (truncated log)")
            break
        magic = raw[frame]
        if magic not in (MAVLINK_V1_MAGIC, MAVLINK_V2_MAGIC):
            notes.append(f"no MAVLink frame at byte {frame} of {len(raw)}: the parser skips bytes from there")
            break
        if frame + 3 > len(raw):
            notes.append(f"the file ends inside a message at byte {frame} of {len(raw)} (truncated log)")
            break
        size = (6 + raw[frame + 1] + 2 if magic == MAVLINK_V1_MAGIC else
                10 + raw[frame + 1] + 2 + (MAVLINK_SIGNATURE_BYTES if raw[frame + 2] & 1 else 0))
        if frame + size > len(raw):
            notes.append(f"the file ends inside a message at byte {frame} of {len(raw)} (truncated log)")
            break
        at = frame + size
    return notes


def tlog_telemetry(path: str | Path, start_s: float | None = None, end_s: float | None = None) -> Telemetry:
    """A MAVLink tlog's rates, setpoints, arming and landed state (see the module docstring)."""
    from pymavlink import mavutil

    p = Path(path)
    damage = _tlog_file_damage(p)
    try:
        log = mavutil.mavlink_connection(str(p), dialect="ardupilotmega", robust_parsing=True)
        rows, vehicle, first_ts = _tlog_rows(log)
    except Exception as exc:  # pymavlink parses untrusted bytes (a frame cut inside its header fails in it)
        msg = str(exc).splitlines()[0][:200] if str(exc) else ""
        said = f"not a readable tlog: {type(exc).__name__}: {msg}".rstrip(": ")
        raise InputFileError(p, "; ".join([said, *damage])) from exc
    if not rows["att"]:
        raise InputFileError(p, "; ".join(["no ATTITUDE messages from the vehicle: no body rates to replay", *damage]))
    sp = rows["tgt"] or rows["pid"]
    if not sp:
        raise InputFileError(p, "; ".join(["no ATTITUDE_TARGET or PID_TUNING messages: no rate setpoints to replay",
                                           *damage]))
    att = np.array(rows["att"], dtype=np.float64)
    # recorded time (s) -> us since boot: the first ATTITUDE's time_boot_ms at its recorded time
    boot0_us = int(round(att[0, 1] * 1000 - (att[0, 0] - first_ts) * US))

    def clock(ts: np.ndarray) -> np.ndarray:
        return boot0_us + np.round((ts - first_ts) * US).astype(np.int64)

    sp_a = np.array(sp, dtype=np.float64)
    t_att = clock(att[:, 0])
    armed, landed, mav_type = _tlog_states(rows, clock, t_att)
    rates, sps = Topic(t_att, att[:, 2:5]), Topic(clock(sp_a[:, 0]), sp_a[:, 1:4])
    start, end = _cut(int(min(rates.t_us[0], sps.t_us[0])), int(max(rates.t_us[-1], sps.t_us[-1])),
                      start_s, end_s, boot0_us)
    return Telemetry(
        rates=rates, setpoints=sps, armed=armed, landed=landed, attitude=Topic(t_att, att[:, 5:8]),
        start_us=start, end_us=end, mav_type=mav_type,
        source={"kind": "tlog", "file": str(p), "vehicle": list(vehicle) if vehicle else None,
                "setpoints_from": "ATTITUDE_TARGET" if rows["tgt"] else "PID_TUNING",
                "rates_hz": round(float(rates.rate_hz()), 3), "setpoints_hz": round(float(sps.rate_hz()), 3),
                "notes": damage},
        origin_us=boot0_us)


def _tlog_file_damage(p: Path) -> list[str]:
    """The notes of :func:`tlog_damage` on the file at ``p``; raises :class:`InputFileError` when
    it cannot be read, is empty or is not a tlog."""
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputFileError(p, f"cannot read file: {exc.strerror or exc}") from None
    if not raw:
        raise InputFileError(p, "empty file")
    try:
        return tlog_damage(raw)
    except ValueError as exc:
        raise InputFileError(p, str(exc)) from None


def _tlog_rows(log) -> tuple[dict[str, list], tuple[int, int] | None, float | None]:
    """Read a pymavlink connection to its end, then close it: ``(rows, vehicle, first_ts)``.

    rows: by kind, tuples starting with the recorded time (s): "att" ATTITUDE (time_boot_ms, 3
    rates rad/s, roll, pitch, yaw rad), "tgt" ATTITUDE_TARGET (3 body rates rad/s), "pid"
    PID_TUNING (the 3 axes' last ``desired``, one row per yaw-axis message), "hb" HEARTBEAT
    (base_mode, system_status, type), "ext" EXTENDED_SYS_STATE (landed_state). vehicle: the
    (system, component) of the first HEARTBEAT not from a GCS nor from an invalid autopilot, None
    without one; once it is known only its messages count, and only its HEARTBEATs ever do.
    first_ts: the first message's recorded time (s), None when there is none."""
    rows: dict[str, list] = {k: [] for k in ("att", "tgt", "pid", "hb", "ext")}
    pid = {1: (0.0, 0.0), 2: (0.0, 0.0), 3: (0.0, 0.0)}
    vehicle = None
    first_ts = None
    try:
        while True:
            m = log.recv_match(type=["HEARTBEAT", "ATTITUDE", "ATTITUDE_TARGET", "PID_TUNING", "EXTENDED_SYS_STATE"])
            if m is None:
                break
            ts = float(getattr(m, "_timestamp", 0.0))
            first_ts = ts if first_ts is None else first_ts
            src = (m.get_srcSystem(), m.get_srcComponent())
            kind = m.get_type()
            if kind == "HEARTBEAT":
                if vehicle is None and m.type != MAV_TYPE_GCS and m.autopilot != MAV_AUTOPILOT_INVALID:
                    vehicle = src
                if src == vehicle:
                    rows["hb"].append((ts, m.base_mode, m.system_status, m.type))
                continue
            if vehicle is not None and src != vehicle:
                continue
            if kind == "ATTITUDE":
                rows["att"].append((ts, m.time_boot_ms, m.rollspeed, m.pitchspeed, m.yawspeed, m.roll, m.pitch, m.yaw))
            elif kind == "ATTITUDE_TARGET":
                rows["tgt"].append((ts, m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate))
            elif kind == "PID_TUNING" and m.axis in pid:
                pid[m.axis] = (m.desired, m.achieved)
                if m.axis == 3:
                    rows["pid"].append((ts, pid[1][0], pid[2][0], pid[3][0]))
            elif kind == "EXTENDED_SYS_STATE":
                rows["ext"].append((ts, m.landed_state))
    finally:
        log.close()
    return rows, vehicle, first_ts


def _tlog_states(rows: dict[str, list], clock, t_att: np.ndarray) -> tuple[Topic, Topic, int]:
    """``(armed, landed, mav_type)`` from the rows of :func:`_tlog_rows`: armed from HEARTBEAT's
    SAFETY_ARMED flag (else armed throughout), landed from EXTENDED_SYS_STATE (else HEARTBEAT
    system_status STANDBY, else in the air throughout), MAV_TYPE from the first HEARTBEAT (else a
    hexarotor). clock: recorded time (s) -> us since boot; t_att: the ATTITUDE times (us since boot)."""
    hb = np.array(rows["hb"], dtype=np.float64) if rows["hb"] else None
    if hb is not None:
        armed = Topic(clock(hb[:, 0]), ((hb[:, 1].astype(int) & MAV_MODE_FLAG_SAFETY_ARMED) > 0).astype(float))
        mav_type = int(hb[0, 3])
    else:
        armed, mav_type = Topic(t_att[:1], np.ones((1, 1))), MAV_TYPE_HEXAROTOR
    if rows["ext"]:
        ext = np.array(rows["ext"], dtype=np.float64)
        landed = Topic(clock(ext[:, 0]), (ext[:, 1] == MAV_LANDED_STATE_ON_GROUND).astype(float))
    elif hb is not None:
        landed = Topic(clock(hb[:, 0]), (hb[:, 2] == MAV_STATE_STANDBY).astype(float))
    else:
        landed = Topic(t_att[:1], np.zeros((1, 1)))
    return armed, landed, mav_type


def telemetry_from_source(source: str, flight: SimFlight = SimFlight(), start_s: float | None = None,
                          end_s: float | None = None) -> Telemetry:
    """``sim`` (fly ``flight``), ``ulog:FILE`` or ``tlog:FILE``."""
    kind, _, arg = source.partition(":")
    if kind == "sim" and not arg:
        return sim_telemetry(flight, start_s, end_s)
    if kind == "ulog" and arg:
        return ulog_telemetry(arg, start_s, end_s)
    if kind == "tlog" and arg:
        return tlog_telemetry(arg, start_s, end_s)
    raise HexfdiError(f"source must be sim, ulog:FILE or tlog:FILE, got {source!r}")
