"""The simulated autopilot: serve a :class:`~pipeline.autopilot.telemetry.Telemetry` on a MAVLink
link in (scaled) real time, answer the peer's commands, and account for all of it.

``Autopilot(config).run(stop_event)`` is the whole process (the CLI and ``python -m
pipeline.autopilot`` call it; tests run it in a thread). The flight is fixed before it is served
(the simulator is batch-vectorised, logs are recordings): commands are answered and logged, never
fed back into the flight.

Time: the source's topics are in us since boot; one wall second serves ``speed`` of them.
``time_boot_ms`` is the topic sample's time since the (last) boot. ``reboot_at_s`` (in the
source's clock: a sim flight's s since arming, a log's s since its start) silences the link for
``reboot_silence_s``; the flight controller's clock restarted at the reboot, so the first messages
after it carry ``time_boot_ms`` of about the silence, every SET_MESSAGE_INTERVAL is forgotten
(the mode's defaults again), packet sequence numbers start at 0, and commands sent during the
silence are lost (logged as dropped).
"""

from __future__ import annotations

import json
import math
import os
import select
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from pipeline.autopilot import endpoint as E
from pipeline.autopilot import streams as S
from pipeline.autopilot.sources import SimFlight, telemetry_from_source
from pipeline.autopilot.telemetry import Telemetry
from pipeline.common.errors import HexfdiError

DEFAULT_CONNECT = "udpout:127.0.0.1:14540"
"""PX4 SITL's onboard (offboard API) port; the monitor listens there with ``udpin``."""
TICK_GRID_HZ = 50.0
"""Besides every topic sample, the link is serviced on a grid at this rate (Hz, sim time), so that
HEARTBEAT and commands go on through gaps in a log's topics."""
GARBAGE_START_S = 1.0
"""No garbage in the first second (s, sim time): the peer's first packet is a clean HEARTBEAT."""


@dataclass(frozen=True)
class AutopilotConfig:
    """Everything the simulated autopilot does (the CLI options, one for one).

    source: ``sim``, ``ulog:FILE`` or ``tlog:FILE``; flight: what ``sim`` flies; connect: a pymavlink
    connection string; flavour: ``px4`` or ``ardupilot``; mode: PX4's MAVLink mode (default
    rates); speed: sim seconds per wall second; start_s / end_s: the served part (source clock, s);
    ignore_511: SET_MESSAGE_INTERVAL gets no answer and changes nothing; command_ack: how LAND /
    RTL / FLIGHTTERMINATION are answered (accepted, denied, none); reboot_at_s / reboot_silence_s:
    a flight-controller reboot and how long it is silent (s, sim time); garbage_rate_hz: garbage
    packets per sim second (0: none); target_time_zero: ATTITUDE_TARGET.time_boot_ms 0 (PX4 in
    Acro, no attitude setpoint ever published); extra1_hz / ext_stat_hz / pid_mask: ArduPilot's
    SRx_EXTRA1, SRx_EXTRA3-free SRx_EXT_STAT and GCS_PID_MASK; summary_path: where the JSON summary
    goes (written at the start, with the truth, and at the end)."""

    source: str = "sim"
    flight: SimFlight = field(default_factory=SimFlight)
    connect: str = DEFAULT_CONNECT
    flavour: str = "px4"
    mode: str = "onboard"
    speed: float = 1.0
    start_s: float | None = None
    end_s: float | None = None
    ignore_511: bool = False
    command_ack: str = "accepted"
    reboot_at_s: float | None = None
    reboot_silence_s: float = 2.0
    garbage_rate_hz: float = 0.0
    garbage_seed: int = 0
    target_time_zero: bool = False
    extra1_hz: float = S.ARDUPILOT_EXTRA1_HZ
    ext_stat_hz: float = S.ARDUPILOT_EXT_STAT_HZ
    pid_mask: int = S.ARDUPILOT_PID_MASK
    summary_path: str | None = None

    def check(self) -> None:
        """Raise ValueError naming the first bad option."""
        numbers = {"speed": self.speed, "start_s": self.start_s, "end_s": self.end_s, "reboot_at_s": self.reboot_at_s,
                   "reboot_silence_s": self.reboot_silence_s, "garbage_rate_hz": self.garbage_rate_hz,
                   "extra1_hz": self.extra1_hz, "ext_stat_hz": self.ext_stat_hz,
                   "flight.onset_s": self.flight.onset_s, "flight.severity": self.flight.severity,
                   "flight.duration_s": self.flight.duration_s}
        for name, value in numbers.items():
            if value is not None and not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value}")
        if self.flavour not in ("px4", "ardupilot"):
            raise ValueError(f"flavour must be px4 or ardupilot, got {self.flavour!r}")
        if self.mode not in S.MODES:
            raise ValueError(f"mode must be one of {', '.join(S.MODES)}, got {self.mode!r}")
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ValueError(f"speed must be > 0, got {self.speed}")
        if self.command_ack not in E.ACK_CHOICES:
            raise ValueError(f"command_ack must be one of {', '.join(E.ACK_CHOICES)}, got {self.command_ack!r}")
        if self.reboot_silence_s < 0 or self.garbage_rate_hz < 0:
            raise ValueError("reboot_silence_s and garbage_rate_hz must be >= 0")
        if self.extra1_hz < 0 or self.ext_stat_hz < 0:
            raise ValueError("extra1_hz and ext_stat_hz must be >= 0")
        if not 0 <= self.pid_mask <= 7:
            raise ValueError(f"pid_mask must be 0..7 (bit 0 roll, 1 pitch, 2 yaw), got {self.pid_mask}")
        if self.garbage_seed < 0:
            raise ValueError(f"garbage_seed must be >= 0, got {self.garbage_seed}")
        E.check_connect(self.connect)


class _Tally:
    """Messages sent in one boot: count and first / last send time (us, source clock) by name."""

    def __init__(self, boot: int, start_us: int):
        self.boot, self.start_us, self.end_us = boot, start_us, start_us
        self.first: dict[str, int] = {}
        self.last: dict[str, int] = {}
        self.count: dict[str, int] = {}

    def add(self, name: str, t_us: int) -> None:
        self.first.setdefault(name, t_us)
        self.last[name] = t_us
        self.count[name] = self.count.get(name, 0) + 1
        self.end_us = max(self.end_us, t_us)

    def as_dict(self, origin_us: int) -> dict:
        sent = {}
        for name, n in sorted(self.count.items()):
            span = (self.last[name] - self.first[name]) / 1e6
            sent[name] = {"count": n, "rate_hz": round((n - 1) / span, 3) if n > 1 and span > 0 else None}
        return {"boot": self.boot, "start_s": round((self.start_us - origin_us) / 1e6, 6),
                "end_s": round((self.end_us - origin_us) / 1e6, 6), "sent": sent}


class Autopilot:
    """A simulated PX4 / ArduPilot flight controller on a MAVLink link.

    ``Autopilot(config)`` then ``run(stop_event)`` (blocks until the flight is served or the event
    is set; safe to run in a thread), or ``start()`` / ``stop()`` (a daemon thread). ``prepare()`` computes the flight first (``run`` does it when
    needed), so ``truth`` is known before anything is sent. ``started`` is set when the first
    message has gone out, ``finished`` when ``run`` returns; ``summary()`` is the JSON summary at
    any time (thread-safe). ``telemetry`` may be given instead of computed from ``config.source``.
    """

    def __init__(self, config: AutopilotConfig = AutopilotConfig(), telemetry: Telemetry | None = None):
        config.check()
        self.config = config
        self.telemetry = telemetry
        self.started = threading.Event()
        self.finished = threading.Event()
        self._lock = threading.Lock()
        self._who = E.Identity(config.flavour)
        self._streams = self._new_streams()
        self._tallies: list[_Tally] = []
        self._commands: list[dict] = []
        self._statustexts: list[dict] = []
        self._reboots: list[dict] = []
        self._garbage: E.Garbage | None = None
        self._status = "new"
        self._error: str | None = None
        self._boot_us = 0            # source time (us) at which the flight controller last booted
        self._silent_until: int | None = None
        self._t_now = 0
        self._wall0 = 0.0

    # ------------------------------------------------------------------ public

    def prepare(self) -> Telemetry:
        """The telemetry to serve (computed once)."""
        if self.telemetry is None:
            c = self.config
            self.telemetry = telemetry_from_source(c.source, c.flight, c.start_s, c.end_s)
        return self.telemetry

    @property
    def truth(self) -> dict | None:
        """The simulated fault (``fault_motor``, ``onset_s``, ``onset_time_boot_ms``, ``severity``),
        None for a replayed log; needs :meth:`prepare`."""
        tel = self.prepare()
        return tel.truth.as_dict() if tel.truth is not None else None

    def summary(self) -> dict:
        """What has been sent and received so far (see docs/autopilot.md)."""
        tel = self.telemetry
        origin = tel.origin_us if tel is not None else 0
        with self._lock:
            boots = [t.as_dict(origin) for t in self._tallies]
            total: dict[str, dict] = {}
            for t in self._tallies:
                for name, n in t.count.items():
                    total.setdefault(name, {"count": 0})["count"] += n
            for name, d in total.items():
                rates = [b["sent"][name]["rate_hz"] for b in boots if name in b["sent"]]
                d["rate_hz"] = rates[-1] if rates else None
            c = self.config
            return {
                "status": self._status, "error": self._error,
                "source": tel.source if tel is not None else {"kind": c.source},
                "truth": tel.truth.as_dict() if tel is not None and tel.truth is not None else None,
                "served": None if tel is None else {
                    "start_s": round((tel.start_us - origin) / 1e6, 6), "end_s": round((tel.end_us - origin) / 1e6, 6),
                    "start_time_boot_ms": tel.start_us // 1000, "end_time_boot_ms": tel.end_us // 1000},
                "options": {k: v for k, v in asdict(c).items() if k not in ("flight", "summary_path")}
                | {"flight": asdict(c.flight) | {"simulate": None, "airframes": None}},
                "identity": asdict(self._who),
                "sent": total, "boots": boots, "commands": list(self._commands), "statustexts": list(self._statustexts),
                "reboots": list(self._reboots),
                "garbage": dict(self._garbage.counts) if self._garbage is not None else {},
            }

    def write_summary(self, path: str | os.PathLike | None = None) -> None:
        """Write :meth:`summary` as JSON (atomically) to ``path`` (default ``config.summary_path``)."""
        path = path or self.config.summary_path
        if not path:
            return
        p = Path(path)
        tmp = p.with_name(p.name + ".tmp")
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps(self.summary(), indent=2, default=_jsonable) + "\n")
            os.replace(tmp, p)
        except OSError as exc:
            raise HexfdiError(f"summary {p}: cannot write it: {exc.strerror or exc}") from None

    def start(self) -> threading.Thread:
        """:meth:`run` in a daemon thread (after :meth:`prepare` here, so ``truth`` is known and a
        bad source raises in the caller); :meth:`stop` ends it."""
        self.prepare()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run_quietly, args=(self._stop,), daemon=True,
                                        name="hexfdi-autopilot")
        self._thread.start()
        return self._thread

    def stop(self, timeout_s: float = 10.0) -> dict:
        """End a :meth:`start` ed run and wait for it (at most ``timeout_s``); the summary."""
        stop, thread = getattr(self, "_stop", None), getattr(self, "_thread", None)
        if stop is not None:
            stop.set()
        if thread is not None:
            thread.join(timeout_s)
            if thread.is_alive():
                raise TimeoutError(f"the autopilot did not stop within {timeout_s} s")
        return self.summary()

    def _run_quietly(self, stop: threading.Event) -> None:
        try:
            self.run(stop)
        except Exception:       # the summary has the error (status "failed")
            pass

    def run(self, stop_event: threading.Event | None = None) -> dict:
        """Serve the flight; returns :meth:`summary`. ``stop_event`` ends it early (status "stopped")."""
        stop = stop_event or threading.Event()
        link = None
        try:
            tel = self.prepare()
            self._status = "running"
            self._tallies.append(_Tally(0, tel.start_us))
            self.write_summary()
            try:
                link = E.Link(self.config.connect, self._who)
            except ConnectionError as exc:
                raise HexfdiError(str(exc)) from None
            if self.config.garbage_rate_hz > 0:
                self._garbage = E.Garbage(link, self.config.garbage_seed)
            self._serve(tel, link, stop)
            self._status = "stopped" if stop.is_set() else "finished"
        except BaseException as exc:
            self._status, self._error = "failed", f"{type(exc).__name__}: {exc}"
            raise
        finally:
            if link is not None:
                link.close()
            try:
                self.write_summary()
            finally:
                self.finished.set()
        return self.summary()

    # ------------------------------------------------------------------ serving

    def _new_streams(self) -> dict[int, S.Stream]:
        c = self.config
        if c.flavour == "px4":
            return S.px4_streams(c.mode)
        return S.ardupilot_streams(c.extra1_hz, c.ext_stat_hz, c.pid_mask)

    def _ticks(self, tel: Telemetry) -> np.ndarray:
        a, b = tel.start_us, tel.end_us
        grid = np.arange(a, b + 1, int(round(1e6 / TICK_GRID_HZ)), dtype=np.int64)
        parts = [grid, tel.rates.window(a, b).t_us, tel.setpoints.window(a, b).t_us]
        return np.unique(np.concatenate(parts))

    def _sim_now(self, tel: Telemetry) -> int:
        """The source time (us) that corresponds to now on the wall clock."""
        t = tel.start_us + int((time.monotonic() - self._wall0) * self.config.speed * 1e6)
        return min(max(t, tel.start_us), tel.end_us)

    def _serve(self, tel: Telemetry, link: E.Link, stop: threading.Event) -> None:
        c = self.config
        reboot_us = None if c.reboot_at_s is None else tel.origin_us + int(round(c.reboot_at_s * 1e6))
        garbage_every = int(round(1e6 / c.garbage_rate_hz)) if c.garbage_rate_hz > 0 else 0
        next_garbage = tel.start_us + int(GARBAGE_START_S * 1e6)
        fd = link.fileno()
        self._wall0 = time.monotonic()
        for t in self._ticks(tel):
            t = int(t)
            due = self._wall0 + (t - tel.start_us) / 1e6 / c.speed
            while not stop.is_set():
                wait = due - time.monotonic()
                if wait <= 0:
                    break
                readable, _, _ = select.select([fd], [], [], min(wait, 0.05))
                if readable:
                    self._handle_incoming(tel, link)
            if stop.is_set():
                return
            self._handle_incoming(tel, link)
            self._t_now = t
            if reboot_us is not None and t >= reboot_us:
                self._reboot(reboot_us, reboot_us + int(round(c.reboot_silence_s * 1e6)), tel)
                reboot_us = None
            if self._silent_until is not None:
                if t < self._silent_until:
                    continue
                self._silent_until = None
                link.reset_sequence()
            self._send_due(tel, link, t)
            if garbage_every and t >= next_garbage:
                self._garbage.emit(self._time_boot_ms(t))
                next_garbage += garbage_every

    def _reboot(self, at_us: int, until_us: int, tel: Telemetry) -> None:
        with self._lock:
            self._boot_us, self._silent_until = at_us, until_us
            for s in self._streams.values():
                s.reset()
            self._tallies.append(_Tally(len(self._tallies), until_us))
            self._reboots.append({"at_s": round((at_us - tel.origin_us) / 1e6, 6),
                                  "silent_until_s": round((until_us - tel.origin_us) / 1e6, 6)})

    def _time_boot_ms(self, t_us: int) -> int:
        return max(int((t_us - self._boot_us) // 1000), 0)

    def _send_due(self, tel: Telemetry, link: E.Link, t: int) -> None:
        i_r = int(np.searchsorted(tel.rates.t_us, t, side="right")) - 1
        i_s = int(np.searchsorted(tel.setpoints.t_us, t, side="right")) - 1
        for s in list(self._streams.values()):
            newest = i_r if s.topic == "rates" else i_s if s.topic == "setpoints" else 0
            if not s.due(t, newest):
                continue
            for msg in self._messages(s.msg_id, tel, link, t, i_r, i_s):
                link.send(msg)
                with self._lock:
                    self._tallies[-1].add(msg.get_type(), t)
                self.started.set()

    def _messages(self, msg_id: int, tel: Telemetry, link: E.Link, t: int, i_r: int, i_s: int) -> list:
        mav = link.dialect
        if msg_id == S.MSG_HEARTBEAT:
            hb = E.heartbeat_fields(self._who, tel.mav_type, tel.is_armed(t), tel.is_landed(t))
            return [mav.MAVLink_heartbeat_message(**hb)]
        if msg_id == S.MSG_EXTENDED_SYS_STATE:
            landed = E.MAV_LANDED_STATE_ON_GROUND if tel.is_landed(t) else E.MAV_LANDED_STATE_IN_AIR
            return [mav.MAVLink_extended_sys_state_message(E.MAV_VTOL_STATE_UNDEFINED, landed)]
        if msg_id == S.MSG_ATTITUDE:
            ts = int(tel.rates.t_us[i_r])
            r = tel.rates.values[i_r]
            e = tel.euler(ts)
            return [mav.MAVLink_attitude_message(self._time_boot_ms(ts), float(e[0]), float(e[1]), float(e[2]),
                                                 float(r[0]), float(r[1]), float(r[2]))]
        sp = tel.setpoints.values[i_s]
        if msg_id == S.MSG_ATTITUDE_TARGET:
            tb = 0 if self.config.target_time_zero else self._time_boot_ms(int(tel.setpoints.t_us[i_s]))
            return [mav.MAVLink_attitude_target_message(tb, 0, [1.0, 0.0, 0.0, 0.0], float(sp[0]), float(sp[1]),
                                                        float(sp[2]), 0.0)]
        if msg_id == S.MSG_PID_TUNING:
            r = tel.rates.values[i_r] if i_r >= 0 else np.zeros(3)
            return [mav.MAVLink_pid_tuning_message(axis, float(sp[axis - 1]), float(r[axis - 1]), 0.0, 0.0, 0.0, 0.0)
                    for axis in (1, 2, 3) if self.config.pid_mask & (1 << (axis - 1))]
        return []

    # ------------------------------------------------------------------ commands

    def _handle_incoming(self, tel: Telemetry, link: E.Link) -> None:
        for m in link.receive():
            kind = m.get_type()
            if kind == "STATUSTEXT":              # what a ground station would show: kept in the summary
                with self._lock:
                    self._statustexts.append({"severity": int(m.severity), "text": m.text,
                                              "from": [m.get_srcSystem(), m.get_srcComponent()],
                                              "flight_s": round((max(self._sim_now(tel), self._t_now)
                                                                 - tel.origin_us) / 1e6, 6)})
                continue
            if kind not in ("COMMAND_LONG", "COMMAND_INT"):
                continue
            if kind == "COMMAND_LONG":
                params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
            else:
                params = (m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)
            t = max(self._sim_now(tel), self._t_now)
            entry = {"kind": kind, "command": int(m.command), "name": E.COMMAND_NAMES.get(int(m.command), ""),
                     "params": [float(p) for p in params], "from": [m.get_srcSystem(), m.get_srcComponent()],
                     "target": [int(m.target_system), int(m.target_component)],
                     "flight_s": round((t - tel.origin_us) / 1e6, 6),
                     "wall_s": round(time.monotonic() - self._wall0, 6)}
            if self._silent_until is not None and t < self._silent_until:
                entry.update(time_boot_ms=None, result=None, result_name=None, note="rebooting: lost")
            else:
                with self._lock:
                    result, note = E.command_result(self._who, int(m.command), params, int(m.target_system),
                                                    int(m.target_component), self._streams, self.config.ignore_511,
                                                    self.config.command_ack)
                entry.update(time_boot_ms=self._time_boot_ms(t), result=result,
                             result_name=E.RESULT_NAMES.get(result) if result is not None else None, note=note)
            with self._lock:                      # logged before it is answered: a peer that has the ACK
                self._commands.append(entry)      # finds its command in the summary
            if entry["result"] is None:
                continue
            msg_id = int(round(params[0])) if math.isfinite(params[0]) else -1
            if (self._who.flavour == "ardupilot" and int(m.command) == E.MAV_CMD_SET_MESSAGE_INTERVAL
                    and msg_id not in self._streams):
                link.send(link.dialect.MAVLink_statustext_message(
                    6, f"No ap_message for mavlink id ({msg_id})".encode()))      # MAV_SEVERITY_INFO
            if int(m.command) == E.MAV_CMD_GET_MESSAGE_INTERVAL:
                s = self._streams.get(int(round(params[0])))
                interval = -1 if s is None or s.interval_us <= 0 else s.interval_us
                link.send(link.dialect.MAVLink_message_interval_message(int(round(params[0])), interval))
            with self._lock:
                self._tallies[-1].add("COMMAND_ACK", t)
            link.send(link.dialect.MAVLink_command_ack_message(
                int(m.command), entry["result"], 0, 0, m.get_srcSystem(), m.get_srcComponent()))


def _jsonable(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
