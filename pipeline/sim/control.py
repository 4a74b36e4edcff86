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
from pipeline.sim.airframes import Airframe, G, allocation_matrix
from pipeline.sim.config import ControlGains

_EZ = np.array([0.0, 0.0, 1.0])
_RATE_I_CUT = math.radians(400.0)  # rate error (rad/s) at which the rate integrator stops integrating
# _TIMES_K @ q = q * (0, 0, 0, 1) (Hamilton product with the unit z quaternion) = [-q_z, q_y, -q_x, q_w],
# for quaternions q (4, B)
_TIMES_K = np.array([[0.0, 0.0, 0.0, -1.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])


def _lpf_alpha(cutoff_hz: float, dt: float) -> float:
    if cutoff_hz <= 0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (dt + rc)


def _clip(x: np.ndarray, lo, hi) -> np.ndarray:
    """``np.clip(x, lo, hi)`` for finite x, without np.clip's per-call overhead."""
    return np.minimum(np.maximum(x, lo), hi)


@dataclass
class ControllerState:
    rate_int: np.ndarray  # (B, 3) rate integrator, normalised torque
    vel_int: np.ndarray  # (B, 3) velocity integrator, m/s^2
    vel_prev: np.ndarray  # (B, 3) for the velocity D term
    rate_prev: np.ndarray  # (B, 3) filtered rate at the previous step
    dgyro: np.ndarray  # (B, 3) filtered angular acceleration, rad/s^2

    def keep_first(self, n: int) -> "ControllerState":
        """The state of the first n flights (views)."""
        return ControllerState(self.rate_int[:n], self.vel_int[:n], self.vel_prev[:n], self.rate_prev[:n],
                               self.dgyro[:n])


def desaturation_gain(u: np.ndarray, d: np.ndarray, lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    """PX4's computeDesaturationGain, per flight: the gain k so that u + k d leaves the
    [lo, hi] box as little as possible. u, d: (B, N) (d may also be one row (N,)) -> (B,)."""
    d = np.broadcast_to(d, u.shape)
    return _gain_t(u.T, _divisor(d).T, lo, hi)


def desaturate(u: np.ndarray, d: np.ndarray, increase_only: bool = False, lo: float = 0.0,
               hi: float = 1.0) -> np.ndarray:
    """PX4's desaturateActuators: shift u along d to reduce saturation (twice, second at 0.5).
    u, d: (B, N) (d may also be one row (N,)) -> (B, N)."""
    d = np.broadcast_to(d, u.shape)
    return np.ascontiguousarray(_desaturate_t(u.T, d.T, _divisor(d).T, increase_only, lo, hi).T)


def _divisor(d: np.ndarray) -> np.ndarray:
    """d where PX4 divides by it (|d| > 1e-6), +inf where it skips the actuator: dividing a
    finite number by inf gives the 0 that PX4's skipped actuators contribute."""
    return np.where(np.abs(d) > 1e-6, d, np.inf)


def _gain_t(u_t: np.ndarray, div_t: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """computeDesaturationGain on transposed commands u_t (N, B) with divisors div_t (N, B) or
    (N, 1) (see :func:`_divisor`) -> (B,). Per actuator the gain that brings it to the box edge
    it crosses, (clip(u) - u) / d, 0 inside the box; per flight the most negative of them (or 0)
    plus the most positive (or 0). The (N, B) layout makes the reductions over actuators cheap."""
    k = (np.minimum(np.maximum(u_t, lo), hi) - u_t) / div_t
    return np.minimum(np.minimum.reduce(k, axis=0), 0.0) + np.maximum(np.maximum.reduce(k, axis=0), 0.0)


def _desaturate_t(u_t: np.ndarray, d_t: np.ndarray, div_t: np.ndarray, increase_only: bool, lo: float,
                  hi: float) -> np.ndarray:
    """:func:`desaturate` on transposed commands u_t (N, B), direction d_t (N, B) or (N, 1).
    Commands all inside [lo, hi] come back as they are (both gains are 0 then)."""
    if not u_t.size or (np.minimum.reduce(u_t, axis=None) >= lo and np.maximum.reduce(u_t, axis=None) <= hi):
        return u_t
    g = _gain_t(u_t, div_t, lo, hi)
    if increase_only:
        g = np.maximum(g, 0.0)
    u_t = u_t + d_t * g
    g2 = 0.5 * _gain_t(u_t, div_t, lo, hi)
    if increase_only:
        g2 = np.maximum(g2, 0.0)
    return u_t + d_t * g2


@dataclass(frozen=True)
class _Direction:
    """One allocation direction as a column for the (N, B) command layout."""

    d: np.ndarray  # (N, 1)
    div: np.ndarray  # (N, 1), see _divisor

    @classmethod
    def of(cls, column: np.ndarray) -> "_Direction":
        d = np.asarray(column, dtype=float).reshape(-1, 1).copy()
        return cls(d, _divisor(d))


@dataclass(frozen=True)
class _Allocation:
    """The columns of a mixing matrix (N, 4) as directions: roll, pitch, yaw, thrust, and
    "down" (less thrust)."""

    mix: np.ndarray
    roll: _Direction
    pitch: _Direction
    yaw: _Direction
    thrust: np.ndarray  # (N, 1)
    down: _Direction

    @classmethod
    def of(cls, mix: np.ndarray) -> "_Allocation":
        roll, pitch, yaw = (_Direction.of(mix[:, i]) for i in range(3))
        return cls(mix, roll, pitch, yaw, mix[:, 3].reshape(-1, 1).copy(), _Direction.of(-mix[:, 3]))


@dataclass(frozen=True)
class _BatchAllocation:
    """Per-flight mixing matrices, transposed (4, N, B), as (N, B) directions: the same fields as
    :class:`_Allocation` (``thrust`` (N, B))."""

    roll: _Direction
    pitch: _Direction
    yaw: _Direction
    thrust: np.ndarray
    down: _Direction
    mixes: "BatchMix"

    @classmethod
    def of(cls, mixes: "BatchMix") -> "_BatchAllocation":
        mix_t = mixes.t
        d = lambda col: _Direction(col, _divisor(col))
        return cls(d(mix_t[0]), d(mix_t[1]), d(mix_t[2]), mix_t[3], d(-mix_t[3]), mixes)


class BatchMix:
    """Each flight's mixing matrix in a batch, for :meth:`Px4LikeController.allocate`: the shared
    matrix ``mix`` (N, 4) until :meth:`replace` gives a flight its own (a motor removed). ``t``:
    (4, N, B) transposed (contiguous (N, B) per column). A replaced flight also has its
    redistribution (:func:`pipeline.sim.airframes.failed_motor_redistribution`): ``E_n`` (B, 4, N),
    ``red`` (B, N, N, 4); ``removed`` (B,) marks those flights."""

    def __init__(self, mix: np.ndarray, B: int):
        N = mix.shape[0]
        self.t = np.ascontiguousarray(np.broadcast_to(np.asarray(mix, float).T[:, :, None], (4, N, B)))
        self.removed = np.zeros(B, bool)
        self.E_n = np.zeros((B, 4, N))
        self.red = np.zeros((B, N, N, 4))

    def replace(self, flight: int, mix: np.ndarray, E_n: np.ndarray, red: np.ndarray) -> None:
        """Flight ``flight`` (its index in the batch) allocates with ``mix`` (N, 4) from now on, and
        re-allocates with ``E_n`` (4, N) and ``red`` (N, N, 4)."""
        self.t[:, :, flight] = np.asarray(mix, float).T
        self.removed[flight] = True
        self.E_n[flight], self.red[flight] = E_n, red

    def keep_first(self, n: int) -> "BatchMix":
        """The matrices of the first n flights (views)."""
        out = BatchMix.__new__(BatchMix)
        out.t, out.removed, out.E_n, out.red = self.t[:, :, :n], self.removed[:n], self.E_n[:n], self.red[:n]
        return out

    def redistribute(self, u_t: np.ndarray) -> np.ndarray:
        """Commands u_t (N, B) before the desaturation: for each flight with a removed motor whose
        lowest command is below 0 (the motor opposite the removed one trims at 0, so half of one
        axis would ask it for negative thrust, and PX4's desaturation along that axis would then give
        the whole axis up), that motor is held at 0 and what it could not give, in roll, pitch and
        thrust (yaw is given up later as PX4 does), is re-allocated on the motors left (one step of
        a redistributed pseudo-inverse). The other flights' commands are returned as they are."""
        if not self.removed.any():
            return u_t
        B = u_t.shape[1]
        cols = np.arange(B)
        j = np.argmin(u_t, axis=0)
        uj = u_t[j, cols]
        neg = self.removed & (uj < 0.0)
        if not neg.any():
            return u_t
        f = np.flatnonzero(neg)
        miss = self.E_n[f, :, j[f]] * uj[f, None]                      # (n, 4) command units lost by holding u_j at 0
        miss[:, 2] = 0.0
        delta = np.einsum("bnk,bk->nb", self.red[f, j[f]], miss)      # (N, n)
        out = u_t.copy()
        out[j[f], f] = 0.0
        out[:, f] = out[:, f] + delta
        return out


@dataclass(frozen=True)
class _GainRows:
    """Per-axis gains (ControlGains) tiled to (B, 3), so that they multiply (B, 3) arrays element
    by element (numpy broadcasts a (3,) row over (B, 3) several times slower than it multiplies
    two (B, 3) arrays)."""

    pos_p: np.ndarray
    vel_p: np.ndarray
    vel_i: np.ndarray
    vel_d: np.ndarray
    rate_p: np.ndarray
    rate_i: np.ndarray
    rate_d: np.ndarray
    rate_int_lim: np.ndarray
    neg_rate_int_lim: np.ndarray

    @classmethod
    def of(cls, g: ControlGains, B: int) -> "_GainRows":
        t = lambda v: np.tile(np.asarray(v, dtype=float), (B, 1))
        lim = np.asarray(g.rate_int_lim, dtype=float)
        return cls(pos_p=t(g.pos_p), vel_p=t(g.vel_p), vel_i=t(g.vel_i), vel_d=t(g.vel_d), rate_p=t(g.rate_p),
                   rate_i=t(g.rate_i), rate_d=t(g.rate_d), rate_int_lim=t(lim), neg_rate_int_lim=t(-lim))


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
        self._alloc = _Allocation.of(self.mix)
        self._rows: tuple[ControlGains, dict[int, _GainRows]] = (gains, {})

    def _allocation(self) -> _Allocation:
        """The directions of ``self.mix`` (rebuilt if the matrix was replaced)."""
        if self._alloc.mix is not self.mix:
            self._alloc = _Allocation.of(self.mix)
        return self._alloc

    def _gain_rows(self, B: int) -> _GainRows:
        """``self.g`` tiled for B flights (cached per batch size; rebuilt if the gains were replaced)."""
        gains, rows = self._rows
        if gains is not self.g:
            gains, rows = self._rows = (self.g, {})
        if B not in rows:
            rows[B] = _GainRows.of(gains, B)
        return rows[B]

    def keep_first(self, n: int) -> None:
        """Keep the per-flight factors (domain randomisation) of the first n flights only."""
        if isinstance(self.alpha_gyro, np.ndarray):
            self.alpha_gyro = self.alpha_gyro[:n]
        if isinstance(self.rate_gain, np.ndarray):
            self.rate_gain = self.rate_gain[:n]

    def init_state(self, B: int) -> ControllerState:
        z = lambda: np.zeros((B, 3))
        return ControllerState(z(), z(), z(), z(), z())

    # -- outer loops ------------------------------------------------------------------
    def position(self, st: ControllerState, pos, vel, pos_sp, vel_ff, yaw_sp, on_ground):
        """Position and velocity control -> (attitude setpoint q_sp (B, 4), thrust (B,))."""
        g = self.g
        B = len(pos)
        c = self._gain_rows(B)
        vel_sp = c.pos_p * (pos_sp - pos) + vel_ff
        vx, vy = vel_sp[:, 0], vel_sp[:, 1]
        vxy = np.sqrt(vx * vx + vy * vy)  # horizontal speed setpoint, m/s
        xy_scale = np.minimum(1.0, g.vel_max_xy_ms / np.maximum(vxy, 1e-9))
        vx *= xy_scale
        vy *= xy_scale
        vel_sp[:, 2] = _clip(vel_sp[:, 2], -g.vel_max_up_ms, g.vel_max_down_ms)
        vel_err = vel_sp - vel
        acc_d = (vel - st.vel_prev) / self.dt
        st.vel_prev = vel.copy()
        new_int = _clip(st.vel_int + vel_err * c.vel_i * self.dt, -g.vel_int_lim, g.vel_int_lim)
        st.vel_int = np.where(on_ground[:, None], st.vel_int, new_int)  # frozen on the ground
        acc_sp = c.vel_p * vel_err + st.vel_int - c.vel_d * acc_d
        # PX4 PositionControl::_accelerationControl
        body_z = np.empty((B, 3))
        body_z[:, 0] = -acc_sp[:, 0]
        body_z[:, 1] = -acc_sp[:, 1]
        body_z[:, 2] = G
        body_z /= Q.norm3(body_z)[:, None]
        body_z = self._limit_tilt(body_z)
        coll = acc_sp[:, 2] * (self.hover_u / G) - self.hover_u
        coll = coll / np.maximum(body_z[:, 2], 1e-3)
        coll = np.minimum(coll, -g.thr_min)
        thrust = _clip(-coll, g.thr_min, g.thr_max)
        return self._body_z_to_q(body_z, yaw_sp), thrust

    def _limit_tilt(self, body_z):
        """body_z (B, 3) unit vectors tilted at most tilt_max from the vertical (B, 3)."""
        cos_t = _clip(body_z[:, 2], -1.0, 1.0)
        over = np.arccos(cos_t) > self.tilt_max
        if not over.any():
            return body_z
        horiz = body_z - cos_t[:, None] * _EZ[None, :]
        horiz = horiz / np.maximum(Q.norm3(horiz), 1e-9)[:, None]
        limited = math.cos(self.tilt_max) * _EZ[None, :] + math.sin(self.tilt_max) * horiz
        return np.where(over[:, None], limited, body_z)

    @staticmethod
    def _body_z_to_q(body_z, yaw):
        """PX4 bodyzToAttitude: attitude (B, 4) with body z along body_z (B, 3) and the given
        yaw (B,). Computed on transposed (3, B) vectors."""
        z = np.ascontiguousarray(body_z.T)
        sy, cy = np.sin(yaw), np.cos(yaw)
        # body_x = y_c x body_z with y_c = (-sin yaw, cos yaw, 0), its zero terms left out
        x = np.empty_like(z)
        x[0] = cy * z[2]
        x[1] = sy * z[2]
        x[2] = (-sy) * z[1] - cy * z[0]
        flip = z[2] < 0
        if flip.any():
            x = np.where(flip, -x, x)
        x /= np.maximum(Q.norm_t(x), 1e-9)
        r = np.empty((3, 3, len(yaw)))  # R (9, B) with columns body_x, body_y, body_z
        r[:, 0] = x
        r[:, 1] = Q.cross_t(z, x)
        r[:, 2] = z
        return np.ascontiguousarray(Q.from_dcm_t(r.reshape(9, -1)).T)

    def attitude(self, q, q_sp, yawrate_ff):
        """PX4 AttitudeControl::update -> body-rate setpoint (B, 3), rad/s.

        Computed on transposed quaternions (4, B) and vectors (3, B)."""
        q, q_sp = np.ascontiguousarray(q.T), np.ascontiguousarray(q_sp.T)
        e_z, world_z_body = Q.z_axes_t(q)  # body z in world; world z in body
        e_z_d = Q.dcm_z_t(q_sp)
        qd_red = Q.from_two_vectors_t(e_z, e_z_d)
        degenerate = (np.abs(qd_red[1]) > 1 - 1e-5) | (np.abs(qd_red[2]) > 1 - 1e-5)
        qd_red = Q.mul_t(qd_red, q)
        if degenerate.any():
            qd_red = np.where(degenerate, q_sp, qd_red)
        q_mix = Q.conj_mul_t(qd_red, q_sp)
        mix_neg = q_mix[0] < 0.0  # canonical(q_mix): its w and z
        w = _clip(np.where(mix_neg, -q_mix[0], q_mix[0]), -1.0, 1.0)
        z = _clip(np.where(mix_neg, -q_mix[3], q_mix[3]), -1.0, 1.0)
        # qd = qd_red * [cos(yaw_w acos w), 0, 0, sin(yaw_w asin z)] (the product's zero terms left out)
        qd = qd_red * np.cos(self.yaw_w * np.arccos(w)) + (_TIMES_K @ qd_red) * np.sin(self.yaw_w * np.arcsin(z))
        qe = Q.conj_mul_t(q, qd)
        qe_vec = np.where(qe[0] < 0.0, -qe[1:], qe[1:])  # canonical(qe)'s vector part
        rate_sp = 2.0 * qe_vec * self.att_p[:, None]
        # yaw-rate feed-forward: world z expressed in body, times the yaw speed
        rate_sp = rate_sp + world_z_body * yawrate_ff
        rate_max = self.rate_max[:, None]
        return np.ascontiguousarray(_clip(rate_sp, -rate_max, rate_max).T)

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
        c = self._gain_rows(len(rate))
        err = rate_sp - rate
        k = self.rate_gain  # 1, or (B, 1) per-flight gain factors (domain randomisation)
        torque = k * (c.rate_p * err) + st.rate_int - k * (c.rate_d * st.dgyro)
        i_factor = np.maximum(0.0, 1.0 - (err / _RATE_I_CUT) ** 2)
        new_int = _clip(st.rate_int + k * (i_factor * c.rate_i * err) * self.dt, c.neg_rate_int_lim, c.rate_int_lim)
        st.rate_int = np.where(on_ground[:, None], 0.0, new_int)
        return torque

    def allocate(self, torque, thrust, mix_t: "BatchMix | None" = None):
        """PX4 ControlAllocationSequentialDesaturation (airmode off) -> u (B, N) in [0, 1].

        ``mix_t``: None, the controller's one mixing matrix for every flight; or each flight's own
        (:class:`BatchMix`), e.g. with a failed motor removed (then with :meth:`BatchMix.redistribute`
        before the desaturation). Flights whose matrix is the shared one get the same numbers either
        way (the same products, element by element).

        Works on the transposed commands (N, B) (cheap reductions over the motors)."""
        a = self._allocation() if mix_t is None else _BatchAllocation.of(mix_t)
        roll, pitch, yaw, down = a.roll, a.pitch, a.yaw, a.down
        t_roll, t_pitch, t_yaw = np.ascontiguousarray(torque.T)
        u = (roll.d * t_roll + pitch.d * t_pitch) + a.thrust * thrust
        if mix_t is not None:
            u = a.mixes.redistribute(u)
        u = _desaturate_t(u, down.d, down.div, True, 0.0, 1.0)  # reduce thrust only
        u = _desaturate_t(u, roll.d, roll.div, False, 0.0, 1.0)
        u = _desaturate_t(u, pitch.d, pitch.div, False, 0.0, 1.0)
        # mixYaw: add yaw, give it up to unsaturate (with 15 % head-room above max), then thrust.
        u = u + yaw.d * t_yaw
        u = _desaturate_t(u, yaw.d, yaw.div, False, 0.0, 1.15)
        u = _desaturate_t(u, down.d, down.div, True, 0.0, 1.0)
        return _clip(u, 0.0, 1.0).T.copy()
