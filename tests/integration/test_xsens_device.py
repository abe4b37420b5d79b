"""The Xsens driver against the Xbus emulator: its own process on a pseudo-terminal pair."""

from __future__ import annotations

import json
import os
import selectors
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from duav.devices.errors import DeviceNotFoundError, DeviceTimeoutError
from duav.devices.xsens import XsensConfig, XsensMT
from duav.geometry import R_from_quat, R_from_rpy

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]


class Emulator:
    def __init__(self, *args: str) -> None:
        self.p = subprocess.Popen([sys.executable, "-m", "duav.devices.xsens.emulator", *args],
                                  cwd=REPO, stdout=subprocess.PIPE, text=True)
        assert self.p.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(self.p.stdout, selectors.EVENT_READ)
        assert sel.select(timeout=20), "emulator did not start"
        line = self.p.stdout.readline().split()
        assert line and line[0] == "pty", line
        self.port = line[1]

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.terminate()
            self.p.wait(timeout=10)


@pytest.fixture
def emulators() -> Iterator[list[Emulator]]:
    started: list[Emulator] = []
    yield started
    for e in started:
        e.stop()


def _truth(path: Path) -> tuple[dict[int, dict], dict[int, float]]:
    """Samples by counter, and each written sample's lateness beyond the model [ms]."""
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    return ({j["counter"]: j for j in lines if "counter" in j},
            {j["n"]: j["late_ns"] / 1e6 for j in lines if "late_ns" in j})


CASES = {  # protocol, rate, baud, mounting (rpy deg of the sensor in FLU), tilt of the IMU
    "mtdata-mti28": ("mtdata", 100, 115200, (180.0, 0.0, 90.0), (0.0, 0.0)),
    "mtdata2-mti600": ("mtdata2", 200, 460800, (0.0, 90.0, 0.0), (10.0, -5.0)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_decoded_values_frames_and_stamps_match_the_emulator_truth(
        case: str, tmp_path: Path, emulators: list[Emulator]) -> None:
    proto, rate, baud, mount, tilt = CASES[case]
    truth_file = tmp_path / "truth.jsonl"
    emu = Emulator("--protocol", proto, "--baud", str(baud), "--truth", str(truth_file),
                   "--drift-ppm", "100", "--jitter-ms", "1.0", "--yaw-rate-dps", "30",
                   "--tilt-deg", *map(str, tilt), "--mount-rpy-deg", *map(str, mount),
                   "--garbage-every", "7", "--bad-checksum-every", "23", "--drop-every", "31")
    emulators.append(emu)
    dev = XsensMT(XsensConfig(port=emu.port, baud=baud, protocol=proto, rate_hz=rate,
                              mounting={"rpy_deg": mount}))
    dev.connect()
    readings = []
    t_end = time.monotonic() + 4.0
    while time.monotonic() < t_end:
        readings += dev.read(0.01)
    dev.disconnect()
    emu.stop()
    truth, late_ms = _truth(truth_file)
    n = len(readings)
    assert n > 3.0 * rate * 0.8, n
    c = dev.counters()
    # every sample published is one the emulator sent intact, in order, none twice
    ns = [truth[r.counter]["n"] for r in readings]
    assert ns == sorted(set(ns))
    assert all(truth[r.counter]["sent"] for r in readings)
    lost = [j for j in truth.values() if ns[0] <= j["n"] <= ns[-1] and not j["sent"]]
    assert c["counter_gaps"] == len(lost) > 0
    assert c["samples"] == n == ns[-1] - ns[0] + 1 - len(lost)
    assert c["bad_checksum"] >= len([j for j in lost if j["n"] % 31]) > 0
    assert c["garbage_bytes"] > n // 7 and c["decode_errors"] == 0
    R_tilt = R_from_rpy(np.radians(tilt[0]), np.radians(tilt[1]), 0.0)
    for r in readings:
        t = truth[r.counter]
        assert np.allclose(r.accel_i, t["accel_i"], atol=2e-5)
        assert np.allclose(r.gyro_i, t["gyro_i"], atol=2e-6)
        assert np.allclose(R_from_quat(r.q_w_i), R_from_quat(t["q_w_i"]), atol=2e-6)
        # physics: gravity along the tilted up axis, the yaw rate about it, positive
        assert np.allclose(r.accel_i, R_tilt.T @ [0, 0, 9.81], atol=1e-4)
        assert float(R_tilt @ r.gyro_i @ [0, 0, 1]) == pytest.approx(np.radians(30), rel=1e-5)
    err_ms = np.array([(r.stamp_ns - truth[r.counter]["stamp_ns"]) / 1e6 for r in readings])
    settled = err_ms[[r.device_s - readings[0].device_s > 1.0 for r in readings]]
    # On a loaded machine the emulator itself writes late beyond its jitter model; the
    # least late write bounds what any receiver can know, so it is allowed on top.
    floor_ms = min(late_ms[truth[r.counter]["n"]] for r in readings)
    assert np.max(np.abs(settled)) < 1.0 + floor_ms, (
        np.max(np.abs(settled)), np.median(settled), floor_ms)
    # (the drift estimate itself is judged in tests/unit/test_xbus.py with controlled jitter:
    # on a loaded machine 4 s of scheduling delays resolve it only to ~100 ppm)
    assert np.all(np.diff([r.stamp_ns for r in readings]) > 0)


def test_missing_port_is_a_clear_error() -> None:
    dev = XsensMT(XsensConfig(port="/dev/ttyDUAV_none"))
    with pytest.raises(DeviceNotFoundError, match="/dev/ttyDUAV_none.*udev"):
        dev.connect()
    assert not dev.is_connected


def test_a_silent_port_times_out_naming_the_baud_rate() -> None:
    master, slave = os.openpty()
    try:
        dev = XsensMT(XsensConfig(port=os.ttyname(slave), reply_timeout_s=0.2, retries=1))
        with pytest.raises(DeviceTimeoutError, match="baud rate .115200"):
            dev.connect()
    finally:
        os.close(master)
        os.close(slave)


def test_device_going_away_raises_a_device_error(emulators: list[Emulator]) -> None:
    emu = Emulator("--protocol", "mtdata")
    emulators.append(emu)
    dev = XsensMT(XsensConfig(port=emu.port))
    dev.connect()
    got = []
    deadline = time.monotonic() + 5
    while len(got) < 20 and time.monotonic() < deadline:
        got += dev.read(0.01)
    assert len(got) >= 20
    emu.stop()
    with pytest.raises(DeviceNotFoundError):
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            dev.read(0.01)
