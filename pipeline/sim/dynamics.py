"""Rigid-body and rotor physics, batched over flights.

6-DOF rigid body, quaternion attitude (body FRD -> world NED), rotor thrust k w^2 with a linear
fall-off with axial airspeed, rotor yaw moment k_M F opposite to the spin, in-plane rotor drag
and quadratic body drag against the airspeed (wind included), first-order motor lag with
separate up/down time constants and speed limits, and a flat ground at z = 0 (NED).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from pipeline.sim import quaternion as Q
from pipeline.sim.airframes import G


@dataclass
class BodyState:
    pos: np.ndarray  # (B, 3) m, NED
    vel: np.ndarray  # (B, 3) m/s, NED
    q: np.ndarray  # (B, 4) body -> NED
    omega: np.ndarray  # (B, 3) rad/s, body FRD
    rotor_w: np.ndarray  # (B, N) rad/s
    on_ground: np.ndarray  # (B,) bool
    airborne_once: np.ndarray  # (B,) bool: has left the ground
    impact: np.ndarray  # (B,) bool: came back to the ground after take-off

    def keep_first(self, n: int) -> "BodyState":
        """The state of the first n flights (views)."""
        return BodyState(*(getattr(self, f.name)[:n] for f in dataclasses.fields(self)))


class Physics:
    """Physics of B flights of one airframe (per-flight mass, inertia and gains allowed).

    mass_kg (B,), inertia_kgm2 (B, 3), k_thrust (B,), k_moment (B,), tau_up_s / tau_down_s (B,),
    rotor_xy_m (N, 2), spin (N,), w_max_rad_s, cmd map, drag coefficients: scalars.
    """

    def __init__(self, airframe, mass_kg: np.ndarray, dt: float):
        af = airframe
        B = len(mass_kg)
        self.dt = dt
        self.mass = np.asarray(mass_kg, dtype=float)
        self.J = np.broadcast_to(np.asarray(af.inertia_kgm2, float), (B, 3)).copy()
        self.kT = np.full(B, af.k_thrust)
        self.kM = np.full(B, af.k_moment)
        self.x = af.rotor_xy_m[:, 0]
        self.y = af.rotor_xy_m[:, 1]
        self.spin = af.spin
        self.w_max = af.w_max_rad_s
        self.slope = af.cmd_slope_rad_s
        self.offset = af.cmd_offset_rad_s
        self.v_zero = af.axial_zero_speed_ms
        self.c_rotor = af.rotor_drag_coef
        self.c_body = af.body_drag_coef
        self.a_up = np.full(B, 1.0 - math.exp(-dt / af.tau_up_s))
        self.a_down = np.full(B, 1.0 - math.exp(-dt / af.tau_down_s))
        self.rotor_gain: np.ndarray | None = None  # (B, N) thrust factor per rotor, None = all 1

    def keep_first(self, n: int) -> None:
        """Keep the per-flight constants of the first n flights only (the others have ended)."""
        for name in ("mass", "J", "kT", "kM", "a_up", "a_down"):
            setattr(self, name, getattr(self, name)[:n])
        if self.rotor_gain is not None:
            self.rotor_gain = self.rotor_gain[:n]

    def initial_state(self, B: int, n_motors: int, yaw0: np.ndarray) -> BodyState:
        z = np.zeros((B, 3))
        q = Q.from_euler(np.zeros(B), np.zeros(B), yaw0)
        return BodyState(z.copy(), z.copy(), q, z.copy(), np.zeros((B, n_motors)),
                         np.ones(B, bool), np.zeros(B, bool), np.zeros(B, bool))

    def rotor_ref(self, u: np.ndarray) -> np.ndarray:
        """Commanded rotor speed (rad/s) from u in [0, 1]: w_ref = slope u + offset."""
        return np.minimum(np.maximum(self.slope * u + self.offset, 0.0), self.w_max)

    def step(self, s: BodyState, w_ref: np.ndarray, wind: np.ndarray, frozen: np.ndarray) -> None:
        """Advance the state by dt in place. ``frozen`` (B,) flights no longer move (ended)."""
        dt = self.dt
        B = len(w_ref)
        # Motors: first-order lag, time constant depends on direction.
        a = np.where(w_ref > s.rotor_w, self.a_up[:, None], self.a_down[:, None])
        rotor_w = np.minimum(np.maximum(s.rotor_w + a * (w_ref - s.rotor_w), 0.0), self.w_max)
        s.rotor_w = rotor_w

        R = Q.to_dcm(s.q)
        v_air = s.vel - wind
        v_air_b = np.einsum("bji,bj->bi", R, v_air)  # R^T v
        # thrust fall-off with the axial climb speed -v_air_b[:, 2]: 1 - (-v_z) / v_zero
        scale = np.minimum(np.maximum(1.0 + v_air_b[:, 2] / self.v_zero, 0.0), 1.0)
        F = self.kT[:, None] * rotor_w**2 * scale[:, None]  # (B, N) N
        if self.rotor_gain is not None:  # rotor-to-rotor spread (domain randomisation)
            F = F * self.rotor_gain
        thrust = np.add.reduce(F, axis=1)
        tau = np.empty((B, 3))
        tau[:, 0] = F @ -self.y
        tau[:, 1] = F @ self.x
        tau[:, 2] = -(self.kM[:, None] * F) @ self.spin
        # Forces: thrust along -z body, in-plane rotor drag, body drag, gravity.
        w_sum = np.add.reduce(rotor_w, axis=1)  # rotor speeds are >= 0: the sum of |w|
        f_b = np.empty((B, 3))
        f_b[:, :2] = (-self.c_rotor * w_sum)[:, None] * v_air_b[:, :2]
        f_b[:, 2] = -thrust
        f_w = np.einsum("bij,bj->bi", R, f_b)
        speed = Q.norm3(v_air)
        f_w = f_w - (self.c_body * speed)[:, None] * v_air
        acc = f_w / self.mass[:, None]
        acc[:, 2] += G
        # Rotation: J dw/dt = tau - w x (J w)
        domega = (tau - Q.cross(s.omega, self.J * s.omega)) / self.J

        vel = s.vel + acc * dt
        pos = s.pos + vel * dt
        omega = s.omega + domega * dt
        q = np.ascontiguousarray(Q.normalize_t(Q.mul_t(s.q.T, Q.from_rotvec_t(omega.T * dt))).T)

        # Ground contact at z = 0 (NED, so z > 0 is below ground).
        below = pos[:, 2] >= 0.0
        hit = below & s.airborne_once  # back on the ground after take-off: the flight ends
        landed = below
        if below.any():
            vel = np.where(landed[:, None], np.stack([np.zeros(len(vel)), np.zeros(len(vel)),
                                                       np.minimum(vel[:, 2], 0.0)], axis=1), vel)
            pos[:, 2] = np.where(landed, 0.0, pos[:, 2])
            resting = (landed & ~s.airborne_once)[:, None]  # not yet taken off: held in place
            omega = np.where(resting, 0.0, omega)
            q = np.where(resting, s.q, q)

        if frozen.any():
            live = ~frozen
            m = live[:, None]
            pos = np.where(m, pos, s.pos)
            vel = np.where(m, vel, s.vel)
            omega = np.where(m, omega, s.omega)
            q = np.where(m, q, s.q)
            landed = np.where(live, landed, s.on_ground)
            airborne = live & (pos[:, 2] < -0.05)
            hit = live & hit
        else:
            airborne = pos[:, 2] < -0.05
        s.pos, s.vel, s.omega, s.q, s.on_ground = pos, vel, omega, q, landed
        s.airborne_once = s.airborne_once | airborne
        s.impact = s.impact | hit
