"""FRI realtime loop: KRC-side missed cycles and reply latency at 1 kHz, beside the machine floor.

Each configuration runs the simulated KRC (``duav.sim.krc.run_krc``, CPU 0, SCHED_FIFO 70,
kernel receive time stamps) against one responder process, under the same load, by the method
of :mod:`duav.bench.method`: after an unmeasured warm-up, ``--rounds`` rounds in each of which
every configuration gets one slice of ``--slice`` seconds, in a seeded order shuffled per
round; rows give the pooled figures and each configuration's per-round figures with their
spread, and every slice records its load average and steal.  The configurations:

* ``floor``      -- a minimal responder (recvfrom -> sendto of a fixed reply), pinned to CPU 1,
                    SCHED_FIFO 80, mlockall, GC off, cpu_dma_latency 0: what this machine allows;
* ``fri_rt``     -- the FRI loop (``python -m duav.fri.loop``) with the same realtime set-up,
                    in command mode, tracking a moving setpoint written to its shared memory;
* ``fri_rt_full`` -- ``fri_rt`` without compute-ahead (``--no-compute-ahead``): every reply
                    computed between ``recvfrom`` and ``sendto``, the loop before it;
* ``fri_plain``  -- the same FRI loop unpinned, SCHED_OTHER, no mlock;
* ``fri_rt_500`` -- ``fri_rt`` at 500 Hz;
* ``cyclictest`` -- rt-tests' cyclictest on CPU 1 at 1 kHz, FIFO 80 (if installed).

Missed cycle (KRC side): the reply had not *arrived* (kernel stamp) when the next MSR was due.
Latency: MSR send -> reply arrival.  Hypervisor steal from /proc/stat is sampled every second.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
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

REPO = Path(__file__).resolve().parents[2]
# single-threaded BLAS in the measured processes (no spinning helper threads)
_ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


# --------------------------------------------------------------------------- helpers


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cpu_ticks() -> tuple[int, int]:
    """(steal, total) jiffies of all CPUs from /proc/stat."""
    with open("/proc/stat") as f:
        parts = f.readline().split()
    vals = [int(x) for x in parts[1:]]
    steal = vals[7] if len(vals) > 7 else 0
    return steal, sum(vals[:8])


class StealSampler(threading.Thread):
    """Per-second hypervisor steal (% of all CPUs) with the wall second it ended at."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.samples: list[tuple[float, float]] = []
        self._stop_ev = threading.Event()

    def run(self) -> None:
        s0, t0 = _cpu_ticks()
        while not self._stop_ev.wait(1.0):
            s1, t1 = _cpu_ticks()
            pct = 100.0 * (s1 - s0) / max(t1 - t0, 1)
            self.samples.append((time.time(), pct))
            s0, t0 = s1, t1

    def stop(self) -> None:
        self._stop_ev.set()
        self.join(3)


def _rt_setup(cpu: list[int] | None, fifo: int) -> list[str]:
    from duav.fri.realtime import enter_realtime

    rep = enter_realtime(cpu=cpu, policy="fifo" if fifo > 0 else "other",
                         priority=max(fifo, 1), lock_memory=fifo > 0, freeze_gc=True,
                         dma_latency=fifo > 0)
    return list(rep.warnings)


# --------------------------------------------------------------------------- child processes


def krc_main(spec_json: str) -> None:
    """KRC simulator process: runs for ``duration`` s and writes its statistics to ``out``."""
    from duav.sim.krc import KrcConfig, KrcSim, run_krc

    spec = json.loads(spec_json)
    cfg = KrcConfig(sample_time_s=spec["T"], remote_port=spec["port"], record_latencies=True)
    sim = KrcSim(cfg)
    misses_at: list[float] = []
    last = [0]

    def on_period(s: KrcSim) -> None:
        if s.missed != last[0]:
            last[0] = s.missed
            misses_at.append(time.time())

    warns = _rt_setup(spec.get("cpu"), spec.get("fifo", 0))
    t_end = time.monotonic() + spec["duration"]
    run_krc(cfg, lambda: time.monotonic() >= t_end, sim, on_period=on_period)
    lat = np.frombuffer(sim.latencies_ns, dtype=np.int64)
    np.save(spec["out"] + ".npy", lat)
    st = sim.stats()
    with open(spec["out"], "w") as f:
        json.dump({"stats": st.__dict__, "misses_at": misses_at, "warnings": warns,
                   "overruns": getattr(sim, "overruns", 0), "trips": sim.trips,
                   "cmd_cycles": int(sim.fri_state)}, f)


def responder_main(port: int, duration: float, cpu: list[int] | None, fifo: int) -> None:
    """The machine floor: recvfrom -> sendto of a fixed 376-byte reply (no decode)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.2)
    from duav.fri.codec import CmdWriter

    reply = bytearray(CmdWriter().pack())  # a valid CMD; only reflSeqCount is patched
    buf = bytearray(2048)
    _rt_setup(cpu, fifo)
    t_end = time.monotonic() + duration
    recv, send = sock.recvfrom_into, sock.sendto
    while time.monotonic() < t_end:
        try:
            _, addr = recv(buf)
        except TimeoutError:
            continue
        reply[2] = buf[0]
        reply[3] = buf[1]
        send(reply, addr)


# --------------------------------------------------------------------------- load


class Load:
    """Synthetic load: CPU burners pinned to core 0 and an unpinned numpy/OpenCV worker; or the
    graph (``python launcher.py graph.yaml``)."""

    BURN = "import os; os.sched_setaffinity(0, {0})\nwhile True: pass\n"
    WORK = (
        "import numpy as np, time\n"
        "try:\n import cv2\nexcept ImportError:\n cv2 = None\n"
        "img = (np.random.default_rng(0).random((720, 1280, 3)) * 255).astype(np.uint8)\n"
        "a = np.random.default_rng(1).random((300, 300))\n"
        "while True:\n"
        "    if cv2 is not None:\n"
        "        g = cv2.GaussianBlur(img, (9, 9), 2.0); cv2.cvtColor(g, cv2.COLOR_BGR2HSV)\n"
        "    b = a @ a; np.linalg.svd(b[:100, :100])\n"
        "    time.sleep(0.005)\n"
    )

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.procs: list[subprocess.Popen[bytes]] = []
        self.note = ""

    def __enter__(self) -> Load:
        py = sys.executable
        if self.kind == "synthetic":
            for _ in range(2):
                self.procs.append(subprocess.Popen([py, "-c", self.BURN]))
            self.procs.append(subprocess.Popen([py, "-c", self.WORK]))
            self.note = "2 CPU burners on core 0 + numpy/OpenCV worker (unpinned)"
        elif self.kind == "graph":
            graph = REPO / "graph.yaml"
            launcher = REPO / "launcher.py"
            if not graph.exists() or not launcher.exists():
                self.note = f"SKIPPED graph load: {graph} or {launcher} missing"
                print(self.note, file=sys.stderr)
            else:
                udp = _free_port()
                tag = f"duav_fri_bench_{os.getpid()}"
                self.procs.append(subprocess.Popen([py, str(launcher), str(graph), "--keep-running",
                                                    "--no-record", "--listen",
                                                    f"tcp/127.0.0.1:{_free_port()}",
                                                    "--set", f"fri.port={udp}",
                                                    "--set", f"krc_sim.remote_port={udp}",
                                                    "--set", f"fri.shm_name={tag}",
                                                    "--set", f"fri_bridge.shm_name={tag}"],
                                                   cwd=REPO,
                                                   stdout=subprocess.DEVNULL,
                                                   stderr=subprocess.DEVNULL,
                                                   start_new_session=True))
                self.note = "python launcher.py graph.yaml"
        else:
            self.note = "none"
        return self

    def __exit__(self, *a: Any) -> None:
        for p in self.procs:
            with contextlib.suppress(ProcessLookupError):
                if self.kind == "graph":
                    os.killpg(p.pid, signal.SIGTERM)
                else:
                    p.terminate()
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


# --------------------------------------------------------------------------- one configuration


def _setpoint_writer(name: str, stop: threading.Event) -> None:
    """A stand-in bridge: a 2 cm / 0.5 Hz sine in z around the start pose, at 100 Hz."""
    from duav.fri.shm import FriShm, ShmLayoutError

    shm = None
    t_end = time.monotonic() + 10
    while shm is None and time.monotonic() < t_end and not stop.is_set():
        try:
            shm = FriShm.attach(name)
        except (FileNotFoundError, ShmLayoutError):
            stop.wait(0.02)
    if shm is None:
        return
    base = [0.0, 0.0, 1.0, 0.40, 0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.60]
    seq = 0
    t0 = time.monotonic()
    try:
        while not stop.wait(0.01):
            seq += 1
            p = list(base)
            p[11] += 0.02 * math.sin(math.pi * (time.monotonic() - t0))
            shm.write_setpoint(p, time.time_ns(), seq, mode=20, request=20)
    finally:
        shm.close()


def run_config(name: str, kind: str, T: float, duration: float, tmp: Path) -> dict[str, Any]:
    port = _free_port()
    out = str(tmp / f"{name}.krc.json")
    py = sys.executable
    responder_result = tmp / f"{name}.loop.json"
    shm_name = f"duav_bench_{os.getpid()}_{name}"
    if kind == "floor":
        cmd = [py, "-c", f"from duav.bench.fri import responder_main; "
               f"responder_main({port}, {duration + 3.0}, [1], 80)"]
    else:
        rt = kind in ("fri_rt", "fri_rt_full")
        cmd = [py, "-m", "duav.fri.loop", "--port", str(port), "--shm", shm_name,
               "--result", str(responder_result), "--duration", str(duration + 3.0),
               "--recv-timeout", "0.5"]
        cmd += ["--cpu", "1", "--fifo", "80"] if rt else []
        cmd += ["--no-compute-ahead"] if kind == "fri_rt_full" else []
    resp = subprocess.Popen(cmd, cwd=REPO, env=_ENV)
    stop = threading.Event()
    writer = None
    if kind != "floor":
        writer = threading.Thread(target=_setpoint_writer, args=(shm_name, stop), daemon=True)
        writer.start()
    time.sleep(1.0)  # responder imports and binds
    steal = StealSampler()
    steal.start()
    spec = {"T": T, "port": port, "duration": duration, "out": out, "cpu": [0], "fifo": 70}
    krc = subprocess.run([py, "-c", f"from duav.bench.fri import krc_main; "
                          f"krc_main({json.dumps(json.dumps(spec))})"], cwd=REPO,
                         env=_ENV, timeout=duration + 120)
    steal.stop()
    stop.set()
    if resp.poll() is None:
        resp.send_signal(signal.SIGTERM)
    try:
        resp.wait(15)
    except subprocess.TimeoutExpired:
        resp.kill()
        resp.wait(5)
    if writer is not None:
        writer.join(3)
    if krc.returncode != 0:
        return {"config": name, "error": f"krc exit {krc.returncode}"}
    res = json.loads(Path(out).read_text())
    raw: dict[str, Any] = {
        "config": name, "T": T, "duration": duration, "stats": res["stats"],
        "lat_us": np.load(out + ".npy"), "steal": steal.samples, "misses_at": res["misses_at"],
        "trips": res["trips"], "overruns": res["overruns"], "krc_warnings": res["warnings"],
    }
    if responder_result.exists():
        raw["loop"] = json.loads(responder_result.read_text())
    return raw


def aggregate(raws: list[dict[str, Any]]) -> dict[str, Any]:
    """One table row from the slices of one configuration."""
    name, T = raws[0]["config"], raws[0]["T"]
    if any("error" in r for r in raws):
        return {"config": name, "error": "; ".join(r["error"] for r in raws if "error" in r)}
    lat = np.concatenate([r["lat_us"] for r in raws])
    ok = lat[lat >= 0] / 1000.0
    sent = sum(r["stats"]["sent"] for r in raws)
    missed = sum(r["stats"]["missed"] for r in raws)
    steal = [smp for r in raws for smp in r["steal"]]
    pcts = [p for _, p in steal]
    high = {int(t) for t, p in steal if p > 1.0}
    misses_at = [t for r in raws for t in r["misses_at"]]
    row: dict[str, Any] = {
        "config": name, "rate_hz": round(1.0 / T),
        "duration_s": sum(r["duration"] for r in raws), "sent": sent, "missed": missed,
        "missed_per_min": missed / max(sent * T / 60.0, 1e-9),
        "lat_p50_us": float(np.percentile(ok, 50)) if ok.size else math.nan,
        "lat_p99_us": float(np.percentile(ok, 99)) if ok.size else math.nan,
        "lat_p99.9_us": float(np.percentile(ok, 99.9)) if ok.size else math.nan,
        "lat_max_us": float(ok.max()) if ok.size else math.nan,
        "steal_mean_pct": float(np.mean(pcts)) if pcts else 0.0,
        "steal_max_pct": float(np.max(pcts)) if pcts else 0.0,
        "miss_in_steal_s": sum(1 for t in misses_at if int(t) in high or int(t) + 1 in high),
        "krc_trips": sum(r["trips"] for r in raws),
        "krc_overruns": sum(r["overruns"] for r in raws),
    }
    loops = [r["loop"] for r in raws if "loop" in r]
    if loops:
        row["remote_p99_us"] = max(lr["latency_p99_us"] for lr in loops)
        row["clean_exits"] = sum(1 for lr in loops if lr["clean_exit"])
        row["rt_warnings"] = sum(len((lr.get("realtime") or {}).get("warnings", []))
                                 for lr in loops)
    return row


def run_cyclictest(duration: float) -> dict[str, Any] | None:
    exe = shutil.which("cyclictest")
    if exe is None:
        print("cyclictest not installed (apt-get install rt-tests): row skipped", file=sys.stderr)
        return None
    proc = subprocess.run([exe, "-m", "-a", "1", "-p", "80", "-i", "1000", "-D",
                           f"{int(max(duration, 1))}", "-q", "-h", "20000", "--laptop"],
                          capture_output=True, text=True, timeout=duration + 60)
    hist: dict[int, int] = {}
    mx = math.nan
    for line in proc.stdout.splitlines():
        if line.startswith("#"):
            if "Max Latencies" in line:
                with contextlib.suppress(ValueError, IndexError):
                    mx = float(line.split(":")[1].split()[0])
            continue
        parts = line.split()
        if len(parts) >= 2 and parts[0].isdigit():
            hist[int(parts[0])] = int(parts[1])
    n = sum(hist.values())
    if n == 0:
        return {"config": "cyclictest", "error": proc.stderr.strip()[:200]}
    keys = sorted(hist)
    cum = np.cumsum([hist[k] for k in keys])

    def pct(q: float) -> float:
        return float(keys[int(np.searchsorted(cum, q / 100.0 * n))])

    over = sum(v for k, v in hist.items() if k > 1000)
    return {"config": "cyclictest", "rate_hz": 1000, "duration_s": duration, "sent": n,
            "missed": over, "missed_per_min": over / (n / 1000.0 / 60.0),
            "lat_p50_us": pct(50), "lat_p99_us": pct(99), "lat_p99.9_us": pct(99.9),
            "lat_max_us": mx, "note": "wake-up latency, miss = wake-up later than 1 ms"}


# --------------------------------------------------------------------------- entry points


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--load", choices=("none", "synthetic", "graph"), default="synthetic")
    parser.add_argument("--slice", type=float, default=None,
                        help="seconds per configuration per round (default 30, smoke 2)")
    parser.add_argument("--rounds", type=int, default=None,
                        help="rounds; each runs every configuration once (default 4, smoke 1)")
    parser.add_argument("--warmup", type=float, default=None,
                        help="unmeasured seconds after the load starts (default 10, smoke 0)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the per-round order")
    parser.add_argument("--configs", nargs="*",
                        default=["floor", "fri_rt", "fri_plain", "fri_rt_500", "cyclictest"])


SPECS = {"floor": ("floor", 0.001), "fri_rt": ("fri_rt", 0.001),
         "fri_rt_full": ("fri_rt_full", 0.001),
         "fri_plain": ("fri_plain", 0.001), "fri_rt_500": ("fri_rt", 0.002)}


def run(args: argparse.Namespace) -> dict[str, Any]:
    from duav.bench.method import LoadProbe, plan, spread

    slice_s = args.slice or (2.0 if args.smoke else 30.0)
    rounds = args.rounds or (1 if args.smoke else 4)
    warmup = args.warmup if args.warmup is not None else (0.0 if args.smoke else 10.0)
    schedule = plan(args.configs, rounds, args.seed)
    raws: dict[str, list[dict[str, Any]]] = {c: [] for c in args.configs}
    cyc: list[dict[str, Any]] = []
    slices: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as td, Load(args.load) as load:
        tmp = Path(td)
        if warmup > 0:  # the load starts, imports and caches warm: not measured
            run_config("warmup", "floor", 0.001, warmup, tmp)
        for slot in schedule:
            c = slot.variant
            with LoadProbe() as probe:
                if c == "cyclictest":
                    r = run_cyclictest(slice_s)
                    if r is not None:
                        cyc.append(r)
                else:
                    kind, T = SPECS[c]
                    r = run_config(f"{c}_{slot.round}", kind, T, slice_s, tmp)
                    r["config"] = c
                    raws[c].append(r)
            rec = {"round": slot.round, "position": slot.position, "config": c,
                   **probe.result()}
            if r is not None and "stats" in r:
                one = aggregate([r])
                rec.update({k: one[k] for k in ("missed_per_min", "lat_p99_us",
                                                "lat_p99.9_us")})
            slices.append(rec)
            print(f"round {slot.round} {c}: {rec.get('missed_per_min', float('nan')):.0f} "
                  f"misses/min, load {rec['loadavg_1min_end']:.1f}, steal "
                  f"{rec['steal_pct']:.1f} %", file=sys.stderr, flush=True)
    rows = []
    for c in args.configs:
        if c == "cyclictest" or not raws[c]:
            continue
        row = aggregate(raws[c])
        per = [sl for sl in slices if sl["config"] == c and "missed_per_min" in sl]
        for key in ("missed_per_min", "lat_p99_us"):
            sp = spread([sl[key] for sl in per])
            row[f"{key}_min"], row[f"{key}_max"] = sp["min"], sp["max"]
            row[f"{key}_rounds"] = sp["rounds"]
        rows.append(row)
    if cyc:
        rows.append(_merge_cyclictest(cyc))
    la = [sl["loadavg_1min_end"] for sl in slices]
    return {"rows": rows, "load": load.note, "goals": _goals(rows), "rounds": rounds,
            "slice_s": slice_s, "warmup_s": warmup, "seed": args.seed,
            "order": [[s.variant for s in schedule if s.round == r] for r in range(rounds)],
            "slices": slices,
            "loadavg_1min": {"min": min(la, default=math.nan), "max": max(la, default=math.nan)},
            "steal_pct_max": max((sl["steal_pct"] for sl in slices), default=math.nan)}


def _merge_cyclictest(parts: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [p for p in parts if "error" not in p]
    if not ok:
        return parts[0]
    n = sum(p["sent"] for p in ok)
    missed = sum(p["missed"] for p in ok)
    return {"config": "cyclictest", "rate_hz": 1000, "duration_s": sum(p["duration_s"]
                                                                       for p in ok),
            "sent": n, "missed": missed, "missed_per_min": missed / (n / 1000.0 / 60.0),
            "lat_p50_us": max(p["lat_p50_us"] for p in ok),
            "lat_p99_us": max(p["lat_p99_us"] for p in ok),
            "lat_p99.9_us": max(p["lat_p99.9_us"] for p in ok),
            "lat_max_us": max(p["lat_max_us"] for p in ok),
            "note": "wake-up latency (worst slice), miss = wake-up later than 1 ms"}


def _goals(rows: list[dict[str, Any]]) -> dict[str, Any]:
    by = {r["config"]: r for r in rows if "error" not in r}
    if "floor" not in by or "fri_rt" not in by:
        return {}
    f, r = by["floor"], by["fri_rt"]
    return {
        "misses_per_min_le_floor": r["missed_per_min"] <= f["missed_per_min"],
        "p99_lt_120us": r["lat_p99_us"] < 120.0,
        "p99_le_1.1x_floor": r["lat_p99_us"] <= 1.1 * f["lat_p99_us"],
        "p999_le_1.2x_floor": r["lat_p99.9_us"] <= 1.2 * f["lat_p99.9_us"],
    }
