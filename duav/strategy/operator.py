"""The strategy operator: the thesis's Brain state, set-point generator and path controller.

A node shell feeds it estimates and arm states as they arrive and calls :meth:`step` at a
fixed rate; each step returns a frozen :class:`~duav.strategy.types.StrategyOutput` with the
setpoint to send, the strategy, the transitions with their reasons and the counters.

Brain rule (thesis 3.1.1): the strategy advances to the next allowed strategy only when
BOTH the estimator advice (estimate usable: reliable, fresh, finite; covariance within the
target strategy's threshold) and the set-point generator advice (target reachable with a
margin; for Catch also: settled on the Prey target, marker slow enough) agree, continuously
for ``advance_hold_s`` and after ``min_dwell_s`` in the current strategy.  It steps back
when either adviser withdraws (outside the space, covariance above ``cov_hysteresis`` x the
threshold) for ``demote_hold_s``; when the pose is lost for ``lost_timeout_s`` it goes to
Spot.  The user can force Idle, start (Idle -> Spot) and (dis)allow strategies.
"""

from __future__ import annotations

import collections
import json
import math
from dataclasses import fields
from typing import Any

import numpy as np
from pydantic import ValidationError

from duav.geometry import R_from_rpy, inv, is_transform, log_so3
from duav.strategy.catch import CatchPlanner, catch_error, catch_horizon_s
from duav.strategy.config import CHAIN, Strategy, StrategyConfig
from duav.strategy.path import PathLimits, PathStep, brake_step, path_step
from duav.strategy.setpoint import FollowTarget, SetpointGenerator, look_at_R, predict_marker
from duav.strategy.types import (
    CatchOutcome,
    Estimate,
    StrategyCounters,
    StrategyEvent,
    StrategyOutput,
    frozen_array,
)

_FOLLOWING = (Strategy.WATCH, Strategy.STALK, Strategy.PREY)
_TWIST_ZERO_EPS = 1e-9


def _pose_error(g_T_a: np.ndarray, g_T_b: np.ndarray) -> tuple[float, float]:
    """(position distance [m], rotation angle [rad]) between two poses."""
    dp = float(np.linalg.norm(g_T_a[:3, 3] - g_T_b[:3, 3]))
    da = float(np.linalg.norm(log_so3(g_T_a[:3, :3].T @ g_T_b[:3, :3])))
    return dp, da


class StrategyOperator:
    """Strategy machine + set-point generator + catch + path generator.

    Parameters
    ----------
    cfg : validated configuration; defaults follow the shared scene conventions.

    Notes
    -----
    Starts in Idle; ``request({"cmd": "start"})`` moves it to Spot.  No method raises on
    bad input: it is refused with a reason and counted.
    """

    def __init__(self, cfg: StrategyConfig | None = None) -> None:
        self._set_config(cfg or StrategyConfig())
        self.strategy = Strategy.IDLE
        self._since_ns: int | None = None
        self._last_now_ns: int | None = None
        self._est: Estimate | None = None  # latest accepted estimate (maybe unreliable)
        self._est_status = "no estimate"
        self._lost_since_ns: int | None = None
        self._arm_T: np.ndarray | None = None
        self._arm_ns: int | None = None
        self._xi_prev = np.zeros(6)
        self._g_T_cmd: np.ndarray | None = None
        self._adv: tuple[Strategy, int] | None = None
        self._demote_since_ns: int | None = None
        self._unsettled_since_ns: int | None = None  # Prey: since when not settled
        self._events: list[StrategyEvent] = []
        self._catch: CatchPlanner | None = None
        self._outcome: CatchOutcome | None = None
        self._n = {f.name: 0 for f in fields(StrategyCounters)}
        self._acc_ref: tuple[int, np.ndarray] | None = None
        self._acc_g: np.ndarray | None = None
        self._acc_ms = 0.0  # mean square of the filtered acceleration [m^2/s^4]
        self._catch_failures = 0  # consecutive failed catch attempts (reset by success, start)
        self._resume_at_arm = False  # Spot holds the measured pose (a restarted operator)
        self._resume_T: np.ndarray | None = None
        self._lost_silent = False  # the current loss began with a silent estimator
        #: the grabber at the flange (an electromagnet): open until the grab -- engaged at the
        #: instant the machine grabs (an aborted attempt never engages it, so a flange that
        #: only brushed the marker holds nothing), open again at the release or after a failed
        #: attempt.  ``_hold_until_ns``: a caught drone is released then (release_after_s)
        self.grabber_engaged = False
        self._hold_until_ns: int | None = None
        self._grabber_events: list[tuple[int, bool, str]] = []
        self._vis_exp_ns: int | None = None  # exposure of the newest vision seen in estimates
        self._vis_delays: collections.deque[float] = collections.deque(
            maxlen=self.cfg.vision_delay_window)
        self._vis_delay_p90: float | None = None  # their p90, until the next delay is added
        self._v_h = np.zeros(3)  # measured flange velocity in g
        self._last_usable: Estimate | None = None
        self._spot_since_ns: int | None = None  # in Spot without a usable estimate since

    # ================================================================== configuration
    def _set_config(self, cfg: StrategyConfig) -> None:
        self.cfg = cfg
        self.sp = SetpointGenerator(cfg)
        self._lim_follow = PathLimits(cfg.k_p, cfg.v_max_mps, cfg.w_max_radps,
                                      cfg.a_max_mps2, cfg.alpha_max_radps2)
        self._lim_catch = PathLimits(cfg.k_p_catch, cfg.v_max_catch_mps, cfg.w_max_catch_radps,
                                     cfg.a_max_catch_mps2, cfg.alpha_max_catch_radps2)
        if getattr(self, "_catch", None) is not None:
            self._catch.cfg = cfg

    def update_config(self, partial: dict[str, Any]) -> tuple[bool, str]:
        """Validate and apply a partial configuration update.

        Unknown fields, out-of-range values and unknown strategy names are refused with the
        reason; the running configuration is then unchanged.
        """
        if not isinstance(partial, dict):
            self._n["config_updates_refused"] += 1
            return False, f"config update must be a dict, got {type(partial).__name__}"
        merged = self.cfg.model_dump()
        merged.update(partial)
        try:
            new = StrategyConfig.model_validate(merged)
        except ValidationError as e:
            self._n["config_updates_refused"] += 1
            msgs = "; ".join(
                f"{'.'.join(str(x) for x in err['loc']) or 'config'}: {err['msg']}"
                for err in e.errors()
            )
            return False, f"refused: {msgs}"
        self._set_config(new)
        self._n["config_updates_ok"] += 1
        return True, ("updated: " + ", ".join(sorted(partial))) if partial else "no change"

    # ================================================================== user requests
    def request(self, cmd: dict[str, Any], now_ns: int | None = None) -> tuple[bool, str]:
        """User command.  Returns (ok, reason).

        Commands: ``{"cmd": "start"}`` (Idle -> Spot), ``{"cmd": "idle"}`` (force Idle),
        ``{"cmd": "allow", "strategy": name}``, ``{"cmd": "disallow", "strategy": name}``,
        ``{"cmd": "config", "params": {...}}`` (same as :meth:`update_config`),
        ``{"cmd": "release"}`` (open the grabber: a held drone is let go; while holding a
        caught drone the machine then continues as after ``release_after_s``).
        Transitions caused by a request appear in the next step's ``events``.
        """
        ok, reason = self._request(cmd, now_ns)
        self._n["requests_ok" if ok else "requests_refused"] += 1
        return ok, reason

    def request_json(self, raw: bytes, now_ns: int | None = None) -> tuple[bool, str]:
        """:meth:`request` from an external client's bytes (a JSON object), validated."""
        try:
            cmd = json.loads(raw or b"{}")
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            self._n["requests_refused"] += 1
            return False, f"not JSON: {exc}"
        if not isinstance(cmd, dict):
            self._n["requests_refused"] += 1
            return False, "a command must be a JSON object such as {\"cmd\": \"idle\"}"
        return self.request(cmd, now_ns)

    def resume(self, now_ns: int | None = None, holding: bool = False,
               hold_until_ns: int | None = None) -> tuple[bool, str]:
        """Start as a restarted operator: Idle -> Spot, holding the arm's measured pose.

        The arm is wherever the previous operator left it (often following the drone): Spot
        then holds the first measured pose instead of driving to the spot pose, so the
        camera keeps looking where the drone was and the chain resumes from there.  The
        next Spot after leaving this one is the configured spot pose again.

        ``holding``: the previous operator had grabbed (the grabber is still closed on the
        drone): the grabber stays engaged and the machine holds in Idle until
        ``hold_until_ns`` (None: ``release_after_s`` from now, or no release if that is
        None), then releases and goes on as after any catch.
        """
        if holding:
            self.grabber_engaged = True  # the previous operator's grab: it still holds
            rel = self.cfg.release_after_s
            if hold_until_ns is None and rel is not None and now_ns is not None:
                hold_until_ns = int(now_ns) + int(rel * 1e9)
            note = ("" if hold_until_ns is None or now_ns is None else
                    f"; release in {max(hold_until_ns - int(now_ns), 0) * 1e-9:.1f} s")
            why = f"resumed: holding the drone caught before the restart (catch success){note}"
            self._go(Strategy.IDLE, now_ns, why)
            self._hold_until_ns = hold_until_ns
            return True, why
        ok, why = self.request({"cmd": "start"}, now_ns)
        if ok:
            self._resume_at_arm = True
            self._resume_T = None
            return True, "resumed: spot, holding the measured pose"
        return ok, why

    @property
    def hold_until_ns(self) -> int | None:
        """When the hold of a caught drone ends (operator clock), or None."""
        return self._hold_until_ns

    def _spot_target(self) -> np.ndarray | None:
        """The Spot pose, or (resuming) the measured pose at the first arm state."""
        if not self._resume_at_arm:
            return self.cfg.g_T_spot()
        if self._resume_T is None and self._arm_T is not None:
            self._resume_T = self._arm_T.copy()
        return self._resume_T

    def _request(self, cmd: Any, now_ns: int | None) -> tuple[bool, str]:
        if not isinstance(cmd, dict) or not isinstance(cmd.get("cmd"), str):
            return False, "request must be a dict with a string 'cmd'"
        # Without a stamp the request is dated by the last step; the dwell then starts at
        # the next step (stamp None).
        stamp = now_ns if isinstance(now_ns, int) else self._last_now_ns
        name = cmd["cmd"]
        expected = {"start": {"cmd"}, "idle": {"cmd"}, "allow": {"cmd", "strategy"},
                    "disallow": {"cmd", "strategy"}, "config": {"cmd", "params"},
                    "release": {"cmd"}}
        if name not in expected:
            return False, f"unknown cmd {name!r}; expected one of {sorted(expected)}"
        if set(cmd) != expected[name]:
            return False, f"cmd {name!r} takes exactly the keys {sorted(expected[name])}"
        if name == "start":
            if self.strategy is not Strategy.IDLE:
                return False, f"not idle (strategy is {self.strategy.value})"
            if not self.cfg.is_allowed(Strategy.SPOT):
                return False, "spot is disallowed"
            self._catch_failures = 0
            self._go(Strategy.SPOT, stamp, "user start")
            return True, "started: spot"
        if name == "idle":
            if self.strategy is Strategy.IDLE:
                return True, "already idle"
            self._abort_catch(stamp, "aborted: forced idle by user")
            self._go(Strategy.IDLE, stamp, "forced idle by user")
            return True, "forced idle"
        if name == "release":
            if not self.grabber_engaged:
                return True, "already released"
            self._release(stamp, "released by user")
            return True, "released"
        if name == "config":
            if not isinstance(cmd["params"], dict):
                return False, "'params' must be a dict"
            return self.update_config(cmd["params"])
        try:
            target = Strategy(cmd["strategy"])
        except ValueError:
            return False, (f"unknown strategy {cmd['strategy']!r}; "
                           f"expected one of {[s.value for s in Strategy]}")
        allowed = [s for s in self.cfg.allowed_strategies if s is not target]
        if name == "allow":
            allowed.append(target)
        elif target is Strategy.IDLE:
            return False, "idle cannot be disallowed"
        order = list(Strategy)
        allowed.sort(key=order.index)
        ok, reason = self.update_config({"allowed_strategies": tuple(allowed)})
        return ok, (f"{name}ed {target.value}" if ok else reason)

    # ================================================================== inputs
    def on_estimate(
        self,
        stamp_ns: int,
        g_T_m: np.ndarray,
        v_g: np.ndarray,
        cov: np.ndarray,
        reliable: bool,
        vision_age_s: float,
    ) -> tuple[bool, str]:
        """A marker estimate from the fusion node.

        Parameters
        ----------
        stamp_ns : time the estimate is valid for [ns].
        g_T_m : (4, 4) marker pose in g.
        v_g : (3,) marker velocity in g [m/s].
        cov : (6, 6) pose covariance in tangent order (omega, v).
        reliable : the estimator's verdict (thesis: < 90 % of recent poses failed).
        vision_age_s : time since the last vision measurement entered the estimate [s].

        Returns
        -------
        (used, reason).  Invalid input (NaN, shapes, not rigid, bad covariance) and
        unreliable estimates mark the pose as not usable (the arm holds); out-of-order
        estimates are ignored.  All are counted.
        """
        self._n["estimates_received"] += 1
        try:
            stamp = int(stamp_ns)
            T = np.asarray(g_T_m, dtype=float)
            v = np.asarray(v_g, dtype=float)
            P = np.asarray(cov, dtype=float)
            age = float(vision_age_s)
        except (TypeError, ValueError) as e:
            return self._invalid_estimate(f"not numeric: {e}")
        if T.shape != (4, 4) or v.shape != (3,) or P.shape != (6, 6):
            return self._invalid_estimate(
                f"shapes g_T_m {T.shape}, v_g {v.shape}, cov {P.shape}; "
                "expected (4, 4), (3,), (6, 6)")
        if not (np.all(np.isfinite(T)) and np.all(np.isfinite(v)) and np.all(np.isfinite(P))
                and math.isfinite(age)):
            return self._invalid_estimate("non-finite values")
        if not is_transform(T, tol=1e-5):
            return self._invalid_estimate("g_T_m is not a rigid transform")
        # np.allclose(P, P.T, atol) for a finite P (rtol 1e-5), without its generic machinery
        aP, PT = np.abs(P), P.T
        if not bool(np.all(np.abs(P - PT) <= (1e-9 + 1e-6 * float(aP.max())) + 1e-5 * aP.T)):
            return self._invalid_estimate("covariance not symmetric")
        ev = np.linalg.eigvalsh(0.5 * (P + PT))
        if ev[0] < -1e-12:
            return self._invalid_estimate("covariance not positive semi-definite")
        if age < 0.0:
            return self._invalid_estimate("negative vision_age_s")
        if self._est is not None and stamp < self._est.stamp_ns:
            self._n["estimates_out_of_order"] += 1
            return False, "out of order (older than the latest estimate)"
        ev3 = np.linalg.eigvalsh(np.stack((P[3:, 3:], P[:3, :3])))  # one call, per block
        sig_p = math.sqrt(max(float(ev3[0].max()), 0.0))
        sig_a = math.sqrt(max(float(ev3[1].max()), 0.0))
        est = Estimate(stamp, frozen_array(T), frozen_array(v), frozen_array(P),
                       bool(reliable), age, sig_p, sig_a)
        self._update_accel(est)
        self._note_vision_delay(stamp, age)
        self._est = est
        if not est.reliable:
            self._est_status = "estimator says unreliable"
            self._n["estimates_unreliable"] += 1
            return False, "unreliable"
        self._est_status = "ok"
        self._n["estimates_used"] += 1
        if self._catch is not None and self._catch.phase == "approach":
            reseeded = self._catch.offer(est)
            if not reseeded:
                self._n["catch_estimates_ignored"] += 1
        return True, "ok"

    def _note_vision_delay(self, stamp_ns: int, vision_age_s: float) -> None:
        """The vision age of the first estimate that contains a new frame is that frame's
        delay from exposure to fused (camera delay + transport + detection + fusion)."""
        if vision_age_s > self.cfg.vision_delay_max_s:
            return
        exp_ns = stamp_ns - int(vision_age_s * 1e9)
        if self._vis_exp_ns is None or exp_ns > self._vis_exp_ns + 1_000_000:
            self._vis_exp_ns = exp_ns
            self._vis_delays.append(vision_age_s)
            self._vis_delay_p90 = None

    @property
    def vision_delay_s(self) -> float | None:
        """Camera delay measured at run time (p90 of the recent frames' delays), or None."""
        d = self._vis_delays
        if not self.cfg.vision_delay_adaptive or len(d) < self.cfg.vision_delay_min_frames:
            return None
        if self._vis_delay_p90 is None:  # read several times a step, changed ~30 times a second
            self._vis_delay_p90 = float(np.percentile(np.fromiter(d, float), 90))
        return self._vis_delay_p90

    def _vision_limits(self) -> tuple[float, float]:
        """(max vision age to move at all, max vision age to enter Catch) [s]."""
        d = self.vision_delay_s
        if d is None:
            return self.cfg.max_vision_age_s, self.cfg.catch_max_vision_age_s
        return d + self.cfg.max_vision_age_s, d + self.cfg.catch_vision_age_margin_s

    def _update_accel(self, est: Estimate) -> None:
        """Low-pass marker acceleration from successive reliable estimate velocities, and
        the mean square of it over ``accel_rms_tau_s`` (the grab's unmodelled motion)."""
        if not est.reliable:
            self._acc_ref = None
            return
        ref = getattr(self, "_acc_ref", None)
        if ref is None:
            self._acc_ref = (est.stamp_ns, est.v_g)
            return
        dt = (est.stamp_ns - ref[0]) * 1e-9
        if dt < 0.02:  # differentiate over >= 20 ms
            return
        a = (est.v_g - ref[1]) / dt
        k = 1.0 - math.exp(-dt / self.cfg.accel_filter_tau_s)
        self._acc_g = a if self._acc_g is None else self._acc_g + k * (a - self._acc_g)
        self._acc_ref = (est.stamp_ns, est.v_g)
        a2 = float(self._acc_g @ self._acc_g)
        k2 = 1.0 - math.exp(-dt / self.cfg.accel_rms_tau_s)
        self._acc_ms = a2 if self._acc_ms == 0.0 else self._acc_ms + k2 * (a2 - self._acc_ms)

    def _invalid_estimate(self, why: str) -> tuple[bool, str]:
        self._n["estimates_invalid"] += 1
        self._est_status = f"invalid estimate: {why}"
        return False, f"invalid: {why}"

    def on_arm_state(self, stamp_ns: int, g_T_h: np.ndarray) -> tuple[bool, str]:
        """Measured flange pose (4, 4) in g at ``stamp_ns``.  Returns (used, reason)."""
        self._n["arm_states_received"] += 1
        try:
            stamp = int(stamp_ns)
            T = np.asarray(g_T_h, dtype=float)
        except (TypeError, ValueError) as e:
            self._n["arm_states_invalid"] += 1
            return False, f"invalid: not numeric: {e}"
        if not is_transform(T, tol=1e-5):
            self._n["arm_states_invalid"] += 1
            return False, "invalid: g_T_h is not a finite rigid (4, 4) transform"
        if self._arm_ns is not None and stamp < self._arm_ns:
            self._n["arm_states_invalid"] += 1
            return False, "out of order"
        if self._arm_T is not None and self._arm_ns is not None:
            dt = (stamp - self._arm_ns) * 1e-9
            if 5e-4 <= dt <= 0.05:
                v = (T[:3, 3] - self._arm_T[:3, 3]) / dt
                self._v_h = self._v_h + min(1.0, dt / 0.01) * (v - self._v_h)  # ~10 ms low-pass
            elif dt > 0.05:
                self._v_h = np.zeros(3)
        self._arm_T = T.copy()
        self._arm_ns = stamp
        return True, "ok"

    # ================================================================== advice
    def _usable(self, now_ns: int) -> tuple[Estimate | None, str]:
        """The latest estimate if it may be used for motion now, else (None, why)."""
        est = self._est
        if est is None or self._est_status != "ok":
            return None, self._est_status
        age = (now_ns - est.stamp_ns) * 1e-9
        if age > self.cfg.max_estimate_age_s:
            self._n["estimates_stale_steps"] += 1
            return None, f"stale estimate ({age:.3f} s > {self.cfg.max_estimate_age_s} s)"
        vis = est.vision_age_s + max(age, 0.0)
        lim, _ = self._vision_limits()
        if vis > lim:
            return None, f"no vision for {vis:.2f} s > {lim:.2f} s"
        self._last_usable = est
        return est, "ok"

    def _est_ok(self, est: Estimate | None, s: Strategy, now_ns: int, factor: float = 1.0
                ) -> tuple[bool, str]:
        if est is None:
            return False, "pose not usable"
        sp, sa = self.cfg.sigma_limits(s)
        if est.sigma_pos_m > factor * sp:
            return False, (f"sigma_pos {est.sigma_pos_m:.4f} m > {factor * sp:.4f} m "
                           f"for {s.value}")
        if est.sigma_ang_rad > factor * sa:
            return False, (f"sigma_ang {est.sigma_ang_rad:.4f} rad > {factor * sa:.4f} rad "
                           f"for {s.value}")
        if s is Strategy.CATCH:
            vis = est.vision_age_s + max((now_ns - est.stamp_ns) * 1e-9, 0.0)
            _, lim = self._vision_limits()
            if vis > lim:
                return False, f"vision {vis:.2f} s old > {lim:.2f} s for catch"
        return True, "ok"

    def _marker_for(self, est: Estimate, now_ns: int, lead_s: float) -> np.ndarray:
        return predict_marker(est.g_T_m, est.v_g, (now_ns - est.stamp_ns) * 1e-9 + lead_s)

    def _targets(self, est: Estimate, now_ns: int) -> dict[str, Any]:
        """Follow targets for the current estimate (with feed-forward lead) and margins."""
        cfg = self.cfg
        lead = 1.0 / cfg.k_p if cfg.velocity_feedforward else 0.0
        g_T_m = self._marker_for(est, now_ns, lead)
        arm = self._arm_T
        return {
            "g_T_m": g_T_m,
            Strategy.WATCH: self.sp.watch(g_T_m, cfg.watch_frame, arm),
            Strategy.STALK: self.sp.follow(g_T_m, cfg.d_stalk_m, cfg.stalk_frame, arm),
            Strategy.PREY: self.sp.follow(g_T_m, cfg.d_prey_m, cfg.prey_frame, arm),
        }

    def _sp_ok(self, s: Strategy, est: Estimate, tg: dict[str, Any], now_ns: int,
               keep: bool) -> tuple[bool, str]:
        """Set-point generator advice for strategy ``s`` (``keep``: no margin, to stay)."""
        cfg = self.cfg
        margin = 0.0 if keep else cfg.reach_margin_m
        if s is Strategy.WATCH:
            t: FollowTarget = tg[Strategy.WATCH]
            if t.found:
                return True, "ok"
            return False, "no reachable follow distance on the line of sight"
        if s in (Strategy.STALK, Strategy.PREY):
            t = tg[s]
            if t.margin_m > margin:
                return True, "ok"
            return False, (f"{s.value} target outside the reachable space "
                           f"(margin {t.margin_m:+.3f} m, need > {margin:.3f} m)")
        if s is Strategy.CATCH:
            if self.strategy is not Strategy.PREY:
                return False, "catch only from prey"
            if self._arm_T is None:
                return False, "no arm state"
            g_T_m_now = self._marker_for(est, now_ns, 0.0)
            prey_now = self.sp.follow(g_T_m_now, cfg.d_prey_m, cfg.prey_frame, self._arm_T)
            if prey_now.margin_m <= 0.0:
                return False, (f"prey target outside the reachable space (margin "
                               f"{prey_now.margin_m:+.3f} m): waiting at the edge")
            dp, da = _pose_error(self._arm_T, prey_now.g_T_h)
            if dp > cfg.settle_pos_m or da > cfg.settle_ang_rad:
                return False, f"not settled on prey target ({dp:.3f} m, {da:.3f} rad)"
            speed = float(np.linalg.norm(est.v_g))
            if speed > cfg.catch_max_marker_speed_mps:
                return False, f"marker speed {speed:.3f} m/s > {cfg.catch_max_marker_speed_mps}"
            dist = float(np.linalg.norm(self._arm_T[:3, 3] - g_T_m_now[:3, 3]))
            tau = catch_horizon_s(cfg, dist)
            if self._acc_g is None:
                return False, "no acceleration estimate yet"
            blind = tau if cfg.catch_aim == "saved" else (
                catch_horizon_s(cfg, min(cfg.catch_min_vision_dist_m, dist)))
            drift = 0.5 * float(np.linalg.norm(self._acc_g)) * blind**2
            if drift > cfg.catch_max_pred_error_m:
                return False, (f"marker too unpredictable: expected drift {drift:.4f} m "
                               f"over {blind:.2f} s > {cfg.catch_max_pred_error_m} m")
            for h in (0.0, tau):
                d = self.sp.dock(predict_marker(g_T_m_now, est.v_g, h))
                if d.margin_m <= margin:
                    return False, ("dock pose outside the reachable space "
                                   f"(margin {d.margin_m:+.3f} m)")
            return True, "ok"
        return True, "ok"

    def _advice(self, est: Estimate | None, tg: dict[str, Any] | None, now_ns: int
                ) -> tuple[Strategy, Strategy]:
        """Highest strategy each adviser accepts (for reporting)."""
        e_best = s_best = Strategy.SPOT
        if est is None or tg is None:
            return e_best, s_best
        for s in (Strategy.WATCH, Strategy.STALK, Strategy.PREY, Strategy.CATCH):
            if self._est_ok(est, s, now_ns)[0]:
                e_best = s
            if self._sp_ok(s, est, tg, now_ns, keep=False)[0]:
                s_best = s
        return e_best, s_best

    # ================================================================== transitions
    def _go(self, to: Strategy, now_ns: int | None, reason: str) -> None:
        frm = self.strategy
        self._events.append(StrategyEvent(int(now_ns or 0), frm, to, reason))
        self._n["transitions"] += 1
        self.strategy = to
        self._since_ns = now_ns
        self._adv = None
        self._demote_since_ns = None
        self._unsettled_since_ns = None
        if to is not Strategy.CATCH:
            self._catch = None
        if to is not Strategy.SPOT:
            self._resume_at_arm = False
        if to is not Strategy.IDLE:
            self._hold_until_ns = None
        if to in (Strategy.SPOT, Strategy.IDLE):
            self._lost_since_ns = None

    def _set_grabber(self, engaged: bool, now_ns: int | None, reason: str) -> None:
        if engaged != self.grabber_engaged:
            self.grabber_engaged = engaged
            self._grabber_events.append((int(now_ns or 0), engaged, reason))
            if not engaged:
                self._n["releases"] += 1

    def _release(self, now_ns: int | None, reason: str) -> None:
        """Open the grabber; a pending hold of a caught drone ends now (-> after_catch)."""
        self._set_grabber(False, now_ns, reason)
        if self._hold_until_ns is not None and self.strategy is Strategy.IDLE:
            self._hold_until_ns = None
            to = self._after_release()
            if to is not Strategy.IDLE:
                self._go(to, now_ns, f"drone released ({reason}); next catch")

    def _after_release(self) -> Strategy:
        if self.cfg.after_catch == "spot" and self.cfg.is_allowed(Strategy.SPOT):
            return Strategy.SPOT
        return Strategy.IDLE

    def _next_up(self, s: Strategy) -> Strategy | None:
        if s not in CHAIN:
            return None
        for t in CHAIN[CHAIN.index(s) + 1:]:
            if self.cfg.is_allowed(t):
                return t
        return None

    def _ups(self, s: Strategy) -> list[Strategy]:
        """Allowed strategies above ``s`` that may be advanced to, lowest first."""
        if s not in CHAIN or s is Strategy.CATCH:
            return []
        if s is Strategy.PREY:
            return [Strategy.CATCH] if self.cfg.is_allowed(Strategy.CATCH) else []
        if s is Strategy.SPOT:
            nxt = self._next_up(s)
            return [] if nxt is None or nxt is Strategy.CATCH else [nxt]
        return [t for t in CHAIN[CHAIN.index(s) + 1:]
                if t is not Strategy.CATCH and self.cfg.is_allowed(t)]

    def _next_down(self, s: Strategy) -> Strategy:
        if s in CHAIN:
            for t in reversed(CHAIN[: CHAIN.index(s)]):
                if self.cfg.is_allowed(t):
                    return t
        return Strategy.IDLE

    def _fallback(self) -> Strategy:
        return Strategy.SPOT if self.cfg.is_allowed(Strategy.SPOT) else Strategy.IDLE

    def _abort_catch(self, now_ns: int | None, reason: str) -> None:
        c = self._catch
        if c is None or c.phase != "approach":
            return
        g_T_h = self._arm_T if self._arm_T is not None else np.full((4, 4), np.nan)
        self._finish(now_ns, False, reason, g_T_h, None, "prediction", math.nan, math.nan)

    def _finish(self, now_ns: int | None, success: bool, reason: str, g_T_h: np.ndarray,
                g_T_m_ref: np.ndarray | None, ref: str, pos: float, ang: float,
                grabbed: bool = False, sigma_pos: float = math.nan,
                sigma_ang: float = math.nan) -> None:
        c = self._catch
        assert c is not None
        now_ns = c.start_ns if now_ns is None else now_ns
        self._outcome = CatchOutcome(
            success, reason, int(now_ns), (now_ns - c.start_ns) * 1e-9, pos, ang, ref,
            frozen_array(g_T_h), frozen_array(g_T_m_ref), grabbed, sigma_pos, sigma_ang)
        self._n["catches_success" if success else "catches_failure"] += 1
        self._catch_failures = 0 if success else self._catch_failures + 1
        if grabbed:  # the grab: the magnet holds what the flange touches now
            self._set_grabber(True, now_ns, f"grab ({reason})")
        if not success:  # never carry a drone the machine does not believe it holds
            self._set_grabber(False, now_ns, f"catch failed ({reason}): grabber opened")
        c.phase = "retreat"
        c.success = success
        c.retreat_start_ns = now_ns
        if self._arm_T is not None:
            back = self._arm_T.copy()
            back[:3, 3] -= self.cfg.retreat_distance_m * back[:3, 2]
            p = self.sp.space.project(back[:3, 3], max(self.cfg.reach_margin_m, 1e-3))
            if p is not None:
                back[:3, 3] = p
                c.retreat_target = back

    # ================================================================== the step
    def step(self, now_ns: int) -> StrategyOutput:
        """Advance the machine and the path generator to ``now_ns``; returns the output."""
        self._n["steps"] += 1
        now_ns = int(now_ns)
        if self._last_now_ns is not None and now_ns <= self._last_now_ns:
            self._n["bad_clock_steps"] += 1
            return self._output(now_ns, None, None, "", math.nan,
                                "bad clock: now_ns not increasing",
                                Strategy.SPOT, Strategy.SPOT, hold=True, move=False)
        dt = 0.01 if self._last_now_ns is None else (now_ns - self._last_now_ns) * 1e-9
        dt = min(dt, self.cfg.dt_max_s)
        self._last_now_ns = now_ns
        if self._since_ns is None:
            self._since_ns = now_ns

        arm_ok = (self._arm_T is not None and self._arm_ns is not None
                  and (now_ns - self._arm_ns) * 1e-9 <= self.cfg.arm_state_max_age_s)
        if not arm_ok:
            self._n["arm_stale_steps"] += 1

        # A caught drone held for release_after_s is released (a step of the mission).
        if self._hold_until_ns is not None and now_ns >= self._hold_until_ns:
            self._release(now_ns, f"held {self.cfg.release_after_s:g} s")

        # A strategy the user just disallowed is left at once.
        if not self.cfg.is_allowed(self.strategy):
            down = self._next_down(self.strategy)
            self._abort_catch(now_ns, f"aborted: {self.strategy.value} disallowed by user")
            self._go(down, now_ns, f"{self.strategy.value} disallowed by user")

        est, why = self._usable(now_ns)
        tg = self._targets(est, now_ns) if est is not None else None
        e_adv, s_adv = self._advice(est, tg if arm_ok else None, now_ns)

        target: np.ndarray | None = None
        method = ""
        d_m = math.nan
        hold_reason = ""
        lim = self._lim_follow
        s = self.strategy

        if s is Strategy.IDLE:
            hold_reason = "idle"
        elif s is Strategy.CATCH:
            target, method, hold_reason, lim = self._step_catch(now_ns, arm_ok)
        elif s in _FOLLOWING and est is None:
            if self._lost_since_ns is None:
                self._lost_since_ns = now_ns
                # An estimator that went silent (no estimate at all: it is restarting) has
                # not lost the drone: keep looking where the drone was, so that the
                # restarted estimator initialises from the next frames; the episode gets
                # silent_timeout_s (restart and initialisation) before Spot.
                self._lost_silent = self._estimator_silent(now_ns)
                self._n["tracks_lost"] += 1
            lost_s = (now_ns - self._lost_since_ns) * 1e-9
            silent = self._lost_silent
            timeout = self.cfg.silent_timeout_s if silent else self.cfg.lost_timeout_s
            if lost_s >= timeout:
                self._go(self._fallback(), now_ns, f"pose lost for {lost_s:.2f} s: {why}")
                if self.strategy is Strategy.SPOT:
                    target, method = self._spot_target(), "spot"
                else:
                    hold_reason = "idle"
            else:
                # Silent: the re-acquisition's aim only (no search), from where the marker and
                # its uncertainty fit the image -- held at Prey distance, the drone's own
                # drift soon cut the marker off and vision failed for the whole 10 s
                # (kill-fusion-prey): the restarted estimator had nothing to start from.
                t = (self._reacquire(now_ns, min(lost_s, self.cfg.reacq_backoff_s)
                                     if silent else lost_s)
                     if (self.cfg.reacquire and arm_ok) else None)
                if t is None:
                    hold_reason = f"{'estimator silent' if silent else 'pose lost'}: {why}"
                else:
                    target, method, d_m = t.g_T_h, t.method, t.d_m
                    self._n["reacquire_steps"] += 1
        else:
            if self._lost_since_ns is not None and s in _FOLLOWING:
                self._n["tracks_reacquired"] += 1
            self._lost_since_ns = None
            if arm_ok:
                self._transitions(now_ns, est, tg)
            s = self.strategy
            if s is Strategy.SPOT:
                target, method = self._spot_search(now_ns, est)
            elif s is Strategy.CATCH:
                target, method, hold_reason, lim = self._step_catch(now_ns, arm_ok)
            elif s in _FOLLOWING and tg is not None:
                t = self._follow_target(s, tg)
                target, method, d_m = t.g_T_h, t.method, t.d_m
            elif s is Strategy.IDLE:
                hold_reason = "idle"

        if target is not None and not arm_ok:
            hold_reason = "no fresh arm state"
            target = None
        if self.strategy is not Strategy.SPOT or est is not None:
            self._spot_since_ns = None
        return self._output(now_ns, target, lim, method, d_m, hold_reason, e_adv, s_adv,
                            hold=target is None, move=arm_ok, dt=dt)

    def _estimator_silent(self, now_ns: int) -> bool:
        """No estimate (usable or not) for longer than ``max_estimate_age_s``."""
        est = self._est
        return est is None or (now_ns - est.stamp_ns) * 1e-9 > self.cfg.max_estimate_age_s

    # ================================================================== re-acquisition
    def _look_point(self, now_ns: int) -> tuple[np.ndarray, float] | None:
        """Where the lost marker should be now and the RMS of that position [m].

        The latest estimate (the fusion's IMU-propagated estimate of now, flagged
        unreliable while it coasts) if it continues the last usable one; otherwise the
        last usable one propagated at constant velocity (for at most reacq_predict_max_s).
        """
        cfg = self.cfg
        u = self._last_usable
        if u is None:
            return None
        dt = min(max((now_ns - u.stamp_ns) * 1e-9, 0.0), cfg.reacq_predict_max_s)
        p_u = u.g_T_m[:3, 3] + u.v_g * dt
        sig_u = (math.sqrt(max(float(np.trace(u.cov[3:, 3:])), 0.0))
                 + 0.5 * cfg.reacq_accel_mps2 * dt * dt)
        e = self._est
        if e is not None and e is not u and (now_ns - e.stamp_ns) * 1e-9 <= 0.1:
            p_e = e.g_T_m[:3, 3] + e.v_g * max((now_ns - e.stamp_ns) * 1e-9, 0.0)
            sig_e = math.sqrt(max(float(np.trace(e.cov[3:, 3:])), 0.0))
            if float(np.linalg.norm(p_e - p_u)) <= 3.0 * sig_u + cfg.reacq_gate_m:
                return p_e, sig_e
        return p_u, sig_u

    def _reacquire(self, now_ns: int, lost_s: float,
                   look: tuple[np.ndarray, float] | None = None) -> FollowTarget | None:
        """Target for a lost track: aim at the look point (``look``: (3,) position in g
        and its RMS [m]; default :meth:`_look_point`), back off until the marker and its
        uncertainty fit the image, then a bounded search around it."""
        cfg = self.cfg
        look = self._look_point(now_ns) if look is None else look
        if look is None or self._arm_T is None:
            return None
        p_m, sig = look
        g_T_c = self._arm_T @ self.sp.h_T_c
        r = cfg.marker_radius_m + cfg.reacq_sigma_k * sig
        d_fit = r / math.tan(cfg.reacq_fill * cfg.camera_half_fov_rad)
        phase, p_look = "aim", p_m
        if lost_s > cfg.reacq_backoff_s:
            phase = "search"
            n = cfg.reacq_search_points
            k = int((lost_s - cfg.reacq_backoff_s) / cfg.reacq_dwell_s) % (n + 1)
            if k > 0:
                w = g_T_c[:3, 3] - p_m
                u0 = w / max(float(np.linalg.norm(w)), 1e-9)
                e1 = np.cross(np.array([0.0, 0.0, 1.0]), u0)
                if float(np.linalg.norm(e1)) < 1e-6:
                    e1 = g_T_c[:3, 0]
                e1 = e1 / np.linalg.norm(e1)
                e2 = np.cross(u0, e1)
                a = 2.0 * math.pi * (k - 1) / n
                rho = max(cfg.reacq_sigma_k * sig, cfg.marker_radius_m)
                p_look = p_m + rho * (math.cos(a) * e1 + math.sin(a) * e2)
        w = g_T_c[:3, 3] - p_look
        d_now = float(np.linalg.norm(w))
        if d_now < 1e-6:
            return None
        u = w / d_now
        R_gc = look_at_R(-u, g_T_c[:3, 0])
        d_min = min(max(d_now, d_fit, cfg.d_prey_m), cfg.d_watch_max_m)
        return self.sp.on_line(p_look, u, R_gc, d_min, f"reacquire_{phase}",
                               d_floor_m=cfg.d_prey_m)

    def _spot_search(self, now_ns: int, est: Estimate | None
                     ) -> tuple[np.ndarray | None, str]:
        """Spot; without a usable estimate for spot_search_after_s a cyclic scan around it
        (the marker may be just out of the image, or cut off at its border).  A resumed
        operator holds the measured pose instead, for at most resume_hold_s without a
        usable estimate: the previous operator may have left the arm where the marker is
        cut off (it died mid-motion), so the configured Spot pose and its scan follow."""
        cfg = self.cfg
        base = self._spot_target()
        if est is not None:
            self._spot_since_ns = None
            return base, "spot"
        if self._spot_since_ns is None:
            self._spot_since_ns = now_ns
        if self._resume_at_arm:
            if (now_ns - self._spot_since_ns) * 1e-9 < cfg.resume_hold_s:
                back = self._resume_backoff(now_ns)
                return (base, "spot") if back is None else (back.g_T_h, back.method)
            self._resume_at_arm = False
            self._spot_since_ns = now_ns
            self._n["resume_holds_given_up"] += 1
            return self._spot_target(), "spot"
        t = (now_ns - self._spot_since_ns) * 1e-9 - cfg.spot_search_after_s
        if t < 0.0:
            return base, "spot"
        self._n["spot_search_steps"] += 1
        offs = cfg.spot_search_rpy_rad
        k = int(t / cfg.spot_search_dwell_s) % (2 * len(offs))
        T = cfg.g_T_spot()
        T[:3, :3] = T[:3, :3] @ R_from_rpy(*offs[k % len(offs)])
        if k >= len(offs):  # second round one step back along the camera axis
            T[:3, 3] -= cfg.spot_search_back_m * T[:3, 2]
        p = self.sp.space.project(T[:3, 3], max(cfg.reach_margin_m, 1e-3))
        if p is not None:
            T[:3, 3] = p
        return T, "spot_search"

    def _resume_backoff(self, now_ns: int) -> FollowTarget | None:
        """A resumed Spot without a usable estimate: the fusion's latest estimate, if fresh
        and within ``resume_look_sigma_m``, still says where the drone is (it coasts on the
        IMU while vision refuses a marker too close or cut off): look at it from where the
        marker and its uncertainty fit the image (the re-acquisition's aim).  None: hold."""
        cfg = self.cfg
        e = self._est
        if (e is None or not cfg.reacquire or self._arm_T is None
                or not np.all(np.isfinite(e.g_T_m)) or not np.all(np.isfinite(e.v_g))):
            return None
        age = (now_ns - e.stamp_ns) * 1e-9
        sig = math.sqrt(max(float(np.trace(e.cov[3:, 3:])), 0.0))
        if age > cfg.max_estimate_age_s or not sig <= cfg.resume_look_sigma_m:
            return None
        p_m = e.g_T_m[:3, 3] + e.v_g * max(age, 0.0)
        t = self._reacquire(now_ns, 0.0, (p_m, sig))
        if t is not None:
            self._n["resume_backoff_steps"] += 1
            self._resume_T = None  # given up: re-anchored on the arm when it ends
        return t

    def _follow_target(self, s: Strategy, tg: dict[str, Any]) -> FollowTarget:
        """Target of a following strategy.  Prey: a marker out of reach is followed to the
        edge of the space on the Prey line and waited for (no demotion); Stalk: an
        unreachable target falls back to the Watch search while the demotion is pending.
        No target outside the space is ever used."""
        if s is Strategy.PREY:
            return self._prey_target(tg)
        if s is Strategy.STALK and tg[s].margin_m > 0.0:
            return tg[s]
        return tg[Strategy.WATCH]

    def _prey_target(self, tg: dict[str, Any]) -> FollowTarget:
        t = tg[Strategy.PREY]
        if t.margin_m > 0.0:
            return t
        if "prey_edge" not in tg:
            tg["prey_edge"] = self.sp.edge(tg["g_T_m"], self.cfg.d_prey_m, self.cfg.prey_frame,
                                           self._arm_T)
        return tg["prey_edge"]

    def _transitions(self, now_ns: int, est: Estimate, tg: dict[str, Any]) -> None:
        cfg = self.cfg
        s = self.strategy
        # ---- demotion: an adviser withdraws for demote_hold_s
        if s in _FOLLOWING:
            ok_e, why_e = self._est_ok(est, s, now_ns, factor=cfg.cov_hysteresis)
            # a Prey target out of reach is waited for at the edge, not abandoned
            ok_s, why_s = ((True, "ok") if s is Strategy.PREY
                           else self._sp_ok(s, est, tg, now_ns, keep=True))
            if not (ok_e and ok_s):
                if self._demote_since_ns is None:
                    self._demote_since_ns = now_ns
                if (now_ns - self._demote_since_ns) * 1e-9 >= cfg.demote_hold_s:
                    self._go(self._next_down(s), now_ns, why_e if not ok_e else why_s)
                return
            self._demote_since_ns = None
        # ---- advance: both advisers agree on the next allowed strategy.  Beyond the
        # thesis, a following strategy whose target is infeasible is skipped (e.g. Watch ->
        # Prey when the Stalk pose runs into the arm's body); Catch only follows Prey.
        cand, why_catch = None, None
        for t in self._ups(s):
            if not self._est_ok(est, t, now_ns)[0]:
                continue
            ok_s, why_s = self._sp_ok(t, est, tg, now_ns, False)
            if t is Strategy.CATCH:
                why_catch = why_s
            if ok_s:
                cand = t
                break
        if cand is None:
            self._adv = None
            if s is Strategy.PREY:
                self._prey_stuck(now_ns, est, tg, why_catch)
            return
        self._unsettled_since_ns = None
        if self._adv is None or self._adv[0] is not cand:
            self._adv = (cand, now_ns)
        held = (now_ns - self._adv[1]) * 1e-9
        since = self._since_ns if self._since_ns is not None else now_ns
        dwelt = (now_ns - since) * 1e-9
        if held >= cfg.advance_hold_s and dwelt >= cfg.min_dwell_s:
            reason = {
                Strategy.WATCH: "marker found",
                Strategy.STALK: f"stalk distance {cfg.d_stalk_m} m reachable",
                Strategy.PREY: f"prey distance {cfg.d_prey_m} m reachable",
                Strategy.CATCH: "settled on prey, dock pose reachable, covariance small",
            }[cand]
            self._go(cand, now_ns, f"{reason} (estimator and setpoint generator agree)")
            if cand is Strategy.CATCH:
                self._catch = CatchPlanner(cfg, est, now_ns)

    def _prey_stuck(self, now_ns: int, est: Estimate, tg: dict[str, Any],
                    why: str | None = None) -> None:
        """Never stuck in Prey: an arm that does not settle on its Prey target for
        ``prey_settle_timeout_s`` (its joints on their limits, near the shoulder
        singularity, can hold the flange 1-2 cm and 10-20 deg off for minutes) goes back to
        Spot, whose way there unwinds the joints, and approaches again.  Waiting for a
        calm marker or for a target at the edge of the reachable space is not stuck.
        ``why``: the Catch setpoint advice's reason if this step already asked for it."""
        if why is None:
            why = self._sp_ok(Strategy.CATCH, est, tg, now_ns, keep=False)[1]
        if not why.startswith("not settled"):
            self._unsettled_since_ns = None
            return
        if self._unsettled_since_ns is None:
            self._unsettled_since_ns = now_ns
            return
        waited = (now_ns - self._unsettled_since_ns) * 1e-9
        if waited >= self.cfg.prey_settle_timeout_s:
            self._n["prey_unsettled"] += 1
            self._go(Strategy.SPOT, now_ns, f"{why} for {waited:.1f} s: back to Spot to "
                     "approach again")

    def _step_catch(self, now_ns: int, arm_ok: bool
                    ) -> tuple[np.ndarray | None, str, str, PathLimits]:
        cfg = self.cfg
        c = self._catch
        if c is None or not arm_ok or self._arm_T is None:
            return None, "", "catch: no arm state", self._lim_catch
        g_T_h = self._arm_T
        if c.phase == "approach":
            elapsed = (now_ns - c.start_ns) * 1e-9
            c.note_camera(now_ns, g_T_h @ self.sp.h_T_c)
            done = False
            if c.grabbed(now_ns, g_T_h):
                if c.trigger_ns is None:
                    c.trigger_ns = now_ns
                gp = c.grab_prediction(now_ns, g_T_h, self._arm_ns or now_ns, self._v_h,
                                       self._acc_g, math.sqrt(self._acc_ms))
                c.last_prediction = gp
                k = cfg.grab_sigma_k
                what = (f"predicted {1e3 * gp.pos_err_m:.1f} mm + {k:g} x "
                        f"{1e3 * gp.sigma_pos_m:.1f} mm, {math.degrees(gp.ang_err_rad):.1f} deg"
                        f" + {k:g} x {math.degrees(gp.sigma_ang_rad):.1f} deg")
                tol = f"{1e3 * cfg.grab_tol_m:.0f} mm, {math.degrees(cfg.grab_tol_rad):.0f} deg"
                if gp.ok:
                    self._finish(now_ns, True, f"grabbed: {what} within {tol}", g_T_h,
                                 gp.g_T_m, "estimate", gp.pos_err_m, gp.ang_err_rad,
                                 grabbed=True, sigma_pos=gp.sigma_pos_m,
                                 sigma_ang=gp.sigma_ang_rad)
                    done = True
                elif (now_ns - c.trigger_ns) * 1e-9 > cfg.grab_window_s:
                    self._n["grabs_aborted"] += 1
                    self._finish(now_ns, False, f"aborted before the grab: {what} not within "
                                 f"{tol}", g_T_h, gp.g_T_m, "estimate", gp.pos_err_m,
                                 gp.ang_err_rad, sigma_pos=gp.sigma_pos_m,
                                 sigma_ang=gp.sigma_ang_rad)
                    done = True
            if done:
                pass  # the outcome is set; the retreat starts below
            elif elapsed > cfg.catch_timeout_s:
                g_T_m_ref, ref = c.reference(now_ns)
                pos, ang = catch_error(g_T_h, g_T_m_ref, cfg.dock_standoff_m)
                self._finish(now_ns, False, f"timeout after {elapsed:.2f} s", g_T_h,
                             g_T_m_ref, ref, pos, ang)
            else:
                aim, _ = c.aim(now_ns, g_T_h)
                margin = float(self.sp.space.signed_margin(aim[:3, 3]))
                if margin > 0.0:
                    c.outside_since_ns = None
                    return aim, "catch", "", self._lim_catch
                # a moving marker may carry the aim briefly out of reach: wait at the edge
                if c.outside_since_ns is None:
                    c.outside_since_ns = now_ns
                p = self.sp.space.project(aim[:3, 3], 1e-3)
                if (now_ns - c.outside_since_ns) * 1e-9 <= cfg.catch_outside_s and p is not None:
                    aim = aim.copy()
                    aim[:3, 3] = p
                    return aim, "catch_edge", "", self._lim_catch
                g_T_m_ref, ref = c.reference(now_ns)
                pos, ang = catch_error(g_T_h, g_T_m_ref, cfg.dock_standoff_m)
                self._finish(now_ns, False,
                             f"catch aim left the reachable space (margin {margin:+.3f} m)",
                             g_T_h, g_T_m_ref, ref, pos, ang)
        # retreat
        done_to, then = self._after_catch(c.success)
        res = "success" if c.success else "failure"
        if c.retreat_target is None:
            self._go(done_to, now_ns, f"catch {res}; no retreat pose{then}")
            return None, "", "idle", self._lim_follow
        dp = float(np.linalg.norm(g_T_h[:3, 3] - c.retreat_target[:3, 3]))
        if dp <= cfg.retreat_tol_m or (now_ns - c.retreat_start_ns) * 1e-9 > cfg.retreat_timeout_s:
            how = "retreat complete" if dp <= cfg.retreat_tol_m else "retreat timed out"
            if c.success and cfg.release_after_s is not None:
                self._go(Strategy.IDLE, now_ns, f"catch {res}; {how}; holding the drone "
                         f"{cfg.release_after_s:g} s before the release")
                self._hold_until_ns = now_ns + int(cfg.release_after_s * 1e9)
                return None, "", "holding the caught drone", self._lim_follow
            self._go(done_to, now_ns, f"catch {res}; {how}{then}")
            if done_to is Strategy.SPOT:
                return self.cfg.g_T_spot(), "spot", "", self._lim_follow
            # Idle, or Prey (its follow target is computed from the next step on)
            return None, "", done_to.value, self._lim_follow
        return c.retreat_target, "retreat", "", self._lim_follow

    def _after_catch(self, success: bool) -> tuple[Strategy, str]:
        """Strategy after the retreat of a catch attempt, and a note for the reason."""
        cfg = self.cfg
        spot = Strategy.SPOT if cfg.is_allowed(Strategy.SPOT) else Strategy.IDLE
        done = spot if cfg.after_catch == "spot" else Strategy.IDLE
        if success:
            return done, ""
        if cfg.after_failed_catch == "prey":
            n = self._catch_failures
            if n >= cfg.max_catch_attempts:
                return done, f"; {n} failed attempts, giving up"
            if cfg.is_allowed(Strategy.PREY):
                return Strategy.PREY, (f"; attempt {n} of {cfg.max_catch_attempts} failed, "
                                       "prey again")
            return done, "; prey disallowed, no new attempt"
        return (spot if cfg.after_failed_catch == "spot" else Strategy.IDLE), ""

    # ================================================================== output
    def _output(self, now_ns: int, target: np.ndarray | None, lim: PathLimits | None,
                method: str, d_m: float, hold_reason: str, e_adv: Strategy, s_adv: Strategy,
                hold: bool, move: bool, dt: float = 0.0) -> StrategyOutput:
        g_T_s: np.ndarray | None = None
        xi = np.zeros(6)
        if move and self._arm_T is not None and lim is not None:
            base = self._base()
            if target is not None:
                st: PathStep | None = path_step(base, target, self._xi_prev, dt, lim)
            elif self.cfg.hold_brake and float(np.linalg.norm(self._xi_prev)) > _TWIST_ZERO_EPS:
                st = brake_step(base, self._xi_prev, dt, lim)
            else:
                st = None
            if st is not None:
                g_T_s = st.g_T_s
                xi = st.twist_b
                if not self.sp.space.contains(g_T_s[:3, 3]):
                    p = self.sp.space.project(g_T_s[:3, 3])
                    if p is None:
                        g_T_s, xi = None, np.zeros(6)
                    else:
                        g_T_s = g_T_s.copy()
                        g_T_s[:3, 3] = p
                        self._n["setpoints_projected"] += 1
        if g_T_s is None:
            self._xi_prev = np.zeros(6)
            self._g_T_cmd = None
        else:
            self._xi_prev = xi
            self._g_T_cmd = g_T_s
            self._n["setpoints"] += 1
        if hold:
            self._n["hold_steps"] += 1
        events = tuple(self._events)
        self._events.clear()
        grabber_events = tuple(self._grabber_events)
        self._grabber_events.clear()
        outcome, self._outcome = self._outcome, None
        c = self._catch
        return StrategyOutput(
            stamp_ns=now_ns,
            strategy=self.strategy,
            catch_phase=c.phase if (c is not None and self.strategy is Strategy.CATCH) else None,
            g_T_s=frozen_array(g_T_s),
            g_T_target=frozen_array(target),
            twist_b=frozen_array(xi),
            holding=hold,
            hold_reason=hold_reason,
            follow_distance_m=float(d_m),
            target_method=method,
            estimator_advice=e_adv,
            setpoint_advice=s_adv,
            events=events,
            catch_outcome=outcome,
            counters=StrategyCounters(**self._n),
            grabber_engaged=self.grabber_engaged,
            grabber_events=grabber_events,
            vision_delay_s=math.nan if self.vision_delay_s is None else self.vision_delay_s,
            lost_s=(math.nan if self._lost_since_ns is None
                    else (now_ns - self._lost_since_ns) * 1e-9),
        )

    def _base(self) -> np.ndarray:
        """Pose the path step starts from: the previous command unless it drifted away."""
        assert self._arm_T is not None
        if self.cfg.path_base == "commanded" and self._g_T_cmd is not None:
            dp, da = _pose_error(self._g_T_cmd, self._arm_T)
            # the measured flange lags a moving command by ~arm_lag_s |v| (impedance): that
            # gap is expected, re-anchoring on it would throw the progress away
            v_cmd = float(np.linalg.norm(self._xi_prev[3:]))
            w_cmd = float(np.linalg.norm(self._xi_prev[:3]))
            gap = (self.cfg.catch_resync_pos_m if self.strategy is Strategy.CATCH
                   else self.cfg.resync_pos_m)
            if (dp <= gap + self.cfg.arm_lag_s * v_cmd
                    and da <= self.cfg.resync_ang_rad + self.cfg.arm_lag_s * w_cmd):
                return self._g_T_cmd
        return self._arm_T

    # ================================================================== helpers
    @property
    def counters(self) -> StrategyCounters:
        return StrategyCounters(**self._n)

    def g_T_h_dock(self, g_T_m: np.ndarray) -> np.ndarray:
        """Docking flange pose (4, 4) for a marker pose (convenience for nodes/evaluation)."""
        return self.sp.dock(np.asarray(g_T_m, dtype=float)).g_T_h

    @staticmethod
    def flange_from_camera(g_T_c: np.ndarray, h_T_c: np.ndarray) -> np.ndarray:
        return g_T_c @ inv(h_T_c)
