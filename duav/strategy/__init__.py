"""Strategy operator (thesis 2.2, 3.1.1): strategy machine, set-point generator, reachable
space, catch and path generator.  Pure algorithm: no transport, no schemas.

Node-facing API::

    s = StrategyOperator(StrategyConfig(**params))
    s.on_estimate(stamp_ns, g_T_m, v_g, cov, reliable, vision_age_s) -> (ok, reason)
    s.on_arm_state(stamp_ns, g_T_h) -> (ok, reason)
    out = s.step(now_ns)            # StrategyOutput, call at a fixed rate (e.g. 100 Hz)
    s.request({"cmd": "start" | "idle" | "allow" | "disallow" | "config", ...}) -> (ok, reason)
    s.update_config(partial_dict) -> (ok, reason)
    catch_error(g_T_h, g_T_m) -> (pos_err_m, ang_err_rad)
"""

from duav.strategy.catch import CatchPlanner, catch_error
from duav.strategy.config import CHAIN, Sphere, Strategy, StrategyConfig, graph_limiter_conflicts
from duav.strategy.operator import StrategyOperator
from duav.strategy.path import (
    PathLimits,
    PathStep,
    brake_step,
    limit_acceleration,
    limit_velocity,
    path_step,
)
from duav.strategy.reachable import ReachableSpace
from duav.strategy.setpoint import (
    FollowTarget,
    SetpointGenerator,
    dock_pose,
    look_at_R,
    predict_marker,
)
from duav.strategy.types import (
    CatchOutcome,
    Estimate,
    StrategyCounters,
    StrategyEvent,
    StrategyOutput,
)

__all__ = [
    "CHAIN",
    "CatchOutcome",
    "CatchPlanner",
    "Estimate",
    "FollowTarget",
    "PathLimits",
    "PathStep",
    "ReachableSpace",
    "SetpointGenerator",
    "Sphere",
    "Strategy",
    "StrategyConfig",
    "StrategyCounters",
    "StrategyEvent",
    "StrategyOperator",
    "StrategyOutput",
    "brake_step",
    "catch_error",
    "dock_pose",
    "graph_limiter_conflicts",
    "limit_acceleration",
    "limit_velocity",
    "look_at_R",
    "path_step",
    "predict_marker",
]
