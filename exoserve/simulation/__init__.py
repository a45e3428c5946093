"""Closed-loop simulation of what the user feels (docs/simulation.md).

The arm's forward dynamics (Pinocchio's ABA) under the muscles' torques at the bundles' actual
pressures, the valves' lag and rate limit, a user's hand coupled to the device's along a path,
and the service's own planner in the loop at a frame rate. Plain NumPy and Pinocchio: no web
imports. Units: metres, radians, newtons, seconds; pressures in kPa.
"""
