"""The softest plan's search along the curves of a double least eigenvalue, compiled
(_margin_curves.c)."""

from collections.abc import Callable, Sequence

def candidates(
    *,
    w: Sequence[float],
    h: Sequence[Sequence[float]],
    lo: Sequence[float],
    hi: Sequence[float],
    margin: float,
    tolerance: float,
    pivots: Sequence[Sequence[int]],
    scan: Sequence[float],
    zoom: Sequence[float],
    zoom_steps: int,
    check: Callable[[], object],
) -> list[list[float]]:
    """The curves' local maxima of phi in the box: rows of D [N m/rad]."""
