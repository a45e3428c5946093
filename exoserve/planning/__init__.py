"""The planning layer: targets, plans (results, statuses), the planner facade (planner), its
tasks per target kind and objectives, the batch path of trajectories (batch_planner) and the
solvers (least_pressure, least_pressure_batch, least_pressure_coupled, least_change,
stability_margin, barrier, qp, small_linalg).

It imports the stiffness and model layers and the base modules only. Units: kPa, N/m, N m/rad.
"""
