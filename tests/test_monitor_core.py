"""The monitor's logic (hexfdi_monitor.core) fed real pymavlink messages with chosen receipt
times: deterministic, no sockets. The end-to-end tests over UDP are in test_monitor_live.py."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
import yaml
from monitor_support import (
    LEAD_S,
    MONITOR_SIM,
    Encoder,
    attitude,
    attitude_target,
    flight_messages,
    heartbeat,
    landed,
    mavlink,
    train_detector,
)

from hexfdi_monitor import DEFAULT_MONITOR, MonitorCore, MonitorSettingsError, check_settings
from hexfdi_monitor import core as C
from hexfdi_monitor.log import MonitorLog, events_path
from hexfdi_runtime import Detector
from pipeline.common.params import ParamsLoader
from pipeline.sim.dataset import simulate_dataset

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return train_detector(tmp_path_factory.mktemp("monitor-detector"))


@pytest.fixture(scope="module")
def flights():
    """Calm hover flights of seed 11: index 0 healthy, 1..6 motor i stops at 6.83 s."""
    return simulate_dataset(MONITOR_SIM, flights=7, seed=11)


class Decoded:
    """A message already parsed (garbage bytes come out of the parser as BAD_DATA)."""

    def __init__(self, message):
        self.message = message


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def drive(model, stream, settings=None, log_path=None, until=None):
    """Run the core over (receipt time, message) items; returns (core, log, outgoing [(t, item)])."""
    clock = Clock()
    log = MonitorLog(log_path, Detector.load(model).channels)
    core = MonitorCore(Detector.load(model), settings, log, clock)
    enc = Encoder()
    sent = []
    for t, msg in stream:
        clock.t = t
        sent += [(t, o) for o in core.advance(t)]
        m = msg.message if isinstance(msg, Decoded) else enc(msg) if hasattr(msg, "pack") else msg
        sent += [(t, o) for o in core.on_message(t, m)]
    end = until if until is not None else stream[-1][0] + 0.05
    clock.t = end
    sent += [(end, o) for o in core.advance(end)]
    log.close()
    return core, log, sent


def of_flight(r, **kw):
    return flight_messages(r.t_s, r.rates_rad_s, r.rates_sp_rad_s, **kw)


def kinds(log):
    return [e["kind"] for e in log.events]


# ---------------------------------------------------------------------------------------------- constants, settings
def test_the_mavlink_numbers_are_the_dialects():
    m = mavlink
    assert (C.MSG_ATTITUDE, C.MSG_ATTITUDE_TARGET, C.MSG_PID_TUNING, C.MSG_EXTENDED_SYS_STATE) == (
        m.MAVLINK_MSG_ID_ATTITUDE, m.MAVLINK_MSG_ID_ATTITUDE_TARGET, m.MAVLINK_MSG_ID_PID_TUNING,
        m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
    assert (C.CMD_SET_MESSAGE_INTERVAL, C.CMD_NAV_LAND, C.CMD_NAV_RETURN_TO_LAUNCH, C.CMD_DO_FLIGHTTERMINATION) == (
        m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAV_CMD_NAV_LAND, m.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        m.MAV_CMD_DO_FLIGHTTERMINATION)
    assert C.MAV_MODE_FLAG_SAFETY_ARMED == m.MAV_MODE_FLAG_SAFETY_ARMED
    assert (C.MAV_AUTOPILOT_PX4, C.MAV_AUTOPILOT_ARDUPILOTMEGA, C.MAV_AUTOPILOT_INVALID) == (
        m.MAV_AUTOPILOT_PX4, m.MAV_AUTOPILOT_ARDUPILOTMEGA, m.MAV_AUTOPILOT_INVALID)
    assert C.MAV_LANDED_STATE_AIRBORNE == (m.MAV_LANDED_STATE_IN_AIR, m.MAV_LANDED_STATE_TAKEOFF,
                                           m.MAV_LANDED_STATE_LANDING)
    assert (C.MAV_SEVERITY_CRITICAL, C.MAV_SEVERITY_WARNING) == (m.MAV_SEVERITY_CRITICAL, m.MAV_SEVERITY_WARNING)
    assert (C.MAV_TYPE_GCS, C.MAV_TYPE_ONBOARD_CONTROLLER) == (m.MAV_TYPE_GCS, m.MAV_TYPE_ONBOARD_CONTROLLER)
    assert all(C.MAV_RESULTS[v] == k[len("MAV_RESULT_"):] for k, v in vars(m).items()
               if k.startswith("MAV_RESULT_") and k != "MAV_RESULT_ENUM_END" and isinstance(v, int) and v in C.MAV_RESULTS)
    assert C.REQUEST_INTERVAL_US == 20000


def test_the_params_block_holds_the_runtime_defaults():
    block = yaml.load((ROOT / "params.yaml").read_text(), Loader=ParamsLoader)["monitor"]
    assert block == DEFAULT_MONITOR
    assert check_settings(block) == check_settings()


@pytest.mark.parametrize("bad, key", [({"action": "explode"}, "monitor.action"), ({"max_age_s": 0}, "monitor.max_age_s"),
                                      ({"min_rate_hz": "fast"}, "monitor.min_rate_hz"),
                                      ({"request_attempts": 0}, "monitor.request_attempts"),
                                      ({"clock_speed": float("nan")}, "monitor.clock_speed"),
                                      ({"autopilot": "betaflight"}, "monitor.autopilot"), ({"speed": 2}, "unknown")])
def test_bad_settings_are_named(bad, key):
    with pytest.raises(MonitorSettingsError, match=key):
        check_settings(bad)


# ---------------------------------------------------------------------------------------------- the alarm path
def test_a_motor_stop_raises_that_motor_once_with_statustext_and_the_action(model, flights, tmp_path):
    r = flights[2]
    onset = r.spec.onset_s - float(r.t_s[0]) + LEAD_S
    stream = of_flight(r)
    core, log, sent = drive(model, stream, {"action": "land"}, tmp_path / "m.csv", until=stream[-1][0] + 2.0)
    alarms = [e for e in log.events if e["kind"] == "alarm"]
    assert len(alarms) == 1 and alarms[0]["motor"] == 2
    assert 0 < alarms[0]["t"] - onset < 0.5                       # the tiny detector: a few windows
    texts = [o.fields for _, o in sent if o.kind == "statustext" and o.fields["severity"] == mavlink.MAV_SEVERITY_CRITICAL]
    # no COMMAND_ACK came: the command resent with confirmation + 1 every command_timeout_s, 3 sends, then
    # given up; each send with the STATUSTEXT (the end of the stream, still in the air, also warns: stale inputs)
    assert len(texts) == 3 and all("MOTOR 2" in x["text"] and len(x["text"]) <= 50 for x in texts)
    commands = [(t, o.fields) for t, o in sent if o.kind == "command"]
    assert [c["command"] for _, c in commands] == [mavlink.MAV_CMD_NAV_LAND] * 3
    assert [c["confirmation"] for _, c in commands] == [0, 1, 2]
    assert commands[0][0] == pytest.approx(alarms[0]["t"], abs=0.021)
    assert "action_no_ack" in kinds(log)
    assert core.latched_motor == 2


def test_the_action_is_sent_once_when_acknowledged_and_a_rejection_is_logged(model, flights):
    r = flights[4]
    stream = of_flight(r)
    first = drive(model, stream, {"action": "rtl"})[1]
    t_alarm = next(e["t"] for e in first.events if e["kind"] == "alarm")
    for result, level in ((mavlink.MAV_RESULT_ACCEPTED, "info"), (mavlink.MAV_RESULT_DENIED, "critical")):
        ack = mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, result, 0, 0, 1, 191)
        with_ack = sorted(stream + [(t_alarm + 0.05, ack)], key=lambda x: x[0])
        core, log, sent = drive(model, with_ack, {"action": "rtl"})
        assert [o.fields["command"] for _, o in sent if o.kind == "command"] == [mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH]
        assert sum(1 for _, o in sent if o.kind == "statustext" and o.fields["severity"] == 2) == 1
        acks = [e for e in log.events if e["kind"] == "action_ack"]
        assert len(acks) == 1 and acks[0]["result"] == result and acks[0]["level"] == level
        assert "action_no_ack" not in kinds(log)


def test_action_none_only_logs_and_a_healthy_flight_raises_nothing(model, flights):
    core, log, sent = drive(model, of_flight(flights[3]), {"action": "none"})
    assert kinds(log).count("alarm") == 1
    assert not [o for _, o in sent if o.kind in ("statustext", "command")]
    core, log, sent = drive(model, of_flight(flights[0]))
    assert "alarm" not in kinds(log) and core.counts["used"] > 300
    assert not [o for _, o in sent if o.kind in ("statustext", "command")]


def test_the_live_verdicts_equal_scoring_the_monitors_own_log(model, flights, tmp_path):
    """The log is a flight CSV: the project's CSV reader keeps exactly the used samples, and the
    detector's batch scan of them gives every window's class and the alarm the monitor gave live;
    ``hexfdi score`` on the log names the same motor at the same time."""
    from pipeline.cli import main
    from pipeline.sources.csv_flights import read_flight_csv

    r = flights[5]
    stream = of_flight(r)
    # a stale stretch splits the flight in two segments: drop ATTITUDE for 0.4 s before the fault
    t_gap = LEAD_S + 1.5
    stream = [(t, m) for t, m in stream if not (m.get_type() == "ATTITUDE" and t_gap <= t < t_gap + 0.4)]
    path = tmp_path / "flight.csv"
    core, log, _ = drive(model, stream, {"action": "none"}, path)
    rows = pd.read_csv(path)
    used = rows[(rows.airborne == 1) & (rows.usable == 1)]
    assert len(used) == core.counts["used"] and (rows.usable == 0).any()
    assert rows.reason[rows.usable == 0].str.contains("stale|measuring").all()
    table, metas, warnings = read_flight_csv(path, {"flight_id": "flight"})
    assert [m["flight_id"] for m in metas] == ["flight-seg1", "flight-seg2"]
    assert len(table) == len(used)
    np.testing.assert_array_equal(table["t"].to_numpy(), used["t"].to_numpy())
    det = Detector.load(model)
    alarm_live = next(e for e in log.events if e["kind"] == "alarm")
    for seg, meta in zip(("flight-seg1", "flight-seg2"), metas):
        part = table[table.flight_id == seg]
        live = used[used.t.isin(part.t)]
        scan = det.scan_arrays(part[det.channels].to_numpy(np.float64))
        scored = live.cls.notna().to_numpy()
        np.testing.assert_array_equal(scan.cls, live.cls.to_numpy()[scored].astype(int))
        if scan.alarm:
            assert seg == "flight-seg2" and scan.alarm_motor == alarm_live["motor"] == 5
            assert part.t.to_numpy()[scan.alarm_step] == pytest.approx(alarm_live["t"])
    out = tmp_path / "score.json"
    assert main(["score", "--model", str(model), "--out", str(out), str(path)]) == 0
    verdicts = {f["flight_id"]: f for f in json.loads(out.read_text())["flights"]}
    assert verdicts["flight-seg2"]["alarm_motor"] == 5
    assert verdicts["flight-seg2"]["alarm_t_s"] == pytest.approx(alarm_live["t"])
    events = [json.loads(line) for line in events_path(path).read_text().splitlines()]
    assert [e["kind"] for e in events] == kinds(log) and "stream_reset" in kinds(log)


# ---------------------------------------------------------------------------------------------- bad inputs
def test_px4_default_onboard_rates_without_the_interval_answer_warn_and_are_not_used(model, flights):
    """ATTITUDE_TARGET at PX4's onboard default 10 Hz, the 511 requests unanswered: the monitor
    asks request_attempts times, says the request is not honoured, and feeds the detector nothing."""
    core, log, sent = drive(model, of_flight(flights[1], sp_every=5))
    requests = [o for _, o in sent if o.kind == "interval"]
    assert len(requests) == 3 * DEFAULT_MONITOR["request_attempts"]
    assert {o.fields["message_id"] for o in requests} == {mavlink.MAVLINK_MSG_ID_ATTITUDE,
                                                         mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
                                                         mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE}
    assert "request_not_honoured" in kinds(log)
    unusable = [e for e in log.events if e["kind"] == "inputs_unusable"]
    assert unusable and "ATTITUDE_TARGET arrives at 10.0 Hz" in unusable[-1]["message"]
    assert core.counts["used"] == 0 and "alarm" not in kinds(log)
    warn = [o.fields["text"] for _, o in sent if o.kind == "statustext"]
    assert warn == ["hexfdi off: slow ATTITUDE_TARGET"]


def test_non_finite_or_masked_setpoints_are_not_used(model, flights):
    r = flights[0]
    stream = of_flight(r)
    t_bad = LEAD_S + 2.0
    bad = [(t, attitude_target(m.time_boot_ms, [math.nan, 0.0, 0.0]) if m.get_type() == "ATTITUDE_TARGET"
            and t_bad <= t < t_bad + 0.5 else m) for t, m in stream]
    core, log, _ = drive(model, bad)
    msgs = [e["message"] for e in log.events if e["kind"] == "inputs_unusable"]
    assert any("body_roll_rate not given or not finite" in m for m in msgs)
    masked = [(t, attitude_target(m.time_boot_ms, [0.1, 0.0, 0.0], type_mask=4) if m.get_type() == "ATTITUDE_TARGET"
               and t_bad <= t < t_bad + 0.5 else m) for t, m in stream]
    core, log, _ = drive(model, masked)
    assert any("body_yaw_rate not given" in e["message"] for e in log.events if e["kind"] == "inputs_unusable")


def test_garbage_unknown_senders_and_malformed_objects_never_raise(model, flights):
    rng = np.random.default_rng(3)
    enc = Encoder()
    stream = of_flight(flights[0])
    junk = []
    for i in range(200):
        t = LEAD_S + 0.5 + i * 0.013
        for m in enc.raw(rng.integers(0, 256, 40, dtype=np.uint8).tobytes()):
            junk.append((t, Decoded(m)))
        junk.append((t, Decoded(Encoder(system=42, component=1)(attitude(0, [9.0, 9.0, 9.0])))))   # another vehicle
    junk.append((LEAD_S + 1.0, object()))                                                  # not a message at all
    core, log, sent = drive(model, sorted(stream + junk, key=lambda x: x[0]))
    assert core.counts["ignored"] >= 200 and core.counts["bad"] >= 1
    assert "alarm" not in kinds(log) and "bad_message" in kinds(log)
    clean = drive(model, stream)[0]
    assert core.counts["used"] == clean.counts["used"]        # the junk changed no sample


def test_link_loss_reboot_and_disarm(model, flights):
    r = flights[6]
    stream = of_flight(r)
    onset = r.spec.onset_s - float(r.t_s[0]) + LEAD_S
    # heartbeats stop for 4.5 s from 1 s into the flight (everything else stops too), then return
    a, b = LEAD_S + 1.0, LEAD_S + 5.5
    cut = [(t, m) for t, m in stream if not a <= t < b]
    core, log, sent = drive(model, cut)
    k = kinds(log)
    assert k.count("link_lost") == 1 and k.count("link_up") == 2
    assert sum(1 for _, o in sent if o.kind == "interval") >= 4          # asked again on the new link
    assert k.count("alarm") == 1 and next(e["motor"] for e in log.events if e["kind"] == "alarm") == 6
    # a reboot: time_boot_ms goes back to 100 ms at LEAD_S + 2 s
    t_reboot = LEAD_S + 2.0
    rebooted = [(t, attitude(100 + 1000 * (t - t_reboot), [m.rollspeed, m.pitchspeed, m.yawspeed])
                 if m.get_type() == "ATTITUDE" and t >= t_reboot else m) for t, m in stream]
    core, log, sent = drive(model, rebooted)
    assert kinds(log).count("reboot") == 1
    assert next(e["t"] for e in log.events if e["kind"] == "reboot") == pytest.approx(t_reboot + 0.007, abs=1e-6)
    # disarm after the alarm clears the latch
    t_alarm = next(e["t"] for e in drive(model, stream)[1].events if e["kind"] == "alarm")
    assert t_alarm > onset
    disarmed = sorted(stream + [(t_alarm + 0.3, heartbeat(False))], key=lambda x: x[0])
    core, log, _ = drive(model, disarmed)
    assert "alarm_cleared" in kinds(log) and "disarmed" in kinds(log)


def test_on_the_ground_nothing_is_scored_and_without_landed_state_armed_is_airborne(model, flights):
    stream = [(t, landed(mavlink.MAV_LANDED_STATE_ON_GROUND) if m.get_type() == "EXTENDED_SYS_STATE" else m)
              for t, m in of_flight(flights[2])]
    core, log, _ = drive(model, stream)
    assert core.counts["used"] == 0 and core.counts["samples"] > 300
    no_ess = [(t, m) for t, m in of_flight(flights[2]) if m.get_type() != "EXTENDED_SYS_STATE"]
    core, log, _ = drive(model, no_ess)
    assert "no_landed_state" in kinds(log) and "alarm" in kinds(log)


def test_ardupilot_setpoints_come_from_pid_tuning_per_axis(model, flights):
    r = flights[3]
    stream = []
    for t, m in of_flight(r):
        if m.get_type() == "HEARTBEAT":
            stream.append((t, heartbeat(True, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)))
        elif m.get_type() == "ATTITUDE_TARGET":
            for axis, v in enumerate((m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate), start=1):
                stream.append((t, mavlink.MAVLink_pid_tuning_message(axis, v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
        else:
            stream.append((t, m))
    core, log, sent = drive(model, stream)
    assert core.flavour == "ardupilot"
    assert {o.fields["message_id"] for _, o in sent if o.kind == "interval"} == {
        mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_PID_TUNING, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE}
    assert next(e["motor"] for e in log.events if e["kind"] == "alarm") == 3
    px4 = drive(model, of_flight(r))[0]
    assert core.counts["used"] == px4.counts["used"]
    no_yaw = [(t, m) for t, m in stream if not (m.get_type() == "PID_TUNING" and m.axis == 3)]
    core, log, _ = drive(model, no_yaw)
    assert core.counts["used"] == 0
    assert any("PID_TUNING yaw" in e["message"] for e in log.events if e["kind"] == "inputs_unusable")


def test_a_detector_used_before_starts_a_fresh_stream(model, flights):
    """The same Detector object for a faulty flight, then a healthy one: the second monitor starts
    the detector's stream afresh (no run or latch carried over)."""
    det = Detector.load(model)
    for r, alarms in ((flights[1], 1), (flights[0], 0)):
        log = MonitorLog(None, det.channels)
        clock = Clock()
        core = MonitorCore(det, None, log, clock)
        enc = Encoder()
        for t, msg in of_flight(r):
            clock.t = t
            core.advance(t)
            core.on_message(t, enc(msg))
        assert kinds(log).count("alarm") == alarms


def test_the_command_refuses_terminate_without_its_flag_and_bad_settings(model, tmp_path, capsys):
    from hexfdi_monitor.command import main as vehicle_main
    from pipeline.cli import main

    assert vehicle_main(["--model", str(model), "--action", "terminate", "--duration", "0.1"]) == 2
    assert "--allow-terminate" in capsys.readouterr().err
    bad = tmp_path / "monitor.json"
    bad.write_text(json.dumps({"monitor": {"max_age_s": -1}}))
    assert vehicle_main(["--model", str(model), "--settings", str(bad)]) == 2
    assert "monitor.max_age_s" in capsys.readouterr().err
    (tmp_path / "broken.json").write_text("{not json")
    assert vehicle_main(["--model", str(model), "--settings", str(tmp_path / "broken.json")]) == 2
    assert "broken.json" in capsys.readouterr().err
    params = tmp_path / "params.yaml"
    params.write_text("monitor:\n  action: dance\n")
    assert main(["monitor", "--model", str(model), "--params", str(params)]) == 2
    assert "monitor.action" in capsys.readouterr().err
    assert vehicle_main(["--model", str(tmp_path / "missing.npz")]) == 1
    assert "missing.npz" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- safety edges
def _alarm_time(model, r, settings=None):
    return next(e["t"] for e in drive(model, of_flight(r), settings)[1].events if e["kind"] == "alarm")


def test_a_pending_command_is_dropped_on_link_loss_and_never_sent_into_a_new_flight(model, flights):
    """terminate, unacknowledged (resent every 2 s): the link goes 0.5 s after the alarm and comes
    back 10 s later with the vehicle armed: the command is not sent again, the latch is cleared."""
    r = flights[2]
    settings = {"action": "terminate", "command_timeout_s": 2.0}
    t_alarm = _alarm_time(model, r, settings)
    stream = [(t, m) for t, m in of_flight(r) if t < t_alarm + 0.5]
    back = t_alarm + 10.0
    stream += [(back + i * 0.5, heartbeat(True)) for i in range(4)]
    core, log, sent = drive(model, stream, settings)
    lost = next(e["t"] for e in log.events if e["kind"] == "link_lost")
    sends = [e["t"] for e in log.events if e["kind"] == "action"]
    assert sends and max(sends) < lost < back                      # resent while the link lasted, never after
    k = kinds(log)
    assert "action_dropped" in k and "alarm_cleared" in k and k.count("link_up") == 2
    assert core.latched_motor == 0 and core.action is None


def test_another_autopilot_starts_from_nothing(model, flights):
    r = flights[2]
    t_alarm = _alarm_time(model, r, {"action": "rtl"})
    stream = [(t, m) for t, m in of_flight(r) if t < t_alarm + 0.2]
    other = Encoder(system=7, component=1)
    stream += [(t_alarm + 5.0 + i, Decoded(other(heartbeat(False)))) for i in range(3)]
    core, log, sent = drive(model, stream, {"action": "rtl"})
    assert "autopilot_changed" in kinds(log) and core.target == (7, 1)
    assert core.latched_motor == 0 and core.action is None and not core.armed


def test_without_a_fresh_landed_state_an_alarm_sends_only_its_statustext(model, flights):
    r = flights[4]
    for name, change in (("UNDEFINED", lambda m: landed(mavlink.MAV_LANDED_STATE_UNDEFINED)), ("absent", None)):
        stream = []
        for t, m in of_flight(r):
            if m.get_type() == "EXTENDED_SYS_STATE":
                if change is None:
                    continue
                m = change(m)
            stream.append((t, m))
        core, log, sent = drive(model, stream, {"action": "land"})
        assert "no_landed_state" in kinds(log), name
        alarm = next(e for e in log.events if e["kind"] == "alarm")
        assert alarm["motor"] == 4 and "withheld" in alarm["message"]
        assert not [o for _, o in sent if o.kind == "command"]
        assert [o.fields["severity"] for _, o in sent if o.kind == "statustext"].count(2) >= 1


def test_an_input_beyond_the_rate_limit_is_not_used(model, flights):
    stream = of_flight(flights[0])
    t_bad = LEAD_S + 2.0
    stream = [(t, attitude(m.time_boot_ms, [50.0, 0.0, 0.0]) if m.get_type() == "ATTITUDE" and t_bad <= t < t_bad + 0.1
               else m) for t, m in stream]
    core, log, _ = drive(model, stream)
    assert any("beyond 35 rad/s" in e["message"] for e in log.events if e["kind"] == "inputs_unusable")
    assert "stream_reset" in kinds(log) and "alarm" not in kinds(log)


def test_acks_for_another_component_are_ignored_and_in_progress_stops_the_resends(model, flights):
    r = flights[4]
    t_alarm = _alarm_time(model, r, {"action": "land"})
    for target, result, expect in (((1, 190), mavlink.MAV_RESULT_ACCEPTED, 3),        # a GCS's LAND: not ours
                                   ((1, 191), mavlink.MAV_RESULT_IN_PROGRESS, 1)):
        ack = mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_NAV_LAND, result, 50, 0, *target)
        stream = sorted(of_flight(r) + [(t_alarm + 0.05, ack)], key=lambda x: x[0])
        core, log, sent = drive(model, stream, {"action": "land"}, until=stream[-1][0] + 2.5)
        assert len([o for _, o in sent if o.kind == "command"]) == expect, target


def test_an_alarm_message_that_could_not_go_is_sent_at_the_next_chance(model, flights):
    r = flights[4]
    clock = Clock()
    log = MonitorLog(None, Detector.load(model).channels)
    core = MonitorCore(Detector.load(model), {"action": "land"}, log, clock)
    enc = Encoder()
    commands = []
    failed = False
    for t, msg in of_flight(r):
        clock.t = t
        for o in core.advance(t) + core.on_message(t, enc(msg)):
            if o.kind == "command":
                if not failed:                       # the first send finds no connection
                    failed = True
                    core.unsent(o)
                    continue
                commands.append((t, o.fields["confirmation"]))
    assert failed and commands and commands[0][1] == 0              # the first real send is confirmation 0
