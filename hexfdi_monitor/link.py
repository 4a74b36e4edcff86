"""The MAVLink link through pymavlink: open a connection string, read every waiting message, send
the monitor's :class:`~hexfdi_monitor.core.Outgoing` items, reopen after an error.

The only module of the package that imports pymavlink (the wheel's ``[monitor]`` extra), and
only when a link is made. The monitor is an onboard component: source component 191
(MAV_COMP_ID_ONBOARD_COMPUTER), its system id the autopilot's once known (1 before), MAVLink 2.

Connection strings are pymavlink's: ``udpin:0.0.0.0:14540`` (listen: PX4 sends to the companion's
port; the monitor answers to whoever sent), ``udpout:host:port``, ``tcp:host:port``, or a serial
device (``/dev/ttyAMA0``, ``/dev/serial0``) with ``baud``.
"""

from __future__ import annotations

import os
import select
import socket
from typing import Callable

MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
REOPEN_EVERY_S = 1.0          # real seconds between attempts to reopen a failed connection
UDP_CLIENT_TIMEOUT_S = 5      # a udpin peer silent this long is no longer sent to (one always kept)


def import_mavutil():
    """pymavlink's mavutil, speaking MAVLink 2 (its dialect is chosen again when something imported
    it for MAVLink 1 first); ImportError saying how to install it when missing."""
    os.environ.setdefault("MAVLINK20", "1")
    try:
        from pymavlink import mavutil
    except ImportError as e:
        raise ImportError("the monitor needs pymavlink: pip install 'hexfdi_runtime-<version>-py3-none-any.whl"
                          "[monitor]' (or pip install pymavlink)") from e
    if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
        os.environ["MAVLINK20"] = "1"
        mavutil.set_dialect(mavutil.current_dialect)
    return mavutil


class MavlinkLink:
    """One MAVLink connection. ``on_event(kind, message)`` hears of every open (``link_open``: a
    ``udpin`` port is bound and listening from then on), open failures and reopens; ``now`` is a
    real-time clock (s) for the reopen timer. ``opens`` counts the connections made."""

    def __init__(self, connect: str, baud: int, on_event: Callable[[str, str], None], now: Callable[[], float]):
        self.mavutil = import_mavutil()
        self.connect = connect
        self.baud = baud
        self.on_event = on_event
        self.now = now
        self.conn = None
        self.source_system = 1
        self.next_open = 0.0
        self.opens = 0
        self.open()

    def open(self) -> bool:
        """Open the connection (True) or note the failure and when to try again (False)."""
        try:
            self.conn = self.mavutil.mavlink_connection(
                self.connect, baud=self.baud, source_system=self.source_system,
                source_component=MAV_COMP_ID_ONBOARD_COMPUTER, autoreconnect=False, robust_parsing=True,
                udp_timeout=UDP_CLIENT_TIMEOUT_S, retries=0)     # retries: tcp connects once, the loop retries
        except Exception as e:                      # a missing serial device, a refused TCP port, a bad string
            self.conn = None
            self.next_open = self.now() + REOPEN_EVERY_S
            self.on_event("link_open_failed", f"cannot open {self.connect}: {type(e).__name__}: {e}; "
                          f"retrying every {REOPEN_EVERY_S:g} s")
            return False
        self.opens += 1
        self.on_event("link_open", f"opened {self.connect}")
        return True

    def _failed(self, e: Exception) -> None:
        self.on_event("link_error", f"{self.connect}: {type(e).__name__}: {e}; reopening")
        try:
            self.conn.close()
        except Exception:
            pass
        self.conn = None
        self.next_open = self.now() + REOPEN_EVERY_S

    def wait(self, timeout_s: float) -> bool:
        """Block until data may be waiting or ``timeout_s`` (real s) passes; True when the
        connection is readable (data, or an end the next :meth:`read` finds)."""
        timeout_s = max(timeout_s, 0.0)
        if self.conn is None:
            if self.now() >= self.next_open:
                self.open()
            else:
                select.select([], [], [], min(timeout_s, max(self.next_open - self.now(), 0.0)))
            return False
        try:
            readable, _, _ = select.select([self.conn.fd], [], [], timeout_s)
        except (OSError, ValueError) as e:
            self._failed(e)
            return False
        return bool(readable)

    def read(self, limit: int = 1000):
        """The messages waiting now (at most ``limit``), each parsed by pymavlink: bad bytes come
        as BAD_DATA messages, never as exceptions."""
        out = []
        if self.conn is None:
            return out
        try:
            while len(out) < limit:
                msg = self.conn.recv_msg()
                if msg is None:
                    break
                out.append(msg)
            if not out and self._tcp_closed():
                raise ConnectionError("the TCP peer closed the connection")
        except Exception as e:                      # OSError, serial errors, a parser failure
            self._failed(e)
        return out

    def _tcp_closed(self) -> bool:
        """A TCP connection whose peer has closed it (pymavlink reads its EOF as no data, so the
        socket stays readable forever)."""
        if not isinstance(self.conn, self.mavutil.mavtcp):
            return False
        try:
            return self.conn.port.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
        except (BlockingIOError, InterruptedError):
            return False

    def set_source_system(self, system: int) -> None:
        """Speak as ``system`` (the autopilot's system id: the companion is part of that vehicle)."""
        self.source_system = int(system)
        if self.conn is not None:
            self.conn.mav.srcSystem = self.source_system

    def send(self, item, target: tuple[int, int] | None) -> bool:
        """Send one :class:`~hexfdi_monitor.core.Outgoing`; False when it could not go (no
        connection, no known autopilot for a command, or a write error)."""
        if self.conn is None:
            return False
        mav = self.conn.mav
        f = item.fields
        try:
            if item.kind == "heartbeat":
                mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)
            elif item.kind == "statustext":
                mav.statustext_send(f["severity"], f["text"].encode("ascii", "replace")[:50])
            elif target is None:
                return False
            elif item.kind == "interval":
                mav.command_long_send(target[0], target[1], 511, 0, float(f["message_id"]), float(f["interval_us"]),
                                      0.0, 0.0, 0.0, 0.0, 0.0)
            elif item.kind == "command":
                mav.command_long_send(target[0], target[1], f["command"], f["confirmation"], *f["params"])
            else:
                raise ValueError(f"unknown outgoing kind {item.kind!r}")
        except OSError as e:
            self._failed(e)
            return False
        return True

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:
                pass
            self.conn = None
