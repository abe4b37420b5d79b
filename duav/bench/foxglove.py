"""Foxglove view: its CPU and the FRI loop with no view, an idle view and one viewer, interleaved.

One run of ``graph.yaml`` (real processes, free ports, the view off) carries every window.  The
view node (``nodes/foxglove_view.py`` with graph.yaml's ``foxglove`` params and core) is started
beside it by this benchmark the way the launcher starts nodes, and per round the three
configurations follow each other in a rotating order, each for ``--window`` seconds after
``--settle`` seconds:

* ``absent`` -- no view process (the baseline);
* ``idle``   -- the view running, no viewer connected;
* ``viewer`` -- one viewer: a Foxglove WebSocket protocol client (``duav.view.wsclient``)
  subscribed to every channel, decoding every message;
* ``viewer_3d`` -- the same viewer without the camera channels (image, calibration,
  annotations): the view then does not subscribe the 2.7 MB frames at all.

Per window: the view process's CPU (user + system, all threads) in % of one core; the FRI loop
as the simulated KRC sees it (``sim/arm``: cycles sent, replies missed and late, and the reply
latency histogram, differenced over the window); what the viewer received; the load average.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import yaml

from duav.runtime.graph import load_graph, node_class, validate_params
from duav.runtime.spec import SPEC_ENV, NodeRuntimeSpec
from duav.runtime.zsession import open_session
from duav.view.convert import TOPICS
from duav.view.wsclient import FoxgloveWsClient
from schemas import DecodeError, SimArm, decode

REPO = Path(__file__).resolve().parents[2]
CONFIGS = ("absent", "idle", "viewer", "viewer_3d")
_CAMERA = ("/camera/image", "/camera/calibration", "/camera/annotations")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rounds", type=int, default=3, help="rounds of the three configurations")
    p.add_argument("--window", type=float, default=20.0, help="seconds measured per window")
    p.add_argument("--settle", type=float, default=3.0, help="seconds before each window")
    p.add_argument("--view-set", action="append", default=[], metavar="PARAM=VALUE",
                   help="a view parameter (VALUE is YAML), e.g. rate_hz=30 (repeatable)")


def _free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Truth:
    """The latest ``sim/arm`` (the KRC's counters and reply-latency histogram)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.last: SimArm | None = None

    def on_sample(self, sample: Any) -> None:
        try:
            m = decode(sample.payload.to_bytes(), SimArm)
        except DecodeError:
            return
        with self.lock:
            self.last = m

    def snapshot(self) -> tuple[dict[str, int], dict[float, int]]:
        with self.lock:
            m = self.last
        if m is None:
            return {}, {}
        return dict(m.counters), {float(k): int(v) for k, v in m.latency_hist_us.items()}


def _hist_percentiles(h0: dict[float, int], h1: dict[float, int], bin_us: float = 5.0
                      ) -> dict[str, float]:
    """p50/p99/p99.9/max [us] of the replies between two cumulative histograms (bin upper
    edges), from the KRC's own 5 us bins."""
    edges = sorted(set(h0) | set(h1))
    counts = np.array([h1.get(e, 0) - h0.get(e, 0) for e in edges], dtype=float)
    n = counts.sum()
    if n <= 0:
        return {"n": 0}
    cum = np.cumsum(counts)
    out = {f"p{q:g}": float(edges[int(np.searchsorted(cum, q / 100 * n))] + bin_us)
           for q in (50, 99, 99.9)}
    out["max"] = float(edges[int(np.nonzero(counts)[0][-1])] + bin_us)
    out["n"] = int(n)
    return out


class _View:
    """The view node as its own process, started like the launcher starts a node."""

    def __init__(self, listen: str, ws_port: int, graph: Path,
                 sets: list[str] = ()) -> None:  # type: ignore
        g = load_graph(graph)
        spec = g.node("foxglove")
        spec.params = {**spec.params, "port": ws_port}
        for item in sets:
            name, _, raw = item.partition("=")
            spec.params[name] = yaml.safe_load(raw)
        cfg = validate_params(spec, node_class(spec, g.source), g.source)
        self.rt = NodeRuntimeSpec(
            id=spec.id, graph=g.name, prefix=g.prefix, connect=[listen],
            listen=g.zenoh.node_listen, params=cfg.model_dump(mode="json"), inputs=spec.inputs,
            outputs=spec.outputs, cpu=spec.cpu, rt_policy=spec.realtime.policy,
            rt_priority=spec.realtime.priority)
        self.ws_port = ws_port
        self.p: subprocess.Popen[bytes] | None = None

    def start(self, timeout_s: float = 30.0) -> None:
        env = {**os.environ, SPEC_ENV: self.rt.model_dump_json(), "PYTHONPATH": str(REPO)}
        self.p = subprocess.Popen([sys.executable, str(REPO / "nodes" / "foxglove_view.py")],
                                  env=env, cwd=REPO, stdin=subprocess.DEVNULL,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:  # the server's port accepting = the view is up
            if self.p.poll() is not None:
                raise RuntimeError(f"the view exited with status {self.p.returncode}")
            with contextlib.suppress(OSError), socket.create_connection(
                    ("127.0.0.1", self.ws_port), timeout=0.2):
                return
            time.sleep(0.1)
        raise RuntimeError(f"the view did not listen on {self.ws_port} within {timeout_s} s")

    def cpu_s(self) -> float:
        assert self.p is not None
        t = psutil.Process(self.p.pid).cpu_times()
        return float(t.user + t.system)

    def stop(self) -> None:
        if self.p is not None and self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self.p = None


class _Viewer(threading.Thread):
    """One viewer subscribed to every channel until stopped."""

    def __init__(self, port: int, topics: list[str]) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.want = topics
        self.stop_flag = threading.Event()
        self.count = 0
        self.bytes = 0
        self.topics: set[str] = set()
        self.error = ""
        self.ready = threading.Event()

    def run(self) -> None:
        try:
            with FoxgloveWsClient(f"ws://127.0.0.1:{self.port}") as c:
                c.subscribe(c.wait_topics(self.want, 10).values())
                self.ready.set()
                while not self.stop_flag.is_set():
                    r = c.receive(0.2)
                    if r is not None:
                        self.count += 1
                        self.bytes += len(r.payload)
                        self.topics.add(r.channel.topic)
        except Exception as exc:  # noqa: BLE001 - reported in the record, never hidden
            self.error = f"{type(exc).__name__}: {exc}"
            self.ready.set()


def _window(cfg: str, view: _View, truth: _Truth, args: argparse.Namespace) -> dict[str, Any]:
    viewer = None
    if cfg.startswith("viewer"):
        viewer = _Viewer(view.ws_port, [t for t in TOPICS if cfg == "viewer"
                                        or t not in _CAMERA])
        viewer.start()
        viewer.ready.wait(15)
    time.sleep(args.settle)
    c0, h0 = truth.snapshot()
    cpu0 = view.cpu_s() if cfg != "absent" else 0.0
    n0 = viewer.count if viewer else 0
    b0 = viewer.bytes if viewer else 0
    t0 = time.monotonic()
    time.sleep(args.window)
    dt = time.monotonic() - t0
    c1, h1 = truth.snapshot()
    row: dict[str, Any] = {"config": cfg, "window_s": round(dt, 2),
                           "view_cpu_pct": ((view.cpu_s() - cpu0) / dt * 100.0
                                            if cfg != "absent" else 0.0)}
    for k in ("sent", "missed", "late"):
        row[f"krc_{k}"] = c1.get(k, 0) - c0.get(k, 0)
    row["miss_rate"] = row["krc_missed"] / max(row["krc_sent"], 1)
    lat = _hist_percentiles(h0, h1)
    row.update({f"reply_{k}_us": v for k, v in lat.items() if k != "n"})
    if viewer is not None:
        row["viewer_msgs_per_s"] = (viewer.count - n0) / dt
        row["viewer_kB_per_s"] = (viewer.bytes - b0) / dt / 1e3
        row["viewer_topics"] = len(viewer.topics)
        if viewer.error:
            row["viewer_error"] = viewer.error
        viewer.stop_flag.set()
        viewer.join(5)
    row["loadavg_1m"] = os.getloadavg()[0]
    return row


def _summary(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for cfg in CONFIGS:
        rs = [r for r in rows if r["config"] == cfg]
        if not rs:
            continue
        s: dict[str, Any] = {"config": f"{cfg} (median of {len(rs)})"}
        for k in ("view_cpu_pct", "krc_missed", "miss_rate", "reply_p50_us", "reply_p99_us",
                  "reply_p99.9_us", "reply_max_us", "viewer_msgs_per_s", "loadavg_1m"):
            v = [r[k] for r in rs if k in r]
            if v:
                s[k] = float(np.median(v))
                s[f"{k}_range"] = [float(min(v)), float(max(v))]
        out.append(s)
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    if args.smoke:
        args.rounds, args.window, args.settle = 1, 4.0, 2.0
    zport, udp, ws = _free_port(), _free_port(socket.SOCK_DGRAM), _free_port()
    listen = f"tcp/127.0.0.1:{zport}"
    shm = f"duav_fri_bfox_{udp}"
    # The view process is started here, outside the launcher, so it has no node credentials:
    # the graph runs with security off (the view's cost and the FRI loop do not depend on it).
    tmp = tempfile.TemporaryDirectory(prefix="duav-bench-foxglove-")
    graph = Path(tmp.name) / "graph.yaml"
    doc = yaml.safe_load((REPO / "graph.yaml").read_text())
    doc.setdefault("security", {})["enabled"] = False
    graph.write_text(yaml.safe_dump(doc, sort_keys=False))
    launcher = subprocess.Popen(
        [sys.executable, str(REPO / "launcher.py"), str(graph), "--keep-running",
         "--no-record", "--listen", listen, "--status-period", "0", "--quiet",
         "--set", f"fri.port={udp}", "--set", f"krc_sim.remote_port={udp}",
         "--set", f"fri.shm_name={shm}", "--set", f"fri_bridge.shm_name={shm}"],
        cwd=REPO, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        text=True, start_new_session=True)
    view = _View(listen, ws, graph, args.view_set)
    truth = _Truth()
    rows: list[dict[str, Any]] = []
    session = None
    try:
        assert launcher.stderr is not None
        deadline = time.monotonic() + 90
        for line in launcher.stderr:  # bounded: the launcher exits if a node fails
            if "ready in" in line or time.monotonic() > deadline:
                break
        threading.Thread(target=lambda: [None for _ in launcher.stderr],  # type: ignore
                         daemon=True).start()
        session = open_session("client", [], [listen])
        sub = session.declare_subscriber("duav/sim/arm", truth.on_sample)
        for rnd in range(args.rounds):
            k = rnd % len(CONFIGS)
            order = CONFIGS[k:] + CONFIGS[:k]
            for cfg in order:
                if cfg == "absent":
                    view.stop()
                elif view.p is None:
                    view.start()
                row = _window(cfg, view, truth, args)
                row["round"] = rnd
                rows.append(row)
                print(f"[bench foxglove] round {rnd} {cfg}: view {row['view_cpu_pct']:.2f} % "
                      f"of a core, KRC missed {row['krc_missed']} of {row['krc_sent']}, "
                      f"reply p99 {row.get('reply_p99_us', float('nan')):.0f} us",
                      file=sys.stderr, flush=True)
        sub.undeclare()
    finally:
        view.stop()
        if session is not None:
            session.close()
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGINT)
            try:
                launcher.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(launcher.pid, signal.SIGKILL)
                launcher.wait(10)
        tmp.cleanup()
    summary = _summary(rows)
    return {"rows": summary, "windows": rows,
            "settings": {"rounds": args.rounds, "window_s": args.window, "security": False,
                         "settle_s": args.settle, "view_params": view.rt.params,
                         "view_cpu": view.rt.cpu},
            "command": "python -m duav.bench foxglove" + (" --smoke" if args.smoke else "")}
