"""Split recordings, the disk budget, JPEG rate control and replay's refusal of unfit files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from duav.geometry import R_from_rpy, make_T
from duav.runtime.recording import (
    ImageCompressor,
    QualityControl,
    RecordingError,
    RecordingStats,
    SplitRecorder,
    check_replay_source,
    describe_recording,
    iter_recording,
    recording_pieces,
    seq_losses,
)
from duav.sim.camera import RenderConfig, Renderer
from duav.vision import CameraModel, load_marker
from schemas import Event, Image, ImuSample, decode, encode
from schemas.codec import pub_ns_of


def _event(i: int) -> bytes:
    # ~2 kB of poorly compressible text, so that pieces fill quickly
    rng = np.random.default_rng(i)
    return encode(Event(stamp_ns=i + 1, node="x", text=rng.bytes(1500).hex(), data={"n": i}),
                  pub_ns=i + 1)


def test_split_by_size_reads_back_in_order_across_pieces(tmp_path: Path) -> None:
    first = tmp_path / "run.mcap"
    rec = SplitRecorder(first, split_mb=0.2, chunk_size=64 * 1024, budget_mb=100,
                        reserve_mb=0, metadata={"prefix": "t", "decimate": "{}"})
    for i in range(600):
        assert rec.write("t/x", _event(i), i + 1, i + 1)
    rec.close()
    pieces = recording_pieces(first)
    assert pieces == rec.pieces and len(pieces) >= 5
    assert pieces[1].name == "run_001.mcap"
    # every piece is a complete MCAP file of its own, none far beyond the split size
    assert all(p.stat().st_size < 0.2e6 + 2 * 64 * 1024 * 3 for p in pieces)
    got = [decode(p, Event).data["n"] for _k, _l, _p, p in iter_recording(first)]
    assert got == list(range(600))
    info = describe_recording(first)
    assert info.counts == {"t/x": 600} and info.metadata["piece"] == "0"
    assert info.metadata["recording"] == "run" and info.prefix == "t"
    # the report and every reader take the first piece's path
    from duav.report.load import load_run

    run = load_run(first)
    assert len(run.events) == 600


def test_split_by_time(tmp_path: Path) -> None:
    rec = SplitRecorder(tmp_path / "t.mcap", split_mb=None, split_s=1.0, reserve_mb=0)
    for i in range(50):  # 5 s of messages at 10 Hz
        rec.write("k", _event(i), int(i * 1e8), int(i * 1e8))
    rec.close()
    assert len(rec.pieces) == 5
    assert sum(1 for _ in iter_recording(tmp_path / "t.mcap")) == 50


def test_budget_warns_then_stops_and_never_passes_it(tmp_path: Path) -> None:
    rec = SplitRecorder(tmp_path / "b.mcap", split_mb=0.3, budget_mb=1.0, warn_fraction=0.8,
                        chunk_size=32 * 1024, reserve_mb=0)
    states, t = [], 0.0
    written = 0
    for i in range(1500):
        written += rec.write("k", _event(i), i + 1, i + 1)
        if i % 20 == 0:
            t += 1.0
            states.append(rec.status(now_s=t).state)
    rec.close()
    st = rec.status(now_s=t + 1)
    assert st.state == "full" and rec.dropped == 1500 - written > 0
    assert "REC BUDGET REACHED" in st.line()
    # ok first, then near (the warning) before full
    first_near, first_full = states.index("near"), states.index("full")
    assert states[0] == "ok" and first_near < first_full
    assert sum(p.stat().st_size for p in rec.pieces) <= 1.0e6
    near = next(i for i, s in enumerate(states) if s == "near")
    assert near > 0
    got = [decode(p, Event).data["n"] for _k, _l, _p, p in iter_recording(tmp_path / "b.mcap")]
    assert got == list(range(written))


def test_quality_control_keeps_the_mission_at_q90_and_an_hour_under_3_gb() -> None:
    # kB per 1280x720 office frame by JPEG quality (measured on this machine)
    kb = {95: 170, 90: 94, 85: 67, 80: 51, 75: 40, 70: 39, 60: 34, 50: 26, 40: 21}
    other_mb_min = 7.5  # zstd-compressed IMU, arm state, estimates... of the default graph

    def simulate(seconds: int, fps: int = 30) -> tuple[float, list[int]]:
        qc = QualityControl(90, 40, rate_mb_per_min=45, burst_mb=120)
        written, qs = 0.0, []
        for s in range(seconds):
            written += fps * kb[qc.quality] * 1e3 + other_mb_min * 1e6 / 60
            qs.append(qc.update(s + 1, int(written)))
        return written, qs

    mission, qs = simulate(40)
    assert set(qs) == {90} and mission < 150e6
    hour, qs = simulate(3600)
    assert hour < 3e9 and min(qs) >= 40
    assert QualityControl(90, 40, rate_mb_per_min=None).update(1e6, 10**12) == 90
    with pytest.raises(ValueError):
        QualityControl(40, 90)


def _frame() -> np.ndarray:
    r = Renderer(RenderConfig(scene="office", seed=3), CameraModel.load(), load_marker())
    return r.render(make_T(R_from_rpy(math.pi, 0, 0), [0.0, 0.02, 0.8])).copy()


def test_image_compressor_keeps_stamps_and_passes_other_messages() -> None:
    comp = ImageCompressor("jpeg", 90)
    raw = encode(Image(stamp_ns=5, seq=9, trace={"exposure": 4, "image": 6}, data=_frame()),
                 pub_ns=77)
    out = comp("t/camera/image", raw, 77)
    m = decode(out, Image)
    assert m.encoding == "jpeg" and (m.stamp_ns, m.seq, m.trace) == (5, 9,
                                                                     {"exposure": 4, "image": 6})
    assert pub_ns_of(out) == 77 and len(out) < len(raw) / 10
    assert comp("t/camera/image", out, 77) is out  # already compressed: unchanged
    imu = encode(ImuSample(stamp_ns=1, accel_i=[0, 0, 9.8], gyro_i=[0, 0, 0], q_w_i=[1, 0, 0, 0]))
    assert comp("t/imu", imu, 1) is imu and comp("t/imu", imu, 1) is imu
    assert comp("t/junk", b"not a message", 1) == b"not a message"


def _recording(tmp_path: Path, decimate: dict[str, int]) -> Path:
    first = tmp_path / "r.mcap"
    rec = SplitRecorder(first, reserve_mb=0, metadata={"prefix": "duav",
                                                       "decimate": json.dumps(decimate)})
    for i in range(10):
        rec.write("duav/camera/image", _event(i), i + 1, i + 1)
        rec.write("duav/imu", _event(i), i + 1, i + 1)
    rec.close()
    return first


def test_replay_source_must_hold_the_keys_undecimated(tmp_path: Path) -> None:
    good = _recording(tmp_path, {})
    info = check_replay_source(good, ["duav/camera/image", "duav/imu"], "node 'camera_sim'")
    assert info.counts["duav/imu"] == 10
    with pytest.raises(RecordingError, match=r"no messages on \['duav/arm/state'\].*"
                       r"duav/camera/image \(10\)"):
        check_replay_source(good, ["duav/arm/state"], "node 'fri_bridge'")
    (tmp_path / "d").mkdir()
    dec = _recording(tmp_path / "d", {"duav/camera/image": 30})
    with pytest.raises(RecordingError, match=r"every Nth message of duav/camera/image \(N=30\)"):
        check_replay_source(dec, ["duav/camera/image"], "node 'camera_sim'")
    check_replay_source(dec, ["duav/imu"], "node 'drone_sim'")  # that key is whole


def test_a_damaged_piece_is_read_up_to_the_damage(tmp_path: Path) -> None:
    first = tmp_path / "c.mcap"
    rec = SplitRecorder(first, split_mb=0.2, chunk_size=16 * 1024, reserve_mb=0)
    for i in range(300):
        rec.write("k", _event(i), i + 1, i + 1)
    rec.close()
    last = rec.pieces[-1]
    data = last.read_bytes()
    last.write_bytes(data[: len(data) // 2])
    stats = RecordingStats()
    got = [decode(p, Event).data["n"] for _k, _l, _p, p in iter_recording(first, None, stats)]
    assert stats.truncated and last.name in stats.error
    assert got == list(range(len(got))) and 0 < len(got) < 300
    assert describe_recording(first).counts["k"] >= len(got) - 50


def test_seq_losses_counts_the_gaps_of_each_key_and_restarts_a_restarted_publisher(
        tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    first = tmp_path / "gaps.mcap"
    rec = SplitRecorder(first, split_mb=None, budget_mb=100, reserve_mb=0,
                        metadata={"prefix": "t", "decimate": "{}"})
    seqs = {"t/a": [1, 2, 3, 7, 8, 12], "t/b": [5, 6, 7, 1, 2, 4], "t/c": [1, 2, 3]}
    truth = {"t/a": 3 + 3, "t/b": 1, "t/c": 0}  # t/b's publisher restarted at 7 -> 1
    t = 1
    for key, ss in seqs.items():
        for s in ss:
            ev = Event(stamp_ns=t, node="x", text="e")
            object.__setattr__(ev, "seq", s)
            rec.write(key, encode(ev, pub_ns=t), t, t)
            t += 1
    rec.write("t/raw", rng.bytes(64), t, t)  # not a duav message: skipped, not an error
    rec.close()
    lost = seq_losses(first)
    assert {k: lost[k] for k in truth} == truth
    assert "t/raw" not in lost


def test_recording_losses_splits_camera_frames_from_the_small_messages(tmp_path: Path) -> None:
    from duav.bench.docking import recording_losses

    path = tmp_path / "run.mcap"
    rec = SplitRecorder(path, split_mb=None, budget_mb=100, reserve_mb=0,
                        metadata={"prefix": "duav", "decimate": "{}"})
    px = np.zeros((4, 6, 3), np.uint8)
    t = 1
    for s in [1, 2, 5, 6, 9]:  # 5 frames recorded, 4 missing
        img = Image(stamp_ns=t, seq=s, data=px, encoding="bgr8")
        rec.write("duav/camera/image", encode(img, pub_ns=t), t, t)
        t += 1
    for key, ss in {"duav/imu": [1, 2, 4], "duav/arm/state": [3, 4, 5, 8]}.items():
        for s in ss:
            ev = Event(stamp_ns=t, node="x", text="e")
            object.__setattr__(ev, "seq", s)
            rec.write(key, encode(ev, pub_ns=t), t, t)
            t += 1
    rec.close()
    assert recording_losses(path) == {"frames_recorded": 5, "frames_lost": 4, "small_lost": 3}
