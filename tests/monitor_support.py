"""What the monitor's tests share: a small real detector trained on quick simulated flights, and
simulated flights turned into the MAVLink messages PX4 would send (real pymavlink encoding)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from conftest import CALM, QUICK_SIM, merged, train_small_detector

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

# A bit longer than QUICK_SIM: the detector's stream needs its start-up hold and window before the fault.
MONITOR_SIM = merged(QUICK_SIM, CALM, {"mission": {"onset_s": [4.0, 4.0], "post_fault_s": 2.0}})


def train_detector(root: Path, flights: int = 28, seed: int = 1) -> Path:
    """A small LSTM + forest detector on quick calm hover flights (healthy and each motor), exported
    with the alarm rule k 3, no start-up hold: ``root/detector.npz``."""
    return train_small_detector(root / "train", root / "detector.npz", MONITOR_SIM, flights, seed, max_epochs=3,
                                n_estimators=20)


class Encoder:
    """Packs messages as a sender (system, component) would and parses them back as a receiver
    does, so the monitor's logic gets real pymavlink message objects."""

    def __init__(self, system: int = 1, component: int = 1):
        self.tx = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True

    def __call__(self, msg):
        return self.rx.parse_buffer(msg.pack(self.tx))[0]

    def raw(self, data: bytes) -> list:
        return self.rx.parse_buffer(data) or []


def heartbeat(armed: bool, autopilot: int = mavlink.MAV_AUTOPILOT_PX4):
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_HEXAROTOR, autopilot,
                                             (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
                                             | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0,
                                             mavlink.MAV_STATE_ACTIVE, 3)


def attitude(t_ms: int, rates) -> "mavlink.MAVLink_attitude_message":
    return mavlink.MAVLink_attitude_message(int(t_ms), 0.0, 0.0, 0.0, *map(float, rates))


def attitude_target(t_ms: int, sp, type_mask: int = 0):
    return mavlink.MAVLink_attitude_target_message(int(t_ms), type_mask, [1.0, 0.0, 0.0, 0.0], *map(float, sp), 0.5)


def landed(state: int):
    return mavlink.MAVLink_extended_sys_state_message(0, state)


def flight_messages(t_s: np.ndarray, rates: np.ndarray, sp: np.ndarray, sp_every: int = 1,
                    phase_s: float = 0.007) -> list[tuple[float, object]]:
    """A 50 Hz flight as (receipt time s, message) in time order: ATTITUDE every step, ATTITUDE_TARGET
    every ``sp_every`` steps, both ``phase_s`` after the grid times of their samples (so each grid
    step holds the sample logged just before it), HEARTBEAT armed and EXTENDED_SYS_STATE IN_AIR at
    1 Hz, from time 0, the flight's first sample at ``LEAD_S`` (the streams' rates measured by
    then); time_boot_ms = 5000 + 1000 t."""
    out = []
    shift = LEAD_S - float(t_s[0])             # the flight's first sample at LEAD_S on the monitor clock
    for k in range(int(round(LEAD_S * 50))):
        t = k * 0.02
        out.append((t + phase_s, attitude(1000 * t + 5000, rates[0])))
        if k % sp_every == 0:
            out.append((t + phase_s + 1e-4, attitude_target(1000 * t + 5000, sp[0])))
    for i, t in enumerate(np.asarray(t_s, float) + shift):
        out.append((t + phase_s, attitude(1000 * t + 5000, rates[i])))
        if (i + int(round(LEAD_S * 50))) % sp_every == 0:
            out.append((t + phase_s + 1e-4, attitude_target(1000 * t + 5000, sp[i])))
    for t in np.arange(0.0, float(t_s[-1]) + shift, 1.0):
        out.append((t + 0.003, heartbeat(True)))
        out.append((t + 0.004, landed(mavlink.MAV_LANDED_STATE_IN_AIR)))
    return sorted(out, key=lambda x: x[0])


LEAD_S = 3.0    # flight_messages: the streams run this long (s) before the flight's first sample
