"""python -m duav.report on synthetic MCAP recordings with known content."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from duav.geometry import R_from_rpy, make_T
from duav.report import Options, build_compare, build_report
from duav.report.load import load_run
from duav.runtime.recording import McapRecorder
from schemas import (
    ArmState,
    Estimate,
    Event,
    Health,
    MarkerDetection,
    SimArm,
    SimDrone,
    StrategyState,
    encode,
)
from tests.conftest import REPO
from tests.unit.test_report_analysis import trapezoid

T0 = 1_700_000_000_000_000_000
S = 1_000_000_000
MS = 1_000_000
R_M = R_from_rpy(0.0, 0.0, math.pi / 2)  # marker yawed 90 deg: sigma_x(m) shows on g's y
COV = np.diag([1e-4, 1e-4, 1e-4, 0.002**2, 0.010**2, 0.003**2])  # sigma_g = (10, 2, 3) mm
EST_OFFSET = np.array([0.002, -0.005, 0.0])


def marker_y(t: float) -> float:
    return -0.1 * min(max(t - 1.5, 0.0), 2.0)


def make_run(path: Path, arm_acc: float = 0.4, duration_s: float = 6.0, prefix: str = "duav",
             keys: tuple[str, ...] = ("truth", "est", "vision", "strategy", "arm", "simarm",
                                      "health", "events")) -> Path:
    """A recording with known motion: see the assertions for the expected numbers."""
    msgs: list[tuple[int, str, object]] = []

    def add(t_s: float, key: str, m: object) -> None:
        msgs.append((T0 + int(round(t_s * S)), f"{prefix}/{key}", m))

    for i in range(int(duration_s * 100)):  # truth and estimates at 100 / 50 Hz
        t = i / 100
        ns = T0 + i * 10 * MS
        g_T_m = make_T(R_M, np.array([0.8, marker_y(t), 0.4]))
        if "truth" in keys:
            add(t, "sim/drone", SimDrone(stamp_ns=ns, g_T_m=g_T_m, g_T_i=g_T_m, v_g=np.zeros(3),
                                         a_g=np.zeros(3), omega_i=np.zeros(3),
                                         occluded=2.0 <= t < 2.5))
        if "est" in keys and i % 2 == 0:
            g_T_e = g_T_m.copy()
            g_T_e[:3, 3] += EST_OFFSET
            add(t, "fusion/estimate", Estimate(
                stamp_ns=ns, estimator="gtsam", g_T_m=g_T_e, v_g=np.zeros(3), cov=COV,
                reliable=not (2.0 <= t < 2.5), vision_age_s=0.15,
                trace={"exposure": ns - 150 * MS, "image": ns - 140 * MS,
                       "detection": ns - 120 * MS, "estimate": ns}))
    for i in range(int(duration_s * 10)):  # vision at 10 Hz: 5 occluded, 2 blurred
        occl, blur = 20 <= i < 25, i in (40, 41)
        if "vision" in keys:
            add(i / 10, "vision/marker", MarkerDetection(
                stamp_ns=T0 + i * 100 * MS, ok=not (occl or blur),
                reason="occluded" if occl else "blur" if blur else ""))
        if "simarm" in keys and i % 2 == 0:
            add(i / 10, "sim/arm", SimArm(
                stamp_ns=T0 + i * 100 * MS, g_T_h=np.eye(4), joints=np.zeros(7), power=127,
                fri_state=2, quality=3, counters={"replies": 10 * i},
                latency_hist_us={"0": 10, "50": 100 + i, "100": 5, "overflow": 1}))
    for i in range(int(duration_s * 2)):  # strategy at 2 Hz
        t = i / 2
        name = "watch" if t < 1.5 else "stalk" if t < 5.0 else "catch"
        prev = {"watch": "", "stalk": "watch", "catch": "stalk"}[name]
        why = {"watch": "", "stalk": "estimate reliable", "catch": "operator request"}[name]
        catch = {"success": True, "reason": "grabbed", "pos_err_m": 0.004} if t >= 5.5 else None
        if "strategy" in keys:
            add(t, "strategy/state", StrategyState(stamp_ns=T0 + i * S // 2, strategy=name,
                                                   previous=prev, reason=why, catch=catch))
    tt = np.arange(0, duration_s, 0.005)  # the arm at 200 Hz: the trapezoid profile in y
    ya = trapezoid(tt, arm_acc)
    for i, (t, y) in enumerate(zip(tt, ya, strict=True)):
        if "arm" in keys:
            add(float(t), "arm/state", ArmState(
                stamp_ns=T0 + i * 5 * MS, g_T_h=make_T(np.eye(3), np.array([0.6, y, 0.4])),
                g_T_h_cmd=np.eye(4), joints=np.zeros(7), fri_state=2, quality=3,
                remote_state="CMD", counters={"missed": 3},
                reply_latency_us={"last": 40.0 + (i % 7)}))
    for i in range(int(duration_s)):  # health at 1 Hz: b grows 1 MB/s
        for node, rss in (("a", 50.0), ("b", 80.0 + i)):
            if "health" in keys:
                add(i, f"health/{node}", Health(stamp_ns=T0 + i * S, node=node, pid=1,
                                                uptime_s=i, rss_mb=rss))
    if "events" in keys:
        add(5.6, "events/strategy", Event(stamp_ns=T0 + 5600 * MS, node="strategy",
                                          level="warning", text="late setpoint"))
    msgs.sort(key=lambda x: x[0])
    rec = McapRecorder(path)
    for ns, key, m in msgs:
        rec.write(key, encode(m), ns, ns)  # type: ignore[arg-type]
    rec.write(f"{prefix}/junk", b"not a message", msgs[-1][0], msgs[-1][0])
    rec.close()
    return path


@pytest.fixture(scope="module")
def full_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_run(tmp_path_factory.mktemp("rep") / "run.mcap")


def test_load_reads_every_type(full_run: Path) -> None:
    run = load_run(full_run)
    assert run.duration_s == pytest.approx(5.995, abs=1e-6)
    e = run.estimates["duav/fusion/estimate"]
    assert len(e.t) == 300 and e.estimator == "gtsam" and e.t[0] == 0.0
    assert run.truth is not None and len(run.truth.t) == 600
    assert run.arm is not None and run.arm.source == "ArmState" and len(run.arm.t) == 1200
    assert run.sim_arm is not None and run.sim_arm.latency_hist_us["50"] == 158
    assert run.strategy is not None and len(run.strategy.catches) == 1
    assert run.health["b"].rss_mb[-1] == 85.0
    assert run.decode_errors == {"duav/junk": 1}
    assert len(run.traces["duav/fusion/estimate"]) == 300


def test_report_numbers_and_files(full_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    index = build_report(full_run, out)
    html = index.read_text()
    for png in ("estimate_0.png", "estimate_error_0.png", "vision_0.png", "strategy.png",
                "arm_motion.png", "fri_latency_0.png", "krc_latency_hist.png", "memory.png"):
        assert (out / png).stat().st_size > 1000, png
        assert f'src="{png}"' in html
    csvs = sorted(p.name for p in (out / "csv").iterdir())
    assert "duav__arm__state.csv" in csvs and "duav__fusion__estimate.csv" in csvs
    assert 'href="csv/duav__sim__drone.csv"' in html

    def row(first: str) -> list[str]:
        m = re.search(rf"<tr><td class=\"l\">{re.escape(first)}</td>(.*?)</tr>", html)
        assert m, first
        return re.findall(r"<td[^>]*>(.*?)</td>", m.group(1))

    # Arm maxima of the 0.4 m/s^2 trapezoid; relative to a marker moving at -0.1 m/s.
    assert float(row("Maximum velocity [m/s]")[0]) == pytest.approx(0.4, abs=1e-4)
    assert float(row("Maximum acceleration [m/s²]")[0]) == pytest.approx(0.4, abs=1e-4)
    assert float(row("Maximum relative velocity [m/s]")[0]) == pytest.approx(0.5, abs=1e-4)
    # Estimate error: +2 / -5 / 0 mm with sigma_g (10, 2, 3) mm -> within 2 sigma 1 / 0 / 1.
    err = re.findall(r"<tr><td class=\"l\">reliable</td><td class=\"l\">([xyz])</td>"
                     r"<td>(\d+)</td><td>([-\d.e]+)</td>.*?<td>([-\d.e]+)</td></tr>", html)
    assert [(a, int(n)) for a, n, _, _ in err] == [("x", 275), ("y", 275), ("z", 275)]
    assert [float(r) for _, _, r, _ in err] == pytest.approx([2.0, 5.0, 0.0], abs=1e-6)
    assert [float(w) for _, _, _, w in err] == [1.0, 0.0, 1.0]
    assert row("ok") == ["53"] and row("occluded") == ["5"] and row("blur") == ["2"]
    assert "estimate reliable" in html and "grabbed" in html and "late setpoint" in html
    assert re.search(r"detection -&gt; estimate</td><td>300</td><td>120</td>", html)
    assert re.search(r"exposure -&gt; estimate</td><td>300</td><td>150</td>", html)
    assert float(row("b")[4]) == pytest.approx(60.0)  # MB/min trend of the growing node
    assert row("missed") == ["3"]


def test_missing_keys_leave_sections_out(tmp_path: Path) -> None:
    rec = make_run(tmp_path / "small.mcap", keys=("vision", "health"))
    out = tmp_path / "r"
    html = build_report(rec, out, Options(csv=False)).read_text()
    assert "no Estimate messages in this recording: section left out" in html
    assert "no ArmState or SimArm messages" in html
    assert "no StrategyState messages" in html
    assert "no message carries a trace" in html
    assert (out / "vision_0.png").exists() and not (out / "estimate_0.png").exists()
    assert not (out / "csv").exists()


def test_compare_reproduces_table_4_1(tmp_path: Path) -> None:
    accs = {"gtsam": 0.2, "ekf": 0.3, "vision_only": 0.5}
    recs = [make_run(tmp_path / f"{k}.mcap", arm_acc=a, keys=("truth", "est", "vision", "arm"))
            for k, a in accs.items()]
    out = tmp_path / "cmp"
    index = build_compare(recs, list(accs), out)
    rows = json.loads((out / "table4_1.json").read_text())
    assert [r["label"] for r in rows] == list(accs)
    for r, a in zip(rows, accs.values(), strict=True):
        assert r["max_arm_speed_mps"] == pytest.approx(a, abs=1e-4)
        assert r["max_arm_acc_mps2"] == pytest.approx(a, abs=1e-4)
        assert r["max_rel_speed_mps"] == pytest.approx(a + 0.1, abs=1e-4)
        assert r["vision_success"] == pytest.approx(53 / 60)
    assert (out / "fig4_4.png").stat().st_size > 1000
    assert (out / "fig4_5.png").stat().st_size > 1000
    assert (out / "table4_1.csv").read_text().count("\n") == 4
    html = index.read_text()
    assert "thesis, without IMU" in html and "0.4934" in html
    with pytest.raises(ValueError, match="labels"):
        build_compare(recs, ["a"], out)


def test_cli(full_run: Path, tmp_path: Path) -> None:
    small = make_run(tmp_path / "small.mcap", duration_s=2.0, keys=("strategy", "health"))
    r = subprocess.run([sys.executable, "-m", "duav.report", str(small), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True,
                       timeout=60, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(tmp_path / "o" / "index.html")
    assert (tmp_path / "o" / "strategy.png").exists()
    assert (tmp_path / "o" / "csv" / "duav__health__a.csv").exists()
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"hello")
    r = subprocess.run([sys.executable, "-m", "duav.report", str(bad), "--out",
                        str(tmp_path / "b")], capture_output=True, text=True, timeout=60,
                       cwd=REPO)
    assert r.returncode == 2 and "not an MCAP file" in r.stderr
    r = subprocess.run([sys.executable, "-m", "duav.report", "--compare", str(full_run),
                        "--labels", "a,b"], capture_output=True, text=True, timeout=60,
                       cwd=REPO)
    assert r.returncode == 2 and "labels" in r.stderr
