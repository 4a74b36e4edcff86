"""The monitor's settings: their defaults (:data:`DEFAULT_MONITOR`, the one definition; params.yaml's
``monitor`` block repeats them and a test keeps the two equal), their checks, and the actions.

Every time is in seconds of the monitor's clock (the host's monotonic clock times ``clock_speed``),
every rate in Hz.
"""

from __future__ import annotations

import math

ACTIONS = ("none", "statustext", "land", "rtl", "terminate")
AUTOPILOTS = ("auto", "px4", "ardupilot")

DEFAULT_MONITOR = {
    "autopilot": "auto",          # px4 | ardupilot | auto (from the autopilot's HEARTBEAT)
    "action": "statustext",       # on alarm: none | statustext | land | rtl | terminate (+ STATUSTEXT)
    "max_age_s": 0.2,             # an input older than this is stale (ingest.ulog.max_gap_s, the ULog reader's rule)
    "min_rate_hz": 20.0,          # a stream slower than this is not used (the training range's slowest topics:
                                  # simulate.domain.topic_rate_hz starts at 20 Hz)
    "rate_window_s": 2.0,         # a stream's rate is measured over this much of the latest time
    "max_rate_rad_s": 35.0,       # a larger input is a glitch, not used (validate.rate_limit_rad_s: a gyro's range)
    "heartbeat_timeout_s": 3.0,   # no autopilot HEARTBEAT for this long: the link is lost (MAVLink's 1 Hz x 3)
    "heartbeat_hz": 1.0,          # the monitor's own HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER)
    "request_retry_s": 1.0,       # a stream still below 50 Hz this long after a whole rate window after asking:
    "request_attempts": 3,        # ask again, at most this many times per link (then warn that it is not honoured)
    "command_timeout_s": 1.0,     # no COMMAND_ACK for the action this long: resend (confirmation + 1),
    "command_attempts": 3,        # at most this many sends (MAVLink's command protocol)
    "reboot_jump_s": 1.0,         # the autopilot's time_boot_ms going back by more than this: it rebooted
    "clock_speed": 1.0,           # 1 on a vehicle; N when the autopilot replays N times faster than real time
}


class MonitorSettingsError(ValueError):
    """A bad monitor setting: the message names the key and what it must be."""


def check_settings(override: dict | None = None) -> dict:
    """:data:`DEFAULT_MONITOR` under ``override`` (a partial or whole ``monitor`` block), checked;
    :class:`MonitorSettingsError` naming the key for an unknown key or a bad value."""
    out = dict(DEFAULT_MONITOR)
    override = dict(override or {})
    unknown = sorted(set(override) - set(DEFAULT_MONITOR))
    if unknown:
        raise MonitorSettingsError(f"monitor: unknown keys {unknown}; known: {sorted(DEFAULT_MONITOR)}")
    out.update(override)
    if out["autopilot"] not in AUTOPILOTS:
        raise MonitorSettingsError(f"monitor.autopilot must be one of {AUTOPILOTS}, got {out['autopilot']!r}")
    if out["action"] not in ACTIONS:
        raise MonitorSettingsError(f"monitor.action must be one of {ACTIONS}, got {out['action']!r}")
    for key in ("max_age_s", "min_rate_hz", "rate_window_s", "max_rate_rad_s", "heartbeat_timeout_s", "heartbeat_hz",
                "request_retry_s", "command_timeout_s", "reboot_jump_s", "clock_speed"):
        v = out[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise MonitorSettingsError(f"monitor.{key} must be a positive number, got {v!r}")
        out[key] = float(v)
    for key in ("request_attempts", "command_attempts"):
        v = out[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise MonitorSettingsError(f"monitor.{key} must be a whole number >= 1, got {v!r}")
    if out["max_age_s"] < 0.02:
        raise MonitorSettingsError(f"monitor.max_age_s must be at least one 50 Hz step (0.02 s), got {out['max_age_s']!r}")
    return out
