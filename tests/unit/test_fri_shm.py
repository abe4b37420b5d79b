"""Shared-memory layout and seqlock."""

from __future__ import annotations

import os
import threading
import time

import pytest

from duav.fri import shm as S  # noqa: N812


@pytest.fixture()
def seg():
    name = f"duav_test_{os.getpid()}_{time.monotonic_ns() % 10**9}"
    s = S.FriShm.create(name, capacity=64)
    yield s
    s.close()


def test_setpoint_round_trip(seg) -> None:
    b = S.FriShm.attach(seg.name)
    sp = S.Setpoint()
    assert not b.read_setpoint(sp) and not sp.valid  # never written
    pose = [float(i) for i in range(12)]
    b.write_setpoint(pose, stamp_ns=123, seq=7, mode=20, request=20, params_version=2,
                     q=[0.5] * 7, cart_stiffness=[1.0] * 6, cart_damping=[0.5] * 6,
                     jnt_stiffness=[2.0] * 7, jnt_damping=[0.25] * 7)
    assert seg.read_setpoint(sp)
    assert sp.valid and sp.stamp_ns == 123 and sp.seq == 7 and sp.mode == 20
    assert sp.request == 20 and sp.params_version == 2
    assert sp.g_T_h == pose and sp.q == [0.5] * 7 and sp.cart_damping == [0.5] * 6
    assert sp.jnt_stiffness == [2.0] * 7 and sp.jnt_damping == [0.25] * 7
    lst = sp.g_T_h
    b.write_setpoint([0.0] * 12, 124, 8)
    seg.read_setpoint(sp)
    assert sp.g_T_h is lst  # filled in place
    with pytest.raises(ValueError):
        b.write_setpoint([0.0] * 11, 1, 1)
    b.close()


def test_reader_gives_up_while_writer_is_mid_write(seg) -> None:
    seg.write_setpoint([1.0] * 12, 1, 1)
    S.SEQ.pack_into(seg.buf, S.OFF_SETPOINT, S.SEQ.unpack_from(seg.buf, S.OFF_SETPOINT)[0] + 1)
    sp = S.Setpoint()
    t = time.perf_counter()
    assert not seg.read_setpoint(sp)
    assert time.perf_counter() - t < 0.01 and sp.busy_count == 1
    seg.write_setpoint([2.0] * 12, 2, 2)  # a writer recovers an odd counter
    assert seg.read_setpoint(sp) and sp.g_T_h == [2.0] * 12


def test_ring_read_since_and_overrun(seg) -> None:
    b = S.FriShm.attach(seg.name)
    v = S.new_arm_values()
    assert b.read_latest() is None
    for i in range(10):
        v[S.ARM_INDEX["stamp_ns"]] = 1000 + i
        seg.write_arm_state(v)
    recs, nxt, lost = b.read_since(0)
    assert [r[0] for r in recs] == list(range(10)) and nxt == 10 and lost == 0
    assert [r[1] for r in recs] == [1000 + i for i in range(10)]
    recs, nxt, lost = b.read_since(nxt)
    assert recs == [] and nxt == 10
    for _ in range(100):  # capacity 64: overrun
        seg.write_arm_state(v)
    recs, nxt, lost = b.read_since(10)
    assert nxt == 110 and lost + len(recs) == 100 and len(recs) == 63
    assert [r[0] for r in recs] == list(range(47, 110))
    st = S.ArmState.from_values(b.read_latest())
    assert st.index == 109 and len(st.msr_g_T_h) == 12 and len(st.cmd_q) == 7
    b.close()


def test_seqlock_under_concurrent_writer(seg) -> None:
    """A reader never sees a torn setpoint (all 12 values equal) while a writer hammers it."""
    stop = threading.Event()

    def writer() -> None:
        k = 0
        while not stop.is_set():
            k += 1
            seg.write_setpoint([float(k)] * 12, k, k)

    th = threading.Thread(target=writer)
    th.start()
    sp = S.Setpoint()
    good = 0
    # bounded by successful reads, not by a 0.5 s window (a loaded machine may give the
    # reader no time slice in it); the 20 s bound only catches a reader that never succeeds
    t_end = time.monotonic() + 20.0
    try:
        while good < 200 and time.monotonic() < t_end:
            if seg.read_setpoint(sp):
                assert len(set(sp.g_T_h)) == 1 and sp.g_T_h[0] == float(sp.seq)
                good += 1
    finally:
        stop.set()
        th.join(2)
    assert good == 200


def test_layout_mismatch_rejected(seg) -> None:
    S.HEADER.pack_into(seg.buf, 0, 0x1234, 1, 64, S.ARM.size)
    with pytest.raises(S.ShmLayoutError):
        S.FriShm.attach(seg.name)


def test_a_segment_not_sized_yet_is_a_layout_error_to_retry() -> None:
    """Between the loop's shm_open and its ftruncate the segment exists with size 0: the
    bridge (and the FRI bench's stand-in) retry on ShmLayoutError; a ValueError from mmap
    crashed the bench's setpoint writer in a run."""
    name = f"duav_test_empty_{os.getpid()}_{time.monotonic_ns() % 10**9}"
    fd = os.open(f"/dev/shm/{name}", os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o600)
    try:
        with pytest.raises(S.ShmLayoutError, match="not sized yet"):
            S.FriShm.attach(name)
    finally:
        os.close(fd)
        os.unlink(f"/dev/shm/{name}")


def test_read_cost_is_microseconds(seg) -> None:
    seg.write_setpoint([1.0] * 12, 1, 1)
    sp = S.Setpoint()
    n = 2000
    t = time.perf_counter()
    for _ in range(n):
        seg.read_setpoint(sp)
    per = (time.perf_counter() - t) / n
    assert per < 50e-6  # ~2-3 us measured on the 2-vCPU VM; generous for a loaded CI


def test_link_counters_are_declared_once_for_ring_bridge_and_loop() -> None:
    """The ring record, the bridge's counters and LoopResult all follow LINK_COUNTERS."""
    import dataclasses

    from duav.fri import bridge, loop
    from duav.fri.remote import FriConfig, FriRemote
    from duav.fri.shm import ARM_FIELDS, LINK_COUNTERS

    names = [n for n, _a in LINK_COUNTERS]
    ring = [f[0] for f in ARM_FIELDS]
    i = ring.index(names[0])
    assert ring[i:i + len(names)] == names  # contiguous: the loop copies one slice
    assert list(bridge.COUNTERS[:len(names)]) == names
    fields = {f.name for f in dataclasses.fields(loop.LoopResult)}
    assert set(names) <= fields
    r = FriRemote(FriConfig())
    for k, (_n, attr) in enumerate(LINK_COUNTERS):
        setattr(r, attr, 100 + k)
    from duav.fri.shm import ARM_INDEX, new_arm_values

    vals = new_arm_values()
    loop._fill_arm(vals, r, 0)
    assert [vals[ARM_INDEX[n]] for n in names] == [100 + k for k in range(len(names))]
