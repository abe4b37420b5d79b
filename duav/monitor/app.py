"""The laptop monitor: a client app that shows a running graph (``python -m duav.monitor``).

It opens a **client** session to the robot's endpoint (``--connect tcp/ROBOT:7447``) and
subscribes only to small keys -- health, events, liveliness, the strategy state, the
estimate, the arm state, the simulation truth -- never to ``**``: camera images would
otherwise cross the (Wi-Fi) link to the laptop.

Views (see ``--help``):

* default: a live text view redrawn at ~2 Hz (``--plain``: the same snapshot printed as
  lines, for logs; ``--once``: one snapshot after ``--wait`` seconds, exit status 1 if no
  node is alive);
* ``--echo KEY``: decode and print every message on a key, arrays summarised;
* ``--hz KEY``: rate, period jitter and bytes/s over a sliding window;
* ``set NODE.PARAM VALUE``: change a parameter through the node's queryable
  ``<prefix>/config/<node>`` (VALUE is YAML); exit status 1 if the node rejects it;
* ``get [NODE]``: the current parameters of a node (or of every node), read from the
  read-only ``<prefix>/params/<node>``;
* ``command CMD [STRATEGY]``: a strategy command on ``<prefix>/strategy/command``
  (``idle``, ``start``, ``allow catch``, ``disallow catch``, or a JSON object).

Security (a graph with ``security: {enabled: true}``, see docs/security.md): ``--user`` /
``--password`` (default: the ``monitor`` user of the credentials directory, if there is
one), ``--ca`` for ``tls/`` endpoints and ``--cert``/``--key`` for mutual TLS.  The
router drops what a role may not do without telling anyone; the monitor notices a
``set`` or ``command`` nobody answered while the node is alive and says which role it
needs (exit status 3).

``KEY`` is relative to ``--prefix`` unless it already starts with ``<prefix>/``.
``--count N`` / ``--duration S`` bound ``--echo`` and ``--hz``.

The state is kept by :class:`MonitorState`, fed raw ``(key, payload, recv_ns)`` (and is
unit-testable); :func:`main` wires it to a :class:`duav.runtime.client.ClientSession` -- the
app imports no Zenoh (only ``duav.runtime`` does).
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

import numpy as np
import yaml

from duav.runtime.client import ClientSession, ZenohStartError, query_params
from duav.security import SecurityError
from duav.security.credentials import load_users, security_dir, tls_files
from duav.security.launch import client_config
from duav.security.policy import fail_fast, merge
from schemas import (
    ArmState,
    DecodeError,
    Estimate,
    Event,
    Health,
    SimDrone,
    StrategyState,
    decode,
    decode_with_pub_ns,
)

EXIT_OK, EXIT_REJECTED, EXIT_ERROR, EXIT_DENIED = 0, 1, 2, 3
QUALITY = {-1: "?", 0: "UNACCEPTABLE", 1: "BAD", 2: "OK", 3: "PERFECT"}
FRI_STATE = {-1: "invalid", 0: "off", 1: "monitor", 2: "command"}
RATE_WINDOW_S = 2.0


# -- formatting helpers ----------------------------------------------------------------------

def summarize_array(a: np.ndarray, max_elems: int = 16) -> str:
    """A short text for an array: the values if small, else dtype, shape and range."""
    if a.size <= max_elems:
        if a.dtype.kind == "f":
            body = np.array2string(a, precision=4, suppress_small=True, separator=", ",
                                   max_line_width=10_000)
        else:
            body = np.array2string(a, separator=", ", max_line_width=10_000)
        return " ".join(body.split())
    desc = f"<{a.dtype} {'x'.join(map(str, a.shape))}"
    if a.dtype.kind in "biuf" and a.size:
        finite = a[np.isfinite(a)] if a.dtype.kind == "f" else a
        if finite.size:
            desc += (f" min {finite.min():.4g} max {finite.max():.4g} "
                     f"mean {float(finite.mean()):.4g}")
    return desc + ">"


def _fmt_value(v: Any) -> str:
    if isinstance(v, np.ndarray):
        return summarize_array(v)
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, dict):
        if not v:
            return "{}"
        return "{" + ", ".join(f"{k}: {_fmt_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_fmt_value(x) for x in v) + "]"
    return repr(v) if isinstance(v, str) else str(v)


def format_message(key: str, payload: bytes, recv_ns: int) -> str:
    """Decode one payload and format it for ``--echo`` (a header line, then one field a line)."""
    try:
        msg, pub_ns = decode_with_pub_ns(payload)
    except DecodeError as exc:
        return f"--- {key}  <{len(payload)} bytes, not decodable: {exc}>"
    head = f"--- {key}  {type(msg).__name__}  {len(payload)} B"
    stamp = getattr(msg, "stamp_ns", 0)
    if stamp:
        head += f"  age {(recv_ns - stamp) / 1e6:.1f} ms"
    if pub_ns:
        head += f"  (pub->recv {(recv_ns - pub_ns) / 1e6:.1f} ms)"
    lines = [head]
    for name in type(msg).model_fields:
        lines.append(f"  {name}: {_fmt_value(getattr(msg, name))}")
    return "\n".join(lines)


def position_sigma_g(g_T_m: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """1-sigma of the marker position along g's axes, shape (3,).

    ``cov`` is the right perturbation of ``g_T_m`` in (omega, v) order, so the position
    covariance in g is ``R cov[3:, 3:] R^T`` with ``R = g_T_m[:3, :3]``.
    """
    R = g_T_m[:3, :3]
    P = R @ cov[3:, 3:] @ R.T
    return np.sqrt(np.clip(np.diag(P), 0.0, None))


# -- the state -------------------------------------------------------------------------------

class _Rate:
    """Receive rate and bytes/s over a sliding window of arrival times."""

    def __init__(self, window_s: float = RATE_WINDOW_S) -> None:
        self.window_ns = int(window_s * 1e9)
        self.t: collections.deque[int] = collections.deque()
        self.b: collections.deque[int] = collections.deque()
        self.total = 0

    def add(self, recv_ns: int, nbytes: int) -> None:
        self.t.append(recv_ns)
        self.b.append(nbytes)
        self.total += 1
        self._trim(recv_ns)

    def _trim(self, now_ns: int) -> None:
        while self.t and self.t[0] < now_ns - self.window_ns:
            self.t.popleft()
            self.b.popleft()

    def hz(self, now_ns: int) -> float:
        self._trim(now_ns)
        return len(self.t) / (self.window_ns / 1e9)


@dataclass
class _NodeView:
    alive: bool = False
    seen_alive: bool = False
    health: Health | None = None
    health_recv_ns: int = 0


@dataclass
class MonitorState:
    """Everything the monitor shows, fed by :meth:`on_sample` / :meth:`on_alive` (thread-safe)."""

    prefix: str
    max_events: int = 8
    nodes: dict[str, _NodeView] = field(default_factory=dict)
    events: collections.deque[tuple[int, Event]] = field(
        default_factory=lambda: collections.deque(maxlen=50))
    strategy: StrategyState | None = None
    strategy_since_ns: int = 0
    transitions: int = 0
    catches: list[dict[str, Any]] = field(default_factory=list)
    decode_errors: int = 0

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[bytes, int]] = {}
        self._rates: dict[str, _Rate] = collections.defaultdict(_Rate)
        p = self.prefix
        self.k_strategy = f"{p}/strategy/state"
        self.k_estimate = f"{p}/fusion/estimate"
        self.k_arm = f"{p}/arm/state"
        self.k_truth = f"{p}/sim/drone"

    def sample_keys(self) -> list[str]:
        """The key expressions to subscribe to (liveliness: :meth:`alive_key`)."""
        p = self.prefix
        return [f"{p}/health/*", f"{p}/events/*", self.k_strategy, self.k_estimate,
                self.k_arm, self.k_truth]

    def alive_key(self) -> str:
        return f"{self.prefix}/alive/*"

    # -- input ---------------------------------------------------------------------------

    def on_alive(self, key: str, alive: bool) -> None:
        node = key.rsplit("/", 1)[-1]
        with self._lock:
            nv = self.nodes.setdefault(node, _NodeView())
            nv.alive = alive
            nv.seen_alive = nv.seen_alive or alive

    def on_sample(self, key: str, payload: bytes, recv_ns: int) -> None:
        with self._lock:
            self._rates[key].add(recv_ns, len(payload))
            try:
                if key.startswith(f"{self.prefix}/health/"):
                    h = decode(payload, Health)
                    nv = self.nodes.setdefault(h.node, _NodeView())
                    nv.health, nv.health_recv_ns = h, recv_ns
                elif key.startswith(f"{self.prefix}/events/"):
                    self.events.append((recv_ns, decode(payload, Event)))
                elif key == self.k_strategy:
                    s = decode(payload, StrategyState)
                    if self.strategy is None or s.strategy != self.strategy.strategy:
                        self.strategy_since_ns = recv_ns
                        if self.strategy is not None:
                            self.transitions += 1
                    self.strategy = s
                    if s.catch and (not self.catches or self.catches[-1] != s.catch):
                        self.catches.append(s.catch)
                else:  # high-rate keys: keep the raw payload, decode when drawing
                    self._latest[key] = (payload, recv_ns)
            except DecodeError:
                self.decode_errors += 1

    # -- output --------------------------------------------------------------------------

    def alive_nodes(self) -> list[str]:
        with self._lock:
            return sorted(n for n, v in self.nodes.items() if v.alive)

    def _latest_msg(self, key: str, cls: type) -> tuple[Any, int] | None:
        got = self._latest.get(key)
        if got is None:
            return None
        try:
            return decode(got[0], cls), got[1]
        except DecodeError:
            self.decode_errors += 1
            return None

    def render(self, now_ns: int | None = None, width: int = 120) -> list[str]:
        """The snapshot as text lines (no ANSI codes)."""
        now = time.time_ns() if now_ns is None else now_ns
        with self._lock:
            lines = [f"duav monitor  prefix={self.prefix}  "
                     f"{time.strftime('%H:%M:%S', time.localtime(now / 1e9))}"
                     + (f"  decode errors {self.decode_errors}" if self.decode_errors else "")]
            lines += self._render_nodes(now)
            lines += self._render_strategy(now)
            lines += self._render_estimate(now)
            lines += self._render_arm(now)
            lines += self._render_events()
        return [ln if len(ln) <= width else ln[:width - 1] + "~" for ln in lines]

    def _render_nodes(self, now: int) -> list[str]:
        alive = sum(v.alive for v in self.nodes.values())
        out = ["", f"NODES  {alive} alive / {len(self.nodes)} seen"]
        if not self.nodes:
            return [*out, "  (no liveliness token or health on "
                          f"{self.prefix}/alive/*, {self.prefix}/health/*)"]
        out.append(f"  {'node':<14}{'state':<7}{'up[s]':>8}{'rss[MB]':>9}{'cpu%':>6}"
                   f"{'drops':>7}{'decerr':>7}  rates [Hz] | latency p50 [ms]")
        for name in sorted(self.nodes):
            v = self.nodes[name]
            h = v.health
            state = "alive" if v.alive else ("gone" if v.seen_alive else "?")
            if h is None:
                out.append(f"  {name:<14}{state:<7}{'-':>8}{'-':>9}{'-':>6}{'-':>7}{'-':>7}"
                           "  (no health yet)")
                continue
            age_s = (now - v.health_recv_ns) / 1e9
            if v.alive and age_s > 3.0:
                state = "stale"
            rates = " ".join(f"{k}={r:.1f}" for k, r in sorted(h.rates_hz.items())) or "-"
            lat = " ".join(f"{k}={x:.2f}" for k, x in sorted(h.latency_ms.items()))
            out.append(f"  {name:<14}{state:<7}{h.uptime_s:>8.1f}{h.rss_mb:>9.1f}"
                       f"{h.cpu_pct:>6.1f}{sum(h.drops.values()):>7d}"
                       f"{sum(h.decode_errors.values()):>7d}  {rates}"
                       + (f" | {lat}" if lat else ""))
        return out

    def _render_strategy(self, now: int) -> list[str]:
        s = self.strategy
        if s is None:
            return ["", f"STRATEGY  - (nothing on {self.k_strategy})"]
        since = (now - self.strategy_since_ns) / 1e9
        out = ["", f"STRATEGY  {s.strategy}  for {since:.1f} s"
               + (f"  (from {s.previous}: {s.reason})" if s.previous or s.reason else "")
               + f"  transitions seen {self.transitions}"]
        if s.allowed:
            out.append(f"  allowed: {', '.join(s.allowed)}")
        if s.counters:
            out.append("  counters: " + " ".join(f"{k}={v}" for k, v in s.counters.items()))
        for c in self.catches[-3:]:
            out.append(f"  catch: {_fmt_value(c)}")
        return out

    def _render_estimate(self, now: int) -> list[str]:
        got = self._latest_msg(self.k_estimate, Estimate)
        if got is None:
            return ["", f"ESTIMATE  - (nothing on {self.k_estimate})"]
        e, recv = got
        hz = self._rates[self.k_estimate].hz(now)
        p = e.g_T_m[:3, 3]
        sig = position_sigma_g(e.g_T_m, e.cov)
        sig_rot = np.degrees(np.sqrt(np.clip(np.diag(e.cov)[:3], 0.0, None)))
        out = ["", f"ESTIMATE  {e.estimator}  {hz:.0f} Hz  "
               f"{'RELIABLE' if e.reliable else 'UNRELIABLE'}  vision age {e.vision_age_s:.2f} s"
               f"  vision success {e.success_rate:.0%}  age {(now - recv) / 1e9:.1f} s"]
        out.append("  g_p_m [m]  " + "  ".join(
            f"{a} {p[i]:+.4f} ±{sig[i]:.4f}" for i, a in enumerate("xyz"))
            + f"   (1σ)  rot 1σ {' '.join(f'{x:.2f}' for x in sig_rot)} deg")
        out.append(f"  v_g [m/s] {' '.join(f'{x:+.3f}' for x in e.v_g)}")
        truth = self._latest_msg(self.k_truth, SimDrone)
        if truth is not None:
            err = np.linalg.norm(truth[0].g_T_m[:3, 3] - p) * 1e3
            out.append(f"  vs sim truth: position error {err:.1f} mm")
        return out

    def _render_arm(self, now: int) -> list[str]:
        got = self._latest_msg(self.k_arm, ArmState)
        if got is None:
            return ["", f"ARM/FRI  - (nothing on {self.k_arm})"]
        a, recv = got
        hz = self._rates[self.k_arm].hz(now)
        krc = FRI_STATE.get(a.fri_state, a.fri_state)
        out = ["", f"ARM/FRI  remote {a.remote_state}  KRC {krc}"
               f"  quality {QUALITY.get(a.quality, a.quality)}  power {a.power:#x}  {hz:.0f} Hz"
               f"  age {(now - recv) / 1e9:.1f} s"]
        p = a.g_T_h[:3, 3]
        out.append(f"  g_p_h [m] {' '.join(f'{x:+.4f}' for x in p)}")
        if a.counters:
            out.append("  counters: " + " ".join(f"{k}={v}" for k, v in a.counters.items()))
        if a.reply_latency_us:
            out.append("  reply latency [us]: " + " ".join(
                f"{k}={v:.0f}" for k, v in a.reply_latency_us.items()))
        return out

    def _render_events(self) -> list[str]:
        out = ["", "EVENTS"]
        if not self.events:
            return [*out, "  (none yet)"]
        for _, ev in list(self.events)[-self.max_events:]:
            t = time.strftime("%H:%M:%S", time.localtime(ev.stamp_ns / 1e9))
            out.append(f"  {t} {ev.node:<12} {ev.level:<7} {ev.text}")
        return out


# -- rate statistics for --hz -----------------------------------------------------------------

@dataclass(frozen=True)
class HzStats:
    n: int
    rate_hz: float
    period_mean_ms: float
    jitter_ms: float  # standard deviation of the period
    period_min_ms: float
    period_max_ms: float
    bytes_per_s: float

    def line(self) -> str:
        if self.n < 2:
            return f"n={self.n}  (need two messages for a rate)"
        return (f"rate {self.rate_hz:8.2f} Hz  period mean {self.period_mean_ms:.2f} ms  "
                f"jitter {self.jitter_ms:.2f} ms  min {self.period_min_ms:.2f}  "
                f"max {self.period_max_ms:.2f}  {_fmt_bytes(self.bytes_per_s)}/s  n={self.n}")


def _fmt_bytes(b: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if abs(b) < 1000 or unit == "GB":
            return f"{b:.1f} {unit}"
        b /= 1000
    return f"{b:.1f} GB"


def hz_stats(recv_ns: Sequence[int], sizes: Sequence[int]) -> HzStats:
    """Rate over the arrival times (ns): n-1 periods over the span; bytes/s over the span."""
    n = len(recv_ns)
    if n < 2:
        return HzStats(n, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)
    t = np.asarray(recv_ns, dtype=np.float64) / 1e9
    d = np.diff(t)
    span = t[-1] - t[0]
    if span <= 0:
        return HzStats(n, math.inf, 0.0, 0.0, 0.0, 0.0, math.inf)
    return HzStats(n, (n - 1) / span, float(d.mean() * 1e3), float(d.std() * 1e3),
                   float(d.min() * 1e3), float(d.max() * 1e3),
                   float(sum(list(sizes)[1:]) / span))


# -- the Zenoh side ---------------------------------------------------------------------------

def _full_key(prefix: str, key: str) -> str:
    return key if key.startswith(f"{prefix}/") or key == prefix else f"{prefix}/{key}"


class _Stopper:
    """Ctrl-C / SIGTERM / a deadline end the loop; waits are bounded and interruptible."""

    def __init__(self, duration_s: float | None = None) -> None:
        self.ev = threading.Event()
        self.deadline = time.monotonic() + duration_s if duration_s else math.inf
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self.ev.set())

    def wait(self, s: float) -> bool:
        """Sleep up to ``s`` (cut by the deadline); True when the loop should end."""
        left = self.deadline - time.monotonic()
        self.ev.wait(max(0.0, min(s, left)))
        return self.ev.is_set() or time.monotonic() >= self.deadline


def run_view(session: ClientSession, args: argparse.Namespace, out: TextIO) -> int:
    st = MonitorState(args.prefix)
    decls = [session.subscribe_alive(st.alive_key(), st.on_alive)]
    for k in st.sample_keys():
        decls.append(session.subscribe(k, st.on_sample))
    try:
        if args.once:
            _Stopper(args.wait).wait(args.wait)
            out.write("\n".join(st.render(width=10_000)) + "\n")
            out.flush()
            return EXIT_OK if st.alive_nodes() else EXIT_REJECTED
        stop = _Stopper(args.duration)
        redraw = not args.plain and out.isatty()
        period = args.period if args.period else (0.5 if redraw else 2.0)
        if redraw:
            out.write("\x1b[?25l\x1b[2J")
        try:
            while True:
                if redraw:
                    size = shutil.get_terminal_size()
                    lines = st.render(width=size.columns)[:max(1, size.lines - 1)]
                    # home, each line then clear-to-end-of-line, clear below: no flicker
                    out.write("\x1b[H" + "".join(ln + "\x1b[K\n" for ln in lines) + "\x1b[J")
                else:
                    out.write("\n".join(st.render(width=10_000)) + "\n" + "-" * 40 + "\n")
                out.flush()
                if stop.wait(period):
                    break
        finally:
            if redraw:
                out.write("\x1b[?25h")
                out.flush()
        return EXIT_OK
    finally:
        for d in decls:
            d.undeclare()


def run_echo(session: ClientSession, args: argparse.Namespace, out: TextIO) -> int:
    key = _full_key(args.prefix, args.echo)
    q: collections.deque[tuple[str, bytes, int]] = collections.deque()
    got = threading.Event()

    def on_sample(k: str, payload: bytes, recv_ns: int) -> None:
        q.append((k, payload, recv_ns))
        got.set()

    sub = session.subscribe(key, on_sample)
    stop = _Stopper(args.duration)
    n = 0
    try:
        while not (args.count and n >= args.count):
            while q and not (args.count and n >= args.count):
                k, payload, recv = q.popleft()
                out.write(format_message(k, payload, recv) + "\n")
                n += 1
            out.flush()
            if args.count and n >= args.count:
                break
            got.clear()
            if q:
                continue
            left = stop.deadline - time.monotonic()
            got.wait(max(0.0, min(0.2, left)))
            if stop.ev.is_set() or (time.monotonic() >= stop.deadline and not q):
                break
    finally:
        sub.undeclare()
    if n == 0:
        print(f"no message on {key}", file=sys.stderr)
        return EXIT_REJECTED
    return EXIT_OK


def run_hz(session: ClientSession, args: argparse.Namespace, out: TextIO) -> int:
    key = _full_key(args.prefix, args.hz)
    lock = threading.Lock()
    window_ns = int(args.window * 1e9)
    times: collections.deque[int] = collections.deque()
    sizes: collections.deque[int] = collections.deque()
    total = [0]

    def on_sample(_k: str, payload: bytes, now: int) -> None:
        with lock:
            times.append(now)
            sizes.append(len(payload))
            total[0] += 1
            while times and times[0] < now - window_ns:
                times.popleft()
                sizes.popleft()

    sub = session.subscribe(key, on_sample)
    stop = _Stopper(args.duration)
    out.write(f"{key}: window {args.window:g} s\n")
    try:
        while True:
            done = stop.wait(1.0)
            with lock:
                s = hz_stats(list(times), list(sizes))
                n_total = total[0]
            out.write(s.line() + "\n")
            out.flush()
            if done or (args.count and n_total >= args.count):
                break
    finally:
        sub.undeclare()
    return EXIT_OK if n_total else EXIT_REJECTED


def _no_reply(session: ClientSession, prefix: str, node: str, out: TextIO, family: str = "config",
              user: str | None = None, what: str = "changing parameters",
              key: str | None = None) -> int:
    """No answer: the node is not there -- or it is alive and the router dropped the query
    (access control denies silently)."""
    alive = _alive_nodes(session, prefix)
    key = key or f"{prefix}/{family}/{node}"
    if node in alive and family != "params":
        print(f"error: denied: {node} is alive but nobody answered on {key}: the router "
              f"dropped the query (access control). {what.capitalize()} needs a user with "
              f"the operator role; you connected as {repr(user) if user else 'no user'} "
              "(see docs/security.md)", file=sys.stderr)
        return EXIT_DENIED
    print(f"error: no node answered on {key} (alive nodes: "
          f"{', '.join(alive) or 'none'})", file=sys.stderr)
    return EXIT_ERROR


def _set_nested(params: dict[str, Any], path: list[str], value: Any) -> dict[str, Any]:
    """The top-level update that sets ``path`` (``a.b.c``) to ``value`` in ``params``."""
    if len(path) == 1:
        return {path[0]: value}
    top = json.loads(json.dumps(params.get(path[0], {})))
    if not isinstance(top, dict):
        raise ValueError(f"parameter {path[0]!r} is not a mapping; cannot set "
                         f"{'.'.join(path)}")
    cur = top
    for part in path[1:-1]:
        nxt = cur.setdefault(part, {})
        if not isinstance(nxt, dict):
            raise ValueError(f"{part!r} in {'.'.join(path)} is not a mapping")
        cur = nxt
    cur[path[-1]] = value
    return {path[0]: top}


def run_set(session: ClientSession, args: argparse.Namespace, out: TextIO) -> int:
    node, sep, param = args.target.partition(".")
    if not sep or not node or not param:
        print(f"error: expected NODE.PARAM, got {args.target!r}", file=sys.stderr)
        return EXIT_ERROR
    try:
        value = yaml.safe_load(args.value)
    except yaml.YAMLError as exc:
        print(f"error: VALUE is not YAML: {exc}", file=sys.stderr)
        return EXIT_ERROR
    path = param.split(".")
    if len(path) > 1:
        cur = query_params(session, args.prefix, node, None, args.timeout, "params")
        if not cur or not isinstance(cur[0][1], dict):
            return _no_reply(session, args.prefix, node, out, "params")
        try:
            update = _set_nested(cur[0][1].get("params", {}), path, value)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_ERROR
    else:
        update = {param: value}
    replies = query_params(session, args.prefix, node, json.dumps(update).encode(),
                            args.timeout)
    if not replies:
        return _no_reply(session, args.prefix, node, out, user=args.user)
    _, r = replies[0]
    if isinstance(r, str):
        print(f"error: {node}: {r}", file=sys.stderr)
        return EXIT_ERROR
    if r.get("ok"):
        out.write(f"ok: {node}.{param} = {json.dumps(value)}\n")
        out.write(yaml.safe_dump({node: r.get("params", {})}, sort_keys=False))
        return EXIT_OK
    out.write(f"rejected: {node}.{param} = {json.dumps(value)}: {r.get('reason', '?')}\n")
    out.write(yaml.safe_dump({node: r.get("params", {})}, sort_keys=False))
    return EXIT_REJECTED


def _alive_nodes(session: ClientSession, prefix: str) -> list[str]:
    return sorted(k.rsplit("/", 1)[-1] for k in session.alive(f"{prefix}/alive/*"))


def run_get(session: ClientSession, args: argparse.Namespace, out: TextIO) -> int:
    # Nodes reply on the query's key expression, so a wildcard query cannot tell who
    # answered: ask each alive node by name.
    nodes = [args.node] if args.node else _alive_nodes(session, args.prefix)
    if not nodes:
        print(f"error: no node alive on {args.prefix}/alive/*", file=sys.stderr)
        return EXIT_ERROR
    status = EXIT_OK
    for node in nodes:
        replies = query_params(session, args.prefix, node, None, args.timeout, "params")
        if not replies:
            status = max(status, _no_reply(session, args.prefix, node, out, "params"))
            continue
        r = replies[0][1]
        if isinstance(r, str):
            print(f"error: {node}: {r}", file=sys.stderr)
            status = EXIT_ERROR
        else:
            out.write(yaml.safe_dump({node: r.get("params", {})}, sort_keys=False))
    return status


def parse_command(words: list[str]) -> dict[str, Any]:
    """``idle`` / ``start`` / ``allow catch`` / ``disallow catch`` / a JSON object."""
    if len(words) == 1 and words[0].lstrip().startswith("{"):
        doc = json.loads(words[0])
        if not isinstance(doc, dict):
            raise ValueError("a JSON command must be an object such as {\"cmd\": \"idle\"}")
        return doc
    if len(words) == 1:
        return {"cmd": words[0]}
    if len(words) == 2:
        return {"cmd": words[0], "strategy": words[1]}
    raise ValueError(f"expected CMD [STRATEGY] or a JSON object, got {' '.join(words)!r}")


def run_command(session: ClientSession, args: argparse.Namespace, out: TextIO) -> int:
    try:
        cmd = parse_command(args.words)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    key = f"{args.prefix}/strategy/command"
    replies = session.query(key, json.dumps(cmd).encode(), args.timeout)
    if not replies:
        return _no_reply(session, args.prefix, "strategy", out, "command", args.user,
                         "strategy commands", key=key)
    r = replies[0]
    if not r.ok:
        print(f"error: {r.payload.decode(errors='replace')}", file=sys.stderr)
        return EXIT_ERROR
    try:
        body = json.loads(r.payload)
    except ValueError as exc:
        print(f"error: unreadable reply on {key}: {exc}", file=sys.stderr)
        return EXIT_ERROR
    ok = isinstance(body, dict) and bool(body.get("ok"))
    reason = body.get("reason", "") if isinstance(body, dict) else body
    out.write(f"{'ok' if ok else 'refused'}: {json.dumps(cmd)}: {reason}\n")
    return EXIT_OK if ok else EXIT_REJECTED


def build_parser(prog: str = "python -m duav.monitor") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=prog, description="Watch a running duav graph from another machine (Zenoh client).",
        epilog="KEY is relative to --prefix unless it starts with '<prefix>/'. Examples: "
               f"{prog} --connect tcp/robot:7447 | --echo arm/state --count 3 | "
               "--hz fusion/estimate --duration 5 | set strategy.v_max_mps 0.3 | get fri")
    ap.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                    help="robot's Zenoh endpoint (repeatable; default tcp/127.0.0.1:7447)")
    ap.add_argument("--prefix", default="duav", help="graph key prefix (default duav)")
    sec = ap.add_argument_group("security (graphs with security on; see docs/security.md)")
    sec.add_argument("--user", default=None,
                     help="user name (default: 'monitor' if the credentials directory has it)")
    sec.add_argument("--password", default=None,
                     help="password (default: $DUAV_PASSWORD, else the credentials directory)")
    sec.add_argument("--credentials", default=None, metavar="DIR",
                     help="credentials directory (default $DUAV_SECURITY_DIR or ~/.config/duav)")
    sec.add_argument("--ca", default=None, metavar="PEM",
                     help="CA certificate for tls/ endpoints (default DIR/tls/ca.pem)")
    sec.add_argument("--cert", default=None, metavar="PEM",
                     help="client certificate for mutual TLS (default DIR/tls/USER.pem)")
    sec.add_argument("--key", default=None, metavar="PEM",
                     help="client private key for mutual TLS (default DIR/tls/USER-key.pem)")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--once", action="store_true",
                      help="print one snapshot after --wait seconds and exit "
                           "(status 1 if no node is alive)")
    mode.add_argument("--plain", action="store_true",
                      help="print snapshots as plain lines (no redraw), for logs")
    mode.add_argument("--echo", metavar="KEY", help="decode and print each message on KEY")
    mode.add_argument("--hz", metavar="KEY", help="rate, jitter and bytes/s of KEY")
    ap.add_argument("--wait", type=float, default=3.0, metavar="S",
                    help="--once: seconds to listen before the snapshot (default 3)")
    ap.add_argument("--period", type=float, default=0.0, metavar="S",
                    help="seconds between snapshots (default 0.5 live, 2 plain)")
    ap.add_argument("--window", type=float, default=5.0, metavar="S",
                    help="--hz: sliding window (default 5 s)")
    ap.add_argument("--count", type=int, default=0, metavar="N",
                    help="--echo/--hz: exit after N messages")
    ap.add_argument("--duration", type=float, default=0.0, metavar="S",
                    help="exit after S seconds (echo/hz/live view; 0: until Ctrl-C)")
    ap.add_argument("--timeout", type=float, default=5.0, metavar="S",
                    help="set/get: seconds to wait for the node's reply (default 5)")
    sub = ap.add_subparsers(dest="cmd")
    s = sub.add_parser("set", help="change a parameter: set NODE.PARAM VALUE (VALUE is YAML)")
    s.add_argument("target", metavar="NODE.PARAM")
    s.add_argument("value", metavar="VALUE")
    g = sub.add_parser("get", help="current parameters of NODE (default: every node)")
    g.add_argument("node", nargs="?", default=None, metavar="NODE")
    c = sub.add_parser("command", help="strategy command: idle | start | allow S | "
                       "disallow S | a JSON object (needs the operator role)")
    c.add_argument("words", nargs="+", metavar="CMD")
    return ap


def client_security(args: argparse.Namespace, connect: list[str]) -> tuple[
        dict[str, Any] | None, bool]:
    """(extra session config, chosen automatically) from the security options.

    Explicit ``--user``: its password from ``--password``, $DUAV_PASSWORD or the
    credentials directory.  No ``--user``: the directory's ``monitor`` user if there is
    one (automatic: the caller retries without credentials if the router has none).
    """
    import os

    d = security_dir(override=args.credentials)
    users = load_users(d)
    auto = args.user is None
    user = args.user if not auto else ("monitor" if "monitor" in users else None)
    password = args.password or os.environ.get("DUAV_PASSWORD") or users.get(user or "")
    if user is not None and not password:
        raise SecurityError(f"no password for user {user!r}: give --password, set "
                            f"DUAV_PASSWORD, or put it in {d / 'credentials.yaml'}")
    tf = tls_files(d)
    ca, cert, key = args.ca, args.cert, args.key
    if any(e.startswith("tls/") for e in connect):
        ca = ca or (str(tf.ca) if tf.ca.exists() else None)
        if cert is None and user is not None and tf.have(user):
            cert, key = str(tf.cert(user)), str(tf.key(user))
    args.user = user
    if user is None and not (ca or cert):
        return None, False
    return client_config(user, password, ca, cert, key), auto


#: the directory's ``monitor`` user is a guess: a router without authentication refuses it,
#: and Zenoh tells that only by timing out, so the guess gets this long (a handshake takes
#: milliseconds on loopback and a LAN) before the session is opened without credentials
GUESS_TIMEOUT_MS = 1500


def open_client(args: argparse.Namespace, connect: list[str]) -> ClientSession:
    """The client session of the monitor and the laptop view, security from the options.

    With no ``--user`` the credentials directory's ``monitor`` user is tried first (briefly:
    :data:`GUESS_TIMEOUT_MS`), then no credentials (a graph with security off), then the
    guess again at the full timeout (a loaded router slow to authenticate).  Raises
    :class:`ZenohStartError` (or :class:`SecurityError`) with what to check.
    """
    extra, auto = client_security(args, connect)
    if not auto:
        return ClientSession.open(connect, extra)
    guessed = args.user
    try:
        return ClientSession.open(connect, merge(extra or {}, fail_fast(GUESS_TIMEOUT_MS)))
    except ZenohStartError:
        pass
    args.user = None
    try:
        return ClientSession.open(connect, client_config(None, None, args.ca))
    except ZenohStartError:
        args.user = guessed
        return ClientSession.open(connect, extra)


def main(argv: list[str] | None = None, out: TextIO | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    out = out or sys.stdout
    connect = args.connect or ["tcp/127.0.0.1:7447"]
    if args.cmd and (args.once or args.plain or args.echo or args.hz):
        ap.error(f"'{args.cmd}' does not combine with --once/--plain/--echo/--hz")
    try:
        session = open_client(args, connect)
    except (ZenohStartError, SecurityError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    runner: Callable[[ClientSession, argparse.Namespace, TextIO], int]
    if args.cmd == "set":
        runner = run_set
    elif args.cmd == "command":
        runner = run_command
    elif args.cmd == "get":
        runner = run_get
    elif args.echo:
        runner = run_echo
    elif args.hz:
        runner = run_hz
    else:
        runner = run_view
    try:
        return runner(session, args, out)
    except BrokenPipeError:  # `... | head`
        return EXIT_OK
    finally:
        session.close()
