"""What the launcher tells a node process, and the scheduling a node applies to itself.

Zenoh-free on purpose: the FRI realtime process reads its spec from here without
importing any transport.
"""

from __future__ import annotations

import os
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

SPEC_ENV = "DUAV_NODE_SPEC"


class NodeRuntimeSpec(BaseModel):
    """What the launcher tells a node process (JSON in ``DUAV_NODE_SPEC``)."""

    model_config = ConfigDict(extra="forbid")
    id: str
    graph: str = ""
    prefix: str = "duav"
    connect: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    params: dict[str, Any] = Field(default_factory=dict)
    # "client" when the graph has security on: every message then crosses the router's
    # access control; ``zenoh`` is extra session config (the node's own credentials).
    mode: Literal["peer", "client"] = "peer"
    zenoh: dict[str, Any] = Field(default_factory=dict)
    inputs: dict[str, str] = Field(default_factory=dict)
    outputs: dict[str, str] = Field(default_factory=dict)
    validated_inputs: list[str] = Field(default_factory=list, description="inputs whose "
                                        "messages are validated field by field (fed by a "
                                        "replay or by no node of the graph); the others take "
                                        "the codec's trusted fast path")
    wait_start: bool = True  # hold timers until the launcher declares <prefix>/started
    cpu: list[int] | None = None
    rt_policy: str = "other"
    rt_priority: int = 0
    nice: int | None = Field(default=None, ge=-20, le=19, description="the niceness to run at "
                             "(absolute; the launcher computes it from the graph's relative "
                             "'nice' and its own); None: keep the inherited one")
    restarts: int = Field(default=0, ge=0, description="0 at the first start; n at the n-th "
                          "restart by the launcher (a node may resume instead of starting over)")
    graph_started_ns: int | None = Field(
        default=None, description="time.time_ns() when the launcher declared <prefix>/started "
        "(None at the first start: the graph has not started yet)")


def apply_scheduling(cpu: list[int] | None, policy: str, priority: int,
                     nice: int | None = None) -> list[str]:
    """Pin this process, set its niceness and its scheduling policy; returns warnings
    (never raises).

    Called first thing in a node process, before Zenoh starts its threads, so that
    every thread inherits the core, the niceness and the policy (on Linux all three are
    per thread: a thread started earlier would keep the old ones).  ``nice`` is absolute
    (-20..19, None: unchanged); it ranks the process among the normal scheduler's
    (``other``) processes, and is what a realtime node falls back to when its policy is
    refused.
    """
    warnings = set_nice(nice) if nice is not None else []
    if cpu:
        have = os.sched_getaffinity(0)
        want = set(cpu) & have
        if not want:
            warnings.append(f"cpu {cpu} not available (this machine has {sorted(have)}); "
                            "running unpinned")
        else:
            if want != set(cpu):
                warnings.append(f"cpu {sorted(set(cpu) - have)} not available; pinned to "
                                f"{sorted(want)}")
            os.sched_setaffinity(0, want)
    if policy in ("fifo", "rr"):
        pol = os.SCHED_FIFO if policy == "fifo" else os.SCHED_RR
        try:
            os.sched_setscheduler(0, pol, os.sched_param(max(1, priority)))
        except PermissionError:
            warnings.append(f"realtime policy {policy} {priority} refused by the OS (needs root, "
                            "CAP_SYS_NICE or an rtprio limit); running with the normal scheduler")
        except OSError as exc:
            warnings.append(f"realtime policy {policy} {priority} failed: {exc}; running with "
                            "the normal scheduler")
    return warnings


def set_nice(nice: int, autogroup: bool | None = None) -> list[str]:
    """Set this thread's (and its future threads') niceness; returns warnings (never raises).

    Lowering the niceness (a higher rank) needs root, CAP_SYS_NICE or an ``RLIMIT_NICE``
    (``ulimit -e``) that allows it; refused, the process keeps its niceness and says so.

    With the kernel's autogroup scheduling on (most desktop distributions, and this machine),
    the normal scheduler first shares a core between *sessions* (each its own autogroup) and
    only then, inside one, by niceness: a node at nice -10 in its own session got no more of
    a core than any other session's nice-19 job (measured: the recorder fell behind and shed
    frames beside two niced jobs).  So a session leader (every node: the launcher starts each
    in a session of its own) also gives its autogroup the niceness (:func:`set_autogroup_nice`).
    ``autogroup``: True/False forces it on/off; None: only for a session leader.
    """
    warnings: list[str] = []
    try:
        now = os.getpriority(os.PRIO_PROCESS, 0)
    except OSError as exc:
        return [f"nice {nice}: cannot read the current niceness: {exc}"]
    if now != nice:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        except PermissionError:
            warnings.append(f"nice {nice} refused by the OS (needs root, CAP_SYS_NICE or a "
                            f"nice limit, ulimit -e); running at nice {now}")
        except OSError as exc:
            warnings.append(f"nice {nice} failed: {exc}; running at nice {now}")
    if autogroup is None:
        autogroup = os.getsid(0) == os.getpid()
    if autogroup:
        warnings += set_autogroup_nice(nice)
    return warnings


AUTOGROUP_SWITCH = "/proc/sys/kernel/sched_autogroup_enabled"


def autogroup_nice() -> int | None:
    """The niceness of this process's autogroup; None where there is none (autogroup
    scheduling off, or not Linux)."""
    try:
        with open(AUTOGROUP_SWITCH) as f:
            if f.read().strip() != "1":
                return None
        with open("/proc/self/autogroup") as f:
            return int(f.read().split()[-1])  # "/autogroup-27 nice 0"
    except (OSError, ValueError, IndexError):
        return None


def set_autogroup_nice(nice: int) -> list[str]:
    """Give this process's autogroup (its session's) the niceness ``nice``; warnings, never
    raises.  A no-op where autogroup scheduling is off.  A lower niceness needs what
    :func:`set_nice` needs."""
    now = autogroup_nice()
    if now is None or now == nice:
        return []
    try:
        with open("/proc/self/autogroup", "w") as f:
            f.write(str(nice))
    except PermissionError:
        return [f"autogroup nice {nice} refused by the OS (needs root or CAP_SYS_NICE); the "
                f"session shares a core with every other session at nice {now}"]
    except OSError as exc:
        return [f"autogroup nice {nice} failed: {exc}; the session stays at nice {now}"]
    return []


def die_with_parent(sig: int = 15) -> None:
    """Ask the kernel to send ``sig`` (SIGTERM) to this process when the launcher dies.

    A launcher killed with SIGKILL cannot stop its nodes; this makes them stop anyway, so
    no orphan keeps a port, a core or shared memory.  Linux only; elsewhere a no-op.
    """
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(1, sig, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the launcher died before prctl: stop now
        os.kill(os.getpid(), sig)


def spec_from_env() -> NodeRuntimeSpec | None:
    """The spec the launcher passed in ``DUAV_NODE_SPEC``, or None when run by hand."""
    raw = os.environ.get(SPEC_ENV)
    return NodeRuntimeSpec.model_validate_json(raw) if raw else None
