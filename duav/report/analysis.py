"""The numbers of a run report: pure functions, numpy in, numbers out (no I/O, no plotting).

Times are seconds (float64) unless a name says ``_ns``; positions metres in the arm base
g; poses (N, 4, 4) ``g_T_x``; covariances (N, 6, 6) right perturbations in (omega, v)
order (see :mod:`duav.geometry`).

Differentiation (arm velocity and acceleration, thesis table 4.1): positions are
resampled on a uniform grid (``rate_hz``, linear interpolation), smoothed with a centred
moving average of ``smooth_s`` seconds, differentiated with second-order central
differences (the end samples dropped), and the velocity is smoothed and differentiated
again.  A linear ramp keeps its exact slope and a parabola its exact curvature away from
the ends; the smoothing only rounds corners (and so bounds the acceleration of a step in
velocity by ``dv / smooth_s``) -- the report states the values it used.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

#: the pipeline stages of a message's ``trace``, in order (schemas/messages.py)
# Every stage a message's trace may carry, in pipeline order: the nodes stamp their receipts
# too (image_rx: vision, fusion_rx: fusion, estimate_rx: strategy), so that each hop's
# transport and each node's own work are apart.
STAGES: tuple[str, ...] = ("exposure", "image", "image_rx", "detection", "fusion_rx",
                           "estimate", "estimate_rx", "setpoint", "fri_command")


# -- estimate against truth -----------------------------------------------------------------

def position_sigma_g(g_T_m: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """1-sigma of the position along g's axes for each sample.

    Parameters
    ----------
    g_T_m : (N, 4, 4) or (4, 4) poses.
    cov : (N, 6, 6) or (6, 6) right-perturbation covariances, (omega, v) order.

    Returns
    -------
    (N, 3) or (3,) standard deviations [m]: ``sqrt(diag(R cov[3:, 3:] R^T))``.
    """
    T = np.asarray(g_T_m, dtype=np.float64)
    C = np.asarray(cov, dtype=np.float64)
    R = T[..., :3, :3]
    P = R @ C[..., 3:, 3:] @ np.swapaxes(R, -1, -2)
    return np.sqrt(np.clip(np.diagonal(P, axis1=-2, axis2=-1), 0.0, None))


def interp_rows(t_query: np.ndarray, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Linear interpolation of each column of ``x`` (N, K) at ``t_query`` (M,); NaN outside."""
    t = np.asarray(t, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64).reshape(len(t), -1)
    tq = np.asarray(t_query, dtype=np.float64)
    order = np.argsort(t, kind="stable")
    t, x = t[order], x[order]
    out = np.full((len(tq), x.shape[1]), np.nan)
    if len(t) == 0:
        return out
    inside = (tq >= t[0]) & (tq <= t[-1])
    for k in range(x.shape[1]):
        out[inside, k] = np.interp(tq[inside], t, x[:, k])
    return out


@dataclass(frozen=True)
class AxisError:
    """Error of an estimate against truth along one axis of g."""

    axis: str
    n: int
    rms_m: float
    p95_abs_m: float
    max_abs_m: float
    mean_m: float  # bias
    within_2sigma: float  # fraction of samples with |error| <= 2 sigma (0.95 if consistent)


def estimate_error(t_est: np.ndarray, p_est: np.ndarray, sigma_est: np.ndarray,
                   t_truth: np.ndarray, p_truth: np.ndarray,
                   mask: np.ndarray | None = None) -> list[AxisError]:
    """Per-axis error statistics of estimated positions against interpolated truth.

    Parameters
    ----------
    t_est : (N,) estimate times [s]; p_est, sigma_est : (N, 3) positions and 1-sigma [m].
    t_truth : (M,) truth times [s]; p_truth : (M, 3).
    mask : (N,) bool, samples to use (e.g. only reliable ones); default all.
    """
    truth = interp_rows(t_est, t_truth, p_truth)
    err = np.asarray(p_est, dtype=np.float64) - truth
    use = np.all(np.isfinite(err), axis=1)
    if mask is not None:
        use &= np.asarray(mask, dtype=bool)
    out = []
    for i, axis in enumerate("xyz"):
        e = err[use, i]
        s = np.asarray(sigma_est, dtype=np.float64)[use, i]
        if e.size == 0:
            out.append(AxisError(axis, 0, math.nan, math.nan, math.nan, math.nan, math.nan))
            continue
        out.append(AxisError(
            axis, int(e.size), float(np.sqrt(np.mean(e**2))),
            float(np.percentile(np.abs(e), 95)), float(np.max(np.abs(e))), float(np.mean(e)),
            float(np.mean(np.abs(e) <= 2.0 * s))))
    return out


# -- differentiation and the thesis motion metrics ----------------------------------------------

def resample_uniform(t: np.ndarray, x: np.ndarray, rate_hz: float) -> tuple[np.ndarray,
                                                                           np.ndarray]:
    """Resample ``x`` (N, K) at times ``t`` (N,) on a uniform grid of ``rate_hz`` over its span.

    Duplicate times are merged (last wins); returns ``(t_u (M,), x_u (M, K))``.
    """
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
    t = np.asarray(t, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64).reshape(len(t), -1)
    good = np.isfinite(t) & np.all(np.isfinite(x), axis=1)
    t, x = t[good], x[good]
    if t.size < 2:
        return t.copy(), x.copy()
    order = np.argsort(t, kind="stable")
    t, x = t[order], x[order]
    keep = np.append(np.diff(t) > 0, True)
    t, x = t[keep], x[keep]
    n = int(math.floor((t[-1] - t[0]) * rate_hz)) + 1
    tu = t[0] + np.arange(n) / rate_hz
    return tu, interp_rows(tu, t, x)


def moving_average(t: np.ndarray, x: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Centred moving average over ``n`` samples (odd), keeping only the full windows."""
    if n <= 1:
        return np.asarray(t), np.asarray(x)
    n = n + 1 - n % 2  # odd: centred
    x = np.asarray(x, dtype=np.float64)
    if len(x) < n:
        return np.asarray(t)[:0], x[:0]
    k = np.ones(n) / n
    cols = [np.convolve(x[:, j], k, mode="valid") for j in range(x.shape[1])]
    h = n // 2
    return np.asarray(t)[h:len(t) - h], np.stack(cols, axis=1)


@dataclass(frozen=True)
class Kinematics:
    """Uniformly sampled position, velocity and acceleration of a point.

    ``t_p``/``p``: (M,) and (M, 3) smoothed positions; ``t_v``/``v``: velocity [m/s];
    ``t_a``/``a``: acceleration [m/s^2]; ``speed`` = |v|, ``acc`` = |a|.
    """

    t_p: np.ndarray
    p: np.ndarray
    t_v: np.ndarray
    v: np.ndarray
    t_a: np.ndarray
    a: np.ndarray
    rate_hz: float
    smooth_s: float

    @property
    def speed(self) -> np.ndarray:
        return np.linalg.norm(self.v, axis=1)

    @property
    def acc(self) -> np.ndarray:
        return np.linalg.norm(self.a, axis=1)


def _grad(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central differences at the interior samples (the two ends are dropped)."""
    if len(t) < 3:
        return t[:0], np.zeros((0, x.shape[1]))
    d = (x[2:] - x[:-2]) / (t[2:] - t[:-2])[:, None]
    return t[1:-1], d


def kinematics(t: np.ndarray, p: np.ndarray, rate_hz: float = 100.0,
               smooth_s: float = 0.05) -> Kinematics:
    """Velocity and acceleration of positions ``p`` (N, 3) at times ``t`` (N,) [s].

    See the module docstring for the method; ``smooth_s = 0`` disables smoothing.
    """
    tu, pu = resample_uniform(t, p, rate_hz)
    n = max(1, int(round(smooth_s * rate_hz)))
    tp, ps = moving_average(tu, pu, n)
    tv, v = _grad(tp, ps)
    tv2, vs = moving_average(tv, v, n)
    ta, a = _grad(tv2, vs)
    return Kinematics(tp, ps, tv, v, ta, a, rate_hz, smooth_s)


def _max_at(t: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    if x.size == 0:
        return math.nan, math.nan
    i = int(np.nanargmax(x))
    return float(x[i]), float(t[i])


@dataclass(frozen=True)
class MotionMetrics:
    """Thesis table 4.1 for one run: maxima of the arm and of the arm relative to the marker."""

    max_arm_speed_mps: float
    t_max_arm_speed_s: float
    max_rel_speed_mps: float  # |d/dt (p_arm - p_marker)|; nan without a marker track
    t_max_rel_speed_s: float
    max_arm_acc_mps2: float
    t_max_arm_acc_s: float
    rate_hz: float
    smooth_s: float


def relative_kinematics(t_arm: np.ndarray, p_arm: np.ndarray, t_marker: np.ndarray,
                        p_marker: np.ndarray, rate_hz: float = 100.0,
                        smooth_s: float = 0.05) -> Kinematics:
    """Kinematics of ``p_arm - p_marker`` over the overlap of the two tracks."""
    ta, pa = resample_uniform(t_arm, p_arm, rate_hz)
    pm = interp_rows(ta, t_marker, p_marker)
    ok = np.all(np.isfinite(pm), axis=1)
    return kinematics(ta[ok], pa[ok] - pm[ok], rate_hz, smooth_s)


def motion_metrics(t_arm: np.ndarray, p_arm: np.ndarray, t_marker: np.ndarray | None = None,
                   p_marker: np.ndarray | None = None, rate_hz: float = 100.0,
                   smooth_s: float = 0.05) -> MotionMetrics:
    """Maximum arm speed, arm-marker relative speed and arm acceleration (thesis table 4.1).

    Parameters
    ----------
    t_arm, p_arm : (N,), (N, 3) flange positions in g [s, m].
    t_marker, p_marker : (M,), (M, 3) marker positions in g (truth), optional.
    """
    k = kinematics(t_arm, p_arm, rate_hz, smooth_s)
    vmax, tv = _max_at(k.t_v, k.speed)
    amax, ta = _max_at(k.t_a, k.acc)
    rmax, tr = math.nan, math.nan
    if t_marker is not None and p_marker is not None and len(t_marker) >= 2:
        rk = relative_kinematics(t_arm, p_arm, t_marker, p_marker, rate_hz, smooth_s)
        rmax, tr = _max_at(rk.t_v, rk.speed)
    return MotionMetrics(vmax, tv, rmax, tr, amax, ta, rate_hz, smooth_s)


def motion_onset(t: np.ndarray, p: np.ndarray, speed_mps: float = 0.05,
                 rate_hz: float = 100.0, smooth_s: float = 0.05) -> float | None:
    """First time the speed of ``p`` exceeds ``speed_mps`` (to align runs, thesis fig. 4.4)."""
    k = kinematics(t, p, rate_hz, smooth_s)
    above = np.nonzero(k.speed > speed_mps)[0]
    return float(k.t_v[above[0]]) if above.size else None


# -- vision, strategy, latency, memory ----------------------------------------------------------

@dataclass(frozen=True)
class VisionTimeline:
    """Detections per time bin: ``ok`` (B,) successes, ``failures[reason]`` (B,) counts."""

    edges_s: np.ndarray  # (B + 1,)
    ok: np.ndarray
    failures: dict[str, np.ndarray]
    total_ok: int
    total_fail: dict[str, int]

    @property
    def success_rate(self) -> float:
        n = self.total_ok + sum(self.total_fail.values())
        return self.total_ok / n if n else math.nan


def vision_timeline(t: np.ndarray, ok: np.ndarray, reasons: Sequence[str],
                    bin_s: float = 1.0) -> VisionTimeline:
    """Bin detection outcomes; a failure with an empty reason counts as ``"unknown"``."""
    if bin_s <= 0:
        raise ValueError(f"bin_s must be > 0, got {bin_s}")
    t = np.asarray(t, dtype=np.float64)
    ok = np.asarray(ok, dtype=bool)
    if t.size == 0:
        return VisionTimeline(np.zeros(1), np.zeros(0, int), {}, 0, {})
    lo = math.floor(t.min() / bin_s) * bin_s
    nb = max(1, int(math.ceil((t.max() - lo) / bin_s + 1e-9)))
    if lo + nb * bin_s <= t.max():
        nb += 1
    edges = lo + np.arange(nb + 1) * bin_s
    idx = np.clip(((t - lo) / bin_s).astype(int), 0, nb - 1)
    okc = np.bincount(idx[ok], minlength=nb)
    fails: dict[str, np.ndarray] = {}
    rs = np.asarray([r or "unknown" for r in reasons], dtype=object)
    for r in sorted(set(rs[~ok])):
        fails[r] = np.bincount(idx[(~ok) & (rs == r)], minlength=nb)
    return VisionTimeline(edges, okc, fails, int(ok.sum()),
                          {r: int(c.sum()) for r, c in fails.items()})


@dataclass(frozen=True)
class Segment:
    start_s: float
    end_s: float
    strategy: str
    reason: str  # the reason of the transition into this strategy


def strategy_segments(t: np.ndarray, strategy: Sequence[str], reason: Sequence[str],
                      t_end: float) -> list[Segment]:
    """Collapse periodic strategy states into segments (a new one at each change)."""
    segs: list[Segment] = []
    order = np.argsort(np.asarray(t, dtype=np.float64), kind="stable")
    for i in order:
        ti, s, r = float(t[i]), strategy[i], reason[i]
        if segs and segs[-1].strategy == s:
            continue
        if segs:
            segs[-1] = Segment(segs[-1].start_s, ti, segs[-1].strategy, segs[-1].reason)
        segs.append(Segment(ti, ti, s, r))
    if segs:
        last = segs[-1]
        segs[-1] = Segment(last.start_s, max(t_end, last.start_s), last.strategy, last.reason)
    return segs


def stage_latencies(traces: Sequence[Mapping[str, int]],
                    order: Sequence[str] = STAGES) -> dict[str, np.ndarray]:
    """Differences between consecutive stages present in each trace [ms].

    Stages are sorted by ``order`` (known ones) then by time (unknown ones after).  Keys are
    ``"a -> b"``, plus ``"first -> last"`` (end to end) for traces of more than two stages.

    Each upstream result is counted **once per pair**: downstream messages that reuse the same
    result (estimates coasting on the IMU between frames carry the last frame's trace, setpoints
    reuse the latest estimate) repeat stage ``a`` with the same time, and only the first
    message that carried it -- the smallest ``b`` time -- is the latency of that result.
    Counting every repeat would report the age of an old frame as a pipeline latency.
    """
    rank = {s: i for i, s in enumerate(order)}
    first: dict[str, dict[tuple[str, int], int]] = {}  # pair -> (a, t_a) -> earliest t_b
    for tr in traces:
        items = [(k, int(v)) for k, v in tr.items() if isinstance(v, int | float)]
        if len(items) < 2:
            continue
        items.sort(key=lambda kv: (rank.get(kv[0], len(rank)), kv[1]))
        pairs = list(zip(items, items[1:], strict=False))
        if len(items) > 2:
            pairs.append((items[0], items[-1]))
        for (a, ta), (b, tb) in pairs:
            seen = first.setdefault(f"{a} -> {b}", {})
            if tb < seen.get((a, ta), tb + 1):
                seen[(a, ta)] = tb
    return {pair: np.asarray([(tb - ta) / 1e6 for (_a, ta), tb in seen.items()])
            for pair, seen in first.items()}


@dataclass(frozen=True)
class Summary:
    n: int
    mean: float
    p50: float
    p95: float
    p99: float
    max: float
    min: float


def summarize(x: np.ndarray) -> Summary:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return Summary(0, *(math.nan,) * 6)
    p50, p95, p99 = np.percentile(x, [50, 95, 99])
    return Summary(int(x.size), float(x.mean()), float(p50), float(p95), float(p99),
                   float(x.max()), float(x.min()))


def histogram_from_counts(hist: Mapping[str, int]) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """A latency histogram sent as ``{bin label: count}``.

    Numeric labels (the bin's lower edge in us, e.g. ``"250"``) are sorted by value and
    returned as ``(lower_edges, counts, [])``; other labels (``">1000"``, ``"overflow"``)
    are returned last, in the third list, with NaN edges.
    """
    num: list[tuple[float, int]] = []
    other: list[tuple[str, int]] = []
    for k, c in hist.items():
        try:
            num.append((float(k), int(c)))
        except ValueError:
            other.append((str(k), int(c)))
    num.sort()
    edges = np.array([e for e, _ in num] + [math.nan] * len(other))
    counts = np.array([c for _, c in num] + [c for _, c in other], dtype=np.int64)
    return edges, counts, [k for k, _ in other]


@dataclass(frozen=True)
class MemoryTrend:
    node: str
    n: int
    start_mb: float
    end_mb: float
    max_mb: float
    slope_mb_per_min: float  # least-squares slope over the run (a leak shows here)


def memory_trend(node: str, t: np.ndarray, rss_mb: np.ndarray) -> MemoryTrend:
    t = np.asarray(t, dtype=np.float64)
    m = np.asarray(rss_mb, dtype=np.float64)
    if m.size == 0:
        return MemoryTrend(node, 0, math.nan, math.nan, math.nan, math.nan)
    slope = float(np.polyfit(t, m, 1)[0] * 60.0) if m.size >= 3 and np.ptp(t) > 0 else math.nan
    return MemoryTrend(node, int(m.size), float(m[0]), float(m[-1]), float(m.max()), slope)


@dataclass(frozen=True)
class RunMetrics:
    """What ``--compare`` tabulates per run (thesis table 4.1 plus context)."""

    label: str
    motion: MotionMetrics | None
    vision_success: float = math.nan
    notes: list[str] = field(default_factory=list)
