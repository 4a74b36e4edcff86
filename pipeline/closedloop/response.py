"""The fault-tolerant response in the simulator's loop (its hooks:
:mod:`pipeline.sim.response_hooks`): who tells the controller that a motor has failed, and what the
controller then does.

When a flight's controller is told that motor i has failed (right or wrong, at a time a policy
gives), its allocation drops motor i as PX4's ``CA_FAILURE_MODE`` 1 does
(:func:`pipeline.sim.airframes.failed_motor_allocation`: the motor's effectiveness column removed,
the sequential desaturation giving up yaw first) and its mission switches to a controlled landing:
brake at ``brake_ms2`` (a constant deceleration, as PX4's MPC_ACC_HOR limits it) from the velocity
it had when told, hold the heading, and once stopped descend at ``descent_ms`` to the ground. Nothing else changes: the physics of the failed motor is the fault's, whatever the
controller was told (a wrong motor is removed from the allocation and commanded 0, and the failed
one keeps failing).

Policies (:class:`FlightResponse`, one per flight):

- ``none``: nobody tells the controller (PX4 without ESC telemetry);
- ``oracle``: told the right motor ``delay_s`` after the onset;
- ``hexfdi``: the exported runtime (``hexfdi_runtime.Detector``) streams the flight's logged 50 Hz
  samples as the loop produces them -- the rows the flight table will hold, with the log's noise,
  topic hold and latency made causally (:class:`LogStream`) -- and its latched alarm tells the
  controller the motor it names, from the next rate-loop step on.

Units: s, m (NED), m/s, rad, rad/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hexfdi_runtime import Detector
from pipeline.common.errors import ParamError
from pipeline.sim import quaternion as Q
from pipeline.sim.airframes import Airframe, failed_motor_allocation, failed_motor_redistribution
from pipeline.sim.control import BatchMix, Px4LikeController
from pipeline.sim.response_hooks import BatchStart
from pipeline.sim.scenario import flight_rng
from pipeline.sim.simulator import topic_hold

POLICY_KINDS = ("none", "oracle", "hexfdi")


@dataclass(frozen=True)
class FlightResponse:
    """One flight's policy: ``kind`` in :data:`POLICY_KINDS`; ``delay_s`` the oracle's delay after
    the onset (s); ``motor`` the motor the oracle names (0: the flight's failed motor -- another
    number simulates a wrong one)."""

    kind: str = "none"
    delay_s: float = 0.0
    motor: int = 0

    def __post_init__(self):
        if self.kind not in POLICY_KINDS:
            raise ParamError("policy", f"unknown policy {self.kind!r} (known: {list(POLICY_KINDS)})")
        if self.kind == "oracle" and not (self.delay_s >= 0 and math.isfinite(self.delay_s)):
            raise ParamError("policy", f"an oracle's delay must be a finite number of seconds >= 0, got {self.delay_s}")


@dataclass(frozen=True)
class ClosedLoop:
    """The batch-wide settings: ``descent_ms`` the landing's descent rate (m/s, > 0); ``brake_ms2``
    its horizontal deceleration to a stop first (m/s^2, > 0); ``detector`` the path of
    ``detector.npz`` (needed when a flight has the ``hexfdi`` policy; loaded once per batch, each
    flight streaming its own state)."""

    descent_ms: float
    brake_ms2: float = 3.0
    detector: str | None = None

    def __post_init__(self):
        for name, v in (("descent_ms", self.descent_ms), ("brake_ms2", self.brake_ms2)):
            if not (v > 0 and math.isfinite(v)):
                raise ParamError(f"recovery.{name}", f"must be > 0, got {v}")

    def begin(self, start: BatchStart) -> "BatchResponse":
        """The batch's response state (the simulator's :class:`pipeline.sim.response_hooks.ResponseFactory`)."""
        return BatchResponse.of(start.specs, start.responses, start.airframe, start.controller, self, start.drifts,
                                start.n_log, start.log_hz, start.log_start_fraction, start.keep_samples)


def detector_streams(path: str, n: int) -> list:
    """``n`` independent streams of the exported detector at ``path``: one file load and one forest
    compilation (about 0.2 s) shared by all, each with its own streaming state (LSTM chains, flight
    context, alarm latch), the state a fresh :meth:`Detector.load` would have."""
    det = Detector.load(path)
    return [det.new_stream() for _ in range(n)]


class LogStream:
    """The flight table's rows of a batch's flights, made at each log step as the loop writes its
    log: row i of a flight is its logged rate (plus the log's white noise, stream 3, grown with
    thrust by the vibration exponent) and setpoint, each held as a topic published at the flight's
    topic rate (:func:`pipeline.sim.simulator.topic_hold`) -- the numbers the simulator puts in the
    flight table after the loop, computed from the rows logged so far (every one of them is causal).

    ``noise`` (n_log, B, 3) the log noise of each flight (0 without); ``vib`` (B,) the vibration
    exponents (0: none); ``src_rate`` / ``src_sp`` (n_log, B) the log row each row holds."""

    def __init__(self, specs, drifts, n_log: int, log_hz: float):
        B = len(specs)
        self.noise = np.zeros((n_log, B, 3))
        self.vib = np.zeros(B)
        self.has_noise = np.zeros(B, bool)
        rows = np.arange(n_log)[:, None]
        self.src_rate = np.repeat(rows, B, axis=1)
        self.src_sp = self.src_rate.copy()
        for b, s in enumerate(specs):
            if s.domain.log_noise_rad_s:
                self.has_noise[b] = True
                self.noise[:, b] = flight_rng(s.seed, s.index, 3).normal(0.0, s.domain.log_noise_rad_s, (n_log, 3))
                if drifts[b] is not None and drifts[b].vibration_exponent > 0:
                    self.vib[b] = drifts[b].vibration_exponent
            if s.domain.topic_rate_hz:
                self.src_rate[:, b] = topic_hold(rows, log_hz, s.domain.topic_rate_hz, s.domain.topic_phase[0])[:, 0]
                self.src_sp[:, b] = topic_hold(rows, log_hz, s.domain.topic_rate_hz, s.domain.topic_phase[1])[:, 0]

    def rows(self, i: int, flights: np.ndarray, L: dict, hover_u: float) -> np.ndarray:
        """Row i of the flight table of ``flights`` (batch indices) from the log ``L`` (the loop's
        arrays (n_log, B, ...)): (len(flights), 6) float32, [rates, setpoints] rad/s."""
        sr, ss = self.src_rate[i, flights], self.src_sp[i, flights]
        rate = L["rate"][sr, flights]
        noisy = self.has_noise[flights]
        if noisy.any():
            noise = self.noise[sr, flights]
            vib = self.vib[flights]
            grow = vib > 0
            if grow.any():
                thrust_rel = L["u"][sr, flights].mean(axis=1) / hover_u
                factor = np.where(grow, np.maximum(thrust_rel, 0.0) ** vib, 1.0)
                noise = np.where(grow[:, None], noise * factor[:, None], noise)
            rate = np.where(noisy[:, None], rate + noise, rate)
        out = np.empty((len(flights), 6), np.float32)
        out[:, :3] = rate
        out[:, 3:] = L["rate_sp"][ss, flights]
        return out


@dataclass
class BatchResponse:
    """The response state of a batch's flights in the loop (B flights, views of the first n while
    flights leave the batch). Per flight: ``told_s`` (s, inf: not told) and ``told_motor`` (0: not
    told); for the landing the position ``hold_m`` (B, 3) and heading ``hold_yaw_rad`` where it was
    told; the oracle's planned time ``due_s`` and motor ``due_motor``; the hexfdi streams."""

    af: Airframe
    closed: ClosedLoop
    due_s: np.ndarray
    due_motor: np.ndarray
    streams: list
    hexfdi: np.ndarray
    log: LogStream | None
    mix: BatchMix
    told_s: np.ndarray
    told_motor: np.ndarray
    hold_m: np.ndarray
    hold_v_ms: np.ndarray
    hold_yaw_rad: np.ndarray
    impact_vz_ms: np.ndarray
    alarm_step: np.ndarray
    streamed: list = field(default_factory=list)
    keep_samples: bool = False
    any_told: bool = False

    @classmethod
    def of(cls, specs, responses, af: Airframe, ctrl: Px4LikeController, closed: ClosedLoop, drifts, n_log: int,
           log_hz: float, log_start_fraction: float, keep_samples: bool = False) -> "BatchResponse":
        B = len(specs)
        if len(responses) != B:
            raise ValueError(f"{len(responses)} responses for {B} flights")
        due = np.full(B, np.inf)
        due_motor = np.zeros(B, np.int64)
        for b, (s, r) in enumerate(zip(specs, responses)):
            if r.kind == "oracle" and s.fault_motor > 0:
                due[b] = s.onset_s + r.delay_s
                due_motor[b] = r.motor or s.fault_motor
        hexfdi = [b for b, r in enumerate(responses) if r.kind == "hexfdi"]
        streams: list = [None] * B
        log = None
        if hexfdi:
            if closed.detector is None:
                raise ParamError("recovery.detector", "the hexfdi policy needs the detector file")
            if log_start_fraction > 0:
                raise ParamError("simulate.mission.log_start_fraction",
                                 "must be 0 for flights with the hexfdi policy: the detector on the vehicle streams "
                                 "from arming (a log that starts in flight is a logging artefact)")
            for b, d in zip(hexfdi, detector_streams(closed.detector, len(hexfdi))):
                if d.n_motors != af.n_motors:
                    raise ParamError("recovery.detector", f"{closed.detector} is a {d.n_motors}-motor detector, the "
                                                          f"airframe {af.name} has {af.n_motors} motors")
                streams[b] = d
            log = LogStream(specs, drifts, n_log, log_hz)
        return cls(af=af, closed=closed, due_s=due, due_motor=due_motor, streams=streams,
                   hexfdi=np.array([r.kind == "hexfdi" for r in responses]), log=log,
                   mix=BatchMix(ctrl.mix, B), told_s=np.full(B, np.inf), told_motor=np.zeros(B, np.int64),
                   hold_m=np.zeros((B, 3)), hold_v_ms=np.zeros((B, 2)), hold_yaw_rad=np.zeros(B), impact_vz_ms=np.full(B, np.nan),
                   alarm_step=np.full(B, -1, np.int64), streamed=[[] for _ in range(B)] if keep_samples else [],
                   keep_samples=keep_samples)

    # -- the loop's hooks --------------------------------------------------------------------
    def tell_due(self, t: float, n: int, body) -> None:
        """Tell the oracle flights (of the first n) whose time has come at step time t (s)."""
        due = (self.due_s[:n] <= t + 1e-9) & (self.told_motor[:n] == 0)
        for b in np.flatnonzero(due):
            self._tell(int(b), t, int(self.due_motor[b]), body)

    def _tell(self, b: int, t: float, motor: int, body) -> None:
        """Flight b is told at t that ``motor`` has failed: its allocation drops it, it lands from
        where it is (``body``: the batch's :class:`pipeline.sim.dynamics.BodyState`)."""
        self.told_s[b], self.told_motor[b] = t, motor
        self.hold_m[b] = body.pos[b]
        self.hold_v_ms[b] = body.vel[b, :2]
        self.hold_yaw_rad[b] = float(Q.to_euler(body.q[b:b + 1])[0, 2])
        self.mix.replace(b, failed_motor_allocation(self.af, motor), *failed_motor_redistribution(self.af, motor))
        self.any_told = True

    def setpoints(self, t: float, n: int, pos_sp, vel_ff, yaw_sp, yawrate_ff):
        """The told flights' landing setpoints in place of their mission's (copies; the others unchanged)."""
        if not self.any_told:
            return pos_sp, vel_ff, yaw_sp, yawrate_ff
        told = self.told_motor[:n] > 0
        if not told.any():
            return pos_sp, vel_ff, yaw_sp, yawrate_ff
        a = self.closed.brake_ms2
        since = np.where(told, t - self.told_s[:n], 0.0)
        v0 = self.hold_v_ms[:n]
        speed = np.hypot(v0[:, 0], v0[:, 1])
        t_stop = speed / a                                                       # s to a stop at a
        sb = np.minimum(since, t_stop)
        decel = a * v0 / np.maximum(speed, 1e-9)[:, None]                       # (n, 2) m/s^2 against v0
        land = np.empty((n, 3))
        land[:, :2] = self.hold_m[:n, :2] + v0 * sb[:, None] - 0.5 * decel * (sb * sb)[:, None]
        z = np.minimum(self.hold_m[:n, 2] + self.closed.descent_ms * np.maximum(since - t_stop, 0.0), 0.5)
        land[:, 2] = z                                                           # to 0.5 m below the ground
        land_v = np.zeros((n, 3))
        land_v[:, :2] = v0 - decel * sb[:, None]
        land_v[:, 2] = np.where((z < 0.5) & (since >= t_stop), self.closed.descent_ms, 0.0)
        m = told[:, None]
        return (np.where(m, land, pos_sp), np.where(m, land_v, vel_ff), np.where(told, self.hold_yaw_rad[:n], yaw_sp),
                np.where(told, 0.0, yawrate_ff))

    def told_mask(self, n: int) -> np.ndarray | None:
        """(n,) the told flights, None when none is."""
        if not self.any_told:
            return None
        told = self.told_motor[:n] > 0
        return told if told.any() else None

    def mix_t(self, n: int) -> BatchMix | None:
        """The first n flights' matrices for the allocation, None while no flight has been told."""
        return self.mix.keep_first(n) if self.any_told else None

    def stream(self, i: int, t: float, n: int, L: dict, hover_u: float, impact_t: np.ndarray, end_s: np.ndarray,
               body) -> None:
        """Log row i (time t): feed each hexfdi flight still flying (of the first n) its new row; a
        latched alarm tells its controller the motor it names."""
        if self.log is None:
            return
        live = [b for b in range(n) if self.hexfdi[b] and not np.isfinite(impact_t[b]) and t <= end_s[b] + 1e-9]
        if not live:
            return
        flights = np.asarray(live)
        rows = self.log.rows(i, flights, L, hover_u)
        for b, row in zip(live, rows.tolist()):
            if self.keep_samples:
                self.streamed[b].append(row)
            if self.streams[b] is None:
                continue
            if not math.isfinite(sum(row)):    # a tumbling flight's state overflowed: nothing more to tell
                self.streams[b] = None
                continue
            v = self.streams[b].update(row)
            if v.alarm and self.told_motor[b] == 0:
                self.alarm_step[b] = v.alarm_step
                self._tell(b, t, int(v.alarm_motor), body)

    def record_impacts(self, new_impact: np.ndarray, vz: np.ndarray, n: int) -> None:
        """The vertical speed (m/s, down > 0) of the flights that touched the ground in this sub-step."""
        if new_impact.any():
            self.impact_vz_ms[:n][new_impact] = vz[new_impact]

    def result(self, b: int) -> dict:
        """Flight b's response record (for :attr:`FlightResult.response`)."""
        out = {"told_s": float(self.told_s[b]), "told_motor": int(self.told_motor[b]),
               "impact_vz_ms": float(self.impact_vz_ms[b]),
               "alarm_step": int(self.alarm_step[b])}
        if self.keep_samples:
            out["streamed"] = np.asarray(self.streamed[b], np.float32).reshape(-1, 6)
        return out
