"""Path generator (thesis 2.2.3): a velocity- and acceleration-limited step toward a pose.

The body twist that reaches the target ``g_T_t`` from the base pose ``g_T_b`` is

    xi_des = K_p * log(g_T_b^-1 @ g_T_t)        (omega, v), body frame of b

It is scaled down by ONE common factor so that |omega| <= w_max and |v| <= v_max (and a
braking curve |v| <= sqrt(2 a_max |rho|), |omega| <= sqrt(2 alpha_max |theta|) so the arm
can stop on the target under the acceleration limit): scaling the whole twist leaves the
path (the screw of the log) unchanged, as the thesis requires.  The change from the
previously commanded twist is then scaled by one common factor so that the linear and
angular accelerations stay within a_max / alpha_max (the change keeps its direction).
The output setpoint is the intermediate pose ``g_T_b @ exp(xi * dt)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from duav.geometry import exp_se3, inv, log_se3


@dataclass(frozen=True)
class PathLimits:
    """Gain and limits of one path-generator step (all > 0)."""

    k_p: float
    v_max_mps: float
    w_max_radps: float
    a_max_mps2: float
    alpha_max_radps2: float


@dataclass(frozen=True)
class PathStep:
    """Result of :func:`path_step`.

    Attributes
    ----------
    g_T_s : (4, 4) intermediate setpoint ``g_T_b @ exp(twist_b * dt_s)``.
    twist_b : (6,) commanded body twist (omega [rad/s], v [m/s]).
    twist_des_b : (6,) unlimited ``K_p log(g_T_b^-1 g_T_t)``.
    vel_scale : common scale applied by the velocity limiter (1 = not limited).
    acc_scale : common scale applied to the twist change by the acceleration limiter.
    """

    g_T_s: np.ndarray
    twist_b: np.ndarray
    twist_des_b: np.ndarray
    vel_scale: float
    acc_scale: float


def velocity_scale(xi: np.ndarray, w_max: float, v_max: float) -> float:
    """Largest s in [0, 1] with |s omega| <= w_max and |s v| <= v_max."""
    nw = float(np.linalg.norm(xi[:3]))
    nv = float(np.linalg.norm(xi[3:]))
    s = 1.0
    if nw > w_max:
        s = min(s, w_max / nw)
    if nv > v_max:
        s = min(s, v_max / nv)
    return s


def limit_velocity(xi: np.ndarray, w_max: float, v_max: float) -> tuple[np.ndarray, float]:
    """Twist scaled by one common factor to respect both caps; returns (twist, scale)."""
    s = velocity_scale(xi, w_max, v_max)
    return np.asarray(xi, dtype=float) * s, s


def limit_acceleration(
    xi: np.ndarray, xi_prev: np.ndarray, dt_s: float, a_max: float, alpha_max: float
) -> tuple[np.ndarray, float]:
    """``xi_prev + s (xi - xi_prev)`` with the largest s in [0, 1] such that the angular and
    linear parts of the change are within ``alpha_max dt`` and ``a_max dt``."""
    d = np.asarray(xi, dtype=float) - xi_prev
    s = velocity_scale(d, alpha_max * dt_s, a_max * dt_s)
    return xi_prev + s * d, s


def path_step(
    g_T_b: np.ndarray,
    g_T_t: np.ndarray,
    xi_prev_b: np.ndarray,
    dt_s: float,
    lim: PathLimits,
) -> PathStep:
    """One path-generator step from base pose ``g_T_b`` toward target ``g_T_t``.

    Parameters
    ----------
    g_T_b : (4, 4) pose the step starts from (measured or previously commanded flange).
    g_T_t : (4, 4) target flange pose.
    xi_prev_b : (6,) previously commanded body twist (zeros when starting at rest).
    dt_s : step duration, > 0.
    lim : gain and limits.
    """
    e = log_se3(inv(g_T_b) @ g_T_t)
    xi_des = lim.k_p * e
    # Velocity caps plus braking curves, all through ONE common scale (path unchanged).
    theta, rho = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
    w_cap = min(lim.w_max_radps, math.sqrt(2.0 * lim.alpha_max_radps2 * theta))
    v_cap = min(lim.v_max_mps, math.sqrt(2.0 * lim.a_max_mps2 * rho))
    xi_v, s_v = limit_velocity(xi_des, max(w_cap, 1e-12), max(v_cap, 1e-12))
    xi, s_a = limit_acceleration(xi_v, np.asarray(xi_prev_b, dtype=float), dt_s,
                                 lim.a_max_mps2, lim.alpha_max_radps2)
    # A runtime reduction of the caps can leave xi_prev above them: safety first.
    xi, _ = limit_velocity(xi, lim.w_max_radps, lim.v_max_mps)
    g_T_s = g_T_b @ exp_se3(xi * dt_s)
    return PathStep(g_T_s, xi, xi_des, s_v, s_a)


def brake_step(
    g_T_b: np.ndarray, xi_prev_b: np.ndarray, dt_s: float, lim: PathLimits
) -> PathStep:
    """Decelerate toward zero twist under the acceleration limits (used while holding)."""
    xi, s_a = limit_acceleration(np.zeros(6), np.asarray(xi_prev_b, dtype=float), dt_s,
                                 lim.a_max_mps2, lim.alpha_max_radps2)
    return PathStep(g_T_b @ exp_se3(xi * dt_s), xi, np.zeros(6), 1.0, s_a)
