"""A recorder fed faster than it can encode: behind, it stores camera frames raw (lossless,
no encode, uncompressed chunks) and catches up -- every frame is in the MCAP file, its
queue stays within its bound and nothing is shed; without that, the same feed sheds frames.

The feed goes through the node's real input queue (:class:`duav.runtime.node._Input`, the
recorder's bounds and ``bulk_bytes``) from a producer thread at the camera's pace, and the
consumer is the recorder's own per-message code (:class:`MessageRecorder`) with the real
JPEG path, slowed down (:meth:`ImageCompressor._encode`) as a loaded machine slows it.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.records import Chunk, Footer
from mcap.stream_reader import StreamReader

from duav.runtime.node import _Input
from duav.runtime.recording import (
    Backlog,
    ImageCompressor,
    McapRecorder,
    MessageRecorder,
    SplitRecorder,
    iter_recording,
)
from schemas import Image, ImuSample, decode, encode

MB = 2**20
CAM, IMU = "duav/camera/image", "duav/imu"


class SlowJpeg(ImageCompressor):
    """The real JPEG path, ``extra_s`` slower a frame (a recorder preempted mid-encode)."""

    def __init__(self, extra_s: float) -> None:
        super().__init__("jpeg", 90)
        self.extra_s = extra_s

    def _encode(self, msg: Image, pub_ns: int, optimize: bool | None = None) -> bytes:
        time.sleep(self.extra_s)
        return super()._encode(msg, pub_ns, optimize)


def _frame(i: int, rng: np.random.Generator) -> np.ndarray:
    f = np.full((480, 640, 3), 60, np.uint8)
    f[:, : 40 + 5 * i] = 200  # a bar that grows: each frame is different
    return f + rng.integers(0, 3, f.shape, dtype=np.uint8)  # sensor noise


def _run(tmp: Path, behind: bool, n_frames: int = 90, fps: float = 30.0,
         queue_mb: float = 48.0, behind_mb: float = 6.0) -> dict:
    """Feed ``n_frames`` 640x480 frames (0.9 MB) at ``fps`` and 200 Hz IMU samples through
    the queue; the consumer encodes < 7 frames/s.  Returns what happened."""
    path = tmp / f"rec-{behind}.mcap"
    rec = SplitRecorder(path, reserve_mb=0, metadata={"prefix": "duav"})
    images = SlowJpeg(extra_s=0.15)
    mrec = MessageRecorder(rec, images, Backlog(int(behind_mb * MB)) if behind else None)
    inp = _Input("keys0", "duav/**", None, lambda *a: None, False, max_queue=16384,
                 max_queue_bytes=int(queue_mb * MB), bulk_bytes=2**16)
    bell, done = threading.Event(), threading.Event()
    high = [0]
    rng = np.random.default_rng(7)
    frames = [_frame(i, rng) for i in range(n_frames)]

    def produce() -> None:
        try:
            feed()
        finally:
            done.set()
            bell.set()

    def feed() -> None:
        t0 = time.monotonic()
        imu_seq = 0
        for i, px in enumerate(frames):
            due = t0 + i / fps
            time.sleep(max(0.0, due - time.monotonic()))
            now = time.time_ns()
            for _ in range(int(200 / fps)):
                imu_seq += 1
                p = encode(ImuSample(stamp_ns=now, seq=imu_seq, accel_i=np.zeros(3),
                                     gyro_i=np.zeros(3), q_w_i=np.array([1.0, 0, 0, 0])),
                           pub_ns=now)
                inp.put((p, now, IMU))
            inp.put((encode(Image(stamp_ns=now, seq=i + 1, data=px), pub_ns=now), now, CAM))
            high[0] = max(high[0], inp.pending_bytes)
            bell.set()

    th = threading.Thread(target=produce)
    th.start()
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        item, _ = inp.pop() if inp.pending else (None, 0)
        if item is None:
            if done.is_set() and not inp.pending:
                break
            bell.wait(0.05)
            bell.clear()
            continue
        payload, recv_ns, key = item
        mrec.write(key, payload, recv_ns, inp.pending_bytes)
    th.join(5)
    rec.close()
    seqs = [decode(p).seq for k, _l, _p, p in iter_recording(path, [CAM])]
    return {"path": path, "seqs": seqs, "shed": inp.shed, "overflow": inp.overflow,
            "degraded": mrec.degraded.get(CAM, 0), "jpeg": len(images.encode_ms),
            "high_bytes": high[0], "max_seen": mrec.backlog.max_bytes if mrec.backlog else 0,
            "imu": rec.counts.get(IMU, 0), "frames": frames, "plain": rec.plain_chunks}


def test_behind_recorder_keeps_every_frame_raw_within_its_bound(tmp_path: Path) -> None:
    r = _run(tmp_path, behind=True)
    n = len(r["frames"])
    assert r["seqs"] == list(range(1, n + 1))  # every frame, in order
    assert r["shed"] == 0 and r["overflow"] == 0
    assert r["imu"] == n * int(200 / 30)  # every small message
    assert r["degraded"] > 0 and r["jpeg"] > 0  # behind for a while, then caught up
    assert r["degraded"] + r["jpeg"] == n
    assert r["plain"] > 0  # the raw frames' chunks were written uncompressed
    assert r["high_bytes"] < 48 * MB  # never at the hard bound
    # raw frames are the pixels sent, exactly; the JPEG ones within JPEG's tolerance
    by_seq = {}
    for _k, _l, _p, payload in iter_recording(r["path"], [CAM]):
        m = decode(payload)
        by_seq[m.seq] = m
    for seq, m in by_seq.items():
        sent = r["frames"][seq - 1]
        if m.encoding == "bgr8":
            assert np.array_equal(m.pixels(), sent)
        else:
            assert m.encoding == "jpeg"
            err = np.abs(m.pixels().astype(int) - sent.astype(int))
            assert err.mean() < 3.0


def test_same_feed_without_the_raw_path_sheds_frames(tmp_path: Path) -> None:
    r = _run(tmp_path, behind=False)
    assert r["shed"] > 0  # the feed really outpaces the encoder
    assert len(r["seqs"]) == len(r["frames"]) - r["shed"]
    assert r["degraded"] == 0


def test_backlog_hysteresis() -> None:
    b = Backlog(100)
    states = [b.update(x) for x in (0, 99, 100, 80, 51, 50, 60, 99, 120, 10)]
    assert states == [False, False, True, True, True, False, False, False, True, False]
    assert b.episodes == 2 and b.max_bytes == 120


def test_incompressible_payload_gets_an_uncompressed_chunk(tmp_path: Path) -> None:
    """Chunks holding a raw frame are stored without zstd; the others keep it."""
    path = tmp_path / "c.mcap"
    w = McapRecorder(path, chunk_size=1 * MB, compression="zstd")
    rng = np.random.default_rng(1)
    small = [bytes(200) for _ in range(2000)]
    for i, p in enumerate(small[:1000]):
        w.write("duav/imu", p, i, i)  # ~0.2 MB: compressed chunk(s)
    raw = rng.integers(0, 255, 2 * MB, dtype=np.uint8).tobytes()
    w.write("duav/camera/image", raw, 1000, 1000, incompressible=True)
    for i, p in enumerate(small[1000:]):
        w.write("duav/imu", p, 2000 + i, 2000 + i)
    w.close()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    comps = [(c.compression, c.uncompressed_size) for c in summary.chunk_indexes]
    plain = [c for c in comps if c[0] == ""]
    assert len(plain) == 1 and plain[0][1] > 2 * MB  # the raw frame's chunk
    assert all(c[0] == "zstd" for c in comps if c[1] < 2 * MB) and len(comps) >= 2
    assert w.plain_chunks == 1
    crcs = {}
    with open(path, "rb") as f:
        for rec in StreamReader(f, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                crcs[rec.compression] = crcs.get(rec.compression, []) + [rec.uncompressed_crc]
    assert crcs[""] == [0]  # no CRC over the raw frame ("none" in MCAP)
    assert all(c != 0 for c in crcs["zstd"])  # every other chunk keeps its CRC
    with open(path, "rb") as f:  # and the whole file reads with CRC validation on
        reader = make_reader(f, validate_crcs=True)
        n = sum(1 for _ in reader.iter_messages())
    assert n == 2001
    got = [p for k, _l, _p, p in iter_recording(path) if k == "duav/camera/image"]
    assert got == [raw]


def test_last_chunk_raw_at_close_keeps_the_summary_crc(tmp_path: Path) -> None:
    path = tmp_path / "last.mcap"
    w = McapRecorder(path, chunk_size=4 * MB, compression="zstd")
    w.write("duav/imu", bytes(100), 1, 1)
    w.write("duav/camera/image", bytes(range(256)) * 4096, 2, 2, incompressible=True)
    w.close()  # the raw frame's chunk is still open: closed uncompressed, CRCs back on
    assert w.plain_chunks == 1
    with open(path, "rb") as f:
        recs = list(StreamReader(f, emit_chunks=True).records)
    chunks = [r for r in recs if isinstance(r, Chunk)]
    assert [c.compression for c in chunks] == [""]
    footer = [r for r in recs if isinstance(r, Footer)][0]
    assert footer.summary_crc != 0
    with open(path, "rb") as f:
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == 2


def test_raw_allowance_bounds_the_disk_then_frames_are_encoded(tmp_path: Path) -> None:
    """Behind for 5 frames with room for 2 raw ones: 2 raw, then 3 JPEG (counted)."""
    rec = SplitRecorder(tmp_path / "a.mcap", reserve_mb=0)
    rng = np.random.default_rng(3)
    payloads = [encode(Image(stamp_ns=i + 1, seq=i + 1, data=_frame(i, rng)), pub_ns=i + 1)
                for i in range(5)]
    mrec = MessageRecorder(rec, ImageCompressor("jpeg", 90), Backlog(1 * MB),
                           raw_max_bytes=2 * len(payloads[0]) + 10)
    for i, p in enumerate(payloads):
        assert mrec.write(CAM, p, i + 1, backlog_bytes=5 * MB)  # behind all along
    rec.close()
    assert mrec.degraded == {CAM: 2} and mrec.raw_refused == 3
    assert mrec.images is not None and mrec.images.degraded_bytes == 2 * len(payloads[0])
    encs = [decode(p).encoding for _k, _l, _p, p in iter_recording(rec.path)]
    assert encs == ["bgr8", "bgr8", "jpeg", "jpeg", "jpeg"]


def test_the_raw_allowance_is_regained_at_its_rate_up_to_its_size(tmp_path: Path) -> None:
    """A token bucket of 2 frames (and 10 bytes) regaining one frame a second of receipt
    time, behind all along: raw, raw, then JPEG until a frame's worth is back; after a long
    quiet spell two raw frames again, not more (the bucket is full, not overfull)."""
    rec = SplitRecorder(tmp_path / "b.mcap", reserve_mb=0)
    rng = np.random.default_rng(4)
    t_s = [0.0, 0.1, 0.2, 1.25, 1.3, 100.0, 100.001, 100.002]
    payloads = [encode(Image(stamp_ns=i + 1, seq=i + 1, data=_frame(i, rng)), pub_ns=i + 1)
                for i in range(len(t_s))]
    n = len(payloads[0])
    assert all(len(p) == n for p in payloads)
    mrec = MessageRecorder(rec, ImageCompressor("jpeg", 90), Backlog(1 * MB),
                           raw_max_bytes=2 * n + 10, raw_rate_bytes_per_s=float(n))
    t0_ns = 10**18
    for i, (p, t) in enumerate(zip(payloads, t_s, strict=True)):
        assert mrec.write(CAM, p, t0_ns + int(t * 1e9), backlog_bytes=5 * MB)
        raw_bytes = mrec.images.degraded_bytes if mrec.images is not None else 0
        assert raw_bytes <= 2 * n + 10 + n * t, (i, raw_bytes)  # the bucket's bound
    rec.close()
    encs = [decode(p).encoding for _k, _l, _p, p in iter_recording(rec.path)]
    assert encs == ["bgr8", "bgr8", "jpeg", "bgr8", "jpeg", "bgr8", "bgr8", "jpeg"]
    assert mrec.degraded == {CAM: 5} and mrec.raw_refused == 3


def test_behind_with_the_raw_allowance_spent_a_jpeg_skips_the_optimising_pass(
        tmp_path: Path) -> None:
    """At q40 (below JPEG_OPTIMIZE_BELOW) a frame normally gets optimised Huffman tables (a
    second pass); behind with no raw allowance left it is encoded in one pass: the same
    pixels, a few more bytes, about half the encode -- and counted."""
    from schemas.image import JPEG_OPTIMIZE_BELOW, encode_pixels

    assert JPEG_OPTIMIZE_BELOW > 40
    rng = np.random.default_rng(5)
    frames = [_frame(i, rng) for i in range(3)]
    payloads = [encode(Image(stamp_ns=i + 1, seq=i + 1, data=f), pub_ns=i + 1)
                for i, f in enumerate(frames)]
    rec = SplitRecorder(tmp_path / "h.mcap", reserve_mb=0)
    mrec = MessageRecorder(rec, ImageCompressor("jpeg", 40), Backlog(1 * MB), raw_max_bytes=0)
    assert mrec.write(CAM, payloads[0], 1, backlog_bytes=0)  # not behind: optimised
    assert mrec.write(CAM, payloads[1], 2, backlog_bytes=5 * MB)  # behind, nothing raw left
    assert mrec.write(CAM, payloads[2], 3, backlog_bytes=5 * MB)
    rec.close()
    assert mrec.images is not None and mrec.images.hurried == 2 and mrec.raw_refused == 2
    got = [decode(p, Image).data.tobytes() for _k, _l, _p, p in iter_recording(rec.path)]
    assert got[0] == encode_pixels(frames[0], "jpeg", 40, optimize=True).tobytes()
    for f, g in zip(frames[1:], got[1:], strict=True):
        one_pass = encode_pixels(f, "jpeg", 40, optimize=False).tobytes()
        assert g == one_pass != encode_pixels(f, "jpeg", 40, optimize=True).tobytes()


def test_the_rate_control_counts_raw_frames_beyond_the_buckets_first_fill(
        tmp_path: Path) -> None:
    """The raw allowance's first fill is outside the JPEG rate; what the bucket regains is
    inside it, so a run that is often behind keeps its long-term disk rate."""
    rec = SplitRecorder(tmp_path / "r.mcap", reserve_mb=0)
    rng = np.random.default_rng(6)
    payloads = [encode(Image(stamp_ns=i + 1, seq=i + 1, data=_frame(i, rng)), pub_ns=i + 1)
                for i in range(4)]
    n = len(payloads[0])
    mrec = MessageRecorder(rec, ImageCompressor("jpeg", 90), Backlog(1 * MB),
                           raw_max_bytes=2 * n, raw_rate_bytes_per_s=float(n))
    assert mrec.rate_counted_bytes(10_000) == 10_000  # nothing raw yet
    t0_ns = 10**18
    for i, p in enumerate(payloads):  # one a second, behind: all four raw (2 + 1/s regained)
        assert mrec.write(CAM, p, t0_ns + i * 10**9, backlog_bytes=5 * MB)
    assert mrec.degraded == {CAM: 4}
    written = rec.bytes
    assert mrec.rate_counted_bytes(written) == written - 2 * n  # the first fill only
    rec.close()
    unlimited = MessageRecorder(SplitRecorder(tmp_path / "u.mcap", reserve_mb=0),
                                ImageCompressor("jpeg", 90), Backlog(1 * MB))
    assert unlimited.write(CAM, payloads[0], t0_ns, backlog_bytes=5 * MB)
    assert unlimited.rate_counted_bytes(5 * n) == 4 * n  # no limit: every raw byte outside
    unlimited.rec.close()


class SlowRawDisk(SplitRecorder):
    """A disk on which a raw frame's write costs ``raw_s`` (as much as an encode, or more)."""

    def __init__(self, path: Path, raw_s: float) -> None:
        super().__init__(path, reserve_mb=0)
        self.raw_s = raw_s

    def write(self, key: str, payload: bytes, log_time_ns: int, publish_time_ns: int,
              incompressible: bool = False) -> bool:
        if incompressible:
            time.sleep(self.raw_s)
        return super().write(key, payload, log_time_ns, publish_time_ns, incompressible)


def _behind_run(rec: SplitRecorder, images: ImageCompressor, ratio: float | None,
                n_before: int = 6, n_behind: int = 40) -> MessageRecorder:
    """``n_before`` frames encoded normally, then ``n_behind`` with the recorder behind."""
    rng = np.random.default_rng(8)
    mrec = MessageRecorder(rec, images, Backlog(1 * MB), raw_cost_ratio=ratio)
    for i in range(n_before + n_behind):
        p = encode(Image(stamp_ns=i + 1, seq=i + 1, data=_frame(i % 8, rng)), pub_ns=i + 1)
        assert mrec.write(CAM, p, i + 1, backlog_bytes=0 if i < n_before else 5 * MB)
    rec.close()
    return mrec


def test_behind_on_a_disk_as_slow_as_the_encode_frames_are_encoded_not_raw(
        tmp_path: Path) -> None:
    """Raw frames that take longer to store than encoded ones do not help a recorder catch up:
    after the first four (measured) it encodes, storing one frame in 30 raw to re-measure."""
    mrec = _behind_run(SlowRawDisk(tmp_path / "s.mcap", raw_s=0.05),
                       ImageCompressor("jpeg", 90), 0.7)
    assert mrec.costs.ratio() > 0.7
    # frames 1-4 behind raw (too few samples to judge), 5-33 encoded, 34 raw (the probe), 35-40
    assert mrec.degraded == {CAM: 5} and mrec.raw_not_cheaper == 35
    encs = [decode(p).encoding for _k, _l, _p, p in iter_recording(mrec.rec.path)]
    assert encs == ["jpeg"] * 6 + ["bgr8"] * 4 + ["jpeg"] * 29 + ["bgr8"] + ["jpeg"] * 6
    assert mrec.images is not None and mrec.images.hurried == 35


def test_behind_with_raw_the_cheaper_way_every_frame_is_raw(tmp_path: Path) -> None:
    """The encode slowed (a loaded machine), the disk not: raw stays the way to catch up; and
    with the check off (None) raw is chosen even on the slow disk."""
    fast = _behind_run(SplitRecorder(tmp_path / "f.mcap", reserve_mb=0), SlowJpeg(0.05), 0.7)
    assert fast.costs.ratio() < 0.7
    assert fast.degraded == {CAM: 40} and fast.raw_not_cheaper == 0
    off = _behind_run(SlowRawDisk(tmp_path / "o.mcap", raw_s=0.05),
                      ImageCompressor("jpeg", 90), None)
    assert off.degraded == {CAM: 40} and off.raw_not_cheaper == 0
