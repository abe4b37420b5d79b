"""MCAP recordings: the writer the recorder node uses, a tolerant reader, CSV export.

One MCAP channel per Zenoh key (topic = the full key), message encoding
``msgpack`` (the duav codec, see :mod:`schemas.codec`), log time = receipt time
and publish time = the publisher's stamp.  The writer is chunked: a crash loses at
most the chunk being filled.  The reader reads a truncated file up to the damage
and says so.

``python -m duav.runtime.recording export RUN.mcap [--out DIR]`` writes one CSV per
key (the thesis logger's output, for MATLAB or pandas).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from fnmatch import fnmatchcase
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from schemas import DecodeError, decode

MESSAGE_ENCODING = "msgpack"


class RecordingError(ValueError):
    """A file that is not a readable MCAP recording."""


def key_matches(key: str, patterns: Iterable[str]) -> bool:
    """Zenoh-like matching: ``**`` any number of chunks, ``*`` one chunk."""
    return any(pat == "**" or fnmatchcase(key, pat.replace("**", "*")) for pat in patterns)


class McapRecorder:
    """Writes payloads to one MCAP file, a channel per key, counting per key."""

    def __init__(self, path: Path, chunk_size: int = 4 * 2**20,
                 compression: str = "none", metadata: dict[str, str] | None = None) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed in close()
        comp = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4,
                "zstd": CompressionType.ZSTD}[compression]
        self._w = Writer(self._f, chunk_size=chunk_size, compression=comp)
        self._w.start(profile="duav", library="duav")
        if metadata:
            self._w.add_metadata("duav", metadata)
        self._channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.bytes = 0
        self._closed = False

    def write(self, key: str, payload: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        ch = self._channels.get(key)
        if ch is None:
            ch = self._w.register_channel(topic=key, message_encoding=MESSAGE_ENCODING,
                                          schema_id=0)
            self._channels[key] = ch
        n = self.counts.get(key, 0)
        self._w.add_message(ch, log_time=log_time_ns, data=payload,
                            publish_time=publish_time_ns, sequence=n)
        self.counts[key] = n + 1
        self.bytes += len(payload)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._w.finish()
        self._f.flush()
        self._f.close()


@dataclass
class RecordingStats:
    messages: int = 0
    truncated: bool = False
    error: str = ""
    per_key: dict[str, int] = field(default_factory=dict)


def iter_recording(path: str | Path, keys: Iterable[str] | None = None,
                   stats: RecordingStats | None = None) -> Iterator[tuple[str, int, int, bytes]]:
    """Yield ``(key, log_time_ns, publish_time_ns, payload)`` in file order.

    A truncated file yields what is readable, then sets ``stats.truncated``; a file
    that is not MCAP raises :class:`RecordingError` before anything is yielded.
    """
    p = Path(path)
    pats = list(keys) if keys is not None else None
    st = stats if stats is not None else RecordingStats()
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
                st.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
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
