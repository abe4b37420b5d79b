"""Mounting rotation: vectors and orientation of a sensor frame ``s`` into the IMU frame ``i``.

The IMU frame ``i`` is the drone body frame the rest of duav uses: FLU (x forward, y left,
z up).  The sensor frame ``s`` is whatever the device reports in (the Xsens casing axes, a
flight controller's FRD body).  ``i_R_s`` maps sensor-frame coordinates into ``i``:
``accel_i = i_R_s @ accel_s``, ``gyro_i = i_R_s @ gyro_s`` and, for an AHRS orientation of the
sensor in a world frame ``w``, ``w_R_i = w_R_s @ i_R_s.T``.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from duav.geometry import R_from_quat, R_from_rpy, quat_from_R


class MountingConfig(BaseModel):
    """The sensor's orientation in the IMU frame, as roll/pitch/yaw or as a matrix.

    ``rpy_deg`` = (roll, pitch, yaw) of ``s`` in ``i`` (``i_R_s = Rz(yaw) Ry(pitch) Rx(roll)``);
    ``i_R_s`` (3x3, rows) overrides it when given.  Identity: the sensor axes are FLU.
    """

    model_config = ConfigDict(extra="forbid")
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    i_R_s: list[list[float]] | None = Field(
        default=None, description="3x3 rotation matrix, sensor -> IMU frame (overrides rpy_deg)")

    @model_validator(mode="after")
    def _check(self) -> MountingConfig:
        if self.i_R_s is not None:
            R = np.asarray(self.i_R_s, dtype=float)
            if R.shape != (3, 3) or not np.all(np.isfinite(R)):
                raise ValueError(f"i_R_s must be a 3x3 matrix of numbers, got {self.i_R_s!r}")
            if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
                raise ValueError(f"i_R_s must be a rotation (orthonormal, det +1), got "
                                 f"{self.i_R_s!r}")
        return self

    def matrix(self) -> np.ndarray:
        """``i_R_s`` (3, 3)."""
        if self.i_R_s is not None:
            return np.asarray(self.i_R_s, dtype=float)
        r, p, y = (math.radians(a) for a in self.rpy_deg)
        return R_from_rpy(r, p, y)


class Mounting:
    """Applies ``i_R_s`` to accelerometer, gyro and AHRS output (precomputed, cheap)."""

    def __init__(self, i_R_s: np.ndarray) -> None:
        self.i_R_s = np.asarray(i_R_s, dtype=float)
        self.s_R_i = self.i_R_s.T.copy()

    @classmethod
    def from_config(cls, cfg: MountingConfig) -> Mounting:
        return cls(cfg.matrix())

    def vector(self, v_s: np.ndarray) -> np.ndarray:
        """A sensor-frame vector (3,) in the IMU frame (3,)."""
        return self.i_R_s @ np.asarray(v_s, dtype=float)

    def orientation(self, w_R_s: np.ndarray) -> np.ndarray:
        """``q_w_i`` (4,) (w, x, y, z) from the sensor's orientation ``w_R_s`` (3, 3)."""
        return quat_from_R(w_R_s @ self.s_R_i)

    def orientation_q(self, q_w_s: np.ndarray) -> np.ndarray:
        """``q_w_i`` (4,) from the sensor's quaternion ``q_w_s`` (4,) (w, x, y, z)."""
        return self.orientation(R_from_quat(q_w_s))
