"""PX4-like multicopter control, batched over flights.

The cascade mirrors PX4's mc_pos_control / mc_att_control / mc_rate_control / control_allocator:

position (P) -> velocity (PID) -> acceleration -> thrust vector and attitude setpoint ->
attitude (quaternion P with yaw weighting, as PX4's AttitudeControl) -> body-rate setpoint
(the logged ``*_rate_sp``) -> rate PID (D on the measurement) -> normalised torque ->
allocation (pseudo-inverse, PX4's sequential desaturation: roll/pitch first, yaw given up
first) -> motor commands u in [0, 1].

Shapes: B flights, N motors. Rates in rad/s, positions in m (NED), times in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.sim import quaternion as Q
from pipeline.sim.airframes import G, Airframe, allocation_matrix
from pipeline.sim.config import ControlGains

_EZ = np.array([0.0, 0.0, 1.0])


def _lpf_alpha(cutoff_hz: float, dt: float) -> float:
    if cutoff_hz <= 0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (dt + rc)


@dataclass
class ControllerState:
    rate_int: np.ndarray  # (B, 3) rate integrator, normalised torque
    vel_int: np.ndarray  # (B, 3) velocity integrator, m/s^2
    vel_prev: np.ndarray  # (B, 3) for the velocity D term
    rate_prev: np.ndarray  # (B, 3) filtered rate at the previous step
    dgyro: np.ndarray  # (B, 3) filtered angular acceleration, rad/s^2


def desaturation_gain(u: np.ndarray, d: np.ndarray, lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    """PX4's computeDesaturationGain, per flight: the gain k so that u + k d leaves the
    [lo, hi] box as little as possible. u, d: (B, N) -> (B,)."""
    active = np.abs(d) > 1e-6
    safe_d = np.where(active, d, 1.0)
    k_lo = np.where(active & (u < lo), (lo - u) / safe_d, 0.0)
    k_hi = np.where(active & (u > hi), (hi - u) / safe_d, 0.0)
    k = np.concatenate([k_lo, k_hi], axis=1)
    return np.minimum(k.min(axis=1), 0.0) + np.maximum(k.max(axis=1), 0.0)


def desaturate(u: np.ndarray, d: np.ndarray, increase_only: bool = False, lo: float = 0.0,
               hi: float = 1.0) -> np.ndarray:
    """PX4's desaturateActuators: shift u along d to reduce saturation (twice, second at 0.5)."""
    g = desaturation_gain(u, d, lo, hi)
    if increase_only:
        g = np.maximum(g, 0.0)
    u = u + g[:, None] * d
    g2 = 0.5 * desaturation_gain(u, d, lo, hi)
    if increase_only:
        g2 = np.maximum(g2, 0.0)
    return u + g2[:, None] * d


class Px4LikeController:
    """The cascade for one airframe; ``step`` advances it by one rate-loop period."""

    def __init__(self, airframe: Airframe, gains: ControlGains, dt: float, gyro_cutoff_hz: float):
        self.af = airframe
        self.g = gains
        self.dt = dt
        self.mix = allocation_matrix(airframe)  # (N, 4)
        self.hover_u = airframe.hover_command()
        self.rate_max = np.radians(np.asarray(gains.rate_max_deg_s))
        self.alpha_gyro = _lpf_alpha(gyro_cutoff_hz, dt)  # or (B, 1) per flight
        self.rate_gain = 1.0  # or (B, 1): factor on the rate loop's P, I and D per flight
        self.alpha_d = _lpf_alpha(gains.dterm_cutoff_hz, dt)
        yaw_w = min(max(gains.yaw_weight, 0.0), 1.0)
        self.yaw_w = yaw_w
        att_p = np.asarray(gains.att_p, dtype=float).copy()
        if yaw_w > 1e-4:
            att_p[2] /= yaw_w  # as PX4's AttitudeControl::setProportionalGain
        self.att_p = att_p
        self.tilt_max = math.radians(gains.tilt_max_deg)

    def init_state(self, B: int) -> ControllerState:
        z = lambda: np.zeros((B, 3))
        return ControllerState(z(), z(), z(), z(), z())

    # -- outer loops ------------------------------------------------------------------
    def position(self, st: ControllerState, pos, vel, pos_sp, vel_ff, yaw_sp, on_ground):
        """Position and velocity control -> (attitude setpoint q_sp (B, 4), thrust (B,))."""
        g = self.g
        vel_sp = np.asarray(g.pos_p) * (pos_sp - pos) + vel_ff
        vxy = np.linalg.norm(vel_sp[:, :2], axis=1, keepdims=True)
        vel_sp[:, :2] *= np.minimum(1.0, g.vel_max_xy_ms / np.maximum(vxy, 1e-9))
        vel_sp[:, 2] = np.clip(vel_sp[:, 2], -g.vel_max_up_ms, g.vel_max_down_ms)
        vel_err = vel_sp - vel
        acc_d = (vel - st.vel_prev) / self.dt
        st.vel_prev = vel.copy()
        air = ~on_ground[:, None]
        st.vel_int = np.where(air, np.clip(st.vel_int + vel_err * np.asarray(g.vel_i) * self.dt,
                                           -g.vel_int_lim, g.vel_int_lim), st.vel_int)
        acc_sp = np.asarray(g.vel_p) * vel_err + st.vel_int - np.asarray(g.vel_d) * acc_d
        # PX4 PositionControl::_accelerationControl
        body_z = np.stack([-acc_sp[:, 0], -acc_sp[:, 1], np.full(len(acc_sp), G)], axis=1)
        body_z /= np.linalg.norm(body_z, axis=1, keepdims=True)
        body_z = self._limit_tilt(body_z)
        coll = acc_sp[:, 2] * (self.hover_u / G) - self.hover_u
        coll = coll / np.maximum(body_z[:, 2], 1e-3)
        coll = np.minimum(coll, -g.thr_min)
        thrust = np.clip(-coll, g.thr_min, g.thr_max)
        return self._body_z_to_q(body_z, yaw_sp), thrust

    def _limit_tilt(self, body_z):
        cos_t = np.clip(body_z[:, 2], -1.0, 1.0)
        ang = np.arccos(cos_t)
        over = ang > self.tilt_max
        if not np.any(over):
            return body_z
        horiz = body_z - cos_t[:, None] * _EZ[None, :]
        hn = np.linalg.norm(horiz, axis=1, keepdims=True)
        horiz = horiz / np.maximum(hn, 1e-9)
        limited = math.cos(self.tilt_max) * _EZ[None, :] + math.sin(self.tilt_max) * horiz
        return np.where(over[:, None], limited, body_z)

    @staticmethod
    def _body_z_to_q(body_z, yaw):
        """PX4 bodyzToAttitude: attitude with body z along body_z and the given yaw."""
        y_c = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], axis=1)
        body_x = np.cross(y_c, body_z)
        body_x = np.where(body_z[:, 2:3] < 0, -body_x, body_x)
        body_x /= np.maximum(np.linalg.norm(body_x, axis=1, keepdims=True), 1e-9)
        body_y = np.cross(body_z, body_x)
        R = np.stack([body_x, body_y, body_z], axis=2)  # columns
        return Q.from_dcm(R)

    def attitude(self, q, q_sp, yawrate_ff):
        """PX4 AttitudeControl::update -> body-rate setpoint (B, 3), rad/s."""
        e_z = Q.dcm_z(q)
        e_z_d = Q.dcm_z(q_sp)
        qd_red = Q.from_two_vectors(e_z, e_z_d)
        degenerate = (np.abs(qd_red[:, 1]) > 1 - 1e-5) | (np.abs(qd_red[:, 2]) > 1 - 1e-5)
        qd_red = np.where(degenerate[:, None], q_sp, Q.mul(qd_red, q))
        q_mix = Q.canonical(Q.mul(Q.conj(qd_red), q_sp))
        w = np.clip(q_mix[:, 0], -1.0, 1.0)
        z = np.clip(q_mix[:, 3], -1.0, 1.0)
        yaw_part = np.stack([np.cos(self.yaw_w * np.arccos(w)), np.zeros_like(w), np.zeros_like(w),
                             np.sin(self.yaw_w * np.arcsin(z))], axis=1)
        qd = Q.mul(qd_red, yaw_part)
        qe = Q.canonical(Q.mul(Q.conj(q), qd))
        rate_sp = 2.0 * qe[:, 1:] * self.att_p[None, :]
        # yaw-rate feed-forward: world z expressed in body, times the yaw speed
        world_z_body = Q.dcm_z(Q.conj(q))
        rate_sp = rate_sp + world_z_body * yawrate_ff[:, None]
        return np.clip(rate_sp, -self.rate_max, self.rate_max)

    # -- inner loop -------------------------------------------------------------------
    def filter_gyro(self, st: ControllerState, gyro_raw, rate_filt_prev):
        """First-order low-pass of the gyro; also updates the filtered derivative for the D term."""
        rate = rate_filt_prev + self.alpha_gyro * (gyro_raw - rate_filt_prev)
        dg = (rate - st.rate_prev) / self.dt
        st.dgyro = st.dgyro + self.alpha_d * (dg - st.dgyro)
        st.rate_prev = rate
        return rate

    def rate(self, st: ControllerState, rate, rate_sp, on_ground):
        """PX4 RateControl::update -> normalised torque (B, 3)."""
        g = self.g
        err = rate_sp - rate
        k = self.rate_gain  # 1, or (B, 1) per-flight gain factors (domain randomisation)
        torque = k * (np.asarray(g.rate_p) * err) + st.rate_int - k * (np.asarray(g.rate_d) * st.dgyro)
        i_factor = np.maximum(0.0, 1.0 - (err / math.radians(400.0)) ** 2)
        new_int = np.clip(st.rate_int + k * (i_factor * np.asarray(g.rate_i) * err) * self.dt,
                          -np.asarray(g.rate_int_lim), np.asarray(g.rate_int_lim))
        st.rate_int = np.where(on_ground[:, None], 0.0, new_int)
        return torque

    def allocate(self, torque, thrust):
        """PX4 ControlAllocationSequentialDesaturation (airmode off) -> u (B, N) in [0, 1]."""
        mix = self.mix
        u = (torque[:, 0:1] * mix[None, :, 0] + torque[:, 1:2] * mix[None, :, 1]
             + thrust[:, None] * mix[None, :, 3])
        down = -np.broadcast_to(mix[None, :, 3], u.shape)  # reduce-thrust direction
        u = desaturate(u, down, increase_only=True)
        u = desaturate(u, np.broadcast_to(mix[None, :, 0], u.shape))
        u = desaturate(u, np.broadcast_to(mix[None, :, 1], u.shape))
        # mixYaw: add yaw, give it up to unsaturate (with 15 % head-room above max), then thrust.
        yaw_col = np.broadcast_to(mix[None, :, 2], u.shape)
        u = u + torque[:, 2:3] * yaw_col
        u = desaturate(u, yaw_col, hi=1.15)
        u = desaturate(u, down, increase_only=True)
        return np.clip(u, 0.0, 1.0)
