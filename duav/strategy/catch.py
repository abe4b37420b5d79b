"""Catch (thesis 2.2.1): approach the saved marker pose fast, ignoring vision, then grab.

Beyond the thesis (which docked a stationary marker), the aim is the marker pose PREDICTED
at constant velocity (the estimate's velocity) at the time the flange is expected to get
there, ``t + tau`` with ``tau = distance / v_max_catch + 1 / K_p_catch + arm_lag_s``: the
distance term intercepts, the ``1/K_p`` term removes the steady-state lag of the P path
generator on a target moving at constant velocity and ``arm_lag_s`` the lag of the
measured flange behind the command (Cartesian impedance).  The grab is declared when the
MEASURED flange is within ``grab_trigger_m`` of the docking pose of the marker predicted
for now; the grabber closes only if the predicted error at the grab time, mean + k sigma
(:meth:`CatchPlanner.grab_prediction`), is inside the tolerance -- otherwise the attempt
is aborted after ``grab_window_s`` and retried.  In
"tracked" mode the prediction is re-seeded from every fresh reliable estimate that agrees with
it (``catch_gate_m``): the fused estimate of now is IMU-propagated, far better than a
constant-velocity extrapolation of an old one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from duav.strategy.config import StrategyConfig
from duav.strategy.setpoint import dock_pose, predict_marker
from duav.strategy.types import Estimate


@dataclass(frozen=True)
class GrabPrediction:
    """Predicted docking error at the grab time and its RMS (1 sigma of the error norm).

    ``ok``: ``pos + k sigma_pos <= grab_tol_m`` and ``ang + k sigma_ang <= grab_tol_rad``
    (k = ``grab_sigma_k``).  ``g_T_m`` (4, 4) the marker predicted to the grab time.
    """

    pos_err_m: float
    ang_err_rad: float
    sigma_pos_m: float
    sigma_ang_rad: float
    ok: bool
    g_T_m: np.ndarray


def catch_error(
    g_T_h: np.ndarray, g_T_m: np.ndarray, standoff_m: float = 0.0
) -> tuple[float, float]:
    """Docking error of a flange pose against a marker pose.

    Parameters
    ----------
    g_T_h : (4, 4) flange pose in g (measured, or simulation truth).
    g_T_m : (4, 4) marker pose in g (estimate, or simulation truth).
    standoff_m : docking offset of the flange origin along marker +z (config dock_standoff_m).

    Returns
    -------
    (pos_err_m, ang_err_rad): distance from the flange origin to the docking point (the
    marker origin for standoff 0), and the angle between the flange z axis and -marker z
    (the magnetic grabber is symmetric about its axis, so roll is not an error).
    """
    g_T_h = np.asarray(g_T_h, dtype=float)
    g_T_m = np.asarray(g_T_m, dtype=float)
    p_dock = g_T_m[:3, 3] + standoff_m * g_T_m[:3, 2]
    pos = float(np.linalg.norm(g_T_h[:3, 3] - p_dock))
    c = float(np.clip(-(g_T_h[:3, 2] @ g_T_m[:3, 2]), -1.0, 1.0))
    return pos, math.acos(c)


def catch_horizon_s(cfg: StrategyConfig, dist_m: float) -> float:
    """How far ahead the catch aims: ``dist / v_max_catch + 1 / K_p_catch + arm_lag_s``.

    The distance term intercepts; ``1 / K_p`` removes the P path generator's steady-state lag
    on a target moving at constant velocity; ``arm_lag_s`` removes the lag of the measured
    flange behind the command (the KRC's Cartesian impedance is a spring-damper).
    """
    return dist_m / cfg.v_max_catch_mps + 1.0 / cfg.k_p_catch + cfg.arm_lag_s


class CatchPlanner:
    """State of one catch attempt: the saved estimate, the aim, the grab test."""

    def __init__(self, cfg: StrategyConfig, est: Estimate, start_ns: int) -> None:
        self.cfg = cfg
        self.start_ns = start_ns
        self.saved = est
        self.latest = est  # latest fresh reliable estimate seen during the attempt
        self.initial_stamp_ns = est.stamp_ns
        self.phase = "approach"
        self.success = False
        self.retreat_target: np.ndarray | None = None
        self.retreat_start_ns = 0
        #: first time the camera came within catch_min_vision_dist_m of the marker
        self.close_since_ns: int | None = None
        #: first time the measured flange was within grab_trigger_m of the dock point
        self.trigger_ns: int | None = None
        self.last_prediction: GrabPrediction | None = None
        #: since when the aim has been outside the reachable space (None: inside)
        self.outside_since_ns: int | None = None

    def marker_at(self, t_ns: int) -> np.ndarray:
        """Saved marker pose predicted at constant velocity to ``t_ns``."""
        dt = (t_ns - self.saved.stamp_ns) * 1e-9
        return predict_marker(self.saved.g_T_m, self.saved.v_g, dt)

    def offer(self, est: Estimate) -> bool:
        """A new reliable estimate during the attempt; True if it re-seeds the prediction.

        Always kept as the latest reference for the outcome.  In "tracked" mode it
        replaces the saved estimate if it agrees with the prediction within catch_gate_m.
        """
        if est.stamp_ns <= self.latest.stamp_ns:
            return False
        self.latest = est
        if self.cfg.catch_aim != "tracked":
            return False
        vision_ns = est.stamp_ns - int(est.vision_age_s * 1e9)
        if self.close_since_ns is not None and vision_ns >= self.close_since_ns:
            return False  # contains vision from closer than catch_min_vision_dist_m
        pred = self.marker_at(est.stamp_ns)
        if float(np.linalg.norm(pred[:3, 3] - est.g_T_m[:3, 3])) > self.cfg.catch_gate_m:
            return False
        self.saved = est
        return True

    def aim(self, now_ns: int, g_T_h_now: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(flange aim pose (4, 4), marker predicted for now (4, 4))."""
        cfg = self.cfg
        g_T_m_now = self.marker_at(now_ns)
        dist = float(np.linalg.norm(g_T_h_now[:3, 3] - g_T_m_now[:3, 3]))
        tau = min(catch_horizon_s(cfg, dist), cfg.catch_max_horizon_s)
        g_T_m_aim = predict_marker(g_T_m_now, self.saved.v_g, tau)
        return dock_pose(g_T_m_aim, cfg.dock_standoff_m), g_T_m_now

    def note_camera(self, now_ns: int, g_T_c_now: np.ndarray) -> None:
        """Record when the camera first comes closer than catch_min_vision_dist_m."""
        if self.close_since_ns is None:
            d = float(np.linalg.norm(g_T_c_now[:3, 3] - self.marker_at(now_ns)[:3, 3]))
            if d < self.cfg.catch_min_vision_dist_m:
                self.close_since_ns = now_ns

    def grabbed(self, now_ns: int, g_T_h_now: np.ndarray) -> bool:
        pos, ang = catch_error(g_T_h_now, self.marker_at(now_ns), self.cfg.dock_standoff_m)
        return pos <= self.cfg.grab_trigger_m

    def grab_prediction(self, now_ns: int, g_T_h: np.ndarray, arm_ns: int,
                        v_h_g: np.ndarray, acc_g: np.ndarray | None,
                        acc_rms_mps2: float = 0.0) -> GrabPrediction:
        """Predicted docking error at the grab time ``now + grab_latency_s``.

        The flange is the measured one (stamp ``arm_ns``) moved on at its measured velocity
        ``v_h_g`` (3,); the marker the latest estimate moved on at its velocity.  The
        error's RMS: the estimate's position covariance (trace: the expected squared norm),
        the constant-velocity prediction's unknown acceleration ``0.5 a dt^2`` over the
        estimate's age (``a``: the larger of the measured acceleration ``acc_g`` (3,), its
        RMS ``acc_rms_mps2`` and the floor ``grab_accel_mps2``), and the arm's own tracking
        error (``arm_sigma_*`` per axis).
        """
        cfg = self.cfg
        t_g = now_ns + int(cfg.grab_latency_s * 1e9)
        est = self.latest
        dt_m = max((t_g - est.stamp_ns) * 1e-9, 0.0)
        g_T_m = predict_marker(est.g_T_m, est.v_g, dt_m)
        g_T_hg = np.array(g_T_h, dtype=float, copy=True)
        g_T_hg[:3, 3] += np.asarray(v_h_g, dtype=float) * max((t_g - arm_ns) * 1e-9, 0.0)
        pos, ang = catch_error(g_T_hg, g_T_m, cfg.dock_standoff_m)
        a = max(cfg.grab_accel_mps2, acc_rms_mps2,
                0.0 if acc_g is None else float(np.linalg.norm(acc_g)))
        P = np.asarray(est.cov, dtype=float)
        var_p = (float(np.trace(P[3:, 3:])) + (0.5 * a * dt_m * dt_m) ** 2
                 + 3.0 * cfg.arm_sigma_m ** 2)
        # the grabber is symmetric about its axis: only the two tilt components count,
        # bounded by the whole rotation block
        var_a = float(np.trace(P[:3, :3])) + 2.0 * cfg.arm_sigma_rad ** 2
        sp, sa = math.sqrt(max(var_p, 0.0)), math.sqrt(max(var_a, 0.0))
        k = cfg.grab_sigma_k
        ok = pos + k * sp <= cfg.grab_tol_m and ang + k * sa <= cfg.grab_tol_rad
        return GrabPrediction(pos, ang, sp, sa, ok, g_T_m)

    def reference(self, now_ns: int) -> tuple[np.ndarray, str]:
        """Marker pose to judge the grab against: the latest estimate fresher than the
        saved one (predicted to now), else the prediction."""
        if self.latest.stamp_ns > self.initial_stamp_ns:
            dt = (now_ns - self.latest.stamp_ns) * 1e-9
            return predict_marker(self.latest.g_T_m, self.latest.v_g, dt), "estimate"
        return self.marker_at(now_ns), "prediction"
