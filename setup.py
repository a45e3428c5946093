"""The planner's one compiled kernel; everything else about the package is in pyproject.toml.

exoserve.planning._least_change_newton is least change's Newton method for one start in C
(issue 28: a step costs 50-70 us in Python, about a microsecond compiled). The Python function
(exoserve.planning.least_change._kkt_newton) is its reference and its fallback where the
module is missing. -ffp-contract=off: no fused multiply-add, so the compiled method computes
the Python method's floats, bit for bit (tests/test_least_change_native.py).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "exoserve.planning._least_change_newton",
            sources=["exoserve/planning/_least_change_newton.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-Wall", "-Wextra"],
        )
    ]
)
