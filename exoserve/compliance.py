"""Moved to :mod:`exoserve.stiffness.compliance`
(the package in layers, docs/architecture.md): this name
is that module, re-exported for one version; import the new path."""

import sys

from exoserve.stiffness import compliance as _moved

sys.modules[__name__] = _moved
