"""KUKA LWR4+ kinematics: forward kinematics, geometric Jacobian, joint limits, DLS IK.

Standard Denavit-Hartenberg parameters (``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``), all
``a_i = 0``::

    i      1      2      3      4      5      6      7
    d    0.310  0      0.400  0      0.390  0      0.078   [m]  (d7: flange)
    alpha +90°  -90°   -90°   +90°   +90°   -90°   0

At ``q = 0`` the arm stands straight up: flange at ``(0, 0, 1.178)`` in g with the flange
frame aligned with g.  Shoulder (joint 2 axis) at z = 0.31 m, elbow (joint 4) at 0.71 m,
wrist (joint 6) at 1.10 m.

Frames: ``g`` arm base (z up), ``h`` flange.  Twists and Jacobian rows follow the project
convention **(omega, v)**: ``J @ qdot = (omega_g, v_g)`` with the angular velocity and the
linear velocity of the flange origin, both expressed in g.  :func:`fri_jacobian` reorders
to the FRI row order (X, Y, Z, RZ, RY, RX).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from duav.geometry import log_so3

D = (0.310, 0.0, 0.400, 0.0, 0.390, 0.0, 0.078)
ALPHA = (math.pi / 2, -math.pi / 2, -math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2, 0.0)
N_JOINTS = 7

Q_MAX_DEG = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0)
Q_MAX = np.radians(np.array(Q_MAX_DEG))
Q_MIN = -Q_MAX

_CA = tuple(math.cos(a) for a in ALPHA)
_SA = tuple(round(math.sin(a)) * 1.0 for a in ALPHA)  # exactly +-1 / 0
_CA = tuple(round(c) * 1.0 for c in _CA)


def _check_q(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (N_JOINTS,):
        raise ValueError(f"joint vector must have shape (7,), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("joint vector contains NaN/inf")
    return q


def _chain(q: np.ndarray) -> tuple[list[tuple[float, ...]], list[tuple[float, float, float]]]:
    """Plain-float forward chain: rotations g_R_i (row-major 9-tuples) and origins, i = 0..7."""
    r = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    p = (0.0, 0.0, 0.0)
    Rs = [r]
    ps = [p]
    for i in range(N_JOINTS):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa, d = _CA[i], _SA[i], D[i]
        # A = [[ct, -st ca, st sa], [st, ct ca, -ct sa], [0, sa, ca]], translation (0, 0, d)
        a00, a01, a02 = ct, -st * ca, st * sa
        a10, a11, a12 = st, ct * ca, -ct * sa
        a21, a22 = sa, ca
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = r
        p = (p[0] + r2 * d, p[1] + r5 * d, p[2] + r8 * d)
        r = (
            r0 * a00 + r1 * a10, r0 * a01 + r1 * a11 + r2 * a21, r0 * a02 + r1 * a12 + r2 * a22,
            r3 * a00 + r4 * a10, r3 * a01 + r4 * a11 + r5 * a21, r3 * a02 + r4 * a12 + r5 * a22,
            r6 * a00 + r7 * a10, r6 * a01 + r7 * a11 + r8 * a21, r6 * a02 + r7 * a12 + r8 * a22,
        )
        Rs.append(r)
        ps.append(p)
    return Rs, ps


def link_transforms(q: np.ndarray) -> list[np.ndarray]:
    """Cumulative transforms ``g_T_i`` for i = 0..7 (list of 8 arrays (4, 4)); [7] = g_T_h."""
    q = _check_q(q)
    Rs, ps = _chain(q)
    out = []
    for r, p in zip(Rs, ps, strict=True):
        T = np.eye(4)
        T[:3, :3] = np.array(r).reshape(3, 3)
        T[:3, 3] = p
        out.append(T)
    return out


def fk(q: np.ndarray) -> np.ndarray:
    """Flange pose ``g_T_h`` (4, 4) for joint angles ``q`` (7,) [rad]."""
    q = _check_q(q)
    Rs, ps = _chain(q)
    T = np.eye(4)
    T[:3, :3] = np.array(Rs[-1]).reshape(3, 3)
    T[:3, 3] = ps[-1]
    return T


FlatPoseJacobian = tuple[tuple[float, ...], tuple[float, float, float],
                         list[tuple[float, float, float, float, float, float]]]

# The LWR4+ twists are +-90 deg (joints 1-6) and 0 (joint 7): the fast chain below uses
# A_i's zeros and ones symbolically (multiplications by 0 / +-1 are exact, so it computes the
# same numbers as the generic chain, up to the sign of exact zeros).
assert _CA == (0.0,) * 6 + (1.0,) and _SA == (1.0, -1.0, -1.0, 1.0, 1.0, -1.0, 0.0)


def fk_and_jacobian_flat(q: list[float] | tuple[float, ...]) -> FlatPoseJacobian:
    """FK and Jacobian on plain floats (the simulator's 1 kHz path; no checks, no numpy).

    Parameters
    ----------
    q : 7 finite joint angles [rad] (the caller guarantees length and finiteness).

    Returns
    -------
    ``(R, p, cols)``: ``g_R_h`` as a row-major 9-tuple, the flange origin ``p`` (3-tuple) in
    g, and the 7 Jacobian columns as 6-tuples ``(omega, v)``: the numbers of
    :func:`fk_and_jacobian` (equal up to the sign of exact zeros).
    """
    cos, sin = math.cos, math.sin
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    frames = []
    for i in range(N_JOINTS):
        frames.append((r2, r5, r8, px, py, pz))  # joint i+1 axis z_i and origin p_i
        d = D[i]
        if d:
            px, py, pz = px + r2 * d, py + r5 * d, pz + r8 * d
        qi = q[i]
        ct, st = cos(qi), sin(qi)
        sa = _SA[i]
        if sa > 0.0:  # alpha = +90 deg
            r0, r1, r2 = r0 * ct + r1 * st, r2, r0 * st - r1 * ct
            r3, r4, r5 = r3 * ct + r4 * st, r5, r3 * st - r4 * ct
            r6, r7, r8 = r6 * ct + r7 * st, r8, r6 * st - r7 * ct
        elif sa < 0.0:  # alpha = -90 deg
            r0, r1, r2 = r0 * ct + r1 * st, -r2, r1 * ct - r0 * st
            r3, r4, r5 = r3 * ct + r4 * st, -r5, r4 * ct - r3 * st
            r6, r7, r8 = r6 * ct + r7 * st, -r8, r7 * ct - r6 * st
        else:  # alpha = 0
            r0, r1 = r0 * ct + r1 * st, r1 * ct - r0 * st
            r3, r4 = r3 * ct + r4 * st, r4 * ct - r3 * st
            r6, r7 = r6 * ct + r7 * st, r7 * ct - r6 * st
    cols = []
    for zx, zy, zz, ox, oy, oz in frames:
        dx, dy, dz = px - ox, py - oy, pz - oz
        cols.append((zx, zy, zz, zy * dz - zz * dy, zz * dx - zx * dz, zx * dy - zy * dx))
    return (r0, r1, r2, r3, r4, r5, r6, r7, r8), (px, py, pz), cols


def fk_and_jacobian(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(g_T_h (4, 4), J (6, 7))`` in one pass (see :func:`fk`, :func:`jacobian`)."""
    q = _check_q(q)
    Rs, ps = _chain(q)
    px, py, pz = ps[-1]
    cols = []
    for i in range(N_JOINTS):
        r = Rs[i]
        zx, zy, zz = r[2], r[5], r[8]
        dx, dy, dz = px - ps[i][0], py - ps[i][1], pz - ps[i][2]
        cols.append((zx, zy, zz, zy * dz - zz * dy, zz * dx - zx * dz, zx * dy - zy * dx))
    J = np.array(cols).T
    T = np.eye(4)
    T[:3, :3] = np.array(Rs[-1]).reshape(3, 3)
    T[:3, 3] = ps[-1]
    return T, J


def jacobian(q: np.ndarray) -> np.ndarray:
    """Geometric Jacobian (6, 7), rows (omega_x, omega_y, omega_z, v_x, v_y, v_z) in g.

    Column i is ``(z_{i-1}, z_{i-1} x (p_h - p_{i-1}))`` for revolute joint i.
    """
    return fk_and_jacobian(q)[1]


def fri_jacobian(J: np.ndarray) -> np.ndarray:
    """Reorder a (omega, v) Jacobian (6, 7) to FRI rows (X, Y, Z, RZ, RY, RX)."""
    return J[[3, 4, 5, 2, 1, 0], :]


def within_limits(q: np.ndarray, margin_rad: float = 0.0) -> bool:
    """True if every joint is inside its limit minus ``margin_rad``."""
    q = np.asarray(q, dtype=float)
    return bool(np.all(q <= Q_MAX - margin_rad) and np.all(q >= Q_MIN + margin_rad))


def clamp_to_limits(q: np.ndarray) -> np.ndarray:
    """Joint vector (7,) clipped to the joint limits."""
    return np.clip(np.asarray(q, dtype=float), Q_MIN, Q_MAX)


def pose_error(g_T_target: np.ndarray, g_T_h: np.ndarray) -> np.ndarray:
    """Pose error (6,) (omega, v) in g that moves ``g_T_h`` onto ``g_T_target``.

    ``omega = log(R_target R_h^T)`` (rotation vector in g), ``v = p_target - p_h``.
    """
    e = np.empty(6)
    e[:3] = log_so3(g_T_target[:3, :3] @ g_T_h[:3, :3].T)
    e[3:] = g_T_target[:3, 3] - g_T_h[:3, 3]
    return e


@dataclass(frozen=True)
class IkResult:
    """Result of :func:`ik_dls`: joints (7,), whether it converged, iterations, final errors."""

    q: np.ndarray
    converged: bool
    iterations: int
    pos_err_m: float
    rot_err_rad: float


# Default IK seed: elbow bent, wrist pitched, for poses in front of the arm.
Q_SEED = np.radians(np.array([0.0, -10.0, 0.0, 110.0, 0.0, -10.0, 0.0]))


def ik_dls(
    g_T_target: np.ndarray,
    q0: np.ndarray | None = None,
    damping: float = 0.05,
    max_iter: int = 500,
    tol_pos_m: float = 1e-6,
    tol_rot_rad: float = 1e-6,
    max_step_rad: float = 0.2,
) -> IkResult:
    """Damped-least-squares IK for the flange pose ``g_T_target`` (4, 4).

    ``dq = J^T (J J^T + lambda^2 I)^-1 e`` with the error of :func:`pose_error`, each step
    clipped to ``max_step_rad`` and the joints clipped to their limits.  Intended for start
    poses (not realtime).
    """
    q = _check_q(Q_SEED if q0 is None else q0).copy()
    lam2 = damping * damping
    it = 0
    ep = er = float("inf")
    for it in range(1, max_iter + 1):  # noqa: B007
        T = fk(q)
        e = pose_error(g_T_target, T)
        er = float(np.linalg.norm(e[:3]))
        ep = float(np.linalg.norm(e[3:]))
        if ep < tol_pos_m and er < tol_rot_rad:
            return IkResult(q, True, it, ep, er)
        J = jacobian(q)
        # damping fades near the solution (Levenberg-Marquardt-like) for fast final convergence
        scale = min(1.0, 10.0 * float(np.linalg.norm(e)))
        dq = J.T @ np.linalg.solve(J @ J.T + lam2 * scale * scale * np.eye(6) + 1e-12 * np.eye(6),
                                   e)
        m = float(np.max(np.abs(dq)))
        if m > max_step_rad:
            dq *= max_step_rad / m
        q = clamp_to_limits(q + dq)
    return IkResult(q, False, it, ep, er)
