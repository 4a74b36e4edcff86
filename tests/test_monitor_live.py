"""The live monitor against the simulated MAVLink autopilot over real UDP sockets on 127.0.0.1
(pymavlink on both ends, no mocks): a motor stop, healthy flights, the replayed real Typhoon H480
log, PX4's default rates without the 511 answer, garbage on the link, ArduPilot's PID_TUNING, and
a killed and restarted autopilot. The detector is the default run's (tests/data/monitor/).

Every wait is bounded; sockets bind to 127.0.0.1 only. Flights are short and most are served
faster than real time (the monitor's clock_speed equal to the autopilot's speed)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest
from conftest import free_udp_port

from hexfdi_monitor.link import REOPEN_EVERY_S
from hexfdi_monitor.log import events_path
from hexfdi_monitor.run import run_monitor
from hexfdi_runtime import Detector
from hexfdi_runtime.context import SAMPLE_DT_S

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "tests" / "data" / "monitor" / "detector.npz"
TYPHOON = ROOT / "tests" / "data" / "ulog" / "zlite-PX4_flight_review_3DRFlight_2.ulg"
DELAY_BUDGET_MS = 500      # the default detector's test-set median is 190 ms (reports/headline.json); + live jitter
WAIT_S = 60.0              # the longest any wait below may take (a bound, never a synchronisation)


@pytest.fixture(scope="module")
def detector():
    return Detector.load(MODEL)


class Monitor:
    """run_monitor in a thread on udpin:127.0.0.1:<port>; ``stop()`` gives its summary."""

    def __init__(self, port: int, detector, log: Path, **settings):
        self.stop_event = threading.Event()
        self.listening = threading.Event()          # set by the link_open event: the port is bound
        self.result: dict = {}
        self.log = log
        connect = f"udpin:127.0.0.1:{port}"

        def echo(line: str) -> None:
            if f"info: opened {connect}" in line:
                self.listening.set()

        def target():
            self.result.update(run_monitor(MODEL, connect, settings=settings, log_path=log, stop=self.stop_event,
                                           detector=detector, echo=echo))

        self.thread = threading.Thread(target=target, daemon=True, name="hexfdi-monitor")
        self.thread.start()

    def stop(self) -> dict:
        self.stop_event.set()
        self.thread.join(WAIT_S)
        assert not self.thread.is_alive(), "the monitor did not stop"
        return self.result

    def events(self) -> list[dict]:
        p = events_path(self.log)
        return [json.loads(line) for line in p.read_text().splitlines()] if p.exists() else []


OPTIONS = {"speed": "--speed", "ignore_511": "--ignore-511", "garbage_rate_hz": "--garbage-rate",
           "flavour": "--flavour", "extra1_hz": "--extra1-hz", "reboot_at_s": "--reboot-at",
           "reboot_silence_s": "--reboot-silence", "mission": "--mission", "seed": "--seed",
           "fault_motor": "--fault-motor", "onset_s": "--onset-s", "duration_s": "--duration-s"}


def autopilot_command(port: int, config: dict, summary: Path) -> list[str]:
    """``python -m pipeline.autopilot`` with ``config`` (AutopilotConfig / SimFlight names)."""
    cmd = [sys.executable, "-m", "pipeline.autopilot", config.get("source", "sim"), "--connect",
           f"udpout:127.0.0.1:{port}", "--summary", str(summary)]
    for key, value in config.items():
        if key == "source":
            continue
        flag = OPTIONS[key]
        cmd += [flag] if value is True else [flag, str(value)]
    return cmd


def fly(tmp_path: Path, detector, config: dict, **settings):
    """Serve one flight from an autopilot process to a monitor thread; (autopilot summary, monitor
    summary, monitor events, log rows). The monitor's clock runs at the autopilot's speed."""
    port = free_udp_port()
    summary = tmp_path / "autopilot.json"
    mon = Monitor(port, detector, tmp_path / "flight.csv", clock_speed=config.get("speed", 1.0), **settings)
    assert mon.listening.wait(WAIT_S), "the monitor did not open its port"
    done = subprocess.run(autopilot_command(port, config, summary), cwd=ROOT, capture_output=True, text=True,
                          timeout=WAIT_S * 2)
    assert done.returncode == 0, done.stderr
    time.sleep(0.2)                                 # the last packets in flight reach the monitor
    result = mon.stop()
    return json.loads(summary.read_text()), result, mon.events(), pd.read_csv(tmp_path / "flight.csv")


def kinds(events):
    return [e["kind"] for e in events]


def test_a_motor_stop_is_named_in_time_the_action_sent_once_and_the_log_scores_the_same(tmp_path, detector):
    """Real time (speed 1): a hover with motor 3 stopping at 7 s. The monitor names motor 3 within
    the delay budget (autopilot time), sends STATUSTEXT and LAND once, logs the ACK; `hexfdi score`
    on its log names the same motor at the same time."""
    from pipeline.cli import main

    flight = {"mission": "hover", "seed": 3, "fault_motor": 3, "onset_s": 7.0, "duration_s": 9.0}
    ap, mon, events, rows = fly(tmp_path, detector, {"speed": 1.0, **flight}, action="land")
    truth = ap["truth"]
    alarms = [e for e in events if e["kind"] == "alarm"]
    assert len(alarms) == 1 and alarms[0]["motor"] == 3, alarms
    delay_ms = alarms[0]["fc_time_ms"] - truth["onset_time_boot_ms"]
    assert 0 < delay_ms <= DELAY_BUDGET_MS
    lands = [c for c in ap["commands"] if c["name"] == "MAV_CMD_NAV_LAND"]
    assert len(lands) == 1 and lands[0]["result_name"] == "MAV_RESULT_ACCEPTED"
    assert lands[0]["from"] == [1, 191]
    assert [e["result"] for e in events if e["kind"] == "action_ack"] == [0]
    critical = [s for s in ap["statustexts"] if s["severity"] == 2]
    assert len(critical) == 1 and "MOTOR 3" in critical[0]["text"] and critical[0]["from"] == [1, 191]
    intervals = {int(c["params"][0]): c["params"][1:3] for c in ap["commands"]
                 if c["name"] == "MAV_CMD_SET_MESSAGE_INTERVAL"}
    assert intervals == {30: [20000.0, 0.0], 83: [20000.0, 0.0], 245: [200000.0, 0.0]}
    assert ap["sent"]["ATTITUDE"]["rate_hz"] == pytest.approx(50.0, rel=0.05)
    used = rows[(rows.airborne == 1) & (rows.usable == 1)]
    assert mon["verdicts"] > 200 and mon["receipt_to_verdict_us"]["n"] == len(used)
    out = tmp_path / "score.json"
    assert main(["score", "--model", str(MODEL), "--out", str(out), str(tmp_path / "flight.csv")]) == 0
    scored = [f for f in json.loads(out.read_text())["flights"] if f["alarm_motor"]]
    assert len(scored) == 1 and scored[0]["alarm_motor"] == 3
    assert scored[0]["alarm_t_s"] == pytest.approx(alarms[0]["t"])


def test_a_healthy_simulated_flight_raises_nothing(tmp_path, detector):
    flight = {"mission": "waypoints", "seed": 5, "fault_motor": 0, "duration_s": 14.0}
    ap, mon, events, rows = fly(tmp_path, detector, {"speed": 2.0, **flight}, action="land")
    assert "alarm" not in kinds(events) and not [c for c in ap["commands"] if c["name"] == "MAV_CMD_NAV_LAND"]
    assert mon["verdicts"] > 400


def test_the_replayed_real_typhoon_log_raises_nothing(tmp_path, detector):
    """The real Typhoon H480 flown hard (47 s, 31.5 Hz topics), replayed at 4x: no alarm, and the
    log's used samples score healthy offline too."""
    ap, mon, events, rows = fly(tmp_path, detector, {"source": f"ulog:{TYPHOON}", "speed": 4.0}, action="land")
    assert ap["status"] == "finished" and "alarm" not in kinds(events)
    assert mon["verdicts"] > 1500
    assert ap["sent"]["ATTITUDE"]["rate_hz"] == pytest.approx(31.5, rel=0.1)   # the topic's rate caps the 50 Hz asked


def test_px4_default_onboard_rates_without_the_511_answer_warn_and_do_not_pretend(tmp_path, detector):
    flight = {"mission": "hover", "seed": 7, "fault_motor": 2, "onset_s": 10.0, "duration_s": 12.0}
    ap, mon, events, rows = fly(tmp_path, detector, {"speed": 2.0, "ignore_511": True, **flight}, action="land")
    assert ap["sent"]["ATTITUDE_TARGET"]["rate_hz"] == pytest.approx(10.0, rel=0.05)
    assert "request_not_honoured" in kinds(events)
    slow = [e for e in events if e["kind"] == "inputs_unusable" and "ATTITUDE_TARGET arrives at" in e["message"]]
    assert slow and mon["verdicts"] == 0 and (rows.usable == 0).all()
    assert "alarm" not in kinds(events) and not [c for c in ap["commands"] if c["name"] == "MAV_CMD_NAV_LAND"]
    assert "hexfdi off: slow ATTITUDE_TARGET" in [s["text"] for s in ap["statustexts"]]


def test_garbage_and_unknown_messages_on_the_link_do_not_stop_it(tmp_path, detector):
    flight = {"mission": "hover", "seed": 9, "fault_motor": 0, "duration_s": 9.0}
    ap, mon, events, rows = fly(tmp_path, detector, {"speed": 2.0, "garbage_rate_hz": 20.0, **flight})
    assert sum(ap["garbage"].values()) > 50
    assert mon["counts"]["bad"] + mon["counts"]["ignored"] > 20
    assert "alarm" not in kinds(events) and mon["verdicts"] > 150


def test_ardupilot_pid_tuning_setpoints_name_the_motor(tmp_path, detector):
    flight = {"mission": "hover", "seed": 11, "fault_motor": 5, "onset_s": 7.0, "duration_s": 9.0}
    ap, mon, events, rows = fly(tmp_path, detector, {"speed": 2.0, "flavour": "ardupilot", "extra1_hz": 4.0, **flight})
    assert mon["flavour"] == "ardupilot"
    asked = {int(c["params"][0]) for c in ap["commands"] if c["name"] == "MAV_CMD_SET_MESSAGE_INTERVAL"}
    assert asked == {30, 194, 245}                   # ATTITUDE and PID_TUNING, from SRx_EXTRA1's 4 Hz to 50 Hz
    alarms = [e for e in events if e["kind"] == "alarm"]
    assert len(alarms) == 1 and alarms[0]["motor"] == 5
    assert alarms[0]["fc_time_ms"] - ap["truth"]["onset_time_boot_ms"] <= DELAY_BUDGET_MS


def _wait_for(predicate, what: str, timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


def test_a_killed_and_restarted_autopilot_gives_a_fresh_stream(tmp_path):
    """`hexfdi monitor` (the command, settings from a params file) and the autopilot both as
    processes: the autopilot is killed (SIGKILL) while monitored and started again on the same
    port. The monitor warns of the lost link, takes the new one (its clock back near 0), asks for
    the streams again and scores a fresh stream; SIGTERM stops it with its summary written."""
    port = free_udp_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    params = tmp_path / "params.yaml"
    params.write_text("monitor:\n  action: none\n  heartbeat_timeout_s: 1.5\n  clock_speed: 2.0\n")
    log, summary = tmp_path / "live.csv", tmp_path / "summary.json"
    monitor = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "monitor", "--connect", f"udpin:127.0.0.1:{port}",
                                "--model", str(MODEL), "--params", str(params), "--log", str(log), "--summary",
                                str(summary)], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True)
    autopilot = [sys.executable, "-m", "pipeline.autopilot", "sim", "--connect", f"udpout:127.0.0.1:{port}",
                 "--fault-motor", "0", "--mission", "hover", "--duration-s", "30", "--speed", "2"]

    def events():
        p = events_path(log)
        return [json.loads(line) for line in p.read_text().splitlines()] if p.exists() else []

    def verdicts() -> int:
        if not log.exists():
            return 0
        return int(pd.read_csv(log)["cls"].notna().sum())

    first = second = None
    try:
        _wait_for(lambda: "link_open" in kinds(events()), "the monitor listening")
        first = subprocess.Popen(autopilot + ["--seed", "1"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL)
        _wait_for(lambda: verdicts() > 50, "verdicts from the first autopilot")
        first.send_signal(signal.SIGKILL)
        first.wait(WAIT_S)
        _wait_for(lambda: "link_lost" in kinds(events()), "the lost link")
        n = verdicts()
        second = subprocess.Popen(autopilot + ["--seed", "2"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        _wait_for(lambda: verdicts() > n + 50, "verdicts from the restarted autopilot")
    finally:
        for p in (first, second):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(WAIT_S)
        monitor.send_signal(signal.SIGTERM)
        out, _ = monitor.communicate(timeout=WAIT_S)
    assert monitor.returncode == 0, out
    k = kinds(events())
    assert k.count("link_up") == 2 and k.count("link_lost") == 1, k
    lost = k.index("link_lost")
    last_reset = max(i for i, x in enumerate(k[:lost]) if x == "stream_reset")
    assert "inputs_ok" not in k[last_reset:lost]      # the stream ended (stale inputs) before the loss was told
    assert "request" in k[lost:] and "alarm" not in k
    rows = pd.read_csv(log)
    boot = rows["fc_time_boot_ms"].to_numpy()
    assert (boot[1:] < boot[:-1] - 1000).sum() == 1               # the new autopilot's clock starts again
    s = json.loads(summary.read_text())
    assert s["events"]["link_lost"] == 1 and s["verdicts"] == verdicts()
    assert "stopped after" in out


def test_a_flight_controller_reboot_in_flight_resets_and_asks_again(tmp_path, detector):
    """The autopilot reboots 4 s into a healthy hover, silent for 0.5 s (far less than the link-loss
    timeout, 10 s of flight here: a stall of a loaded machine's processes cannot reach it), then its
    clock restarts and the 50 Hz intervals are forgotten: the monitor sees time_boot_ms go back,
    resets, asks again, and scores a fresh stream at 50 Hz again."""
    flight = {"mission": "hover", "seed": 13, "fault_motor": 0, "duration_s": 12.0}
    ap, mon, events, rows = fly(tmp_path, detector, {"speed": 2.0, "reboot_at_s": 4.0, "reboot_silence_s": 0.5,
                                                     **flight}, heartbeat_timeout_s=10.0)
    k = kinds(events)
    assert len(ap["reboots"]) == 1 and k.count("reboot") == 1 and "link_lost" not in k
    after = k[k.index("reboot"):]
    assert "request" in after and "alarm" not in k
    asked = [c for c in ap["commands"] if c["name"] == "MAV_CMD_SET_MESSAGE_INTERVAL" and c["result"] == 0]
    assert {c["flight_s"] < 4.0 for c in asked} == {True, False}               # before and after the reboot
    again = [c for c in asked if c["flight_s"] >= 4.0 and int(c["params"][0]) == 30]     # ATTITUDE
    assert again and again[-1]["params"][1] == 20000.0 and "interval now 20000 us" in again[-1]["note"]
    # the boot's rate mixes PX4's 100 Hz default (until the request lands) with the 50 Hz asked for:
    # between the two whatever the request's wall-clock delay
    assert 50.0 * 0.95 <= ap["boots"][-1]["sent"]["ATTITUDE"]["rate_hz"] <= 100.0 * 1.05
    boot = rows["fc_time_boot_ms"].to_numpy()
    assert (boot[1:] < boot[:-1] - 1000).sum() == 1
    i_reboot = int((boot[1:] < boot[:-1] - 1000).nonzero()[0][0]) + 1
    assert rows.usable.iloc[i_reboot:].sum() > 100 and rows.cls.iloc[i_reboot:].notna().sum() > 100


def test_a_tcp_peer_that_closes_is_reopened_without_a_busy_loop(tmp_path, detector):
    """A TCP autopilot port on 127.0.0.1 that accepts and closes at once, until it has taken three
    connections: the monitor sees each close, reopens no sooner than REOPEN_EVERY_S after it, and
    waits on its timers in between (pymavlink reads a TCP EOF as 'no data', a busy loop if taken as
    readable). Counted, not timed: connections, link events and the loop's wakeups."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    server.settimeout(0.2)
    port = server.getsockname()[1]
    done, stop = threading.Event(), threading.Event()
    accepted = []

    def serve():
        while not done.is_set():
            try:
                conn, _ = server.accept()
            except OSError:
                continue
            accepted.append(conn.getpeername())
            conn.close()
            if len(accepted) >= 3:
                stop.set()

    result: dict = {}
    t = threading.Thread(target=serve, daemon=True)
    t.start()
    mon = threading.Thread(target=lambda: result.update(run_monitor(
        MODEL, f"tcp:127.0.0.1:{port}", log_path=tmp_path / "tcp.csv", stop=stop, detector=detector)), daemon=True)
    mon.start()
    try:
        mon.join(WAIT_S)
    finally:
        stop.set()
        mon.join(WAIT_S)
        done.set()
        t.join(WAIT_S)
        server.close()
    assert not mon.is_alive() and len(accepted) >= 3, accepted
    s, loop = result, result["loop"]
    opens = loop["opens"]
    assert opens == s["events"]["link_open"] and opens >= len(accepted)
    assert s["events"]["link_error"] >= opens - 1                    # every close was seen, then reopened
    assert opens <= s["wall_s"] / REOPEN_EVERY_S + 1                 # each reopen waited out its timer
    assert loop["empty_wakeups"] <= opens                             # a closed peer wakes the loop once
    # each wakeup is a timer (a 50 Hz step at most, by the monitor's own clock), data, or an open
    assert loop["iterations"] <= 2 * s["wall_s"] / SAMPLE_DT_S + 2 * opens + 10, loop
    again = run_monitor(MODEL, "udpin:127.0.0.1:0", log_path=tmp_path / "tcp.csv", duration_s=0.1, detector=detector)
    assert again["log"] == str(tmp_path / "tcp-1.csv")                 # the first log is kept
