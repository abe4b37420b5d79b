"""Replay node: publishes a recording's keys with their original timing.

Stands in for any node (``--replace camera_sim=replay:run.mcap``): the launcher
gives it the replaced node's output keys, so the rest of the graph cannot tell.
Payloads go out unchanged (same stamps, seq, trace) at the recorded pace; camera frames
as recorded (JPEG: readers decode them) or, ``images: bgr8``, decoded to raw pixels.
``lockstep``: after each message on ``lockstep.after`` the recording's clock pauses until
a message with the same ``stamp_ns`` arrives on ``lockstep.until`` (vision's detection of
that frame), so downstream sees the same order of inputs on every run, whatever the load.
The launcher calls :meth:`Replay.preflight` first: missing or decimated keys are refused.
"""

from __future__ import annotations

import sys
import time

from duav.runtime.node import Node, Rx, run_node
from duav.runtime.recording import (
    RecordingError,
    check_replay_source,
    describe_recording,
    key_matches,
    raw_image_payload,
)
from duav.runtime.replay import Cursor, ReplayConfig
from schemas import DecodeError
from schemas.codec import decode_header


class Replay(Node):
    """Publishes recorded payloads unchanged, at the recorded pace times ``speed``."""

    Config = ReplayConfig
    RUN_ARG = "file"

    @classmethod
    def preflight(cls, config: ReplayConfig, prefix: str, node_id: str) -> None:
        """Called by the launcher before the graph starts (raises ``RecordingError``)."""
        check_replay_source(config.file, [f"{prefix}/{k}" for k in config.keys],
                            f"node {node_id!r}")

    def setup(self) -> None:
        cfg = self.config
        try:
            self._open()
        except RecordingError as exc:
            print(f"[{self.id}] error: {exc}", file=sys.stderr, flush=True)
            raise SystemExit(2) from None
        # Declare every publisher now, before the graph starts: a publisher declared at its
        # first put loses the first messages while Zenoh sets up the routes.
        keys = [k for k in describe_recording(cfg.file).counts
                if key_matches(k, [f"{self.prefix}/{p}" for p in cfg.keys])]
        self._pubs: dict[str, object] = {k: self._publisher(k) for k in keys}
        self._awaiting: tuple[int, int] | None = None  # lockstep: (frame stamp, pause start)
        self.count("published", 0)
        if cfg.lockstep is not None:
            self.subscribe("ack", None, self._on_ack, key=cfg.lockstep.until)
        self._schedule_next()

    def _publisher(self, key: str) -> object:
        # images at bulk priority, as the camera sends them, so they never crowd out the rest
        return self.publisher(key, "bulk" if key.endswith("/image") else "data")

    def _open(self) -> None:
        c = self.config
        self.cur = Cursor(c.file, [f"{self.prefix}/{k}" for k in c.keys], c.start_s, c.end_s,
                          c.speed)

    def _schedule_next(self) -> None:
        pending = self.cur.pending
        if pending is None:
            self._at_end()
        elif self._awaiting is None:
            due = self.cur.due_ns(pending[1]) if self.cur.t0_mono is not None else 0
            self.call_at(max(due, time.monotonic_ns()), self._emit)

    def _emit(self) -> None:
        now = time.monotonic_ns()
        self.cur.start(now)
        step = self.config.lockstep
        while self.cur.pending is not None and self._awaiting is None:
            key, log_ns, payload = self.cur.pending
            if self.cur.due_ns(log_ns) > now:
                break
            pub = self._pubs.get(key)
            if pub is None:
                pub = self._pubs[key] = self._publisher(key)
            if self.config.images == "bgr8":
                try:
                    payload = raw_image_payload(payload)
                except ValueError:
                    self.count("undecodable_image")
            pub.put(payload)  # type: ignore[attr-defined]
            self.count("published")
            self.cur.advance()
            if step is not None and key == self.key(step.after):
                self._pause(payload, step.timeout_s)
        self._schedule_next()

    def _pause(self, payload: bytes, timeout_s: float) -> None:
        try:
            stamp = int(decode_header(payload)[0]["stamp_ns"])
        except (DecodeError, KeyError, TypeError, ValueError):
            return
        self._awaiting = (stamp, time.monotonic_ns())
        self.call_at(time.monotonic_ns() + int(timeout_s * 1e9),
                     lambda s=stamp: self._resume(s, timed_out=True))

    def _on_ack(self, payload: bytes, rx: Rx) -> None:
        try:
            stamp = decode_header(payload)[0].get("stamp_ns")
        except DecodeError:
            return
        if self._awaiting is not None and stamp == self._awaiting[0]:
            settle = self.config.lockstep.settle_s  # type: ignore[union-attr]
            self.call_at(time.monotonic_ns() + int(settle * 1e9), lambda: self._resume(stamp))

    def _resume(self, stamp: int, timed_out: bool = False) -> None:
        if self._awaiting is None or self._awaiting[0] != stamp:
            return
        if timed_out:
            self.count("lockstep_timeouts")
        self.cur.shift(time.monotonic_ns() - self._awaiting[1])  # the clock stood still
        self._awaiting = None
        self._schedule_next()

    def _at_end(self) -> None:
        st = self.cur.stats
        if st.truncated:
            self.event(f"recording truncated after {st.messages} messages: {st.error}",
                       level="warning")
        if self.config.loop and st.messages:
            self._open()
            self._schedule_next()
            return
        self.event(f"end of recording: {self.counters.get('published', 0)} messages replayed")
        if self.config.stop_graph_at_end:
            self.call_at(time.monotonic_ns() + int(self.config.linger_s * 1e9),
                         lambda: self.session.put(self.key("control/stop"), b"end of replay"))
        elif self.config.exit_at_end:
            self.request_stop("end of recording")


NODE = Replay

if __name__ == "__main__":
    run_node(NODE)
