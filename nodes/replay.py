"""Replay node: publishes a recording's keys with their original timing.

Stands in for any node (``--replace camera_sim=replay:run.mcap``): the launcher
gives it the replaced node's output keys, so the rest of the graph cannot tell.
"""

from __future__ import annotations

import sys
import time

from pydantic import BaseModel, ConfigDict, Field

from duav.runtime.node import Node, run_node
from duav.runtime.recording import RecordingError, RecordingStats, iter_recording


class ReplayConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    file: str = Field(description="the MCAP recording")
    keys: list[str] = Field(default_factory=lambda: ["**"],
                            description="key patterns relative to the prefix")
    speed: float = Field(default=1.0, gt=0, le=100)
    loop: bool = False
    start_s: float = Field(default=0.0, ge=0, description="window start, s after first message")
    end_s: float | None = Field(default=None, gt=0, description="window end")
    exit_at_end: bool = Field(default=False, description="stop the node when the file ends")


class Replay(Node):
    """Publishes recorded payloads unchanged, at the recorded pace times ``speed``."""

    Config = ReplayConfig
    RUN_ARG = "file"

    def setup(self) -> None:
        cfg = self.config
        self._patterns = [f"{self.prefix}/{k}" for k in cfg.keys]
        try:
            self._open()
        except RecordingError as exc:
            print(f"[{self.id}] error: {exc}", file=sys.stderr, flush=True)
            raise SystemExit(2) from None
        self._pubs: dict[str, object] = {}
        self.count("published", 0)
        self._schedule_next()

    def _open(self) -> None:
        self.stats = RecordingStats()
        self._it = iter_recording(self.config.file, self._patterns, self.stats)
        self._first_ns: int | None = None
        self._t0_mono: int | None = None  # set at the first emission (after the graph starts)
        self._pending = self._next_in_window()
        if self._pending is None and self.stats.messages == 0:
            raise RecordingError(f"{self.config.file}: no messages on {self.config.keys}")

    def _next_in_window(self) -> tuple[str, int, bytes] | None:
        cfg = self.config
        for key, log_ns, _pub, payload in self._it:
            if self._first_ns is None:
                self._first_ns = log_ns
            rel = (log_ns - self._first_ns) / 1e9
            if rel < cfg.start_s:
                continue
            if cfg.end_s is not None and rel > cfg.end_s:
                return None
            return key, log_ns, payload
        return None

    def _schedule_next(self) -> None:
        if self._pending is None:
            self._at_end()
            return
        if self._t0_mono is None:
            self.call_at(time.monotonic_ns(), self._emit)
            return
        self.call_at(self._due_ns(self._pending[1]), self._emit)

    def _due_ns(self, log_ns: int) -> int:
        assert self._first_ns is not None and self._t0_mono is not None
        offset = (log_ns - self._first_ns) / 1e9 - self.config.start_s
        return self._t0_mono + int(offset / self.config.speed * 1e9)

    def _emit(self) -> None:
        now = time.monotonic_ns()
        if self._t0_mono is None and self._pending is not None:
            assert self._first_ns is not None
            offset = (self._pending[1] - self._first_ns) / 1e9 - self.config.start_s
            self._t0_mono = now - int(offset / self.config.speed * 1e9)
        while self._pending is not None:
            key, log_ns, payload = self._pending
            if self._due_ns(log_ns) > now:
                break
            pub = self._pubs.get(key)
            if pub is None:
                pub = self._pubs[key] = self.session.declare_publisher(key)
            pub.put(payload)  # type: ignore[attr-defined]
            self.count("published")
            self._pending = self._next_in_window()
        self._schedule_next()

    def _at_end(self) -> None:
        if self.stats.truncated:
            self.event(f"recording truncated after {self.stats.messages} messages: "
                       f"{self.stats.error}", level="warning")
        if self.config.loop and self.stats.messages:
            self._open()
            self._schedule_next()
            return
        self.event(f"end of recording: {self.counters.get('published', 0)} messages replayed")
        if self.config.exit_at_end:
            self.request_stop("end of recording")


NODE = Replay

if __name__ == "__main__":
    run_node(NODE)
