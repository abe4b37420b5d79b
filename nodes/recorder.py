"""Recorder node: every key it is given to an MCAP file (see duav.runtime.recording)."""

from __future__ import annotations

import datetime as _dt
import json
import time
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from duav.runtime.node import Node, Rx, run_node
from duav.runtime.recording import McapRecorder, key_matches
from schemas.codec import pub_ns_of


class RecorderConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    path: str | None = Field(default=None, description="MCAP file; default DIR/<graph>-<utc>.mcap")
    dir: str = "runs"
    keys: list[str] = Field(default_factory=lambda: ["**"],
                            description="key patterns relative to the prefix")
    exclude: list[str] = Field(default_factory=list, description="key patterns not recorded")
    decimate: dict[str, int] = Field(
        default_factory=dict, description="key -> keep every Nth message (e.g. images)")
    chunk_size: int = Field(default=4 * 2**20, ge=4096, le=2**30)
    compression: str = Field(default="none", pattern="^(none|lz4|zstd)$")


class Recorder(Node):
    """Records keys to MCAP; reports per-key counts in health and at stop."""

    Config = RecorderConfig
    DRAIN_ON_STOP = True

    def setup(self) -> None:
        cfg = self.config
        if cfg.path:
            path = Path(cfg.path)
        else:
            stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
            path = Path(cfg.dir) / f"{self.spec.graph or 'graph'}-{stamp}.mcap"
        if self.spec.restarts and path.exists():
            # A restarted recorder keeps what its predecessor wrote: a new file beside it.
            path = path.with_name(f"{path.stem}-{self.spec.restarts}{path.suffix}")
        self.rec = McapRecorder(path, cfg.chunk_size, cfg.compression,
                                {"graph": self.spec.graph, "prefix": self.prefix})
        self._seen: dict[str, int] = {}
        self._excl = [f"{self.prefix}/{k}" for k in cfg.exclude]
        self._decim = {f"{self.prefix}/{k}": n for k, n in cfg.decimate.items()}
        for i, pattern in enumerate(cfg.keys):
            self.subscribe(f"keys{i}", None, self.on_payload, key=pattern)
        self.extra_health["path"] = str(path)
        self.event(f"recording to {path}", path=str(path))

    def on_payload(self, payload: bytes, rx: Rx) -> None:
        key = rx.key
        if self._excl and key_matches(key, self._excl):
            return
        n = self._decim.get(key)
        if n:
            seen = self._seen.get(key, 0)
            self._seen[key] = seen + 1
            if seen % n:
                return
        pub = pub_ns_of(payload)  # fixed offset: no parsing per message
        if pub is None:
            self.count("undecodable_recorded")
        self.rec.write(key, payload, rx.recv_ns, pub if pub is not None else rx.recv_ns)
        self.extra_health["messages"] = sum(self.rec.counts.values())

    def on_stop(self) -> None:
        # The runtime drained what had arrived; finish the file (summary and index).
        self.rec.close()
        counts = dict(sorted(self.rec.counts.items()))
        Path(str(self.rec.path) + ".counts.json").write_text(json.dumps(
            {"path": str(self.rec.path), "stopped_ns": time.time_ns(), "counts": counts},
            indent=1))
        total = sum(counts.values())
        print(f"[{self.id}] wrote {total} messages on {len(counts)} keys to {self.rec.path} "
              f"({self.rec.bytes / 2**20:.1f} MiB)", flush=True)


NODE = Recorder

if __name__ == "__main__":
    run_node(NODE)
