"""Marker vision: marker model, camera model, detector, PnP + covariance (thesis 2.5).

Node-facing API::

    from duav.vision import CameraModel, MarkerPipeline, VisionConfig
    det = MarkerPipeline(VisionConfig(**params), camera=CameraModel.load(path))
    res = det.process(image_bgr)          # -> MarkerResult
    det.update_config(VisionConfig(...))  # at runtime
"""

from duav.vision.camera import CameraModel, CameraModelError
from duav.vision.detector import MarkerPipeline, MarkerResult, Reason, VisionConfig
from duav.vision.marker import MarkerModel, MarkerModelError, load_marker

__all__ = [
    "CameraModel",
    "CameraModelError",
    "MarkerModel",
    "MarkerModelError",
    "MarkerPipeline",
    "MarkerResult",
    "Reason",
    "VisionConfig",
    "load_marker",
]
