"""The reaching barrier's centring and predictor, compiled (_reaching_barrier.c)."""

from collections.abc import Callable

def centre(
    *,
    g: list[float],
    w: list[float],
    h: list[list[float]],
    lo: list[float],
    hi: list[float],
    free: list[float],
    margin: float,
    b: float,
    d: list[float],
    t: float,
    value0: float,
    steps: int,
    max_newton: int,
    budget: int,
    centred: float,
    check: Callable[[], object],
    timed_out: type[BaseException],
) -> tuple[int, list[float], float, int]:
    """(code: 0 centred or stopped, 1 the budget spent, 2 timed out; D [N m/rad]; the barrier's
    value there; the Newton steps so far)."""

def predict(
    *,
    g: list[float],
    w: list[float],
    h: list[list[float]],
    lo: list[float],
    hi: list[float],
    free: list[float],
    margin: float,
    b: float,
    d: list[float],
    value0: float,
    t: float,
    t_next: float,
) -> tuple[list[float], float]:
    """(the predictor's point D [N m/rad], the barrier's value there)."""
