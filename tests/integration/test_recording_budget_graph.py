"""Recording end to end through the launcher: recorded camera frames replayed as the camera
delivered them (same payloads, same pace), recorded again in split pieces, and the disk
budget's warning in the status line and the summary -- then the budget reached.

The source is a known recording (tests/fixtures/recording.py: 59 JPEG q90 frames in 4 s at
15 fps, ~95 kB each); each run lasts the recording's 4 s plus the graph's start and stop.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from duav.runtime.recording import iter_recording, recording_pieces
from schemas import decode
from tests.conftest import free_port, run_launcher, write_graph
from tests.fixtures.recording import make_recording

pytestmark = pytest.mark.integration
IMAGE = "duav/camera/image"


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_recording(tmp_path_factory.mktemp("src") / "mission.mcap", seconds=4.0, fps=15)


def _frames(path: Path) -> list[tuple[int, bytes]]:
    return [(log_ns, payload) for _k, log_ns, _p, payload in iter_recording(path, [IMAGE])]


def _by_stamp(frames: list[tuple[int, bytes]]) -> dict[int, tuple[int, bytes]]:
    return {decode(p).stamp_ns: (t, p) for t, p in frames}


def _status_lines(log: str) -> list[str]:
    """The launcher's periodic status lines (``... | node:rate ...``)."""
    return [line for line in log.splitlines() if " | camera_sim:" in line]


def _run(source: Path, tmp: Path, replay_images: str = "keep",
         **recorder: object) -> tuple[Path, str]:
    out = tmp / "again.mcap"
    replay = {"id": "camera_sim", "run": "replay", "outputs": {"image": "camera/image"},
              "params": {"file": str(source), "keys": ["camera/image"], "images": replay_images,
                         "stop_graph_at_end": True, "linger_s": 1.0}}
    rec = {"id": "recorder", "run": "recorder",
           "params": {"chunk_size": 262144, "rate_mb_per_min": None, **recorder}}
    g = write_graph(tmp / "g.yaml", [replay, rec], free_port(), prefix="duav",
                    recording={"enabled": True})
    r = run_launcher(str(g), "--record", str(out), "--status-period", "0.5", "--duration", "40",
                     timeout=90)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "every node finished" in r.stderr, r.stderr[-2000:]  # the replay ended the graph
    return out, r.stderr


def test_replayed_frames_come_as_recorded_in_pieces_and_the_budget_warns(
        source: Path, tmp_path: Path) -> None:
    src = _frames(source)
    src_mb = sum(len(p) for _t, p in src) / 1e6
    # split at 1 MB; warn from half of a budget 1.6 x the frames: near, never reached
    out, log = _run(source, tmp_path, split_mb=1.0, budget_mb=round(1.6 * src_mb, 2),
                    warn_fraction=0.5)
    got = _frames(out)
    # Every frame (images travel at bulk priority, dropped first under congestion: at most
    # one of 59), in order, the payload as recorded (JPEG bytes, stamp, seq, trace)
    s_src, s_got = _by_stamp(src), _by_stamp(got)
    assert len(got) >= len(src) - 1 and list(s_got) == [s for s in s_src if s in s_got]
    assert all(s_got[s][1] == s_src[s][1] for s in s_got)
    assert decode(got[0][1]).encoding == "jpeg"
    # ... at the camera's pace: each frame when it was due on the recording's clock (the
    # recorder's receipt times jitter with the load; they do not drift)
    lag_ms = np.array([s_got[s][0] - s_src[s][0] for s in s_got]) / 1e6
    late_ms = np.abs(lag_ms - np.median(lag_ms))
    assert np.median(late_ms) < 10.0 and np.percentile(late_ms, 90) < 50.0, late_ms
    first, last = next(iter(s_got)), next(reversed(s_got))
    span_src = (s_src[last][0] - s_src[first][0]) / 1e9
    span_got = (s_got[last][0] - s_got[first][0]) / 1e9
    assert abs(span_got - span_src) < 0.02 * span_src + 0.05, (span_src, span_got)
    # split into complete pieces, read back as one recording
    pieces = recording_pieces(out)
    assert len(pieces) >= 3 and all(p.stat().st_size < 1.6e6 for p in pieces[:-1]), pieces
    # the budget in the status line while it runs (the recorder updates it every second):
    # first the size, then the warning; and the warning in the summary
    status = _status_lines(log)
    plain = [i for i, line in enumerate(status) if " rec " in f" {line}" and "/" in line]
    warned = [i for i, line in enumerate(status) if "REC " in line and "MB budget" in line]
    assert plain and warned and plain[0] < warned[0], status
    assert "WARNING: REC " in log and "BUDGET REACHED" not in log, log[-2000:]


def test_a_reached_budget_stops_the_recording_and_says_so(source: Path,
                                                          tmp_path: Path) -> None:
    """The replay decodes the frames to raw pixels as the camera published them (images:
    bgr8), the recorder keeps them raw (2.76 MB each): a 12 MB budget is reached at once."""
    src = _frames(source)
    out, log = _run(source, tmp_path, replay_images="bgr8", images="raw", budget_mb=12.0)
    got = _frames(out)
    assert 0 < len(got) < len(src)
    s_src = _by_stamp(src)
    for _t, raw in got:  # whole frames, each the recorded one decoded
        m = decode(raw)
        j = decode(s_src[m.stamp_ns][1])
        assert m.encoding == "bgr8" and (m.seq, m.trace) == (j.seq, j.trace)
        assert np.array_equal(m.pixels(), j.pixels())  # the JPEG decoded, nothing else
    assert sum(p.stat().st_size for p in recording_pieces(out)) <= 12e6
    assert any("REC BUDGET REACHED" in line for line in _status_lines(log)), log[-2000:]
    assert "WARNING: recording budget reached: recording stopped early" in log, log[-2000:]


def test_rate_control_lowers_the_jpeg_quality_while_recording(source: Path,
                                                              tmp_path: Path) -> None:
    """Raw frames (the replay decodes them, as camera_sim sends them) stored as JPEG with a
    rate far below what q90 needs and no burst allowance: the quality steps down from q90
    during the run, and the later frames are smaller."""
    out, log = _run(source, tmp_path, replay_images="bgr8", rate_mb_per_min=0.5,
                    burst_mb=0.0, jpeg_quality_min=40)
    assert "JPEG quality 90 -> 85" in log, log[-2000:]
    # (frames the recorder stored raw while behind, if any, are not the rate control's)
    sizes = [len(p) for _t, p in _frames(out) if decode(p).encoding == "jpeg"]
    assert len(sizes) >= 50 and np.median(sizes[-10:]) < 0.8 * np.median(sizes[:5]), sizes
