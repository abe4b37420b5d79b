"""graphs/replay.yaml: the perception regression harness, twice on one recording; and
``--replace NODE=replay:FILE`` refusing recordings that cannot stand in for the node."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from duav.report.replay_check import compare, load_perception, truth_error, verdict
from duav.runtime.recording import SplitRecorder, describe_recording, iter_recording
from schemas import decode
from tests.conftest import REPO, free_port, run_launcher
from tests.fixtures.recording import make_recording

pytestmark = pytest.mark.integration
TOLERANCE_MM = 5.0  # docs/operator-guide.md states it (and the median: identical)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_recording(tmp_path_factory.mktemp("rec") / "mission.mcap", seconds=4.0, fps=15)


def _replay(recording: Path, out: Path) -> str:
    r = run_launcher(str(REPO / "graphs/replay.yaml"), "--set", f"replay.file={recording}",
                     "--record", str(out), "--listen", f"tcp/127.0.0.1:{free_port()}",
                     "--status-period", "0", "--quiet", "--duration", "60", timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "every node finished" in r.stderr, r.stderr[-2000:]  # it stopped by itself
    return r.stderr


def test_replay_graph_twice_gives_the_same_perception(recording: Path, tmp_path: Path) -> None:
    frames = sum(1 for _ in iter_recording(recording, ["duav/camera/image"]))
    outs = [tmp_path / "a.mcap", tmp_path / "b.mcap"]
    logs = [_replay(recording, o) for o in outs]
    for log in logs:
        assert re.search(rf"vision\s+exited\s+exit=0\s+restarts=0 marker={frames}\b", log), log
        err = re.search(r"tracking error vs truth: median ([\d.]+) mm", log)
        assert err and float(err.group(1)) < 5.0, log[-1500:]
    a, b = (load_perception(o) for o in outs)
    c = compare(a, b)
    assert verdict(c, TOLERANCE_MM) == [], json.dumps(c, indent=1)
    assert c["detections"]["common"] == frames and c["detections"]["ok_a"] >= 0.9 * frames
    # every IMU sample after initialisation gives an estimate, in both runs (fusion skips
    # none in replay: backlog_s null), and they agree (identical up to load ~21; at load ~25
    # initialisation came 7 samples apart: 724 vs 731, 3 mm at most, within the tolerance)
    e = c["estimates"]
    assert e["common"] >= 0.97 * max(e["a"], e["b"]) and e["common"] > 0.85 * 4.0 * 200, e
    assert e["position_diff_mm"]["p50"] < 0.01  # identical at the median
    # the estimate against the recorded truth
    assert truth_error(a)["p50"] < 5.0
    # open loop: the strategy's setpoints are recorded, nothing is sent to an arm
    keys = describe_recording(outs[0]).counts
    assert keys.get("duav/open_loop/setpoint", 0) > 50 and "duav/arm/setpoint" not in keys
    # camera frames passed through as recorded (JPEG)
    _k, _l, _p, payload = next(iter(iter_recording(outs[0], ["duav/camera/image"])))
    assert decode(payload).encoding == "jpeg"


def _check(*args: str) -> tuple[int, str]:
    r = run_launcher(str(REPO / "graph.yaml"), *args, "--check", timeout=60)
    return r.returncode, r.stderr


def test_replace_refuses_missing_or_decimated_keys(recording: Path, tmp_path: Path) -> None:
    # A recording that holds the camera's frames stands in for it.
    code, err = _check("--replace", f"camera_sim=replay:{recording}")
    assert code == 0, err
    # It holds no estimates: fusion cannot be replaced by it.
    code, err = _check("--replace", f"fusion=replay:{recording}")
    assert code == 2
    assert "node 'fusion'" in err and "duav/fusion/estimate" in err and "no messages" in err
    assert str(recording) in err and "duav/camera/image" in err  # what it does hold
    # A recording whose recorder kept one frame in 30 is refused for the camera.
    dec = tmp_path / "decimated.mcap"
    rec = SplitRecorder(dec, reserve_mb=0, metadata={
        "prefix": "duav", "decimate": json.dumps({"duav/camera/image": 30})})
    for key, log_ns, pub_ns, payload in iter_recording(recording):
        rec.write(key, payload, log_ns, pub_ns)
    rec.close()
    code, err = _check("--replace", f"camera_sim=replay:{dec}")
    assert code == 2
    assert "every Nth message of duav/camera/image (N=30)" in err and "node 'camera_sim'" in err
