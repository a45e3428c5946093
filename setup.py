"""The planner's compiled kernels; everything else about the package is in pyproject.toml.

Two inner loops of the planner in C (issue 28: their Newton steps cost 50-70 us in Python, a
microsecond or two compiled), each with its Python function as its reference and its fallback
where the module is missing:
- exoserve.planning._least_change_newton: least change's Newton method for one start
  (exoserve.planning.least_change._kkt_newton; tests/test_least_change_native.py);
- exoserve.planning._reaching_barrier: the reaching barrier's centring and predictor
  (exoserve.planning.stability_margin.least_pressure_reaching; tests/test_reaching_native.py).
Their shared linear algebra is exoserve/planning/_small_linalg.h. -ffp-contract=off: no fused
multiply-add, so they compute the Python functions' floats, bit for bit.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "exoserve.planning._least_change_newton",
            sources=["exoserve/planning/_least_change_newton.c"],
            depends=["exoserve/planning/_small_linalg.h"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-Wall", "-Wextra"],
        ),
        Extension(
            "exoserve.planning._reaching_barrier",
            sources=["exoserve/planning/_reaching_barrier.c"],
            depends=["exoserve/planning/_small_linalg.h"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-Wall", "-Wextra"],
        ),
    ]
)
