"""Airframes: rotor geometry (PX4 numbering), mass properties and motor constants.

Frames: body FRD (x forward, y right, z down). Rotor positions are given in metres in the body
x-y plane; ``spin`` is +1 for a rotor turning clockwise seen from above (a positive rotation
about body z, which is down) and -1 for counter-clockwise. A CW rotor's drag torque on the body
is therefore negative about z.

Built-in airframes (REFERENCE.md sections 3 and 4):

``typhoon_h480``
    PX4 hexa-x (airframe 6011), the Gazebo-classic Typhoon H480: arm 0.243 m, mass 2.665 kg,
    base-link inertia diag(0.011, 0.015, 0.021) kg m^2, thrust 8.54858e-6 w^2 N, rotor yaw
    moment 0.06 F, motor lag 0.0125 s up / 0.025 s down, w_max 1500 rad/s,
    w_ref = 1500 u + 100 rad/s.
``quad_x``
    PX4 quad-x (airframe 4001) numbering from REFERENCE.md section 3. Mass, inertia and motor
    constants are those of PX4's Gazebo-classic ``iris`` model (mass 1.5 kg, inertia
    diag(0.029125, 0.029125, 0.055225) kg m^2, motor constant 5.84e-6, w_max 1100 rad/s,
    w_ref = 1000 u + 100). They are not in REFERENCE.md; they are set in params.yaml and can be
    changed there. The arm is the mean iris arm (0.255 m), placed on the symmetric X.

Any other planar layout is given in params as a table of rotors (``x``, ``y`` in metres,
``spin`` +1/-1), see :func:`airframe_from_params`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

import numpy as np

from pipeline.common.errors import ParamError

G = 9.8066  # m/s^2, as in PX4's Gazebo worlds (REFERENCE.md section 4)

# Unit-vector layouts exactly as REFERENCE.md section 3 (x forward, y right; spin +1 = CW).
HEXA_X_LAYOUT = (
    (0.0, 1.0, +1),  # 1 right, CW
    (0.0, -1.0, -1),  # 2 left, CCW
    (0.866, -0.5, +1),  # 3 front left, CW
    (-0.866, 0.5, -1),  # 4 rear right, CCW
    (0.866, 0.5, -1),  # 5 front right, CCW
    (-0.866, -0.5, +1),  # 6 rear left, CW
)
QUAD_X_LAYOUT = (
    (0.707, 0.707, -1),  # 1 front right, CCW
    (-0.707, -0.707, -1),  # 2 rear left, CCW
    (0.707, -0.707, +1),  # 3 front left, CW
    (-0.707, 0.707, +1),  # 4 rear right, CW
)


@dataclass(frozen=True)
class Airframe:
    """A multirotor: geometry, mass properties and motor model.

    Attributes (units in names or here):
        name: airframe name.
        rotor_xy_m: (N, 2) rotor positions in the body x-y plane, metres.
        spin: (N,) +1 for CW seen from above, -1 for CCW.
        mass_kg: total vehicle mass.
        inertia_kgm2: (3,) principal moments of inertia about body x, y, z.
        k_thrust: thrust per rotor F = k_thrust * w^2 (N, w in rad/s).
        k_moment: rotor drag (yaw) moment = k_moment * F (N m per N).
        k_moment_alloc: the moment ratio the controller's allocation assumes.
        tau_up_s, tau_down_s: first-order motor time constants when speeding up / down.
        w_max_rad_s: maximum rotor speed.
        cmd_slope_rad_s, cmd_offset_rad_s: command map w_ref = slope * u + offset, u in [0, 1].
        axial_zero_speed_ms: axial airspeed at which thrust falls to zero (linear fall-off).
        rotor_drag_coef: in-plane rotor drag = coef * |w| * v_perp (N per (rad/s * m/s)).
        body_drag_coef: quadratic body drag 0.5 rho Cd A, N per (m/s)^2.
    """

    name: str
    rotor_xy_m: np.ndarray
    spin: np.ndarray
    mass_kg: float
    inertia_kgm2: np.ndarray
    k_thrust: float
    k_moment: float
    k_moment_alloc: float
    tau_up_s: float
    tau_down_s: float
    w_max_rad_s: float
    cmd_slope_rad_s: float
    cmd_offset_rad_s: float
    axial_zero_speed_ms: float = 25.0
    rotor_drag_coef: float = 8.06428e-4
    body_drag_coef: float = 0.05

    @property
    def n_motors(self) -> int:
        return int(self.spin.shape[0])

    def effectiveness(self, k_moment: float | None = None) -> np.ndarray:
        """Effectiveness matrix E, shape (4, N): [roll, pitch, yaw (N m), thrust (N)] per N of
        rotor thrust. Thrust is counted positive upwards (along -z body)."""
        km = self.k_moment if k_moment is None else k_moment
        x, y = self.rotor_xy_m[:, 0], self.rotor_xy_m[:, 1]
        return np.stack([-y, x, -self.spin * km, np.ones_like(x)])

    def hover_speed_rad_s(self) -> float:
        """Rotor speed at which N equal rotors carry the vehicle's weight (rad/s)."""
        return float(np.sqrt(self.mass_kg * G / (self.n_motors * self.k_thrust)))

    def hover_command(self) -> float:
        """Normalised motor command u in [0, 1] that gives the hover speed."""
        return (self.hover_speed_rad_s() - self.cmd_offset_rad_s) / self.cmd_slope_rad_s

    def thrust_to_weight(self) -> float:
        return self.n_motors * self.k_thrust * self.w_max_rad_s**2 / (self.mass_kg * G)


_SCALARS = (
    "mass_kg",
    "k_thrust",
    "k_moment",
    "k_moment_alloc",
    "tau_up_s",
    "tau_down_s",
    "w_max_rad_s",
    "cmd_slope_rad_s",
    "cmd_offset_rad_s",
    "axial_zero_speed_ms",
    "rotor_drag_coef",
    "body_drag_coef",
)
_POSITIVE = ("mass_kg", "k_thrust", "tau_up_s", "tau_down_s", "w_max_rad_s", "cmd_slope_rad_s",
             "axial_zero_speed_ms")

BUILTIN_AIRFRAMES: dict[str, dict[str, Any]] = {
    "typhoon_h480": {
        "layout": "hexa_x",
        "arm_m": 0.243,
        "mass_kg": 2.665,
        "inertia_kgm2": [0.011, 0.015, 0.021],
        "k_thrust": 8.54858e-6,
        "k_moment": 0.06,
        "k_moment_alloc": 0.05,
        "tau_up_s": 0.0125,
        "tau_down_s": 0.025,
        "w_max_rad_s": 1500.0,
        "cmd_slope_rad_s": 1500.0,
        "cmd_offset_rad_s": 100.0,
        "axial_zero_speed_ms": 25.0,
        "rotor_drag_coef": 8.06428e-4,
        "body_drag_coef": 0.05,
    },
    "quad_x": {
        "layout": "quad_x",
        "arm_m": 0.255,
        "mass_kg": 1.5,
        "inertia_kgm2": [0.029125, 0.029125, 0.055225],
        "k_thrust": 5.84e-6,
        "k_moment": 0.06,
        "k_moment_alloc": 0.05,
        "tau_up_s": 0.0125,
        "tau_down_s": 0.025,
        "w_max_rad_s": 1100.0,
        "cmd_slope_rad_s": 1000.0,
        "cmd_offset_rad_s": 100.0,
        "axial_zero_speed_ms": 25.0,
        "rotor_drag_coef": 8.06428e-4,
        "body_drag_coef": 0.05,
    },
}

_LAYOUTS = {"hexa_x": HEXA_X_LAYOUT, "quad_x": QUAD_X_LAYOUT}


def _layout_rows(name: str, spec: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    where = f"airframes.{name}"
    if "rotors" in spec:
        rows = spec["rotors"]
        if not isinstance(rows, (list, tuple)) or len(rows) < 3:
            raise ParamError(f"{where}.rotors", "must be a list of at least 3 rotors {x, y, spin}")
        xy, spin = [], []
        for i, row in enumerate(rows, start=1):
            try:
                xy.append((float(row["x"]), float(row["y"])))
                s = int(row["spin"])
            except (KeyError, TypeError, ValueError) as exc:
                raise ParamError(f"{where}.rotors[{i}]", f"needs numeric x, y (m) and spin (+1/-1): {exc}")
            if s not in (-1, 1):
                raise ParamError(f"{where}.rotors[{i}].spin", f"must be +1 (CW) or -1 (CCW), got {s}")
            spin.append(s)
        return np.asarray(xy, dtype=np.float64), np.asarray(spin, dtype=np.float64)
    layout = spec.get("layout")
    if layout not in _LAYOUTS:
        raise ParamError(f"{where}.layout", f"unknown layout {layout!r} (known: {sorted(_LAYOUTS)}, or give 'rotors')")
    arm = float(spec.get("arm_m", 0.0))
    if not arm > 0:
        raise ParamError(f"{where}.arm_m", f"must be > 0, got {spec.get('arm_m')!r}")
    table = np.asarray(_LAYOUTS[layout], dtype=np.float64)
    return table[:, :2] * arm, table[:, 2].copy()


def airframe_from_params(name: str, airframes: Mapping[str, Any] | None = None,
                         overrides: Mapping[str, Any] | None = None) -> Airframe:
    """Build an :class:`Airframe` by name.

    ``airframes`` is the ``airframes`` block of params.yaml (name -> spec); built-in specs fill
    missing names and keys. A spec has either ``layout`` (``hexa_x``/``quad_x``) and ``arm_m``,
    or ``rotors``: a list of ``{x, y, spin}`` (metres, +1 CW / -1 CCW) in PX4 motor order.
    ``overrides`` replaces scalar fields (used by domain randomisation and payload).
    Raises :class:`ParamError` naming the parameter for unknown names or bad values.
    """
    known = dict(BUILTIN_AIRFRAMES)
    for k, v in (airframes or {}).items():
        known[k] = {**BUILTIN_AIRFRAMES.get(k, {}), **(v or {})}
    if name not in known:
        raise ParamError("airframe", f"unknown airframe {name!r} (known: {sorted(known)})")
    spec = dict(known[name])
    allowed = set(_SCALARS) | {"layout", "arm_m", "rotors", "inertia_kgm2"}
    unknown = set(spec) - allowed
    if unknown:
        raise ParamError(f"airframes.{name}", f"unknown keys {sorted(unknown)}")
    xy, spin = _layout_rows(name, spec)
    values: dict[str, float] = {}
    for key in _SCALARS:
        if key not in spec:
            raise ParamError(f"airframes.{name}.{key}", "missing")
        try:
            values[key] = float(spec[key])
        except (TypeError, ValueError):
            raise ParamError(f"airframes.{name}.{key}", f"must be a number, got {spec[key]!r}")
        if not np.isfinite(values[key]):
            raise ParamError(f"airframes.{name}.{key}", f"must be finite, got {spec[key]!r}")
    for key in _POSITIVE:
        if not values[key] > 0:
            raise ParamError(f"airframes.{name}.{key}", f"must be > 0, got {values[key]}")
    try:
        inertia = np.asarray(spec.get("inertia_kgm2"), dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise ParamError(f"airframes.{name}.inertia_kgm2", "must be three numbers [Jxx, Jyy, Jzz] (kg m^2)")
    if not np.all(inertia > 0):
        raise ParamError(f"airframes.{name}.inertia_kgm2", f"must be positive, got {inertia.tolist()}")
    af = Airframe(name=name, rotor_xy_m=xy, spin=spin, inertia_kgm2=inertia, **values)
    if overrides:
        af = with_overrides(af, overrides)
    if af.thrust_to_weight() <= 1.0:
        raise ParamError(f"airframes.{name}", f"cannot hover: thrust/weight {af.thrust_to_weight():.2f} <= 1")
    return af


def with_overrides(af: Airframe, overrides: Mapping[str, Any]) -> Airframe:
    """Return a copy of ``af`` with some fields replaced (values validated for sign)."""
    names = {f.name for f in fields(Airframe)}
    bad = set(overrides) - names
    if bad:
        raise ParamError("airframe overrides", f"unknown fields {sorted(bad)}")
    out = replace(af, **overrides)
    if not out.mass_kg > 0:
        raise ParamError("mass_kg", f"must be > 0, got {out.mass_kg}")
    if not np.all(np.asarray(out.inertia_kgm2) > 0):
        raise ParamError("inertia_kgm2", "must be positive")
    return out


def allocation_matrix(af: Airframe) -> np.ndarray:
    """PX4-style normalised mixing matrix, shape (N, 4), columns [roll, pitch, yaw, thrust].

    The pseudo-inverse of the effectiveness matrix (with the allocation's moment ratio), then
    normalised as PX4's ControlAllocationPseudoInverse does for multirotors: roll and pitch share
    one scale (RMS over N/2 actuators), yaw is scaled by its column maximum, and thrust so that a
    collective command of 1 asks every motor for 1.
    """
    return _pinv_mix(af)[0]


def _pinv_mix(af: Airframe, removed: tuple = ()) -> tuple[np.ndarray, np.ndarray]:
    """(normalised mix (N, 4), the scale [rp, rp, yaw, thrust] (4,)): the pseudo-inverse of the
    effectiveness (the columns ``removed``, 0-based, zeroed first) divided by the scale of the full matrix."""
    E = af.effectiveness(af.k_moment_alloc)
    scale = _mix_scale(af, np.linalg.pinv(E))
    if removed:
        E = E.copy()
        E[:, list(removed)] = 0.0
    return np.linalg.pinv(E) / scale[None, :], scale


def _mix_scale(af: Airframe, mix: np.ndarray) -> np.ndarray:
    """PX4's normalisation scale of a pseudo-inverse mix (N, 4) of all N motors."""
    n = af.n_motors
    roll_s = np.sqrt(np.sum(mix[:, 0] ** 2) / (n / 2.0))
    pitch_s = np.sqrt(np.sum(mix[:, 1] ** 2) / (n / 2.0))
    rp = max(roll_s, pitch_s)
    yaw_s = np.max(mix[:, 2])
    thr_s = np.mean(np.abs(mix[:, 3]))
    return np.array([rp, rp, yaw_s, thr_s])


def failed_motor_allocation(af: Airframe, motor: int) -> np.ndarray:
    """The mixing matrix (N, 4) after PX4 removes motor ``motor`` (PX4 number, 1..N) from the
    allocation, as its ``CA_FAILURE_MODE`` 1 does: the motor's column of the effectiveness matrix is
    zeroed and the pseudo-inverse recomputed, keeping the normalisation scale of the full matrix
    (PX4's ControlAllocator recomputes the scale only on a configuration update, not on a motor
    failure). The removed motor's row is zero (it is commanded 0). With N - 1 motors left the
    matrix may be rank-deficient (a quad: roll, pitch, yaw and thrust from 3 motors); the
    pseudo-inverse then gives the least-squares allocation, and PX4's desaturation gives up yaw first."""
    if not 1 <= int(motor) <= af.n_motors:
        raise ParamError("motor", f"must be a motor 1..{af.n_motors}, got {motor}")
    return _clean(_pinv_mix(af, (int(motor) - 1,))[0])


def _clean(mix: np.ndarray) -> np.ndarray:
    mix[np.abs(mix) < 1e-12] = 0.0
    return mix


def failed_motor_redistribution(af: Airframe, motor: int) -> tuple[np.ndarray, np.ndarray]:
    """For the allocation without motor ``motor`` (1..N): (``E_n`` (4, N) the normalised
    effectiveness, what a command u (N,) produces in [roll, pitch, yaw, thrust] command units;
    ``mixes`` (N, N, 4), ``mixes[j]`` the mix without ``motor`` and motor j + 1 as well (the same
    normalisation)). The allocation re-allocates on the other motors what a motor held at its lower
    bound cannot give (:meth:`pipeline.sim.control.Px4LikeController.allocate`)."""
    i = int(motor) - 1
    E = af.effectiveness(af.k_moment_alloc)
    scale = _mix_scale(af, np.linalg.pinv(E))
    E_n = scale[:, None] * E
    E_n[:, i] = 0.0
    mixes = np.stack([_clean(_pinv_mix(af, (i, j) if j != i else (i,))[0]) for j in range(af.n_motors)])
    return E_n, mixes
