"""Per-cycle safety limiter of the FRI remote, in plain Python floats (no numpy, no allocation).

Poses are 12 floats row-major 3x4 ``[R00 R01 R02 px R10 R11 R12 py R20 R21 R22 pz]`` -- the FRI
``cartPos`` layout -- of the flange in the arm base g (``g_T_h``).

Per cycle, independent of any strategy, :meth:`CartesianLimiter.step` moves the commanded pose
toward a target with

* linear speed ``<= max_lin_vel_m_s`` and linear acceleration ``<= max_lin_acc_m_s2``;
* angular speed ``<= max_ang_vel_rad_s`` and angular acceleration ``<= max_ang_acc_rad_s2``
  (angular velocity as a rotation vector in g);
* a braking profile ``|v| <= sqrt(2 a d)`` so that it stops on the target;
* the target position clamped into the workspace (box or sphere, plus a floor ``min_z_m``).

:meth:`CartesianLimiter.check_target` rejects NaN/inf, non-rotation and far targets (the caller
then keeps its last accepted target, so a rejected setpoint never makes the command jump).
:class:`JointLimiter` does the same per joint for the joint modes.
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Vec3 = tuple[float, float, float]


class TargetCheck(IntEnum):
    OK = 0
    NAN = 1
    NOT_ROTATION = 2
    FAR = 3
    OUT_OF_LIMITS = 4


class LimiterConfig(BaseModel):
    """Limits applied to every commanded step (FRI remote side)."""

    model_config = ConfigDict(extra="forbid")

    #: The limits bound the catch's fast approach (strategy: 0.8 m/s, 4 m/s^2, 1.5 rad/s,
    #: 6 rad/s^2), which must lie inside them (the strategy's graph check).  At 0.5 m/s and
    #: joints at 1 rad/s the stretched arm's radial motion was clipped to 0.1-0.3 m/s: the
    #: blind last 20 cm of a catch took ~1 s and 2 in 6 real-graph catches failed, against
    #: 6 of 6 at these limits.  The joint speed is the LWR4+'s slowest rated axis (A1/A2,
    #: 110 deg/s), as the KRC simulator's ``max_jnt_vel_rad_s``.
    max_lin_vel_m_s: float = Field(1.0, gt=0.0, le=2.0)
    max_lin_acc_m_s2: float = Field(5.0, gt=0.0, le=20.0)
    max_ang_vel_rad_s: float = Field(2.0, gt=0.0, le=4.0)
    max_ang_acc_rad_s2: float = Field(10.0, gt=0.0, le=50.0)
    max_jnt_vel_rad_s: float = Field(1.9, gt=0.0, le=2.0)
    max_jnt_acc_rad_s2: float = Field(10.0, gt=0.0, le=50.0)
    workspace: Literal["sphere", "box"] = "sphere"
    sphere_center_m: Vec3 = (0.0, 0.0, 0.31)  # LWR4+ shoulder
    #: the outer safety envelope: it contains the strategy's reachable space (0.78 m about
    #: the same centre; a node's graph check refuses a graph where it does not)
    sphere_radius_m: float = Field(0.80, gt=0.0, le=1.2)
    box_min_m: Vec3 = (-0.8, -0.8, 0.05)
    box_max_m: Vec3 = (0.8, 0.8, 1.1)
    min_z_m: float = Field(0.05, ge=-0.5, le=1.0)
    reject_far_m: float = Field(0.5, gt=0.0, le=2.0)
    """A target farther than this from the current command is rejected (not clamped)."""
    reject_far_rad: float = Field(2.0, gt=0.0, le=math.pi + 1e-9)
    stale_ms: float = Field(100.0, gt=0.0, le=10_000.0)
    """A setpoint older than this is stale: hold the last command ..."""
    hold_ms: float = Field(300.0, ge=0.0, le=60_000.0)
    """... for this long, then settle onto the measured pose."""
    joint_margin_rad: float = Field(0.035, ge=0.0, le=0.5)


def _clip_norm3(x: float, y: float, z: float, m: float) -> tuple[float, float, float]:
    n = math.sqrt(x * x + y * y + z * z)
    if n > m:
        s = m / n
        return x * s, y * s, z * s
    return x, y, z


def _profile(
    dx: float, dy: float, dz: float, vx: float, vy: float, vz: float,
    vmax: float, amax: float, dt: float,
) -> tuple[float, float, float]:
    """New velocity toward displacement d from velocity v (vector form, plain floats)."""
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    if dist > 1e-12:
        # discrete braking profile: v dt / 2 + v^2 / (2 a) <= d  (stops without overshoot)
        h = 0.5 * amax * dt
        speed = min(vmax, math.sqrt(h * h + 2.0 * amax * dist) - h, dist / dt)
        s = speed / dist
        wx, wy, wz = dx * s, dy * s, dz * s
    else:
        wx = wy = wz = 0.0
    ax, ay, az = _clip_norm3(wx - vx, wy - vy, wz - vz, amax * dt)
    return vx + ax, vy + ay, vz + az


def rot_log(R: list[float] | tuple[float, ...], o: int = 0) -> tuple[float, float, float]:
    """Rotation vector of a row-major 3x3 rotation stored at ``R[o:o+9]`` (plain floats)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R[o:o + 9]
    wx, wy, wz = r21 - r12, r02 - r20, r10 - r01
    c = 0.5 * (r00 + r11 + r22 - 1.0)
    s = 0.5 * math.sqrt(wx * wx + wy * wy + wz * wz)
    th = math.atan2(s, c)
    if th < 1e-7:
        return 0.5 * wx, 0.5 * wy, 0.5 * wz
    if math.pi - th < 1e-3:
        # near pi: axis from the diagonal of (R + I) / 2
        xx = max(0.0, (r00 - c) / (1.0 - c))
        yy = max(0.0, (r11 - c) / (1.0 - c))
        zz = max(0.0, (r22 - c) / (1.0 - c))
        if xx >= yy and xx >= zz:
            ax = math.sqrt(xx)
            ay = (r01 + r10) / (2.0 * (1.0 - c) * ax)
            az = (r02 + r20) / (2.0 * (1.0 - c) * ax)
        elif yy >= zz:
            ay = math.sqrt(yy)
            ax = (r01 + r10) / (2.0 * (1.0 - c) * ay)
            az = (r12 + r21) / (2.0 * (1.0 - c) * ay)
        else:
            az = math.sqrt(zz)
            ax = (r02 + r20) / (2.0 * (1.0 - c) * az)
            ay = (r12 + r21) / (2.0 * (1.0 - c) * az)
        if ax * wx + ay * wy + az * wz < 0.0:
            ax, ay, az = -ax, -ay, -az
        n = math.sqrt(ax * ax + ay * ay + az * az)
        return th * ax / n, th * ay / n, th * az / n
    k = th / (2.0 * math.sin(th))
    return k * wx, k * wy, k * wz


def rot_exp(wx: float, wy: float, wz: float) -> tuple[float, ...]:
    """Row-major 3x3 rotation (9 floats) of a rotation vector (Rodrigues, plain floats)."""
    th2 = wx * wx + wy * wy + wz * wz
    th = math.sqrt(th2)
    if th < 1e-8:
        a, b = 1.0, 0.5
    else:
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    return (
        1.0 - b * (wy * wy + wz * wz), -a * wz + b * wx * wy, a * wy + b * wx * wz,
        a * wz + b * wx * wy, 1.0 - b * (wx * wx + wz * wz), -a * wx + b * wy * wz,
        -a * wy + b * wx * wz, a * wx + b * wy * wz, 1.0 - b * (wx * wx + wy * wy),
    )


def rot_delta(Ra: list[float], Rb: list[float]) -> tuple[float, float, float]:
    """Rotation vector (in the base frame) of ``R_a R_b^T`` for 3x4 poses ``a``, ``b``."""
    a0, a1, a2, _, a4, a5, a6, _, a8, a9, a10, _ = Ra
    b0, b1, b2, _, b4, b5, b6, _, b8, b9, b10, _ = Rb
    M = (
        a0 * b0 + a1 * b1 + a2 * b2, a0 * b4 + a1 * b5 + a2 * b6, a0 * b8 + a1 * b9 + a2 * b10,
        a4 * b0 + a5 * b1 + a6 * b2, a4 * b4 + a5 * b5 + a6 * b6, a4 * b8 + a5 * b9 + a6 * b10,
        a8 * b0 + a9 * b1 + a10 * b2, a8 * b4 + a9 * b5 + a10 * b6, a8 * b8 + a9 * b9 + a10 * b10,
    )
    return rot_log(M)


def pose_finite(p: list[float] | tuple[float, ...]) -> bool:
    for x in p:  # noqa: SIM110 (faster than all() on the hot path)
        if not math.isfinite(x):
            return False
    return True


def is_rotation(p: list[float] | tuple[float, ...], tol: float = 1e-3) -> bool:
    """True if the 3x3 part of a 3x4 pose is orthonormal with det +1 (within ``tol``)."""
    r0 = (p[0], p[1], p[2])
    r1 = (p[4], p[5], p[6])
    r2 = (p[8], p[9], p[10])
    for u, v, want in ((r0, r0, 1.0), (r1, r1, 1.0), (r2, r2, 1.0),
                       (r0, r1, 0.0), (r0, r2, 0.0), (r1, r2, 0.0)):
        if abs(u[0] * v[0] + u[1] * v[1] + u[2] * v[2] - want) > tol:
            return False
    det = (r0[0] * (r1[1] * r2[2] - r1[2] * r2[1]) - r0[1] * (r1[0] * r2[2] - r1[2] * r2[0])
           + r0[2] * (r1[0] * r2[1] - r1[1] * r2[0]))
    return det > 0.0


class CartesianLimiter:
    """Velocity/acceleration/workspace limiter for the commanded flange pose (plain floats).

    Attributes
    ----------
    cmd : list[float] (12,)
        The current limited command (3x4 row-major), updated in place by :meth:`step`.
    lin_vel, ang_vel : list[float] (3,)
        Current commanded linear [m/s] and angular [rad/s] velocity in g.
    """

    def __init__(self, cfg: LimiterConfig) -> None:
        self.cfg = cfg
        self.cmd: list[float] = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        self.lin_vel = [0.0, 0.0, 0.0]
        self.ang_vel = [0.0, 0.0, 0.0]
        self._clamped_target = [0.0] * 12
        self.clamped_count = 0

    def reset(self, pose: list[float] | tuple[float, ...]) -> None:
        """Command := ``pose`` (12 floats), velocities := 0 (mirroring the measured pose)."""
        self.cmd[:] = pose
        self.lin_vel[0] = self.lin_vel[1] = self.lin_vel[2] = 0.0
        self.ang_vel[0] = self.ang_vel[1] = self.ang_vel[2] = 0.0

    def check_target(self, target: list[float] | tuple[float, ...]) -> TargetCheck:
        """Validate a target (12 floats) against NaN, rotation and distance to the command."""
        if len(target) != 12 or not pose_finite(target):
            return TargetCheck.NAN
        if not is_rotation(target):
            return TargetCheck.NOT_ROTATION
        c = self.cmd
        dx, dy, dz = target[3] - c[3], target[7] - c[7], target[11] - c[11]
        if dx * dx + dy * dy + dz * dz > self.cfg.reject_far_m ** 2:
            return TargetCheck.FAR
        wx, wy, wz = rot_delta(target, c)  # type: ignore[arg-type]
        if wx * wx + wy * wy + wz * wz > self.cfg.reject_far_rad ** 2:
            return TargetCheck.FAR
        return TargetCheck.OK

    def _clamp_workspace(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        cfg = self.cfg
        if cfg.workspace == "sphere":
            cx, cy, cz = cfg.sphere_center_m
            dx, dy, dz = x - cx, y - cy, z - cz
            n = math.sqrt(dx * dx + dy * dy + dz * dz)
            r = cfg.sphere_radius_m
            if n > r:
                s = r / n
                x, y, z = cx + dx * s, cy + dy * s, cz + dz * s
        else:
            lo, hi = cfg.box_min_m, cfg.box_max_m
            x = min(max(x, lo[0]), hi[0])
            y = min(max(y, lo[1]), hi[1])
            z = min(max(z, lo[2]), hi[2])
        if z < cfg.min_z_m:
            z = cfg.min_z_m
        return x, y, z

    def step(self, target: list[float] | tuple[float, ...], dt_s: float) -> list[float]:
        """Move :attr:`cmd` one cycle toward ``target`` (12 floats, already checked).

        Returns :attr:`cmd` (the same list, updated in place).
        """
        cfg = self.cfg
        c = self.cmd
        tx, ty, tz = self._clamp_workspace(target[3], target[7], target[11])
        if tx != target[3] or ty != target[7] or tz != target[11]:
            self.clamped_count += 1
        lv = self.lin_vel
        vx, vy, vz = _profile(tx - c[3], ty - c[7], tz - c[11], lv[0], lv[1], lv[2],
                              cfg.max_lin_vel_m_s, cfg.max_lin_acc_m_s2, dt_s)
        lv[0], lv[1], lv[2] = vx, vy, vz
        nx, ny, nz = c[3] + vx * dt_s, c[7] + vy * dt_s, c[11] + vz * dt_s
        # hard guarantee: the command itself never leaves the workspace
        cx, cy, cz = self._clamp_workspace(nx, ny, nz)
        if cx != nx or cy != ny or cz != nz:
            inside = self._clamp_workspace(c[3], c[7], c[11]) == (c[3], c[7], c[11])
            if inside:
                nx, ny, nz = cx, cy, cz
                lv[0], lv[1], lv[2] = (nx - c[3]) / dt_s, (ny - c[7]) / dt_s, (nz - c[11]) / dt_s
        c[3], c[7], c[11] = nx, ny, nz
        ex, ey, ez = rot_delta(target, c)  # type: ignore[arg-type]
        av = self.ang_vel
        wx, wy, wz = _profile(ex, ey, ez, av[0], av[1], av[2],
                              cfg.max_ang_vel_rad_s, cfg.max_ang_acc_rad_s2, dt_s)
        av[0], av[1], av[2] = wx, wy, wz
        if wx != 0.0 or wy != 0.0 or wz != 0.0:
            e = rot_exp(wx * dt_s, wy * dt_s, wz * dt_s)
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
                c[0], c[1], c[2], c[4], c[5], c[6], c[8], c[9], c[10])
            # R_new = E @ R (rotation vector in g), then re-orthonormalise (Gram-Schmidt rows)
            a0 = e[0] * r00 + e[1] * r10 + e[2] * r20
            a1 = e[0] * r01 + e[1] * r11 + e[2] * r21
            a2 = e[0] * r02 + e[1] * r12 + e[2] * r22
            b0 = e[3] * r00 + e[4] * r10 + e[5] * r20
            b1 = e[3] * r01 + e[4] * r11 + e[5] * r21
            b2 = e[3] * r02 + e[4] * r12 + e[5] * r22
            n = 1.0 / math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
            a0, a1, a2 = a0 * n, a1 * n, a2 * n
            d = a0 * b0 + a1 * b1 + a2 * b2
            b0, b1, b2 = b0 - d * a0, b1 - d * a1, b2 - d * a2
            n = 1.0 / math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
            b0, b1, b2 = b0 * n, b1 * n, b2 * n
            c[0], c[1], c[2] = a0, a1, a2
            c[4], c[5], c[6] = b0, b1, b2
            c[8], c[9], c[10] = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        return c


class JointLimiter:
    """Per-joint velocity/acceleration/limit limiter for the joint modes (plain floats)."""

    Q_MAX = tuple(math.radians(v) for v in (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0))

    def __init__(self, cfg: LimiterConfig) -> None:
        self.cfg = cfg
        self.cmd = [0.0] * 7
        self.vel = [0.0] * 7

    def reset(self, q: list[float] | tuple[float, ...]) -> None:
        self.cmd[:] = q
        for i in range(7):
            self.vel[i] = 0.0

    def check_target(self, q: list[float] | tuple[float, ...]) -> TargetCheck:
        if len(q) != 7 or not pose_finite(q):
            return TargetCheck.NAN
        for i in range(7):
            if abs(q[i] - self.cmd[i]) > self.cfg.reject_far_rad:
                return TargetCheck.FAR
        return TargetCheck.OK

    def step(self, q: list[float] | tuple[float, ...], dt_s: float) -> list[float]:
        cfg = self.cfg
        vmax, amax = cfg.max_jnt_vel_rad_s, cfg.max_jnt_acc_rad_s2
        c, v = self.cmd, self.vel
        for i in range(7):
            lim = self.Q_MAX[i] - cfg.joint_margin_rad
            t = min(max(q[i], -lim), lim)
            d = t - c[i]
            dist = abs(d)
            h = 0.5 * amax * dt_s
            w = math.copysign(min(vmax, math.sqrt(h * h + 2.0 * amax * dist) - h, dist / dt_s), d)
            a = min(max(w - v[i], -amax * dt_s), amax * dt_s)
            v[i] += a
            c[i] += v[i] * dt_s
        return c
