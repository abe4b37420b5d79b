"""Frozen records crossing the strategy operator's API."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from duav.strategy.config import Strategy


def frozen_array(a: np.ndarray | None) -> np.ndarray | None:
    """A read-only float64 copy of ``a`` (None passes through)."""
    if a is None:
        return None
    out = np.array(a, dtype=float, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class Estimate:
    """One accepted estimate of the marker (internal record, arrays read-only).

    Attributes
    ----------
    stamp_ns : time the estimate is valid for [ns].
    g_T_m : (4, 4) marker pose in g.
    v_g : (3,) marker linear velocity in g [m/s].
    cov : (6, 6) pose covariance, tangent order (omega, v).
    reliable : estimator's own verdict.
    vision_age_s : time since the last vision measurement entered the estimate [s].
    sigma_pos_m : sqrt of the largest eigenvalue of the position block.
    sigma_ang_rad : sqrt of the largest eigenvalue of the rotation block.
    """

    stamp_ns: int
    g_T_m: np.ndarray
    v_g: np.ndarray
    cov: np.ndarray
    reliable: bool
    vision_age_s: float
    sigma_pos_m: float
    sigma_ang_rad: float


@dataclass(frozen=True)
class StrategyEvent:
    """A strategy transition; the node publishes it with its reason."""

    stamp_ns: int
    from_strategy: Strategy
    to_strategy: Strategy
    reason: str


@dataclass(frozen=True)
class CatchOutcome:
    """Result of one catch attempt, judged against the operator's own estimate.

    Attributes
    ----------
    success : the grabber closed, the predicted error at the grab (mean + grab_sigma_k
        sigma) inside ``grab_tol_m`` / ``grab_tol_rad``; False for every abort.
    reason : human-readable cause ("grabbed: ...", "aborted: ...", "timeout after 3.0 s").
    stamp_ns : time of the grab (or of the failure).
    duration_s : time from entering Catch to the grab / failure.
    pos_err_m : predicted flange origin to marker dock point at the grab time [m]
        (nan if unknown).
    ang_err_rad : angle between flange z and -marker z [rad] (nan if unknown).
    reference : "estimate" (latest fresh reliable estimate, predicted to the grab time) or
        "prediction" (the saved estimate predicted at constant velocity).
    g_T_h : (4, 4) measured flange pose at the grab / failure.
    g_T_m_ref : (4, 4) reference marker pose, or None.
    grabbed : the grabber closed (only then can truth judge the grab).
    sigma_pos_m, sigma_ang_rad : RMS of the predicted error (nan if not computed).
    """

    success: bool
    reason: str
    stamp_ns: int
    duration_s: float
    pos_err_m: float
    ang_err_rad: float
    reference: str
    g_T_h: np.ndarray
    g_T_m_ref: np.ndarray | None
    grabbed: bool = False
    sigma_pos_m: float = float("nan")
    sigma_ang_rad: float = float("nan")

    def summary(self) -> dict[str, object]:
        """The outcome as plain JSON values (strategy state, events, the launcher's summary)."""
        return {"success": bool(self.success), "reason": self.reason,
                "stamp_ns": int(self.stamp_ns), "duration_s": float(self.duration_s),
                "pos_err_m": float(self.pos_err_m), "ang_err_rad": float(self.ang_err_rad),
                "reference": self.reference, "grabbed": bool(self.grabbed),
                "sigma_pos_m": float(self.sigma_pos_m)}


@dataclass(frozen=True)
class StrategyCounters:
    """Monotonic counters since construction."""

    steps: int = 0
    estimates_received: int = 0
    estimates_used: int = 0
    estimates_invalid: int = 0  # NaN, wrong shape, not a rigid transform, bad covariance
    estimates_unreliable: int = 0
    estimates_out_of_order: int = 0
    estimates_stale_steps: int = 0  # steps during which the latest estimate was too old
    arm_states_received: int = 0
    arm_states_invalid: int = 0
    arm_stale_steps: int = 0
    hold_steps: int = 0
    setpoints: int = 0
    setpoints_projected: int = 0  # path step left the space and was projected back
    catch_estimates_ignored: int = 0
    transitions: int = 0
    requests_ok: int = 0
    requests_refused: int = 0
    config_updates_ok: int = 0
    config_updates_refused: int = 0
    catches_success: int = 0
    catches_failure: int = 0
    bad_clock_steps: int = 0
    releases: int = 0  # grabber opened (a held drone let go, or after a failed attempt)
    grabs_aborted: int = 0  # the trigger was reached but the predicted error was too large
    tracks_lost: int = 0  # a following strategy lost a usable pose
    prey_unsettled: int = 0  # Prey never settled on its target: back to Spot
    tracks_reacquired: int = 0  # ... and got it back before lost_timeout_s
    reacquire_steps: int = 0  # steps spent aiming/backing off/searching for a lost track
    spot_search_steps: int = 0
    resume_holds_given_up: int = 0  # a resumed Spot saw no usable estimate: to the Spot pose
    resume_backoff_steps: int = 0  # a resumed Spot looked at the coasting estimate


@dataclass(frozen=True)
class StrategyOutput:
    """Result of :meth:`duav.strategy.StrategyOperator.step`.

    Attributes
    ----------
    stamp_ns : the ``now_ns`` of the step.
    strategy : strategy after this step.
    catch_phase : None, "approach" or "retreat" (only in Catch).
    g_T_s : (4, 4) flange setpoint to send to the arm (the path generator's intermediate
        pose, always inside the reachable space), or None while holding.
    g_T_target : (4, 4) flange pose the path generator is heading to, or None.
    twist_b : (6,) commanded body twist (omega [rad/s], v [m/s]); zeros while holding.
    holding : True when no motion is commanded toward a target (g_T_s may still carry a
        braking ramp when ``hold_brake``).
    hold_reason : why it holds ("" when not holding).
    follow_distance_m : camera-marker distance of the current target (nan if none).
    target_method : how the target was made ("fixed", "search", "look_at", "dock", "spot",
        "catch", "retreat", "" when none).
    estimator_advice : strategy the estimator would allow next (its highest acceptable).
    setpoint_advice : strategy the setpoint generator would allow next.
    events : transitions made during this step (and user requests since the last step).
    catch_outcome : set on the step that finished a catch attempt, else None.
    counters : counters after this step.
    grabber_engaged : the grabber command after this step (True: magnet on).
    grabber_events : grabber changes since the last step: (stamp_ns, engaged, reason).
    """

    stamp_ns: int
    strategy: Strategy
    catch_phase: str | None
    g_T_s: np.ndarray | None
    g_T_target: np.ndarray | None
    twist_b: np.ndarray
    holding: bool
    hold_reason: str
    follow_distance_m: float
    target_method: str
    estimator_advice: Strategy
    setpoint_advice: Strategy
    events: tuple[StrategyEvent, ...]
    catch_outcome: CatchOutcome | None
    counters: StrategyCounters
    grabber_engaged: bool = True
    grabber_events: tuple[tuple[int, bool, str], ...] = ()
    #: camera delay measured from the estimates' vision ages (p90, s), nan until measured
    vision_delay_s: float = float("nan")
    #: how long the current track has been lost (s), nan while tracking
    lost_s: float = float("nan")
