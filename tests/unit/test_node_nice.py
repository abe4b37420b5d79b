"""A node's ``nice``: validated at the graph boundary, relative to the launcher's niceness,
applied first thing in the node process, refused with a warning (never a crash); the
launcher's router is ranked with the highest-ranked node.

Every niceness change runs in a child process (the test process keeps its own).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from duav.runtime.graph import GraphError, apply_replacements, load_graph, parse_graph

REPO = Path(__file__).resolve().parents[2]


def _graph(nice: object) -> dict:
    return {"name": "g", "nodes": [{"id": "recorder", "run": "recorder", "nice": nice}]}


@pytest.mark.parametrize("bad", [-21, 20, 1.5, "-5", True, None])
def test_bad_nice_names_file_node_field_value_and_allowed(bad: object) -> None:
    with pytest.raises(GraphError) as err:
        parse_graph(_graph(bad), "my.yaml")
    msg = str(err.value)
    assert msg.startswith("my.yaml: node 'recorder': field 'nice' = ")
    assert repr(bad) in msg and "-20" in msg and "19" in msg


def test_good_nice_and_default() -> None:
    assert parse_graph(_graph(-10), "g.yaml").nodes[0].nice == -10
    g = parse_graph({"name": "g", "nodes": [{"id": "a", "run": "recorder"}]}, "g.yaml")
    assert g.nodes[0].nice == 0


def _child(code: str, start_nice: int = 0) -> dict:
    """Run ``code`` in a fresh interpreter at ``start_nice`` above ours, in a session of its
    own (as the launcher starts a node: an autogroup change stays in it); it prints JSON."""
    r = subprocess.run([sys.executable, "-c", f"import os; os.nice({start_nice})\n{code}"],
                       capture_output=True, text=True, timeout=60, cwd=REPO,
                       env={**os.environ, "PYTHONPATH": str(REPO)}, start_new_session=True)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_launcher_makes_node_nice_relative_to_its_own() -> None:
    out = _child("""
import json, os
from duav.runtime.launcher import Launcher, build_parser, prepare
args = build_parser().parse_args(["graph.yaml"])
graph, procs, _ = prepare(args)
la = Launcher(graph, procs, args)
print(json.dumps({"base": os.getpriority(os.PRIO_PROCESS, 0),
                  "spec": {p.spec.id: la._runtime_spec(p.spec).nice for p in procs}}))
""", start_nice=12)
    base = out["base"]
    assert base >= 12
    assert out["spec"]["recorder"] == max(-20, base - 10)  # graph.yaml: recorder nice -10
    assert out["spec"]["vision"] == base  # no nice: the launcher's own
    assert min(out["spec"].values()) == out["spec"]["recorder"]


def test_nice_is_applied_before_anything_else() -> None:
    out = _child("""
import json, os
from duav.runtime.spec import apply_scheduling
now = os.getpriority(os.PRIO_PROCESS, 0)
w = apply_scheduling(None, "other", 0, min(19, now + 3))
print(json.dumps({"before": now, "after": os.getpriority(os.PRIO_PROCESS, 0), "w": w}))
""", start_nice=2)
    assert out["w"] == []
    assert out["after"] == min(19, out["before"] + 3)


DROP = """
import json, os, resource
from duav.runtime.spec import apply_scheduling
resource.setrlimit(resource.RLIMIT_NICE, (0, 0))  # no lowering without the capability
resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))  # nor a realtime policy
if os.geteuid() == 0:
    os.setgid(65534)
    os.setuid(65534)  # nobody: no CAP_SYS_NICE
now = os.getpriority(os.PRIO_PROCESS, 0)
"""


def test_refused_nice_is_a_warning_not_a_crash() -> None:
    out = _child(DROP + """
w = apply_scheduling(None, "rr", 10, now - 5)
print(json.dumps({"before": now, "after": os.getpriority(os.PRIO_PROCESS, 0), "w": w}))
""", start_nice=10)
    assert out["after"] == out["before"]  # unchanged
    assert any(f"nice {out['before'] - 5} refused by the OS" in w for w in out["w"])
    assert any("realtime policy rr 10 refused" in w for w in out["w"])  # and it went on


def test_router_ranked_with_the_highest_node() -> None:
    out = _child("""
import json, os
from duav.runtime.launcher import Launcher, build_parser, prepare
args = build_parser().parse_args(["graph.yaml"])
graph, procs, _ = prepare(args)
base = os.getpriority(os.PRIO_PROCESS, 0)
Launcher(graph, procs, args).rank_router()
from duav.runtime.spec import autogroup_nice
print(json.dumps({"base": base, "after": os.getpriority(os.PRIO_PROCESS, 0),
                  "root": os.geteuid() == 0, "autogroup": autogroup_nice()}))
""", start_nice=14)
    if out["root"]:
        assert out["after"] == out["base"] - 10
        if out["autogroup"] is not None:  # and its session's autogroup with it
            assert out["autogroup"] == out["base"] - 10
    else:  # refused without privileges: the launcher keeps its niceness and goes on
        assert out["after"] == out["base"]


AUTOGROUP = Path("/proc/sys/kernel/sched_autogroup_enabled")
autogroup_on = pytest.mark.skipif(
    not (AUTOGROUP.exists() and AUTOGROUP.read_text().strip() == "1"),
    reason="the kernel's autogroup scheduling is off here")

HOG = """
import os, sys, time
os.sched_setaffinity(0, {CPU})
from duav.runtime.spec import set_nice
w = set_nice({NICE}, autogroup={AUTOGROUP})
print("ready", w, flush=True)
sys.stdin.readline()  # start together
t0 = time.monotonic()
while time.monotonic() - t0 < 1.5:
    pass
print(time.process_time(), flush=True)
"""


def _share(autogroup: bool, base: int) -> float:
    """CPU seconds of a busy session over those of a busy session niced by 10 (one core)."""
    cpu = max(os.sched_getaffinity(0))

    def hog(nice: int) -> subprocess.Popen[str]:
        code = HOG.format(CPU={cpu}, NICE=nice, AUTOGROUP=autogroup)
        return subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, text=True, cwd=REPO,
                                env={**os.environ, "PYTHONPATH": str(REPO)},
                                start_new_session=True)

    busy, niced = hog(base), hog(base + 10)
    try:
        for p in (busy, niced):
            assert p.stdout is not None and p.stdout.readline().startswith("ready []")
        for p in (busy, niced):
            assert p.stdin is not None
            p.stdin.write("go\n")
            p.stdin.flush()
        cpu_s = [float(p.communicate(timeout=30)[0].split()[-1]) for p in (busy, niced)]
    finally:
        for p in (busy, niced):
            if p.poll() is None:
                p.kill()
    return cpu_s[0] / cpu_s[1]


@autogroup_on
def test_a_niced_session_yields_to_another_session_under_autogroup() -> None:
    """Two busy processes on one core, each in a session of its own (as the launcher starts
    nodes), one niced by 10: with their autogroups given their niceness the niced one gets
    clearly less of the core; with the niceness alone both get about half (the kernel ranks
    sessions first, then the processes inside one)."""
    base = os.getpriority(os.PRIO_PROCESS, 0)
    if base > 9:
        pytest.skip(f"running at nice {base}: no room to nice a process by 10")
    alone, grouped = _share(False, base), _share(True, base)
    # Measured here: 1.0 : 1 without, 1.4-2.0 : 1 with (beside a running graph, whose
    # realtime nodes and recorder share the core too).
    assert alone < 1.25, (alone, grouped)
    assert grouped > 1.3 and grouped > alone + 0.25, (alone, grouped)


@autogroup_on
def test_set_nice_gives_a_session_leader_its_autogroup() -> None:
    if os.getpriority(os.PRIO_PROCESS, 0) > 12:
        pytest.skip("running niced: no room to raise the niceness by 7")
    out = _child("""
import json, os
from duav.runtime.spec import autogroup_nice, set_nice
before = autogroup_nice()
w = set_nice(os.getpriority(os.PRIO_PROCESS, 0) + 4)
print(json.dumps({"before": before, "after": autogroup_nice(), "w": w,
                  "nice": os.getpriority(os.PRIO_PROCESS, 0)}))
""", start_nice=3)
    assert out["w"] == [] and out["after"] == out["nice"] == out["before"] + 7


def test_replaced_node_drops_its_nice() -> None:
    graph = load_graph(REPO / "graph.yaml")
    assert graph.node("recorder").nice == -10
    apply_replacements(graph, ["recorder=foxglove_view"])  # another program: its own rank
    assert graph.node("recorder").nice == 0
