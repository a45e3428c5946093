"""The stiffness layer: the Cartesian compliance chain (compliance), the joint-space algebra
of K = diag(Kq) + H (joint_space), the arm that ties the model to them (exoskeleton) and the
nonlinear statics of a push (statics).

It imports the model layer and the base modules only. Units: N/m, m/N, N m/rad; kPa.
"""
