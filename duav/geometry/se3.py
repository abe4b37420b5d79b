"""SO(3)/SE(3) exponential and logarithm maps, transforms and conversions.

See :mod:`duav.geometry` for the conventions (target_T_source, twists (omega, v)).
Every function takes and returns plain ``numpy`` float64 arrays so that it can be
used from any algorithm package without importing a transport or GTSAM.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_EPS = 1e-9


def skew(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix ``[w]x`` of a 3-vector, shape (3, 3)."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def exp_so3(omega: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of the rotation vector ``omega`` (3,) [rad] (Rodrigues)."""
    omega = np.asarray(omega, dtype=float)
    theta = math.sqrt(float(omega @ omega))
    K = skew(omega)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    a = math.sin(theta) / theta
    b = (1.0 - math.cos(theta)) / (theta * theta)
    return np.eye(3) + a * K + b * K @ K


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) [rad] of the rotation matrix ``R`` (3, 3); |result| <= pi."""
    R = np.asarray(R, dtype=float)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    cos_t = 0.5 * (float(np.trace(R)) - 1.0)
    sin_t = 0.5 * math.sqrt(float(w @ w))
    theta = math.atan2(sin_t, cos_t)  # well conditioned at 0 and at pi, unlike acos
    if theta < 1e-6:
        return 0.5 * w
    if math.pi - theta < 1e-3:
        # Near pi: axis from the symmetric part, aa^T = (sym(R) - cos I) / (1 - cos).
        A = (0.5 * (R + R.T) - cos_t * np.eye(3)) / (1.0 - cos_t)
        k = int(np.argmax(np.diag(A)))
        axis = A[:, k] / math.sqrt(max(A[k, k], _EPS))
        axis /= np.linalg.norm(axis)
        if axis @ w < 0:
            axis = -axis
        return theta * axis
    return theta / (2.0 * math.sin(theta)) * w


def _left_jacobian(omega: np.ndarray) -> np.ndarray:
    theta = math.sqrt(float(omega @ omega))
    K = skew(omega)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    t2 = theta * theta
    return (
        np.eye(3)
        + (1.0 - math.cos(theta)) / t2 * K
        + (theta - math.sin(theta)) / (t2 * theta) * K @ K
    )


def _left_jacobian_inv(omega: np.ndarray) -> np.ndarray:
    theta = math.sqrt(float(omega @ omega))
    K = skew(omega)
    if theta < 1e-8:
        return np.eye(3) - 0.5 * K + K @ K / 12.0
    half = 0.5 * theta
    c = (1.0 - half * math.cos(half) / math.sin(half)) / (theta * theta)
    return np.eye(3) - 0.5 * K + c * K @ K


def make_T(R: np.ndarray | None = None, p: np.ndarray | None = None) -> np.ndarray:
    """Homogeneous transform (4, 4) from a rotation (3, 3) and a translation (3,)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if p is not None:
        T[:3, 3] = p
    return T


def exp_se3(xi: np.ndarray) -> np.ndarray:
    """Transform (4, 4) reached by applying the constant twist ``xi`` = (omega, v) (6,) for 1 s."""
    xi = np.asarray(xi, dtype=float)
    omega, v = xi[:3], xi[3:]
    return make_T(exp_so3(omega), _left_jacobian(omega) @ v)


def log_se3(T: np.ndarray) -> np.ndarray:
    """Twist (6,) = (omega, v) with ``exp_se3(log_se3(T)) == T``."""
    T = np.asarray(T, dtype=float)
    omega = log_so3(T[:3, :3])
    v = _left_jacobian_inv(omega) @ T[:3, 3]
    return np.concatenate([omega, v])


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (4, 4), exact (no general matrix inverse)."""
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def compose(*Ts: np.ndarray) -> np.ndarray:
    """Product ``Ts[0] @ Ts[1] @ ...`` of transforms."""
    out = np.eye(4)
    for T in Ts:
        out = out @ T
    return out


def adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint (6, 6) of ``T`` for twists ordered (omega, v): ``Ad_T @ xi`` moves xi's frame."""
    R, p = T[:3, :3], T[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, 3:] = R
    Ad[3:, :3] = skew(p) @ R
    return Ad


def interpolate(T0: np.ndarray, T1: np.ndarray, alpha: float) -> np.ndarray:
    """Geodesic interpolation: ``T0 @ exp(alpha * log(T0^-1 T1))``; alpha in [0, 1]."""
    return T0 @ exp_se3(alpha * log_se3(inv(T0) @ T1))


def is_transform(T: np.ndarray, tol: float = 1e-6) -> bool:
    """True iff ``T`` is a finite (4, 4) rigid transform (orthonormal, det +1).

    Hot path (every arm state and estimate is checked): plain Python floats, ~3 us.
    """
    T = np.asarray(T)
    if T.shape != (4, 4):
        return False
    a, b, c, _, d, e, f, _, g, h, i, _, l0, l1, l2, l3 = T.ravel().tolist()
    # Rows orthonormal (R R^T = I) and a right-handed triple product: det = +1.
    # NaN fails every comparison, so a non-finite T is rejected too.
    checks = (a * a + b * b + c * c - 1.0, d * d + e * e + f * f - 1.0,
              g * g + h * h + i * i - 1.0, a * d + b * e + c * f, a * g + b * h + c * i,
              d * g + e * h + f * i,
              a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) - 1.0,
              l0, l1, l2, l3 - 1.0)
    return all(abs(x) < tol for x in checks) and all(
        math.isfinite(x) for x in (T[0, 3], T[1, 3], T[2, 3]))


def quat_from_R(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) = (w, x, y, z), w >= 0, of a rotation matrix (3, 3)."""
    R = np.asarray(R, dtype=float)
    tr = float(np.trace(R))
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s,
                      (R[1, 0] - R[0, 1]) / s])
    else:
        k = int(np.argmax(np.diag(R)))
        i, j, m = k, (k + 1) % 3, (k + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[m, m], _EPS))
        q = np.empty(4)
        q[0] = (R[m, j] - R[j, m]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + m] = (R[m, i] + R[i, m]) / s
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def R_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (w, x, y, z) (normalised here)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def R_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (3, 3), angles in rad."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def rpy_from_R(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) [rad] (3,) with ``R == R_from_rpy(*rpy)`` away from pitch = +-pi/2."""
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return np.array([roll, pitch, yaw])


@dataclass(frozen=True)
class SE3:
    """Immutable rigid transform, a thin typed wrapper over a (4, 4) matrix.

    ``SE3`` composes with ``@`` and converts with :meth:`matrix`; the functional API
    above is what hot paths use.
    """

    R: np.ndarray
    p: np.ndarray

    @staticmethod
    def identity() -> SE3:
        return SE3(np.eye(3), np.zeros(3))

    @staticmethod
    def from_matrix(T: np.ndarray) -> SE3:
        T = np.asarray(T, dtype=float)
        return SE3(T[:3, :3].copy(), T[:3, 3].copy())

    @staticmethod
    def exp(xi: np.ndarray) -> SE3:
        return SE3.from_matrix(exp_se3(xi))

    def log(self) -> np.ndarray:
        return log_se3(self.matrix())

    def matrix(self) -> np.ndarray:
        return make_T(self.R, self.p)

    def inverse(self) -> SE3:
        return SE3(self.R.T, -self.R.T @ self.p)

    def __matmul__(self, other: SE3) -> SE3:
        return SE3(self.R @ other.R, self.R @ other.p + self.p)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points of shape (N, 3) or (3,)."""
        return np.asarray(points) @ self.R.T + self.p
