"""Recorder node: every key it is given to MCAP, images compressed, split, within a budget.

See :mod:`duav.runtime.recording`: raw camera frames stored as JPEG -- or, while the
recorder is behind (its input backlog past ``behind_mb``), as they came, so that it catches
up without losing one -- pieces by size or time, a stop at ``budget_mb`` with a warning in
health (status line, summary) before it.
"""

from __future__ import annotations

import datetime as _dt
import json
import time
from pathlib import Path

import numpy as np

from duav.runtime.node import Node, Rx, run_node
from duav.runtime.recording import (
    Backlog,
    ImageCompressor,
    MessageRecorder,
    QualityControl,
    RecorderConfig,
    SplitRecorder,
    link_latest,
)


class Recorder(Node):
    """Records keys to MCAP; reports size, rate and budget in health and at stop."""

    Config = RecorderConfig
    DRAIN_ON_STOP, START_FIRST = True, True  # subscribed before the others start: from the 1st
    STOP_WAVE = 2  # stopped last: every other node's last message is recorded
    DRAIN_TIMEOUT_S = 8.0  # frames still being compressed at the stop request are kept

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
        decim = {f"{self.prefix}/{k}": n for k, n in cfg.decimate.items() if n > 1}
        meta = {"graph": self.spec.graph, "prefix": self.prefix,
                "decimate": json.dumps(decim), "images": cfg.images,
                "jpeg_quality": str(cfg.jpeg_quality), "jpeg_quality_min":
                str(cfg.jpeg_quality_min), "rate_mb_per_min": str(cfg.rate_mb_per_min)}
        self.rec = SplitRecorder(path, split_mb=cfg.split_mb, split_s=cfg.split_s,
                                 budget_mb=cfg.budget_mb, warn_fraction=cfg.warn_fraction,
                                 chunk_size=cfg.chunk_size, compression=cfg.compression,
                                 metadata=meta)
        self.images = ImageCompressor(cfg.images, cfg.jpeg_quality) if cfg.images != "raw" \
            else None
        self.backlog = Backlog(int(cfg.behind_mb * 2**20))
        self.mrec = MessageRecorder(
            self.rec, self.images, self.backlog, [f"{self.prefix}/{k}" for k in cfg.exclude],
            decim, None if cfg.raw_max_mb is None else int(cfg.raw_max_mb * 1e6),
            cfg.raw_rate_mb_per_min * 1e6 / 60.0, cfg.raw_cost_ratio)
        self.qc = QualityControl(cfg.jpeg_quality, min(cfg.jpeg_quality_min, cfg.jpeg_quality),
                                 cfg.rate_mb_per_min, cfg.burst_mb)
        self._t0 = time.monotonic()
        self._state, self._behind_episodes = "ok", 0
        for i, pattern in enumerate(cfg.keys):
            self.subscribe(f"keys{i}", None, self.on_payload, key=pattern, max_queue=16384,
                           max_queue_bytes=int(cfg.queue_max_mb * 2**20), bulk_bytes=2**16)
        self.extra_health["path"] = str(path)
        self.timer(1.0, self._budget)  # rate control, status line and warnings, every second
        if not cfg.path:  # DIR/<graph>-latest.mcap: the newest run (graphs/replay.yaml's default)
            link_latest(path, Path(cfg.dir) / f"{self.spec.graph or 'graph'}-latest.mcap")
        if self.rec.budget_limited_by_disk:
            self.event(f"only {self.rec.budget_bytes / 1e6:.0f} MB free for the recording "
                       f"(budget {cfg.budget_mb:.0f} MB)", level="warning")
        self.event(f"recording to {path}", path=str(path))

    def on_payload(self, payload: bytes, rx: Rx) -> None:
        self.mrec.write(rx.key, payload, rx.recv_ns, self.backlog_bytes())

    def _budget(self) -> None:
        st = self.rec.status()
        h = self.extra_health
        h.update(messages=sum(self.rec.counts.values()), rec_mb=round(st.bytes / 1e6, 1),
                 budget_mb=round(st.budget_bytes / 1e6, 1), rec_state=st.state,
                 rec_line=st.line(), pieces=len(self.rec.pieces),
                 dropped_over_budget=self.rec.dropped,
                 degraded_frames=sum(self.mrec.degraded.values()), shed_frames=self.shed(),
                 backlog_mb_max=round(self.backlog.max_bytes / 2**20, 1),
                 raw_refused=self.mrec.raw_refused, raw_not_cheaper=self.mrec.raw_not_cheaper,
                 raw_cost_ratio=None if np.isnan(ratio := self.mrec.costs.ratio())
                 else round(ratio, 2),
                 hurried_frames=self.mrec.images.hurried
                 if self.mrec.images is not None else 0,
                 undecodable_recorded=self.mrec.undecodable)
        if self.backlog.episodes != self._behind_episodes:  # once a second at most
            self._behind_episodes = self.backlog.episodes
            self.event(f"recorder behind (backlog >= {self.config.behind_mb:.0f} MB): camera "
                       f"frames stored raw, unencoded ({h['degraded_frames']} so far)",
                       level="warning", degraded_frames=h["degraded_frames"])
        if np.isfinite(st.mb_per_min):
            h["rec_mb_per_min"] = round(st.mb_per_min, 2)
        if self.images is not None and self.images.encode_ms:
            h["image_encode_ms_p50"] = round(float(np.median(self.images.encode_ms[-300:])), 2)
            h["image_ratio"] = round(self.images.raw_bytes / max(1, self.images.stored_bytes), 1)
        if self.images is not None and self.images.encoding == "jpeg":
            # raw frames (behind): the first raw_max_mb are an allowance of their own
            q = self.qc.update(time.monotonic() - self._t0, self.mrec.rate_counted_bytes(st.bytes))
            if q != self.images.quality:
                self.event(f"JPEG quality {self.images.quality} -> {q} to hold "
                           f"{self.config.rate_mb_per_min} MB/min", quality=q)
                self.images.quality = q
            h["jpeg_quality"] = q
        if st.state != self._state:
            self._state = st.state
            level = "error" if st.state == "full" else "warning"
            self.event(st.line(), level=level, state=st.state)

    def on_stop(self) -> None:
        self.rec.close()  # the runtime drained what had arrived: finish the pieces (index)
        self._budget()
        counts = dict(sorted(self.rec.counts.items()))
        Path(str(self.rec.path) + ".counts.json").write_text(json.dumps(
            {"path": str(self.rec.path), "pieces": [str(p) for p in self.rec.pieces],
             "bytes": self.rec.bytes, "dropped_over_budget": self.rec.dropped,
             "degraded": self.mrec.degraded, "raw_refused": self.mrec.raw_refused,
             "raw_not_cheaper": self.mrec.raw_not_cheaper,
             "shed_frames": self.shed(),
             "backlog_mb_max": round(self.backlog.max_bytes / 2**20, 1),
             "decimate": self.mrec.decimate, "stopped_ns": time.time_ns(), "counts": counts},
            indent=1))
        total = sum(counts.values())
        deg, shed = sum(self.mrec.degraded.values()), self.shed()
        print(f"[{self.id}] wrote {total} messages on {len(counts)} keys to {self.rec.path} "
              f"({self.rec.bytes / 1e6:.1f} MB in {len(self.rec.pieces)} piece(s))"
              + (f"; {deg} frame(s) stored raw (behind)" if deg else "")
              + (f"; {shed} frame(s) SHED at the queue bound" if shed else ""), flush=True)


NODE = Recorder

if __name__ == "__main__":
    run_node(NODE)
