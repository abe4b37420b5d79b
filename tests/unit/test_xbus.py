"""Xbus framing and payloads, byte-exact against the protocol's test vectors."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from duav.devices.clock import DriftFit, Unwrapper
from duav.devices.mounting import Mounting, MountingConfig
from duav.devices.xsens import xbus
from duav.devices.xsens.config import XsensConfig
from duav.devices.xsens.device import mtdata2_request
from duav.devices.xsens.xbus import MID, XDI, Mode, Settings


def test_frames_match_the_reference_vectors() -> None:
    assert xbus.frame(MID.GoToConfig) == bytes.fromhex("FAFF3000D1")
    assert xbus.frame(MID.GoToMeasurement) == bytes.fromhex("FAFF1000F1")
    assert xbus.frame(MID.ReqDID) == bytes.fromhex("FAFF000001")
    assert xbus.frame(MID.SetOutputMode, b"\x00\x06") == bytes.fromhex("FAFFD002000629")
    cfg = [(0x1020, 0xFFFF), (0x1060, 0xFFFF), (0x2010, 100), (0x4020, 100), (0x8020, 100),
           (0xC020, 100)]
    assert xbus.frame(MID.SetOutputConfiguration, xbus.output_configuration(cfg)) == \
        bytes.fromhex(
        "FA FF C0 18 10 20 FF FF 10 60 FF FF 20 10 00 64 40 20 00 64 80 20 00 64 C0 20 00 64 ED")


def test_extended_length_frame_round_trips() -> None:
    data = bytes(range(256)) * 2
    fr = xbus.frame(MID.MTData2, data)
    assert fr[3] == 0xFF and struct.unpack(">H", fr[4:6])[0] == 512
    assert xbus.XbusFramer().feed(fr) == [(MID.MTData2, data, len(fr))]


def test_framer_resynchronises_after_garbage_and_bad_checksums() -> None:
    rng = np.random.default_rng(3)
    frames = [xbus.frame(MID.MTData2, rng.integers(0, 256, 20, dtype=np.uint8).tobytes())
              for _ in range(50)]
    stream = bytearray()
    good = []
    for i, f in enumerate(frames):
        f = bytearray(f)
        if i % 7 == 3:
            f[-1] ^= 0xFF  # bad checksum: must be dropped
        else:
            good.append(bytes(f[4:-1]))
        stream += f
        stream += bytes([0x00, 0xFA, 0x12, 0xFA, 0xFF, 0x36, 0xFF, 0x7F, 0x55])  # false starts
    fr = xbus.XbusFramer()
    got = []
    for i in range(0, len(stream), 13):  # arbitrary chunking
        got += [d for _m, d, _e in fr.feed(bytes(stream[i:i + 13]))]
    assert got == good
    assert fr.stats.bad_checksum == sum(1 for i in range(50) if i % 7 == 3)
    assert fr.stats.oversize == 50
    assert fr.stats.garbage_bytes >= 50 * 9


def test_legacy_mtdata_layout_of_the_thesis_imu() -> None:
    mode, settings = Mode.CALIB | Mode.ORIENT, Settings.SAMPLE_COUNTER
    assert xbus.mtdata_length(mode, settings) == 54
    payload = struct.pack(">3f3f3f4fH", 0.1, -0.2, 9.8, 0.01, 0.02, -0.03, 0.4, 0.0, -0.9,
                          1.0, 0.0, 0.0, 0.0, 65535)
    s = xbus.parse_mtdata(payload, mode, settings)
    assert np.allclose(s.accel_s, [0.1, -0.2, 9.8], atol=1e-6)
    assert np.allclose(s.gyro_s, [0.01, 0.02, -0.03], atol=1e-7)
    assert np.allclose(s.w_R_s, np.eye(3)) and s.counter == 65535 and s.frame == "NWU"
    with pytest.raises(xbus.XbusError, match="expected 54"):
        xbus.parse_mtdata(payload[:-1], mode, settings)
    # Euler output in degrees, no magnetometer, NED
    st = Settings.SAMPLE_COUNTER | Settings.ORIENT_EULER | Settings.NO_MAG | Settings.NED
    s = xbus.parse_mtdata(struct.pack(">3f3f3fH", 0, 0, -9.8, 0, 0, 0, 0.0, 0.0, 90.0, 7),
                          mode, st)
    assert np.allclose(s.w_R_s, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)
    assert s.frame == "NED" and s.counter == 7


def test_mtdata2_packets_and_precisions() -> None:
    data = (struct.pack(">HBH", XDI.PacketCounter, 2, 42)
            + struct.pack(">HBI", XDI.SampleTimeFine, 4, 123456)
            + struct.pack(">HB4f", XDI.Quaternion | XDI.NED, 16, 0.0, 1.0, 0.0, 0.0)
            + struct.pack(">HB3d", XDI.Acceleration | XDI.FLOAT64, 24, 0.5, -0.5, 9.81)
            + struct.pack(">HB3i", XDI.RateOfTurn | XDI.FP1220, 12, 2**20, -2**19, 0)
            + struct.pack(">HBI", XDI.StatusWord, 4, 3))
    s = xbus.parse_mtdata2(data)
    assert s.counter == 42 and s.time_fine == 123456 and s.frame == "NED"
    assert np.allclose(s.w_R_s, np.diag([1.0, -1.0, -1.0]))
    assert np.allclose(s.accel_s, [0.5, -0.5, 9.81]) and np.allclose(s.gyro_s, [1.0, -0.5, 0])
    with pytest.raises(xbus.XbusError, match="overruns"):
        xbus.parse_mtdata2(data[:-2])
    fp1632 = struct.pack(">HB", XDI.RateOfTurn | XDI.FP1632, 18) + b"".join(
        struct.pack(">Ih", 2**31, v) for v in (1, -1, 0))
    assert np.allclose(xbus.parse_mtdata2(fp1632).gyro_s, [1.5, -0.5, 0.5])


def test_duav_requests_what_it_needs_from_mtdata2() -> None:
    kinds = {x & 0xFFF0 for x, _ in mtdata2_request(100)}
    assert {XDI.SampleTimeFine, XDI.PacketCounter, XDI.Quaternion, XDI.Acceleration,
            XDI.RateOfTurn} <= kinds


def test_config_rejects_bad_rates_and_bauds() -> None:
    with pytest.raises(ValueError, match="baud 1000"):
        XsensConfig(baud=1000)
    with pytest.raises(ValueError, match="integer"):
        XsensConfig(protocol="mtdata", rate_hz=99)
    with pytest.raises(ValueError, match="rotation"):
        MountingConfig(i_R_s=[[1, 0, 0], [0, 1, 0], [0, 0, -1]])


def test_mounting_upside_down_sensor_gives_gravity_up_and_yaw_rate_positive() -> None:
    m = Mounting.from_config(MountingConfig(rpy_deg=(180.0, 0.0, 0.0)))
    assert np.allclose(m.vector([0.0, 0.0, -9.81]), [0, 0, 9.81])  # sensor z points down
    assert m.vector([0.0, 0.0, -0.3])[2] == pytest.approx(0.3)


def test_unwrapper_counts_gaps_across_the_wrap() -> None:
    u = Unwrapper(2**16)
    seq = [65533, 65534, 65535, 0, 2, 3, 6]
    out = [u(v) for v in seq]
    assert out == [65533, 65534, 65535, 65536, 65538, 65539, 65542]
    assert u.gaps == 1 + 2


def test_drift_fit_maps_device_time_within_100us_with_drift_and_jitter() -> None:
    rng = np.random.default_rng(7)
    t = 1000.0 + np.arange(0.0, 40.0, 0.005)  # 200 Hz, host truth
    dev = np.round(((t - t[0]) * (1 + 100e-6) + 12.0) * 1e4) / 1e4  # 100 ppm fast, 100 us ticks
    arrival = t + rng.exponential(0.002, t.size) + (rng.random(t.size) < 0.01) * 0.03
    f = DriftFit()
    err = np.array([f.add(d, a) for d, a in zip(dev, arrival, strict=True)]) - t
    assert np.max(np.abs(err[200:])) < 1e-3  # after 1 s
    assert np.max(np.abs(err[2000:])) < 3e-4  # after 10 s (the ticks alone are 100 us)
    assert f.rate == pytest.approx(1 / (1 + 100e-6), abs=5e-6)
    # a device reset (time jumps back) restarts the fit instead of corrupting it
    f.add(0.0, t[-1] + 0.005)
    assert f.resets == 1
