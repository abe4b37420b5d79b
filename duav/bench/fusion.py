"""Fusion: GTSAM vs the thesis EKF vs vision-only on seeded drone/IMU/vision data.

Section ``cost`` (issue 15): ``on_imu`` p50/p99 and keyframe ``update`` p50/p99 of ours
(GtsamFusion), of its IMU path as it was before the fast path (``before``:
:class:`duav.fusion.reference.ReferenceGtsamFusion`, the same estimates) and of the thesis
EKF (``ekf``, the baseline), measured with :mod:`duav.bench.method`: every round replays the
same seeded stream (a Y move with occlusions, precomputed: the estimators alone) once per
variant in a shuffled order, after an unmeasured warm-up; per-round figures, their spread,
the per-round ratios and the load/steal of every slice.  on_imu is timed in the replay
(an arm state or an update between most calls, as in the node) and back to back (1000
calls in a row after the replay: warm caches); keyframes also in thread CPU time (their
own cost, without the waits a loaded machine adds).  ``before`` shares ``update`` with
ours: its keyframe figures are ours (the keyframe before/after is against git history,
docs/benchmarks.md).  ``--graph`` runs the rounds with
``python launcher.py graph.yaml`` running (own ports) and also reports the graph's fusion
node's own cost and resident size from its health (the keyframe cost as the graph sees it).

Seeded drone_sim data (hover, the thesis's Y move, gusts with a moving arm), simulated
vision (c_T_m truth + noise with its covariance, 30 Hz, 150 ms delay) with 2 s and 5 s
occlusions; every estimator sees the same streams (the EKF gets the simulated AHRS, not
truth).  Reports, per scenario/profile/estimator: RMSE of the estimate of *now* while
tracking, error at 1/2/3/5 s into occlusions (RMS over occlusions), 2-sigma consistency,
cost per IMU sample and per keyframe; a long run for cost flatness; the GIL stall of
on_imu with update() in a worker thread; a PNG of error vs time with the 2-sigma band.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from duav.bench.common import percentiles
from duav.bench.method import LoadProbe, fmt_spread, plan, spread
from duav.fusion import FusionConfig, make_estimator
from duav.fusion.gtsam_fusion import GtsamFusion
from duav.fusion.reference import ReferenceGtsamFusion
from duav.fusion.simdata import Scenario, occlusion_errors, tracking_mask
from duav.fusion.simdata import run as sim_run
from duav.sim.drone import GRAVITY_MPS2, DroneConfig
from duav.sim.imu import PROFILES, ImuConfig

TAUS = (1.0, 2.0, 3.0, 5.0)
SECTIONS = ("cost", "accuracy", "long", "gil")
COST_VARIANTS = ("ours", "before", "ekf")
REPO = Path(__file__).resolve().parents[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=90.0, help="s per scenario")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--long", type=float, default=600.0, help="s of the cost run")
    parser.add_argument("--profiles", default="mti-28,mti-630")
    parser.add_argument("--sections", default=",".join(SECTIONS),
                        help=f"comma-separated, of {','.join(SECTIONS)}")
    parser.add_argument("--rounds", type=int, default=5, help="cost: interleaved rounds")
    parser.add_argument("--cost-seconds", type=float, default=40.0,
                        help="cost: seconds of the seeded stream each variant replays per round")
    parser.add_argument("--seed", type=int, default=0, help="cost: seed of the round order")
    parser.add_argument("--graph", action="store_true",
                        help="cost: run the rounds with the default graph running")


def _scenario(name: str, profile: str, seed: int, duration: float) -> Scenario:
    if name == "hover":
        d = DroneConfig(motion="hover", seed=seed)
        first, arm = 7.0, False
    elif name == "y_move":
        d = DroneConfig(motion="y_move", seed=seed)  # moves start at 3 + 4.5 k s
        first, arm = 8.0, False  # occlusions start 0.5 s into a move (thesis 4.2.2)
    else:
        d = DroneConfig(motion="hover", seed=seed, gust_amplitude_m=0.02, gust_bandwidth_hz=1.0)
        first, arm = 7.0, True
    occ, t, k = [], first, 0
    while t + 6.0 < duration:
        occ.append((t, 2.0 if k % 2 == 0 else 5.0))
        t += 9.0
        k += 1
    return Scenario(drone=d, imu=ImuConfig(profile=profile, seed=seed), seed=seed,
                    duration_s=duration, occlusions=occ, arm_moving=arm)


def _floor(profile: str, tau: float) -> float:
    """Gyro-noise floor per horizontal axis: g N_g sqrt(t^5 / 20)."""
    return GRAVITY_MPS2 * PROFILES[profile].gyro_noise_density * math.sqrt(tau ** 5 / 20.0)


def _gil_stall(profile: str, seconds: float) -> dict:
    """on_imu latency at 200 Hz (main thread) while update() runs in a worker thread."""
    sc = _scenario("y_move", profile, 0, seconds + 2.0)
    f = make_estimator(FusionConfig(imu_profile=profile))
    events = list(sc.events())
    lat: list[float] = []
    stop = threading.Event()
    wake = threading.Event()

    def worker():
        while not stop.is_set():
            if wake.wait(0.05):
                wake.clear()
                f.update()

    th = threading.Thread(target=worker, daemon=True)
    th.start()
    start = time.perf_counter()
    t_first = events[0][0]
    for arr_ns, kind, payload in events:
        due = start + (arr_ns - t_first) * 1e-9
        while time.perf_counter() < due:
            pass
        if kind == "imu":
            s, _ = payload
            t0 = time.perf_counter()
            f.on_imu(s.stamp_ns, s.accel_i, s.gyro_i, s.q_w_i)
            lat.append(time.perf_counter() - t0)
        elif kind == "arm":
            f.on_arm_state(*payload)
        else:
            f.on_vision(*payload)
            wake.set()
    stop.set()
    th.join(1.0)
    return {k: (v * 1e6 if k != "n" else v) for k, v in percentiles(lat).items()}


def _plot(recs: dict, sc: Scenario, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(recs), 1, figsize=(11, 3.2 * len(recs)), sharex=True)
    for ax, (name, rec) in zip(np.atleast_1d(axes), recs.items(), strict=False):
        for s, d in sc.occlusions:
            ax.axvspan(s, s + d, color="0.9")
        ax.plot(rec.t_s, rec.err_p[:, 1] * 100, lw=0.8, label="error y")
        ax.fill_between(rec.t_s, -2 * rec.sig_p[:, 1] * 100, 2 * rec.sig_p[:, 1] * 100,
                        alpha=0.3, label="±2σ")
        ax.set_ylim(-30, 30)
        ax.set_ylabel(f"{name}: cm")
        ax.legend(loc="upper right", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("t [s] (grey: occlusion)")
    fig.suptitle("marker position error of the estimate of NOW (y axis of g), thesis Y move")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- cost (issue 15)


def _cost_stream(seconds: float, profile: str) -> list[tuple[str, Any]]:
    """The seeded stream every cost slice replays: (kind, payload), the IMU payload the
    sample alone.  A Y move with 2 s occlusions every 9 s (tracking and coasting)."""
    occ = [(t, 2.0) for t in np.arange(7.0, seconds - 3.0, 9.0)]
    sc = Scenario(drone=DroneConfig(motion="y_move", seed=0), imu=ImuConfig(profile=profile,
                  seed=0), seed=0, duration_s=seconds, occlusions=occ)
    return [(kind, pl[0] if kind == "imu" else pl) for _arr, kind, pl in sc.events()]


def _cost_estimator(variant: str, profile: str):
    if variant == "ours":
        return GtsamFusion(FusionConfig(imu_profile=profile))
    if variant == "before":
        return ReferenceGtsamFusion(FusionConfig(imu_profile=profile))
    return make_estimator(FusionConfig(imu_profile=profile, estimator="ekf"))


def _cost_slice(f, events: list[tuple[str, Any]], warm_ns: int) -> dict[str, Any]:
    """Replay the stream into ``f``: the cost of every on_imu and of every update that fused
    a frame (a keyframe), from ``warm_ns`` on (start-up and initialisation left out)."""
    pc, cpu = time.perf_counter_ns, time.thread_time_ns
    imu: list[int] = []
    kf: list[int] = []
    kf_cpu: list[int] = []
    on_imu, on_arm, on_vision, update = f.on_imu, f.on_arm_state, f.on_vision, f.update
    for kind, pl in events:
        if kind == "imu":
            t = pc()
            on_imu(pl.stamp_ns, pl.accel_i, pl.gyro_i, pl.q_w_i)
            d = pc() - t
            if pl.stamp_ns >= warm_ns:
                imu.append(d)
        elif kind == "arm":
            on_arm(*pl)
        else:
            on_vision(*pl)
            c, t = cpu(), pc()
            n = update()
            d, dc = pc() - t, cpu() - c
            if n and pl[0] >= warm_ns:
                kf.append(d)
                kf_cpu.append(dc)
    # then on_imu back to back (no arm state or update between the calls: warm caches, the
    # "isolated" figure), 1000 samples continuing the stream's last one at 200 Hz
    last = next(pl for kind, pl in reversed(events) if kind == "imu")
    burst = np.empty(1000)
    for k in range(burst.size):
        t_ns = last.stamp_ns + (k + 1) * 5_000_000
        t = pc()
        on_imu(t_ns, last.accel_i, last.gyro_i, last.q_w_i)
        burst[k] = pc() - t
    return {"on_imu_us": percentiles(np.array(imu) * 1e-3, (50, 99)),
            "on_imu_back_to_back_us": percentiles(burst * 1e-3, (50, 99)),
            "kf_ms": percentiles(np.array(kf) * 1e-6, (50, 99)),
            # the thread's CPU time: the keyframe's own cost, without the time it waited
            # for the CPU (which a loaded machine adds to the wall-clock figure)
            "kf_cpu_ms": percentiles(np.array(kf_cpu) * 1e-6, (50, 99)),
            "counters": {k: v for k, v in f.counters.items() if v}}


def _gtsam_calls() -> dict[str, float]:
    """p50 (us) of each GTSAM call of the IMU path alone, in a tight loop (warm caches): the
    floor under on_imu; the rest of on_imu is Python."""
    import gtsam

    f = GtsamFusion(FusionConfig())
    bias = gtsam.imuBias.ConstantBias(np.array([0.01, -0.02, 0.03]), np.array([1e-3, 2e-3, 0]))
    nav = gtsam.NavState(gtsam.Pose3(gtsam.Rot3.Rz(0.3), np.array([0.5, 0.1, 0.6])),
                         np.array([0.1, 0.0, 0.0]))
    a, w = np.array([0.1, 0.2, 9.8]), np.array([0.01, 0.02, 0.03])
    pim = gtsam.PreintegratedImuMeasurements(f._pparams, bias)
    comb = gtsam.PreintegratedCombinedMeasurements(f._pparams, bias)
    P = gtsam.Pose3(f.i_T_m)
    calls = {
        "integrate (9-state, ours)": lambda: pim.integrateMeasurement(a, w, 0.005),
        "integrate (combined, before)": lambda: comb.integrateMeasurement(a, w, 0.005),
        "predict": lambda: pim.predict(nav, bias),
        "pose().compose().matrix()": lambda: nav.pose().compose(P).matrix(),
        "velocity()": lambda: nav.velocity(),
    }
    pc = time.perf_counter_ns
    out = {}
    for name, fn in calls.items():
        ts = np.empty(20000)
        for i in range(ts.size):
            t = pc()
            fn()
            ts[i] = pc() - t
        out[name] = float(np.median(ts)) * 1e-3
    out["ours: sum of the calls"] = sum(out[k] for k in (
        "integrate (9-state, ours)", "predict", "pose().compose().matrix()", "velocity()"))
    return out


class _Graph:
    """``python launcher.py graph.yaml`` on its own ports, with a health observer."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen[bytes] | None = None
        self.obs = None

    def __enter__(self) -> _Graph:
        from duav.bench.soak import CredentialsPendingError, _free_port, _monitor_credentials
        from duav.runtime.graph import load_graph
        from duav.runtime.observe import GraphObserver
        from duav.runtime.zsession import ZenohStartError

        graph = load_graph(str(REPO / "graph.yaml"))
        ep, udp = f"tcp/127.0.0.1:{_free_port()}", _free_port()
        shm = f"duav_fri_fbench_{udp}"
        self.proc = subprocess.Popen(
            [sys.executable, str(REPO / "launcher.py"), str(REPO / "graph.yaml"),
             "--keep-running", "--no-record", "--listen", ep, "--quiet",
             "--set", f"fri.port={udp}", "--set", f"krc_sim.remote_port={udp}",
             "--set", f"fri.shm_name={shm}", "--set", f"fri_bridge.shm_name={shm}"],
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            stdin=subprocess.DEVNULL, start_new_session=True)
        t_end = time.monotonic() + 120.0
        while self.obs is None and time.monotonic() < t_end and self.proc.poll() is None:
            try:
                self.obs = GraphObserver(ep, graph.prefix, _monitor_credentials(graph))
            except (ZenohStartError, CredentialsPendingError):
                time.sleep(1.0)
        while time.monotonic() < t_end and self.proc.poll() is None and \
                not self.fusion_health():  # the fusion node estimating
            time.sleep(1.0)
        if not self.fusion_health():
            self.__exit__()
            raise RuntimeError("the graph did not start (no fusion health with a cost)")
        return self

    def fusion_health(self) -> list[tuple[float, float, dict[str, Any]]]:
        """(t_s, rss_mb, cost) of every fusion health so far that carries a cost."""
        if self.obs is None:
            return []
        hs = self.obs.snapshot()["health"].get("fusion", [])
        return [(t, rss, e["cost"]) for t, rss, _b, e, _c in hs
                if isinstance(e.get("cost"), dict) and e["cost"].get("keyframes")]

    def __exit__(self, *exc: object) -> None:
        if self.obs is not None:
            self.obs.close()
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)


def _cost(args: argparse.Namespace, profile: str) -> tuple[list[dict], dict[str, Any]]:
    seconds = 12.0 if args.smoke else args.cost_seconds
    rounds = 3 if args.smoke else args.rounds
    events = _cost_stream(seconds, profile)
    t0_ns = Scenario().t0_ns
    warm_ns = t0_ns + 3_000_000_000
    for v in COST_VARIANTS:  # warm-up, not measured: imports, caches, the allocator
        _cost_slice(_cost_estimator(v, profile), events[: len(events) // 3], warm_ns)
    slices: list[dict[str, Any]] = []
    graph_cost: list[tuple[float, float, dict[str, Any]]] = []
    with (_Graph() if args.graph else contextlib.nullcontext()) as g:
        t_start = time.monotonic()
        for slot in plan(COST_VARIANTS, rounds, args.seed):
            f = _cost_estimator(slot.variant, profile)
            with LoadProbe() as probe:
                res = _cost_slice(f, events, warm_ns)
            slices.append({"round": slot.round, "position": slot.position,
                           "variant": slot.variant, **res, **probe.result()})
            print(f"  cost round {slot.round} {slot.variant}: on_imu p50 "
                  f"{res['on_imu_us']['p50']:.2f} us, keyframe p99 {res['kf_ms']['p99']:.2f} ms",
                  file=sys.stderr, flush=True)
        if g is not None:
            graph_cost = [h for h in g.fusion_health() if h[0] >= g.obs.now()
                          - (time.monotonic() - t_start)]
    per: dict[str, dict[str, list[float]]] = {v: {} for v in COST_VARIANTS}
    keys = {"on_imu_us_p50": ("on_imu_us", "p50"), "on_imu_us_p99": ("on_imu_us", "p99"),
            "on_imu_b2b_us_p50": ("on_imu_back_to_back_us", "p50"),
            "kf_ms_p50": ("kf_ms", "p50"), "kf_ms_p99": ("kf_ms", "p99"),
            "kf_cpu_ms_p50": ("kf_cpu_ms", "p50"), "kf_cpu_ms_p99": ("kf_cpu_ms", "p99")}
    for sl in sorted(slices, key=lambda s: s["round"]):
        for k, (a, b) in keys.items():
            per[sl["variant"]].setdefault(k, []).append(sl[a].get(b, float("nan")))
    rows = []
    summary: dict[str, Any] = {}
    for v in COST_VARIANTS:
        sp = {k: spread(per[v][k]) for k in keys}
        summary[v] = sp
        row: dict[str, Any] = {"section": "cost", "profile": profile, "estimator": v}
        for k in keys:  # "mean [min-max]" over the rounds (numbers: detail "cost")
            row[k] = fmt_spread(sp[k])
        rows.append(row)
    ratios = {}
    for other in ("before", "ekf"):
        for k in keys:
            r = [a / b for a, b in zip(per["ours"][k], per[other][k], strict=True)]
            ratios[f"ours/{other} {k}"] = spread(r)
    for row in rows:
        if row["estimator"] == "ours":
            row["on_imu_p50_x_before"] = fmt_spread(ratios["ours/before on_imu_us_p50"])
            row["on_imu_p50_x_ekf"] = fmt_spread(ratios["ours/ekf on_imu_us_p50"])
            row["b2b_p50_x_before"] = fmt_spread(ratios["ours/before on_imu_b2b_us_p50"])
    loads = [sl["loadavg_1min_start"] for sl in slices] + [sl["loadavg_1min_end"] for sl in slices]
    detail: dict[str, Any] = {
        "stream": {"seconds": seconds, "profile": profile, "imu_hz": 200, "vision_hz": 30,
                   "measured_from_s": 3.0, "motion": "y_move", "occlusions": "2 s every 9 s"},
        "rounds": rounds, "order_seed": args.seed, "slices": slices, "per_variant": summary,
        "ratios": ratios, "loadavg_1min_range": [min(loads), max(loads)],
        "steal_pct_max": max(sl["steal_pct"] for sl in slices),
        "gtsam_calls_us_p50": _gtsam_calls(),
        "graph_running": bool(args.graph),
    }
    if args.graph:
        detail["graph_fusion_node"] = [{"t_s": t, "rss_mb": rss, **c} for t, rss, c in graph_cost]
    return rows, detail


def _long_run(profile: str, seconds: float) -> dict[str, Any]:
    """Ours on a seeded hover for ``seconds``: per minute the keyframe cost, the resident
    size, the smoother's factor slots and rebuilds (memory flat over an hour: --long 3600)."""
    import psutil

    proc = psutil.Process()
    sc = Scenario(drone=DroneConfig(motion="hover"), imu=ImuConfig(profile=profile),
                  duration_s=seconds, occlusions=[])
    f = GtsamFusion(FusionConfig(imu_profile=profile))
    pc = time.perf_counter_ns
    t0 = sc.t0_ns
    minutes: list[dict[str, Any]] = []
    kf: list[int] = []
    imu: list[int] = []
    sq, n_err = 0.0, 0

    def close_minute(k: int) -> None:
        minutes.append({"minute": k, "kf_ms": percentiles(np.array(kf) * 1e-6, (50, 99)),
                        "on_imu_us": percentiles(np.array(imu) * 1e-3, (50, 99)),
                        "rss_mb": proc.memory_info().rss / 2**20,
                        "smoother_slots": int(f._smoother.getFactors().size()),
                        "compactions": f.counters["smoother_compactions"]})
        kf.clear()
        imu.clear()

    minute = 0
    for _arr, kind, pl in sc.events():
        if kind == "arm":
            f.on_arm_state(*pl)
        elif kind == "imu":
            s, truth = pl
            if (s.stamp_ns - t0) // 60_000_000_000 > minute:
                close_minute(minute)
                minute += 1
            t = pc()
            est = f.on_imu(s.stamp_ns, s.accel_i, s.gyro_i, s.q_w_i)
            imu.append(pc() - t)
            if est is not None and s.stamp_ns - t0 > 3_000_000_000:
                sq += float(np.sum((est.g_T_m[:3, 3] - truth.g_T_m[:3, 3]) ** 2))
                n_err += 1
        else:
            f.on_vision(*pl)
            t = pc()
            n = f.update()
            if n:
                kf.append(pc() - t)
    if kf:
        close_minute(minute)
    rss = np.array([m["rss_mb"] for m in minutes[1:]])
    slope = (float(np.polyfit(np.arange(rss.size) / 60.0, rss, 1)[0]) if rss.size >= 3
             else float("nan"))
    return {"seconds": seconds, "per_minute": minutes,
            "rss_mb_per_hour_after_minute_1": slope,
            "track_rmse_mm": 1e3 * math.sqrt(sq / max(n_err, 1)),
            "counters": {k: v for k, v in f.counters.items() if v}}


def _accuracy(args: argparse.Namespace, profiles: list[str]) -> tuple[list[dict], dict]:
    """Per scenario/profile/estimator: tracking RMSE, occlusion errors, 2-sigma consistency
    (and the cost inside the simulation loop, the simulator running between the calls)."""
    dur = 14.0 if args.smoke else args.duration
    seeds = 1 if args.smoke else args.seeds
    estimators = {"gtsam": {}, "gtsam+tilt": {"use_ahrs_tilt_factor": True}, "ekf":
                  {"estimator": "ekf"}, "vision_only": {"estimator": "vision_only"}}
    rows, detail = [], {}
    plot_recs = {}
    for profile in profiles:
        for scen in ("hover", "y_move", "gusts"):
            for est_name, kw in estimators.items():
                errs = {tau: [] for tau in TAUS}
                sq, n_track, inside, n_in, ic, uc = 0.0, 0, 0, 0, [], []
                for seed in range(seeds):
                    sc = _scenario(scen, profile, seed, dur)
                    f = make_estimator(FusionConfig(imu_profile=profile, **kw))
                    rec = sim_run(f, sc, time_it=True)
                    m = tracking_mask(rec, sc)
                    sq += float(np.sum(rec.err_p[m] ** 2))
                    n_track += int(m.sum())
                    ok = rec.t_s > 3.0
                    inside += int(np.sum(np.abs(rec.err_p[ok]) < 2 * rec.sig_p[ok]))
                    n_in += int(ok.sum()) * 3
                    for tau, v in occlusion_errors(rec, sc, TAUS).items():
                        errs[tau] += v
                    ic.append(rec.imu_cost_s)
                    uc.append(rec.update_cost_s[rec.n_keyframes > 0])
                    if seed == 0 and scen == "y_move" and profile == profiles[0] and \
                            est_name in ("gtsam", "ekf"):
                        plot_recs[est_name] = rec
                        plot_sc = sc
                row = {"section": "accuracy", "profile": profile, "scenario": scen,
                       "estimator": est_name,
                       "track_rmse_mm": 1e3 * math.sqrt(sq / max(n_track, 1))}
                for tau in TAUS:
                    e = np.array(errs[tau])
                    row[f"occ{tau:g}s_cm"] = 100 * float(np.sqrt(np.mean(e ** 2))) if e.size \
                        else float("nan")
                row["in_2sigma"] = inside / max(n_in, 1)
                row["imu_us_p50"] = 1e6 * float(np.median(np.concatenate(ic)))
                ucs = np.concatenate(uc)
                row["kf_ms_p50"] = 1e3 * float(np.median(ucs)) if ucs.size else float("nan")
                row["kf_ms_p99"] = 1e3 * float(np.percentile(ucs, 99)) if ucs.size else \
                    float("nan")
                rows.append(row)
        detail[f"floor_{profile}_cm"] = {
            f"{tau:g}s": 100 * math.sqrt(2) * _floor(profile, tau) for tau in TAUS}
    png = Path(args.out) / "fusion-ymove-error.png"
    if plot_recs:
        _plot(plot_recs, plot_sc, png)
        detail["plot"] = str(png)
    return rows, detail


def run(args: argparse.Namespace) -> dict:
    profiles = args.profiles.split(",")
    sections = [x for x in args.sections.split(",") if x]
    bad = [x for x in sections if x not in SECTIONS]
    if bad:
        raise SystemExit(f"--sections: unknown {bad}; allowed: {list(SECTIONS)}")
    rows: list[dict] = []
    detail: dict[str, Any] = {"sections": sections}
    if "cost" in sections:
        r, d = _cost(args, profiles[0])
        rows += r
        detail["cost"] = d
    if "accuracy" in sections:
        r, d = _accuracy(args, profiles)
        rows += r
        detail.update(d)
    if "long" in sections:
        detail["long_run"] = _long_run(profiles[0], 20.0 if args.smoke else args.long)
    if "gil" in sections:
        detail["gil_stall_on_imu_us"] = _gil_stall(profiles[0], 3.0 if args.smoke else 20.0)
    return {"rows": rows, **detail}
