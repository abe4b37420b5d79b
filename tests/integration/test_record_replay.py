"""Recorder loses nothing at the default graph's rates; replay stands in for a node."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from duav.runtime.recording import RecordingStats, iter_recording
from schemas import Event, decode
from tests.conftest import FIXTURE_NODES, LauncherProc, run_launcher, write_graph

pytestmark = pytest.mark.integration


def test_recorder_loses_nothing_at_graph_rates(tmp_path: Path, port: int,
                                               launcher_proc: list[LauncherProc]) -> None:
    rec = tmp_path / "rates.mcap"
    nodes = [
        {"id": "gen", "run": str(FIXTURE_NODES / "loadgen.py"),
         "outputs": {"image": "camera/image", "imu": "imu", "arm": "arm/state"},
         "params": {"duration_s": 3.0, "image_hz": 30, "imu_hz": 500, "arm_hz": 250}},
        {"id": "recorder", "run": "recorder", "params": {"path": str(rec)}},
    ]
    g = write_graph(tmp_path / "g.yaml", nodes, port, recording={"enabled": True})
    lp = LauncherProc(str(g), "--status-period", "0")
    launcher_proc.append(lp)
    lp.wait_for("loadgen done", timeout=60)
    assert lp.stop() == 0, lp.output
    expected = {"t/camera/image": 90, "t/imu": 1500, "t/arm/state": 750}
    seen: dict[str, list[int]] = {k: [] for k in expected}
    stats = RecordingStats()
    stored, raw = [], 0
    for key, _log, _pub, payload in iter_recording(rec, list(expected), stats):
        msg = decode(payload)
        seen[key].append(msg.trace["i"])
        if key == "t/camera/image":
            # the recorder's default: every frame compressed -- but for those it stored raw
            # while it was behind (a loaded machine), counted in its counts file
            if msg.encoding == "bgr8":
                raw += 1
                continue
            stored.append(len(payload))
            assert msg.encoding == "jpeg"
            last_image = msg
    assert not stats.truncated
    counted = json.loads(Path(str(rec) + ".counts.json").read_text())["degraded"]
    assert raw == counted.get("t/camera/image", 0) and len(stored) >= 45
    # q90 of a rendered 1280x720 frame: ~0.1 MB instead of 2.76 MB raw
    assert max(stored) < 2764800 / 10
    assert last_image.pixels().shape == (720, 1280, 3)
    for key, n in expected.items():
        assert seen[key] == list(range(1, n + 1)), f"{key}: {len(seen[key])} of {n} or out of order"
    counts_file = Path(str(rec) + ".counts.json").read_text()
    assert '"t/imu": 1500' in counts_file


def _echo_data(path: Path) -> list[int]:
    return [decode(p, Event).data["n"] for _k, _l, _p, p in iter_recording(path, ["t/b/echo"])]


def test_replay_makes_downstream_output_match_live(tmp_path: Path, port: int) -> None:
    a = {"id": "a", "run": "ticker", "outputs": {"tick": "a/tick"},
         "params": {"rate_hz": 100, "count": 150}}
    b = {"id": "b", "run": "ticker", "inputs": {"echo_in": "a/tick"},
         "outputs": {"tick": "b/tick", "echo": "b/echo"}}
    rec = {"id": "recorder", "run": "recorder"}
    g = write_graph(tmp_path / "g.yaml", [a, b, rec], port, recording={"enabled": True})
    live = tmp_path / "live.mcap"
    r = run_launcher(str(g), "--duration", "3.5", "--record", str(live), "--status-period", "0")
    assert r.returncode == 0, r.stderr
    live_echo = _echo_data(live)
    assert live_echo == list(range(1, 151))
    replayed = tmp_path / "replayed.mcap"
    r = run_launcher(str(g), "--duration", "3.5", "--replace", f"a=replay:{live}", "--record",
                     str(replayed), "--status-period", "0")
    assert r.returncode == 0, r.stderr
    assert _echo_data(replayed) == live_echo
    # The replay published exactly the replaced node's outputs, with the recorded payloads.
    orig = [p for _k, _l, _p, p in iter_recording(live, ["t/a/tick"])]
    again = [p for _k, _l, _p, p in iter_recording(replayed, ["t/a/tick"])]
    assert again == orig


def test_replay_of_a_file_that_is_not_mcap_fails_clearly(tmp_path: Path, port: int) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all")
    a = {"id": "a", "run": "ticker", "outputs": {"tick": "a/tick"}}
    g = write_graph(tmp_path / "g.yaml", [a], port)
    r = run_launcher(str(g), "--duration", "5", "--replace", f"a=replay:{junk}")
    # refused before anything starts (exit 2), naming the node and the file
    assert r.returncode == 2
    assert "not an MCAP file" in r.stderr and "node 'a'" in r.stderr and str(junk) in r.stderr


def test_truncated_recording_reads_up_to_the_damage(tmp_path: Path) -> None:
    from duav.runtime.recording import McapRecorder, export_csv
    from schemas import encode

    path = tmp_path / "full.mcap"
    rec = McapRecorder(path, chunk_size=4096)
    for i in range(2000):
        msg = Event(stamp_ns=i + 1, node="x", text="t", data={"n": i})
        rec.write("t/x", encode(msg), i + 1, i + 1)
    rec.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    stats = RecordingStats()
    got = [decode(p, Event).data["n"] for _k, _l, _p, p in iter_recording(cut, None, stats)]
    assert stats.truncated and stats.error
    assert 0 < len(got) < 2000 and got == list(range(len(got)))
    files = export_csv(cut, tmp_path / "csv")
    lines = files["t/x"].read_text().splitlines()
    assert len(lines) == len(got) + 1
    col = lines[0].split(",").index("data.n")
    assert np.all(np.diff([int(ln.split(",")[col]) for ln in lines[1:]]) == 1)
