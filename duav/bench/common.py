"""Shared plumbing of the benchmarks: argument parsing, the table, the JSON record."""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any

import numpy as np

from duav.bench import BENCHMARKS


def percentiles(values: Any, qs: tuple[float, ...] = (50, 99, 99.9)) -> dict[str, float]:
    """``{"p50": .., "p99": .., "p99.9": .., "max": .., "n": ..}`` of a 1-D sample."""
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {"n": 0}
    out = {f"p{q:g}": float(np.percentile(a, q)) for q in qs}
    out["max"] = float(a.max())
    out["n"] = int(a.size)
    return out


def _autogroup() -> bool | None:
    """Linux's autogroup scheduling: with it on, each terminal session gets an equal CPU share
    whatever the nice values, so other people's ``nice -n 19`` jobs still compete with a
    benchmark started from another shell (None: not Linux, or not readable)."""
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return None


def code_version() -> dict[str, Any]:
    """The checkout the benchmark ran from: ``{"commit": sha, "dirty": bool}`` (``commit``
    None where it is not a git checkout or git is missing)."""
    import subprocess

    repo = Path(__file__).resolve().parents[2]
    try:
        sha = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10, check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "-C", str(repo), "status", "--porcelain",
                                     "--untracked-files=no"], capture_output=True, text=True,
                                    timeout=10, check=True).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": sha, "dirty": dirty}


def machine_facts() -> dict[str, Any]:
    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "loadavg": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "sched_autogroup": _autogroup(),
    }


def format_table(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "(no rows)"
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    cells = [[fmt(r.get(c, "")) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    line = "  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join([line, sep, *body])


def write_result(name: str, result: dict[str, Any], out_dir: Path,
                 code: dict[str, Any] | None = None) -> Path:
    """The JSON record ``out_dir/<name>-<utc>.json``; ``code``: the checkout the run started
    from (default: now)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    path = out_dir / f"{name}-{stamp}.json"
    record = {"benchmark": name, "utc": stamp, "argv": sys.argv, "code": code or code_version(),
              "machine": machine_facts(), **result}
    path.write_text(json.dumps(record, indent=2, default=float))
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m duav.bench",
        description="Run a duav benchmark: our figure beside its baseline, measured in the same "
        "run, printed as a table and written as JSON under bench-results/.",
    )
    sub = parser.add_subparsers(dest="name", required=True, metavar="NAME")
    modules = {}
    for name in BENCHMARKS:
        try:
            mod = importlib.import_module(f"duav.bench.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"duav.bench.{name}":
                raise
            continue
        modules[name] = mod
        p = sub.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0])
        p.add_argument("--smoke", action="store_true", help="a seconds-long run (for CI)")
        p.add_argument("--out", type=Path, default=Path("bench-results"),
                       help="folder for the JSON record (default: bench-results/)")
        mod.add_arguments(p)
    args = parser.parse_args(argv)
    code = code_version()  # before the run: a checkout changed during it is not what ran
    result = modules[args.name].run(args)
    print(format_table(result.get("rows", [])))
    path = write_result(args.name, result, args.out, code)
    print(f"\nwritten: {path}")
    return 0
