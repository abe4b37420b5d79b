"""graphs/hardware.yaml: validates with no device; a hardware-style run (file camera, emulated
Xsens on a pty) records and replays like a simulated one; a camera that goes away is
reconnected while the graph keeps running."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from duav.runtime.recording import iter_recording
from duav.vision.camera import DEFAULT_CAMERA_PATH
from schemas import Health, Image, ImuSample, MarkerDetection, decode
from tests.conftest import (
    REPO,
    LauncherProc,
    client_session,
    free_port,
    run_launcher,
    wait_until,
    write_graph,
)
from tests.fixtures.video import write_calibration, write_marker_video, write_video
from tests.integration.test_xsens_device import Emulator

pytestmark = pytest.mark.integration
HW = str(REPO / "graphs" / "hardware.yaml")


def test_hardware_graph_checks_with_no_device_attached() -> None:
    for extra in ([], ["--replace", "imu=mavlink_imu"]):
        r = run_launcher(HW, "--check", *extra)
        assert r.returncode == 0, r.stderr
        assert '"camera", "imu", "vision", "fusion", "strategy", "fri_bridge", "fri", ' \
               '"recorder"' in r.stdout
    r = run_launcher(HW, "--check", "--set", "imu.xsens.baud=1234")
    assert r.returncode == 2 and "node 'imu'" in r.stderr and "1234" in r.stderr


@pytest.fixture
def emulators() -> Iterator[list[Emulator]]:
    started: list[Emulator] = []
    yield started
    for e in started:
        e.stop()


def _decoded(path: Path, key: str, cls: type) -> list:
    return [decode(p, cls) for _k, _l, _p, p in iter_recording(path, [key])]


def test_hardware_run_records_and_replays_like_a_simulated_one(
        tmp_path: Path, emulators: list[Emulator]) -> None:
    video = write_marker_video(tmp_path / "marker.avi", n=60)
    emu = Emulator("--protocol", "mtdata", "--drift-ppm", "100", "--duration", "120")
    emulators.append(emu)
    port = free_port()
    common = ["--only", "camera", "imu", "vision", "fusion", "recorder",
              "--listen", f"tcp/127.0.0.1:{port}", "--status-period", "0",
              "--set", f"vision.camera_file={DEFAULT_CAMERA_PATH}",
              "--set", "vision.every_frame=true",  # every frame in order: comparable runs
              "--set", f"imu.xsens.port={emu.port}", "--set", "recorder.decimate={}"]
    live = tmp_path / "live.mcap"
    camera = ["--set", f"camera.source={video}", "--set", "camera.loop=true",
              "--set", f"camera.camera_file={DEFAULT_CAMERA_PATH}"]
    r = run_launcher(HW, *common, *camera, "--duration", "6", "--record", str(live),
                     timeout=120)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    images = _decoded(live, "duav/camera/image", Image)
    imu = _decoded(live, "duav/imu", ImuSample)
    marks = _decoded(live, "duav/vision/marker", MarkerDetection)
    # 720p frames on 2 shared cores: the rate is what the machine allows, not 30 fps
    assert len(images) >= 20 and len(imu) > 400, (len(images), len(imu))
    assert images[0].encoding == "jpeg"  # the MJPEG frames passed through, undecoded
    assert images[0].pixels().shape == (720, 1280, 3)
    assert all(np.linalg.norm(s.accel_i) == pytest.approx(9.81, abs=1e-3) for s in imu)
    live_ok = {m.stamp_ns: m for m in marks if m.ok}
    assert len(live_ok) >= 8, [m.reason for m in marks][:20]
    # Replay the camera from the recording; the IMU stays the (emulated) device.
    again = tmp_path / "replayed.mcap"
    r = run_launcher(HW, *common, "--replace", f"camera=replay:{live}", "--duration", "7",
                     "--record", str(again), timeout=120)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    orig = [p for _k, _l, _p, p in iter_recording(live, ["duav/camera/image"])]
    replayed = [p for _k, _l, _p, p in iter_recording(again, ["duav/camera/image"])]
    # the recorded payloads, byte for byte, in order (images may be dropped under congestion,
    # as live; the replay may be cut by --duration)
    where = {p: i for i, p in enumerate(orig)}
    idx = [where.get(p, -1) for p in replayed]
    assert -1 not in idx and idx == sorted(set(idx)) and len(idx) >= 0.8 * len(orig)
    # vision downstream cannot tell: the same frames give the same measured dots (to 1e-9 px:
    # the search region's offset rounds differently) and the same poses to the tracker's seed
    # tolerance. A tracked fit starts from the previous frame's pose and refits only when the
    # dots' disc-centroid offsets moved by more than 0.005 px, so a different predecessor (the
    # replay starts at another frame; frames are dropped under load) moves the pose a little
    # (measured with 3 frames skipped: 2.2e-5 in the rotation matrix, 2.5e-6 m in
    # translation; the pose's own std here is 2e-4 to 2e-3 rad and 2e-5 to 1.3e-4 m)
    again_ok = {m.stamp_ns: m for m in _decoded(again, "duav/vision/marker", MarkerDetection)
                if m.ok}
    both = set(live_ok) & set(again_ok)
    assert len(both) >= max(5, 0.8 * min(len(live_ok), len(again_ok)))
    for t in both:
        a, b = live_ok[t].c_T_m, again_ok[t].c_T_m
        assert np.allclose(live_ok[t].image_points, again_ok[t].image_points, atol=1e-9), t
        assert np.allclose(a[:3, :3], b[:3, :3], atol=1e-4, rtol=0), (t, a, b)
        assert np.allclose(a[:3, 3], b[:3, 3], atol=1e-5, rtol=0), (t, a, b)
    assert _decoded(again, "duav/imu", ImuSample)  # the live device kept publishing


def test_camera_that_goes_away_is_reconnected_while_the_graph_runs(
        tmp_path: Path, launcher_proc: list[LauncherProc]) -> None:
    video = write_video(tmp_path / "v.avi", n=20)
    cal = write_calibration(tmp_path / "cam.yaml")
    rec = tmp_path / "run.mcap"
    port = free_port()
    nodes = [{"id": "camera", "run": "camera", "outputs": {"image": "camera/image"},
              "params": {"source": str(video), "camera_file": str(cal), "loop": True,
                         "reconnect_period_s": 0.3}},
             {"id": "recorder", "run": "recorder", "params": {"path": str(rec)}}]
    g = write_graph(tmp_path / "g.yaml", nodes, port, recording={"enabled": True})
    lp = LauncherProc(str(g), "--status-period", "0")
    launcher_proc.append(lp)
    lp.wait_for("ready", timeout=60)
    gone = video.with_suffix(".gone")
    video.rename(gone)  # at the end of the file the source cannot start again
    lp.wait_for("camera lost", timeout=20)
    lp.wait_for("reconnect failed", timeout=20)
    gone.rename(video)
    lp.wait_for("camera reconnected", timeout=20)
    # the node's health (a generic Zenoh client) reports the outage
    seen: list[Health] = []
    with client_session(port) as s:
        sub = s.declare_subscriber("t/health/camera",
                                   lambda smp: seen.append(decode(smp.payload.to_bytes(), Health)))
        wait_until(lambda: bool(seen) and seen[-1].counts.get("reconnects") == 1, 10,
                   "health with the reconnect")
        sub.undeclare()
    last = seen[-1].counts
    assert last["disconnects"] == 1 and last["reconnect_failures"] >= 1
    assert lp.p.poll() is None  # the graph kept running through it
    assert lp.stop() == 0, lp.output
    frames = _decoded(rec, "t/camera/image", Image)
    assert len(frames) > 20  # before and after the outage
