"""Architecture rules checked from the source and the graph files."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from duav.runtime.graph import load_graph, node_class, validate_params

REPO = Path(__file__).resolve().parents[2]
GRAPHS = [REPO / "graph.yaml", *sorted((REPO / "graphs").glob("*.yaml"))]
OPERATORS = {"vision", "fusion", "strategy", "fri", "fri_bridge"}
ALGORITHM_PACKAGES = ["geometry", "vision", "fusion", "strategy", "sim", "fri", "devices"]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module.split(".")[0])
            if node.module.startswith("duav.runtime"):
                names.add("duav.runtime")
    return names


@pytest.mark.parametrize("pkg", ALGORITHM_PACKAGES)
def test_algorithms_import_no_transport(pkg: str) -> None:
    files = list((REPO / "duav" / pkg).rglob("*.py"))
    assert files, pkg
    for f in files:
        bad = _imports(f) & {"zenoh", "duav.runtime"}
        assert not bad, f"{f.relative_to(REPO)} imports {bad}"


def test_only_runtime_imports_zenoh() -> None:
    for f in [*(REPO / "duav").rglob("*.py"), *(REPO / "nodes").glob("*.py"),
              *(REPO / "schemas").glob("*.py")]:
        if "zenoh" in _imports(f):
            rel = f.relative_to(REPO).as_posix()
            assert rel.startswith("duav/runtime/"), rel


def test_node_shells_are_thin() -> None:
    for f in (REPO / "nodes").glob("*.py"):
        n = len(f.read_text().splitlines())
        assert n <= 160, f"{f.name} has {n} lines: move logic into duav/"


@pytest.mark.parametrize("graph_file", GRAPHS, ids=lambda p: p.name)
def test_operators_never_read_simulation_truth(graph_file: Path) -> None:
    g = load_graph(graph_file)
    for n in g.nodes:
        if n.run.split(":")[0] in OPERATORS:
            truth = [k for k in n.inputs.values() if k == "sim" or k.startswith("sim/")]
            assert not truth, f"{graph_file.name}: {n.id} reads simulation truth {truth}"
        for k in n.outputs.values():
            if k.startswith("sim/"):
                assert n.run.split(":")[0].endswith("_sim") or n.run.startswith("replay"), (
                    f"{graph_file.name}: only simulators publish truth, not {n.id}")


@pytest.mark.parametrize("graph_file", GRAPHS, ids=lambda p: p.name)
def test_every_shipped_graph_validates(graph_file: Path) -> None:
    g = load_graph(graph_file)
    for n in g.nodes:
        validate_params(n, node_class(n, g.source, graph_file.parent), g.source)


def test_stop_waves_software_then_krc_then_recorder() -> None:
    """The launcher stops in waves of ``Node.STOP_WAVE``: fri and the operators first, the KRC
    simulator after them (it answers fri's ENDCMD, or sees its death and publishes the trip,
    as a real KRC outlives the software), the recorder last (everyone's last messages)."""
    import importlib

    wave = {run: getattr(importlib.import_module(f"nodes.{run}").NODE, "STOP_WAVE", 0)
            for run in ("fri", "fri_bridge", "strategy", "fusion", "krc_sim", "recorder")}
    assert len({wave[r] for r in ("fri", "fri_bridge", "strategy", "fusion")}) == 1, wave
    assert wave["fri"] < wave["krc_sim"] < wave["recorder"], wave
