"""Docking as the thesis's magnetic grabber does it: the drone is held at the flange.

:class:`DockedDrone` is the simulated world of the drone around its free motion
(:class:`~duav.sim.drone.DroneSim`):

* **grab** -- while the grabber is engaged (the strategy switches the magnet on at the
  instant it grabs, so an attempt it aborts holds nothing) and the *true* flange is within
  ``GrabberConfig.tol_m`` / ``tol_rad`` of the *true* marker (the physical condition, judged
  by :func:`duav.strategy.catch.catch_error` on simulation truth, never on the strategy's
  belief), the drone is attached: the magnet seats it (marker origin at the dock point,
  marker z against the flange z, its roll about that axis kept) and from then on
  ``g_T_i = g_T_h @ h_T_i``, so it moves with the arm and its IMU sees that motion;
* **miss** -- a catch that does not bring the flange within the tolerance leaves it free;
* **release** -- when the grabber is disengaged while holding the drone, the drone flies
  off: a minimum-jerk flight from where it was released to a seeded far point, then by a
  seeded via point back to a seeded hover point near its docking hover, where it hovers
  (gusts on top) until the next grab.  Release ``k`` (1, 2, ...) draws its points from
  ``numpy.random.default_rng([seed, k])``: the same seed gives the same flights.

The held drone's kinematics come from the flange truth (:class:`FlangeTrack`): positions
of the IMU at the last flange samples are fitted by a cubic in time (velocity and
acceleration for the accelerometer), the angular velocity is the rotation between the last
two samples.
"""

from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from duav.geometry import exp_so3, inv, log_so3, make_T
from duav.sim.drone import DroneConfig, DroneSim, DroneTruth
from duav.strategy.catch import catch_error

_E_Z = np.array([0.0, 0.0, 1.0])
Range = tuple[float, float]


class GrabberConfig(BaseModel):
    """The magnetic grabber at the flange (thesis: it holds within 1 cm)."""

    model_config = ConfigDict(extra="forbid")

    tol_m: float = Field(0.01, gt=0.0, le=0.1,
                         description="flange origin to the dock point of the true marker [m]")
    tol_rad: float = Field(0.15, gt=0.0, le=math.pi,
                           description="flange z against -marker z [rad]")
    standoff_m: float = Field(0.0, ge=-0.1, le=0.2, description="dock point along marker +z")
    seat: bool = Field(True, description="the magnet seats the drone on the dock pose "
                       "(False: held where it touched)")
    engaged_at_start: bool = Field(False, description="grabber state until the first command "
                                   "(the strategy engages it at the grab; True: a magnet "
                                   "always on)")
    flange_max_age_s: float = Field(0.1, gt=0.0, le=2.0,
                                    description="older flange truth is not extrapolated")


class ReturnFlightConfig(BaseModel):
    """The drone's flight after a release: off to a far point, back by a via point."""

    model_config = ConfigDict(extra="forbid")

    far_box_m: tuple[Range, Range, Range] = ((1.15, 1.45), (-0.30, 0.30), (0.40, 0.65))
    via_box_m: tuple[Range, Range, Range] = ((0.95, 1.20), (-0.25, 0.25), (0.40, 0.60))
    #: where it hovers after the flight; None: the free motion's hover point (the last
    #: waypoint of a waypoints motion, else center_g)
    hover_m: tuple[float, float, float] | None = None
    hover_jitter_m: float = Field(0.02, ge=0.0, le=0.2,
                                  description="seeded uniform offset per axis of the hover point")
    out_s: float = Field(4.0, gt=0.1, le=60.0, description="release point -> far point")
    via_s: float = Field(3.0, gt=0.1, le=60.0, description="far point -> via point")
    in_s: float = Field(4.0, gt=0.1, le=60.0, description="via point -> hover point")
    seed: int | None = Field(None, description="None: the drone's seed")


def _uniform(rng: np.random.Generator, box: tuple[Range, Range, Range]) -> np.ndarray:
    return np.array([rng.uniform(lo, hi) for lo, hi in box])


def seated(h_T_m: np.ndarray, standoff_m: float = 0.0) -> np.ndarray:
    """The marker pose in the flange (4, 4) once the magnet has seated it.

    Marker z along -flange z (the smallest rotation from ``h_T_m``, so the roll about the
    grabber's axis is kept); marker origin at ``(0, 0, standoff_m)``, i.e. the flange origin
    is the dock point ``standoff_m`` along marker z.
    """
    R = h_T_m[:3, :3]
    z, want = R[:, 2], np.array([0.0, 0.0, -1.0])
    axis = np.cross(z, want)
    s, c = float(np.linalg.norm(axis)), float(np.clip(z @ want, -1.0, 1.0))
    if s > 1e-12:
        R = exp_so3(axis / s * math.atan2(s, c)) @ R
    elif c < 0.0:  # exactly opposite: any perpendicular axis
        R = exp_so3(np.array([np.pi, 0.0, 0.0])) @ R
    return make_T(R, np.array([0.0, 0.0, standoff_m]))


class FlangeTrack:
    """Recent flange truth samples; the kinematics of a body rigidly held at the flange."""

    def __init__(self, window_s: float = 0.08, max_samples: int = 8) -> None:
        self.window_ns = int(window_s * 1e9)
        self._s: collections.deque[tuple[int, np.ndarray]] = collections.deque(
            maxlen=max_samples)

    def add(self, stamp_ns: int, g_T_h: np.ndarray) -> None:
        """A flange pose (4, 4) in g at ``stamp_ns``; out-of-order samples are ignored."""
        if self._s and stamp_ns <= self._s[-1][0]:
            return
        self._s.append((int(stamp_ns), np.array(g_T_h, dtype=float)))

    def near(self, p_g: np.ndarray, dist_m: float) -> bool:
        """Whether the last flange sample is within ``dist_m`` of ``p_g`` (a cheap gate)."""
        if not self._s:
            return False
        d = self._s[-1][1][:3, 3] - p_g
        return float(d @ d) <= dist_m * dist_m

    @property
    def last_ns(self) -> int | None:
        return self._s[-1][0] if self._s else None

    def pose(self, stamp_ns: int, max_age_s: float) -> np.ndarray | None:
        """Flange pose (4, 4) extrapolated to ``stamp_ns`` (None: none fresh enough)."""
        if not self._s or (stamp_ns - self._s[-1][0]) * 1e-9 > max_age_s:
            return None
        return self.body(stamp_ns, np.eye(4), max_age_s)[0]

    def body(self, stamp_ns: int, h_T_b: np.ndarray, max_age_s: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(g_T_b (4, 4), v_g (3,), a_g (3,), omega_b (3,)) of a body at ``h_T_b`` on the flange.

        A cubic (quadratic) fit of the body origin over the samples of the last ``window_s``
        (velocity and acceleration at ``stamp_ns``); the angular velocity from the last two
        samples.  Stale or too few samples: the last pose, at rest.
        """
        t_last, T_last = self._s[-1]
        R_hb, p_hb = h_T_b[:3, :3], h_T_b[:3, 3]
        z3 = np.zeros(3)
        if (stamp_ns - t_last) * 1e-9 > max_age_s or len(self._s) < 2:
            return T_last @ h_T_b, z3, z3.copy(), z3.copy()
        recent = [(t, T) for t, T in self._s if t_last - t <= self.window_ns]
        t_prev, T_prev = self._s[-2]
        dt = (t_last - t_prev) * 1e-9
        omega_h = log_so3(T_prev[:3, :3].T @ T_last[:3, :3]) / dt if dt > 0 else z3
        ext = (stamp_ns - t_last) * 1e-9
        R = T_last[:3, :3] @ exp_so3(omega_h * ext)
        if len(recent) >= 3:
            tau = np.array([(t - stamp_ns) * 1e-9 for t, _ in recent])
            P = np.array([T[:3, :3] @ p_hb + T[:3, 3] for _, T in recent])
            # cubic when it can (the acceleration then extrapolates to now), else quadratic
            cols = [np.ones_like(tau), tau, tau * tau] + ([tau**3] if len(recent) >= 5 else [])
            A = np.column_stack(cols)
            c, *_ = np.linalg.lstsq(A, P, rcond=None)
            p, v, a = c[0], c[1], 2.0 * c[2]
        else:
            p0 = T_prev[:3, :3] @ p_hb + T_prev[:3, 3]
            p1 = T_last[:3, :3] @ p_hb + T_last[:3, 3]
            v = (p1 - p0) / dt if dt > 0 else z3
            p, a = p1 + v * ext, z3.copy()
        return make_T(R @ R_hb, p), v, a, R_hb.T @ omega_h


class DockedDrone:
    """The drone, the grabber and the return flights (see the module doc).

    Parameters
    ----------
    drone : the free motion until the first release.
    grabber, flight : grabber tolerance and the flights after a release.
    t0_ns : time zero of the free motion [ns].

    Feed it the flange truth (:meth:`on_flange`) and the grabber commands (:meth:`command`);
    :meth:`truth` gives the drone at any later time and decides the grab.
    """

    def __init__(self, drone: DroneConfig | None = None, grabber: GrabberConfig | None = None,
                 flight: ReturnFlightConfig | None = None, t0_ns: int = 0) -> None:
        self.drone_cfg = drone or DroneConfig()
        self.grabber = grabber or GrabberConfig()
        self.flight = flight or ReturnFlightConfig()
        self.t0_ns = int(t0_ns)
        self.free = DroneSim(self.drone_cfg, t0_ns=t0_ns)
        self.track = FlangeTrack()
        self.engaged = self.grabber.engaged_at_start
        self.attached = False
        self.grabs = 0
        self.releases = 0
        self._h_T_i: np.ndarray | None = None
        self._last_truth_ns: int | None = None
        self._g = self.drone_cfg.gravity_mps2
        self.i_T_m = np.array(self.drone_cfg.i_T_m, dtype=float)
        #: (stamp_ns, "grab" | "release", g_T_m (4, 4) true marker then); the node drains it
        self.events: collections.deque[tuple[int, str, np.ndarray]] = collections.deque(
            maxlen=64)
        self.last_flight: list[tuple[float, float, float, float]] = []

    def t_s(self, stamp_ns: int) -> float:
        """Seconds since time zero of the (first) free motion."""
        return (int(stamp_ns) - self.t0_ns) * 1e-9

    # -- inputs ----------------------------------------------------------------------------
    def on_flange(self, stamp_ns: int, g_T_h: np.ndarray) -> None:
        """Flange truth (4, 4) in g (from the KRC simulator) at ``stamp_ns``."""
        self.track.add(int(stamp_ns), g_T_h)

    def command(self, engaged: bool, stamp_ns: int) -> None:
        """Grabber command: disengaging while holding the drone releases it at ``stamp_ns``."""
        engaged = bool(engaged)
        if engaged == self.engaged:
            return
        self.engaged = engaged
        if not engaged and self.attached:
            self._release(int(stamp_ns))

    # -- truth -----------------------------------------------------------------------------
    def truth(self, stamp_ns: int) -> DroneTruth:
        """The drone at ``stamp_ns`` (non-decreasing calls); a grab happens here."""
        stamp_ns = int(stamp_ns)
        prev_ns, self._last_truth_ns = self._last_truth_ns, stamp_ns
        if self.attached:
            return self._held(stamp_ns)
        tr = self.free.truth(stamp_ns)
        if self.engaged and self.track.near(tr.g_T_m[:3, 3], self.grabber.tol_m + 0.1):
            g_T_h = self.track.pose(stamp_ns, self.grabber.flange_max_age_s)
            if g_T_h is not None:
                pos, ang = catch_error(g_T_h, tr.g_T_m, self.grabber.standoff_m)
                if pos <= self.grabber.tol_m and ang <= self.grabber.tol_rad:
                    h_T_m = inv(g_T_h) @ tr.g_T_m
                    if self.grabber.seat:
                        h_T_m = seated(h_T_m, self.grabber.standoff_m)
                    self._h_T_i = h_T_m @ inv(self.i_T_m)
                    self.attached = True
                    self.grabs += 1
                    self.events.append((stamp_ns, "grab", tr.g_T_m))
                    return self._seating_impulse(self._held(stamp_ns), tr, prev_ns)
        return tr

    def _seating_impulse(self, held: DroneTruth, free: DroneTruth, prev_ns: int | None
                         ) -> DroneTruth:
        """The held truth at the grab, with the magnet's snap in its acceleration.

        The drone's velocity jumps from its own to the flange's at the grab; a real
        accelerometer reads that as an impulse.  It is spread over the interval since the
        previous truth (the tick the IMU sample integrates), so the IMU's integral of the
        acceleration carries the velocity step (without it a fusion coasting on the IMU
        kept the old velocity: its estimate drifted at the flange's speed, 0.1-0.2 m/s).
        """
        if prev_ns is None or not 0 < held.stamp_ns - prev_ns <= 50_000_000:
            return held
        a_imp = (held.v_g - free.v_g) / ((held.stamp_ns - prev_ns) * 1e-9)
        return dataclasses.replace(held, a_g=held.a_g + a_imp,
                                   f_i=held.f_i + held.g_T_i[:3, :3].T @ a_imp)

    def _held(self, stamp_ns: int) -> DroneTruth:
        assert self._h_T_i is not None
        g_T_i, v, a, omega_i = self.track.body(stamp_ns, self._h_T_i, self.grabber.flange_max_age_s)
        R = g_T_i[:3, :3]
        f_i = R.T @ (a + self._g * _E_Z)
        v_m_g = v + np.cross(R @ omega_i, R @ self.i_T_m[:3, 3])
        return DroneTruth(stamp_ns, g_T_i, g_T_i @ self.i_T_m, v, a, omega_i, f_i, v_m_g)

    # -- release ---------------------------------------------------------------------------
    def _hover_point(self) -> np.ndarray:
        if self.flight.hover_m is not None:
            return np.array(self.flight.hover_m, dtype=float)
        c = self.drone_cfg
        if c.motion == "waypoints" and c.waypoints:
            return np.array(c.waypoints[-1][1:], dtype=float)
        return np.array(c.center_g, dtype=float)

    def _release(self, stamp_ns: int) -> None:
        held = self._held(stamp_ns)
        self.attached = False
        self._h_T_i = None
        self.releases += 1
        f = self.flight
        seed = self.drone_cfg.seed if f.seed is None else f.seed
        rng = np.random.default_rng([seed, self.releases])
        far = _uniform(rng, f.far_box_m)
        via = _uniform(rng, f.via_box_m)
        hover = self._hover_point() + rng.uniform(-f.hover_jitter_m, f.hover_jitter_m, 3)
        p_rel = held.g_T_i[:3, 3]
        t1, t2, t3 = f.out_s, f.out_s + f.via_s, f.out_s + f.via_s + f.in_s

        flight_seed = int(rng.integers(0, 2**31))

        def plan(start: np.ndarray) -> DroneConfig:
            wps = [(0.0, *start), (t1, *far), (t2, *via), (t3, *hover)]
            return self.drone_cfg.model_copy(update={
                "motion": "waypoints", "seed": flight_seed,
                "waypoints": [tuple(float(x) for x in w) for w in wps]})

        # The gusts ride on the waypoints: start the base path so that base + gust is exactly
        # where the drone was released (no jump).
        gust0 = DroneSim(plan(p_rel), t0_ns=stamp_ns).truth(stamp_ns).g_T_i[:3, 3] - p_rel
        cfg = plan(p_rel - gust0)
        self.free = DroneSim(cfg, t0_ns=stamp_ns)
        self.last_flight = list(cfg.waypoints)
        self.events.append((stamp_ns, "release", held.g_T_m))
