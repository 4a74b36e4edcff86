"""Manual piloting as PX4 maps it: stick shaping, Acro / Stabilized / Position mode setpoints,
and a deterministic stick-input generator for manoeuvres.

Pure numpy: arrays in, arrays out, no state kept between calls (the two first-order filters PX4
applies in Stabilized and Position mode run over a whole time series when ``dt_s`` is given).

Sticks follow PX4's ``manual_control_setpoint`` (msg/ManualControlSetpoint.msg), each in [-1, 1]:

- roll: move right, positive roll rotation, right side down;
- pitch: move forward, *negative* pitch rotation, nose down;
- yaw: positive yaw rotation, clockwise seen from above;
- throttle: move up, positive thrust (-1 minimum, 0 centre, +1 full).

Arrays of sticks have the four axes last, in that order: ``(..., 4)`` = [roll, pitch, yaw,
throttle]. Body rates are FRD in rad/s, angles in rad, velocities in m/s (NED: z down).

Where the formulas come from (PX4-Autopilot source as stored in the public code index; files
change across PX4 versions, the version read is named where it matters):

- ``src/lib/mathlib/math/Functions.hpp`` (commit 000f5fdbbef9, header 2017-2022): ``expo``,
  ``superexpo``, ``deadzone``, ``expo_deadzone``.
- ``src/modules/mc_rate_control/MulticopterRateControl.cpp``, ``Run`` (the same mapping in both
  versions read: commit 8ab295e86874 with the old x/y/z/r stick names, and 00d281a512d1 with
  roll/pitch/yaw/throttle): Acro, ``man_rate_sp = {superexpo(roll, MC_ACRO_EXPO,
  MC_ACRO_SUPEXPO), superexpo(-pitch, ...), superexpo(yaw, MC_ACRO_EXPO_Y, MC_ACRO_SUPEXPOY)}
  .emult(radians(MC_ACRO_{R,P,Y}_MAX))``, thrust ``(throttle + 1) / 2``.
- ``src/modules/mc_att_control/mc_att_control_main.cpp`` (header 2013-2025, the version that
  reads MPC_YAW_EXPO and MPC_HOLD_DZ), ``generate_attitude_setpoint``: Stabilized.
  ``v = (roll * tilt_max, -pitch * tilt_max)`` (each through the MC_MAN_TILT_TAU AlphaFilter),
  ``|v|`` limited to ``tilt_max = radians(MPC_MAN_TILT_MAX)``, ``q_sp_rp = AxisAngle(v0, v1, 0)``;
  yaw stick ``expo_deadzone(yaw, MPC_YAW_EXPO, MPC_HOLD_DZ)`` into StickYaw; thrust from
  ``throttle_curve`` (MPC_THR_CURVE 0: [-1, 0, 1] -> [MPC_MANTHR_MIN, hover, MPC_THR_MAX]).
- ``src/modules/flight_mode_manager/tasks/Utility/StickYaw.cpp`` (header 2020-2023):
  ``yawspeed_sp = AlphaFilter(tau = MPC_MAN_Y_TAU).update(stick * radians(MPC_MAN_Y_MAX))``;
  AlphaFilter (``src/lib/mathlib/math/filter/AlphaFilter.hpp``): ``alpha = dt / (tau + dt)``,
  ``y += alpha * (x - y)``.
- ``src/modules/flight_mode_manager/tasks/Utility/Sticks.cpp`` (the version with MPC_HOLD_DZ):
  ``positions = (pitch, roll, -throttle, yaw)``, each ``expo_deadzone``'d with MPC_XY_MAN_EXPO,
  MPC_Z_MAN_EXPO, MPC_YAW_EXPO and MPC_HOLD_DZ.
- ``tasks/ManualAltitude/FlightTaskManualAltitude.cpp`` ``_scaleSticks``: ``vz = vel_max_z *
  -throttle_expo`` with MPC_Z_VEL_MAX_DN below centre and MPC_Z_VEL_MAX_UP above.
- ``tasks/ManualPosition/FlightTaskManualPosition.cpp`` ``_scaleSticks``: ``(pitch, roll)`` expo'd,
  limited to unit length, times MPC_VEL_MANUAL, rotated by the heading; MPC_VEL_MAN_SIDE / BACK
  scaling as in ``tasks/Utility/StickAccelerationXY.cpp``. The default Position mode
  (MPC_POS_MODE 4, ManualAcceleration / StickAccelerationXY) maps the same shaped sticks to an
  acceleration with a drag of ``2 MPC_ACC_HOR / MPC_VEL_MANUAL``, whose steady state is this
  velocity; that transient is the position controller's business, not this module's.
- ``mc_rate_control/mc_acro_params.yaml`` (commits f781c2885af8, 0227117ffe33),
  ``mc_att_control/mc_att_control_params.c``, ``mc_pos_control/multicopter_{stabilized_mode,
  position_mode, altitude_mode, position_control_limits}_params.c``: the default values in
  :class:`Px4ManualParams`.

Acro defaults changed in PX4 v1.15 (PX4-Autopilot pull request 22098, "Beginner/control tuning
friendly Acro mode defaults"): 100 deg/s on all axes and no expo; earlier releases had
720 / 720 / 540 deg/s, expo 0.69 and superexpo 0.7 (:meth:`Px4ManualParams.legacy_acro`).

Integration with :class:`pipeline.sim.control.Px4LikeController`: Acro rates are rate setpoints
(``rate``); Stabilized gives the tilt quaternion ``q_tilt`` (combine ``q_sp = q_yaw(yaw_sp) *
q_tilt``, with the heading unlocked, i.e. ``yaw_sp`` = current yaw, while the yaw stick is out)
and ``yawspeed_rad_s`` as the ``attitude`` yaw feed-forward; Position gives the velocity
feed-forward for ``position`` (position hold when it is zero). The attitude controller limits
body rates to MC_ROLLRATE_MAX / MC_PITCHRATE_MAX / MC_YAWRATE_MAX (:attr:`Px4ManualParams.
rate_max_rad_s`), so a held full yaw stick spins at :func:`held_yaw_rate_rad_s`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from pipeline.common.errors import ParamError

STICK_AXES = ("roll", "pitch", "yaw", "throttle")
STICK_KINDS = ("hover", "roll_snap", "pitch_snap", "yaw_spin", "stop", "climb", "descend", "figure_eight")

# PX4 clamps the superexpo and deadzone shape parameters to 0.99 (Functions.hpp).
_PX4_SHAPE_CLAMP = 0.99
# Sticks within this of [-1, 1] are accepted (and clipped); float noise, not a pilot.
_STICK_TOL = 1e-9
# stick_profile aims full deflections this far past the end stop (the pilot pushes into it).
END_STOP_PUSH = 1.2

_COMMON_SNAP = {"amplitude", "sign", "hold_s"}
_SHAPE_KEYS: dict[str, set[str]] = {
    "hover": set(),
    "roll_snap": _COMMON_SNAP | {"gap_s", "count"},
    "pitch_snap": _COMMON_SNAP | {"gap_s", "count"},
    "yaw_spin": _COMMON_SNAP,
    "stop": _COMMON_SNAP,
    "climb": {"amplitude", "hold_s"},
    "descend": {"amplitude", "hold_s"},
    "figure_eight": {"amplitude", "sign", "period_s", "loops"},
}


# -- PX4's parameters ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Px4ManualParams:
    """PX4 parameters of the manual modes, named as PX4 names them, in PX4's units (deg, deg/s,
    s, m/s, normalised); converted to rad, rad/s on use (the ``*_rad*`` properties).

    Defaults are PX4's (v1.15 and later; see the module docstring for the files):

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


def _shape_param(v: object, name: str, lo: float, hi: float, hi_open: bool = False) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ParamError(name, f"must be a number, got {v!r}") from None
    ok = math.isfinite(f) and lo <= f and (f < hi if hi_open else f <= hi)
    if not ok:
        bracket = ")" if hi_open else "]"
        raise ParamError(name, f"must be in [{lo}, {hi}{bracket}, got {v!r}")
    return f


def _positive(v: object, name: str, allow_zero: bool = False) -> float:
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
    e = _shape_param(e, "e", 0.0, 1.0)
    return (1.0 - e) * x + e * x * x * x


def superexpo(value: npt.ArrayLike, e: float, g: float) -> np.ndarray:
    """PX4 ``math::superexpo``: ``expo(x, e) (1 - g) / (1 - |x| g)``, ``g`` clipped to 0.99 as
    PX4 does. g: 0 pure expo ... towards 1 only the stick ends matter. Full stick maps to +-1
    for every e and g. value: any shape, in [-1, 1]."""
    x = _as_sticks(value, "value")
    g = min(_shape_param(g, "g", 0.0, 1.0, hi_open=True), _PX4_SHAPE_CLAMP)
    return expo(x, e) * (1.0 - g) / (1.0 - np.abs(x) * g)


def deadzone(value: npt.ArrayLike, dz: float) -> np.ndarray:
    """PX4 ``math::deadzone``: ``(x - sign(x) dz) / (1 - dz)`` where ``|x| > dz``, else 0, with
    ``dz`` clipped to 0.99 as PX4 does: continuous, zero inside the deadzone, +-1 at full stick.
    value: any shape, in [-1, 1]; dz in [0, 1]."""
    x = _as_sticks(value, "value")
    dz = min(_shape_param(dz, "dz", 0.0, 1.0), _PX4_SHAPE_CLAMP)
    out = (x - np.sign(x) * dz) / (1.0 - dz)
    return np.where(np.abs(x) > dz, out, 0.0)


def expo_deadzone(value: npt.ArrayLike, e: float, dz: float) -> np.ndarray:
    """PX4 ``math::expo_deadzone``: ``expo(deadzone(x, dz), e)``."""
    return expo(deadzone(value, dz), e)


def alpha_filter(x: npt.ArrayLike, dt_s: float, tau_s: float, initial: float = 0.0) -> np.ndarray:
    """PX4's AlphaFilter over a time series (axis 0): ``alpha = dt / (tau + dt)``,
    ``y_k = y_{k-1} + alpha (x_k - y_{k-1})``, ``y_{-1} = initial``; ``tau = 0`` passes x through.

    x: (n, ...) samples ``dt_s`` apart. Returns the filtered (n, ...) array."""
    dt = _positive(dt_s, "dt_s")
    tau = _positive(tau_s, "tau_s", allow_zero=True)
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
    h = _shape_param(hover_thrust, "hover_thrust", 0.0, 1.0)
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


# -- stick-input generator ------------------------------------------------------------------------


def stick_profile(kind: str, duration_s: float, rate_hz: float, rng: np.random.Generator,
                  **shape: float) -> np.ndarray:
    """Stick inputs of one manoeuvre: (n, 4) [roll, pitch, yaw, throttle] in [-1, 1] at rate_hz,
    ``n = floor(duration_s * rate_hz)`` samples at ``t = k / rate_hz``. All sticks start centred
    (throttle 0 = hold altitude in Altitude/Position, hover thrust in Stabilized).

    A pilot's hand moves the stick towards the commanded position as a first-order lag:
    ``y_k = y_{k-1} + (1 - exp(-dt / tau_s)) (x_k - y_{k-1})``, ``y_{-1} = 0`` (10-90 % rise time
    ``tau_s ln 9``, 0.11 s at the default 0.05 s). A full deflection is pushed into the gimbal's
    end stop (aimed at ``END_STOP_PUSH`` = 1.2; the lag's state stops at +-1 like the stick), so
    it reaches exactly +-1 after ``tau_s ln(1.2 / 0.2)`` (0.09 s), stays there for ``hold_s`` and
    leaves the stop as soon as it is released. A partial deflection is commanded for ``hold_s``.

    kind (see ``STICK_KINDS``), with its shape keywords and defaults:

    - "hover": sticks centred (plus ``noise_std``).
    - "roll_snap", "pitch_snap": ``count`` (2) snaps of ``amplitude`` (1.0), alternating sign from
      ``sign`` (rng: +-1), each held ``hold_s`` (0.4 s), ``gap_s`` (0.6 s) centred in between.
    - "yaw_spin": full yaw stick (``amplitude`` 1.0) of ``sign`` (rng) held ``hold_s`` (2.0 s): the
      yaw rate settles at :func:`held_yaw_rate_rad_s` (Stabilized/Position) or MC_ACRO_Y_MAX.
    - "stop": full forward pitch stick (``sign`` +1; -1 backward) for ``hold_s`` (3.0 s), then
      centred: Position mode brakes hard to a stop.
    - "climb", "descend": throttle stick to +-``amplitude`` (1.0: MPC_Z_VEL_MAX_UP / _DN) for
      ``hold_s`` (2.0 s), then centred.
    - "figure_eight": pitch ``A cos(w t)``, roll ``A cos(2 w t)`` (``amplitude`` A 0.6, ``period_s``
      8.0, w = 2 pi / period) for ``loops`` (1) periods, then centred: in Position mode the
      velocity integrates to about the lemniscate ``(sin w t, sin(2 w t) / 2)`` (the stick expo
      bends it a little). ``sign`` (rng) mirrors it.

    Common keywords: ``start_s`` (rng: uniform 0.2 ... 0.6 s) when the manoeuvre begins;
    ``tau_s`` (0.05 s) the hand's time constant (0 = instantaneous); ``noise_std`` (0.0) white
    stick noise added before the lag (hand tremor). The manoeuvre must end by ``duration_s``.

    rng: numpy Generator; the same seed gives the same array. Raises ParamError (a ValueError)
    for an unknown kind or keyword, or values out of range."""
    if kind not in STICK_KINDS:
        raise ParamError("kind", f"must be one of {', '.join(STICK_KINDS)}, got {kind!r}")
    duration = _positive(duration_s, "duration_s")
    rate = _positive(rate_hz, "rate_hz")
    if not isinstance(rng, np.random.Generator):
        raise ParamError("rng", f"must be a numpy.random.Generator, got {type(rng).__name__}")
    n = int(math.floor(duration * rate + 1e-9))
    if n < 1:
        raise ParamError("duration_s", f"{duration} s at {rate} Hz gives no sample")
    allowed = _SHAPE_KEYS[kind] | {"start_s", "tau_s", "noise_std"}
    unknown = sorted(set(shape) - allowed)
    if unknown:
        raise ParamError("shape", f"{kind!r} takes {', '.join(sorted(allowed))}; unknown: {', '.join(unknown)}")

    # Draw every random quantity up front, in a fixed order, so keywords do not shift the stream.
    draw_start = float(rng.uniform(0.2, 0.6))
    draw_sign = 1.0 if rng.random() < 0.5 else -1.0
    start = _positive(shape.get("start_s", draw_start), "start_s", allow_zero=True)
    tau = _positive(shape.get("tau_s", 0.05), "tau_s", allow_zero=True)
    noise_std = _positive(shape.get("noise_std", 0.0), "noise_std", allow_zero=True)
    sign = shape.get("sign", draw_sign if kind != "stop" else 1.0)
    if sign not in (1, -1, 1.0, -1.0):
        raise ParamError("sign", f"must be +1 or -1, got {sign!r}")
    sign = float(sign)
    dt = 1.0 / rate
    t = np.arange(n) * dt
    target = np.zeros((n, 4))
    reach = tau * math.log(END_STOP_PUSH / (END_STOP_PUSH - 1.0))

    def amp(default: float) -> float:
        a = _shape_param(shape.get("amplitude", default), "amplitude", 0.0, 1.0)
        if a == 0.0:
            raise ParamError("amplitude", "must be in (0, 1], got 0")
        return a

    def pulse(axis: int, t0: float, a: float, hold: float) -> float:
        """Command axis to a from t0; full deflection is pushed into the end stop. Returns release."""
        t_rel = t0 + (reach if abs(a) >= 1.0 else 0.0) + hold
        on = (t >= t0 - 1e-12) & (t < t_rel - 1e-12)
        target[on, axis] = np.sign(a) * (END_STOP_PUSH if abs(a) >= 1.0 else abs(a))
        return t_rel

    end = 0.0  # "hover": no manoeuvre
    if kind in ("roll_snap", "pitch_snap"):
        axis = 0 if kind == "roll_snap" else 1
        a = amp(1.0)
        hold = _positive(shape.get("hold_s", 0.4), "hold_s")
        gap = _positive(shape.get("gap_s", 0.6), "gap_s", allow_zero=True)
        count = shape.get("count", 2)
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
            raise ParamError("count", f"must be an integer >= 1, got {count!r}")
        t0 = start
        for i in range(int(count)):
            end = pulse(axis, t0, a * sign * (-1.0) ** i, hold)
            t0 = end + gap
    elif kind == "yaw_spin":
        end = pulse(2, start, amp(1.0) * sign, _positive(shape.get("hold_s", 2.0), "hold_s"))
    elif kind == "stop":
        end = pulse(1, start, amp(1.0) * sign, _positive(shape.get("hold_s", 3.0), "hold_s"))
    elif kind in ("climb", "descend"):
        direction = 1.0 if kind == "climb" else -1.0
        end = pulse(3, start, amp(1.0) * direction, _positive(shape.get("hold_s", 2.0), "hold_s"))
    elif kind == "figure_eight":
        a = amp(0.6)
        period = _positive(shape.get("period_s", 8.0), "period_s")
        loops = _positive(shape.get("loops", 1), "loops")
        end = start + loops * period
        on = (t >= start - 1e-12) & (t < end - 1e-12)
        w = 2.0 * math.pi / period
        tl = t[on] - start
        target[on, 1] = a * np.cos(w * tl)
        target[on, 0] = sign * a * np.cos(2.0 * w * tl)
    if end > duration + 1e-9:
        raise ParamError("duration_s", f"{kind!r} needs {end:.3f} s (start {start:.3f} s), got {duration} s")

    if noise_std > 0:
        target = target + rng.normal(0.0, noise_std, size=target.shape)
    return _hand_lag(target, 1.0 - math.exp(-dt / tau) if tau > 0 else 1.0)


def _hand_lag(target: np.ndarray, alpha: float) -> np.ndarray:
    """First-order lag towards target, (n, k) (k sticks, each from 0), the stick stopped at +-1 (its
    end stops): ``y_i = clip(y_{i-1} + alpha (target_i - y_{i-1}), -1, 1)``.

    A recursion, so a loop; it runs per stick on Python floats (the same IEEE double operations
    as numpy's, in the same order, without a numpy call per sample), which makes it several
    times faster than clipping a row array per sample."""
    out = np.empty_like(target)
    for a in range(target.shape[1]):
        if not target[:, a].any():                    # a stick left centred stays exactly at 0
            out[:, a] = 0.0
            continue
        y, col = 0.0, []
        for x in target[:, a].tolist():
            y = min(max(y + alpha * (x - y), -1.0), 1.0)
            col.append(y)
        out[:, a] = col
    return out


def stick_time_s(n: int, rate_hz: float) -> np.ndarray:
    """Sample times of a :func:`stick_profile` array, s: (n,) ``k / rate_hz``."""
    return np.arange(int(n)) / _positive(rate_hz, "rate_hz")
