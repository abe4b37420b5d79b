"""docking: catch success and time to catch over seeded gusting hovers, plus the latency and
memory budget of the real graph.

Two parts, each beside its baseline in the same run:

* **catch** (in-process mission on a simulated clock, :mod:`duav.sim.mission`): ``--runs``
  seeded missions with a hovering, gusting drone; ours (the catch aims at the *predicted*
  pose, re-seeded from fresh estimates) beside the thesis's rule (save the last reliable pose
  and approach it).  Success = the grabber within 1 cm of the marker **against truth**;
  ``time_to_catch_s`` from the mission start (the drone arrives after ~9 s), ``catch_s`` from
  entering Catch to the grab, ``attempts_mean`` catch attempts per mission (a failed one is
  retreated from and retried).
* **conditions** (issue 11, in-process, ``--cond-runs`` seeds each from ``--cond-seed0`` on,
  disjoint from the seeds used while developing): a drone that keeps moving (random motion 8
  cm RMS at 0.3 Hz, gusts 4 cm RMS, the thesis Y move started in Prey with a slow yaw),
  cameras 50 ms and 400 ms late with +-30 ms jitter, a 2 s occlusion during the Y move in
  Prey (the thesis experiment 4.2.2: 20 cm from A to B and back, once, then a hover). Ours
  beside a baseline = the same code with the issue-11 features switched off by config (fixed
  vision-age limits, grab on the mean error, no re-acquisition, old fusion reliability; the
  Prey edge-following cannot be switched off).  Per condition: catches against truth, time
  to catch, attempts, grabs, grabs where the strategy's verdict disagrees with truth (each
  listed), losses re-acquired within 3 s, reliable estimates more than 1 cm off truth.
* **graph** (``--graph-runs`` runs of ``graph.yaml`` through the launcher, real processes on
  Zenoh): per-stage latency from the messages' traces (exposure → image → detection →
  estimate → setpoint → FRI command; the goal is image arrival → setpoint < 15 ms p99),
  the resident memory of every node (whole graph < 2 GB, no node growing), catch outcome
  against the recorded truth, and FRI misses.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from duav.bench.common import percentiles
from duav.fusion import FusionConfig
from duav.sim.drone import DroneConfig
from duav.sim.mission import MissionConfig, run_mission
from duav.strategy import StrategyConfig, catch_error

REPO = Path(__file__).resolve().parents[2]
#: node fields a ``--variant`` may change: the scheduling of the graph's processes, and any
#: ``params.FIELD`` (validated against the node's config when the launcher loads it)
_SCHEDULING = ("realtime.policy", "realtime.priority", "cpu", "nice")
_PARAMS = "params."
VARIANT_FIELDS = (*_SCHEDULING, f"{_PARAMS}FIELD")  # as the help and the errors list them


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=int, default=20, help="seeded in-process missions per variant")
    p.add_argument("--seed0", type=int, default=201,
                   help="first seed of the catch part and the graph runs (development used "
                        "seeds < 10; the record declares the seeds)")
    p.add_argument("--gust-m", type=float, default=0.01, help="gust RMS per horizontal axis")
    p.add_argument("--graph-runs", type=int, default=2, help="runs of graph.yaml (0: none)")
    p.add_argument("--graph-duration", type=float, default=40.0, help="seconds per graph run")
    p.add_argument("--graph", default=str(REPO / "graph.yaml"))
    p.add_argument("--variant", action="append", default=[], metavar="LABEL:NODE.FIELD=V,..",
                   help="graph part: also run the graph with these node fields changed "
                        f"(fields: {', '.join(VARIANT_FIELDS)}), e.g. 'rm:fusion.realtime."
                        "priority=23' or 'late:fusion.params.estimate_on_keyframe=false'; "
                        "the variants interleave, one run each per round in a "
                        "balanced order (each variant in each position once per block of rounds; "
                        "repeatable; the unchanged graph is 'graph')")
    p.add_argument("--order-seed", type=int, default=0, help="graph part: seed of the orders")
    p.add_argument("--cond-runs", type=int, default=10, help="seeds per condition (0: none)")
    p.add_argument("--cond-baseline-runs", type=int, default=5,
                   help="seeds per condition for the baseline")
    p.add_argument("--cond-seed0", type=int, default=101,
                   help="first seed (development used seeds < 10)")
    p.add_argument("--conditions", default=",".join(CONDITIONS),
                   help="comma-separated subset of " + ", ".join(CONDITIONS))
    p.add_argument("--skip-catch", action="store_true", help="skip the gusting-hover part")
    p.add_argument("--jobs", type=int, default=1, help="missions in parallel")


def _hover(seed: int, gust_m: float) -> DroneConfig:
    # The default approach, then a gusting hover at the docking point.
    return DroneConfig(motion="waypoints", seed=seed,
                       waypoints=[(0, 1.30, 0.12, 0.52), (4, 1.30, 0.12, 0.52),
                                  (9, 0.76, 0.0, 0.45)],
                       gust_amplitude_m=gust_m, gust_bandwidth_hz=0.5)


_APPROACH = [(0, 1.30, 0.12, 0.52), (4, 1.30, 0.12, 0.52), (9, 0.76, 0.0, 0.45)]

#: issue 11 conditions: MissionConfig keyword updates (the drone is built per seed)
CONDITIONS: dict[str, dict[str, Any]] = {
    "hover_gust_4mm": {"drone": {"gust_amplitude_m": 0.004}},
    "random_8cm_0.3Hz": {"drone": {"gust_amplitude_m": 0.0, "overlay": ("random",),
                                   "overlay_start_s": 0.0, "random_amplitude_m": 0.08,
                                   "random_bandwidth_hz": 0.3}},
    "gust_4cm": {"drone": {"gust_amplitude_m": 0.04}},
    "y_move_in_prey_yaw": {"drone": {"gust_amplitude_m": 0.004, "overlay": ("y_move",),
                                     "overlay_start_s": None, "y_move_hold_s": 1.0,
                                     "yaw_amplitude_rad": 0.15, "yaw_period_s": 8.0},
                           "overlay_on_prey": True},
    "delay_50ms_jitter_30ms": {"drone": {"gust_amplitude_m": 0.004},
                               "camera_delay_s": 0.05, "camera_jitter_s": 0.03},
    "delay_400ms_jitter_30ms": {"drone": {"gust_amplitude_m": 0.004},
                                "camera_delay_s": 0.40, "camera_jitter_s": 0.03},
    "occluded_2s_during_y_move": {"drone": {"gust_amplitude_m": 0.004, "overlay": ("y_move",),
                                            "overlay_start_s": None, "y_move_hold_s": 0.5,
                                            "y_move_distance_m": 0.2,
                                            "y_move_count": 2},
                                  "overlay_on_prey": True, "occlusions_s": [(6.5, 8.5)]},
}

#: the issue-11 features switched off by config (what main did before them)
BASELINE_STRATEGY = {"vision_delay_adaptive": False, "grab_sigma_k": 0.0,
                     "grab_tol_rad": 0.15, "reacquire": False, "lost_timeout_s": 1.0,
                     "catch_outside_s": 0.0, "catch_max_marker_speed_mps": 0.15}
BASELINE_FUSION = {"reliable_k": 0.0, "reinit_confirm_s": 0.0, "init_imu_chi2": 1e12,
                   "tracking_age_s": 0.3}


def condition_config(name: str, seed: int, baseline: bool) -> MissionConfig:
    c = CONDITIONS[name]
    drone = DroneConfig(motion="waypoints", seed=seed, waypoints=_APPROACH,
                        gust_bandwidth_hz=0.5, **c["drone"])
    st = {"d_stalk_m": 0.40, "d_prey_m": 0.25, "spot_position_m": (0.28, 0.0, 0.50)}
    fu: dict[str, Any] = {"vision_cov_convention": "marker"}
    if baseline:
        st.update(BASELINE_STRATEGY)
        fu.update(BASELINE_FUSION)
    extra = {k: v for k, v in c.items() if k != "drone"}
    return MissionConfig(seed=seed, duration_s=30.0, drone=drone,
                         strategy=StrategyConfig(**st), fusion=FusionConfig(**fu), **extra)


def _one_condition(job: tuple[str, int, bool]) -> dict[str, Any]:
    name, seed, baseline = job
    t0 = time.perf_counter()
    r = run_mission(condition_config(name, seed, baseline))
    out = r.summary()
    out.update(condition=name, seed=seed, baseline=baseline, wall_s=time.perf_counter() - t0,
               disagreement_list=r.disagreements,
               reliable_over_1cm=int(np.sum(np.asarray(r.tracking_err_mm) > 10.0)),
               reliable_samples=len(r.tracking_err_mm), strategy_counters=r.strategy_counters)
    return out


def _cond_row(name: str, label: str, res: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(res)
    ok = [r for r in res if r["success"]]
    grabs = sum(r["grabs"] for r in res)
    dis = sum(r["disagreements"] for r in res)
    losses = [x for r in res for x in r["losses"]]
    re3 = [x for x in losses if x["reacquired"] and x["lost_for_s"] < 3.0]
    rel = sum(r["reliable_samples"] for r in res)
    return {
        "part": "conditions", "condition": name, "variant": label, "runs": n,
        "success_%": 100.0 * len(ok) / n if n else math.nan,
        "time_to_catch_s_p50": float(np.median([r["time_to_catch_s"] for r in ok]))
        if ok else math.nan,
        "attempts_mean": float(np.mean([len(r["catches"]) for r in res])) if n else math.nan,
        "grabs": grabs, "disagree": dis,
        "agree_%": 100.0 * (grabs - dis) / grabs if grabs else math.nan,
        "aborted": sum(1 for r in res for c in r["catches"] if not c["grabbed"]),
        "losses": len(losses),
        "reacq_3s_%": 100.0 * len(re3) / len(losses) if losses else math.nan,
        "reliable_>1cm_%": 100.0 * sum(r["reliable_over_1cm"] for r in res) / rel
        if rel else math.nan,
    }


def conditions_part(args: argparse.Namespace) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    names = [c for c in args.conditions.split(",") if c]
    for c in names:
        if c not in CONDITIONS:
            raise SystemExit(f"--conditions: unknown {c!r}; have {', '.join(CONDITIONS)}")
    n_ours = 1 if args.smoke else args.cond_runs
    n_base = (1 if args.smoke else args.cond_baseline_runs) if n_ours else 0
    s0 = args.cond_seed0
    # interleaved: every seed of every condition, ours and the baseline side by side
    jobs = [(c, s0 + k, b) for k in range(max(n_ours, n_base)) for c in names
            for b in (False, True) if k < (n_base if b else n_ours)]
    load0 = os.getloadavg()
    results: list[dict[str, Any]] = []

    def note(r: dict[str, Any]) -> None:
        results.append(r)
        print(f"  {r['condition']} seed {r['seed']} "
              f"{'baseline' if r['baseline'] else 'ours'}: success {r['success']} grabs "
              f"{r['grabs']} disagree {r['disagreements']} losses {len(r['losses'])}",
              file=sys.stderr, flush=True)

    for r in _pool_map(_one_condition, jobs, args.jobs):
        note(r)
    rows = []
    for c in names:
        for b, label in ((False, "ours"), (True, "baseline (issue-11 features off)")):
            res = [r for r in results if r["condition"] == c and r["baseline"] is b]
            if res:
                rows.append(_cond_row(c, label, res))
    disagreements = [{"condition": r["condition"], "seed": r["seed"],
                      "variant": "baseline" if r["baseline"] else "ours", **d}
                     for r in results for d in r["disagreement_list"]]
    detail = {"seeds": {"first": s0, "ours": n_ours, "baseline": n_base},
              "loadavg_start": load0, "loadavg_end": os.getloadavg(),
              "disagreements": disagreements, "runs": results}
    return rows, detail


def _one_catch(job: tuple[str, int, float, bool]) -> dict[str, Any]:
    aim, seed, gust_m, smoke = job
    cfg = MissionConfig(seed=seed, duration_s=12.0 if smoke else 30.0,
                        drone=_hover(seed, gust_m),
                        strategy=StrategyConfig(d_stalk_m=0.40, d_prey_m=0.25,
                                                spot_position_m=(0.28, 0.0, 0.50),
                                                catch_aim=aim))
    out = run_mission(cfg).summary()
    out.update(aim=aim, seed=seed)
    return out


def _pool_map(fn: Any, jobs: list[Any], n_jobs: int) -> Any:
    """``fn`` over ``jobs`` in order, on ``n_jobs`` spawned processes (1: in this one)."""
    if n_jobs > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(n_jobs) as pool:
            yield from pool.imap(fn, jobs, chunksize=1)
    else:
        for j in jobs:
            yield fn(j)


def catch_part(args: argparse.Namespace) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    variants = {"ours (predicted, tracked)": "tracked", "thesis (saved pose)": "saved"}
    rows, detail = [], {}
    n = 1 if args.smoke else args.runs
    seeds = list(range(args.seed0, args.seed0 + n))
    # interleaved: each seed for both variants side by side
    jobs = [(aim, seed, args.gust_m, args.smoke) for seed in seeds for aim in variants.values()]
    t0 = time.perf_counter()
    by_aim: dict[str, list[dict[str, Any]]] = {aim: [] for aim in variants.values()}
    for r in _pool_map(_one_catch, jobs, args.jobs):
        by_aim[r["aim"]].append(r)
        print(f"  {r['aim']} seed {r['seed']}: success {r['success']} "
              f"t {r['time_to_catch_s']:.1f} s", file=sys.stderr, flush=True)
    detail["seeds"] = seeds
    for label, aim in variants.items():
        results = by_aim[aim]
        ok = [r for r in results if r["success"]]
        # the grab each successful mission ended with (the operator stops after a grab it
        # believes in; earlier attempts of the same mission failed and were retried)
        good = [next(c for c in r["catches"] if c["success"] and c["truth_ok"])
                for r in ok]
        errs = [c["truth_pos_err_m"] * 1e3 for r in results for c in r["catches"]
                if c["success"]]
        rows.append({
            "part": "catch", "variant": label, "runs": n,
            "success_%": 100.0 * len(ok) / n,
            "time_to_catch_s_p50": float(np.median([r["time_to_catch_s"] for r in ok]))
            if ok else float("nan"),
            "catch_s_p50": float(np.median([c["duration_s"] for c in good]))
            if good else float("nan"),
            "attempts_mean": float(np.mean([len(r["catches"]) for r in results])),
            # truth error of every grab the operator declared (successful missions or not)
            "grab_err_mm_p50": float(np.median(errs)) if errs else float("nan"),
            "grab_err_mm_max": float(np.max(errs)) if errs else float("nan"),
            "wall_s": time.perf_counter() - t0,
        })
        detail[label] = results
    return rows, detail


def _nearest(ts: np.ndarray, t: float) -> int:
    i = int(np.searchsorted(ts, t))
    return min(max(i, 0), len(ts) - 1)


def analyse_graph_run(path: Path) -> dict[str, Any]:
    from duav.report.analysis import memory_trend, stage_latencies
    from duav.report.load import load_run

    run = load_run(path)
    out: dict[str, Any] = {"recording": str(path), "duration_s": run.duration_s}
    lat = stage_latencies(run.traces.get(next((k for k in run.traces if
                                               k.endswith("arm/setpoint")), ""), []))
    # Every consecutive stage pair on the setpoints' traces (exposure -> image -> image_rx ->
    # detection -> fusion_rx -> estimate -> estimate_rx -> setpoint).
    out["stages_ms"] = {k: percentiles(v, (50, 99)) for k, v in lat.items()}
    samples: dict[str, list[float]] = {k: [float(x) for x in v] for k, v in lat.items()}
    # Image arrival -> the setpoint that uses it: sum along each setpoint's trace.
    sp_key = next((k for k in run.traces if k.endswith("arm/setpoint")), None)
    if sp_key:
        # A setpoint reuses the latest estimate; count each image once (its first setpoint,
        # the earliest: setpoints may arrive out of order in the recording).
        firsts: dict[int, float] = {}
        for tr in run.traces[sp_key]:
            if "image_rx" in tr and "setpoint" in tr:
                d_ms = (tr["setpoint"] - tr["image_rx"]) / 1e6
                firsts[tr["image_rx"]] = min(d_ms, firsts.get(tr["image_rx"], d_ms))
        samples["image_rx -> setpoint"] = list(firsts.values())
        out["image_rx -> setpoint"] = percentiles(samples["image_rx -> setpoint"], (50, 99))
    out["_samples"] = samples  # for pooling over a variant's runs (not kept in the record)
    fus = run.health.get("fusion")
    cost = fus.last_extra.get("cost", {}) if fus is not None else {}
    # the graph's fusion node's own keyframe update p99 over its last minute (its health)
    out["fusion_keyframe_ms_p99"] = float(cost.get("update_ms_p99", np.nan))
    mem = {}
    for node, h in run.health.items():
        m = memory_trend(node, np.asarray(h.t), np.asarray(h.rss_mb))
        mem[node] = {"max_mb": m.max_mb, "slope_mb_per_min": m.slope_mb_per_min}
        if h.anon_mb and min(h.anon_mb) > 0:
            a = memory_trend(node, np.asarray(h.t), np.asarray(h.anon_mb))
            mem[node].update(anon_max_mb=a.max_mb, anon_slope_mb_per_min=a.slope_mb_per_min)
    out["memory"] = mem
    out["rss_total_max_mb"] = float(sum(v["max_mb"] for v in mem.values()
                                        if np.isfinite(v["max_mb"])))
    if run.strategy is not None:
        out["strategies"] = list(dict.fromkeys(run.strategy.strategy))
    # Each catch against truth: flange truth vs marker truth at the grab time.
    catches = []
    seen: set[int] = set()
    for _t, c in (run.strategy.catches if run.strategy is not None else []):
        ts = c.get("stamp_ns")
        if ts is None or ts in seen:
            continue
        seen.add(ts)
        c = dict(c)
        if run.truth is not None and run.sim_arm is not None:
            t = run.sec(ts)
            g_T_m = run.truth.g_T_m[_nearest(np.asarray(run.truth.t), t)]
            g_T_h = run.sim_arm.g_T_h[_nearest(np.asarray(run.sim_arm.t), t)]
            pe, ae = catch_error(g_T_h, g_T_m)
            c["truth_pos_err_m"], c["truth_ang_err_rad"] = float(pe), float(ae)
        catches.append(c)
    out["catches"] = catches
    out["caught"] = any(c.get("success") and c.get("truth_pos_err_m", 1.0) <= 0.01
                        for c in catches)
    if run.arm is not None:
        out["fri_counters"] = run.arm.counters
    out.update(recording_losses(path))
    return out


def recording_losses(path: Path) -> dict[str, int]:
    """What the recording of a graph run lost, from the publishers' ``seq`` numbers:
    ``frames_recorded``, ``frames_lost`` (camera frames: bulk, dropped first) and
    ``small_lost`` (every other key together: none may go missing)."""
    from duav.runtime.recording import iter_recording, seq_losses

    lost = seq_losses(path)
    img = [k for k in lost if k.endswith("camera/image")]
    return {"frames_recorded": sum(1 for _ in iter_recording(path, img)) if img else 0,
            "frames_lost": int(sum(lost[k] for k in img)),
            "small_lost": int(sum(n for k, n in lost.items() if k not in img))}


class VariantError(ValueError):
    """A ``--variant`` that names no node or field the bench may change, or a bad value."""


def parse_variant(text: str, node_ids: list[str]) -> tuple[str, dict[str, dict[str, Any]]]:
    """``LABEL:NODE.FIELD=VALUE,...`` -> (label, {node: {field: value}}); values are YAML.

    Raises
    ------
    VariantError
        naming the flag, the node or field, the bad value and what is allowed.
    """
    import yaml

    label, sep, body = text.partition(":")
    if not sep or not label.strip() or label.strip() == "graph":
        raise VariantError(f"--variant {text!r}: expected LABEL:NODE.FIELD=VALUE,... with a "
                           "label other than 'graph' (the unchanged graph)")
    out: dict[str, dict[str, Any]] = {}
    for item in filter(None, (x.strip() for x in body.split(","))):
        key, eq, value = item.partition("=")
        node, dot, fld = key.partition(".")
        if not eq or not dot:
            raise VariantError(f"--variant {text!r}: {item!r} is not NODE.FIELD=VALUE")
        if node not in node_ids:
            raise VariantError(f"--variant {text!r}: unknown node {node!r}; nodes are "
                               f"{', '.join(node_ids)}")
        if fld not in _SCHEDULING and not (fld.startswith(_PARAMS) and fld != _PARAMS):
            raise VariantError(f"--variant {text!r}: field {fld!r} of {node!r} cannot be "
                               f"changed; allowed: {', '.join(VARIANT_FIELDS)}")
        out.setdefault(node, {})[fld] = yaml.safe_load(value)
    return label.strip(), out


def variant_graph(base: Path, changes: dict[str, dict[str, Any]], out: Path) -> None:
    """Write ``base`` with the node fields of ``changes`` set to ``out`` (validated by the
    launcher when it loads it: a bad priority fails there, naming the node)."""
    import yaml

    doc = yaml.safe_load(base.read_text())
    for node in doc["nodes"]:
        for fld, value in changes.get(node["id"], {}).items():
            *heads, last = fld.split(".")
            where = node
            for head in heads:
                where = where.setdefault(head, {})
            where[last] = value
    out.write_text(yaml.safe_dump(doc, sort_keys=False))


def _graph_run(args: argparse.Namespace, graph: Path, i: int, seed: int) -> dict[str, Any]:
    """One run of ``graph`` through the launcher, recorded and analysed."""
    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / f"docking-{i}.mcap"
        dur = 25.0 if args.smoke else args.graph_duration
        cmd = [sys.executable, str(REPO / "launcher.py"), str(graph), "--duration",
               str(dur), "--record", str(rec), "--status-period", "5", "--quiet",
               "--set", f"drone_sim.drone.seed={seed}",
               "--set", f"drone_sim.imu.seed={seed}"]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True,
                           timeout=dur + 120)
        r = analyse_graph_run(rec) if rec.exists() else {"error": "no recording"}
        r["launcher_exit"] = p.returncode
        r["launcher_tail"] = p.stderr.splitlines()[-15:]
        r["wall_s"] = time.perf_counter() - t0
        r["seed"] = seed
        r["loadavg_1m"] = os.getloadavg()[0]
    return r


def _variant_summary(label: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Pooled percentiles over a variant's runs and the spread of the per-run p99s."""
    def pooled(key: str) -> dict[str, float]:
        return percentiles([x for r in runs for x in r.get("_samples", {}).get(key, [])],
                           (50, 99))

    def per_run(key: str, q: str = "p99") -> list[float]:
        return [float(r.get("stages_ms", {}).get(key, {}).get(q, np.nan))
                if key != "image_rx -> setpoint" else
                float(r.get(key, {}).get(q, np.nan)) for r in runs]

    row: dict[str, Any] = {"part": "graph", "variant": f"{label} (all runs)", "runs": len(runs),
                           "success_%": 100.0 * float(np.mean([bool(r.get("caught"))
                                                               for r in runs]))}
    for key, col in (("image_rx -> setpoint", "image_to_setpoint"),
                     ("image_rx -> detection", "vision"), ("fusion_rx -> estimate", "fusion")):
        pl, pr = pooled(key), [x for x in per_run(key) if np.isfinite(x)]
        row[f"{col}_ms_p50"] = pl.get("p50", np.nan)
        row[f"{col}_ms_p99"] = pl.get("p99", np.nan)
        row[f"{col}_ms_p99_runs"] = f"{min(pr):.3g}-{max(pr):.3g}" if pr else ""
    rec = [r for r in runs if "frames_lost" in r]
    if rec:  # the recording's losses, per run (lost/recorded camera frames) and together
        row["frames_lost_runs"] = " ".join(f"{r['frames_lost']}/{r['frames_recorded']}"
                                           for r in rec)
        row["frames_lost_%"] = 100.0 * sum(r["frames_lost"] for r in rec) / max(1, sum(
            r["frames_lost"] + r["frames_recorded"] for r in rec))
        row["small_lost"] = int(sum(r["small_lost"] for r in rec))
    kf = [r.get("fusion_keyframe_ms_p99", np.nan) for r in runs]
    row["fusion_keyframe_ms_p99_runs"] = ("/".join(f"{x:.2f}" for x in kf)
                                          if any(np.isfinite(kf)) else "")
    row["rss_total_mb"] = float(np.nanmax([r.get("rss_total_max_mb", np.nan) for r in runs]))
    return row


def round_orders(k: int, n: int, rng: np.random.Generator) -> list[list[int]]:
    """The run order of ``k`` variants in each of ``n`` rounds, balanced: every variant takes
    every position once in each block of ``k`` rounds (the rotations of one drawn order, in
    an order drawn per block), so no variant always runs first (a warm machine, a cache, the
    load of the previous run favour a position) -- a draw per round can repeat one order."""
    if k <= 1:
        return [list(range(k)) for _ in range(n)]
    base = [int(x) for x in rng.permutation(k)]
    out: list[list[int]] = []
    while len(out) < n:
        for r in rng.permutation(k):
            out.append(base[int(r):] + base[:int(r)])
    return out[:n]


def graph_part(args: argparse.Namespace) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """``--graph-runs`` rounds; with ``--variant``s, each round runs every variant once (the
    same drone seed) in a balanced order (:func:`round_orders`)."""
    from duav.runtime.graph import load_graph

    n = min(1, args.graph_runs) if args.smoke else args.graph_runs
    base = Path(args.graph)
    ids = [nd.id for nd in load_graph(str(base)).nodes]
    variants = [("graph", {})] + [parse_variant(v, ids) for v in args.variant]
    if len({lb for lb, _ in variants}) != len(variants):
        raise VariantError(f"--variant: labels repeat: {[lb for lb, _ in variants]}")
    rng = np.random.default_rng(args.order_seed)
    files: dict[str, Path] = {}
    rows, detail = [], []
    by_variant: dict[str, list[dict[str, Any]]] = {lb: [] for lb, _ in variants}
    try:
        for label, changes in variants[1:]:
            # beside the graph: paths in it resolve as they do for the graph itself
            fd, name = tempfile.mkstemp(prefix=f".{base.stem}-{label}-", suffix=".yaml",
                                        dir=base.parent)
            os.close(fd)
            files[label] = Path(name)
            variant_graph(base, changes, files[label])
        for i, idx in enumerate(round_orders(len(variants), n, rng)):
            order = [variants[k] for k in idx]
            for pos, (label, changes) in enumerate(order):
                r = _graph_run(args, files.get(label, base), i, args.seed0 + i)
                r.update(round=i, position=pos, variant=label, changes=changes)
                detail.append(r)
                by_variant[label].append(r)
                lat = r.get("image_rx -> setpoint", {})
                rows.append({"part": "graph", "variant": f"{label} run {i + 1}", "runs": 1,
                             "success_%": 100.0 if r.get("caught") else 0.0,
                             "image_to_setpoint_ms_p50": lat.get("p50", float("nan")),
                             "image_to_setpoint_ms_p99": lat.get("p99", float("nan")),
                             "rss_total_mb": r.get("rss_total_max_mb", float("nan")),
                             "frames_lost": r.get("frames_lost", -1),
                             "small_lost": r.get("small_lost", -1),
                             "krc_misses": r.get("fri_counters", {}).get("krc_miss_counter",
                                                                         -1),
                             "exit": r["launcher_exit"]})
    finally:
        for f in files.values():
            f.unlink(missing_ok=True)
    if len(variants) > 1 or n > 1:
        rows += [_variant_summary(lb, rs) for lb, rs in by_variant.items() if rs]
    for r in detail:
        r.pop("_samples", None)  # pooled above; the record keeps the per-run percentiles
    return rows, detail


def run(args: argparse.Namespace) -> dict[str, Any]:
    rows, catch_detail = catch_part(args) if not args.skip_catch else ([], {})
    cond_rows, cond_detail = conditions_part(args) if args.cond_runs else ([], {})
    graph_rows, graph_detail = graph_part(args) if args.graph_runs else ([], [])
    return {"rows": rows + cond_rows + graph_rows, "catch": catch_detail,
            "conditions": cond_detail, "graph": graph_detail}
