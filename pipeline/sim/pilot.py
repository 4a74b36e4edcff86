"""Manual flight: a pilot's stick manoeuvres, turned into what PX4's manual modes give the
controller (:mod:`pipeline.sim.manual_modes` holds PX4's stick mapping; this module schedules the
manoeuvres and builds the flight's setpoint tracks).

A manual flight takes off as every flight does (the auto take-off to the drawn altitude and the
settling hover), then the pilot flies manoeuvres one after the other until the flight ends, each
a :func:`pipeline.sim.sticks.stick_profile` of a kind drawn by ``mission.manoeuvre_weights``, at a
drawn fraction of full stick, followed by a drawn gap with the sticks centred:

- ``manual_position``: PX4 Position mode. The sticks are a velocity setpoint (heading frame,
  MPC_VEL_MANUAL at full stick, the climb and descent speed limits on the throttle), reached with
  a first-order lag of a drawn time constant (``mission.position_mode_tau_s``: PX4's acceleration-
  based mode has ``MPC_VEL_MANUAL / (2 MPC_ACC_HOR)`` = 1.7 s, older direct velocity modes a few
  tenths); centred sticks hold the position where the vehicle is. The position setpoint is the
  integral of that velocity, so the position loop flies it as it flies a mission.
- ``manual_stabilized``: PX4 Stabilized mode. Roll and pitch sticks are a tilt setpoint
  (MPC_MAN_TILT_MAX at full stick), the yaw stick a yaw speed; the pilot holds the altitude with
  the throttle (modelled as the altitude loop, with its thrust divided by the cosine of the tilt).
- ``manual_acro``: PX4 Acro mode. Sticks are body-rate setpoints (MC_ACRO_*_MAX); the pilot
  levels the vehicle between manoeuvres, adding ``-pilot_level_per_s * angle / MC_ACRO_*_MAX`` of
  stick on roll and pitch, and holds the altitude as in Stabilized.

Times in s, rates in rad/s, angles in rad, positions in m (NED).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.sim import manual_modes as M
from pipeline.sim import quaternion as Q
from pipeline.sim import sticks as S
from pipeline.sim.config import Mission

STICK_HZ = 50.0          # the sticks are generated at this rate and interpolated to the rate loop
MIN_ALTITUDE_M = 1.5     # the pilot does not descend below this height (climb/descend manoeuvres)
MAX_CLIMB_M = 15.0       # ... nor climb more than this above the take-off altitude


@dataclass(frozen=True)
class Manoeuvre:
    """One manoeuvre of a manual flight: ``kind`` from ``start_s`` (s since arming) for
    ``duration_s`` (the sticks' profile, the gap after it excluded), at ``amplitude`` of full stick."""

    start_s: float
    kind: str
    duration_s: float
    amplitude: float


def schedule(rng: np.random.Generator, start_s: float, end_s: float, m: Mission) -> list[Manoeuvre]:
    """The manoeuvres from ``start_s`` to ``end_s`` (s since arming), drawn from ``rng``. The last
    one may run past ``end_s`` (the flight ends inside it)."""
    kinds = [k for k in S.STICK_KINDS if m.manoeuvre_weights.get(k, 0.0) > 0]
    w = np.array([m.manoeuvre_weights[k] for k in kinds], dtype=float)
    out, t = [], float(start_s)
    while t < end_s:
        kind = kinds[int(rng.choice(len(kinds), p=w / w.sum()))]
        a = float(rng.uniform(*m.stick_amplitude))
        a = 1.0 if a > 0.95 else a                     # near-full deflections go into the end stop
        dur = _duration(kind, rng)
        out.append(Manoeuvre(t, kind, dur, a))
        t += dur + float(rng.uniform(*m.manoeuvre_gap_s))
    return out


_HOLD_S = {"roll_snap": (0.2, 0.6), "pitch_snap": (0.2, 0.6), "yaw_spin": (1.0, 4.0), "stop": (1.5, 4.0),
           "climb": (1.0, 3.0), "descend": (1.0, 3.0), "figure_eight": (6.0, 12.0), "hover": (1.0, 3.0)}


def _duration(kind: str, rng: np.random.Generator) -> float:
    """How long the sticks of ``kind`` take, s (hold or period drawn; for snaps, count times hold)."""
    hold = float(rng.uniform(*_HOLD_S[kind]))
    if kind in ("roll_snap", "pitch_snap"):
        return 2 * hold + 0.6 + 0.2                     # stick_profile's default two snaps, 0.6 s gap
    return hold + (0.2 if kind not in ("figure_eight", "hover") else 0.0)


def _profile(mv: Manoeuvre, rng: np.random.Generator) -> np.ndarray:
    """(n, 4) sticks of one manoeuvre at STICK_HZ (stick_profile with the schedule's timing)."""
    n_s = mv.duration_s + 0.1
    kw: dict = {"start_s": 0.0}
    if mv.kind in ("roll_snap", "pitch_snap"):
        kw.update(amplitude=mv.amplitude, hold_s=(mv.duration_s - 0.8) / 2.0)
    elif mv.kind in ("yaw_spin", "stop", "climb", "descend"):
        kw.update(amplitude=mv.amplitude, hold_s=max(mv.duration_s - 0.2, 0.1))
    elif mv.kind == "figure_eight":
        kw.update(amplitude=mv.amplitude, period_s=mv.duration_s)
    return S.stick_profile(mv.kind, n_s, STICK_HZ, rng, **kw)


def stick_track(plan: list[Manoeuvre], t_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Sticks (T, 4) [roll, pitch, yaw, throttle] at times ``t_s`` (T,): each manoeuvre's profile
    from its start, centred elsewhere (generated at STICK_HZ, linearly interpolated)."""
    t_end = float(t_s[-1]) if len(t_s) else 0.0
    n = int(math.ceil(t_end * STICK_HZ)) + 2
    grid = np.zeros((n, 4))
    for mv in plan:
        prof = _profile(mv, rng)
        i0 = int(round(mv.start_s * STICK_HZ))
        if i0 >= n:
            break
        take = min(len(prof), n - i0)
        grid[i0:i0 + take] = prof[:take]
    tg = np.arange(n) / STICK_HZ
    return np.stack([np.interp(t_s, tg, grid[:, a]) for a in range(4)], axis=1)


def yaw_track(sticks: np.ndarray, dt_s: float, yaw0: float, params: M.Px4ManualParams, acro: bool = False
              ) -> tuple[np.ndarray, np.ndarray]:
    """The yaw setpoint (T,) rad and yaw-speed feed-forward (T,) rad/s from the yaw stick: PX4's
    StickYaw (expo, deadzone, MPC_MAN_Y_MAX, the MPC_MAN_Y_TAU filter), integrated from ``yaw0``.
    ``acro``: the Acro yaw rate (MC_ACRO_Y_MAX, no filter) instead."""
    if acro:
        rate = M.acro_rate_setpoint(sticks[:, :3], params)[:, 2]
    else:
        rate = M.alpha_filter(M.manual_yawspeed(sticks[:, 2], params), dt_s, params.MPC_MAN_Y_TAU)
    return yaw0 + np.concatenate([[0.0], np.cumsum(rate[:-1]) * dt_s]), rate


def position_tracks(sticks: np.ndarray, dt_s: float, start_pos_m: np.ndarray, yaw_sp_rad: np.ndarray,
                    tau_s: float, altitude_m: float, params: M.Px4ManualParams
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Position mode: the position setpoint (T, 3) m NED and velocity feed-forward (T, 3) m/s from
    the sticks (T, 4): PX4's stick velocity (:func:`pipeline.sim.manual_modes.position_mode_velocity`,
    rotated by the yaw setpoint), lagged with ``tau_s`` (horizontal; the vertical with 0.2 s),
    integrated from ``start_pos_m``. The height stays within [MIN_ALTITUDE_M, altitude + MAX_CLIMB_M]
    (the vertical speed is 0 where the pilot stops at a limit)."""
    vel = M.position_mode_velocity(sticks, params, yaw_rad=yaw_sp_rad)
    vel[:, :2] = M.alpha_filter(vel[:, :2], dt_s, tau_s)
    vel[:, 2] = M.alpha_filter(vel[:, 2], dt_s, 0.2)
    pos = start_pos_m[None, :] + np.concatenate([np.zeros((1, 3)), np.cumsum(vel[:-1], axis=0) * dt_s])
    z_lo, z_hi = -(altitude_m + MAX_CLIMB_M), -MIN_ALTITUDE_M
    # a vertical speed that would cross a limit is cut there: integrate z with the clamp applied
    z = clamped_integral(float(start_pos_m[2]), vel[:, 2] * dt_s, z_lo, z_hi)
    vel[:, 2] = np.where(((z <= z_lo + 1e-9) & (vel[:, 2] < 0)) | ((z >= z_hi - 1e-9) & (vel[:, 2] > 0)), 0.0,
                         vel[:, 2])
    pos[:, 2] = z
    return pos, vel


def clamped_integral(start: float, step: np.ndarray, lo: float, hi: float, chunk: int = 4096) -> np.ndarray:
    """The running sum z (T,) of ``step`` (T,) kept within [lo, hi]: ``z_0 = start`` (as given),
    ``z_{k+1} = min(max(z_k + step_k, lo), hi)`` (``step``'s last value is not used).

    The numbers of that loop, without a Python step per sample: between the limits z is a plain
    running sum, which ``np.cumsum`` gives with the same additions in the same order (it sums
    sequentially); where the sum leaves [lo, hi] it is clamped and restarted from the limit, and
    while the steps push against the limit (>= 0 at ``hi``, <= 0 at ``lo``) z stays there. Works
    on ``chunk`` samples at a time, so a restart costs at most a chunk."""
    T = len(step)
    z = np.empty(T)
    i, zc = 0, float(start)
    while i < T:
        n = min(chunk, T - i)
        seg = np.cumsum(np.concatenate(([zc], step[i:i + n - 1])))      # z_i .. z_{i+n-1} without a clamp
        out = np.flatnonzero((seg[1:] < lo) | (seg[1:] > hi))
        if not len(out):
            z[i:i + n] = seg
            if i + n < T:
                zc = min(max(float(seg[-1] + step[i + n - 1]), lo), hi)
            i += n
            continue
        j = int(out[0]) + 1                                              # z_{i+j} is the first clamped value
        z[i:i + j] = seg[:j]
        zc = min(max(float(seg[j]), lo), hi)
        i += j
        # at the limit: z stays there while the steps push against it (z_i = zc included)
        push = step[i:i + chunk] >= 0.0 if zc == hi else step[i:i + chunk] <= 0.0
        stay = int(np.argmin(push)) if not push.all() else len(push)    # the first step leaving the limit
        if stay and zc in (lo, hi):
            z[i:i + stay] = zc
            i += stay
    return z


def attitude_hold_thrust(thrust: np.ndarray, q_sp_pos: np.ndarray, q: np.ndarray, thr_min: float,
                         thr_max: float) -> np.ndarray:
    """The collective thrust (B,) of a pilot holding altitude at a tilt the position loop did not
    choose: the altitude loop's thrust times the cosine of its own tilt, divided by the cosine of
    the vehicle's tilt (>= 0.5: the pilot does not add more than twice the hover push)."""
    cos_pos = np.maximum(Q.cos_tilt(q_sp_pos), 1e-3)
    cos_now = np.maximum(Q.cos_tilt(q), 0.5)
    return np.minimum(np.maximum(thrust * cos_pos / cos_now, thr_min), thr_max)   # np.clip, without its overhead


def stabilized_attitude(sticks: np.ndarray, yaw_sp_rad: np.ndarray, params: M.Px4ManualParams) -> np.ndarray:
    """Stabilized mode's attitude setpoint (B, 4) from the sticks (B, 4) and yaw setpoint (B,):
    ``q_yaw(yaw_sp) * q_tilt`` (PX4 generate_attitude_setpoint)."""
    q_tilt = M.stabilized_setpoint(sticks, params).q_tilt
    zeros = np.zeros_like(yaw_sp_rad)
    return Q.mul(Q.from_euler(zeros, zeros, yaw_sp_rad), q_tilt)


def acro_rates(sticks: np.ndarray, euler_rad: np.ndarray, level_per_s: float, params: M.Px4ManualParams,
               rmax: np.ndarray | None = None) -> np.ndarray:
    """Acro mode's body-rate setpoints (B, 3) rad/s: the sticks (B, 3 or 4) plus the pilot's levelling
    (``-level_per_s`` rad/s per rad of roll and pitch, ``euler_rad`` (B, 2 or 3): roll, pitch[, yaw])
    in stick units. ``rmax``: ``params.acro_rate_max_rad_s`` (3,) when a caller in a loop has it."""
    s = sticks[:, :3].copy()
    rmax = params.acro_rate_max_rad_s if rmax is None else rmax
    s[:, 0] -= level_per_s * euler_rad[:, 0] / rmax[0]
    s[:, 1] += level_per_s * euler_rad[:, 1] / rmax[1]     # forward (positive) pitch stick pitches nose down
    s = np.minimum(np.maximum(s, -1.0), 1.0)
    if params.MC_ACRO_EXPO == params.MC_ACRO_SUPEXPO == params.MC_ACRO_EXPO_Y == params.MC_ACRO_SUPEXPOY == 0.0:
        s[:, 1] = -s[:, 1]                                  # no expo (PX4 v1.15 defaults): the same, linear
        return s * rmax
    return M.acro_rate_setpoint(s, params)


def manoeuvre_at(plan_json: str, t_s: float) -> str:
    """The manoeuvre under way at ``t_s`` (s since arming) from the manifest's ``manoeuvres``
    column (JSON [[start_s, kind, duration_s], ...]); "gap" between manoeuvres, "" without a plan."""
    import json

    if not plan_json:
        return ""
    kind = ""
    for start, k, dur in json.loads(plan_json):
        if t_s < start:
            break
        kind = k if t_s <= start + dur else "gap"
    return kind


def plan_json(plan: list[Manoeuvre]) -> str:
    """The manifest's ``manoeuvres`` column: JSON [[start_s, kind, duration_s], ...] (ms precision)."""
    import json

    return json.dumps([[round(m.start_s, 3), m.kind, round(m.duration_s, 3)] for m in plan])
