"""Set-point generator (thesis 2.2.2, 3.1.1): follow poses, Watch search, dock pose.

Every follow pose puts the camera's optical axis through the marker origin (the marker is
centred in the image) at distance ``d`` from it, then converts the camera pose into the
flange pose with ``g_T_h = g_T_c @ h_T_c^-1`` -- the camera sits beside the grabber.

Follow frames (thesis fig. 2.4):

* ``marker``: camera at ``d`` along the marker's +z axis, looking along -z_m, camera axes
  aligned with the docking orientation (best alignment, amplifies marker rotation errors);
* ``global``: camera at ``p_m + d * u`` with ``u`` a fixed direction in g, image upright;
* ``camera``: camera at ``d`` along the current line of sight, image upright.

Docking (Catch): flange origin at the marker origin, flange z along -marker z, flange x
along marker x (``m_T_h = Rx(pi)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from duav.geometry import inv, make_T
from duav.strategy.config import FollowFrame, StrategyConfig
from duav.strategy.reachable import ReachableSpace

#: rotation from the marker frame to the docked flange / marker-frame camera: Rx(pi)
R_M_DOCK = np.diag([1.0, -1.0, -1.0])
_DOWN_G = np.array([0.0, 0.0, -1.0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def look_at_R(z_dir_g: np.ndarray, x_hint_g: np.ndarray | None = None) -> np.ndarray:
    """Camera rotation g_R_c (3, 3) looking along ``z_dir_g`` with the image upright.

    Camera y (image down) is as close to -z of g as possible; camera x is horizontal.  When
    the view direction is vertical, camera x is taken from ``x_hint_g`` (projected).
    """
    z = np.asarray(z_dir_g, dtype=float)
    z = z / np.linalg.norm(z)
    x = _cross(_DOWN_G, z)
    if np.linalg.norm(x) < 1e-6:
        hint = np.array([0.0, -1.0, 0.0]) if x_hint_g is None else np.asarray(x_hint_g, float)
        x = hint - (hint @ z) * z
        if np.linalg.norm(x) < 1e-6:
            x = _cross(z, np.array([1.0, 0.0, 0.0]))
    x = x / np.linalg.norm(x)
    y = _cross(z, x)
    return np.column_stack([x, y, z])


def predict_marker(g_T_m: np.ndarray, v_g: np.ndarray, horizon_s: float) -> np.ndarray:
    """Constant-velocity prediction of the marker pose ``horizon_s`` ahead (orientation held)."""
    out = np.array(g_T_m, dtype=float, copy=True)
    out[:3, 3] += np.asarray(v_g, dtype=float) * horizon_s
    return out


def dock_pose(g_T_m: np.ndarray, standoff_m: float = 0.0) -> np.ndarray:
    """Flange pose (4, 4) that docks the marker: origin on the marker (+standoff along z_m)."""
    return g_T_m @ make_T(R_M_DOCK, np.array([0.0, 0.0, standoff_m]))


@dataclass(frozen=True)
class FollowTarget:
    """A flange target computed by :class:`SetpointGenerator`.

    Attributes
    ----------
    g_T_h : (4, 4) flange target pose in g.
    g_T_c : (4, 4) corresponding camera pose in g.
    d_m : follow distance used (camera origin to marker origin) [m].
    margin_m : signed margin of the flange position in the reachable space (> 0 inside).
    method : "fixed" (requested distance), "search" (closest reachable distance on the
        line of sight), "toward_base" (search on the line to the shoulder), "look_at"
        (no reachable distance: turn to look from the current position), "dock".
    found : False only for the "look_at" fallback.
    """

    g_T_h: np.ndarray
    g_T_c: np.ndarray
    d_m: float
    margin_m: float
    method: str
    found: bool


class SetpointGenerator:
    """Computes flange targets for the strategies from a marker pose.

    Parameters
    ----------
    cfg : the operator configuration (distances, frames, h_T_c, reachable space).
    """

    def __init__(self, cfg: StrategyConfig) -> None:
        self.cfg = cfg
        self.space = ReachableSpace.from_config(cfg)
        self.h_T_c = cfg.h_T_c()
        self.c_T_h = inv(self.h_T_c)
        u = np.asarray(cfg.d_global_dir, dtype=float)
        self.u_global = u / np.linalg.norm(u)

    # ------------------------------------------------------------------ geometry
    def _line(
        self, g_T_m: np.ndarray, frame: FollowFrame, g_T_c_now: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(u, g_R_c): direction from the marker to the camera and the camera rotation."""
        p_m = g_T_m[:3, 3]
        if frame == "marker":
            R_gc = g_T_m[:3, :3] @ R_M_DOCK
            return g_T_m[:3, 2].copy(), R_gc
        if frame == "camera" and g_T_c_now is not None:
            w = g_T_c_now[:3, 3] - p_m
            if np.linalg.norm(w) > 1e-6:
                u = w / np.linalg.norm(w)
                return u, look_at_R(-u, g_T_c_now[:3, 0])
        u = self.u_global
        return u, look_at_R(-u)

    def _pose_at(self, p_m: np.ndarray, u: np.ndarray, R_gc: np.ndarray, d: float) -> np.ndarray:
        g_T_c = make_T(R_gc, p_m + d * u)
        return g_T_c @ self.c_T_h

    def follow(
        self, g_T_m: np.ndarray, d_m: float, frame: FollowFrame, g_T_h_now: np.ndarray | None
    ) -> FollowTarget:
        """Flange target following the marker at distance ``d_m`` in ``frame`` (not clamped)."""
        g_T_c_now = None if g_T_h_now is None else g_T_h_now @ self.h_T_c
        u, R_gc = self._line(g_T_m, frame, g_T_c_now)
        g_T_h = self._pose_at(g_T_m[:3, 3], u, R_gc, d_m)
        return FollowTarget(g_T_h, g_T_h @ self.h_T_c, d_m,
                            float(self.space.signed_margin(g_T_h[:3, 3])), "fixed", True)

    def _search(
        self, p_m: np.ndarray, u: np.ndarray, R_gc: np.ndarray
    ) -> tuple[float, float] | None:
        """(d, margin) with d in [d_prey, d_watch_max] closest to d_stalk whose flange lies
        inside the space with the margin: for a marker too far away this is the smallest
        reachable d >= d_stalk (thesis "Watch"); for one so close that the Stalk pose runs
        into the arm's body it is the largest reachable d < d_stalk.  None if none."""
        cfg = self.cfg
        n = int(np.ceil((cfg.d_watch_max_m - cfg.d_prey_m) / cfg.d_search_step_m)) + 1
        ds = cfg.d_prey_m + cfg.d_search_step_m * np.arange(max(n, 1))
        ds = np.append(ds, cfg.d_stalk_m)
        off = R_gc @ self.c_T_h[:3, 3]  # flange offset from the camera, constant on the line
        P = p_m[None, :] + ds[:, None] * u[None, :] + off[None, :]
        m = self.space.signed_margin(P)
        ok = np.nonzero(m > cfg.reach_margin_m)[0]
        if len(ok) == 0:
            return None
        # prefer d >= d_stalk on ties (farther from the marker is the safe side)
        cost = np.abs(ds[ok] - cfg.d_stalk_m) - 1e-9 * (ds[ok] >= cfg.d_stalk_m)
        k = int(ok[int(np.argmin(cost))])
        return float(ds[k]), float(m[k])

    def edge(
        self, g_T_m: np.ndarray, d_min_m: float, frame: FollowFrame,
        g_T_h_now: np.ndarray | None
    ) -> FollowTarget:
        """Wait for a marker out of reach at the edge of the space: the smallest follow
        distance >= ``d_min_m`` on the follow line of ``frame`` whose flange is inside the
        space with the margin (method "edge"); failing that the Watch fallbacks."""
        g_T_c_now = None if g_T_h_now is None else g_T_h_now @ self.h_T_c
        u, R_gc = self._line(g_T_m, frame, g_T_c_now)
        t = self.on_line(g_T_m[:3, 3], u, R_gc, d_min_m, "edge")
        return t if t is not None else self.watch(g_T_m, frame, g_T_h_now)

    def on_line(self, p_m: np.ndarray, u: np.ndarray, R_gc: np.ndarray, d_min_m: float,
                method: str, d_floor_m: float | None = None) -> FollowTarget | None:
        """Camera on the line ``p_m + d u`` (unit u, rotation g_R_c) at the smallest
        d >= ``d_min_m`` (up to d_watch_max) whose flange is inside the space with the
        margin; with ``d_floor_m``, failing that the largest such d in [d_floor, d_min]
        (as far back as the space allows); else None."""
        cfg = self.cfg
        ds = d_min_m + cfg.d_search_step_m * np.arange(
            int(np.ceil(max(cfg.d_watch_max_m - d_min_m, 0.0) / cfg.d_search_step_m)) + 1)
        if d_floor_m is not None and d_floor_m < d_min_m:
            ds = np.concatenate([ds, d_min_m - cfg.d_search_step_m * np.arange(
                1, int(np.ceil((d_min_m - d_floor_m) / cfg.d_search_step_m)) + 1)])
        off = R_gc @ self.c_T_h[:3, 3]
        m = self.space.signed_margin(p_m[None, :] + ds[:, None] * u[None, :] + off[None, :])
        ok = np.nonzero(m > cfg.reach_margin_m)[0]
        if len(ok) == 0:
            return None
        k = int(ok[0])
        g_T_h = self._pose_at(p_m, u, R_gc, float(ds[k]))
        return FollowTarget(g_T_h, g_T_h @ self.h_T_c, float(ds[k]), float(m[k]), method, True)

    def watch(
        self, g_T_m: np.ndarray, frame: FollowFrame, g_T_h_now: np.ndarray | None
    ) -> FollowTarget:
        """Watch target: the follow distance closest to d_stalk inside the reachable space.

        Searches along the follow line of ``frame``; failing that along the line from the
        marker toward the first sphere's centre (the shoulder); failing that the camera
        turns to look at the marker from the current (projected) position (``found=False``).
        """
        cfg = self.cfg
        p_m = g_T_m[:3, 3]
        g_T_c_now = None if g_T_h_now is None else g_T_h_now @ self.h_T_c
        u, R_gc = self._line(g_T_m, frame, g_T_c_now)
        hit = self._search(p_m, u, R_gc)
        method = "search"
        if hit is None:
            w = self.space.centers_m[0] - p_m
            if np.linalg.norm(w) > 1e-6:
                u = w / np.linalg.norm(w)
                R_gc = look_at_R(-u)
                hit = self._search(p_m, u, R_gc)
                method = "toward_base"
        if hit is not None:
            d, m = hit
            g_T_h = self._pose_at(p_m, u, R_gc, d)
            return FollowTarget(g_T_h, g_T_h @ self.h_T_c, d, m, method, True)
        # Look at the marker from where the camera is (or from Spot).
        g_T_h_ref = cfg.g_T_spot() if g_T_h_now is None else g_T_h_now
        p_c = (g_T_h_ref @ self.h_T_c)[:3, 3]
        view = p_m - p_c
        if np.linalg.norm(view) < 1e-6:
            view = g_T_h_ref[:3, 2]
        R_gc = look_at_R(view, g_T_h_ref[:3, 0])
        g_T_h = make_T(R_gc, p_c) @ self.c_T_h
        p = self.space.project(g_T_h[:3, 3], max(cfg.reach_margin_m, 1e-3))
        if p is None:
            p = g_T_h_ref[:3, 3]
        g_T_h[:3, 3] = p
        return FollowTarget(g_T_h, g_T_h @ self.h_T_c, float(np.linalg.norm(view)),
                            float(self.space.signed_margin(p)), "look_at", False)

    def dock(self, g_T_m: np.ndarray) -> FollowTarget:
        g_T_h = dock_pose(g_T_m, self.cfg.dock_standoff_m)
        return FollowTarget(g_T_h, g_T_h @ self.h_T_c, 0.0,
                            float(self.space.signed_margin(g_T_h[:3, 3])), "dock", True)
