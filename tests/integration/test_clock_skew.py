"""Setpoint staleness is judged on the FRI host: a strategy host whose clock is 2 s off either
way neither holds the arm nor lets a setpoint delayed in transit pass as fresh.

Real processes: the launcher runs krc_sim, the realtime loop and the bridge of the default
graph (real UDP, real shared memory); this test is the strategy host, publishing ``Setpoint``
messages whose stamps and publish times come from a clock skewed by -2 s, then +2 s.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from schemas import ArmState, Estimate, Setpoint, StrategyState, decode, encode
from tests.conftest import REPO, LauncherProc, client_session, free_port

pytestmark = pytest.mark.integration

SKEW_NS = 2_000_000_000
RATE_HZ = 50.0


class ArmLog:
    """Arm states as they arrive: (local monotonic time, KRC seq, stale cycles, cmd pose)."""

    def __init__(self) -> None:
        self.lock = threading.Condition()
        self.rows: list[tuple[float, int, int, np.ndarray, str]] = []
        self.got = threading.Event()

    def on_sample(self, sample: Any) -> None:
        m = decode(sample.payload.to_bytes(), ArmState)
        with self.lock:
            self.rows.append((time.monotonic(), m.krc_seq, m.counters["stale_cycles"],
                              m.g_T_h_cmd.copy(), m.remote_state))
            self.lock.notify_all()
        self.got.set()

    def wait_past(self, t: float, timeout: float = 10.0) -> None:
        """Block until an arm state arrived at or after monotonic time ``t`` (bounded)."""
        with self.lock:
            ok = self.lock.wait_for(lambda: bool(self.rows) and self.rows[-1][0] >= t,
                                    timeout=max(0.0, t - time.monotonic()) + timeout)
        assert ok, f"no arm state after t={t:.3f} within {timeout} s of it"

    def at(self, t: float) -> tuple[float, int, int, np.ndarray, str]:
        with self.lock:
            before = [r for r in self.rows if r[0] <= t]
        assert before, "no arm state yet"
        return before[-1]

    def stale_fraction(self, t0: float, t1: float) -> float:
        """Share of the KRC cycles between t0 and t1 on which the loop found the setpoint stale."""
        a, b = self.at(t0), self.at(t1)
        cycles = b[1] - a[1]
        assert cycles > 100, (a, b)  # the loop ran (KRC at 1 kHz)
        return (b[2] - a[2]) / cycles


def _stream(pub: Any, target: Callable[[float], np.ndarray], offset_ns: int, duration_s: float,
            ) -> float:
    """Publish setpoints at RATE_HZ for ``duration_s``, stamped ``now + offset_ns`` (stamp and
    publish time alike, as a host with that clock would); returns the monotonic end time."""
    t0 = time.monotonic()
    n = 0
    while (t := time.monotonic()) - t0 < duration_s:
        stamp = time.time_ns() + offset_ns
        pub.put(encode(Setpoint(stamp_ns=stamp, g_T_s=target(t - t0)), pub_ns=stamp))
        n += 1
        time.sleep(max(0.0, t0 + n / RATE_HZ - time.monotonic()))
    return time.monotonic()


def test_setpoint_staleness_survives_a_two_second_skew(
        launcher_proc: list[LauncherProc]) -> None:
    zport, udp = free_port(), free_port()
    shm = f"duav_fri_skew_{udp}"
    lp = LauncherProc(str(REPO / "graph.yaml"), "--only", "krc_sim", "fri", "fri_bridge",
                      "--listen", f"tcp/127.0.0.1:{zport}", "--status-period", "0",
                      "--set", f"fri.port={udp}", "--set", f"krc_sim.remote_port={udp}",
                      "--set", f"fri.shm_name={shm}", "--set", f"fri_bridge.shm_name={shm}")
    launcher_proc.append(lp)
    lp.wait_for("ready", timeout=40)
    s = client_session(zport, user="duav-graph")  # graph.yaml has security on; we are a node
    log = ArmLog()
    sub = s.declare_subscriber("duav/arm/state", log.on_sample)
    pub = s.declare_publisher("duav/arm/setpoint")
    try:
        assert log.got.wait(20), lp.output
        base = log.at(time.monotonic())[3]

        def near(t: float) -> np.ndarray:  # 5 mm above the start, the commanded pose's reach
            T = base.copy()
            T[2, 3] += min(0.005, 0.01 * t)
            return T

        for skew in (-SKEW_NS, +SKEW_NS):
            t_start = time.monotonic()
            t_end = _stream(pub, near, skew, 3.0)
            # Streaming: fresh (the arm is commanded) after the first second (entering command
            # mode); on the old host-vs-host comparison -2 s was stale on every cycle.
            assert log.at(t_end)[4] == "CMD", lp.output
            fresh_share = 1.0 - log.stale_fraction(t_start + 1.5, t_end)
            assert fresh_share > 0.8, (skew, fresh_share)
            np.testing.assert_allclose(log.at(t_end)[3][:3, 3], near(9.0)[:3, 3], atol=1e-3)
            # The strategy stops: stale within a few hundred ms (the loop's stale_ms is 100);
            # on the old comparison +2 s stayed fresh for 2 s.
            log.wait_past(t_end + 1.0)
            assert log.stale_fraction(t_end + 0.5, t_end + 1.0) > 0.9, skew

        # Setpoints delayed 0.5 s in transit (stamped and published 0.5 s before they arrive,
        # same +2 s clock) toward a target 3 cm away: stale, never followed.
        held = log.at(time.monotonic())[3]

        def far(t: float) -> np.ndarray:
            T = base.copy()
            T[2, 3] += 0.03
            return T

        t0 = time.monotonic()
        t1 = _stream(pub, far, SKEW_NS - 500_000_000, 1.5)
        log.wait_past(t1 + 0.3)
        assert log.stale_fraction(t0 + 0.3, t1) > 0.9
        cmd = log.at(t1 + 0.3)[3]
        assert abs(cmd[2, 3] - held[2, 3]) < 0.003, (cmd[2, 3], held[2, 3])
    finally:
        sub.undeclare()
        pub.undeclare()
        s.close()
    assert lp.stop() == 0, lp.output


class StateLog:
    """The strategy's counters as its state messages arrive: (monotonic time, counters)."""

    def __init__(self) -> None:
        self.lock = threading.Condition()
        self.rows: list[tuple[float, dict[str, int]]] = []

    def on_sample(self, sample: Any) -> None:
        m = decode(sample.payload.to_bytes(), StrategyState)
        with self.lock:
            self.rows.append((time.monotonic(), dict(m.counters)))
            self.lock.notify_all()

    def wait_past(self, t: float, timeout: float = 10.0) -> None:
        with self.lock:
            ok = self.lock.wait_for(lambda: bool(self.rows) and self.rows[-1][0] >= t,
                                    timeout=max(0.0, t - time.monotonic()) + timeout)
        assert ok, f"no strategy state after t={t:.3f} within {timeout} s of it"

    def stale_share(self, t0: float, t1: float, counter: str) -> float:
        """Share of the strategy's steps between t0 and t1 that found ``counter`` stale."""
        with self.lock:
            a = [c for t, c in self.rows if t <= t0][-1]
            b = [c for t, c in self.rows if t <= t1][-1]
        steps = b["steps"] - a["steps"]
        assert steps > 10, (a, b)  # the strategy ran (100 Hz)
        return (b[counter] - a[counter]) / steps


def test_strategy_judges_estimate_and_arm_age_across_a_two_second_skew(
        launcher_proc: list[LauncherProc]) -> None:
    """The strategy in its own process; this test is the fusion host and the FRI host,
    publishing estimates and arm states from a clock skewed by -2 s, then +2 s.  While they
    stream, the strategy finds them fresh (compared as they are, -2 s was stale on every
    step); once they stop, stale within a few hundred ms (+2 s stayed fresh for 2 s)."""
    zport = free_port()
    lp = LauncherProc(str(REPO / "graph.yaml"), "--only", "strategy", "--no-record",
                      "--listen", f"tcp/127.0.0.1:{zport}", "--status-period", "0",
                      "--set", "strategy.state_period_s=0.05")
    launcher_proc.append(lp)
    lp.wait_for("ready", timeout=40)
    s = client_session(zport, user="duav-graph")  # the other hosts' launcher role
    log = StateLog()
    sub = s.declare_subscriber("duav/strategy/state", log.on_sample)
    est_pub = s.declare_publisher("duav/fusion/estimate")
    arm_pub = s.declare_publisher("duav/arm/state")
    T = np.eye(4)
    T[:3, 3] = [0.9, 0.1, 0.5]
    try:
        for skew in (-SKEW_NS, +SKEW_NS):
            t0 = time.monotonic()
            n = 0
            while time.monotonic() - t0 < 2.5:
                now = time.time_ns() + skew
                est_pub.put(encode(Estimate(
                    stamp_ns=now - 2_000_000, estimator="gtsam", g_T_m=T, v_g=np.zeros(3),
                    cov=np.eye(6) * 1e-8, reliable=True, vision_age_s=0.02), pub_ns=now))
                arm_pub.put(encode(ArmState(
                    stamp_ns=now - 1_000_000, g_T_h=T, g_T_h_cmd=T, joints=np.zeros(7),
                    fri_state=2, quality=3, remote_state="CMD"), pub_ns=now))
                n += 1
                time.sleep(max(0.0, t0 + n / 100.0 - time.monotonic()))
            t_end = time.monotonic()
            log.wait_past(t_end + 1.0)
            fresh = (1 - log.stale_share(t0 + 1.0, t_end, "estimates_stale_steps"),
                     1 - log.stale_share(t0 + 1.0, t_end, "arm_stale_steps"))
            assert min(fresh) > 0.9, (skew, fresh)
            stale = (log.stale_share(t_end + 0.5, t_end + 1.0, "estimates_stale_steps"),
                     log.stale_share(t_end + 0.5, t_end + 1.0, "arm_stale_steps"))
            assert min(stale) > 0.9, (skew, stale)
    finally:
        sub.undeclare()
        est_pub.undeclare()
        arm_pub.undeclare()
        s.close()
    assert lp.stop() == 0, lp.output
