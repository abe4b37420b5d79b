"""The resilience bench's KRC-delay cells and its report of the FRI link (issue 11 item 2).

The KRC grants command mode only at quality PERFECT, which at a 1 ms cycle needs the
mean reply latency <= 0.5 ms.  The impairment proxy delays *both* directions, so the
seed's 0.3 +- 0.15 ms cell made a ~0.7 ms round trip: quality OK, command mode refused --
the KRC's correct behaviour, not a defect.  Here each cell's own impairment schedule
(``duav.sim.netem.Impairment``, seeded) times the replies of an in-process KRC; the
quality it reaches and the bench's explanation are checked against the thresholds.
"""

from __future__ import annotations

import pytest

from duav.bench.resilience import link_summary, matrix, quality_tiers
from duav.fri import codec as C  # noqa: N812
from duav.sim.krc import KrcConfig, KrcSim
from duav.sim.netem import ImpairConfig, Impairment

T_NS = 1_000_000
ADDR = ("127.0.0.1", 49938)
REMOTE_NS = 60_000  # the remote's own answer time and both loopback stacks (measured ~50 us)


def _reply(w: C.CmdWriter, msr: tuple, seq: int) -> bytes:
    v = w.values
    v[C.I_SEND_SEQ] = seq
    v[C.I_REFL_SEQ] = msr[C.I_SEND_SEQ]
    v[C.CMD_I_FLAGS] = C.FLAGS_FOR_MODE[C.ControlMode.CART_IMPEDANCE]
    v[C.I_KRL_INT0 + C.KRL_INT_STRATEGY] = int(C.ControlMode.CART_IMPEDANCE)
    v[C.I_KRL_INT0 + C.KRL_INT_REQUEST] = int(C.KrlRequest.COMMAND)
    v[C.CMD_S_CART] = list(msr[C.MSR_S_MSR_CART])
    v[C.CMD_S_JNT] = list(msr[C.MSR_S_CMD_JNT])
    v[C.CMD_S_CART_STIFF] = [2000.0, 2000.0, 2000.0, 200.0, 200.0, 200.0]
    v[C.CMD_S_CART_DAMP] = [0.7] * 6
    v[C.CMD_S_JNT_STIFF] = [1000.0] * 7
    v[C.CMD_S_JNT_DAMP] = [0.7] * 7
    return bytes(w.pack())


def run_link(imp: dict[str, float], seed: int, cycles: int = 1500) -> dict:
    """A KRC whose replies come back through the cell's impairment, both directions.

    Returns the bench's link summary of the run (as the observer would build it).
    """
    cfg = ImpairConfig(**imp)
    up, down = Impairment(cfg, seed), Impairment(cfg, seed + 1_000_003)
    k = KrcSim(KrcConfig())
    w = C.CmdWriter()
    counts: dict[int, int] = {}
    cmd = 0
    now = 0
    seq = 0
    for _ in range(cycles):
        data = k.on_cycle(now)
        assert data is not None
        msr = C.MSR_STRUCT.unpack_from(data)
        for t_up in up.plan(now):  # MSR at the remote (maybe twice, maybe never)
            for t_back in down.plan(t_up + REMOTE_NS):
                seq = C.seq_next(seq)
                k.on_cmd(_reply(w, msr, seq), ADDR, t_back)
        k.step_dynamics(T_NS * 1e-9)
        counts[int(k.quality)] = counts.get(int(k.quality), 0) + 1
        cmd += int(k.fri_state == C.FriState.CMD)
        now += T_NS
    st = k.stats()
    counters = {f: int(getattr(st, f)) for f in ("sent", "replies", "missed", "late",
                                                 "refused_starts")}
    hist = {f"{i * k.cfg.hist_bin_us:g}": n for i, n in enumerate(k.hist) if n}
    return link_summary(counts, cmd, hist, counters)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_krc_delay_cell_is_a_small_network_and_gets_command_mode(seed: int) -> None:
    cell = matrix()["krc-delay"]
    assert cell.expect == "catch"
    imp = cell.proxy
    # a direct cable / one switch: at most 0.15 ms each way
    assert imp["delay_ms"] + imp["jitter_ms"] <= 0.15 + 1e-12
    s = run_link(imp, seed)
    assert s["command_mode"], s
    assert s["best_quality"] == "PERFECT"
    assert s["reply_latency_mean_ms"] < 0.5 * 1.0  # the PERFECT limit at 1 ms
    assert s["why"].startswith("command mode granted")


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_slow_link_cell_is_refused_command_mode_and_says_why(seed: int) -> None:
    cell = matrix()["krc-delay-0.3"]
    assert cell.expect == "refuse"
    s = run_link(cell.proxy, seed)
    assert not s["command_mode"], s
    assert s["best_quality"] == "OK"
    assert s["refused_starts"] > 0
    # the round trip: 2 x 0.3 ms + the remote, well inside OK's 0.8 ms, above PERFECT's 0.5
    assert 0.5 < s["reply_latency_mean_ms"] < 0.8
    assert "OK < PERFECT" in s["why"] and "mean reply latency" in s["why"], s["why"]


def test_losses_beyond_the_tiers_are_named() -> None:
    """Half the replies lost: quality never above BAD, and the bench says so."""
    s = run_link({"loss_prob": 0.5}, seed=4, cycles=600)
    assert not s["command_mode"]
    assert s["best_quality"] in ("UNACCEPTABLE", "BAD")
    assert "answered" in s["why"]
    assert s["answered"] == pytest.approx(0.25, abs=0.06)  # each direction loses half


def test_quality_tiers_follow_the_krc_thresholds() -> None:
    t = quality_tiers(0.001)
    assert "0.50 ms" in t["PERFECT"] and "98%" in t["PERFECT"]
    assert "0.80 ms" in t["OK"] and "PERFECT" in t["command mode"]
    assert "2.50 ms" in quality_tiers(0.005)["PERFECT"]


def test_link_summary_without_truth() -> None:
    s = link_summary({}, 0, {}, {})
    assert s["why"] == "no KRC truth seen" and s["best_quality"] is None


def _fri_killed(arm: list[tuple[int, tuple[float, float, float]]], trips: int,
                t_kill: int = 1_000) -> dict:
    import subprocess

    import numpy as np

    from duav.bench.resilience import Launch, Observer, _judge_stop

    obs = Observer()
    for s, p in arm:
        T = np.eye(4)
        T[:3, 3] = p
        obs.arm.append((s, T))
    obs.trips = trips
    proc = subprocess.Popen(["true"])
    proc.wait()
    proc.returncode = 1  # what the launcher exits with when fri fails
    launch = Launch(proc, lines=["[launcher] FAILED: fri"])
    at = np.array(next(p for s, p in reversed(arm) if s < t_kill))
    return _judge_stop(launch, obs, {"arm_at_fault": at, "stamp_ns": t_kill})


def test_the_fri_kill_judge_counts_only_the_arm_after_the_kill() -> None:
    """The arm was moving right up to the kill (16 cm in the last 2 s, as in a real run
    judged 'not held' for it); the KRC tripped and held it within 4 mm after: held."""
    moving = [(k, (0.70 - 0.0008 * k, 0.0, 0.5)) for k in range(0, 1000, 5)]
    held = [(1000 + k, (0.70 - 0.0008 * 995 - 0.004, 0.0, 0.5)) for k in range(5)]
    r = _fri_killed(moving + held, trips=1)
    assert r["stopped_and_held"] and r["arm_samples_after"] == 5 and r["arm_drift_mm"] < 5
    # no trip: not held, however still; moving on after the kill: not held
    assert not _fri_killed(moving + held, trips=0)["stopped_and_held"]
    drifting = [(1000 + k, (0.70 - 0.0008 * (995 + 40 * k), 0.0, 0.5)) for k in range(5)]
    r = _fri_killed(moving + drifting, trips=1)
    assert not r["stopped_and_held"] and r["arm_drift_mm"] > 20
    # no arm sample after the kill: no evidence, not held
    assert not _fri_killed(moving, trips=1)["stopped_and_held"]


def test_a_grab_is_judged_only_on_truth_near_its_stamp() -> None:
    """kill-drone_sim-catch, seed 504: the drone's simulator was down at the grab and the
    judge took its truth from a sample 308 ms away.  Truth within 50 ms, or no verdict."""
    import numpy as np

    from duav.bench.resilience import Observer

    obs = Observer()
    T_m = np.eye(4)
    T_m[:3, 3] = (0.7, 0.0, 0.5)
    T_h = T_m @ np.diag([1.0, -1.0, -1.0, 1.0])  # docked exactly
    t = 10**12
    obs.drone.append((t - 308_000_000, T_m))
    obs.arm.append((t, T_h))
    grab = {"stamp_ns": t, "success": True, "reason": "grabbed", "t_mono": 1.0}
    assert obs.judge(grab)["truth_success"] is None
    obs.drone.append((t + 20_000_000, T_m))
    judged = obs.judge(grab)
    assert judged["truth_success"] is True and judged["truth_pos_mm"] < 1e-6


def test_a_grab_while_the_arm_simulator_is_down_is_judged_by_the_grabber() -> None:
    """kill-krc_sim-catch, seed 517: the strategy grabbed 1.8 s after the KRC simulator's
    kill (the arm held where it was); no arm truth near the grab, so the bench had no verdict
    and counted no catch, while the simulated grabber held the drone.  Without arm truth the
    grabber's physics (SimDrone.attached after the grab) is the verdict; never for an abort."""
    import numpy as np

    from duav.bench.pool import _judged
    from duav.bench.resilience import GRABBER_VERDICT_NS, Observer, truth_allows

    obs = Observer()
    T_m = np.eye(4)
    T_m[:3, 3] = (0.7, 0.0, 0.5)
    t = 10**12
    obs.arm.append((t - 900_000_000, T_m))  # the KRC's last truth, 0.9 s before the grab
    for k in range(-10, 40):  # the drone simulator runs on at 200 Hz
        obs.drone.append((t + 5_000_000 * k, T_m))
        obs.attached.append((t + 5_000_000 * k, k >= 2))  # held 10 ms after the grab
    grab = {"stamp_ns": t, "success": True, "reason": "grabbed", "t_mono": 1.0}
    j = obs.judge(grab)
    assert j["truth_source"] == "grabber" and j["truth_success"] is True
    assert truth_allows(j) and _judged(j) is True
    # the grabber did not hold it: a false grab
    obs.attached.clear()
    obs.attached.extend((t + 5_000_000 * k, False) for k in range(40))
    j = obs.judge(grab)
    assert j["truth_success"] is False and not truth_allows(j) and _judged(j) is False
    # no grabber truth after the grab (the drone simulator down too): no verdict
    obs.attached.clear()
    obs.attached.append((t + GRABBER_VERDICT_NS + 1, True))
    assert obs.judge(grab)["truth_success"] is None
    # an abort is never judged by the grabber (it did not close)
    abort = {"stamp_ns": t, "success": False, "reason": "aborted before the grab",
             "t_mono": 1.0}
    assert obs.judge(abort)["truth_success"] is None
    # arm truth near the grab: judged on the poses as before
    T_h = T_m @ np.diag([1.0, -1.0, -1.0, 1.0])
    obs.arm.append((t + 2_000_000, T_h))
    j = obs.judge(grab)
    assert j["truth_source"] == "poses" and j["truth_success"] is True


def test_cells_are_chosen_by_exact_name_or_by_prefix() -> None:
    from duav.bench.resilience import select_cells

    names = [c.name for c in select_cells("krc-delay")]
    assert names == ["krc-delay"]  # exact: not krc-delay-0.3 too
    assert {c.name for c in select_cells("krc-d")} == {"krc-delay", "krc-delay-0.3", "krc-dup"}
    assert [c.name for c in select_cells("krc-delay,kill-krc_sim-catch,krc-delay")] == [
        "krc-delay", "kill-krc_sim-catch"]
    assert len(select_cells("")) == len(matrix())
    with pytest.raises(SystemExit, match="unknown cell 'nope'"):
        select_cells("nope")
