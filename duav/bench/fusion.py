"""Fusion: GTSAM vs the thesis EKF vs vision-only on seeded drone/IMU/vision data.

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
import math
import threading
import time
from pathlib import Path

import numpy as np

from duav.bench.common import percentiles
from duav.fusion import FusionConfig, make_estimator
from duav.fusion.simdata import Scenario, occlusion_errors, tracking_mask
from duav.fusion.simdata import run as sim_run
from duav.sim.drone import GRAVITY_MPS2, DroneConfig
from duav.sim.imu import PROFILES, ImuConfig

TAUS = (1.0, 2.0, 3.0, 5.0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=90.0, help="s per scenario")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--long", type=float, default=600.0, help="s of the cost run")
    parser.add_argument("--profiles", default="mti-28,mti-630")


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


def run(args: argparse.Namespace) -> dict:
    dur = 14.0 if args.smoke else args.duration
    seeds = 1 if args.smoke else args.seeds
    long_s = 20.0 if args.smoke else args.long
    profiles = args.profiles.split(",")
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
                row = {"profile": profile, "scenario": scen, "estimator": est_name,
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
    # long run: cost flatness (gtsam, hover)
    sc = Scenario(drone=DroneConfig(motion="hover"), imu=ImuConfig(profile=profiles[0]),
                  duration_s=long_s, occlusions=[])
    f = make_estimator(FusionConfig(imu_profile=profiles[0]))
    rec = sim_run(f, sc, time_it=True)
    minute = np.minimum((rec.update_t_s // 60).astype(int), int(long_s // 60))
    per_min = [1e3 * float(np.median(rec.update_cost_s[minute == k]))
               for k in range(int(minute.max()) + 1)]
    detail["long_run"] = {"seconds": long_s, "kf_ms_median_per_minute": per_min,
                          "kf_ms": percentiles(1e3 * rec.update_cost_s),
                          "imu_us": {k: (v * 1e6 if k != "n" else v)
                                     for k, v in percentiles(rec.imu_cost_s).items()},
                          "track_rmse_mm": 1e3 * float(np.sqrt(np.mean(
                              np.sum(rec.err_p[rec.t_s > 3] ** 2, axis=1))))}
    detail["gil_stall_on_imu_us"] = _gil_stall(profiles[0], 3.0 if args.smoke else 20.0)
    png = Path(args.out) / "fusion-ymove-error.png"
    if plot_recs:
        _plot(plot_recs, plot_sc, png)
        detail["plot"] = str(png)
    return {"rows": rows, **detail}

