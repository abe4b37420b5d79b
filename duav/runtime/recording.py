"""MCAP recordings: the writer the recorder node uses, a tolerant reader, CSV export.

One MCAP channel per Zenoh key (topic = the full key), message encoding
``msgpack`` (the duav codec, see :mod:`schemas.codec`), log time = receipt time
and publish time = the publisher's stamp.  The writer is chunked (zstd by default):
a crash loses at most the chunk being filled.  The reader reads a truncated file up
to the damage and says so.

A recording may be split into pieces, as rosbag2 splits a bag: ``RUN.mcap`` (the
first), then ``RUN_001.mcap``, ``RUN_002.mcap``... each a complete MCAP file of its own
(a new piece starts when the current one exceeds ``split_mb`` or ``split_s``).  Every
reader here (:func:`iter_recording`, the report, replay) takes the first piece's path
and reads the pieces in order.  Every piece carries a ``duav`` metadata record: graph,
prefix, recording name, piece index, the recorder's decimation and image encoding --
:func:`describe_recording` reads them (replay refuses decimated keys from it).

``python -m duav.runtime.recording export RUN.mcap [--out DIR]`` writes one CSV per
key (the thesis logger's output, for MATLAB or pandas).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import shutil
import sys
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from fnmatch import fnmatchcase
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas import DecodeError, Image, decode, encode
from schemas.codec import decode_header, pub_ns_of
from schemas.image import COMPRESSED_ENCODINGS, encode_pixels

MESSAGE_ENCODING = "msgpack"
_WRITER_COMPRESSION = "_Writer__compression"  # mcap.writer.Writer's chunk compression
_WRITER_CRCS = "_Writer__enable_crcs"  # ...and whether it computes chunk (and summary) CRCs


class RecordingError(ValueError):
    """A file that is not a readable MCAP recording."""


def key_matches(key: str, patterns: Iterable[str]) -> bool:
    """Zenoh-like matching: ``**`` any number of chunks, ``*`` one chunk."""
    return any(pat == "**" or fnmatchcase(key, pat.replace("**", "*")) for pat in patterns)


class McapRecorder:
    """Writes payloads to one MCAP file, a channel per key, counting per key."""

    def __init__(self, path: Path, chunk_size: int = 4 * 2**20,
                 compression: str = "zstd", metadata: dict[str, str] | None = None) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed in close()
        comp = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4,
                "zstd": CompressionType.ZSTD}[compression]
        self._w = Writer(self._f, chunk_size=chunk_size, compression=comp)
        self._comp = comp
        # The chunk compression (and CRC) is switched off for a chunk that holds an
        # incompressible payload (a raw camera frame stored because the recorder fell behind:
        # zstd would take ~5x the JPEG encode on it for ~20 %).  mcap's Writer has one
        # compression for every chunk and reads it when it closes a chunk; these are its
        # private attributes, so without them (another mcap version) every chunk keeps the
        # configured compression (tests/unit/test_recorder_behind.py notices).
        self._can_switch = hasattr(self._w, _WRITER_COMPRESSION) and \
            hasattr(self._w, _WRITER_CRCS) and comp != CompressionType.NONE
        self._plain_chunk = False  # the open chunk will be written uncompressed
        self.plain_chunks = 0  # chunks written uncompressed for an incompressible payload
        self._w.start(profile="duav", library="duav")
        if metadata:
            self._w.add_metadata("duav", metadata)
        self._channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.bytes = 0
        self._closed = False

    def write(self, key: str, payload: bytes, log_time_ns: int, publish_time_ns: int,
              incompressible: bool = False) -> None:
        """Add one message; ``incompressible``: the chunk it lands in is not compressed."""
        ch = self._channels.get(key)
        if ch is None:
            ch = self._w.register_channel(topic=key, message_encoding=MESSAGE_ENCODING,
                                          schema_id=0)
            self._channels[key] = ch
        n = self.counts.get(key, 0)
        if incompressible and self._can_switch and not self._plain_chunk:
            self._plain(True)
        at = self._f.tell()
        self._w.add_message(ch, log_time=log_time_ns, data=payload,
                            publish_time=publish_time_ns, sequence=n)
        if self._plain_chunk and self._f.tell() != at:  # that chunk is written: back to normal
            self._plain(False)
            self.plain_chunks += 1
        self.counts[key] = n + 1
        self.bytes += len(payload)

    def _plain(self, on: bool) -> None:
        """The open chunk written uncompressed and without its CRC (on) or as configured.

        The CRC of a raw frame's chunk is skipped as its compression is: zlib.crc32 over
        ~2.7 MB costs ~0.6 ms, a fifth of the raw path (an MCAP CRC of 0 means "none";
        readers skip the check).  The summary keeps its CRC (see :meth:`close`)."""
        setattr(self._w, _WRITER_COMPRESSION, CompressionType.NONE if on else self._comp)
        setattr(self._w, _WRITER_CRCS, not on)
        self._plain_chunk = on

    @property
    def file_bytes(self) -> int:
        """Bytes on disk so far (the open chunk is not counted until it is flushed)."""
        return self._f.tell() if not self._closed else self.path.stat().st_size

    def close(self) -> None:
        if self._closed:
            return
        if self._plain_chunk:  # the last chunk: uncompressed, but the CRCs (summary) back on
            setattr(self._w, _WRITER_CRCS, True)
            self.plain_chunks += 1
        self._w.finish()
        self._f.flush()
        self._f.close()
        self._closed = True


def piece_path(first: Path, index: int) -> Path:
    """Path of piece ``index`` of the recording whose first piece is ``first`` (0 = first)."""
    return first if index == 0 else first.with_name(f"{first.stem}_{index:03d}{first.suffix}")


def recording_pieces(path: str | Path) -> list[Path]:
    """The files of a recording, in order: ``RUN.mcap``, ``RUN_001.mcap``, ...

    ``path`` is the first piece (or a folder: its ``*.mcap`` files in name order).  A path
    that does not exist is returned as is (the reader then says it cannot open it).
    """
    p = Path(path)
    if p.is_symlink():  # e.g. runs/<graph>-latest.mcap -> the newest recording's first piece
        p = p.resolve()
    if p.is_dir():
        return sorted(p.glob("*.mcap"))
    pat = re.compile(rf"^{re.escape(p.stem)}_(\d{{3,}}){re.escape(p.suffix)}$")
    rest = []
    if p.parent.is_dir():
        for q in p.parent.iterdir():
            m = pat.match(q.name)
            if m:
                rest.append((int(m.group(1)), q))
    return [p, *(q for _, q in sorted(rest))]


def link_latest(target: Path, link: Path) -> None:
    """Point the symlink ``link`` at ``target`` (relative, replaced atomically; best effort)."""
    tmp = link.with_name(link.name + ".tmp")
    try:
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(target.name if target.parent.resolve() == link.parent.resolve()
                       else target.resolve())
        tmp.replace(link)
    except OSError:
        return


@dataclass
class BudgetStatus:
    """Where a recording stands against its disk budget (the recorder's health extra)."""

    bytes: int
    budget_bytes: int
    mb_per_min: float
    state: str  # ok, near (>= warn_fraction), full (recording stopped)
    min_left: float | None  # at the current rate; None when the rate is not known yet

    def line(self) -> str:
        mb, budget = self.bytes / 1e6, self.budget_bytes / 1e6
        left = f", ~{self.min_left:.0f} min left" if self.min_left is not None else ""
        if self.state == "full":
            return f"REC BUDGET REACHED {mb:.0f}/{budget:.0f} MB: recording stopped"
        if self.state == "near":
            return f"REC {100 * mb / budget:.0f}% of {budget:.0f} MB budget{left}"
        rate = f" ({self.mb_per_min:.0f} MB/min{left})" if math.isfinite(self.mb_per_min) else ""
        return f"rec {mb:.0f}/{budget:.0f} MB{rate}"


class SplitRecorder:
    """A recording in pieces within a total disk budget.

    Parameters
    ----------
    path : the first piece (``RUN.mcap``); pieces follow as ``RUN_001.mcap``...
    split_mb, split_s : start a new piece beyond this size (MB, 1e6 bytes) or duration (s);
        None: no limit.
    budget_mb : total size of all pieces; at ``warn_fraction`` of it the status says so
        (state ``near``); when a write would pass it the recording stops (state ``full``)
        and later messages are counted in ``dropped``, never written.  The free disk space
        also limits the budget (minus ``reserve_mb``).
    """

    def __init__(self, path: Path, *, split_mb: float | None = 512.0,
                 split_s: float | None = None, budget_mb: float = 3000.0,
                 warn_fraction: float = 0.8, reserve_mb: float = 500.0,
                 chunk_size: int = 4 * 2**20, compression: str = "zstd",
                 metadata: dict[str, str] | None = None) -> None:
        self.first = path
        self.split_bytes = int(split_mb * 1e6) if split_mb else None
        self.split_ns = int(split_s * 1e9) if split_s else None
        self.warn_fraction = warn_fraction
        self._chunk, self._comp = chunk_size, compression
        self._meta = dict(metadata or {})
        self._meta.setdefault("recording", path.stem)
        path.parent.mkdir(parents=True, exist_ok=True)
        free = shutil.disk_usage(path.parent).free
        self.budget_bytes = int(min(budget_mb * 1e6, max(0.0, free - reserve_mb * 1e6)))
        self.budget_limited_by_disk = self.budget_bytes < int(budget_mb * 1e6)
        self.pieces: list[Path] = []
        self.closed_bytes = 0
        self._closed_plain = 0
        self.counts: dict[str, int] = {}
        self.dropped = 0
        self.full = False
        self._rate: list[tuple[float, int]] = []  # (monotonic s, bytes) samples, ~30 s
        self._piece_t0: int | None = None
        self._cur: McapRecorder | None = None
        self._open(0)

    @property
    def path(self) -> Path:
        return self.first

    def _open(self, index: int) -> None:
        p = piece_path(self.first, index)
        self._cur = McapRecorder(p, self._chunk, self._comp, {**self._meta, "piece": str(index)})
        self.pieces.append(p)
        self._piece_t0 = None

    @property
    def bytes(self) -> int:
        return self.closed_bytes + (self._cur.file_bytes if self._cur is not None else 0)

    def write(self, key: str, payload: bytes, log_time_ns: int, publish_time_ns: int,
              incompressible: bool = False) -> bool:
        """Write one message; False if the budget is reached (the message is dropped).
        ``incompressible``: its chunk is stored uncompressed (see :class:`McapRecorder`)."""
        if self.full or self._cur is None:
            self.dropped += 1
            return False
        if self.bytes + len(payload) + self._chunk > self.budget_bytes:
            # Stop before the open chunk could push the files past the budget.
            self.full = True
            self.dropped += 1
            self._close_current()
            return False
        cur = self._cur
        if self._piece_t0 is None:
            self._piece_t0 = log_time_ns
        elif ((self.split_bytes and cur.file_bytes >= self.split_bytes)
              or (self.split_ns and log_time_ns - self._piece_t0 >= self.split_ns)):
            self._close_current()
            self._open(len(self.pieces))
            cur = self._cur
            assert cur is not None
            self._piece_t0 = log_time_ns
        cur.write(key, payload, log_time_ns, publish_time_ns, incompressible)
        self.counts[key] = self.counts.get(key, 0) + 1
        return True

    @property
    def plain_chunks(self) -> int:
        """Chunks written uncompressed (raw frames stored while behind), the open piece's."""
        return self._closed_plain + (self._cur.plain_chunks if self._cur is not None else 0)

    def _close_current(self) -> None:
        if self._cur is not None:
            self._cur.close()
            self.closed_bytes += self._cur.file_bytes
            self._closed_plain += self._cur.plain_chunks
            self._cur = None

    def status(self, now_s: float | None = None) -> BudgetStatus:
        now = time.monotonic() if now_s is None else now_s
        b = self.bytes
        self._rate.append((now, b))
        while len(self._rate) > 2 and now - self._rate[0][0] > 30.0:
            self._rate.pop(0)
        (t0, b0) = self._rate[0]
        rate = (b - b0) / (now - t0) if now - t0 >= 2.0 else float("nan")
        mb_min = rate * 60 / 1e6 if math.isfinite(rate) else float("nan")
        left = ((self.budget_bytes - b) / rate / 60 if math.isfinite(rate) and rate > 0
                else None)
        state = ("full" if self.full else
                 "near" if b >= self.warn_fraction * self.budget_bytes else "ok")
        return BudgetStatus(b, self.budget_bytes, mb_min, state, left)

    def close(self) -> None:
        self._close_current()


class QualityControl:
    """JPEG quality that holds a recording to a long-term rate, with a burst allowance.

    The allowance after ``t`` seconds is ``burst_mb + rate_mb_per_min * t / 60`` (a token
    bucket, as video encoders' rate control): a short run -- the default mission -- stays
    at ``q_max``; a long one settles at whatever quality the rate allows, never below
    ``q_min``.  :meth:`update` (about once a second) steps the quality down when the bytes
    written pass 85 % of the allowance and back up below 50 %.
    ``rate_mb_per_min=None`` keeps ``q_max`` always.
    """

    STEPS = (95, 90, 85, 80, 75, 70, 60, 50, 40, 30, 20)

    def __init__(self, q_max: int = 90, q_min: int = 40, rate_mb_per_min: float | None = 45.0,
                 burst_mb: float = 120.0) -> None:
        if not 1 <= q_min <= q_max <= 100:
            raise ValueError(f"need 1 <= q_min ({q_min}) <= q_max ({q_max}) <= 100")
        self.q_max, self.q_min = q_max, q_min
        self.rate, self.burst = rate_mb_per_min, burst_mb
        self.ladder = [q_max, *[q for q in self.STEPS if q_min <= q < q_max]]
        if self.ladder[-1] != q_min:
            self.ladder.append(q_min)
        self.level = 0

    @property
    def quality(self) -> int:
        return self.ladder[self.level]

    def allowance_bytes(self, elapsed_s: float) -> float:
        return ((self.burst + (self.rate or 0.0) * elapsed_s / 60.0) * 1e6)

    def update(self, elapsed_s: float, written_bytes: int) -> int:
        """The quality for the next frames, given the bytes written after ``elapsed_s``."""
        if self.rate is None:
            return self.quality
        allow = self.allowance_bytes(elapsed_s)
        if written_bytes > 0.85 * allow and self.level < len(self.ladder) - 1:
            self.level += 1
        elif written_bytes < 0.5 * allow and self.level > 0:
            self.level -= 1
        return self.quality


class Backlog:
    """Whether a recorder is behind: its input backlog passed ``behind_bytes``, and has not
    yet come back under ``resume_fraction`` of it (hysteresis: no flapping per frame).

    ``max_bytes`` is the high-water mark seen; ``episodes`` counts the times it fell behind.
    """

    def __init__(self, behind_bytes: int, resume_fraction: float = 0.5) -> None:
        if behind_bytes < 1 or not 0 <= resume_fraction < 1:
            raise ValueError(f"need behind_bytes >= 1 ({behind_bytes}) and 0 <= "
                             f"resume_fraction < 1 ({resume_fraction})")
        self.behind_bytes = behind_bytes
        self.resume_bytes = int(behind_bytes * resume_fraction)
        self.behind = False
        self.max_bytes = 0
        self.episodes = 0

    def update(self, backlog_bytes: int) -> bool:
        """The state for the message at hand, given the bytes still queued behind it."""
        self.max_bytes = max(self.max_bytes, backlog_bytes)
        if not self.behind and backlog_bytes >= self.behind_bytes:
            self.behind = True
            self.episodes += 1
        elif self.behind and backlog_bytes <= self.resume_bytes:
            self.behind = False
        return self.behind


class ImageCompressor:
    """Re-encodes raw ``Image`` payloads (JPEG/PNG) before they are written.

    Keeps stamp, seq, trace and the publish time; a payload that is not an Image, or is
    already compressed, passes unchanged.  ``encode_ms`` collects the time per frame.

    :meth:`store` with ``behind=True`` (the recorder's backlog is past its threshold) keeps a
    raw frame as it came -- lossless, no decode, no encode -- counted per key in
    ``degraded``, so that the backlog drains instead of frames being shed; the frame's
    ``encoding`` (bgr8/mono8) says so to every reader.  With ``hurry=True`` (behind, the raw
    allowance spent) a JPEG is encoded without its optimised Huffman tables: about half the
    time of the two-pass encode below q75 (4.6 -> 2.6 ms of CPU for a 720p frame at q30) for
    5-10 % more bytes, so the backlog drains at the
    cost of disk, not of frames (counted in ``hurried``).  :meth:`_encode` is the expensive
    step (tests slow it down to make a recorder fall behind).
    """

    def __init__(self, encoding: str = "jpeg", quality: int = 90) -> None:
        if encoding not in COMPRESSED_ENCODINGS:
            raise ValueError(f"image encoding {encoding!r}: allowed {COMPRESSED_ENCODINGS}")
        self.encoding, self.quality = encoding, quality
        # Import and warm OpenCV now: a first import on the first frame holds the GIL for
        # long enough (seconds on a loaded machine) for the transport to drop messages.
        encode_pixels(np.zeros((16, 16, 3), np.uint8), encoding, quality)
        self._is_image: dict[str, bool] = {}
        self.encode_ms: list[float] = []  # the newest ENCODE_MS_KEPT
        self.raw_bytes = self.stored_bytes = 0
        self.degraded: dict[str, int] = {}  # key -> raw frames kept raw because behind
        self.degraded_bytes = 0  # their bytes
        self.hurried = 0  # frames encoded without the optimising pass (behind, raw spent)

    ENCODE_MS_KEPT = 1000

    def __call__(self, key: str, payload: bytes, pub_ns: int) -> bytes:
        return self.store(key, payload, pub_ns)[0]

    def store(self, key: str, payload: bytes, pub_ns: int,
              behind: bool = False, hurry: bool = False) -> tuple[bytes, bool]:
        """``(payload to write, True if it is a raw frame kept raw because behind)``; a raw
        frame encoded comes back as a new object, anything else as ``payload`` itself."""
        known = self._is_image.get(key)
        if known is False:
            return payload, False
        try:
            header, _ = decode_header(payload)
        except DecodeError:
            return payload, False
        is_img = header.get("_t") == "Image"
        self._is_image[key] = is_img
        if not is_img or header.get("encoding") in COMPRESSED_ENCODINGS:
            return payload, False
        if behind:
            self.degraded[key] = self.degraded.get(key, 0) + 1
            self.degraded_bytes += len(payload)
            return payload, True
        try:
            msg = decode(payload, Image)
        except DecodeError:
            return payload, False
        t0 = time.perf_counter()
        if hurry and self.encoding == "jpeg":
            self.hurried += 1
            out = self._encode(msg, pub_ns, optimize=False)
        else:
            out = self._encode(msg, pub_ns)
        self.encode_ms.append((time.perf_counter() - t0) * 1e3)
        if len(self.encode_ms) > 2 * self.ENCODE_MS_KEPT:
            del self.encode_ms[:-self.ENCODE_MS_KEPT]
        self.raw_bytes += len(payload)
        self.stored_bytes += len(out)
        return out, False

    def _encode(self, msg: Image, pub_ns: int, optimize: bool | None = None) -> bytes:
        """A raw frame's payload, compressed (the expensive step)."""
        return encode(msg.compress(self.encoding, self.quality, optimize), pub_ns=pub_ns)


class StoreCosts:
    """The wall time a camera frame took to store, raw and encoded (the newest ``keep`` of
    each): behind, storing raw only pays while it is measured the cheaper way.

    Raw frames skip the encode but write ~28x the bytes; on a disk where that write costs as
    much as the encode (measured 2026-12-17: 4.2 ms a 720p frame into the file against a
    3.2 ms JPEG) a recorder that stores raw catches up no faster and spends its raw
    allowance (300 MB in a 15-second mission) for nothing.  Raw frames are only timed while
    behind, when the machine is busiest; so are the encoded frames stored then, and the
    newest ``keep`` of each soon hold figures of the same conditions.

    Parameters
    ----------
    max_ratio : raw is chosen while the median raw store time is below ``max_ratio`` times
        the median encoded one (None: always).
    keep : samples kept per path.
    min_samples : fewer of either, and raw is chosen (nothing to compare yet).
    probe_every : judged not cheaper, one frame in ``probe_every`` is stored raw anyway, so
        the raw figure follows the disk (a write-back that ended, a cache that warmed).
    """

    def __init__(self, max_ratio: float | None = 0.7, keep: int = 16, min_samples: int = 4,
                 probe_every: int = 30) -> None:
        self.max_ratio, self.min_samples, self.probe_every = max_ratio, min_samples, probe_every
        self.raw_ms: deque[float] = deque(maxlen=keep)
        self.encoded_ms: deque[float] = deque(maxlen=keep)
        self._refused_run = 0  # frames encoded since raw was last judged not cheaper

    def add(self, kind: Literal["raw", "encoded"], ms: float) -> None:
        (self.raw_ms if kind == "raw" else self.encoded_ms).append(ms)

    def ratio(self) -> float:
        """Median raw over median encoded store time (nan until both have samples)."""
        if not self.raw_ms or not self.encoded_ms:
            return float("nan")
        return float(np.median(self.raw_ms)) / max(1e-6, float(np.median(self.encoded_ms)))

    def raw_pays(self) -> bool:
        """Whether a frame should be stored raw now (behind, allowance left)."""
        if self.max_ratio is None or len(self.raw_ms) < self.min_samples or \
                len(self.encoded_ms) < self.min_samples or self.ratio() < self.max_ratio:
            self._refused_run = 0
            return True
        self._refused_run += 1
        if self._refused_run >= self.probe_every:  # re-measure the raw path
            self._refused_run = 0
            return True
        return False


class MessageRecorder:
    """The recorder node's work per message: exclusions, decimation, images, the budget.

    Parameters
    ----------
    rec : where the messages go.
    images : the frames' encoder (None: every payload stored as it came).
    backlog : when the bytes still queued behind a message (``backlog_bytes`` of
        :meth:`write`) pass its threshold, raw frames are stored raw -- no decode, no
        encode, an uncompressed chunk -- until the backlog is back under half of it: a
        recorder that falls behind (a loaded machine) catches up losslessly instead of its
        queue reaching the hard bound, where frames are shed.  None: always encoded.
    exclude : full-key patterns not recorded.
    decimate : full key -> keep every Nth message.
    raw_max_bytes : frames stored raw, at most this many bytes at once (a raw 720p frame takes
        the disk of ~28 JPEG ones): a token bucket of this size, full at the start; beyond,
        frames are encoded even when behind (and shed at the queue's bound).  None: no limit.
    raw_rate_bytes_per_s : what the bucket regains per second of the messages' receipt time
        (up to ``raw_max_bytes``), so that a long run's later catch-ups are lossless too:
        at most ``raw_max_bytes + raw_rate_bytes_per_s * t`` raw bytes in ``t`` seconds.
    raw_cost_ratio : behind, a frame is stored raw only while raw frames are measured to
        store in less than this fraction of an encoded one's time (:class:`StoreCosts`);
        otherwise it is encoded in one pass (counted in ``raw_not_cheaper``).  None: always.
    """

    def __init__(self, rec: SplitRecorder, images: ImageCompressor | None = None,
                 backlog: Backlog | None = None, exclude: Iterable[str] = (),
                 decimate: dict[str, int] | None = None,
                 raw_max_bytes: int | None = None, raw_rate_bytes_per_s: float = 0.0,
                 raw_cost_ratio: float | None = None) -> None:
        self.rec, self.images, self.backlog = rec, images, backlog
        self.costs = StoreCosts(raw_cost_ratio)
        self.raw_not_cheaper = 0  # frames encoded while behind: raw measured no cheaper
        self.raw_max_bytes = raw_max_bytes
        self.raw_rate_bytes_per_s = raw_rate_bytes_per_s
        self.raw_tokens = float(raw_max_bytes or 0)  # bytes that may be stored raw now
        self._raw_ns: int | None = None  # receipt time the tokens were counted at
        self.raw_refused = 0  # frames encoded while behind: the raw allowance was spent
        self._excl = list(exclude)
        self._decim = {k: n for k, n in (decimate or {}).items() if n > 1}
        self._seen: dict[str, int] = {}
        self.undecodable = 0  # payloads without a duav envelope (recorded at receipt time)

    def write(self, key: str, payload: bytes, recv_ns: int, backlog_bytes: int = 0) -> bool:
        """Record one message as received; False if it was not written (excluded,
        decimated, or the budget is reached)."""
        if self._excl and key_matches(key, self._excl):
            return False
        n = self._decim.get(key)
        if n:
            seen = self._seen.get(key, 0)
            self._seen[key] = seen + 1
            if seen % n:
                return False
        pub = pub_ns_of(payload)  # fixed offset: no parsing per message
        if pub is None:
            self.undecodable += 1
            pub = recv_ns
        if self.images is None or self.rec.full:
            return self.rec.write(key, payload, recv_ns, pub)
        behind = self.backlog.update(backlog_bytes) if self.backlog is not None else False
        hurry = False
        if behind and self.raw_max_bytes is not None and \
                not self._raw_allowed(len(payload), recv_ns):
            behind, hurry = False, True
            self.raw_refused += 1
        elif behind and not self.costs.raw_pays():
            behind, hurry = False, True
            self.raw_not_cheaper += 1
        t0 = time.perf_counter()
        stored, raw = self.images.store(key, payload, pub, behind, hurry)
        if raw and self.raw_max_bytes is not None:
            self.raw_tokens -= len(stored)
        ok = self.rec.write(key, stored, recv_ns, pub, incompressible=raw)
        if raw or stored is not payload:  # a raw frame: kept raw, or encoded
            self.costs.add("raw" if raw else "encoded", (time.perf_counter() - t0) * 1e3)
        return ok

    def rate_counted_bytes(self, written_bytes: int) -> int:
        """The bytes of ``written_bytes`` the JPEG rate control holds to its rate: all but the
        raw frames of the bucket's first fill (``raw_max_bytes``, an allowance of its own);
        what the bucket regains counts, so a long run that is often behind keeps its
        long-term disk rate (the JPEG quality pays for the later raw frames)."""
        raw = self.images.degraded_bytes if self.images is not None else 0
        if self.raw_max_bytes is not None:
            raw = min(raw, self.raw_max_bytes)
        return written_bytes - raw

    def _raw_allowed(self, n: int, recv_ns: int) -> bool:
        """Whether ``n`` more bytes may be stored raw at receipt time ``recv_ns`` (the
        bucket refilled for the time since it was last counted)."""
        last = self._raw_ns
        if last is None or recv_ns > last:
            if last is not None:
                self.raw_tokens = min(float(self.raw_max_bytes or 0), self.raw_tokens
                                      + self.raw_rate_bytes_per_s * (recv_ns - last) * 1e-9)
            self._raw_ns = recv_ns
        return n <= self.raw_tokens

    @property
    def decimate(self) -> dict[str, int]:
        return dict(self._decim)

    @property
    def degraded(self) -> dict[str, int]:
        """Key -> frames stored raw because the recorder was behind."""
        return dict(self.images.degraded) if self.images is not None else {}


class RecorderConfig(BaseModel):
    """The recorder node's params (``nodes/recorder.py``)."""

    model_config = ConfigDict(extra="forbid")
    path: str | None = Field(default=None, description="MCAP file; default DIR/<graph>-<utc>.mcap")
    dir: str = "runs"
    keys: list[str] = Field(default_factory=lambda: ["**"],
                            description="key patterns relative to the prefix")
    exclude: list[str] = Field(default_factory=list, description="key patterns not recorded")
    decimate: dict[str, int] = Field(
        default_factory=dict, description="key -> keep every Nth message (replay refuses it)")
    images: Literal["jpeg", "png", "raw"] = Field(
        default="jpeg", description="how raw camera frames are stored (png: lossless)")
    jpeg_quality: int = Field(default=90, ge=1, le=100, description="the best (and first)")
    jpeg_quality_min: int = Field(default=30, ge=1, le=100, description="the rate control's floor")
    rate_mb_per_min: float | None = Field(
        default=45.0, gt=0, description="long-term rate the JPEG quality holds (None: fixed)")
    burst_mb: float = Field(default=120.0, ge=0, description="allowance above the rate: a "
                            "short run (the default mission) stays at jpeg_quality")
    split_mb: float | None = Field(default=512.0, gt=0, description="new piece beyond this")
    split_s: float | None = Field(default=None, gt=0, description="new piece after this long")
    budget_mb: float = Field(default=3000.0, gt=0, description="all pieces together")
    warn_fraction: float = Field(default=0.8, gt=0, lt=1)
    chunk_size: int = Field(default=4 * 2**20, ge=4096, le=2**30)
    compression: str = Field(default="zstd", pattern="^(none|lz4|zstd)$")
    behind_mb: float = Field(default=40.0, gt=0, description="input backlog (all patterns) "
                             "beyond which raw frames are stored raw, unencoded (lossless, "
                             "~2.7 MB a 720p frame) until it is back under half of it")
    raw_max_mb: float | None = Field(default=300.0, ge=0, description="frames stored raw "
                                     "(behind), at most this much disk at once; beyond, "
                                     "encoded even when behind (None: no limit)")
    raw_rate_mb_per_min: float = Field(default=10.0, ge=0, description="the raw allowance "
                                       "regained per minute, up to raw_max_mb: a long run's "
                                       "later catch-ups stay lossless (0: once per run)")
    raw_cost_ratio: float | None = Field(default=0.7, gt=0, description="behind, frames are "
                                         "stored raw only while a raw frame is measured to "
                                         "store in less than this fraction of an encoded "
                                         "one's time (a disk as slow as the encode: raw "
                                         "would not catch up); None: always")
    queue_max_mb: float = Field(default=128.0, gt=0, description="per key pattern, the hard "
                                "bound: beyond it frames are shed (counted), the last resort")

    @model_validator(mode="after")
    def _bounds(self) -> RecorderConfig:
        if self.behind_mb >= self.queue_max_mb:
            raise ValueError(f"behind_mb ({self.behind_mb}) must be below queue_max_mb "
                             f"({self.queue_max_mb}): frames would be shed before the "
                             "recorder stores them raw to catch up")
        return self


def raw_image_payload(payload: bytes) -> bytes:
    """A compressed ``Image`` payload decoded to raw pixels (bgr8/mono8) -- same stamp, seq,
    trace and publish time; any other payload unchanged.  Raises ``ValueError`` on
    undecodable bytes."""
    header, _ = decode_header(payload)
    if header.get("_t") != "Image" or header.get("encoding") not in COMPRESSED_ENCODINGS:
        return payload
    msg = decode(payload, Image)
    px = msg.pixels()
    raw = Image(stamp_ns=msg.stamp_ns, seq=msg.seq, trace=msg.trace, data=px,
                encoding="bgr8" if px.shape[2] == 3 else "mono8", frame_id=msg.frame_id)
    return encode(raw, pub_ns=header.get("_pub_ns"))


@dataclass
class RecordingInfo:
    """What a recording holds, from its pieces' summaries (or a scan when one is damaged)."""

    pieces: list[Path]
    counts: dict[str, int] = field(default_factory=dict)
    metadata: dict[str, str] = field(default_factory=dict)  # the first piece's duav record
    decimate: dict[str, int] = field(default_factory=dict)  # full key -> N

    @property
    def prefix(self) -> str:
        return self.metadata.get("prefix", "")


def describe_recording(path: str | Path) -> RecordingInfo:
    """Keys, message counts and duav metadata of a (split) recording.

    Raises :class:`RecordingError` if the first piece is missing or not MCAP.
    """
    pieces = recording_pieces(path)
    info = RecordingInfo(pieces)
    for i, p in enumerate(pieces):
        try:
            f = open(p, "rb")  # noqa: SIM115 - closed below
        except OSError as exc:
            raise RecordingError(f"{p}: cannot open recording: {exc.strerror}") from None
        with f:
            if f.read(8) != b"\x89MCAP0\r\n":
                raise RecordingError(f"{p}: not an MCAP file")
            f.seek(0)
            summary = None
            try:
                reader = make_reader(f)
                summary = reader.get_summary()
            except (McapError, EOFError, ValueError, KeyError, OSError):
                summary = None
            if summary is not None and summary.statistics is not None:
                for cid, n in summary.statistics.channel_message_counts.items():
                    ch = summary.channels.get(cid)
                    if ch is not None:
                        info.counts[ch.topic] = info.counts.get(ch.topic, 0) + n
                f.seek(0)
                metas = [m for m in make_reader(f).iter_metadata() if m.name == "duav"]
                meta = metas[0].metadata if metas else {}
            else:  # no summary (the recorder died): scan the records
                f.seek(0)
                meta = {}
                channels: dict[int, str] = {}
                try:
                    for rec in StreamReader(f, skip_magic=False).records:
                        if isinstance(rec, Channel):
                            channels[rec.id] = rec.topic
                        elif isinstance(rec, Message):
                            k = channels.get(rec.channel_id, "")
                            info.counts[k] = info.counts.get(k, 0) + 1
                        elif isinstance(rec, Metadata) and rec.name == "duav":
                            meta = dict(rec.metadata)
                except (McapError, EOFError, ValueError, KeyError, OSError):
                    pass
        if i == 0:
            info.metadata = dict(meta)
            raw = meta.get("decimate", "{}")
            try:
                dec = json.loads(raw)
            except ValueError:
                dec = {}
            if isinstance(dec, dict):
                info.decimate = {str(k): int(v) for k, v in dec.items()
                                 if isinstance(v, int) and v > 1}
    return info


@dataclass
class RecordingStats:
    messages: int = 0
    truncated: bool = False
    error: str = ""
    per_key: dict[str, int] = field(default_factory=dict)


def iter_recording(path: str | Path, keys: Iterable[str] | None = None,
                   stats: RecordingStats | None = None) -> Iterator[tuple[str, int, int, bytes]]:
    """Yield ``(key, log_time_ns, publish_time_ns, payload)`` in file order, over every
    piece of a split recording (see :func:`recording_pieces`).

    A truncated piece yields what is readable, then sets ``stats.truncated`` (and the
    next piece is read); a first piece that is not MCAP raises :class:`RecordingError`
    before anything is yielded.
    """
    pats = list(keys) if keys is not None else None
    st = stats if stats is not None else RecordingStats()
    for i, p in enumerate(recording_pieces(path)):
        if i and not p.exists():
            continue
        yield from _iter_piece(p, pats, st)


def _iter_piece(p: Path, pats: list[str] | None,
                st: RecordingStats) -> Iterator[tuple[str, int, int, bytes]]:
    try:
        f = open(p, "rb")  # noqa: SIM115 - closed in finally
    except OSError as exc:
        raise RecordingError(f"{p}: cannot open recording: {exc.strerror}") from None
    try:
        magic = f.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise RecordingError(f"{p}: not an MCAP file (starts with {magic[:8]!r})")
        f.seek(0)
        channels: dict[int, str] = {}
        records = StreamReader(f, skip_magic=False).records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except (McapError, EOFError, ValueError, KeyError, OSError) as exc:
                st.truncated = True
                msg = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                st.error = f"{p.name}: {msg}"
                break
            if isinstance(rec, Channel):
                channels[rec.id] = rec.topic
                continue
            if not isinstance(rec, Message):
                continue
            message = rec
            key = channels.get(rec.channel_id, "")
            if pats is not None and not key_matches(key, pats):
                continue
            st.messages += 1
            st.per_key[key] = st.per_key.get(key, 0) + 1
            yield key, message.log_time, message.publish_time, message.data
    finally:
        f.close()


def seq_losses(path: str | Path, keys: Iterable[str] | None = None) -> dict[str, int]:
    """Messages missing from a recording, per key, from the publishers' ``seq`` numbers.

    A ``seq`` that does not grow starts a new count (the publisher restarted); payloads that
    are not duav messages are skipped.  ``{key: 0}`` for a key recorded without a gap.
    """
    last: dict[str, int] = {}
    lost: dict[str, int] = {}
    for key, _log, _pub, payload in iter_recording(path, keys):
        try:
            seq = int(decode_header(payload)[0].get("seq", 0))
        except DecodeError:
            continue
        prev = last.get(key)
        lost.setdefault(key, 0)
        if prev is not None and seq > prev:
            lost[key] += seq - prev - 1
        last[key] = seq
    return lost


def check_replay_source(path: str | Path, keys: Iterable[str], who: str = "replay") -> \
        RecordingInfo:
    """Refuse a recording that cannot stand in for a node's outputs.

    ``keys`` are the full keys the replay must publish (patterns allowed).  Each must
    have messages in the recording, and none may have been decimated by the recorder
    (a camera kept at one frame a second is not the camera).

    Raises
    ------
    RecordingError
        Naming the file, the missing or decimated keys, and what the recording holds.
    """
    info = describe_recording(path)
    want = list(keys)
    held = {k: n for k, n in info.counts.items() if n > 0}
    missing = [k for k in want if not any(key_matches(h, [k]) for h in held)]
    problems = []
    if missing:
        shown = ", ".join(f"{k} ({n})" for k, n in sorted(held.items())[:25])
        problems.append(f"it has no messages on {missing} (the keys {who} must publish); "
                        f"it holds: {shown or 'nothing'}"
                        + (f"; its graph prefix is {info.prefix!r}" if info.prefix else ""))
    dec = {k: n for k, n in info.decimate.items() if any(key_matches(k, [w]) for w in want)}
    if dec:
        problems.append("the recorder kept only every Nth message of "
                        + ", ".join(f"{k} (N={n})" for k, n in sorted(dec.items()))
                        + f": a decimated stream cannot stand in for {who}; record without "
                          "'decimate' for those keys")
    if problems:
        raise RecordingError(f"{info.pieces[0]}: cannot replay: " + "; and ".join(problems))
    return info


def flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    """Flatten a decoded message into CSV columns (arrays element-wise; images by shape)."""
    if isinstance(value, np.ndarray):
        if value.size > 64:
            out[f"{prefix}shape"] = "x".join(map(str, value.shape))
            return
        for idx, v in np.ndenumerate(value):
            out[prefix + "_".join(map(str, idx))] = v.item()
    elif isinstance(value, dict):
        for k, v in value.items():
            flatten(f"{prefix}{k}.", v, out)
    elif isinstance(value, list | tuple):
        out[prefix.rstrip(".")] = str(list(value))
    else:
        out[prefix.rstrip(".")] = value


def export_csv(path: str | Path, out_dir: str | Path,
               keys: Iterable[str] | None = None) -> dict[str, Path]:
    """Write one CSV per key; returns key -> CSV path.  Undecodable messages are skipped."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    writers: dict[str, tuple[IO[str], csv.DictWriter[str], list[str]]] = {}
    files: dict[str, Path] = {}
    stats = RecordingStats()
    try:
        for key, log_ns, pub_ns, payload in iter_recording(path, keys, stats):
            try:
                msg = decode(payload)
            except DecodeError:
                continue
            row: dict[str, Any] = {"log_time_ns": log_ns, "publish_time_ns": pub_ns}
            for name in type(msg).model_fields:
                flatten(f"{name}.", getattr(msg, name), row)
            row = {k.rstrip("."): v for k, v in row.items()}
            w = writers.get(key)
            if w is None:
                fp = out / (key.replace("/", "__") + ".csv")
                fh = open(fp, "w", newline="")  # noqa: SIM115 - closed below
                cols = list(row)
                dw = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
                dw.writeheader()
                writers[key] = w = (fh, dw, cols)
                files[key] = fp
            w[1].writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v)
                           for k, v in row.items()})
    finally:
        for fh, _, _ in writers.values():
            fh.close()
    if stats.truncated:
        print(f"warning: {path} is truncated ({stats.error}); exported {stats.messages} "
              "readable messages", file=sys.stderr)
    return files


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m duav.runtime.recording",
                                 description="Inspect or export a duav MCAP recording.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("export", help="one CSV per key")
    e.add_argument("recording")
    e.add_argument("--out", default=None, help="folder (default: RECORDING minus .mcap + _csv)")
    e.add_argument("--keys", nargs="*", default=None, help="key patterns (default all)")
    i = sub.add_parser("info", help="per-key message counts")
    i.add_argument("recording")
    args = ap.parse_args(argv)
    try:
        if args.cmd == "export":
            out = args.out or str(Path(args.recording).with_suffix("")) + "_csv"
            files = export_csv(args.recording, out, args.keys)
            for k, p in files.items():
                print(f"{k}: {p}")
        else:
            st = RecordingStats()
            for _ in iter_recording(args.recording, None, st):
                pass
            for k, n in sorted(st.per_key.items()):
                print(f"{n:>8}  {k}")
            print(f"{st.messages} messages" + (f"; TRUNCATED: {st.error}" if st.truncated else ""))
    except RecordingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
