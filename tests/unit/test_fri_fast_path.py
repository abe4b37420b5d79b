"""Compute-ahead (``FriRemote.prepare`` / ``try_fast`` / ``commit_fast``) against the full path.

Two remotes see the same seeded datagram stream from the in-process KRC simulator: the
reference answers every datagram with :meth:`FriRemote.on_datagram` (the path of before), the
other runs the loop's order (``try_fast`` -> send -> ``commit_fast``, else ``on_datagram``; then
``prepare``).  The stream walks monitor -> command -> monitor (setpoint request), drops quality
(unanswered cycles), changes mode, stiffness and staleness (HOLD/SETTLE), and carries sequence
gaps, duplicates (out of order), malformed and foreign datagrams and link timeouts.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import pytest

from duav.fri import codec as C  # noqa: N812
from duav.fri.remote import FAST_KEY, FriConfig, FriRemote, RemoteState, SetpointStatus
from duav.fri.shm import Setpoint
from duav.sim.krc import KrcConfig, KrcSim

T_NS = 1_000_000
KRC = ("127.0.0.1", 50000)
FOREIGN = ("127.0.0.9", 50000)
REMOTE = ("127.0.0.1", 49938)
S = RemoteState


@dataclass
class Shm:
    """The setpoint block as the bridge writes it (what ``read_setpoint`` would copy)."""

    valid: bool = False
    stamp_ns: int = 0
    seq: int = 0
    mode: int = 0
    request: int = 0
    params_version: int = 0
    g_T_h: list[float] = field(default_factory=lambda: [1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0, 0])
    q: list[float] = field(default_factory=lambda: [0.0] * 7)
    cart_stiffness: list[float] = field(default_factory=lambda: [2000.0] * 3 + [200.0] * 3)

    def read(self, sp: Setpoint) -> None:
        if not self.valid:
            return
        sp.valid = True
        sp.stamp_ns, sp.seq, sp.mode = self.stamp_ns, self.seq, self.mode
        sp.request, sp.params_version = self.request, self.params_version
        sp.g_T_h[:] = self.g_T_h
        sp.q[:] = self.q
        sp.cart_stiffness[:] = self.cart_stiffness
        sp.cart_damping[:] = [0.7] * 6
        sp.jnt_stiffness[:] = [1000.0] * 7
        sp.jnt_damping[:] = [0.7] * 7


def _state(r: FriRemote) -> tuple:
    return (r.state, r.setpoint_status, r.rx, r.malformed, r.foreign, r.out_of_order,
            r.seq_gaps, r.timeouts, r.rejected_setpoints, r.stale_cycles, r.krc_aborts,
            r.command_refused, r.quality_exits, r.transitions, r.link_ok, r.request,
            tuple(r.cart.cmd), tuple(r.cart.lin_vel), tuple(r.cart.ang_vel), tuple(r.jnt.cmd),
            tuple(r.jnt.vel), r.msr)


class Twin:
    """KRC sim driving a reference remote (full path) and a compute-ahead remote."""

    def __init__(self, seed: int, late_setpoints: bool) -> None:
        self.rng = random.Random(seed)
        self.late_setpoints = late_setpoints
        self.k = KrcSim(KrcConfig())
        cfg = FriConfig()
        self.ref = FriRemote(cfg)
        self.new = FriRemote(cfg)
        self.sp_ref, self.sp_new = Setpoint(), Setpoint()
        self.shm = Shm()
        self.now = 0
        self.buf = bytearray(2048)
        self.prev = b""
        self.hits = self.replies = self.lagged = 0
        self.max_step_m = 0.0
        self.last_new_p: tuple[float, float, float] | None = None
        self.writes = 0

    # -- the bridge
    def write(self, *, pose: list[float] | None = None, request: int | None = None,
              mode: int | None = None, stiffness: float | None = None) -> None:
        s = self.shm
        s.valid = True
        s.seq += 1
        s.stamp_ns = self.now
        if pose is not None:
            s.g_T_h[:] = pose
        if request is not None:
            s.request = request
        if mode is not None:
            s.mode = mode
        if stiffness is not None:
            s.cart_stiffness[:] = [stiffness] * 3 + [200.0] * 3
            s.params_version += 1
        self.writes += 1

    def krc_pose(self) -> list[float]:
        return [float(x) for x in self.k.T[:3].ravel()]

    def krc_q(self) -> list[float]:
        return [float(x) for x in self.k.q]

    # -- one KRC period
    def cycle(self, answer: bool = True, write=None, disturb: str = "") -> None:
        """``write``: a callable doing a bridge write this period (before the MSR arrives:
        after the previous prepare when ``late_setpoints``, else before it)."""
        d = self.k.on_cycle(self.now)
        if write is not None and self.late_setpoints:
            write()  # lands between prepare and the next MSR
        if d is not None:
            data = bytes(d)
            addr = KRC
            if disturb == "drop":  # lost on the wire: a sequence gap
                data = b""
            elif disturb == "dup" and self.prev:
                data = self.prev  # an old datagram again: out of order
            elif disturb == "short":
                data = data[:-4]
            elif disturb == "id":
                data = data[:6] + b"\x00\x00" + data[8:]
            elif disturb == "foreign":
                addr = FOREIGN
            if disturb != "dup":
                self.prev = bytes(d)
            if data:
                self._deliver(data, addr, answer)
        if write is not None and not self.late_setpoints:
            write()  # lands after the reply, before prepare
        self._prepare()
        self.k.step_dynamics(T_NS * 1e-9)
        self.now += T_NS

    def _deliver(self, data: bytes, addr: tuple[str, int], answer: bool) -> None:
        n = len(data)
        self.buf[:n] = data
        rx = self.now + self.rng.choice((5_000, 40_000, 150_000))
        wall = rx + 3_000
        # the compute-ahead remote, in the loop's order
        k_new = self.new.try_fast(self.buf, n, addr, wall)
        hit = k_new != 0
        if hit:
            sent_new = bytes(self.new.tx)
            self.new.on_sent(rx, rx + 20_000)
            self.new.commit_fast(self.buf)
            # the cycle used the setpoint read at prepare time: give the reference the same
            # one (read_setpoint would have copied the newer one at the MSR's arrival)
            if self.sp_new.seq != self.shm.seq:
                self.lagged += 1
                assert self.shm.seq - self.sp_new.seq <= 1  # one write at most: one period
            sp_ref_src = self.sp_new
        else:
            self.shm.read(self.sp_new)
            k_new = self.new.on_datagram(self.buf, n, addr, rx, wall, self.sp_new)
            sent_new = bytes(self.new.tx) if k_new else b""
            if k_new:
                self.new.on_sent(rx, rx + 20_000)
            sp_ref_src = None
        # the reference: full path
        if sp_ref_src is None:
            self.shm.read(self.sp_ref)
        else:
            _copy_sp(sp_ref_src, self.sp_ref)
        k_ref = self.ref.on_datagram(self.buf, n, addr, rx, wall, self.sp_ref)
        sent_ref = bytes(self.ref.tx) if k_ref else b""
        if k_ref:
            self.ref.on_sent(rx, rx + 20_000)
        assert k_new == k_ref
        assert sent_new == sent_ref, self._diff(sent_new, sent_ref)
        assert _state(self.new) == _state(self.ref)
        if hit:
            self.hits += 1
            # the reply echoes this MSR, in command mode, with the next own sequence number
            cmd = C.CMD_STRUCT.unpack_from(sent_new)
            assert cmd[C.I_REFL_SEQ] == C.MSR_STRUCT.unpack_from(data)[C.I_SEND_SEQ]
            assert cmd[C.I_KRL_INT0 + C.KRL_INT_REMOTE_STATE] == S.CMD
            assert cmd[C.I_KRL_INT0 + C.KRL_INT_REQUEST] == C.KrlRequest.COMMAND
        if k_ref:
            self.replies += 1
            cmd = C.CMD_STRUCT.unpack_from(sent_new)
            p = (cmd[C.CMD_S_CART][3], cmd[C.CMD_S_CART][7], cmd[C.CMD_S_CART][11])
            if self.last_new_p is not None and self.new.state == S.CMD:
                self.max_step_m = max(self.max_step_m, math.dist(p, self.last_new_p))
            self.last_new_p = p
            if answer:
                self.k.on_cmd(sent_ref, REMOTE, self.now + 60_000)

    def _prepare(self) -> None:
        self.shm.read(self.sp_new)
        self.new.prepare(self.sp_new, self.now + 8_000)

    @staticmethod
    def _diff(a: bytes, b: bytes) -> str:
        if not a or not b:
            return f"lengths {len(a)} {len(b)}"
        va, vb = C.CMD_STRUCT.unpack_from(a), C.CMD_STRUCT.unpack_from(b)
        return str([(i, x, y) for i, (x, y) in enumerate(zip(va, vb, strict=True)) if x != y])

    def timeout(self) -> None:
        for _ in range(120):  # the KRC is silent (not even a cycle of it runs)
            self.now += T_NS
        self.new.on_timeout(self.now)
        self.ref.on_timeout(self.now)
        assert _state(self.new) == _state(self.ref)


def _copy_sp(src: Setpoint, dst: Setpoint) -> None:
    for name in Setpoint.__slots__:
        v = getattr(src, name)
        if isinstance(v, list):
            getattr(dst, name)[:] = v
        else:
            setattr(dst, name, v)


def _scenario(t: Twin) -> None:
    rng = t.rng
    disturbs = ("drop", "dup", "short", "id", "foreign")

    def run(n: int, move: float = 0.0, every: int = 1, p_disturb: float = 0.01,
            answer: bool = True, request: int = C.KrlRequest.COMMAND) -> None:
        base = t.krc_pose()
        for i in range(n):
            w = None
            if every and i % every == 0:
                pose = list(base)
                pose[11] += move * math.sin(i * 0.01)
                pose[3] += move * 0.5 * math.cos(i * 0.013)

                def w(pose: list[float] = pose) -> None:
                    t.write(pose=pose, request=request)
            d = rng.choice(disturbs) if rng.random() < p_disturb else ""
            t.cycle(answer=answer, write=w, disturb=d)

    run(50, request=C.KrlRequest.MONITOR)  # monitor
    run(400, move=0.0)  # handshake into command mode
    assert t.new.state == S.CMD
    run(1500, move=0.05, every=1)  # tracking, a setpoint every cycle
    run(800, move=0.05, every=7, p_disturb=0.03)  # every 7 cycles, more disturbances
    # a far setpoint (rejected) and a NaN one
    far = t.krc_pose()
    far[3] += 0.9
    t.cycle(write=lambda: t.write(pose=far))
    nan = t.krc_pose()
    nan[7] = float("nan")
    t.cycle(write=lambda: t.write(pose=nan))
    run(100, move=0.02, every=3)
    # stale: no writes -> HOLD (after stale_ms) -> SETTLE (after hold_ms)
    run(600, every=0)
    assert t.new.setpoint_status == SetpointStatus.SETTLE
    run(200, move=0.02, every=2)
    # quality drop: unanswered cycles -> quality falls, command mode ends (BAD)
    run(20, answer=False, every=1)
    run(600, move=0.02, every=1)  # recovers, back to command mode
    # stiffness change (applied in command mode by the full path)
    t.cycle(write=lambda: t.write(stiffness=1500.0))
    run(200, move=0.02, every=1)
    # request monitor -> ENDCMD -> MON, then joint impedance via monitor mode
    run(200, request=C.KrlRequest.MONITOR)
    assert t.new.state == S.MON
    q = t.krc_q()
    t.cycle(write=lambda: t.write(mode=30, request=C.KrlRequest.MONITOR))
    run(100, request=C.KrlRequest.MONITOR, every=0)
    for i in range(1500):  # joint impedance, joint setpoints
        qi = list(q)
        qi[0] += 0.05 * math.sin(i * 0.01)
        t.shm.q[:] = qi
        d = rng.choice(disturbs) if rng.random() < 0.01 else ""
        t.cycle(write=(lambda: t.write(request=C.KrlRequest.COMMAND)) if i % 2 == 0 else None,
                disturb=d)
    t.timeout()  # link lost: INIT, re-synchronised through MON
    for _ in range(300):
        t.cycle(write=lambda: t.write(request=C.KrlRequest.COMMAND))
    t.cycle(write=lambda: t.write(mode=20, request=C.KrlRequest.MONITOR))
    run(300, request=C.KrlRequest.MONITOR)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_same_bytes_as_full_path_when_setpoints_arrive_before_prepare(seed: int) -> None:
    t = Twin(seed, late_setpoints=False)
    _scenario(t)
    assert t.k.trips == 0, t.k.stats()
    assert t.lagged == 0
    # most command-mode replies were prepared; the full path took the rest
    assert t.hits > 0.5 * t.replies, (t.hits, t.replies)
    assert t.new.fast_hits == t.hits
    assert t.max_step_m <= FriConfig().limiter.max_lin_vel_m_s * 1e-3 * (1 + 1e-6)


@pytest.mark.parametrize("seed", [4, 5])
def test_a_setpoint_arriving_just_before_the_msr_is_used_one_period_later(seed: int) -> None:
    """Every write lands between ``prepare`` and the MSR: a prepared reply uses the setpoint
    of one write earlier (the reference, given that one, sends the same bytes; the lag is
    asserted to be a single write = one period), and the step limit holds."""
    t = Twin(seed, late_setpoints=True)
    _scenario(t)
    assert t.k.trips == 0, t.k.stats()
    assert t.lagged > 0
    assert t.hits > 0.5 * t.replies, (t.hits, t.replies)
    assert t.max_step_m <= FriConfig().limiter.max_lin_vel_m_s * 1e-3 * (1 + 1e-6)


def _prepared(seed: int = 7, far: bool = False) -> tuple[Twin, bytes]:
    """A twin in command mode with a reply prepared; ``far``: for a setpoint that the prepare
    rejected (its count must be undone when the reply is not used)."""
    t = Twin(seed, late_setpoints=False)
    for _ in range(400):
        t.cycle(write=lambda: t.write(pose=t.krc_pose(), request=C.KrlRequest.COMMAND))
    if far:
        pose = t.krc_pose()
        pose[3] += 0.9
        t.cycle(write=lambda: t.write(pose=pose))
        assert t.new.rejected_setpoints == t.ref.rejected_setpoints + 1
    assert t.new.state == S.CMD and t.new._prepared
    d = t.k.on_cycle(t.now)
    assert d is not None
    return t, bytes(d)


def _patch(data: bytes, offset: int, fmt: str, value: float | int) -> bytes:
    b = bytearray(data)
    import struct
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


_SEQ, _KRL, _STATE, _QUAL, _DT, _POWER = 0, 132, 144, 146, 148, 180


@pytest.mark.parametrize("far", [False, True])
@pytest.mark.parametrize("what", ["seq+1", "seq-1", "seq+0", "state", "quality", "power",
                                  "krl", "dt", "size", "id", "foreign", "stale", "shutdown"])
def test_fast_path_refuses_any_msr_it_was_not_prepared_for(what: str, far: bool) -> None:
    t, d = _prepared(far=far)
    r = t.new
    seq = FAST_KEY.unpack_from(d)[0]
    wall = t.now + 5_000
    addr, n = KRC, len(d)
    if what == "seq+1":
        d = _patch(d, _SEQ, "<H", (seq + 1) & 0xFFFF)  # a gap
    elif what == "seq-1":
        d = _patch(d, _SEQ, "<H", (seq - 1) & 0xFFFF)
    elif what == "seq+0":
        d = _patch(d, _SEQ, "<H", (seq - 1) & 0xFFFF)
        d = _patch(d, _SEQ, "<H", seq)
        assert r.try_fast(bytearray(d), n, addr, wall) == C.CMD_SIZE  # control: it is taken
        return
    elif what == "state":
        d = _patch(d, _STATE, "<H", C.FriState.MON)
    elif what == "quality":
        d = _patch(d, _QUAL, "<H", C.FriQuality.BAD)
    elif what == "power":
        d = _patch(d, _POWER, "<H", 0)
    elif what == "krl":
        d = _patch(d, _KRL, "<i", C.KrlState.MONITOR)
    elif what == "dt":
        d = _patch(d, _DT, "<f", 0.002)
    elif what == "size":
        n -= 1
    elif what == "id":
        d = _patch(d, 6, "<H", C.CMD_ID)
    elif what == "foreign":
        addr = FOREIGN
    elif what == "stale":
        wall = t.shm.stamp_ns + int(FriConfig().limiter.stale_ms * 1e6) + 1
    elif what == "shutdown":
        r.shutdown()
    assert r.try_fast(bytearray(d), n, addr, wall) == 0
    # the full path then answers exactly as a remote that never prepared anything
    t.buf[:n] = d[:n]
    if what == "shutdown":
        t.ref.shutdown()
    t.shm.read(t.sp_new)
    t.shm.read(t.sp_ref)
    k_new = r.on_datagram(t.buf, n, addr, t.now, wall, t.sp_new)
    k_ref = t.ref.on_datagram(t.buf, n, addr, t.now, wall, t.sp_ref)
    assert k_new == k_ref
    if k_new:
        assert bytes(r.tx) == bytes(t.ref.tx)
    assert _state(r) == _state(t.ref)


def test_prepared_reply_is_the_full_paths_reply_to_the_expected_msr() -> None:
    t, d = _prepared()
    r = t.new
    assert r.try_fast(bytearray(d), len(d), KRC, t.now + 5_000) == C.CMD_SIZE
    cmd = C.CMD_STRUCT.unpack_from(r.tx)
    assert cmd[C.I_REFL_SEQ] == C.MSR_STRUCT.unpack_from(d)[C.I_SEND_SEQ]
    assert cmd[C.I_SEND_SEQ] == (C.CMD_STRUCT.unpack_from(t.ref.tx)[C.I_SEND_SEQ] + 1) & 0xFFFF


def test_no_prepare_outside_command_mode_or_when_disabled() -> None:
    t = Twin(8, late_setpoints=False)
    for _ in range(30):
        t.cycle(write=lambda: t.write(pose=t.krc_pose(), request=C.KrlRequest.MONITOR))
        assert not t.new._prepared and t.new.state in (S.INIT, S.MON)
    off = FriRemote(FriConfig(compute_ahead=False))
    assert off.cfg.compute_ahead is False  # the loop then never calls prepare
