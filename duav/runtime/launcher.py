"""The launcher: validate a graph, open its Zenoh endpoint, start and supervise its nodes.

``python launcher.py graph.yaml [options]`` -- see ``--help``.  Order of events:

1. load the graph, apply ``--replace``/``--set``/``--record``, choose this machine's
   nodes (``--host``/``--only``), import every node module and validate its params
   against the node's config model.  Any error: a message naming the file, node,
   field, value and what is allowed; exit status 2; nothing started.
2. open the embedded Zenoh router on the graph's ``zenoh.listen`` endpoints (port in
   use: exit 2).
3. start each node as its own OS process in its own process group (the node pins
   itself and sets its realtime policy before Zenoh starts its threads); wait for each
   node's liveliness token, never sleeping; a node that exits or times out before it is
   ready fails the start (with its last error output).  Nodes whose class sets
   ``START_FIRST`` (the recorder) are started and ready before the others, so that a
   recording holds every message from each publisher's first.
4. supervise: restart by policy with backoff; a node that keeps failing stops the graph;
   a live status line; ``--duration`` bounds the run.
5. stop in waves of the node classes' ``STOP_WAVE`` -- the software, then simulated
   hardware (the KRC simulator sees its remote's last datagram, as a real KRC outlives the
   software), then the recorder: to each wave a stop request on ``<prefix>/control/stop``,
   then SIGTERM to each process group, then SIGKILL; a summary; exit status 0 only if no
   node failed.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from duav.runtime.graph import (
    REPO_ROOT,
    Graph,
    GraphError,
    NodeSpec,
    apply_enables,
    apply_overrides,
    apply_replacements,
    load_graph,
    node_class,
    resolve_run,
    this_host,
    validate_params,
    validated_inputs,
)
from duav.runtime.node import SPEC_ENV, NodeRuntimeSpec
from duav.runtime.progress import Progress
from duav.runtime.spec import autogroup_nice, set_autogroup_nice, set_nice
from duav.runtime.zsession import ZenohStartError, open_session
from duav.security import SecurityError
from duav.security.launch import SessionPlan
from duav.security.launch import plan as plan_security
from duav.security.policy import check_endpoints
from schemas import DecodeError, Health, decode

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


#: seconds the graph stays up after its mission completed (two strategy state periods)
MISSION_LINGER_S = 1.0


@dataclass
class Proc:
    spec: NodeSpec
    path: Path
    popen: subprocess.Popen[bytes] | None = None
    ready: bool = False
    restarts: int = 0
    state: str = "starting"  # starting, up, restarting, stopped, failed, exited
    exit_codes: list[int] = field(default_factory=list)
    tail: collections.deque[str] = field(default_factory=lambda: collections.deque(maxlen=25))
    started_at: float = 0.0
    restart_at: float | None = None
    health: Health | None = None
    zenoh: bool = True  # False: a plain process (the FRI loop): stopped by SIGTERM directly
    first: bool = False  # started, and ready, before the others (the recorder: START_FIRST)
    stop_wave: int = 0  # stopped after every node of a lower wave is gone (Node.STOP_WAVE)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python launcher.py",
        description="Start a duav dataflow graph: every node its own process on Zenoh. "
        "The default graph.yaml runs the whole simulated docking mission with no hardware.",
        epilog="examples:\n"
        "  python launcher.py graph.yaml --duration 60\n"
        "  python launcher.py graph.yaml --replace camera_sim=replay:runs/run.mcap\n"
        "  python launcher.py graph.yaml --only krc_sim      # the KRC simulator alone\n"
        "  python launcher.py graph.yaml --set vision.roi_margin_px=60\n"
        "  python launcher.py graphs/two_hosts.yaml --host robot-pc\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("graph", nargs="?", default="graph.yaml", help="graph file (default graph.yaml)")
    p.add_argument("--replace", action="append", default=[], metavar="NODE=RUN",
                   help="swap a node, e.g. camera_sim=replay:run.mcap (repeatable)")
    p.add_argument("--only", nargs="+", default=None, metavar="NODE",
                   help="run only these nodes (the rest may run elsewhere)")
    p.add_argument("--host", default=None,
                   help="run the nodes whose 'host' is NAME (default: nodes without a host)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds; exit 0 if the graph ran it cleanly")
    p.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                   help="override a node parameter (VALUE is YAML; repeatable)")
    p.add_argument("--enable", action="append", default=[], metavar="NODE",
                   help="start a node the graph declares with enabled: false, e.g. foxglove")
    p.add_argument("--record", default=None, metavar="PATH",
                   help="record to this MCAP file (default: the graph's recording settings)")
    p.add_argument("--no-record", action="store_true", help="do not record")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="override the graph's zenoh.listen (repeatable)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="override the graph's zenoh.connect, e.g. tcp/robot-pc:7447")
    p.add_argument("--status-period", type=float, default=2.0, metavar="S",
                   help="seconds between status lines (0: none)")
    p.add_argument("--quiet", action="store_true", help="do not echo node output")
    p.add_argument("--keep-running", action="store_true",
                   help="ignore the graph's stop_after_catch / mission.repeat (e.g. to use the "
                   "graph as load)")
    p.add_argument("--repeat", type=int, default=None, metavar="N",
                   help="stop after N catch cycles (overrides the graph's mission.repeat; "
                   "0: never)")
    p.add_argument("--check", action="store_true",
                   help="validate the graph and every node's params, then exit")
    p.add_argument("--stop-timeout", type=float, default=5.0, metavar="S",
                   help="seconds a node gets to stop after the stop request, and again after "
                   "SIGTERM, before SIGKILL")
    return p


def log(msg: str) -> None:
    print(f"[launcher] {msg}", file=sys.stderr, flush=True)


def prepare(args: argparse.Namespace) -> tuple[Graph, list[Proc], dict[str, Any]]:
    graph = load_graph(args.graph)
    base_dir = Path(args.graph).resolve().parent
    apply_replacements(graph, args.replace)
    apply_overrides(graph, args.set)
    if args.repeat is not None:
        if args.repeat < 0:
            raise GraphError(f"--repeat {args.repeat}: must be >= 0 (0: never stop for cycles)")
        graph.mission.repeat = args.repeat
        graph.stop_after_catch = False
    apply_enables(graph, args.enable)
    configure_recording(graph, args)
    if args.only:
        unknown = [n for n in args.only if not any(s.id == n for s in graph.nodes)]
        if unknown:
            raise GraphError(f"--only: unknown node(s) {unknown}; nodes are "
                             f"{', '.join(n.id for n in graph.nodes)}")
        chosen = [n for n in graph.nodes if n.id in args.only]
    else:
        me = this_host()
        chosen = [n for n in graph.nodes
                  if (n.host == args.host) or (args.host is None and n.host == me)]
    if graph.security.enabled:
        try:
            check_endpoints(args.listen or graph.zenoh.listen,
                            args.connect or graph.zenoh.connect, graph.source)
        except SecurityError as exc:
            raise GraphError(str(exc)) from None
    if not chosen:
        raise GraphError(f"{graph.source}: no node to run here (--host {args.host!r}, --only "
                         f"{args.only}); hosts in the graph: "
                         f"{sorted({str(n.host) for n in graph.nodes})}")
    configs = {}
    procs = []
    checks: list[tuple[NodeSpec, Any]] = []
    peer_checks: list[tuple[NodeSpec, Any]] = []
    for spec in chosen:
        cls = node_class(spec, graph.source, base_dir)
        configs[spec.id] = validate_params(spec, cls, graph.source)
        # The node process gets exactly what was validated (defaults and run argument included).
        spec.params = configs[spec.id].model_dump(mode="json")
        procs.append(Proc(spec, resolve_run(spec.run, base_dir),
                          zenoh=bool(getattr(cls, "ZENOH", True)),
                          first=bool(getattr(cls, "START_FIRST", False)),
                          stop_wave=int(getattr(cls, "STOP_WAVE", 0))))
        checks.append((spec, getattr(cls, "preflight", None)))
        peer_checks.append((spec, getattr(cls, "graph_check", None)))
    # Once every node's params are valid: the nodes' own checks of the outside world
    # (replay: does the recording hold the keys, undecimated?).
    for spec, preflight in checks:
        if preflight is None:
            continue
        try:
            preflight(configs[spec.id], graph.prefix, spec.id)
        except ValueError as exc:
            raise GraphError(f"{graph.source}: node {spec.id!r} ({spec.run}): {exc}") from None
    # ... and their checks against the other nodes' params (the strategy against the FRI
    # loop's limiter): one line per conflict, naming the file, the node and the field.
    problems = []
    for spec, graph_check in peer_checks:
        if graph_check is not None:
            problems += [f"{graph.source}: node {spec.id!r}: {p}"
                         for p in graph_check(configs[spec.id], configs)]
    if problems:
        raise GraphError("\n".join(problems))
    return graph, procs, configs


def configure_recording(graph: Graph, args: argparse.Namespace) -> None:
    rec = [n for n in graph.nodes if n.run.split(":")[0] == "recorder"]
    if args.no_record or not graph.recording.enabled:
        graph.nodes = [n for n in graph.nodes if n not in rec]
        return
    if args.record:
        if not rec:
            rec = [NodeSpec(id="recorder", run="recorder")]
            graph.nodes.append(rec[0])
        rec[0].params["path"] = args.record
    for r in rec:
        r.params.setdefault("dir", graph.recording.dir)
        r.params.setdefault("keys", graph.recording.keys)


class Launcher:
    def __init__(self, graph: Graph, procs: list[Proc], args: argparse.Namespace) -> None:
        self.graph, self.procs, self.args = graph, procs, args
        self.by_id = {p.spec.id: p for p in procs}
        self.wake = threading.Event()
        self.stop_requested = ""
        self.failed: list[str] = []
        self.listen = args.listen or graph.zenoh.listen
        self.connect = args.connect or graph.zenoh.connect
        self.session: Any = None
        self.security: SessionPlan | None = None
        self.progress: Progress | None = None
        self._decls: list[Any] = []
        self.started_ns: int | None = None  # when every node was ready (restarts get it)
        # Niceness: a node's 'nice' is relative to the launcher's as started (nice(1)); a graph
        # run under `nice -n 19` keeps all of it at the bottom.
        self.base_nice = os.getpriority(os.PRIO_PROCESS, 0)
        self._autogroup_restore: int | None = None  # the session's autogroup nice before us

    # -- process management ----------------------------------------------------------------

    def _runtime_spec(self, spec: NodeSpec, restarts: int = 0) -> NodeRuntimeSpec:
        connect = [e.replace("0.0.0.0", "127.0.0.1") for e in self.listen]
        return NodeRuntimeSpec(
            id=spec.id, graph=self.graph.name, prefix=self.graph.prefix, connect=connect,
            listen=self.graph.zenoh.node_listen, params=spec.params, inputs=spec.inputs,
            outputs=spec.outputs, validated_inputs=validated_inputs(self.graph, spec),
            cpu=spec.cpu, rt_policy=spec.realtime.policy,
            rt_priority=spec.realtime.priority, nice=self.node_nice(spec), restarts=restarts,
            graph_started_ns=self.started_ns,
            **({"mode": "client", "zenoh": self.security.nodes[spec.id]}
               if self.security is not None else {}))

    def node_nice(self, spec: NodeSpec) -> int:
        """The absolute niceness node ``spec`` runs at: the launcher's (as started) + its own."""
        return max(-20, min(19, self.base_nice + spec.nice))

    def rank_router(self) -> None:
        """Rank this process (its Zenoh router) with the highest-ranked normal-scheduler node.

        The router carries every session's messages (with security on, every node is its
        client): a node ranked above it could starve it, as the recorder at SCHED_RR 10 did.
        Called before the router starts its threads (the niceness is per thread; new threads
        inherit it); the nodes it starts then set their own (raising a niceness is always
        allowed).  Refused: a warning, and the router keeps the launcher's niceness.
        """
        want = min([self.base_nice, *(self.node_nice(p.spec) for p in self.procs)])
        if want < self.base_nice:
            for w in set_nice(want, autogroup=False):
                log(f"warning: router: {w}; a node ranked above it may delay its messages")
            # Under autogroup scheduling the nodes' sessions are ranked by their autogroups'
            # niceness (spec.set_nice): so is the router's session, for the run (restored at
            # the exit: from a terminal it is the shell's session).
            before = autogroup_nice()
            if before is not None and before != want:
                ws = set_autogroup_nice(want)
                for w in ws:
                    log(f"warning: router: {w}; a node ranked above it may delay its messages")
                if not ws:
                    self._autogroup_restore = before

    def start(self, proc: Proc) -> None:
        env = dict(os.environ)
        env.update(proc.spec.env)
        env[SPEC_ENV] = self._runtime_spec(proc.spec, proc.restarts).model_dump_json()
        env["PYTHONUNBUFFERED"] = "1"
        env.setdefault("PYTHONPATH", str(REPO_ROOT))
        proc.ready = False
        proc.state = "starting" if not proc.restarts else "restarting"
        proc.started_at = time.monotonic()
        proc.popen = subprocess.Popen(
            [sys.executable, str(proc.path)], env=env, cwd=os.getcwd(),
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            start_new_session=True)
        threading.Thread(target=self._pump, args=(proc, proc.popen), daemon=True).start()
        log(f"started {proc.spec.id} (pid {proc.popen.pid}, {proc.path.name}"
            + (f", cpu {proc.spec.cpu}" if proc.spec.cpu else "")
            + (f", {proc.spec.realtime.policy} {proc.spec.realtime.priority}"
               if proc.spec.realtime.policy != "other" else "")
            + (f", nice {self.node_nice(proc.spec)}" if proc.spec.nice else "") + ")")

    def _pump(self, proc: Proc, popen: subprocess.Popen[bytes]) -> None:
        assert popen.stdout is not None
        for raw in popen.stdout:
            line = raw.decode(errors="replace").rstrip()
            proc.tail.append(line)
            if not self.args.quiet:
                print(f"  {proc.spec.id:>11} | {line}", file=sys.stderr, flush=True)
        popen.wait()
        self.wake.set()

    def _on_alive(self, sample: Any) -> None:
        node_id = str(sample.key_expr).rsplit("/", 1)[-1]
        proc = self.by_id.get(node_id)
        if proc is None:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        proc.ready = alive
        if alive:
            proc.state = "up"
        self.wake.set()

    def _on_health(self, sample: Any) -> None:
        try:
            h = decode(sample.payload.to_bytes(), Health)
        except DecodeError:
            return
        p = self.by_id.get(h.node)
        if p is not None:
            p.health = h

    # -- the run ---------------------------------------------------------------------------

    def _open_router(self) -> None:
        """The embedded router; with security on, its access control and credentials."""
        if not self.graph.security.enabled:
            self.session = open_session("router", self.listen, self.connect)
            return
        here = {p.spec.id: sorted(set(p.spec.outputs.values())) for p in self.procs}
        elsewhere = {n.id: sorted(set(n.outputs.values())) for n in self.graph.nodes
                     if n.id not in here}
        self.security = plan_security(self.graph.security, self.graph.prefix,
                                      self.graph.source, here, elsewhere, self.listen,
                                      self.connect)
        for note in self.security.notes:
            log(note)
        try:
            self.session = open_session("router", self.listen, self.connect,
                                        self.security.router)
        finally:
            self.security.forget_dictionary()
        log(f"security on: user/password + access control (default deny); credentials in "
            f"{self.security.directory}")

    def run(self) -> int:
        self.rank_router()
        self._open_router()
        pfx = self.graph.prefix
        self._decls.append(self.session.liveliness().declare_subscriber(
            f"{pfx}/alive/*", self._on_alive, history=True))
        self._decls.append(self.session.declare_subscriber(f"{pfx}/health/*", self._on_health))
        self.progress = Progress(self.session, pfx)
        log(f"graph {self.graph.name!r} ({self.graph.source}): "
            f"{len(self.procs)} node(s), Zenoh router on {', '.join(self.listen)}"
            + (f", connecting to {', '.join(self.connect)}" if self.connect else ""))
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        t_start = time.monotonic()
        try:
            if not self._start_all():
                return EXIT_FAILED
            self.started_ns = time.time_ns()
            self._decls.append(self.session.liveliness().declare_token(f"{pfx}/started"))
            log(f"all {len(self.procs)} node(s) ready in {time.monotonic() - t_start:.1f} s"
                + (f"; running for {self.args.duration:g} s" if self.args.duration else
                   "; Ctrl-C to stop"))
            self._supervise(time.monotonic())
        finally:
            self._stop_all()
            try:
                self._summary(time.monotonic() - t_start)
            finally:  # a summary that fails must not leave the router open (a hung launcher)
                for d in self._decls:
                    d.undeclare()
                if self.progress is not None:
                    self.progress.close()
                self.session.close()
                if self._autogroup_restore is not None:
                    set_autogroup_nice(self._autogroup_restore)
        return EXIT_FAILED if self.failed else EXIT_OK

    def _on_signal(self, signum: int, _frame: Any) -> None:
        if self.stop_requested:
            log("second signal: killing now")
            for p in self.procs:
                self._signal(p, signal.SIGKILL)
        # Only a flag here: Event.set() takes a lock that the interrupted main thread may be
        # holding (wake.wait/clear). The supervisor polls the flag at least every 0.25 s.
        self.stop_requested = signal.Signals(signum).name

    def _start_all(self) -> bool:
        """Start every node: first those that must see the others' first messages (the
        recorder: its subscriptions are declared when it is ready), then the rest."""
        waves = [[p for p in self.procs if p.first], [p for p in self.procs if not p.first]]
        return all(self._start_wave(w) for w in waves if w)

    def _start_wave(self, procs: list[Proc]) -> bool:
        for p in procs:
            self.start(p)
        pending = {p.spec.id for p in procs}
        while pending:
            if self.stop_requested:
                return False
            now = time.monotonic()
            for p in procs:
                if p.spec.id not in pending:
                    continue
                if p.ready:
                    pending.discard(p.spec.id)
                elif p.popen is not None and p.popen.poll() is not None:
                    self._fail(p, f"exited with status {p.popen.returncode} before it was "
                               "ready")
                    return False
                elif now - p.started_at > p.spec.ready_timeout_s:
                    self._fail(p, f"not ready after {p.spec.ready_timeout_s:g} s (no liveliness "
                               f"token on {self.graph.prefix}/alive/{p.spec.id})")
                    return False
            self.wake.wait(0.5)
            self.wake.clear()
        return True

    def _fail(self, p: Proc, why: str) -> None:
        p.state = "failed"
        self.failed.append(p.spec.id)
        tail = "\n".join(f"    {line}" for line in list(p.tail)[-15:]) or "    (no output)"
        log(f"node {p.spec.id!r} failed: {why}; last output:\n{tail}")

    def _supervise(self, t0: float) -> None:
        next_status = time.monotonic() + (self.args.status_period or 1e9)
        while not self.stop_requested:
            now = time.monotonic()
            if self.args.duration is not None and now - t0 >= self.args.duration:
                log(f"duration {self.args.duration:g} s reached")
                return
            for p in self.procs:
                if p.state in ("failed", "exited"):
                    continue
                if p.restart_at is not None:
                    if now >= p.restart_at:
                        p.restart_at = None
                        p.restarts += 1
                        log(f"restarting {p.spec.id!r} (restart {p.restarts}/"
                            f"{p.spec.restart.max_restarts})")
                        self.start(p)
                    continue
                if p.popen is not None and p.popen.poll() is not None:
                    self._on_exit(p, p.popen.returncode, now)
            if self.failed:
                return
            if all(p.state == "exited" for p in self.procs):
                log("every node finished")  # e.g. a replay graph asked them to stop
                return
            if self.progress is not None:
                self.progress.tick()
                n = self.graph.stop_after_cycles
                done = len(self.progress.cycles.cycles)
                if n and not self.args.keep_running and done >= n:
                    log(f"mission complete: {done} catch cycle(s) (caught and retreated)")
                    # the graph stays up two state periods more: a launcher on another host
                    # that lost the final state gets it again (re-published every 0.5 s)
                    self.wake.clear()
                    self.wake.wait(MISSION_LINGER_S)  # a node's exit ends it sooner
                    return
            if now >= next_status:
                self._status()
                next_status = now + self.args.status_period
            timeout = 0.25
            if self.args.duration is not None:
                timeout = min(timeout, max(0.0, self.args.duration - (now - t0)))
            self.wake.wait(timeout)
            self.wake.clear()

    def _on_exit(self, p: Proc, code: int, now: float) -> None:
        p.exit_codes.append(code)
        p.ready = False
        pol = p.spec.restart
        wants = pol.policy == "always" or (pol.policy == "on-failure" and code != 0)
        if wants and p.restarts < pol.max_restarts:
            p.state = "restarting"
            p.restart_at = now + pol.backoff_s * (2 ** p.restarts)
            log(f"node {p.spec.id!r} exited with status {code}; restart in "
                f"{p.restart_at - now:.1f} s")
            return
        if code == 0 and pol.policy != "always":
            p.state = "exited"
            log(f"node {p.spec.id!r} finished (status 0)")
            return
        extra = f" after {p.restarts} restart(s)" if p.restarts else ""
        self._fail(p, f"exited with status {code}{extra}")

    def _status(self) -> None:
        parts = []
        for p in self.procs:
            s = "up" if p.ready else p.state
            h = p.health
            if h is not None and p.ready:
                out = sum(v for k, v in h.rates_hz.items() if k.startswith("out."))
                drops = sum(h.drops.values()) + sum(h.decode_errors.values())
                s = f"{out:.0f}/s" + (f" drop {drops}" if drops else "")
            parts.append(f"{p.spec.id}:{s}")
        line = "  ".join(parts)
        prog = self.progress.line() if self.progress is not None else ""
        # The recorder's disk budget: a warning up front once it is near (or reached).
        rec = [str(p.health.extra["rec_line"]) for p in self.procs
               if p.health is not None and p.ready and "rec_line" in p.health.extra]
        prog = "  ".join([*rec, prog]).strip()
        log(f"{prog}  | {line}" if prog else line)

    def _signal(self, p: Proc, sig: int) -> None:
        if p.popen is None or p.popen.poll() is not None:
            return
        try:
            os.killpg(p.popen.pid, sig)
        except ProcessLookupError:
            return

    def _wait_all(self, timeout: float, procs: list[Proc] | None = None) -> bool:
        deadline = time.monotonic() + timeout
        for p in self.procs if procs is None else procs:
            if p.popen is None:
                continue
            remaining = deadline - time.monotonic()
            try:
                p.popen.wait(max(0.0, remaining))
            except subprocess.TimeoutExpired:
                return False
        return True

    def _stop_all(self) -> None:
        alive = [p for p in self.procs if p.popen is not None and p.popen.poll() is None]
        if not alive:
            return
        why = self.stop_requested or "end of run"
        log(f"stopping {len(alive)} node(s) ({why}): stop request")
        # In waves (Node.STOP_WAVE): the software, then simulated hardware, then the recorder,
        # which so records what the others publish until they stop.
        for wave in sorted({p.stop_wave for p in alive}):
            self._stop_group([p for p in alive if p.stop_wave == wave])
        self._reap()

    def _stop_group(self, group: list[Proc]) -> None:
        """Stop request -> SIGTERM -> SIGKILL for ``group``, each after the stop timeout."""
        if self.session is not None:
            # Per node: another machine's launcher of the same graph keeps its nodes running.
            for p in group:
                self.session.put(f"{self.graph.prefix}/control/stop/{p.spec.id}", b"stop")
        for p in group:
            if not p.zenoh:  # cannot hear the stop request: SIGTERM is its stop request
                self._signal(p, signal.SIGTERM)
        if not self._wait_all(self.args.stop_timeout, group):
            late = [p.spec.id for p in group if p.popen and p.popen.poll() is None]
            log(f"SIGTERM to {late}")
            for p in group:
                self._signal(p, signal.SIGTERM)
            if not self._wait_all(self.args.stop_timeout, group):
                late = [p.spec.id for p in group if p.popen and p.popen.poll() is None]
                log(f"SIGKILL to {late}")
                for p in group:
                    self._signal(p, signal.SIGKILL)
                self._wait_all(5.0, group)

    def _reap(self) -> None:
        """Every node's process group goes; the stopped are marked so."""
        for p in self.procs:
            # The whole process group goes: a node's own children are not orphaned.
            if p.popen is not None:
                with contextlib.suppress(ProcessLookupError):  # group already gone
                    os.killpg(p.popen.pid, signal.SIGKILL)
                if p.popen.returncode is not None and p.state not in ("failed", "exited"):
                    p.exit_codes.append(p.popen.returncode)
                    p.state = "stopped"

    def _summary(self, elapsed: float) -> None:
        log(f"summary after {elapsed:.1f} s:")
        for p in self.procs:
            h = p.health
            counts = ""
            if h is not None:
                outs = {k[4:]: v for k, v in h.counts.items() if k.startswith("out.")}
                counts = " ".join(f"{k}={v}" for k, v in outs.items())
                drops = sum(h.drops.values())
                errs = sum(h.decode_errors.values())
                if drops or errs:
                    counts += f" drops={drops} decode_errors={errs}"
            codes = ",".join(str(c) for c in p.exit_codes) or "-"
            log(f"  {p.spec.id:<12} {p.state:<9} exit={codes:<6} restarts={p.restarts} {counts}")
        if self.progress is not None:
            for line in self.progress.summary():
                log(line)
        for p in self.procs:
            path = (p.health.extra.get("path") if p.health is not None else None)
            if path:
                log(f"recording: {path}  (report: python -m duav.report {path})")
                self._recording_summary(p.health.extra if p.health is not None else {})
        if self.failed:
            log(f"FAILED: {', '.join(self.failed)}")


    def _recording_summary(self, extra: dict[str, Any]) -> None:
        if "rec_mb" not in extra:
            return
        rate = extra.get("rec_mb_per_min")
        log(f"  {extra['rec_mb']:.0f} MB in {extra.get('pieces', 1)} piece(s)"
            + (f", {rate:.0f} MB/min" if rate is not None else "")
            + f"; budget {extra.get('budget_mb', 0):.0f} MB"
            + (f"; {extra['degraded_frames']} camera frame(s) stored raw (the recorder was "
               "behind)" if extra.get("degraded_frames") else "")
            + (f"; {extra['raw_not_cheaper']} encoded while behind (raw stored no faster, "
               f"raw/encoded time {extra.get('raw_cost_ratio')})"
               if extra.get("raw_not_cheaper") else ""))
        if extra.get("shed_frames"):
            log(f"WARNING: {extra['shed_frames']} camera frame(s) not recorded: the recorder's "
                "queue reached its bound (queue_max_mb)")
        state = extra.get("rec_state")
        if state == "full":
            log(f"WARNING: recording budget reached: recording stopped early, "
                f"{extra.get('dropped_over_budget', 0)} messages not recorded "
                "(raise recorder budget_mb, or free disk space)")
        elif state == "near":
            log(f"WARNING: {extra.get('rec_line')}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        graph, procs, _ = prepare(args)
    except GraphError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.check:
        print(json.dumps({"graph": graph.name, "nodes": [p.spec.id for p in procs]}))
        return EXIT_OK
    try:
        return Launcher(graph, procs, args).run()
    except (ZenohStartError, SecurityError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
