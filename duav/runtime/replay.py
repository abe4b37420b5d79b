"""The replay node's parameters and its cursor over a recording (pacing, window, pauses).

:class:`Cursor` walks a (split) recording in file order, keeps the messages inside the
``start_s``/``end_s`` window and maps each message's log time to the monotonic instant
it is due (``speed`` times the recorded pace, from the first emission on); a pause
(lockstep) shifts the mapping so that the recording's clock stands still meanwhile.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from duav.runtime.recording import RecordingError, RecordingStats, iter_recording


class Lockstep(BaseModel):
    """Pause after each message on ``after`` until ``until`` answers with its ``stamp_ns``."""

    model_config = ConfigDict(extra="forbid")
    after: str = Field(default="camera/image", description="pause after each message here")
    until: str = Field(default="vision/marker", description="...until this key answers it")
    timeout_s: float = Field(default=5.0, gt=0, le=60)
    settle_s: float = Field(default=0.02, ge=0, le=1, description="then wait this long")


class ReplayConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    file: str = Field(description="the MCAP recording (its first piece)")
    keys: list[str] = Field(default_factory=lambda: ["**"],
                            description="key patterns relative to the prefix")
    speed: float = Field(default=1.0, gt=0, le=100)
    loop: bool = False
    start_s: float = Field(default=0.0, ge=0, description="window start, s after first message")
    end_s: float | None = Field(default=None, gt=0, description="window end")
    exit_at_end: bool = Field(default=False, description="stop the node when the file ends")
    stop_graph_at_end: bool = Field(default=False, description="ask every node of the graph "
                                    "to stop linger_s after the file ends")
    linger_s: float = Field(default=1.5, ge=0, le=60)
    images: Literal["keep", "bgr8"] = Field(default="keep", description="camera frames as "
                                            "recorded, or decoded to raw pixels")
    lockstep: Lockstep | None = None


class Cursor:
    """Messages of a recording in order, each with the monotonic instant it is due."""

    def __init__(self, file: str, patterns: list[str], start_s: float = 0.0,
                 end_s: float | None = None, speed: float = 1.0) -> None:
        self.start_s, self.end_s, self.speed = start_s, end_s, speed
        self.stats = RecordingStats()
        self._it = iter_recording(file, patterns, self.stats)
        self._first_ns: int | None = None
        self.t0_mono: int | None = None  # set by start() at the first emission
        self.pending = self._next()
        if self.pending is None and self.stats.messages == 0:
            raise RecordingError(f"{file}: no messages on {patterns}")

    def _next(self) -> tuple[str, int, bytes] | None:
        for key, log_ns, _pub, payload in self._it:
            if self._first_ns is None:
                self._first_ns = log_ns
            rel = (log_ns - self._first_ns) / 1e9
            if rel < self.start_s:
                continue
            if self.end_s is not None and rel > self.end_s:
                return None
            return key, log_ns, payload
        return None

    def advance(self) -> None:
        self.pending = self._next()

    def _offset_ns(self, log_ns: int) -> int:
        assert self._first_ns is not None
        return int(((log_ns - self._first_ns) / 1e9 - self.start_s) / self.speed * 1e9)

    def start(self, now_mono: int) -> None:
        """The pending message is due now (the first emission after the graph started)."""
        if self.t0_mono is None and self.pending is not None:
            self.t0_mono = now_mono - self._offset_ns(self.pending[1])

    def due_ns(self, log_ns: int) -> int:
        assert self.t0_mono is not None
        return self.t0_mono + self._offset_ns(log_ns)

    def shift(self, ns: int) -> None:
        """The recording's clock stood still for ``ns`` (a lockstep pause)."""
        if self.t0_mono is not None:
            self.t0_mono += ns
