"""The graph model: what graph.yaml may say, validated before anything starts.

A graph file names the graph, its key prefix, its Zenoh endpoints and recording
settings, and lists nodes.  Each node says what runs (``run``), its ``params``
(validated against the node's own pydantic config model), which keys it reads
(``inputs``: input name -> key, relative to the prefix) and writes (``outputs``:
output name -> key), its CPU cores, realtime policy, restart policy, host and
environment.  Unknown fields anywhere are errors, so a typo cannot pass silently.

Every error is a :class:`GraphError` whose message names the file, the node, the
field, the bad value and what is allowed.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import re
import socket
from pathlib import Path
from types import ModuleType
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from duav.security.policy import SecuritySpec

REPO_ROOT = Path(__file__).resolve().parents[2]
NODES_DIR = REPO_ROOT / "nodes"
_ID = re.compile(r"^[a-z][a-z0-9_]*$")
_KEY = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-*]+)*$")


class GraphError(ValueError):
    """A graph file, a node's params or a command-line override is invalid."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RealtimeSpec(_Strict):
    policy: Literal["fifo", "rr", "other"] = "other"
    priority: int = Field(default=0, ge=0, le=99)


class RestartSpec(_Strict):
    policy: Literal["never", "on-failure", "always"] = "never"
    max_restarts: int = Field(default=3, ge=0, le=1000)
    backoff_s: float = Field(default=0.5, ge=0.0, le=60.0)


class NodeSpec(_Strict):
    id: str
    run: str
    params: dict[str, Any] = Field(default_factory=dict)
    inputs: dict[str, str] = Field(default_factory=dict)
    outputs: dict[str, str] = Field(default_factory=dict)
    cpu: list[int] | None = None
    realtime: RealtimeSpec = Field(default_factory=RealtimeSpec)
    nice: int = Field(default=0, description="niceness relative to the launcher's, as nice(1): "
                      "-20..19, negative ranks the node above ordinary processes (at the "
                      "normal scheduler; a realtime node's fallback when its policy is refused)")
    restart: RestartSpec = Field(default_factory=RestartSpec)
    host: str | None = None
    env: dict[str, str] = Field(default_factory=dict)
    ready_timeout_s: float = Field(default=30.0, gt=0, le=600)
    enabled: bool = Field(default=True, description="false: declared but not started (turn "
                          "on with enabled: true or the launcher's --enable NODE)")

    @field_validator("id")
    @classmethod
    def _id(cls, v: str) -> str:
        if not _ID.match(v):
            raise ValueError("must be lower_snake_case: a letter, then letters, digits or _")
        return v

    @field_validator("inputs", "outputs")
    @classmethod
    def _keys(cls, v: dict[str, str]) -> dict[str, str]:
        for name, key in v.items():
            if not _KEY.match(key):
                raise ValueError(f"{name}: key {key!r} must be slash-separated words relative "
                                 "to the prefix (e.g. camera/image)")
        return v

    @field_validator("nice", mode="before")
    @classmethod
    def _nice(cls, v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or not -20 <= v <= 19:
            raise ValueError("allowed: an integer from -20 (ranked highest) to 19 (lowest), "
                             "relative to the launcher's niceness; 0 = the launcher's")
        return v

    @field_validator("cpu")
    @classmethod
    def _cpu(cls, v: list[int] | None) -> list[int] | None:
        if v is not None and (not v or any(c < 0 for c in v)):
            raise ValueError("must be a non-empty list of core numbers >= 0")
        return v


class ZenohSpec(_Strict):
    """Zenoh endpoints: the launcher's router listens on ``listen`` and connects to
    ``connect`` (other machines' launchers); nodes are peers that connect to the
    launcher and listen on ``node_listen`` (use tcp/0.0.0.0:0 across machines)."""

    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = Field(default_factory=list)
    node_listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:0"])

    @field_validator("listen", "connect", "node_listen")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for e in v:
            if not re.match(r"^(tcp|udp|unixsock-stream|tls|quic|ws)/.+", e):
                raise ValueError(f"endpoint {e!r} must look like tcp/HOST:PORT")
        return v


class RecordingSpec(_Strict):
    enabled: bool = True
    dir: str = "runs"
    keys: list[str] = Field(default_factory=lambda: ["**"])


class MissionSpec(_Strict):
    """How many catch cycles the launcher waits for before it stops the graph.

    A cycle ends when the strategy leaves Catch after a successful catch (and, in a
    repeating mission, holds, releases and goes back to Spot for the next one).
    ``repeat: N`` stops after N cycles; ``repeat: 0`` (default) never stops for cycles.
    ``stop_after_catch: true`` is ``repeat: 1``.
    """

    repeat: int = Field(default=0, ge=0, le=100_000)


class Graph(_Strict):
    name: str
    prefix: str = "duav"
    zenoh: ZenohSpec = Field(default_factory=ZenohSpec)
    recording: RecordingSpec = Field(default_factory=RecordingSpec)
    security: SecuritySpec = Field(default_factory=SecuritySpec)
    nodes: list[NodeSpec]
    stop_after_catch: bool = Field(
        default=False, description="stop the graph once a catch succeeded and the arm is back "
        "(the same as mission: {repeat: 1})")
    mission: MissionSpec = Field(default_factory=MissionSpec)
    @property
    def stop_after_cycles(self) -> int:
        """Cycles after which the launcher stops the graph (0: never)."""
        return self.mission.repeat or (1 if self.stop_after_catch else 0)

    # Where this graph came from (set by load_graph; not a YAML field).
    source: str = Field(default="<memory>", exclude=True)

    @field_validator("prefix")
    @classmethod
    def _prefix(cls, v: str) -> str:
        if not _KEY.match(v) or "*" in v:
            raise ValueError("must be slash-separated words without wildcards, e.g. duav")
        return v

    def node(self, node_id: str) -> NodeSpec:
        for n in self.nodes:
            if n.id == node_id:
                return n
        raise GraphError(f"{self.source}: no node {node_id!r}; nodes are "
                         f"{', '.join(n.id for n in self.nodes)}")


def _fmt_loc(loc: tuple[Any, ...], data: dict[str, Any]) -> tuple[str, str]:
    """(node description, dotted field) of a pydantic error location."""
    node = "graph"
    parts = list(loc)
    if len(parts) >= 2 and parts[0] == "nodes" and isinstance(parts[1], int):
        idx = parts[1]
        nid = None
        try:
            nid = data["nodes"][idx].get("id")
        except (KeyError, IndexError, TypeError, AttributeError):
            nid = None
        node = f"node {nid!r}" if nid else f"node #{idx + 1}"
        parts = parts[2:]
    return node, ".".join(str(p) for p in parts) or "(top level)"


def _explain(err: dict[str, Any]) -> str:
    kind = err.get("type", "")
    if kind == "extra_forbidden":
        return "unknown field (typo?)"
    if kind == "missing":
        return "required field is missing"
    ctx = err.get("ctx") or {}
    if "expected" in ctx:
        return f"allowed: {ctx['expected']}"
    return str(err.get("msg", kind))


def format_validation_error(source: str, exc: ValidationError, data: dict[str, Any]) -> str:
    lines = []
    for err in exc.errors():
        node, field = _fmt_loc(tuple(err["loc"]), data)
        bad = err.get("input")
        shown = "" if err.get("type") == "missing" else f" = {bad!r}"
        lines.append(f"{source}: {node}: field '{field}'{shown}: {_explain(err)}")
    return "\n".join(lines)


def parse_graph(data: Any, source: str) -> Graph:
    if not isinstance(data, dict):
        raise GraphError(f"{source}: a graph file must be a mapping with 'name' and 'nodes'")
    try:
        graph = Graph.model_validate(data)
    except ValidationError as exc:
        raise GraphError(format_validation_error(source, exc, data)) from None
    graph.source = source
    seen: set[str] = set()
    for n in graph.nodes:
        if n.id in seen:
            raise GraphError(f"{source}: node {n.id!r}: field 'id' = {n.id!r}: duplicate id; "
                             "every node id must be unique")
        seen.add(n.id)
    return graph


def load_graph(path: str | Path) -> Graph:
    """Read and validate a graph file (structure only; see :func:`validate_params`)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise GraphError(f"{p}: cannot read graph file: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise GraphError(f"{p}: not valid YAML: {exc}") from None
    return parse_graph(data, str(p))


# -- node modules -------------------------------------------------------------------------

def node_target(run: str) -> tuple[str, str | None]:
    """Split ``run`` into (module-or-path, argument): ``replay:run.mcap`` -> (replay, run.mcap)."""
    if ":" in run and not re.match(r"^[A-Za-z]:[\\/]", run):
        name, arg = run.split(":", 1)
        return name, arg
    return run, None


def validated_inputs(graph: Graph, node: NodeSpec) -> list[str]:
    """The inputs of ``node`` whose messages are validated field by field on receipt: those
    no node of the graph publishes (an external client, a tool) or a replay publishes (a
    recording from any build).  The others carry our own nodes' messages and take the
    codec's trusted fast path (:func:`schemas.decode_trusted`)."""
    ours = {key for n in graph.nodes if node_target(n.run)[0] != "replay"
            for key in n.outputs.values()}
    return sorted(name for name, key in node.inputs.items() if key not in ours)


def resolve_run(run: str, base_dir: Path | None = None) -> Path:
    """The Python file a node's ``run`` names: a module under nodes/ or a path."""
    name, _ = node_target(run)
    if name.endswith(".py") or "/" in name:
        p = Path(name)
        if not p.is_absolute():
            p = (base_dir or Path.cwd()) / p
        return p
    return NODES_DIR / f"{name}.py"


def load_node_module(path: Path) -> ModuleType:
    if path.parent == NODES_DIR:
        return importlib.import_module(f"nodes.{path.stem}")
    spec = importlib.util.spec_from_file_location(f"duav_node_{path.stem}", path)
    if spec is None or spec.loader is None:
        raise GraphError(f"{path}: cannot be imported as a node module")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def node_class(spec: NodeSpec, source: str, base_dir: Path | None = None) -> Any:
    path = resolve_run(spec.run, base_dir)
    if not path.is_file():
        known = sorted(p.stem for p in NODES_DIR.glob("*.py") if not p.stem.startswith("_"))
        raise GraphError(f"{source}: node {spec.id!r}: field 'run' = {spec.run!r}: no such node "
                         f"module ({path}); allowed: a module in nodes/ ({', '.join(known)}) "
                         "or a path to a .py file")
    try:
        mod = load_node_module(path)
    except GraphError:
        raise
    except ImportError as exc:
        raise GraphError(f"{source}: node {spec.id!r}: field 'run' = {spec.run!r}: import "
                         f"failed: {exc}") from None
    cls = getattr(mod, "NODE", None)
    if cls is None:
        raise GraphError(f"{source}: node {spec.id!r}: field 'run' = {spec.run!r}: {path} "
                         "defines no NODE class")
    return cls


def validate_params(spec: NodeSpec, cls: Any, source: str) -> BaseModel:
    """Validate ``spec.params`` (plus the ``run`` argument) against the node's config model."""
    params = dict(spec.params)
    _, arg = node_target(spec.run)
    if arg is not None:
        params.setdefault(getattr(cls, "RUN_ARG", "arg"), arg)
    try:
        cfg = cls.Config.model_validate(params)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            field = ".".join(str(p) for p in err["loc"]) or "(params)"
            bad = "" if err.get("type") == "missing" else f" = {err.get('input')!r}"
            lines.append(f"{source}: node {spec.id!r}: field 'params.{field}'{bad}: "
                         f"{_explain(err)}")
        raise GraphError("\n".join(lines)) from None
    for kind, declared in (("inputs", spec.inputs), ("outputs", spec.outputs)):
        needed = set(getattr(cls, kind.upper(), ()))
        missing = needed - set(declared)
        if missing:
            raise GraphError(f"{source}: node {spec.id!r}: field '{kind}' = {declared!r}: "
                             f"missing {sorted(missing)}; this node needs {kind} "
                             f"{sorted(needed)}")
    return cfg


def apply_overrides(graph: Graph, sets: list[str]) -> None:
    """Apply ``--set NODE.PARAM=VALUE`` (VALUE parsed as YAML) to the graph in place."""
    for item in sets:
        m = re.match(r"^([a-z][a-z0-9_]*)\.([A-Za-z0-9_.]+)=(.*)$", item)
        if not m:
            raise GraphError(f"--set {item!r}: expected NODE.PARAM=VALUE, e.g. "
                             "vision.roi_margin_px=40")
        node_id, dotted, raw = m.groups()
        spec = graph.node(node_id) if any(n.id == node_id for n in graph.nodes) else None
        if spec is None:
            raise GraphError(f"--set {item!r}: unknown node {node_id!r}; nodes are "
                             f"{', '.join(n.id for n in graph.nodes)}")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            value = raw
        target = spec.params
        keys = dotted.split(".")
        for k in keys[:-1]:
            target = target.setdefault(k, {})
            if not isinstance(target, dict):
                raise GraphError(f"--set {item!r}: params.{k} is not a mapping")
        target[keys[-1]] = value


def apply_enables(graph: Graph, enable: list[str]) -> None:
    """Turn on the nodes named by ``--enable NODE``, then drop every disabled node."""
    for node_id in enable:
        if not any(n.id == node_id for n in graph.nodes):
            raise GraphError(f"--enable {node_id!r}: unknown node; nodes are "
                             f"{', '.join(n.id for n in graph.nodes)}")
        graph.node(node_id).enabled = True
    graph.nodes = [n for n in graph.nodes if n.enabled]


def apply_replacements(graph: Graph, replaces: list[str]) -> None:
    """Apply ``--replace NODE=RUN`` (e.g. ``camera_sim=replay:run.mcap``) in place."""
    for item in replaces:
        if "=" not in item:
            raise GraphError(f"--replace {item!r}: expected NODE=RUN, e.g. "
                             "camera_sim=replay:run.mcap")
        node_id, run = item.split("=", 1)
        if not any(n.id == node_id for n in graph.nodes):
            raise GraphError(f"--replace {item!r}: unknown node {node_id!r}; nodes are "
                             f"{', '.join(n.id for n in graph.nodes)}")
        spec = graph.node(node_id)
        spec.run = run
        name, _ = node_target(run)
        if name == "replay":
            # A replay stands in for the node: it publishes what the node published.
            spec.params = {"keys": sorted(set(spec.outputs.values()))}
            spec.inputs = {}
        else:
            spec.params = {}
        spec.realtime = RealtimeSpec()
        spec.nice = 0


def this_host() -> str:
    return os.environ.get("DUAV_HOST") or socket.gethostname()
