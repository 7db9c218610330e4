"""Small SO(3) helpers used by the kinestatic model (pure numpy, single-point hot path).

Conventions: rotation vectors ``phi`` [rad], shape (3,); a palm rotation is parametrised as
``R_WH = R0 @ exp(phi)`` (a body-frame increment about the restart's initial rotation ``R0``), so
the optimizer starts at ``phi = 0`` and never meets the ``|phi| = π`` singularity in practice.
"""

from __future__ import annotations

import math

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """The matrix [v]× with [v]× w = v × w.  v: shape (3,)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


# Row k is [e_k]× flattened: [v]×.ravel() = v @ _SKEW_BASIS (exact: one ±1 term per entry).
_SKEW_BASIS = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0],
                        [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0],
                        [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]])


def skews(V: np.ndarray) -> np.ndarray:
    """Batched :func:`skew`: V shape (..., 3) -> shape (..., 3, 3), [v]× for every row."""
    return (V @ _SKEW_BASIS).reshape(V.shape[:-1] + (3, 3))


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for shape (..., 3) arrays (broadcasting); much cheaper than np.cross on tiny inputs."""
    if a.ndim == 1 and b.ndim == 1:
        a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
        b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
        return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    return (skews(a) @ b[..., None])[..., 0]


def _rodrigues(x: float, y: float, z: float, a: float, b: float) -> np.ndarray:
    """I + a K + b K² for K = [(x, y, z)]×, from scalars (K² = v vᵀ − |v|² I): shape (3, 3)."""
    xy, xz, yz = x * y, x * z, y * z
    xx, yy, zz = x * x, y * y, z * z
    return np.array([[1.0 - b * (yy + zz), b * xy - a * z, b * xz + a * y],
                     [b * xy + a * z, 1.0 - b * (xx + zz), b * yz - a * x],
                     [b * xz - a * y, b * yz + a * x, 1.0 - b * (xx + yy)]])


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: the rotation matrix of rotation vector ``phi``, shape (3,) -> (3, 3)."""
    x, y, z = (float(v) for v in phi)
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-16:
        return _rodrigues(x, y, z, 1.0, 0.5)
    theta = math.sqrt(theta2)
    return _rodrigues(x, y, z, math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta2)


def so3_right_jacobian(phi: np.ndarray) -> np.ndarray:
    """Right Jacobian J_r of SO(3): exp(phi + dphi) ≈ exp(phi) exp(J_r(phi) dphi).  (3,) -> (3, 3)."""
    x, y, z = (float(v) for v in phi)
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-12:
        return _rodrigues(x, y, z, -0.5, 1.0 / 6.0)
    theta = math.sqrt(theta2)
    a = (1.0 - math.cos(theta)) / theta2
    b = (theta - math.sin(theta)) / (theta2 * theta)
    return _rodrigues(x, y, z, -a, b)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix, shape (3, 3) -> (3,), angle in [0, π].

    The angle is atan2(sin, cos) of the antisymmetric and symmetric parts: acos of the trace
    alone put 4e-11 of error in θ near π, which sin θ ≈ π − θ turned into 1e-4 of error in
    |phi| at π − θ = 1e-6.
    """
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    sin_t = 0.5 * math.sqrt(float(w @ w))
    cos_t = 0.5 * (float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0)
    theta = math.atan2(sin_t, cos_t)
    if theta < 1e-6:
        return 0.5 * w
    if math.pi - theta < 1e-6:
        # Near π, w vanishes: the axis from the symmetric part, cos θ I + (1 − cos θ) a aᵀ,
        # its column of largest diagonal, signed along w.
        B = (0.5 * (R + R.T) - cos_t * np.eye(3)) / (1.0 - cos_t)
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
        axis /= np.linalg.norm(axis)
        if axis @ w < 0.0:
            axis = -axis
        return theta * axis
    return (theta / (2.0 * sin_t)) * w


def so3_left_jacobian_inverse(phi: np.ndarray) -> np.ndarray:
    """J_l^{-1}(phi): d log(exp(eps) R) / d eps at eps = 0 for phi = log(R).  (3,) -> (3, 3)."""
    x, y, z = (float(v) for v in phi)
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-12:
        return _rodrigues(x, y, z, -0.5, 1.0 / 12.0)
    theta = math.sqrt(theta2)
    c = (1.0 / theta2) - (1.0 + math.cos(theta)) / (2.0 * theta * math.sin(theta))
    return _rodrigues(x, y, z, -0.5, c)


def rotation_z(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_aligning(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A rotation R with R a = b for unit vectors a, b, shape (3,) each -> (3, 3)."""
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1.0 + 1e-12:
        # Opposite: rotate by π about any axis orthogonal to a.
        axis = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])
        axis /= np.linalg.norm(axis)
        return so3_exp(math.pi * axis)
    K = skew(v)
    return np.eye(3) + K + K @ K / (1.0 + c)


def least_aligned_axis(m: np.ndarray) -> np.ndarray:
    """The world axis e_k least aligned with the unit vector m (|e_k · m| minimal), shape (3,)."""
    e = np.zeros(3)
    e[int(np.argmin(np.abs(m)))] = 1.0
    return e
