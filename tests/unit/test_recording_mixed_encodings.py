"""A recording whose camera key holds JPEG frames and raw ones (the recorder was behind for a
while): every reader takes both -- replay (as recorded and decoded to bgr8), the CSV export
and the Foxglove export -- with the right pixels (raw exact, JPEG within its tolerance)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader

from duav.runtime.recording import (
    Backlog,
    ImageCompressor,
    MessageRecorder,
    SplitRecorder,
    describe_recording,
    export_csv,
    iter_recording,
    raw_image_payload,
)
from duav.runtime.replay import Cursor
from duav.view.convert import IMAGE, ViewConfig
from duav.view.export import export_foxglove
from duav.view.wsclient import protobuf_decoder
from schemas import Image, decode, encode

T0 = 1_800_000_000_000_000_000
CAM = "duav/camera/image"
N = 12
BEHIND = {3, 4, 5, 9}  # frames written while the recorder was behind: stored raw


def _frames() -> list[np.ndarray]:
    rng = np.random.default_rng(5)
    out = []
    for i in range(N):
        f = np.full((360, 640, 3), 50 + 10 * i, np.uint8)
        cv2.circle(f, (100 + 30 * i, 180), 40, (0, 220, 255), -1)
        out.append(f + rng.integers(0, 3, f.shape, dtype=np.uint8))
    return out


def _record(path: Path, frames: list[np.ndarray]) -> Path:
    rec = SplitRecorder(path, reserve_mb=0, metadata={
        "graph": "docking-sim", "prefix": "duav", "decimate": json.dumps({})})
    mrec = MessageRecorder(rec, ImageCompressor("jpeg", 90), Backlog(10 * 2**20))
    for i, px in enumerate(frames):
        ns = T0 + i * 66_666_667
        backlog = 20 * 2**20 if i in BEHIND else 0  # the bytes queued behind this frame
        assert mrec.write(CAM, encode(Image(stamp_ns=ns, seq=i + 1, data=px), pub_ns=ns), ns,
                          backlog)
    rec.close()
    assert mrec.degraded == {CAM: len(BEHIND)}
    return path


def _mae(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean(np.abs(a.astype(int) - b.astype(int))))


def _close(px: np.ndarray, i: int, frames: list[np.ndarray], tol: float) -> bool:
    """``px`` is frame ``i`` within ``tol`` DN on average, and nearer to it than to any other
    next to it by 3x (the frames differ by 10 DN of background and the circle's place)."""
    mine = _mae(px, frames[i])
    others = [_mae(px, frames[j]) for j in (i - 1, i + 1) if 0 <= j < len(frames)]
    return mine < tol and all(mine * 3 < x for x in others)


def _check(seq: int, m: Image, frames: list[np.ndarray]) -> None:
    sent = frames[seq - 1]
    px = m.pixels()
    assert px.shape == sent.shape
    if seq - 1 in BEHIND:
        assert np.array_equal(px, sent)
    else:
        assert _close(px, seq - 1, frames, 2.5)  # JPEG q90: noise and 4:2:0 edges


def test_the_recording_holds_both_encodings(tmp_path: Path) -> None:
    frames = _frames()
    path = _record(tmp_path / "mixed.mcap", frames)
    enc = {decode(p).seq: decode(p).encoding for _k, _l, _p, p in iter_recording(path)}
    assert enc == {i + 1: ("bgr8" if i in BEHIND else "jpeg") for i in range(N)}
    assert describe_recording(path).counts == {CAM: N}


def test_replay_yields_every_frame_with_the_right_pixels(tmp_path: Path) -> None:
    frames = _frames()
    path = _record(tmp_path / "mixed.mcap", frames)
    cur = Cursor(str(path), [CAM])
    got = []
    while cur.pending is not None:
        got.append(cur.pending[2])
        cur.advance()
    assert len(got) == N
    for payload in got:  # images: keep (the replay publishes them as recorded)
        m = decode(payload, Image)
        _check(m.seq, m, frames)
    for payload in got:  # images: bgr8 (decoded to raw pixels for the consumer)
        m = decode(raw_image_payload(payload), Image)
        assert m.encoding == "bgr8"
        _check(m.seq, m, frames)


def test_csv_and_foxglove_exports_take_every_frame(tmp_path: Path) -> None:
    frames = _frames()
    path = _record(tmp_path / "mixed.mcap", frames)
    csvs = export_csv(path, tmp_path / "csv")
    assert len((csvs[CAM]).read_text().splitlines()) == N + 1  # header + every frame
    out = tmp_path / "mixed.foxglove.mcap"
    stats = export_foxglove(path, out, ViewConfig(image_hz=30.0, image_scale=1.0))
    assert stats.written.get(IMAGE) == N
    shown = []
    with open(out, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=[IMAGE]):
            assert schema is not None and channel.topic == IMAGE
            img = protobuf_decoder(schema.name, schema.data)(message.data)
            assert img.format == "jpeg"  # a raw frame is JPEG-encoded for the viewer
            shown.append(cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR))
    assert len(shown) == N
    for i, px in enumerate(shown):
        assert _close(px, i, frames, 3.0)  # raw or JPEG: JPEG-encoded (again) for the view
