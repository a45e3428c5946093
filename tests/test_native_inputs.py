"""The compiled planner modules read their list arguments safely: an entry whose ``__float__`` or
``__index__`` changes the list being read (Python code run in the middle of the read) is a
ValueError that says the argument changed, not a read of freed memory. Each case runs in its own
interpreter, so a regression that crashes it fails the test instead of the test process."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from exoserve.planning import kkt_polish, matrix, stability_margin

CASES = {
    "a float read by a vector (the matrix fit's box QP)": """
        from exoserve.planning import _matrix_fit as kernel
        class Clears:
            def __float__(self):
                victim.clear()
                return 1.0
        victim = [Clears(), 2.0, 3.0, 4.0]
        eye = [[float(i == j) for j in range(4)] for i in range(4)]
        kernel.box_qp(hess=eye, g=victim, lo=[-1.0] * 4, hi=[1.0] * 4, face=[0] * 4, every_face=None,
                      lin_alg_error=ValueError)
    """,
    "a row of a matrix (the softest plan's curves)": """
        from exoserve.planning import _margin_curves as kernel, stability_margin as sm
        class Clears:
            def __float__(self):
                victim.clear()
                return 0.1
        victim = [[Clears(), 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
        kernel.candidates(w=[1.0] * 4, h=victim, lo=[1.0] * 4, hi=[10.0] * 4, margin=1.5, tolerance=1e-9,
                          pivots=sm._PIVOTS_LIST, scan=sm._SCAN_LIST, zoom=sm._ZOOM_LIST, zoom_steps=6,
                          check=lambda: None)
    """,
    "an index (the KKT finish's free joints)": """
        from exoserve.planning import _kkt_newton as kernel
        class Clears:
            def __index__(self):
                victim.clear()
                return 0
        victim = [Clears(), 1, 2, 3]
        eye = [[float(i == j) for j in range(4)] for i in range(4)]
        kernel.newton(h=eye, g=[1.0] * 4, ws=[[1.0, 0.0, 0.0, 0.0]], bs=[1.0], senses=[1.0], free_idx=victim,
                      active_idx=[0], margin=0.0, scale_d=1.0, g_scale=1.0, margin_binds=False, x=[1.0] * 4,
                      mu=[1.0], u=[], damped=True, max_steps=16, quadratic_by=4, quadratic_left=1e-4,
                      tolerance=1e-12, least_damping=1 / 128)
    """,
}


def test_the_kernels_are_built():
    """The cases below call the built modules (``_NATIVE`` is a switch; ``_native`` the module)."""
    assert None not in (matrix._native, stability_margin._curves, kkt_polish._native)


@pytest.mark.parametrize("case", CASES)
def test_a_list_changed_while_it_is_read_is_a_value_error(case):
    script = (
        "try:\n"
        + textwrap.indent(textwrap.dedent(CASES[case]), "    ")
        + textwrap.dedent("""
        except ValueError as error:
            print("ValueError:", error)
        else:
            print("no error")
    """)
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, (run.returncode, run.stderr[-2000:])  # -11: it read freed memory
    assert "ValueError:" in run.stdout and "changed while it was read" in run.stdout, run.stdout
