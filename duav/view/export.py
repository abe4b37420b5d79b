"""A duav recording (msgpack MCAP) -> a Foxglove-readable MCAP with the live view's channels.

``python -m duav.report RUN.mcap --foxglove [--out RUN.foxglove.mcap]`` calls
:func:`export_foxglove`: every message of the recording is decoded (types the view does not
show are skipped from their header alone; frames beyond ``image_hz`` are not decoded),
converted by :class:`duav.view.convert.FoxgloveConverter` and written with the Foxglove SDK's
MCAP writer (protobuf schemas of the Foxglove messages, JSON schemas of the plots) at the
recording's log times, so the file plays back in Foxglove as the run happened.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import foxglove

from duav.runtime.recording import RecordingStats, iter_recording
from duav.view.convert import CONVERTED_TYPES, FoxgloveConverter, ViewConfig
from duav.view.sink import FoxgloveChannels, open_mcap
from schemas import DecodeError, decode
from schemas.codec import decode_header


@dataclass
class ExportStats:
    """What an export read and wrote."""

    path: Path
    read: int = 0
    converted: int = 0
    undecodable: int = 0
    truncated: bool = False
    written: dict[str, int] = field(default_factory=dict)


def default_output(recording: str | Path) -> Path:
    p = Path(recording)
    return p.with_name(p.stem + ".foxglove.mcap")


def export_foxglove(recording: str | Path, out: str | Path | None = None,
                    cfg: ViewConfig | None = None) -> ExportStats:
    """Convert ``recording`` to a Foxglove MCAP at ``out`` (default ``RUN.foxglove.mcap``).

    Raises ``RecordingError`` if ``recording`` is not an MCAP file.
    """
    dst = Path(out) if out is not None else default_output(recording)
    conv = FoxgloveConverter(cfg)
    rstats = RecordingStats()
    stats = ExportStats(dst)
    items = iter_recording(recording, None, rstats)
    first = next(items, None)  # a file that is not MCAP raises before anything is written
    dst.parent.mkdir(parents=True, exist_ok=True)
    ctx = foxglove.Context()
    writer = open_mcap(ctx, dst)
    chans = FoxgloveChannels(ctx)
    try:
        writer.write_metadata("duav", {"source": str(recording)})
        if first is not None:
            _export(conv, chans, stats, [first])
            _export(conv, chans, stats, items)
    finally:
        chans.close()
        writer.close()
    stats.truncated = rstats.truncated
    stats.written = {k: v for k, v in chans.counts.items() if v}
    return stats


def _export(conv: FoxgloveConverter, chans: FoxgloveChannels, stats: ExportStats,
            items: object) -> None:
    for _key, log_ns, _pub_ns, payload in items:  # type: ignore[attr-defined]
        stats.read += 1
        try:
            header, _ = decode_header(payload)
        except DecodeError:
            stats.undecodable += 1
            continue
        tname = header.get("_t")
        if tname not in CONVERTED_TYPES:
            continue
        if tname == "Image" and not conv.image_due(int(header.get("stamp_ns", 0))):
            continue
        try:
            msg = decode(payload)
        except DecodeError:
            stats.undecodable += 1
            continue
        out = conv.convert(msg) + conv.static(log_ns)
        if out:
            stats.converted += 1
            chans.log(out, log_ns)
