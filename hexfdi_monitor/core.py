"""The monitor's logic, without I/O: messages and clock ticks in, grid samples, verdicts, events
and messages to send out.

:class:`MonitorCore` is driven by two calls, both with the monitor clock's time ``t`` (s):
:meth:`~MonitorCore.advance` (run every 50 Hz grid step up to ``t`` and the timers: heartbeat,
link loss, stream requests, the alarm's messages) and :meth:`~MonitorCore.on_message` (one
received MAVLink message). Both return the messages to send as :class:`Outgoing` items, which
:mod:`~hexfdi_monitor.link` turns into pymavlink calls; an item that could not go out is handed
back with :meth:`~MonitorCore.unsent`. Rows and events go to a ``sink``
(:class:`~hexfdi_monitor.log.MonitorLog`).

The rules:

- The autopilot is the sender of the first HEARTBEAT from component 1 (MAV_COMP_ID_AUTOPILOT1)
  with a real autopilot type; only its messages are read. ``autopilot: auto`` takes PX4 or
  ArduPilot from that HEARTBEAT. Another autopilot taking over (after a link loss) starts from
  nothing: no armed state, latch or pending action carries over.
- On every new link (the first HEARTBEAT, one after a link loss, a reboot) the monitor asks for
  both input streams at 50 Hz with MAV_CMD_SET_MESSAGE_INTERVAL (511: param1 message id, param2
  20000 us, param3 0 -- PX4 reads param3 > 0 as a link data rate), and for EXTENDED_SYS_STATE at
  5 Hz. It asks again while an input stream stays below 90 % of 50 Hz, judged ``rate_window_s``
  after each request (so the rate is measured after it), up to ``request_attempts`` times; then it
  warns that the request is not honoured and goes on with what arrives.
- Airborne: armed (HEARTBEAT base_mode MAV_MODE_FLAG_SAFETY_ARMED) and EXTENDED_SYS_STATE's
  landed_state IN_AIR, TAKEOFF or LANDING. The ULog reader also leaves out PX4's land-detector
  stages before landed (ground_contact, maybe_landed); MAVLink does not carry them, so the
  monitor scores a touchdown until PX4 declares landed (docs/monitor.md). Without a landed state
  (none received, none for ``heartbeat_timeout_s``, or UNDEFINED) armed alone counts, with a
  warning, and an alarm then sends only its STATUSTEXT: no command acts on a guess.
- Each grid step's sample (:mod:`~hexfdi_monitor.signals`) goes to the detector only when the link
  is up, the vehicle airborne and the sample usable; any other step ends the detector's stream
  (``Detector.reset``): the next usable step starts a new one, as a new segment of a log starts a
  new scan. So the monitor never acts on stale, missing, slow, out-of-range or non-finite inputs.
- The alarm (the detector's latched rule) is taken once: a STATUSTEXT at MAV_SEVERITY_CRITICAL
  naming the motor (unless the action is ``none``) and the action's command (land:
  MAV_CMD_NAV_LAND, rtl: MAV_CMD_NAV_RETURN_TO_LAUNCH, terminate: MAV_CMD_DO_FLIGHTTERMINATION,
  which disarms: motors off). The command is resent with confirmation + 1 only while no
  COMMAND_ACK addressed to the monitor has come (IN_PROGRESS also stops it), at most
  ``command_attempts`` sends, each with the STATUSTEXT again (UDP may lose one); with action
  statustext the STATUSTEXT alone goes ``command_attempts`` times. The latch holds until the
  vehicle disarms or the link is lost (after a loss the monitor cannot know the vehicle did not
  land and arm again): a pending command is then dropped, never sent into a new flight.
- Link loss: no autopilot HEARTBEAT for ``heartbeat_timeout_s``: warn, reset the stream, keep
  listening; its return is a new link. Reboot: the ATTITUDE time_boot_ms going back by more than
  ``reboot_jump_s``: warn, reset, ask for the streams again.

Nothing here imports pymavlink or numpy; message objects are read by pymavlink's field names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Protocol

from hexfdi_runtime.context import SAMPLE_DT_S, SAMPLE_RATE_HZ

from .settings import check_settings
from .signals import InputSampler, Sample

# MAVLink common.xml values (a test checks each against pymavlink's dialect)
MSG_ATTITUDE = 30
MSG_ATTITUDE_TARGET = 83
MSG_PID_TUNING = 194
MSG_EXTENDED_SYS_STATE = 245
CMD_SET_MESSAGE_INTERVAL = 511
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_DO_FLIGHTTERMINATION = 185
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_LANDED_STATE_AIRBORNE = (2, 3, 4)    # IN_AIR, TAKEOFF, LANDING (0 UNDEFINED, 1 ON_GROUND)
MAV_RESULT_IN_PROGRESS = 5
MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_INFO = 6
MAV_RESULTS = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
               5: "IN_PROGRESS", 6: "CANCELLED", 7: "COMMAND_LONG_ONLY", 8: "COMMAND_INT_ONLY",
               9: "COMMAND_UNSUPPORTED_MAV_FRAME"}
ACTION_COMMANDS = {"land": CMD_NAV_LAND, "rtl": CMD_NAV_RETURN_TO_LAUNCH, "terminate": CMD_DO_FLIGHTTERMINATION}
STREAM_IDS = {"px4": (MSG_ATTITUDE, MSG_ATTITUDE_TARGET), "ardupilot": (MSG_ATTITUDE, MSG_PID_TUNING)}
REQUEST_INTERVAL_US = int(round(1e6 / SAMPLE_RATE_HZ))   # 20000 us: 50 Hz
LANDED_STATE_INTERVAL_US = 200_000                       # EXTENDED_SYS_STATE at 5 Hz (PX4's onboard default)
STATUSTEXT_MIN_GAP_S = 5.0      # at most one "not monitoring" STATUSTEXT per this much time


@dataclass(slots=True)
class Outgoing:
    """A message to send: ``kind`` heartbeat | interval | statustext | command, and its fields."""

    kind: str
    fields: dict = field(default_factory=dict)


class Sink(Protocol):
    def row(self, sample: Sample, airborne: bool, used: bool, verdict, latched_motor: int,
            receipt_to_verdict_us: float, tick_to_verdict_us: float) -> None: ...

    def event(self, t: float, kind: str, message: str, **data) -> None: ...


class MonitorCore:
    """The monitor for one detector (:class:`~hexfdi_runtime.Detector`) and one link.

    detector: streaming detector; settings: a ``monitor`` block (:func:`check_settings`);
    sink: where rows and events go; clock: the monitor clock (s), read for the verdict times.
    """

    def __init__(self, detector, settings: dict | None, sink: Sink, clock: Callable[[], float]):
        self.det = detector
        self.det.reset()                       # a detector used before starts a fresh stream here
        self.cfg = check_settings(settings)
        self.sink = sink
        self.clock = clock
        self.flavour: str | None = None if self.cfg["autopilot"] == "auto" else self.cfg["autopilot"]
        self.target: tuple[int, int] | None = None       # the autopilot's (system, component)
        self.sampler: InputSampler | None = None
        self.next_tick: int | None = None             # the next grid step k (time k / 50 Hz)
        self.next_heartbeat = -math.inf
        self.last_heartbeat = -math.inf
        self.link_up = False
        self.link_since = -math.inf
        self.streaming = False
        self.counts = {"messages": 0, "ignored": 0, "bad": 0, "samples": 0, "used": 0}
        self._forget_vehicle()

    def _forget_vehicle(self) -> None:
        """The state of one vehicle: armed, landed state, latch, pending alarm messages, warnings."""
        self.armed = False
        self.landed_state: int | None = None
        self.landed_state_t = -math.inf
        self.landed_warned = False
        self.fc_time_ms = -1
        self.requests = 0
        self.last_request = -math.inf
        self.request_warned = False
        self.latched_motor = 0
        self.action: dict | None = None       # the alarm's messages in flight: see _alarm
        self.problem = ""
        self.last_notice = -math.inf

    # ------------------------------------------------------------------ time
    def advance(self, t: float) -> list[Outgoing]:
        """Run every grid step at or before ``t`` (s) and the timers due by then."""
        out: list[Outgoing] = []
        if t >= self.next_heartbeat:
            out.append(Outgoing("heartbeat"))
            self.next_heartbeat = t + 1.0 / self.cfg["heartbeat_hz"]
        if self.next_tick is None:
            self.next_tick = math.floor(t * SAMPLE_RATE_HZ) + 1          # the first grid step after t
        while self.next_tick * SAMPLE_DT_S <= t:                        # grid times k / 50 Hz, no drift
            g = self.next_tick * SAMPLE_DT_S
            self._link_timers(g, out)
            self._tick(g, out)
            self.next_tick += 1
        self._link_timers(t, out)
        return out

    def unsent(self, item: Outgoing) -> None:
        """``item`` could not be sent (no connection, a write error): an alarm message is sent
        again at the next chance instead of counting as sent."""
        a = self.action
        if a is not None and item.kind in ("command", "statustext") and item.fields.get("alarm"):
            a["sends"] = max(a["sends"] - 1, 0)
            a["last_sent"] = -math.inf

    def _link_timers(self, t: float, out: list[Outgoing]) -> None:
        if self.link_up and t - self.last_heartbeat > self.cfg["heartbeat_timeout_s"]:
            self._link_lost(t)
        if not self.link_up:
            return
        self._landed_timer(t)
        self._request_timer(t, out)
        self._action_timer(t, out)

    def _link_lost(self, t: float) -> None:
        self.link_up = False
        self._end_stream(t, "link lost")
        self.sink.event(t, "link_lost", f"no HEARTBEAT from the autopilot for {t - self.last_heartbeat:.1f} s "
                        f"(timeout {self.cfg['heartbeat_timeout_s']:g} s): stream reset, still listening",
                        level="warning")
        a = self.action
        if a is not None and not a["done"]:
            self.sink.event(t, "action_dropped", f"{a['name']}: not sent again after the link loss ({a['sends']} "
                            "sent)", level="warning")
        if self.latched_motor:
            self.sink.event(t, "alarm_cleared", f"motor {self.latched_motor} alarm cleared: link lost (the vehicle may "
                            "have landed and armed again)", level="info")
        self.latched_motor = 0
        self.action = None
        self.armed = False                     # the next HEARTBEAT says again
        self.landed_state, self.landed_state_t = None, -math.inf

    def _landed_timer(self, t: float) -> None:
        stale = t - self.landed_state_t > self.cfg["heartbeat_timeout_s"]
        unknown = self.landed_state is None or self.landed_state == 0 or stale
        if unknown and not self.landed_warned and t - self.link_since > self.cfg["heartbeat_timeout_s"]:
            self.landed_warned = True
            what = ("UNDEFINED" if self.landed_state == 0 and not stale else
                    "none received" if self.landed_state is None else
                    f"none for {t - self.landed_state_t:.1f} s")
            self.sink.event(t, "no_landed_state", f"EXTENDED_SYS_STATE landed state {what}: airborne is taken as "
                            "armed alone, and an alarm sends its STATUSTEXT only (no command)", level="warning")
        elif not unknown and self.landed_warned:
            self.landed_warned = False
            self.sink.event(t, "landed_state_ok", "EXTENDED_SYS_STATE landed state received again", level="info")

    def landed_state_known(self, t: float) -> bool:
        """A landed state other than UNDEFINED, received within ``heartbeat_timeout_s`` before ``t`` (s)."""
        return self.landed_state not in (None, 0) and t - self.landed_state_t <= self.cfg["heartbeat_timeout_s"]

    def _request_timer(self, t: float, out: list[Outgoing]) -> None:
        if t - self.last_request < self.cfg["request_retry_s"] + self.cfg["rate_window_s"]:
            return                                   # the rate is judged on a whole window after the request
        rates = self.sampler.stream_rates(t)
        slow = {k: v for k, v in rates.items() if v is None or v < 0.9 * SAMPLE_RATE_HZ}
        if not slow or any(v is None for v in slow.values()):
            return                                   # all fast enough, or still measuring
        if self.requests < self.cfg["request_attempts"]:
            self._request_streams(t, out)
        elif not self.request_warned:
            self.request_warned = True
            text = ", ".join(f"{k} {v:.1f} Hz" for k, v in slow.items())
            self.sink.event(t, "request_not_honoured", f"after {self.requests} MAV_CMD_SET_MESSAGE_INTERVAL requests "
                            f"for {SAMPLE_RATE_HZ:g} Hz: {text}; the monitor uses what arrives (samples from "
                            f"streams below {self.cfg['min_rate_hz']:g} Hz are not used)", level="warning", rates=rates)

    def _request_streams(self, t: float, out: list[Outgoing]) -> None:
        self.requests += 1
        self.last_request = t
        for msg_id in STREAM_IDS[self.flavour]:
            out.append(Outgoing("interval", {"message_id": msg_id, "interval_us": REQUEST_INTERVAL_US}))
        out.append(Outgoing("interval", {"message_id": MSG_EXTENDED_SYS_STATE, "interval_us": LANDED_STATE_INTERVAL_US}))
        self.sink.event(t, "request", f"asked for message ids {list(STREAM_IDS[self.flavour])} every "
                        f"{REQUEST_INTERVAL_US} us and {MSG_EXTENDED_SYS_STATE} every {LANDED_STATE_INTERVAL_US} us "
                        f"(attempt {self.requests})", level="info")

    def _action_timer(self, t: float, out: list[Outgoing]) -> None:
        a = self.action
        if a is None or a["done"] or t - a["last_sent"] < self.cfg["command_timeout_s"]:
            return
        if a["sends"] < self.cfg["command_attempts"]:
            self._send_alarm(t, out)
        else:
            a["done"] = True
            if a["command"] is not None:
                self.sink.event(t, "action_no_ack", f"no COMMAND_ACK for {a['name']} after {a['sends']} sends",
                                level="warning")

    # ------------------------------------------------------------------ grid steps
    def _tick(self, g: float, out: list[Outgoing]) -> None:
        if self.sampler is None or not self.link_up:
            return
        sample = self.sampler.sample(g)
        self.counts["samples"] += 1
        airborne = self.airborne(g)
        used = airborne and sample.usable
        verdict = None
        if used:
            verdict = self.det.update(sample.values)
            self.streaming = True
            self.counts["used"] += 1
            if self.problem:
                self.sink.event(g, "inputs_ok", "inputs usable again: monitoring", level="info")
                self.problem = ""
        else:
            self._end_stream(g, sample.reason if airborne else "not airborne")
            if not airborne:
                self.problem = ""                    # a new flight warns afresh
            elif sample.problem != self.problem:
                self.problem = sample.problem
                normal = sample.problem.startswith("measuring")     # a new stream's first rate_window_s
                self.sink.event(g, "inputs_unusable", f"not monitoring: {sample.reason}",
                                level="info" if normal else "warning", problem=sample.problem)
                if not normal and self.cfg["action"] != "none" and g - self.last_notice >= STATUSTEXT_MIN_GAP_S:
                    self.last_notice = g
                    out.append(Outgoing("statustext", {"severity": MAV_SEVERITY_WARNING,
                                                       "text": f"hexfdi off: {sample.problem}"[:50]}))
        t_verdict = self.clock()
        speed = self.cfg["clock_speed"]
        r2v = (t_verdict - sample.rates_receipt) / speed * 1e6 if used else math.nan
        k2v = (t_verdict - g) / speed * 1e6 if used else math.nan
        if verdict is not None and verdict.alarm and not self.latched_motor:
            self._alarm(g, verdict, out)
        self.sink.row(sample, airborne, used, verdict, self.latched_motor, r2v, k2v)

    def _end_stream(self, t: float, why: str) -> None:
        if self.streaming:
            self.det.reset()
            self.streaming = False
            self.sink.event(t, "stream_reset", f"detector stream ended: {why}", level="info")

    def _alarm(self, g: float, verdict, out: list[Outgoing]) -> None:
        m = int(verdict.alarm_motor)
        self.latched_motor = m
        action = self.cfg["action"]
        guessed = not self.landed_state_known(g)
        command = ACTION_COMMANDS.get(action) if not guessed else None
        self.sink.event(g, "alarm", f"motor {m} failed (window probability {verdict.probability:.2f}, "
                        f"{verdict.run} windows in a row); action {action}"
                        + (" withheld: airborne from armed alone (no landed state), STATUSTEXT only"
                           if guessed and action in ACTION_COMMANDS else ""),
                        level="critical", motor=m, probability=float(verdict.probability), fc_time_ms=self.fc_time_ms)
        if action == "none":
            return
        self.action = {"name": action, "command": command, "text": f"hexfdi: MOTOR {m} FAILED (p {verdict.probability:.2f})",
                       "sends": 0, "last_sent": -math.inf, "done": False}
        self._send_alarm(g, out)

    def _send_alarm(self, t: float, out: list[Outgoing]) -> None:
        """The alarm's STATUSTEXT, and its command when there is one (one send of command_attempts)."""
        a = self.action
        out.append(Outgoing("statustext", {"severity": MAV_SEVERITY_CRITICAL, "text": a["text"], "alarm": True}))
        if a["command"] is not None:
            params = [1.0 if a["command"] == CMD_DO_FLIGHTTERMINATION else 0.0] + [0.0] * 6
            if a["command"] == CMD_NAV_LAND:
                params[3] = math.nan      # yaw: NaN = keep the current heading (MAV_CMD_NAV_LAND param4)
            out.append(Outgoing("command", {"command": a["command"], "confirmation": a["sends"], "params": params,
                                            "alarm": True}))
            self.sink.event(t, "action", f"sent {a['name']} (command {a['command']}, send {a['sends'] + 1})",
                            level="critical", command=a["command"])
        a["sends"] += 1
        a["last_sent"] = t

    # ------------------------------------------------------------------ messages
    def airborne(self, t: float) -> bool:
        """Armed and, by the landed state known at ``t`` (s), in the air; armed alone once the
        monitor has warned that no landed state comes."""
        if not self.armed:
            return False
        if not self.landed_state_known(t):
            return self.landed_warned
        return self.landed_state in MAV_LANDED_STATE_AIRBORNE

    def on_message(self, t: float, msg) -> list[Outgoing]:
        """Take in one message received at ``t`` (s). Unexpected or malformed messages are counted
        and ignored, never raised."""
        out: list[Outgoing] = []
        self.counts["messages"] += 1
        try:
            kind = msg.get_type()
            if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
                self.counts["bad"] += 1
                return out
            src = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
            if kind == "HEARTBEAT":
                self._heartbeat(t, src, msg, out)
            elif src != self.target or not self.link_up:
                self.counts["ignored"] += 1
            elif kind == "COMMAND_ACK":
                self._command_ack(t, msg)
            elif kind == "EXTENDED_SYS_STATE":
                self.landed_state, self.landed_state_t = int(msg.landed_state), t
            elif kind == "ATTITUDE" and int(msg.time_boot_ms) < self.fc_time_ms - 1000.0 * self.cfg["reboot_jump_s"]:
                self._reboot(t, int(msg.time_boot_ms), out)
                self._input(t, msg)
            elif not self._input(t, msg):
                self.counts["ignored"] += 1
        except (AttributeError, TypeError, ValueError, OverflowError) as e:
            self.counts["bad"] += 1
            self.sink.event(t, "bad_message", f"{type(e).__name__}: {e}", level="warning")
        return out

    def _input(self, t: float, msg) -> bool:
        if msg.get_type() == "ATTITUDE":
            self.fc_time_ms = int(msg.time_boot_ms)
        return self.sampler.on_message(t, msg)

    def _heartbeat(self, t: float, src: tuple[int, int], msg, out: list[Outgoing]) -> None:
        autopilot, mav_type = int(msg.autopilot), int(msg.type)
        is_autopilot = (src[1] == MAV_COMP_ID_AUTOPILOT1 and autopilot != MAV_AUTOPILOT_INVALID
                        and mav_type not in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER))
        if not is_autopilot or (self.target is not None and src != self.target and self.link_up):
            self.counts["ignored"] += 1
            return
        if self.target != src:
            self._new_autopilot(t, src, autopilot)
        self.last_heartbeat = t
        if not self.link_up:
            self.link_up = True
            self.link_since = t
            self.sampler.reset(t)
            self.requests, self.last_request, self.request_warned = 0, -math.inf, False
            self.sink.event(t, "link_up", f"autopilot {src[0]}/{src[1]} ({self.flavour}) heartbeat", level="info",
                            system=src[0], component=src[1])
            self._request_streams(t, out)
        armed = bool(int(msg.base_mode) & MAV_MODE_FLAG_SAFETY_ARMED)
        if armed != self.armed:
            self.armed = armed
            self.sink.event(t, "armed" if armed else "disarmed", "armed" if armed else "disarmed", level="info")
            if not armed:
                self._end_stream(t, "disarmed")
                if self.latched_motor:
                    self.sink.event(t, "alarm_cleared", f"motor {self.latched_motor} alarm cleared on disarm",
                                    level="info")
                self.latched_motor = 0
                self.action = None

    def _new_autopilot(self, t: float, src: tuple[int, int], autopilot: int) -> None:
        if self.target is not None:
            self.sink.event(t, "autopilot_changed", f"autopilot {src[0]}/{src[1]} replaces {self.target[0]}/"
                            f"{self.target[1]}: nothing of the previous one carries over", level="warning")
        self._end_stream(t, "another autopilot")
        self.target = src
        self._forget_vehicle()
        if self.cfg["autopilot"] == "auto":
            if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
                self.flavour = "ardupilot"
            else:
                self.flavour = "px4"
                if autopilot != MAV_AUTOPILOT_PX4:
                    self.sink.event(t, "autopilot_unknown", f"autopilot type {autopilot} is neither PX4 nor "
                                    "ArduPilot: read as PX4", level="warning")
        c = self.cfg
        self.sampler = InputSampler(self.flavour, c["max_age_s"], c["min_rate_hz"], c["rate_window_s"],
                                    c["max_rate_rad_s"])

    def _reboot(self, t: float, boot_ms: int, out: list[Outgoing]) -> None:
        self.sink.event(t, "reboot", f"autopilot time_boot_ms went back from {self.fc_time_ms} to {boot_ms}: it "
                        "rebooted; stream reset, asking for the streams again", level="warning")
        self._end_stream(t, "autopilot reboot")
        self.fc_time_ms = -1
        self.sampler.reset(t)
        self.landed_state, self.landed_state_t = None, -math.inf
        self.requests, self.request_warned = 0, False
        self._request_streams(t, out)

    def _command_ack(self, t: float, msg) -> None:
        cmd, result = int(msg.command), int(msg.result)
        to = (int(getattr(msg, "target_system", 0) or 0), int(getattr(msg, "target_component", 0) or 0))
        if to != (0, 0) and to[1] != MAV_COMP_ID_ONBOARD_COMPUTER:
            self.counts["ignored"] += 1              # an answer to another component (a ground station's command)
            return
        name = MAV_RESULTS.get(result, str(result))
        if cmd == CMD_SET_MESSAGE_INTERVAL:
            self.sink.event(t, "request_ack", f"MAV_CMD_SET_MESSAGE_INTERVAL: {name}",
                            level="info" if result == 0 else "warning", result=result)
        elif self.action is not None and cmd == self.action["command"] and not self.action["done"]:
            self.action["done"] = True               # answered (IN_PROGRESS too: its final ACK follows)
            self.sink.event(t, "action_ack", f"{self.action['name']}: {name}",
                            level="info" if result in (0, MAV_RESULT_IN_PROGRESS) else "critical", result=result)
        elif self.action is not None and cmd == self.action["command"]:
            self.sink.event(t, "action_ack", f"{self.action['name']}: {name}",
                            level="info" if result == 0 else "critical", result=result)
