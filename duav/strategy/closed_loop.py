"""In-process closed loop for the strategy operator: scripted marker, ideal estimator, an arm
that follows the setpoints perfectly or with a first-order lag.  Used by the unit tests and
handy for tuning; no transport, no simulator processes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from duav.geometry import R_from_rpy, interpolate, make_T
from duav.strategy.catch import catch_error
from duav.strategy.operator import StrategyOperator
from duav.strategy.types import CatchOutcome, StrategyOutput

#: marker(t_s) -> (g_T_m (4, 4), v_g (3,)) : simulation truth
MarkerFn = Callable[[float], tuple[np.ndarray, np.ndarray]]

#: default marker orientation of the shared scene: marker +z toward the arm (-x of g),
#: marker y up (z of g), marker x = y x z = -y of g
R_G_M_DEFAULT = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])


def marker_pose(p_g: np.ndarray, rpy_offset_rad: tuple[float, float, float] = (0, 0, 0)
                ) -> np.ndarray:
    """Marker pose (4, 4) at ``p_g`` facing the arm, optionally tilted by rpy (in g)."""
    return make_T(R_from_rpy(*rpy_offset_rad) @ R_G_M_DEFAULT, np.asarray(p_g, dtype=float))


def constant_velocity(p0_g: np.ndarray, v_g: np.ndarray) -> MarkerFn:
    p0 = np.asarray(p0_g, dtype=float)
    v = np.asarray(v_g, dtype=float)
    return lambda t: (marker_pose(p0 + v * t), v.copy())


def gusting_hover(p0_g: np.ndarray, amp_m: np.ndarray, freq_hz: np.ndarray,
                  phase_rad: np.ndarray) -> MarkerFn:
    """Hover with a sum of per-axis sinusoidal gust displacements (smooth, bounded)."""
    p0 = np.asarray(p0_g, dtype=float)
    A = np.asarray(amp_m, dtype=float)
    w = 2 * math.pi * np.asarray(freq_hz, dtype=float)
    ph = np.asarray(phase_rad, dtype=float)

    def fn(t: float) -> tuple[np.ndarray, np.ndarray]:
        p = p0 + A * np.sin(w * t + ph)
        v = A * w * np.cos(w * t + ph)
        return marker_pose(p), v

    return fn


@dataclass
class ClosedLoopLog:
    t_s: list[float] = field(default_factory=list)
    outputs: list[StrategyOutput] = field(default_factory=list)
    g_T_h: list[np.ndarray] = field(default_factory=list)
    g_T_m_true: list[np.ndarray] = field(default_factory=list)
    outcomes: list[CatchOutcome] = field(default_factory=list)
    #: (pos_err_m, ang_err_rad) against simulation truth at each grab
    true_errors: list[tuple[float, float]] = field(default_factory=list)

    def strategies(self) -> list[str]:
        return [o.strategy.value for o in self.outputs]

    def events(self) -> list[tuple[str, str, str]]:
        return [(e.from_strategy.value, e.to_strategy.value, e.reason)
                for o in self.outputs for e in o.events]


def run_closed_loop(
    op: StrategyOperator,
    marker: MarkerFn,
    duration_s: float,
    g_T_h0: np.ndarray,
    rate_hz: float = 100.0,
    arm_tau_s: float = 0.0,
    pos_noise_m: float = 0.0,
    sigma_pos_m: float = 0.001,
    sigma_ang_rad: float = 0.01,
    rng: np.random.Generator | None = None,
    start: bool = True,
    stop_after_catch: bool = True,
    t0_ns: int = 1_000_000_000_000,
    estimate_fn: Callable[[float, np.ndarray, np.ndarray, np.ndarray], dict | None] | None = None,
) -> ClosedLoopLog:
    """Run the operator against a scripted marker for at most ``duration_s``.

    Each tick: the arm state and an estimate (truth + optional noise, or ``estimate_fn``'s
    keyword dict for ``on_estimate`` given (t_s, g_T_m, v_g, g_T_h), or None for no
    estimate) are fed, ``step`` is called and
    the arm moves toward ``g_T_s`` (perfectly, or with first-order lag ``arm_tau_s``).
    """
    rng = rng or np.random.default_rng(0)
    dt = 1.0 / rate_hz
    g_T_h = np.array(g_T_h0, dtype=float)
    cov = np.diag([sigma_ang_rad**2] * 3 + [sigma_pos_m**2] * 3)
    log = ClosedLoopLog()
    if start:
        op.request({"cmd": "start"}, t0_ns)
    n = int(round(duration_s * rate_hz))
    for k in range(n):
        t = k * dt
        now = t0_ns + int(round(t * 1e9))
        g_T_m, v = marker(t)
        op.on_arm_state(now, g_T_h)
        if estimate_fn is None:
            T = g_T_m.copy()
            T[:3, 3] += pos_noise_m * rng.standard_normal(3)
            op.on_estimate(now, T, v, cov, True, 0.05)
        else:
            kw = estimate_fn(t, g_T_m, v, g_T_h)
            if kw is not None:
                op.on_estimate(now, **kw)
        out = op.step(now)
        log.t_s.append(t)
        log.outputs.append(out)
        log.g_T_h.append(g_T_h.copy())
        log.g_T_m_true.append(g_T_m)
        if out.catch_outcome is not None:
            log.outcomes.append(out.catch_outcome)
            log.true_errors.append(catch_error(g_T_h, g_T_m))
        if out.g_T_s is not None:
            if arm_tau_s <= 0.0:
                g_T_h = np.array(out.g_T_s)
            else:
                g_T_h = interpolate(g_T_h, out.g_T_s, 1.0 - math.exp(-dt / arm_tau_s))
        if stop_after_catch and log.outcomes and out.strategy.value in ("idle", "spot"):
            break
    return log
