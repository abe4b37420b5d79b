"""Vision operator: thesis marker detector (or AprilTag) + pose with covariance, per frame."""

from __future__ import annotations

import time

from pydantic import Field

from duav.runtime.node import ConfigRejectedError, Node, Rx, run_node
from duav.vision import CameraModel, CameraModelError, MarkerPipeline, VisionConfig
from duav.vision.camera import DEFAULT_CAMERA_PATH
from schemas import Image, ImageCodecError, MarkerDetection


class VisionNodeConfig(VisionConfig):
    camera_file: str = Field(default=str(DEFAULT_CAMERA_PATH),
                             description="camera calibration, OpenCV/ROS YAML")
    every_frame: bool = Field(default=False, description="process every frame in order "
                              "(replay regression runs) instead of only the newest")


class Vision(Node):
    """Detects the marker in each frame and publishes success or the reason of failure."""

    Config = VisionNodeConfig
    INPUTS = ("image",)
    OUTPUTS = ("marker",)

    def setup(self) -> None:
        camera = CameraModel.load(self.config.camera_file)  # bad file: a clear error at start
        self.pipeline = MarkerPipeline(self.config, camera=camera)
        self.advertise("marker")
        self.subscribe("image", Image, self.on_image, keep_last=not self.config.every_frame)

    def on_config(self, new: VisionNodeConfig) -> None:  # type: ignore[override]
        if new.camera_file != self.config.camera_file:
            try:
                self.pipeline = MarkerPipeline(new, camera=CameraModel.load(new.camera_file))
            except CameraModelError as exc:
                raise ConfigRejectedError(str(exc)) from None
        else:
            self.pipeline.update_config(new)
        self.config = new

    def on_image(self, msg: Image, rx: Rx) -> None:
        t0 = time.perf_counter()
        try:
            pixels = msg.pixels()  # raw frames as they are; JPEG/PNG decoded here
        except ImageCodecError as exc:
            self.count("image_undecodable")
            if self.counters["image_undecodable"] in (1, 10, 100):
                self.event(f"dropped an undecodable {msg.encoding} frame: {exc}", "warning")
            return
        res = self.pipeline.process(pixels)
        done_ns = time.time_ns()
        trace = {**msg.trace, "image_rx": rx.recv_ns, "detection": done_ns}
        self.count(f"result.{res.reason}")
        self.publish("marker", MarkerDetection(
            stamp_ns=msg.stamp_ns, trace=trace, ok=res.ok, reason=res.reason,
            detector=self.config.method, c_T_m=res.c_T_m if res.ok else None,
            cov=res.cov if res.ok else None, image_points=res.image_points,
            reproj_rms_px=res.reproj_rms_px, roi=res.roi,
            process_ms=(time.perf_counter() - t0) * 1e3))


NODE = Vision

if __name__ == "__main__":
    run_node(NODE)
