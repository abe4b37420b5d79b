"""PNG figures of a report (matplotlib, Agg, no pyplot global state)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from duav.report.analysis import Kinematics, Segment, VisionTimeline  # noqa: E402

DPI = 90


def _save(fig: Figure, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    return path.name


def _shade(ax: object, t: np.ndarray, where: np.ndarray, color: str, label: str) -> None:
    if t.size and np.any(where):
        ax.fill_between(t, 0, 1, where=where, transform=ax.get_xaxis_transform(),  # type: ignore[attr-defined]
                        color=color, alpha=0.35, lw=0, label=label, step="mid")


def estimate_vs_truth(path: Path, title: str, t: np.ndarray, p: np.ndarray, sigma: np.ndarray,
                      reliable: np.ndarray, t_truth: np.ndarray | None,
                      p_truth: np.ndarray | None) -> str:
    fig = Figure(figsize=(11, 8))
    axes = fig.subplots(3, 1, sharex=True)
    for i, (ax, name) in enumerate(zip(axes, "xyz", strict=True)):
        _shade(ax, t, ~reliable, "0.8", "unreliable")
        ax.fill_between(t, p[:, i] - 2 * sigma[:, i], p[:, i] + 2 * sigma[:, i],
                        color="tab:blue", alpha=0.25, lw=0, label="estimate ±2σ")
        ax.plot(t, p[:, i], color="tab:blue", lw=1, label="estimate")
        if t_truth is not None and p_truth is not None:
            ax.plot(t_truth, p_truth[:, i], color="k", lw=1, label="truth (SimDrone)")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    return _save(fig, path)


def estimate_error(path: Path, t: np.ndarray, err: np.ndarray, sigma: np.ndarray) -> str:
    fig = Figure(figsize=(11, 6))
    axes = fig.subplots(3, 1, sharex=True)
    for i, (ax, name) in enumerate(zip(axes, "xyz", strict=True)):
        ax.fill_between(t, -2 * sigma[:, i] * 1e3, 2 * sigma[:, i] * 1e3, color="tab:blue",
                        alpha=0.25, lw=0, label="±2σ")
        ax.plot(t, err[:, i] * 1e3, color="tab:red", lw=0.8, label="estimate − truth")
        ax.set_ylabel(f"{name} [mm]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    return _save(fig, path)


def vision(path: Path, vt: VisionTimeline, title: str) -> str:
    fig = Figure(figsize=(11, 4))
    ax = fig.subplots()
    left = vt.edges_s[:-1]
    w = np.diff(vt.edges_s)
    ax.bar(left, vt.ok, width=w, align="edge", color="tab:green", label="ok")
    bottom = vt.ok.astype(float)
    cmap = matplotlib.colormaps["tab10"]
    for j, (reason, c) in enumerate(vt.failures.items()):
        ax.bar(left, c, width=w, align="edge", bottom=bottom, color=cmap((j + 3) % 10),
               label=reason)
        bottom = bottom + c
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"frames per {w[0] if w.size else 1:g} s")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper right")
    return _save(fig, path)


def strategy(path: Path, segs: Sequence[Segment]) -> str:
    names = list(dict.fromkeys(s.strategy for s in segs))
    cmap = matplotlib.colormaps["tab10"]
    fig = Figure(figsize=(11, 1.0 + 0.35 * len(names)))
    ax = fig.subplots()
    for s in segs:
        y = names.index(s.strategy)
        ax.broken_barh([(s.start_s, max(s.end_s - s.start_s, 1e-3))], (y - 0.4, 0.8),
                       color=cmap(y % 10))
    ax.set_yticks(range(len(names)), names)
    ax.set_xlabel("t [s]")
    ax.grid(axis="x", alpha=0.3)
    return _save(fig, path)


def arm_motion(path: Path, k: Kinematics, rel: Kinematics | None, title: str) -> str:
    fig = Figure(figsize=(11, 6))
    a1, a2 = fig.subplots(2, 1, sharex=True)
    a1.plot(k.t_v, k.speed, label="arm |v|")
    if rel is not None and rel.t_v.size:
        a1.plot(rel.t_v, rel.speed, label="relative arm−marker |v|", alpha=0.8)
    a1.set_ylabel("speed [m/s]")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a1.set_title(title)
    a2.plot(k.t_a, k.acc, color="tab:red", label="arm |a|")
    a2.set_ylabel("acceleration [m/s²]")
    a2.set_xlabel("t [s]")
    a2.grid(alpha=0.3)
    return _save(fig, path)


def histogram(path: Path, values_us: np.ndarray, title: str, xlabel: str) -> str:
    fig = Figure(figsize=(8, 3.5))
    ax = fig.subplots()
    ax.hist(values_us, bins=60, color="tab:purple")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count")
    ax.set_title(title)
    return _save(fig, path)


def bar_counts(path: Path, labels: Sequence[str], counts: np.ndarray, title: str,
               xlabel: str) -> str:
    fig = Figure(figsize=(8, 3.5))
    ax = fig.subplots()
    ax.bar(range(len(counts)), counts, color="tab:purple")
    step = max(1, len(labels) // 15)
    ax.set_xticks(range(0, len(labels), step), [labels[i] for i in range(0, len(labels), step)],
                  rotation=45, fontsize=7)
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_title(title)
    return _save(fig, path)


def memory(path: Path, series: Sequence[tuple[str, np.ndarray, np.ndarray]]) -> str:
    fig = Figure(figsize=(11, 4))
    ax = fig.subplots()
    for name, t, m in series:
        ax.plot(t, m, label=name)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("resident memory [MB]")
    ax.legend(fontsize=8, ncol=4)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def compare_y(path: Path, runs: Sequence[dict[str, object]], axis: int) -> str:
    """Thesis figure 4.4: marker truth and arm along one axis against aligned time, per run."""
    fig = Figure(figsize=(5 * len(runs), 4.5))
    axes = np.atleast_1d(fig.subplots(1, len(runs), sharey=True))
    for ax, r in zip(axes, runs, strict=True):
        fail_t = r.get("fail_t")
        if isinstance(fail_t, np.ndarray):
            _shade(ax, fail_t, np.asarray(r["fail"]), "0.85", "no vision")
        for name, style in (("marker", dict(color="k", lw=1.5, label="marker (truth)")),
                            ("estimate", dict(color="tab:blue", lw=1, ls="--",
                                              label="estimate")),
                            ("arm", dict(color="tab:red", lw=1.5, label="arm (flange)"))):
            tp = r.get(name)
            if tp is not None:
                t, p = tp  # type: ignore[misc]
                ax.plot(t, p[:, axis], **style)
        ax.set_title(str(r["label"]))
        ax.set_xlabel("t − motion onset [s]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"{'xyz'[axis]} [m]")
    axes[0].legend(fontsize=8)
    return _save(fig, path)


def compare_speed(path: Path, runs: Sequence[tuple[str, Kinematics, Kinematics | None,
                                                   float]]) -> str:
    """Thesis figure 4.5: arm speed and arm-marker relative speed per run."""
    fig = Figure(figsize=(5 * len(runs), 4))
    axes = np.atleast_1d(fig.subplots(1, len(runs), sharey=True))
    for ax, (label, k, rel, t0) in zip(axes, runs, strict=True):
        ax.plot(k.t_v - t0, k.speed, color="tab:red", label="arm |v|")
        if rel is not None and rel.t_v.size:
            ax.plot(rel.t_v - t0, rel.speed, color="tab:green", label="relative |v|")
        ax.set_title(label)
        ax.set_xlabel("t − motion onset [s]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("speed [m/s]")
    axes[0].legend(fontsize=8)
    return _save(fig, path)
