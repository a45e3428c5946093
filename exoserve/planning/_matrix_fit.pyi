"""The full model's matrix match, compiled (_matrix_fit.c)."""

from collections.abc import Callable, Sequence

def fit(
    *,
    h: Sequence[Sequence[float]],
    jac: Sequence[Sequence[float]],
    wn: Sequence[float],
    tn: Sequence[float],
    lo: Sequence[float],
    hi: Sequence[float],
    s_lo: Sequence[float],
    s_hi: Sequence[float],
    d: Sequence[float],
    max_iterations: int,
    every_face: Callable[[list[list[float]], list[float], list[float], list[float]], list[float]],
    lin_alg_error: type[BaseException],
    check: Callable[[], object],
    timed_out: type[BaseException],
    stall: float,
    geodesic: float,
    geodesic_after: int,
) -> tuple[int, int, list[tuple[list[float], list[float], list[float]]]]:
    """(code: 0 ended, 2 timed out; the Gauss-Newton steps; the iterates as (D [N m/rad], the
    residual, Bc's entries [m/N]), the start first)."""

def box_qp(
    *,
    hess: Sequence[Sequence[float]],
    g: Sequence[float],
    lo: Sequence[float],
    hi: Sequence[float],
    face: Sequence[int],
    every_face: Callable[[list[list[float]], list[float], list[float], list[float]], list[float]],
    lin_alg_error: type[BaseException],
) -> tuple[list[float], list[int]]:
    """(the box QP's minimiser, the face it settled on) as matrix.box_qp_floats gives them."""
