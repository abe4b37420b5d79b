"""Pure SE(3) geometry for duav.

Conventions, stated once for the whole project
----------------------------------------------
* A rigid transform is a 4x4 homogeneous ``numpy.ndarray`` (float64) named
  *target_T_source*: ``g_T_m`` maps marker-frame coordinates into the arm base
  frame ``g`` (thesis notation H_m^g).  Chains read right to left:
  ``g_T_m = g_T_h @ h_T_c @ c_T_m``.
* Frames (thesis table 2.1): ``g`` arm base (global), ``h`` end-effector flange,
  ``c`` camera, ``m`` marker, ``i`` IMU, ``w`` world (north, gravity), ``s`` setpoint.
* Twists are 6-vectors ordered **(omega, v)** -- rotation first, as GTSAM's
  ``Pose3`` tangent space -- and are *body-fixed* unless a name says otherwise:
  ``T @ exp_se3(xi)`` moves ``T`` by ``xi`` expressed in its own frame.
* Quaternions are ``(w, x, y, z)`` with ``w >= 0`` after normalisation.
* SI units unless a suffix says otherwise (``_ns``, ``_ms``, ``_deg``).
"""

from duav.geometry.se3 import (
    SE3,
    R_from_quat,
    R_from_rpy,
    adjoint,
    compose,
    exp_se3,
    exp_so3,
    interpolate,
    inv,
    is_transform,
    log_se3,
    log_so3,
    make_T,
    quat_from_R,
    rpy_from_R,
    skew,
)

__all__ = [
    "SE3",
    "adjoint",
    "compose",
    "exp_se3",
    "exp_so3",
    "interpolate",
    "inv",
    "is_transform",
    "log_se3",
    "log_so3",
    "make_T",
    "quat_from_R",
    "R_from_quat",
    "R_from_rpy",
    "rpy_from_R",
    "skew",
]
