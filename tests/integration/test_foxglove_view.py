"""The Foxglove live view against the running default graph: real processes, free ports.

A client written from the public Foxglove WebSocket protocol spec (duav.view.wsclient, no
Foxglove code) subscribes to every advertised channel and decodes each message with the
schema the server advertised (protobuf descriptors, JSON schemas); the true marker pose it
receives is compared with the simulation truth read over Zenoh at the same stamps.
"""

from __future__ import annotations

import subprocess
import sys
import threading
from collections.abc import Iterator
from typing import Any

import cv2
import jsonschema
import numpy as np
import pytest

from duav.geometry import R_from_quat
from duav.view.convert import TOPICS
from duav.view.wsclient import FoxgloveWsClient, Received
from schemas import SimDrone, decode
from tests.conftest import REPO, LauncherProc, client_session, free_port

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.fixture(scope="module")
def graph() -> Iterator[dict[str, Any]]:
    zport, udp, ws = free_port(), free_port(), free_port()
    lp = LauncherProc(
        str(REPO / "graph.yaml"), "--enable", "foxglove", "--no-record", "--keep-running",
        "--listen", f"tcp/127.0.0.1:{zport}", "--status-period", "0",
        "--set", f"foxglove.port={ws}", "--set", "foxglove.image_hz=5",
        "--set", f"fri.port={udp}", "--set", f"krc_sim.remote_port={udp}",
        "--set", f"fri.shm_name=duav_fri_fox_{udp}",
        "--set", f"fri_bridge.shm_name=duav_fri_fox_{udp}")
    try:
        lp.wait_for("ready in", timeout=60)
        yield {"zport": zport, "ws": ws, "lp": lp}
    finally:
        lp.stop()


def _tf(got: dict[str, list[Received]]) -> dict[str, list[Any]]:
    by_child: dict[str, list[Any]] = {}
    for r in got.get("/tf", []):
        for t in r.message.transforms:
            by_child.setdefault(f"{t.parent_frame_id}->{t.child_frame_id}", []).append(t)
    return by_child


def _entities(got: dict[str, list[Received]]) -> set[str]:
    return {e.id for r in got.get("/scene", []) for e in r.message.entities}


def _complete(got: dict[str, list[Received]]) -> bool:
    tf = _tf(got)
    est = [r.message for r in got.get("/plot/estimate", [])]
    return ({"g->h", "h->c", "g->m", "g->m_true"} <= set(tf)
            and {"estimate", "drone_true", "camera_frustum", "reachable_space"}
            <= _entities(got)
            and len(got.get("/camera/image", [])) >= 3 and got.get("/camera/annotations")
            and any(e["reliable"] and "error_norm_m" in e for e in est)
            and got.get("/plot/fri") and any("->" in r.message.message
                                              for r in got.get("/log", [])))


def test_a_protocol_client_sees_the_whole_view(graph: dict[str, Any]) -> None:
    truth: dict[int, np.ndarray] = {}
    lock = threading.Lock()

    def on_truth(sample: Any) -> None:
        m = decode(sample.payload.to_bytes(), SimDrone)
        with lock:
            truth[m.stamp_ns] = m.g_T_m

    zs = client_session(graph["zport"], user="monitor")  # the read-only role suffices
    sub = zs.declare_subscriber("duav/sim/drone", on_truth)
    try:
        with FoxgloveWsClient(f"ws://127.0.0.1:{graph['ws']}") as c:
            # Read-only: no client publishing, parameters or services are offered.
            caps = set(c.server_info.get("capabilities", []))
            assert not caps & {"clientPublish", "parameters", "services"}, caps
            chans = c.wait_topics(TOPICS, timeout_s=10)
            c.subscribe(chans.values())
            got = c.collect(60, until=_complete)
    finally:
        sub.undeclare()
        zs.close()
    tf = _tf(got)
    assert _complete(got), {k: len(v) for k, v in got.items()} | {"tf": sorted(tf)}

    # Every message decoded with the advertised schema; JSON ones validate against theirs.
    for topic, items in got.items():
        ch = items[0].channel
        assert ch.encoding == ("json" if isinstance(TOPICS[topic], dict) else "protobuf")
        if ch.encoding == "json":
            schema = __import__("json").loads(ch.schema)
            for r in items:
                jsonschema.validate(r.message, schema)
        else:
            assert ch.schema_name == f"foxglove.{TOPICS[topic].__name__}"

    # The true marker pose in Foxglove is the simulation's, at the same stamp.
    matched = 0
    with lock:
        for t in tf["g->m_true"]:
            stamp = t.timestamp.seconds * 1_000_000_000 + t.timestamp.nanos
            T = truth.get(stamp)
            if T is None:
                continue
            matched += 1
            p = [t.translation.x, t.translation.y, t.translation.z]
            q = [t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z]
            assert np.allclose(p, T[:3, 3], atol=1e-9)
            assert np.allclose(R_from_quat(q), T[:3, :3], atol=1e-9)
    assert matched >= 5, matched

    # The camera frame: a JPEG of the scaled size, annotations on shown frames only.
    img = got["/camera/image"][-1].message
    assert img.format == "jpeg" and img.frame_id == "c"
    frame = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
    assert frame is not None and frame.shape == (360, 640, 3)
    shown = {(r.message.timestamp.seconds, r.message.timestamp.nanos)
             for r in got["/camera/image"]}
    for r in got["/camera/annotations"]:
        assert (r.message.timestamp.seconds, r.message.timestamp.nanos) in shown
    # Estimate vs truth: the plotted error is the estimate minus the truth, and small.
    # (most estimates carry it: the view pairs each sampled estimate with the truth of the
    # same tick -- converted after it, the truth was a tick older and the pair was rare)
    est = [r.message for r in got["/plot/estimate"] if "error_m" in r.message]
    assert len(est) >= 0.5 * len(got["/plot/estimate"]), (len(est), len(got["/plot/estimate"]))
    for e in est:
        for k in "xyz":
            assert e["error_m"][k] == pytest.approx(e["estimate_m"][k] - e["truth_m"][k],
                                                    abs=1e-12)
    reliable = [e["error_norm_m"] for e in est if e["reliable"]]
    assert np.median(reliable) < 0.05, np.median(reliable)
    fri = got["/plot/fri"][-1].message
    assert {"p50", "p99"} <= set(fri["reply_latency_us"]) and fri["quality"] >= 0


def test_laptop_view_serves_from_a_client_session(graph: dict[str, Any]) -> None:
    ws = free_port()
    p = subprocess.Popen(
        [sys.executable, "-m", "duav.view", "--connect", f"tcp/127.0.0.1:{graph['zport']}",
         "--port", str(ws), "--duration", "30"], cwd=REPO, stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert p.stdout is not None
        for line in p.stdout:  # bounded by --duration
            if "Foxglove view on" in line:
                break
        with FoxgloveWsClient(f"ws://127.0.0.1:{ws}") as c:
            chans = c.wait_topics(["/tf", "/plot/estimate"], timeout_s=10)
            c.subscribe(chans.values())
            got = c.collect(20, until=lambda g: {"g->h", "g->m"} <= set(_tf(g)))
        assert {"g->h", "g->m"} <= set(_tf(got)), {k: len(v) for k, v in got.items()}
        assert "/camera/image" not in got  # frames stay on the robot unless --image
    finally:
        p.terminate()
        p.wait(timeout=20)
