"""A browser view of the arm, the band and the stiffness it renders (``exoserve view``).

* :mod:`~exoserve.viewer.view_model`: what is drawn, computed from a plan (NumPy only);
* :mod:`~exoserve.viewer.app`: the viser scene and controls (the only viser user).
"""
