"""Least change's Newton method for one start, compiled (_least_change_newton.c)."""

from collections.abc import Callable, Sequence

def kkt_newton(
    *,
    c: list[float],
    target_d: list[float],
    beta: list[float],
    w: list[float],
    h: list[list[float]],
    lo: list[float],
    hi: list[float],
    b: float,
    start: list[float],
    known: Sequence[list[float]],
    margin: float,
    faces: list[tuple[tuple[int, ...], list[float], float]] | None,
    steps: int,
    check: Callable[[], object],
    timed_out: type[BaseException],
    kkt_tolerance: float,
    limits: tuple[int, float, float, int, int, int, tuple[tuple[float, int], ...]],
) -> tuple[int, list[float], float, int, int]:
    """(code: 0 not converged, 1 converged, 2 timed out; D [N m/rad]; the objective [kPa^2];
    the iterations; 1 where the step cap cut the start)."""

def convex_newton(
    *,
    c: list[float],
    target_d: list[float],
    beta: list[float],
    w: list[float],
    h: list[list[float]],
    lo: list[float],
    hi: list[float],
    b: float,
    start: list[float],
    margin: float,
    check: Callable[[], object],
    timed_out: type[BaseException],
    kkt_tolerance: float,
    limits: tuple[int, int, int, tuple[float, int], tuple[float, int]],
) -> tuple[int, list[float] | None, float, int]:
    """(code: 0 not converged, 1 converged, 2 timed out; D [N m/rad] (timed out: the last
    iterate that keeps the margin, or None); the objective [kPa^2]; the iterations)."""

def soften_set(
    *,
    joints: Sequence[int],
    base: Sequence[float],
    w: Sequence[float],
    h: Sequence[Sequence[float]],
    b: float,
    lo: Sequence[float],
) -> list[float] | None:
    """D [N m/rad]: base with the joints softened together until phi = b [m/N]; None where
    even lo does not soften enough."""
