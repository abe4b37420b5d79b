"""Resilience: the real graph under faults (node kills, camera, IMU, FRI cable, load).

Each *cell* of the matrix is one fault (or condition) applied to ``graph.yaml`` run by
the real launcher (every node its own process, FRI over UDP); each cell runs for
several seeds (drone motion, IMU noise, rendering and the fault time).  A run ends
when the launcher stops by itself (``stop_after_catch``) or at ``--run-timeout``.

Faults (``--list`` prints the cells):

* ``kill-<node>-<phase>``: SIGKILL of the node's process at a seeded time after the
  strategy entered Watch, Prey or Catch; the graph's restart policy brings it back.
  ``kill-fri-prey``: the realtime loop (``restart: never``): the graph must stop and the
  KRC must hold the arm.
* ``camera-freeze``: no frame for 1 s in Prey; ``frame-drops``: 50 % of the frames
  dropped all run; ``imu-gap``: no IMU sample for 0.5 s in Prey (both through the
  nodes' parameter queryables, the same way an operator changes a parameter).
* ``krc-loss`` / ``krc-delay`` / ``krc-dup`` / ``krc-reorder``: a UDP impairment proxy
  (``duav.sim.netem``, a real process relaying real datagrams) between krc_sim and fri.
* ``cpu-burner``: a busy process pinned to core 0 all run (the operators' core).
* ``moving-drone``, ``gusts``, ``camera-delay-250``, ``camera-delay-400``: the
  conditions of issue 11 items 1-3.

Judged by an independent observer (a Zenoh client of the launcher's router, not a
node): a catch counts when the strategy reports a grab *and* the simulated flange is
within 1 cm / 5 deg of the simulated marker at the grab's time (truth).  Per run: catch
against truth, time to catch, time to re-acquire after each loss of the track and
after the fault, the largest commanded step per FRI cycle (seen by the KRC on every
datagram) beside the loop's limit, KRC trips, node restarts, and recorder messages
lost (sequence gaps of every recorded key, images excepted: they are decimated).

``python -m duav.bench resilience`` runs the whole matrix (``--seeds`` per cell,
sequentially: parallel runs would distort each other on this machine);
``--cells kill-vision-prey,frame-drops`` runs a subset.  The JSON record lists every
run with its seed, the cells and the load average before and after each run.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from duav.bench.common import percentiles
from duav.strategy.catch import catch_error

REPO = Path(__file__).resolve().parents[2]
LEVEL = {"idle": 0, "spot": 1, "watch": 2, "stalk": 3, "prey": 4, "catch": 5}
KILLABLE = ("drone_sim", "krc_sim", "camera_sim", "vision", "fusion", "strategy", "fri_bridge",
            "recorder")
PHASES = ("watch", "prey", "catch")
# Seeded fault time after entering the phase [s]: Watch lasts ~6 s, Prey ~2 s, Catch ~1 s
# before the grab in the default mission.
DELAY_RANGE_S = {"watch": (0.2, 3.0), "prey": (0.1, 1.5), "catch": (0.05, 0.6)}
GRAB_TOL_M, GRAB_TOL_DEG = 0.01, 5.0
TRUTH_MAX_DT_NS = 50_000_000  # a truth sample this close to the grab's stamp, or no verdict
# Without arm truth near a grab (the KRC simulator down: the arm held by its brakes, no truth
# published) the grabber's own physics judges it: the simulated drone attached within this
# long after the grab (SimDrone.attached, decided on the flange the drone simulator last saw)
GRABBER_VERDICT_NS = 500_000_000
FRI_CMD = 2  # FRI_STATE command mode
QUALITY_NAMES = {0: "UNACCEPTABLE", 1: "BAD", 2: "OK", 3: "PERFECT"}
IMAGE_KEYS = ("camera/image",)


@dataclass(frozen=True)
class Cell:
    name: str
    kind: str  # none, kill, params, whole
    node: str = ""
    phase: str = ""
    sets: tuple[str, ...] = ()
    on: dict[str, Any] = field(default_factory=dict)  # params applied at the fault
    off: dict[str, Any] = field(default_factory=dict)  # params applied after duration_s
    duration_s: float = 0.0
    proxy: dict[str, float] = field(default_factory=dict)
    burner: bool = False
    # catch; stop (the fri loop: the graph stops, the arm is held); refuse (the KRC never
    # grants command mode at the link's quality, and the arm is held)
    expect: str = "catch"


def matrix() -> dict[str, Cell]:
    cells = [Cell("baseline", "none")]
    for node in KILLABLE:
        for ph in PHASES:
            cells.append(Cell(f"kill-{node}-{ph}", "kill", node=node, phase=ph))
    cells.append(Cell("kill-fri-prey", "kill", node="fri", phase="prey", expect="stop"))
    cells += [
        Cell("camera-freeze", "params", node="camera_sim", phase="prey",
             on={"drop_prob": 1.0}, off={"drop_prob": 0.0}, duration_s=1.0),
        Cell("frame-drops", "whole", sets=("camera_sim.drop_prob=0.5",)),
        Cell("imu-gap", "params", node="drone_sim", phase="prey",
             on={"imu_paused": True}, off={"imu_paused": False}, duration_s=0.5),
        Cell("krc-loss", "whole", proxy={"loss_burst_len": 5, "loss_burst_every_s": 2.0}),
        # A direct cable or one switch (the thesis's "as small as possible" network):
        # ~0.1 ms each way, jitter +-0.05 ms; the round trip stays under the 0.5 ms the KRC
        # allows PERFECT quality at a 1 ms cycle.  At 0.3 +- 0.15 ms each way the round trip
        # (~0.7 ms) is OK quality: the KRL program refuses command mode, the arm is held.
        Cell("krc-delay", "whole", proxy={"delay_ms": 0.1, "jitter_ms": 0.05}),
        Cell("krc-delay-0.3", "whole", proxy={"delay_ms": 0.3, "jitter_ms": 0.15},
             expect="refuse"),
        Cell("krc-dup", "whole", proxy={"dup_prob": 0.05}),
        Cell("krc-reorder", "whole", proxy={"reorder_prob": 0.02, "reorder_ms": 1.5}),
        Cell("cpu-burner", "whole", burner=True),
        Cell("moving-drone", "whole", sets=("drone_sim.drone.motion=random",
                                            "drone_sim.drone.random_amplitude_m=0.08")),
        Cell("gusts", "whole", sets=("drone_sim.drone.gust_amplitude_m=0.04",)),
        Cell("camera-delay-250", "whole", sets=("camera_sim.delay_s=0.25",)),
        Cell("camera-delay-400", "whole", sets=("camera_sim.delay_s=0.40",)),
    ]
    return {c.name: c for c in cells}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cells", default="", help="comma-separated cell names or prefixes "
                   "(default: the whole matrix; --list prints it)")
    p.add_argument("--seeds", type=int, default=10, help="seeds per cell (default 10)")
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--run-timeout", type=float, default=90.0,
                   help="seconds a run may last before it counts as no catch")
    p.add_argument("--graph", default=str(REPO / "graph.yaml"))
    p.add_argument("--keep", type=Path, default=None,
                   help="keep each run's launcher log and recording under this folder")
    p.add_argument("--list", action="store_true", help="print the cells and exit")
    p.add_argument("--budget-s", type=float, default=None,
                   help="stop starting runs after this many seconds (the record says so)")


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def select_cells(spec: str) -> list[Cell]:
    m = matrix()
    if not spec:
        return list(m.values())
    out: list[Cell] = []
    for part in (x.strip() for x in spec.split(",") if x.strip()):
        # an exact name is that cell only (krc-delay, not krc-delay-0.3 too); else a prefix
        hit = [m[part]] if part in m else [c for n, c in m.items() if n.startswith(part)]
        if not hit:
            raise SystemExit(f"unknown cell {part!r}; cells: {', '.join(m)}")
        out += [c for c in hit if c not in out]
    return out


# ------------------------------------------------------------------------------- observer

class Observer:
    """Truth, strategy and catches as seen by a client of the graph (not a node)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.strategy = ""
        self.transitions: list[tuple[float, str, str]] = []  # (monotonic s, strategy, reason)
        self.catches: list[dict[str, Any]] = []
        self._catch_stamps: set[int] = set()
        self.drone: collections.deque[tuple[int, np.ndarray]] = collections.deque(maxlen=3000)
        # (stamp, the simulated grabber holds the drone), where its physics is simulated
        self.attached: collections.deque[tuple[int, bool]] = collections.deque(maxlen=3000)
        self.arm: collections.deque[tuple[int, np.ndarray]] = collections.deque(maxlen=3000)
        self.arm_counters: dict[str, int] = {}
        self.max_step_um = 0
        self.max_step_urad = 0
        self.trips = 0
        self._last_trips = 0
        # the FRI link as the KRC judged it: quality of every truth sample, command mode seen,
        # the KRC's reply-latency histogram (cumulative, of the latest KRC process)
        self.quality_counts: collections.Counter[int] = collections.Counter()
        self.cmd_samples = 0
        self.latency_hist_us: dict[str, int] = {}
        self.changed = threading.Event()

    def on_strategy(self, _key: str, payload: bytes, _recv_ns: int) -> None:
        from schemas import DecodeError, StrategyState, decode

        try:
            m = decode(payload, StrategyState)
        except DecodeError:
            return
        with self.lock:
            if m.strategy != self.strategy:
                self.transitions.append((time.monotonic(), m.strategy, m.reason))
                self.strategy = m.strategy
            c = m.catch
            if c and c.get("stamp_ns") not in self._catch_stamps:
                self._catch_stamps.add(c["stamp_ns"])
                self.catches.append({**c, "t_mono": time.monotonic()})
        self.changed.set()

    def on_drone(self, _key: str, payload: bytes, _recv_ns: int) -> None:
        from schemas import DecodeError, SimDrone, decode

        try:
            m = decode(payload, SimDrone)
        except DecodeError:
            return
        with self.lock:
            self.drone.append((m.stamp_ns, np.array(m.g_T_m)))
            if m.grabber:
                self.attached.append((m.stamp_ns, bool(m.attached)))

    def on_arm(self, _key: str, payload: bytes, _recv_ns: int) -> None:
        from schemas import DecodeError, SimArm, decode

        try:
            m = decode(payload, SimArm)
        except DecodeError:
            return
        with self.lock:
            self.arm.append((m.stamp_ns, np.array(m.g_T_h)))
            self.quality_counts[int(m.quality)] += 1
            self.cmd_samples += int(m.fri_state == FRI_CMD)
            self.latency_hist_us = dict(m.latency_hist_us)
            c = m.counters
            self.arm_counters = dict(c)
            self.max_step_um = max(self.max_step_um, int(c.get("max_cmd_step_um", 0)))
            self.max_step_urad = max(self.max_step_urad, int(c.get("max_cmd_step_urad", 0)))
            # a restarted KRC counts from 0 again: add up the increments
            t = int(c.get("trips", 0))
            self.trips += max(0, t - self._last_trips) if t >= self._last_trips else t
            self._last_trips = t

    @staticmethod
    def _at(hist: collections.deque[tuple[int, np.ndarray]], stamp: int
            ) -> tuple[int, np.ndarray] | None:
        """The sample of ``hist`` nearest ``stamp``, or None if none is within
        TRUTH_MAX_DT_NS (the drone's simulator was down: no truth to judge by)."""
        best = min(hist, key=lambda x: abs(x[0] - stamp), default=None)
        return best if best is not None and abs(best[0] - stamp) <= TRUTH_MAX_DT_NS else None

    def _held_after(self, stamp: int) -> bool | None:
        """Whether the simulated grabber held the drone within GRABBER_VERDICT_NS after
        ``stamp`` (None: no grabber truth in that time)."""
        with self.lock:
            seen = [att for t, att in self.attached if stamp <= t <= stamp + GRABBER_VERDICT_NS]
        return any(seen) if seen else None

    def judge(self, c: dict[str, Any]) -> dict[str, Any]:
        """A catch outcome against truth at its stamp (the grab's time)."""
        with self.lock:
            d = self._at(self.drone, int(c["stamp_ns"]))
            a = self._at(self.arm, int(c["stamp_ns"]))
        out = {"strategy_success": bool(c.get("success")), "reason": c.get("reason"),
               "t_mono": c["t_mono"]}
        if d is not None and a is None and c.get("success"):
            # the arm's simulator was down at the grab: the grabber's physics is the verdict
            held = self._held_after(int(c["stamp_ns"]))
            if held is not None:
                out.update(truth_source="grabber", truth_success=held)
                return out
        if d is None or a is None:  # no truth near the grab: not judged
            out["truth_success"] = None
            return out
        out["truth_source"] = "poses"
        pe, ae = catch_error(a[1], d[1])
        out.update(truth_pos_mm=round(pe * 1e3, 2), truth_ang_deg=round(float(np.degrees(ae)), 2),
                   truth_dt_ms=round(max(abs(d[0] - c["stamp_ns"]),
                                         abs(a[0] - c["stamp_ns"])) / 1e6, 1))
        out["truth_success"] = bool(bool(c.get("success")) and pe <= GRAB_TOL_M
                                    and np.degrees(ae) <= GRAB_TOL_DEG)
        return out


# ------------------------------------------------------------------------------- one run

@dataclass
class Launch:
    proc: subprocess.Popen[str]
    lines: list[str] = field(default_factory=list)
    pids: dict[str, int] = field(default_factory=dict)
    ready_t: float | None = None
    done: threading.Event = field(default_factory=threading.Event)


_STARTED = re.compile(r"\[launcher\] started (\S+) \(pid (\d+)")
_READY = re.compile(r"\[launcher\] all \d+ node\(s\) ready")
_RESTARTS = re.compile(r"\[launcher\]\s+(\S+)\s+\S+\s+exit=\S+\s+restarts=(\d+)")


def _pump(launch: Launch) -> None:
    assert launch.proc.stdout is not None
    for line in launch.proc.stdout:
        line = line.rstrip("\n")
        launch.lines.append(line)
        m = _STARTED.search(line)
        if m:
            launch.pids[m.group(1)] = int(m.group(2))
        elif launch.ready_t is None and _READY.search(line):
            launch.ready_t = time.monotonic()
    launch.done.set()


def _burner() -> subprocess.Popen[bytes]:
    code = ("import os\nos.sched_setaffinity(0, {0})\nwhile True:\n    pass\n")
    return subprocess.Popen([sys.executable, "-c", code], start_new_session=True,
                            stdin=subprocess.DEVNULL)


def _proxy(listen: int, to: int, seed: int, imp: dict[str, float]) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "duav.sim.netem", "--listen", f"127.0.0.1:{listen}",
           "--to", f"127.0.0.1:{to}", "--seed", str(seed), "--cpu", "1", "--fifo", "75"]
    for k, v in imp.items():
        cmd += ["--" + k.replace("_", "-"), str(v)]
    p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, start_new_session=True, stdin=subprocess.DEVNULL)
    assert p.stdout is not None
    first = p.stdout.readline()  # {"listening": port}: the socket is bound
    if '"listening"' not in first:
        raise RuntimeError(f"netem proxy did not start: {first}")
    return p


def _operator_login() -> dict[str, str]:
    """The observer's login on a graph with security on: the ``operator`` user of the
    credentials directory (the bench's own, see :func:`run`), which the launcher made;
    {} when there is none (a graph with security off)."""
    from duav.security.credentials import load_users, security_dir

    pw = load_users(security_dir()).get("operator")
    return {"user": "operator", "password": pw} if pw else {}


def _wait(pred: Any, timeout: float, ev: threading.Event, stop: threading.Event) -> bool:
    deadline = time.monotonic() + timeout
    while not stop.is_set():
        if pred():
            return True
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        ev.wait(min(left, 0.05))
        ev.clear()
    return False


def run_one(cell: Cell, seed: int, args: argparse.Namespace, workdir: Path) -> dict[str, Any]:
    from duav.runtime.client import GraphClient

    rng = np.random.default_rng([seed, sum(map(ord, cell.name))])
    zport, udp = free_port(), free_port(socket.SOCK_DGRAM)
    krc_to = udp
    rec = workdir / f"{cell.name}-s{seed}.mcap"
    shm = f"duav_fri_res_{os.getpid()}_{udp}"
    sets = [f"fri.port={udp}", f"fri.shm_name={shm}", f"fri_bridge.shm_name={shm}",
            f"drone_sim.drone.seed={seed}", f"drone_sim.imu.seed={seed}",
            f"camera_sim.render.seed={seed}", *cell.sets]
    proxy = burner = None
    out: dict[str, Any] = {"cell": cell.name, "seed": seed, "load_before": os.getloadavg()}
    if cell.proxy:
        krc_to = free_port(socket.SOCK_DGRAM)
        proxy = _proxy(krc_to, udp, seed, cell.proxy)
    sets.append(f"krc_sim.remote_port={krc_to}")
    cmd = [sys.executable, str(REPO / "launcher.py"), args.graph, "--listen",
           f"tcp/127.0.0.1:{zport}", "--record", str(rec), "--status-period", "5",
           "--duration", str(args.run_timeout)]
    for s in sets:
        cmd += ["--set", s]
    if cell.burner:
        burner = _burner()
    t_launch = time.monotonic()
    launch = Launch(subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, start_new_session=True,
                                     stdin=subprocess.DEVNULL))
    threading.Thread(target=_pump, args=(launch,), daemon=True).start()
    obs = Observer()
    client = None
    stop = threading.Event()
    fault: dict[str, Any] = {}
    try:
        ready = _wait(lambda: launch.ready_t is not None or launch.done.is_set(), 60.0,
                      threading.Event(), stop)
        if ready and launch.ready_t is not None:
            client = GraphClient([f"tcp/127.0.0.1:{zport}"], **_operator_login())
            client.subscribe("strategy/state", obs.on_strategy)
            client.subscribe("sim/drone", obs.on_drone)
            client.subscribe("sim/arm", obs.on_arm)
            fault = _inject(cell, rng, launch, obs, client, stop)
        launch.done.wait(args.run_timeout + 60.0)
    finally:
        stop.set()
        if launch.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(launch.proc.pid, signal.SIGINT)
            try:
                launch.proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(launch.proc.pid, signal.SIGKILL)
                launch.proc.wait(10)
        launch.done.wait(5.0)
        if client is not None:
            client.close()
        for p in (burner, proxy):
            if p is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
        if proxy is not None and proxy.stdout is not None:
            tail = proxy.stdout.read().strip().splitlines()
            out["proxy"] = tail[-1] if tail else ""
    out.update(_evaluate(cell, launch, obs, fault, t_launch))
    out["recorder_lost"] = recorder_lost(rec)
    out["load_after"] = os.getloadavg()
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
        (args.keep / f"{cell.name}-s{seed}.log").write_text("\n".join(launch.lines) + "\n")
    for f in workdir.glob(f"{cell.name}-s{seed}*"):
        if args.keep is not None:
            f.rename(args.keep / f.name)
        else:
            f.unlink()
    return out


def _inject(cell: Cell, rng: np.random.Generator, launch: Launch, obs: Observer,
            client: Any, stop: threading.Event) -> dict[str, Any]:
    """Apply the cell's fault at its seeded time; returns what was done and when."""
    if cell.kind not in ("kill", "params"):
        return {}
    lo, hi = DELAY_RANGE_S[cell.phase]
    delay = float(rng.uniform(lo, hi))
    if not _wait(lambda: obs.strategy == cell.phase, 60.0, obs.changed, stop):
        return {"error": f"phase {cell.phase} not reached"}
    t_phase = time.monotonic()
    if stop.wait(delay):
        return {}
    with obs.lock:
        level = LEVEL.get(obs.strategy, 0)
        at = obs.strategy
    f: dict[str, Any] = {"t": time.monotonic(), "delay_s": round(delay, 3),
                         "after_phase_s": round(time.monotonic() - t_phase, 3),
                         "strategy_at_fault": at, "level_at_fault": level}
    if cell.kind == "kill":
        pid = launch.pids.get(cell.node)
        if pid is None:
            return {"error": f"no pid for {cell.node}"}
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            return {"error": f"{cell.node} (pid {pid}) already gone"}
        f["pid"] = pid
        f["stamp_ns"] = time.time_ns()  # the clock of the KRC simulator's stamps (one host)
        with obs.lock:
            f["arm_at_fault"] = obs.arm[-1][1][:3, 3].copy() if obs.arm else None
    else:
        f["on"] = client.set_params(cell.node, cell.on)
        stop.wait(cell.duration_s)
        f["off"] = client.set_params(cell.node, cell.off)
    return f


def quality_tiers(sample_time_s: float = 0.001) -> dict[str, str]:
    """The simulated KRC's quality tiers (its default thresholds) at ``sample_time_s``."""
    from duav.sim.krc import KrcConfig

    c = KrcConfig()
    t_ms = sample_time_s * 1e3
    return {
        "PERFECT": f"answers >= {c.perfect_answer_rate:.0%} and mean reply latency <= "
                   f"{c.perfect_latency_frac * t_ms:.2f} ms",
        "OK": f"answers >= {c.ok_answer_rate:.0%} and mean reply latency <= "
              f"{c.ok_latency_frac * t_ms:.2f} ms",
        "BAD": f"answers >= {c.bad_answer_rate:.0%}",
        "UNACCEPTABLE": f"answers < {c.bad_answer_rate:.0%} (a reply later than the next "
                        f"MSR, {t_ms:g} ms, is a miss)",
        "command mode": f"quality >= {c.command_quality.name} (friStart)",
    }


def link_summary(quality_counts: dict[int, int], cmd_samples: int,
                 latency_hist_us: dict[str, int], counters: dict[str, int],
                 sample_time_s: float = 0.001) -> dict[str, Any]:
    """The FRI link of a run as the KRC saw it, and why command mode was or was not granted.

    Parameters
    ----------
    quality_counts : truth samples per FRI_QUALITY value (0..3)
    cmd_samples : truth samples in command mode
    latency_hist_us : the KRC's reply-latency histogram, ``{bin start [us]: count}``
    counters : the KRC's last counters (sent, replies, missed, late, refused_starts, ...)
    """
    from duav.sim.krc import KrcConfig

    c = KrcConfig()
    n = sum(quality_counts.values())
    seen = {QUALITY_NAMES.get(q, str(q)): round(k / n, 3)
            for q, k in sorted(quality_counts.items(), reverse=True) if k} if n else {}
    best = max((q for q, k in quality_counts.items() if k), default=None)
    lat = sorted((float(b), int(k)) for b, k in latency_hist_us.items() if int(k) > 0)
    tot = sum(k for _b, k in lat)
    mean_ms = p99_ms = None
    if tot:
        bin_us = c.hist_bin_us
        mean_ms = sum((b + bin_us / 2) * k for b, k in lat) / tot / 1e3
        acc, p99_ms = 0, lat[-1][0] / 1e3
        for b, k in lat:
            acc += k
            if acc >= 0.99 * tot:
                p99_ms = (b + bin_us) / 1e3
                break
    sent = int(counters.get("sent", 0))
    answered = int(counters.get("replies", 0)) / sent if sent else None
    out: dict[str, Any] = {
        "command_mode": cmd_samples > 0, "quality_seen": seen,
        "best_quality": QUALITY_NAMES.get(best) if best is not None else None,
        "reply_latency_mean_ms": None if mean_ms is None else round(mean_ms, 3),
        "reply_latency_p99_ms": None if p99_ms is None else round(p99_ms, 3),
        "answered": None if answered is None else round(answered, 4),
        "missed": int(counters.get("missed", 0)), "late": int(counters.get("late", 0)),
        "refused_starts": int(counters.get("refused_starts", 0)),
    }
    need = c.command_quality
    if cmd_samples:
        out["why"] = f"command mode granted (quality {out['best_quality']})"
    elif best is None:
        out["why"] = "no KRC truth seen"
    elif best >= need:
        out["why"] = (f"quality reached {QUALITY_NAMES[best]} but command mode was not "
                      f"granted ({out['refused_starts']} refused starts: pose, flags or "
                      f"power)")
    else:
        lim = c.perfect_latency_frac * sample_time_s * 1e3
        most, share = max(seen.items(), key=lambda kv: kv[1])
        parts = [f"quality at best {QUALITY_NAMES[best]} < {need.name} required for "
                 f"command mode, {most} {share:.0%} of the time"]
        if mean_ms is not None and mean_ms > lim:
            parts.append(f"mean reply latency {mean_ms:.3f} ms > {lim:.2f} ms")
        if answered is not None and answered < c.perfect_answer_rate:
            parts.append(f"answered {answered:.1%} < {c.perfect_answer_rate:.0%}")
        out["why"] = ": ".join(parts[:1]) + (" (" + ", ".join(parts[1:]) + ")"
                                             if parts[1:] else "")
    return out


def truth_allows(g: dict[str, Any]) -> bool:
    """Truth's verdict on a judged attempt: the grabber held the drone (``truth_source``
    "grabber"), or the flange was within the tolerance of the marker at its time (an aborted
    attempt: the grab truth would have allowed)."""
    if g.get("truth_source") == "grabber":
        return bool(g.get("truth_success"))
    return bool(g.get("truth_pos_mm", 1e9) <= GRAB_TOL_M * 1e3
                and g.get("truth_ang_deg", 1e9) <= GRAB_TOL_DEG)


def _evaluate(cell: Cell, launch: Launch, obs: Observer, fault: dict[str, Any],
              t_launch: float) -> dict[str, Any]:
    t0 = launch.ready_t
    r: dict[str, Any] = {"launcher_exit": launch.proc.returncode,
                         "ready_s": None if t0 is None else round(t0 - t_launch, 2)}
    restarts = {m.group(1): int(m.group(2)) for m in map(_RESTARTS.search, launch.lines) if m}
    r["restarts"] = {k: v for k, v in restarts.items() if v}
    judged = [obs.judge(c) for c in obs.catches]
    r["grabs"] = judged
    ok = [c for c in judged if c.get("truth_success")]
    r["caught"] = bool(ok)
    r["disagreements"] = sum(1 for c in judged if c.get("truth_success") is not None and
                             bool(c["strategy_success"]) != truth_allows(c))
    r["t_catch_s"] = round(ok[0]["t_mono"] - t0, 2) if ok and t0 is not None else None
    if "t" in fault:
        r["fault_at_s"] = round(fault["t"] - t0, 2) if t0 is not None else None
        r["catch_after_fault_s"] = (round(ok[0]["t_mono"] - fault["t"], 2)
                                    if ok and ok[0]["t_mono"] >= fault["t"] else None)
    r["fault"] = {k: v for k, v in fault.items() if k not in ("t", "arm_at_fault")}
    # Re-acquisition: every loss of the track (>= watch -> spot/idle) until >= watch again,
    # and the recovery from the fault until the strategy is back at its level at the fault.
    tr = obs.transitions
    losses, lost_at = [], None
    seen_track = False
    for t, s, _why in tr:
        lv = LEVEL.get(s, 0)
        if lv >= LEVEL["watch"]:
            if lost_at is not None:
                losses.append(round(t - lost_at, 2))
                lost_at = None
            seen_track = True
        elif seen_track and lost_at is None and s == "spot":
            lost_at = t
    if lost_at is not None:
        losses.append(None)  # never re-acquired
    r["reacquire_s"] = losses
    if "t" in fault:
        need = fault["level_at_fault"]
        back = next((t for t, s, _ in tr if t >= fault["t"] and LEVEL.get(s, 0) >= need), None)
        dropped = any(t >= fault["t"] and LEVEL.get(s, 0) < need for t, s, _ in tr)
        if ok and ok[0]["t_mono"] >= fault["t"]:
            back = min(back, ok[0]["t_mono"]) if back is not None else ok[0]["t_mono"]
        r["recovery_s"] = 0.0 if not dropped else (round(back - fault["t"], 2)
                                                   if back is not None else None)
    r["timeline"] = [(round(t - (t0 or t_launch), 2), s) for t, s, _ in tr]
    r["max_cmd_step_mm"] = obs.max_step_um / 1e3
    r["max_cmd_step_mrad"] = obs.max_step_urad / 1e3
    r["krc_trips"] = obs.trips
    with obs.lock:
        r["fri_link"] = link_summary(dict(obs.quality_counts), obs.cmd_samples,
                                     obs.latency_hist_us, obs.arm_counters)
        arm = [T[:3, 3] for _s, T in obs.arm]
    if cell.expect == "stop":
        r.update(_judge_stop(launch, obs, fault))
        r["pass"] = r.get("stopped_and_held", False)
    elif cell.expect == "refuse":
        # the KRC refuses command mode at this link quality: no motion, no catch, no trip
        drift = (max(float(np.linalg.norm(p - arm[0])) for p in arm) * 1e3) if arm else None
        r["arm_drift_mm"] = None if drift is None else round(drift, 2)
        r["pass"] = bool(not r["fri_link"]["command_mode"] and not r["caught"]
                         and r["krc_trips"] == 0 and drift is not None and drift < 1.0)
    else:
        r["pass"] = r["caught"]
    r["tail"] = [ln for ln in launch.lines if ln.startswith("[launcher]")][-12:]
    return r


def _judge_stop(launch: Launch, obs: Observer, fault: dict[str, Any]) -> dict[str, Any]:
    """fri killed: the launcher must stop the graph (exit 1) and the KRC must hold the arm:
    it trips (drives off, brakes) and the arm moves < 20 mm after the kill.  Only the arm
    samples stamped after the kill count (the arm may have been moving right before it)."""
    p0, t0 = fault.get("arm_at_fault"), fault.get("stamp_ns")
    with obs.lock:
        after = [T[:3, 3] for s, T in obs.arm if t0 is not None and s >= t0]
        trips = obs.trips
    drift = (max(float(np.linalg.norm(p - p0)) for p in after) * 1e3
             if p0 is not None and after else None)
    stopped = launch.proc.returncode == 1 and any("FAILED: fri" in ln for ln in launch.lines)
    return {"graph_stopped": stopped, "arm_drift_mm": None if drift is None else round(drift, 2),
            "arm_samples_after": len(after), "krc_held": trips > 0,
            "stopped_and_held": bool(stopped and trips > 0 and drift is not None
                                     and drift < 20.0)}


def recorder_lost(rec: Path) -> dict[str, Any]:
    """Messages missing from the recording(s) of a run: gaps in each key's ``seq``.

    A restarted publisher starts at seq 1 again (a new segment).  Every file the recorder
    wrote for this run (a restarted recorder writes ``<stem>-<n>.mcap``) is read; images are
    decimated on purpose and not counted.
    """
    from duav.runtime.recording import RecordingError, RecordingStats, iter_recording
    from schemas import DecodeError
    from schemas.codec import decode_header

    files = sorted(rec.parent.glob(rec.stem + "*.mcap"))
    if not files:
        return {"files": 0, "lost": None}
    seqs: dict[str, list[tuple[int, int]]] = collections.defaultdict(list)
    truncated = 0
    for f in files:
        st = RecordingStats()
        try:
            for key, log_ns, _pub, payload in iter_recording(f, None, st):
                if any(key.endswith(k) for k in IMAGE_KEYS):
                    continue
                try:
                    h, _ofs = decode_header(payload)
                except DecodeError:
                    continue  # undecodable payloads are not counted
                s = h.get("seq", 0)
                if isinstance(s, int) and s > 0:
                    seqs[key].append((log_ns, s))
        except RecordingError:
            truncated += 1
            continue
        truncated += int(st.truncated)
    lost = 0
    per_key: dict[str, int] = {}
    total = 0
    for key, lst in seqs.items():
        lst.sort()
        k_lost = 0
        prev = None
        for _t, s in lst:
            if prev is not None and s > prev + 1:
                k_lost += s - prev - 1
            prev = s
        total += len(lst)
        if k_lost:
            per_key[key] = k_lost
        lost += k_lost
    return {"files": len(files), "truncated": truncated, "recorded": total, "lost": lost,
            "per_key": per_key}


# ------------------------------------------------------------------------------- matrix

def summarize(cell: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(runs)
    passed = sum(1 for r in runs if r.get("pass"))
    tc = [r["t_catch_s"] for r in runs if r.get("t_catch_s") is not None]
    rec = [x for r in runs for x in r.get("reacquire_s", []) if x is not None]
    never = sum(1 for r in runs for x in r.get("reacquire_s", []) if x is None)
    rcv = [r["recovery_s"] for r in runs if r.get("recovery_s") is not None]
    lost = [r["recorder_lost"].get("lost") for r in runs
            if r.get("recorder_lost", {}).get("lost") is not None]
    return {
        "cell": cell, "runs": n, "pass": passed, "pass_%": round(100.0 * passed / n, 1) if n else 0,
        "t_catch_s_p50": float(np.median(tc)) if tc else float("nan"),
        "t_catch_s_max": float(max(tc)) if tc else float("nan"),
        "recovery_s_max": float(max(rcv)) if rcv else float("nan"),
        "reacq_s_max": float(max(rec)) if rec else float("nan"),
        "reacq_never": never,
        "max_step_mm": max((r.get("max_cmd_step_mm", 0.0) for r in runs), default=0.0),
        "trips": sum(r.get("krc_trips", 0) for r in runs),
        "disagree": sum(r.get("disagreements", 0) for r in runs),
        "rec_lost_max": max(lost) if lost else float("nan"),
        "fri_command_runs": sum(1 for r in runs if r.get("fri_link", {}).get("command_mode")),
        "fri_best_quality": sorted({str(r.get("fri_link", {}).get("best_quality"))
                                    for r in runs}),
        "fri_latency_mean_ms_max": max((r["fri_link"]["reply_latency_mean_ms"] for r in runs
                                        if r.get("fri_link", {}).get("reply_latency_mean_ms")
                                        is not None), default=float("nan")),
        "fri_why": sorted({r.get("fri_link", {}).get("why", "") for r in runs
                           if not r.get("fri_link", {}).get("command_mode")}),
    }


@contextlib.contextmanager
def _env(name: str, value: str) -> Any:
    old = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = old


def run(args: argparse.Namespace) -> dict[str, Any]:
    cells = select_cells(args.cells)
    if args.list:
        for c in cells:
            print(c.name)
        return {"rows": []}
    seeds = list(range(args.first_seed, args.first_seed + (1 if args.smoke else args.seeds)))
    t_start = time.monotonic()
    runs: list[dict[str, Any]] = []
    skipped = 0
    from duav.security.credentials import ENV_DIR

    with tempfile.TemporaryDirectory(prefix="duav-resil-") as tmp, _env(
            ENV_DIR, os.environ.get(ENV_DIR) or str(Path(tmp) / "security")):
        # graphs with security on: the launchers make their credentials in the bench's own
        # directory (never the user's ~/.config/duav), the observer logs in from it
        # Seed-major order: every cell gets its first seeds before any gets more, so a
        # budget that runs out leaves an even matrix.
        for seed in seeds:
            for cell in cells:
                if args.budget_s is not None and time.monotonic() - t_start > args.budget_s:
                    skipped += 1
                    continue
                t = time.monotonic()
                r = run_one(cell, seed, args, Path(tmp))
                r["wall_s"] = round(time.monotonic() - t, 1)
                runs.append(r)
                print(f"[resilience] {cell.name} seed {seed}: "
                      f"{'PASS' if r['pass'] else 'FAIL'} catch {r.get('t_catch_s')} s, "
                      f"recovery {r.get('recovery_s')} s, step {r['max_cmd_step_mm']:.3f} mm, "
                      f"rec lost {r['recorder_lost'].get('lost')}, load "
                      f"{r['load_before'][0]:.1f}; FRI: {r['fri_link']['why']}",
                      file=sys.stderr, flush=True)
    rows = [summarize(c.name, [r for r in runs if r["cell"] == c.name]) for c in cells]
    return {"rows": rows, "runs": runs, "cells": [c.name for c in cells], "seeds": seeds,
            "skipped_for_budget": skipped, "loop_step_limit_mm": 0.5,
            "fri_quality_tiers": quality_tiers(),
            "loop_step_limit_mrad": 1.0, "wall_s": round(time.monotonic() - t_start, 1),
            "percentiles_t_catch": percentiles([r["t_catch_s"] for r in runs
                                                if r.get("t_catch_s") is not None])}
