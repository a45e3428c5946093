r"""Joint angles of a timed path of hand positions, for guidance (:mod:`exoserve.planning.guidance`).

A hand position [m] (robot frame) fixes three of the arm's four joints; the fourth (the
redundant one) is the reference posture's choice: the inverse kinematics toward a preferred
posture (:class:`~exoserve.planning.posture.ReferencePosture`, :math:`\min |q - q_{pref}|^2`
subject to :math:`X(q) = X` within the actuation ranges), solved to convergence at every point,
each point warm-started from the point before so that the solution follows one branch along
the path (each solve's steps capped at :data:`MAX_MOVE` [rad], and solved again from its
answer where a range end held it short). Two things refuse a path, naming the point:

- a point out of reach: the IK's residual :math:`|X(q_i) - X_i|` stays above
  :data:`REACH_TOLERANCE` (beyond the arm's length, or only with a joint beyond its range);
- a jump: a joint moves by more than ``max_step`` [rad] from one point to the next (the
  redundant joint flips branch, or a range end switches the solution), which no smooth
  guidance can follow.
"""

from __future__ import annotations

import math

import numpy as np

from exoserve.errors import InputError
from exoserve.planning.posture import ReferencePosture

# The IK's residual [m] above which a hand position counts as out of reach (well below the
# 1 mm the guided equilibria are checked to; in reach the IK ends about 1e-8 m off, the
# damped inverse's own residual).
REACH_TOLERANCE = 1e-6
# Gauss-Newton steps per solve [-]; the joint step [rad] below which a solve stops (1e-7 rad
# moves the hand less than 0.1 um); the largest step of any joint [rad] (a trust region, for
# a start far from the solution); the solves per point [-] (each from the last one's answer,
# with its range ends freed again, so a joint that touched a range end on the way may leave
# it).
MAX_ITERATIONS = 100
STEP_TOLERANCE = 1e-7
MAX_MOVE = 0.05
ROUNDS = 5


def joints_of_hand_path(
    posture: ReferencePosture,
    hands: np.ndarray,
    preferred: np.ndarray,
    max_step: float,
    fixed: dict[int, np.ndarray] | None = None,
) -> np.ndarray:
    """The joint angles (N, 4) [rad] of hand positions ``hands`` (N, 3) [m, robot frame] by the
    IK toward ``preferred`` [rad] (module doc), the first point warm-started from
    ``preferred``, each next one from the point before; ``fixed``: points whose joint angles
    are given [rad] (their row of ``hands`` is ignored; they warm-start the next point and
    count in the jump check).

    Raises:
        InputError: ``point i: ...`` for a point out of reach or a joint step beyond
            ``max_step`` [rad]."""
    hands = np.asarray(hands, float)
    fixed = fixed or {}
    out = np.empty((hands.shape[0], posture.preferred.size))
    start = np.asarray(preferred, float)
    for i, x in enumerate(hands):
        if i in fixed:
            q = np.asarray(fixed[i], float)
        else:
            q, miss = start, math.inf
            for _ in range(ROUNDS):
                q, miss = posture.solve(
                    x,
                    q,
                    preferred,
                    iterations=MAX_ITERATIONS,
                    step_tolerance=STEP_TOLERANCE,
                    max_move=MAX_MOVE,
                )
                if miss <= REACH_TOLERANCE:
                    break
            if not miss <= REACH_TOLERANCE:
                raise InputError(
                    f"point {i}: hand position ({x[0]:.4f}, {x[1]:.4f}, {x[2]:.4f}) m (robot frame) is "
                    f"out of the arm's reach within the actuation ranges (the IK misses it by "
                    f"{miss * 1e3:.3g} mm): move it closer to the shoulder"
                )
        if i:
            step = np.abs(q - out[i - 1])
            j = int(np.argmax(step))
            if step[j] > max_step:
                raise InputError(
                    f"point {i}: the joint angles jump from point {i - 1}: J{j + 1} moves by "
                    f"{np.degrees(step[j]):.3g} deg, more than {np.degrees(max_step):.3g} deg "
                    "(the parameter file's [planning] guide_max_joint_step): sample the path "
                    "more finely, or give a posture that keeps one branch along it"
                )
        out[i] = q
        start = q
    return out
