"""Rotations: skew matrices, DCMs, quaternions, rotation vectors, Euler angles.

Conventions (see ``docs/conventions.md``):

* ``C_a_from_b`` maps a vector's components in frame *b* to frame *a*: ``v_a = C_a_from_b @ v_b``.
  In the assignment's notation ``C_a_from_b = D_a^b``.
* Quaternions are scalar-first Hamilton quaternions ``q = [w, x, y, z]``; ``q_a_from_b`` has the
  DCM ``C_a_from_b`` and composes like it: ``q_a_from_c = q_a_from_b ⊗ q_b_from_c``.
* A rotation vector ``φ`` (rad) is the axis-angle of the rotation whose DCM is
  ``exp([φ×])``; ``C_a_from_b = exp([φ×])`` means frame *b* is frame *a* turned by ``φ``.

Every function accepts a leading batch shape ``(..., 3)``, ``(..., 4)`` or ``(..., 3, 3)``.

The ``*_lanes`` kernels are the compiled per-lane forms the engine uses (:mod:`insalign.core.jit`):
components on the first axis, a block of W runs on the last, ``(3, W)``, ``(4, W)``, ``(3, 3, W)``.
They do the arithmetic of their numpy counterparts, which are their test oracle.
"""

import numpy as np

from insalign.core.jit import kernel


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v×]`` such that ``skew(a) @ b == cross(a, b)``; shape (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` over the last axis (faster than ``np.cross`` for small batched vectors)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def C_ned_from_body_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Body-to-NED DCM from 3-2-1 (yaw, pitch, roll) Euler angles, rad.

    The body frame is NED turned by yaw about D, then pitch about the new y, then roll about
    the new x. The assignment's true attitude ``D_b^t`` is the transpose of this matrix.
    """
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([
        [cp * cy, -cr * sy + sr * sp * cy, sr * sy + cr * sp * cy],
        [cp * sy, cr * cy + sr * sp * sy, -sr * cy + cr * sp * sy],
        [-sp, sr * cp, cr * cp],
    ])


def euler_from_C_ned_from_body(C: np.ndarray) -> np.ndarray:
    """Inverse of :func:`C_ned_from_body_euler`: ``[roll, pitch, yaw]`` in rad, shape (..., 3)."""
    roll = np.arctan2(C[..., 2, 1], C[..., 2, 2])
    pitch = -np.arcsin(np.clip(C[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(C[..., 1, 0], C[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_multiply(p: np.ndarray, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` (scalar first), broadcasting over leading axes."""
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    if out is None:
        out = np.empty(np.broadcast_shapes(p.shape, q.shape))
    w = pw * qw - px * qx - py * qy - pz * qz
    x = pw * qx + px * qw + py * qz - pz * qy
    y = pw * qy - px * qz + py * qw + pz * qx
    z = pw * qz + px * qy - py * qx + pz * qw
    out[..., 0], out[..., 1], out[..., 2], out[..., 3] = w, x, y, z
    return out


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion): ``q_b_from_a`` from ``q_a_from_b``."""
    out = np.array(q, dtype=float, copy=True)
    out[..., 1:] *= -1.0
    return out


def _half_angle_terms(a2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sin(a/2)/a`` and ``cos(a/2)`` from ``a² = |φ|²``, by series where a² < 1e-6 rad².

    The series stops at the a⁴ term (error < a⁶/10⁵, below rounding there). The branch is
    decided per element on a², so a run's result never depends on the rest of its batch.
    """
    if np.all(a2 < 1e-6):
        return 0.5 - a2 / 48.0 + a2 * a2 / 3840.0, 1.0 - a2 / 8.0 + a2 * a2 / 384.0
    a = np.sqrt(a2)
    small = a2 < 1e-6
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(small, 0.5 - a2 / 48.0 + a2 * a2 / 3840.0, np.sin(0.5 * a) / np.where(small, 1.0, a))
        w = np.where(small, 1.0 - a2 / 8.0 + a2 * a2 / 384.0, np.cos(0.5 * a))
    return k, w


def quat_from_rotvec(phi: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector ``φ`` (rad): ``[cos(|φ|/2), sin(|φ|/2) φ/|φ|]``.

    A Taylor series is used below 1e-3 rad so that tiny increments (Earth rate over 10 ms is
    ~7e-7 rad) keep full precision.
    """
    phi = np.asarray(phi, dtype=float)
    a2 = phi[..., 0] ** 2 + phi[..., 1] ** 2 + phi[..., 2] ** 2
    out = np.empty(phi.shape[:-1] + (4,))
    k, w = _half_angle_terms(a2)
    out[..., 0] = w
    out[..., 1:] = k[..., None] * phi
    return out


def rotvec_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of a unit quaternion, shortest rotation (|φ| ≤ π)."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., :1] < 0.0, -q, q)
    v = q[..., 1:]
    # explicit fixed-order sum (an einsum/axis reduction may pick its order from the layout)
    s = np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2])
    angle = 2.0 * np.arctan2(s, q[..., 0])
    with np.errstate(invalid="ignore", divide="ignore"):
        # angle/s -> 2/w as s -> 0 (series keeps precision for tiny rotations)
        k = np.where(s < 1e-8, 2.0 / q[..., 0] * (1.0 + s * s / (3.0 * q[..., 0] ** 2)),
                     angle / np.where(s < 1e-8, 1.0, s))
    return k[..., None] * v


def C_from_quat(q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """DCM of a unit quaternion: ``C_a_from_b`` from ``q_a_from_b``; shape (..., 3, 3)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    if out is None:
        out = np.empty(q.shape[:-1] + (3, 3))
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    out[..., 0, 0] = ww + xx - yy - zz
    out[..., 0, 1] = 2.0 * (xy - wz)
    out[..., 0, 2] = 2.0 * (xz + wy)
    out[..., 1, 0] = 2.0 * (xy + wz)
    out[..., 1, 1] = ww - xx + yy - zz
    out[..., 1, 2] = 2.0 * (yz - wx)
    out[..., 2, 0] = 2.0 * (xz - wy)
    out[..., 2, 1] = 2.0 * (yz + wx)
    out[..., 2, 2] = ww - xx - yy + zz
    return out


def quat_from_C(C: np.ndarray) -> np.ndarray:
    """Unit quaternion (w ≥ 0) of a proper orthogonal DCM, via Shepperd's method."""
    C = np.asarray(C, dtype=float)
    batch = C.shape[:-2]
    Cf = C.reshape(-1, 3, 3)
    q = np.empty((Cf.shape[0], 4))
    tr = np.trace(Cf, axis1=1, axis2=2)
    cand = np.stack([tr, Cf[:, 0, 0], Cf[:, 1, 1], Cf[:, 2, 2]], axis=1)
    i = np.argmax(cand, axis=1)
    for n in range(Cf.shape[0]):  # only used outside the hot path (initialisation, tests)
        M = Cf[n]
        if i[n] == 0:
            w = 0.5 * np.sqrt(1.0 + tr[n])
            q[n] = [w, (M[2, 1] - M[1, 2]) / (4 * w), (M[0, 2] - M[2, 0]) / (4 * w),
                    (M[1, 0] - M[0, 1]) / (4 * w)]
        elif i[n] == 1:
            x = 0.5 * np.sqrt(1.0 + 2 * M[0, 0] - tr[n])
            q[n] = [(M[2, 1] - M[1, 2]) / (4 * x), x, (M[0, 1] + M[1, 0]) / (4 * x),
                    (M[0, 2] + M[2, 0]) / (4 * x)]
        elif i[n] == 2:
            y = 0.5 * np.sqrt(1.0 + 2 * M[1, 1] - tr[n])
            q[n] = [(M[0, 2] - M[2, 0]) / (4 * y), (M[0, 1] + M[1, 0]) / (4 * y), y,
                    (M[1, 2] + M[2, 1]) / (4 * y)]
        else:
            z = 0.5 * np.sqrt(1.0 + 2 * M[2, 2] - tr[n])
            q[n] = [(M[1, 0] - M[0, 1]) / (4 * z), (M[0, 2] + M[2, 0]) / (4 * z),
                    (M[1, 2] + M[2, 1]) / (4 * z), z]
    q = np.where(q[:, :1] < 0.0, -q, q)
    return q.reshape(batch + (4,))


def rotvec_from_C(C: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of a DCM: ``C = exp([φ×])``."""
    return rotvec_from_quat(quat_from_C(C))


def C_from_rotvec(phi: np.ndarray) -> np.ndarray:
    """DCM ``exp([φ×])`` of a rotation vector (rad)."""
    return C_from_quat(quat_from_rotvec(phi))


# --- compiled per-lane forms (components first, W runs last) ------------------------------------

@kernel
def quat_from_rotvec_lanes(phi, out, W):
    """:func:`quat_from_rotvec` for (3, W) → (4, W): the series branch in a vector loop, the rare
    lanes with ``|φ|² ≥ 1e-6 rad²`` redone with sin/cos afterwards."""
    big = False
    for w in range(W):
        p0, p1, p2 = phi[0, w], phi[1, w], phi[2, w]
        a2 = p0 * p0 + p1 * p1 + p2 * p2
        k = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
        out[0, w] = 1.0 - a2 / 8.0 + a2 * a2 / 384.0
        out[1, w] = k * p0
        out[2, w] = k * p1
        out[3, w] = k * p2
        big |= not (a2 < 1e-6)
    if big:
        for w in range(W):
            p0, p1, p2 = phi[0, w], phi[1, w], phi[2, w]
            a2 = p0 * p0 + p1 * p1 + p2 * p2
            if not (a2 < 1e-6):
                a = np.sqrt(a2)
                k = np.sin(0.5 * a) / a
                out[0, w] = np.cos(0.5 * a)
                out[1, w] = k * p0
                out[2, w] = k * p1
                out[3, w] = k * p2


@kernel
def quat_multiply_lanes(p, q, out, W):
    """:func:`quat_multiply` ``out = p ⊗ q`` for (4, W) quaternions; ``out`` may be p or q."""
    for w in range(W):
        pw, px, py, pz = p[0, w], p[1, w], p[2, w], p[3, w]
        qw, qx, qy, qz = q[0, w], q[1, w], q[2, w], q[3, w]
        out[0, w] = pw * qw - px * qx - py * qy - pz * qz
        out[1, w] = pw * qx + px * qw + py * qz - pz * qy
        out[2, w] = pw * qy - px * qz + py * qw + pz * qx
        out[3, w] = pw * qz + px * qy - py * qx + pz * qw


@kernel
def quat_normalise_lanes(q, W):
    """``q ← q / |q|`` for (4, W) quaternions."""
    for w in range(W):
        n = np.sqrt(q[0, w] * q[0, w] + q[1, w] * q[1, w] + q[2, w] * q[2, w] + q[3, w] * q[3, w])
        q[0, w] = q[0, w] / n
        q[1, w] = q[1, w] / n
        q[2, w] = q[2, w] / n
        q[3, w] = q[3, w] / n


@kernel
def C_from_quat_lanes(q, C, W):
    """:func:`C_from_quat` for (4, W) → (3, 3, W)."""
    for w in range(W):
        qw, x, y, z = q[0, w], q[1, w], q[2, w], q[3, w]
        ww, xx, yy, zz = qw * qw, x * x, y * y, z * z
        xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, qw * x, qw * y, qw * z
        C[0, 0, w] = ww + xx - yy - zz
        C[0, 1, w] = 2.0 * (xy - wz)
        C[0, 2, w] = 2.0 * (xz + wy)
        C[1, 0, w] = 2.0 * (xy + wz)
        C[1, 1, w] = ww - xx + yy - zz
        C[1, 2, w] = 2.0 * (yz - wx)
        C[2, 0, w] = 2.0 * (xz - wy)
        C[2, 1, w] = 2.0 * (yz + wx)
        C[2, 2, w] = ww - xx - yy + zz
