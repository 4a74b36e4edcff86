"""Batched quaternion helpers, Hamilton convention, [w, x, y, z], body -> world (NED).

All functions take arrays with a leading batch axis: quaternions (B, 4), vectors (B, 3).
"""

from __future__ import annotations

import numpy as np


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b, (B, 4)."""
    aw, ax, ay, az = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bw, bx, by, bz = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


def conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def normalize(q: np.ndarray) -> np.ndarray:
    return q / np.sqrt(np.sum(q * q, axis=1, keepdims=True))


def canonical(q: np.ndarray) -> np.ndarray:
    """The quaternion with w >= 0 representing the same rotation."""
    return np.where(q[:, :1] < 0.0, -q, q)


def to_dcm(q: np.ndarray) -> np.ndarray:
    """Rotation matrices R (B, 3, 3) with v_world = R @ v_body."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def dcm_z(q: np.ndarray) -> np.ndarray:
    """Body z axis expressed in world, (B, 3) (third column of R)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), w * w - x * x - y * y + z * z], axis=1)


def from_dcm(R: np.ndarray) -> np.ndarray:
    """Quaternions (B, 4) from rotation matrices (B, 3, 3), robust for every rotation."""
    B = R.shape[0]
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    q = np.empty((B, 4))
    # Four branches (Shepperd); evaluate all, pick the best conditioned per row.
    d = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    k = np.argmax(d, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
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
    allc = np.stack([c0, c1, c2, c3], axis=1)  # (B, 4 branches, 4)
    q = allc[np.arange(B), k]
    return canonical(normalize(q))


def from_two_vectors(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Shortest rotation taking unit vectors src to dst, (B, 4) (as PX4's Quaternion(src, dst))."""
    cr = np.cross(src, dst)
    dt = np.sum(src * dst, axis=1)
    w = dt + np.sqrt(np.sum(src * src, axis=1) * np.sum(dst * dst, axis=1))
    q = np.concatenate([w[:, None], cr], axis=1)
    # Opposite vectors: any axis orthogonal to src, 180 degrees.
    bad = (np.linalg.norm(cr, axis=1) < 1e-9) & (dt < 0)
    if np.any(bad):
        ortho = np.cross(src[bad], np.array([1.0, 0.0, 0.0]))
        small = np.linalg.norm(ortho, axis=1) < 1e-6
        ortho[small] = np.cross(src[bad][small], np.array([0.0, 1.0, 0.0]))
        q[bad] = np.concatenate([np.zeros((int(bad.sum()), 1)), ortho], axis=1)
    return normalize(q)


def from_rotvec(v: np.ndarray) -> np.ndarray:
    """Quaternion exp: rotation by the vector v (rad), (B, 3) -> (B, 4)."""
    ang = np.sqrt(np.sum(v * v, axis=1))
    half = 0.5 * ang
    # sin(half)/ang with a series for tiny angles.
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(ang > 1e-8, np.sin(half) / np.where(ang > 1e-8, ang, 1.0), 0.5 - ang * ang / 48.0)
    return np.concatenate([np.cos(half)[:, None], v * k[:, None]], axis=1)


def from_euler(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """ZYX (yaw, pitch, roll) Euler angles (rad) to quaternions (B, 4)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy],
        axis=1,
    )


def to_euler(q: np.ndarray) -> np.ndarray:
    """Quaternions (B, 4) to ZYX Euler angles (B, 3) [roll, pitch, yaw] in rad."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def tilt_rad(q: np.ndarray) -> np.ndarray:
    """Angle between body z and world z (rad), (B,)."""
    return np.arccos(np.clip(dcm_z(q)[:, 2], -1.0, 1.0))
