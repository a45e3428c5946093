"""The planner's compiled kernels; everything else about the package is in pyproject.toml.

Six inner loops of the planner in C (issue 28: their Newton steps cost 50-70 us in Python, a
microsecond or two compiled), each with its Python function as its reference and its fallback
where the module is missing:
- exoserve.planning._least_change_newton: least change's Newton method for one start
  (exoserve.planning.least_change._kkt_newton; tests/test_least_change_native.py);
- exoserve.planning._reaching_barrier: the reaching barrier's centring and predictor
  (exoserve.planning.stability_margin.least_pressure_reaching; tests/test_reaching_native.py);
- exoserve.planning._bounds_barrier: the bounds barrier's centring (exoserve.planning.barrier
  .solve_bounds: least pressure with the stability margin; tests/test_bounds_native.py);
- exoserve.planning._margin_curves: the softest plan's search along the curves of a double least
  eigenvalue (exoserve.planning.stability_margin._corank2_candidates;
  tests/test_margin_curves_native.py);
- exoserve.planning._kkt_newton: the barriers' KKT finish's Newton loop on one active set
  (exoserve.planning.kkt_polish._newton; tests/test_kkt_newton_native.py);
- exoserve.planning._matrix_fit: the full model's matrix match, its Gauss-Newton loop
  (exoserve.planning.matrix.solve_full; tests/test_matrix_fit_native.py).
Their shared linear algebra is exoserve/planning/_small_linalg.h. -ffp-contract=off: no fused
multiply-add, so they compute the Python functions' floats, bit for bit.
"""

from setuptools import Extension, setup

KERNELS = (
    "_least_change_newton",
    "_bounds_barrier",
    "_margin_curves",
    "_kkt_newton",
    "_matrix_fit",
    "_reaching_barrier",
)


def _kernel(name: str) -> Extension:
    """exoserve/planning/<name>.c as the module exoserve.planning.<name>."""
    return Extension(
        f"exoserve.planning.{name}",
        sources=[f"exoserve/planning/{name}.c"],
        depends=["exoserve/planning/_small_linalg.h"],
        extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-Wall", "-Wextra"],
    )


setup(ext_modules=[_kernel(name) for name in KERNELS])
