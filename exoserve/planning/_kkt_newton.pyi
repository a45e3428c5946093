"""The KKT finish's Newton method on one active set, compiled (_kkt_newton.c)."""

from collections.abc import Sequence

def newton(
    *,
    h: Sequence[Sequence[float]],
    g: Sequence[float],
    ws: Sequence[Sequence[float]],
    bs: Sequence[float],
    senses: Sequence[float],
    free_idx: Sequence[int],
    active_idx: Sequence[int],
    margin: float,
    scale_d: float,
    g_scale: float,
    margin_binds: bool,
    x: Sequence[float],
    mu: Sequence[float],
    u: Sequence[float],
    damped: bool,
    max_steps: int,
    quadratic_by: int,
    quadratic_left: float,
    tolerance: float,
    least_damping: float,
) -> tuple[int, list[float], list[float], list[float], int, list[list[float]], int]:
    """(code: 1 converged, 0 not; D [N m/rad]; mu; u; the Newton steps; y_j = (D + H)^-1 w_j
    [rad/N]; whether whole steps diverged)."""
