"""Execution: the tracking controller that turns a waypoint chunk into executed motion.

``ChunkTracker(robot).execute(chunk)`` time-parameterizes the chunk under the robot file's
limits (``timing``), tracks it with a CasADi/qpOASES MPC (``mpc``) and returns the executed
trajectory (``execute.Execution``); ``planner.quality.evaluate_trajectory`` scores it.
"""

from planner.control.execute import ChunkTracker, Execution
from planner.control.limits import ControlLimits
from planner.control.mpc import MPCSettings, TrackingMPC
from planner.control.timing import TimedChunk, time_parameterize

__all__ = ["ChunkTracker", "ControlLimits", "Execution", "MPCSettings", "TimedChunk", "TrackingMPC", "time_parameterize"]
