"""FRI 1.0 remote: state machine (thesis fig. 3.5), handshake, safety limiter, statistics.

:class:`FriRemote` is a pure step object (no sockets, no clocks of its own): the realtime loop
(:mod:`duav.fri.loop`) calls, per received datagram,

    n = remote.on_datagram(buf, nbytes, addr, recv_ns, now_wall_ns, setpoint)
    if n: sock.sendto(remote.tx, addr); remote.on_sent(recv_ns, sent_ns)

and ``remote.on_timeout(now_ns)`` when ``recvfrom`` timed out.  Everything per cycle is plain
Python floats on preallocated lists.

States (:class:`RemoteState`) and transitions::

    IDLE --open--> INIT --first valid MSR--> MON --command requested, KRC monitoring, power,
    quality >= min--> PRECMD --KRC reports CMD--> CMD --stop / mode change / quality <= BAD /
    shutdown--> ENDCMD --KRC reports MON--> INIT --> MON;  MON --mode change--> INIT;
    any --close requested--> (ENDCMD) --> KILL --KRC closed or silent--> IDLE;
    any --KRC silent > recv_timeout--> INIT (link lost: no command until MON again).

Handshake (KRL convention, docs/fri.md): the remote writes the control strategy 10/20/30 into
``cmd.krl.intData[14]``, its request (10 monitor, 20 command, 30 close) into ``intData[15]`` and
its state into ``intData[13]``; the KRC reports its KRL state in ``msr.krl.intData[15]``.
Whenever the state is not CMD, or the KRC is not in command mode, or ``power == 0`` the command
mirrors the measured pose (``cartPos = msrCartPos``, ``jntPos = cmdJntPos + offset``); if the
KRC still reports command mode (sync lost, e.g. after a timeout) it mirrors the KRC's commanded
pose ``cmdCartPos`` instead, so that re-synchronising never makes a commanded step.
"""

from __future__ import annotations

import math
import struct
from enum import IntEnum

from pydantic import BaseModel, ConfigDict, Field

from duav.fri import codec as C  # noqa: N812
from duav.fri.limiter import CartesianLimiter, JointLimiter, LimiterConfig, TargetCheck
from duav.fri.shm import Setpoint

Vec6 = tuple[float, float, float, float, float, float]
Vec7 = tuple[float, float, float, float, float, float, float]


class RemoteState(IntEnum):
    IDLE = 0
    INIT = 1
    MON = 2
    PRECMD = 3
    CMD = 4
    ENDCMD = 5
    KILL = 6


class SetpointStatus(IntEnum):
    """What the command followed this cycle."""

    NONE = 0  # not commanding (mirror)
    FRESH = 1  # a fresh setpoint
    HOLD = 2  # stale: holding the last command
    SETTLE = 3  # stale for long: settling onto the measured pose
    REJECTED = 4  # the setpoint was rejected this cycle, previous target kept


class FriConfig(BaseModel):
    """Configuration of the FRI remote and its realtime loop (node params)."""

    model_config = ConfigDict(extra="forbid")

    listen_host: str = "0.0.0.0"
    port: int = Field(C.DEFAULT_PORT, ge=0, le=65535)
    """UDP port to bind (0: ephemeral, for tests)."""
    krc_host: str = "127.0.0.1"
    """Only datagrams from this IP are accepted."""
    krc_port: int | None = Field(None, ge=1, le=65535)
    """If set, the source port must match too."""
    control_mode: C.ControlMode = C.ControlMode.CART_IMPEDANCE
    cart_stiffness: Vec6 = (2000.0, 2000.0, 2000.0, 200.0, 200.0, 200.0)
    cart_damping: Vec6 = (0.7, 0.7, 0.7, 0.7, 0.7, 0.7)
    jnt_stiffness: Vec7 = (1000.0,) * 7
    jnt_damping: Vec7 = (0.7,) * 7
    autostart: bool = True
    """Start in INIT (connect) rather than IDLE."""
    auto_command: bool = False
    """Request command mode without a setpoint block request (tests/bench)."""
    min_quality_to_command: C.FriQuality = C.FriQuality.OK
    exit_quality: C.FriQuality = C.FriQuality.BAD
    """In CMD, quality at or below this -> ENDCMD."""
    recv_timeout_s: float = Field(0.1, gt=0.0, le=10.0)
    precmd_timeout_s: float = Field(2.0, gt=0.0, le=60.0)
    retry_holdoff_s: float = Field(2.0, ge=0.0, le=600.0)
    late_us: float = Field(500.0, gt=0.0)
    """A reply whose receive->send latency exceeds this is counted late."""
    hist_bin_us: float = Field(5.0, gt=0.0)
    hist_bins: int = Field(400, ge=10, le=100_000)
    limiter: LimiterConfig = LimiterConfig()
    shm_name: str = "duav_fri"
    recv_buffer_bytes: int = Field(2048, ge=1024)
    sndrcv_sock_buf: int = Field(65536, ge=4096)
    compute_ahead: bool = True
    """After each reply in steady command mode, prepare the next CMD (:meth:`FriRemote.prepare`)
    so that the expected next MSR is answered after a header check only (False: every reply
    takes the full decode/step/encode path, as before)."""


# Limits on parameters arriving through the setpoint block.
_CART_STIFF_MAX = (5000.0, 5000.0, 5000.0, 300.0, 300.0, 300.0)
_JNT_STIFF_MAX = 5000.0

#: What a prepared reply assumes of the next MSR, unpacked in one call from its first 182 bytes:
#: sendSeqCount, packetSize, datagramId, krl.intData[15] (KRL state), intf.state,
#: intf.quality, intf.desiredMsrSampleTime, robot.power -- every MSR field that the state
#: machine and the encoder read in steady command mode.
FAST_KEY = struct.Struct("<H2xHH124xi8xHHf28xH")
assert FAST_KEY.size == 182
_REFL = struct.Struct("<H")  # cmd head.reflSeqCount at byte 2
_P_NONE, _P_FRESH, _P_HOLD, _P_SETTLE = 0, 1, 2, 3


class FriRemote:
    """The remote side of FRI 1.0 as a pure per-datagram step object (see module docstring).

    Attributes (read by the loop for the arm-state record; all plain ints/floats/lists)
    ----------
    state : RemoteState
    tx : memoryview of the CMD datagram to send after a non-zero :meth:`on_datagram`
    msr : tuple of the last accepted MSR values (``codec.MSR_*`` indices) or None
    counters : rx, tx, malformed, foreign, out_of_order, seq_gaps, late, timeouts,
        rejected_setpoints, stale_cycles, krc_aborts, command_refused, quality_exits
    hist : list[int] receive->send latency histogram, ``hist_bin_us`` bins, last = overflow
    """

    def __init__(self, cfg: FriConfig) -> None:
        self.cfg = cfg
        self.state = RemoteState.INIT if cfg.autostart else RemoteState.IDLE
        self.mode = C.ControlMode(cfg.control_mode)
        self.flags = C.FLAGS_FOR_MODE[self.mode]
        self.writer = C.CmdWriter()
        self.tx = self.writer.view
        self.cart = CartesianLimiter(cfg.limiter)
        self.jnt = JointLimiter(cfg.limiter)
        self.cart_stiffness = list(cfg.cart_stiffness)
        self.cart_damping = list(cfg.cart_damping)
        self.jnt_stiffness = list(cfg.jnt_stiffness)
        self.jnt_damping = list(cfg.jnt_damping)
        self._target_cart = [0.0] * 12
        self._target_jnt = [0.0] * 7
        self._hold_cart = [0.0] * 12
        self._hold_jnt = [0.0] * 7
        self._mirror_jnt = [0.0] * 7
        self._have_target = False
        self._last_sp_seq = -1
        self._params_version = 0
        self._stale_since_ns = 0
        self._settling = False
        self.setpoint_status = SetpointStatus.NONE
        self.msr: tuple[float | int, ...] | None = None
        self.link_ok = False
        self._last_seq = -1
        self._tx_seq = 0
        self._state_since_ns = 0
        self._holdoff_until_ns = 0
        self._shutdown = False
        self.finished = False
        self.request = C.KrlRequest.MONITOR
        # statistics
        self.rx = self.tx_count = self.malformed = self.foreign = 0
        self.out_of_order = self.seq_gaps = self.late = self.timeouts = 0
        self.rejected_setpoints = self.stale_cycles = self.krc_aborts = 0
        self.command_refused = self.quality_exits = self.send_errors = 0
        self.hist = [0] * cfg.hist_bins
        self._bin_ns = cfg.hist_bin_us * 1000.0
        self._late_ns = cfg.late_us * 1000.0
        self.latency_us = 0.0
        self.latency_max_us = 0.0
        self.transitions = 0
        self._init_writer()
        # compute-ahead (prepare / try_fast / commit_fast): the prepared reply, what it
        # assumes, and the state from before it was prepared (restored on a miss)
        self._krc_host = cfg.krc_host
        self._krc_port = cfg.krc_port
        self._stale_ns = cfg.limiter.stale_ms * 1e6
        self._hold_ns = cfg.limiter.hold_ms * 1e6
        self._prepared = _P_NONE
        self._p_key: tuple[float | int, ...] = ()
        self._p_valid = False
        self._p_stamp = 0
        self.fast_hits = self.fast_misses = 0
        self._s_values: list[float | int] = list(self.writer.values)
        self._s_buf = bytearray(C.CMD_SIZE)
        self._s_cart = [0.0] * 18  # cmd 12, lin_vel 3, ang_vel 3
        self._s_jnt = [0.0] * 14  # cmd 7, vel 7
        self._s_targets = [0.0] * 38  # target_cart, hold_cart, target_jnt, hold_jnt
        self._s_clamped = 0
        self._s_have_target = False
        self._s_last_sp_seq = -1
        self._s_stale_since_ns = 0
        self._s_settling = False
        self._s_status = SetpointStatus.NONE
        self._s_stale_cycles = 0
        self._s_rejected = 0
        self._s_tx_seq = 0
        self._s_request = C.KrlRequest.MONITOR

    # ------------------------------------------------------------------ control API

    def shutdown(self) -> None:
        """Leave command mode cleanly (ENDCMD) and then report :attr:`finished`."""
        self._shutdown = True
        if self._prepared:
            self._restore()
        if self.state in (RemoteState.IDLE, RemoteState.INIT, RemoteState.MON, RemoteState.KILL):
            self.finished = True

    def _set_state(self, s: RemoteState, now_ns: int) -> None:
        if s != self.state:
            self.state = s
            self._state_since_ns = now_ns
            self.transitions += 1

    def _init_writer(self) -> None:
        v = self.writer.values
        v[C.CMD_I_FLAGS] = self.flags
        v[C.I_KRL_INT0 + C.KRL_INT_STRATEGY] = int(self.mode)
        v[C.CMD_S_CART_STIFF] = self.cart_stiffness
        v[C.CMD_S_CART_DAMP] = self.cart_damping
        v[C.CMD_S_JNT_STIFF] = self.jnt_stiffness
        v[C.CMD_S_JNT_DAMP] = self.jnt_damping

    # ------------------------------------------------------------------ statistics

    def on_sent(self, recv_ns: int, sent_ns: int) -> None:
        """Record the receive->send latency of the reply just sent."""
        d = sent_ns - recv_ns
        self.tx_count += 1
        b = int(d / self._bin_ns)
        h = self.hist
        if b >= len(h):
            b = len(h) - 1
        elif b < 0:
            b = 0
        h[b] += 1
        us = d * 1e-3
        self.latency_us = us
        if us > self.latency_max_us:
            self.latency_max_us = us
        if d > self._late_ns:
            self.late += 1

    def latency_percentile_us(self, q: float) -> float:
        """Percentile ``q`` (0..100) of the reply latency from the histogram (bin upper edge)."""
        n = sum(self.hist)
        if n == 0:
            return float("nan")
        k = q / 100.0 * n
        c = 0
        for i, h in enumerate(self.hist):
            c += h
            if c >= k:
                return (i + 1) * self.cfg.hist_bin_us
        return len(self.hist) * self.cfg.hist_bin_us

    def on_timeout(self, now_ns: int) -> None:
        """``recvfrom`` timed out: the KRC stopped sending (recv_timeout_s)."""
        if self._prepared:
            self._restore()
        was_ok = self.link_ok
        self._last_seq = -1
        if self.state == RemoteState.KILL:
            self._set_state(RemoteState.IDLE, now_ns)
        elif self.state != RemoteState.IDLE:
            self._set_state(RemoteState.INIT, now_ns)
        self.link_ok = False
        if was_ok:
            self.timeouts += 1  # counted once per outage, after the state changed
        if self._shutdown:
            self.finished = True

    # ------------------------------------------------------------------ per datagram

    def on_datagram(
        self,
        buf: bytearray | memoryview,
        nbytes: int,
        addr: tuple[str, int],
        recv_ns: int,
        now_wall_ns: int,
        sp: Setpoint,
    ) -> int:
        """Process one received datagram; returns the number of bytes to send (0 = none).

        Filter and decode the MSR (:meth:`_accept`), step the state machine on what the KRC
        reports and what the setpoint asks (:meth:`_step`), then fill in and encode the CMD
        (:meth:`_encode`).

        Parameters
        ----------
        buf, nbytes : the receive buffer and the datagram length (``recvfrom_into``)
        addr : source address
        recv_ns : monotonic receive time [ns] (state timers, latency)
        now_wall_ns : ``time.time_ns()`` now, compared with ``sp.stamp_ns`` for staleness
        sp : the setpoint read from shared memory this cycle (``sp.valid`` False if none)
        """
        if self._prepared:
            self._restore()  # a prepared reply that was not used: back to the state before it
        m = self._accept(buf, nbytes, addr)
        if m is None:
            return 0
        st = self._step(m, sp, recv_ns)
        if st is None:
            return 0
        return self._encode(m, sp, now_wall_ns, st)

    def _accept(self, buf: bytearray | memoryview, nbytes: int, addr: tuple[str, int]
                ) -> tuple[float | int, ...] | None:
        """The decoded MSR, or None for a foreign, malformed or out-of-order datagram
        (counted); sequence gaps are counted and the link is marked alive."""
        cfg = self.cfg
        if addr[0] != cfg.krc_host or (cfg.krc_port is not None and addr[1] != cfg.krc_port):
            self.foreign += 1
            return None
        if C.validate_msr(buf, nbytes) != C.Reject.OK:
            self.malformed += 1
            return None
        m = C.MSR_STRUCT.unpack_from(buf)
        seq = m[C.I_SEND_SEQ]
        if self._last_seq >= 0:
            d = C.seq_diff(seq, self._last_seq)
            if d <= 0:
                self.out_of_order += 1
                return None
            if d > 1:
                self.seq_gaps += d - 1
        self._last_seq = seq
        self.rx += 1
        self.msr = m
        self.link_ok = True
        return m

    def _step(self, m: tuple[float | int, ...], sp: Setpoint, recv_ns: int
              ) -> RemoteState | None:
        """Advance the state machine; the new state, or None when IDLE stays silent."""
        cfg = self.cfg
        fri_state = m[C.MSR_I_STATE]
        quality = m[C.MSR_I_QUALITY]
        power = m[C.MSR_I_POWER]
        krl = m[C.I_KRL_INT0 + C.KRL_INT_STATE]
        request = sp.request if sp.valid else 0
        if cfg.auto_command and request == 0:
            request = int(C.KrlRequest.COMMAND)
        if sp.valid and sp.params_version != self._params_version:
            self._apply_params(sp)
        want_mode = self.mode
        if sp.valid and sp.mode in (10, 20, 30):
            want_mode = C.ControlMode(sp.mode)
        want_close = request == C.KrlRequest.CLOSE
        want_cmd = (request == C.KrlRequest.COMMAND and not self._shutdown and not want_close)

        st = self.state
        S = RemoteState
        if st == S.IDLE:
            if want_close or self._shutdown:
                return None
            self._set_state(S.INIT, recv_ns)
            st = S.INIT
        if st == S.INIT:
            self.mode = want_mode
            self.flags = C.FLAGS_FOR_MODE[self.mode]
            self._init_writer()
            self._set_state(S.MON, recv_ns)
            st = S.MON
        elif st == S.MON:
            if want_close:
                self._set_state(S.KILL, recv_ns)
            elif want_mode != self.mode:
                self._set_state(S.INIT, recv_ns)  # flags change only in monitor mode
            elif (want_cmd and recv_ns >= self._holdoff_until_ns and power != 0
                  and quality >= cfg.min_quality_to_command and fri_state == C.FriState.MON
                  and krl == C.KrlState.MONITOR):
                self._set_state(S.PRECMD, recv_ns)
            st = self.state
        elif st == S.PRECMD:
            if not want_cmd or want_mode != self.mode or quality <= cfg.exit_quality:
                self._set_state(S.ENDCMD, recv_ns)
            elif fri_state == C.FriState.CMD and krl == C.KrlState.COMMAND and power != 0:
                self._set_state(S.CMD, recv_ns)
                self._have_target = False
                self._stale_since_ns = 0
                self._settling = False
            elif recv_ns - self._state_since_ns > cfg.precmd_timeout_s * 1e9:
                self.command_refused += 1
                self._holdoff_until_ns = recv_ns + int(cfg.retry_holdoff_s * 1e9)
                self._set_state(S.ENDCMD, recv_ns)
            st = self.state
        elif st == S.CMD:
            if fri_state != C.FriState.CMD or power == 0 or krl != C.KrlState.COMMAND:
                self.krc_aborts += 1  # the KRC left command mode by itself
                self._holdoff_until_ns = recv_ns + int(cfg.retry_holdoff_s * 1e9)
                self._set_state(S.ENDCMD, recv_ns)
            elif quality <= cfg.exit_quality:
                self.quality_exits += 1
                self._set_state(S.ENDCMD, recv_ns)
            elif not want_cmd or want_mode != self.mode:
                self._set_state(S.ENDCMD, recv_ns)
            st = self.state
        if st == S.ENDCMD and fri_state != C.FriState.CMD and krl != C.KrlState.COMMAND:
            if want_close:
                self._set_state(S.KILL, recv_ns)
            else:
                self._set_state(S.INIT, recv_ns)
                if self._shutdown:
                    self.finished = True
            st = self.state
        if st == S.KILL and krl == C.KrlState.CLOSED:
            self._set_state(S.IDLE, recv_ns)
            st = S.IDLE
        if self._shutdown and st in (S.INIT, S.MON, S.IDLE, S.KILL):
            self.finished = True
        return st

    def _encode(self, m: tuple[float | int, ...], sp: Setpoint, now_wall_ns: int,
                st: RemoteState) -> int:
        """Command values for state ``st`` (mirror, or the limited setpoint) into the CMD."""
        S = RemoteState
        fri_state = m[C.MSR_I_STATE]
        dt = m[C.MSR_I_MSR_T]
        if not (1e-4 <= dt <= 0.2):
            dt = 1e-3
        v = self.writer.values
        commanding = (st == S.CMD or st == S.ENDCMD) and fri_state == C.FriState.CMD \
            and m[C.MSR_I_POWER] != 0
        if not commanding:
            self._mirror(m)
            self.setpoint_status = SetpointStatus.NONE
        elif self.mode == C.ControlMode.CART_IMPEDANCE:
            self._command_cart(m, sp, now_wall_ns, dt, st == S.ENDCMD)
        else:
            self._command_jnt(m, sp, now_wall_ns, dt, st == S.ENDCMD)
        v[C.CMD_S_CART] = self.cart.cmd
        v[C.CMD_S_JNT] = self.jnt.cmd

        if st == S.PRECMD or st == S.CMD:
            req = C.KrlRequest.COMMAND
        elif st == S.KILL:
            req = C.KrlRequest.CLOSE
        else:
            req = C.KrlRequest.MONITOR
        self.request = req
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF
        v[C.I_SEND_SEQ] = self._tx_seq
        v[C.I_REFL_SEQ] = m[C.I_SEND_SEQ]
        v[C.I_KRL_INT0 + C.KRL_INT_REQUEST] = int(req)
        v[C.I_KRL_INT0 + C.KRL_INT_REMOTE_STATE] = int(st)
        C.CMD_STRUCT.pack_into(self.writer.buf, 0, *v)
        return C.CMD_SIZE


    # ------------------------------------------------------------------ compute-ahead

    def prepare(self, sp: Setpoint, now_wall_ns: int) -> bool:
        """After a reply, compute the reply to the expected next MSR (steady command mode).

        The expected next MSR is the last accepted one with ``sendSeqCount + 1`` and the same
        KRL state, FRI state, quality, sample time and power (:data:`FAST_KEY`).  For it, the
        state machine stays in CMD without side effects, and :meth:`_encode` -- run here, the
        same function as on the full path -- depends on nothing else of the MSR.  The reply is
        packed into :attr:`tx` and the state it advanced (limiter, targets, counters, sequence)
        is kept; the state before it is saved and restored by the next :meth:`on_datagram` /
        :meth:`on_timeout` / :meth:`shutdown` if the reply is not used.

        Only steady cycles are prepared: state CMD, KRC commanding, no transition pending, no
        new stiffness/damping, and a setpoint status of FRESH/REJECTED, HOLD after its first
        stale cycle, or SETTLE after its first settling cycle (the first ones read the receive
        time or the measured pose).  The setpoint ``sp`` is the one in shared memory *now*,
        after the reply: a cycle answered by :meth:`try_fast` uses the setpoint of the end of
        the previous cycle instead of the one at its MSR's arrival -- at most one period
        older; a setpoint is never skipped that the full path would have used for longer.

        Parameters
        ----------
        sp : the setpoint just read from shared memory
        now_wall_ns : ``time.time_ns()`` of the last MSR's arrival; the next one is predicted
            one sample time later (only the hit rate depends on the prediction: the receive
            time is checked by :meth:`try_fast`)

        Returns
        -------
        bool
            True if a reply is prepared.
        """
        if self._prepared or self.state != RemoteState.CMD or self.msr is None:
            return False
        m = self.msr
        if (m[C.MSR_I_STATE] != C.FriState.CMD or m[C.MSR_I_POWER] == 0
                or m[C.I_KRL_INT0 + C.KRL_INT_STATE] != C.KrlState.COMMAND
                or m[C.MSR_I_QUALITY] <= self.cfg.exit_quality or self._shutdown):
            return False
        request = sp.request if sp.valid else 0
        if self.cfg.auto_command and request == 0:
            request = C.KrlRequest.COMMAND
        if request != C.KrlRequest.COMMAND:
            return False
        if sp.valid and (sp.params_version != self._params_version
                         or (sp.mode in (10, 20, 30) and sp.mode != self.mode)):
            return False
        self._save()
        dt = m[C.MSR_I_MSR_T]
        if not (1e-4 <= dt <= 0.2):
            dt = 1e-3
        self._encode(m, sp, now_wall_ns + int(dt * 1e9), RemoteState.CMD)
        status = self.setpoint_status
        if status == SetpointStatus.FRESH or status == SetpointStatus.REJECTED:
            kind = _P_FRESH
        elif status == SetpointStatus.HOLD and self._s_stale_since_ns != 0:
            kind = _P_HOLD
        elif status == SetpointStatus.SETTLE and self._s_settling:
            kind = _P_SETTLE
        else:
            self._restore()
            return False
        nxt = (m[C.I_SEND_SEQ] + 1) & 0xFFFF
        self.writer.values[C.I_REFL_SEQ] = nxt
        _REFL.pack_into(self.writer.buf, 2, nxt)
        self._p_key = (nxt, C.MSR_SIZE, C.MSR_ID, m[C.I_KRL_INT0 + C.KRL_INT_STATE],
                       m[C.MSR_I_STATE], m[C.MSR_I_QUALITY], m[C.MSR_I_MSR_T], m[C.MSR_I_POWER])
        self._p_valid = sp.valid
        self._p_stamp = sp.stamp_ns
        self._prepared = kind
        return True

    def try_fast(self, buf: bytearray | memoryview, nbytes: int, addr: tuple[str, int],
                 now_wall_ns: int) -> int:
        """The prepared reply's size if this datagram is the MSR it was prepared for, else 0.

        Checks the size, the sender, :data:`FAST_KEY` (exact next sequence number, header,
        KRL/FRI state, quality, sample time, power) and that the setpoint status the reply
        assumed holds at ``now_wall_ns``.  Changes nothing: after a non-zero return send
        :attr:`tx` and call :meth:`commit_fast`; after 0 call :meth:`on_datagram` (the full
        path, which first restores the state from before :meth:`prepare`).

        Parameters
        ----------
        buf, nbytes : the receive buffer and the datagram length
        addr : source address
        now_wall_ns : ``time.time_ns()`` at the datagram's arrival (setpoint staleness)
        """
        kind = self._prepared
        if not kind or nbytes != C.MSR_SIZE or addr[0] != self._krc_host or (
                self._krc_port is not None and addr[1] != self._krc_port):
            return 0
        if FAST_KEY.unpack_from(buf) != self._p_key:
            return 0
        fresh = self._p_valid and now_wall_ns - self._p_stamp <= self._stale_ns
        if kind == _P_FRESH:
            return C.CMD_SIZE if fresh else 0
        if fresh:
            return 0
        held = now_wall_ns - self._stale_since_ns <= self._hold_ns
        if held == (kind == _P_HOLD):
            return C.CMD_SIZE
        return 0

    def commit_fast(self, buf: bytearray | memoryview) -> None:
        """Book the MSR answered by the prepared reply (after the send): what
        :meth:`_accept` does for it (decode for the arm state, sequence, link alive)."""
        m = C.MSR_STRUCT.unpack_from(buf)
        self._prepared = _P_NONE
        self._last_seq = m[C.I_SEND_SEQ]
        self.rx += 1
        self.msr = m
        self.link_ok = True
        self.fast_hits += 1

    def _save(self) -> None:
        v = self.writer.values
        self._s_values[:] = v
        self._s_buf[:] = self.writer.buf
        cart, jnt, s = self.cart, self.jnt, self._s_cart
        s[0:12] = cart.cmd
        s[12:15] = cart.lin_vel
        s[15:18] = cart.ang_vel
        self._s_clamped = cart.clamped_count
        self._s_jnt[0:7] = jnt.cmd
        self._s_jnt[7:14] = jnt.vel
        t = self._s_targets
        t[0:12] = self._target_cart
        t[12:24] = self._hold_cart
        t[24:31] = self._target_jnt
        t[31:38] = self._hold_jnt
        self._s_have_target = self._have_target
        self._s_last_sp_seq = self._last_sp_seq
        self._s_stale_since_ns = self._stale_since_ns
        self._s_settling = self._settling
        self._s_status = self.setpoint_status
        self._s_stale_cycles = self.stale_cycles
        self._s_rejected = self.rejected_setpoints
        self._s_tx_seq = self._tx_seq
        self._s_request = self.request

    def _restore(self) -> None:
        """Undo :meth:`prepare` (its reply was not used)."""
        self._prepared = _P_NONE
        self.fast_misses += 1
        self.writer.values[:] = self._s_values
        self.writer.buf[:] = self._s_buf
        cart, jnt, s = self.cart, self.jnt, self._s_cart
        cart.cmd[:] = s[0:12]
        cart.lin_vel[:] = s[12:15]
        cart.ang_vel[:] = s[15:18]
        cart.clamped_count = self._s_clamped
        jnt.cmd[:] = self._s_jnt[0:7]
        jnt.vel[:] = self._s_jnt[7:14]
        t = self._s_targets
        self._target_cart[:] = t[0:12]
        self._hold_cart[:] = t[12:24]
        self._target_jnt[:] = t[24:31]
        self._hold_jnt[:] = t[31:38]
        self._have_target = self._s_have_target
        self._last_sp_seq = self._s_last_sp_seq
        self._stale_since_ns = self._s_stale_since_ns
        self._settling = self._s_settling
        self.setpoint_status = self._s_status
        self.stale_cycles = self._s_stale_cycles
        self.rejected_setpoints = self._s_rejected
        self._tx_seq = self._s_tx_seq
        self.request = self._s_request

    # ------------------------------------------------------------------ helpers

    def _mirror(self, m: tuple[float | int, ...]) -> None:
        # KRC in monitor mode: mirror the measured pose (friStart needs cmd == msr).  KRC still
        # in command mode (we lost sync, or are ending): mirror its *commanded* pose, which is
        # continuous with what it has, so the mirror itself never makes a commanded step.
        if m[C.MSR_I_STATE] == C.FriState.CMD:
            self.cart.reset(m[C.MSR_S_CMD_CART])
        else:
            self.cart.reset(m[C.MSR_S_MSR_CART])
        j = self._mirror_jnt
        o1 = C.MSR_S_CMD_JNT.start
        o2 = C.MSR_S_CMD_JNT_OFS.start
        for i in range(7):
            j[i] = m[o1 + i] + m[o2 + i]
        self.jnt.reset(j)
        self._have_target = False

    def _staleness(self, sp: Setpoint, now_wall_ns: int) -> SetpointStatus:
        lim = self.cfg.limiter
        if sp.valid and now_wall_ns - sp.stamp_ns <= lim.stale_ms * 1e6:
            self._stale_since_ns = 0
            self._settling = False
            return SetpointStatus.FRESH
        self.stale_cycles += 1
        if self._stale_since_ns == 0:
            self._stale_since_ns = now_wall_ns
            return SetpointStatus.HOLD
        if now_wall_ns - self._stale_since_ns <= lim.hold_ms * 1e6:
            return SetpointStatus.HOLD
        return SetpointStatus.SETTLE

    def _command_cart(self, m: tuple[float | int, ...], sp: Setpoint, now_wall_ns: int,
                      dt: float, ending: bool) -> None:
        lim = self.cart
        if not self._have_target:
            self._target_cart[:] = lim.cmd
            self._hold_cart[:] = lim.cmd
            self._have_target = True
        status = SetpointStatus.HOLD if ending else self._staleness(sp, now_wall_ns)
        if status == SetpointStatus.FRESH:
            if sp.seq != self._last_sp_seq:
                self._last_sp_seq = sp.seq
                if lim.check_target(sp.g_T_h) == TargetCheck.OK:
                    self._target_cart[:] = sp.g_T_h
                else:
                    self.rejected_setpoints += 1
                    status = SetpointStatus.REJECTED
            target = self._target_cart
            self._hold_cart[:] = lim.cmd
        elif status == SetpointStatus.HOLD:
            target = self._hold_cart
        else:
            if not self._settling:
                self._settling = True
                self._hold_cart[:] = m[C.MSR_S_MSR_CART]
            target = self._hold_cart
        self.setpoint_status = status
        lim.step(target, dt)

    def _command_jnt(self, m: tuple[float | int, ...], sp: Setpoint, now_wall_ns: int,
                     dt: float, ending: bool) -> None:
        lim = self.jnt
        if not self._have_target:
            self._target_jnt[:] = lim.cmd
            self._hold_jnt[:] = lim.cmd
            self._have_target = True
        status = SetpointStatus.HOLD if ending else self._staleness(sp, now_wall_ns)
        if status == SetpointStatus.FRESH:
            if sp.seq != self._last_sp_seq:
                self._last_sp_seq = sp.seq
                if lim.check_target(sp.q) == TargetCheck.OK:
                    self._target_jnt[:] = sp.q
                else:
                    self.rejected_setpoints += 1
                    status = SetpointStatus.REJECTED
            target = self._target_jnt
            self._hold_jnt[:] = lim.cmd
        elif status == SetpointStatus.HOLD:
            target = self._hold_jnt
        else:
            if not self._settling:
                self._settling = True
                self._hold_jnt[:] = m[C.MSR_S_MSR_JNT]
            target = self._hold_jnt
        self.setpoint_status = status
        lim.step(target, dt)

    def _apply_params(self, sp: Setpoint) -> None:
        """Stiffness/damping from the setpoint block (validated; bad values are rejected)."""
        self._params_version = sp.params_version
        cs, cd, js, jd = sp.cart_stiffness, sp.cart_damping, sp.jnt_stiffness, sp.jnt_damping
        ok = all(math.isfinite(x) for x in (*cs, *cd, *js, *jd))
        ok = ok and all(0.0 <= cs[i] <= _CART_STIFF_MAX[i] for i in range(6))
        ok = ok and all(0.0 <= x <= 1.0 for x in (*cd, *jd))
        ok = ok and all(0.0 <= x <= _JNT_STIFF_MAX for x in js)
        if not ok:
            self.rejected_setpoints += 1
            return
        self.cart_stiffness[:] = cs
        self.cart_damping[:] = cd
        self.jnt_stiffness[:] = js
        self.jnt_damping[:] = jd
        self._init_writer()
