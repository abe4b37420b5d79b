"""The MAVLink IMU driver against a pymavlink vehicle emitter (its own process, UDP loopback)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from duav.devices.errors import DeviceTimeoutError
from duav.devices.mavlink import MavlinkConfig, MavlinkImu
from duav.geometry import R_from_quat, R_from_rpy, log_so3
from tests.conftest import free_port

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]


def _truth(path: Path) -> tuple[np.ndarray, list[dict], dict[int, float]]:
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    samples = sorted((j for j in lines if "stamp_ns" in j), key=lambda j: j["time_usec"])
    late = {j["time_usec"]: j["late_ns"] / 1e6 for j in lines if "late_ns" in j}
    return np.array([j["time_usec"] for j in samples]), samples, late


@pytest.mark.parametrize("imu,sync", [("HIGHRES_IMU", "fit"), ("SCALED_IMU", "timesync")])
def test_values_frames_rates_and_stamps_match_the_emitter_truth(
        imu: str, sync: str, tmp_path: Path) -> None:
    port = free_port()
    truth_file = tmp_path / "truth.jsonl"
    tilt = (8.0, -4.0)
    dev = MavlinkImu(MavlinkConfig(url=f"udpin:127.0.0.1:{port}", imu_message=imu,
                                   imu_rate_hz=200, attitude_rate_hz=100, time_sync=sync,
                                   heartbeat_timeout_s=30.0))  # a loaded machine starts slowly
    emitter = subprocess.Popen(
        [sys.executable, "-m", "duav.devices.mavlink.emulator", "--port", str(port), "--imu",
         imu, "--truth", str(truth_file), "--drift-ppm", "100", "--jitter-ms", "1.0",
         "--yaw-rate-dps", "20", "--tilt-deg", *map(str, tilt), "--garbage-every", "13",
         "--default-rate-hz", "10", "--duration", "60"], cwd=REPO, stdout=subprocess.DEVNULL)
    try:
        dev.connect()  # heartbeat, then both message rates requested
        readings = []
        t_end = time.monotonic() + 4.0
        while time.monotonic() < t_end:
            readings += dev.read(0.01)
    finally:
        dev.disconnect()
        emitter.terminate()
        emitter.wait(timeout=10)
    c = dev.counters()
    assert c["acks"] == 2 and c["nacks"] == 0
    assert len(readings) > 3.0 * 200 * 0.8, (len(readings), c)  # the 200 Hz request took
    assert c["bad_data"] > 0  # garbage datagrams and broken CRCs: dropped and counted
    if sync == "timesync":
        assert c["timesyncs"] >= 5
    t_us, samples, late = _truth(truth_file)
    scale_acc, scale_gyr = (2e-5, 2e-6) if imu == "HIGHRES_IMU" else (1e-2, 1e-3)  # mG, mrad/s
    R_tilt = R_from_rpy(np.radians(tilt[0]), np.radians(tilt[1]), 0.0)
    errs = []
    for r in readings:
        k = int(np.argmin(np.abs(t_us - r.device_s * 1e6)))
        t = samples[k]
        assert abs(t["time_usec"] - r.device_s * 1e6) < 1000
        assert np.allclose(r.accel_i, t["accel_i"], atol=scale_acc)
        assert np.allclose(r.gyro_i, t["gyro_i"], atol=scale_gyr)
        # FRD/NED -> FLU/w: gravity up along the tilted z, yaw rate positive about it
        assert float(R_tilt.T[:, 2] @ r.accel_i) == pytest.approx(9.81, abs=0.02)
        assert float((R_tilt @ r.gyro_i)[2]) == pytest.approx(np.radians(20), abs=2e-3)
        dR = R_from_quat(t["q_w_i"]).T @ R_from_quat(r.q_w_i)
        assert np.linalg.norm(log_so3(dR)) < 1e-3  # attitude carried to the sample time
        errs.append((r.stamp_ns - t["stamp_ns"]) / 1e6)
    # after the first second of device time (timesync: after 2.5 s, a dozen round trips)
    warm_s = 2.5 if sync == "timesync" else 1.0
    settled = np.array([r.device_s - readings[0].device_s > warm_s for r in readings])
    err = np.array(errs)[settled]
    floor_ms = min(late.values())  # the emitter's own lateness on a loaded machine
    if sync == "timesync":  # a round trip bounds the device instant to +- half of it
        floor_ms += dev.timesync.bound_s * 1e3
    resolution_ms = 0.5 if imu == "SCALED_IMU" else 0.0  # time_boot_ms has 1 ms steps
    assert np.max(np.abs(err)) < 1.0 + floor_ms + resolution_ms, (
        np.max(np.abs(err)), np.median(err), floor_ms)


def test_no_heartbeat_is_a_clear_error() -> None:
    dev = MavlinkImu(MavlinkConfig(url=f"udpin:127.0.0.1:{free_port()}",
                                   heartbeat_timeout_s=0.5))
    with pytest.raises(DeviceTimeoutError, match="no heartbeat"):
        dev.connect()
    assert not dev.is_connected
