"""Manipulation module (paper §III-C): camera tracking, the RM-gated switch, and the grasping phase.

* :class:`LookAtTracker` keeps the wrist camera inside the tracking sphere, looking at the target
  (differential IK, speed-limited);
* :class:`PhaseSwitch` latches tracking -> grasping when the RM reachability of the selected grasp
  in the body frame passes a threshold, and zeroes the body's velocity command;
* :class:`GraspPlanner` checks pre-grasp / approach / lift IK and collisions with the body and the
  supports; :class:`GraspExecutor` runs pre-grasp -> grasp -> close -> lift, re-targeted in the
  body frame each control step; failures are :class:`GraspFailure` codes.

Pure torch / pinocchio (no simulator import).
"""

from quadwbg_ms.control.manipulation.grasping import ExecutorConfig, GraspExecutor, Stage
from quadwbg_ms.control.manipulation.planning import GraspFailure, GraspPlan, GraspPlanner, PlannerConfig, with_floor
from quadwbg_ms.control.manipulation.switch import Phase, PhaseSwitch, ReachabilityModel, SwitchConfig
from quadwbg_ms.control.manipulation.tracking import LookAtTracker, TrackingConfig, TrackingState, camera_fov_contains

__all__ = [
    "ExecutorConfig",
    "GraspExecutor",
    "GraspFailure",
    "GraspPlan",
    "GraspPlanner",
    "LookAtTracker",
    "Phase",
    "PhaseSwitch",
    "PlannerConfig",
    "ReachabilityModel",
    "Stage",
    "SwitchConfig",
    "TrackingConfig",
    "TrackingState",
    "camera_fov_contains",
    "with_floor",
]
