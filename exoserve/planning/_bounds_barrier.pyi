"""The bounds barrier's centring, compiled (_bounds_barrier.c)."""

from collections.abc import Callable, Sequence

def centre(
    *,
    linear: Sequence[float],
    quadratic: tuple[Sequence[float], Sequence[float], float] | None,
    ws: Sequence[Sequence[float]],
    bs: Sequence[float],
    lo: Sequence[float],
    hi: Sequence[float],
    h: Sequence[Sequence[float]],
    margin: float,
    free: Sequence[float],
    d: Sequence[float],
    t: float,
    steps: int,
    max_newton: int,
    check: Callable[[], object],
    timed_out: type[BaseException],
) -> tuple[int, list[float], int]:
    """(code: 0 centred or stopped, 2 timed out, 3 the Newton system singular; D [N m/rad];
    the Newton steps so far)."""
