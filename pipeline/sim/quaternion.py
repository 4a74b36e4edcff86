"""Batched quaternion helpers, Hamilton convention, [w, x, y, z], body -> world (NED).

All public functions take arrays with a leading batch axis: quaternions (B, 4), vectors (B, 3).
The ``*_t`` variants take and return the transposed arrays, components first: quaternions
(4, B), vectors (3, B), rotation matrices (9, B) with row 3 i + j holding R_ij. The simulator's
hot loop uses those: it runs a few hundred numpy calls per step on small batches, where each
call's overhead, not the arithmetic, sets the cost, and numpy handles a (k, B) array whose
rows are contiguous much faster than the column slices of a (B, k) array.

The numbers are those of the textbook component formulas, bit for bit (up to the sign of a
zero): the products of components a formula needs come from one elementwise multiply of two
matmuls with selection matrices, ``(L @ a) * (R @ b)``, each row of L and R picking one
component (of R: possibly negated); sums or differences of exactly two terms come from array
slices or from one more matmul with two +-1 entries per row. A matmul with such 0 / +-1
matrices is exact whatever the BLAS kernel does (each output is one product, or ``p +- q``
rounded once, plus exact zeros). Sums of three or more terms are written out left to right, as
the formulas are. Inputs must be finite (``0 * inf`` would leak into the matmuls).
"""

from __future__ import annotations

import numpy as np

_W, _X, _Y, _Z = range(4)


def _picker(rows: list[tuple[int, float]], n: int) -> np.ndarray:
    """Selection matrix (len(rows), n): ``m @ v`` has row r = sign * v[i] for rows[r] = (i, sign)."""
    m = np.zeros((len(rows), n))
    for r, (i, sign) in enumerate(rows):
        m[r, i] = sign
    return m


def _products(pairs: list[tuple[int, int, float]], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Selection matrices (L, R) so that ``(L @ a) * (R @ b)`` has row r = a_i * (sign b_j) for
    pairs[r] = (i, j, sign); a, b (n, B)."""
    return _picker([(i, 1.0) for i, _, _ in pairs], n), _picker([(j, s) for _, j, s in pairs], n)


def _pair_sums(pairs: list[tuple[int, int, float]], n: int) -> np.ndarray:
    """Matrix (len(pairs), n) so that ``m @ v`` has row r = v_i + sign v_j for pairs[r] = (i, j, sign)."""
    m = np.zeros((len(pairs), n))
    for r, (i, j, sign) in enumerate(pairs):
        m[r, i] += 1.0
        m[r, j] += sign
    return m


# Cross product a x b = [a1 b2 - a2 b1, a2 b0 - a0 b2, a0 b1 - a1 b0]: products [first terms | second terms].
_CROSS_L, _CROSS_R = _products([(1, 2, 1.0), (2, 0, 1.0), (0, 1, 1.0), (2, 1, 1.0), (0, 2, 1.0), (1, 0, 1.0)], 3)

# Hamilton product a * b = sum_k a_k T_k(b), T_k(b) a signed permutation of b; out_i is
# a_w T_0(b)_i + a_x T_1(b)_i + a_y T_2(b)_i + a_z T_3(b)_i summed in that order, which is the
# textbook formula with "- p" written as "+ (-p)" (exactly the same in floating point).
_HAMILTON_T = (
    ((_W, +1.0), (_X, +1.0), (_Y, +1.0), (_Z, +1.0)),   # a_w: [ bw,  bx,  by,  bz]
    ((_X, -1.0), (_W, +1.0), (_Z, -1.0), (_Y, +1.0)),   # a_x: [-bx,  bw, -bz,  by]
    ((_Y, -1.0), (_Z, +1.0), (_W, +1.0), (_X, -1.0)),   # a_y: [-by,  bz,  bw, -bx]
    ((_Z, -1.0), (_Y, -1.0), (_X, +1.0), (_W, +1.0)),   # a_z: [-bz, -by,  bx,  bw]
)
_MUL_L, _MUL_R = _products([(k, j, s) for k, block in enumerate(_HAMILTON_T) for j, s in block], 4)
_CONJ_MUL_L = _MUL_L * np.repeat([1.0, -1.0, -1.0, -1.0], 4)[:, None]  # picks conj(a)_k = (a_w, -a_x, -a_y, -a_z)_k

# Rotation matrix, row-major: R_rc = base + scale * (p1 + p2), p1 and p2 products of components
# (p2 with the formula's sign): R00 = 1 - 2 (yy + zz), R01 = 2 (xy - wz), R02 = 2 (xz + wy), ...
_DCM_PAIRS = [((_Y, _Y), (_Z, _Z, +1.0)), ((_X, _Y), (_W, _Z, -1.0)), ((_X, _Z), (_W, _Y, +1.0)),
              ((_X, _Y), (_W, _Z, +1.0)), ((_X, _X), (_Z, _Z, +1.0)), ((_Y, _Z), (_W, _X, -1.0)),
              ((_X, _Z), (_W, _Y, -1.0)), ((_Y, _Z), (_W, _X, +1.0)), ((_X, _X), (_Y, _Y, +1.0))]
_DCM_L, _DCM_R = _products([(i, j, 1.0) for (i, j), _ in _DCM_PAIRS] + [p2 for _, p2 in _DCM_PAIRS], 4)
_DCM_BASE = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])[:, None]
_DCM_SCALE = np.array([-2.0, 2.0, 2.0, 2.0, -2.0, 2.0, 2.0, 2.0, -2.0])[:, None]
# Third column of R, [2 (xz + wy), 2 (yz - wx), ((ww - xx) - yy) + zz], and third row (R^T's third
# column: world z in body), [2 (xz - wy), 2 (yz + wx), the same]: products [xz, yz, ww | wy, -wx, -xx | yy, zz].
_Z_AXIS_L, _Z_AXIS_R = _products([(_X, _Z, 1.0), (_Y, _Z, 1.0), (_W, _W, 1.0), (_W, _Y, 1.0), (_W, _X, -1.0),
                                  (_X, _X, -1.0), (_Y, _Y, 1.0), (_Z, _Z, 1.0)], 4)
# from_dcm on R flattened row-major (row 3 i + j): the diagonal and the negated diagonal terms of
# 1 + R00 - R11 - R22, 1 + R11 - R00 - R22, 1 + R22 - R00 - R11 ...
_SHEPPERD_TERMS = _picker([(0, 1.0), (4, 1.0), (8, 1.0), (4, -1.0), (0, -1.0), (0, -1.0),
                           (8, -1.0), (8, -1.0), (4, -1.0)], 9)
# ... the sums and differences of off-diagonal pairs, and which of them (6: none) each branch divides
_SHEPPERD_PAIRS = _pair_sums([(7, 5, -1.0), (2, 6, -1.0), (3, 1, -1.0), (1, 3, 1.0), (2, 6, 1.0), (5, 7, 1.0)], 9)
_SHEPPERD_NUM = np.array([[6, 0, 1, 2], [0, 6, 3, 4], [1, 3, 6, 5], [2, 4, 5, 6]])
_DIAG4 = np.arange(4)
_CONJ = np.array([1.0, -1.0, -1.0, -1.0])


def _back(x_t: np.ndarray) -> np.ndarray:
    """A (k, B) result as a C-ordered (B, k) array."""
    return np.ascontiguousarray(x_t.T)


# -- component-first (transposed) helpers ------------------------------------------------------
def sum_t(v_t: np.ndarray) -> np.ndarray:
    """Sums over the components of (k, B), left to right, (v0 + v1) + v2 ... -> (B,) (the order
    of ``np.sum(v, axis=1)`` on the (B, k) array)."""
    s = v_t[0] + v_t[1]
    for i in range(2, v_t.shape[0]):
        s += v_t[i]
    return s


def norm_t(v_t: np.ndarray) -> np.ndarray:
    """Euclidean norms of the columns of (k, B) -> (B,) (as ``np.linalg.norm(v, axis=1)``)."""
    return np.sqrt(sum_t(v_t * v_t))


def cross_t(a_t: np.ndarray, b_t: np.ndarray) -> np.ndarray:
    """Cross products a x b, (3, B) each -> (3, B)."""
    p = (_CROSS_L @ a_t) * (_CROSS_R @ b_t)
    return p[:3] - p[3:]


def mul_t(a_t: np.ndarray, b_t: np.ndarray) -> np.ndarray:
    """Hamilton products a * b, (4, B) each -> (4, B)."""
    t = (_MUL_L @ a_t) * (_MUL_R @ b_t)  # (16, B): rows 4k..4k+3 are a_k T_k(b)
    return ((t[0:4] + t[4:8]) + t[8:12]) + t[12:16]


def conj_mul_t(a_t: np.ndarray, b_t: np.ndarray) -> np.ndarray:
    """conj(a) * b, (4, B) each -> (4, B): the numbers of ``mul_t(conj(a), b)``."""
    t = (_CONJ_MUL_L @ a_t) * (_MUL_R @ b_t)
    return ((t[0:4] + t[4:8]) + t[8:12]) + t[12:16]


def normalize_t(q_t: np.ndarray) -> np.ndarray:
    """Unit quaternions q / |q|, (4, B) -> (4, B)."""
    return q_t / norm_t(q_t)


def canonical_t(q_t: np.ndarray) -> np.ndarray:
    """The quaternions with w >= 0 representing the same rotations, (4, B) -> (4, B)."""
    return np.where(q_t[0] < 0.0, -q_t, q_t)


def z_axes_t(q_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(body z in world, world z in body), (3, B) each, from q (4, B): the third column and the
    third row of R (the numbers of ``dcm_z(q)`` and ``dcm_z(conj(q))``)."""
    p = (_Z_AXIS_L @ q_t) * (_Z_AXIS_R @ q_t)  # [xz, yz, ww, wy, -wx, -xx, yy, zz]
    z_world = np.empty((3, q_t.shape[1]))
    world_z = np.empty((3, q_t.shape[1]))
    z_world[:2] = 2 * (p[0:2] + p[3:5])  # 2 (xz + wy), 2 (yz - wx)
    world_z[:2] = 2 * (p[0:2] - p[3:5])  # 2 (xz - wy), 2 (yz + wx)
    z_world[2] = world_z[2] = ((p[2] + p[5]) - p[6]) + p[7]
    return z_world, world_z


def dcm_z_t(q_t: np.ndarray) -> np.ndarray:
    """Body z axis expressed in world, (3, B), from q (4, B)."""
    p = (_Z_AXIS_L @ q_t) * (_Z_AXIS_R @ q_t)
    out = np.empty((3, q_t.shape[1]))
    out[:2] = 2 * (p[0:2] + p[3:5])
    out[2] = ((p[2] + p[5]) - p[6]) + p[7]
    return out


def from_dcm_t(r: np.ndarray) -> np.ndarray:
    """Quaternions (4, B) from rotation matrices given as rows (9, B), R_ij in row 3 i + j.

    Shepperd's method: four formulas, each divided by s_k = 2 sqrt(1 + trace) or
    2 sqrt(1 + 2 R_kk - trace) (k = 1..3); per column the one of the largest of (trace, R00,
    R11, R22), which keeps s_k away from 0.
    """
    B = r.shape[1]
    terms = _SHEPPERD_TERMS @ r  # (9, B): [R00, R11, R22 | -R11, -R00, -R00 | -R22, -R22, -R11]
    tr = (terms[0] + terms[1]) + terms[2]
    arg = np.empty((4, B))
    arg[0] = 1.0 + tr
    arg[1:] = ((1.0 + terms[0:3]) + terms[3:6]) + terms[6:9]  # 1 + R00 - R11 - R22, ...
    s = np.sqrt(np.maximum(arg, 1e-12)) * 2
    pairs = np.zeros((7, B))  # [R21 - R12, R02 - R20, R10 - R01, R01 + R10, R02 + R20, R12 + R21, 0]
    pairs[:6] = _SHEPPERD_PAIRS @ r
    branches = pairs[_SHEPPERD_NUM] / s[:, None, :]  # (4 branches, 4 components, B)
    branches[_DIAG4, _DIAG4] = 0.25 * s  # each branch's own component
    crit = np.empty((4, B))
    crit[0] = tr
    crit[1:] = terms[0:3]
    k = np.argmax(crit, axis=0)
    q_t = np.ascontiguousarray(branches[k, :, np.arange(B)].T)  # (4, B)
    return canonical_t(normalize_t(q_t))


def from_two_vectors_t(src_t: np.ndarray, dst_t: np.ndarray) -> np.ndarray:
    """Shortest rotations (4, B) taking unit vectors src to dst, (3, B) each (as PX4's
    Quaternion(src, dst))."""
    cr = cross_t(src_t, dst_t)
    dt = sum_t(src_t * dst_t)
    q_t = np.empty((4, src_t.shape[1]))
    q_t[0] = dt + np.sqrt(sum_t(src_t * src_t) * sum_t(dst_t * dst_t))
    q_t[1:] = cr
    # Opposite vectors: any axis orthogonal to src, 180 degrees.
    bad = (norm_t(cr) < 1e-9) & (dt < 0)
    if bad.any():
        src = src_t.T[bad]
        ortho = np.cross(src, np.array([1.0, 0.0, 0.0]))
        small = np.linalg.norm(ortho, axis=1) < 1e-6
        ortho[small] = np.cross(src[small], np.array([0.0, 1.0, 0.0]))
        q_t[0, bad] = 0.0
        q_t[1:, bad] = ortho.T
    return normalize_t(q_t)


def from_rotvec_t(v_t: np.ndarray) -> np.ndarray:
    """Quaternion exp: rotations by the vectors v (rad), (3, B) -> (4, B)."""
    ang = norm_t(v_t)
    half = 0.5 * ang
    # sin(half)/ang with a series for tiny angles.
    big = ang > 1e-8
    if big.all():
        k = np.sin(half) / ang
    else:
        k = np.where(big, np.sin(half) / np.where(big, ang, 1.0), 0.5 - ang * ang / 48.0)
    q_t = np.empty((4, v_t.shape[1]))
    q_t[0] = np.cos(half)
    q_t[1:] = v_t * k
    return q_t


# -- batch-first helpers -----------------------------------------------------------------------
def sum3(v: np.ndarray) -> np.ndarray:
    """Row sums of a (B, 3) array, (v0 + v1) + v2 -> (B,) (the order of ``np.sum(v, axis=1)``)."""
    return (v[:, 0] + v[:, 1]) + v[:, 2]


def norm3(v: np.ndarray) -> np.ndarray:
    """Row-wise Euclidean norms of a (B, 3) array -> (B,) (as ``np.linalg.norm(v, axis=1)``)."""
    return np.sqrt(sum3(v * v))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product a x b of (B, 3) arrays -> (B, 3); equal to ``np.cross(a, b)``."""
    return _back(cross_t(a.T, b.T))


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b, (B, 4)."""
    return _back(mul_t(a.T, b.T))


def conj_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """conj(a) * b, (B, 4): the same numbers as ``mul(conj(a), b)`` in one call less."""
    return _back(conj_mul_t(a.T, b.T))


def conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion), (B, 4)."""
    return q * _CONJ


def normalize(q: np.ndarray) -> np.ndarray:
    """q / |q| per row, (B, 4)."""
    return q / np.sqrt(np.add.reduce(q * q, axis=1, keepdims=True))


def canonical(q: np.ndarray) -> np.ndarray:
    """The quaternion with w >= 0 representing the same rotation."""
    return np.where(q[:, :1] < 0.0, -q, q)


def to_dcm(q: np.ndarray) -> np.ndarray:
    """Rotation matrices R (B, 3, 3) with v_world = R @ v_body."""
    p = (_DCM_L @ q.T) * (_DCM_R @ q.T)  # (18, B): first and second products of each entry
    return _back(_DCM_BASE + _DCM_SCALE * (p[:9] + p[9:])).reshape(-1, 3, 3)


def dcm_z(q: np.ndarray) -> np.ndarray:
    """Body z axis expressed in world, (B, 3) (third column of R)."""
    return _back(dcm_z_t(q.T))


def from_dcm(R: np.ndarray) -> np.ndarray:
    """Quaternions (B, 4) from rotation matrices (B, 3, 3), robust for every rotation (see
    :func:`from_dcm_t`)."""
    return _back(from_dcm_t(R.reshape(R.shape[0], 9).T))


def from_two_vectors(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Shortest rotation taking unit vectors src to dst, (B, 4) (as PX4's Quaternion(src, dst))."""
    return _back(from_two_vectors_t(src.T, dst.T))


def from_rotvec(v: np.ndarray) -> np.ndarray:
    """Quaternion exp: rotation by the vector v (rad), (B, 3) -> (B, 4)."""
    return _back(from_rotvec_t(v.T))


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
    w, x, y, z = q.T
    out = np.empty((3, q.shape[0]))
    out[0] = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    out[1] = np.arcsin(np.minimum(np.maximum(2 * (w * y - z * x), -1.0), 1.0))
    out[2] = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return _back(out)


def cos_tilt(q: np.ndarray) -> np.ndarray:
    """Cosine of the angle between body z and world z, (B,) from q (B, 4): R22 =
    ``((ww - xx) - yy) + zz``, the numbers of ``dcm_z(q)[:, 2]`` (its ``ww + (-xx)`` is ``ww - xx``
    exactly) in fewer numpy calls."""
    w, x, y, z = q.T
    return ((w * w - x * x) - y * y) + z * z


def roll_pitch(q: np.ndarray) -> np.ndarray:
    """Roll and pitch (B, 2) rad of quaternions (B, 4): the first two columns of :func:`to_euler`
    (the same formulas), without the yaw."""
    w, x, y, z = q.T
    out = np.empty((2, q.shape[0]))
    out[0] = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    out[1] = np.arcsin(np.minimum(np.maximum(2 * (w * y - z * x), -1.0), 1.0))
    return _back(out)


def tilt_rad(q: np.ndarray) -> np.ndarray:
    """Angle between body z and world z (rad), (B,)."""
    return np.arccos(np.clip(dcm_z_t(q.T)[2], -1.0, 1.0))
