"""soak: the repeating mission on the real graph for ``--minutes``, reported per window.

``graph.yaml`` runs through the launcher with ``--repeat 0`` (catch, hold 2 s, release, the
drone flies off to a seeded far point and back, Spot, ... until the end), recorded to a
temporary MCAP, with its own Zenoh port, FRI port and shared-memory name.  A read-only
observer (:class:`duav.runtime.observe.GraphObserver`) collects, and every ``--window-min``
window reports:

* catch attempts caught / failed **against truth** (the simulated drone held by the grabber)
  and the time of each completed cycle;
* FRI missed cycles per minute of the graph's loop (the KRC simulator's miss counter) beside
  the machine **floor measured in the same window**: the minimal responder of
  :mod:`duav.bench.fri` (recvfrom -> sendto, CPU 1, FIFO 80) against its own KRC for
  ``--floor-s`` seconds, while the graph runs;
* each node's resident memory (mean, max) and its slope in the window, and over the whole run
  after the first window (warm-up); the same of its own (anonymous) memory, the one a leak
  grows, and the most shared memory it had resident (:mod:`duav.runtime.procmem`: a frame
  subscriber's resident memory climbs while it first reads the publisher's fixed pool);
* the recording's size and the messages lost (recorder drops and decode errors, sequence gaps
  seen by the observer; at the end: published vs recorded per key);
* vision (image arrival -> detection) and fusion (vision arrival -> estimate) timing
  percentiles; the load average at the window's end;
* at the end, ``trends`` (:mod:`duav.bench.trend`): whether the FRI misses (against the floor)
  or any node's own memory grow over the windows, by a Mann-Kendall test and a Theil-Sen
  slope.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from duav.bench.common import percentiles
from duav.bench.fri import _ENV
from duav.bench.trend import soak_trends

REPO = Path(__file__).resolve().parents[2]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--minutes", type=float, default=30.0, help="length of the soak")
    p.add_argument("--window-min", type=float, default=5.0, help="report window")
    p.add_argument("--floor-s", type=float, default=20.0,
                   help="seconds of floor measurement in each window (0: none)")
    p.add_argument("--cycles", type=int, default=0, metavar="N",
                   help="stop after N catch cycles (the launcher's --repeat N; 0: run the "
                   "whole --minutes); the CI test runs one")
    p.add_argument("--graph", default=str(REPO / "graph.yaml"))
    p.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                   help="passed to the launcher (e.g. a shorter return flight)")
    p.add_argument("--keep-recording", action="store_true",
                   help="keep the MCAP (default: deleted after the run)")
    p.add_argument("--inprocess", type=int, default=0, metavar="N",
                   help="instead: N cycles of the in-process mission on a simulated clock "
                   "(duav.sim.mission: the same algorithms, no transport, load-independent)")


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


#: seconds between samples of the processes' proportional set sizes (each read walks every
#: mapping of a process: 10-30 ms on this loaded machine, in the bench's process, not a node's)
PSS_PERIOD_S = 10.0
STOP_MARGIN_S = 30.0  # the graph runs this long past the last window (see run())


def _floor(name: str, duration_s: float, tmp: Path) -> dict[str, Any]:
    """The machine floor of :mod:`duav.bench.fri` (its minimal responder, CPU 1, FIFO 80,
    against its own simulated KRC, CPU 0, FIFO 70) for ``duration_s``; the KRC starts only
    once the responder answers a probe (a loaded machine can take seconds to start Python)."""
    import socket

    port = _free_port()
    py = sys.executable
    resp = subprocess.Popen([py, "-c", "from duav.bench.fri import responder_main; "
                             f"responder_main({port}, {duration_s + 60.0}, [1], 80)"],
                            cwd=REPO, env=_ENV)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.settimeout(0.25)
            deadline = time.monotonic() + 60.0
            while True:
                if time.monotonic() > deadline or resp.poll() is not None:
                    return {"config": name, "error": "floor responder did not answer"}
                probe.sendto(b"\x00\x00", ("127.0.0.1", port))
                try:
                    probe.recvfrom(2048)
                    break
                except TimeoutError:
                    continue
        out = str(tmp / f"{name}.krc.json")
        spec = {"T": 0.001, "port": port, "duration": duration_s, "out": out, "cpu": [0],
                "fifo": 70}
        krc = subprocess.run([py, "-c", "from duav.bench.fri import krc_main; "
                              f"krc_main({json.dumps(json.dumps(spec))})"], cwd=REPO, env=_ENV,
                             timeout=duration_s + 120)
        if krc.returncode != 0:
            return {"config": name, "error": f"krc exit {krc.returncode}"}
        res = json.loads(Path(out).read_text())
        return {"config": name, "duration": duration_s, "stats": res["stats"],
                "trips": res["trips"], "krc_warnings": res["warnings"]}
    finally:
        resp.terminate()
        try:
            resp.wait(10)
        except subprocess.TimeoutExpired:
            resp.kill()
            resp.wait(5)


def _monitor_credentials(graph: Any) -> dict[str, Any] | None:
    """The observer's session config: the read-only monitor user when security is on (its
    password from the credentials directory the launcher fills on its first run)."""
    if not graph.security.enabled:
        return None
    from duav.security.credentials import load_users, security_dir
    from duav.security.launch import client_config

    users = load_users(security_dir(graph.security))
    if "monitor" not in users:
        raise CredentialsPendingError(f"no monitor user in {security_dir(graph.security)} yet")
    return client_config("monitor", users["monitor"])


class CredentialsPendingError(RuntimeError):
    """The credentials are not there yet (the launcher writes them as it starts)."""


def _slope_mb_per_min(ts: list[float], mb: list[float]) -> float:
    if len(ts) < 3 or ts[-1] - ts[0] < 10.0:
        return float("nan")
    return float(np.polyfit(np.asarray(ts) / 60.0, np.asarray(mb), 1)[0])


def _window_memory(ms: list[tuple[float, float, float, float]]) -> dict[str, float]:
    """One node's memory in a window from its (t, rss, anon, shmem) samples [MB]: resident
    (mean, max, slope), its own anonymous memory (the same, what a leak grows) and its
    resident shared memory (max); {} without samples.  anon/shmem only where every sample
    has them (nodes of older code report 0)."""
    pts = [x for x in ms if x[1] > 0]
    if not pts:
        return {}
    ts, rss = [p[0] for p in pts], [p[1] for p in pts]
    out = {"mean_mb": float(np.mean(rss)), "max_mb": float(np.max(rss)),
           "slope_mb_per_min": _slope_mb_per_min(ts, rss)}
    if all(p[2] > 0 for p in pts):
        anon = [p[2] for p in pts]
        out.update(anon_mean_mb=float(np.mean(anon)), anon_max_mb=float(np.max(anon)),
                   anon_slope_mb_per_min=_slope_mb_per_min(ts, anon),
                   shmem_max_mb=float(max(p[3] for p in pts)))
    return out


def _rec_bytes(path: str | None) -> int:
    """Bytes of the recording (its split parts too: every file beside it with its stem)."""
    if not path:
        return 0
    p = Path(path)
    if p.is_dir():
        return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    stem = p.name.split(".")[0]
    return sum(f.stat().st_size for f in p.parent.glob(f"{stem}*") if f.is_file())


def _window_row(snap: dict[str, Any], lo: float, hi: float, floor: dict[str, Any] | None,
                prev: dict[str, Any]) -> dict[str, Any]:
    att = [a for a in snap["attempts"] if lo <= a["t_s"] < hi]
    cyc = [c for c in snap["cycles"] if lo <= c["end_s"] < hi]
    caught = sum(bool(a.get("truth_success", a["success"])) for a in att)
    label = (f"{lo / 60:.0f}-{hi / 60:.0f} min" if (hi - lo) >= 60.0
             else f"{lo:.0f}-{hi:.0f} s")
    row: dict[str, Any] = {"window": label, "attempts": len(att),
                           "caught": caught, "failed": len(att) - caught,
                           "catch_%": 100.0 * caught / len(att) if att else float("nan"),
                           "false_grabs": sum(a["success"] and not a.get("truth_success", True)
                                              for a in att),
                           "cycles": len(cyc)}
    ct = [c["cycle_s"] for c in cyc]
    row["cycle_s_p50"] = float(np.median(ct)) if ct else float("nan")
    row["cycle_s_max"] = float(np.max(ct)) if ct else float("nan")
    # FRI: the KRC simulator's miss counter (health extra "missed") at the window's ends
    krc = [(t, e.get("missed")) for t, _m, _b, e, _c in snap["health"].get("krc_sim", [])
           if lo <= t < hi and isinstance(e.get("missed"), int)]
    if len(krc) >= 2 and krc[-1][0] > krc[0][0]:
        row["fri_miss_per_min"] = (krc[-1][1] - krc[0][1]) / ((krc[-1][0] - krc[0][0]) / 60.0)
    else:
        row["fri_miss_per_min"] = float("nan")
    if floor is not None and "stats" in floor:
        row["floor_miss_per_min"] = floor["stats"]["missed"] / (floor["duration"] / 60.0)
    else:
        row["floor_miss_per_min"] = float("nan")
    mem = {node: m for node, ms in snap.get("memory", {}).items()
           if (m := _window_memory([x for x in ms if lo <= x[0] < hi]))}
    row["rss_total_mb"] = float(sum(v["mean_mb"] for v in mem.values()))
    # what the graph holds together: the nodes' proportional set sizes summed per sample
    # (each shared page once), over the samples with every node of the window in them
    pss = [sum(d.values()) for t, d in snap.get("pss", []) if lo <= t < hi
           and set(mem) <= set(d)]  # the launcher (its router) included where sampled
    row["pss_total_mb"] = float(np.mean(pss)) if pss else float("nan")
    row["pss_total_max_mb"] = float(np.max(pss)) if pss else float("nan")
    anon = [v["anon_mean_mb"] for v in mem.values() if "anon_mean_mb" in v]
    row["anon_total_mb"] = float(sum(anon)) if anon else float("nan")
    slopes = [v["slope_mb_per_min"] for v in mem.values() if np.isfinite(v["slope_mb_per_min"])]
    row["rss_slope_max_mb_min"] = float(max(slopes)) if slopes else float("nan")
    rec = [(t, b, e) for t, _m, b, e, _c in snap["health"].get("recorder", []) if lo <= t < hi]
    if rec:
        row["rec_mb"] = _rec_bytes(rec[-1][2].get("path")) / 2**20
        row["rec_msgs"] = int(rec[-1][2].get("messages", 0))
        row["rec_lost"] = int(rec[-1][1]) - int(prev.get("rec_bad", 0))
        prev["rec_bad"] = int(rec[-1][1])
        for col, name in (("rec_frames_raw", "degraded_frames"), ("rec_frames_shed",
                                                                  "shed_frames")):
            n = int(rec[-1][2].get(name, 0))  # camera frames stored raw (behind) / shed
            row[col] = n - int(prev.get(col, 0))
            prev[col] = n
    gaps = sum(snap["seq_gaps"].values())
    row["seq_gaps"] = gaps - int(prev.get("gaps", 0))
    prev["gaps"] = gaps
    vis = [d for t, d, _p in snap["vision_ms"] if lo <= t < hi]
    fus = [d for t, d in snap["fusion_ms"] if lo <= t < hi]
    pv, pf = percentiles(vis, (50, 99)), percentiles(fus, (50, 99))
    row["vision_ms_p50"], row["vision_ms_p99"] = pv.get("p50", np.nan), pv.get("p99", np.nan)
    row["fusion_ms_p50"], row["fusion_ms_p99"] = pf.get("p50", np.nan), pf.get("p99", np.nan)
    row["loadavg_1m"] = os.getloadavg()[0]
    row["_memory"] = mem
    return row


def _published_vs_recorded(rec_path: Path, health: dict[str, Any], graph: Any
                           ) -> dict[str, dict[str, int]]:
    """Per key: published (the publisher's last health count, a lower bound at the stop) and
    recorded (the recorder's counts file); keys the recorder decimates are left out."""
    counts_file = Path(str(rec_path) + ".counts.json")
    if not counts_file.exists():
        return {}
    recorded = json.loads(counts_file.read_text())["counts"]
    rec_node = next((n for n in graph.nodes if n.run.split(":")[0] == "recorder"), None)
    decimated = set((rec_node.params.get("decimate") or {}) if rec_node else {})
    out = {}
    for n in graph.nodes:
        last = health.get(n.id)
        if not last:
            continue
        for name, rel in n.outputs.items():
            if rel in decimated:
                continue
            pub = int(last[-1][4].get(f"out.{name}", -1))
            key = f"{graph.prefix}/{rel}"
            if key in recorded and pub >= 0:
                # the last health is up to ~1 s before the stop: recorded >= published there
                # unless messages were lost
                out[rel] = {"recorded": int(recorded[key]), "published_last_health": pub,
                            "lost_at_least": max(0, pub - int(recorded[key]))}
    return out


def _recorder_frames(rec_path: Path) -> dict[str, Any]:
    """The recorder's own account of camera frames (its counts file): stored raw because it
    was behind (``degraded``, per key), shed at its queue's hard bound, its backlog peak."""
    counts_file = Path(str(rec_path) + ".counts.json")
    if not counts_file.exists():
        return {}
    c = json.loads(counts_file.read_text())
    return {"degraded": c.get("degraded", {}), "shed": c.get("shed_frames"),
            "backlog_mb_max": c.get("backlog_mb_max")}


def run_inprocess(n: int, seed: int = 1) -> dict[str, Any]:
    """``n`` catch cycles of the default mission on a simulated clock, judged on truth."""
    from duav.sim.mission import MissionConfig, run_mission

    t0 = time.perf_counter()
    res = run_mission(MissionConfig(seed=seed, repeat=n, duration_s=60.0 * n))
    att = res.catches
    caught = sum(bool(c["truth_caught"]) for c in att)
    ct = res.cycles.cycle_times_s()
    row = {"window": f"in-process, {n} cycles", "attempts": len(att), "caught": caught,
           "failed": len(att) - caught,
           "catch_%": 100.0 * caught / len(att) if att else float("nan"),
           "false_grabs": sum(c["success"] and not c["truth_caught"] for c in att),
           "cycles": len(res.cycles.cycles),
           "cycle_s_p50": float(np.median(ct)) if ct else float("nan"),
           "cycle_s_max": float(np.max(ct)) if ct else float("nan"),
           "sim_s": res.t_end_s, "wall_s": time.perf_counter() - t0,
           "fri_missed": res.fri.get("missed"), "loadavg_1m": os.getloadavg()[0]}
    return {"rows": [row], "catches": att, "cycles": res.cycles.cycles,
            "transitions": res.transitions, "grabber": res.grabber}


def run(args: argparse.Namespace) -> dict[str, Any]:
    if args.inprocess:
        return run_inprocess(1 if args.smoke else args.inprocess)
    from duav.runtime.graph import load_graph
    from duav.runtime.observe import GraphObserver
    from duav.runtime.zsession import ZenohStartError

    minutes = 1.5 if args.smoke else args.minutes
    window_s = (0.75 if args.smoke else args.window_min) * 60.0
    floor_s = min(args.floor_s, 10.0) if args.smoke else args.floor_s
    graph = load_graph(args.graph)
    tmp = Path(tempfile.mkdtemp(prefix="duav-soak-"))
    rec = tmp / "soak.mcap"
    zport, udp = _free_port(), _free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    shm = f"duav_fri_soak_{udp}"
    # The graph runs STOP_MARGIN_S past the last window: the stop (every node at once) cuts
    # short the attempt under way -- fusion stops before the strategy, which then aborts --
    # and that attempt is no figure of the mission's (seen: a Catch begun 1.4 s before it).
    margin_s = 5.0 if args.smoke else STOP_MARGIN_S
    cmd = [sys.executable, str(REPO / "launcher.py"), args.graph, "--repeat", str(args.cycles),
           "--duration", str(minutes * 60.0 + margin_s), "--record", str(rec), "--listen", ep,
           "--status-period", "30", "--quiet",
           "--set", f"fri.port={udp}", "--set", f"krc_sim.remote_port={udp}",
           "--set", f"fri.shm_name={shm}", "--set", f"fri_bridge.shm_name={shm}"]
    for item in args.set:
        cmd += ["--set", item]
    log = open(tmp / "launcher.log", "w")  # noqa: SIM115 -- closed below
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True)
    obs = None
    rows: list[dict[str, Any]] = []
    floors: list[dict[str, Any]] = []
    try:
        t_end = time.monotonic() + 120.0
        while obs is None and time.monotonic() < t_end and proc.poll() is None:
            try:
                obs = GraphObserver(ep, graph.prefix, _monitor_credentials(graph),
                                    pss_period_s=PSS_PERIOD_S, pss_pids={"launcher": proc.pid})
            except (ZenohStartError, CredentialsPendingError) as exc:  # not up yet: retry
                print(f"  observer: {exc}; retrying", file=sys.stderr)
                time.sleep(1.0)
        if obs is None:
            raise RuntimeError("could not connect an observer to the graph")
        prev: dict[str, Any] = {}
        n_win = max(1, int(round(minutes * 60.0 / window_s)))
        for w in range(n_win):
            lo, hi = w * window_s, (w + 1) * window_s
            # floor in the middle of the window, while the graph runs
            while obs.now() < lo + 0.5 * (window_s - floor_s) and proc.poll() is None:
                time.sleep(1.0)
            floor = None
            if floor_s > 0 and proc.poll() is None:
                floor = _floor(f"floor{w}", floor_s, tmp)
                floors.append(floor)
            while obs.now() < hi and proc.poll() is None:
                time.sleep(1.0)
            row = _window_row(obs.snapshot(), lo, hi, floor, prev)
            rows.append(row)
            print("  " + json.dumps({k: v for k, v in row.items() if k != "_memory"},
                                    default=float), file=sys.stderr, flush=True)
            if proc.poll() is not None:
                break
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 15)
            proc.wait(30)
        log.close()
    snap = obs.snapshot() if obs is not None else {"health": {}, "attempts": [], "cycles": []}
    if obs is not None:
        obs.close()
    lost = _published_vs_recorded(rec, snap["health"], graph)
    rec_frames = _recorder_frames(rec)
    # memory over the whole run after the first window (warm-up)
    mem_run = {}
    for node, ms in snap.get("memory", {}).items():
        pts = [(t, m, a) for t, m, a, _s in ms if t >= window_s and m > 0]
        if pts:
            ts = [p[0] for p in pts]
            mem_run[node] = {"slope_mb_per_min": _slope_mb_per_min(ts, [p[1] for p in pts]),
                             "first_mb": pts[0][1], "last_mb": pts[-1][1]}
            if all(p[2] > 0 for p in pts):
                mem_run[node].update(
                    anon_slope_mb_per_min=_slope_mb_per_min(ts, [p[2] for p in pts]),
                    anon_first_mb=pts[0][2], anon_last_mb=pts[-1][2])
    end_s = n_win * window_s if obs is not None else float("inf")
    att = [a for a in snap["attempts"] if a["t_s"] < end_s]
    caught = sum(bool(a.get("truth_success", a["success"])) for a in att)
    total = {"attempts": len(att), "caught": caught,
             "attempts_after_the_windows": len(snap["attempts"]) - len(att),
             "catch_%": 100.0 * caught / len(att) if att else float("nan"),
             "cycles": len(snap["cycles"]),
             "cycle_s": percentiles([c["cycle_s"] for c in snap["cycles"]], (50, 90))}
    tail = (tmp / "launcher.log").read_text().splitlines()[-40:]
    rec_size = _rec_bytes(str(rec))
    # messages missing inside the recording, per key, from the publishers' seq numbers
    from duav.runtime.recording import RecordingError, seq_losses

    try:
        rec_losses = seq_losses(rec)
    except (RecordingError, OSError) as exc:
        rec_losses = {"error": str(exc)}
    if not args.keep_recording:
        shutil.rmtree(tmp, ignore_errors=True)
    table = [{k: v for k, v in r.items() if k != "_memory"} for r in rows]
    result = {"rows": table, "windows": rows, "total": total, "memory_after_warmup": mem_run,
              "published_vs_recorded": lost, "recording_seq_losses": rec_losses,
              "recorder_frames": rec_frames,
              "recording_bytes": rec_size, "floors": floors,
              "attempts": att, "cycles": snap["cycles"], "launcher_exit": proc.returncode,
              "launcher_tail": tail, "command": cmd, "minutes": minutes,
              "window_s": window_s, "floor_s": floor_s,
              # nodes that trim their heap (DUAV_MALLOC_TRIM_S): trims and MB released
              "malloc_trim": {node: hs[-1][3]["malloc_trim"]
                              for node, hs in snap["health"].items()
                              if hs and isinstance(hs[-1][3].get("malloc_trim"), dict)}}
    result["trends"] = soak_trends(result) if rows else {}  # is anything growing?
    return result
