"""The model layer: parameters (config), the wearer's arm (wearer), the URDF (urdf_builder), the
Pinocchio chain (robot), the muscle bundles (muscle), the antagonistic joints (joint) and the
robot/Unity frames (frames).

It imports nothing of exoserve but the base modules :mod:`exoserve.errors` and
:mod:`exoserve.deadline`. Units: m, rad, N, N m, kg, s; pressures in kPa.
"""
