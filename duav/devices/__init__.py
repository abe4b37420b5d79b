"""Device drivers: one folder per device, its pydantic config beside its implementation.

* :mod:`duav.devices.camera` -- UVC/V4L2 camera (cv2.VideoCapture) or a video file.
* :mod:`duav.devices.xsens` -- Xsens MT over serial (Xbus: legacy MTData, MTData2), with a
  protocol emulator on a pseudo-terminal.
* :mod:`duav.devices.mavlink` -- PX4/ArduPilot IMU over MAVLink (pymavlink), with an emitter.

Shared pieces: typed errors (:mod:`~duav.devices.errors`), device-time to host-time mapping
(:mod:`~duav.devices.clock`) and the sensor-to-IMU mounting rotation
(:mod:`~duav.devices.mounting`).  Device code imports no transport: ``nodes/*.py`` wrap it.
"""
