"""The launcher's mission summary reports the strategy's verdict AND the truth's for every
grab (judged at the grab's own stamp, 1 cm / 5 deg) and lists every disagreement."""

from __future__ import annotations

import time

import numpy as np

from duav.runtime.progress import Progress
from duav.strategy.closed_loop import marker_pose
from schemas import SimArm, SimDrone, StrategyState, encode


class _Payload:
    def __init__(self, raw: bytes) -> None:
        self.raw = raw

    def to_bytes(self) -> bytes:
        return self.raw


class _Sample:
    def __init__(self, msg) -> None:
        self.payload = _Payload(encode(msg))


class _Sub:
    def undeclare(self) -> None:
        pass


class _Session:
    def declare_subscriber(self, key: str, callback) -> _Sub:
        return _Sub()


def _grab(p: Progress, offset_m: float, success: bool) -> None:
    now = time.time_ns()
    g_T_m = marker_pose([0.7, 0.0, 0.5])
    g_T_h = g_T_m @ np.diag([1.0, -1.0, -1.0, 1.0])
    g_T_h[1, 3] += offset_m
    z = np.zeros(3)
    p._on_truth(_Sample(SimDrone(stamp_ns=now, g_T_m=g_T_m, g_T_i=g_T_m, v_g=z, a_g=z,
                                 omega_i=z)))
    p._on_sim_arm(_Sample(SimArm(stamp_ns=now, g_T_h=g_T_h, joints=np.zeros(7), power=1,
                                 fri_state=2, quality=3)))
    p._on_strategy(_Sample(StrategyState(stamp_ns=now, strategy="catch", catch={
        "success": success, "grabbed": True, "reason": "grabbed", "stamp_ns": now,
        "duration_s": 0.8, "pos_err_m": 0.003})))


def test_summary_lists_strategy_and_truth_verdicts_and_every_disagreement(capsys) -> None:
    p = Progress(_Session(), "duav")
    _grab(p, 0.003, True)  # agrees
    _grab(p, 0.015, True)  # strategy SUCCESS, truth 15 mm: a disagreement
    lines = p.summary()
    text = "\n".join(lines)
    assert text.count("catch (strategy) SUCCESS") == 2
    assert "truth: SUCCESS (3.0 mm" in text and "truth: FAILED (15.0 mm" in text
    assert "grabs: 2, strategy agrees with truth in 1/2; disagreements: strategy SUCCESS vs " \
           "truth 15.0 mm" in text
    p.close()


def test_a_hold_that_arrives_before_the_strategys_verdict_is_a_catch() -> None:
    """With the grabber's physics, the drone's attach can overtake the strategy's state: the
    truth nearest the grab's stamp is still free, the next one held.  The grab is a catch
    (it used to be listed as a disagreement, since no rising edge came after the verdict)."""
    p = Progress(_Session(), "duav")
    now = time.time_ns()
    g_T_m = marker_pose([0.7, 0.0, 0.5])
    g_T_h = g_T_m @ np.diag([1.0, -1.0, -1.0, 1.0])
    g_T_h[1, 3] += 0.004
    z = np.zeros(3)

    def truth(attached: bool) -> _Sample:
        return _Sample(SimDrone(stamp_ns=time.time_ns(), g_T_m=g_T_m, g_T_i=g_T_m, v_g=z,
                                a_g=z, omega_i=z, grabber=True, attached=attached))

    p._on_truth(truth(False))
    p._on_sim_arm(_Sample(SimArm(stamp_ns=now, g_T_h=g_T_h, joints=np.zeros(7), power=1,
                                 fri_state=2, quality=3)))
    time.sleep(0.002)  # the attach comes later than the grab's stamp, before the verdict
    p._on_truth(truth(True))
    p._on_strategy(_Sample(StrategyState(stamp_ns=now, strategy="catch", catch={
        "success": True, "grabbed": True, "reason": "grabbed", "stamp_ns": now,
        "duration_s": 0.8, "pos_err_m": 0.002})))
    text = "\n".join(p.summary())
    assert "truth: SUCCESS (4.0 mm" in text, text
    assert "strategy agrees with truth in 1/1" in text, text
    p.close()


def test_a_grab_the_drone_never_holds_stays_a_disagreement() -> None:
    """The other side of the race: with the grabber's physics and no attach, a grab within
    the geometric tolerance is still judged by the hold (the drone fell free)."""
    p = Progress(_Session(), "duav")
    now = time.time_ns()
    g_T_m = marker_pose([0.7, 0.0, 0.5])
    g_T_h = g_T_m @ np.diag([1.0, -1.0, -1.0, 1.0])
    z = np.zeros(3)
    p._on_truth(_Sample(SimDrone(stamp_ns=now, g_T_m=g_T_m, g_T_i=g_T_m, v_g=z, a_g=z,
                                 omega_i=z, grabber=True, attached=False)))
    p._on_sim_arm(_Sample(SimArm(stamp_ns=now, g_T_h=g_T_h, joints=np.zeros(7), power=1,
                                 fri_state=2, quality=3)))
    p._on_strategy(_Sample(StrategyState(stamp_ns=now, strategy="catch", catch={
        "success": True, "grabbed": True, "reason": "grabbed", "stamp_ns": now,
        "duration_s": 0.8, "pos_err_m": 0.002})))
    text = "\n".join(p.summary())
    assert "truth: FAILED (0.0 mm" in text and "agrees with truth in 0/1" in text, text
    p.close()


def test_a_grab_judged_only_by_the_hold_is_summarised_without_error() -> None:
    """No truth within 50 ms of the grab's stamp (a gap on a loaded machine), then the drone
    is held: the grab is a catch by the hold, and the summary says so (it raised KeyError,
    and the launcher then hung with its router open)."""
    p = Progress(_Session(), "duav")
    now = time.time_ns()
    g_T_m = marker_pose([0.7, 0.0, 0.5])
    z = np.zeros(3)
    p._on_strategy(_Sample(StrategyState(stamp_ns=now, strategy="catch", catch={
        "success": True, "grabbed": True, "reason": "grabbed", "stamp_ns": now,
        "duration_s": 0.8, "pos_err_m": 0.002})))
    for attached in (False, True):
        p._on_truth(_Sample(SimDrone(stamp_ns=time.time_ns(), g_T_m=g_T_m, g_T_i=g_T_m,
                                     v_g=z, a_g=z, omega_i=z, grabber=True, attached=attached)))
    text = "\n".join(p.summary())
    assert "truth: SUCCESS (held)" in text and "agrees with truth in 1/1" in text, text
    p.close()


def test_a_verdict_is_judged_while_truth_keeps_arriving_on_another_thread() -> None:
    """Truth arrives on a Zenoh thread while a strategy state is judged: the judgement reads
    a snapshot of the truth history (walking the deque itself raised "deque mutated during
    iteration" in a loaded mission, and the catch's verdict was lost)."""
    import sys
    import threading

    p = Progress(_Session(), "duav")
    z = np.zeros(3)
    g_T_m = marker_pose([0.7, 0.0, 0.5])
    raw = _Sample(SimDrone(stamp_ns=time.time_ns(), g_T_m=g_T_m, g_T_i=g_T_m, v_g=z, a_g=z,
                           omega_i=z)).payload.raw
    for k in range(500):
        p._truth_hist.append((k, raw))
    stop = threading.Event()

    def feed() -> None:
        k = 500
        while not stop.is_set():
            p._truth_hist.append((k, raw))
            k += 1

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as the interpreter can
    th = threading.Thread(target=feed)
    th.start()
    try:
        found = [p._at(p._truth_hist, p._truth_hist[-1][0], SimDrone) for _ in range(300)]
    finally:
        stop.set()
        th.join(5)
        sys.setswitchinterval(old)
        p.close()
    assert all(f is not None for f in found)
