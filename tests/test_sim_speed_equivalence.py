"""The simulator's fast numpy paths (pipeline/sim/quaternion.py, control.py, dynamics.py) against
straightforward reference implementations written out here: the textbook formulas, ``np.cross``,
and the controller, allocation and physics step as they were before they were rewritten for
speed (few numpy calls per step). The rewrite only regroups the same floating-point operations,
so helpers must agree to 1e-12 on random inputs, and a closed loop of controller and physics
must reproduce the reference loop's body rates to 1e-9 rad/s."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.sim import quaternion as Q
from pipeline.sim.airframes import G, airframe_from_params
from pipeline.sim.config import ControlGains
from pipeline.sim.control import Px4LikeController, desaturate, desaturation_gain
from pipeline.sim.dynamics import BodyState, Physics

TOL = dict(rtol=1e-12, atol=1e-12)


# -- reference implementations ------------------------------------------------------------------
def ref_mul(a, b):
    """Textbook Hamilton product, (B, 4)."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=1)


def ref_conj(q):
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def ref_normalize(q):
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def ref_canonical(q):
    return np.where(q[:, :1] < 0.0, -q, q)


def ref_to_dcm(q):
    w, x, y, z = q.T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1)], axis=1)


def ref_dcm_z(q):
    w, x, y, z = q.T
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), w * w - x * x - y * y + z * z], axis=1)


def ref_from_dcm(R):
    """Shepperd: all four branches, per row the one of the largest of (trace, R00, R11, R22)."""
    B = R.shape[0]
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    k = np.argmax(np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1), axis=1)
    s0 = np.sqrt(np.maximum(1.0 + tr, 1e-12)) * 2
    c0 = np.stack([0.25 * s0, (R[:, 2, 1] - R[:, 1, 2]) / s0, (R[:, 0, 2] - R[:, 2, 0]) / s0,
                   (R[:, 1, 0] - R[:, 0, 1]) / s0], axis=1)
    s1 = np.sqrt(np.maximum(1.0 + R[:, 0, 0] - R[:, 1, 1] - R[:, 2, 2], 1e-12)) * 2
    c1 = np.stack([(R[:, 2, 1] - R[:, 1, 2]) / s1, 0.25 * s1, (R[:, 0, 1] + R[:, 1, 0]) / s1,
                   (R[:, 0, 2] + R[:, 2, 0]) / s1], axis=1)
    s2 = np.sqrt(np.maximum(1.0 + R[:, 1, 1] - R[:, 0, 0] - R[:, 2, 2], 1e-12)) * 2
    c2 = np.stack([(R[:, 0, 2] - R[:, 2, 0]) / s2, (R[:, 0, 1] + R[:, 1, 0]) / s2, 0.25 * s2,
                   (R[:, 1, 2] + R[:, 2, 1]) / s2], axis=1)
    s3 = np.sqrt(np.maximum(1.0 + R[:, 2, 2] - R[:, 0, 0] - R[:, 1, 1], 1e-12)) * 2
    c3 = np.stack([(R[:, 1, 0] - R[:, 0, 1]) / s3, (R[:, 0, 2] + R[:, 2, 0]) / s3,
                   (R[:, 1, 2] + R[:, 2, 1]) / s3, 0.25 * s3], axis=1)
    return ref_canonical(ref_normalize(np.stack([c0, c1, c2, c3], axis=1)[np.arange(B), k]))


def ref_from_two_vectors(src, dst):
    cr = np.cross(src, dst)
    dt = np.sum(src * dst, axis=1)
    w = dt + np.sqrt(np.sum(src * src, axis=1) * np.sum(dst * dst, axis=1))
    q = np.concatenate([w[:, None], cr], axis=1)
    bad = (np.linalg.norm(cr, axis=1) < 1e-9) & (dt < 0)
    if np.any(bad):
        ortho = np.cross(src[bad], np.array([1.0, 0.0, 0.0]))
        small = np.linalg.norm(ortho, axis=1) < 1e-6
        ortho[small] = np.cross(src[bad][small], np.array([0.0, 1.0, 0.0]))
        q[bad] = np.concatenate([np.zeros((int(bad.sum()), 1)), ortho], axis=1)
    return ref_normalize(q)


def ref_from_rotvec(v):
    ang = np.sqrt(np.sum(v * v, axis=1))
    half = 0.5 * ang
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(ang > 1e-8, np.sin(half) / np.where(ang > 1e-8, ang, 1.0), 0.5 - ang * ang / 48.0)
    return np.concatenate([np.cos(half)[:, None], v * k[:, None]], axis=1)


def ref_gain(u, d, lo=0.0, hi=1.0):
    """PX4 computeDesaturationGain as first written: per-actuator gains to each box edge."""
    active = np.abs(d) > 1e-6
    safe_d = np.where(active, d, 1.0)
    k_lo = np.where(active & (u < lo), (lo - u) / safe_d, 0.0)
    k_hi = np.where(active & (u > hi), (hi - u) / safe_d, 0.0)
    k = np.concatenate([k_lo, k_hi], axis=1)
    return np.minimum(k.min(axis=1), 0.0) + np.maximum(k.max(axis=1), 0.0)


def ref_desaturate(u, d, increase_only=False, lo=0.0, hi=1.0):
    g = ref_gain(u, d, lo, hi)
    if increase_only:
        g = np.maximum(g, 0.0)
    u = u + g[:, None] * d
    g2 = 0.5 * ref_gain(u, d, lo, hi)
    if increase_only:
        g2 = np.maximum(g2, 0.0)
    return u + g2[:, None] * d


class RefController(Px4LikeController):
    """The controller's loops as first written (same constructor and attributes)."""

    def position(self, st, pos, vel, pos_sp, vel_ff, yaw_sp, on_ground):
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
        body_z = np.stack([-acc_sp[:, 0], -acc_sp[:, 1], np.full(len(acc_sp), G)], axis=1)
        body_z /= np.linalg.norm(body_z, axis=1, keepdims=True)
        body_z = self._limit_tilt(body_z)
        coll = acc_sp[:, 2] * (self.hover_u / G) - self.hover_u
        coll = coll / np.maximum(body_z[:, 2], 1e-3)
        coll = np.minimum(coll, -g.thr_min)
        thrust = np.clip(-coll, g.thr_min, g.thr_max)
        return self._body_z_to_q(body_z, yaw_sp), thrust

    def _limit_tilt(self, body_z):
        ez = np.array([0.0, 0.0, 1.0])
        cos_t = np.clip(body_z[:, 2], -1.0, 1.0)
        over = np.arccos(cos_t) > self.tilt_max
        if not np.any(over):
            return body_z
        horiz = body_z - cos_t[:, None] * ez[None, :]
        horiz = horiz / np.maximum(np.linalg.norm(horiz, axis=1, keepdims=True), 1e-9)
        limited = math.cos(self.tilt_max) * ez[None, :] + math.sin(self.tilt_max) * horiz
        return np.where(over[:, None], limited, body_z)

    @staticmethod
    def _body_z_to_q(body_z, yaw):
        y_c = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], axis=1)
        body_x = np.cross(y_c, body_z)
        body_x = np.where(body_z[:, 2:3] < 0, -body_x, body_x)
        body_x /= np.maximum(np.linalg.norm(body_x, axis=1, keepdims=True), 1e-9)
        body_y = np.cross(body_z, body_x)
        return ref_from_dcm(np.stack([body_x, body_y, body_z], axis=2))

    def attitude(self, q, q_sp, yawrate_ff):
        qd_red = ref_from_two_vectors(ref_dcm_z(q), ref_dcm_z(q_sp))
        degenerate = (np.abs(qd_red[:, 1]) > 1 - 1e-5) | (np.abs(qd_red[:, 2]) > 1 - 1e-5)
        qd_red = np.where(degenerate[:, None], q_sp, ref_mul(qd_red, q))
        q_mix = ref_canonical(ref_mul(ref_conj(qd_red), q_sp))
        w = np.clip(q_mix[:, 0], -1.0, 1.0)
        z = np.clip(q_mix[:, 3], -1.0, 1.0)
        yaw_part = np.stack([np.cos(self.yaw_w * np.arccos(w)), np.zeros_like(w), np.zeros_like(w),
                             np.sin(self.yaw_w * np.arcsin(z))], axis=1)
        qe = ref_canonical(ref_mul(ref_conj(q), ref_mul(qd_red, yaw_part)))
        rate_sp = 2.0 * qe[:, 1:] * self.att_p[None, :] + ref_dcm_z(ref_conj(q)) * yawrate_ff[:, None]
        return np.clip(rate_sp, -self.rate_max, self.rate_max)

    def rate(self, st, rate, rate_sp, on_ground):
        g = self.g
        err = rate_sp - rate
        k = self.rate_gain
        torque = k * (np.asarray(g.rate_p) * err) + st.rate_int - k * (np.asarray(g.rate_d) * st.dgyro)
        i_factor = np.maximum(0.0, 1.0 - (err / math.radians(400.0)) ** 2)
        new_int = np.clip(st.rate_int + k * (i_factor * np.asarray(g.rate_i) * err) * self.dt,
                          -np.asarray(g.rate_int_lim), np.asarray(g.rate_int_lim))
        st.rate_int = np.where(on_ground[:, None], 0.0, new_int)
        return torque

    def allocate(self, torque, thrust):
        mix = self.mix
        u = (torque[:, 0:1] * mix[None, :, 0] + torque[:, 1:2] * mix[None, :, 1]
             + thrust[:, None] * mix[None, :, 3])
        down = -np.broadcast_to(mix[None, :, 3], u.shape)
        u = ref_desaturate(u, down, increase_only=True)
        u = ref_desaturate(u, np.broadcast_to(mix[None, :, 0], u.shape))
        u = ref_desaturate(u, np.broadcast_to(mix[None, :, 1], u.shape))
        yaw_col = np.broadcast_to(mix[None, :, 2], u.shape)
        u = u + torque[:, 2:3] * yaw_col
        u = ref_desaturate(u, yaw_col, hi=1.15)
        u = ref_desaturate(u, down, increase_only=True)
        return np.clip(u, 0.0, 1.0)


class RefPhysics(Physics):
    """The physics step as first written (same constructor and attributes)."""

    def step(self, s, w_ref, wind, frozen):
        dt = self.dt
        a = np.where(w_ref > s.rotor_w, self.a_up[:, None], self.a_down[:, None])
        s.rotor_w = np.clip(s.rotor_w + a * (w_ref - s.rotor_w), 0.0, self.w_max)
        R = ref_to_dcm(s.q)
        v_air = s.vel - wind
        v_air_b = np.einsum("bji,bj->bi", R, v_air)
        scale = np.clip(1.0 - (-v_air_b[:, 2]) / self.v_zero, 0.0, 1.0)
        F = self.kT[:, None] * s.rotor_w**2 * scale[:, None]
        if self.rotor_gain is not None:
            F = F * self.rotor_gain
        thrust = F.sum(axis=1)
        tau = np.stack([F @ -self.y, F @ self.x, -(self.kM[:, None] * F) @ self.spin], axis=1)
        w_sum = np.abs(s.rotor_w).sum(axis=1)
        f_b = np.zeros_like(v_air_b)
        f_b[:, 0] = -self.c_rotor * w_sum * v_air_b[:, 0]
        f_b[:, 1] = -self.c_rotor * w_sum * v_air_b[:, 1]
        f_b[:, 2] = -thrust
        f_w = np.einsum("bij,bj->bi", R, f_b)
        f_w = f_w - self.c_body * np.linalg.norm(v_air, axis=1, keepdims=True) * v_air
        acc = f_w / self.mass[:, None]
        acc[:, 2] += G
        domega = (tau - np.cross(s.omega, self.J * s.omega)) / self.J
        live = ~frozen
        vel = s.vel + acc * dt
        pos = s.pos + vel * dt
        omega = s.omega + domega * dt
        q = ref_normalize(ref_mul(s.q, ref_from_rotvec(omega * dt)))
        below = pos[:, 2] >= 0.0
        hit = below & s.airborne_once
        landed = below
        vel = np.where(landed[:, None], np.stack([np.zeros(len(vel)), np.zeros(len(vel)),
                                                   np.minimum(vel[:, 2], 0.0)], axis=1), vel)
        pos[:, 2] = np.where(landed, 0.0, pos[:, 2])
        omega = np.where((landed & ~s.airborne_once)[:, None], 0.0, omega)
        q = np.where((landed & ~s.airborne_once)[:, None], s.q, q)
        m = live[:, None]
        s.pos = np.where(m, pos, s.pos)
        s.vel = np.where(m, vel, s.vel)
        s.omega = np.where(m, omega, s.omega)
        s.q = np.where(m, q, s.q)
        s.on_ground = np.where(live, landed, s.on_ground)
        s.airborne_once = s.airborne_once | (live & (pos[:, 2] < -0.05))
        s.impact = s.impact | (live & hit)


# -- random inputs ------------------------------------------------------------------------------
def _quats(rng, B):
    q = rng.normal(size=(B, 4))
    q[: B // 4] = [1.0, 0.0, 0.0, 0.0] + 0.2 * rng.normal(size=(B // 4, 4))  # near level too
    return ref_normalize(q)


def _units(rng, B):
    v = rng.normal(size=(B, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.fixture(params=[1, 7, 64, 128], ids=lambda B: f"B{B}")
def rng_B(request):
    return np.random.default_rng(1000 + request.param), request.param


# -- helpers ------------------------------------------------------------------------------------
def test_cross_and_products_match_references(rng_B):
    rng, B = rng_B
    a, b = rng.normal(size=(B, 3)) * 10.0, rng.normal(size=(B, 3))
    np.testing.assert_allclose(Q.cross(a, b), np.cross(a, b), **TOL)
    np.testing.assert_allclose(Q.cross_t(a.T, b.T), np.cross(a, b).T, **TOL)
    np.testing.assert_allclose(Q.sum3(a), a.sum(axis=1), **TOL)
    np.testing.assert_allclose(Q.norm3(a), np.linalg.norm(a, axis=1), **TOL)
    p, q = _quats(rng, B), _quats(rng, B)
    np.testing.assert_allclose(Q.mul(p, q), ref_mul(p, q), **TOL)
    np.testing.assert_allclose(Q.mul_t(p.T, q.T), ref_mul(p, q).T, **TOL)
    np.testing.assert_allclose(Q.conj_mul(p, q), ref_mul(ref_conj(p), q), **TOL)
    np.testing.assert_allclose(Q.conj_mul_t(p.T, q.T), ref_mul(ref_conj(p), q).T, **TOL)
    np.testing.assert_allclose(Q.normalize(3.0 * p), ref_normalize(3.0 * p), **TOL)
    np.testing.assert_allclose(Q.normalize_t(3.0 * p.T), ref_normalize(3.0 * p).T, **TOL)
    np.testing.assert_allclose(Q.canonical_t(-p.T), ref_canonical(-p).T, **TOL)


def test_rotation_matrix_helpers_match_references(rng_B):
    rng, B = rng_B
    q = _quats(rng, B)
    np.testing.assert_allclose(Q.to_dcm(q), ref_to_dcm(q), **TOL)
    np.testing.assert_allclose(Q.dcm_z(q), ref_dcm_z(q), **TOL)
    z_world, world_z = Q.z_axes_t(q.T)
    np.testing.assert_allclose(z_world, ref_dcm_z(q).T, **TOL)
    np.testing.assert_allclose(world_z, ref_dcm_z(ref_conj(q)).T, **TOL)
    np.testing.assert_allclose(Q.to_euler(q), np.stack(_ref_euler(q), axis=1), **TOL)


def _ref_euler(q):
    w, x, y, z = q.T
    return (np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
            np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0)),
            np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def test_from_dcm_matches_shepperd_on_every_branch(rng_B):
    rng, B = rng_B
    q = _quats(rng, B)
    # half-turns about x, y, z and the identity: each of Shepperd's four branches is the best one
    q[: min(B, 4)] = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])[: min(B, 4)]
    R = ref_to_dcm(q)
    out = Q.from_dcm(R)
    np.testing.assert_allclose(out, ref_from_dcm(R), **TOL)
    np.testing.assert_allclose(ref_to_dcm(out), R, atol=1e-12)  # and it is the rotation
    np.testing.assert_allclose(Q.from_dcm_t(R.reshape(B, 9).T), ref_from_dcm(R).T, **TOL)


def test_from_two_vectors_and_rotvec_match_references(rng_B):
    rng, B = rng_B
    src, dst = _units(rng, B), _units(rng, B)
    dst[::3] = -src[::3]                    # opposite vectors: the 180 degree fallback
    dst[1::5] = src[1::5]                   # equal vectors
    src[::6] = [1.0, 0.0, 0.0]              # fallback with src along x (second axis)
    dst[::6] = [-1.0, 0.0, 0.0]
    np.testing.assert_allclose(Q.from_two_vectors(src, dst), ref_from_two_vectors(src, dst), **TOL)
    np.testing.assert_allclose(Q.from_two_vectors_t(src.T, dst.T), ref_from_two_vectors(src, dst).T, **TOL)
    v = rng.normal(size=(B, 3)) * 1e-2
    np.testing.assert_allclose(Q.from_rotvec(v), ref_from_rotvec(v), **TOL)
    v[::2] *= 1e-9                          # the small-angle series
    v[::3] = 0.0
    np.testing.assert_allclose(Q.from_rotvec(v), ref_from_rotvec(v), **TOL)
    np.testing.assert_allclose(Q.from_rotvec_t(v.T), ref_from_rotvec(v).T, **TOL)


def test_desaturation_matches_px4_reference(rng_B):
    rng, B = rng_B
    N = 6
    u = rng.uniform(-0.6, 1.6, size=(B, N))
    u[::2] = rng.uniform(0.0, 1.0, size=u[::2].shape)  # some flights inside the box
    for d in (rng.normal(size=N), np.array([1.0, -1.0, 0.0, 1e-7, 0.5, -0.5]),
              np.broadcast_to(rng.normal(size=N), (B, N)), rng.normal(size=(B, N))):
        dB = np.broadcast_to(d, (B, N))
        for lo, hi in ((0.0, 1.0), (0.0, 1.15)):
            np.testing.assert_allclose(desaturation_gain(u, d, lo, hi), ref_gain(u, dB, lo, hi), **TOL)
            for inc in (False, True):
                np.testing.assert_allclose(desaturate(u, d, inc, lo, hi), ref_desaturate(u, dB, inc, lo, hi), **TOL)
    inside = rng.uniform(0.0, 1.0, size=(B, N))  # all inside: no shift at all
    np.testing.assert_array_equal(desaturate(inside, rng.normal(size=N)), inside)


# -- controller, physics and the closed loop ----------------------------------------------------
def _batch(airframe: str, B: int, seed: int):
    """Controller, physics, state and inputs of B flights with per-flight vehicles and gains, some
    still on the ground, some frozen."""
    rng = np.random.default_rng(seed)
    af = airframe_from_params(airframe)
    N, dt_c = af.n_motors, 1.0 / 250.0
    out = {}
    for name, ctrl_cls, phys_cls in (("new", Px4LikeController, Physics), ("ref", RefController, RefPhysics)):
        r = np.random.default_rng(seed)
        phys = phys_cls(af, af.mass_kg * r.uniform(0.85, 1.15, B), 1.0 / 500.0)
        phys.J = phys.J * r.uniform(0.85, 1.15, (B, 3))
        phys.kT = phys.kT * r.uniform(0.9, 1.1, B)
        phys.kM = phys.kM * r.uniform(0.85, 1.15, B)
        phys.rotor_gain = r.uniform(0.95, 1.05, (B, N))
        ctrl = ctrl_cls(af, ControlGains(), dt_c, 30.0)
        ctrl.alpha_gyro = r.uniform(0.3, 0.5, (B, 1))
        ctrl.rate_gain = r.uniform(0.8, 1.2, (B, 1))
        out[name] = (ctrl, phys)
    q = _quats(rng, B)
    q[B // 2:] = ref_normalize([1.0, 0.0, 0.0, 0.0] + 0.1 * rng.normal(size=(B - B // 2, 4)))
    air = rng.uniform(size=B) < 0.75
    state = dict(pos=np.where(air[:, None], [0.0, 0.0, -5.0] + rng.normal(size=(B, 3)), 0.0),
                 vel=np.where(air[:, None], rng.normal(size=(B, 3)), 0.0), q=q,
                 omega=rng.normal(size=(B, 3)) * 0.5 * air[:, None],
                 rotor_w=rng.uniform(300.0, 900.0, (B, N)), on_ground=~air, airborne_once=air.copy(),
                 impact=np.zeros(B, bool))
    inputs = dict(pos_sp=rng.normal(size=(B, 3)) * 8.0 + [0.0, 0.0, -5.0], vel_ff=rng.normal(size=(B, 3)),
                  yaw_sp=rng.uniform(-math.pi, math.pi, B), yawrate_ff=rng.normal(size=B) * 0.5,
                  wind=rng.normal(size=(B, 3)) * 3.0, frozen=rng.uniform(size=B) < 0.15)
    return out, state, inputs


@pytest.mark.parametrize("airframe,B", [("typhoon_h480", 64), ("typhoon_h480", 1), ("quad_x", 9)])
def test_closed_loop_matches_reference(airframe, B):
    """Gyro filter, position, attitude, rate loop, allocation and two physics steps per rate-loop
    step, from the same random start (tilted, spinning, on the ground, frozen flights), with the
    fast and the reference implementations: the same body rates and setpoints for 1.2 s."""
    loops, state, inputs = _batch(airframe, B, seed=B)
    runs = {}
    for name, (ctrl, phys) in loops.items():
        body = BodyState(**{k: v.copy() for k, v in state.items()})
        st = ctrl.init_state(B)
        rate_f = np.zeros((B, 3))
        log = []
        for k in range(300):
            rate_f = ctrl.filter_gyro(st, body.omega, rate_f)
            on_ground = body.on_ground & ~body.airborne_once
            q_sp, thrust = ctrl.position(st, body.pos, body.vel, inputs["pos_sp"], inputs["vel_ff"],
                                         inputs["yaw_sp"], on_ground)
            rate_sp = ctrl.attitude(body.q, q_sp, inputs["yawrate_ff"])
            u = ctrl.allocate(ctrl.rate(st, rate_f, rate_sp, on_ground), thrust)
            w_ref = phys.rotor_ref(u)
            for _ in range(2):
                phys.step(body, w_ref, inputs["wind"], inputs["frozen"] & (k > 100))
            log.append((rate_f, rate_sp, q_sp, u, body.pos, body.q, body.rotor_w, body.on_ground,
                        body.airborne_once, body.impact))
        runs[name] = [np.array(x) for x in zip(*log)]
    new, ref = runs["new"], runs["ref"]
    np.testing.assert_allclose(new[0], ref[0], rtol=0, atol=1e-9)   # logged rates, rad/s
    np.testing.assert_allclose(new[1], ref[1], rtol=0, atol=1e-9)   # rate setpoints, rad/s
    for a, b in zip(new[2:], ref[2:]):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    assert np.ptp(new[3]) > 0.5  # the commands moved (and saturated) during the check


@pytest.mark.parametrize("any_frozen", [False, True])
def test_physics_step_matches_reference_on_the_ground(any_frozen):
    """Touch-down, impact, resting before take-off and the 5 cm take-off mark, with and without
    flights that have ended (frozen)."""
    loops, state, inputs = _batch("typhoon_h480", 32, seed=5)
    state["pos"][:16, 2] = [0.01] * 8 + [-0.045] * 4 + [-0.06] * 4  # below ground; just above / past
    state["vel"][:16] = 0.0                                         # the 5 cm take-off mark
    state["airborne_once"][:16] = [True, False] * 4 + [False] * 8   # impacts and resting flights
    inputs["frozen"][:16] = [False] * 6 + [True, False] * 5
    inputs["frozen"] &= any_frozen
    results = {}
    for name, (_, phys) in loops.items():
        body = BodyState(**{k: v.copy() for k, v in state.items()})
        w_ref = np.full_like(state["rotor_w"], 700.0)
        phys.step(body, w_ref, inputs["wind"], inputs["frozen"])
        results[name] = body
    for field in ("pos", "vel", "q", "omega", "rotor_w", "on_ground", "airborne_once", "impact"):
        np.testing.assert_allclose(getattr(results["new"], field), getattr(results["ref"], field), **TOL,
                                   err_msg=field)
    new = results["new"]
    assert new.impact[:6].any() and new.on_ground[:6].all()
    assert not new.airborne_once[[9, 11]].any() and new.airborne_once[[13, 15]].all()
