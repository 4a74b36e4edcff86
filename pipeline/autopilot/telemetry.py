"""What a simulated autopilot publishes internally: its topics as time series.

A :class:`Telemetry` is the flight-controller side of the link, before any MAVLink stream logic:
the body-rate topic (PX4 ``vehicle_angular_velocity``, rad/s FRD), the rate-setpoint topic
(PX4 ``vehicle_rates_setpoint``, rad/s), the arming state and the land detector's landed flag,
each sampled at its own times. Times are integer microseconds since the flight controller booted
(PX4's ``hrt_absolute_time``, the clock of ULog timestamps); MAVLink's ``time_boot_ms`` is that
divided by 1000. The streams (:mod:`pipeline.autopilot.streams`) decide which samples go out.

The sources (:mod:`pipeline.autopilot.sources`) build it from the simulator, a ULog or a tlog.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Topic:
    """One topic: ``t_us`` (n,) int64 increasing, microseconds since boot; ``values`` (n, k)."""

    t_us: np.ndarray
    values: np.ndarray

    def __post_init__(self):
        t = np.asarray(self.t_us, dtype=np.int64)
        v = np.asarray(self.values, dtype=np.float64)
        if v.ndim == 1:
            v = v[:, None]
        if len(t) != len(v):
            raise ValueError(f"topic has {len(t)} times but {len(v)} rows")
        if len(t) > 1 and np.any(np.diff(t) < 0):
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[order]
        object.__setattr__(self, "t_us", t)
        object.__setattr__(self, "values", v)

    def __len__(self) -> int:
        return len(self.t_us)

    def window(self, start_us: int, end_us: int) -> "Topic":
        """The samples with start_us <= t <= end_us."""
        a, b = np.searchsorted(self.t_us, [start_us, end_us + 1])
        return Topic(self.t_us[a:b], self.values[a:b])

    def latest(self, t_us: int, default=None):
        """The row of the latest sample at or before ``t_us`` (``default`` before the first)."""
        i = int(np.searchsorted(self.t_us, t_us, side="right")) - 1
        return self.values[i] if i >= 0 else default

    def rate_hz(self) -> float:
        """The mean sample rate (Hz) over the topic's span (0 with fewer than 2 samples)."""
        if len(self) < 2 or self.t_us[-1] == self.t_us[0]:
            return 0.0
        return (len(self) - 1) / ((self.t_us[-1] - self.t_us[0]) / 1e6)


@dataclass(frozen=True)
class Truth:
    """What really happened in a simulated flight: ``fault_motor`` (0 healthy, i = PX4 motor i),
    the onset in flight time (s since arming) and in the autopilot's ``time_boot_ms`` (ms), the
    remaining thrust fraction (0 = stopped). Replays of logs have none."""

    fault_motor: int
    onset_s: float | None
    onset_time_boot_ms: int | None
    severity: float | None

    def as_dict(self) -> dict:
        return {"fault_motor": self.fault_motor, "onset_s": self.onset_s,
                "onset_time_boot_ms": self.onset_time_boot_ms, "severity": self.severity}


MAV_TYPE_QUADROTOR = 2
MAV_TYPE_HEXAROTOR = 13
MAV_TYPE_OCTOROTOR = 14
MAV_TYPE_BY_MOTORS = {4: MAV_TYPE_QUADROTOR, 6: MAV_TYPE_HEXAROTOR, 8: MAV_TYPE_OCTOROTOR}
"""MAVLink MAV_TYPE of a multirotor by its motor count (common.xml MAV_TYPE)."""


@dataclass(frozen=True)
class Telemetry:
    """A flight as the autopilot's topics.

    rates: body rates (rad/s, FRD), 3 columns [roll, pitch, yaw]; setpoints: rate setpoints
    (rad/s), 3 columns; attitude: optional Euler angles (rad) [roll, pitch, yaw] at their own times
    (ATTITUDE's roll / pitch / yaw fields; zeros without it); armed / landed: step series, one
    column 1.0 / 0.0, each value holding until the next sample (before the first sample: disarmed
    and landed). ``start_us`` / ``end_us``: the span to serve (us since boot). ``mav_type``:
    HEARTBEAT type; ``source``: a description for the summary; ``truth``: the simulated fault, or
    None for a replayed log; ``origin_us``: time zero of the source's own clock (a sim flight's
    arming, a log's start), the clock of ``--start`` / ``--end`` / ``--reboot-at``.
    """

    rates: Topic
    setpoints: Topic
    armed: Topic
    landed: Topic
    start_us: int
    end_us: int
    mav_type: int
    source: dict
    attitude: Topic | None = None
    truth: Truth | None = None
    origin_us: int = 0
    extra: dict = field(default_factory=dict)

    def is_armed(self, t_us: int) -> bool:
        v = self.armed.latest(t_us)
        return bool(v is not None and v[0] > 0.5)

    def is_landed(self, t_us: int) -> bool:
        v = self.landed.latest(t_us)
        return bool(v is None or v[0] > 0.5)

    def euler(self, t_us: int) -> np.ndarray:
        """Roll, pitch, yaw (rad) at ``t_us`` (zeros without an attitude topic)."""
        if self.attitude is None:
            return np.zeros(3)
        v = self.attitude.latest(t_us)
        return np.zeros(3) if v is None else v
