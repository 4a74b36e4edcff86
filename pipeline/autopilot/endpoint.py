"""The MAVLink side of the simulated autopilot: the link, what goes out, how commands are answered,
and the garbage a robust peer must survive.

:class:`Link` speaks MAVLink 2 (pymavlink's ``ardupilotmega`` dialect, a superset of ``common``)
over any pymavlink connection string; ``udpout:HOST:PORT`` sends to a peer that may not be there
yet (UDP: nothing is lost but the datagrams, and pymavlink drops the "connection refused" a closed
port gives) and reads the peer's replies on the same socket. Messages go out as system 1,
component 1 (MAV_COMP_ID_AUTOPILOT1).

:func:`command_result` is what PX4 (mavlink_receiver.cpp ``handle_message_command_both``, then
the commander) or ArduPilot answers to a COMMAND_LONG / COMMAND_INT. PX4 answers a command for
another system or component with MAV_RESULT_FAILED; ArduPilot ignores it. The commands the monitor
sends on an alarm (NAV_LAND 21, NAV_RETURN_TO_LAUNCH 20, DO_FLIGHTTERMINATION 185) are answered
ACCEPTED, DENIED or not at all (``command_ack``); an accepted one does not change the flight, which
was computed before it was served. Anything else is MAV_RESULT_UNSUPPORTED.
"""

from __future__ import annotations

import math
import socket
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.autopilot import streams as S

MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_FLIGHTTERMINATION = 185
MAV_CMD_GET_MESSAGE_INTERVAL = 510
MAV_CMD_SET_MESSAGE_INTERVAL = 511
ALARM_COMMANDS = (MAV_CMD_NAV_LAND, MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_DO_FLIGHTTERMINATION)
COMMAND_NAMES = {MAV_CMD_NAV_RETURN_TO_LAUNCH: "MAV_CMD_NAV_RETURN_TO_LAUNCH", MAV_CMD_NAV_LAND: "MAV_CMD_NAV_LAND",
                 MAV_CMD_DO_FLIGHTTERMINATION: "MAV_CMD_DO_FLIGHTTERMINATION",
                 MAV_CMD_GET_MESSAGE_INTERVAL: "MAV_CMD_GET_MESSAGE_INTERVAL",
                 MAV_CMD_SET_MESSAGE_INTERVAL: "MAV_CMD_SET_MESSAGE_INTERVAL"}
RESULT_NAMES = {0: "MAV_RESULT_ACCEPTED", 1: "MAV_RESULT_TEMPORARILY_REJECTED", 2: "MAV_RESULT_DENIED",
                3: "MAV_RESULT_UNSUPPORTED", 4: "MAV_RESULT_FAILED"}
ACK_CHOICES = ("accepted", "denied", "none")

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
MAV_VTOL_STATE_UNDEFINED = 0
PX4_CUSTOM_MAIN_MODE_POSCTL = 3
COPTER_MODE_LOITER = 5


@dataclass(frozen=True)
class Identity:
    """Who the autopilot is: ``flavour`` "px4" or "ardupilot", its system and component ids."""

    flavour: str = "px4"
    sysid: int = 1
    compid: int = 1


def heartbeat_fields(who: Identity, mav_type: int, armed: bool, landed: bool) -> dict:
    """HEARTBEAT as PX4 (streams/HEARTBEAT.hpp: system_status ACTIVE when armed, STANDBY when not;
    custom_mode POSCTL, main mode in bits 16-23) or ArduPilot Copter (GCS_Mavlink.cpp: STANDBY when
    landed, else ACTIVE; custom_mode the Copter mode number, LOITER) sends it."""
    base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED | MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if armed:
        base |= MAV_MODE_FLAG_SAFETY_ARMED
    if who.flavour == "px4":
        return {"type": mav_type, "autopilot": MAV_AUTOPILOT_PX4, "base_mode": base,
                "custom_mode": PX4_CUSTOM_MAIN_MODE_POSCTL << 16,
                "system_status": MAV_STATE_ACTIVE if armed else MAV_STATE_STANDBY, "mavlink_version": 3}
    return {"type": mav_type, "autopilot": MAV_AUTOPILOT_ARDUPILOTMEGA, "base_mode": base,
            "custom_mode": COPTER_MODE_LOITER,
            "system_status": MAV_STATE_STANDBY if landed else MAV_STATE_ACTIVE, "mavlink_version": 3}


def command_result(who: Identity, command: int, params: tuple, target_system: int, target_component: int,
                   streams: dict, ignore_511: bool, command_ack: str) -> tuple[int | None, str]:
    """The MAV_RESULT to answer (None: no COMMAND_ACK) and a note for the summary. Applies a
    SET_MESSAGE_INTERVAL to ``streams`` (unless ``ignore_511``: then nothing changes and nothing is
    answered, as a firmware or bridge that drops the command)."""
    for_us = target_system == who.sysid and target_component in (who.compid, 0)
    if who.flavour == "px4" and not for_us:
        return S.MAV_RESULT_FAILED, f"target {target_system}/{target_component} is not this autopilot"
    if who.flavour == "ardupilot" and not (for_us or target_system == 0):
        return None, f"target {target_system}/{target_component} is not this autopilot: ignored"
    if command == MAV_CMD_SET_MESSAGE_INTERVAL:
        if ignore_511:
            return None, "--ignore-511: no answer, intervals unchanged"
        if not all(map(math.isfinite, params[:2])):
            return S.MAV_RESULT_DENIED, "param1 / param2 not finite"
        msg_id = int(round(params[0]))
        result = S.set_interval(streams, who.flavour, msg_id, float(params[1]))
        s = streams.get(msg_id)
        return result, (f"{S.NAMES.get(msg_id, msg_id)} interval now {s.interval_us} us" if s is not None
                        and result == S.MAV_RESULT_ACCEPTED else f"no stream for message id {msg_id}")
    if command == MAV_CMD_GET_MESSAGE_INTERVAL:
        return S.MAV_RESULT_ACCEPTED, "answered with MESSAGE_INTERVAL"
    if command in ALARM_COMMANDS:
        if command_ack == "none":
            return None, "--command-ack none: not answered"
        note = "the flight was computed before it was served: it goes on unchanged"
        return (S.MAV_RESULT_ACCEPTED if command_ack == "accepted" else S.MAV_RESULT_DENIED), note
    return S.MAV_RESULT_UNSUPPORTED, "not simulated"


NETWORK_KINDS = {"udpin": "listen", "udp": "listen", "tcpin": "listen", "udpout": "send", "udpbcast": "send",
                 "tcp": "send"}
"""pymavlink's network connection kinds (``KIND:HOST:PORT``): those that bind a local port and
those that send to a peer (the host must resolve, the port must be 1..65535)."""


def check_connect(connect: str) -> None:
    """Raise ValueError saying what is wrong with a connection string before anything is opened:
    ``KIND:HOST:PORT`` for :data:`NETWORK_KINDS` (a port 0..65535, 0 only to listen on any free
    one; a host that resolves), else a serial device (``DEVICE`` or ``DEVICE,BAUD``) that exists."""
    kind, sep, rest = connect.partition(":")
    if sep and kind in NETWORK_KINDS:
        host, sep, port = rest.rpartition(":")
        if not sep or not host or not port:
            raise ValueError(f"connect {connect!r}: expected {kind}:HOST:PORT")
        if not port.isdigit() or int(port) > 65535 or (int(port) == 0 and NETWORK_KINDS[kind] == "send"):
            lowest = 0 if NETWORK_KINDS[kind] == "listen" else 1
            raise ValueError(f"connect {connect!r}: port must be a number {lowest}..65535, got {port!r}")
        try:
            socket.getaddrinfo(host, int(port))
        except (socket.gaierror, UnicodeError) as exc:
            raise ValueError(f"connect {connect!r}: cannot resolve host {host!r} ({exc})") from None
        return
    device = connect.split(",")[0]
    if not device or not Path(device).exists():
        raise ValueError(f"connect {connect!r}: neither KIND:HOST:PORT (KIND one of "
                         f"{', '.join(sorted(NETWORK_KINDS))}) nor an existing serial device")


class Link:
    """A MAVLink 2 endpoint on a pymavlink connection string (see the module docstring); a string
    that cannot be opened raises ConnectionError naming it and why."""

    def __init__(self, connect: str, who: Identity):
        from pymavlink import mavutil
        from pymavlink.dialects.v20 import ardupilotmega as mav

        self.connect, self.who, self.dialect = connect, who, mav
        try:
            self.transport = mavutil.mavlink_connection(connect, source_system=who.sysid,
                                                        source_component=who.compid, dialect="ardupilotmega")
        except ImportError as exc:          # pymavlink imports pyserial only for a serial device
            raise ConnectionError(f"cannot open {connect}: pymavlink needs the {exc.name or exc} module for it, "
                                  "which is not installed") from exc
        except (OSError, ValueError, OverflowError) as exc:
            said = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
            raise ConnectionError(f"cannot open {connect}: {said}") from exc
        if getattr(self.transport, "port", None) is None or not hasattr(self.transport.port, "fileno"):
            self.transport.close()
            raise ConnectionError(f"cannot serve on {connect}: not a link (a log file or an unsupported kind)")
        self.mav = mav.MAVLink(self.transport, srcSystem=who.sysid, srcComponent=who.compid)
        self.mav.robust_parsing = True

    def fileno(self) -> int:
        return self.transport.port.fileno()

    def send(self, msg) -> None:
        self.mav.send(msg)

    def write(self, raw: bytes) -> None:
        """Raw bytes on the link (garbage)."""
        self.transport.write(raw)

    def reset_sequence(self) -> None:
        """A rebooted flight controller counts its packets from 0 again."""
        self.mav.seq = 0

    def receive(self) -> list:
        """Every complete message that has arrived (non-blocking; undecodable bytes are dropped)."""
        out = []
        for _ in range(1000):
            try:
                data = self.transport.recv()
            except OSError:
                break
            if not data:
                break
            try:
                msgs = self.mav.parse_buffer(bytes(data))
            except Exception:   # the peer's bytes are untrusted: a bad frame is dropped, not fatal
                msgs = None
            out.extend(m for m in (msgs or []) if m.get_type() != "BAD_DATA")
        return out

    def close(self) -> None:
        try:
            self.transport.close()
        except OSError:
            pass


GARBAGE_KINDS = ("random_bytes", "unknown_msg_id", "other_sysid_attitude", "gcs_heartbeat", "other_dialect",
                 "truncated_frame")
"""What the garbage injector sends, in turn: random bytes; a MAVLink 2 frame with a message id no
dialect defines (60001); ATTITUDE from another system (sysid 42, random rates); a GCS HEARTBEAT
(sysid 255); an ardupilotmega-only message the monitor does not ask for (AHRS, 163) from this
autopilot; a valid frame cut short."""


class Garbage:
    """Emits :data:`GARBAGE_KINDS` in turn on ``link`` (random content from ``seed``)."""

    def __init__(self, link: Link, seed: int = 0):
        self.link, self.rng = link, np.random.default_rng(seed)
        mav = link.dialect
        self.other = mav.MAVLink(link.transport, srcSystem=42, srcComponent=1)
        self.gcs = mav.MAVLink(link.transport, srcSystem=255, srcComponent=190)
        self.n = 0
        self.counts = {k: 0 for k in GARBAGE_KINDS}

    def emit(self, time_boot_ms: int) -> str:
        kind = GARBAGE_KINDS[self.n % len(GARBAGE_KINDS)]
        self.n += 1
        self.counts[kind] += 1
        rng, mav = self.rng, self.link.dialect
        if kind == "random_bytes":
            self.link.write(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes())
        elif kind == "unknown_msg_id":
            self.link.write(_frame_v2(60001, rng.integers(0, 256, 12, dtype=np.uint8).tobytes(), 42, 1, self.n & 255))
        elif kind == "other_sysid_attitude":
            r = rng.normal(0.0, 3.0, 3)
            self.other.send(mav.MAVLink_attitude_message(time_boot_ms, 0.0, 0.0, 0.0, *map(float, r)))
        elif kind == "gcs_heartbeat":
            self.gcs.send(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))   # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
        elif kind == "other_dialect":
            self.link.send(mav.MAVLink_ahrs_message(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        else:
            buf = mav.MAVLink_attitude_message(time_boot_ms, 0.0, 0.0, 0.0, 9.0, 9.0, 9.0).pack(self.other)
            self.link.write(buf[:len(buf) // 2])
        return kind


def _frame_v2(msg_id: int, payload: bytes, sysid: int, compid: int, seq: int, crc_extra: int = 0) -> bytes:
    """A MAVLink 2 frame (magic 0xFD, CRC-16/MCRF4XX over the header and payload plus
    ``crc_extra``) for any message id, known or not."""
    from pymavlink.generator.mavcrc import x25crc

    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, sysid, compid, msg_id & 0xFFFF, msg_id >> 16)
    crc = x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)
