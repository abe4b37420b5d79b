"""The Node base class: one process, one event loop.

A node module in ``nodes/`` defines a subclass and ends with ``run_node(NODE)``::

    class Vision(Node):
        Config = VisionConfig          # params, validated before anything starts
        INPUTS = ("image",)            # names the graph maps to keys
        OUTPUTS = ("marker",)

        def setup(self) -> None:
            self.pipeline = MarkerPipeline(self.config)
            self.subscribe("image", Image, self.on_image, keep_last=True)

        def on_image(self, msg: Image, rx: Rx) -> None:
            self.publish("marker", ...)

    NODE = Vision

Zenoh callbacks copy the payload and hand it to the node's single event loop; decoding and
every user callback run under the loop's lock, in arrival order, so node code needs no
locks.  While the loop sleeps with nothing queued, the Zenoh thread dispatches a message
itself (an *inline* dispatch, saving a thread wake-up) if its input's callbacks have been
quick (see :meth:`Node.subscribe`).  Every input's queue is bounded, so a slow node cannot
grow without limit: a ``keep_last`` input (images) holds one message (a newer one replaces
it), any other input at most ``max_queue`` messages and ``max_queue_bytes`` bytes (the
oldest is dropped); every drop is counted in health (``drops``).  Each input also measures
its publisher's clock offset from the payloads' publish times (:mod:`duav.runtime.clock`),
so a node can put a remote stamp on its own clock (``rx.local_ns(stamp)``).  The runtime
also provides timers, a clean stop (stop request,
SIGTERM, SIGINT), liveliness (``<prefix>/alive/<id>``), health at 1 Hz
(``<prefix>/health/<id>``: rates, drops, decode errors, latency, memory) and the
parameter queryable ``<prefix>/config/<id>`` (get current params; send a JSON
object to change some: validated against ``Config`` and applied by
:meth:`Node.on_config`, or rejected with the reason) and its read-only twin
``<prefix>/params/<id>`` (what the monitor role may query).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import heapq
import itertools
import json
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import numpy as np
import psutil
import zenoh
from pydantic import BaseModel, ValidationError

from duav.runtime.clock import ClockOffset
from duav.runtime.procmem import MallocTrimmer, read_memory
from duav.runtime.shmpool import ShmPool
from duav.runtime.spec import SPEC_ENV, NodeRuntimeSpec, apply_scheduling, die_with_parent
from duav.runtime.zsession import open_session
from schemas import (
    DecodeError,
    Event,
    Health,
    decode_trusted_with_pub_ns,
    decode_with_pub_ns,
    encode,
)
from schemas.codec import pub_ns_of
from schemas.messages import ConfigReply

M = TypeVar("M", bound=BaseModel)


class ConfigRejectedError(ValueError):
    """Raised by :meth:`Node.on_config` to refuse a parameter change (the reason is returned)."""


@dataclass(slots=True)
class Rx:
    """Receipt facts of one message: when it arrived and when it was published.

    ``recv_ns`` is this host's ``time.time_ns()`` at receipt, ``pub_ns`` the publisher's
    ``time.time_ns()`` at publication (None for a payload without duav envelope) and
    ``offset_ns`` the measured ``recv - pub`` minimum of this key (clock offset between the
    hosts plus the minimum transport delay; None without a publish time).
    """

    recv_ns: int
    pub_ns: int | None
    key: str
    offset_ns: int | None = None

    def local_ns(self, remote_ns: int) -> int:
        """A stamp on the publisher's clock, on this host's clock (never after receipt when
        ``remote_ns`` is the publish time; the receipt time if no offset is known)."""
        return self.recv_ns if self.offset_ns is None else remote_ns + self.offset_ns


@dataclass
class _Input:
    name: str
    key: str
    msg_type: type[BaseModel] | None
    callback: Callable[..., None]
    keep_last: bool
    max_queue: int = 1024
    max_queue_bytes: int = 64 * 2**20
    #: payloads at least this big go first when the byte bound is exceeded (None: oldest)
    bulk_bytes: int | None = None
    #: from one of our own nodes: the layout fast path (schemas.layout); False: every field
    #: validated (an input fed by a replay or by nothing in the graph: an external client)
    trusted: bool = True
    #: dispatch on the Zenoh thread when the loop is idle: True always, False never, None
    #: while its recent dispatches were quick (Node.INLINE_BUDGET_S; see Node.subscribe)
    inline: bool | None = None
    quick_run: int = 0  # consecutive dispatches within the inline budget
    inline_count: int = 0  # messages dispatched on a Zenoh thread
    decode: Callable[..., Any] | None = None  # payload -> (msg, pub_ns), bound once
    count: int = 0
    drops: int = 0  # superseded (keep_last) or overflowed (bounded queue), never dispatched
    overflow: int = 0  # of drops: the queue was full
    shed: int = 0  # of overflow: bulk payloads dropped to keep the small ones (bulk_bytes)
    decode_errors: int = 0
    seq_gaps: int = 0  # messages lost upstream (transport, publisher), from seq numbers
    last_seq: dict[str, int] = field(default_factory=dict)
    window_count: int = 0
    lat_ms: list[float] = field(default_factory=list)
    subscriber: Any = None
    # The input's queue: (payload, recv_ns, key) items; ``tokens`` entries for it wait in the
    # node's event queue (one per item at most), so both stay bounded.  Guarded by ``lock``
    # (Zenoh threads append, the event loop takes).
    pending: collections.deque[tuple[bytes, int, str]] = field(
        default_factory=collections.deque)
    pending_bytes: int = 0
    tokens: int = 0
    dropped_since: int = 0  # drops since the last dispatch (not upstream seq gaps)
    queue_max: int = 0  # high-water mark of ``pending``
    lock: threading.Lock = field(default_factory=threading.Lock)
    clocks: dict[str, ClockOffset] = field(default_factory=dict)

    def put(self, item: tuple[bytes, int, str]) -> bool:
        """Queue ``item`` within the bounds (a Zenoh thread); True: the loop needs a token."""
        with self.lock:
            q = self.pending
            q.append(item)
            self.pending_bytes += len(item[0])
            while len(q) > self.max_queue or (self.pending_bytes > self.max_queue_bytes
                                              and len(q) > 1):
                if len(q) > self.max_queue or self.bulk_bytes is None:
                    old = q.popleft()
                else:
                    old = _pop_bulk(q, self)
                self.pending_bytes -= len(old[0])
                self.drops += 1
                self.dropped_since += 1
                if not self.keep_last:
                    self.overflow += 1
            if len(q) > self.queue_max:
                self.queue_max = len(q)
            wake = self.tokens < len(q)
            if wake:
                self.tokens += 1
        return wake

    def shed_bulk(self) -> int:
        """Drop every queued payload of at least ``bulk_bytes`` (none without it), counted as
        shed overflow; the small ones stay, in order.  Returns how many were dropped."""
        if self.bulk_bytes is None:
            return 0
        big = self.bulk_bytes
        with self.lock:
            keep = collections.deque(it for it in self.pending if len(it[0]) < big)
            n = len(self.pending) - len(keep)
            if n:
                self.pending = keep
                self.pending_bytes = sum(len(it[0]) for it in keep)
                self.drops += n
                self.dropped_since += n
                self.overflow += n
                self.shed += n
        return n

    def pop(self) -> tuple[tuple[bytes, int, str] | None, int]:
        """``(oldest item or None, drops since the previous pop)``; spends one token."""
        with self.lock:
            self.tokens -= 1
            if not self.pending:
                return None, 0
            item = self.pending.popleft()
            self.pending_bytes -= len(item[0])
            dropped, self.dropped_since = self.dropped_since, 0
            return item, dropped


def _pop_bulk(q: collections.deque[tuple[bytes, int, str]], inp: _Input) -> tuple[bytes, int, str]:
    """Remove and return the oldest payload of at least ``inp.bulk_bytes`` (else the oldest)."""
    big = inp.bulk_bytes or 0
    for i, item in enumerate(q):
        if len(item[0]) >= big:
            del q[i]
            inp.shed += 1
            return item
    return q.popleft()


#: Zenoh priority of an output.  Every link keeps one queue per priority, and a congested
#: queue drops only its own messages, so bulk data (camera images, megabytes each) must not
#: share a queue with the small control and state messages behind it.
PRIORITIES: dict[str, zenoh.Priority] = {
    "control": zenoh.Priority.DATA_HIGH,  # arm setpoints and state: the control loop
    "data": zenoh.Priority.DATA,  # estimates, truth, events, health (the default)
    "bulk": zenoh.Priority.DATA_LOW,  # images and other large payloads
}


@dataclass
class _Output:
    name: str
    key: str
    publisher: Any
    seq: int = 0
    count: int = 0
    window_count: int = 0


class Sampled:
    """The newest payload of one key, kept by the Zenoh thread: no queue, no copy until taken.

    For a consumer that wants the latest value at its own pace (a viewer at 30 Hz of a 250 Hz
    stream): each sample costs one reference store instead of a copy, a queue entry and an
    event-loop wake-up.  A sample that arrives while :meth:`take` runs may be skipped; the
    next one is taken.  ``count`` is the number of samples that arrived.  With ``history``
    > 0 the last ``history`` payloads are kept as well (references, appended by the Zenoh
    thread) for a consumer that needs the samples between two takes (:meth:`take_history`).
    """

    __slots__ = ("name", "key", "count", "_payload", "_sub", "_ring")

    def __init__(self, name: str, key: str, history: int = 0) -> None:
        self.name, self.key = name, key
        self.count = 0
        self._payload: Any = None
        self._sub: Any = None
        self._ring: collections.deque[Any] | None = (
            collections.deque(maxlen=history) if history > 0 else None)

    def _on_sample(self, sample: Any) -> None:
        self._payload = sample.payload  # runs on a Zenoh thread: a reference, nothing more
        if self._ring is not None:
            self._ring.append(sample.payload)  # atomic; the oldest falls out
        self.count += 1

    def take(self) -> bytes | None:
        """The newest payload since the last take (None if nothing new)."""
        p, self._payload = self._payload, None
        return None if p is None else p.to_bytes()

    def take_history(self) -> list[bytes]:
        """The kept payloads since the last call, oldest first (empty without ``history``)."""
        ring, out = self._ring, []
        if ring is not None:
            pop = ring.popleft
            while ring:
                out.append(pop().to_bytes())
        return out

    def close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None


class _Timer:
    __slots__ = ("period_ns", "callback", "next_ns", "active")

    def __init__(self, period_s: float, callback: Callable[[], None]) -> None:
        self.period_ns = int(period_s * 1e9)
        self.callback = callback
        self.next_ns = time.monotonic_ns() + self.period_ns
        self.active = True


class _EventQueue:
    """The event loop's FIFO: a deque (appends and pops are atomic) and a doorbell the loop
    sleeps on (a ``SimpleQueue``: safe to ring from a signal handler).  Every put rings once;
    the loop pops items only while it holds the loop lock, so a Zenoh thread that holds the
    lock and sees the deque empty knows that every earlier message was dispatched."""

    __slots__ = ("items", "bell")

    def __init__(self) -> None:
        self.items: collections.deque[tuple[Any, ...]] = collections.deque()
        self.bell: queue.SimpleQueue[None] = queue.SimpleQueue()

    def put(self, item: tuple[Any, ...]) -> None:
        self.items.append(item)
        self.bell.put(None)

    def get_nowait(self) -> tuple[Any, ...]:
        try:
            return self.items.popleft()
        except IndexError:
            raise queue.Empty from None

    def wait(self, timeout: float | None) -> None:
        """Sleep until a put (possibly one whose item was already taken) or ``timeout``."""
        with contextlib.suppress(queue.Empty):
            self.bell.get(timeout=timeout)


class Node:
    """Base class of every duav node process (see the module docstring)."""

    Config: ClassVar[type[BaseModel]]
    INPUTS: ClassVar[tuple[str, ...]] = ()
    OUTPUTS: ClassVar[tuple[str, ...]] = ()
    RUN_ARG: ClassVar[str] = "arg"
    HEALTH_PERIOD_S: ClassVar[float] = 1.0
    AUTO_READY: ClassVar[bool] = True
    DRAIN_ON_STOP: ClassVar[bool] = False  # dispatch queued messages before on_stop()
    #: the launcher stops the graph in waves of increasing STOP_WAVE, each gone before the
    #: next is asked: 0 the software, 1 simulated hardware (a KRC outlives the remote that
    #: drives it), 2 the recorder (it records everyone's last messages)
    STOP_WAVE: ClassVar[int] = 0
    DRAIN_TIMEOUT_S: ClassVar[float] = 5.0  # at most this long (the launcher's SIGKILL: ~10 s)
    PRESTART_PERIOD_S: ClassVar[float] = 0.5
    MAX_QUEUE: ClassVar[int] = 1024  # messages waiting per input (keep_last inputs: 1)
    MAX_QUEUE_BYTES: ClassVar[int] = 64 * 2**20  # bytes waiting per input (>= one message)
    CLOCK_WINDOW_S: ClassVar[float] = 4.0  # clock-offset minimum window (duav.runtime.clock)
    #: an input (not keep_last, ``inline=None``) is dispatched on the Zenoh thread while its
    #: last ``INLINE_AFTER`` dispatches each took at most this long (0: never by default)
    INLINE_BUDGET_S: ClassVar[float] = 0.0005
    INLINE_AFTER: ClassVar[int] = 4
    INLINE_MAX_BYTES: ClassVar[int] = 64 * 1024  # bigger payloads (frames) always queued
    #: published payloads of at least SHM_MIN_BYTES (frames) go out from the node's own
    #: shared-memory pool of SHM_POOL_BYTES: one copy fewer per frame (duav.runtime.shmpool)
    SHM_MIN_BYTES: ClassVar[int] = 64 * 1024
    SHM_POOL_BYTES: ClassVar[int] = 32 * 2**20

    def prestart(self) -> None:
        """Called every ``PRESTART_PERIOD_S`` while waiting for the graph to start (e.g. to
        announce a process the node stands for). Override."""

    def __init__(self, spec: NodeRuntimeSpec, session: zenoh.Session | None = None) -> None:
        self.spec = spec
        self.id = spec.id
        self.prefix = spec.prefix
        self.config = type(self).Config.model_validate(spec.params)
        self._own_session = session is None
        self.session = session or open_session(
            spec.mode, spec.listen if spec.mode == "peer" else [], spec.connect, spec.zenoh)
        self._q = _EventQueue()
        # Held by the loop thread except while it sleeps for events: an ``inline`` input's
        # Zenoh thread that takes it (and finds nothing queued) dispatches the message itself.
        self._loop_lock = threading.Lock()
        self._loop_lock.acquire()
        self._inline_error: BaseException | None = None
        self._inline_budget_ns = int(self.INLINE_BUDGET_S * 1e9)
        self._inputs: dict[str, _Input] = {}
        self._sampled: dict[str, Sampled] = {}
        self._outputs: dict[str, _Output] = {}
        self._shm = ShmPool(self.SHM_POOL_BYTES, self.SHM_MIN_BYTES)
        self._timers: list[tuple[int, int, _Timer]] = []
        self._timer_ids = itertools.count()
        # A plain flag plus a queue wake-up: both are safe inside a signal handler (an
        # Event is not: its lock is not reentrant, and a signal can arrive while it is held).
        self._stopped = False
        self._stopping_reason = ""
        self._token: Any = None
        self._t0 = time.monotonic()
        self._proc = psutil.Process()
        try:
            self._trimmer = MallocTrimmer.from_env()  # DUAV_MALLOC_TRIM_S (graph env:)
        except ValueError as exc:
            raise ValueError(f"node {self.id!r}: {exc}") from None
        self._proc.cpu_percent(None)
        self.counters: dict[str, int] = {}
        self.extra_health: dict[str, Any] = {}
        self._decls: list[Any] = []
        self._setup_done = False

    # -- the API for node code -------------------------------------------------------------

    def setup(self) -> None:
        """Declare subscriptions, publishers and timers. Override."""

    def on_stop(self) -> None:
        """Release resources at a clean stop. Override."""

    def on_config(self, new: BaseModel) -> None:
        """Apply a validated parameter change; raise :class:`ConfigRejectedError` to refuse it."""
        self.config = new

    def key(self, rel: str) -> str:
        return f"{self.prefix}/{rel}"

    def input_key(self, name: str) -> str:
        try:
            return self.spec.inputs[name]
        except KeyError:
            raise KeyError(f"node {self.id!r} has no input {name!r} in the graph; declared "
                           f"inputs: {sorted(self.spec.inputs)}") from None

    def backlog_bytes(self) -> int:
        """Bytes received and not yet dispatched, over every input (read without the inputs'
        locks: a snapshot, exact to the message).  A node that falls behind (the recorder)
        reads it to choose a cheaper way before its queues reach their bounds."""
        return sum(i.pending_bytes for i in self._inputs.values())

    def shed(self) -> int:
        """Bulk payloads shed at the inputs' byte bounds so far (``bulk_bytes``), all inputs."""
        return sum(i.shed for i in self._inputs.values())

    def subscribe(self, name: str, msg_type: type[M] | None, callback: Callable[..., None],
                  keep_last: bool = False, key: str | None = None,
                  max_queue: int | None = None, max_queue_bytes: int | None = None,
                  bulk_bytes: int | None = None, trusted: bool | None = None,
                  inline: bool | None = None) -> None:
        """Subscribe input ``name`` (its key comes from the graph unless ``key`` is given).

        ``callback(msg, rx)`` runs on the event loop; ``msg_type=None`` passes raw bytes.
        ``keep_last`` holds only the newest undelivered message; otherwise at most
        ``max_queue`` messages / ``max_queue_bytes`` bytes wait (default
        ``MAX_QUEUE`` / ``MAX_QUEUE_BYTES``) and the oldest is dropped beyond (counted).
        ``bulk_bytes``: over the byte bound, the oldest payload of at least this many bytes
        is dropped instead (counted as ``shed``), so a wildcard input (the recorder's) that
        falls behind sheds camera frames, not the small state messages queued among them.
        ``trusted``: decode with the fixed-layout fast path (traffic from our own nodes,
        :func:`schemas.decode_trusted`) or validate every field (False); by default trusted
        unless the launcher lists the input in the spec's ``validated_inputs`` (fed by a
        replay, or by no node of the graph).
        ``inline``: when the event loop is idle (asleep, nothing queued), the Zenoh thread
        that received the message dispatches it itself, saving the hand-off to the loop
        thread (a thread wake-up: 51-64 us per message on this 2-core VM in the transport
        record of 2026-12-16T13:18Z, most of a node's overhead over raw zenoh-python);
        callbacks stay in arrival order and never run concurrently with the loop or each
        other.  ``None`` (the default): inline while the input's callbacks are quick --
        after ``INLINE_AFTER`` dispatches in a row of at most ``INLINE_BUDGET_S`` each
        (decode + callback), until one takes longer, and only payloads of at most
        ``INLINE_MAX_BYTES`` -- so a slow callback (a keyframe, a frame to compress) holds
        a Zenoh thread at most once before its input goes back to the loop; ``True``:
        always when idle; ``False``: never.  Never for ``keep_last`` inputs (the newest
        frame must supersede a queued one).  A callback must not block on Zenoh (a ``get``
        waiting for a reply): none of ours does.
        """
        if inline and keep_last:
            raise ValueError(f"node {self.id!r} input {name!r}: a keep_last input cannot be "
                             "inline (the newest frame must supersede a queued one)")
        rel = key if key is not None else self.input_key(name)
        full = self.key(rel)
        mq = self.MAX_QUEUE if max_queue is None else max_queue
        mb = self.MAX_QUEUE_BYTES if max_queue_bytes is None else max_queue_bytes
        if mq < 1 or mb < 1:
            raise ValueError(f"node {self.id!r} input {name!r}: max_queue and max_queue_bytes "
                             f"must be >= 1, got {mq!r} and {mb!r}")
        inp = _Input(name, full, msg_type, callback, keep_last, 1 if keep_last else mq, mb,
                     bulk_bytes, name not in self.spec.validated_inputs if trusted is None
                     else trusted, inline=False if keep_last else inline)
        if msg_type is not None:
            inp.decode = _decoder(msg_type, inp.trusted)

        wildcard = "*" in full
        put = self._q.put
        token = ("msg", inp)

        items = self._q.items
        lock = self._loop_lock
        forced = inp.inline is True
        auto = inp.inline is None and self.INLINE_BUDGET_S > 0
        after = self.INLINE_AFTER
        max_bytes = self.INLINE_MAX_BYTES

        def on_sample(sample: zenoh.Sample, inp: _Input = inp) -> None:
            # Runs on a Zenoh thread: copy the bytes, then dispatch them here if the loop is
            # idle (inline), else queue them (bounded) and wake the loop.
            payload = sample.payload.to_bytes()
            item = (payload, time.time_ns(), str(sample.key_expr) if wildcard else full)
            if (forced or (auto and inp.quick_run >= after and len(payload) <= max_bytes)) \
                    and not items and lock.acquire(blocking=False):
                try:
                    if not items and not inp.pending and not self._stopped:
                        self._dispatch_inline(inp, item)
                        return
                finally:
                    lock.release()
            if inp.put(item):
                put(token)

        inp.subscriber = self.session.declare_subscriber(full, on_sample)
        self._inputs[name] = inp

    def sample(self, name: str, key: str | None = None, history: int = 0) -> Sampled:
        """Keep the newest payload of input ``name`` (and the last ``history`` ones; see
        :class:`Sampled`); ``close()`` it to stop receiving, ``sample()`` again to resume."""
        full = self.key(key if key is not None else self.input_key(name))
        old = self._sampled.get(name)
        if old is not None and old._sub is not None:
            return old
        slot = old or Sampled(name, full, history)
        slot._sub = self.session.declare_subscriber(full, slot._on_sample)
        self._sampled[name] = slot
        return slot

    def advertise(self, name: str, key: str | None = None, express: bool = False,
                  priority: str = "data") -> None:
        """Declare output ``name``'s publisher; ``priority`` is one of :data:`PRIORITIES`
        (``"bulk"`` for images, ``"control"`` for the arm's setpoint and state)."""
        if priority not in PRIORITIES:
            raise ValueError(f"node {self.id!r} output {name!r}: priority {priority!r} is not "
                             f"one of {sorted(PRIORITIES)}")
        rel = key if key is not None else self.spec.outputs.get(name)
        if rel is None:
            raise KeyError(f"node {self.id!r} has no output {name!r} in the graph; declared "
                           f"outputs: {sorted(self.spec.outputs)}")
        full = self.key(rel)
        pub = self.session.declare_publisher(full, express=express,
                                             priority=PRIORITIES[priority])
        self._outputs[name] = _Output(name, full, pub)

    def publisher(self, full_key: str, priority: str = "data") -> Any:
        """A raw publisher on ``full_key`` (``.put(bytes)``), for nodes that forward payloads
        they do not decode (the replay); ``priority`` as in :meth:`advertise`."""
        if priority not in PRIORITIES:
            raise ValueError(f"node {self.id!r} key {full_key!r}: priority {priority!r} is "
                             f"not one of {sorted(PRIORITIES)}")
        return self.session.declare_publisher(full_key, priority=PRIORITIES[priority])

    def publish(self, name: str, msg: BaseModel) -> None:
        """Publish ``msg`` on output ``name``; sets its ``seq``."""
        out = self._outputs.get(name)
        if out is None:
            self.advertise(name)
            out = self._outputs[name]
        out.seq += 1
        fields = msg.__dict__  # a model's field values (no validation on our own output)
        if "seq" in fields:
            fields["seq"] = out.seq
        out.publisher.put(self._shm.payload(encode(msg)))
        out.count += 1
        out.window_count += 1

    def queryable(self, key_rel: str, handler: Callable[[bytes], bytes]) -> None:
        """Answer queries on ``<prefix>/<key_rel>``: ``handler(payload) -> reply`` runs on the
        event loop (so it may touch node state without locks)."""

        def answer(query: Any) -> None:
            try:
                raw = query.payload.to_bytes() if query.payload is not None else b""
                query.reply(query.key_expr, handler(raw))
            finally:
                query.drop()

        self._decls.append(self.session.declare_queryable(
            self.key(key_rel), lambda q: self._q.put(("call", answer, q))))

    def timer(self, period_s: float, callback: Callable[[], None]) -> _Timer:
        """Call ``callback()`` every ``period_s`` on the event loop (deadline based, no drift)."""
        t = _Timer(period_s, callback)
        heapq.heappush(self._timers, (t.next_ns, next(self._timer_ids), t))
        return t

    def call_at(self, monotonic_ns: int, callback: Callable[[], None]) -> _Timer:
        """Call ``callback()`` once, on the event loop, when ``monotonic_ns`` is reached."""
        t = _Timer(0.0, callback)
        t.next_ns = monotonic_ns
        heapq.heappush(self._timers, (t.next_ns, next(self._timer_ids), t))
        return t

    def event(self, text: str, level: str = "info", **data: Any) -> None:
        """Publish a human-readable event on ``<prefix>/events/<id>`` and print it."""
        print(f"[{self.id}] {level}: {text}", file=sys.stderr, flush=True)
        ev = Event(stamp_ns=time.time_ns(), node=self.id, level=level, text=text,
                   data=_jsonable(data))
        self.session.put(self.key(f"events/{self.id}"), encode(ev))

    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    def ready(self) -> None:
        """Announce readiness (the launcher waits for this liveliness token)."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.key(f"alive/{self.id}"))

    def request_stop(self, reason: str = "") -> None:
        self._stopping_reason = reason
        self._stopped = True
        self._q.put(("wake",))

    @property
    def stopping(self) -> bool:
        return self._stopped

    # -- the event loop --------------------------------------------------------------------

    def run(self) -> int:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: self.request_stop("signal"))
        stop_cb = lambda _s: self.request_stop("stop request")  # noqa: E731
        self._decls.append(self.session.declare_subscriber(self.key("control/stop"), stop_cb))
        self._decls.append(self.session.declare_subscriber(
            self.key(f"control/stop/{self.id}"), stop_cb))
        self._decls.append(self.session.declare_queryable(
            self.key(f"config/{self.id}"), lambda q: self._q.put(("query", q))))
        # Read-only twin of config/<id>: the monitor role may query it, not config/<id>.
        self._decls.append(self.session.declare_queryable(
            self.key(f"params/{self.id}"), lambda q: self._q.put(("params", q))))
        try:
            self.setup()
            self._setup_done = True
            self.timer(self.HEALTH_PERIOD_S, self._publish_health)
            if self.AUTO_READY:
                self.ready()
            if self.spec.wait_start:
                self._wait_graph_started()
            self.main()
        finally:
            self._shutdown()
        return 0

    def main(self) -> None:
        """The node's main loop: by default the event loop.  A node with its own hard loop
        (e.g. a 1 kHz UDP simulator) overrides this and calls :meth:`spin_once` often."""
        self._loop()

    def spin_once(self) -> None:
        """Run due timers and dispatch queued messages without blocking."""
        now = time.monotonic_ns()
        while self._timers and self._timers[0][0] <= now:
            _, _, t = heapq.heappop(self._timers)
            if not t.active:
                continue
            t.callback()
            if t.period_ns:
                t.next_ns = max(t.next_ns + t.period_ns, now)
                heapq.heappush(self._timers, (t.next_ns, next(self._timer_ids), t))
        while True:
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                return
            self._dispatch(item)

    def _wait_graph_started(self) -> None:
        """Block until the launcher says every node is ready, so no early message is lost.

        The launcher declares the liveliness token ``<prefix>/started``; a node started
        later (a restart) sees it at once through the token's history.
        """
        t_wait0 = time.monotonic_ns()
        started = threading.Event()
        sub = self.session.liveliness().declare_subscriber(
            self.key("started"), lambda _s: (started.set(), self._q.put(("wake",))),
            history=True)
        try:
            while not started.is_set() and not self._stopped:
                started.wait(self.PRESTART_PERIOD_S)
                if not started.is_set():
                    self.prestart()
        finally:
            sub.undeclare()
        now = time.monotonic_ns()
        for _n, _i, t in self._timers:
            # Periodic timers start now; one-shots keep their delay from setup().
            t.next_ns = now + t.period_ns if t.period_ns else t.next_ns + (now - t_wait0)
        self._timers = [(t.next_ns, i, t) for _n, i, t in self._timers]
        heapq.heapify(self._timers)

    def _loop(self) -> None:
        q = self._q
        while not self._stopped:
            timeout = None
            if self._timers:
                now = time.monotonic_ns()
                while self._timers and self._timers[0][0] <= now:
                    _, _, t = heapq.heappop(self._timers)
                    if not t.active:
                        continue
                    t.callback()
                    if t.period_ns == 0:  # one-shot (call_at)
                        continue
                    t.next_ns += t.period_ns
                    if t.next_ns <= now:  # fell behind: skip missed ticks, never burst
                        t.next_ns = now + t.period_ns
                    heapq.heappush(self._timers, (t.next_ns, next(self._timer_ids), t))
                    if self._stopped:
                        return
                if self._timers:
                    timeout = max(0.0, (self._timers[0][0] - time.monotonic_ns()) / 1e9)
            if not q.items:
                if timeout is not None and timeout <= 0:
                    continue
                self._loop_lock.release()  # inline inputs may dispatch while we sleep
                try:
                    q.wait(timeout)
                finally:
                    self._loop_lock.acquire()
                if self._inline_error is not None:
                    raise self._inline_error
                continue
            self._dispatch(q.items.popleft())
        if self._inline_error is not None:
            raise self._inline_error

    def _dispatch_inline(self, inp: _Input, item: tuple[bytes, int, str]) -> None:
        """Dispatch ``item`` on the calling Zenoh thread (it holds the loop lock)."""
        top = self._timers[0][0] if self._timers else None
        inp.inline_count += 1
        try:
            self._dispatch_msg(inp, item, 0)
        except BaseException as exc:  # the loop thread re-raises it (a Zenoh thread would
            self._inline_error = exc  # only print it)
            self.request_stop(f"error in a callback of input {inp.name!r}")
            return
        if self._stopped or (self._timers[0][0] if self._timers else None) != top:
            self._q.bell.put(None)  # a new timer or a stop: the loop recomputes its wait

    def _dispatch(self, item: tuple[Any, ...]) -> None:
        kind = item[0]
        if kind == "msg":
            inp = item[1]
            got, dropped = inp.pop()
            if got is not None:
                self._dispatch_msg(inp, got, dropped)
        elif kind == "query":
            self._answer_config(item[1])
        elif kind == "params":
            self._answer_config(item[1], read_only=True)
        elif kind == "call":
            item[1](item[2])

    def _dispatch_msg(self, inp: _Input, got: tuple[bytes, int, str], dropped: int) -> None:
        """Decode one message of ``inp`` and call its callback (counts, clock, latency)."""
        t0 = time.perf_counter_ns()
        payload, recv_ns, key = got
        if inp.decode is None:
            msg, pub_ns = payload, pub_ns_of(payload)
        else:
            try:
                msg, pub_ns = inp.decode(payload)
            except DecodeError as exc:
                inp.decode_errors += 1
                if inp.decode_errors in (1, 10, 100, 1000):
                    print(f"[{self.id}] dropped bad message on {key}: {exc}",
                          file=sys.stderr, flush=True)
                return
        offset = None
        if pub_ns is not None:
            clock = inp.clocks.get(key)
            if clock is None:
                clock = inp.clocks[key] = ClockOffset(self.CLOCK_WINDOW_S)
            offset = clock.update(recv_ns, pub_ns)
        inp.count += 1
        inp.window_count += 1
        seq = getattr(msg, "seq", 0)
        if seq:
            last = inp.last_seq.get(key, 0)
            if last and seq > last + 1:  # minus the ones our own queue dropped
                inp.seq_gaps += max(0, seq - last - 1 - dropped)
            inp.last_seq[key] = seq
        stamp = getattr(msg, "stamp_ns", None)
        if stamp and len(inp.lat_ms) < 2000:
            inp.lat_ms.append((recv_ns - stamp) / 1e6)
        inp.callback(msg, Rx(recv_ns, pub_ns, key, offset))
        if time.perf_counter_ns() - t0 <= self._inline_budget_ns:
            inp.quick_run += 1
        else:
            inp.quick_run = 0  # slow: back to the loop (for an auto-inline input)

    def _answer_config(self, query: Any, read_only: bool = False) -> None:
        reply: ConfigReply
        try:
            raw = query.payload.to_bytes() if query.payload is not None else b""
            current = self.config.model_dump(mode="json")
            if not raw:
                reply = ConfigReply(ok=True, params=current)
            elif read_only:
                reply = ConfigReply(ok=False, params=current, reason=(
                    f"{self.key(f'params/{self.id}')} is read-only; change parameters on "
                    f"{self.key(f'config/{self.id}')}"))
            else:
                try:
                    update = json.loads(raw)
                    if not isinstance(update, dict):
                        raise ValueError("a parameter change must be a JSON object")
                    new = type(self.config).model_validate({**current, **update})
                    self.on_config(new)
                    self.config = new
                    reply = ConfigReply(ok=True, params=new.model_dump(mode="json"))
                    self.event(f"params changed: {update}")
                except ValidationError as exc:
                    reasons = [f"{'.'.join(map(str, e['loc']))}={e.get('input')!r}: {e['msg']}"
                               for e in exc.errors()]
                    reply = ConfigReply(ok=False, reason="; ".join(reasons), params=current)
                except (ValueError, ConfigRejectedError) as exc:
                    reply = ConfigReply(ok=False, reason=str(exc), params=current)
            # Reply on our own key, so a wildcard get (config/*) tells the nodes apart.
            family = "params" if read_only else "config"
            query.reply(self.key(f"{family}/{self.id}"), reply.model_dump_json().encode())
        finally:
            query.drop()

    def _drain(self, deadline: float) -> None:
        """Dispatch the messages that already arrived (bounded by ``deadline``).  In the last
        quarter of the time (at least 1 s, at most half) the bulk payloads still queued
        (``bulk_bytes``: camera frames, ~7 ms each to record) are shed, so that every small
        message (~50 us) is dispatched in time (a recorder far behind at its stop gave up
        with hundreds of small messages unrecorded behind its frames)."""
        now = time.monotonic()
        total = max(deadline - now, 0.0)
        shed_at = deadline - min(0.5 * total, max(1.0, 0.25 * total))
        shed = False
        while time.monotonic() < deadline:
            if not shed and time.monotonic() >= shed_at:
                shed = True
                n = sum(inp.shed_bulk() for inp in self._inputs.values())
                if n:
                    self.count("shed_at_stop", n)
                    print(f"[{self.id}] stop: {n} bulk message(s) shed to drain the small "
                          "ones in time", flush=True)
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                return
            if item[0] == "msg":
                self._dispatch(item)

    def _publish_health(self) -> None:
        dt = self.HEALTH_PERIOD_S
        rates = {}
        lat = {}
        for inp in self._inputs.values():
            rates[f"in.{inp.name}"] = inp.window_count / dt
            inp.window_count = 0
            if inp.lat_ms:
                lat[inp.name] = float(np.median(inp.lat_ms))
                inp.lat_ms.clear()
        for out in self._outputs.values():
            rates[f"out.{out.name}"] = out.window_count / dt
            out.window_count = 0
        counts = {f"in.{i.name}": i.count for i in self._inputs.values()}
        counts.update({f"sampled.{s.name}": s.count for s in self._sampled.values()})
        counts.update({f"out.{o.name}": o.count for o in self._outputs.values()})
        counts.update(self.counters)
        if self._shm.published or self._shm.fallbacks:
            counts.update({"shm.published": self._shm.published,
                           "shm.fallbacks": self._shm.fallbacks})
        # Overflow (bounded queue full) is part of drops; its share and the queue high-water
        # mark are in counts so a slow node can be told from superseded images.
        counts.update({f"overflow.{i.name}": i.overflow for i in self._inputs.values()
                       if i.overflow})
        counts.update({f"shed.{i.name}": i.shed for i in self._inputs.values() if i.shed})
        counts.update({f"inline.{i.name}": i.inline_count for i in self._inputs.values()
                       if i.inline_count})
        counts.update({f"queue_max.{i.name}": i.queue_max for i in self._inputs.values()})
        clock_ms = {k: c.offset_ns / 1e6 for i in self._inputs.values()
                    for k, c in i.clocks.items() if c.offset_ns is not None}
        extra = {**self.extra_health, "clock_offset_ms": clock_ms}
        if self._trimmer is not None:
            self._trimmer.maybe_trim(time.monotonic())  # before the reading below
            extra["malloc_trim"] = self._trimmer.stats()
        mem = read_memory()
        h = Health(
            stamp_ns=time.time_ns(), node=self.id, pid=os.getpid(),
            uptime_s=time.monotonic() - self._t0, rates_hz=rates, counts=counts,
            decode_errors={i.name: i.decode_errors for i in self._inputs.values()},
            drops={**{i.name: i.drops for i in self._inputs.values()},
                   **{f"{i.name}.seq_gap": i.seq_gaps for i in self._inputs.values()
                      if i.seq_gaps}},
            latency_ms=lat, rss_mb=mem.rss_mb, rss_anon_mb=_or0(mem.anon_mb),
            rss_shmem_mb=_or0(mem.shmem_mb),
            cpu_pct=self._proc.cpu_percent(None),
            extra=_jsonable(extra),
        )
        self.session.put(self.key(f"health/{self.id}"), encode(h))

    def _shutdown(self) -> None:
        """Stop cleanly even after a failure in setup() or a callback (then re-raised)."""
        try:
            if self._setup_done:
                if self.DRAIN_ON_STOP:
                    self._drain(time.monotonic() + self.DRAIN_TIMEOUT_S)
                self.on_stop()
                self._publish_health()  # final counts, for the launcher's summary
        finally:
            if self._token is not None:
                self._token.undeclare()
                self._token = None
            for inp in self._inputs.values():
                if inp.subscriber is not None:
                    inp.subscriber.undeclare()
            for slot in self._sampled.values():
                slot.close()
            for d in self._decls:
                d.undeclare()
            if self._own_session:
                self.session.close()


def _decoder(msg_type: type[BaseModel], trusted: bool) -> Callable[[bytes], Any]:
    """``payload -> (message, pub_ns)`` of one input, bound once: the trusted path (our own
    nodes' traffic, :func:`schemas.decode_trusted_with_pub_ns`) or every field validated."""
    if trusted:
        return lambda p: decode_trusted_with_pub_ns(p, msg_type)
    return lambda p: decode_with_pub_ns(p, msg_type)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


def _or0(x: float) -> float:
    """``x``, or 0.0 (the schema's "not reported") where the OS gave no figure (nan)."""
    return x if x == x else 0.0


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(d, default=_json_default))


def run_node(cls: type[Node], argv: list[str] | None = None) -> None:
    """Entry point of a node process: from the launcher (``DUAV_NODE_SPEC``) or by hand.

    By hand: ``python nodes/vision.py --graph graph.yaml --node vision`` runs one node of
    a graph against a launcher already running that graph (or ``--only``).
    """
    parser = argparse.ArgumentParser(
        description=f"duav node {cls.__name__}: {(cls.__doc__ or '').strip().splitlines()[0]}"
        if cls.__doc__ else f"duav node {cls.__name__}")
    parser.add_argument("--graph", help="graph file to take this node's spec from")
    parser.add_argument("--node", help="node id in the graph")
    args = parser.parse_args(argv)
    raw = os.environ.get(SPEC_ENV)
    if args.graph:
        from duav.runtime.graph import GraphError, load_graph, validated_inputs

        try:
            g = load_graph(args.graph)
            n = g.node(args.node or "")
        except GraphError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
        spec = NodeRuntimeSpec(id=n.id, graph=g.name, prefix=g.prefix,
                               connect=[e.replace("0.0.0.0", "127.0.0.1") for e in g.zenoh.listen],
                               listen=g.zenoh.node_listen, params=n.params, inputs=n.inputs,
                               outputs=n.outputs, validated_inputs=validated_inputs(g, n))
    elif raw:
        spec = NodeRuntimeSpec.model_validate_json(raw)
        die_with_parent()
    else:
        parser.error(f"no node spec: run me from the launcher, or give --graph and --node "
                     f"(or set {SPEC_ENV})")
    for w in apply_scheduling(spec.cpu, spec.rt_policy, spec.rt_priority, spec.nice):
        print(f"[{spec.id}] warning: {w}", file=sys.stderr, flush=True)
    try:
        node = cls(spec)
    except ValidationError as exc:
        print(f"error: node {spec.id!r}: invalid params: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    raise SystemExit(node.run())
