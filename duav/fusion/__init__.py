"""State estimation of the drone: GTSAM IMU preintegration with delayed vision factors,
the thesis's EKF baseline and a vision-only pass-through, behind one API.

``f = make_estimator(FusionConfig(**params))`` then ``on_arm_state``, ``on_imu`` (returns
the :class:`Estimate` for now), ``on_vision``, ``update`` and ``counters`` -- see
:mod:`duav.fusion.core` and docs/fusion.md.
"""

from duav.fusion.core import COUNTER_NAMES, Estimate, EstimatorBase, FusionConfig
from duav.geometry.history import PoseHistory


def make_estimator(config: FusionConfig | None = None) -> EstimatorBase:
    """The estimator selected by ``config.estimator`` ("gtsam" | "ekf" | "vision_only")."""
    config = config or FusionConfig()
    if config.estimator == "gtsam":
        from duav.fusion.gtsam_fusion import GtsamFusion

        return GtsamFusion(config)
    from duav.fusion.ekf import EkfFusion, VisionOnly

    return EkfFusion(config) if config.estimator == "ekf" else VisionOnly(config)


__all__ = ["COUNTER_NAMES", "Estimate", "EstimatorBase", "FusionConfig", "PoseHistory",
           "make_estimator"]
