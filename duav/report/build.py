"""Assemble a run report (one recording) or a comparison (thesis table 4.1 / figure 4.4)."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from duav.report import analysis as an
from duav.report import plots
from duav.report.html import Page
from duav.report.load import ArmSeries, Run, load_run, positions
from duav.runtime.recording import export_csv

#: thesis table 4.1 (section 4.2.2), for reference beside our figures
THESIS_TABLE_4_1 = {
    "max_arm_speed_mps": {"without IMU": 0.4934, "with IMU": 0.2068},
    "max_rel_speed_mps": {"without IMU": 0.4711, "with IMU": 0.1175},
    "max_arm_acc_mps2": {"without IMU": 1.2334, "with IMU": 0.5170},
}
METRIC_NAMES = {
    "max_arm_speed_mps": "Maximum velocity [m/s]",
    "max_rel_speed_mps": "Maximum relative velocity [m/s]",
    "max_arm_acc_mps2": "Maximum acceleration [m/s²]",
}


@dataclass(frozen=True)
class Options:
    rate_hz: float = 100.0  # resampling rate before differentiation
    smooth_s: float = 0.05  # moving-average window before each differentiation
    vision_bin_s: float = 1.0
    csv: bool = True


def _arm_track(run: Run) -> ArmSeries | None:
    """The measured arm (ArmState) if recorded, else the simulator's truth (SimArm)."""
    for a in (run.arm, run.sim_arm):
        if a is not None and len(a.t) >= 3:
            return a
    return None


def build_report(recording: str | Path, out_dir: str | Path,
                 opts: Options | None = None) -> Path:
    """Write ``out_dir/index.html`` (+ PNGs, + ``csv/``); returns the index path."""
    o = opts or Options()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = load_run(recording)
    page = Page(f"duav run report: {run.path.name}")
    _summary(page, run)
    _estimates(page, run, out)
    _vision(page, run, out, o)
    _strategy(page, run, out)
    _arm(page, run, out, o)
    _fri(page, run, out)
    _latency(page, run)
    _memory(page, run, out)
    _catches(page, run)
    _events(page, run)
    if o.csv:
        page.h2("CSV export")
        files = export_csv(recording, out / "csv")
        page.note("one CSV per key (duav.runtime.recording.export_csv), for MATLAB or pandas")
        page.links([(k, str(p.relative_to(out))) for k, p in sorted(files.items())])
    return page.write(out / "index.html")


def _summary(page: Page, run: Run) -> None:
    page.p(f"recording {run.path} — {run.duration_s:.1f} s, {run.stats.messages} messages, "
           f"{len(run.key_types)} keys")
    if run.stats.truncated:
        page.note(f"the recording is truncated ({run.stats.error}); the report covers the "
                  "readable part", warn=True)
    rows = [(k, run.key_types.get(k, "?"), n, run.decode_errors.get(k, 0))
            for k, n in sorted(run.stats.per_key.items())]
    page.table(["key", "type", "messages", "undecodable"], rows, left_cols=2)


def _estimates(page: Page, run: Run, out: Path) -> None:
    page.h2("Estimate against truth")
    if not run.estimates:
        page.note("no Estimate messages in this recording: section left out")
        return
    truth = run.truth
    t_tr = np.asarray(truth.t) if truth is not None else None
    p_tr = positions(truth.g_T_m) if truth is not None else None
    if truth is None:
        page.note("no SimDrone truth in this recording: estimates shown without truth")
    for i, (key, e) in enumerate(sorted(run.estimates.items())):
        t = np.asarray(e.t)
        T = np.stack(e.g_T_m)
        p = T[:, :3, 3]
        sig = an.position_sigma_g(T, np.stack(e.cov))
        rel = np.asarray(e.reliable, dtype=bool)
        page.h3(f"{key} ({e.estimator}): {len(t)} estimates, {rel.mean():.0%} reliable")
        page.img(plots.estimate_vs_truth(out / f"estimate_{i}.png", f"{key} ({e.estimator})",
                                         t, p, sig, rel, t_tr, p_tr),
                 "estimate against truth per axis")
        if t_tr is not None and p_tr is not None:
            rows = []
            for name, mask in (("reliable", rel), ("all", None)):
                for ae in an.estimate_error(t, p, sig, t_tr, p_tr, mask):
                    rows.append((name, ae.axis, ae.n, ae.rms_m * 1e3, ae.p95_abs_m * 1e3,
                                 ae.max_abs_m * 1e3, ae.mean_m * 1e3, ae.within_2sigma))
            page.table(["samples", "axis", "n", "RMS [mm]", "p95 |e| [mm]", "max |e| [mm]",
                        "bias [mm]", "within 2σ"], rows, left_cols=2)
            page.note("within 2σ is about 0.95 when the covariance is consistent; position "
                      "variance in g is R·cov[3:,3:]·Rᵀ (right perturbation, (ω, v) order)")
            err = p - an.interp_rows(t, t_tr, p_tr)
            page.img(plots.estimate_error(out / f"estimate_error_{i}.png", t, err, sig),
                     "estimate error with 2 sigma band")


def _vision(page: Page, run: Run, out: Path, o: Options) -> None:
    page.h2("Vision")
    if not run.detections:
        page.note("no MarkerDetection messages in this recording: section left out")
        return
    for i, (key, d) in enumerate(sorted(run.detections.items())):
        vt = an.vision_timeline(np.asarray(d.t), np.asarray(d.ok), d.reason, o.vision_bin_s)
        page.h3(f"{key}: {len(d.t)} frames, success {vt.success_rate:.1%}")
        page.img(plots.vision(out / f"vision_{i}.png", vt, key), "vision outcomes over time")
        rows = [("ok", vt.total_ok)] + sorted(vt.total_fail.items(), key=lambda x: -x[1])
        page.table(["outcome", "frames"], rows)


def _strategy(page: Page, run: Run, out: Path) -> None:
    page.h2("Strategy timeline")
    s = run.strategy
    if s is None:
        page.note("no StrategyState messages in this recording: section left out")
        return
    segs = an.strategy_segments(np.asarray(s.t), s.strategy, s.reason, run.duration_s)
    page.img(plots.strategy(out / "strategy.png", segs), "strategy timeline")
    page.table(["from [s]", "to [s]", "strategy", "reason of the transition"],
               [(g.start_s, g.end_s, g.strategy, g.reason) for g in segs], left_cols=0)


def _arm(page: Page, run: Run, out: Path, o: Options) -> None:
    page.h2("Arm velocity and acceleration")
    a = _arm_track(run)
    if a is None:
        page.note("no ArmState or SimArm messages in this recording: section left out")
        return
    t, p = np.asarray(a.t), positions(a.g_T_h)
    k = an.kinematics(t, p, o.rate_hz, o.smooth_s)
    rel = None
    if run.truth is not None and len(run.truth.t) >= 2:
        rel = an.relative_kinematics(t, p, np.asarray(run.truth.t), positions(run.truth.g_T_m),
                                    o.rate_hz, o.smooth_s)
    m = an.motion_metrics(t, p, np.asarray(run.truth.t) if run.truth else None,
                         positions(run.truth.g_T_m) if run.truth else None,
                         o.rate_hz, o.smooth_s)
    src = "measured (ArmState)" if a.source == "ArmState" else "simulator truth (SimArm)"
    page.note(f"flange position g_T_h from {a.key}, {src}; resampled at {o.rate_hz:g} Hz, "
              f"{o.smooth_s * 1e3:g} ms moving average before each differentiation")
    page.img(plots.arm_motion(out / "arm_motion.png", k, rel, f"{a.key}"), "arm speed")
    page.table(["metric", "value", "at t [s]"], [
        (METRIC_NAMES["max_arm_speed_mps"], m.max_arm_speed_mps, m.t_max_arm_speed_s),
        (METRIC_NAMES["max_rel_speed_mps"], m.max_rel_speed_mps, m.t_max_rel_speed_s),
        (METRIC_NAMES["max_arm_acc_mps2"], m.max_arm_acc_mps2, m.t_max_arm_acc_s)])


def _fri(page: Page, run: Run, out: Path) -> None:
    page.h2("FRI")
    if run.arm is None and run.sim_arm is None:
        page.note("no ArmState or SimArm messages in this recording: section left out")
        return
    if run.arm is not None:
        a = run.arm
        states = list(dict.fromkeys(a.remote_state))
        q = np.asarray(a.quality)
        page.p(f"{a.key}: {len(a.t)} states; remote states seen {', '.join(states)}; "
               f"quality min {q.min()} / last {q[-1]}")
        if a.counters:
            page.table(["ArmState counter (last)", "value"], sorted(a.counters.items()))
        for i, (name, vals) in enumerate(sorted(a.reply_latency_us.items())):
            v = np.asarray(vals)
            s = an.summarize(v)
            page.table(["reply latency", "n", "p50 [us]", "p99 [us]", "max [us]"],
                       [(name, s.n, s.p50, s.p99, s.max)])
            page.img(plots.histogram(out / f"fri_latency_{i}.png", v,
                                     f"ArmState.reply_latency_us[{name}]", "us"),
                     "reply latency histogram")
        if not a.reply_latency_us:
            page.note("ArmState carries no reply_latency_us")
    if run.sim_arm is not None:
        sa = run.sim_arm
        if sa.counters:
            page.table(["SimArm counter (last)", "value"], sorted(sa.counters.items()))
        if sa.latency_hist_us:
            edges, counts, other = an.histogram_from_counts(sa.latency_hist_us)
            labels = [f"{e:g}" for e in edges[:len(edges) - len(other)]] + other
            page.img(plots.bar_counts(out / "krc_latency_hist.png", labels, counts,
                                      "SimArm.latency_hist_us (KRC side, last message)",
                                      "reply latency bin [us]"), "KRC reply latency histogram")
        else:
            page.note("SimArm carries no latency_hist_us")


def _latency(page: Page, run: Run) -> None:
    page.h2("Per-stage latency (message traces)")
    if not run.traces:
        page.note("no message carries a trace (stage -> ns): section left out")
        return
    for key, traces in sorted(run.traces.items()):
        lat = an.stage_latencies(traces)
        if not lat:
            continue
        rows = []
        for pair, v in lat.items():
            s = an.summarize(v)
            rows.append((pair, s.n, s.mean, s.p50, s.p95, s.max))
        page.h3(f"{key} ({len(traces)} traced messages)")
        page.table(["stages", "n", "mean [ms]", "p50 [ms]", "p95 [ms]", "max [ms]"], rows)


def _memory(page: Page, run: Run, out: Path) -> None:
    page.h2("Resident memory per node")
    if not run.health:
        page.note("no Health messages in this recording: section left out")
        return
    series = [(n, np.asarray(h.t), np.asarray(h.rss_mb)) for n, h in sorted(run.health.items())]
    page.img(plots.memory(out / "memory.png", series), "resident memory per node")
    rows = []
    for n, t, m in series:
        tr = an.memory_trend(n, t, m)
        rows.append((n, tr.n, tr.start_mb, tr.end_mb, tr.max_mb, tr.slope_mb_per_min))
    page.table(["node", "samples", "start [MB]", "end [MB]", "max [MB]", "trend [MB/min]"],
               rows)


def _catches(page: Page, run: Run) -> None:
    page.h2("Catch outcomes")
    rows: list[tuple[Any, ...]] = []
    if run.strategy is not None:
        for t, c in run.strategy.catches:
            rows.append((t, "StrategyState.catch", json.dumps(c, default=str)))
    for t, node, _lvl, text, data in run.events:
        if "catch" in text.lower() or "success" in data:
            rows.append((t, f"event from {node}", text + (f" {json.dumps(data, default=str)}"
                                                         if data else "")))
    if not rows:
        page.note("no catch attempt recorded (StrategyState.catch or catch events)")
        return
    page.table(["t [s]", "source", "outcome"], sorted(rows, key=lambda r: r[0]), left_cols=0)


def _events(page: Page, run: Run) -> None:
    page.h2("Events")
    if not run.events:
        page.note("no Event messages in this recording")
        return
    levels: dict[str, int] = {}
    for e in run.events:
        levels[e[2]] = levels.get(e[2], 0) + 1
    page.p(", ".join(f"{n} {lvl}" for lvl, n in sorted(levels.items())))
    shown = [e for e in run.events if e[2] != "info"][:200] or run.events[:50]
    page.table(["t [s]", "node", "level", "text"], [e[:4] for e in shown], left_cols=0)


# -- comparison (thesis experiment 4.2.2) ------------------------------------------------------

@dataclass(frozen=True)
class CompareRow:
    label: str
    recording: str
    max_arm_speed_mps: float
    max_rel_speed_mps: float
    max_arm_acc_mps2: float
    arm_source: str
    vision_success: float
    note: str


def _follow_start(run: Run) -> float | None:
    """Time the strategy first entered Stalk (following at the stalk distance), if it did."""
    if run.strategy is None:
        return None
    for t, st in zip(run.strategy.t, run.strategy.strategy, strict=False):
        if st == "stalk":
            return float(t) + 1.0  # one second to settle on the stalk pose
    return None


def _onset(run: Run) -> float:
    if run.truth is not None and len(run.truth.t) >= 5:
        t0 = an.motion_onset(np.asarray(run.truth.t), positions(run.truth.g_T_m))
        if t0 is not None:
            return t0
    return 0.0


def build_compare(recordings: list[str | Path], labels: list[str], out_dir: str | Path,
                  opts: Options | None = None, axis: int = 1) -> Path:
    """Thesis table 4.1 and figures 4.4/4.5 for several runs side by side."""
    if len(labels) != len(recordings):
        raise ValueError(f"{len(recordings)} recordings but {len(labels)} labels")
    o = opts or Options()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    page = Page("duav comparison: " + " vs ".join(labels))
    page.p("Thesis experiment 4.2.2 (movement in Y with occlusion): maxima of the arm's "
           "velocity, of the arm-marker relative velocity and of the arm's acceleration "
           "(table 4.1), and Y of the marker and the arm against time (figure 4.4).")
    rows: list[CompareRow] = []
    fig44: list[dict[str, object]] = []
    fig45: list[tuple[str, an.Kinematics, an.Kinematics | None, float]] = []
    for rec, label in zip(recordings, labels, strict=True):
        run = load_run(rec)
        a = _arm_track(run)
        notes = []
        if run.stats.truncated:
            notes.append("truncated recording")
        vis = math.nan
        fail_t = fail = None
        if run.detections:
            d = run.detections[sorted(run.detections)[0]]
            vt = an.vision_timeline(np.asarray(d.t), np.asarray(d.ok), d.reason, o.vision_bin_s)
            vis = vt.success_rate
            fail_t, fail = np.asarray(d.t), ~np.asarray(d.ok, dtype=bool)
        t0 = _onset(run)
        entry: dict[str, object] = {"label": label}
        if fail_t is not None:
            entry["fail_t"], entry["fail"] = fail_t - t0, fail
        if run.truth is not None:
            entry["marker"] = (np.asarray(run.truth.t) - t0, positions(run.truth.g_T_m))
        else:
            notes.append("no SimDrone truth: no relative velocity")
        if run.estimates:
            e = run.estimates[sorted(run.estimates)[0]]
            entry["estimate"] = (np.asarray(e.t) - t0, positions(e.g_T_m))
        if a is None:
            notes.append("no arm track")
            rows.append(CompareRow(label, str(rec), math.nan, math.nan, math.nan, "-", vis,
                                   "; ".join(notes)))
            fig44.append(entry)
            continue
        t, p = np.asarray(a.t), positions(a.g_T_h)
        entry["arm"] = (t - t0, p)
        fig44.append(entry)
        tm = np.asarray(run.truth.t) if run.truth is not None else None
        pm = positions(run.truth.g_T_m) if run.truth is not None else None
        # Table 4.1 is about following the moving marker: measure from the first entry into
        # Stalk on (the move to Spot and the approach before it are not the experiment).
        t_follow = _follow_start(run)
        if t_follow is not None:
            notes.append(f"maxima from Stalk at {t_follow:.1f} s")
            keep = t >= t_follow
            tw, pw = t[keep], p[keep]
            if tm is not None and pm is not None:
                km = tm >= t_follow
                tm, pm = tm[km], pm[km]
        else:
            tw, pw = t, p
        m = an.motion_metrics(tw, pw, tm, pm, o.rate_hz, o.smooth_s)
        k = an.kinematics(t, p, o.rate_hz, o.smooth_s)
        rel = (an.relative_kinematics(t, p, tm, pm, o.rate_hz, o.smooth_s)
               if tm is not None and pm is not None else None)
        fig45.append((label, k, rel, t0))
        rows.append(CompareRow(label, str(rec), m.max_arm_speed_mps, m.max_rel_speed_mps,
                               m.max_arm_acc_mps2, a.source, vis, "; ".join(notes)))
    page.h2("Table 4.1: maxima per run")
    ref_cols = list(next(iter(THESIS_TABLE_4_1.values())))
    table_rows = []
    for metric, name in METRIC_NAMES.items():
        table_rows.append([name] + [getattr(r, metric) for r in rows]
                          + [THESIS_TABLE_4_1[metric][c] for c in ref_cols])
    page.table(["", *labels, *(f"thesis, {c}" for c in ref_cols)], table_rows)
    page.note(f"arm = flange position (ArmState g_T_h, else SimArm truth); marker = SimDrone "
              f"truth; resampled at {o.rate_hz:g} Hz with a {o.smooth_s * 1e3:g} ms moving "
              "average before each differentiation. Thesis values: measured by hand-moved "
              "marker and OptiTrack, not the same motion.")
    page.table(["run", "recording", "arm source", "vision success", "notes"],
               [(r.label, r.recording, r.arm_source, r.vision_success, r.note) for r in rows],
               left_cols=3)
    page.h2(f"Figure 4.4: {'XYZ'[axis]} of marker and arm against time")
    page.img(plots.compare_y(out / "fig4_4.png", fig44, axis),
             "marker truth and arm position per run")
    page.note("time axis aligned to the marker's motion onset (speed > 0.05 m/s); grey: "
              "frames without a marker detection")
    if fig45:
        page.h2("Figure 4.5: arm and relative speed")
        page.img(plots.compare_speed(out / "fig4_5.png", fig45), "arm and relative speed")
    with open(out / "table4_1.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(asdict(rows[0])))
        w.writeheader()
        for r in rows:
            w.writerow(asdict(r))
    (out / "table4_1.json").write_text(json.dumps(
        [{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
          for k, v in asdict(r).items()} for r in rows], indent=1))
    return page.write(out / "index.html")
