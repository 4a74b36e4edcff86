"""How PX4 and ArduPilot decide when a streamed message goes out, and what 511 does to it.

PX4 (``src/modules/mavlink``; read at PX4-Autopilot main, 2025):

- Default rates per link mode, ``Mavlink::configure_streams_to_default`` (mavlink_main.cpp):
  onboard ATTITUDE 100 Hz, ATTITUDE_TARGET 10 Hz, EXTENDED_SYS_STATE 5 Hz; normal 15 / 2 / 1 Hz;
  onboard_low_bandwidth 20 / 2 / 1 Hz. HEARTBEAT 1 Hz, a constant-rate stream.
- ``MavlinkStream::update`` (mavlink_stream.cpp): a stream sends when ``t - last_sent`` exceeds
  its interval; ``send()`` returns false (nothing sent, nothing counted) when its topic has no new
  sample, so a stream never goes faster than its topic. After a send ``last_sent`` advances by one
  interval when the send came within 1.5 intervals (the average rate stays the asked one), else it
  jumps to now.
- ATTITUDE (streams/ATTITUDE.hpp) is sent when ``vehicle_attitude`` updates and carries
  ``vehicle_angular_velocity.xyz``; ATTITUDE_TARGET (streams/ATTITUDE_TARGET.hpp) when
  ``vehicle_attitude_setpoint`` updates, or when ``vehicle_rates_setpoint`` does after 500 ms
  without one (Acro), its ``time_boot_ms`` the attitude setpoint's timestamp (stale then, or 0
  when there never was one). Here the trigger topics are the rate topic and the setpoint topic.
- MAV_CMD_SET_MESSAGE_INTERVAL (mavlink_receiver.cpp ``set_message_interval``): param1 the message
  id (HEARTBEAT and 0 refused), param2 the interval in us: < 0 stops the stream, 0 restores the
  mode's default rate, > 0 sets 1e6 / param2 Hz; an id with no stream gives MAV_RESULT_FAILED,
  otherwise ACCEPTED. The interval belongs to the link and is not saved (a reboot forgets it).

ArduPilot (Copter, GCS_MAVLink): ATTITUDE and PID_TUNING are in the EXTRA1 group, sent at
``SRx_EXTRA1`` Hz (ArduCopter/GCS_Mavlink.cpp STREAM_EXTRA1_msgs); PID_TUNING goes out once per
axis enabled in ``GCS_PID_MASK`` (bit 0 roll, 1 pitch, 2 yaw), with no timestamp. Since ArduPilot
PR 14382 (2020, "align GCS PID messages with logged PID values") ``desired`` and ``achieved`` are
the rate PID's own target and measurement, rad/s for the rate loops (before it Copter sent
``target * 0.01`` and ``degrees(gyro)``). 511 sets one message's interval in ms
(GCS_Common.cpp ``set_message_interval``: -1 stops, 0 the default, below 1 ms 1 ms); an id with
no ap_message gets the STATUSTEXT "No ap_message for mavlink id" and MAV_RESULT_FAILED.
"""

from __future__ import annotations

from dataclasses import dataclass

MSG_HEARTBEAT = 0
MSG_ATTITUDE = 30
MSG_ATTITUDE_TARGET = 83
MSG_PID_TUNING = 194
MSG_EXTENDED_SYS_STATE = 245

MODES = ("onboard", "normal", "onboard_low_bandwidth")
PX4_DEFAULT_HZ = {
    "onboard": {MSG_ATTITUDE: 100.0, MSG_ATTITUDE_TARGET: 10.0, MSG_EXTENDED_SYS_STATE: 5.0},
    "normal": {MSG_ATTITUDE: 15.0, MSG_ATTITUDE_TARGET: 2.0, MSG_EXTENDED_SYS_STATE: 1.0},
    "onboard_low_bandwidth": {MSG_ATTITUDE: 20.0, MSG_ATTITUDE_TARGET: 2.0, MSG_EXTENDED_SYS_STATE: 1.0},
}
"""PX4's default stream rates (Hz) per MAVLink mode (mavlink_main.cpp configure_streams_to_default)."""

HEARTBEAT_HZ = 1.0
ARDUPILOT_EXTRA1_HZ = 4.0
"""Default SRx_EXTRA1 here (Hz): ArduPilot's own default depends on the version and serial port;
4 Hz is what MAVProxy asks of SITL."""
ARDUPILOT_EXT_STAT_HZ = 2.0
ARDUPILOT_PID_MASK = 7
"""GCS_PID_MASK here: roll, pitch and yaw (ArduPilot's default is 0, no PID_TUNING at all)."""

NAMES = {MSG_HEARTBEAT: "HEARTBEAT", MSG_ATTITUDE: "ATTITUDE", MSG_ATTITUDE_TARGET: "ATTITUDE_TARGET",
         MSG_PID_TUNING: "PID_TUNING", MSG_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE"}


@dataclass
class Stream:
    """One periodic message on one link.

    ``topic``: which topic's new samples it waits for ("rates", "setpoints"; None: always fresh, as
    HEARTBEAT and EXTENDED_SYS_STATE); ``default_hz``: the rate after boot and after a 511 with
    param2 0; ``interval_us``: 0 off, > 0 the interval."""

    msg_id: int
    topic: str | None
    default_hz: float
    interval_us: int = 0
    last_sent_us: int | None = None
    last_index: int = -1

    def __post_init__(self):
        self.reset()

    @property
    def name(self) -> str:
        return NAMES.get(self.msg_id, str(self.msg_id))

    def reset(self) -> None:
        """The state after boot: the default interval, nothing sent yet."""
        self.interval_us = hz_to_interval_us(self.default_hz)
        self.last_sent_us, self.last_index = None, -1

    def due(self, t_us: int, newest_index: int) -> bool:
        """PX4's ``MavlinkStream::update`` at ``t_us`` with the topic's newest sample index
        (``newest_index``; ignored without a topic): True when the message goes out now (the
        stream's state then advances)."""
        if self.interval_us <= 0:
            return False
        fresh = self.topic is None or newest_index > self.last_index
        if self.last_sent_us is None:
            if fresh:
                self.last_sent_us, self.last_index = t_us, newest_index
            return fresh
        dt = t_us - self.last_sent_us
        if dt < self.interval_us or not fresh:
            return False
        self.last_sent_us = self.last_sent_us + self.interval_us if dt < 1.5 * self.interval_us else t_us
        self.last_index = newest_index
        return True


def hz_to_interval_us(hz: float) -> int:
    """Interval (us) of a rate (Hz); 0 (off) for a rate <= 0."""
    return int(round(1e6 / hz)) if hz > 0 else 0


def px4_streams(mode: str) -> dict[int, Stream]:
    """The streams a PX4 link in ``mode`` sends, by message id."""
    if mode not in PX4_DEFAULT_HZ:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    hz = PX4_DEFAULT_HZ[mode]
    return {MSG_HEARTBEAT: Stream(MSG_HEARTBEAT, None, HEARTBEAT_HZ),
            MSG_ATTITUDE: Stream(MSG_ATTITUDE, "rates", hz[MSG_ATTITUDE]),
            MSG_ATTITUDE_TARGET: Stream(MSG_ATTITUDE_TARGET, "setpoints", hz[MSG_ATTITUDE_TARGET]),
            MSG_EXTENDED_SYS_STATE: Stream(MSG_EXTENDED_SYS_STATE, None, hz[MSG_EXTENDED_SYS_STATE])}


def ardupilot_streams(extra1_hz: float = ARDUPILOT_EXTRA1_HZ, ext_stat_hz: float = ARDUPILOT_EXT_STAT_HZ,
                      pid_mask: int = ARDUPILOT_PID_MASK) -> dict[int, Stream]:
    """The streams an ArduPilot Copter link sends: ATTITUDE and PID_TUNING at SRx_EXTRA1 (PID_TUNING
    only with a non-zero GCS_PID_MASK), EXTENDED_SYS_STATE at SRx_EXT_STAT, HEARTBEAT at 1 Hz."""
    out = {MSG_HEARTBEAT: Stream(MSG_HEARTBEAT, None, HEARTBEAT_HZ),
           MSG_ATTITUDE: Stream(MSG_ATTITUDE, "rates", extra1_hz),
           MSG_EXTENDED_SYS_STATE: Stream(MSG_EXTENDED_SYS_STATE, None, ext_stat_hz)}
    if pid_mask & 7:
        out[MSG_PID_TUNING] = Stream(MSG_PID_TUNING, "setpoints", extra1_hz)
    return out


MAV_RESULT_ACCEPTED = 0
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4


def set_interval(streams: dict[int, Stream], flavour: str, msg_id: int, interval_us: float) -> int:
    """Apply a MAV_CMD_SET_MESSAGE_INTERVAL (param1 ``msg_id``, param2 ``interval_us``) as
    ``flavour`` ("px4" or "ardupilot") does; returns the MAV_RESULT. PX4: HEARTBEAT, 0 and ids with
    no stream FAILED; < 0 off, 0 the default, > 0 the interval. ArduPilot
    (GCS_Common.cpp ``set_message_interval``): ids with no stream FAILED; exactly -1 off, 0 the
    default, any other value below 1000 us (other negatives too) 1 ms, above 60 s 60 s, else whole
    ms."""
    s = streams.get(msg_id)
    if flavour == "px4":
        if msg_id in (0, MSG_HEARTBEAT) or s is None:
            return MAV_RESULT_FAILED
        if interval_us < -1e-5:
            s.interval_us = 0
        elif interval_us > 1e-5:
            s.interval_us = max(int(round(interval_us)), 1)
        else:
            s.interval_us = hz_to_interval_us(s.default_hz)
        return MAV_RESULT_ACCEPTED
    if s is None:
        return MAV_RESULT_FAILED
    us = int(interval_us)                      # (int32_t)packet.param2
    if us == 0:
        s.interval_us = hz_to_interval_us(s.default_hz)
    elif us == -1:
        s.interval_us = 0
    else:                                      # any other negative value is "below 1000 us": 1 ms
        s.interval_us = 1000 if us < 1000 else min(us // 1000, 60000) * 1000
    return MAV_RESULT_ACCEPTED
