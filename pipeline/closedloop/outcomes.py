"""Each flight's outcome in the recovery study: crash or not (an impact faster than the limit, a
tilt beyond it, leaving the box around the setpoints' path, a state that overflowed) and why,
maximum tilt, altitude loss, horizontal drift, touchdown speed, yaw rate, time to land, who told
the controller and when. Units: s, ms (delays), m, m/s, deg, rad/s."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from pipeline.closedloop.checks import positive
from pipeline.common.params import check_keys, require

LIMIT_KEYS = ["touchdown_ms", "tilt_deg", "box_m"]


@dataclass(frozen=True)
class Limits:
    """What counts as a crash: a ground impact faster than ``touchdown_ms`` (m/s, down), a tilt beyond
    ``tilt_deg`` (deg), or leaving the box: more than ``box_m`` (m) horizontally from the position
    setpoints' path (the mission's, or the landing's once told: :func:`path_distance_m`), or that
    much above the altitude setpoint."""

    touchdown_ms: float
    tilt_deg: float
    box_m: float

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> "Limits":
        p = check_keys(dict(p or {}), LIMIT_KEYS, "recovery.limits")
        vals = {k: positive(require(p, k, "recovery.limits"), f"recovery.limits.{k}") for k in LIMIT_KEYS}
        return cls(**vals)


def tilt_rad(euler_rad: np.ndarray) -> np.ndarray:
    """The angle between body z and the vertical (rad) from [roll, pitch, yaw] rows (T, 3)."""
    return np.arccos(np.clip(np.cos(euler_rad[:, 0]) * np.cos(euler_rad[:, 1]), -1.0, 1.0))


def path_distance_m(pos_m: np.ndarray, sp_m: np.ndarray, landing: np.ndarray) -> np.ndarray:
    """(T,) each sample's horizontal distance (m) from the path of the position setpoints of its
    phase: the nearest of the mission's setpoints (every sample before ``landing``, (T,) bool) or of
    the landing's (the samples from it on). A box around the mission, not around its moving
    setpoint: a vehicle on the survey line behind a setpoint that runs ahead of what it can fly
    (a slow vehicle at its tilt limit) is on the mission, one that leaves the line sideways is not.
    The setpoints are the 50 Hz log's (0.24 m apart at 12 m/s), the distance to the nearest one is
    within half that of the distance to the line through them. NaN positions give NaN."""
    from scipy.spatial import cKDTree

    pos_m, sp_m = np.asarray(pos_m, float), np.asarray(sp_m, float)
    out = np.full(len(pos_m), np.nan)
    landing = np.asarray(landing, bool)
    for phase in (~landing, landing):
        pts = sp_m[phase, :2]
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        q = phase & np.all(np.isfinite(pos_m[:, :2]), axis=1)
        if len(pts) and q.any():
            out[q] = cKDTree(pts).query(pos_m[q, :2])[0]
    return out


def outcome(r, limits: Limits) -> dict:
    """One flight's outcome from its :class:`pipeline.sim.simulator.FlightResult` (with ``response``).

    After the onset (the whole flight for a healthy one): ``max_tilt_deg``; ``onset_tilt_deg`` the
    tilt at the onset (a vehicle at its tilt limit has the least margin); ``tilt_limit_ms`` when
    the tilt first passed ``limits.tilt_deg``, ms after the onset (NaN: never); ``alt_loss_m`` the most the
    vehicle fell below its altitude setpoint (the mission's, or the landing's descent once told);
    ``drift_m`` the largest horizontal distance from its position setpoint; ``yaw_rate_rad_s`` the
    largest logged |yaw rate|; ``touchdown_ms`` the vertical speed at ground contact (NaN: still
    flying at the end); ``time_to_land_s`` from the onset to a touchdown that is not a crash (NaN:
    none). ``crash``: an impact faster than the limit, a tilt beyond it, leaving the box, or a state
    that overflowed (a tumbling vehicle); ``crash_reason`` the first of those that applies."""
    s, resp = r.spec, r.response or {}
    t = r.t_s
    after = t >= (s.onset_s - 1e-9 if s.fault_motor else -np.inf)
    if not after.any():
        after = np.ones(len(t), bool)
    pos, sp = r.pos_m[after], r.pos_sp_m[after]
    finite = bool(np.all(np.isfinite(pos)) and np.all(np.isfinite(r.euler_rad)))
    tilts = np.degrees(tilt_rad(r.euler_rad[after]))
    tilt = float(np.nanmax(tilts))
    over = np.flatnonzero(tilts > limits.tilt_deg)
    alt_loss = float(max(np.nanmax(pos[:, 2] - sp[:, 2]), 0.0))
    above = float(max(np.nanmax(sp[:, 2] - pos[:, 2]), 0.0))
    told_s = float(resp.get("told_s", np.inf)) if int(resp.get("told_motor", 0)) else np.inf
    drift = float(np.nanmax(path_distance_m(r.pos_m, r.pos_sp_m, t >= told_s)[after]))
    yaw_rate = float(np.nanmax(np.abs(r.rates_rad_s[after, 2].astype(np.float64))))
    impact = r.end_reason == "impact"
    vz = float(resp.get("impact_vz_ms", np.nan)) if impact else float("nan")
    reasons = []
    if not finite:
        reasons.append("diverged")
    if impact and not vz <= limits.touchdown_ms:
        reasons.append("impact")
    if tilt > limits.tilt_deg:
        reasons.append("tilt")
    if drift > limits.box_m or above > limits.box_m:
        reasons.append("box")
    crash = bool(reasons)
    told_motor = int(resp.get("told_motor", 0))
    return {
        "flight_id": s.flight_id, "fault_motor": int(s.fault_motor), "severity": float(s.severity),
        "onset_s": float(s.onset_s), "crash": crash, "crash_reason": reasons[0] if reasons else "",
        "max_tilt_deg": tilt, "onset_tilt_deg": float(tilts[0]) if len(tilts) else float("nan"),
        "tilt_limit_ms": 1000.0 * float(t[after][over[0]] - s.onset_s) if len(over) and s.fault_motor else float("nan"),
        "alt_loss_m": alt_loss, "drift_m": drift, "yaw_rate_rad_s": yaw_rate,
        "touchdown_ms": vz, "time_to_land_s": float(r.end_s - s.onset_s) if impact and not crash else float("nan"),
        "told_motor": told_motor,
        "told_delay_ms": 1000.0 * (told_s - s.onset_s) if told_motor and s.fault_motor else float("nan"),
        "told_s": told_s if told_motor else float("nan"),
        "right_motor": bool(told_motor and told_motor == s.fault_motor),
        "payload_kg": float(s.payload_kg), "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
    }
