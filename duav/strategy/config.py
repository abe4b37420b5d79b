"""Configuration of the strategy operator (thesis 2.2, 3.1.1).

Every parameter the thesis changed at runtime through the RQT reconfigure GUI (allowed
strategies, gains, follow distances, limits) lives in :class:`StrategyConfig`; the node's
params are validated against it and :meth:`duav.strategy.StrategyOperator.update_config`
validates partial updates against it.

Defaults follow the shared scene conventions: arm base ``g`` z up, LWR4+ shoulder at
z = 0.31 m with a ~0.78 m reach, camera 6 cm beside the grabber along the flange y axis.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from enum import StrEnum
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from duav.geometry import R_from_rpy, make_T
from duav.strategy.reachable import ReachableSpace

Vec3 = tuple[float, float, float]


class Strategy(StrEnum):
    """Set-point generator strategies (thesis 2.2.1), ordered from resting to docking."""

    IDLE = "idle"
    SPOT = "spot"
    WATCH = "watch"
    STALK = "stalk"
    PREY = "prey"
    CATCH = "catch"


#: The escalation chain: a strategy advances to the next *allowed* one in this order.
CHAIN: tuple[Strategy, ...] = (
    Strategy.SPOT,
    Strategy.WATCH,
    Strategy.STALK,
    Strategy.PREY,
    Strategy.CATCH,
)

FollowFrame = Literal["marker", "camera", "global"]


class Sphere(BaseModel):
    """A sphere of the reachable-space approximation (thesis fig. 3.4), in frame g."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    center_m: Vec3
    radius_m: float = Field(gt=0.0, le=5.0)


# Rotation of the default Spot / start pose: flange z along +x of g, flange x along -y of g,
# flange y along -z of g (so the camera image is upright when looking along +x).
_SPOT_RPY_RAD: Vec3 = (-math.pi / 2.0, 0.0, -math.pi / 2.0)


class StrategyConfig(BaseModel):
    """All parameters of :class:`duav.strategy.StrategyOperator`.

    Units are SI (m, s, rad) unless the name says otherwise.  The model is frozen; change it
    at runtime with ``StrategyOperator.update_config(partial_dict)``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    # --- strategies the user allows (thesis: "(dis)allow any state"); idle is always allowed
    allowed_strategies: tuple[Strategy, ...] = tuple(Strategy)
    #: where the machine goes after a successful catch (and after the last failed attempt)
    after_catch: Literal["idle", "spot"] = "idle"
    #: after a failed catch the arm retreats, then: "prey" tries again (Prey -> Catch, at
    #: most max_catch_attempts consecutive attempts), "idle"/"spot" give up at once
    after_failed_catch: Literal["prey", "idle", "spot"] = "prey"
    max_catch_attempts: int = Field(5, ge=1, le=100)
    #: after a successful catch and its retreat the machine holds the drone (Idle) for this
    #: long, then opens the grabber -- the drone flies off -- and goes on as ``after_catch``
    #: says ("spot": the next catch of a repeating mission).  None: hold the drone until the
    #: user's ``{"cmd": "release"}``; after_catch applies at the retreat's end
    release_after_s: float | None = Field(None, ge=0.0, le=3600.0)

    # --- follow distances (thesis 2.2.2) and the frame each strategy follows in
    d_stalk_m: float = Field(0.6, gt=0.05, le=3.0)
    d_prey_m: float = Field(0.3, gt=0.05, le=3.0)
    d_watch_max_m: float = Field(2.5, gt=0.1, le=10.0)
    d_search_step_m: float = Field(0.005, gt=1e-4, le=0.1)
    watch_frame: FollowFrame = "global"
    stalk_frame: FollowFrame = "global"
    prey_frame: FollowFrame = "marker"
    #: direction in g from the marker to the camera for the "global" follow frame
    d_global_dir: Vec3 = (-1.0, 0.0, 0.0)
    #: velocity feed-forward: follow the marker predicted ``1/K_p`` ahead (removes P lag)
    velocity_feedforward: bool = True

    # --- hand-camera transform h_T_c (camera beside the grabber)
    h_T_c_translation_m: Vec3 = (0.0, 0.06, 0.0)
    h_T_c_rpy_rad: Vec3 = (0.0, 0.0, 0.0)

    # --- Spot: the fixed pose from which the camera sees the scene (flange pose in g)
    spot_position_m: Vec3 = (0.40, 0.0, 0.60)
    spot_rpy_rad: Vec3 = _SPOT_RPY_RAD

    # --- reachable space (thesis fig. 3.4): union of spheres minus excluded spheres, floor
    reach_spheres: tuple[Sphere, ...] = (Sphere(center_m=(0.0, 0.0, 0.31), radius_m=0.78),)
    reach_exclude: tuple[Sphere, ...] = (Sphere(center_m=(0.0, 0.0, 0.31), radius_m=0.25),)
    reach_floor_z_m: float = Field(0.10, ge=-2.0, le=2.0)
    #: a strategy is *advised* only when its target is this far inside the space (hysteresis)
    reach_margin_m: float = Field(0.02, ge=0.0, le=0.2)

    # --- estimator advice (thesis 3.1.1 "State Estimator"): freshness and covariance
    #: the estimate of now (IMU-propagated by the fusion) may be this old [s]
    max_estimate_age_s: float = Field(0.25, gt=0.0, le=5.0)
    #: vision age limits follow the camera delay measured at run time (the vision age of
    #: each estimate that brought a new frame is the exposure -> fused delay; the limit is
    #: its p90 over the last ``vision_delay_window`` frames + the margin below).  Until
    #: ``vision_delay_min_frames`` frames were seen, or with ``vision_delay_adaptive``
    #: False, the limits are max_vision_age_s / catch_max_vision_age_s themselves
    vision_delay_adaptive: bool = True
    vision_delay_window: int = Field(90, ge=5, le=10000)
    vision_delay_min_frames: int = Field(5, ge=1, le=1000)
    vision_delay_max_s: float = Field(1.0, gt=0.0, le=10.0)
    max_vision_age_s: float = Field(3.0, gt=0.0, le=30.0)
    catch_max_vision_age_s: float = Field(0.3, gt=0.0, le=30.0)
    #: adaptive: Catch needs vision <= measured delay + this (3 frame periods at 30 Hz)
    catch_vision_age_margin_s: float = Field(0.1, gt=0.0, le=5.0)
    #: a lost track (pose unusable) is re-acquired for at most this long, then Spot
    lost_timeout_s: float = Field(3.0, ge=0.0, le=30.0)
    silent_timeout_s: float = Field(
        10.0, ge=0.0, le=120.0,
        description="no estimate at all (the estimator is silent, e.g. restarting): keep "
        "looking where the drone was (from where the marker fits the image, no search) this "
        "long before falling back to Spot")
    watch_sigma_pos_m: float = Field(0.25, gt=0.0)
    stalk_sigma_pos_m: float = Field(0.05, gt=0.0)
    prey_sigma_pos_m: float = Field(0.02, gt=0.0)
    catch_sigma_pos_m: float = Field(0.01, gt=0.0)
    watch_sigma_ang_rad: float = Field(math.pi, gt=0.0)
    stalk_sigma_ang_rad: float = Field(math.pi, gt=0.0)
    prey_sigma_ang_rad: float = Field(0.10, gt=0.0)
    catch_sigma_ang_rad: float = Field(0.05, gt=0.0)
    #: a strategy is left when sigma exceeds ``cov_hysteresis`` x its threshold
    cov_hysteresis: float = Field(2.0, ge=1.0, le=10.0)

    # --- re-acquisition of a lost track (Watch/Stalk/Prey with the pose unusable): aim at
    # the marker where it should be -- the latest estimate if it continues the last usable
    # one (the fusion's IMU-propagated estimate), else the last usable one propagated at
    # constant velocity (at most reacq_predict_max_s) -- back off until the whole marker
    # plus reacq_sigma_k x its position uncertainty fits reacq_fill of the half field of
    # view, then after reacq_backoff_s a bounded search (the look point stepped around a
    # circle, reacq_dwell_s per point) until lost_timeout_s
    reacquire: bool = True
    camera_half_fov_rad: float = Field(0.37, gt=0.05, lt=1.5,
                                       description="smaller half field of view (vertical)")
    marker_radius_m: float = Field(0.075, gt=0.0, le=1.0)
    reacq_fill: float = Field(0.7, gt=0.1, le=1.0)
    reacq_sigma_k: float = Field(2.0, ge=0.0, le=10.0)
    reacq_backoff_s: float = Field(1.0, ge=0.0, le=30.0)
    reacq_dwell_s: float = Field(0.3, gt=0.0, le=10.0)
    reacq_search_points: int = Field(6, ge=1, le=64)
    reacq_accel_mps2: float = Field(0.5, ge=0.0, le=50.0,
                                    description="unknown marker acceleration while lost")
    reacq_predict_max_s: float = Field(1.0, ge=0.0, le=30.0)
    reacq_gate_m: float = Field(0.05, ge=0.0, le=2.0)
    #: Spot without any usable estimate for spot_search_after_s: scan around the Spot pose
    #: (pitch/yaw offsets and a step back), spot_search_dwell_s each, cyclically
    spot_search_after_s: float = Field(5.0, gt=0.0, le=600.0)
    spot_search_dwell_s: float = Field(1.5, gt=0.0, le=60.0)
    spot_search_rpy_rad: tuple[Vec3, ...] = (
        (0.0, 0.0, 0.0), (0.25, 0.0, 0.0), (-0.25, 0.0, 0.0), (0.0, 0.3, 0.0),
        (0.0, -0.3, 0.0))
    spot_search_back_m: float = Field(0.08, ge=0.0, le=0.5)
    #: a restarted operator's Spot holds the measured pose (resume) this long without a
    #: usable estimate, then drives to the Spot pose (the old pose may not show the marker)
    resume_hold_s: float = Field(3.0, gt=0.0, le=600.0)
    #: meanwhile, a fresh estimate that is not usable (the fusion coasting on the IMU,
    #: flagged unreliable) with a position RMS up to this still says where the drone is:
    #: the resumed Spot backs off along the line of sight until the marker fits the image
    #: (the previous operator may have died with the camera too close to see the marker)
    resume_look_sigma_m: float = Field(0.10, ge=0.0, le=1.0)

    # --- dwell / hysteresis of the machine
    min_dwell_s: float = Field(0.5, ge=0.0, le=30.0)
    advance_hold_s: float = Field(0.3, ge=0.0, le=30.0)
    demote_hold_s: float = Field(0.2, ge=0.0, le=30.0)

    # --- Prey -> Catch: the arm must be settled on the Prey target, marker slow enough
    settle_pos_m: float = Field(0.02, gt=0.0, le=0.5)
    settle_ang_rad: float = Field(0.10, gt=0.0, le=math.pi)
    #: never stuck in Prey: not settled on its target this long -> Spot, approach again
    prey_settle_timeout_s: float = Field(10.0, gt=0.0, le=600.0)
    catch_max_marker_speed_mps: float = Field(0.3, ge=0.0, le=5.0)
    #: Prey -> Catch only if the constant-velocity prediction is expected to hold:
    #: 0.5 |a_est| T^2 <= catch_max_pred_error_m, T the time the aim relies on prediction
    #: alone (the whole approach for "saved", the part closer than catch_min_vision_dist_m
    #: for "tracked"); a_est is filtered from successive estimate velocities
    catch_max_pred_error_m: float = Field(0.004, gt=0.0, le=1.0)
    accel_filter_tau_s: float = Field(0.1, gt=0.0, le=5.0)

    # --- path generator (thesis 2.2.3): twist = K_p log(g_T_h^-1 g_T_s), limited
    k_p: float = Field(2.0, gt=0.0, le=100.0)
    v_max_mps: float = Field(0.3, gt=0.0, le=2.0)
    w_max_radps: float = Field(1.0, gt=0.0, le=5.0)
    a_max_mps2: float = Field(1.0, gt=0.0, le=20.0)
    alpha_max_radps2: float = Field(3.0, gt=0.0, le=50.0)
    #: "commanded": integrate from the previous setpoint (re-anchored to the measured pose
    #: when they differ by more than resync_*); "measured": thesis, from the measured pose
    path_base: Literal["commanded", "measured"] = "commanded"
    resync_pos_m: float = Field(0.05, gt=0.0, le=1.0)
    resync_ang_rad: float = Field(0.2, gt=0.0, le=math.pi)
    #: lag of the measured flange behind the command: the KRC's Cartesian impedance is a
    #: spring-damper, lagging a ramp by 2 zeta / omega_n (2000 N/m, zeta 0.7, ~4 kg effective
    #: mass: 1.4 / 22.4 rad/s = 0.063 s).  The catch aims this much further ahead, and the
    #: "commanded" base tolerates a gap of resync_pos_m + arm_lag_s |v| while moving at |v|
    arm_lag_s: float = Field(0.063, ge=0.0, le=0.5)
    dt_max_s: float = Field(0.05, gt=0.0, le=1.0)
    arm_state_max_age_s: float = Field(0.2, gt=0.0, le=5.0)
    #: brake to zero under the acceleration limit when holding (False: stop at once)
    hold_brake: bool = True

    # --- catch (thesis 2.2.1 "Catch"), beyond the thesis: aims at the predicted pose
    #: high gain: the last centimetres converge in ~1/k_p_catch instead of a long
    #: exponential tail (the braking curve and the limits still bound the motion)
    k_p_catch: float = Field(20.0, gt=0.0, le=100.0)
    #: the catch limits stay inside the FRI loop's limiter (1 m/s, 5 m/s^2, 2 rad/s,
    #: 10 rad/s^2, joints 1.9 rad/s by default; :meth:`limit_conflicts`): a path faster than
    #: the loop lets the flange follow runs ahead of it until re-anchored, a sawtooth
    v_max_catch_mps: float = Field(0.8, gt=0.0, le=2.0)
    w_max_catch_radps: float = Field(1.5, gt=0.0, le=5.0)
    a_max_catch_mps2: float = Field(4.0, gt=0.0, le=20.0)
    alpha_max_catch_radps2: float = Field(6.0, gt=0.0, le=50.0)
    #: in Catch the commanded path is re-anchored on the measured flange only beyond this
    #: gap (plus arm_lag_s |v|): measured on the real graph, the flange trails a catch path
    #: accelerating to 0.8 m/s by up to 10 cm (the impedance's lag, the loop's interpolation
    #: and the arm state's age); re-anchoring at resync_pos_m threw the pull away twice per
    #: approach (the flange slowed from 0.56 to 0.06 m/s), stretching the blind approach
    catch_resync_pos_m: float = Field(0.15, gt=0.0, le=1.0)
    #: "saved": thesis, the last reliable estimate is saved and predicted at constant
    #: velocity; "tracked": also re-seed from new reliable estimates within catch_gate_m
    catch_aim: Literal["saved", "tracked"] = "tracked"
    catch_gate_m: float = Field(0.05, gt=0.0, le=1.0)
    #: thesis: vision is unreliable closer than 20 cm.  If > 0, in "tracked" mode an estimate
    #: whose last vision measurement is from after the camera came this close is ignored
    #: (and the aim drifts on the constant-velocity prediction).  Default 0: the fused
    #: estimate of now is IMU-propagated when vision fails and the fusion gates vision
    #: outliers (chi2), so it stays within ~1 mm over the final 0.5 s of a catch; dropping
    #: close-range vision belongs to the fusion/vision side (see docs/strategy.md)
    catch_min_vision_dist_m: float = Field(0.0, ge=0.0, le=2.0)
    catch_max_horizon_s: float = Field(1.5, gt=0.0, le=10.0)
    #: honest grab decision: the grabber closes only when the measured flange is within
    #: grab_trigger_m of the predicted dock point AND the predicted error at the grab time
    #: (mean + k sigma, sigma the RMS of the error: the estimate's covariance propagated
    #: to the grab plus the arm's own tracking error) is inside the grabber's tolerance
    #: (thesis magnetic grabber: 1 cm, 5 deg); if that does not happen within
    #: grab_window_s of the first trigger the attempt is aborted (and retried)
    grab_trigger_m: float = Field(0.004, gt=0.0, le=0.1)
    grab_tol_m: float = Field(0.01, gt=0.0, le=0.1)
    grab_tol_rad: float = Field(math.radians(5.0), gt=0.0, le=math.pi)
    #: k = 2.5, beyond the 2 the rule asks: over the resilience matrix's seeds 501-505 (195
    #: grabs judged against truth, docs/reliability.md) the error's tail is heavier than a
    #: Gaussian's (truth beyond mean + 3 sigma in 2.1 % of the grabs: faults at the grab);
    #: at 2.5 two of the three false grabs near the edge would have been retried, and 4 of
    #: 195 good grabs (a retry each)
    grab_sigma_k: float = Field(2.5, ge=0.0, le=10.0)
    grab_window_s: float = Field(0.3, gt=0.0, le=10.0)
    #: time from the decision to the grabber holding (the flange and the marker are
    #: predicted to then)
    grab_latency_s: float = Field(0.0, ge=0.0, le=1.0)
    #: the arm's own tracking error at the grab (1 sigma per axis): the measured flange
    #: against where it is when the grabber closes (KRC impedance, state age)
    arm_sigma_m: float = Field(0.0005, ge=0.0, le=0.1)
    arm_sigma_rad: float = Field(0.002, ge=0.0, le=1.0)
    #: the marker's unmodelled acceleration [m/s^2] (1 sigma) while the estimate ages: the
    #: constant-velocity prediction of an estimate ``dt`` old is off by about 0.5 a dt^2,
    #: with a = max(this floor, the norm of the measured acceleration, its RMS over
    #: ``accel_rms_tau_s``: an oscillating drone's acceleration passes through zero, its RMS
    #: does not).  Fused estimates arrive at the IMU's rate (dt ~ 5 ms: 0.01 mm); a silent
    #: estimator (the IMU's simulator killed at the grab: 0.3 s, 45 mm) cannot make a grab
    #: look certain.  The floor is 30x the default drone's measured 0.03 m/s^2 RMS, and on a
    #: loaded machine it refuses grabs whose estimate reached the strategy 0.1 s late; 0.25
    #: was tried and not kept (docs/reliability.md, "The grab's acceleration floor")
    grab_accel_mps2: float = Field(1.0, ge=0.0, le=50.0)
    accel_rms_tau_s: float = Field(2.0, gt=0.0, le=60.0)
    dock_standoff_m: float = Field(0.0, ge=-0.1, le=0.2)
    catch_timeout_s: float = Field(3.0, gt=0.0, le=60.0)
    #: an aim outside the reachable space is followed at its edge this long, then abort
    catch_outside_s: float = Field(0.3, ge=0.0, le=10.0)
    retreat_distance_m: float = Field(0.15, ge=0.0, le=1.0)
    retreat_tol_m: float = Field(0.01, gt=0.0, le=0.2)
    retreat_timeout_s: float = Field(3.0, gt=0.0, le=60.0)

    @model_validator(mode="after")
    def _check(self) -> StrategyConfig:
        if self.d_prey_m >= self.d_stalk_m:
            raise ValueError(f"d_prey_m ({self.d_prey_m}) must be < d_stalk_m ({self.d_stalk_m})")
        if self.d_watch_max_m < self.d_stalk_m:
            raise ValueError("d_watch_max_m must be >= d_stalk_m")
        if not np.all(np.isfinite(self.d_global_dir)) or np.linalg.norm(self.d_global_dir) < 1e-6:
            raise ValueError("d_global_dir must be a finite non-zero vector")
        for name in ("h_T_c_translation_m", "h_T_c_rpy_rad", "spot_position_m", "spot_rpy_rad"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be finite")
        if self.grab_trigger_m > self.grab_tol_m:
            raise ValueError("grab_trigger_m must be <= grab_tol_m")
        if not self.reach_spheres:
            raise ValueError("reach_spheres must hold at least one sphere")
        space = ReachableSpace.from_config(self)
        if not space.contains(np.asarray(self.spot_position_m)):
            raise ValueError(
                f"spot_position_m {self.spot_position_m} is outside the reachable space")
        return self

    # ----- derived values -------------------------------------------------------------
    def h_T_c(self) -> np.ndarray:
        """Hand-camera transform (4, 4): camera pose in the flange frame."""
        return make_T(R_from_rpy(*self.h_T_c_rpy_rad), np.asarray(self.h_T_c_translation_m))

    def g_T_spot(self) -> np.ndarray:
        """Spot flange pose (4, 4) in g."""
        return make_T(R_from_rpy(*self.spot_rpy_rad), np.asarray(self.spot_position_m))

    def is_allowed(self, strategy: Strategy) -> bool:
        return strategy is Strategy.IDLE or strategy in self.allowed_strategies

    def sigma_limits(self, strategy: Strategy) -> tuple[float, float]:
        """(position [m], angle [rad]) 1-sigma thresholds to *enter* ``strategy``."""
        if strategy is Strategy.CATCH:
            return self.catch_sigma_pos_m, self.catch_sigma_ang_rad
        if strategy is Strategy.PREY:
            return self.prey_sigma_pos_m, self.prey_sigma_ang_rad
        if strategy is Strategy.STALK:
            return self.stalk_sigma_pos_m, self.stalk_sigma_ang_rad
        return self.watch_sigma_pos_m, self.watch_sigma_ang_rad

    def limit_conflicts(
        self, *, lin_vel_mps: float, lin_acc_mps2: float, ang_vel_radps: float,
        ang_acc_radps2: float, workspace_sphere: tuple[Vec3, float] | None = None,
        workspace_box: tuple[Vec3, Vec3] | None = None,
    ) -> list[str]:
        """What of this config the arm's command limiter (the FRI loop's) would not allow.

        A path limit above the limiter's makes the loop clip the path: the flange falls
        behind the command, which the path then re-anchors on (``resync_*``), a sawtooth.
        A reachable space beyond the limiter's workspace makes the strategy aim at poses
        the loop clamps: a dock pose that looks reachable is never reached.

        Parameters
        ----------
        lin_vel_mps, lin_acc_mps2, ang_vel_radps, ang_acc_radps2 : the limiter's limits.
        workspace_sphere : (centre (3,) [m], radius [m]) of a spherical workspace in g.
        workspace_box : (min corner (3,), max corner (3,)) [m] of a box workspace in g.

        Returns
        -------
        One line per conflict (field, value, the limiter's value); empty if none.
        """
        out = []
        for names, lim, what in (
                (("v_max_mps", "v_max_catch_mps"), lin_vel_mps, "linear velocity"),
                (("a_max_mps2", "a_max_catch_mps2"), lin_acc_mps2, "linear acceleration"),
                (("w_max_radps", "w_max_catch_radps"), ang_vel_radps, "angular velocity"),
                (("alpha_max_radps2", "alpha_max_catch_radps2"), ang_acc_radps2,
                 "angular acceleration")):
            for name in names:
                v = float(getattr(self, name))
                if v > lim:
                    out.append(f"field '{name}' = {v:g} exceeds the arm limiter's {what} "
                               f"{lim:g}: the loop would clip the path")
        for i, sp in enumerate(self.reach_spheres):
            c, r = np.asarray(sp.center_m, dtype=float), float(sp.radius_m)
            if workspace_sphere is not None:
                wc, wr = np.asarray(workspace_sphere[0], dtype=float), float(workspace_sphere[1])
                if float(np.linalg.norm(c - wc)) + r > wr + 1e-9:
                    out.append(f"field 'reach_spheres[{i}]' (centre {tuple(sp.center_m)}, "
                               f"radius {r:g} m) reaches beyond the arm limiter's workspace "
                               f"sphere (centre {tuple(workspace_sphere[0])}, radius {wr:g} m): "
                               "the loop would clamp poses the strategy thinks reachable")
            if workspace_box is not None:
                lo, hi = (np.asarray(b, dtype=float) for b in workspace_box)
                lo_s = np.maximum(c - r, [-np.inf, -np.inf, self.reach_floor_z_m])
                if np.any(lo_s < lo - 1e-9) or np.any(c + r > hi + 1e-9):
                    out.append(f"field 'reach_spheres[{i}]' (centre {tuple(sp.center_m)}, "
                               f"radius {r:g} m) reaches beyond the arm limiter's workspace "
                               f"box {tuple(workspace_box[0])}..{tuple(workspace_box[1])}")
        return out

    def follow_frame(self, strategy: Strategy) -> FollowFrame:
        if strategy is Strategy.PREY:
            return self.prey_frame
        if strategy is Strategy.STALK:
            return self.stalk_frame
        return self.watch_frame


def graph_limiter_conflicts(cfg: StrategyConfig, configs: Mapping[str, Any]) -> list[str]:
    """The strategy node's graph check: :meth:`StrategyConfig.limit_conflicts` against every
    arm limiter of the graph, i.e. every node whose validated params carry a ``limiter``
    with the fields of ``duav.fri.limiter.LimiterConfig`` (the FRI loop's).

    Returns one line per conflict, naming the limiter's node.
    """
    out = []
    for node_id, c in configs.items():
        lim = getattr(c, "limiter", None)
        if lim is None or not hasattr(lim, "max_lin_vel_m_s"):
            continue
        box = lim.workspace == "box"
        out += [f"{p} (node {node_id!r} params.limiter)" for p in cfg.limit_conflicts(
            lin_vel_mps=lim.max_lin_vel_m_s, lin_acc_mps2=lim.max_lin_acc_m_s2,
            ang_vel_radps=lim.max_ang_vel_rad_s, ang_acc_radps2=lim.max_ang_acc_rad_s2,
            workspace_sphere=None if box else (lim.sphere_center_m, lim.sphere_radius_m),
            workspace_box=(lim.box_min_m, lim.box_max_m) if box else None)]
    return out


#: the strategy node's own fields (not the operator's): see :class:`StrategyNodeConfig`
NODE_FIELDS = {"rate_hz", "auto_start", "state_period_s", "clock"}


class StrategyNodeConfig(StrategyConfig):
    """The strategy node's parameters: the operator's and how the node runs it."""

    rate_hz: float = Field(default=100.0, gt=0, le=1000)
    auto_start: bool = Field(default=True, description="leave Idle for Spot at start")
    state_period_s: float = Field(default=0.5, gt=0, le=60)
    clock: Literal["wall", "data"] = Field(
        default="wall", description="data: now = the inputs' stamps (open loop on a replay)")
