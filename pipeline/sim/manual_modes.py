"""PX4's manual modes as maths: stick shaping (expo, superexpo, deadzone) and the setpoints the
sticks give in Acro (body rates), Stabilized (tilt and yaw speed) and Position mode (velocity).

Pure numpy, no state kept between calls (PX4's first-order input filters run over a whole time
series when ``dt_s`` is given). Sticks follow PX4's ``manual_control_setpoint``, each in [-1, 1],
in arrays ``(..., 4)`` = [roll, pitch, yaw, throttle]: roll right is positive roll (right side
down), pitch forward is *negative* pitch (nose down), yaw positive is clockwise seen from above,
throttle up is positive thrust (-1 minimum, 0 centre, +1 full). Body rates are FRD in rad/s,
angles in rad, velocities in m/s (NED: z down).

The formulas are PX4-Autopilot's: ``src/lib/mathlib/math/Functions.hpp`` (shaping),
``mc_rate_control/MulticopterRateControl.cpp`` (Acro), ``mc_att_control/mc_att_control_main.cpp``
(Stabilized), ``flight_mode_manager/tasks/Utility/{StickYaw,Sticks}.cpp`` and the ManualAltitude /
ManualPosition tasks (Position). Each formula's source and the version read, the defaults'
history and how :class:`pipeline.sim.control.Px4LikeController` takes these setpoints:
docs/simulator.md#px4s-manual-modes-in-the-simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from pipeline.common.errors import ParamError

STICK_AXES = ("roll", "pitch", "yaw", "throttle")

# PX4 clamps the superexpo and deadzone shape parameters to 0.99 (Functions.hpp).
_PX4_SHAPE_CLAMP = 0.99
# Sticks within this of [-1, 1] are accepted (and clipped); float noise, not a pilot.
_STICK_TOL = 1e-9


# -- PX4's parameters ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Px4ManualParams:
    """PX4 parameters of the manual modes, named as PX4 names them, in PX4's units (deg, deg/s,
    s, m/s, normalised); converted to rad, rad/s on use (the ``*_rad*`` properties).

    Defaults are PX4's (v1.15 and later; the files: docs/simulator.md#where-the-formulas-come-from):

    Acro (mc_rate_control, ``mc_acro_params.yaml``): MC_ACRO_R_MAX, MC_ACRO_P_MAX, MC_ACRO_Y_MAX
    100 deg/s (full stick gives this body rate); MC_ACRO_EXPO, MC_ACRO_EXPO_Y 0 (0 linear ...
    1 cubic); MC_ACRO_SUPEXPO, MC_ACRO_SUPEXPOY 0 (0 ... 0.95).

    Rate limits (mc_att_control, ``mc_att_control_params.c``): MC_ROLLRATE_MAX, MC_PITCHRATE_MAX
    220 deg/s, MC_YAWRATE_MAX 200 deg/s (all modes but Acro); MC_MAN_TILT_TAU 0 s (Stabilized
    roll/pitch input filter, 0 = off).

    Stabilized (``multicopter_stabilized_mode_params.c``): MPC_MAN_TILT_MAX 35 deg (full stick
    tilt), MPC_MAN_Y_MAX 150 deg/s (full yaw stick yaw speed, also Altitude/Position),
    MPC_MANTHR_MIN 0.08 (thrust at the lowest throttle stick). MPC_MAN_Y_TAU 0.08 s
    (``multicopter_altitude_mode_params.c``, StickYaw's yaw speed filter).

    Position/Altitude (``multicopter_position_mode_params.c``): MPC_VEL_MANUAL 10 m/s (full stick
    horizontal speed), MPC_VEL_MAN_SIDE, MPC_VEL_MAN_BACK -1 (negative: use MPC_VEL_MANUAL),
    MPC_HOLD_DZ 0.1 (stick deadzone), MPC_XY_MAN_EXPO, MPC_Z_MAN_EXPO, MPC_YAW_EXPO 0.6. Limits
    (``multicopter_position_control_limits_params.c``): MPC_XY_VEL_MAX 12 m/s (caps
    MPC_VEL_MANUAL, as PX4's parameter check does), MPC_Z_VEL_MAX_UP 3 m/s, MPC_Z_VEL_MAX_DN
    1.5 m/s (full throttle stick up / down), MPC_THR_MAX 1.

    Newer PX4 main renamed MPC_HOLD_DZ to MAN_DEADZONE and fixed the three stick expos at 0.6,
    the same numbers as these defaults. Change values with ``dataclasses.replace`` (validated
    again); an out-of-range value raises ParamError (a ValueError).
    """

    MC_ACRO_R_MAX: float = 100.0
    MC_ACRO_P_MAX: float = 100.0
    MC_ACRO_Y_MAX: float = 100.0
    MC_ACRO_EXPO: float = 0.0
    MC_ACRO_EXPO_Y: float = 0.0
    MC_ACRO_SUPEXPO: float = 0.0
    MC_ACRO_SUPEXPOY: float = 0.0
    MC_ROLLRATE_MAX: float = 220.0
    MC_PITCHRATE_MAX: float = 220.0
    MC_YAWRATE_MAX: float = 200.0
    MC_MAN_TILT_TAU: float = 0.0
    MPC_MAN_TILT_MAX: float = 35.0
    MPC_MAN_Y_MAX: float = 150.0
    MPC_MAN_Y_TAU: float = 0.08
    MPC_MANTHR_MIN: float = 0.08
    MPC_THR_MAX: float = 1.0
    MPC_VEL_MANUAL: float = 10.0
    MPC_VEL_MAN_SIDE: float = -1.0
    MPC_VEL_MAN_BACK: float = -1.0
    MPC_XY_VEL_MAX: float = 12.0
    MPC_Z_VEL_MAX_UP: float = 3.0
    MPC_Z_VEL_MAX_DN: float = 1.5
    MPC_HOLD_DZ: float = 0.1
    MPC_XY_MAN_EXPO: float = 0.6
    MPC_Z_MAN_EXPO: float = 0.6
    MPC_YAW_EXPO: float = 0.6

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParamError(f.name, f"must be a finite number, got {v!r}")
        # PX4's @min/@max where they bound what the formulas can take.
        ranges = {
            "MC_ACRO_EXPO": (0.0, 1.0), "MC_ACRO_EXPO_Y": (0.0, 1.0),
            "MC_ACRO_SUPEXPO": (0.0, 0.95), "MC_ACRO_SUPEXPOY": (0.0, 0.95),
            "MPC_XY_MAN_EXPO": (0.0, 1.0), "MPC_Z_MAN_EXPO": (0.0, 1.0), "MPC_YAW_EXPO": (0.0, 1.0),
            "MPC_HOLD_DZ": (0.0, 1.0), "MPC_MAN_TILT_MAX": (1.0, 70.0),
            "MPC_MANTHR_MIN": (0.0, 1.0), "MPC_THR_MAX": (0.0, 1.0),
        }
        for name, (lo, hi) in ranges.items():
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ParamError(name, f"must be in [{lo}, {hi}] (PX4's range), got {v}")
        for name in ("MC_ACRO_R_MAX", "MC_ACRO_P_MAX", "MC_ACRO_Y_MAX", "MC_ROLLRATE_MAX",
                     "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX", "MC_MAN_TILT_TAU", "MPC_MAN_Y_MAX",
                     "MPC_MAN_Y_TAU", "MPC_XY_VEL_MAX"):
            if getattr(self, name) < 0:
                raise ParamError(name, f"must be >= 0, got {getattr(self, name)}")
        for name in ("MPC_VEL_MANUAL", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN"):
            if getattr(self, name) <= 0:
                raise ParamError(name, f"must be > 0 m/s, got {getattr(self, name)}")

    @classmethod
    def legacy_acro(cls, **overrides: float) -> "Px4ManualParams":
        """PX4's Acro defaults before v1.15 (720 / 720 / 540 deg/s, expo 0.69, superexpo 0.7;
        also the values in the Typhoon H480 log tests/data/ulog/zlite-PX4_flight_review_3DRFlight_2.ulg),
        other parameters at their defaults unless overridden."""
        legacy = dict(MC_ACRO_R_MAX=720.0, MC_ACRO_P_MAX=720.0, MC_ACRO_Y_MAX=540.0,
                      MC_ACRO_EXPO=0.69, MC_ACRO_EXPO_Y=0.69, MC_ACRO_SUPEXPO=0.7, MC_ACRO_SUPEXPOY=0.7)
        legacy.update(overrides)
        return cls(**legacy)

    @property
    def acro_rate_max_rad_s(self) -> np.ndarray:
        """(3,) full-stick Acro body rates [roll, pitch, yaw], rad/s."""
        return np.radians([self.MC_ACRO_R_MAX, self.MC_ACRO_P_MAX, self.MC_ACRO_Y_MAX])

    @property
    def rate_max_rad_s(self) -> np.ndarray:
        """(3,) attitude-controller body-rate limits [roll, pitch, yaw], rad/s (not in Acro)."""
        return np.radians([self.MC_ROLLRATE_MAX, self.MC_PITCHRATE_MAX, self.MC_YAWRATE_MAX])

    @property
    def man_tilt_max_rad(self) -> float:
        """Full-stick Stabilized tilt, rad."""
        return math.radians(self.MPC_MAN_TILT_MAX)

    @property
    def man_yaw_max_rad_s(self) -> float:
        """Full-yaw-stick yaw speed in Stabilized / Altitude / Position, rad/s."""
        return math.radians(self.MPC_MAN_Y_MAX)

    @property
    def vel_manual_ms(self) -> float:
        """Full-stick horizontal speed, m/s: MPC_VEL_MANUAL capped at MPC_XY_VEL_MAX."""
        return min(self.MPC_VEL_MANUAL, self.MPC_XY_VEL_MAX)


DEFAULT_PARAMS = Px4ManualParams()


# -- input checks -------------------------------------------------------------------------------


def _as_sticks(x: npt.ArrayLike, name: str) -> np.ndarray:
    """Finite float array of stick positions in [-1, 1] (clipped within float tolerance)."""
    a = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ParamError(name, "stick positions must be finite (no NaN or inf)")
    if a.size and np.max(np.abs(a)) > 1.0 + _STICK_TOL:
        raise ParamError(name, f"stick positions must be in [-1, 1], got max |x| = {np.max(np.abs(a)):.6g}")
    return np.clip(a, -1.0, 1.0)


def _stick_block(sticks: npt.ArrayLike, name: str = "sticks", n_axes: tuple[int, ...] = (4,)) -> np.ndarray:
    a = _as_sticks(sticks, name)
    if a.ndim == 0 or a.shape[-1] not in n_axes:
        want = " or ".join(str(n) for n in n_axes)
        raise ParamError(name, f"last axis must hold {want} sticks [roll, pitch, yaw, throttle], got shape {a.shape}")
    return a


def bounded_param(v: object, name: str, lo: float, hi: float, hi_open: bool = False) -> float:
    """``v`` as a float in [lo, hi] ([lo, hi) with ``hi_open``); ParamError naming ``name`` otherwise."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ParamError(name, f"must be a number, got {v!r}") from None
    ok = math.isfinite(f) and lo <= f and (f < hi if hi_open else f <= hi)
    if not ok:
        bracket = ")" if hi_open else "]"
        raise ParamError(name, f"must be in [{lo}, {hi}{bracket}, got {v!r}")
    return f


def positive_param(v: object, name: str, allow_zero: bool = False) -> float:
    """``v`` as a finite float > 0 (>= 0 with ``allow_zero``); ParamError naming ``name`` otherwise."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ParamError(name, f"must be a number, got {v!r}") from None
    if not math.isfinite(f) or f < 0 or (f == 0 and not allow_zero):
        raise ParamError(name, f"must be {'>= 0' if allow_zero else '> 0'} and finite, got {v!r}")
    return f


# -- PX4's stick shaping (src/lib/mathlib/math/Functions.hpp) -------------------------------------


def expo(value: npt.ArrayLike, e: float) -> np.ndarray:
    """PX4 ``math::expo``: ``(1 - e) x + e x^3`` with ``x`` the stick clipped to [-1, 1].

    value: sticks, any shape, in [-1, 1]. e: 0 linear ... 1 cubic. Returns the same shape."""
    x = _as_sticks(value, "value")
    e = bounded_param(e, "e", 0.0, 1.0)
    return (1.0 - e) * x + e * x * x * x


def superexpo(value: npt.ArrayLike, e: float, g: float) -> np.ndarray:
    """PX4 ``math::superexpo``: ``expo(x, e) (1 - g) / (1 - |x| g)``, ``g`` clipped to 0.99 as
    PX4 does. g: 0 pure expo ... towards 1 only the stick ends matter. Full stick maps to +-1
    for every e and g. value: any shape, in [-1, 1]."""
    x = _as_sticks(value, "value")
    g = min(bounded_param(g, "g", 0.0, 1.0, hi_open=True), _PX4_SHAPE_CLAMP)
    return expo(x, e) * (1.0 - g) / (1.0 - np.abs(x) * g)


def deadzone(value: npt.ArrayLike, dz: float) -> np.ndarray:
    """PX4 ``math::deadzone``: ``(x - sign(x) dz) / (1 - dz)`` where ``|x| > dz``, else 0, with
    ``dz`` clipped to 0.99 as PX4 does: continuous, zero inside the deadzone, +-1 at full stick.
    value: any shape, in [-1, 1]; dz in [0, 1]."""
    x = _as_sticks(value, "value")
    dz = min(bounded_param(dz, "dz", 0.0, 1.0), _PX4_SHAPE_CLAMP)
    out = (x - np.sign(x) * dz) / (1.0 - dz)
    return np.where(np.abs(x) > dz, out, 0.0)


def expo_deadzone(value: npt.ArrayLike, e: float, dz: float) -> np.ndarray:
    """PX4 ``math::expo_deadzone``: ``expo(deadzone(x, dz), e)``."""
    return expo(deadzone(value, dz), e)


def alpha_filter(x: npt.ArrayLike, dt_s: float, tau_s: float, initial: float = 0.0) -> np.ndarray:
    """PX4's AlphaFilter over a time series (axis 0): ``alpha = dt / (tau + dt)``,
    ``y_k = y_{k-1} + alpha (x_k - y_{k-1})``, ``y_{-1} = initial``; ``tau = 0`` passes x through.

    x: (n, ...) samples ``dt_s`` apart. Returns the filtered (n, ...) array."""
    dt = positive_param(dt_s, "dt_s")
    tau = positive_param(tau_s, "tau_s", allow_zero=True)
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        raise ParamError("x", "needs a time axis (axis 0)")
    alpha = dt / (tau + dt)
    if alpha >= 1.0:
        return a.copy()
    return _first_order(a, alpha, initial)


def _first_order(a: np.ndarray, alpha: float, initial: float) -> np.ndarray:
    """The recursion by scipy's lfilter along axis 0 (``y_k = alpha x_k + (1 - alpha) y_{k-1}``)."""
    from scipy.signal import lfilter

    if initial == 0.0:
        return lfilter([alpha], [1.0, alpha - 1.0], a, axis=0)
    zi = np.full((1,) + a.shape[1:], (1.0 - alpha) * float(initial))
    return lfilter([alpha], [1.0, alpha - 1.0], a, axis=0, zi=zi)[0]


# -- Acro ---------------------------------------------------------------------------------------


def acro_rate_setpoint(sticks: npt.ArrayLike, params: Px4ManualParams = DEFAULT_PARAMS) -> np.ndarray:
    """Acro mode: sticks -> body-rate setpoints [p, q, r], rad/s FRD.

    PX4 MulticopterRateControl: ``[superexpo(roll, MC_ACRO_EXPO, MC_ACRO_SUPEXPO),
    superexpo(-pitch, ...), superexpo(yaw, MC_ACRO_EXPO_Y, MC_ACRO_SUPEXPOY)] *
    radians(MC_ACRO_{R,P,Y}_MAX)``: forward pitch stick pitches nose down (negative q). Acro
    bypasses MC_*RATE_MAX; full stick gives exactly the MC_ACRO_*_MAX rates.

    sticks: (..., 4) [roll, pitch, yaw, throttle] or (..., 3) without throttle. Returns (..., 3)."""
    s = _stick_block(sticks, n_axes=(3, 4))
    p = params
    rates = np.stack(
        [
            superexpo(s[..., 0], p.MC_ACRO_EXPO, p.MC_ACRO_SUPEXPO),
            superexpo(-s[..., 1], p.MC_ACRO_EXPO, p.MC_ACRO_SUPEXPO),
            superexpo(s[..., 2], p.MC_ACRO_EXPO_Y, p.MC_ACRO_SUPEXPOY),
        ],
        axis=-1,
    )
    return rates * p.acro_rate_max_rad_s


def acro_thrust(throttle: npt.ArrayLike) -> np.ndarray:
    """Acro collective thrust, normalised [0, 1]: PX4's ``(throttle + 1) / 2``. Any shape."""
    return (_as_sticks(throttle, "throttle") + 1.0) * 0.5


# -- Stabilized ---------------------------------------------------------------------------------


class StabilizedSetpoint(NamedTuple):
    """Stabilized mode setpoints; leading shape ``...`` as the sticks'.

    roll_rad, pitch_rad (...): Euler angles of ``q_tilt`` (roll about x, pitch about y, FRD).
    tilt_rad (...): angle between body z and the vertical, = |v| <= MPC_MAN_TILT_MAX.
    q_tilt (..., 4): PX4's ``q_sp_rp = AxisAngle(v0, v1, 0)``, Hamilton [w, x, y, z]; the full
        setpoint is ``q_yaw(yaw_sp) * q_tilt``.
    yawspeed_rad_s (...): the yaw-speed setpoint (PX4's ``yaw_sp_move_rate``, world z), before the
        attitude controller's MC_YAWRATE_MAX limit.
    """

    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    tilt_rad: np.ndarray
    q_tilt: np.ndarray
    yawspeed_rad_s: np.ndarray


def manual_yawspeed(yaw_stick: npt.ArrayLike, params: Px4ManualParams = DEFAULT_PARAMS,
                    dt_s: float | None = None) -> np.ndarray:
    """Yaw stick -> yaw-speed setpoint, rad/s, in Stabilized, Altitude and Position mode.

    ``expo_deadzone(yaw, MPC_YAW_EXPO, MPC_HOLD_DZ) * radians(MPC_MAN_Y_MAX)`` (Sticks /
    mc_att_control), then StickYaw's AlphaFilter with tau MPC_MAN_Y_TAU when ``dt_s`` is given
    (``yaw_stick`` is then a time series along axis 0, the filter starting from 0). Without
    ``dt_s``: the steady-state value, any shape."""
    target = expo_deadzone(yaw_stick, params.MPC_YAW_EXPO, params.MPC_HOLD_DZ) * params.man_yaw_max_rad_s
    if dt_s is None:
        return target
    return alpha_filter(target, dt_s, params.MPC_MAN_Y_TAU)


def held_yaw_rate_rad_s(params: Px4ManualParams = DEFAULT_PARAMS) -> float:
    """Yaw rate a held full yaw stick settles at in Stabilized / Altitude / Position, rad/s:
    ``min(MPC_MAN_Y_MAX, MC_YAWRATE_MAX)`` (StickYaw's full-stick speed, limited by the attitude
    controller). With PX4's defaults 150 deg/s."""
    return math.radians(min(params.MPC_MAN_Y_MAX, params.MC_YAWRATE_MAX))


def stabilized_setpoint(sticks: npt.ArrayLike, params: Px4ManualParams = DEFAULT_PARAMS,
                        dt_s: float | None = None) -> StabilizedSetpoint:
    """Stabilized mode: sticks -> tilt (roll/pitch attitude) setpoint and yaw-speed setpoint.

    PX4 ``generate_attitude_setpoint``: ``v = (roll * tilt_max, -pitch * tilt_max)`` rad, ``v``
    scaled down to ``|v| = tilt_max`` when longer (a diagonal full stick tilts MPC_MAN_TILT_MAX,
    not more), ``q_tilt = AxisAngle(v0, v1, 0)``; forward stick pitches nose down. No deadzone
    or expo on roll/pitch. Yaw as :func:`manual_yawspeed`.

    sticks: (..., 4) [roll, pitch, yaw, throttle]. With ``dt_s`` (s) the sticks are a time series
    along axis 0 and PX4's input filters run over it (MC_MAN_TILT_TAU on roll/pitch, 0 = off by
    default; MPC_MAN_Y_TAU on the yaw speed); without it, the steady-state mapping. Thrust: see
    :func:`stabilized_thrust`."""
    s = _stick_block(sticks)
    tilt_max = params.man_tilt_max_rad
    v = np.stack([s[..., 0] * tilt_max, -s[..., 1] * tilt_max], axis=-1)
    if dt_s is not None:
        v = alpha_filter(v, dt_s, params.MC_MAN_TILT_TAU)
    norm = np.linalg.norm(v, axis=-1)
    scale = np.where(norm > tilt_max, tilt_max / np.maximum(norm, 1e-12), 1.0)
    v = v * scale[..., None]
    tilt = np.linalg.norm(v, axis=-1)
    half = 0.5 * tilt
    sinc = np.where(tilt > 1e-12, np.sin(half) / np.maximum(tilt, 1e-12), 0.5)
    w, x, y = np.cos(half), v[..., 0] * sinc, v[..., 1] * sinc
    z = np.zeros_like(w)
    q = np.stack([w, x, y, z], axis=-1)
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    return StabilizedSetpoint(roll, pitch, tilt, q, manual_yawspeed(s[..., 2], params, dt_s))


def stabilized_thrust(throttle: npt.ArrayLike, hover_thrust: float,
                      params: Px4ManualParams = DEFAULT_PARAMS) -> np.ndarray:
    """Stabilized collective thrust, normalised: PX4 ``throttle_curve`` with the default
    MPC_THR_CURVE (rescale to hover): piecewise linear [-1, 0, 1] -> [MPC_MANTHR_MIN,
    hover_thrust, MPC_THR_MAX]. throttle: any shape in [-1, 1]; hover_thrust in (MPC_MANTHR_MIN,
    MPC_THR_MAX)."""
    t = _as_sticks(throttle, "throttle")
    h = bounded_param(hover_thrust, "hover_thrust", 0.0, 1.0)
    lo, hi = params.MPC_MANTHR_MIN, params.MPC_THR_MAX
    if not lo < h < hi:
        raise ParamError("hover_thrust", f"must be between MPC_MANTHR_MIN {lo} and MPC_THR_MAX {hi}, got {h}")
    return np.where(t <= 0.0, h + t * (h - lo), h + t * (hi - h))


# -- Position / Altitude --------------------------------------------------------------------------


def position_mode_velocity(sticks: npt.ArrayLike, params: Px4ManualParams = DEFAULT_PARAMS,
                           yaw_rad: npt.ArrayLike | None = None) -> np.ndarray:
    """Position mode: sticks -> velocity setpoint, m/s, [forward, right, down] in the heading frame
    (or [north, east, down] when ``yaw_rad`` is given). The vertical part is Altitude mode's too.

    Horizontal (FlightTaskManualPosition, Sticks): ``(expo_deadzone(pitch, MPC_XY_MAN_EXPO,
    MPC_HOLD_DZ), expo_deadzone(roll, ...))`` limited to unit length, the side part scaled by
    MPC_VEL_MAN_SIDE / MPC_VEL_MANUAL and the backward part by MPC_VEL_MAN_BACK / MPC_VEL_MANUAL
    when those are >= 0, times MPC_VEL_MANUAL (capped at MPC_XY_VEL_MAX).
    Vertical (FlightTaskManualAltitude): ``-expo_deadzone(throttle, MPC_Z_MAN_EXPO, MPC_HOLD_DZ)
    * (MPC_Z_VEL_MAX_DN if throttle < 0 else MPC_Z_VEL_MAX_UP)``: full stick up climbs at
    MPC_Z_VEL_MAX_UP (v_down = -3 m/s by default), full down descends at MPC_Z_VEL_MAX_DN.
    Inside the deadzone everything is 0 (PX4 then holds position / altitude).

    sticks: (..., 4) [roll, pitch, yaw, throttle]; yaw_rad: heading, rad, broadcastable to
    ``...`` (PX4 rotates by the locked yaw setpoint, or the yaw while turning). Returns (..., 3).
    The yaw speed is :func:`manual_yawspeed` of the yaw stick."""
    s = _stick_block(sticks)
    p = params
    vel_manual = p.vel_manual_ms
    fwd = expo_deadzone(s[..., 1], p.MPC_XY_MAN_EXPO, p.MPC_HOLD_DZ)
    right = expo_deadzone(s[..., 0], p.MPC_XY_MAN_EXPO, p.MPC_HOLD_DZ)
    length = np.hypot(fwd, right)
    shrink = np.where(length > 1.0, 1.0 / np.maximum(length, 1e-12), 1.0)
    fwd, right = fwd * shrink, right * shrink
    if p.MPC_VEL_MAN_SIDE >= 0:
        right = right * min(p.MPC_VEL_MAN_SIDE, vel_manual) / vel_manual
    if p.MPC_VEL_MAN_BACK >= 0:
        fwd = np.where(fwd < 0, fwd * min(p.MPC_VEL_MAN_BACK, vel_manual) / vel_manual, fwd)
    vx, vy = fwd * vel_manual, right * vel_manual
    if yaw_rad is not None:
        yaw = np.asarray(yaw_rad, dtype=float)
        if not np.all(np.isfinite(yaw)):
            raise ParamError("yaw_rad", "must be finite")
        c, sn = np.cos(yaw), np.sin(yaw)
        vx, vy = c * vx - sn * vy, sn * vx + c * vy
    thr = s[..., 3]
    thr_expo = expo_deadzone(thr, p.MPC_Z_MAN_EXPO, p.MPC_HOLD_DZ)
    vz = -thr_expo * np.where(thr < 0.0, p.MPC_Z_VEL_MAX_DN, p.MPC_Z_VEL_MAX_UP)
    vx, vy, vz = np.broadcast_arrays(vx, vy, vz)
    return np.stack([vx, vy, vz], axis=-1)
