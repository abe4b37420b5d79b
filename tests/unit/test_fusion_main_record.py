"""GtsamFusion gives the estimates main gave before the issue-15 ``on_imu`` work (item 4).

``tests/fixtures/data/fusion_estimates_e3509ee.npz`` holds what ``GtsamFusion`` of main at
e3509ee returned for :func:`_events` (a seeded Y move with an occlusion, and IMU samples a
device can send that must be dropped and counted: NaN, inf, an overflowing square, out of
range, a duplicate and a backwards stamp, a wrong shape): every 8th ``on_imu`` result and
every counter.  It was written by :func:`record` run against that commit's code; the faster
IMU path must reproduce it to 1e-9 (relative to 1) -- on this machine it is bit-identical --
with the same estimate-or-None for every sample and the same counters.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from duav.fusion import FusionConfig
from duav.fusion.gtsam_fusion import GtsamFusion
from duav.fusion.simdata import Scenario
from duav.sim.drone import DroneConfig
from duav.sim.imu import ImuConfig

RECORD = Path(__file__).resolve().parents[1] / "fixtures" / "data" / "fusion_estimates_e3509ee.npz"
EVERY = 8
ARRAYS = ("g_T_m", "v_g", "omega_i", "accel_bias_i", "gyro_bias_i", "pose_cov", "vel_cov")
SHAPES = {"g_T_m": (4, 4), "v_g": (3,), "omega_i": (3,), "accel_bias_i": (3,),
          "gyro_bias_i": (3,), "pose_cov": (6, 6), "vel_cov": (3, 3)}
SCALARS = ("stamp_ns", "reliable", "vision_age_s", "success_rate")
#: (index of the IMU sample, what is sent in its place or after it)
BAD = {400: "nan_accel", 700: "inf_gyro", 900: "overflow_accel", 1100: "accel_range",
       1300: "gyro_range", 1500: "duplicate", 1700: "backwards", 1900: "shape"}


def _events() -> list[tuple[str, tuple]]:
    """The seeded stream: ("arm" | "vision", args) and ("imu", (stamp_ns, accel, gyro, q))."""
    sc = Scenario(drone=DroneConfig(motion="y_move", seed=5), imu=ImuConfig(seed=5), seed=5,
                  duration_s=12.0, occlusions=[(7.0, 1.5)])
    out: list[tuple[str, tuple]] = []
    k = 0
    for _arr, kind, pl in sc.events():
        if kind != "imu":
            out.append((kind, tuple(pl)))
            continue
        s = pl[0]
        args = (s.stamp_ns, s.accel_i, s.gyro_i, s.q_w_i)
        bad = BAD.get(k)
        k += 1
        if bad in ("duplicate", "backwards"):
            out.append(("imu", args))
            t = s.stamp_ns if bad == "duplicate" else s.stamp_ns - 1_000_000
            out.append(("imu", (t, s.accel_i, s.gyro_i, s.q_w_i)))
            continue
        if bad is not None:
            a, w = s.accel_i.copy(), s.gyro_i.copy()
            if bad == "nan_accel":
                a[1] = np.nan
            elif bad == "inf_gyro":
                w[2] = -np.inf
            elif bad == "overflow_accel":
                a[0] = 1e200  # finite, but its square is not
            elif bad == "accel_range":
                a[2] = 170.0
            elif bad == "gyro_range":
                w[0] = 36.0
            else:
                a = a[:2]
            args = (s.stamp_ns, a, w, s.q_w_i)
        out.append(("imu", args))
    return out


def record(f, events: list[tuple[str, tuple]]) -> dict[str, np.ndarray]:
    """Replay ``events`` into the estimator ``f`` (update after each vision result): every
    EVERY-th on_imu result (``present`` False where it returned None) and the counters."""
    rows: dict[str, list] = {k: [] for k in ARRAYS + SCALARS + ("status", "present")}
    k = 0
    for kind, args in events:
        if kind == "arm":
            f.on_arm_state(*args)
        elif kind == "vision":
            f.on_vision(*args)
            f.update()
        else:
            e = f.on_imu(*args)
            k += 1
            if k % EVERY:
                continue
            rows["present"].append(e is not None)
            for name in ARRAYS:
                rows[name].append(np.full(SHAPES[name], np.nan) if e is None
                                  else np.asarray(getattr(e, name), float))
            for name in SCALARS:
                rows[name].append(np.nan if e is None else float(getattr(e, name)))
            rows["status"].append("" if e is None else e.status)
    out = {k: np.array(v) for k, v in rows.items()}
    names = sorted(f.counters)
    out["counter_names"] = np.array(names)
    out["counter_values"] = np.array([f.counters[n] for n in names])
    return out


def test_the_fast_path_reproduces_mains_estimates() -> None:
    want = np.load(RECORD)
    got = record(GtsamFusion(FusionConfig()), _events())
    assert list(got["counter_names"]) == list(want["counter_names"])
    counters = dict(zip(want["counter_names"], want["counter_values"], strict=True))
    assert dict(zip(got["counter_names"], got["counter_values"], strict=True)) == counters
    # the record exercised what it is for: every bad sample dropped under its own name
    assert counters["imu_nonfinite"] == 3 and counters["imu_out_of_range"] == 2, counters
    assert counters["imu_duplicate"] == 1 and counters["imu_backwards"] == 1, counters
    assert counters["imu_invalid_shape"] == 1 and counters["keyframes"] > 200, counters
    assert np.array_equal(got["present"], want["present"]) and want["present"].mean() > 0.9
    assert list(got["status"]) == list(want["status"])
    assert {"tracking", "coasting"} <= set(want["status"])
    for name in ARRAYS + SCALARS:
        a, b = want[name], got[name]
        assert a.shape == b.shape and np.array_equal(np.isfinite(a), np.isfinite(b)), name
        m = np.isfinite(a)
        err = np.abs(a[m] - b[m]) / np.maximum(1.0, np.abs(a[m]))
        assert err.size and float(err.max()) <= 1e-9, (name, float(err.max()))
