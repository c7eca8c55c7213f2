"""Closed-loop simulation: the flexible-joint plant (1)-(2), drive sensors, the outer loop (21),
the torque controllers (generated MPC through cffi, FBL (4)), scenarios and metrics."""

from .closed_loop import CONTROLLERS, SCENARIOS, Trajectory, simulate

__all__ = ["CONTROLLERS", "SCENARIOS", "Trajectory", "simulate"]
