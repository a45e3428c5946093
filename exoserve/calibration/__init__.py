"""Calibration: fit the assumed actuator parameters to a lab's measurements (docs/calibration.md).

* :mod:`~exoserve.calibration.data`: the CSV formats, read and checked (units, ranges, NaN);
* :mod:`~exoserve.calibration.fit`: least squares with confidence intervals (SciPy);
* :mod:`~exoserve.calibration.muscle`: kappa0, kappa1 and the maximum contraction from a test rig;
* :mod:`~exoserve.calibration.joint`: a joint's pulley radius, actuation-range offsets and friction;
* :mod:`~exoserve.calibration.params_file`: the parameter TOML with the fitted values marked.

No web imports here: the CLI (``exoserve calibrate``) only parses arguments.
"""
