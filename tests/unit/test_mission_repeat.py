"""A repeating mission in one process: catch, hold, release, the drone flies off and returns,
Spot, catch again -- judged against simulation truth (the drone held by the grabber)."""

from __future__ import annotations

import numpy as np

from duav.sim.drone import DroneConfig
from duav.sim.grabber import ReturnFlightConfig
from duav.sim.mission import MissionConfig, run_mission
from duav.strategy import StrategyConfig


def test_two_cycles_catch_hold_release_return_catch() -> None:
    cfg = MissionConfig(
        seed=2, duration_s=45.0, repeat=2,
        drone=DroneConfig(motion="waypoints", seed=2, gust_amplitude_m=0.004,
                          gust_bandwidth_hz=0.5,
                          waypoints=[(0, 1.0, 0.05, 0.50), (3, 0.76, 0.0, 0.45)]),
        flight=ReturnFlightConfig(out_s=1.5, via_s=1.5, in_s=2.0),
        strategy=StrategyConfig(d_stalk_m=0.40, d_prey_m=0.25, spot_position_m=(0.28, 0.0, 0.50),
                                after_catch="spot", release_after_s=0.5))
    res = run_mission(cfg)
    assert len(res.cycles.cycles) == 2, (res.transitions, res.catches)
    # every cycle ended with a drone the grabber really holds
    assert all(c["truth_caught"] for c in res.cycles.cycles)
    ok = [c for c in res.catches if c["success"]]
    assert len(ok) == 2 and all(c["truth_attached"] for c in ok)
    # physics, in order: grab, release (after the hold), grab again
    kinds = [k for _, k in res.grabber]
    assert kinds[:3] == ["grab", "release", "grab"], res.grabber
    t_grab1, t_rel = res.grabber[0][0], res.grabber[1][0]
    hold_start = next(t for t, _f, to, why in res.transitions if to == "idle" and "holding" in why)
    assert abs(t_rel - (hold_start + 0.5)) < 0.05 and t_rel > t_grab1
    # after the release the machine starts over from Spot and climbs the chain again
    after = [to for t, _f, to, _ in res.transitions if t >= t_rel]
    assert after[:5] == ["spot", "watch", "stalk", "prey", "catch"], res.transitions
    # the second cycle waits for the drone's return flight (5 s) before it can catch
    assert res.cycles.cycles[1]["cycle_s"] > 5.0
    assert res.cycles.catches == len(res.catches) and res.cycles.failures == 0
    # the magnet goes on only at a grab the machine makes: as many physical grabs as grabs
    assert kinds.count("grab") == sum(bool(c["grabbed"]) for c in res.catches)
    assert np.isfinite(res.catches[1]["truth_pos_err_m"])
    assert res.fri["trips"] == 0


def test_cycle_log_judges_a_grab_by_the_grabbers_physics() -> None:
    """Truth with the grabber's physics: a grab is caught when the drone is held -- also when
    the attach arrives after the strategy's state; an aborted attempt never counts, even with
    the flange on the marker; without the physics, 1 cm of the true marker decides."""
    from duav.sim.cycles import CycleLog

    log = CycleLog()
    free = {"attached": False, "grabber": True, "pos_err_m": 0.002}
    log.on_state(1.0, "catch", "", None, free)
    log.on_state(2.0, "catch", "", {"stamp_ns": 1, "success": False, "reason": "aborted"}, free)
    log.on_state(3.0, "catch", "", {"stamp_ns": 2, "success": True, "reason": "grabbed"}, free)
    assert [a["truth_success"] for a in log.attempts] == [False, False]  # not held yet
    assert log.on_truth(True) and not log.on_truth(True)  # the attach: once
    log.on_state(4.0, "idle", "catch success; retreat complete", None, free)
    assert [a["truth_success"] for a in log.attempts] == [False, True]
    assert log.cycles[0]["truth_caught"] and (log.catches, log.failures) == (1, 1)
    log.on_truth(False)  # released
    log.on_state(5.0, "catch", "", {"stamp_ns": 3, "success": True, "reason": "grabbed"}, free)
    log.on_state(6.0, "idle", "catch success; retreat complete", None, free)
    assert not log.cycles[1]["truth_caught"] and log.failures == 2  # a false grab: never held

    geo = CycleLog()  # no physics: the true distance at the state decides
    for k, pe in enumerate((0.004, 0.03)):
        geo.on_state(1.0 + k, "catch", "", {"stamp_ns": k, "success": True, "reason": "g"},
                     {"attached": False, "grabber": False, "pos_err_m": pe})
    assert [a["truth_success"] for a in geo.attempts] == [True, False]


def test_a_cycle_is_counted_when_the_transition_out_of_catch_was_lost() -> None:
    """A launcher on another host gets the strategy's states over a link that can lose one:
    the states after the catch re-published every state period (the same reason and last
    catch) end the cycle once, whether or not the transition itself arrived."""
    from duav.sim.cycles import CycleLog

    ok = {"stamp_ns": 7, "success": True, "reason": "grabbed"}
    log = CycleLog()
    log.on_state(1.0, "prey", "attempt 1 of 5 failed, prey again", None)
    # lost: prey -> catch, and catch -> idle; the periodic re-publication of idle arrives
    for t in (4.0, 4.5, 5.0):
        log.on_state(t, "idle", "catch success; retreat complete; holding", ok)
    assert len(log.cycles) == 1 and log.catches == 1, (log.cycles, log.attempts)
    # the same states seen normally: one cycle too
    seen = CycleLog()
    seen.on_state(1.0, "catch", "", ok)
    for t in (4.0, 4.5, 5.0):
        seen.on_state(t, "idle", "catch success; retreat complete; holding", ok)
    assert len(seen.cycles) == 1
    # after the release, Spot with the old (already counted) catch: no new cycle
    seen.on_state(6.0, "spot", "released after 2 s", ok)
    seen.on_state(7.0, "idle", "catch success; retreat complete; holding", ok)
    assert len(seen.cycles) == 1
