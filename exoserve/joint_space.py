"""Moved to :mod:`exoserve.stiffness.joint_space`
(the package in layers, docs/architecture.md): this name
is that module, re-exported for one version; import the new path."""

import sys

from exoserve.stiffness import joint_space as _moved

sys.modules[__name__] = _moved
