"""Camera simulator: renders what the arm camera sees, stamped at exposure, delivered late.

Reads simulation truth (drone and arm) only to render; publishes exactly what the
real camera driver publishes: ``Image`` with ``stamp_ns`` = exposure time.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from duav.geometry import inv
from duav.geometry.history import PoseHistory
from duav.runtime.node import Node, Rx, run_node
from duav.sim.camera import ImageRect, RenderConfig, Renderer
from duav.vision import CameraModel, load_marker
from duav.vision.camera import DEFAULT_CAMERA_PATH
from schemas import Image, SimArm, SimDrone

H_T_C = [[1.0, 0, 0, 0.0], [0, 1.0, 0, 0.06], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]


class CameraSimConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    camera_file: str = str(DEFAULT_CAMERA_PATH)
    fps: float = Field(default=30.0, gt=0, le=120)
    delay_s: float = Field(default=0.150, ge=0, le=2.0, description="exposure -> delivery")
    delay_jitter_s: float = Field(default=0.0, ge=0, le=0.5,
                                  description="delivery delay uniform in delay_s +- this "
                                  "(frames may then arrive out of order)")
    exposure_s: float = Field(default=0.010, ge=0, le=0.1, description="motion blur window")
    render_lag_s: float = Field(default=0.030, ge=0.0, le=0.5,
                                description="render a frame this long after its exposure, "
                                "when truth for the whole exposure has arrived")
    drop_prob: float = Field(default=0.0, ge=0, le=1, description="simulated frame drops")
    encoding: Literal["bgr8", "jpeg", "png"] = Field(
        default="bgr8", description="on the wire: raw, or compressed as a UVC MJPEG camera does")
    jpeg_quality: int = Field(default=90, ge=1, le=100)
    h_T_c: list[list[float]] = Field(default_factory=lambda: [r[:] for r in H_T_C])
    render: RenderConfig = Field(default_factory=RenderConfig)


class CameraSim(Node):
    """Renders at ``fps`` from drone and arm truth; publishes each frame ``delay_s`` late."""

    Config = CameraSimConfig
    INPUTS = ("drone", "arm")
    OUTPUTS = ("image",)

    def setup(self) -> None:
        c = self.config
        self.camera = CameraModel.load(c.camera_file)
        self.renderer = Renderer(c.render, self.camera, load_marker())
        self.h_T_c = np.array(c.h_T_c, dtype=float)
        self.drone = PoseHistory(horizon_s=2.0, max_gap_s=0.1, max_extrapolation_s=0.05)
        self.arm = PoseHistory(horizon_s=2.0, max_gap_s=0.1, max_extrapolation_s=0.05)
        self.occluded: list[tuple[int, bool]] = []
        self.rng = np.random.default_rng(c.render.seed + 1)
        self.advertise("image", priority="bulk")
        self.subscribe("drone", SimDrone, self.on_drone)
        self.subscribe("arm", SimArm, self.on_arm)
        self.timer(1.0 / c.fps, self.on_frame)
        self.render_ms: list[float] = []

    def on_drone(self, msg: SimDrone, rx: Rx) -> None:
        self.drone.add(msg.stamp_ns, msg.g_T_m)
        self.occluded.append((msg.stamp_ns, msg.occluded))
        if len(self.occluded) > 400:
            del self.occluded[:200]

    def on_arm(self, msg: SimArm, rx: Rx) -> None:
        self.arm.add(msg.stamp_ns, msg.g_T_h)

    def _c_T_m(self, t_ns: int) -> np.ndarray | None:
        g_T_m, g_T_h = self.drone.at(t_ns), self.arm.at(t_ns)
        if g_T_m is None or g_T_h is None:
            return None
        return inv(g_T_h @ self.h_T_c) @ g_T_m

    def on_frame(self) -> None:
        c = self.config
        exposure_ns = time.time_ns() - int(c.render_lag_s * 1e9)
        half = int(c.exposure_s * 0.5e9)
        start, end = self._c_T_m(exposure_ns - half), self._c_T_m(exposure_ns + half)
        if start is None or end is None:
            self.count("no_truth")
            return
        if c.drop_prob and self.rng.random() < c.drop_prob:
            self.count("dropped_sim")
            return
        occluders = []
        if any(o for t, o in self.occluded if abs(t - exposure_ns) < 20_000_000):
            uv = self.renderer.project_dots(start)
            if np.all(np.isfinite(uv)):
                (x0, y0), (x1, y1) = uv.min(axis=0) - 60, uv.max(axis=0) + 60
                occluders.append(ImageRect(float(x0), float(y0), float(x1), float(y1)))
        t0 = time.perf_counter()
        frame = self.renderer.render(start, end, occluders=occluders).copy()
        self.render_ms.append((time.perf_counter() - t0) * 1e3)
        if len(self.render_ms) >= 30:
            self.extra_health["render_ms_p50"] = float(np.median(self.render_ms))
            self.render_ms.clear()
        msg = Image(stamp_ns=exposure_ns, data=frame, trace={"exposure": exposure_ns})
        if c.encoding != "bgr8":
            msg = msg.compress(c.encoding, c.jpeg_quality)
        delay_s = c.delay_s + (c.delay_jitter_s * self.rng.uniform(-1.0, 1.0)
                               if c.delay_jitter_s else 0.0)
        due = time.monotonic_ns() + max(0, exposure_ns + int(delay_s * 1e9) - time.time_ns())
        self.call_at(due, lambda: self._deliver(msg))

    def _deliver(self, msg: Image) -> None:
        msg.trace["image"] = time.time_ns()
        self.publish("image", msg)


NODE = CameraSim

if __name__ == "__main__":
    run_node(NODE)
