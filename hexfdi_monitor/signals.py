"""The detector's six inputs from MAVLink messages, on the 50 Hz grid by zero-order hold.

Each input stream keeps the latest value it received and when (the monitor's clock, s: the host
clock, as the ULog reader uses the log's one clock). A grid sample at time t takes every stream's
latest value received at or before t -- the ULog reader's rule (``pipeline/sources/ulog.py``
``resample_zoh``), with receipt on the host clock in place of the log's timestamps. The sample is
usable only when every stream has a value, none is older than ``max_age_s``, every value is
finite and within ``max_rate_rad_s`` (the validation suite's rate limit), and every stream's
measured rate is known and at least ``min_rate_hz``; otherwise the
sample says why not (:attr:`Sample.reason`) and the monitor does not feed it to the detector.

Where the six come from:

- PX4: ``ATTITUDE`` rollspeed, pitchspeed, yawspeed (``vehicle_angular_velocity``, FRD, rad/s)
  and ``ATTITUDE_TARGET`` body_roll_rate, body_pitch_rate, body_yaw_rate
  (``vehicle_rates_setpoint``, rad/s); a type_mask bit 0/1/2 set means that axis is not given.
- ArduPilot Copter: ``ATTITUDE`` for the rates and ``PID_TUNING`` (one message per axis: 1 roll,
  2 pitch, 3 yaw; ``desired`` the rate target, rad/s) for the setpoints, each axis its own stream.

numpy-free and pymavlink-free: messages are read by their field names, so any object with
pymavlink's attributes works.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

ATTITUDE_FIELDS = ("rollspeed", "pitchspeed", "yawspeed")
TARGET_FIELDS = ("body_roll_rate", "body_pitch_rate", "body_yaw_rate")
PID_AXES = {1: "roll", 2: "pitch", 3: "yaw"}       # PID_TUNING.axis (PID_TUNING_AXIS): the detector's three


class Stream:
    """One input stream: its latest value (a tuple of floats), when it came (s) and the receipt
    times of the last ``window_s`` for its rate."""

    __slots__ = ("name", "fields", "window_s", "value", "t_receipt", "fc_time_ms", "times", "since")

    def __init__(self, name: str, fields: tuple[str, ...], window_s: float):
        self.name = name
        self.fields = fields
        self.window_s = window_s
        self.reset(-math.inf)

    def reset(self, t: float) -> None:
        """Forget the value and start measuring the rate again at ``t`` (s)."""
        self.value: tuple[float, ...] | None = None
        self.t_receipt = -math.inf
        self.fc_time_ms = -1
        self.times: deque[float] = deque()
        self.since = t

    def push(self, t: float, value: tuple[float, ...], fc_time_ms: int = -1) -> None:
        self.value = value
        self.t_receipt = t
        self.fc_time_ms = fc_time_ms
        self.times.append(t)
        self._trim(t)

    def _trim(self, t: float) -> None:
        while self.times and self.times[0] <= t - self.window_s:
            self.times.popleft()

    def age_s(self, t: float) -> float:
        return t - self.t_receipt

    def rate_hz(self, t: float) -> float | None:
        """Messages per second over the last ``window_s`` before ``t``; None until the stream has
        been measured for a whole window."""
        if t - self.since < self.window_s:
            return None
        self._trim(t)
        return len(self.times) / self.window_s


@dataclass(slots=True)
class Sample:
    """One 50 Hz grid sample: ``values`` the six inputs (rad/s, the detector's channel order; NaN
    where missing), ``usable`` and, when not, ``reason``; ``rates_receipt`` when the rates in it
    came (s), ``rates_age_s`` / ``setpoints_age_s`` their ages at the grid time,
    ``fc_time_ms`` the autopilot's time_boot_ms of the rates (-1 unknown); ``problem`` the kind of
    the first problem and its stream (``stale ATTITUDE``; "" when usable), for warnings that
    should not repeat while the same problem lasts."""

    t: float
    values: list[float]
    usable: bool
    reason: str
    problem: str
    rates_receipt: float
    rates_age_s: float
    setpoints_age_s: float
    fc_time_ms: int


class InputSampler:
    """The six inputs of one link: feed messages with :meth:`on_message`, take grid samples with
    :meth:`sample`. ``flavour`` px4 (ATTITUDE_TARGET setpoints) or ardupilot (PID_TUNING)."""

    def __init__(self, flavour: str, max_age_s: float, min_rate_hz: float, rate_window_s: float,
                 max_rate_rad_s: float = math.inf):
        if flavour not in ("px4", "ardupilot"):
            raise ValueError(f"flavour must be px4 or ardupilot, got {flavour!r}")
        self.flavour = flavour
        self.max_age_s = max_age_s
        self.min_rate_hz = min_rate_hz
        self.max_rate_rad_s = max_rate_rad_s
        self.rates = Stream("ATTITUDE", ATTITUDE_FIELDS, rate_window_s)
        if flavour == "px4":
            self.setpoints = [Stream("ATTITUDE_TARGET", TARGET_FIELDS, rate_window_s)]
        else:
            self.setpoints = [Stream(f"PID_TUNING {a}", ("desired",), rate_window_s) for a in PID_AXES.values()]
        self.streams = [self.rates, *self.setpoints]

    def reset(self, t: float) -> None:
        for s in self.streams:
            s.reset(t)

    def on_message(self, t: float, msg) -> bool:
        """Take in one message received at ``t`` (s); True when it was one of the inputs."""
        kind = msg.get_type()
        if kind == "ATTITUDE":
            self.rates.push(t, tuple(float(getattr(msg, f)) for f in ATTITUDE_FIELDS), int(msg.time_boot_ms))
            return True
        if kind == "ATTITUDE_TARGET" and self.flavour == "px4":
            mask = int(msg.type_mask)
            self.setpoints[0].push(t, tuple(math.nan if mask & (1 << i) else float(getattr(msg, f))
                                            for i, f in enumerate(TARGET_FIELDS)))
            return True
        if kind == "PID_TUNING" and self.flavour == "ardupilot":
            axis = int(msg.axis)
            if axis in PID_AXES:
                self.setpoints[axis - 1].push(t, (float(msg.desired),))
                return True
        return False

    def sample(self, t: float) -> Sample:
        """The grid sample at ``t`` (s) from the values received at or before it."""
        values: list[float] = []
        reason = problem = ""
        for s in self.streams:
            values.extend(s.value if s.value is not None else [math.nan] * len(s.fields))
            if not reason:
                reason, kind = self._problem(s, t)
                problem = f"{kind} {s.name}" if reason else ""
        sp_age = max(s.age_s(t) for s in self.setpoints)
        return Sample(t, values, not reason, reason, problem, self.rates.t_receipt, self.rates.age_s(t), sp_age,
                      self.rates.fc_time_ms)

    def _problem(self, s: Stream, t: float) -> tuple[str, str]:
        """(what is wrong with stream ``s`` at ``t``, its kind), ("", "") when nothing."""
        if s.value is None:
            return f"no {s.name} yet", "missing"
        age = s.age_s(t)
        if age > self.max_age_s:
            return f"{s.name} is {age:.2f} s old (stale beyond {self.max_age_s:g} s)", "stale"
        if not all(math.isfinite(v) for v in s.value):
            bad = [f for f, v in zip(s.fields, s.value) if not math.isfinite(v)]
            return f"{s.name} {', '.join(bad)} not given or not finite", "not-finite"
        if any(abs(v) > self.max_rate_rad_s for v in s.value):
            big = max(s.value, key=abs)
            return f"{s.name} holds {big:.3g} rad/s, beyond {self.max_rate_rad_s:g} rad/s", "out-of-range"
        rate = s.rate_hz(t)
        if rate is None:
            return f"measuring the {s.name} rate ({max(t - s.since, 0.0):.1f} of {s.window_s:g} s)", "measuring"
        if rate < self.min_rate_hz:
            return f"{s.name} arrives at {rate:.1f} Hz, below {self.min_rate_hz:g} Hz", "slow"
        return "", ""

    def stream_rates(self, t: float) -> dict[str, float | None]:
        """Each stream's measured rate (Hz; None while still measuring)."""
        return {s.name: s.rate_hz(t) for s in self.streams}
