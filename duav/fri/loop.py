"""The realtime FRI loop: blocking ``recvfrom`` -> decode -> state machine/limiter -> encode ->
``sendto``, reading the setpoint block and appending the arm state to the shared-memory ring.

Compute-ahead (``FriConfig.compute_ahead``, default on): in steady command mode the reply to
the *next* MSR is prepared after each send (:meth:`FriRemote.prepare`), so that when the
expected MSR arrives only a header check (:meth:`FriRemote.try_fast`) stands between
``recvfrom`` and ``sendto``; its decode for the arm state follows the send.  Any other
datagram takes the full path.  Such a cycle uses the setpoint read after the previous reply
(at most one period older than the one at its MSR's arrival).

No Zenoh, no threads, no busy-polling (``recvfrom`` with a timeout).  The node shell does::

    cfg = FriConfig(**params)
    shm = FriShm.create(cfg.shm_name)          # before enter_realtime (allocation)
    report = enter_realtime(cpu=[1], policy="fifo", priority=80)
    result = run(cfg, shm, stop)               # stop: callable -> bool, or an Event

SIGTERM (when ``run`` is called from the main thread) requests a clean exit: ENDCMD if in
command mode, wait until the KRC reports monitor mode (or ``shutdown_timeout_s``), then close.
Standalone: ``python -m duav.fri.loop --cpu 1 --fifo 80`` (used by the benchmark).
"""

from __future__ import annotations

import argparse
import json
import operator
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from duav.fri import codec as C  # noqa: N812
from duav.fri.realtime import enter_realtime
from duav.fri.remote import FriConfig, FriRemote
from duav.fri.shm import ARM_INDEX, LINK_COUNTERS, FriShm, Setpoint, new_arm_values


@dataclass(frozen=True)
class LoopResult:
    """Summary of a :func:`run`."""

    cycles: int
    rx: int
    tx: int
    malformed: int
    foreign: int
    out_of_order: int
    seq_gaps: int
    late: int
    timeouts: int
    rejected_setpoints: int
    stale_cycles: int
    fast_hits: int
    fast_misses: int
    krc_aborts: int
    command_refused: int
    final_state: int
    clean_exit: bool
    latency_p50_us: float
    latency_p99_us: float
    latency_p999_us: float
    latency_max_us: float
    hist_bin_us: float
    hist: tuple[int, ...]


def _as_stop(stop: Any) -> Callable[[], bool]:
    if stop is None:
        return lambda: False
    if hasattr(stop, "is_set"):
        return stop.is_set  # type: ignore[no-any-return]
    if callable(stop):
        return stop  # type: ignore[no-any-return]
    raise TypeError("stop must be a callable, an Event-like object or None")


_I = ARM_INDEX
_COUNTER_NAMES = tuple(name for name, _attr in LINK_COUNTERS)
#: the counters are contiguous in the ring record: one slice, one attrgetter per cycle
_COUNTER_SLICE = slice(_I[_COUNTER_NAMES[0]], _I[_COUNTER_NAMES[-1]] + 1)
assert _COUNTER_SLICE.stop - _COUNTER_SLICE.start == len(_COUNTER_NAMES)
_counters_of = operator.attrgetter(*(attr for _name, attr in LINK_COUNTERS))


def _fill_arm(a: list[Any], r: FriRemote, stamp_ns: int) -> None:
    m = r.msr
    a[_I["stamp_ns"]] = stamp_ns
    a[_I["remote_state"]] = int(r.state)
    a[_I["link_ok"]] = 1 if r.link_ok else 0
    a[_I["setpoint_status"]] = int(r.setpoint_status)
    if m is not None:
        a[_I["msr_seq"]] = m[C.I_SEND_SEQ]
        a[_I["fri_state"]] = m[C.MSR_I_STATE]
        a[_I["quality"]] = m[C.MSR_I_QUALITY]
        a[_I["power"]] = m[C.MSR_I_POWER]
        a[_I["control"]] = m[C.MSR_I_CONTROL]
        a[_I["krl_state"]] = m[C.I_KRL_INT0 + C.KRL_INT_STATE]
        a[_I["error"]] = m[C.MSR_I_ERROR]
        a[_I["msr_g_T_h"]] = m[C.MSR_S_MSR_CART]
        a[_I["msr_q"]] = m[C.MSR_S_MSR_JNT]
        a[_I["ext_tcp_ft"]] = m[C.MSR_S_EXT_FT]
        a[_I["krc_miss_counter"]] = m[C.MSR_I_MISS_COUNTER]
        a[_I["answer_rate"]] = m[C.MSR_I_ANSWER_RATE]
        a[_I["krc_latency_s"]] = m[C.MSR_I_LATENCY]
    a[_I["cmd_g_T_h"]] = r.cart.cmd
    a[_I["cmd_q"]] = r.jnt.cmd
    a[_COUNTER_SLICE] = _counters_of(r)
    a[_I["latency_us"]] = r.latency_us
    a[_I["latency_max_us"]] = r.latency_max_us


def run(
    cfg: FriConfig,
    shm: FriShm | None,
    stop: Any = None,
    max_cycles: int | None = None,
    shutdown_timeout_s: float = 2.0,
    remote: FriRemote | None = None,
    on_ready: Callable[[int], None] | None = None,
) -> LoopResult:
    """Run the FRI remote until ``stop`` (then ENDCMD and a clean exit).

    Parameters
    ----------
    cfg : FriConfig
    shm : the shared-memory segment (setpoint in, arm state out) or None (no bridge: the
        remote only monitors, or commands toward its own hold pose with ``auto_command``)
    stop : callable returning True, an Event (``is_set``), or None (run until SIGTERM)
    max_cycles : stop after this many received datagrams (tests)
    shutdown_timeout_s : how long to wait for the KRC to confirm monitor mode after stop
    remote : an existing :class:`FriRemote` (tests inspect it); default a new one
    on_ready : called with the bound UDP port once the socket is bound
    """
    stop_fn = _as_stop(stop)
    remote = remote or FriRemote(cfg)
    sp = Setpoint()
    arm = new_arm_values()
    rbuf = bytearray(cfg.recv_buffer_bytes)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, cfg.sndrcv_sock_buf)
    sock.bind((cfg.listen_host, cfg.port))
    sock.settimeout(cfg.recv_timeout_s)
    if on_ready is not None:
        on_ready(sock.getsockname()[1])

    term = [False]
    old_handler = None
    if threading.current_thread() is threading.main_thread():
        def _on_term(signum: int, frame: Any) -> None:
            term[0] = True

        old_handler = signal.signal(signal.SIGTERM, _on_term)

    recvfrom_into = sock.recvfrom_into
    sendto = sock.sendto
    mono = time.monotonic_ns
    wall = time.time_ns
    tx = remote.tx
    try_fast = remote.try_fast
    prepare = remote.prepare
    ahead = cfg.compute_ahead
    cycles = 0
    shutdown_at = 0
    clean = False
    try:
        while True:
            if shutdown_at == 0 and (term[0] or stop_fn() or (
                    max_cycles is not None and cycles >= max_cycles)):
                remote.shutdown()
                shutdown_at = mono()
            if shutdown_at:
                if remote.finished:
                    clean = True
                    break
                if mono() - shutdown_at > shutdown_timeout_s * 1e9:
                    break
            try:
                n, addr = recvfrom_into(rbuf)
            except TimeoutError:
                remote.on_timeout(mono())
                if shm is not None:
                    _fill_arm(arm, remote, wall())
                    shm.write_arm_state(arm)
                continue
            recv_ns = mono()
            now_wall = wall()
            # the expected MSR: its reply was prepared after the previous one; else the full path
            fast = try_fast(rbuf, n, addr, now_wall)
            k = fast
            if not fast:
                if shm is not None:
                    shm.read_setpoint(sp)
                k = remote.on_datagram(rbuf, n, addr, recv_ns, now_wall, sp)
            if k:
                try:
                    sendto(tx, addr)
                    remote.on_sent(recv_ns, mono())
                except OSError:
                    remote.send_errors += 1  # peer gone: the KRC counts the miss
            if fast:
                remote.commit_fast(rbuf)  # its decode and bookkeeping, after the send
            cycles += 1
            if shm is not None:
                _fill_arm(arm, remote, now_wall)
                shm.write_arm_state(arm)
            if ahead:  # off the critical path: the reply to the next MSR
                if shm is not None:
                    shm.read_setpoint(sp)
                prepare(sp, now_wall)
    finally:
        sock.close()
        if old_handler is not None:
            signal.signal(signal.SIGTERM, old_handler)
    r = remote
    return LoopResult(
        cycles=cycles, **dict(zip(_COUNTER_NAMES, _counters_of(r), strict=True)),
        krc_aborts=r.krc_aborts, command_refused=r.command_refused, final_state=int(r.state),
        clean_exit=clean, latency_p50_us=r.latency_percentile_us(50),
        latency_p99_us=r.latency_percentile_us(99),
        latency_p999_us=r.latency_percentile_us(99.9), latency_max_us=r.latency_max_us,
        hist_bin_us=cfg.hist_bin_us, hist=tuple(r.hist),
    )


def main(argv: list[str] | None = None) -> int:
    """Standalone FRI loop process (benchmarks, manual tests)."""
    p = argparse.ArgumentParser(prog="python -m duav.fri.loop", description=__doc__)
    p.add_argument("--port", type=int, default=C.DEFAULT_PORT)
    p.add_argument("--krc-host", default="127.0.0.1")
    p.add_argument("--cpu", type=int, nargs="*", default=None)
    p.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority (0: no RT)")
    p.add_argument("--no-mlock", action="store_true")
    p.add_argument("--shm", default=None, help="create this shared-memory segment")
    p.add_argument("--auto-command", action="store_true")
    p.add_argument("--recv-timeout", type=float, default=0.1, help="KRC silence [s]")
    p.add_argument("--duration", type=float, default=None, help="seconds, then stop")
    p.add_argument("--result", default=None, help="write the LoopResult JSON here")
    p.add_argument("--no-compute-ahead", action="store_true",
                   help="compute every reply between recvfrom and sendto (the full path)")
    a = p.parse_args(argv)
    cfg = FriConfig(port=a.port, krc_host=a.krc_host, auto_command=a.auto_command,
                    recv_timeout_s=a.recv_timeout, compute_ahead=not a.no_compute_ahead)
    shm = FriShm.create(a.shm) if a.shm else None
    rt = a.fifo > 0 or a.cpu is not None
    report = None
    if rt:
        report = enter_realtime(cpu=a.cpu, policy="fifo" if a.fifo > 0 else "other",
                                priority=max(a.fifo, 1), lock_memory=not a.no_mlock,
                                freeze_gc=True, dma_latency=a.fifo > 0)
        for w in report.warnings:
            print(w, file=sys.stderr)
    t_end = None if a.duration is None else time.monotonic() + a.duration
    stop = (lambda: False) if t_end is None else (lambda: time.monotonic() >= t_end)
    try:
        res = run(cfg, shm, stop)
    finally:
        if shm is not None:
            shm.close()
    out = asdict(res)
    out["realtime"] = None if report is None else asdict(report)
    if a.result:
        with open(a.result, "w") as f:
            json.dump(out, f)
    else:
        out.pop("hist")
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
