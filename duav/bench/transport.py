"""Transport: duav Node runtime beside raw zenoh-python, process to process on loopback.

(a) round trip of a ~500 B Estimate, ping -> pong -> ping between two OS processes, RTT
reported (not halved); ours = both ends duav Nodes with the runtime's defaults (Zenoh
callback -> decode -> callback -> encode -> publish, on the Zenoh thread while the loop is idle
and the input's callbacks are quick: ``inline=None``), raw = zenoh-python callbacks putting
bytes; plus diagnostic variants ``raw-codec`` (the codec in raw zenoh-python callbacks, no
event loop) and ``node-bytes`` (no codec) that split the overhead, ``node-queued`` (both
inputs ``inline=False``: every message handed from the Zenoh thread to the event loop, the
runtime's default before), ``node-inline`` (``inline=True``),
``node-validated`` (inputs validated field by field: the external boundary's decode, as for a
replay), ``node-pydantic`` (decode validated by the model itself, the path before the compiled
checks) and, with ``--stages``, ``node-stages`` (the codec pong's work stamped per stage).
(b) 1280x720x3 uint8 frames at 30 Hz: stamp -> receipt after decode, CPU % of each side,
drops, Zenoh shared memory on (default config) vs off, ours beside raw.

Topology = the runtime's: this process opens a router (as the launcher does) on an explicit
tcp/127.0.0.1 port; each side is a peer process connecting to it and listening on
tcp/127.0.0.1:0, so after gossip the two peers talk directly; multicast scouting off.
Rounds of (a) interleave the variants so that machine load hits them alike.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from duav.bench.common import percentiles
from duav.runtime.transport_probe import PREFIX
from duav.runtime.zsession import open_session

REPO = Path(__file__).resolve().parents[2]
PING_VARIANTS = {"raw": ("raw-pong", "raw-ping"), "node": ("node-pong", "node-ping"),
                 "raw-codec": ("rawc-pong", "rawc-ping"),
                 "node-inline": ("nodei-pong", "nodei-ping"),
                 "node-queued": ("nodeq-pong", "nodeq-ping"),
                 "node-bytes": ("nodeb-pong", "nodeb-ping"),
                 "node-validated": ("nodev-pong", "nodev-ping"),
                 "node-pydantic": ("nodep-pong", "nodep-ping"),
                 "node-stages": ("nodes-pong", "node-ping")}
IMG_VARIANTS = {"raw": ("raw-img-rx", "raw-img-tx"), "node": ("node-img-rx", "node-img-tx")}


class TransportBenchError(RuntimeError):
    """A benchmark process failed, timed out or returned no result."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--pings", type=int, default=10_000,
                        help="measured round trips per variant per round (default 10000)")
    parser.add_argument("--warm-pings", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=3,
                        help="rounds of (a); the variants are interleaved in each round")
    parser.add_argument("--image-seconds", type=float, default=20.0,
                        help="measured seconds of 30 Hz frames per configuration")
    parser.add_argument("--rate-hz", type=float, default=30.0)
    parser.add_argument("--stages", action="store_true",
                        help="add the diagnostic variant node-stages: the codec pong's work "
                        "stamped per stage, each stage repeated at once (cold vs warm)")
    parser.add_argument("--codec", action="store_true",
                        help="add (c): the codec's CPU per call in this process (encode, the "
                        "generic encoder, trusted / validated / pydantic decode), interleaved")
    parser.add_argument("--skip", nargs="*", default=[],
                        choices=("a", "b", "raw-codec", "node-inline", "node-queued",
                                 "node-bytes",
                                 "node-validated", "node-pydantic"),
                        help="leave out an experiment or the diagnostic variant")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _spawn(role: str, opt: dict[str, Any]) -> subprocess.Popen[str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH")
                                     else "")
    return subprocess.Popen(
        [sys.executable, "-m", "duav.runtime.transport_probe", role, json.dumps(opt)],
        cwd=REPO, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, start_new_session=True)


def _collect(p: subprocess.Popen[str], role: str, timeout_s: float) -> dict[str, Any]:
    try:
        out, err = p.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        raise TransportBenchError(f"{role} did not finish within {timeout_s} s; stderr:\n"
                                  + err[-2000:]) from None
    lines = [ln for ln in out.splitlines() if ln.startswith("RESULT ")]
    if not lines:
        raise TransportBenchError(f"{role} exited {p.returncode} without a result; stderr:\n"
                                  + err[-2000:])
    res: dict[str, Any] = json.loads(lines[-1][len("RESULT "):])
    if "error" in res:
        raise TransportBenchError(f"{role}: {res['error']}; stderr:\n{err[-2000:]}")
    return res


def _pair(responder: str, initiator: str, opt: dict[str, Any],
          run_s: float) -> tuple[dict[str, Any], dict[str, Any]]:
    """Start both processes at once (the initiator waits on the responder's token)."""
    opt = {**opt, "timeout_s": opt["setup_timeout_s"] + run_s + 5.0}
    pr = _spawn(responder, opt)
    pi = _spawn(initiator, opt)
    try:
        ri = _collect(pi, initiator, opt["timeout_s"] + 10.0)
        rr = _collect(pr, responder, 15.0)
    finally:
        for p in (pi, pr):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.communicate()
    return rr, ri


def _ping_round(variant: str, opt: dict[str, Any]) -> dict[str, Any]:
    responder, initiator = PING_VARIANTS[variant]
    run_s = 2.0 + (opt["n"] + opt["warm"]) * 2e-3  # generous: 2 ms per round trip
    pong, ping = _pair(responder, initiator, opt, run_s)
    if not ping["complete"]:
        raise TransportBenchError(f"{variant}: only {len(ping['rtt_ns'])} of {opt['n']} round "
                                  "trips completed")
    return {"rtt_us": np.asarray(ping["rtt_ns"], float) / 1e3, "resent": ping["resent"],
            "stale": ping["stale"], "payload_bytes": ping["payload_bytes"],
            "loop_us": pong.get("loop_us", []), "direct": bool(ping["peer"]),
            "stages_p50_us": pong.get("stages_p50_us")}


def run_pings(router: str, args: argparse.Namespace) -> tuple[list[dict[str, Any]], dict]:
    variants = ["raw", "node"] + [v for v in ("raw-codec", "node-queued", "node-inline",
                                               "node-bytes",
                                               "node-validated", "node-pydantic")
                                  if not args.smoke and v not in args.skip]
    if getattr(args, "stages", False):
        variants.append("node-stages")
    n, warm, rounds = (300, 100, 1) if args.smoke else (args.pings, args.warm_pings, args.rounds)
    opt = {"router": router, "n": n, "warm": warm, "setup_timeout_s": 10.0}
    acc: dict[str, list[dict[str, Any]]] = {v: [] for v in variants}
    for r in range(rounds):
        order = variants if r % 2 == 0 else variants[::-1]
        for v in order:
            acc[v].append(_ping_round(v, opt))
    rows, detail = [], {}
    base: dict[str, float] = {}
    for v in variants:
        rtt = np.concatenate([x["rtt_us"] for x in acc[v]])
        pc = percentiles(rtt)
        loop = np.concatenate([np.asarray(x["loop_us"], float) for x in acc[v]])
        if v == "raw":
            base = pc
        row: dict[str, Any] = {
            "exp": "a rtt 500B", "variant": v, "n": pc["n"],
            "p50_us": pc["p50"], "p99_us": pc["p99"], "p99.9_us": pc["p99.9"],
            "max_us": pc["max"],
            "x_raw_p50": pc["p50"] / base["p50"], "x_raw_p99": pc["p99"] / base["p99"],
            "x_raw_p99.9": pc["p99.9"] / base["p99.9"],
            "resent": sum(x["resent"] for x in acc[v]),
            "direct": all(x["direct"] for x in acc[v]),
        }
        if loop.size:
            row["pong_loop_p50_us"] = float(np.median(loop))
        rows.append(row)
        if acc[v][0]["stages_p50_us"]:
            row["stages_p50_us"] = {k: [x["stages_p50_us"][k] for x in acc[v]]
                                    for k in acc[v][0]["stages_p50_us"]}
        detail[v] = {"round_p50_us": [float(np.median(x["rtt_us"])) for x in acc[v]],
                     "payload_bytes": acc[v][0]["payload_bytes"],
                     "pong_enqueue_to_callback_us": percentiles(loop) if loop.size else None}
    return rows, detail


def run_images(router: str, args: argparse.Namespace) -> tuple[list[dict[str, Any]], dict]:
    seconds = 1.0 if args.smoke else args.image_seconds
    n = max(1, round(seconds * args.rate_hz))
    warm = 5 if args.smoke else round(args.rate_hz)  # 1 s of warm-up frames
    rows, detail = [], {}
    for shm in (True, False):
        base: dict[str, float] = {}
        for v in ("raw", "node"):
            rx_role, tx_role = IMG_VARIANTS[v]
            opt = {"router": router, "shm": shm, "n": n, "warm": warm, "rate_hz": args.rate_hz,
                   "shape": [720, 1280, 3], "setup_timeout_s": 10.0}
            rx, tx = _pair(rx_role, tx_role, opt, (n + warm) / args.rate_hz + 2.0)
            lat = np.asarray(rx["lat_us"], float) / 1e3
            pc = percentiles(lat)
            if v == "raw":
                base = pc
            rows.append({
                "exp": "b 720p 30Hz", "variant": v, "shm": "on" if shm else "off",
                "n": pc.get("n", 0), "p50_ms": pc.get("p50", float("nan")),
                "p99_ms": pc.get("p99", float("nan")), "max_ms": pc.get("max", float("nan")),
                "x_raw_p50": pc.get("p50", float("nan")) / base.get("p50", float("nan")),
                "sent": tx["sent"], "received": rx["received"],
                "drops": tx["sent"] - rx["received"], "tx_cpu_pct": tx["cpu_pct"],
                "rx_cpu_pct": rx["cpu_pct"], "direct": bool(tx["peer"]),
            })
            detail[f"{v}-shm-{'on' if shm else 'off'}"] = {
                "keep_last_drops": rx["keep_last_drops"], "bad": rx["bad"],
                "late_ticks": tx.get("late_ticks"), "frame_bytes": tx["frame_bytes"],
                "got_end": rx["got_end"]}
    return rows, detail


def codec_cpu(rounds: int = 30, calls: int = 500) -> dict[str, Any]:
    """(c) Thread CPU time per codec call (us), the variants interleaved in shuffled order,
    ``rounds`` x ``calls`` each: per type, the median and min-max of the per-round figures.
    Warm (one process calling in a loop): the floor beneath the figures of (a)."""
    import random

    from duav.runtime.transport_probe import estimate_msg
    from schemas import ArmState, ImuSample, Setpoint, decode_trusted_with_pub_ns
    from schemas import decode_with_pub_ns as decode_v
    from schemas import encode as enc
    from schemas.codec import encode_generic

    msgs = {
        "Estimate": estimate_msg(),
        "ImuSample": ImuSample(stamp_ns=1, accel_i=np.array([0.1, 0.2, 9.8]),
                               gyro_i=np.zeros(3), q_w_i=np.array([1.0, 0, 0, 0])),
        "ArmState": ArmState(stamp_ns=1, g_T_h=np.eye(4), g_T_h_cmd=np.eye(4),
                             joints=np.zeros(7), fri_state=2, quality=3, remote_state="CMD",
                             counters={"missed": 2}),
        "Setpoint": Setpoint(stamp_ns=3, g_T_s=np.eye(4), strategy="stalk"),
    }
    rng = random.Random(15)
    out: dict[str, Any] = {"method": f"time.thread_time_ns per call, {rounds} rounds x {calls} "
                           "calls per variant, variants shuffled per round (us)"}
    for name, m in msgs.items():
        cls, p = type(m), enc(m)
        variants = {
            "encode": lambda m=m: enc(m),
            "encode_generic": lambda m=m: encode_generic(m),
            "decode_trusted": lambda p=p, c=cls: decode_trusted_with_pub_ns(p, c),
            "decode_validated": lambda p=p, c=cls: decode_v(p, c),
            "decode_pydantic": lambda p=p, c=cls: decode_v(p, c, pydantic_only=True),
        }
        per: dict[str, list[float]] = {k: [] for k in variants}
        for f in variants.values():
            for _ in range(200):
                f()
        for _ in range(rounds):
            order = list(variants)
            rng.shuffle(order)
            for k in order:
                f = variants[k]
                t0 = time.thread_time_ns()
                for _ in range(calls):
                    f()
                per[k].append((time.thread_time_ns() - t0) / calls / 1e3)
        out[name] = {"payload_bytes": len(p), **{
            k: {"median_us": float(np.median(v)), "min_us": float(np.min(v)),
                "max_us": float(np.max(v))} for k, v in per.items()}}
    return out


def run(args: argparse.Namespace) -> dict:
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    router = open_session("router", [router_ep])
    # as the launcher does once every node is ready: nodes hold their timers until they see it
    started = router.liveliness().declare_token(f"{PREFIX}/started")
    rows: list[dict[str, Any]] = []
    detail: dict[str, Any] = {"router": router_ep, "rtt": "round trip (not halved)"}
    try:
        if "a" not in args.skip:
            r, d = run_pings(router_ep, args)
            rows += r
            detail["a"] = d
        if getattr(args, "codec", False):
            detail["c"] = codec_cpu(3 if args.smoke else 30)
        if "b" not in args.skip:
            r, d = run_images(router_ep, args)
            rows += r
            detail["b"] = d
    finally:
        started.undeclare()
        router.close()
    detail["wall_s"] = time.monotonic() - t0
    return {"rows": rows, "detail": detail}
