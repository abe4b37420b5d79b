"""Strategy machine (thesis 2.2.1, 3.1.1): every transition and every refusal, driven by
scripted estimate streams in a closed loop where the arm follows the setpoints perfectly."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from duav.strategy import Strategy, StrategyConfig, StrategyOperator, StrategyOutput
from duav.strategy.closed_loop import marker_pose

T0 = 1_000_000_000_000
DT_NS = 10_000_000  # 100 Hz
COV_GOOD = np.diag([0.01**2] * 3 + [0.001**2] * 3)  # fused estimate: ~1 mm
COV_LOST = np.diag([0.05**2] * 3 + [0.12**2] * 3)  # a long IMU coast: 0.21 m RMS

FAR = np.array([1.6, 0.0, 0.55])  # Stalk pose out of reach: Watch
MID = np.array([0.95, 0.0, 0.55])  # Stalk and Prey reachable, dock not (default scene)
NEAR = np.array([0.70, 0.0, 0.50])  # dockable


@dataclass
class Est:
    p: np.ndarray
    v: np.ndarray | None = None
    cov: np.ndarray | None = None
    reliable: bool = True
    vision_age_s: float = 0.05
    nan: bool = False
    send: bool = True


class Driver:
    """Feeds arm state + an estimate each 10 ms tick, steps, moves the arm to g_T_s."""

    def __init__(self, op: StrategyOperator | None = None, **cfg: object) -> None:
        self.op = op or StrategyOperator(StrategyConfig(**cfg))
        self.g_T_h = self.op.cfg.g_T_spot()
        self.now = T0
        self.outs: list[StrategyOutput] = []

    def run(self, seconds: float, est: Callable[[float], Est] | Est,
            until: Callable[[StrategyOutput], bool] | None = None) -> StrategyOutput:
        out = None
        for k in range(int(round(seconds * 100))):
            self.now += DT_NS
            e = est(k * 0.01) if callable(est) else est
            self.op.on_arm_state(self.now, self.g_T_h)
            if e.send:
                T = marker_pose(e.p)
                if e.nan:
                    T[0, 3] = np.nan
                self.op.on_estimate(self.now, T, np.zeros(3) if e.v is None else e.v,
                                    COV_GOOD if e.cov is None else e.cov, e.reliable,
                                    e.vision_age_s)
            out = self.op.step(self.now)
            self.outs.append(out)
            if out.g_T_s is not None:
                self.g_T_h = np.array(out.g_T_s)
            if until is not None and until(out):
                break
        assert out is not None
        return out

    def transitions(self) -> list[tuple[str, str]]:
        return [(e.from_strategy.value, e.to_strategy.value) for o in self.outs for e in o.events]

    def reasons(self) -> list[str]:
        return [e.reason for o in self.outs for e in o.events]

    def start(self) -> None:
        ok, why = self.op.request({"cmd": "start"}, self.now)
        assert ok, why


def at(s: Strategy) -> Callable[[StrategyOutput], bool]:
    return lambda o: o.strategy is s


def test_starts_idle_holds_and_only_user_start_leaves_idle() -> None:
    d = Driver()
    out = d.run(2.0, Est(MID))
    assert out.strategy is Strategy.IDLE and out.holding and out.g_T_s is None
    assert d.transitions() == []
    d.start()
    out = d.run(0.01, Est(MID))
    assert d.transitions() == [("idle", "spot")]
    assert d.reasons() == ["user start"]


def test_full_chain_spot_watch_stalk_prey_catch_retreat_idle() -> None:
    d = Driver()
    d.start()
    d.run(5.0, Est(FAR), until=at(Strategy.WATCH))
    out = d.run(3.0, Est(FAR))
    assert out.strategy is Strategy.WATCH  # too far for d_stalk: Watch follows farther away
    assert out.follow_distance_m > d.op.cfg.d_stalk_m + 0.1
    assert d.op.sp.space.contains(out.g_T_target[:3, 3], d.op.cfg.reach_margin_m)
    d.run(8.0, Est(MID), until=at(Strategy.PREY))
    out = d.run(3.0, Est(MID))
    assert out.strategy is Strategy.PREY  # dock pose not reachable at MID: stays in Prey
    out = d.run(10.0, Est(NEAR), until=lambda o: o.catch_outcome is not None)
    assert out.catch_outcome is not None and out.catch_outcome.success, out.catch_outcome
    assert out.strategy is Strategy.CATCH and out.catch_phase == "retreat"
    d.run(5.0, Est(NEAR), until=at(Strategy.IDLE))
    assert d.transitions() == [("idle", "spot"), ("spot", "watch"), ("watch", "stalk"),
                               ("stalk", "prey"), ("prey", "catch"), ("catch", "idle")]
    assert "retreat complete" in d.reasons()[-1] and "success" in d.reasons()[-1]
    # the retreat moved the flange back along -z of the flange by retreat_distance_m
    grab = out.catch_outcome.g_T_h
    back = np.linalg.norm(d.g_T_h[:3, 3] - grab[:3, 3])
    assert back == pytest.approx(d.op.cfg.retreat_distance_m, abs=d.op.cfg.retreat_tol_m)


def test_after_catch_spot_is_configurable() -> None:
    d = Driver(after_catch="spot")
    d.start()
    d.run(20.0, Est(NEAR), until=lambda o: o.catch_outcome is not None)
    d.run(5.0, Est(NEAR), until=lambda o: o.strategy is not Strategy.CATCH)
    assert d.transitions()[-1] == ("catch", "spot")


def test_prey_waits_at_the_edge_for_a_target_out_of_reach_stalk_demotes() -> None:
    """Issue 11: a Prey target outside the reachable space is followed to its edge and
    waited for (no Prey <-> Stalk flapping); when it comes back the catch follows."""
    d = Driver()
    d.start()
    d.run(8.0, Est(MID), until=at(Strategy.PREY))
    n0 = len(d.outs)
    d.run(3.0, Est(np.array([1.25, 0.0, 0.55])))
    outs = d.outs[n0:]
    assert all(o.strategy is Strategy.PREY for o in outs), d.transitions()[-3:]
    space = d.op.sp.space
    edge = [o for o in outs[-100:] if o.target_method == "edge"]
    assert len(edge) == 100  # followed at the edge ...
    for o in edge:  # ... always inside the space, camera still looking at the marker
        assert space.contains(o.g_T_target[:3, 3])
        g_T_c = o.g_T_target @ d.op.sp.h_T_c
        to_m = np.array([1.25, 0.0, 0.55]) - g_T_c[:3, 3]
        assert float(g_T_c[:3, 2] @ to_m) / np.linalg.norm(to_m) > 0.999
    out = d.run(10.0, Est(NEAR), until=lambda o: o.catch_outcome is not None)
    assert out.catch_outcome is not None and out.catch_outcome.success
    assert ("prey", "stalk") not in d.transitions()
    # Stalk still steps back to Watch when its target leaves the space
    d2 = Driver()
    d2.start()
    d2.run(8.0, Est(MID), until=at(Strategy.STALK))
    d2.op.request({"cmd": "disallow", "strategy": "prey"})
    d2.run(3.0, Est(FAR), until=at(Strategy.WATCH))
    assert d2.transitions()[-1] == ("stalk", "watch")
    assert "stalk target outside the reachable space" in d2.reasons()[-1]


def test_lost_pose_reacquires_then_goes_to_spot_after_the_timeout() -> None:
    """The estimator says the track is lost: re-acquire for lost_timeout_s, then Spot."""
    d = Driver()
    d.start()
    d.run(8.0, Est(MID), until=at(Strategy.STALK))
    n0 = len(d.outs)
    out = d.run(5.0, Est(MID, reliable=False), until=at(Strategy.SPOT))
    assert d.transitions()[-1] == ("stalk", "spot")
    assert "pose lost" in d.reasons()[-1]
    lost_for = (len(d.outs) - n0) * 0.01
    cfg = d.op.cfg
    assert cfg.lost_timeout_s - 0.02 <= lost_for <= cfg.lost_timeout_s + 0.05
    # while lost it re-acquired: aimed at where the marker should be, then a bounded
    # search around it; every target inside the space
    lost = d.outs[n0:-1]
    methods = [o.target_method for o in lost]
    assert "reacquire_aim" in methods and "reacquire_search" in methods
    space = d.op.sp.space
    views = set()
    for o in lost:
        if o.target_method.startswith("reacquire"):
            assert space.contains(o.g_T_target[:3, 3])
            views.add(tuple(np.round((o.g_T_target @ d.op.sp.h_T_c)[:3, 2], 3)))
    assert len(views) >= 4  # the search looked in several directions
    assert out.counters.estimates_unreliable > 0 and out.counters.tracks_lost == 1


def test_silent_estimator_looks_for_the_silent_timeout_then_spot() -> None:
    """No estimate at all (the estimator restarting) is not a lost drone: the arm keeps
    looking where the drone was for silent_timeout_s (not lost_timeout_s), then Spot."""
    d = Driver(silent_timeout_s=3.0)
    d.start()
    d.run(8.0, Est(MID), until=at(Strategy.STALK))
    n0 = len(d.outs)
    out = d.run(8.0, Est(MID, send=False), until=at(Strategy.SPOT))
    assert d.transitions()[-1] == ("stalk", "spot")
    assert "pose lost" in d.reasons()[-1]
    lost_for = (len(d.outs) - n0) * 0.01
    cfg = d.op.cfg
    assert cfg.silent_timeout_s + cfg.max_estimate_age_s - 0.02 <= lost_for
    assert lost_for <= cfg.silent_timeout_s + cfg.max_estimate_age_s + 0.05
    silent = d.outs[n0 + 30:-2]  # past max_estimate_age_s, before Spot
    assert silent and all(o.target_method == "reacquire_aim" for o in silent), {
        o.target_method for o in silent}
    assert out.counters.estimates_stale_steps > 0


def test_silent_estimator_in_prey_backs_off_until_the_marker_fits() -> None:
    """The real graph (kill-fusion-prey): the fusion was killed in Prey, the strategy held
    the arm 0.25 m from a drifting drone, the marker was soon cut off and vision failed for
    the whole silent_timeout_s -- the restarted fusion had no pose to start from.  Silent,
    the arm backs off along the line of sight to where the marker and its uncertainty fit
    the image, still aimed at where the drone was, and never searches."""
    d = Driver()
    d.start()
    d.run(12.0, Est(MID), until=at(Strategy.PREY))
    d.run(2.0, Est(MID))
    cfg = d.op.cfg

    def cam() -> np.ndarray:
        return (d.g_T_h @ d.op.sp.h_T_c)

    d0 = float(np.linalg.norm(cam()[:3, 3] - MID))
    assert d0 == pytest.approx(cfg.d_prey_m, abs=0.03)
    n0 = len(d.outs)
    d.run(4.0, Est(MID, send=False))
    assert d.op.strategy is Strategy.PREY  # silent_timeout_s not over: no Spot
    methods = {o.target_method for o in d.outs[n0:]}
    assert "reacquire_search" not in methods and "reacquire_aim" in methods, methods
    T = cam()
    assert float(np.linalg.norm(T[:3, 3] - MID)) >= d0 + 0.1  # backed off
    to_m = (MID - T[:3, 3]) / np.linalg.norm(MID - T[:3, 3])
    assert float(to_m @ T[:3, 2]) > np.cos(np.radians(3.0))  # still looking at it
    d.run(4.0, Est(MID), until=at(Strategy.PREY))  # the restarted estimator: back to Prey
    assert d.op.strategy is Strategy.PREY


def test_estimator_back_within_the_silent_timeout_resumes_the_chain() -> None:
    """A restarted estimator that first reports unreliable (initialising) and then a
    reliable track within silent_timeout_s: no Spot, the chain resumes from the hold."""
    d = Driver(silent_timeout_s=5.0)
    d.start()
    d.run(8.0, Est(MID), until=at(Strategy.STALK))
    d.run(2.0, Est(MID, send=False))
    d.run(1.5, Est(MID, reliable=False))  # initialising: longer than lost_timeout_s
    d.run(3.0, Est(MID))
    assert "spot" not in [to for _frm, to in d.transitions()[-3:]]
    assert d.op.strategy in (Strategy.STALK, Strategy.PREY, Strategy.CATCH)


def test_resumed_operator_holds_the_measured_pose_in_spot() -> None:
    """A restarted strategy node resumes: Spot holds the arm where it is (not the spot
    pose), and a reliable estimate advances the chain from there."""
    d = Driver()
    d.g_T_h = d.op.cfg.g_T_spot()
    d.g_T_h[:3, 3] += (0.10, 0.0, -0.05)  # where the previous operator left the arm
    g_T_h0 = d.g_T_h.copy()
    ok, why = d.op.resume(d.now)
    assert ok and "resumed" in why
    d.run(0.3, Est(MID, send=False))
    assert d.op.strategy is Strategy.SPOT
    spot = d.op.cfg.g_T_spot()
    assert np.linalg.norm(d.g_T_h[:3, 3] - g_T_h0[:3, 3]) < 1e-3
    assert np.linalg.norm(spot[:3, 3] - g_T_h0[:3, 3]) > 0.05  # a real difference
    d.run(8.0, Est(MID), until=at(Strategy.WATCH))
    assert d.op.strategy is Strategy.WATCH


def test_resumed_spot_without_a_usable_estimate_drives_to_the_spot_pose() -> None:
    """The previous operator died mid-motion where the marker is cut off (the real graph:
    vision reported dot_count for 45 s there and the arm held on): after resume_hold_s
    without a usable estimate the resumed Spot gives the measured pose up for the Spot
    pose, from which the marker is in view, and the chain starts again."""
    d = Driver(resume_hold_s=2.0)
    d.g_T_h = d.op.cfg.g_T_spot()
    d.g_T_h[:3, 3] += (0.10, 0.0, -0.05)
    g_T_h0 = d.g_T_h.copy()
    d.op.resume(d.now)
    # an estimate, but never usable, and too uncertain to look at (a long coast)
    lost = Est(MID, reliable=False, cov=COV_LOST)
    d.run(1.8, lost)
    assert np.linalg.norm(d.g_T_h[:3, 3] - g_T_h0[:3, 3]) < 1e-3  # still holding
    assert d.op.counters.resume_holds_given_up == 0
    assert d.op.counters.resume_backoff_steps == 0
    d.run(4.0, lost)
    assert d.op.counters.resume_holds_given_up == 1
    spot = d.op.cfg.g_T_spot()
    assert np.linalg.norm(d.g_T_h[:3, 3] - spot[:3, 3]) < 1e-3  # at the Spot pose
    assert d.op.strategy is Strategy.SPOT
    d.run(8.0, Est(MID), until=at(Strategy.WATCH))
    assert d.op.strategy is Strategy.WATCH


def test_resumed_spot_too_close_to_see_backs_off_along_the_coasting_estimate() -> None:
    """The real graph (kill-strategy-prey): the strategy died in Prey while the drone was
    still arriving, the camera ended 0.15 m from the marker, vision refused it (too close,
    then cut off) and the resumed Spot held there for resume_hold_s.  The fusion's coasting
    estimate (unreliable, ~1 cm) still says where the drone is: the resumed Spot backs off
    along the line of sight until the marker fits the image, and the chain resumes."""
    d = Driver()
    cfg = d.op.cfg
    near = d.op.sp.follow(marker_pose(MID), 0.15, cfg.prey_frame, d.g_T_h)
    d.g_T_h = np.array(near.g_T_h)

    def cam_dist() -> float:
        return float(np.linalg.norm((d.g_T_h @ d.op.sp.h_T_c)[:3, 3] - MID))

    assert cam_dist() == pytest.approx(0.15, abs=0.01)
    d.op.resume(d.now)
    coast = Est(MID, reliable=False, cov=np.diag([0.01**2] * 3 + [0.006**2] * 3))
    d.run(2.0, coast)
    assert d.op.counters.resume_backoff_steps > 0
    assert d.op.counters.resume_holds_given_up == 0
    assert cam_dist() >= max(cfg.d_prey_m, 0.2) - 0.01  # the marker is in view again
    assert d.op.strategy is Strategy.SPOT
    d.run(3.0, Est(MID), until=at(Strategy.WATCH))
    assert d.op.strategy is Strategy.WATCH


def test_resumed_while_holding_a_caught_drone_keeps_the_grabber_closed_until_the_release(
        ) -> None:
    """The real graph (kill-strategy-catch, seed 506): the strategy died right after its
    grab; the restarted one started with the grabber open and the simulated magnet dropped
    the drone.  Resumed with the previous operator's hold, the grabber stays engaged (no
    grabber event), the machine holds in Idle until the saved end of the hold, then
    releases and goes on as after any catch (Spot)."""
    d = Driver(release_after_s=2.0, after_catch="spot")
    until = d.now + int(1.5e9)
    ok, why = d.op.resume(d.now, holding=True, hold_until_ns=until)
    assert ok and "holding the drone caught before the restart" in why, why
    assert "catch success" in why  # the launcher's cycle count ends a cycle on it
    assert d.op.grabber_engaged and d.op.strategy is Strategy.IDLE
    d.run(1.4, Est(MID))
    assert d.op.grabber_engaged and d.op.strategy is Strategy.IDLE
    assert not any(o.grabber_events for o in d.outs)
    d.run(0.3, Est(MID))
    released = [(t, e) for o in d.outs for t, e, _ in o.grabber_events]
    assert len(released) == 1 and released[0][1] is False
    assert until <= released[0][0] <= until + int(0.02e9)
    assert d.op.strategy is Strategy.SPOT
    # without a saved end of the hold: release_after_s from the resume
    d2 = Driver(release_after_s=2.0)
    d2.op.resume(d2.now, holding=True)
    assert d2.op.hold_until_ns == d2.now + int(2e9)


def test_resume_file_round_trip_and_refusals(tmp_path) -> None:
    """What the node keeps for a restart: written atomically, read as a boundary (a bad
    file resumes with the grabber open and names the file, the field and the value)."""
    from duav.strategy.resume_file import HeldState, ResumeFile, start_operator

    f = ResumeFile(tmp_path / "s.json")
    assert f.load() == (None, f"{f.path}: no resume file")
    st = HeldState(True, 123_000_000_000, {"success": True, "stamp_ns": 5})
    f.save(st)
    assert f.load() == (st, "ok")
    assert not list(tmp_path.glob("*.tmp"))
    op = StrategyOperator(StrategyConfig(release_after_s=2.0))
    ok, why, held = start_operator(op, 1, 100_000_000_000, f)
    assert ok and held == st and op.grabber_engaged and op.hold_until_ns == 123_000_000_000
    # a first start ignores the file (it belongs to a run that ended)
    op = StrategyOperator(StrategyConfig())
    ok, why, held = start_operator(op, 0, 100_000_000_000, f)
    assert ok and held is None and not op.grabber_engaged and op.strategy is Strategy.SPOT
    for text, field in (('{"engaged": "yes"}', "'engaged' = 'yes'"),
                        ('{"engaged": true, "hold_until_ns": 1.5}', "'hold_until_ns' = 1.5"),
                        ('{"engaged": true, "catch": [1]}', "'catch' = [1]"),
                        ("[1, 2]", "not a JSON object"), ("{", "unreadable")):
        f.path.write_text(text)
        held, why = f.load()
        assert held is None and field in why and str(f.path) in why, why
        op = StrategyOperator(StrategyConfig())
        ok, why, _ = start_operator(op, 2, 100_000_000_000, f)
        assert ok and not op.grabber_engaged and op.strategy is Strategy.SPOT
        assert "grabber open" in why, why
    f.remove()
    f.remove()  # twice: no error
    assert ResumeFile.for_node("duav", "strategy", 42).path.name == (
        "duav-strategy-duav-strategy-42.json")


@pytest.mark.parametrize("bad", ["unreliable", "nan", "stale_vision"])
def test_bad_estimates_never_move_the_arm_and_lead_to_spot(bad: str) -> None:
    d = Driver()
    d.start()
    d.run(8.0, Est(MID), until=at(Strategy.STALK))
    s0 = d.run(3.0, Est(MID)).strategy  # settle (in Stalk or Prey)
    g_T_h0 = d.g_T_h.copy()
    bad_est = {"unreliable": Est(MID + 0.2, reliable=False),
               "nan": Est(MID + 0.2, nan=True),
               "stale_vision": Est(MID + 0.2, vision_age_s=10.0)}[bad]
    n0 = len(d.outs)
    d.run(0.5, bad_est)
    # no motion toward the (moved) bad estimate: it does not continue the last usable one,
    # so the re-acquisition aims where the last usable one says the marker is (at most
    # backing off so that the whole marker fits the image)
    for o in d.outs[n0:]:
        assert o.g_T_target is None or o.target_method == "reacquire_aim"
        if o.g_T_target is not None:
            g_T_c = o.g_T_target @ d.op.sp.h_T_c
            to_m = MID - g_T_c[:3, 3]
            assert float(g_T_c[:3, 2] @ to_m) / np.linalg.norm(to_m) > 0.9998
    h_T_c = d.op.sp.h_T_c
    cam0, cam1 = (g_T_h0 @ h_T_c)[:3, 3], (d.g_T_h @ h_T_c)[:3, 3]
    assert np.linalg.norm(cam1 - (MID + 0.2)) >= np.linalg.norm(cam0 - (MID + 0.2)) - 1e-3
    assert np.linalg.norm(cam1 - MID) >= np.linalg.norm(cam0 - MID) - 1e-3
    d.run(3.0, bad_est, until=at(Strategy.SPOT))
    assert d.transitions()[-1] == (s0.value, "spot")
    c = d.outs[-1].counters
    if bad == "unreliable":
        assert c.estimates_unreliable >= 50
    elif bad == "nan":
        assert c.estimates_invalid >= 50


def test_brain_rule_unreliable_estimator_blocks_every_advance() -> None:
    d = Driver()
    d.start()
    d.run(5.0, Est(MID, reliable=False))
    assert d.transitions() == [("idle", "spot")]
    assert d.outs[-1].strategy is Strategy.SPOT


def test_brain_rule_covariance_too_large_for_the_next_strategy_blocks_it() -> None:
    cfg = StrategyConfig()
    # small enough for watch, too large for stalk
    cov = np.diag([0.01**2] * 3 + [(0.5 * (cfg.watch_sigma_pos_m + cfg.stalk_sigma_pos_m))**2] * 3)
    d = Driver()
    d.start()
    out = d.run(6.0, Est(MID, cov=cov))
    assert out.strategy is Strategy.WATCH
    assert out.estimator_advice is Strategy.WATCH and out.setpoint_advice is Strategy.PREY
    # covariance improves: the estimator now agrees, the machine advances
    d.run(6.0, Est(MID), until=at(Strategy.PREY))
    assert d.transitions()[-2:] == [("watch", "stalk"), ("stalk", "prey")]


def test_brain_rule_unreachable_target_blocks_the_advance() -> None:
    d = Driver()
    d.start()
    out = d.run(8.0, Est(FAR))
    assert out.strategy is Strategy.WATCH
    assert out.estimator_advice is Strategy.CATCH or out.estimator_advice is Strategy.PREY
    assert out.setpoint_advice is Strategy.WATCH


def _boundary_flips(freq_hz: float, **cfg: object) -> int:
    d = Driver(**cfg)
    d.start()
    d.run(8.0, Est(MID), until=at(Strategy.STALK))
    d.op.request({"cmd": "disallow", "strategy": "prey"}, d.now)
    # the marker jumps across the Stalk reachability boundary (x = 1.3) at freq_hz
    n0 = len(d.transitions())
    d.run(6.0, lambda t: Est(np.array(
        [1.3 + 0.03 * np.sign(np.sin(2 * np.pi * freq_hz * t)), 0.0, 0.55])))
    return len(d.transitions()) - n0


def test_dwell_and_hysteresis_no_chatter_at_the_reach_boundary() -> None:
    no_dwell = {"min_dwell_s": 0.0, "advance_hold_s": 0.0, "demote_hold_s": 0.0}
    # without dwell the machine follows every 5 Hz jump (the test can fail) ...
    assert _boundary_flips(5.0, **no_dwell) >= 50
    # ... with the default dwell / hold times it does not move at all
    assert _boundary_flips(5.0) == 0
    # a slow 1 Hz swing is followed (2 transitions per period), never faster
    assert _boundary_flips(1.0) <= 12


def test_forced_idle_from_any_strategy() -> None:
    for target in (Strategy.SPOT, Strategy.WATCH, Strategy.STALK, Strategy.PREY):
        d = Driver()
        d.start()
        d.run(10.0, Est(FAR if target is Strategy.WATCH else MID), until=at(target))
        ok, why = d.op.request({"cmd": "idle"}, d.now)
        assert ok, why
        out = d.run(0.01, Est(MID))
        assert out.strategy is Strategy.IDLE
        assert d.transitions()[-1] == (target.value, "idle")
        assert d.reasons()[-1] == "forced idle by user"
        out = d.run(2.0, Est(MID))
        assert out.strategy is Strategy.IDLE and out.g_T_target is None


def test_forced_idle_during_catch_reports_an_aborted_catch() -> None:
    d = Driver()
    d.start()
    d.run(20.0, Est(NEAR), until=at(Strategy.CATCH))
    d.op.request({"cmd": "idle"}, d.now)
    out = d.run(0.01, Est(NEAR))
    assert out.strategy is Strategy.IDLE
    assert out.catch_outcome is not None and not out.catch_outcome.success
    assert "aborted" in out.catch_outcome.reason


def test_disallowed_strategy_is_skipped_or_blocks() -> None:
    d = Driver()
    ok, why = d.op.request({"cmd": "disallow", "strategy": "stalk"})
    assert ok, why
    d.start()
    d.run(8.0, Est(MID), until=at(Strategy.PREY))
    assert ("watch", "prey") in d.transitions()
    assert Strategy.STALK not in [o.strategy for o in d.outs]
    d2 = Driver()
    d2.op.request({"cmd": "disallow", "strategy": "catch"})
    d2.start()
    out = d2.run(10.0, Est(NEAR))
    assert out.strategy is Strategy.PREY and out.setpoint_advice is Strategy.CATCH


def test_disallowing_the_current_strategy_steps_down_and_allow_restores() -> None:
    d = Driver()
    d.start()
    d.run(8.0, Est(MID), until=at(Strategy.PREY))
    ok, _ = d.op.request({"cmd": "disallow", "strategy": "prey"}, d.now)
    assert ok
    d.run(0.01, Est(MID))
    assert d.transitions()[-1] == ("prey", "stalk")
    assert d.reasons()[-1] == "prey disallowed by user"
    assert d.op.request({"cmd": "allow", "strategy": "prey"}, d.now)[0]
    d.run(3.0, Est(MID), until=at(Strategy.PREY))
    assert d.transitions()[-1] == ("stalk", "prey")


@pytest.mark.parametrize(("cmd", "fragment"), [
    ({"cmd": "disallow", "strategy": "idle"}, "idle cannot be disallowed"),
    ({"cmd": "allow", "strategy": "pounce"}, "unknown strategy"),
    ({"cmd": "jump"}, "unknown cmd"),
    ({"cmd": "idle", "now": 1}, "takes exactly"),
    ({"strategy": "spot"}, "must be a dict with a string 'cmd'"),
    ({"cmd": "config", "params": {"d_stalk_m": -1.0}}, "d_stalk_m"),
    ({"cmd": "config", "params": {"warp": 9}}, "warp"),
])
def test_refused_requests_return_a_reason_and_change_nothing(cmd: dict, fragment: str) -> None:
    op = StrategyOperator()
    before = op.cfg
    ok, why = op.request(cmd)
    assert not ok and fragment in why
    assert op.cfg == before
    assert op.counters.requests_refused == 1


def test_start_is_refused_when_not_idle_or_spot_disallowed() -> None:
    op = StrategyOperator()
    assert op.request({"cmd": "start"}) == (True, "started: spot")
    ok, why = op.request({"cmd": "start"})
    assert not ok and "not idle" in why
    op2 = StrategyOperator()
    assert op2.request({"cmd": "disallow", "strategy": "spot"})[0]
    ok, why = op2.request({"cmd": "start"})
    assert not ok and "spot is disallowed" in why


def test_runtime_parameter_change_moves_the_follow_distance() -> None:
    d = Driver()
    d.start()
    d.run(8.0, Est(MID), until=at(Strategy.STALK))
    ok, why = d.op.request({"cmd": "disallow", "strategy": "prey"}, d.now)
    assert ok, why
    ok, why = d.op.update_config({"d_stalk_m": 0.5, "k_p": 3.0})
    assert ok, why
    d.run(4.0, Est(MID))
    g_T_c = d.g_T_h @ d.op.cfg.h_T_c()
    assert np.linalg.norm(g_T_c[:3, 3] - MID) == pytest.approx(0.5, abs=2e-3)


def test_bad_clock_and_missing_arm_state_hold() -> None:
    op = StrategyOperator()
    op.request({"cmd": "start"})
    out = op.step(T0)
    assert out.g_T_s is None and out.hold_reason == "no fresh arm state"
    op.on_arm_state(T0, StrategyConfig().g_T_spot())
    op.step(T0 + DT_NS)
    out = op.step(T0 + DT_NS)  # not increasing
    assert out.g_T_s is None and out.counters.bad_clock_steps == 1
    ok, why = op.on_arm_state(T0 + 2 * DT_NS, np.full((4, 4), np.nan))
    assert not ok and op.counters.arm_states_invalid == 1


@pytest.mark.parametrize(("kw", "fragment"), [
    ({"g_T_m": np.eye(3)}, "shapes"),
    ({"v_g": np.zeros(4)}, "shapes"),
    ({"cov": np.full((6, 6), np.nan)}, "non-finite"),
    ({"g_T_m": np.diag([2.0, 1.0, 1.0, 1.0])}, "rigid"),
    ({"cov": -np.eye(6)}, "positive semi-definite"),
    ({"cov": np.triu(np.ones((6, 6)))}, "symmetric"),
    ({"vision_age_s": float("nan")}, "non-finite"),
    ({"g_T_m": "garbage"}, "not numeric"),
])
def test_invalid_estimates_are_refused_and_counted(kw: dict, fragment: str) -> None:
    op = StrategyOperator()
    args = {"stamp_ns": T0, "g_T_m": marker_pose(MID), "v_g": np.zeros(3), "cov": COV_GOOD,
            "reliable": True, "vision_age_s": 0.05}
    args.update(kw)
    ok, why = op.on_estimate(**args)
    assert not ok and fragment in why
    assert op.counters.estimates_invalid == 1


def test_out_of_order_estimates_are_ignored() -> None:
    op = StrategyOperator()
    assert op.on_estimate(T0, marker_pose(MID), np.zeros(3), COV_GOOD, True, 0.0)[0]
    ok, why = op.on_estimate(T0 - 1, marker_pose(MID), np.zeros(3), COV_GOOD, True, 0.0)
    assert not ok and "out of order" in why
    assert op.counters.estimates_out_of_order == 1


class _OffArm(Driver):
    """An arm that reaches every commanded position but stays ``tilt_rad`` rotated about its
    x axis (joints on their limits near the shoulder singularity: the real graph's soak held
    the flange 1-2 cm and 11-17 deg off its Prey target for 5 minutes)."""

    def __init__(self, tilt_rad: float, **cfg: object) -> None:
        super().__init__(**cfg)
        c, s = np.cos(tilt_rad), np.sin(tilt_rad)
        self.off = np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])

    def run(self, seconds, est, until=None):
        out = None
        for k in range(int(round(seconds * 100))):
            self.now += DT_NS
            e = est(k * 0.01) if callable(est) else est
            self.op.on_arm_state(self.now, self.g_T_h)
            self.op.on_estimate(self.now, marker_pose(e.p), np.zeros(3), COV_GOOD, True, 0.05)
            out = self.op.step(self.now)
            self.outs.append(out)
            if out.g_T_s is not None:
                self.g_T_h = np.array(out.g_T_s) @ self.off
            if until is not None and until(out):
                break
        return out


def test_an_arm_that_never_settles_in_prey_goes_back_to_spot_after_the_timeout() -> None:
    """Issue 11 "never stuck": Prey waits for a calm marker or a target at the edge, but an
    arm that cannot settle on its target leaves Prey after prey_settle_timeout_s."""
    d = _OffArm(0.25, prey_settle_timeout_s=4.0)
    d.start()
    d.run(15.0, Est(NEAR), until=at(Strategy.PREY))
    assert d.op.strategy is Strategy.PREY
    t_prey = d.now
    d.run(3.5, Est(NEAR))
    assert d.op.strategy is Strategy.PREY  # waits within the timeout
    d.run(2.0, Est(NEAR), until=at(Strategy.SPOT))
    assert d.op.strategy is Strategy.SPOT
    assert "not settled on prey target" in d.reasons()[-1], d.reasons()
    assert 4.0 <= (d.now - t_prey) * 1e-9 <= 5.5
    assert d.op.counters.prey_unsettled == 1
    assert "catch" not in [t for _, t in d.transitions()]


def test_an_arm_slightly_off_settles_and_catches_no_timeout() -> None:
    """The control: 0.05 rad off is inside settle_ang_rad, the catch follows as usual."""
    d = _OffArm(0.05, prey_settle_timeout_s=4.0)
    d.start()
    d.run(25.0, Est(NEAR), until=at(Strategy.CATCH))
    assert d.op.strategy is Strategy.CATCH and d.op.counters.prey_unsettled == 0
