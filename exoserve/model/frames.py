r"""Robot <-> Unity frame conversions (api.md, Conventions).

The robot frame is right-handed (x forward, y left, z up); Unity's is left-handed (x right,
y up, z forward). A vector maps as :math:`v_U = P v_R` with ``(x, y, z) -> (-y, z, x)``; a 3x3
matrix as :math:`M_U = P M_R P^T`; a Jacobian's rows as :math:`J_U = P J_R`. P is a signed
permutation, so :math:`P^{-1} = P^T`. Units are unchanged (metres, N/m, ...).
"""

from __future__ import annotations

import numpy as np

FRAMES = ("robot", "unity")

P_ROBOT_TO_UNITY = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
P_UNITY_TO_ROBOT = P_ROBOT_TO_UNITY.T.copy()


def vector_to_robot(v: np.ndarray, frame: str) -> np.ndarray:
    """A position, direction or force given in ``frame`` expressed in the robot frame."""
    return v if frame == "robot" else P_UNITY_TO_ROBOT @ v


def vector_from_robot(v: np.ndarray, frame: str) -> np.ndarray:
    """A robot-frame vector (or the rows-of-a-Jacobian matrix J, as P J) expressed in ``frame``."""
    return v if frame == "robot" else P_ROBOT_TO_UNITY @ v


def matrix_to_robot(m: np.ndarray, frame: str) -> np.ndarray:
    """A 3x3 tensor (stiffness, compliance) given in ``frame``, in the robot frame: P^T M P."""
    return m if frame == "robot" else P_UNITY_TO_ROBOT @ m @ P_ROBOT_TO_UNITY


def matrix_from_robot(m: np.ndarray, frame: str) -> np.ndarray:
    """A robot-frame 3x3 tensor expressed in ``frame``: P M P^T."""
    return m if frame == "robot" else P_ROBOT_TO_UNITY @ m @ P_UNITY_TO_ROBOT


def axes_from_robot(axes: np.ndarray, frame: str) -> np.ndarray:
    """Principal axes (rows, a right-handed basis, det +1) in ``frame``, still right-handed.

    P is a reflection (det -1), so the converted rows alone would be a left-handed basis in
    Unity's components; an axis's sign is free, so the third one flips back to a proper rotation.
    """
    if frame == "robot":
        return axes
    out = axes @ P_ROBOT_TO_UNITY.T
    out[2] = -out[2]
    return out
