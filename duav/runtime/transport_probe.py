"""One side of a transport benchmark, run as its own OS process by :mod:`duav.bench.transport`.

``python -m duav.runtime.transport_probe ROLE '<json options>'`` -- the roles:

=================  ====================================================================
``raw-pong``       zenoh-python subscriber whose callback puts the payload back
``raw-ping``       zenoh-python ping: callback timestamps the pong and puts the next ping
``rawc-pong``      raw-pong with the codec in the callback (trusted decode + encode)
``rawc-ping``      raw-ping with the codec in the callback (the codec without the event loop)
``node-pong``      a duav :class:`Node`: subscribe(Estimate) -> decode -> publish (defaults)
``node-ping``      a duav Node pinging with Estimate messages from its event loop
``nodeb-pong``     a duav Node with ``msg_type=None`` (event-loop hop, no codec)
``nodeb-ping``     its pinger (bytes through the event loop, no codec)
``nodei-pong``     as node-pong, its input ``inline=True`` (always on the Zenoh thread when idle)
``nodei-ping``     its pinger (inline input)
``nodeq-pong``     as node-pong, its input ``inline=False`` (every message handed to the loop)
``nodeq-ping``     its pinger (queued input)
``nodev-pong``     as node-pong, its input validated field by field (the external boundary)
``nodev-ping``     its pinger (validated input)
``nodep-pong``     as node-pong, decoding with the model's own validation (pydantic only)
``nodep-ping``     its pinger (the reference decode path)
``nodes-pong``     as node-pong, its work stamped per stage, each stage repeated (cold/warm)
``raw-img-rx``     zenoh-python image receiver (to_bytes + frombuffer in the callback)
``raw-img-tx``     zenoh-python 30 Hz image sender (stamp in the attachment)
``node-img-rx``    duav Node: subscribe(Image, keep_last) -> decode on the loop
``node-img-tx``    duav Node: 30 Hz timer -> Image -> encode -> publish
=================  ====================================================================

Every process opens a **peer** that connects to the benchmark's router and listens on
``tcp/127.0.0.1:0`` (the runtime's topology: node-to-node traffic goes direct after
gossip), multicast scouting off.  Responders declare a liveliness token once subscribed;
initiators wait for it and for the direct peer transport (events, bounded), warm up, measure,
then publish ``<prefix>/control/stop``.  The last stdout line is ``RESULT <json>``.
"""

from __future__ import annotations

import json
import os
import struct
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import psutil
import zenoh
from pydantic import BaseModel, ConfigDict

from duav.runtime.node import Node, NodeRuntimeSpec, Rx
from duav.runtime.zsession import make_config
from schemas import Estimate, Image, decode, decode_trusted, encode

PREFIX = "duavbench"
ATT = struct.Struct("<qqB")  # seq, stamp_ns, warm-up flag (raw images)


class BenchSetupError(RuntimeError):
    """The peer, the token or the direct transport did not appear in time."""


class _NoParams(BaseModel):
    model_config = ConfigDict(extra="forbid")


def open_peer(opt: dict[str, Any]) -> zenoh.Session:
    cfg = make_config("peer", ["tcp/127.0.0.1:0"], [opt["router"]])
    if not opt.get("shm", True):
        cfg.insert_json5("transport/shared_memory/enabled", "false")
    return zenoh.open(cfg)


def wait_for_responder(session: zenoh.Session, role: str, timeout_s: float) -> str:
    """Block until the responder's liveliness token and a direct peer transport exist.

    Returns the responder's Zenoh id.  Both are events (liveliness subscriber and transport
    events listener, each with history), never a poll.
    """
    token_seen = threading.Event()
    peer_seen = threading.Event()
    peers: list[str] = []

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            token_seen.set()

    def on_transport(ev: Any) -> None:
        if ev.kind == zenoh.SampleKind.PUT and ev.transport.whatami == zenoh.WhatAmI.PEER:
            peers.append(str(ev.transport.zid))
            peer_seen.set()

    deadline = time.monotonic() + timeout_s
    sub = session.liveliness().declare_subscriber(f"{PREFIX}/alive/{role}", on_token,
                                                  history=True)
    lis = session.info.declare_transport_events_listener(on_transport, history=True)
    try:
        if not token_seen.wait(max(0.0, deadline - time.monotonic())):
            raise BenchSetupError(f"responder {role!r} not alive within {timeout_s} s")
        if not peer_seen.wait(max(0.0, deadline - time.monotonic())):
            raise BenchSetupError(f"no direct peer transport to {role!r} within {timeout_s} s")
    finally:
        sub.undeclare()
        lis.undeclare()
    return peers[0]


def estimate_msg() -> Estimate:
    rng = np.random.default_rng(1)
    return Estimate(stamp_ns=time.time_ns(), estimator="gtsam", g_T_m=np.eye(4),
                    v_g=rng.normal(size=3), cov=np.eye(6) * 1e-4, reliable=True,
                    vision_age_s=0.01, success_rate=0.9, trace={"ping": 0})


class _Cpu:
    def __init__(self) -> None:
        self.p = psutil.Process()
        self.t0 = 0.0
        self.c0 = 0.0

    def start(self) -> None:
        c = self.p.cpu_times()
        self.c0, self.t0 = c.user + c.system, time.perf_counter()

    def pct(self) -> float:
        c = self.p.cpu_times()
        wall = time.perf_counter() - self.t0
        return 100.0 * (c.user + c.system - self.c0) / wall if wall > 0 else float("nan")


def _peers(session: zenoh.Session) -> list[str]:
    return [str(z) for z in session.info.peers_zid()]


# -- (a) round trips -----------------------------------------------------------------------


class _PingState:
    """Ping bookkeeping shared by the raw and node pingers (one outstanding ping)."""

    def __init__(self, n: int, warm: int) -> None:
        self.n, self.warm = n, warm
        self.total = n + warm
        self.t_send = [0] * self.total
        self.rtt_ns: list[int] = []
        self.cur = 0
        self.resent = 0
        self.stale = 0
        self.done = threading.Event()
        self.lock = threading.Lock()


def _echo_pong(opt: dict[str, Any], reply: Callable[[zenoh.Sample], Any]) -> dict[str, Any]:
    """A raw zenoh-python responder: every ping answered with ``reply(sample)`` in the Zenoh
    callback (no event loop), until the pinger's stop."""
    s = open_peer(opt)
    stop = threading.Event()
    pub = s.declare_publisher(f"{PREFIX}/pong")
    count = [0]

    def on_ping(sample: zenoh.Sample) -> None:
        pub.put(reply(sample))
        count[0] += 1

    sub = s.declare_subscriber(f"{PREFIX}/ping", on_ping)
    stop_sub = s.declare_subscriber(f"{PREFIX}/control/stop", lambda _s: stop.set())
    tok = s.liveliness().declare_token(f"{PREFIX}/alive/pong")
    stop.wait(opt["timeout_s"])
    res = {"echoed": count[0], "stopped": stop.is_set(), "peers": _peers(s)}
    for d in (tok, sub, stop_sub, pub):
        d.undeclare()
    s.close()
    return res


def raw_pong(opt: dict[str, Any]) -> dict[str, Any]:
    return _echo_pong(opt, lambda sample: sample.payload)


def rawc_pong(opt: dict[str, Any]) -> dict[str, Any]:
    """raw-pong with the codec: trusted decode + encode in the Zenoh callback (no event loop)."""
    return _echo_pong(opt, lambda sample: encode(decode_trusted(sample.payload.to_bytes(),
                                                                Estimate)))


def _raw_pinger(opt: dict[str, Any], payload: Callable[[int], bytes],
                index_of: Callable[[bytes], int], payload_bytes: int) -> dict[str, Any]:
    """A raw zenoh-python pinger, one ping outstanding: ping ``i`` is ``payload(i)``, a pong's
    ping number ``index_of(its bytes)`` (both in the Zenoh callback, timed in the RTT, as the
    node pinger's decode is)."""
    s = open_peer(opt)
    pub = s.declare_publisher(f"{PREFIX}/ping")
    st = _PingState(opt["n"], opt["warm"])

    def send(i: int) -> None:
        st.t_send[i] = time.perf_counter_ns()
        pub.put(payload(i))

    def on_pong(sample: zenoh.Sample) -> None:
        i = index_of(sample.payload.to_bytes())  # the pong in hand (decoded, for raw-codec)
        t = time.perf_counter_ns()  # as a node's callback stamps it: after the decode
        with st.lock:
            if i != st.cur:
                st.stale += 1
                return
            if i >= st.warm:
                st.rtt_ns.append(t - st.t_send[i])
            st.cur = i + 1
            if st.cur >= st.total:
                st.done.set()
                return
            send(st.cur)

    sub = s.declare_subscriber(f"{PREFIX}/pong", on_pong)
    peer = wait_for_responder(s, "pong", opt["setup_timeout_s"])
    deadline = time.monotonic() + opt["timeout_s"]
    with st.lock:
        send(0)
    last = -1
    while not st.done.wait(0.5) and time.monotonic() < deadline:
        with st.lock:  # watchdog: a ping or pong lost (never seen on loopback): resend
            if st.cur == last:
                st.resent += 1
                send(st.cur)
            last = st.cur
    res = {"rtt_ns": st.rtt_ns, "resent": st.resent, "stale": st.stale,
           "complete": st.done.is_set(), "payload_bytes": payload_bytes, "peer": peer}
    sub.undeclare()
    s.put(f"{PREFIX}/control/stop", b"")
    pub.undeclare()
    s.close()
    return res


def rawc_ping(opt: dict[str, Any]) -> dict[str, Any]:
    """raw-ping with the codec in the Zenoh callback, messages built as node-ping builds them."""
    template = estimate_msg()
    return _raw_pinger(
        opt, lambda i: encode(template.model_copy(update={"stamp_ns": time.time_ns(),
                                                          "trace": {"ping": i}})),
        lambda b: decode_trusted(b, Estimate).trace.get("ping", -1), len(encode(template)))


def raw_ping(opt: dict[str, Any]) -> dict[str, Any]:
    body = encode(estimate_msg())
    return _raw_pinger(opt, lambda i: i.to_bytes(8, "little") + body,
                       lambda b: int.from_bytes(b[:8], "little"), 8 + len(body))


class _NodePong(Node):
    Config = _NoParams
    INPUTS = ("ping",)
    OUTPUTS = ("pong",)
    opt: dict[str, Any] = {}

    def setup(self) -> None:
        self.loop_us: list[float] = []  # zenoh callback enqueue -> user callback (after decode)
        self.codec = not self.opt.get("bytes", False)
        self.advertise("pong")
        if self.opt.get("pydantic_only"):  # the reference decode path (model_validate)
            self.subscribe("ping", None, lambda p, rx: self.on_ping(
                decode(p, Estimate, pydantic_only=True), rx))
        elif self.opt.get("stages"):
            self.stages: list[tuple[int, ...]] = []
            self.raw_pub = self.session.declare_publisher(self.key("pong"))
            self.subscribe("ping", None, self.on_ping_stages)
        elif self.codec:
            self.subscribe("ping", Estimate, self.on_ping,
                           trusted=not self.opt.get("validated", False),
                           inline=self.opt.get("inline"))
        else:
            self.raw_pub = self.session.declare_publisher(self.key("pong"))
            self.subscribe("ping", None, self.on_ping_bytes)

    def on_ping(self, msg: Estimate, rx: Rx) -> None:
        self.loop_us.append((time.time_ns() - rx.recv_ns) / 1e3)
        self.publish("pong", msg)

    def on_ping_bytes(self, payload: bytes, rx: Rx) -> None:
        self.loop_us.append((time.time_ns() - rx.recv_ns) / 1e3)
        self.raw_pub.put(payload)

    def on_ping_stages(self, payload: bytes, rx: Rx) -> None:
        """The codec pong's work split into stamped stages, each repeated at once (warm)."""
        pc = time.perf_counter_ns
        t0w = time.time_ns()
        t0 = pc()
        msg = decode_trusted(payload, Estimate)
        t1 = pc()
        decode_trusted(payload, Estimate)
        t2 = pc()
        body = encode(msg)
        t3 = pc()
        encode(msg)
        t4 = pc()
        self.raw_pub.put(body)
        t5 = pc()
        self.stages.append((t0w - rx.recv_ns, t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4))


class _NodePing(Node):
    Config = _NoParams
    INPUTS = ("pong",)
    OUTPUTS = ("ping",)
    AUTO_READY = False
    opt: dict[str, Any] = {}

    def setup(self) -> None:
        o = self.opt
        self.st = _PingState(o["n"], o["warm"])
        self.codec = not o.get("bytes", False)
        self.template = estimate_msg()
        self.body = encode(self.template)
        self.last = -1
        self.advertise("ping")
        if o.get("pydantic_only"):
            self.subscribe("pong", None, lambda p, rx: self.on_pong(
                decode(p, Estimate, pydantic_only=True), rx))
        elif self.codec:
            self.subscribe("pong", Estimate, self.on_pong,
                           trusted=not self.opt.get("validated", False),
                           inline=self.opt.get("inline"))
        else:
            self.raw_pub = self.session.declare_publisher(self.key("ping"))
            self.subscribe("pong", None, self.on_pong_bytes)
        self.peer = wait_for_responder(self.session, "pong", o["setup_timeout_s"])
        self.deadline = time.monotonic() + o["timeout_s"]
        self.timer(0.5, self.watchdog)
        self.call_at(time.monotonic_ns(), lambda: self.send(0))

    def send(self, i: int) -> None:
        self.st.t_send[i] = time.perf_counter_ns()
        if self.codec:
            self.publish("ping", self.template.model_copy(
                update={"stamp_ns": time.time_ns(), "trace": {"ping": i}}))
        else:
            self.raw_pub.put(i.to_bytes(8, "little") + self.body)

    def _got(self, i: int, t: int) -> None:
        st = self.st
        if i != st.cur:
            st.stale += 1
            return
        if i >= st.warm:
            st.rtt_ns.append(t - st.t_send[i])
        st.cur = i + 1
        if st.cur >= st.total:
            st.done.set()
            self.request_stop("done")
            return
        self.send(st.cur)

    def on_pong(self, msg: Estimate, rx: Rx) -> None:
        self._got(msg.trace.get("ping", -1), time.perf_counter_ns())

    def on_pong_bytes(self, payload: bytes, rx: Rx) -> None:
        t = time.perf_counter_ns()
        self._got(int.from_bytes(payload[:8], "little"), t)

    def watchdog(self) -> None:
        if time.monotonic() > self.deadline:
            self.request_stop("timeout")
        elif self.st.cur == self.last and not self.st.done.is_set():
            self.st.resent += 1
            self.send(self.st.cur)
        self.last = self.st.cur


def _node_spec(node_id: str, opt: dict[str, Any], inputs: dict[str, str],
               outputs: dict[str, str]) -> NodeRuntimeSpec:
    return NodeRuntimeSpec(id=node_id, prefix=PREFIX, connect=[opt["router"]],
                           listen=["tcp/127.0.0.1:0"], inputs=inputs, outputs=outputs)


def _run_node(cls: type[Node], node_id: str, opt: dict[str, Any], inputs: dict[str, str],
              outputs: dict[str, str]) -> tuple[Any, zenoh.Session]:
    cls.opt = opt  # type: ignore[attr-defined]
    s = open_peer(opt)
    node = cls(_node_spec(node_id, opt, inputs, outputs), session=s)
    # stop requests (control/stop) and a bound on the run: the node stops itself
    node.call_at(time.monotonic_ns() + int(opt["timeout_s"] * 1e9),
                 lambda: node.request_stop("timeout"))
    node.run()
    return node, s


STAGES = ("enqueue_to_callback", "decode", "decode_again", "encode", "encode_again", "put")


def node_pong(opt: dict[str, Any]) -> dict[str, Any]:
    node, s = _run_node(_NodePong, "pong", opt, {"ping": "ping"}, {"pong": "pong"})
    res = {"echoed": len(node.loop_us), "loop_us": node.loop_us,
           "stopped": node._stopping_reason, "peers": _peers(s)}
    if opt.get("stages"):  # per stage p50 (us); "_again" = the same call repeated at once
        a = np.asarray(node.stages, float).reshape(-1, len(STAGES)) / 1e3
        res["stages_p50_us"] = {k: float(np.median(a[:, i])) for i, k in enumerate(STAGES)}
    s.close()
    return res


def node_ping(opt: dict[str, Any]) -> dict[str, Any]:
    node, s = _run_node(_NodePing, "ping", opt, {"pong": "pong"}, {"ping": "ping"})
    st = node.st
    res = {"rtt_ns": st.rtt_ns, "resent": st.resent, "stale": st.stale,
           "complete": st.done.is_set(), "payload_bytes": len(node.body), "peer": node.peer}
    s.put(f"{PREFIX}/control/stop", b"")
    s.close()
    return res


# -- (b) images ----------------------------------------------------------------------------


def _frame(opt: dict[str, Any]) -> np.ndarray:
    h, w = opt["shape"][:2]
    rng = np.random.default_rng(2)
    return rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)


class _RxStats:
    def __init__(self) -> None:
        self.lat_us: list[float] = []
        self.received = 0
        self.warm_received = 0
        self.bad = 0
        self.sent: int | None = None
        self.cpu = _Cpu()
        self.cpu_pct = float("nan")
        self.end = threading.Event()

    def result(self, peers: list[str], drops_keep_last: int = 0) -> dict[str, Any]:
        return {"lat_us": self.lat_us, "received": self.received, "sent": self.sent,
                "warm_received": self.warm_received, "bad": self.bad, "cpu_pct": self.cpu_pct,
                "keep_last_drops": drops_keep_last, "got_end": self.end.is_set(), "peers": peers}


def raw_img_rx(opt: dict[str, Any]) -> dict[str, Any]:
    s = open_peer(opt)
    st = _RxStats()
    shape = tuple(opt["shape"])

    def on_frame(sample: zenoh.Sample) -> None:
        b = sample.payload.to_bytes()
        img = np.frombuffer(b, np.uint8).reshape(shape)
        t = time.time_ns()
        att = sample.attachment
        if att is None or img[0, 0, 0] < 0:
            st.bad += 1
            return
        _, stamp, warm = ATT.unpack(att.to_bytes())
        if warm:
            st.warm_received += 1
            return
        if st.received == 0:
            st.cpu.start()
        st.received += 1
        st.lat_us.append((t - stamp) / 1e3)

    def on_end(sample: zenoh.Sample) -> None:
        st.sent = int(json.loads(sample.payload.to_bytes())["sent"])
        st.cpu_pct = st.cpu.pct()
        st.end.set()

    subs = [s.declare_subscriber(f"{PREFIX}/image", on_frame),
            s.declare_subscriber(f"{PREFIX}/image_end", on_end)]
    tok = s.liveliness().declare_token(f"{PREFIX}/alive/img_rx")
    st.end.wait(opt["timeout_s"])
    res = st.result(_peers(s))
    for d in (tok, *subs):
        d.undeclare()
    s.close()
    return res


def raw_img_tx(opt: dict[str, Any]) -> dict[str, Any]:
    s = open_peer(opt)
    pub = s.declare_publisher(f"{PREFIX}/image")
    frame = _frame(opt).tobytes()
    peer = wait_for_responder(s, "img_rx", opt["setup_timeout_s"])
    period_ns = int(1e9 / opt["rate_hz"])
    n_warm, n = opt["warm"], opt["n"]
    cpu = _Cpu()
    late = 0
    next_ns = time.monotonic_ns()
    for i in range(n_warm + n):
        if i == n_warm:
            cpu.start()
        pub.put(frame, attachment=ATT.pack(i, time.time_ns(), i < n_warm))
        next_ns += period_ns
        wait_s = (next_ns - time.monotonic_ns()) / 1e9
        if wait_s > 0:
            time.sleep(wait_s)  # the source's 30 Hz pacing, not a wait for another process
        else:
            late += 1
    cpu_pct = cpu.pct()
    s.put(f"{PREFIX}/image_end", json.dumps({"sent": n}).encode())
    res = {"sent": n, "cpu_pct": cpu_pct, "late_ticks": late, "frame_bytes": len(frame),
           "peer": peer}
    pub.undeclare()
    s.close()
    return res


class _NodeImgRx(Node):
    Config = _NoParams
    INPUTS = ("image",)
    opt: dict[str, Any] = {}

    def setup(self) -> None:
        self.st = _RxStats()
        self.drops0 = 0
        self.subscribe("image", Image, self.on_image, keep_last=True)
        self.subscribe("end", None, self.on_end, key="image_end")

    def on_image(self, msg: Image, rx: Rx) -> None:
        t = time.time_ns()
        st = self.st
        if msg.data.shape != tuple(self.opt["shape"]):
            st.bad += 1
            return
        if msg.trace.get("warm"):
            st.warm_received += 1
            return
        if st.received == 0:
            st.cpu.start()
            self.drops0 = self._inputs["image"].drops  # warm-up frames superseded: not counted
        st.received += 1
        st.lat_us.append((t - msg.stamp_ns) / 1e3)

    def on_end(self, payload: bytes, rx: Rx) -> None:
        # dispatched after every frame that arrived before it (one FIFO event loop)
        self.st.sent = int(json.loads(payload)["sent"])
        self.st.cpu_pct = self.st.cpu.pct()
        self.st.end.set()
        self.request_stop("end")


class _NodeImgTx(Node):
    Config = _NoParams
    OUTPUTS = ("image",)
    AUTO_READY = False
    opt: dict[str, Any] = {}

    def setup(self) -> None:
        o = self.opt
        self.frame = _frame(o)
        self.i = 0
        self.cpu = _Cpu()
        self.cpu_pct = float("nan")
        self.n_warm, self.n = o["warm"], o["n"]
        self.advertise("image")
        self.peer = wait_for_responder(self.session, "img_rx", o["setup_timeout_s"])
        self.t = self.timer(1.0 / o["rate_hz"], self.tick)

    def tick(self) -> None:
        i = self.i
        if i == self.n_warm:
            self.cpu.start()
        if i >= self.n_warm + self.n:
            self.cpu_pct = self.cpu.pct()
            self.t.active = False
            self.session.put(self.key("image_end"), json.dumps({"sent": self.n}).encode())
            self.request_stop("sent all")
            return
        self.publish("image", Image(stamp_ns=time.time_ns(), data=self.frame,
                                    trace={"warm": 1} if i < self.n_warm else {}))
        self.i += 1


def node_img_rx(opt: dict[str, Any]) -> dict[str, Any]:
    _NodeImgRx.opt = opt
    s = open_peer(opt)
    node = _NodeImgRx(_node_spec("img_rx", opt, {"image": "image"}, {}), session=s)
    node.call_at(time.monotonic_ns() + int(opt["timeout_s"] * 1e9),
                 lambda: node.request_stop("timeout"))
    node.run()
    res = node.st.result(_peers(s), node._inputs["image"].drops - node.drops0)
    s.close()
    return res


def node_img_tx(opt: dict[str, Any]) -> dict[str, Any]:
    node, s = _run_node(_NodeImgTx, "img_tx", opt, {}, {"image": "image"})
    res = {"sent": node.n if node.i >= node.n_warm + node.n else node.i - node.n_warm,
           "cpu_pct": node.cpu_pct, "frame_bytes": node.frame.nbytes, "peer": node.peer}
    s.close()
    return res


ROLES = {
    "raw-pong": raw_pong, "raw-ping": raw_ping,
    "rawc-pong": rawc_pong, "rawc-ping": rawc_ping,
    "node-pong": node_pong, "node-ping": node_ping,
    "nodeb-pong": lambda o: node_pong({**o, "bytes": True}),
    "nodeb-ping": lambda o: node_ping({**o, "bytes": True}),
    "nodep-pong": lambda o: node_pong({**o, "pydantic_only": True}),
    "nodep-ping": lambda o: node_ping({**o, "pydantic_only": True}),
    "nodes-pong": lambda o: node_pong({**o, "stages": True}),
    "nodei-pong": lambda o: node_pong({**o, "inline": True}),
    "nodei-ping": lambda o: node_ping({**o, "inline": True}),
    "nodeq-pong": lambda o: node_pong({**o, "inline": False}),
    "nodeq-ping": lambda o: node_ping({**o, "inline": False}),
    "nodev-pong": lambda o: node_pong({**o, "validated": True}),
    "nodev-ping": lambda o: node_ping({**o, "validated": True}),
    "raw-img-rx": raw_img_rx, "raw-img-tx": raw_img_tx,
    "node-img-rx": node_img_rx, "node-img-tx": node_img_tx,
}


def main(argv: list[str]) -> int:
    role, opt = argv[0], json.loads(argv[1])
    try:
        res = ROLES[role](opt)
    except BenchSetupError as exc:
        res = {"error": str(exc)}
    res["role"], res["pid"] = role, os.getpid()
    sys.stdout.write("RESULT " + json.dumps(res) + "\n")
    sys.stdout.flush()
    return 0 if "error" not in res else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
