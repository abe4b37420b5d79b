"""Seeded simulated input streams for the fusion estimators (tests and benchmark).

A :class:`Scenario` produces, in *arrival* order, the arm state (flange pose), the IMU
samples (:class:`duav.sim.imu.ImuSim`) and the vision results: ``c_T_m`` truth at the
exposure time + noise drawn from a realistic PnP-like covariance (grows with distance),
30 Hz, delivered ``delay_s`` after exposure, failing (``ok=False``) during occlusions.
:func:`run` feeds an estimator with them and records the estimate of *now* against truth.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from duav.fusion.core import Estimate, EstimatorBase
from duav.geometry import R_from_rpy, exp_so3, inv, log_so3, make_T
from duav.sim.drone import DroneConfig, DroneSim
from duav.sim.imu import ImuConfig, ImuSim

_DEG = math.pi / 180.0
#: Flange orientation of the default arm start pose: tool z along +x of g, camera y down.
G_R_H_DEFAULT = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


@dataclass
class Scenario:
    """Simulated streams.  Times in s from 0 (stamps are ``t0_ns + t``)."""

    drone: DroneConfig = field(default_factory=DroneConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    duration_s: float = 20.0
    t0_ns: int = 1_000_000_000_000
    vision_rate_hz: float = 30.0
    delay_s: float = 0.150
    occlusions: list[tuple[float, float]] = field(default_factory=list)  # (start, length)
    arm_rate_hz: float = 250.0
    arm_moving: bool = False
    arm_amplitude_m: float = 0.08
    arm_period_s: float = 4.0
    flange_g: tuple[float, float, float] = (0.40, 0.0, 0.60)
    h_T_c: np.ndarray = field(default_factory=lambda: make_T(p=np.array([0.0, 0.06, 0.0])))
    vision_sigma_t_m: tuple[float, float, float] = (0.0005, 0.0005, 0.002)  # at 0.5 m
    vision_sigma_r_rad: tuple[float, float, float] = (0.3 * _DEG, 0.3 * _DEG, 0.1 * _DEG)
    seed: int = 0

    def g_T_h(self, t_s: float) -> np.ndarray:
        p = np.array(self.flange_g, dtype=float)
        if self.arm_moving:
            w = 2.0 * math.pi / self.arm_period_s
            p = p + np.array([0.0, self.arm_amplitude_m * math.sin(w * t_s),
                              0.3 * self.arm_amplitude_m * math.sin(0.5 * w * t_s)])
            R = G_R_H_DEFAULT @ R_from_rpy(0.0, 0.05 * math.sin(w * t_s), 0.0)
        else:
            R = G_R_H_DEFAULT
        return make_T(R, p)

    def occluded(self, t_s: float) -> bool:
        return any(s <= t_s < s + d for s, d in self.occlusions)

    def vision_cov(self, c_T_m: np.ndarray) -> np.ndarray:
        """(6, 6) camera-convention covariance (rotation first) for a pose at its range."""
        d = max(float(np.linalg.norm(c_T_m[:3, 3])), 0.1) / 0.5
        sr = np.array(self.vision_sigma_r_rad) * d
        st = np.array(self.vision_sigma_t_m) * d * d
        return np.diag(np.concatenate([sr, st]) ** 2)

    def events(self):
        """Yield (arrival_ns, kind, payload) in arrival order; kinds: arm, imu, vision."""
        drone = DroneSim(self.drone, t0_ns=self.t0_ns)
        imu = ImuSim(self.imu)
        rng = np.random.default_rng(self.seed + 7919)
        n_imu = int(self.duration_s * self.imu.rate_hz)
        n_arm = int(self.duration_s * self.arm_rate_hz)
        n_vis = int(self.duration_s * self.vision_rate_hz)
        delay_ns = int(self.delay_s * 1e9)
        heap: list = []
        for k in range(n_arm):
            t = k / self.arm_rate_hz
            heap.append((self.t0_ns + int(t * 1e9), 0, k, "arm", t))
        for k in range(n_vis):
            t = (k + 0.37) / self.vision_rate_hz
            heap.append((self.t0_ns + int(t * 1e9) + delay_ns, 2, k, "vision", t))
        heapq.heapify(heap)
        k_imu = 0
        while heap or k_imu < n_imu:
            t_imu_ns = self.t0_ns + round(k_imu * 1e9 / self.imu.rate_hz)
            if k_imu < n_imu and (not heap or t_imu_ns <= heap[0][0]):
                truth = drone.truth(t_imu_ns)
                yield t_imu_ns, "imu", (imu.sample(t_imu_ns, truth), truth)
                k_imu += 1
                continue
            arr_ns, _, _, kind, t = heapq.heappop(heap)
            if kind == "arm":
                yield arr_ns, "arm", (self.t0_ns + int(t * 1e9), self.g_T_h(t))
                continue
            exp_ns = self.t0_ns + int(t * 1e9)
            if self.occluded(t):
                yield arr_ns, "vision", (exp_ns, False, None, None, "occluded")
                continue
            g_T_c = self.g_T_h(t) @ self.h_T_c
            c_T_m = inv(g_T_c) @ drone.truth(exp_ns).g_T_m
            cov = self.vision_cov(c_T_m)
            d = rng.multivariate_normal(np.zeros(6), cov)
            noisy = make_T(exp_so3(d[:3]) @ c_T_m[:3, :3], c_T_m[:3, 3] + d[3:])
            yield arr_ns, "vision", (exp_ns, True, noisy, cov, "")


@dataclass
class Record:
    """Per-output record of a run (arrays over the estimates)."""

    t_s: np.ndarray
    err_p: np.ndarray  # (N, 3) estimate - truth marker position [m]
    err_r: np.ndarray  # (N,) rotation error angle [rad]
    sig_p: np.ndarray  # (N, 3) reported 1-sigma per axis
    reliable: np.ndarray
    status: list[str]
    imu_cost_s: np.ndarray
    update_cost_s: np.ndarray
    update_t_s: np.ndarray
    n_keyframes: np.ndarray
    counters: dict[str, int]


def run(estimator: EstimatorBase, scenario: Scenario, inject=None,
        time_it: bool = False) -> Record:
    """Feed an estimator with the scenario; ``inject(kind, payload) -> list`` may replace
    an event by a list of (kind, payload) (bad-input tests).  Update is called after each
    vision arrival, synchronously."""
    import time as _time

    ts, ep, er, sp, rel, st, ic, uc, ut, nk = [], [], [], [], [], [], [], [], [], []
    pc = _time.perf_counter_ns
    t0 = scenario.t0_ns
    for _arr, kind, payload in scenario.events():
        items = inject(kind, payload) if inject is not None else [(kind, payload)]
        for kind_, pl in items:
            if kind_ == "arm":
                estimator.on_arm_state(*pl)
            elif kind_ == "imu":
                s, truth = pl
                t_a = pc() if time_it else 0
                est: Estimate | None = estimator.on_imu(s.stamp_ns, s.accel_i, s.gyro_i,
                                                        s.q_w_i)
                if time_it:
                    ic.append((pc() - t_a) * 1e-9)
                if est is None:
                    continue
                ts.append((est.stamp_ns - t0) * 1e-9)
                ep.append(est.g_T_m[:3, 3] - truth.g_T_m[:3, 3])
                er.append(float(np.linalg.norm(log_so3(truth.g_T_m[:3, :3].T
                                                       @ est.g_T_m[:3, :3]))))
                sp.append(est.position_sigma_m())
                rel.append(est.reliable)
                st.append(est.status)
            else:
                estimator.on_vision(*pl)
                t_a = pc()
                k = estimator.update()
                uc.append((pc() - t_a) * 1e-9)
                ut.append((pl[0] - t0) * 1e-9)
                nk.append(k)
    return Record(np.array(ts), np.array(ep).reshape(-1, 3), np.array(er),
                  np.array(sp).reshape(-1, 3), np.array(rel, dtype=bool), st, np.array(ic),
                  np.array(uc), np.array(ut), np.array(nk), dict(estimator.counters))


def occlusion_errors(rec: Record, scenario: Scenario, at_s=(1.0, 2.0, 3.0, 5.0)) -> dict:
    """Horizontal+vertical position error norm at given times into each occlusion.

    The estimate *for time* ``start + tau`` is compared (vision stopped being exposed at
    ``start``); returns {tau: [errors per occlusion]}."""
    out: dict[float, list[float]] = {tau: [] for tau in at_s}
    for start, length in scenario.occlusions:
        for tau in at_s:
            if tau > length:
                continue
            j = int(np.searchsorted(rec.t_s, start + tau))
            if j < len(rec.t_s):
                out[tau].append(float(np.linalg.norm(rec.err_p[j])))
    return out


def tracking_mask(rec: Record, scenario: Scenario, settle_s: float = 3.0,
                  after_occlusion_s: float = 2.0) -> np.ndarray:
    """True where the estimate is 'tracking': after start-up, outside occlusions (+ the
    delay) and their recovery."""
    m = rec.t_s >= settle_s
    for s, d in scenario.occlusions:
        m &= ~((rec.t_s >= s) & (rec.t_s < s + d + scenario.delay_s + after_occlusion_s))
    return m
