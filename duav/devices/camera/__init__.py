"""UVC/V4L2 camera (cv2.VideoCapture) or a video file, stamped at mid-exposure."""

from duav.devices.camera.capture import Camera, Frame, load_calibration
from duav.devices.camera.config import CameraConfig

__all__ = ["Camera", "CameraConfig", "Frame", "load_calibration"]
