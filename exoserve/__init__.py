"""exoserve: robot model and natural-stiffness planner of a pneumatic-muscle exoskeleton arm."""

__version__ = "0.1.0"
