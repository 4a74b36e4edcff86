"""The simulated autopilot (pipeline/autopilot) on real UDP sockets on 127.0.0.1: a pymavlink peer
(system 1, component 191, as ``hexfdi monitor``) checks what PX4 / ArduPilot would send and answer.

Rates are measured in sim time (the messages' time_boot_ms), so they do not depend on the machine's
speed; every wait has a wall-clock bound. The sim flight is computed once per module."""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import yaml

from pymavlink import mavutil

from pipeline.autopilot import Autopilot, AutopilotConfig, SimFlight
from pipeline.autopilot import streams as S
from pipeline.autopilot.sources import sim_telemetry, tlog_damage, tlog_telemetry, ulog_telemetry
from tests.conftest import CALM, QUICK_SIM, free_udp_port, merged

ROOT = Path(__file__).resolve().parents[1]
QUAD_ULOG = ROOT / "tests" / "data" / "ulog" / "px4-ulog-rs_quadrotor_local.ulg"
SPEED = 4.0                  # sim seconds per wall second
WALL_S = 10.0                # no wait is longer than this (wall s)
SIM_PARAMS = merged(QUICK_SIM, CALM)
FAULT_MOTOR, ONSET_S = 3, 3.0


@pytest.fixture(scope="module")
def sim_tel():
    """One quick calm hover, motor 3 stops at 3.0 s (about 4.5 s of flight)."""
    return sim_telemetry(SimFlight(fault_motor=FAULT_MOTOR, onset_s=ONSET_S, simulate=SIM_PARAMS, airframes=None))


class Peer:
    """The monitor's end: ``udpin`` on a free port, as system 1 component 191."""

    def __init__(self):
        self.port = free_udp_port()
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}", source_system=1, source_component=191)
        self.msgs: list = []

    @property
    def connect(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def recv_until(self, done, wall_s: float = WALL_S) -> list:
        """Receive (keeping every message in ``msgs``) until ``done(msg)`` is true; the messages of this
        call. Fails after ``wall_s``."""
        got, end = [], time.monotonic() + wall_s
        while time.monotonic() < end:
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            self.msgs.append(m)
            got.append(m)
            if done(m):
                return got
        raise AssertionError(f"gave up after {wall_s} s; last messages {[x.get_type() for x in got[-5:]]}")

    def recv_for(self, wall_s: float) -> list:
        """Everything that arrives in ``wall_s`` (wall s)."""
        got, end = [], time.monotonic() + wall_s
        while time.monotonic() < end:
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is not None:
                self.msgs.append(m)
                got.append(m)
        return got

    def command(self, command: int, *params: float, target=(1, 1)) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(target[0], target[1], command, 0, *p)

    def ack(self, command: int) -> object:
        return self.recv_until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)[-1]

    def close(self):
        self.conn.close()


def from_vehicle(msgs, kind: str) -> list:
    return [m for m in msgs if m.get_type() == kind and m.get_srcSystem() == 1 and m.get_srcComponent() == 1]


def rate_hz(msgs, kind: str, after_ms: int = -1) -> float:
    """Messages per sim second from their time_boot_ms (the first to the last)."""
    tb = [m.time_boot_ms for m in from_vehicle(msgs, kind) if m.time_boot_ms > after_ms]
    assert len(tb) >= 3, f"only {len(tb)} {kind}"
    return (len(tb) - 1) / ((tb[-1] - tb[0]) / 1000.0)


def past_ms(ms: int):
    """done() for recv_until: an ATTITUDE from the vehicle at or after time_boot_ms ``ms``."""
    return lambda m: m.get_type() == "ATTITUDE" and m.get_srcSystem() == 1 and m.time_boot_ms >= ms


@contextmanager
def serving(peer: Peer, telemetry=None, **options):
    """An Autopilot in a thread, sending to ``peer``; stopped and joined on exit."""
    options.setdefault("speed", SPEED)
    ap = Autopilot(AutopilotConfig(connect=peer.connect, **options), telemetry=telemetry)
    ap.start()
    try:
        yield ap
    finally:
        summary = ap.stop(WALL_S)
        peer.close()
        assert summary["status"] in ("finished", "stopped"), summary["error"]


@pytest.fixture
def peer():
    return Peer()


# --------------------------------------------------------------------------------------------- PX4


def test_heartbeat_says_px4_hexarotor_armed(peer, sim_tel):
    with serving(peer, sim_tel):
        hb = peer.recv_until(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1)[-1]
        ext = peer.recv_until(lambda m: m.get_type() == "EXTENDED_SYS_STATE")[-1]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == mavutil.mavlink.MAV_TYPE_HEXAROTOR and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.system_status == mavutil.mavlink.MAV_STATE_ACTIVE      # PX4: ACTIVE whenever armed
    assert ext.landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND   # armed, idling before take-off


@pytest.mark.parametrize("mode", ["onboard", "normal", "onboard_low_bandwidth"])
def test_default_rates_are_px4s_for_the_mode(peer, sim_tel, mode):
    with serving(peer, sim_tel, mode=mode, speed=8.0):
        msgs = peer.recv_until(past_ms(4000))
    want = S.PX4_DEFAULT_HZ[mode]
    assert rate_hz(msgs, "ATTITUDE") == pytest.approx(want[S.MSG_ATTITUDE], rel=0.05)
    assert rate_hz(msgs, "ATTITUDE_TARGET") == pytest.approx(want[S.MSG_ATTITUDE_TARGET], rel=0.05)
    landed = [m.landed_state for m in from_vehicle(msgs, "EXTENDED_SYS_STATE")]
    assert landed[0] == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND and mavutil.mavlink.MAV_LANDED_STATE_IN_AIR in landed


def test_511_sets_rates_never_above_the_topic(peer, sim_tel):
    with serving(peer, sim_tel) as ap:
        peer.recv_until(lambda m: m.get_type() == "HEARTBEAT")
        peer.command(511, S.MSG_ATTITUDE_TARGET, 20000)           # 50 Hz
        assert peer.ack(511).result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        peer.command(511, S.MSG_ATTITUDE, 2000)                   # 500 Hz, above the 250 Hz topic
        ack = peer.ack(511)
        t_ack = max(m.time_boot_ms for m in from_vehicle(peer.msgs, "ATTITUDE"))
        msgs = peer.recv_until(past_ms(t_ack + 1500))
        peer.command(511, 105, 10000)                             # HIGHRES_IMU: no such stream here
        unknown = peer.ack(511)
        peer.command(511, 0, 10000)                               # HEARTBEAT is refused
        heartbeat = peer.ack(511)
    assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (1, 191)
    assert rate_hz(msgs, "ATTITUDE_TARGET", t_ack + 100) == pytest.approx(50.0, rel=0.03)
    topic_hz = sim_tel.rates.rate_hz()
    got = rate_hz(msgs, "ATTITUDE", t_ack + 100)
    assert got <= topic_hz * 1.01 and got == pytest.approx(topic_hz, rel=0.03)
    assert unknown.result == heartbeat.result == mavutil.mavlink.MAV_RESULT_FAILED
    logged = [c for c in ap.summary()["commands"] if c["command"] == 511]
    assert [c["params"][:2] for c in logged] == [[83.0, 20000.0], [30.0, 2000.0], [105.0, 10000.0], [0.0, 10000.0]]
    assert [c["result"] for c in logged] == [0, 0, 4, 4]


def test_511_minus_one_stops_and_zero_restores_the_default(peer, sim_tel):
    with serving(peer, sim_tel):
        peer.recv_until(lambda m: m.get_type() == "ATTITUDE_TARGET")
        peer.command(511, S.MSG_ATTITUDE_TARGET, -1)
        assert peer.ack(511).result == 0
        t0 = max(m.time_boot_ms for m in from_vehicle(peer.msgs, "ATTITUDE"))
        stopped = peer.recv_until(past_ms(t0 + 1000))
        peer.command(511, S.MSG_ATTITUDE_TARGET, 0)
        assert peer.ack(511).result == 0
        t1 = max(m.time_boot_ms for m in from_vehicle(peer.msgs, "ATTITUDE"))
        again = peer.recv_until(past_ms(t1 + 1600))
    assert not [m for m in from_vehicle(stopped, "ATTITUDE_TARGET") if m.time_boot_ms > t0 + 200]
    assert rate_hz(again, "ATTITUDE_TARGET", t1 + 100) == pytest.approx(10.0, rel=0.05)


def test_ignore_511_keeps_the_default_rates_and_does_not_answer(peer, sim_tel):
    with serving(peer, sim_tel, ignore_511=True) as ap:
        peer.recv_until(lambda m: m.get_type() == "HEARTBEAT")
        peer.command(511, S.MSG_ATTITUDE_TARGET, 20000)
        t0 = max([m.time_boot_ms for m in from_vehicle(peer.msgs, "ATTITUDE")] + [0])
        msgs = peer.recv_until(past_ms(t0 + 2000))
    assert not [m for m in msgs if m.get_type() == "COMMAND_ACK"]
    assert rate_hz(msgs, "ATTITUDE_TARGET", t0 + 100) == pytest.approx(10.0, rel=0.05)
    assert ap.summary()["commands"][0]["result"] is None


@pytest.mark.parametrize("answer", ["accepted", "denied", "none"])
def test_alarm_commands_are_answered_as_asked(peer, sim_tel, answer):
    land, rtl, term = 21, 20, 185
    with serving(peer, sim_tel, command_ack=answer) as ap:
        peer.recv_until(lambda m: m.get_type() == "HEARTBEAT")
        for cmd in (land, rtl, term):
            peer.command(cmd, 1.0 if cmd == term else 0.0)
        peer.command(400, 1.0)                      # COMPONENT_ARM_DISARM: not simulated
        assert peer.ack(400).result == mavutil.mavlink.MAV_RESULT_UNSUPPORTED
        peer.command(land, target=(7, 1))           # another vehicle's: PX4 answers FAILED
        other = peer.ack(land)
        acks = [m for m in peer.msgs if m.get_type() == "COMMAND_ACK" and m.command in (land, rtl, term)][:-1]
        summary = ap.summary()
    assert other.result == mavutil.mavlink.MAV_RESULT_FAILED
    want = {"accepted": mavutil.mavlink.MAV_RESULT_ACCEPTED, "denied": mavutil.mavlink.MAV_RESULT_DENIED}
    if answer == "none":
        assert acks == []                            # the ARM ack came after all three: none was coming
    else:
        assert sorted(a.command for a in acks) == [rtl, land, term]
        assert {a.result for a in acks} == {want[answer]}
    logged = summary["commands"]
    assert [c["command"] for c in logged] == [land, rtl, term, 400, land]
    assert logged[2]["params"][0] == 1.0 and logged[0]["time_boot_ms"] is not None
    assert all(c["from"] == [1, 191] for c in logged)


def test_reboot_restarts_the_clock_and_forgets_511(peer, sim_tel):
    with serving(peer, sim_tel, reboot_at_s=1.5, reboot_silence_s=0.5) as ap:
        peer.recv_until(lambda m: m.get_type() == "HEARTBEAT")
        peer.command(511, S.MSG_ATTITUDE_TARGET, 20000)
        assert peer.ack(511).result == 0
        before = peer.recv_until(past_ms(1400))
        # after the reboot time_boot_ms starts again from the reboot: about the silence, 500 ms
        after = peer.recv_until(lambda m: m.get_type() == "ATTITUDE" and 400 <= m.time_boot_ms < 1400)
        after += peer.recv_until(past_ms(2600))
        summary = ap.summary()
    assert rate_hz(before, "ATTITUDE_TARGET", 300) == pytest.approx(50.0, rel=0.05)
    tb = [m.time_boot_ms for m in from_vehicle(before + after, "ATTITUDE")]
    back = [i for i in range(1, len(tb)) if tb[i] < tb[i - 1]]
    assert len(back) == 1 and tb[back[0] - 1] < 1500                  # silent from 1.5 s on
    first = tb[back[0]]
    assert 496 <= first <= 510
    rebooted = from_vehicle(before + after, "ATTITUDE")[back[0]:] + [
        m for m in after if m.get_type() == "ATTITUDE_TARGET" and m.time_boot_ms < 1400]
    assert rate_hz(rebooted, "ATTITUDE_TARGET") == pytest.approx(10.0, rel=0.06)   # the default again
    assert rate_hz(rebooted, "ATTITUDE") == pytest.approx(100.0, rel=0.05)
    assert summary["reboots"] == [{"at_s": 1.5, "silent_until_s": 2.0}]
    assert [b["boot"] for b in summary["boots"]] == [0, 1]


def test_the_sim_source_tells_the_truth(sim_tel):
    truth = sim_tel.truth
    assert (truth.fault_motor, truth.onset_s, truth.onset_time_boot_ms, truth.severity) == (FAULT_MOTOR, ONSET_S,
                                                                                           3000, 0.0)
    flight = sim_tel.extra["flight"]
    assert flight.label[flight.t_s >= ONSET_S].min() == FAULT_MOTOR and flight.label[flight.t_s < ONSET_S].max() == 0
    assert sim_tel.rates.rate_hz() == pytest.approx(250.0)          # the rate loop's topics, no 50 Hz table
    assert sim_tel.start_us == 0 and sim_tel.end_us > ONSET_S * 1e6


def test_garbage_does_not_stop_the_stream(peer, sim_tel):
    with serving(peer, sim_tel, garbage_rate_hz=60.0) as ap:
        peer.recv_until(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1)
        msgs = peer.recv_until(past_ms(2000))
        peer.command(511, S.MSG_ATTITUDE_TARGET, 20000)
        assert peer.ack(511).result == 0
        msgs += peer.recv_until(past_ms(3600))
        summary = ap.summary()
    counts = summary["garbage"]
    assert sum(counts.values()) >= 100 and min(counts.values()) > 0
    assert {m.get_srcSystem() for m in msgs} >= {1, 42, 255}
    assert summary["sent"]["ATTITUDE"]["rate_hz"] == pytest.approx(100.0, rel=0.02)
    # pymavlink's parser keeps its state from one datagram to the next: a garbage datagram that holds
    # a start byte can swallow the real packets after it, so some are lost here, never the stream
    tb = [m.time_boot_ms for m in from_vehicle(msgs, "ATTITUDE") if m.time_boot_ms > 1000]
    assert len(tb) >= 0.5 * (tb[-1] - tb[0]) / 10 and max(np.diff(tb)) < 250
    assert rate_hz(msgs, "ATTITUDE_TARGET", 2300) == pytest.approx(50.0, rel=0.25)


# --------------------------------------------------------------------------------------- ArduPilot


def test_ardupilot_sends_pid_tuning_per_axis(peer, sim_tel):
    with serving(peer, sim_tel, flavour="ardupilot", extra1_hz=25.0):
        hb = peer.recv_until(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1)[-1]
        msgs = peer.recv_until(past_ms(3000))
    assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.system_status == mavutil.mavlink.MAV_STATE_STANDBY          # ArduPilot: landed is STANDBY
    assert not from_vehicle(msgs, "ATTITUDE_TARGET")
    assert rate_hz(msgs, "ATTITUDE") == pytest.approx(25.0, rel=0.05)
    ours = [m for m in msgs if m.get_srcSystem() == 1 and m.get_type() in ("ATTITUDE", "PID_TUNING")]
    checked = 0
    for i, m in enumerate(ours[:-3]):
        if m.get_type() != "ATTITUDE":
            continue
        pids = ours[i + 1:i + 4]
        assert [p.get_type() for p in pids] == ["PID_TUNING"] * 3 and [p.axis for p in pids] == [1, 2, 3]
        j = int(np.searchsorted(sim_tel.setpoints.t_us, m.time_boot_ms * 1000))
        assert sim_tel.setpoints.t_us[j] == m.time_boot_ms * 1000
        sp = sim_tel.setpoints.values[j].astype(np.float32)
        assert [p.desired for p in pids] == pytest.approx(list(sp), abs=1e-7)
        assert [p.achieved for p in pids] == [m.rollspeed, m.pitchspeed, m.yawspeed]
        checked += 1
    assert checked >= 50


# ------------------------------------------------------------------------------------------ replays


def test_ulog_replay_sends_the_logged_angular_velocity(peer):
    from pyulog import ULog

    tel = ulog_telemetry(QUAD_ULOG, start_s=10.0, end_s=13.0)
    with serving(peer, tel, speed=6.0):
        hb = peer.recv_until(lambda m: m.get_type() == "HEARTBEAT")[-1]
        msgs = peer.recv_until(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms >= tel.end_us // 1000 - 100)
    d = ULog(str(QUAD_ULOG), ["vehicle_angular_velocity"]).get_dataset("vehicle_angular_velocity").data
    t_ms = d["timestamp"].astype(np.int64) // 1000
    xyz = np.column_stack([d[f"xyz[{i}]"] for i in range(3)]).astype(np.float32)
    att = from_vehicle(msgs, "ATTITUDE")
    idx = [int(np.searchsorted(t_ms, m.time_boot_ms)) for m in att]
    assert all(t_ms[i] == m.time_boot_ms for i, m in zip(idx, att))
    assert np.all(np.diff(idx) > 0)                                   # in order, each sample once
    assert [[m.rollspeed, m.pitchspeed, m.yawspeed] for m in att] == xyz[idx].tolist()
    window = np.sum((t_ms >= tel.start_us // 1000) & (t_ms <= tel.end_us // 1000))
    assert len(att) >= 0.95 * window                                  # close pairs: the later one wins
    assert hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    assert rate_hz(msgs, "ATTITUDE_TARGET") == pytest.approx(10.0, rel=0.05)


def test_an_old_ulog_serves_vehicle_attitude_rates():
    tel = ulog_telemetry(ROOT / "tests" / "data" / "ulog" / "zlite-PX4_flight_review_3DRFlight_2.ulg")
    assert tel.source["rates_topic"] == "vehicle_attitude"          # PX4 v1.8: no vehicle_angular_velocity
    assert tel.mav_type == mavutil.mavlink.MAV_TYPE_HEXAROTOR and tel.truth is None
    assert tel.is_armed(tel.start_us + 5_000_000) and tel.landed.values.min() == 0.0


def write_tlog(path: Path, seconds: float = 3.0, hz: float = 50.0) -> list:
    """A tlog as pymavlink's mavlogfile reads it (8-byte big-endian us timestamp + the message), a
    PX4 hexarotor in the air: HEARTBEAT 1 Hz, ATTITUDE and ATTITUDE_TARGET at ``hz``. Returns the
    ATTITUDE rates written, in order."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    class Sink:
        def write(self, b):
            pass

    enc = mav.MAVLink(Sink(), srcSystem=1, srcComponent=1)
    rng = np.random.default_rng(3)
    t0_us, boot_ms, rates = 1_700_000_000_000_000, 60_000, []
    with open(path, "wb") as f:
        def put(t_s, msg):
            f.write(struct.pack(">Q", t0_us + int(round(t_s * 1e6))) + msg.pack(enc))
        for k in range(int(seconds * hz)):
            t = k / hz
            if k % int(hz) == 0:
                put(t, mav.MAVLink_heartbeat_message(13, 12, 129 | 16, 0, 4, 3))
                put(t, mav.MAVLink_extended_sys_state_message(0, 2))
            r = rng.normal(0, 0.5, 3).astype(np.float32)
            rates.append(r.tolist())
            put(t, mav.MAVLink_attitude_message(boot_ms + int(t * 1000), 0.0, 0.0, 0.0, *map(float, r)))
            put(t + 0.001, mav.MAVLink_attitude_target_message(0, 0, [1, 0, 0, 0], *map(float, -r), 0.5))
    return rates


def test_tlog_replay_sends_the_recorded_messages(peer, tmp_path):
    rates = write_tlog(tmp_path / "flight.tlog")
    tel = tlog_telemetry(tmp_path / "flight.tlog")
    assert tel.start_us == 60_000_000 and tel.rates.rate_hz() == pytest.approx(50.0, rel=1e-3)
    with serving(peer, tel, speed=3.0):
        peer.recv_until(lambda m: m.get_type() == "HEARTBEAT")
        peer.command(511, S.MSG_ATTITUDE_TARGET, 20000)
        msgs = peer.recv_until(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms >= 62_900)
    att = from_vehicle(msgs, "ATTITUDE")
    assert [m.time_boot_ms for m in att] == [60_000 + 20 * k for k in range(len(att))]
    assert [[m.rollspeed, m.pitchspeed, m.yawspeed] for m in att] == rates[:len(att)]
    tgt = [m for m in from_vehicle(msgs, "ATTITUDE_TARGET") if m.time_boot_ms > 60_300]
    assert tgt and all(t.body_roll_rate == -rates[(t.time_boot_ms - 60_001) // 20][0] for t in tgt)
    assert {m.landed_state for m in from_vehicle(msgs, "EXTENDED_SYS_STATE")} == {2}


# --------------------------------------------------------------------------------------- the process


def test_cli_process_killed_and_restarted_boots_again(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"simulate": SIM_PARAMS}))
    port = free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=191)

    def start(n: int):
        summary = tmp_path / f"summary{n}.json"
        cmd = [sys.executable, "-m", "pipeline.autopilot", "sim", "--connect", f"udpout:127.0.0.1:{port}",
               "--params", str(params), "--fault-motor", "2", "--onset-s", "3", "--speed", "2",
               "--summary", str(summary)]
        return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE), summary

    def first_attitude_after(ms: int | None, wall_s: float = 30.0):
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            m = conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.2)
            if m is not None and (ms is None or m.time_boot_ms >= ms):
                return m
        raise AssertionError("no ATTITUDE")

    procs = []
    try:
        p1, s1 = start(1)
        procs.append(p1)
        first_attitude_after(1500)
        truth = json.loads(s1.read_text())["truth"]          # written before the first message
        p1.send_signal(signal.SIGKILL)
        p1.wait(WALL_S)
        p2, s2 = start(2)
        procs.append(p2)
        while conn.recv_match(blocking=False) is not None:    # what the first one had sent
            pass
        again = first_attitude_after(None)
        assert again.time_boot_ms < 300                       # a fresh boot
        p2.wait(30)
        assert p2.returncode == 0, p2.stderr.read().decode()
        done = json.loads(s2.read_text())
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(WALL_S)
        conn.close()
    assert truth == {"fault_motor": 2, "onset_s": 3.0, "onset_time_boot_ms": 3000, "severity": 0.0}
    assert done["status"] == "finished" and done["truth"] == truth
    assert done["sent"]["ATTITUDE"]["rate_hz"] == pytest.approx(100.0, rel=0.02)
    assert done["source"]["kind"] == "sim" and done["source"]["fault_motor"] == 2


def test_the_hexfdi_command_has_the_subcommand():
    from pipeline.cli import build_parser

    args = build_parser().parse_args(["autopilot", "ulog:x.ulg", "--mode", "normal", "--ignore-511", "--speed", "3"])
    assert (args.source, args.mode, args.ignore_511, args.speed) == ("ulog:x.ulg", "normal", True, 3.0)


def test_511_intervals_as_px4_and_ardupilot_read_them():
    px4, ap = S.px4_streams("onboard"), S.ardupilot_streams(4.0)
    assert S.set_interval(px4, "px4", S.MSG_ATTITUDE, 2500.0) == S.MAV_RESULT_ACCEPTED
    assert px4[S.MSG_ATTITUDE].interval_us == 2500
    assert S.set_interval(px4, "px4", S.MSG_ATTITUDE, -5.0) == 0 and px4[S.MSG_ATTITUDE].interval_us == 0
    assert S.set_interval(px4, "px4", S.MSG_ATTITUDE, 0.0) == 0 and px4[S.MSG_ATTITUDE].interval_us == 10000
    assert S.set_interval(px4, "px4", S.MSG_PID_TUNING, 1e4) == S.MAV_RESULT_FAILED     # PX4 has no PID_TUNING
    assert S.set_interval(ap, "ardupilot", S.MSG_PID_TUNING, 20500.0) == 0 and ap[S.MSG_PID_TUNING].interval_us == 20000
    assert S.set_interval(ap, "ardupilot", S.MSG_ATTITUDE, 300.0) == 0 and ap[S.MSG_ATTITUDE].interval_us == 1000
    assert S.set_interval(ap, "ardupilot", S.MSG_ATTITUDE, -2.0) == 0 and ap[S.MSG_ATTITUDE].interval_us == 1000
    assert S.set_interval(ap, "ardupilot", S.MSG_ATTITUDE, -1.0) == 0 and ap[S.MSG_ATTITUDE].interval_us == 0
    assert S.set_interval(ap, "ardupilot", S.MSG_ATTITUDE, 0.0) == 0 and ap[S.MSG_ATTITUDE].interval_us == 250000
    assert S.set_interval(ap, "ardupilot", S.MSG_ATTITUDE_TARGET, 1e4) == S.MAV_RESULT_FAILED


def test_a_stream_goes_out_at_its_interval_only_with_new_samples():
    s = S.Stream(S.MSG_ATTITUDE, "rates", 100.0)
    sent = [t for k, t in enumerate(range(0, 1_000_000, 4000)) if s.due(t, k)]       # a 250 Hz topic
    assert len(sent) == 100 and max(np.diff(sent)) <= 12000                          # 100 Hz on average
    s = S.Stream(S.MSG_ATTITUDE, "rates", 100.0)
    sent = [t for t in range(0, 1_000_000, 1000) if s.due(t, t // 40000)]            # a 25 Hz topic
    assert len(sent) == 25                                                           # never above it


# ------------------------------------------------------------------------------------- bad inputs


def autopilot_cli(*args, timeout: float = 60) -> subprocess.CompletedProcess:
    """``hexfdi autopilot ARGS`` as a process (sending, if it gets that far, to a free port on 127.0.0.1)."""
    connect = [] if any(str(a).startswith("--connect") for a in args) else \
        ["--connect", f"udpout:127.0.0.1:{free_udp_port()}"]
    return subprocess.run([sys.executable, "-m", "pipeline.cli", "autopilot", *map(str, args), *connect], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def assert_refused(r: subprocess.CompletedProcess, *said: str) -> None:
    """Exit 2, one error line saying all of ``said``, no traceback, nothing served."""
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "serving" not in r.stderr, r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("hexfdi autopilot: error: ")]
    assert len(errors) == 1, r.stderr
    for s in said:
        assert s in errors[0], errors[0]


BAD_ARGUMENTS = [
    (["bogus"], ["source must be sim, ulog:FILE or tlog:FILE", "'bogus'"]),
    (["ulog:"], ["source must be sim, ulog:FILE or tlog:FILE", "'ulog:'"]),
    (["sim:x"], ["source must be sim, ulog:FILE or tlog:FILE", "'sim:x'"]),
    (["--connect", "nonsense"], ["connect 'nonsense'", "neither KIND:HOST:PORT", "nor an existing serial device"]),
    (["--connect", "udpout:127.0.0.1:99999"], ["'udpout:127.0.0.1:99999'", "port must be a number 1..65535",
                                               "'99999'"]),
    (["--connect", "udpout:127.0.0.1:port"], ["'udpout:127.0.0.1:port'", "port must be a number", "'port'"]),
    (["--connect", "udpout:127.0.0.1:0"], ["port must be a number 1..65535, got '0'"]),
    (["--connect", "udpin:127.0.0.1"], ["connect 'udpin:127.0.0.1': expected udpin:HOST:PORT"]),
    (["--connect", "udpout:no-such-host.invalid:14540"], ["cannot resolve host 'no-such-host.invalid'"]),
    (["--speed", "0"], ["speed must be > 0, got 0.0"]),
    (["--speed", "-2"], ["speed must be > 0, got -2.0"]),
    (["--speed", "nan"], ["speed must be a finite number, got nan"]),
    (["--speed", "inf"], ["speed must be a finite number, got inf"]),
    (["--reboot-at", "nan"], ["reboot_at_s must be a finite number, got nan"]),
    (["--onset-s", "nan"], ["flight.onset_s must be a finite number, got nan"]),
    (["--garbage-rate", "-1"], ["garbage_rate_hz must be >= 0"]),
    (["--garbage-rate", "5", "--garbage-seed", "-1"], ["garbage_seed must be >= 0, got -1"]),
    (["--pid-mask", "9"], ["pid_mask must be 0..7", "got 9"]),
    (["--airframe", "nope"], ["unknown airframe 'nope'", "quad_x", "typhoon_h480"]),
    (["--mission", "nope"], ["unknown mission 'nope'", "hover"]),
]


@pytest.mark.parametrize("args, said", BAD_ARGUMENTS, ids=[" ".join(args) for args, _ in BAD_ARGUMENTS])
def test_bad_arguments_are_refused_with_the_reason(args, said):
    assert_refused(autopilot_cli(*args), *said)


def test_a_rate_that_is_not_a_number_is_an_argparse_error():
    r = autopilot_cli("--speed", "fast")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "argument --speed: invalid float value: 'fast'" in r.stderr


def test_a_refused_tcp_port_is_an_error_naming_it(good_tlog):
    with socket_port_nobody_listens_on() as port:
        r = autopilot_cli(f"tlog:{good_tlog}", "--connect", f"tcp:127.0.0.1:{port}")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert f"hexfdi autopilot: error: cannot open tcp:127.0.0.1:{port}: Connection refused" in r.stderr


@contextmanager
def socket_port_nobody_listens_on():
    """A TCP port on 127.0.0.1 held bound (not listening) for the block: connecting is refused."""
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    try:
        yield s.getsockname()[1]
    finally:
        s.close()


@pytest.fixture(scope="module")
def good_tlog(tmp_path_factory) -> Path:
    """A whole 3 s tlog, for the tests whose trouble is elsewhere."""
    path = tmp_path_factory.mktemp("tlog") / "good.tlog"
    write_tlog(path)
    return path


@pytest.fixture
def bad_logs(tmp_path) -> dict:
    """Broken copies of a ULog and a tlog: missing, a folder, empty, garbage bytes, cut after a few
    bytes (inside a message), and cut in the middle of the data (what is before the cut is whole)."""
    rng = np.random.default_rng(5)
    garbage = rng.integers(0, 256, 4096, dtype=np.uint8).tobytes()
    garbage = bytes([0x00]) + garbage[1:]                 # no ULog magic, no tlog frame at byte 8
    garbage = garbage[:8] + bytes([0x11]) + garbage[9:]
    ulog = QUAD_ULOG.read_bytes()
    write_tlog(tmp_path / "good.tlog")
    tlog = (tmp_path / "good.tlog").read_bytes()
    files = {"ulog": {"empty": b"", "garbage": garbage, "head": ulog[:5000], "half": ulog[:len(ulog) // 2 + 3]},
             "tlog": {"empty": b"", "garbage": garbage, "head": tlog[:30], "half": tlog[:len(tlog) // 2 + 7]}}
    out = {}
    for kind, cases in files.items():
        for name, data in cases.items():
            path = tmp_path / f"{name}.{kind[0]}log"
            path.write_bytes(data)
            out[kind, name] = path
        out[kind, "missing"] = tmp_path / f"missing.{kind[0]}log"
        out[kind, "folder"] = tmp_path
    return out


@pytest.mark.parametrize("kind", ["ulog", "tlog"])
@pytest.mark.parametrize("case, said", [
    ("missing", ["cannot read file: No such file or directory"]),
    ("folder", ["cannot read file: Is a directory"]),
    ("empty", ["empty file"]),
    ("garbage", []),
    ("head", ["truncated log"]),
])
def test_a_bad_log_is_refused_naming_the_file_and_the_problem(bad_logs, kind, case, said):
    path = bad_logs[kind, case]
    r = autopilot_cli(f"{kind}:{path}")
    garbage_said = {"ulog": "not a ULog file (no ULog header", "tlog": "not a MAVLink tlog (no MAVLink frame after "
                    "the first 8-byte timestamp"}[kind]
    assert_refused(r, f"error: {path}: ", *(said or [garbage_said]))


@pytest.mark.parametrize("kind", ["ulog", "tlog"])
def test_a_log_cut_in_the_middle_serves_what_is_whole_and_warns(bad_logs, kind, tmp_path):
    """A log cut short (a power loss ends most crash logs so) is still served up to the cut, with a
    warning naming the file and the cut; the summary carries the note."""
    path = bad_logs[kind, "half"]
    summary = tmp_path / "summary.json"
    r = autopilot_cli(f"{kind}:{path}", "--speed", "20", "--end", "1", "--summary", summary)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    warnings = [line for line in r.stderr.splitlines() if line.startswith("hexfdi autopilot: warning: ")]
    assert len(warnings) == 1 and str(path) in warnings[0] and "truncated log" in warnings[0], r.stderr
    s = json.loads(summary.read_text())
    assert s["status"] == "finished" and s["sent"]["ATTITUDE"]["count"] > 10
    assert any("truncated log" in n for n in s["source"]["notes"])


def test_an_unwritable_summary_is_an_error_naming_it(tmp_path, good_tlog):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    r = autopilot_cli(f"tlog:{good_tlog}", "--speed", "20", "--summary", blocker / "summary.json")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert f"hexfdi autopilot: error: summary {blocker / 'summary.json'}: cannot write it: " in r.stderr


def test_tlog_damage_finds_the_cut_and_the_break(tmp_path):
    write_tlog(tmp_path / "f.tlog")
    raw = (tmp_path / "f.tlog").read_bytes()
    assert tlog_damage(raw) == []
    for cut in (len(raw) - 1, len(raw) - 20, 9, 12):
        (note,) = tlog_damage(raw[:cut])
        assert note.endswith("(truncated log)") and f"of {cut}" in note
    first = 8 + 10 + raw[9] + 2                                       # the first record: a HEARTBEAT
    (note,) = tlog_damage(raw[:first] + b"\x00" * 40 + raw[first:])
    assert f"no MAVLink frame at byte {first + 8} of {len(raw) + 40}" in note
    assert "no MAVLink frame at byte" in note and "skips" in note
    with pytest.raises(ValueError, match="not a MAVLink tlog"):
        tlog_damage(b"\x00" * 64)


def test_a_tlog_cut_inside_its_first_frames_is_refused_naming_the_file(tmp_path):
    """Every cut of a tlog's first 80 bytes (pymavlink itself fails on some, inside a frame's
    header) is refused with an error naming the file, never pymavlink's own exception."""
    from pipeline.autopilot.sources import tlog_telemetry
    from pipeline.common.errors import InputFileError

    write_tlog(tmp_path / "good.tlog")
    raw = (tmp_path / "good.tlog").read_bytes()
    for n in range(1, 80):
        path = tmp_path / f"cut{n}.tlog"
        path.write_bytes(raw[:n])
        with pytest.raises(InputFileError, match=str(path)):
            tlog_telemetry(path)
